//! The task framework: a [`Task`] describes one scene (how to build it from a seed, what it
//! observes, when it succeeds, how its expert plans), and [`NativeEnv`] turns any task into a
//! `segbench_core::Env` with the shared gripper, control loop, validation and bookkeeping.
//!
//! A control step applies one absolute end-effector action: the gripper target is set, the
//! task's [`Task::before_step`] hook runs, then [`crate::sim::SimConfig::substeps`] physics
//! steps advance the world with the palm moving under its speed limits. Reset rebuilds the
//! world from scratch with a `ChaCha8Rng` seeded by the episode seed, so the same seed gives the
//! same bits.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use segbench_core::{Action, Env, EnvError, EnvSpec, Expert, ObsLayout, Observation, Step};

use crate::sim::{Gripper, GripperConfig, GripperStart, SimConfig, SimError, World};

/// Control frequency of every native task (Hz).
pub const CONTROL_HZ: f32 = 20.0;

/// robomimic's `EnvType.GYM_TYPE`, the `env_args.type` of native tasks' datasets.
pub const ROBOMIMIC_GYM_TYPE: i64 = 2;

/// Names and sizes of the proprioceptive fields every native observation starts with.
pub const PROPRIO_FIELDS: &[(&str, usize)] = &[("eef_pos", 3), ("eef_quat", 4), ("gripper", 1)];

/// What the expert of a task gets to plan from: privileged access to the freshly reset scene.
pub struct ExpertContext<'a> {
    /// The world right after reset.
    pub world: &'a World,
    /// The gripper right after reset.
    pub gripper: &'a Gripper,
    /// The env's observation layout (to read fields from observations while acting).
    pub layout: &'a ObsLayout,
    /// The episode seed (derive the expert's own randomness from it).
    pub seed: u64,
}

/// One task of the native suite. Implement this in `tasks/<name>.rs` and add one registry line.
pub trait Task: Send + 'static {
    /// Versioned id, e.g. `lift_cube-v0`; bump the version whenever results would change.
    const ID: &'static str;
    /// Horizon in control steps: the episode is truncated after this many steps.
    const MAX_STEPS: usize;
    /// Task observation fields `(name, len)`, appended after `eef_pos`, `eef_quat`, `gripper`.
    const OBS_FIELDS: &'static [(&'static str, usize)];

    /// Physics settings (default: the measured ones).
    fn sim_config(&self) -> SimConfig {
        SimConfig::default()
    }

    /// Gripper geometry and limits (default: [`GripperConfig::default`]).
    fn gripper_config(&self) -> GripperConfig {
        GripperConfig::default()
    }

    /// Builds the scene into the empty `world` (add the table yourself with
    /// [`World::add_table`]), drawing every random choice from `rng`, and stores whatever
    /// handles the task needs. Returns where the gripper starts; the env adds the gripper after
    /// the scene.
    fn build(&mut self, world: &mut World, rng: &mut ChaCha8Rng) -> Result<GripperStart, SimError>;

    /// Runs at the start of control step `step` (0-based), before physics; scripted
    /// perturbations go here. Default: nothing.
    fn before_step(&mut self, _world: &mut World, _step: usize) -> Result<(), SimError> {
        Ok(())
    }

    /// Appends the task fields, in [`Task::OBS_FIELDS`] order, to `out`.
    fn observe(&self, world: &World, gripper: &Gripper, out: &mut Vec<f32>)
        -> Result<(), SimError>;

    /// Whether the task is solved in the current state.
    fn success(&self, world: &World, gripper: &Gripper) -> Result<bool, SimError>;

    /// The scripted expert for the episode just reset, planned from privileged state.
    fn expert(&self, ctx: &ExpertContext<'_>) -> Option<Box<dyn Expert>>;
}

/// The observation layout of task `T`: proprioception first, then the task's fields.
pub fn layout_of<T: Task>() -> ObsLayout {
    let fields: Vec<(&str, usize)> = PROPRIO_FIELDS
        .iter()
        .chain(T::OBS_FIELDS.iter())
        .copied()
        .collect();
    ObsLayout::from_sizes(&fields)
}

struct Episode {
    world: World,
    gripper: Gripper,
    steps: usize,
    ended: bool,
    seed: u64,
}

/// A native rapier3d environment running task `T`.
pub struct NativeEnv<T: Task> {
    task: T,
    spec: EnvSpec,
    episode: Option<Episode>,
    terminate_on_success: bool,
}

impl<T: Task + Default> Default for NativeEnv<T> {
    fn default() -> Self {
        NativeEnv::new(T::default())
    }
}

impl<T: Task> NativeEnv<T> {
    /// Wraps `task`; call [`Env::reset`] before stepping.
    pub fn new(task: T) -> Self {
        let spec = EnvSpec {
            id: T::ID.to_string(),
            obs_layout: layout_of::<T>(),
            max_steps: T::MAX_STEPS,
            control_hz: CONTROL_HZ,
        };
        NativeEnv {
            task,
            spec,
            episode: None,
            terminate_on_success: true,
        }
    }

    /// The task (for tests and diagnostics).
    pub fn task(&self) -> &T {
        &self.task
    }

    /// The world of the current episode, if reset.
    pub fn world(&self) -> Option<&World> {
        self.episode.as_ref().map(|e| &e.world)
    }

    /// The gripper of the current episode, if reset.
    pub fn gripper(&self) -> Option<&Gripper> {
        self.episode.as_ref().map(|e| &e.gripper)
    }

    /// Control steps taken in the current episode.
    pub fn steps(&self) -> usize {
        self.episode.as_ref().map_or(0, |e| e.steps)
    }

    fn backend(&self, e: SimError) -> EnvError {
        EnvError::Backend {
            task: T::ID.to_string(),
            message: e.to_string(),
        }
    }

    fn observe(&self, ep: &Episode) -> Result<Observation, EnvError> {
        let mut state = Vec::with_capacity(self.spec.obs_layout.dim());
        ep.gripper
            .observe(&ep.world, &mut state)
            .map_err(|e| self.backend(e))?;
        self.task
            .observe(&ep.world, &ep.gripper, &mut state)
            .map_err(|e| self.backend(e))?;
        if state.len() != self.spec.obs_layout.dim() {
            return Err(EnvError::Backend {
                task: T::ID.to_string(),
                message: format!(
                    "task wrote {} observation values, its layout declares {}",
                    state.len(),
                    self.spec.obs_layout.dim()
                ),
            });
        }
        Ok(Observation::new(state))
    }
}

impl<T: Task> Env for NativeEnv<T> {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) -> Result<Observation, EnvError> {
        self.episode = None;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut world = World::new(self.task.sim_config());
        let start = self
            .task
            .build(&mut world, &mut rng)
            .map_err(|e| self.backend(e))?;
        let gripper = Gripper::add(&mut world, self.task.gripper_config(), start)
            .map_err(|e| self.backend(e))?;
        let ep = Episode {
            world,
            gripper,
            steps: 0,
            ended: false,
            seed,
        };
        let obs = self.observe(&ep)?;
        self.episode = Some(ep);
        Ok(obs)
    }

    fn set_terminate_on_success(&mut self, terminate: bool) -> bool {
        self.terminate_on_success = terminate;
        true
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        let mut ep = self.episode.take().ok_or(EnvError::NotReset)?;
        let result = self.step_episode(&mut ep, action);
        self.episode = Some(ep);
        result
    }

    fn sim_state(&self) -> Vec<f32> {
        self.episode
            .as_ref()
            .map_or_else(Vec::new, |e| e.world.sim_state())
    }

    fn expert(&self) -> Option<Box<dyn Expert>> {
        let ep = self.episode.as_ref()?;
        self.task.expert(&ExpertContext {
            world: &ep.world,
            gripper: &ep.gripper,
            layout: &self.spec.obs_layout,
            seed: ep.seed,
        })
    }

    /// robomimic's environment metadata for a Gym task (`type` 2 is robomimic's
    /// `EnvType.GYM_TYPE`): `env_name` is the Gym id the `segbench` Python package registers
    /// (`segbench/<id>`), so robomimic's `EnvUtils` can create the env from a dataset once the
    /// package is installed; `segbench_id` is what segbench itself reads back (older files,
    /// whose `env_name` is the task id, still load).
    fn env_args(&self) -> serde_json::Value {
        serde_json::json!({
            "env_name": format!("segbench/{}", self.spec.id),
            "type": ROBOMIMIC_GYM_TYPE,
            "env_kwargs": {},
            "segbench_id": self.spec.id,
            "backend": "native",
            "control_hz": CONTROL_HZ,
            "max_steps": T::MAX_STEPS,
        })
    }
}

impl<T: Task> NativeEnv<T> {
    fn step_episode(&mut self, ep: &mut Episode, action: &Action) -> Result<Step, EnvError> {
        if ep.ended {
            return Err(EnvError::AfterEnd);
        }
        action.check_finite()?;
        let [x, y, z] = action.pos();
        let [qx, qy, qz, qw] = action.quat();
        ep.gripper
            .set_target(
                &mut ep.world,
                crate::sim::Vec3::new(x, y, z),
                crate::sim::Quat::from_xyzw(qx, qy, qz, qw),
                action.gripper(),
            )
            .map_err(|e| self.backend(e))?;
        self.task
            .before_step(&mut ep.world, ep.steps)
            .map_err(|e| self.backend(e))?;
        for _ in 0..ep.world.config().substeps {
            ep.gripper
                .substep(&mut ep.world)
                .map_err(|e| self.backend(e))?;
            ep.world.step();
        }
        ep.steps += 1;
        let obs = self.observe(ep)?;
        let success = self
            .task
            .success(&ep.world, &ep.gripper)
            .map_err(|e| self.backend(e))?;
        let terminated = success && self.terminate_on_success;
        let truncated = !terminated && ep.steps >= T::MAX_STEPS;
        ep.ended = terminated || truncated;
        Ok(Step {
            obs,
            reward: if success { 1.0 } else { 0.0 },
            terminated,
            truncated,
            success,
        })
    }
}
