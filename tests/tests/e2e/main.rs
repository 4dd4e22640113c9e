//! The end-to-end tests (collect -> train -> evaluate at CI scale) as one test binary: cargo
//! runs test binaries one after another, so as separate binaries each single-threaded test
//! left one of CI's two cores idle; in one binary the test harness runs two at a time.
//! Run one: `cargo test --release -p segbench-tests --test e2e -- segdiff_lift` (the Python
//! ones need `--features python` and the venv from `bash scripts/setup_python.sh`).
//!
//! libtest starts tests in the order of their names, so the two longest (robosuite Lift,
//! ~450 s on a busy CI core, and native lift_cube, ~175 s) are named to sort first: one
//! thread runs the robosuite test from the start while the other runs everything else. In
//! alphabetical order the robosuite test started last and ran alone for ~230 s (CI log,
//! 2026-12-22: the binary took 567 s for ~900 s of single-thread work).

#[cfg(feature = "python")]
#[path = "robosuite_lift.rs"]
mod a1_robosuite_lift;
#[path = "segdiff_lift.rs"]
mod a2_segdiff_lift;
mod baselines_reach;
#[cfg(feature = "python")]
mod plugin_sweep;
#[cfg(feature = "python")]
mod robomimic_import;
mod segdiff_reach;
