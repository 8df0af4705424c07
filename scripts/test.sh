#!/usr/bin/env bash
# Sets up the machine (scripts/setup.sh) and runs every check: ruff, the C unit tests and
# the whole pytest suite (which builds the AVR hex and the native SIL library).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
# One BLAS thread per process: the matrices are small, and two OpenBLAS threads on two
# shared cores made factorisations up to 100x slower here (measured in bench/scaling.py).
export OPENBLAS_NUM_THREADS=1
.venv/bin/python -m pytest -q "$@"
