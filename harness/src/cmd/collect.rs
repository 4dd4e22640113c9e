//! `segbench collect`: scripted-expert demonstrations into a robomimic-layout HDF5 file.
//!
//! Demo episode i is reset with env seed i (DESIGN.md "Seeds"; `--first-seed S` starts at
//! S instead, for a held-out demo set, always below the evaluation seeds' 100000); only successful episodes
//! are kept, so seeds whose expert fails are skipped and the file records which seed each
//! demo came from (`env_args.demo_seeds`; files before the robomimic metadata had it in
//! `env_args.env_kwargs`). The file is written through a temporary
//! name and renamed at the end, so an interrupted collection leaves no partial dataset.
//! `env_args` is robomimic's environment metadata as the env reports it (native tasks: the Gym
//! type with the `segbench/<id>` id the Python package registers; robosuite tasks: the
//! robosuite type with robosuite's `env_name` and `env_kwargs`), plus `segbench_id`, which
//! `train` reads back. Gym-type files also store `obs/flat` (see
//! `DatasetWriter::set_flat_obs_key`), the key robomimic's Gym wrapper gives its policies.
//! [`collect`] is the library call (sweeps run it); [`run`] is the subcommand.

use std::path::Path;

use segbench_core::Observation;
use segbench_data::{DatasetWriter, Demo};
use segbench_envs::registry;
use segbench_envs::task::ROBOMIMIC_GYM_TYPE;

use super::tasks::run_expert_with;
use crate::atomic::check_new_output;
use crate::error::HarnessError;
use crate::limits::{range, MAX_DEMOS};
use crate::progress;

/// The observation key robomimic's `EnvGym` puts the whole observation under.
pub const ROBOMIMIC_FLAT_KEY: &str = "flat";

/// What a collection did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CollectReport {
    /// Resolved task id.
    pub task: String,
    /// Demos written.
    pub kept: usize,
    /// Episodes run (kept + failed).
    pub attempts: usize,
    /// Env seeds of the kept demos, in file order.
    pub seeds: Vec<u64>,
}

/// The first evaluation seed (`RolloutConfig::seed_base`'s floor): demo seeds stay below.
pub const FIRST_EVAL_SEED: u64 = 100_000;

/// Collects `episodes` successful expert demos of `task` into `out`, from seed 0.
///
/// Gives up after `2 * episodes + 20` attempts (an expert that fails that often is broken).
pub fn collect(
    task: &str,
    episodes: usize,
    out: &Path,
    show_progress: bool,
) -> Result<CollectReport, HarnessError> {
    collect_from(task, episodes, 0, out, show_progress)
}

/// [`collect`] with the first env seed `first_seed`: every seed it may try (up to
/// `2 * episodes + 20` of them) must stay below [`FIRST_EVAL_SEED`].
pub fn collect_from(
    task: &str,
    episodes: usize,
    first_seed: u64,
    out: &Path,
    show_progress: bool,
) -> Result<CollectReport, HarnessError> {
    if !(1..=MAX_DEMOS).contains(&episodes) {
        return Err(HarnessError::Invalid {
            what: "episodes".into(),
            value: episodes.to_string(),
            accepted: range(MAX_DEMOS),
        });
    }
    let max_attempts = 2 * episodes + 20;
    let last_allowed = FIRST_EVAL_SEED - max_attempts as u64;
    if first_seed > last_allowed {
        return Err(HarnessError::Invalid {
            what: "--first-seed".into(),
            value: first_seed.to_string(),
            accepted: format!(
                "0 ..= {last_allowed} (the {max_attempts} seeds {episodes} demos may try stay \
                 below the evaluation seeds, {FIRST_EVAL_SEED} and up)"
            ),
        });
    }
    let mut env = registry::make(task)?;
    let spec = env.spec().clone();
    let bar = progress::bar(episodes as u64, &format!("collect {}", spec.id));
    if !show_progress {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let mut demos = Vec::with_capacity(episodes);
    let mut seeds = Vec::with_capacity(episodes);
    let mut attempts = 0usize;
    let mut seed = first_seed;
    while demos.len() < episodes {
        if attempts >= max_attempts {
            return Err(HarnessError::Invalid {
                what: format!("expert of {}", spec.id),
                value: format!("{} successes in {attempts} attempts", demos.len()),
                accepted: format!("{episodes} successful demos within {max_attempts} attempts"),
            });
        }
        attempts += 1;
        let ep = run_expert_with(env.as_mut(), seed, true)?;
        if ep.success {
            let mut observations: Vec<Observation> =
                ep.obs.into_iter().map(Observation::new).collect();
            observations.push(Observation::new(ep.final_obs));
            let n = ep.actions.len();
            let dones = (0..n).map(|t| t + 1 == n).collect();
            let states = ep
                .states
                .into_iter()
                .map(|s| s.into_iter().map(f64::from).collect())
                .collect();
            demos.push(Demo::from_rollout(
                observations,
                ep.actions,
                ep.rewards,
                dones,
                states,
            )?);
            seeds.push(seed);
            bar.inc(1);
        }
        bar.set_message(format!(
            "collect {} ({} ok / {attempts})",
            spec.id,
            demos.len()
        ));
        seed += 1;
    }
    bar.finish_and_clear();
    let mut env_args = env.env_args();
    if let Some(obj) = env_args.as_object_mut() {
        // Beside `env_kwargs`, not in it: robomimic passes `env_kwargs` to the env's
        // constructor (robosuite.make, gym.make), which has no such argument.
        obj.insert("demo_seeds".into(), serde_json::json!(seeds));
    }
    let mut w = DatasetWriter::create(out, &env_args, &spec.obs_layout)?;
    if env_args.get("type").and_then(|t| t.as_i64()) == Some(ROBOMIMIC_GYM_TYPE) {
        w.set_flat_obs_key(ROBOMIMIC_FLAT_KEY)?;
    }
    for d in &demos {
        w.write_demo(d)?;
    }
    w.finish()?;
    Ok(CollectReport {
        task: spec.id,
        kept: demos.len(),
        attempts,
        seeds,
    })
}

/// `segbench collect --task T --episodes N [--first-seed S] --out F [--force]`: refuses an
/// existing `F` unless `force` (before any episode runs), collects with a progress bar and
/// prints what it kept.
pub fn run(
    task: &str,
    episodes: usize,
    first_seed: u64,
    out: &Path,
    force: bool,
) -> Result<(), HarnessError> {
    check_new_output(out, "--out", &[], force)?;
    let report = collect_from(task, episodes, first_seed, out, true)?;
    println!(
        "wrote {} demos ({} attempts, {} failed) of {} to {}",
        report.kept,
        report.attempts,
        report.attempts - report.kept,
        report.task,
        out.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `--episodes 18446744073709551615` used to panic on the capacity overflow, and 1e12
    /// abort on the allocation: now both are errors naming the bound, and nothing is written.
    #[test]
    fn huge_demo_counts_are_errors_before_anything_is_written() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("demos.hdf5");
        for n in [0, MAX_DEMOS + 1, 1_000_000_000_000, usize::MAX] {
            let err = collect("reach_target", n, &out, false)
                .unwrap_err()
                .to_string();
            assert!(
                err.contains(&n.to_string()) && err.contains("1 ..= 10000"),
                "{err}"
            );
        }
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }

    /// A held-out demo set starts where asked, records its seeds, and may not reach the
    /// evaluation seeds.
    #[test]
    fn first_seed_shifts_the_demo_seeds_and_stays_below_the_evaluation_seeds() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("held_out.hdf5");
        let report = collect_from("reach_target", 2, 5000, &out, false).unwrap();
        assert!(
            report.seeds.iter().all(|&s| s >= 5000),
            "{:?}",
            report.seeds
        );
        assert!(report.seeds[0] < 5024, "{:?}", report.seeds);
        let err = collect_from("reach_target", 2, FIRST_EVAL_SEED - 10, &out, false)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("99990") && err.contains("0 ..= 99976"),
            "{err}"
        );
    }
}
