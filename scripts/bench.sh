#!/usr/bin/env bash
# Benchmarks (not part of the tests). `scripts/bench.sh [NAME]`: all of agent's, or one of
# sim | integrate | detect | plan | link (agent), ground (ingest, event fan-out, registration
# enhancement). Installs the OpenCV baseline into .venv first.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
# shellcheck source=/dev/null
source target/aos-env.sh
# The baseline lives in its own venv so it cannot change the ONNX Runtime venv's numpy.
if ! .venv-bench/bin/python -c "import cv2" 2>/dev/null; then
  python3 -m venv .venv-bench
  .venv-bench/bin/pip install -q --disable-pip-version-check "opencv-python-headless==4.12.0.88"
fi
if [ "${1:-}" = ground ]; then
  cargo bench --locked -p aos-ground --bench ground
elif [ $# -gt 0 ]; then
  cargo bench --locked -p aos-agent --bench "$1"
else
  cargo bench --locked -p aos-agent
  cargo bench --locked -p aos-ground --bench ground
fi
