//! The per-cell comparison of a run with its reference (DROP / ok / improved / MISSING /
//! new) and its Markdown tables.
//!
//! Each cell present on both sides gets a one-sided p-value of "this run is worse": the exact
//! paired test ([`super::exact::mcnemar_drop_p`]) when both sides kept per-episode outcomes of
//! the same evaluation seeds, else (a legacy reference, or different seeds) the unpaired test
//! given by Newcombe's hybrid score interval of the rate difference, inverted to the
//! confidence at which its upper bound reaches zero. The cells are one family: Holm's rule at
//! family-wise level `1 - confidence` decides which p-values are DROPs, so adding cells does
//! not add false alarms. Improvements are found the same way with the opposite p-values.

use std::collections::{HashMap, HashSet};

use super::exact::{holm, mcnemar_drop_p};
use super::reference::{CellCount, CellId};
use crate::error::HarnessError;
use crate::stats::{normal_quantile, rate_diff_interval};

/// Default family-wise confidence of the drop test (family-wise false-alarm rate 5%).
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

/// Which test a cell got.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CellTest {
    /// Exact paired test on the same seeds: `lost` episodes solved only by the reference,
    /// `gained` solved only by this run.
    Paired {
        /// Solved by the reference, failed now.
        lost: usize,
        /// Failed by the reference, solved now.
        gained: usize,
    },
    /// Newcombe's unpaired interval (no per-episode outcomes on one side, or other seeds).
    Unpaired,
}

impl CellTest {
    /// As printed.
    pub fn describe(self) -> String {
        match self {
            CellTest::Paired { lost, gained } => format!("paired: -{lost} / +{gained}"),
            CellTest::Unpaired => "unpaired (Newcombe)".into(),
        }
    }

    /// Whether every episode had the same outcome on both sides.
    pub fn identical(self) -> bool {
        matches!(self, CellTest::Paired { lost: 0, gained: 0 })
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
    /// The test used (cells on both sides only).
    pub test: Option<CellTest>,
    /// One-sided p-value that this run is worse.
    pub p_drop: Option<f64>,
    /// One-sided p-value that this run is better.
    pub p_improve: Option<f64>,
    /// Holm's level this cell's drop p-value was compared with (its rank in the family).
    pub holm_level: Option<f64>,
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
    /// Family-wise confidence (the family-wise false-alarm rate is `1 - confidence`).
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
            accepted: "a family-wise confidence level strictly between 0.5 and 1, e.g. 0.95".into(),
        })
    }
}

/// One-sided p-value that `cur` is below `refc` from Newcombe's interval: the `1 - c` at
/// which the one-sided upper bound of `cur - ref` at confidence `c` reaches zero (found by
/// bisection; the bound widens monotonically with `c`). 1 when `cur` is not below.
pub fn newcombe_drop_p(refc: &CellCount, cur: &CellCount) -> f64 {
    if cur.rate() >= refc.rate() {
        return 1.0;
    }
    let hi = |c: f64| {
        rate_diff_interval(
            refc.successes,
            refc.episodes,
            cur.successes,
            cur.episodes,
            normal_quantile(c),
        )
        .1
    };
    let (mut lo_c, mut hi_c) = (0.5, 1.0 - 1e-12);
    if hi(hi_c) < 0.0 {
        return 1.0 - hi_c;
    }
    for _ in 0..80 {
        let mid = 0.5 * (lo_c + hi_c);
        if hi(mid) < 0.0 {
            lo_c = mid;
        } else {
            hi_c = mid;
        }
    }
    1.0 - 0.5 * (lo_c + hi_c)
}

/// The test of one cell present on both sides: (test, p of a drop, p of an improvement).
fn test_cell(r: &CellCount, c: &CellCount) -> (CellTest, f64, f64) {
    match (&r.outcomes, &c.outcomes) {
        (Some(a), Some(b)) if a.pairs_with(b) => {
            let lost = a
                .success
                .iter()
                .zip(&b.success)
                .filter(|(x, y)| **x && !**y)
                .count();
            let gained = a
                .success
                .iter()
                .zip(&b.success)
                .filter(|(x, y)| !**x && **y)
                .count();
            (
                CellTest::Paired { lost, gained },
                mcnemar_drop_p(lost, gained),
                mcnemar_drop_p(gained, lost),
            )
        }
        _ => (
            CellTest::Unpaired,
            newcombe_drop_p(r, c),
            newcombe_drop_p(c, r),
        ),
    }
}

/// Holm's level of each p-value (its rank's `alpha / (m - rank)`).
fn holm_levels(p: &[f64], alpha: f64) -> Vec<f64> {
    let m = p.len();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&a, &b| p[a].total_cmp(&p[b]).then(a.cmp(&b)));
    let mut levels = vec![alpha; m];
    for (rank, &i) in order.iter().enumerate() {
        levels[i] = alpha / (m - rank) as f64;
    }
    levels
}

/// Compares this run's cells with the reference's; `confidence` is family-wise over the
/// cells present on both sides (Holm).
pub fn compare(
    reference: &[CellCount],
    current: &[CellCount],
    confidence: f64,
) -> Result<Report, HarnessError> {
    let alpha = 1.0 - check_confidence(confidence)?;
    let by_id: HashMap<&CellId, &CellCount> = reference.iter().map(|c| (&c.id, c)).collect();
    let current_ids: HashSet<&CellId> = current.iter().map(|c| &c.id).collect();
    let mut rows = Vec::new();
    for c in current {
        let row = match by_id.get(&c.id) {
            None => Comparison {
                id: c.id.clone(),
                reference: None,
                current: Some(c.clone()),
                test: None,
                p_drop: None,
                p_improve: None,
                holm_level: None,
                status: Status::New,
            },
            Some(r) => {
                let (test, p_drop, p_improve) = test_cell(r, c);
                Comparison {
                    id: c.id.clone(),
                    reference: Some((*r).clone()),
                    current: Some(c.clone()),
                    test: Some(test),
                    p_drop: Some(p_drop),
                    p_improve: Some(p_improve),
                    holm_level: None,
                    status: Status::Ok,
                }
            }
        };
        rows.push(row);
    }
    // Holm over the family of compared cells, once for drops and once for improvements.
    let family: Vec<usize> = (0..rows.len())
        .filter(|&i| rows[i].p_drop.is_some())
        .collect();
    let drops: Vec<f64> = family.iter().filter_map(|&i| rows[i].p_drop).collect();
    let gains: Vec<f64> = family.iter().filter_map(|&i| rows[i].p_improve).collect();
    let (drop_hit, gain_hit) = (holm(&drops, alpha), holm(&gains, alpha));
    let levels = holm_levels(&drops, alpha);
    for (k, &i) in family.iter().enumerate() {
        rows[i].holm_level = Some(levels[k]);
        rows[i].status = if drop_hit[k] {
            Status::Drop
        } else if gain_hit[k] {
            Status::Improved
        } else {
            Status::Ok
        };
    }
    for r in reference {
        if !current_ids.contains(&r.id) {
            rows.push(Comparison {
                id: r.id.clone(),
                reference: Some(r.clone()),
                current: None,
                test: None,
                p_drop: None,
                p_improve: None,
                holm_level: None,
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
        let mut s = String::from(
            "| task | variant | demos | seed | reference | current | Δ (points) | test | p (drop) | Holm level | config | status |\n\
             |---|---|---:|---:|---:|---:|---:|---|---:|---:|---|---|\n",
        );
        let num = |x: Option<f64>| match x {
            Some(p) if p < 1e-4 => format!("{p:.1e}"),
            Some(p) => format!("{p:.4}"),
            None => "—".into(),
        };
        for r in rows {
            let delta = match (&r.reference, &r.current) {
                (Some(a), Some(b)) => signed_pp(b.rate() - a.rate()),
                _ => "—".into(),
            };
            let test = r.test.map(CellTest::describe).unwrap_or_else(|| "—".into());
            let config = match r.config_changed() {
                Some(true) => "changed",
                Some(false) => "same",
                None => "—",
            };
            s.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
                r.id.task,
                r.id.variant.replace('|', "\\|"),
                r.id.n_demos,
                r.id.seed,
                count_cell(r.reference.as_ref()),
                count_cell(r.current.as_ref()),
                delta,
                test,
                num(r.p_drop),
                num(r.holm_level),
                config,
                r.status.label()
            ));
        }
        s
    }

    /// The Markdown table of every cell, with a legend.
    pub fn markdown(&self) -> String {
        let alpha = ((1.0 - self.confidence) * 1e9).round() / 1e9;
        let mut s = self.table_of(self.rows.iter());
        s.push_str(&format!(
            "\nΔ: current minus reference success rate. test: `paired` compares episode i of \
             both sides (same env seed); -lost / +gained count the episodes solved by only one \
             side, and p (drop) is the exact one-sided McNemar p-value P(Bin(lost + gained, \
             1/2) >= lost); `unpaired` (a side without per-episode outcomes) inverts \
             Newcombe's interval. DROP: rejected by Holm's rule at family-wise level {alpha} \
             over the cells above (each p compared with its Holm level); fails. improved: the \
             same rule on the opposite p-values. MISSING: in the reference, not in this sweep \
             (fails); new: not in the reference (unchecked). config: whether the \
             evaluation's content key (resolved training config, dataset, inference \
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
    use crate::regress::reference::tests::{cell, paired};

    fn statuses(r: &Report) -> Vec<(&str, Status)> {
        r.rows
            .iter()
            .map(|c| (c.id.variant.as_str(), c.status))
            .collect()
    }

    #[test]
    fn paired_cells_use_only_discordant_episodes() {
        // 20 episodes; the current side loses episodes 0..6 and gains none: p = 2^-6.
        let reference = paired("a", "SegDiff", "11111111110000000000");
        let current = paired("a", "SegDiff", "00000011110000000000");
        let r = compare(std::slice::from_ref(&reference), &[current], 0.95).unwrap();
        assert_eq!(
            r.rows[0].test,
            Some(CellTest::Paired { lost: 6, gained: 0 })
        );
        assert!((r.rows[0].p_drop.unwrap() - 1.0 / 64.0).abs() < 1e-12);
        assert_eq!(r.rows[0].status, Status::Drop);
        // The same counts (10/20 -> 4/20) with outcomes swapped around: 6 lost and 0 gained
        // is a drop, 8 lost and 2 gained is weaker evidence (p = 56/1024 > 0.05).
        let shuffled = paired("a", "SegDiff", "00110000001100000000");
        let r = compare(std::slice::from_ref(&reference), &[shuffled], 0.95).unwrap();
        assert_eq!(
            r.rows[0].test,
            Some(CellTest::Paired { lost: 8, gained: 2 })
        );
        assert_eq!(r.rows[0].status, Status::Ok);
        // Identical outcomes: nothing to see, whatever the rate.
        let r = compare(
            std::slice::from_ref(&reference),
            std::slice::from_ref(&reference),
            0.95,
        )
        .unwrap();
        assert!(r.rows[0].test.unwrap().identical());
        assert_eq!(r.rows[0].p_drop, Some(1.0));
        assert!(!r.failed());
        // Other seeds: no pairing, the unpaired fallback.
        let mut other = reference.clone();
        other.outcomes.as_mut().unwrap().seed_base = 7;
        let r = compare(&[reference], &[other], 0.95).unwrap();
        assert_eq!(r.rows[0].test, Some(CellTest::Unpaired));
    }

    #[test]
    fn holm_makes_the_family_wise_rule() {
        // Two cells, each p = 2^-5 = 0.031: alone each is a drop at 0.05, but the smaller is
        // compared with 0.025 under Holm, so neither is.
        let r5 = "11111000000000000000";
        let c5 = "00000000000000000000";
        let reference = vec![paired("a", "X", r5), paired("b", "X", r5)];
        let current = vec![paired("a", "X", c5), paired("b", "X", c5)];
        let r = compare(&reference, &current, 0.95).unwrap();
        assert_eq!(r.count(Status::Drop), 0);
        assert!((r.rows[0].holm_level.unwrap() - 0.025).abs() < 1e-12);
        let r = compare(&reference[..1], &current[..1], 0.95).unwrap();
        assert_eq!(r.count(Status::Drop), 1);
        // A strong drop beside a weak one: the strong one is rejected at alpha / 2, then the
        // weak one is compared with alpha itself.
        let r6 = "11111100000000000000";
        let reference = vec![paired("a", "X", r6), paired("b", "X", r5)];
        let current = vec![paired("a", "X", c5), paired("b", "X", c5)];
        let r = compare(&reference, &current, 0.95).unwrap();
        assert_eq!(statuses(&r), [("X", Status::Drop), ("X", Status::Drop)]);
    }

    #[test]
    fn unpaired_fallback_missing_and_new() {
        let reference = vec![
            cell("a", "SegDiff", 90, 100),
            cell("a", "DP", 6, 10),
            cell("a", "RAND", 1, 100),
            cell("b", "SegDiff", 10, 10),
            cell("b", "gone", 5, 10),
        ];
        let current = vec![
            cell("a", "SegDiff", 50, 100), // 90% -> 50% at 100 a side: a drop
            cell("a", "DP", 3, 10),        // 60% -> 30% at 10 a side: within the noise
            cell("a", "RAND", 90, 100),    // 1% -> 90%: improved
            cell("b", "SegDiff", 10, 10),  // identical
            cell("b", "added", 4, 10),
        ];
        let r = compare(&reference, &current, 0.95).unwrap();
        assert_eq!(
            statuses(&r),
            [
                ("SegDiff", Status::Drop),
                ("DP", Status::Ok),
                ("RAND", Status::Improved),
                ("SegDiff", Status::Ok),
                ("added", Status::New),
                ("gone", Status::Missing),
            ]
        );
        assert!(r.rows[0].test == Some(CellTest::Unpaired));
        assert!(r.failed());
        assert_eq!(
            r.summary(),
            "6 cells: 1 DROP, 1 MISSING, 1 improved, 2 ok, 1 new"
        );
        let fails = r.failures_markdown();
        assert_eq!(fails.lines().count(), 4, "{fails}");
        assert!(
            fails.contains("| a | SegDiff | 20 | 0 | 90/100 (90.0%) | 50/100 (50.0%) | -40.0 |"),
            "{fails}"
        );
        let e = compare(&[], &[], 1.0).unwrap_err().to_string();
        assert!(
            e.contains("--confidence") && e.contains("between 0.5 and 1"),
            "{e}"
        );
    }

    #[test]
    fn newcombe_p_value_inverts_the_interval() {
        let (a, b) = (cell("a", "S", 60, 100), cell("a", "S", 45, 100));
        let p = newcombe_drop_p(&a, &b);
        // At confidence 1 - p the upper bound sits at zero.
        let (_, hi) = rate_diff_interval(60, 100, 45, 100, normal_quantile(1.0 - p));
        assert!(hi.abs() < 1e-9, "{p} {hi}");
        assert!(p > 0.01 && p < 0.05, "{p}");
        assert_eq!(newcombe_drop_p(&b, &a), 1.0);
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
