//! Policy requirements checked before a sweep spends any compute: every training job's
//! policy declares the observation fields it needs ([`segbench_policies::api::FieldNeed`],
//! e.g. SegDiff the end-effector position), and each is looked up in the layout of the task
//! the job trains on, so a plug-in task without `eef_pos` fails at `--dry-run` naming the
//! field and the task's layout, instead of after collection and training.
//!
//! The layout comes from the task itself (its environment is built once per task, which is
//! cheap for native tasks). A task whose environment cannot be built here (a Python task
//! without the bridge) is skipped: its collection fails with its own error. Tasks trained on
//! an existing dataset file (`[datasets]`) are checked by `train` when it opens the file,
//! still before any optimisation step.

use std::collections::BTreeMap;

use segbench_core::ObsLayout;
use segbench_envs::registry;

use super::graph::TrainNode;
use super::status::describe_train;
use crate::error::HarnessError;

/// Checks every training job of `trains` whose dataset is collected (`collected(t)`)
/// against its task's observation layout.
pub fn check_trainings<'a>(
    trains: impl IntoIterator<Item = &'a TrainNode>,
    collected: impl Fn(&TrainNode) -> bool,
) -> Result<(), HarnessError> {
    let mut layouts: BTreeMap<String, Option<ObsLayout>> = BTreeMap::new();
    for t in trains {
        if !collected(t) {
            continue;
        }
        let layout = layouts
            .entry(t.task.clone())
            .or_insert_with(|| {
                registry::make(&t.task)
                    .ok()
                    .map(|env| env.spec().obs_layout.clone())
            })
            .clone();
        let Some(layout) = layout else { continue };
        let entry =
            segbench_policies::registry::lookup(&t.policy).map_err(|e| HarnessError::Invalid {
                what: format!("policy of {}", describe_train(t)),
                value: t.policy.clone(),
                accepted: e.to_string(),
            })?;
        let invalid = |e: segbench_policies::EngineError| HarnessError::Invalid {
            what: describe_train(t),
            value: e.to_string(),
            accepted: format!(
                "a task whose observations have what `{}` needs (checked before any compute)",
                t.policy
            ),
        };
        (entry.check_layout)(&t.profile, None, &t.sets, t.seed, &layout).map_err(invalid)?;
    }
    Ok(())
}
