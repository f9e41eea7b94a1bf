#!/usr/bin/env python3
"""Trains the thermal signature check's shape term (`agent::signature::Perceptron`).

The check rescores each detection by a logistic model of "a person" on the detector's
confidence, the box's peak contrast and, for a camera that gives its level, the box's warmest
part in degrees C (`aos-agent eval --fit-signature`). This script adds to that linear logit a
small perceptron over the same inputs and the shape of the box's warm part in the window's
peak image (`agent::signature::Shape`), trained by maximum likelihood with the linear part held
fixed, and writes the whole check (linear part + `shape`) as the JSON that `aos-agent eval
--signature-model`, the mission file's `[detector] signature_model` and `SignatureModel::load`
read.

Inputs are what Rust measured, so training and flight cannot disagree on a feature:

    aos-agent dataset --scenes 600 --seed 6 --out TRAIN          # scenes of their own
    aos-agent eval --dataset TRAIN --dump-detections train.jsonl # [--relative]
    aos-agent eval --dataset FIT --dump-detections val.jsonl     # the linear part's set
    python models/check.py --train train.jsonl --val val.jsonl --out signature.json

The dump's first line holds the linear model its `z` column was computed with; the term reads
the absolute peak only where that model has the absolute term. Training keeps the epoch of
lowest validation log-loss. CPU only, about a minute on two cores. Deterministic for a seed.
"""

import argparse
import json
import sys

import numpy as np
import torch
import torch.nn as nn

# Must match `agent::signature::SHAPE_INPUTS`.
INPUTS = ["logit", "contrast_k", "peak_c", "spike_k", "median_k", "warm_px", "warm_fraction", "elongation", "ln_w", "ln_h"]


def read_dump(path):
    """(model, X [n, len(INPUTS)], z [n], y [n]) of the dump's detections that the check can
    measure and that find a person or nothing (hidden ones are neither)."""
    with open(path) as f:
        head = json.loads(f.readline())
        cols = head.get("columns")
        if cols is None or "model" not in head:
            sys.exit(f"{path}: not a dump of `aos-agent eval --dump-detections` (no columns/model line)")
        missing = [c for c in ["person", "z"] + INPUTS if c not in cols]
        if missing:
            sys.exit(f"{path}: the dump lacks the columns {missing}; write it with this version of aos-agent")
        at = [cols.index(c) for c in ["person", "z"] + INPUTS]
        rows = []
        for line in f:
            for d in json.loads(line)["dets"]:
                rows.append([d[i] for i in at])
    a = np.array(rows, dtype=np.float64) if rows else np.zeros((0, 2 + len(INPUTS)))
    return head["model"], a[:, 2:], a[:, 1], a[:, 0]


def usable(X, z, y, cols):
    ok = np.isfinite(y) & np.isfinite(z) & np.isfinite(X[:, cols]).all(axis=1)
    return X[ok][:, cols], z[ok], y[ok]


class Term(nn.Module):
    def __init__(self, n, hidden):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(n, hidden), nn.ReLU(), nn.Linear(hidden, hidden // 2), nn.ReLU(),
                                 nn.Linear(hidden // 2, 1))

    def forward(self, x):
        return self.net(x)[:, 0]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train", required=True, nargs="+", help="dumps of the training scenes (eval --dump-detections)")
    ap.add_argument("--val", required=True, help="dump of other scenes, to choose the epoch")
    ap.add_argument("--out", required=True, help="the check as JSON (linear part + shape term)")
    ap.add_argument("--hidden", type=int, default=32, help="units of the first hidden layer (the second has half)")
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    if a.hidden < 2 or a.epochs < 1 or not a.lr > 0:
        sys.exit("--hidden must be at least 2, --epochs at least 1 and --lr positive")
    torch.manual_seed(a.seed)
    torch.set_num_threads(a.threads)

    dumps = [read_dump(p) for p in a.train]
    model = dumps[0][0]
    X, z, y = (np.concatenate([d[i] for d in dumps]) for i in (1, 2, 3))
    vmodel, Xv, zv, yv = read_dump(a.val)
    if any(d[0] != model for d in dumps) or vmodel != model:
        sys.exit("the dumps were written with different linear models (eval's --relative / --signature-model)")
    absolute = bool(model.get("w_celsius"))
    names = [n for n in INPUTS if absolute or n != "peak_c"]
    cols = [INPUTS.index(n) for n in names]
    X, z, y = usable(X, z, y, cols)
    Xv, zv, yv = usable(Xv, zv, yv, cols)
    for what, yy in (("--train", y), ("--val", yv)):
        if len(yy) == 0 or yy.min() == yy.max():
            sys.exit(f"{what}: needs detections of persons and of other things ({int(yy.sum())} of {len(yy)})")
    mean, scale = X.mean(axis=0), X.std(axis=0) + 1e-6
    t = lambda v: torch.tensor(v, dtype=torch.float32)
    x, zt, yt = t((X - mean) / scale), t(z), t(y)
    xv, zvt, yvt = t((Xv - mean) / scale), t(zv), t(yv)
    term = Term(len(names), a.hidden)
    # Start as no change to the linear check.
    nn.init.zeros_(term.net[-1].weight)
    nn.init.zeros_(term.net[-1].bias)
    opt = torch.optim.Adam(term.parameters(), lr=a.lr)
    loss = nn.BCEWithLogitsLoss()
    with torch.no_grad():
        best = (loss(zvt, yvt).item(), 0, {k: v.clone() for k, v in term.state_dict().items()})
    print(f"{len(y)} training detections ({int(y.sum())} persons), {len(yv)} validation; inputs {names}")
    print(f"epoch 0 (the linear check alone): validation log-loss {best[0]:.5f}")
    for ep in range(1, a.epochs + 1):
        perm = torch.randperm(len(x))
        for i in range(0, len(x), 1024):
            b = perm[i:i + 1024]
            opt.zero_grad()
            loss(zt[b] + term(x[b]), yt[b]).backward()
            opt.step()
        with torch.no_grad():
            vl = loss(zvt + term(xv), yvt).item()
        print(f"epoch {ep}: validation log-loss {vl:.5f}")
        if vl < best[0]:
            best = (vl, ep, {k: v.clone() for k, v in term.state_dict().items()})
    if best[1] == 0:
        sys.exit("no epoch beat the linear check on validation: nothing written")
    term.load_state_dict(best[2])
    linears = [m for m in term.net if isinstance(m, nn.Linear)]
    model = dict(model)
    model["shape"] = {
        "inputs": names,
        "mean": [float(v) for v in mean],
        "scale": [float(v) for v in scale],
        "layers": [{"weights": l.weight.detach().double().tolist(), "bias": l.bias.detach().double().tolist()}
                   for l in linears],
    }
    with open(a.out, "w") as f:
        json.dump(model, f, indent=1)
        f.write("\n")
    print(f"epoch {best[1]} kept (validation log-loss {best[0]:.5f}) -> {a.out}")


if __name__ == "__main__":
    main()
