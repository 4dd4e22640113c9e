# segbench: the commands a user runs. `make demo` is the main job (setup + quick native benchmark),
# `make test` is what CI runs (fmt check, clippy -D warnings, all tests).
SHELL := /bin/bash
CARGO ?= cargo
# One compute thread per process by default (these machines collapse spinning thread pools);
# override with `make demo THREADS=2`.
THREADS ?= 1
export RAYON_NUM_THREADS ?= $(THREADS)
export CANDLE_NUM_THREADS ?= $(THREADS)
# mimalloc v3 returns freed pages to the OS by default; re-faulting them costs ~1.3x in training.
export MIMALLOC_PURGE_DELAY ?= -1
SEGBENCH := target/release/segbench

.PHONY: setup setup-system build release demo quick test fmt-check clippy unit doc bench check-experts clean-results

# setup-system: what compiling needs (Debian packages); setup: also the Python venv the
# tests embed and the headless Chromium the report test drives. Clippy and rustdoc need only
# the first.
setup-system:
	bash scripts/setup_system.sh

setup: setup-system
	bash scripts/setup_python.sh
	bash scripts/setup_browser.sh

build: setup
	$(CARGO) build --workspace --all-targets

release:
	bash scripts/setup_system.sh
	$(CARGO) build --release -p segbench --bin segbench

# Main job: build, then the paper's point: SegDiff with and without DTE on package and
# banana (configs/sweeps/demo.toml, two worker processes), the success table, and one HTML
# page with the tables, plots, traces of a success and a failure per cell and the training
# curves. `make quick` runs the old smoke sweep (reach_target, push_button; SegDiff and DP).
DEMO_JOBS ?= 2
demo: release
	$(SEGBENCH) sweep configs/sweeps/demo.toml --out results/demo --jobs $(DEMO_JOBS)
	$(SEGBENCH) table results/demo
	$(SEGBENCH) report results/demo
	@echo "open results/demo/report.html in a browser (one self-contained file)"

quick: release
	$(SEGBENCH) sweep configs/sweeps/quick.toml --out results/quick
	$(SEGBENCH) table results/quick
	$(SEGBENCH) plot results/quick

fmt-check:
	$(CARGO) fmt --all -- --check

# One profile and one feature set for clippy, tests and docs: release (what `make regress`
# and `make demo` build anyway, and the end-to-end training tests run at full optimisation)
# with the Python bridge on (its tests need the venv `make setup` installs). Clippy and
# rustdoc then share one checked dependency tree, tests and the binary one built tree, and
# build scripts and proc-macros are compiled once for all of them.
TEST_FEATURES ?= --features segbench-tests/python

clippy: setup-system
	$(CARGO) clippy --release --workspace --all-targets $(TEST_FEATURES) -- -D warnings
	# The bridge's feature-off paths (a build without `python` must still be clean).
	$(CARGO) clippy --release -p segbench-envs --all-targets -- -D warnings

# scripts/rust_tests.sh: every crate's tests, the end-to-end binary in a second process beside
# the crates' binaries (cargo runs test binaries one at a time, and that one is the longest).
# segbench-py is left out: it has no Rust tests (its tests are Python's, `make python-test`),
# and building its cdylib here undid the wheel build's: cargo keeps one fingerprint for the
# crate's cdylib whatever its features, so the switch between this build (no `abi3`) and
# maturin's (`abi3`) recompiled it both ways, ~45 s each on the CI machine.
unit: setup
	CARGO="$(CARGO)" TEST_FEATURES="$(TEST_FEATURES)" bash scripts/rust_tests.sh

doc: setup-system
	RUSTDOCFLAGS="-D warnings" $(CARGO) doc --release --workspace --no-deps $(TEST_FEATURES)

test: fmt-check clippy unit doc

check-experts: release
	$(SEGBENCH) tasks --check-experts --seeds 100

# CI regression gate (README "CI regression"): run the gate sweep (cells chosen for power:
# SegDiff and RAND on package and banana, 200 paired episodes each) into a fresh
# results/regress/gate, as REGRESS_JOBS single-threaded worker processes (results do not
# depend on it), and fail when Holm's rule over the exact paired tests finds a cell below the
# committed reference. `make regress-selftest` then checks the gate on the models just
# trained: an injected regression (DTE off) must fail it, and re-evaluated unchanged cells
# must be identical. `make regress-update` regenerates the reference after an intended change
# (e.g. a new SegDiff quick profile); commit results/reference/gate.csv with that change.
REGRESS_SWEEP ?= configs/sweeps/gate.toml
REGRESS_REF ?= results/reference/gate.csv
REGRESS_JOBS ?= 2
.PHONY: regress regress-update regress-selftest regress-explain
# NO_BUILD=1 runs the binary already in target/release (CI: the one `make test` built).
regress: $(if $(NO_BUILD),,release)
	$(SEGBENCH) regress --sweep $(REGRESS_SWEEP) --reference $(REGRESS_REF) --jobs $(REGRESS_JOBS)

regress-selftest: $(if $(NO_BUILD),,release)
	SEGBENCH=$(SEGBENCH) REGRESS_SWEEP=$(REGRESS_SWEEP) REGRESS_JOBS=$(REGRESS_JOBS) bash scripts/regress_selftest.sh

regress-explain: $(if $(NO_BUILD),,release)
	$(SEGBENCH) regress --sweep $(REGRESS_SWEEP) --reference $(REGRESS_REF) --explain

regress-update: release
	$(SEGBENCH) regress --sweep $(REGRESS_SWEEP) --reference $(REGRESS_REF) --jobs $(REGRESS_JOBS) --update

# Benchmarks, not tests (about 10 minutes): env control steps/s (native, and robosuite through
# pyo3, hence the `python` feature), training samples/s and per-control-step latency of SegDiff,
# DP and ACT at quick and paper sizes, against the PyTorch reference when the venv has torch
# (optional, several GB: `bash scripts/setup_torch.sh`). Writes results/reference/bench.{md,json}.
bench: setup
	$(CARGO) build --release -p segbench --bin segbench --features python
	@"$${SEGBENCH_VENV:-.venv}/bin/python" -c "import torch" >/dev/null 2>&1 || echo "make bench: no PyTorch in the venv, so the report will have no segbench/PyTorch ratios; install it with 'bash scripts/setup_torch.sh' (optional, several GB)"
	$(SEGBENCH) bench all --episodes 3 --out-dir results/reference

clean-results:
	rm -rf results/quick

# The `segbench` Python package (python/, README "Python package"): `setup` builds and installs
# its wheel into the venv; `python-test` runs its tests (Gymnasium's env checker on every native
# task, seeded resets against the CLI's `collect`, the vector env, bad input, robomimic's
# train.py with rollouts) against the release CLI, which it builds unless NO_BUILD=1 (CI: the
# binary `make test` built). ROBOMIMIC=0 skips installing torch + robomimic (~4.5 GB, about
# 2.5 min cold) and their tests are then skipped, saying so.
ROBOMIMIC ?= 1
.PHONY: python-test
python-test: setup $(if $(NO_BUILD),,release)
	$(if $(filter 1,$(ROBOMIMIC)),bash scripts/setup_robomimic.sh,@echo "python-test: ROBOMIMIC=$(ROBOMIMIC): robomimic tests will be skipped")
	SEGBENCH_REQUIRE_ROBOMIMIC=$(ROBOMIMIC) bash scripts/python_tests.sh
