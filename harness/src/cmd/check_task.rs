//! `segbench check-task ID`: the environment contract checked on any task, native or plug-in,
//! without writing Rust. The checks mirror the native suite's conformance test
//! (`envs/tests/integration/native_conformance.rs`): the task builds; the same seed replays
//! bit for bit (two fresh instances, and a reset of one); different seeds give different
//! observations; misuse is an error (a step before reset, a non-finite action) that does not
//! end the episode; holding the start pose never succeeds and truncates exactly at the
//! horizon, after which a step is an error; the expert succeeds on every seed; its planned
//! keyposes are stops (held three or more steps) with the gripper toggling only while
//! stopped; and PerAct's keypose extraction recovers the plan. Each check is a row of a
//! pass / fail / n/a table; the command fails when any row fails.

use segbench_core::traj::{extract_keyposes_detailed, KeyposeConfig, KeyposeKind};
use segbench_core::{Action, Env};
use segbench_envs::registry;

use super::tasks::{run_expert, ExpertEpisode};
use crate::error::HarnessError;

/// Outcome of one check.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// The task meets it.
    Pass,
    /// The task breaks it.
    Fail,
    /// Does not apply (e.g. no planned keyposes, no end-effector fields to hold).
    NotApplicable,
}

impl Verdict {
    /// As printed.
    pub fn label(self) -> &'static str {
        match self {
            Verdict::Pass => "pass",
            Verdict::Fail => "FAIL",
            Verdict::NotApplicable => "n/a",
        }
    }
}

/// One row of the report.
#[derive(Debug, Clone)]
pub struct CheckRow {
    /// What is checked.
    pub check: &'static str,
    /// The outcome.
    pub verdict: Verdict,
    /// What was seen.
    pub detail: String,
}

fn row(check: &'static str, ok: bool, detail: impl Into<String>) -> CheckRow {
    CheckRow {
        check,
        verdict: if ok { Verdict::Pass } else { Verdict::Fail },
        detail: detail.into(),
    }
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn episode_bits(ep: &ExpertEpisode) -> (Vec<Vec<u32>>, Vec<Vec<u32>>, Vec<u32>) {
    (
        ep.obs.iter().map(|o| bits(o)).collect(),
        ep.actions.iter().map(|a| bits(&a.0)).collect(),
        bits(&ep.rewards),
    )
}

/// Seed of the determinism replay (outside the demo seeds `collect` uses first).
const REPLAY_SEED: u64 = 11;

fn determinism(id: &str, env: &mut dyn Env) -> Result<CheckRow, HarnessError> {
    let mut other = registry::make(id)?;
    let a = run_expert(env, REPLAY_SEED)?;
    let b = run_expert(other.as_mut(), REPLAY_SEED)?;
    let c = run_expert(env, REPLAY_SEED)?;
    let (ba, bb, bc) = (episode_bits(&a), episode_bits(&b), episode_bits(&c));
    Ok(if ba != bb {
        row(
            "determinism",
            false,
            format!("two instances diverged on seed {REPLAY_SEED}"),
        )
    } else if ba != bc {
        row(
            "determinism",
            false,
            format!("a reset to seed {REPLAY_SEED} did not replay the episode"),
        )
    } else {
        row(
            "determinism",
            true,
            format!(
                "seed {REPLAY_SEED}: {} steps identical bit for bit across instances and resets",
                a.actions.len()
            ),
        )
    })
}

fn seed_sensitivity(env: &mut dyn Env) -> Result<CheckRow, HarnessError> {
    let o0 = env.reset(0)?;
    let o1 = env.reset(1)?;
    Ok(row(
        "seed sensitivity",
        bits(&o0.state) != bits(&o1.state),
        if bits(&o0.state) != bits(&o1.state) {
            "seeds 0 and 1 give different first observations"
        } else {
            "seeds 0 and 1 give the same first observation (is the seed used?)"
        },
    ))
}

fn misuse(id: &str, first: Action) -> Result<CheckRow, HarnessError> {
    let mut env = registry::make(id)?;
    if env.step(&first).is_ok() {
        return Ok(row(
            "misuse errors",
            false,
            "a step before reset was accepted",
        ));
    }
    env.reset(3)?;
    let mut nan = first;
    nan.0[2] = f32::NAN;
    if env.step(&nan).is_ok() {
        return Ok(row("misuse errors", false, "a NaN action was accepted"));
    }
    if let Err(e) = env.step(&first) {
        return Ok(row(
            "misuse errors",
            false,
            format!("a rejected action ended the episode: the next valid step failed ({e})"),
        ));
    }
    Ok(row(
        "misuse errors",
        true,
        "step before reset and a NaN action are errors; the episode goes on",
    ))
}

/// The action holding the start pose, when the layout names the end-effector pose.
fn hold_action(env: &dyn Env, obs: &segbench_core::Observation) -> Option<Action> {
    let l = &env.spec().obs_layout;
    let find = |names: [&str; 2]| names.iter().find_map(|n| obs.get(l, n).ok());
    let p = find(["eef_pos", "robot0_eef_pos"]).filter(|p| p.len() == 3)?;
    let q = find(["eef_quat", "robot0_eef_quat"]).filter(|q| q.len() == 4)?;
    let g = obs
        .get(l, "gripper")
        .ok()
        .and_then(|g| g.first().copied())
        .unwrap_or(0.0)
        .round();
    Some(Action::new([p[0], p[1], p[2]], [q[0], q[1], q[2], q[3]], g))
}

fn horizon(env: &mut dyn Env) -> Result<CheckRow, HarnessError> {
    let obs = env.reset(5)?;
    let Some(hold) = hold_action(env, &obs) else {
        return Ok(CheckRow {
            check: "hold truncates at the horizon",
            verdict: Verdict::NotApplicable,
            detail: "no end-effector pose fields to hold".into(),
        });
    };
    let max = env.spec().max_steps;
    for t in 1..=max {
        let s = env.step(&hold)?;
        if s.success || s.terminated {
            return Ok(row(
                "hold truncates at the horizon",
                false,
                format!("holding the start pose succeeded at step {t}"),
            ));
        }
        if s.truncated != (t == max) {
            return Ok(row(
                "hold truncates at the horizon",
                false,
                format!("truncated = {} at step {t} of {max}", s.truncated),
            ));
        }
    }
    if env.step(&hold).is_ok() {
        return Ok(row(
            "hold truncates at the horizon",
            false,
            "a step after the end was accepted",
        ));
    }
    Ok(row(
        "hold truncates at the horizon",
        true,
        format!(
            "no success while holding; truncated exactly at step {max}; a later step is an error"
        ),
    ))
}

/// Every planned keypose but the last is held >= 3 steps; the gripper changes only while
/// the pose stands still. `None` when the episode meets it, else what broke.
fn keypose_contract(ep: &ExpertEpisode) -> Option<String> {
    let n = ep.planned.len();
    for k in ep.planned.iter().take(n.saturating_sub(1)) {
        let on: Vec<bool> = ep.actions.iter().map(|a| a.pos() == k.pos()).collect();
        let longest = on.split(|&x| !x).map(<[bool]>::len).max().unwrap_or(0);
        if longest < 3 {
            return Some(format!(
                "keypose at {:?} held {longest} step(s), fewer than 3",
                k.pos()
            ));
        }
    }
    for w in ep.actions.windows(2) {
        if w[0].gripper() != w[1].gripper()
            && (w[0].pos() != w[1].pos() || w[0].quat() != w[1].quat())
        {
            return Some("the gripper changed while the pose was moving".into());
        }
    }
    None
}

/// Extracted keyposes vs the plan: the counts agree and stops / toggles sit on planned poses.
fn extraction(ep: &ExpertEpisode) -> Result<Option<String>, HarnessError> {
    let found = extract_keyposes_detailed(&ep.actions, &KeyposeConfig::default())?;
    if found.len() != ep.planned.len() {
        return Ok(Some(format!(
            "extracted {} keyposes, the expert planned {}",
            found.len(),
            ep.planned.len()
        )));
    }
    for (k, planned) in found.iter().zip(&ep.planned) {
        if k.kind != KeyposeKind::Last && ep.actions[k.index].pos() != planned.pos() {
            return Ok(Some(format!(
                "keypose at frame {} is {:?}, the plan says {:?}",
                k.index,
                ep.actions[k.index].pos(),
                planned.pos()
            )));
        }
    }
    Ok(None)
}

/// Runs every check on task `id` with the expert on seeds `0..seeds`.
pub fn check_task(id: &str, seeds: u64) -> Result<Vec<CheckRow>, HarnessError> {
    let mut rows = Vec::new();
    let mut env = match registry::make(id) {
        Ok(env) => env,
        Err(e) => {
            rows.push(row("builds", false, e.to_string()));
            return Ok(rows);
        }
    };
    let spec = env.spec().clone();
    rows.push(row(
        "builds",
        true,
        format!(
            "{}: observation {} values ({} fields), horizon {}, {} Hz",
            spec.id,
            spec.obs_layout.dim(),
            spec.obs_layout.fields.len(),
            spec.max_steps,
            spec.control_hz
        ),
    ));
    // The expert is built for the scene of the current episode, so ask after a reset.
    let has_expert = match env.reset(0) {
        Ok(_) => env.expert().is_some(),
        Err(e) => {
            rows.push(row("reset", false, format!("reset(0) failed: {e}")));
            return Ok(rows);
        }
    };
    if !has_expert {
        rows.push(CheckRow {
            check: "expert",
            verdict: Verdict::Fail,
            detail: "the task has no expert (`make_expert()` for a Python task): nothing can be \
                     collected"
                .into(),
        });
        rows.push(seed_sensitivity(env.as_mut())?);
        rows.push(horizon(env.as_mut())?);
        return Ok(rows);
    }
    // Every remaining check runs the task; a task that errors mid-check fails that check.
    let guard = |check: &'static str, r: Result<CheckRow, HarnessError>| {
        r.unwrap_or_else(|e| row(check, false, format!("error: {e}")))
    };
    rows.push(guard("determinism", determinism(id, env.as_mut())));
    rows.push(guard("seed sensitivity", seed_sensitivity(env.as_mut())));
    let first = run_expert(env.as_mut(), 0)
        .ok()
        .and_then(|ep| ep.actions.first().copied());
    rows.push(match first {
        Some(first) => guard("misuse errors", misuse(id, first)),
        None => CheckRow {
            check: "misuse errors",
            verdict: Verdict::NotApplicable,
            detail: "no expert episode on seed 0 to take a valid action from".into(),
        },
    });
    rows.push(guard(
        "hold truncates at the horizon",
        horizon(env.as_mut()),
    ));
    let mut ok = 0;
    let mut contract: Option<String> = None;
    let mut extract: Option<String> = None;
    let mut planned = None;
    let mut errors = Vec::new();
    for seed in 0..seeds {
        match run_expert(env.as_mut(), seed) {
            Ok(ep) => {
                ok += usize::from(ep.success);
                if ep.success {
                    planned.get_or_insert(ep.planned.len());
                    if !ep.planned.is_empty() {
                        if contract.is_none() {
                            contract = keypose_contract(&ep).map(|m| format!("seed {seed}: {m}"));
                        }
                        if extract.is_none() {
                            extract = extraction(&ep)?.map(|m| format!("seed {seed}: {m}"));
                        }
                    }
                }
            }
            Err(e) => errors.push(format!("seed {seed}: {e}")),
        }
    }
    rows.push(row(
        "expert success",
        ok as u64 == seeds,
        format!(
            "{ok} / {seeds} seeds{}",
            errors
                .first()
                .map(|e| format!("; first error: {e}"))
                .unwrap_or_default()
        ),
    ));
    match planned {
        Some(n) if n > 0 => {
            rows.push(match contract {
                None => row(
                    "keyposes are stops",
                    true,
                    format!("{n} planned keyposes, each held >= 3 steps; gripper toggles only while stopped"),
                ),
                Some(m) => row("keyposes are stops", false, m),
            });
            rows.push(match extract {
                None => row(
                    "keypose extraction",
                    true,
                    format!(
                        "PerAct's rule recovers the {n} planned keyposes on every successful seed"
                    ),
                ),
                Some(m) => row("keypose extraction", false, m),
            });
        }
        _ => {
            for check in ["keyposes are stops", "keypose extraction"] {
                rows.push(CheckRow {
                    check,
                    verdict: Verdict::NotApplicable,
                    detail: "the expert reports no planned keyposes (`planned_keyposes()`)".into(),
                });
            }
        }
    }
    Ok(rows)
}

/// The report as Markdown: one row per check with the first line of its detail, then the
/// full text of any multi-line detail (a Python traceback).
pub fn markdown(id: &str, rows: &[CheckRow]) -> String {
    let mut s = format!("check-task {id}\n\n| check | result | detail |\n|---|---|---|\n");
    for r in rows {
        let first = r.detail.lines().next().unwrap_or_default();
        let more = if r.detail.lines().nth(1).is_some() {
            " (more below)"
        } else {
            ""
        };
        s.push_str(&format!(
            "| {} | {} | {}{more} |\n",
            r.check,
            r.verdict.label(),
            first.replace('|', "\\|")
        ));
    }
    for r in rows.iter().filter(|r| r.detail.lines().nth(1).is_some()) {
        s.push_str(&format!("\n{}:\n{}\n", r.check, r.detail));
    }
    s
}

/// `segbench check-task ID [--seeds N]`: prints the report; fails when any check fails.
pub fn run(id: &str, seeds: u64) -> Result<(), HarnessError> {
    let max = crate::limits::MAX_DEMOS as u64;
    if seeds == 0 || seeds > max {
        return Err(HarnessError::Invalid {
            what: "--seeds".into(),
            value: seeds.to_string(),
            accepted: crate::limits::range(crate::limits::MAX_DEMOS),
        });
    }
    let rows = check_task(id, seeds)?;
    print!("{}", markdown(id, &rows));
    let failed: Vec<&str> = rows
        .iter()
        .filter(|r| r.verdict == Verdict::Fail)
        .map(|r| r.check)
        .collect();
    if failed.is_empty() {
        return Ok(());
    }
    Err(HarnessError::Invalid {
        what: format!("task `{id}`"),
        value: format!("failed: {}", failed.join(", ")),
        accepted: "a task meeting the contract in the README (section \"The task contract\")"
            .into(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_native_task_passes_every_check() {
        let rows = check_task("reach_target", 3).unwrap();
        let names: Vec<&str> = rows.iter().map(|r| r.check).collect();
        assert_eq!(
            names,
            [
                "builds",
                "determinism",
                "seed sensitivity",
                "misuse errors",
                "hold truncates at the horizon",
                "expert success",
                "keyposes are stops",
                "keypose extraction"
            ]
        );
        for r in &rows {
            assert_eq!(r.verdict, Verdict::Pass, "{}: {}", r.check, r.detail);
        }
        assert!(markdown("reach_target", &rows).contains("| expert success | pass | 3 / 3 seeds |"));
        let bad = check_task("no_such_task", 1).unwrap();
        assert_eq!((bad[0].check, bad[0].verdict), ("builds", Verdict::Fail));
        assert!(
            bad[0].detail.contains("reach_target-v0"),
            "{}",
            bad[0].detail
        );
        assert!(run("reach_target", 0).is_err());
    }
}
