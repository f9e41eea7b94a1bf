#!/usr/bin/env bash
# The main job, as far as the project goes today: a whole simulated search mission reporting to
# the ground server.
#  1. `aos-ground serve`: the ground station (SQLite store, UDP link port, REST API, live
#     events) on 127.0.0.1, with an operator account whose password is printed once and the
#     search mission (3 x 3 cells of 30 m) the drone will fly.
#  2. `aos-agent demo`: a forest over 3 x 3 cells of 30 m with persons hidden where the
#     operator's priors say they are likely; a simulated multicopter speaking MAVLink 2 over UDP
#     and a simulated thermal camera; the real agent plans (potential field), flies, integrates
#     30 frames per aperture over the terrain, detects with the shipped ONNX model, re-samples
#     weak detections orthogonally, and delivers every alert, thumbnail, status and evidence
#     fragment to the ground over the link (outbox, priorities, retransmission, acks).
#  3. The operator's view through the API: what the ground stored, the registration-enhanced
#     findings, a read-only share link for the rescue team, and exports for SAR mapping tools.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
# shellcheck source=/dev/null
source target/aos-env.sh
cargo build -q --release --locked -p aos-agent -p aos-ground
scripts/build-web.sh
bin=target/release
out=target/main-job
rm -rf "$out" && mkdir -p "$out"

echo "== 1. ground server"
key=$("$bin/aos-agent" keygen)
password=$(python3 -c "import secrets; print(secrets.token_urlsafe(12))")
echo "$password" | "$bin/aos-ground" user add --db "$out/ground.db" --name operator --role operator --password-stdin
echo "operator: operator password: $password"
"$bin/aos-ground" mission add --db "$out/ground.db" --name "Demo forest" --origin 48.3328,14.3302,300 \
  --grid 3x3 --centred --drone 1 > "$out/mission.json"
"$bin/aos-ground" serve --db "$out/ground.db" --listen "${AOS_LISTEN:-127.0.0.1:0}" --udp 127.0.0.1:0 --key "$key" \
  --web target/web > "$out/ground.log" 2>&1 &
ground=$!
trap 'kill $ground 2>/dev/null || true' EXIT
for _ in $(seq 1 150); do
  grep -q "^link on udp" "$out/ground.log" && break
  sleep 0.2
done
http=$(sed -n 's/^aos-ground on //p' "$out/ground.log")
udp=$(sed -n 's/^link on udp //p' "$out/ground.log")
[ -n "$http" ] && [ -n "$udp" ] || { cat "$out/ground.log"; echo "the ground server did not start" >&2; exit 1; }
echo "ground on $http (map: open it in a browser and log in), link on udp $udp"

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
post = lambda p, body: json.load(urllib.request.urlopen(urllib.request.Request(
    base + p, data=json.dumps(body).encode(), headers={"Cookie": cookie, "Content-Type": "application/json"})))
mission = get("/api/missions")[0]
mid = mission["id"]
dets = get(f"/api/missions/{mid}/detections")
link = get("/api/link")
states = {}
for d in dets:
    states[d["state"]] = states.get(d["state"], 0) + 1
print(f"mission {mid} ({mission['name']}):", len(dets), "detections,", ", ".join(f"{n} {s}" for s, n in sorted(states.items())))
for d in dets:
    if d["state"] == "confirmed":
        one = get(f"/api/missions/{mid}/detections/{d['drone']}/{d['detection']}")
        enh = one.get("enhanced") or {}
        rep = enh.get("report") or {}
        focus = (f", registration enhanced: focus {rep['focus_before']:.3f} -> {rep['focus_after']:.3f}"
                 if "focus_after" in rep else "")
        print(f"  confirmed {d['confidence']:.0%} at {d['lat']:.6f}, {d['lon']:.6f}"
              f" (east {d['east']:.1f} m, north {d['north']:.1f} m), {d['looks']} looks,"
              f" evidence {'yes' if d['evidence'] else 'no'}{focus}")
print("link:", link["accepted"], "packets accepted,", link["duplicates"], "duplicates,",
      link["evidence_bundles"], "evidence bundles;", "packets by kind:", dict(link["packets"]))
share = post(f"/api/missions/{mid}/share", {"hours": 24})
print("team link:", share["url"])
print("exports:", ", ".join(f"{base}/api/missions/{mid}/export.{x}" for x in ("geojson", "kml", "gpx")))
PY
echo "map of the flight: $out/demo/map.png"
if [ -t 0 ]; then
  echo "the ground server stays up for the map at $http; Ctrl-C stops it"
  wait "$ground"
fi
