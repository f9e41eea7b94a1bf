#!/usr/bin/env python3
"""Trains the shipped person detector on simulated integral images and exports it to ONNX.

A CenterNet-style single-class detector (heatmap + box size + centre offset at stride 4) with a
small encoder-decoder: 77,085 parameters at the default `--width 1.0`, 77,229 with `--peak` (the
shipped model). Input `image` [1, C, H, W] (H, W multiples of 16): channel 0 the 8-bit integral
image as float in [0, 1], which the graph standardises itself over valid (non-zero) pixels, so
the absolute grey levels of min-max normalisation do not matter; with `--peak`, channel 1 the
window's peak image in kelvin above its median (`peak_channel`; zeros where the camera's scale
is unknown, which training prepares for by dropping the channel at the rate PEAK_DROPOUT).
Output `det` [1, 5, H/4, W/4]: confidence (sigmoid), box width and height in input pixels,
centre offset x and y within the stride-4 cell (in cells). `agent::detect` decodes it.

    python models/train.py --train DIR --val-scenes 80 --peak --out models/person-centernet.onnx

A further round starts from an exported model (`--init models/person-centernet.onnx`, its
BatchNorms unfolded again by `load_onnx`) or a checkpoint (`--init OUT.onnx.pt`); it keeps the
first round's BatchNorm statistics, and ships only what beats the starting weights on validation.

Datasets come from `aos-agent dataset` (see agent/src/dataset.rs). CPU only; about an hour on
two cores with the defaults. Deterministic for a given seed and thread count.
"""

import argparse
import json
import math
import os
import random
import sys
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from PIL import Image

STRIDE = 4


def conv_bn(cin, cout, k=3, s=1, groups=1):
    return nn.Sequential(
        nn.Conv2d(cin, cout, k, s, k // 2, groups=groups, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class DwBlock(nn.Module):
    """Depthwise-separable residual block: cheap spatial context at each scale."""

    def __init__(self, c):
        super().__init__()
        self.dw = conv_bn(c, c, 3, 1, groups=c)
        self.pw = nn.Sequential(nn.Conv2d(c, c, 1, bias=False), nn.BatchNorm2d(c))

    def forward(self, x):
        return F.relu(x + self.pw(self.dw(x)))


def down(cin, cout):
    return nn.Sequential(conv_bn(cin, cin, 3, 2, groups=cin), conv_bn(cin, cout, 1))


# The optional second input channel, the window's peak image (`--peak`): kelvin above the
# image's median peak over PEAK_SCALE_K, clipped to PEAK_CLIP; 0 where invalid, and 0
# everywhere when the camera's scale is unknown (trained for with PEAK_DROPOUT). Must match
# `agent::signature::Signature::channel`.
PEAK_SCALE_K = 20.0
PEAK_CLIP = (-1.0, 3.0)
PEAK_DROPOUT = 0.2


def peak_channel(png):
    """A set's 16-bit peak PNG (`PEAK_ZERO + 100 K`, 0 = invalid) as the network's channel."""
    v = png.astype(np.float32)
    valid = png > 0
    if not valid.any():
        return np.zeros(png.shape, np.float16)
    k = (v - 32768.0) / 100.0
    scene = np.median(k[valid])
    ch = np.clip((k - scene) / PEAK_SCALE_K, *PEAK_CLIP)
    return np.where(valid, ch, 0.0).astype(np.float16)


class Detector(nn.Module):
    def __init__(self, width=1.0, channels=1):
        super().__init__()
        self.channels = channels
        # Channels at strides 2, 4, 8, 16, 32 and of the head; `width` scales them all
        # (1.0 is the shipped model).
        c2, c4, c8, c16, c32, ch = (max(8, int(round(c * width / 8)) * 8) for c in (16, 24, 48, 64, 96, 32))
        self.stem = nn.Sequential(conv_bn(channels, c2, 3, 2), conv_bn(c2, c4, 3, 2))  # stride 4
        self.b4 = DwBlock(c4)
        self.d8 = nn.Sequential(down(c4, c8), DwBlock(c8))  # stride 8
        self.d16 = nn.Sequential(down(c8, c16), DwBlock(c16), DwBlock(c16))  # stride 16
        self.d32 = nn.Sequential(down(c16, c32), DwBlock(c32), DwBlock(c32))  # stride 32: context
        self.l16 = conv_bn(c32, c16, 1)
        self.u16 = DwBlock(c16)
        self.l8 = conv_bn(c16, c8, 1)
        self.u8 = DwBlock(c8)
        self.l4 = conv_bn(c8, c4, 1)
        self.u4 = DwBlock(c4)
        self.head = conv_bn(c4, ch, 3)
        self.out = nn.Conv2d(ch, 5, 1)
        nn.init.constant_(self.out.bias, 0.0)
        with torch.no_grad():
            self.out.bias[0] = -2.19  # prior 0.1, as CenterNet starts its heatmap
            self.out.bias[1:3] = math.log(20.0)

    def standardise(self, x):
        """The integral (channel 0) to mean 0, sd 1 over its valid pixels; a peak channel is
        in kelvin already and passes as it is."""
        x, rest = x[:, 0:1], x[:, 1:]
        valid = (x > 0).float()
        n = valid.sum(dim=(2, 3), keepdim=True).clamp(min=1.0)
        mean = (x * valid).sum(dim=(2, 3), keepdim=True) / n
        var = (((x - mean) * valid) ** 2).sum(dim=(2, 3), keepdim=True) / n
        return torch.cat([(x - mean) / torch.sqrt(var + 1e-4) * valid, rest * valid], dim=1)

    def forward(self, x):
        x = self.standardise(x)
        f4 = self.b4(self.stem(x))
        f8 = self.d8(f4)
        f16 = self.d16(f8)
        f32 = self.d32(f16)
        y = self.u16(self.l16(f32).repeat_interleave(2, 2).repeat_interleave(2, 3) + f16)
        y = self.u8(self.l8(y).repeat_interleave(2, 2).repeat_interleave(2, 3) + f8)
        y = self.u4(self.l4(y).repeat_interleave(2, 2).repeat_interleave(2, 3) + f4)
        r = self.out(self.head(y))
        return r  # raw: logit, log w, log h, dx, dy


class Exported(nn.Module):
    """What ships: confidence as a probability, sizes in pixels."""

    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, x):
        r = self.net(x)
        conf = torch.sigmoid(r[:, 0:1])
        wh = torch.exp(r[:, 1:3].clamp(max=6.0))
        off = torch.sigmoid(r[:, 3:5])
        return torch.cat([conf, wh, off], dim=1)


def load_set(root, min_scene=None, max_scene=None, peak=False):
    """Images as uint8 [H, W], or with `peak` as (uint8 [H, W], float16 peak channel [H, W])."""
    manifest = json.load(open(os.path.join(root, "manifest.json")))
    images, boxes, meta = [], [], []
    for s in manifest["samples"]:
        if min_scene is not None and s["scene"] < min_scene:
            continue
        if max_scene is not None and s["scene"] >= max_scene:
            continue
        img = np.asarray(Image.open(os.path.join(root, s["image"])).convert("L"), dtype=np.uint8)
        if peak:
            if not s.get("peaks"):
                sys.exit(f"{root}: sample {s['image']} has no peak image; rebuild the set with `aos-agent dataset`")
            img = (img, peak_channel(np.asarray(Image.open(os.path.join(root, s["peaks"])), dtype=np.uint16)))
        images.append(img)
        # Persons (class 0), then the distractors the set records (class 1: hard negatives).
        rows = [[b["x"], b["y"], b["w"], b["h"], 0] for b in s["persons"]]
        rows += [[b["x"], b["y"], b["w"], b["h"], 1] for b in s.get("distractors", [])]
        boxes.append(np.array(rows, dtype=np.float32).reshape(-1, 5))
        meta.append(s)
    return images, boxes, meta


def augment(img, bx, rng, crop):
    """Random crop, flips, 90-degree turns and intensity changes (gamma, contrast, blur, noise);
    returns [C, crop, crop]. A peak channel gets the same geometry, a gain (a camera's scale
    known to +-25 %) and some noise, and is dropped (zeroed) at the rate PEAK_DROPOUT."""
    img, pk = img if isinstance(img, tuple) else (img, None)
    h, w = img.shape
    y0 = rng.randint(0, h - crop)
    x0 = rng.randint(0, w - crop)
    im = img[y0 : y0 + crop, x0 : x0 + crop].astype(np.float32) / 255.0
    if pk is not None:
        p = pk[y0 : y0 + crop, x0 : x0 + crop].astype(np.float32)
    b = bx.copy()
    b[:, 0] -= x0
    b[:, 1] -= y0
    cx = b[:, 0] + b[:, 2] / 2
    cy = b[:, 1] + b[:, 3] / 2
    b = b[(cx >= 0) & (cx < crop) & (cy >= 0) & (cy < crop)]
    if rng.random() < 0.5:
        im = im[:, ::-1]
        p = p[:, ::-1] if pk is not None else None
        b[:, 0] = crop - b[:, 0] - b[:, 2]
    if rng.random() < 0.5:
        im = im[::-1, :]
        p = p[::-1, :] if pk is not None else None
        b[:, 1] = crop - b[:, 1] - b[:, 3]
    if rng.random() < 0.5:  # transpose = 90-degree turn with a flip
        im = im.T
        p = p.T if pk is not None else None
        b = b[:, [1, 0, 3, 2, 4]]
    im = np.ascontiguousarray(im)
    valid = im > 0
    if rng.random() < 0.8:
        g = math.exp(rng.uniform(-0.6, 0.6))
        lo, hi = rng.uniform(0.0, 0.15), rng.uniform(0.85, 1.0)
        im = np.clip(lo + (hi - lo) * np.power(im, g), 0, 1)
    if rng.random() < 0.3:
        k = np.array([1, 2, 1], np.float32) / 4
        im = np.apply_along_axis(lambda r: np.convolve(r, k, "same"), 1, im)
        im = np.apply_along_axis(lambda r: np.convolve(r, k, "same"), 0, im)
    if rng.random() < 0.3:
        im = im + np.float32(rng.uniform(0.0, 0.03)) * np.random.default_rng(rng.randint(0, 1 << 30)).standard_normal(im.shape).astype(np.float32)
    im = np.where(valid, np.clip(im, 1.0 / 255, 1.0), 0.0).astype(np.float32)
    if pk is None:
        return im[None], b
    if rng.random() < PEAK_DROPOUT:
        p = np.zeros_like(im)
    else:
        p = p * np.float32(math.exp(rng.uniform(-0.25, 0.25)))
        if rng.random() < 0.3:
            p = p + np.float32(rng.uniform(0.0, 0.05)) * np.random.default_rng(rng.randint(0, 1 << 30)).standard_normal(p.shape).astype(np.float32)
        p = np.where(valid, np.clip(p, *PEAK_CLIP), 0.0).astype(np.float32)
    return np.stack([im, np.ascontiguousarray(p)]), b


def targets(b, size):
    """CenterNet targets: Gaussian heatmap peaks, and size/offset at each centre cell, for the
    persons (class 0); and the cells the distractors (class 1) cover, for their weight."""
    s = size // STRIDE
    heat = np.zeros((s, s), np.float32)
    reg = np.zeros((4, s, s), np.float32)
    mask = np.zeros((s, s), np.float32)
    hard = np.zeros((s, s), np.float32)
    for x, y, w, h, _ in b[b[:, 4] == 1]:
        c0, r0 = max(0, int(x / STRIDE)), max(0, int(y / STRIDE))
        hard[r0 : int((y + h) / STRIDE) + 1, c0 : int((x + w) / STRIDE) + 1] = 1.0
    ys, xs = np.mgrid[0:s, 0:s]
    for x, y, w, h, _ in b[b[:, 4] == 0]:
        cx, cy = (x + w / 2) / STRIDE, (y + h / 2) / STRIDE
        ix, iy = min(int(cx), s - 1), min(int(cy), s - 1)
        sigma = max(0.8, max(w, h) / STRIDE / 5.0)
        g = np.exp(-((xs - ix) ** 2 + (ys - iy) ** 2) / (2 * sigma * sigma))
        heat = np.maximum(heat, g)
        heat[iy, ix] = 1.0
        reg[:, iy, ix] = [math.log(max(w, 1.0)), math.log(max(h, 1.0)), cx - ix, cy - iy]
        mask[iy, ix] = 1.0
    return heat, reg, mask, hard


def focal_loss(logit, heat, neg_weight):
    p = torch.sigmoid(logit).clamp(1e-4, 1 - 1e-4)
    pos = heat.eq(1).float()
    neg = 1 - pos
    pos_loss = torch.log(p) * (1 - p) ** 2 * pos
    neg_loss = torch.log(1 - p) * p**2 * (1 - heat) ** 4 * neg * neg_weight
    n = pos.sum().clamp(min=1.0)
    return -(pos_loss.sum() + neg_loss.sum()) / n


def batch(images, boxes, idx, rng, crop):
    xs, hs, rs, ms, ds = [], [], [], [], []
    for i in idx:
        im, b = augment(images[i], boxes[i], rng, crop)
        heat, reg, mask, hard = targets(b, crop)
        xs.append(im)
        hs.append(heat[None])
        rs.append(reg)
        ms.append(mask[None])
        ds.append(hard[None])
    t = lambda a: torch.from_numpy(np.stack(a))
    return t(xs), t(hs), t(rs), t(ms), t(ds)


def loss_fn(net, x, heat, reg, mask, hard, distractor_weight=1.0):
    """`distractor_weight`: the weight of the heatmap's negative term on the cells of
    distractors (warm rocks, stumps, animals, sunlit patches), which are about half the false
    positives from N = 10 on (`aos-agent eval` says what each lies on); 5 cost AP
    (models/README.md)."""
    r = net(x)
    lh = focal_loss(r[:, 0:1], heat, 1.0 + (distractor_weight - 1.0) * hard)
    n = mask.sum().clamp(min=1.0)
    lwh = (F.l1_loss(r[:, 1:3], reg[:, 0:2], reduction="none") * mask).sum() / n
    loff = (F.l1_loss(torch.sigmoid(r[:, 3:5]), reg[:, 2:4], reduction="none") * mask).sum() / n
    return lh + 0.5 * lwh + loff, (lh.item(), lwh.item(), loff.item())


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train", required=True, help="dataset folder from `aos-agent dataset`")
    ap.add_argument("--val-scenes", type=int, default=80, help="last scenes of the set kept for validation")
    ap.add_argument("--out", required=True)
    ap.add_argument("--minutes", type=float, default=60.0, help="training time budget")
    ap.add_argument("--steps", type=int, help="a fixed number of steps instead of the time budget (to compare runs)")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--crop", type=int, default=256)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument(
        "--init",
        help="start from this checkpoint (.pt) or exported model (.onnx, e.g. the shipped one) instead of random weights",
    )
    ap.add_argument("--width", type=float, default=1.0, help="channel multiplier (1.0: the shipped model)")
    ap.add_argument("--peak", action="store_true", help="a second input channel: the window's peak image (the set's peaks/*.png)")
    ap.add_argument(
        "--distractor-weight",
        type=float,
        default=1.0,
        help="weight of false confidence on the distractors the set records, against 1 elsewhere (hard negatives)",
    )
    a = ap.parse_args()
    warm = 20
    if a.steps is not None and a.steps <= warm:
        sys.exit(f"--steps must be more than the {warm} warm-up steps")
    torch.manual_seed(a.seed)
    torch.set_num_threads(a.threads)
    rng = random.Random(a.seed)
    manifest = json.load(open(os.path.join(a.train, "manifest.json")))
    split = manifest["scenes"] - a.val_scenes
    images, boxes, _ = load_set(a.train, max_scene=split, peak=a.peak)
    vimages, vboxes, _ = load_set(a.train, min_scene=split, peak=a.peak)
    persons = sum(int((b[:, 4] == 0).sum()) for b in boxes)
    distractors = sum(int((b[:, 4] == 1).sum()) for b in boxes)
    print(f"train {len(images)} images ({persons} persons, {distractors} distractors), val {len(vimages)}", flush=True)
    net = Detector(a.width, 2 if a.peak else 1)
    draw = lambda: batch(images, boxes, [rng.randrange(len(images)) for _ in range(a.batch)], rng, a.crop)
    if a.init and a.init.endswith(".onnx"):
        calib = [draw()[0] for _ in range(8)]
        gap = load_onnx(net, a.init, calib)
        print(f"initialised from {a.init} (largest difference to its output {gap:.2e})", flush=True)
    elif a.init:
        net.load_state_dict(torch.load(a.init, weights_only=True))
        print(f"initialised from {a.init}", flush=True)
    print(f"parameters: {sum(p.numel() for p in net.parameters())}", flush=True)
    # From trained weights the warm-up steps run at the schedule's starting rate, not the peak:
    # a first jolt at the full rate would undo much of what the weights know.
    opt = torch.optim.AdamW(net.parameters(), lr=a.lr / 25 if a.init else a.lr, weight_decay=1e-4)
    # Time-budgeted cosine schedule: measure the step time first, then fix the step count.
    t0 = time.time()
    def train_mode():
        net.train()
        if a.init:
            # A further round keeps the BatchNorm statistics of the first: the batch's own
            # would change what the trained network computes at every step.
            for m in net.modules():
                if isinstance(m, nn.BatchNorm2d):
                    m.eval()

    for step in range(warm):
        train_mode()
        loss, _ = loss_fn(net, *draw(), a.distractor_weight)
        opt.zero_grad()
        loss.backward()
        opt.step()
    per_step = (time.time() - t0) / warm
    steps = a.steps if a.steps is not None else max(warm + 1, int(a.minutes * 60 / per_step))
    print(f"{per_step:.2f} s/step -> {steps} steps", flush=True)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=a.lr, total_steps=steps - warm, pct_start=0.05)
    vrng = random.Random(1)
    vb = [batch(vimages, vboxes, list(range(i, min(i + a.batch, len(vimages)))), vrng, a.crop) for i in range(0, min(len(vimages), 256), a.batch)]
    best = None
    if a.init:
        # What the weights start from is the checkpoint to beat.
        net.eval()
        with torch.no_grad():
            best = sum(loss_fn(net, *b, a.distractor_weight)[0].item() for b in vb) / len(vb)
        print(f"val {best:.3f} before training", flush=True)
        torch.save(net.state_dict(), a.out + ".pt")
    for step in range(warm, steps):
        train_mode()
        loss, parts = loss_fn(net, *draw(), a.distractor_weight)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if step % 200 == 0 or step == steps - 1:
            net.eval()
            with torch.no_grad():
                vl = sum(loss_fn(net, *b, a.distractor_weight)[0].item() for b in vb) / len(vb)
            print(f"step {step}/{steps} loss {loss.item():.3f} (heat {parts[0]:.3f} wh {parts[1]:.3f} off {parts[2]:.3f}) val {vl:.3f} [{(time.time() - t0) / 60:.1f} min]", flush=True)
            if best is None or vl < best:
                best = vl
                torch.save(net.state_dict(), a.out + ".pt")
    net.load_state_dict(torch.load(a.out + ".pt", weights_only=True))
    export(net, a.out)


def load_onnx(net, path, calib):
    """Weights of a model this script exported (`Exported`) into `net`, for a further round of
    training; returns the largest difference between the two networks' outputs on `calib`.
    The export folds every BatchNorm into the convolution before it, so each is unfolded
    again: its batch statistics are measured on `calib` (a list of input batches) and its scale
    and shift chosen so that, in evaluation and in training alike, the network computes what the
    file does."""
    import onnx
    from onnx import numpy_helper

    model = onnx.load(path)
    weights = {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}
    nodes = [n for n in model.graph.node if n.op_type == "Conv"]
    bn_after = {}
    for m in net.modules():
        if isinstance(m, nn.Sequential):
            ch = list(m.children())
            bn_after.update({id(c): b for c, b in zip(ch, ch[1:]) if isinstance(c, nn.Conv2d) and isinstance(b, nn.BatchNorm2d)})
    # The graph lists its convolutions in the order they run; so do the hooks.
    order = []
    hooks = [m.register_forward_hook(lambda m, i, o: order.append(m)) for m in net.modules() if isinstance(m, nn.Conv2d)]
    net.eval()
    with torch.no_grad():
        net(calib[0])
    for h in hooks:
        h.remove()
    if len(order) != len(nodes):
        sys.exit(f"{path}: {len(nodes)} convolutions, this architecture has {len(order)} (other --width or --peak?)")
    unfolded = {}  # id(conv) -> (conv, the BatchNorm after it, the file's folded bias)
    with torch.no_grad():
        for conv, node in zip(order, nodes):
            w = torch.from_numpy(weights[node.input[1]].copy())
            if w.shape != conv.weight.shape:
                sys.exit(f"{path}: convolution {node.name} is {tuple(w.shape)}, expected {tuple(conv.weight.shape)}")
            b = torch.from_numpy(weights[node.input[2]].copy()) if len(node.input) > 2 else torch.zeros(w.shape[0])
            conv.weight.copy_(w)
            bn = bn_after.get(id(conv))
            if bn is None:
                conv.bias.copy_(b)
                continue
            # An identity for now, so the statistics below are those of the file's network.
            bn.weight.fill_(1.0)
            bn.bias.copy_(b)
            bn.running_mean.zero_()
            bn.running_var.fill_(1.0 - bn.eps)
            unfolded[id(conv)] = (conv, bn, b)
        stats = {k: [] for k in unfolded}
        hooks = [c.register_forward_hook(lambda m, i, o: stats[id(m)].append(o)) for c, _, _ in unfolded.values()]
        reference = [net(x) for x in calib]
        for h in hooks:
            h.remove()
        for k, (conv, bn, b) in unfolded.items():
            y = torch.cat(stats[k])
            mean, var = y.mean(dim=(0, 2, 3)), y.var(dim=(0, 2, 3), unbiased=False)
            bn.running_mean.copy_(mean)
            bn.running_var.copy_(var)
            bn.weight.copy_(torch.sqrt(var + bn.eps))
            bn.bias.copy_(mean + b)
        gap = max((net(x) - r).abs().max().item() for x, r in zip(calib, reference))
    return gap


def export(net, out):
    net.eval()
    model = Exported(net)
    x = torch.zeros(1, net.channels, 512, 512)
    torch.onnx.export(
        model,
        x,
        out,
        opset_version=17,
        input_names=["image"],
        output_names=["det"],
        dynamic_axes={"image": {2: "height", 3: "width"}, "det": {2: "rows", 3: "cols"}},
        dynamo=False,
    )
    print(f"exported {out} ({os.path.getsize(out)} bytes)", flush=True)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--export-random":
        # `--export-random OUT.onnx [WIDTH]`: a randomly initialised model, to time inference
        # before training.
        export(Detector(float(sys.argv[3]) if len(sys.argv) > 3 else 1.0), sys.argv[2])
    elif len(sys.argv) > 1 and sys.argv[1] == "--export-checkpoint":
        # `--export-checkpoint CKPT.pt OUT.onnx [WIDTH]`: a checkpoint saved during training
        # (its input channels, 1 or 2 with `--peak`, are read from it).
        state = torch.load(sys.argv[2], weights_only=True)
        net = Detector(float(sys.argv[4]) if len(sys.argv) > 4 else 1.0, state["stem.0.0.weight"].shape[1])
        net.load_state_dict(state)
        export(net, sys.argv[3])
    else:
        main()
