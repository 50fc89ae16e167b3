#!/usr/bin/env bash
# Wheels of what bench/gpu_check.sh needs beyond torch, triton, numba, scipy and PyYAML (hydra-core,
# omegaconf and its parser's runtime), for a CUDA machine without network:
#   bash bench/gpu_wheels.sh [DIR]        (default .whl, git-ignored)
# then, with DIR copied to that machine:  WHEELS=DIR bash bench/gpu_check.sh
set -euo pipefail
cd "$(dirname "$0")/.."
DIR="${1:-.whl}"
PY=python3
[ -x .venv/bin/python ] && PY=.venv/bin/python
mkdir -p "$DIR"
"$PY" -m pip download -q --no-deps --only-binary=:all: -d "$DIR" "hydra-core>=1.3.2,<1.4" "omegaconf>=2.3,<2.4"
# antlr4-python3-runtime 4.9.3, omegaconf's parser, is published as a source archive only: build its wheel
"$PY" -m pip wheel -q --no-deps -w "$DIR" "antlr4-python3-runtime==4.9.3"
ls -l "$DIR"
