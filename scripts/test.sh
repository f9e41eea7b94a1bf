#!/usr/bin/env bash
# The whole test suite, as CI runs it: setup, formatting, lints (host and wasm32), the docs
# without warnings (broken links), the web UI's build (wasm32 + wasm-bindgen, for the browser
# test), then every test of the workspace.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
# shellcheck source=/dev/null
source target/aos-env.sh
# lavapipe is installed by setup.sh: the wgpu tests must find an adapter, not skip.
export AOS_REQUIRE_GPU=1
# Chromium is installed by setup.sh and the UI built below: the browser test must run.
export AOS_REQUIRE_BROWSER=1
set -x
cargo fmt --all -- --check
cargo clippy --workspace --all-targets --locked -- -D warnings
cargo clippy -p aos-web --target wasm32-unknown-unknown --locked -- -D warnings
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --locked
scripts/build-web.sh
cargo test --workspace --locked
