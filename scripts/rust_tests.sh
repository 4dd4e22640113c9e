#!/usr/bin/env bash
# Runs the workspace's Rust tests (`make unit`) with the end-to-end binary beside the others.
# cargo runs test binaries one after another, and the end-to-end binary (tests/tests/e2e/,
# ~6 minutes on a CI core, set by the robosuite Lift test) ran last, alone, after the crates'
# own binaries (~2 minutes): here it starts as soon as everything is built, in a second cargo
# process, while the crates' binaries run in the first, so its long test overlaps them.
# Both processes run every test they have (--no-fail-fast); the script fails if either does,
# and says which. The end-to-end lines are prefixed `[e2e]` (they interleave with the rest).
#
# Arguments go to every test binary (libtest's: a name filter, --skip, --test-threads ...),
# e.g. `bash scripts/rust_tests.sh sweep_config` runs only the tests whose names contain it.
#
# Env: CARGO (default cargo); TEST_FEATURES (what the Makefile passes: the features of the
# whole test build, default `--features segbench-tests/python`, or empty for a build without
# the Python bridge); BESIDE_E2E (optional): a shell command run once the crates' binaries
# are done, while the end-to-end binary still runs (CI: the regression gate and its self-test,
# which otherwise waited for the robosuite test's last minutes with one core idle); its lines
# are prefixed `[beside]`, and its failure fails the script like a test's.
set -euo pipefail
REPO="$(cd "$(dirname "$0")/.." && pwd)"
cd "$REPO"
CARGO="${CARGO:-cargo}"
read -r -a FEATURES <<<"${TEST_FEATURES---features segbench-tests/python}"

# The crates' binaries need the same features segbench-tests/python turns on in them (else
# cargo would build segbench and segbench-envs a second time without the bridge).
case "${FEATURES[*]:-}" in
  "--features segbench-tests/python") REST_FEATURES=(--features segbench/python,segbench-envs/python) ;;
  "") REST_FEATURES=() ;;
  *)
    echo "rust_tests: TEST_FEATURES='${FEATURES[*]}' is not one this script splits" \
      "(accepted: '--features segbench-tests/python' or empty); running all binaries in one process"
    "$CARGO" test --release --workspace --exclude segbench-py "${FEATURES[@]}" --no-fail-fast -- "$@"
    if [ -n "${BESIDE_E2E:-}" ]; then bash -c "$BESIDE_E2E"; fi
    exit 0
    ;;
esac

# One build of every test binary first, so the two processes below only run.
"$CARGO" test --release --workspace --exclude segbench-py "${FEATURES[@]}" --no-run

(
  set -o pipefail
  # The same package selection as the build above (`-p segbench-tests` alone would give its
  # units other hashes and compile them again, ~70 s); `--test e2e` picks the one binary.
  "$CARGO" test --release --workspace --exclude segbench-py "${FEATURES[@]}" --test e2e \
    --no-fail-fast -- "$@" 2>&1 | sed -u 's/^/[e2e] /'
) &
e2e_pid=$!

set +e
"$CARGO" test --release --workspace --exclude segbench-py --exclude segbench-tests \
  ${REST_FEATURES[@]+"${REST_FEATURES[@]}"} --no-fail-fast -- "$@"
rest=$?
beside=0
if [ -n "${BESIDE_E2E:-}" ]; then
  echo "rust_tests: crates' tests done (exit $rest); running beside the end-to-end tests: $BESIDE_E2E"
  (set -o pipefail; bash -c "$BESIDE_E2E" 2>&1 | sed -u 's/^/[beside] /')
  beside=$?
fi
wait "$e2e_pid"
e2e=$?
set -e

if [ "$rest" -ne 0 ] || [ "$e2e" -ne 0 ] || [ "$beside" -ne 0 ]; then
  echo "rust_tests: FAILED: crates' tests exit $rest, end-to-end tests exit $e2e, beside-e2e command exit $beside" >&2
  exit 1
fi
echo "rust_tests: all passed (crates' tests and end-to-end tests${BESIDE_E2E:+, and the command beside them})"
