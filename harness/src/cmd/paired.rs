//! Paired comparisons of evaluations, episode by episode: `segbench table DIR --paired A,B`
//! (two rows of a sweep) and `segbench paired A B` (two eval_info.json files).
//!
//! Every evaluation runs the held-out episode seeds 100000 + i, so two rows of a sweep that
//! share a task, demo count and training seed ran the same episodes: episode i of one against
//! episode i of the other. What decides between them is the discordant pairs (solved by one
//! only); the exact two-sided McNemar test is the binomial test of those at 1/2, the test
//! behind every "confirmed / refuted / inside noise" in the reference reports. It reuses the
//! regression gate's binomial tail ([`crate::regress::exact`]).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use segbench_core::EpisodeRecord;

use crate::atomic::write_atomic;
use crate::error::HarnessError;
use crate::regress::exact::binom_upper_tail;
use crate::results::{read_result, EvalInfo, SweepResults, EVAL_INFO};

/// The paired comparisons' file in a sweep directory.
pub const PAIRED_FILE: &str = "paired.md";

/// Paired outcomes of two evaluations over the episodes both ran.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PairedCount {
    /// Episodes both ran.
    pub episodes: usize,
    /// Successes of A on them.
    pub a_successes: usize,
    /// Successes of B on them.
    pub b_successes: usize,
    /// Episodes only A solved.
    pub a_only: usize,
    /// Episodes only B solved.
    pub b_only: usize,
    /// Episodes of either side without a partner (different episode seeds), left out.
    pub unpaired: usize,
}

impl PairedCount {
    /// Pairs two evaluations' episodes by episode seed.
    pub fn of(a: &[EpisodeRecord], b: &[EpisodeRecord]) -> Self {
        let b_by_seed: BTreeMap<u64, bool> = b.iter().map(|e| (e.seed, e.success)).collect();
        let mut c = PairedCount::default();
        for e in a {
            match b_by_seed.get(&e.seed) {
                Some(&sb) => c.add(e.success, sb),
                None => c.unpaired += 1,
            }
        }
        c.unpaired += b.len() - c.episodes;
        c
    }

    fn add(&mut self, a: bool, b: bool) {
        self.episodes += 1;
        self.a_successes += usize::from(a);
        self.b_successes += usize::from(b);
        self.a_only += usize::from(a && !b);
        self.b_only += usize::from(b && !a);
    }

    /// The sum of two counts (pooling cells).
    pub fn plus(self, o: PairedCount) -> PairedCount {
        PairedCount {
            episodes: self.episodes + o.episodes,
            a_successes: self.a_successes + o.a_successes,
            b_successes: self.b_successes + o.b_successes,
            a_only: self.a_only + o.a_only,
            b_only: self.b_only + o.b_only,
            unpaired: self.unpaired + o.unpaired,
        }
    }

    /// Exact two-sided McNemar p-value: `P(|X - n/2| >= |a_only - n/2|)`, `X ~ Bin(n, 1/2)`
    /// with `n` the discordant pairs; 1 when there are none.
    pub fn p_value(&self) -> f64 {
        let n = self.a_only + self.b_only;
        if n == 0 {
            return 1.0;
        }
        (2.0 * binom_upper_tail(self.a_only.max(self.b_only), n, 0.5)).min(1.0)
    }

    fn rate(successes: usize, episodes: usize) -> f64 {
        if episodes == 0 {
            0.0
        } else {
            100.0 * successes as f64 / episodes as f64
        }
    }

    /// `A 72.0% | B 46.2% | A only | B only | p` cells of a Markdown row.
    fn cells(&self) -> String {
        format!(
            "{} | {:.1}% | {:.1}% | {} | {} | {}",
            self.episodes,
            Self::rate(self.a_successes, self.episodes),
            Self::rate(self.b_successes, self.episodes),
            self.a_only,
            self.b_only,
            format_p(self.p_value())
        )
    }
}

/// Three significant digits (printf's `%.3g`), as the reports quote p-values.
pub fn format_p(p: f64) -> String {
    if p >= 0.001 {
        let decimals = (2 - p.log10().floor() as i32).max(0) as usize;
        let s = format!("{p:.decimals$}");
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        }
    } else {
        format!("{p:.2e}")
    }
}

/// Per task (in the sweep's task order) and pooled, the paired counts of rows `a` and `b`
/// of a sweep: cells matched by task, demo count and training seed, episodes by seed.
pub fn sweep_pairs(
    root: &Path,
    res: &SweepResults,
    a: &str,
    b: &str,
) -> Result<Vec<(String, PairedCount)>, HarnessError> {
    for v in [a, b] {
        if !res.variants.iter().any(|x| x == v) {
            return Err(HarnessError::Invalid {
                what: "--paired row".into(),
                value: v.to_string(),
                accepted: format!("a row of this sweep: {}", res.variants.join(", ")),
            });
        }
    }
    let episodes = |variant: &str| -> Result<BTreeMap<_, Vec<EpisodeRecord>>, HarnessError> {
        let mut out = BTreeMap::new();
        for r in res.records.iter().filter(|r| r.job.variant == variant) {
            let info: EvalInfo = read_result(&root.join(&r.dir).join(EVAL_INFO))?;
            out.insert(
                (r.job.task.clone(), r.job.n_demos, r.job.seed),
                info.per_episode,
            );
        }
        Ok(out)
    };
    let (ea, eb) = (episodes(a)?, episodes(b)?);
    let mut per_task: BTreeMap<&str, PairedCount> = BTreeMap::new();
    for (key, a_eps) in &ea {
        if let Some(b_eps) = eb.get(key) {
            let c = PairedCount::of(a_eps, b_eps);
            let t = per_task.entry(key.0.as_str()).or_default();
            *t = t.plus(c);
        }
    }
    if per_task.values().all(|c| c.episodes == 0) {
        return Err(HarnessError::Invalid {
            what: "--paired rows".into(),
            value: format!("{a},{b}"),
            accepted: "two rows that evaluated a common (task, demos, seed) cell on the same \
                       episode seeds"
                .into(),
        });
    }
    let mut rows: Vec<(String, PairedCount)> = res
        .tasks
        .iter()
        .filter_map(|t| per_task.get(t.as_str()).map(|c| (t.clone(), *c)))
        .collect();
    let pooled = rows
        .iter()
        .fold(PairedCount::default(), |acc, (_, c)| acc.plus(*c));
    rows.push(("pooled".into(), pooled));
    Ok(rows)
}

/// One comparison as a Markdown section.
pub fn markdown(a: &str, b: &str, rows: &[(String, PairedCount)]) -> String {
    let pooled = rows.last().map(|r| r.1).unwrap_or_default();
    let mut s = format!("### {a} vs {b} ({} paired episodes", pooled.episodes);
    if pooled.unpaired > 0 {
        let _ = write!(s, ", {} unpaired left out", pooled.unpaired);
    }
    s.push_str(")\n\n");
    let _ = writeln!(
        s,
        "| Task | n | {a} | {b} | {a} only | {b} only | exact McNemar p |"
    );
    s.push_str("|---|---|---|---|---|---|---|\n");
    for (task, c) in rows {
        let _ = writeln!(s, "| {} | {} |", task.trim_end_matches("-v0"), c.cells());
    }
    s
}

/// Splits `A,B` into two row labels of `labels` (the table's variants). A label may hold a
/// comma: every comma is tried as the separator, and the one split whose two sides are
/// both labels is taken; with none, a spec with one comma splits there (the unknown row is
/// then named by [`paired_markdown`]); two such splits are an ambiguity, an error naming both.
pub fn parse_pair(spec: &str, labels: &[String]) -> Result<(String, String), HarnessError> {
    let bad = |why: String| HarnessError::Invalid {
        what: "--paired".into(),
        value: spec.to_string(),
        accepted: format!(
            "two row labels separated by a comma, e.g. --paired SegDiff,RAND{why}; this \
             table's rows: {}",
            labels.join(" | ")
        ),
    };
    let splits: Vec<(String, String)> = spec
        .match_indices(',')
        .map(|(i, _)| {
            (
                spec[..i].trim().to_string(),
                spec[i + 1..].trim().to_string(),
            )
        })
        .filter(|(a, b)| !a.is_empty() && !b.is_empty())
        .collect();
    let known: Vec<&(String, String)> = splits
        .iter()
        .filter(|(a, b)| labels.contains(a) && labels.contains(b))
        .collect();
    match (known.as_slice(), splits.as_slice()) {
        ([one], _) => Ok((*one).clone()),
        ([], [only]) if spec.matches(',').count() == 1 => Ok(only.clone()),
        ([], _) => Err(bad(String::new())),
        (many, _) => Err(bad(format!(
            " (ambiguous: {})",
            many.iter()
                .map(|(a, b)| format!("`{a}` vs `{b}`"))
                .collect::<Vec<_>>()
                .join(" or ")
        ))),
    }
}

/// `segbench table DIR --paired A,B ...`: every comparison, printed and written to
/// [`PAIRED_FILE`]. The pairs were parsed before any file was read.
pub fn write_paired(
    root: &Path,
    res: &SweepResults,
    pairs: &[(String, String)],
) -> Result<String, HarnessError> {
    let md = paired_markdown(root, res, pairs)?;
    write_paired_file(root, &md)?;
    Ok(md)
}

/// Every comparison as one Markdown document, writing nothing: an unknown row or two rows
/// without a common cell is an error here, before the caller writes any file.
pub fn paired_markdown(
    root: &Path,
    res: &SweepResults,
    pairs: &[(String, String)],
) -> Result<String, HarnessError> {
    let mut md = String::from(
        "# Paired comparisons (episode by episode; exact two-sided McNemar test of the \
         discordant pairs)\n",
    );
    for (a, b) in pairs {
        md.push('\n');
        md.push_str(&markdown(a, b, &sweep_pairs(root, res, a, b)?));
    }
    Ok(md)
}

/// Writes [`PAIRED_FILE`] atomically.
pub fn write_paired_file(root: &Path, md: &str) -> Result<(), HarnessError> {
    write_atomic(&root.join(PAIRED_FILE), md.as_bytes())
}

/// `segbench paired A B`: two eval_info.json files (or their directories) compared.
pub fn run_files(a: &Path, b: &Path) -> Result<(), HarnessError> {
    let read = |p: &Path| -> Result<EvalInfo, HarnessError> {
        let file = if p.is_dir() {
            p.join(EVAL_INFO)
        } else {
            p.to_path_buf()
        };
        read_result(&file)
    };
    let (ia, ib) = (read(a)?, read(b)?);
    if ia.task != ib.task {
        return Err(HarnessError::Invalid {
            what: "second evaluation's task".into(),
            value: ib.task,
            accepted: format!("the first's ({}): paired episodes share a task", ia.task),
        });
    }
    let c = PairedCount::of(&ia.per_episode, &ib.per_episode);
    if c.episodes == 0 {
        return Err(HarnessError::Invalid {
            what: "episode seeds".into(),
            value: "none in common".into(),
            accepted: "two evaluations of the same held-out episodes (seeds 100000 + i)".into(),
        });
    }
    let (na, nb) = (a.display().to_string(), b.display().to_string());
    print!("{}", markdown("A", "B", &[(ia.task.clone(), c)]));
    println!("\nA = {na}\nB = {nb}");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn eps(outcomes: &[(u64, bool)]) -> Vec<EpisodeRecord> {
        outcomes
            .iter()
            .map(|&(seed, success)| EpisodeRecord {
                seed,
                success,
                steps: 1,
                episode_return: 0.0,
                wall_s: 0.0,
                mean_latency_ms: 0.0,
                counters: Default::default(),
            })
            .collect()
    }

    #[test]
    fn episodes_pair_by_seed_and_the_p_value_is_the_exact_two_sided_test() {
        let a = eps(&[(1, true), (2, true), (3, false), (4, true), (9, true)]);
        let b = eps(&[(4, false), (3, true), (2, true), (1, false), (7, false)]);
        let c = PairedCount::of(&a, &b);
        assert_eq!(
            c,
            PairedCount {
                episodes: 4,
                a_successes: 3,
                b_successes: 2,
                a_only: 2,
                b_only: 1,
                unpaired: 2,
            }
        );
        // 2 vs 1 discordant: P(|X - 1.5| >= 0.5), X ~ Bin(3, 1/2) = 1.
        assert_eq!(c.p_value(), 1.0);
        // 6 vs 0: 2 / 64; 18 vs 3 (the ablation report's delta-all row on package): 0.0015.
        let only = |a_only, b_only| PairedCount {
            a_only,
            b_only,
            ..Default::default()
        };
        assert!((only(6, 0).p_value() - 2.0 / 64.0).abs() < 1e-12);
        assert!((only(0, 6).p_value() - 2.0 / 64.0).abs() < 1e-12);
        assert_eq!(format_p(only(18, 3).p_value()), "0.00149");
        assert_eq!(only(0, 0).p_value(), 1.0);
        assert_eq!(format_p(only(19, 1).p_value()), "4.01e-5");
        assert_eq!(format_p(0.5), "0.5");
        assert_eq!(format_p(0.652), "0.652");
    }

    #[test]
    fn pair_specs_are_two_labels_and_a_label_may_hold_a_comma() {
        let labels: Vec<String> = ["SegDiff", "RAND", "eta=0, L=10", "L=10", "eta=0"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let pair = |s: &str| parse_pair(s, &labels);
        assert_eq!(
            pair("SegDiff, RAND").unwrap(),
            ("SegDiff".into(), "RAND".into())
        );
        assert_eq!(
            pair("SegDiff,eta=0, L=10 ").unwrap(),
            ("SegDiff".into(), "eta=0, L=10".into())
        );
        // One comma, unknown rows: split there (the table names the unknown row later).
        assert_eq!(pair("a,b").unwrap(), ("a".into(), "b".into()));
        for bad in ["SegDiff", "SegDiff,", ",RAND", "a,b,c"] {
            let e = pair(bad).unwrap_err().to_string();
            assert!(
                e.contains(bad)
                    && e.contains("--paired SegDiff,RAND")
                    && e.contains("RAND | eta=0, L=10"),
                "{e}"
            );
        }
        // Two splits that both name rows are refused, naming both.
        let mut more = labels.clone();
        more.extend(["L=10,RAND".to_string(), "eta=0,L=10".to_string()]);
        let e = parse_pair("eta=0,L=10,RAND", &more)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("ambiguous") && e.contains("`eta=0` vs `L=10,RAND`"),
            "{e}"
        );
    }
}
