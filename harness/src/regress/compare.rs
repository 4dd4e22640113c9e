//! The per-cell comparison of a run with its reference: DROP / ok / improved / MISSING /
//! new, by a one-sided test on the difference of two binomial rates (Newcombe's hybrid score
//! interval from both cells' Wilson intervals), and its Markdown tables.

use std::collections::{HashMap, HashSet};

use super::reference::{CellCount, CellId};
use crate::error::HarnessError;
use crate::stats::{normal_quantile, rate_diff_interval};

/// Default one-sided confidence of the per-cell drop test.
pub const DEFAULT_CONFIDENCE: f64 = 0.95;

/// Outcome of one cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// Significantly below the reference: fails the check.
    Drop,
    /// Not significantly different.
    Ok,
    /// Significantly above the reference (passes; `--update` records it).
    Improved,
    /// In the reference but not in this sweep: fails the check (a renamed or removed cell
    /// would otherwise stop being checked without anyone noticing).
    Missing,
    /// In this sweep but not in the reference: a warning (unchecked until `--update`).
    New,
}

impl Status {
    /// As printed.
    pub fn label(self) -> &'static str {
        match self {
            Status::Drop => "DROP",
            Status::Ok => "ok",
            Status::Improved => "improved",
            Status::Missing => "MISSING",
            Status::New => "new",
        }
    }

    /// Whether this status fails the check.
    pub fn fails(self) -> bool {
        matches!(self, Status::Drop | Status::Missing)
    }
}

/// One row of the comparison.
#[derive(Debug, Clone)]
pub struct Comparison {
    /// Which cell.
    pub id: CellId,
    /// Reference count.
    pub reference: Option<CellCount>,
    /// This run's count.
    pub current: Option<CellCount>,
    /// One-sided bounds (lower, upper) of `current - reference` rate, each at the report's
    /// confidence.
    pub bounds: Option<(f64, f64)>,
    /// The verdict.
    pub status: Status,
}

impl Comparison {
    /// Whether the evaluation's configuration differs from the reference's (None when
    /// either key is unknown).
    pub fn config_changed(&self) -> Option<bool> {
        match (&self.reference, &self.current) {
            (Some(r), Some(c)) if !r.eval_key.is_empty() && !c.eval_key.is_empty() => {
                Some(r.eval_key != c.eval_key)
            }
            _ => None,
        }
    }
}

/// A whole comparison.
#[derive(Debug, Clone)]
pub struct Report {
    /// One-sided confidence of each cell's test.
    pub confidence: f64,
    /// Cells in sweep order, then reference-only cells in reference order.
    pub rows: Vec<Comparison>,
}

/// Checks a confidence level (0.5 < c < 1).
pub fn check_confidence(c: f64) -> Result<f64, HarnessError> {
    if c > 0.5 && c < 1.0 {
        Ok(c)
    } else {
        Err(HarnessError::Invalid {
            what: "--confidence".into(),
            value: c.to_string(),
            accepted: "a one-sided confidence level strictly between 0.5 and 1, e.g. 0.95".into(),
        })
    }
}

/// Compares this run's cells with the reference's at one-sided `confidence`.
pub fn compare(
    reference: &[CellCount],
    current: &[CellCount],
    confidence: f64,
) -> Result<Report, HarnessError> {
    let z = normal_quantile(check_confidence(confidence)?);
    let by_id: HashMap<&CellId, &CellCount> = reference.iter().map(|c| (&c.id, c)).collect();
    let current_ids: HashSet<&CellId> = current.iter().map(|c| &c.id).collect();
    let mut rows = Vec::new();
    for c in current {
        let row = match by_id.get(&c.id) {
            None => Comparison {
                id: c.id.clone(),
                reference: None,
                current: Some(c.clone()),
                bounds: None,
                status: Status::New,
            },
            Some(r) => {
                let (lo, hi) =
                    rate_diff_interval(r.successes, r.episodes, c.successes, c.episodes, z);
                let status = if hi < 0.0 {
                    Status::Drop
                } else if lo > 0.0 {
                    Status::Improved
                } else {
                    Status::Ok
                };
                Comparison {
                    id: c.id.clone(),
                    reference: Some((*r).clone()),
                    current: Some(c.clone()),
                    bounds: Some((lo, hi)),
                    status,
                }
            }
        };
        rows.push(row);
    }
    for r in reference {
        if !current_ids.contains(&r.id) {
            rows.push(Comparison {
                id: r.id.clone(),
                reference: Some(r.clone()),
                current: None,
                bounds: None,
                status: Status::Missing,
            });
        }
    }
    Ok(Report { confidence, rows })
}

/// A cell count as printed: `successes/episodes (rate%)`, `—` for none.
pub fn count_cell(c: Option<&CellCount>) -> String {
    match c {
        Some(c) => format!("{}/{} ({:.1}%)", c.successes, c.episodes, 100.0 * c.rate()),
        None => "—".into(),
    }
}

fn signed_pp(x: f64) -> String {
    format!("{:+.1}", 100.0 * x)
}

impl Report {
    /// Cells with this status.
    pub fn count(&self, status: Status) -> usize {
        self.rows.iter().filter(|r| r.status == status).count()
    }

    /// Whether any cell fails the check (DROP or MISSING).
    pub fn failed(&self) -> bool {
        self.rows.iter().any(|r| r.status.fails())
    }

    /// One line: the counts by status.
    pub fn summary(&self) -> String {
        format!(
            "{} cells: {} DROP, {} MISSING, {} improved, {} ok, {} new",
            self.rows.len(),
            self.count(Status::Drop),
            self.count(Status::Missing),
            self.count(Status::Improved),
            self.count(Status::Ok),
            self.count(Status::New)
        )
    }

    fn table_of<'a>(&self, rows: impl Iterator<Item = &'a Comparison>) -> String {
        let pc = 100.0 * self.confidence;
        let mut s = format!(
            "| task | variant | demos | seed | reference | current | Δ (points) | {pc:.0}% bounds of Δ | config | status |\n\
             |---|---|---:|---:|---:|---:|---:|---:|---|---|\n"
        );
        for r in rows {
            let delta = match (&r.reference, &r.current) {
                (Some(a), Some(b)) => signed_pp(b.rate() - a.rate()),
                _ => "—".into(),
            };
            let bounds = r
                .bounds
                .map(|(lo, hi)| format!("[{}, {}]", signed_pp(lo), signed_pp(hi)))
                .unwrap_or_else(|| "—".into());
            let config = match r.config_changed() {
                Some(true) => "changed",
                Some(false) => "same",
                None => "—",
            };
            s.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
                r.id.task,
                r.id.variant.replace('|', "\\|"),
                r.id.n_demos,
                r.id.seed,
                count_cell(r.reference.as_ref()),
                count_cell(r.current.as_ref()),
                delta,
                bounds,
                config,
                r.status.label()
            ));
        }
        s
    }

    /// The Markdown table of every cell, with a legend.
    pub fn markdown(&self) -> String {
        let pc = 100.0 * self.confidence;
        let mut s = self.table_of(self.rows.iter());
        s.push_str(&format!(
            "\nΔ: current minus reference success rate. Bounds: one-sided {pc:.0}% bounds of Δ \
             (Newcombe's hybrid score interval from both cells' Wilson intervals). DROP: upper \
             bound below 0 (fails); improved: lower bound above 0; MISSING: in the reference, \
             not in this sweep (fails); new: not in the reference (unchecked). config: whether \
             the evaluation's content key (resolved training config, dataset, inference \
             overrides, rollout) matches the reference's.\n"
        ));
        s
    }

    /// The table of the failing cells only (empty when none fails).
    pub fn failures_markdown(&self) -> String {
        if !self.failed() {
            return String::new();
        }
        self.table_of(self.rows.iter().filter(|r| r.status.fails()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::regress::reference::tests::cell;

    #[test]
    fn drops_improvements_missing_and_new() {
        let reference = vec![
            cell("a", "SegDiff", 9, 10),
            cell("a", "DP", 6, 10),
            cell("a", "RAND", 1, 10),
            cell("b", "SegDiff", 10, 10),
            cell("b", "gone", 5, 10),
        ];
        let current = vec![
            cell("a", "SegDiff", 5, 10),  // 90% -> 50%: significant at 10 a side
            cell("a", "DP", 3, 10),       // 60% -> 30%: within the noise
            cell("a", "RAND", 9, 10),     // 10% -> 90%: improved
            cell("b", "SegDiff", 10, 10), // identical
            cell("b", "added", 4, 10),
        ];
        let r = compare(&reference, &current, 0.95).unwrap();
        let st: Vec<(&str, Status)> = r
            .rows
            .iter()
            .map(|c| (c.id.variant.as_str(), c.status))
            .collect();
        assert_eq!(
            st,
            [
                ("SegDiff", Status::Drop),
                ("DP", Status::Ok),
                ("RAND", Status::Improved),
                ("SegDiff", Status::Ok),
                ("added", Status::New),
                ("gone", Status::Missing),
            ]
        );
        assert!(r.failed());
        assert_eq!(
            r.summary(),
            "6 cells: 1 DROP, 1 MISSING, 1 improved, 2 ok, 1 new"
        );
        let fails = r.failures_markdown();
        assert_eq!(fails.lines().count(), 4, "{fails}");
        assert!(
            fails.contains("| a | SegDiff | 20 | 0 | 9/10 (90.0%) | 5/10 (50.0%) | -40.0 |"),
            "{fails}"
        );
        // 60% -> 30% is a drop once both sides have 100 episodes.
        let r = compare(
            &[cell("a", "DP", 60, 100)],
            &[cell("a", "DP", 30, 100)],
            0.95,
        )
        .unwrap();
        assert_eq!(r.rows[0].status, Status::Drop);
        // And 90% -> 50% at 10 a side passes at 99.9%.
        let r = compare(&[cell("a", "S", 9, 10)], &[cell("a", "S", 5, 10)], 0.999).unwrap();
        assert_eq!(r.rows[0].status, Status::Ok);
        assert!(!r.failed());
        let e = compare(&[], &[], 1.0).unwrap_err().to_string();
        assert!(
            e.contains("--confidence") && e.contains("between 0.5 and 1"),
            "{e}"
        );
    }

    #[test]
    fn config_column_compares_keys() {
        let mut c = cell("a", "S", 9, 10);
        let r = compare(&[c.clone()], &[c.clone()], 0.95).unwrap();
        assert_eq!(r.rows[0].config_changed(), Some(false));
        c.eval_key = "fedcba9876543210".into();
        let r = compare(&[cell("a", "S", 9, 10)], &[c], 0.95).unwrap();
        assert_eq!(r.rows[0].config_changed(), Some(true));
        assert!(r.markdown().contains("| changed | ok |"));
    }
}
