//! The harness's integration tests as one test binary. Each integration-test file used to be
//! its own binary, and every one of them linked the whole candle / rapier / pyo3 stack at
//! release optimisation: merging them cuts CI's build by one link per file, and lets the test
//! harness run them two at a time. Run one group: `cargo test --release -p segbench --test
//! integration -- sweep_run`.

#[allow(dead_code)]
mod common;

mod bench_smoke;
mod crash_safety;
mod determinism;
mod fit;
mod fuzz_inputs;
mod keyposes;
mod regress;
mod replay;
mod report;
mod robomimic_table;
mod slurm;
mod sweep_config;
mod sweep_narrow;
mod sweep_run;
mod sweep_table;
