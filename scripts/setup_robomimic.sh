#!/usr/bin/env bash
# Optional: installs robomimic 0.3.0 (the only release on PyPI) and what its train.py imports
# into the project venv, for python/tests/test_robomimic.py (robomimic's own BC training with
# rollouts in a segbench task). torch comes from scripts/setup_torch.sh (the CUDA build, ~4.5 GB;
# README "Python package" has the measured cost).
#
# Versions: robomimic 0.3.0 declares torch and torchvision unpinned, egl_probe (a CMake build,
# used only for off-screen rendering on GPUs) and tensorboard; it is installed with --no-deps
# and only the modules train.py imports are added: gym 0.26 (its EnvGym imports `gym`, not
# gymnasium), torchvision 0.29.2 (accepts torch >= 2.14, so the venv's torch 2.15 stays),
# tensorboardX, imageio, psutil, matplotlib.
# Idempotent: a venv where robomimic, gym and torchvision import is left alone.
set -euo pipefail
REPO="$(cd "$(dirname "$0")/.." && pwd)"
VENV="${SEGBENCH_VENV:-$REPO/.venv}"
DEPS=("gym==0.26.2" "torchvision==0.29.2" "tensorboardX==2.6.5" "imageio==2.38.2" "psutil==7.2.2" "matplotlib==3.11.2")

bash "$REPO/scripts/setup_torch.sh"
if "$VENV/bin/python" -c "import robomimic, gym, torchvision, tensorboardX, imageio, psutil, matplotlib" >/dev/null 2>&1; then
  echo "setup_robomimic: $VENV already has robomimic $("$VENV/bin/python" -c 'import robomimic; print(robomimic.__version__)' 2>/dev/null); nothing to do"
  exit 0
fi
t0=$SECONDS
"$VENV/bin/python" -m pip install --quiet "${DEPS[@]}"
"$VENV/bin/python" -m pip install --quiet --no-deps "robomimic==0.3.0"
"$VENV/bin/python" -c "import robomimic.scripts.train, gym, torchvision" >/dev/null
echo "setup_robomimic: installed robomimic 0.3.0 and ${DEPS[*]} into $VENV ($((SECONDS - t0)) s)"
