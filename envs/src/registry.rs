//! The task registry: one static table of every task id with its backend, horizon and
//! constructor. Adding a task is one file plus one line in [`TASKS`]. Ids are versioned
//! (`lift_cube-v0`); [`make`] accepts a full id or a bare name, which resolves to the highest
//! registered version.

use segbench_core::{Env, EnvError};

use crate::task::{NativeEnv, Task};
use crate::tasks;

/// Which simulator runs a task.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// The rapier3d suite in this crate.
    Native,
    /// MuJoCo / robosuite through the Python bridge (feature `python`).
    Python,
}

/// One registered task.
#[derive(Debug, Clone, Copy)]
pub struct TaskEntry {
    /// Versioned id, e.g. `lift_cube-v0`.
    pub id: &'static str,
    /// Simulator backend.
    pub backend: Backend,
    /// Horizon in control steps.
    pub max_episode_steps: usize,
    /// Builds a fresh environment (call `reset` before stepping).
    pub make: fn() -> Result<Box<dyn Env>, EnvError>,
}

/// Constructor for a native task, usable as a `TaskEntry::make` function pointer.
pub fn make_native<T: Task + Default>() -> Result<Box<dyn Env>, EnvError> {
    Ok(Box::new(NativeEnv::new(T::default())))
}

/// The registry line of a native task type: `native::<tasks::x::X>()`.
pub const fn native<T: Task + Default>() -> TaskEntry {
    TaskEntry {
        id: T::ID,
        backend: Backend::Native,
        max_episode_steps: T::MAX_STEPS,
        make: make_native::<T>,
    }
}

/// Every registered task, one line each.
pub static TASKS: &[TaskEntry] = &[
    native::<tasks::reach_target::ReachTarget>(),
    native::<tasks::push_button::PushButton>(),
    native::<tasks::lift_cube::LiftCube>(),
    native::<tasks::place_on_target::PlaceOnTarget>(),
    native::<tasks::stack_blocks::StackBlocks>(),
    native::<tasks::slide_block::SlideBlock>(),
    native::<tasks::open_drawer::OpenDrawer>(),
    native::<tasks::turn_tap::TurnTap>(),
    native::<tasks::package::Package>(),
    native::<tasks::banana::Banana>(),
    native::<tasks::peg_insert::PegInsert>(),
    crate::python::ROBOSUITE_LIFT,
    crate::python::ROBOSUITE_CAN,
    crate::python::ROBOSUITE_SQUARE,
    crate::python::ROBOSUITE_LIFT_PERTURB,
    crate::python::ROBOSUITE_CAN_PERTURB,
];

/// All registered ids, in table order.
pub fn task_ids() -> Vec<&'static str> {
    TASKS.iter().map(|t| t.id).collect()
}

/// Splits `name-vN` into `(name, N)`; ids without a version suffix give `None`.
pub fn split_version(id: &str) -> Option<(&str, u32)> {
    let (name, v) = id.rsplit_once("-v")?;
    let n = v.parse().ok()?;
    Some((name, n))
}

/// Finds the entry for a full id, or for a bare name at its highest version.
pub fn lookup(id: &str) -> Result<&'static TaskEntry, EnvError> {
    if let Some(e) = TASKS.iter().find(|t| t.id == id) {
        return Ok(e);
    }
    TASKS
        .iter()
        .filter_map(|t| {
            split_version(t.id)
                .filter(|(n, _)| *n == id)
                .map(|(_, v)| (v, t))
        })
        .max_by_key(|(v, _)| *v)
        .map(|(_, t)| t)
        .ok_or_else(|| EnvError::UnknownTask {
            id: id.to_string(),
            known: task_ids().into_iter().map(String::from).collect(),
        })
}

/// The id a task is recorded under: a registered id for a full id or bare name (a bare name
/// at its highest version), a `python:<module>:<Class>` plug-in id as given. The one lookup
/// every command uses, so a plug-in id works wherever a registered one does.
pub fn canonical_id(id: &str) -> Result<String, EnvError> {
    if crate::python::is_plugin_id(id) {
        return Ok(id.to_string());
    }
    lookup(id).map(|e| e.id.to_string())
}

/// Builds the environment for a full id or bare name; `python:<module>:<Class>` builds a
/// Python plug-in (see [`crate::python`]).
pub fn make(id: &str) -> Result<Box<dyn Env>, EnvError> {
    if crate::python::is_plugin_id(id) {
        return crate::python::make_plugin(id);
    }
    (lookup(id)?.make)()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_are_unique_and_versioned() {
        let ids = task_ids();
        for (i, a) in ids.iter().enumerate() {
            assert!(split_version(a).is_some(), "{a} has no -vN suffix");
            assert!(!ids[i + 1..].contains(a), "{a} registered twice");
        }
    }

    #[test]
    fn bare_and_full_names_resolve() {
        let env = make("lift_cube").unwrap();
        assert_eq!(env.spec().id, "lift_cube-v0");
        assert_eq!(make("lift_cube-v0").unwrap().spec().id, "lift_cube-v0");
        // Python tasks are built in tests/python_envs.rs (they need the venv and the feature).
        for t in TASKS.iter().filter(|t| t.backend == Backend::Native) {
            let env = (t.make)().unwrap();
            assert_eq!(env.spec().id, t.id);
            assert_eq!(env.spec().max_steps, t.max_episode_steps);
        }
    }

    #[test]
    fn unknown_lists_known() {
        let err = make("nope").err().unwrap().to_string();
        assert!(
            err.contains("nope") && err.contains("lift_cube-v0"),
            "{err}"
        );
        assert!(make("lift_cube-v9").is_err());
    }
}
