#!/usr/bin/env bash
# Runs the `segbench` Python package's tests (python/tests: Gymnasium's env checker on every
# native task, seeded resets against `segbench collect`, the vector env, bad input) with the
# venv scripts/setup_python.sh made and the package it installed. The CLI comparison uses
# $SEGBENCH_BIN (default target/release/segbench, which `make test` builds); it must exist.
set -euo pipefail
REPO="$(cd "$(dirname "$0")/.." && pwd)"
VENV="${SEGBENCH_VENV:-$REPO/.venv}"
export SEGBENCH_BIN="${SEGBENCH_BIN:-$REPO/target/release/segbench}"
export RAYON_NUM_THREADS="${RAYON_NUM_THREADS:-1}" CANDLE_NUM_THREADS="${CANDLE_NUM_THREADS:-1}"
if [ ! -x "$SEGBENCH_BIN" ]; then
  echo "python_tests: no segbench CLI at $SEGBENCH_BIN; build it (cargo build --release -p segbench) or set SEGBENCH_BIN" >&2
  exit 1
fi
# From the repository root with importlib mode, so `segbench` is the installed package (with
# its compiled extension), never the source folder python/segbench.
cd "$REPO"
exec "$VENV/bin/python" -m pytest -p no:cacheprovider --import-mode=importlib -q python/tests "$@"
