#!/usr/bin/env bash
# CUDA check of all 14 models (outputs and gradients against the CPU) and their windows/s at batch 512.
# Unattended, at most 5 minutes: bash bench/gpu_check.sh [extra args for bench/gpu_check.py]
# bench/gpu_bf16.py (make gpu-bf16) then compares bf16 autocast with float32 on the smoke sweep's metrics.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=python3
[ -x .venv/bin/python ] && PY=.venv/bin/python
export PYTHONPATH="$PWD/src${PYTHONPATH:+:$PYTHONPATH}"
# An offline CUDA machine that has torch, numba and scipy but not motorsweep's config stack:
# WHEELS=<folder made by bench/gpu_wheels.sh> installs those wheels into a scratch folder first.
if [ -n "${WHEELS:-}" ]; then
  "$PY" -m pip install -q --no-index --no-deps --target /tmp/motorsweep-gpu-site "$WHEELS"/*.whl
  export PYTHONPATH="$PYTHONPATH:/tmp/motorsweep-gpu-site"
fi
exec timeout 300 "$PY" bench/gpu_check.py "$@"
