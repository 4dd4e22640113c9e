//! `segbench._native`: the Rust half of the `segbench` Python package (pyo3, built by maturin
//! with the stable ABI so one wheel serves Python 3.9+).
//!
//! It exposes the native rapier3d tasks (`Env`), N of them stepped in one call (`VecEnv`),
//! their scripted experts (`Expert`), `segbench collect` (`collect`) and the dataset reader
//! (`read_dataset`), under their Python names. The Gymnasium classes, spaces and numpy views are
//! the pure-Python half (`python/segbench/`), so this layer stays a thin, typed boundary:
//! observations and actions cross as little-endian float32 `bytes` (no numpy C API, which the
//! stable ABI cannot use before 3.11), every misuse the Rust side detects is a `ValueError`
//! carrying the Rust message, other failures are `RuntimeError`/`OSError`, and a panic inside
//! any entry point is caught and raised as `RuntimeError` instead of unwinding into CPython.
//! The environment is the same `segbench_envs::registry::make` object `segbench collect`
//! steps, so a seeded reset gives the same bits on both sides.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;
use std::sync::{Mutex, MutexGuard};

use pyo3::exceptions::{PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use segbench::HarnessError;
use segbench_core::{Action, Env, EnvError, Expert, Observation, ACTION_DIM};
use segbench_data::{DataError, Dataset};
use segbench_envs::registry::{self, Backend};

/// Runs `f`, turning a Rust panic into a `RuntimeError` naming the entry point. pyo3 would
/// raise its `PanicException`, which derives from `BaseException` and so escapes the
/// `except Exception` a Python caller writes.
fn guard<T>(what: &str, f: impl FnOnce() -> PyResult<T>) -> PyResult<T> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(r) => r,
        Err(payload) => {
            let msg = payload
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic payload".into());
            Err(PyRuntimeError::new_err(format!(
                "segbench: internal error (Rust panic) in {what}: {msg}"
            )))
        }
    }
}

/// Every `EnvError` is the caller's misuse or bad input except a backend (physics) failure.
fn env_err(e: EnvError) -> PyErr {
    match e {
        EnvError::Backend { .. } => PyRuntimeError::new_err(e.to_string()),
        _ => PyValueError::new_err(e.to_string()),
    }
}

fn harness_err(e: HarnessError) -> PyErr {
    match e {
        HarnessError::Io { .. } => PyOSError::new_err(e.to_string()),
        HarnessError::Env(e) => env_err(e),
        HarnessError::Invalid { .. } => PyValueError::new_err(e.to_string()),
        HarnessError::Data(e) => data_err(e),
        _ => PyRuntimeError::new_err(e.to_string()),
    }
}

/// File-system failures are `OSError`; a file that is not a valid dataset is a `ValueError`.
fn data_err(e: DataError) -> PyErr {
    match e {
        DataError::Io { .. } => PyOSError::new_err(e.to_string()),
        _ => PyValueError::new_err(e.to_string()),
    }
}

/// Locks `m`; a mutex poisoned by a panic caught in [`guard`] is an error, not a second panic.
fn lock<'a, T>(m: &'a Mutex<T>, what: &str) -> PyResult<MutexGuard<'a, T>> {
    m.lock().map_err(|_| {
        PyRuntimeError::new_err(format!(
            "segbench: the {what} is unusable after an earlier internal error; create a new one"
        ))
    })
}

fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

fn f64_bytes(values: &[f64]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// Decodes little-endian float32 `bytes` of the given numpy `shape` into rows of `width`,
/// checking the shape first so `(2, 4)` is not read as one 8-d action.
fn decode_rows(data: &[u8], shape: &[usize], rows: Option<usize>) -> PyResult<Vec<Action>> {
    let want: Vec<usize> = match rows {
        None => vec![ACTION_DIM],
        Some(n) => vec![n, ACTION_DIM],
    };
    if shape != want.as_slice() {
        let fmt = |s: &[usize]| {
            let inner: Vec<String> = s.iter().map(|d| d.to_string()).collect();
            if s.len() == 1 {
                format!("({},)", inner[0])
            } else {
                format!("({})", inner.join(", "))
            }
        };
        return Err(PyValueError::new_err(format!(
            "action has shape {}, expected {} (absolute [x, y, z, qx, qy, qz, qw, gripper]{})",
            fmt(shape),
            fmt(&want),
            if rows.is_some() { " per env" } else { "" }
        )));
    }
    let n: usize = want.iter().product();
    if data.len() != 4 * n {
        return Err(PyValueError::new_err(format!(
            "action buffer has {} bytes, expected {} (float32 of shape {want:?})",
            data.len(),
            4 * n
        )));
    }
    let values: Vec<f32> = data
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    values
        .chunks_exact(ACTION_DIM)
        .map(|row| {
            let a = Action::from_slice(row).map_err(env_err)?;
            a.check_finite().map_err(env_err)?;
            Ok(a)
        })
        .collect()
}

/// The native task ids, in registry order (robosuite tasks need the CLI's embedded Python).
#[pyfunction]
fn task_ids() -> Vec<&'static str> {
    registry::TASKS
        .iter()
        .filter(|t| t.backend == Backend::Native)
        .map(|t| t.id)
        .collect()
}

/// Builds a native task; a robosuite or plug-in id, or an unknown one, is a `ValueError`
/// listing the native ids.
fn make_native(id: &str) -> PyResult<Box<dyn Env>> {
    let known = || task_ids().join(", ");
    if segbench_envs::python::is_plugin_id(id) {
        return Err(PyValueError::new_err(format!(
            "unknown native task `{id}`: Python plug-ins run from Python directly (known: {})",
            known()
        )));
    }
    let entry = registry::lookup(id)
        .map_err(|_| PyValueError::new_err(format!("unknown task `{id}` (known: {})", known())))?;
    if entry.backend != Backend::Native {
        return Err(PyValueError::new_err(format!(
            "task `{}` runs on robosuite through the segbench CLI (cargo feature `python`), not in \
             this package (native tasks: {})",
            entry.id,
            known()
        )));
    }
    (entry.make)().map_err(env_err)
}

/// `(id, [(field, size), ...], max_steps, control_hz)`: a spec as Python reads it.
type SpecTuple = (String, Vec<(String, usize)>, usize, f32);

fn spec_tuple(env: &dyn Env) -> SpecTuple {
    let s = env.spec();
    let fields = s
        .obs_layout
        .fields
        .iter()
        .map(|f| (f.name.clone(), f.len))
        .collect();
    (s.id.clone(), fields, s.max_steps, s.control_hz)
}

/// One native task environment.
#[pyclass(module = "segbench._native", name = "Env")]
struct PyEnv {
    env: Mutex<Box<dyn Env>>,
}

#[pymethods]
impl PyEnv {
    #[new]
    fn new(id: &str) -> PyResult<Self> {
        guard("Env()", || {
            Ok(PyEnv {
                env: Mutex::new(make_native(id)?),
            })
        })
    }

    /// `(id, [(field, size), ...], max_steps, control_hz)`.
    fn spec(&self) -> PyResult<SpecTuple> {
        guard("Env.spec", || {
            Ok(spec_tuple(lock(&self.env, "env")?.as_ref()))
        })
    }

    /// Resets with `seed` and returns the observation as float32 bytes.
    fn reset<'py>(&self, py: Python<'py>, seed: u64) -> PyResult<Bound<'py, PyBytes>> {
        guard("Env.reset", || {
            let obs = py.detach(|| -> PyResult<Observation> {
                lock(&self.env, "env")?.reset(seed).map_err(env_err)
            })?;
            Ok(PyBytes::new(py, &f32_bytes(&obs.state)))
        })
    }

    /// One step with an action given as float32 bytes and its numpy shape; returns
    /// `(obs bytes, reward, terminated, truncated, success)`.
    fn step<'py>(
        &self,
        py: Python<'py>,
        action: &[u8],
        shape: Vec<usize>,
    ) -> PyResult<(Bound<'py, PyBytes>, f32, bool, bool, bool)> {
        guard("Env.step", || {
            let a = decode_rows(action, &shape, None)?[0];
            let s = py.detach(|| lock(&self.env, "env")?.step(&a).map_err(env_err))?;
            Ok((
                PyBytes::new(py, &f32_bytes(&s.obs.state)),
                s.reward,
                s.terminated,
                s.truncated,
                s.success,
            ))
        })
    }

    /// Whether reaching success ends the episode (default true; `segbench collect` turns it
    /// off so demos run to the expert's last keypose).
    fn set_terminate_on_success(&self, terminate: bool) -> PyResult<bool> {
        guard("Env.set_terminate_on_success", || {
            Ok(lock(&self.env, "env")?.set_terminate_on_success(terminate))
        })
    }

    /// The scripted expert of the episode just reset (it plans from the reset state).
    fn expert(&self) -> PyResult<PyExpert> {
        guard("Env.expert", || {
            let env = lock(&self.env, "env")?;
            let dim = env.spec().obs_layout.dim();
            match env.expert() {
                Some(e) => Ok(PyExpert {
                    expert: Mutex::new(e),
                    dim,
                }),
                None => Err(PyValueError::new_err(format!(
                    "no expert for task `{}`: call reset(seed) first",
                    env.spec().id
                ))),
            }
        })
    }

    /// The simulator state (float32 bytes), as `segbench collect` stores it in `states`.
    fn sim_state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        guard("Env.sim_state", || {
            Ok(PyBytes::new(
                py,
                &f32_bytes(&lock(&self.env, "env")?.sim_state()),
            ))
        })
    }

    /// The env's `env_args` as JSON (what a dataset records).
    fn env_args(&self) -> PyResult<String> {
        guard("Env.env_args", || {
            Ok(lock(&self.env, "env")?.env_args().to_string())
        })
    }
}

/// A task's scripted expert for one episode.
#[pyclass(module = "segbench._native", name = "Expert")]
struct PyExpert {
    expert: Mutex<Box<dyn Expert>>,
    dim: usize,
}

#[pymethods]
impl PyExpert {
    /// The next action (8 floats) for the observation given as float32 bytes.
    fn act(&self, obs: &[u8]) -> PyResult<Vec<f32>> {
        guard("Expert.act", || {
            if obs.len() != 4 * self.dim {
                return Err(PyValueError::new_err(format!(
                    "observation has {} float32 values, the task's layout has {}",
                    obs.len() / 4,
                    self.dim
                )));
            }
            let state = obs
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            let a = lock(&self.expert, "expert")?
                .act(&Observation::new(state))
                .map_err(env_err)?;
            Ok(a.0.to_vec())
        })
    }

    /// The keyposes planned so far (8 floats each), in execution order.
    fn planned_keyposes(&self) -> PyResult<Vec<Vec<f32>>> {
        guard("Expert.planned_keyposes", || {
            Ok(lock(&self.expert, "expert")?
                .planned_keyposes()
                .iter()
                .map(|a| a.0.to_vec())
                .collect())
        })
    }

    /// True once the whole plan (with its final dwell) has been executed.
    fn is_done(&self) -> PyResult<bool> {
        guard("Expert.is_done", || {
            Ok(lock(&self.expert, "expert")?.is_done())
        })
    }
}

/// N environments of one task stepped in lockstep, with Gymnasium's next-step autoreset.
struct VecCore {
    envs: Vec<Box<dyn Env>>,
    /// The seed of each sub-environment's current episode.
    seeds: Vec<u64>,
    /// Sub-environments whose episode ended on the previous step.
    ended: Vec<bool>,
    reset_done: bool,
    dim: usize,
}

/// What one lockstep step returns, flat over the sub-environments.
struct VecStep {
    obs: Vec<f32>,
    rewards: Vec<f32>,
    terminated: Vec<u8>,
    truncated: Vec<u8>,
    success: Vec<u8>,
    autoreset: Vec<u8>,
}

impl VecCore {
    fn reset(&mut self, seeds: &[u64]) -> Result<Vec<f32>, PyErr> {
        if seeds.len() != self.envs.len() {
            return Err(PyValueError::new_err(format!(
                "{} seeds for {} environments",
                seeds.len(),
                self.envs.len()
            )));
        }
        let mut obs = Vec::with_capacity(self.envs.len() * self.dim);
        self.reset_done = false;
        for (env, &seed) in self.envs.iter_mut().zip(seeds) {
            obs.extend(env.reset(seed).map_err(env_err)?.state);
        }
        self.seeds = seeds.to_vec();
        self.ended = vec![false; self.envs.len()];
        self.reset_done = true;
        Ok(obs)
    }

    /// Steps every running sub-environment; one whose episode ended on the previous step is
    /// reset instead (its action ignored), with seed `previous + N` so sub-env i's k-th
    /// episode has seed `s_i + k N` and no two episodes of the batch share a seed.
    fn step(&mut self, actions: &[Action]) -> Result<VecStep, PyErr> {
        if !self.reset_done {
            return Err(env_err(EnvError::NotReset));
        }
        let n = self.envs.len();
        if actions.len() != n {
            return Err(PyValueError::new_err(format!(
                "{} actions for {n} environments",
                actions.len()
            )));
        }
        let mut out = VecStep {
            obs: Vec::with_capacity(n * self.dim),
            rewards: vec![0.0; n],
            terminated: vec![0; n],
            truncated: vec![0; n],
            success: vec![0; n],
            autoreset: vec![0; n],
        };
        for (i, action) in actions.iter().enumerate() {
            if self.ended[i] {
                let seed = self.seeds[i].checked_add(n as u64).ok_or_else(|| {
                    PyValueError::new_err(format!(
                        "environment {i}: next episode seed {} + {n} overflows u64",
                        self.seeds[i]
                    ))
                })?;
                out.obs
                    .extend(self.envs[i].reset(seed).map_err(env_err)?.state);
                self.seeds[i] = seed;
                self.ended[i] = false;
                out.autoreset[i] = 1;
                continue;
            }
            let s = self.envs[i].step(action).map_err(env_err)?;
            out.obs.extend(s.obs.state);
            out.rewards[i] = s.reward;
            out.terminated[i] = u8::from(s.terminated);
            out.truncated[i] = u8::from(s.truncated);
            out.success[i] = u8::from(s.success);
            self.ended[i] = s.terminated || s.truncated;
        }
        Ok(out)
    }
}

/// N native environments of one task, stepped in one call.
#[pyclass(module = "segbench._native", name = "VecEnv")]
struct PyVecEnv {
    core: Mutex<VecCore>,
    num_envs: usize,
}

#[pymethods]
impl PyVecEnv {
    #[new]
    fn new(id: &str, num_envs: usize) -> PyResult<Self> {
        guard("VecEnv()", || {
            if !(1..=4096).contains(&num_envs) {
                return Err(PyValueError::new_err(format!(
                    "invalid num_envs: {num_envs} (accepted: an integer in 1 ..= 4096)"
                )));
            }
            let envs = (0..num_envs)
                .map(|_| make_native(id))
                .collect::<PyResult<Vec<_>>>()?;
            let dim = envs[0].spec().obs_layout.dim();
            Ok(PyVecEnv {
                core: Mutex::new(VecCore {
                    envs,
                    seeds: vec![0; num_envs],
                    ended: vec![false; num_envs],
                    reset_done: false,
                    dim,
                }),
                num_envs,
            })
        })
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.num_envs
    }

    /// The spec of the (identical) sub-environments, as `Env.spec`.
    fn spec(&self) -> PyResult<SpecTuple> {
        guard("VecEnv.spec", || {
            Ok(spec_tuple(lock(&self.core, "vector env")?.envs[0].as_ref()))
        })
    }

    /// Resets sub-env i with `seeds[i]`; returns the `(N, dim)` observations as bytes.
    fn reset<'py>(&self, py: Python<'py>, seeds: Vec<u64>) -> PyResult<Bound<'py, PyBytes>> {
        guard("VecEnv.reset", || {
            let obs = py.detach(|| lock(&self.core, "vector env")?.reset(&seeds))?;
            Ok(PyBytes::new(py, &f32_bytes(&obs)))
        })
    }

    /// One lockstep step with `(N, 8)` float32 actions; returns bytes of the observations
    /// (float32), rewards (float32), terminated, truncated, success and autoreset (uint8).
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &self,
        py: Python<'py>,
        actions: &[u8],
        shape: Vec<usize>,
    ) -> PyResult<(
        Bound<'py, PyBytes>,
        Bound<'py, PyBytes>,
        Bound<'py, PyBytes>,
        Bound<'py, PyBytes>,
        Bound<'py, PyBytes>,
        Bound<'py, PyBytes>,
    )> {
        guard("VecEnv.step", || {
            // Every action is checked before any env moves, so a bad row leaves the batch as
            // it was.
            let acts = decode_rows(actions, &shape, Some(self.num_envs))?;
            let s = py.detach(|| lock(&self.core, "vector env")?.step(&acts))?;
            Ok((
                PyBytes::new(py, &f32_bytes(&s.obs)),
                PyBytes::new(py, &f32_bytes(&s.rewards)),
                PyBytes::new(py, &s.terminated),
                PyBytes::new(py, &s.truncated),
                PyBytes::new(py, &s.success),
                PyBytes::new(py, &s.autoreset),
            ))
        })
    }

    /// The seed of each sub-environment's current episode.
    fn seeds(&self) -> PyResult<Vec<u64>> {
        guard("VecEnv.seeds", || {
            Ok(lock(&self.core, "vector env")?.seeds.clone())
        })
    }
}

/// `segbench collect`: `episodes` successful expert demos of `task` into the HDF5 file `out`
/// (demo i from env seed i, failures skipped); returns the report as a dict.
#[pyfunction]
fn collect<'py>(
    py: Python<'py>,
    task: &str,
    episodes: usize,
    out: PathBuf,
) -> PyResult<Bound<'py, PyDict>> {
    guard("collect", || {
        make_native(task)?;
        let r = py
            .detach(|| segbench::cmd::collect::collect(task, episodes, &out, false))
            .map_err(harness_err)?;
        let d = PyDict::new(py);
        d.set_item("task", r.task)?;
        d.set_item("kept", r.kept)?;
        d.set_item("attempts", r.attempts)?;
        d.set_item("seeds", r.seeds)?;
        d.set_item("path", out)?;
        Ok(d)
    })
}

/// Reads a robomimic-layout HDF5 file (segbench's own, or a foreign one whose layout is
/// inferred) into plain Python values; `segbench.read_dataset` wraps them in numpy arrays.
#[pyfunction]
fn read_dataset<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyDict>> {
    guard("read_dataset", || {
        let ds = py.detach(|| Dataset::open(&path)).map_err(data_err)?;
        let d = PyDict::new(py);
        d.set_item("path", ds.path.clone())?;
        d.set_item("env_args", ds.env_args.to_string())?;
        let layout: Vec<(String, usize, usize)> = ds
            .layout
            .fields
            .iter()
            .map(|f| (f.name.clone(), f.start, f.len))
            .collect();
        d.set_item("layout", layout)?;
        d.set_item("layout_inferred", ds.layout_inferred)?;
        d.set_item("masks", ds.masks.clone())?;
        d.set_item("skipped_obs_keys", ds.skipped_obs_keys.clone())?;
        let mut demos = Vec::with_capacity(ds.demos.len());
        for (name, demo) in ds.demo_names.iter().zip(&ds.demos) {
            let e = PyDict::new(py);
            e.set_item("name", name)?;
            e.set_item("len", demo.len())?;
            let flat = |rows: &[Observation]| -> Vec<f32> {
                rows.iter().flat_map(|o| o.state.iter().copied()).collect()
            };
            e.set_item("obs", PyBytes::new(py, &f32_bytes(&flat(&demo.obs))))?;
            e.set_item(
                "next_obs",
                PyBytes::new(py, &f32_bytes(&flat(&demo.next_obs))),
            )?;
            let actions: Vec<f32> = demo.actions.iter().flat_map(|a| a.0).collect();
            e.set_item("actions", PyBytes::new(py, &f32_bytes(&actions)))?;
            e.set_item("rewards", PyBytes::new(py, &f32_bytes(&demo.rewards)))?;
            let dones: Vec<u8> = demo.dones.iter().map(|&b| u8::from(b)).collect();
            e.set_item("dones", PyBytes::new(py, &dones))?;
            let states: Vec<f64> = demo.states.iter().flatten().copied().collect();
            e.set_item("states", PyBytes::new(py, &f64_bytes(&states)))?;
            e.set_item("state_dim", demo.state_dim())?;
            e.set_item("model_file", demo.model_file.clone())?;
            demos.push(e);
        }
        d.set_item("demos", demos)?;
        Ok(d)
    })
}

/// Panics on purpose, so the tests can check that a panic reaches Python as a
/// `RuntimeError` through [`guard`] (no other input makes segbench panic).
#[pyfunction]
fn _panic_for_test(message: &str) -> PyResult<()> {
    guard("_panic_for_test", || panic!("{message}"))
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(task_ids, m)?)?;
    m.add_function(wrap_pyfunction!(collect, m)?)?;
    m.add_function(wrap_pyfunction!(read_dataset, m)?)?;
    m.add_function(wrap_pyfunction!(_panic_for_test, m)?)?;
    m.add_class::<PyEnv>()?;
    m.add_class::<PyVecEnv>()?;
    m.add_class::<PyExpert>()?;
    m.add("ACTION_DIM", ACTION_DIM)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
