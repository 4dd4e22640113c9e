#!/usr/bin/env bash
# Creates the Python virtual environment the `python` feature of segbench-envs embeds:
# pinned mujoco and robosuite (robosuite 1.5.2 breaks with mujoco >= 3.10, see DESIGN.md) from PyPI,
# plus h5py, which segbench_py.robomimic_export (robomimic-style test datasets) writes with.
# Then scripts/setup_package.sh builds and installs the `segbench` Python package (python/) into
# it (under this script's lock).
# Idempotent: when the venv already imports the pinned versions, nothing is installed.
# Location: $SEGBENCH_VENV if set, else <repo>/.venv (the Rust bridge looks in the same places).
# The venv is built from the same `python3` the Rust build links against (PYO3_PYTHON if set),
# because the embedded interpreter loads the venv's compiled extensions (numpy, mujoco).
set -euo pipefail
REPO="$(cd "$(dirname "$0")/.." && pwd)"
VENV="${SEGBENCH_VENV:-$REPO/.venv}"
PY_BASE="${PYO3_PYTHON:-python3}"
MUJOCO_VERSION="3.9.0"
ROBOSUITE_VERSION="1.5.2"
H5PY_VERSION="3.16.0"
# Versions the adapter was written and measured against; numpy < 2.3 keeps numba (robosuite's
# dependency) importable.
PKGS=("mujoco==$MUJOCO_VERSION" "robosuite==$ROBOSUITE_VERSION" "numpy>=1.26,<2.3" "h5py==$H5PY_VERSION")

# One install at a time per venv (two `make` targets, or two checkouts sharing
# $SEGBENCH_VENV): a second run waits here for the first, then finds the venv ready.
mkdir -p "$(dirname "$VENV")"
exec 9>"$VENV.lock"
flock 9

# The check imports what the bridge imports and compares the pinned versions.
check_sim() {
  "$VENV/bin/python" - "$MUJOCO_VERSION" "$ROBOSUITE_VERSION" <<'EOF' >/dev/null 2>&1
import sys
import mujoco, robosuite, numpy
ok = mujoco.__version__ == sys.argv[1] and robosuite.__version__ == sys.argv[2]
sys.exit(0 if ok else 1)
EOF
}
check() {
  check_sim && "$VENV/bin/python" -c "import sys, h5py; sys.exit(h5py.__version__ != '$H5PY_VERSION')" >/dev/null 2>&1
}

if [ -x "$VENV/bin/python" ] && check; then
  echo "setup_python: $VENV already has mujoco==$MUJOCO_VERSION robosuite==$ROBOSUITE_VERSION h5py==$H5PY_VERSION"
  exec bash "$REPO/scripts/setup_package.sh"
fi

# A venv with the right simulator that only lacks h5py (made before h5py was added): add it.
if [ -x "$VENV/bin/python" ] && check_sim; then
  echo "setup_python: adding h5py==$H5PY_VERSION to $VENV"
  "$VENV/bin/python" -m pip install --quiet "h5py==$H5PY_VERSION"
  if check; then
    exec bash "$REPO/scripts/setup_package.sh"
  fi
fi

if ! command -v "$PY_BASE" >/dev/null 2>&1; then
  echo "setup_python: '$PY_BASE' not found; install Python 3.9-3.12 with its venv module" >&2
  exit 1
fi

if [ -x "$VENV/bin/python" ]; then
  # An existing venv with other versions: installing an older mujoco over a newer one leaves
  # mujoco's split packages at the newer version, so start from a fresh venv instead.
  echo "setup_python: $VENV exists but lacks the pinned versions; recreating it"
  rm -rf "$VENV"
fi

echo "setup_python: creating $VENV with $("$PY_BASE" --version 2>&1) ($(command -v "$PY_BASE"))"
"$PY_BASE" -m venv "$VENV"
echo "setup_python: installing ${PKGS[*]}"
"$VENV/bin/python" -m pip install --quiet --upgrade pip
"$VENV/bin/python" -m pip install --quiet "${PKGS[@]}"

if ! check; then
  echo "setup_python: installed, but importing mujoco/robosuite from $VENV still fails:" >&2
  "$VENV/bin/python" -c "import mujoco, robosuite; print(mujoco.__version__, robosuite.__version__)" >&2 || true
  exit 1
fi
echo "setup_python: ready: $VENV ($("$VENV/bin/python" -c 'import mujoco, robosuite, numpy; print("mujoco", mujoco.__version__, "robosuite", robosuite.__version__, "numpy", numpy.__version__)' 2>/dev/null))"
exec bash "$REPO/scripts/setup_package.sh"
