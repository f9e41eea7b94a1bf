#!/usr/bin/env bash
# The main job, as far as the project goes today:
#  1. a simulated search flight: a forest scene with hidden persons rendered by the thermal
#     camera simulator along a 30 m line at 35 m, with the drone's GPS/IMU/compass errors;
#  2. airborne optical sectioning: the 30 frames integrated over the terrain with the poses the
#     drone knew (the occlusion-suppressed integral image), then the shipped ONNX person detector
#     on it, each detection geolocated through the DEM and compared with the scene's truth;
#  3. the drone-ground wire path: the agent seals a detection (alert, thumbnail, status,
#     confirming re-sample, evidence), the ground opens and decodes it and rejects a forged and
#     a replayed packet; then the size of every message kind.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
# shellcheck source=/dev/null
source target/aos-env.sh
cargo build -q --release --locked -p aos-agent -p aos-ground
bin=target/release
out=target/main-job
mkdir -p "$out"

echo "== 1. simulated flight"
"$bin/aos-agent" sim example-scene > "$out/scene.toml"
"$bin/aos-agent" sim render --scene "$out/scene.toml" --out "$out/flight"
echo "== 2. integral image over the DEM, person detection"
"$bin/aos-agent" replay --images "$out/flight/images" --poses "$out/flight/poses/poses.json" \
  --camera undistorted --dem "$out/flight/dem.tif" --normalise mean --out "$out/integral" --detect
echo "single frame: $out/flight/images/0015.tiff  integral: $out/integral/integral-30.png"
python3 - "$out" <<'PY'
import json, math, sys
out = sys.argv[1]
persons = [o for o in json.load(open(f"{out}/flight/ground_truth.json"))["objects"] if o["kind"] == "person"]
for d in json.load(open(f"{out}/integral/detections.json")):
    if not d["alert"] or d["world"] is None:
        continue
    x, y, _ = d["world"]
    near = min(persons, key=lambda p: math.hypot(p["position"][0] - x, p["position"][1] - y))
    dist = math.hypot(near["position"][0] - x, near["position"][1] - y)
    print(f"alert {d['confidence']:.0%} at east {x:.1f} m, north {y:.1f} m: nearest person ({near['pose']}) {dist:.1f} m away")
print(f"{len(persons)} persons hidden in the scene")
PY

echo "== 3. wire path"
key=$("$bin/aos-agent" keygen)
"$bin/aos-agent" packets --key "$key" > "$out/packets.hex"
echo "agent sealed $(wc -l < "$out/packets.hex") downlink packets -> $out/packets.hex"
"$bin/aos-ground" inspect --key "$key" --input "$out/packets.hex" > "$out/decoded.jsonl"
echo "ground decoded them -> $out/decoded.jsonl; the first alert:"
head -n1 "$out/decoded.jsonl"
# Tamper with one byte of the first packet and replay the second.
{
  awk 'NR==1 { c = substr($0, 21, 1); print substr($0, 1, 20) (c == "0" ? "1" : "0") substr($0, 22) }' "$out/packets.hex"
  sed -n 2p "$out/packets.hex"
} > "$out/hostile.hex"
cat "$out/packets.hex" "$out/hostile.hex" | "$bin/aos-ground" inspect --key "$key" > /dev/null
cargo run -q --release --locked -p aos-proto --example wire-sizes
