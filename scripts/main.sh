#!/usr/bin/env bash
# The main job, as far as the project goes today: a whole simulated search mission reporting to
# the ground server.
#  1. `aos-ground serve`: the ground station (SQLite store, UDP link port, REST API) on
#     127.0.0.1, with an operator account whose password is printed once.
#  2. `aos-agent demo`: a forest over 3 x 3 cells of 30 m with persons hidden where the
#     operator's priors say they are likely; a simulated multicopter speaking MAVLink 2 over UDP
#     and a simulated thermal camera; the real agent plans (potential field), flies, integrates
#     30 frames per aperture over the terrain, detects with the shipped ONNX model, re-samples
#     weak detections orthogonally, and delivers every alert, thumbnail, status and evidence
#     fragment to the ground over the link (outbox, priorities, retransmission, acks).
#  3. The operator's view through the API: what the ground stored.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
# shellcheck source=/dev/null
source target/aos-env.sh
cargo build -q --release --locked -p aos-agent -p aos-ground
bin=target/release
out=target/main-job
rm -rf "$out" && mkdir -p "$out"

echo "== 1. ground server"
key=$("$bin/aos-agent" keygen)
password=$(python3 -c "import secrets; print(secrets.token_urlsafe(12))")
echo "$password" | "$bin/aos-ground" user add --db "$out/ground.db" --name operator --role operator --password-stdin
echo "operator: operator password: $password"
"$bin/aos-ground" serve --db "$out/ground.db" --listen 127.0.0.1:0 --udp 127.0.0.1:0 --key "$key" > "$out/ground.log" 2>&1 &
ground=$!
trap 'kill $ground 2>/dev/null || true' EXIT
for _ in $(seq 1 150); do
  grep -q "^link on udp" "$out/ground.log" && break
  sleep 0.2
done
http=$(sed -n 's/^aos-ground on //p' "$out/ground.log")
udp=$(sed -n 's/^link on udp //p' "$out/ground.log")
[ -n "$http" ] && [ -n "$udp" ] || { cat "$out/ground.log"; echo "the ground server did not start" >&2; exit 1; }
echo "ground on $http, link on udp $udp"

echo "== 2. simulated search mission (3 x 3 cells of 30 m, 2 hidden persons, adaptive search)"
"$bin/aos-agent" demo --out "$out/demo" --ground-udp "$udp" --key "$key" "$@"

echo "== 3. what the ground stored (operator's view through the API)"
python3 - "$http" "$password" <<'PY'
import json, sys, urllib.request
base, password = sys.argv[1], sys.argv[2]
req = urllib.request.Request(f"{base}/api/login", data=json.dumps({"name": "operator", "password": password}).encode(),
                             headers={"Content-Type": "application/json"})
cookie = urllib.request.urlopen(req).headers["Set-Cookie"].split(";")[0]
get = lambda p: json.load(urllib.request.urlopen(urllib.request.Request(base + p, headers={"Cookie": cookie})))
dets = get("/api/detections")
link = get("/api/link")
states = {}
for d in dets:
    states[d["state"]] = states.get(d["state"], 0) + 1
print("detections:", len(dets), ", ".join(f"{n} {s}" for s, n in sorted(states.items())))
for d in dets:
    if d["state"] == "confirmed":
        print(f"  confirmed {d['confidence']:.0%} at east {d['east']:.1f} m, north {d['north']:.1f} m,"
              f" {d['looks']} looks, evidence {'yes' if d['evidence'] else 'no'}")
print("link:", link["accepted"], "packets accepted,", link["duplicates"], "duplicates,",
      link["evidence_bundles"], "evidence bundles;", "packets by kind:", dict(link["packets"]))
PY
echo "map of the flight: $out/demo/map.png"
