#!/usr/bin/env bash
# Installs what aos-sar needs on a fresh Debian machine, skipping whatever is already there.
# Safe to run again and again. Writes target/aos-env.sh with the environment the project uses.
#
#   scripts/setup.sh            everything (Rust targets, Debian packages, ONNX Runtime, Leaflet)
#
# Environment: AOS_SKIP_APT=1 skips Debian packages (for machines without root).
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)
log() { printf '[setup] %s\n' "$*" >&2; }

# --- Rust: the wasm32 target for the web UI, rustfmt and clippy for the checks.
if ! rustup target list --installed | grep -qx wasm32-unknown-unknown; then
  log "adding rustup target wasm32-unknown-unknown"
  rustup target add wasm32-unknown-unknown
fi
for c in rustfmt clippy; do
  if ! rustup component list --installed | grep -q "^$c"; then
    log "adding rustup component $c"
    rustup component add "$c"
  fi
done

# --- Debian packages: Mesa's lavapipe software Vulkan for the wgpu integration path (tested in
# CI without a GPU); Chromium and its WebDriver for the web UI's browser tests.
APT_PACKAGES=(pkg-config mesa-vulkan-drivers libvulkan1 chromium chromium-driver)
missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ] && [ -z "${AOS_SKIP_APT:-}" ]; then
  log "installing Debian packages: ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

# --- wasm-bindgen's CLI, at exactly the version of the wasm-bindgen crate (Cargo.toml pins it):
# it turns the web UI's wasm into a module the page imports. From crates.io; not --locked, as
# its lock file names a yanked crate.
WASM_BINDGEN_VERSION=0.2.130
if [ "$(wasm-bindgen --version 2>/dev/null)" != "wasm-bindgen $WASM_BINDGEN_VERSION" ]; then
  log "installing wasm-bindgen-cli $WASM_BINDGEN_VERSION (a few minutes, once)"
  cargo install -q wasm-bindgen-cli --version "$WASM_BINDGEN_VERSION"
fi

# --- ONNX Runtime shared library from the PyPI wheel (ort loads it at run time).
ORT_VERSION=1.31.1
venv="$root/.venv"
ort_lib() { ls "$venv"/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so.* 2>/dev/null | head -n1; }
if [ -z "$(ort_lib)" ]; then
  log "installing onnxruntime==$ORT_VERSION into .venv"
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q --disable-pip-version-check "onnxruntime==$ORT_VERSION"
fi
ORT_DYLIB_PATH=$(ort_lib)
# pymavlink: the third-party MAVLink implementation the autopilot interop test talks to.
PYMAVLINK_VERSION=2.4.50
if ! "$venv/bin/python" -c "import pymavlink" 2>/dev/null; then
  log "installing pymavlink==$PYMAVLINK_VERSION into .venv"
  "$venv/bin/pip" install -q --disable-pip-version-check "pymavlink==$PYMAVLINK_VERSION"
fi
[ -n "$ORT_DYLIB_PATH" ] || { echo "setup: onnxruntime wheel has no libonnxruntime.so" >&2; exit 1; }

# --- Leaflet from the npm registry, bundled by the ground server (no CDN).
LEAFLET_VERSION=1.9.4
vendor="$root/web/vendor/leaflet"
if [ ! -f "$vendor/leaflet.js" ] || [ "$(cat "$vendor/VERSION" 2>/dev/null)" != "$LEAFLET_VERSION" ]; then
  log "fetching leaflet@$LEAFLET_VERSION from the npm registry"
  tmp=$(mktemp -d)
  (cd "$tmp" && npm pack --silent "leaflet@$LEAFLET_VERSION" >/dev/null && tar xzf leaflet-*.tgz)
  rm -rf "$vendor" && mkdir -p "$vendor"
  cp -r "$tmp/package/dist/." "$vendor/"
  echo "$LEAFLET_VERSION" > "$vendor/VERSION"
  rm -rf "$tmp"
fi

mkdir -p target
cat > target/aos-env.sh <<ENV
# Written by scripts/setup.sh
export ORT_DYLIB_PATH="$ORT_DYLIB_PATH"
export AOS_LEAFLET_DIR="$vendor"
export AOS_PYTHON="$venv/bin/python"
export XDG_RUNTIME_DIR="\${XDG_RUNTIME_DIR:-/tmp}"
ENV
log "ready (ORT_DYLIB_PATH=$ORT_DYLIB_PATH)"
