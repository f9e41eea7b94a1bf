#!/usr/bin/env bash
# The main job: the whole system on this machine (`aos-ground demo`).
#  - the ground station (SQLite store, link, REST API, live events, hillshade tiles, web UI) on
#    http://127.0.0.1:8080 with a demo mission and an operator account whose password it prints;
#  - a simulated drone running the real agent: it plans (potential field), flies a simulated
#    multicopter over MAVLink, integrates 30 thermal frames per aperture over the terrain,
#    detects with the shipped ONNX model, re-samples weak detections, and reports over an
#    SBD-like lossy link (340-byte datagrams, seconds of latency, loss, reordering);
#  - open the map on a phone or laptop (the printed team link, or log in as the operator to
#    paint priors and send commands, which go up the same link and change the plan).
# Arguments go to `aos-ground demo` (see `aos-ground demo --help`). Unless they say otherwise
# it runs at 20x speed and, without a terminal, ends after 240 s (with one, at Ctrl-C).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
# shellcheck source=/dev/null
source target/aos-env.sh
cargo build -q --release --locked -p aos-agent -p aos-ground
scripts/build-web.sh
# The defaults, each only where the arguments do not name it (the demo takes an option once).
given() {
  local a
  for a in "${@:2}"; do
    [ "$a" = "$1" ] || [[ "$a" == "$1="* ]] && return 0
  done
  return 1
}
defaults=()
given --speed "$@" || defaults+=(--speed 20)
[ -t 0 ] || given --duration "$@" || defaults+=(--duration 240)
given --web "$@" || defaults+=(--web target/web)
exec target/release/aos-ground demo "${defaults[@]}" "$@"
