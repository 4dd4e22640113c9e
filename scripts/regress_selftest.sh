#!/usr/bin/env bash
# The regression gate tests itself on the models `make regress` just trained (README "CI
# regression"), at evaluation cost only:
#   1. A known regression: SegDiff with DTE switched off (`mode=rand`, the paper's own
#      ablation; on package it costs ~45 points) is injected and evaluated on the same
#      trained models. The gate must fail, with a DROP on package / SegDiff.
#   2. An unchanged build: every cell that was not injected (the RAND cells) is re-evaluated
#      from the same models and must be identical to the run it is checked against, episode
#      for episode (`paired: -0 / +0`, `config same`), and must pass.
# Both are checked against the cells of the run that just happened (OUT/regress_cells.csv),
# not the committed reference, so the self-test does not depend on the CPU the reference was
# made on. Usage: scripts/regress_selftest.sh [RUN_DIR] (default results/regress/gate).
set -euo pipefail
cd "$(dirname "$0")/.."
SEGBENCH=${SEGBENCH:-target/release/segbench}
SWEEP=${REGRESS_SWEEP:-configs/sweeps/gate.toml}
JOBS=${REGRESS_JOBS:-2}
RUN=${1:-results/regress/gate}
OUT=${RUN}-selftest
INJECT=${SELFTEST_INJECT:-SegDiff:mode=rand}
MUST_DROP=${SELFTEST_MUST_DROP:-"package-v0 | SegDiff"}
UNCHANGED=${SELFTEST_UNCHANGED:-RAND}

fail() { echo "regress self-test FAILED: $*" >&2; exit 1; }
[ -x "$SEGBENCH" ] || fail "no $SEGBENCH (build it first: make release)"
[ -f "$RUN/regress_cells.csv" ] || fail "no $RUN/regress_cells.csv: run \`make regress\` first"

log=$(mktemp)
trap 'rm -f "$log"' EXIT
set +e
"$SEGBENCH" regress --sweep "$SWEEP" --reference "$RUN/regress_cells.csv" \
  --models-from "$RUN" --out "$OUT" --fresh --jobs "$JOBS" --inject "$INJECT" >"$log" 2>&1
rc=$?
set -e
cat "$log"
echo "--- self-test checks"
[ "$rc" -ne 0 ] || fail "the gate passed a run with $INJECT injected"
grep -q "^| ${MUST_DROP} | .* | DROP |$" "$log" || fail "no DROP on ${MUST_DROP} with $INJECT"
echo "ok: $INJECT fails the gate with a DROP on ${MUST_DROP}"
if grep -q "trained model(s)" "$log"; then
  grep "reused" "$log" | grep -q "reused \([0-9]*\) of \1 trained" || fail "not every model was reused"
fi
grep -q "] train \|^\[[0-9]*/[0-9]*\] train " "$log" && fail "a model was retrained"
n_unchanged=$(grep -c "^| [^|]* | ${UNCHANGED} | " "$log" || true)
[ "$n_unchanged" -gt 0 ] || fail "no ${UNCHANGED} cells in the run"
n_identical=$(grep -c "^| [^|]* | ${UNCHANGED} | .* | paired: -0 / +0 | .* | same | ok |$" "$log" || true)
[ "$n_identical" -eq "$n_unchanged" ] ||
  fail "${UNCHANGED}: $n_identical of $n_unchanged re-evaluated cells identical to the run"
echo "ok: all $n_unchanged ${UNCHANGED} cells re-evaluated from the same models are identical, episode for episode"
echo "regress self-test passed"
