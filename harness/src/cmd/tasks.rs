//! `segbench tasks`: the task table (horizon, observation size, keypose count) and the
//! scripted experts' success check over many seeds.
//!
//! Also home of the expert rollout ([`run_expert_with`]) that `collect` and the policy
//! bench record demonstrations with; [`run`] is the subcommand.

use std::time::Instant;

use segbench_core::traj::{extract_keyposes, KeyposeConfig};
use segbench_core::{Action, Env};
use segbench_envs::registry::{self, Backend};

use crate::error::HarnessError;
use crate::progress;

/// One row of `segbench tasks`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TaskRow {
    /// Versioned id.
    pub id: String,
    /// `native` or `python`.
    pub backend: String,
    /// Horizon in control steps.
    pub max_steps: usize,
    /// Observation vector length (None when the env could not be built, e.g. no Python).
    pub obs_dim: Option<usize>,
    /// Keyposes extracted from the expert's demo on seed 0.
    pub keyposes: Option<usize>,
    /// Why the env could not be built, if it could not.
    pub note: Option<String>,
}

/// Result of running an expert on one seed.
#[derive(Debug, Clone)]
pub struct ExpertEpisode {
    /// Whether the task's success check held.
    pub success: bool,
    /// Observations before each action.
    pub obs: Vec<Vec<f32>>,
    /// The expert's actions.
    pub actions: Vec<Action>,
    /// Rewards per step.
    pub rewards: Vec<f32>,
    /// Simulator state before each action.
    pub states: Vec<Vec<f32>>,
    /// The keyposes the expert planned.
    pub planned: Vec<Action>,
    /// Observation after the last action.
    pub final_obs: Vec<f32>,
}

/// Runs the task's expert for one episode on `seed`, ending at the first success.
pub fn run_expert(env: &mut dyn Env, seed: u64) -> Result<ExpertEpisode, HarnessError> {
    run_expert_with(env, seed, false)
}

/// Runs the task's expert for one episode on `seed`.
///
/// With `to_plan_end`, success does not end the episode (where the env supports that):
/// it runs until the expert has finished its plan while the success check holds, or the
/// horizon. Demos collected this way end at the expert's final keypose rather than at the
/// first frame inside the success region, which is what SegDiff's last segment targets.
pub fn run_expert_with(
    env: &mut dyn Env,
    seed: u64,
    to_plan_end: bool,
) -> Result<ExpertEpisode, HarnessError> {
    let continued = to_plan_end && env.set_terminate_on_success(false);
    let result = run_expert_inner(env, seed, continued);
    if continued {
        env.set_terminate_on_success(true);
    }
    result
}

fn run_expert_inner(
    env: &mut dyn Env,
    seed: u64,
    continued: bool,
) -> Result<ExpertEpisode, HarnessError> {
    let mut obs = env.reset(seed)?;
    let mut expert = env.expert().ok_or_else(|| HarnessError::Invalid {
        what: "task".into(),
        value: env.spec().id.clone(),
        accepted: "a task with a scripted expert".into(),
    })?;
    let mut ep = ExpertEpisode {
        success: false,
        obs: Vec::new(),
        actions: Vec::new(),
        rewards: Vec::new(),
        states: Vec::new(),
        planned: Vec::new(),
        final_obs: Vec::new(),
    };
    loop {
        let a = expert.act(&obs)?;
        ep.obs.push(obs.state.clone());
        ep.states.push(env.sim_state());
        ep.actions.push(a);
        let step = env.step(&a)?;
        ep.rewards.push(step.reward);
        obs = step.obs;
        let plan_over = continued && step.success && expert.is_done();
        if step.terminated || step.truncated || plan_over {
            ep.success = step.success;
            break;
        }
    }
    ep.planned = expert.planned_keyposes();
    ep.final_obs = obs.state;
    Ok(ep)
}

/// The task table: every registered task.
pub fn task_rows() -> Vec<TaskRow> {
    registered_rows(|_| true)
}

/// The rows of the registered tasks whose id passes `keep` (only those are built and run).
fn registered_rows(keep: impl Fn(&str) -> bool) -> Vec<TaskRow> {
    registry::TASKS
        .iter()
        .filter(|t| keep(t.id))
        .map(|t| {
            let backend = match t.backend {
                Backend::Native => "native",
                Backend::Python => "python",
            };
            let mut row = TaskRow {
                id: t.id.to_string(),
                backend: backend.to_string(),
                max_steps: t.max_episode_steps,
                obs_dim: None,
                keyposes: None,
                note: None,
            };
            match (t.make)() {
                Ok(mut env) => describe(env.as_mut(), &mut row),
                Err(e) => row.note = Some(e.to_string()),
            }
            row
        })
        .collect()
}

/// The row of a `python:<module>:<Class>` plug-in; an id that cannot be loaded is an error
/// (naming the module, the class and the Python traceback), not a row.
pub fn plugin_row(id: &str) -> Result<TaskRow, HarnessError> {
    let mut env = registry::make(id)?;
    let mut row = TaskRow {
        id: id.to_string(),
        backend: "python plug-in".to_string(),
        max_steps: env.spec().max_steps,
        obs_dim: None,
        keyposes: None,
        note: None,
    };
    describe(env.as_mut(), &mut row);
    Ok(row)
}

/// Fills the observation size and the keypose count of the expert's seed-0 demo.
fn describe(env: &mut dyn Env, row: &mut TaskRow) {
    row.obs_dim = Some(env.spec().obs_layout.dim());
    match run_expert(env, 0) {
        Ok(ep) => {
            row.keyposes = extract_keyposes(&ep.actions, &KeyposeConfig::default())
                .ok()
                .map(|k| k.len())
        }
        Err(e) => row.note = Some(e.to_string()),
    }
}

/// Expert success over `seeds` seeds (demo seeds 0..seeds) for one task.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ExpertCheck {
    /// Task id.
    pub id: String,
    /// Successful episodes.
    pub successes: usize,
    /// Episodes run.
    pub episodes: usize,
    /// Mean episode length in steps.
    pub mean_steps: f64,
    /// Control steps per second (expert + physics).
    pub steps_per_s: f64,
}

/// Runs the expert of task `id` on seeds `0..seeds`.
pub fn check_expert(
    id: &str,
    seeds: u64,
    on_episode: &mut dyn FnMut(bool),
) -> Result<ExpertCheck, HarnessError> {
    let mut env = registry::make(id)?;
    let mut successes = 0;
    let mut steps = 0usize;
    let t0 = Instant::now();
    for seed in 0..seeds {
        let ep = run_expert(env.as_mut(), seed)?;
        successes += usize::from(ep.success);
        steps += ep.actions.len();
        on_episode(ep.success);
    }
    let secs = t0.elapsed().as_secs_f64().max(1e-9);
    Ok(ExpertCheck {
        id: env.spec().id.clone(),
        successes,
        episodes: seeds as usize,
        mean_steps: steps as f64 / seeds.max(1) as f64,
        steps_per_s: steps as f64 / secs,
    })
}

/// Lowest expert success rate `segbench tasks --check-experts` accepts.
pub const EXPERT_FLOOR: f64 = 0.95;

/// The rows `segbench tasks` prints: every registered task, or only the `--task` ones. A
/// listed plug-in id is loaded (an error if it cannot be); a listed name that is neither a
/// plug-in nor a prefix of a registered id is an error naming the known ids.
fn selected_rows(only: Option<&[String]>) -> Result<Vec<TaskRow>, HarnessError> {
    let Some(ids) = only else {
        return Ok(task_rows());
    };
    let mut rows = Vec::new();
    for id in ids {
        if segbench_envs::python::is_plugin_id(id) {
            rows.push(plugin_row(id)?);
            continue;
        }
        let matching = registered_rows(|t| t.starts_with(id.as_str()));
        if matching.is_empty() {
            return Err(segbench_core::EnvError::UnknownTask {
                id: id.clone(),
                known: registry::task_ids().into_iter().map(String::from).collect(),
            }
            .into());
        }
        rows.extend(matching);
    }
    Ok(rows)
}

fn print_task_table(only: Option<&[String]>) -> Result<(), HarnessError> {
    let rows = selected_rows(only)?;
    println!("| task | backend | horizon | obs dim | keyposes (expert, seed 0) |");
    println!("|---|---|---:|---:|---:|");
    for r in rows {
        let opt = |v: Option<usize>| v.map_or("-".to_string(), |v| v.to_string());
        println!(
            "| {} | {} | {} | {} | {} |{}",
            r.id,
            r.backend,
            r.max_steps,
            opt(r.obs_dim),
            opt(r.keyposes),
            r.note.map(|n| format!(" {n}")).unwrap_or_default()
        );
    }
    Ok(())
}

/// `segbench tasks [--check-experts] [--seeds N] [--task a,b]`: the task table, or each
/// expert's success over seeds `0..seeds` (fails when one is below [`EXPERT_FLOOR`]).
pub fn run(check_experts: bool, seeds: u64, task: Option<&str>) -> Result<(), HarnessError> {
    let listed: Option<Vec<String>> =
        task.map(|list| list.split(',').map(|s| s.trim().to_string()).collect());
    if !check_experts {
        return print_task_table(listed.as_deref());
    }
    let selected = listed.unwrap_or_else(|| {
        registry::TASKS
            .iter()
            .filter(|t| t.backend == Backend::Native)
            .map(|t| t.id.to_string())
            .collect()
    });
    let mut results = Vec::new();
    for id in &selected {
        let bar = progress::bar(seeds, &format!("expert {id}"));
        let (mut ok, mut done) = (0u64, 0u64);
        let check = check_expert(id, seeds, &mut |s| {
            done += 1;
            ok += u64::from(s);
            bar.set_message(format!("expert {id} {ok}/{done}"));
            bar.inc(1);
        })?;
        bar.finish_and_clear();
        results.push(check);
    }
    println!("| task | expert success | episodes | mean steps | steps/s |");
    println!("|---|---:|---:|---:|---:|");
    let mut below = Vec::new();
    for c in &results {
        let rate = c.successes as f64 / c.episodes.max(1) as f64;
        if rate < EXPERT_FLOOR {
            below.push(c.id.clone());
        }
        println!(
            "| {} | {:.1}% | {} | {:.1} | {:.0} |",
            c.id,
            100.0 * rate,
            c.episodes,
            c.mean_steps,
            c.steps_per_s
        );
    }
    if below.is_empty() {
        return Ok(());
    }
    Err(HarnessError::Invalid {
        what: "scripted experts".into(),
        value: format!("{} below 95% success", below.join(", ")),
        accepted: format!(
            "at least {:.0}% success on every task",
            100.0 * EXPERT_FLOOR
        ),
    })
}
