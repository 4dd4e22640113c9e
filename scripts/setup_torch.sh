#!/usr/bin/env bash
# Optional: installs PyTorch into the project venv for the PyTorch reference of the policy
# benchmark (`segbench bench policies`, `make bench`) and for robomimic's training in the Python
# package's tests (scripts/setup_robomimic.sh, which `make python-test` and so CI run; measured
# cold: ~2 min and 5.6 GB of venv).
#
# The default package index only serves the CUDA build of torch for Linux x86_64: a ~540 MB
# wheel plus ~4 GB of CUDA libraries that `import torch` loads at start-up even on a machine
# without a GPU (installing torch alone with --no-deps fails at import). It runs on the CPU
# unchanged, and the benchmark only uses the CPU. Where a CPU-only wheel index is reachable,
# point TORCH_INDEX_URL at it for a ~200 MB install instead.
#
# Idempotent: a venv whose torch already imports is left alone.
# Location: $SEGBENCH_VENV if set, else <repo>/.venv (made by scripts/setup_python.sh).
# TORCH_VERSION overrides the pinned version the reference was measured with.
set -euo pipefail
REPO="$(cd "$(dirname "$0")/.." && pwd)"
VENV="${SEGBENCH_VENV:-$REPO/.venv}"
TORCH_VERSION="${TORCH_VERSION:-2.15.0}"
# Disk the CUDA build needs once installed, with room for pip's download cache.
NEED_GB=8

if [ ! -x "$VENV/bin/python" ]; then
  echo "setup_torch: no venv at $VENV; create it first with 'bash scripts/setup_python.sh'" >&2
  exit 1
fi

if v="$("$VENV/bin/python" -c 'import torch; print(torch.__version__)' 2>/dev/null)"; then
  echo "setup_torch: $VENV already has torch $v; nothing to do"
  exit 0
fi

free_gb=$(( $(df -Pk "$VENV" | awk 'NR==2 {print $4}') / 1024 / 1024 ))
if [ -z "${TORCH_INDEX_URL:-}" ] && [ "$free_gb" -lt "$NEED_GB" ]; then
  echo "setup_torch: $free_gb GB free under $VENV, the CUDA build of torch needs about $NEED_GB GB" >&2
  echo "setup_torch: free some space or set TORCH_INDEX_URL to a CPU-only wheel index" >&2
  exit 1
fi

if [ -n "${TORCH_INDEX_URL:-}" ]; then
  echo "setup_torch: installing torch==$TORCH_VERSION from $TORCH_INDEX_URL into $VENV"
  "$VENV/bin/python" -m pip install --quiet --index-url "$TORCH_INDEX_URL" "torch==$TORCH_VERSION"
else
  echo "setup_torch: installing torch==$TORCH_VERSION (the CUDA build, ~4.5 GB with its libraries) into $VENV"
  "$VENV/bin/python" -m pip install --quiet "torch==$TORCH_VERSION"
fi

if ! v="$("$VENV/bin/python" -c 'import torch; print(torch.__version__)')"; then
  echo "setup_torch: installed, but 'import torch' still fails in $VENV (see above)" >&2
  exit 1
fi
echo "setup_torch: ready: torch $v in $VENV (the benchmark uses it on the CPU only)"
