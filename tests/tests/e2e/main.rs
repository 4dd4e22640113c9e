//! The end-to-end tests (collect -> train -> evaluate at CI scale) as one test binary: cargo
//! runs test binaries one after another, so as separate binaries each single-threaded test
//! left one of CI's two cores idle; in one binary the test harness runs two at a time.
//! Run one: `cargo test --release -p segbench-tests --test e2e -- segdiff_lift` (the Python
//! ones need `--features python` and the venv from `bash scripts/setup_python.sh`).

mod baselines_reach;
#[cfg(feature = "python")]
mod plugin_sweep;
#[cfg(feature = "python")]
mod robomimic_import;
#[cfg(feature = "python")]
mod robosuite_lift;
mod segdiff_lift;
mod segdiff_reach;
