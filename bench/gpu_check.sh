#!/usr/bin/env bash
# CUDA check of all 14 models (outputs and gradients against the CPU) and their windows/s at batch 512.
# Unattended, at most 5 minutes: bash bench/gpu_check.sh [extra args for bench/gpu_check.py]
set -euo pipefail
cd "$(dirname "$0")/.."
PY=python3
[ -x .venv/bin/python ] && PY=.venv/bin/python
export PYTHONPATH="$PWD/src${PYTHONPATH:+:$PYTHONPATH}"
exec timeout 300 "$PY" bench/gpu_check.py "$@"
