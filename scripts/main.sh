#!/usr/bin/env bash
# The main job, as far as the project goes today: a whole simulated search mission.
#  1. `aos-agent demo`: a forest over a grid of 30 m cells with persons hidden where the
#     operator's priors say they are likely; a simulated multicopter speaking MAVLink 2 over UDP
#     on 127.0.0.1 and a simulated thermal camera; the real agent plans (potential field),
#     flies, integrates 30 frames per aperture over the terrain, detects with the shipped ONNX
#     model, re-samples weak detections orthogonally and reports. It prints persons found /
#     missed / false alerts, time and distance, and writes a map, every integral and the sealed
#     packets for the ground.
#  2. The ground's side of the link: `aos-ground inspect` opens and decodes those packets.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
# shellcheck source=/dev/null
source target/aos-env.sh
cargo build -q --release --locked -p aos-agent -p aos-ground
bin=target/release
out=target/main-job
rm -rf "$out" && mkdir -p "$out"

echo "== 1. simulated search mission (3 x 3 cells of 30 m, 2 hidden persons, adaptive search)"
"$bin/aos-agent" demo --out "$out/demo" "$@"

echo "== 2. the packets at the ground"
"$bin/aos-ground" inspect --key "$(cat "$out/demo/mission.key")" --input "$out/demo/packets.hex" > "$out/decoded.jsonl"
python3 - "$out/decoded.jsonl" <<'PY'
import collections, json, sys
kinds = collections.Counter()
for line in open(sys.argv[1]):
    kinds[json.loads(line).get("message", {}).get("kind", "rejected")] += 1
print("ground decoded", sum(kinds.values()), "packets:", ", ".join(f"{n} {k}" for k, n in sorted(kinds.items())))
PY
echo "map of the flight: $out/demo/map.png"
