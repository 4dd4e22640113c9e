//! The environment crate's integration tests as one test binary (one release link instead of
//! one per file; see harness/tests/integration/main.rs). Run one group: `cargo test --release
//! -p segbench-envs --test integration -- native_conformance`; the Python bridge's tests need
//! `--features python` and the venv from `bash scripts/setup_python.sh`.

#[allow(dead_code)]
mod common;

mod native_conformance;
#[cfg(feature = "python")]
mod python_envs;
mod tasks_specific;
