#!/usr/bin/env bash
# Builds the web UI into target/web (served by `aos-ground serve --web target/web`): the wasm32
# crate through wasm-bindgen, the page, and Leaflet from web/vendor (scripts/setup.sh fetches it
# from the npm registry); each file also gzipped, which the server sends to browsers that take it.
set -euo pipefail
cd "$(dirname "$0")/.."
profile=${1:-release}
flag=$([ "$profile" = release ] && echo --release || echo "")
cargo build -q $flag --locked -p aos-web --target wasm32-unknown-unknown
out=target/web
rm -rf "$out" && mkdir -p "$out/leaflet/images"
wasm-bindgen --target web --no-typescript --out-dir "$out" --out-name app \
  "target/wasm32-unknown-unknown/$profile/web.wasm"
cp web/static/index.html "$out/"
cp web/vendor/leaflet/leaflet.js web/vendor/leaflet/leaflet.css "$out/leaflet/"
cp web/vendor/leaflet/images/*.png "$out/leaflet/images/"
find "$out" -type f \( -name '*.js' -o -name '*.css' -o -name '*.html' -o -name '*.wasm' \) -exec gzip -9 -k -f {} \;
echo "web UI in $out: $(du -cb "$out"/app_bg.wasm.gz "$out"/app.js.gz "$out"/leaflet/leaflet.js.gz "$out"/leaflet/leaflet.css.gz "$out"/index.html.gz | tail -1 | cut -f1) bytes compressed"
