//! Environment throughput: control steps per second of every registered task.
//!
//! Throughput is measured by replaying recorded expert actions, so the number is the cost
//! of `Env::step` alone (physics substeps, observation), not of the expert. The same code
//! times native rapier3d tasks and robosuite tasks through the pyo3 bridge (feature
//! `python`), so the two backends are comparable on one machine. Next to them,
//! [`bench_python_package`] times a native task from Python through the `segbench` package
//! (`python/`, one `gymnasium.make` env and a 25-env `SegbenchVectorEnv`), by running the venv's
//! `python -m segbench.bench`, which replays expert actions the same way.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use segbench_core::Env;
use segbench_envs::registry::{self, Backend};

use crate::cmd::tasks::run_expert;
use crate::error::HarnessError;

/// Environment throughput of one task.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EnvBench {
    /// Task id.
    pub id: String,
    /// `native` or `python`.
    pub backend: String,
    /// Control steps timed.
    pub steps: usize,
    /// Control steps per second on one thread.
    pub steps_per_s: f64,
    /// Mean reset time in milliseconds.
    pub reset_ms: f64,
}

/// The report name of a backend.
pub fn backend_name(backend: Backend) -> &'static str {
    match backend {
        Backend::Native => "native",
        Backend::Python => "python",
    }
}

/// Replays the expert's actions of `episodes` demo seeds and times `step` and `reset`.
pub fn bench_env(env: &mut dyn Env, episodes: u64) -> Result<EnvBench, HarnessError> {
    let mut recorded = Vec::new();
    for seed in 0..episodes {
        recorded.push((seed, run_expert(env, seed)?.actions));
    }
    let mut steps = 0usize;
    let mut step_s = 0.0f64;
    let mut reset_s = 0.0f64;
    for (seed, actions) in &recorded {
        let t0 = Instant::now();
        env.reset(*seed)?;
        reset_s += t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        for a in actions {
            let s = env.step(a)?;
            steps += 1;
            if s.terminated || s.truncated {
                break;
            }
        }
        step_s += t1.elapsed().as_secs_f64();
    }
    Ok(EnvBench {
        id: env.spec().id.clone(),
        backend: String::new(),
        steps,
        steps_per_s: steps as f64 / step_s.max(1e-9),
        reset_ms: reset_s * 1e3 / recorded.len().max(1) as f64,
    })
}

/// The native task timed from Python, and the batch of its vectorised row.
pub const PYTHON_PACKAGE_TASK: &str = "lift_cube-v0";
/// Sub-environments of the vectorised Python row (the evaluation batch, `eval --n-envs`).
pub const PYTHON_PACKAGE_ENVS: usize = 25;

#[derive(serde::Deserialize)]
struct PyRate {
    steps: usize,
    steps_per_s: f64,
    reset_ms: f64,
}

#[derive(serde::Deserialize)]
struct PyBench {
    single: PyRate,
    vector: PyRate,
}

/// Steps/s of `task` from Python through the installed `segbench` package, one env
/// (`gymnasium.make`) and `num_envs` in one `SegbenchVectorEnv`: two rows with backends
/// `python package` and `python package xN (vector)`. The error says why it could not run (no
/// venv, package not installed: `bash scripts/setup_python.sh`).
pub fn bench_python_package(
    python: &Path,
    task: &str,
    episodes: u64,
    num_envs: usize,
) -> Result<Vec<EnvBench>, String> {
    let out = Command::new(python)
        .args(["-m", "segbench.bench", "--task", task])
        .args(["--episodes", &episodes.to_string()])
        .args(["--num-envs", &num_envs.to_string()])
        .output()
        .map_err(|e| format!("cannot run {}: {e}", python.display()))?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let last = err.lines().last().unwrap_or("no output").trim();
        return Err(format!(
            "python package not run ({last}); install it with `bash scripts/setup_python.sh`"
        ));
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let r: PyBench = serde_json::from_str(stdout.trim())
        .map_err(|e| format!("segbench.bench printed no result JSON ({e}): {stdout}"))?;
    let row = |rate: &PyRate, backend: String| EnvBench {
        id: task.to_string(),
        backend,
        steps: rate.steps,
        steps_per_s: rate.steps_per_s,
        reset_ms: rate.reset_ms,
    };
    Ok(vec![
        row(&r.single, "python package".into()),
        row(&r.vector, format!("python package x{num_envs} (vector)")),
    ])
}

/// Benchmarks every task of the given backend (tasks that cannot be built are skipped with
/// their error in the second list).
pub fn bench_envs(backend: Backend, episodes: u64) -> (Vec<EnvBench>, Vec<(String, HarnessError)>) {
    let mut ok = Vec::new();
    let mut failed = Vec::new();
    for t in registry::TASKS.iter().filter(|t| t.backend == backend) {
        let res = (t.make)()
            .map_err(HarnessError::from)
            .and_then(|mut env| bench_env(env.as_mut(), episodes));
        match res {
            Ok(mut b) => {
                b.backend = backend_name(backend).to_string();
                ok.push(b)
            }
            Err(e) => failed.push((t.id.to_string(), e)),
        }
    }
    if backend == Backend::Native {
        let python = super::reference::default_python();
        match bench_python_package(&python, PYTHON_PACKAGE_TASK, episodes, PYTHON_PACKAGE_ENVS) {
            Ok(rows) => ok.extend(rows),
            Err(message) => failed.push((
                format!("{PYTHON_PACKAGE_TASK} (python package)"),
                HarnessError::Invalid {
                    what: "python package bench".into(),
                    value: python.display().to_string(),
                    accepted: message,
                },
            )),
        }
    }
    (ok, failed)
}
