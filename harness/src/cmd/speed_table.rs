//! `segbench table DIR --speed`: the speed and DTE-branch diagnostics of issue 15's L study,
//! one line per row of the success table. Per quarter of a segment (phase, see
//! `segbench_policies::segdiff::speed`): the end effector's mean speed over the policy's
//! rollouts beside the demonstrations' and their ratio, so a buffer that runs ahead far
//! from the keypose (ratio > 1 in the first quarters) or crawls near it (ratio < 1 in the
//! last) shows directly. Then the share of control steps per DTE branch and keypose step,
//! and the mean episode length. The demos' profile depends only on the dataset and the
//! keypose extraction, so it is computed once per (dataset, demo count, keypose config)
//! from the sweep's dataset file (plan.json names it), or, where the file is gone, taken
//! from a model trained on it (`train_info.json`), and pooled over the datasets of a row's
//! cells.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use segbench_core::traj::KeyposeConfig;
use segbench_policies::segdiff::speed::{demo_profile, telemetry_key, PhaseSpeeds, PHASE_BINS};

use super::table::{format_avg, Table};
use super::timing_table::Sums;
use crate::atomic::write_atomic;
use crate::error::HarnessError;
use crate::results::{
    read_plan, read_result, EvalInfo, EvalRecord, SweepResults, TrainInfo, EVAL_INFO, TRAIN_INFO,
};
use crate::sweep::JobGraph;

/// Written beside table.md.
pub const SPEED_FILE: &str = "speed.md";

/// Branch counters shown (SegDiff's telemetry), in column order, with their headers.
const BRANCHES: [(&str, &str); 5] = [
    ("no_buffer", "new"),
    ("blend_rand", "rand"),
    ("blend_prior", "prior"),
    ("discard", "discard"),
    ("keypose", "keypose"),
];

/// A dataset as the demos' profile sees it: its collect key, demo count and keypose config.
type DemoKey = (String, usize, String);

/// What one row pools: the rollouts' counters, episode lengths, and the demos' speeds.
#[derive(Debug, Default)]
struct RowStats {
    sums: Sums,
    episodes: usize,
    steps: usize,
    demo_sum: [f64; PHASE_BINS],
    demo_steps: [u64; PHASE_BINS],
    /// Sum of the datasets' mean demo lengths, and how many datasets.
    demo_frames: (f64, usize),
    datasets: BTreeSet<DemoKey>,
}

impl RowStats {
    fn add_demo(&mut self, s: &PhaseSpeeds) {
        for b in 0..PHASE_BINS {
            self.demo_sum[b] += s.mean_m_per_step[b] * s.steps[b] as f64;
            self.demo_steps[b] += s.steps[b];
        }
        if s.episode_frames > 0.0 {
            self.demo_frames.0 += s.episode_frames;
            self.demo_frames.1 += 1;
        }
    }

    fn demo_mean(&self, b: usize) -> Option<f64> {
        (self.demo_steps[b] > 0).then(|| self.demo_sum[b] / self.demo_steps[b] as f64)
    }

    fn branch_share(&self, name: &str) -> Option<f64> {
        if self.steps == 0 {
            return None;
        }
        let n = self.sums.get(&format!("branch.{name}")).unwrap_or(0.0);
        Some(100.0 * n / self.steps as f64)
    }
}

/// Where a dataset's demo profile came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum DemoSource {
    /// Computed from the dataset file: final, even when the layout gave no profile.
    Dataset,
    /// What one model recorded at training time: another model of the same dataset may
    /// have recorded one where this one did not.
    Recorded,
}

/// The demos' profile of a record's dataset: computed from the file when the plan names it
/// and it exists, else what its model recorded (None for checkpoints without it).
fn demo_speed(
    root: &Path,
    plan: Option<&JobGraph>,
    r: &EvalRecord,
) -> Result<(Option<PhaseSpeeds>, DemoSource), HarnessError> {
    let node = plan.and_then(|p| p.collects.iter().find(|c| c.key == r.job.collect_key));
    if let Some(node) = node {
        let path = node.dataset_path(root);
        if path.is_file() {
            let (episodes, ds, _) = super::train::load_episodes(&path, node.max_demos())?;
            let keypose: KeyposeConfig = match r.train_config.get("keypose") {
                Some(k) => serde_json::from_value(k.clone()).map_err(|e| HarnessError::Format {
                    path: r.dir.display().to_string(),
                    message: format!("resolved config `keypose`: {e}"),
                })?,
                None => KeyposeConfig::default(),
            };
            let speeds = demo_profile(&episodes, &ds.layout, &keypose).map_err(|e| {
                HarnessError::Format {
                    path: path.display().to_string(),
                    message: format!("demo speed profile: {e}"),
                }
            })?;
            return Ok((speeds, DemoSource::Dataset));
        }
    }
    Ok((
        recorded_demo_speed(root, &r.job.train_dir)?,
        DemoSource::Recorded,
    ))
}

/// The demos' phase speeds a model recorded at training time.
fn recorded_demo_speed(root: &Path, train_dir: &str) -> Result<Option<PhaseSpeeds>, HarnessError> {
    let path = root.join(train_dir).join(TRAIN_INFO);
    if !path.exists() {
        return Ok(None);
    }
    let info: TrainInfo = read_result(&path)?;
    match info.summary.get("demo_speed") {
        None | Some(serde_json::Value::Null) => Ok(None),
        Some(v) => serde_json::from_value(v.clone())
            .map(Some)
            .map_err(|e| HarnessError::Format {
                path: path.display().to_string(),
                message: format!("summary.demo_speed: {e}"),
            }),
    }
}

/// The diagnostics table of `table` (rows in its order) from the evaluations of `res`.
pub fn speed_markdown(
    root: &Path,
    table: &Table,
    res: &SweepResults,
) -> Result<String, HarnessError> {
    let plan = read_plan(root)?;
    let mut rows: BTreeMap<(String, usize), RowStats> = BTreeMap::new();
    let mut demos: BTreeMap<DemoKey, (Option<PhaseSpeeds>, DemoSource)> = BTreeMap::new();
    for r in &res.records {
        let info: EvalInfo = read_result(&root.join(&r.dir).join(EVAL_INFO))?;
        let key: DemoKey = (
            r.job.collect_key.clone(),
            r.job.n_demos,
            r.train_config
                .get("keypose")
                .map(|k| k.to_string())
                .unwrap_or_default(),
        );
        // A dataset is read once; only a fallback that found nothing is retried with the
        // next model of the same dataset.
        let settled = matches!(
            demos.get(&key),
            Some((Some(_), _) | (None, DemoSource::Dataset))
        );
        if !settled {
            let d = demo_speed(root, plan.as_ref(), r)?;
            if d.0.is_some() || !demos.contains_key(&key) {
                demos.insert(key.clone(), d);
            }
        }
        let s = rows
            .entry((r.job.variant.clone(), r.job.n_demos))
            .or_default();
        for ep in &info.per_episode {
            s.sums.add(&ep.counters);
            s.episodes += 1;
            s.steps += ep.steps;
        }
        s.datasets.insert(key);
    }
    for s in rows.values_mut() {
        for key in s.datasets.clone() {
            if let Some((Some(d), _)) = demos.get(&key) {
                s.add_demo(d);
            }
        }
    }
    let mut md = String::from("| Method | Avg |");
    for b in 0..PHASE_BINS {
        md.push_str(&format!(" speed q{} |", b + 1));
    }
    for (_, h) in BRANCHES {
        md.push_str(&format!(" {h} % |"));
    }
    md.push_str(" steps / ep. (demos) |\n|---|---:|");
    for _ in 0..PHASE_BINS + BRANCHES.len() + 1 {
        md.push_str("---:|");
    }
    md.push('\n');
    for row in &table.rows {
        let empty = RowStats::default();
        let s = rows
            .get(&(row.variant.clone(), row.n_demos))
            .unwrap_or(&empty);
        md.push_str(&format!(
            "| {} | {} |",
            row.label,
            row.avg
                .as_ref()
                .map(format_avg)
                .unwrap_or_else(|| "-".into())
        ));
        for b in 0..PHASE_BINS {
            let ours = s.sums.mean(&telemetry_key(b));
            md.push_str(&match (ours, s.demo_mean(b)) {
                (Some(o), Some(d)) if d > 0.0 => {
                    format!(" {:.1} / {:.1} ({:.2}x) |", o * 1e3, d * 1e3, o / d)
                }
                (Some(o), _) => format!(" {:.1} / - |", o * 1e3),
                (None, Some(d)) => format!(" - / {:.1} |", d * 1e3),
                (None, None) => " - |".to_string(),
            });
        }
        for (name, _) in BRANCHES {
            match s.branch_share(name) {
                Some(p) => md.push_str(&format!(" {p:.1} |")),
                None => md.push_str(" - |"),
            }
        }
        let demo_len = (s.demo_frames.1 > 0).then(|| s.demo_frames.0 / s.demo_frames.1 as f64);
        md.push_str(&match (s.episodes > 0, demo_len) {
            (true, Some(d)) => format!(" {:.0} / {d:.0} |\n", s.steps as f64 / s.episodes as f64),
            (true, None) => format!(" {:.0} |\n", s.steps as f64 / s.episodes as f64),
            _ => " - |\n".to_string(),
        });
    }
    md.push_str(
        "\nSpeed qN: mean observed end-effector step (mm per control step) in the N-th quarter \
         of a segment (phase = 1 - distance to the keypose / the segment's start distance), \
         policy rollouts / demonstrations (ratio). The policy's phase is taken against the \
         keypose it predicts; its steps are those it predicts (keypose holds excluded); the \
         demos' are every frame of their segments, once per dataset of the row's cells. Branch %: share of all control steps \
         (new: a segment's first prediction; keypose: keypose execution at arrival). Steps per \
         episode: rollouts (capped by the task's horizon) / demo frames. Pooled \
         over the row's tasks, seeds and episodes; `-`: not reported (non-SegDiff policies, \
         checkpoints from before the diagnostics).\n",
    );
    Ok(md)
}

/// Writes `speed.md` into `root` and returns its text.
pub fn write_speed(root: &Path, table: &Table, res: &SweepResults) -> Result<String, HarnessError> {
    let md = speed_markdown(root, table, res)?;
    write_atomic(&root.join(SPEED_FILE), md.as_bytes())?;
    Ok(md)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn demo_means_pool_by_steps_and_shares_count_every_step() {
        let mut s = RowStats::default();
        s.add_demo(&PhaseSpeeds {
            mean_m_per_step: [0.01, 0.02, 0.0, 0.0],
            steps: [10, 10, 0, 0],
            episode_frames: 100.0,
        });
        s.add_demo(&PhaseSpeeds {
            mean_m_per_step: [0.04, 0.02, 0.0, 0.0],
            steps: [30, 10, 0, 0],
            episode_frames: 0.0,
        });
        assert!((s.demo_mean(0).unwrap() - 0.0325).abs() < 1e-12);
        assert_eq!(s.demo_mean(2), None);
        // A profile without a demo length does not count towards the mean length.
        assert_eq!(s.demo_frames, (100.0, 1));
        assert_eq!(s.branch_share("discard"), None);
        s.steps = 200;
        let c: BTreeMap<String, f64> = [("branch.discard".to_string(), 50.0)].into();
        s.sums.add(&c);
        assert_eq!(s.branch_share("discard"), Some(25.0));
        assert_eq!(s.branch_share("blend_rand"), Some(0.0));
    }
}
