#!/usr/bin/env bash
# Builds the `segbench` Python package (python/: the native tasks as Gymnasium envs, pyo3 +
# maturin, one abi3 wheel for Python 3.9+) and installs it into the venv, with its build tool,
# runtime dependency and test runner pinned. Called by scripts/setup_python.sh once the venv is
# ready (under its lock); runs alone too. Idempotent: cargo rebuilds only what changed, and the
# wheel is reinstalled only when it differs from the installed one (a stamp in the venv).
# SEGBENCH_SKIP_WHEEL=1 skips it (a venv for the Rust bridge alone).
set -euo pipefail
REPO="$(cd "$(dirname "$0")/.." && pwd)"
VENV="${SEGBENCH_VENV:-$REPO/.venv}"
TOOLS=("maturin==1.16.0" "gymnasium==1.4.0" "pytest==9.2.0")

if [ -n "${SEGBENCH_SKIP_WHEEL:-}" ]; then
  echo "setup_package: SEGBENCH_SKIP_WHEEL is set; not building the segbench package"
  exit 0
fi
if [ ! -x "$VENV/bin/python" ]; then
  echo "setup_package: no venv at $VENV; run 'bash scripts/setup_python.sh' first" >&2
  exit 1
fi

# Installed versions equal to the pins?
if ! "$VENV/bin/python" - "${TOOLS[@]}" >/dev/null 2>&1 <<'PYEOF'
import sys
from importlib.metadata import version
sys.exit(any(version(n) != v for n, v in (p.split("==") for p in sys.argv[1:])))
PYEOF
then
  t0=$SECONDS
  "$VENV/bin/python" -m pip install --quiet "${TOOLS[@]}"
  echo "setup_package: installed ${TOOLS[*]} ($((SECONDS - t0)) s)"
fi

t0=$SECONDS
WHEELS="$REPO/target/wheels"
# Cargo's own job count (CARGO_BUILD_JOBS if set): on a fresh clone this build compiles the
# release dependencies that `make test` then reuses, so it must not run narrower than that.
(cd "$REPO/python" && "$VENV/bin/maturin" build --release --quiet --interpreter "$VENV/bin/python" --out "$WHEELS")
WHEEL="$(ls -t "$WHEELS"/segbench-*-abi3-*.whl | head -n 1)"
built=$((SECONDS - t0))
STAMP="$VENV/.segbench_wheel.sha256"
# The hash of the wheel's members (names and bytes): maturin stamps every build's zip entries
# with the build time, so the file itself differs on each run.
SUM="$("$VENV/bin/python" - "$WHEEL" <<'PYEOF'
import hashlib, sys, zipfile
h = hashlib.sha256()
with zipfile.ZipFile(sys.argv[1]) as z:
    # The package files only: dist-info holds an SBOM with a fresh UUID per build.
    for name in sorted(n for n in z.namelist() if not n.split("/")[0].endswith(".dist-info")):
        h.update(name.encode() + b"\0" + z.read(name))
print(h.hexdigest())
PYEOF
)"
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$SUM" ] && "$VENV/bin/python" -c "import segbench" >/dev/null 2>&1; then
  echo "setup_package: $(basename "$WHEEL") up to date (build check ${built} s)"
  exit 0
fi
"$VENV/bin/python" -m pip install --quiet --no-deps --force-reinstall "$WHEEL"
echo "$SUM" >"$STAMP"
echo "setup_package: installed $(basename "$WHEEL") into $VENV (build ${built} s, total $((SECONDS - t0)) s)"
