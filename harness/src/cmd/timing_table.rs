//! `segbench table DIR --timing`: success beside inference time, the shape of the paper's
//! table "Results of DTE under different sampling and inversion steps". For every row of the
//! success table, the policy's own per-control-step telemetry split (SegDiff:
//! interpolation / inversion / sampling / total; other policies: total of what they report)
//! pooled over the row's tasks, seeds and episodes. A batched call's time is divided by its
//! batch, so a figure is the time one environment's control step cost at the sweep's
//! `n_envs`; batch-1 latencies are `segbench bench`'s (README "Benchmarks").

use std::collections::BTreeMap;
use std::path::Path;

use super::table::{column_names, format_avg, format_cell, Table};
use crate::atomic::write_atomic;
use crate::error::HarnessError;
use crate::results::{read_result, EvalInfo, SweepResults, EVAL_INFO};

/// Written beside table.md.
pub const TIMING_FILE: &str = "timing.md";

/// The telemetry timings shown, in column order, with their headers.
const SPLIT: [(&str, &str); 4] = [
    ("interp_ms", "interpolation"),
    ("inversion_ms", "inversion"),
    ("sampling_ms", "sampling"),
    ("total_ms", "total"),
];

/// Sums of every counter (`sum.*` / `n.*` telemetry, `branch.*`) over some episodes.
#[derive(Debug, Default, Clone)]
pub(crate) struct Sums(BTreeMap<String, f64>);

impl Sums {
    /// Adds one episode's counters.
    pub(crate) fn add(&mut self, counters: &BTreeMap<String, f64>) {
        for (k, v) in counters {
            *self.0.entry(k.clone()).or_default() += v;
        }
    }

    /// The summed counter `key` (None when no episode had it).
    pub(crate) fn get(&self, key: &str) -> Option<f64> {
        self.0.get(key).copied()
    }

    /// Mean of telemetry value `key` per reporting step.
    pub(crate) fn mean(&self, key: &str) -> Option<f64> {
        let s = self.0.get(&format!("sum.{key}"))?;
        let n = self.0.get(&format!("n.{key}")).copied().unwrap_or(0.0);
        (n > 0.0).then(|| s / n)
    }

    /// Mean time of `key` per environment step: the batched call's mean time over its mean
    /// batch (1 when the policy does not report one).
    fn per_env_ms(&self, key: &str) -> Option<f64> {
        Some(self.mean(key)? / self.mean("batch").unwrap_or(1.0).max(1.0))
    }
}

/// The timing table of `table` (rows in its order) from the evaluations of `res`.
pub fn timing_markdown(
    root: &Path,
    table: &Table,
    res: &SweepResults,
) -> Result<String, HarnessError> {
    let mut sums: BTreeMap<(String, usize), Sums> = BTreeMap::new();
    for r in &res.records {
        let info: EvalInfo = read_result(&root.join(&r.dir).join(EVAL_INFO))?;
        let s = sums
            .entry((r.job.variant.clone(), r.job.n_demos))
            .or_default();
        for ep in &info.per_episode {
            s.add(&ep.counters);
        }
    }
    let mut md = String::from("| Method |");
    for name in column_names(&table.tasks) {
        md.push_str(&format!(" {name} |"));
    }
    md.push_str(" Avg |");
    for (_, h) in SPLIT {
        md.push_str(&format!(" {h} (ms) |"));
    }
    md.push_str("\n|---|");
    for _ in 0..table.tasks.len() + 1 + SPLIT.len() {
        md.push_str("---:|");
    }
    md.push('\n');
    for row in &table.rows {
        md.push_str(&format!("| {} |", row.label));
        for c in &row.cells {
            md.push_str(&format!(
                " {} |",
                c.as_ref().map(format_cell).unwrap_or_else(|| "-".into())
            ));
        }
        md.push_str(&format!(
            " {} |",
            row.avg
                .as_ref()
                .map(format_avg)
                .unwrap_or_else(|| "-".into())
        ));
        let s = sums
            .get(&(row.variant.clone(), row.n_demos))
            .cloned()
            .unwrap_or_default();
        for (key, _) in SPLIT {
            match s.per_env_ms(key) {
                Some(ms) => md.push_str(&format!(" {ms:.2} |")),
                None => md.push_str(" - |"),
            }
        }
        md.push('\n');
    }
    md.push_str(
        "\nSuccess in percent as in table.md. Times: the policy's telemetry per control step, \
         one batched call's time divided by its batch (the time one environment's step cost \
         at this sweep's n_envs), pooled over the row's tasks, seeds and episodes; `-`: the \
         policy does not report that part. Batch-1 latencies: `segbench bench`.\n",
    );
    Ok(md)
}

/// Writes `timing.md` into `root` and returns its text.
pub fn write_timing(
    root: &Path,
    table: &Table,
    res: &SweepResults,
) -> Result<String, HarnessError> {
    let md = timing_markdown(root, table, res)?;
    write_atomic(&root.join(TIMING_FILE), md.as_bytes())?;
    Ok(md)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn per_env_time_divides_the_batched_call_by_its_batch() {
        let mut s = Sums::default();
        let c: BTreeMap<String, f64> = [
            ("sum.total_ms", 100.0),
            ("n.total_ms", 4.0),
            ("sum.batch", 40.0),
            ("n.batch", 4.0),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        s.add(&c);
        s.add(&c);
        // 25 ms per call, batch 10: 2.5 ms per environment step.
        assert_eq!(s.per_env_ms("total_ms"), Some(2.5));
        assert_eq!(s.per_env_ms("inversion_ms"), None);
    }
}
