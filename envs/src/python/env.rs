//! [`PythonEnv`]: a `segbench_core::Env` backed by a Python object behind
//! `segbench_py.bridge.EnvHandle`.
//!
//! The Rust side owns the episode bookkeeping every env shares (step before reset, after the
//! end, non-finite actions, truncation at the horizon), so a plug-in that forgets one of them
//! still behaves like every other task. Observations and simulator states cross as float32
//! bytes; the latest state is cached so `sim_state(&self)` needs no Python call.

use pyo3::prelude::*;
use pyo3::types::PyBytes;
use segbench_core::{Action, Env, EnvError, EnvSpec, Expert, ObsLayout, Observation, Step};

use super::expert::PythonExpert;
use super::runtime::{ensure_ready, py_error, require_modules};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    NotReset,
    Running,
    Ended,
}

/// An environment implemented in Python.
pub struct PythonEnv {
    spec: EnvSpec,
    handle: Py<PyAny>,
    has_expert: bool,
    phase: Phase,
    steps: usize,
    sim_state: Vec<f32>,
    env_args: serde_json::Value,
}

fn f32s(bytes: &Bound<'_, PyBytes>) -> Vec<f32> {
    bytes
        .as_bytes()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

type Spec = (Option<Vec<(String, usize)>>, usize, f64, bool);

impl PythonEnv {
    /// Builds `module.class(**kwargs)` (kwargs as a JSON object) under the segbench id `id`,
    /// after checking that the Python modules in `requires` are installed.
    pub fn new(
        id: &str,
        module: &str,
        class: &str,
        kwargs_json: &str,
        requires: &[&str],
    ) -> Result<Self, EnvError> {
        Python::attach(|py| {
            ensure_ready(py, id)?;
            require_modules(py, id, requires)?;
            let err = |e: PyErr, doing: &str| py_error(py, &e, id, doing);
            let bridge = py
                .import("segbench_py.bridge")
                .map_err(|e| err(e, "importing segbench_py.bridge"))?;
            let handle = bridge
                .call_method1("make", (module, class, kwargs_json, id))
                .map_err(|e| err(e, &format!("constructing {module}.{class}")))?;
            let (layout, max_steps, control_hz, has_expert): Spec = handle
                .call_method0("spec")
                .and_then(|s| s.extract())
                .map_err(|e| err(e, "reading the environment's spec"))?;
            let layout = match layout {
                Some(l) => l,
                // No declared layout and no observation_space: learn the size from a reset.
                None => {
                    handle
                        .call_method1("reset", (0u64,))
                        .map_err(|e| err(e, "reset(seed=0) to learn the observation size"))?;
                    handle
                        .call_method0("layout_now")
                        .and_then(|s| s.extract())
                        .map_err(|e| err(e, "reading the observation layout"))?
                }
            };
            let args: Option<String> = handle
                .call_method0("env_args")
                .and_then(|s| s.extract())
                .map_err(|e| err(e, "calling env_args()"))?;
            let mut env_args = match args {
                Some(s) => serde_json::from_str(&s).map_err(|e| EnvError::Backend {
                    task: id.to_string(),
                    message: format!("env_args() is not valid JSON: {e}"),
                })?,
                None => serde_json::json!({ "env_name": id, "type": "segbench-python" }),
            };
            if let Some(obj) = env_args.as_object_mut() {
                obj.insert("segbench_id".into(), serde_json::Value::from(id));
            }
            let sizes: Vec<(&str, usize)> = layout.iter().map(|(n, s)| (n.as_str(), *s)).collect();
            Ok(PythonEnv {
                spec: EnvSpec {
                    id: id.to_string(),
                    obs_layout: ObsLayout::from_sizes(&sizes),
                    max_steps,
                    control_hz: control_hz as f32,
                },
                handle: handle.unbind(),
                has_expert,
                phase: Phase::NotReset,
                steps: 0,
                sim_state: Vec::new(),
                env_args,
            })
        })
    }

    /// The spec (also available through [`Env::spec`]).
    pub fn spec_ref(&self) -> &EnvSpec {
        &self.spec
    }

    /// Control steps taken in the current episode.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Starts an episode through the handle method `call` makes (a seeded reset or a reset
    /// to a state; `doing` names it in errors). A failed start leaves no episode.
    fn start(
        &mut self,
        doing: &str,
        call: impl for<'py> FnOnce(&Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>>,
    ) -> Result<Observation, EnvError> {
        let id = self.spec.id.clone();
        let result = Python::attach(|py| {
            let out = call(self.handle.bind(py)).map_err(|e| py_error(py, &e, &id, doing))?;
            let (obs, state): (Bound<'_, PyBytes>, Bound<'_, PyBytes>) = out
                .extract()
                .map_err(|e| py_error(py, &e, &id, &format!("reading {doing}'s result")))?;
            Ok::<_, EnvError>((f32s(&obs), f32s(&state)))
        });
        match result {
            Ok((obs, state)) => {
                self.sim_state = state;
                self.steps = 0;
                self.phase = Phase::Running;
                Ok(Observation::new(obs))
            }
            Err(e) => {
                self.phase = Phase::NotReset;
                Err(e)
            }
        }
    }

    fn backend(&self, message: String) -> EnvError {
        EnvError::Backend {
            task: self.spec.id.clone(),
            message,
        }
    }
}

impl Env for PythonEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) -> Result<Observation, EnvError> {
        self.start(&format!("reset(seed={seed})"), |h| {
            h.call_method1("reset", (seed,))
        })
    }

    fn reset_to_state(&mut self, seed: u64, state: &[f64]) -> Result<Observation, EnvError> {
        let bytes: Vec<u8> = state.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.start(&format!("reset_to_state(seed={seed})"), |h| {
            h.call_method1("reset_to_state", (seed, PyBytes::new(h.py(), &bytes)))
        })
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        match self.phase {
            Phase::NotReset => return Err(EnvError::NotReset),
            Phase::Ended => return Err(EnvError::AfterEnd),
            Phase::Running => {}
        }
        action.check_finite()?;
        let id = self.spec.id.clone();
        let a: Vec<f64> = action.as_slice().iter().map(|&v| f64::from(v)).collect();
        type Out<'py> = (
            Bound<'py, PyBytes>,
            f64,
            bool,
            bool,
            bool,
            Bound<'py, PyBytes>,
        );
        let result = Python::attach(|py| {
            let out = self
                .handle
                .bind(py)
                .call_method1("step", (a,))
                .map_err(|e| py_error(py, &e, &id, &format!("step {}", self.steps)))?;
            let (obs, reward, terminated, truncated, success, state): Out<'_> = out
                .extract()
                .map_err(|e| py_error(py, &e, &id, "reading step's result"))?;
            Ok::<_, EnvError>((
                f32s(&obs),
                reward,
                terminated,
                truncated,
                success,
                f32s(&state),
            ))
        });
        // A failed step leaves the Python env in an unknown state: the episode is over.
        let (obs, reward, terminated, truncated, success, state) = result.inspect_err(|_| {
            self.phase = Phase::Ended;
        })?;
        if obs.len() != self.spec.obs_layout.dim() {
            self.phase = Phase::Ended;
            return Err(self.backend(format!(
                "step returned {} observation values, the layout has {}",
                obs.len(),
                self.spec.obs_layout.dim()
            )));
        }
        self.steps += 1;
        self.sim_state = state;
        let truncated = !terminated && (truncated || self.steps >= self.spec.max_steps);
        if terminated || truncated {
            self.phase = Phase::Ended;
        }
        Ok(Step {
            obs: Observation::new(obs),
            reward: reward as f32,
            terminated,
            truncated,
            success,
        })
    }

    fn sim_state(&self) -> Vec<f32> {
        self.sim_state.clone()
    }

    fn set_terminate_on_success(&mut self, terminate: bool) -> bool {
        // The trait method cannot fail; a Python error counts as "not honoured".
        Python::attach(|py| {
            self.handle
                .bind(py)
                .call_method1("set_terminate_on_success", (terminate,))
                .and_then(|v| v.extract::<bool>())
                .unwrap_or(false)
        })
    }

    fn expert(&self) -> Option<Box<dyn Expert>> {
        if !self.has_expert {
            return None;
        }
        let id = self.spec.id.clone();
        let handle = Python::attach(|py| {
            self.handle
                .bind(py)
                .call_method0("make_expert")
                .map(Bound::unbind)
                .map_err(|e| py_error(py, &e, &id, "make_expert()"))
        });
        // An expert that failed to build reports its error on the first act(), where the
        // caller can handle it (this trait method cannot return one).
        Some(Box::new(PythonExpert::new(id, handle)))
    }

    fn env_args(&self) -> serde_json::Value {
        self.env_args.clone()
    }
}
