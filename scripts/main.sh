#!/usr/bin/env bash
# The main job, as far as the project goes today: the drone-ground wire path end to end.
# A fresh mission key; the agent seals a detection (weak sighting, thumbnail, status, confirming
# re-sample, evidence); the ground opens and decodes every packet, then a copy with a forged and
# a replayed packet to show they are rejected; finally the size of every message kind.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
# shellcheck source=/dev/null
source target/aos-env.sh
cargo build -q --release --locked -p aos-agent -p aos-ground
bin=target/release
out=target/main-job
mkdir -p "$out"
key=$("$bin/aos-agent" keygen)
echo "mission key: $key"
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
{ cat "$out/packets.hex" "$out/hostile.hex"; } | "$bin/aos-ground" inspect --key "$key" > /dev/null
cargo run -q --release --locked -p aos-proto --example wire-sizes
