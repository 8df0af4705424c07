#!/usr/bin/env bash
# Sets up the machine (scripts/setup.sh) and runs every check: ruff, the C unit tests and
# the whole pytest suite (which builds the AVR hex and the native SIL library).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
.venv/bin/python -m pytest -q "$@"
