//! `segbench table`: success tables shaped like the paper's, from a sweep's results.
//!
//! Reads every `eval_info.json` under a sweep's output directory through
//! [`crate::results::load_results`] (its `sweep_job` block names the variant, task, demo
//! count and training seed), and aggregates: rows are
//! variants (method or ablation; `(N demos)` is appended when the sweep has several demo
//! counts), columns are tasks, `Avg` last. A cell is the mean +- sample std over training
//! seeds of the per-seed success rate, with a 95% Wilson interval on the seeds' episodes
//! pooled; `Avg` is the mean over tasks, +- the std over seeds of the per-seed task average,
//! with a 95% percentile-bootstrap interval over tasks (seeded, so reruns print the same
//! numbers; with a single task, that task's Wilson interval). Fractions in data (CSV),
//! percent in the printed Markdown, as DESIGN.md asks.

use std::collections::BTreeSet;
use std::path::Path;

use crate::atomic::write_atomic;
use crate::error::HarnessError;
use crate::results::{load_results, EvalRecord, PaperCell, SweepResults, EVAL_INFO, TABLE_FILES};
use crate::stats::{bootstrap_mean_ci, mean, std_dev, wilson, Z95};

/// Bootstrap resamples for the `Avg` interval.
pub const BOOTSTRAP_RESAMPLES: usize = 10_000;
/// Seed of the `Avg` bootstrap.
pub const BOOTSTRAP_SEED: u64 = 0;

/// One (row, task) cell.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    /// Training seeds and their success fractions, by seed.
    pub per_seed: Vec<(u64, f64)>,
    /// Mean over seeds (fraction).
    pub mean: f64,
    /// Sample std over seeds (0 with one seed).
    pub std: f64,
    /// Successes pooled over the seeds' episodes.
    pub successes: usize,
    /// Episodes pooled over seeds.
    pub episodes: usize,
    /// 95% Wilson interval of the pooled episodes.
    pub ci: (f64, f64),
}

/// The `Avg` cell of a row.
#[derive(Debug, Clone, PartialEq)]
pub struct AvgCell {
    /// Mean over the row's tasks of the task means (fraction).
    pub mean: f64,
    /// Std over the seeds shared by all those tasks of the per-seed task average.
    pub std: f64,
    /// Seeds the std is over.
    pub seeds: Vec<u64>,
    /// Tasks averaged.
    pub n_tasks: usize,
    /// Whether every table column has a value.
    pub complete: bool,
    /// 95% bootstrap interval over tasks.
    pub ci: (f64, f64),
}

/// A table row.
#[derive(Debug, Clone)]
pub struct Row {
    /// Printed label.
    pub label: String,
    /// Variant label.
    pub variant: String,
    /// Demo count.
    pub n_demos: usize,
    /// One cell per table task (None: no result).
    pub cells: Vec<Option<Cell>>,
    /// The average (None when the row has no cells).
    pub avg: Option<AvgCell>,
}

/// A results table.
#[derive(Debug, Clone)]
pub struct Table {
    /// Column task ids.
    pub tasks: Vec<String>,
    /// Rows.
    pub rows: Vec<Row>,
    /// The paper's numbers, printed after ours in their cells (the sweep's `[paper]`).
    pub paper: Vec<PaperCell>,
}

/// The cell of one (row, task): the records are that cell's training seeds.
pub fn cell_of(records: &[&EvalRecord]) -> Cell {
    let mut per_seed: Vec<(u64, f64)> = records.iter().map(|r| (r.job.seed, r.rate())).collect();
    per_seed.sort_by_key(|p| p.0);
    let rates: Vec<f64> = per_seed.iter().map(|p| p.1).collect();
    let successes = records.iter().map(|r| r.successes).sum();
    let episodes = records.iter().map(|r| r.episodes).sum();
    Cell {
        mean: mean(&rates),
        std: std_dev(&rates),
        ci: wilson(successes, episodes, Z95),
        per_seed,
        successes,
        episodes,
    }
}

/// One cell per task of `records` (None for a task without results).
pub fn cells_by_task(records: &[&EvalRecord], tasks: &[String]) -> Vec<Option<Cell>> {
    tasks
        .iter()
        .map(|t| {
            let rs: Vec<&EvalRecord> = records
                .iter()
                .copied()
                .filter(|r| &r.job.task == t)
                .collect();
            (!rs.is_empty()).then(|| cell_of(&rs))
        })
        .collect()
}

/// The `Avg` cell of a row's cells (None when no cell has results).
pub fn avg_of(cells: &[Option<Cell>]) -> Option<AvgCell> {
    let present: Vec<&Cell> = cells.iter().flatten().collect();
    if present.is_empty() {
        return None;
    }
    let means: Vec<f64> = present.iter().map(|c| c.mean).collect();
    let mut seeds: BTreeSet<u64> = present[0].per_seed.iter().map(|p| p.0).collect();
    for c in &present[1..] {
        let s: BTreeSet<u64> = c.per_seed.iter().map(|p| p.0).collect();
        seeds = seeds.intersection(&s).copied().collect();
    }
    let per_seed_avg: Vec<f64> = seeds
        .iter()
        .map(|s| {
            let v: Vec<f64> = present
                .iter()
                .filter_map(|c| c.per_seed.iter().find(|p| p.0 == *s).map(|p| p.1))
                .collect();
            mean(&v)
        })
        .collect();
    Some(AvgCell {
        mean: mean(&means),
        std: std_dev(&per_seed_avg),
        seeds: seeds.into_iter().collect(),
        n_tasks: present.len(),
        complete: present.len() == cells.len(),
        // A bootstrap over one task is degenerate: fall back to that task's Wilson interval.
        ci: if present.len() == 1 {
            present[0].ci
        } else {
            bootstrap_mean_ci(&means, BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED)
        },
    })
}

/// Aggregates records into a table with the given task and variant order (tasks or
/// variants missing from the orders are appended).
pub fn build_table(records: &[EvalRecord], tasks: &[String], variants: &[String]) -> Table {
    let mut tasks = tasks.to_vec();
    let mut variants = variants.to_vec();
    for r in records {
        if !tasks.contains(&r.job.task) {
            tasks.push(r.job.task.clone());
        }
        if !variants.contains(&r.job.variant) {
            variants.push(r.job.variant.clone());
        }
    }
    // Only columns with at least one result.
    tasks.retain(|t| records.iter().any(|r| &r.job.task == t));
    let demo_counts: BTreeSet<usize> = records.iter().map(|r| r.job.n_demos).collect();
    let many_demos = demo_counts.len() > 1;
    let mut rows = Vec::new();
    for v in &variants {
        for &n in &demo_counts {
            let mine: Vec<&EvalRecord> = records
                .iter()
                .filter(|r| &r.job.variant == v && r.job.n_demos == n)
                .collect();
            if mine.is_empty() {
                continue;
            }
            let cells = cells_by_task(&mine, &tasks);
            let avg = avg_of(&cells);
            rows.push(Row {
                label: if many_demos {
                    format!("{v} ({n} demos)")
                } else {
                    v.clone()
                },
                variant: v.clone(),
                n_demos: n,
                cells,
                avg,
            });
        }
    }
    Table {
        tasks,
        rows,
        paper: Vec::new(),
    }
}

fn pct(x: f64) -> String {
    format!("{:.1}", 100.0 * x)
}

fn bare_task(id: &str) -> &str {
    segbench_envs::registry::split_version(id)
        .map(|(n, _)| n)
        .unwrap_or(id)
}

/// Column headers: the bare task name (`lift_cube`), or the full id (`lift_cube-v1`) where
/// two versions of one task share the table, so their columns cannot be mistaken.
pub fn column_names(tasks: &[String]) -> Vec<String> {
    tasks
        .iter()
        .map(|t| {
            let bare = bare_task(t);
            let shared = tasks.iter().filter(|o| bare_task(o) == bare).count() > 1;
            if shared {
                t.clone()
            } else {
                bare.to_string()
            }
        })
        .collect()
}

/// `mean ± std [lo, hi]` in percent, without `± std` over fewer than two seeds.
fn format_stat(mean: f64, std: f64, n_seeds: usize, ci: (f64, f64)) -> String {
    let sd = if n_seeds >= 2 {
        format!(" ± {}", pct(std))
    } else {
        String::new()
    };
    format!(
        "{}{sd} [{:.0}, {:.0}]",
        pct(mean),
        100.0 * ci.0,
        100.0 * ci.1
    )
}

/// A cell as printed: `mean ± std [lo, hi]` in percent (no `±` with one seed).
pub fn format_cell(c: &Cell) -> String {
    format_stat(c.mean, c.std, c.per_seed.len(), c.ci)
}

/// The `Avg` cell as printed (`*` marks an average over only some of the tasks).
pub fn format_avg(a: &AvgCell) -> String {
    let mark = if a.complete { "" } else { "*" };
    format!("{}{mark}", format_stat(a.mean, a.std, a.seeds.len(), a.ci))
}

impl Table {
    /// The paper's number for row `r`'s cell of `task`, if the sweep gives one.
    pub fn paper_value(&self, r: &Row, task: &str) -> Option<f64> {
        self.paper
            .iter()
            .find(|p| p.variant == r.variant && p.task == task && p.n_demos == r.n_demos)
            .map(|p| p.success)
    }

    /// The Markdown table, with a legend.
    pub fn markdown(&self) -> String {
        let mut s = String::from("| Method |");
        for name in column_names(&self.tasks) {
            s.push_str(&format!(" {name} |"));
        }
        s.push_str(" Avg |\n|---|");
        for _ in &self.tasks {
            s.push_str("---:|");
        }
        s.push_str("---:|\n");
        for r in &self.rows {
            s.push_str(&format!("| {} |", r.label.replace('|', "\\|")));
            for (c, task) in r.cells.iter().zip(&self.tasks) {
                let paper = self
                    .paper_value(r, task)
                    .map(|p| format!(" (paper {})", pct(p)))
                    .unwrap_or_default();
                s.push_str(&format!(
                    " {}{paper} |",
                    c.as_ref().map(format_cell).unwrap_or_else(|| "—".into())
                ));
            }
            s.push_str(&format!(
                " {} |\n",
                r.avg.as_ref().map(format_avg).unwrap_or_else(|| "—".into())
            ));
        }
        let seeds: BTreeSet<usize> = self
            .rows
            .iter()
            .flat_map(|r| r.cells.iter().flatten().map(|c| c.per_seed.len()))
            .collect();
        let eps: BTreeSet<usize> = self
            .rows
            .iter()
            .flat_map(|r| r.cells.iter().flatten().map(|c| c.episodes))
            .collect();
        let list = |v: &BTreeSet<usize>| {
            v.iter()
                .map(|x| x.to_string())
                .collect::<Vec<_>>()
                .join("/")
        };
        s.push_str(&format!(
            "\nSuccess rate in percent: mean ± std over training seeds ({} per cell, {} episodes \
             pooled) [95% Wilson interval]. Avg: mean over tasks ± std over seeds of the task \
             average [95% bootstrap over tasks, {BOOTSTRAP_RESAMPLES} resamples, seed \
             {BOOTSTRAP_SEED}].",
            list(&seeds),
            list(&eps)
        ));
        if !self.paper.is_empty() {
            s.push_str(" (paper x): the paper's success rate for that cell.");
        }
        if self
            .rows
            .iter()
            .any(|r| r.avg.as_ref().is_some_and(|a| !a.complete))
        {
            s.push_str(" * averages only the tasks with results.");
        }
        s.push('\n');
        s
    }

    /// The paper-shaped CSV: one row per method, one column per task, `Avg` last; mean
    /// success as a fraction (empty where there is no result).
    pub fn wide_csv(&self) -> Result<String, HarnessError> {
        let mut w = csv::Writer::from_writer(Vec::new());
        let mut header = vec!["method".to_string()];
        header.extend(self.tasks.iter().cloned());
        header.push("Avg".into());
        w.write_record(&header).map_err(csv_err)?;
        for r in &self.rows {
            let mut rec = vec![r.label.clone()];
            for c in &r.cells {
                rec.push(
                    c.as_ref()
                        .map(|c| format!("{:.4}", c.mean))
                        .unwrap_or_default(),
                );
            }
            rec.push(
                r.avg
                    .as_ref()
                    .map(|a| format!("{:.4}", a.mean))
                    .unwrap_or_default(),
            );
            w.write_record(&rec).map_err(csv_err)?;
        }
        finish_csv(w)
    }

    /// Every statistic, one line per (row, task) plus the row's `Avg` line.
    pub fn long_csv(&self) -> Result<String, HarnessError> {
        let mut w = csv::Writer::from_writer(Vec::new());
        w.write_record([
            "method",
            "variant",
            "n_demos",
            "task",
            "n_seeds",
            "seeds",
            "episodes",
            "successes",
            "mean",
            "std",
            "ci_lo",
            "ci_hi",
            "per_seed",
        ])
        .map_err(csv_err)?;
        for r in &self.rows {
            for (t, c) in self.tasks.iter().zip(&r.cells) {
                let Some(c) = c else { continue };
                let seeds: Vec<String> = c.per_seed.iter().map(|p| p.0.to_string()).collect();
                let rates: Vec<String> = c.per_seed.iter().map(|p| format!("{:.4}", p.1)).collect();
                w.write_record([
                    r.label.clone(),
                    r.variant.clone(),
                    r.n_demos.to_string(),
                    t.clone(),
                    c.per_seed.len().to_string(),
                    seeds.join(" "),
                    c.episodes.to_string(),
                    c.successes.to_string(),
                    format!("{:.6}", c.mean),
                    format!("{:.6}", c.std),
                    format!("{:.6}", c.ci.0),
                    format!("{:.6}", c.ci.1),
                    rates.join(" "),
                ])
                .map_err(csv_err)?;
            }
            if let Some(a) = &r.avg {
                let seeds: Vec<String> = a.seeds.iter().map(|s| s.to_string()).collect();
                w.write_record([
                    r.label.clone(),
                    r.variant.clone(),
                    r.n_demos.to_string(),
                    "Avg".into(),
                    a.seeds.len().to_string(),
                    seeds.join(" "),
                    String::new(),
                    String::new(),
                    format!("{:.6}", a.mean),
                    format!("{:.6}", a.std),
                    format!("{:.6}", a.ci.0),
                    format!("{:.6}", a.ci.1),
                    String::new(),
                ])
                .map_err(csv_err)?;
            }
        }
        finish_csv(w)
    }
}

fn csv_err(e: csv::Error) -> HarnessError {
    HarnessError::Format {
        path: "<table csv>".into(),
        message: e.to_string(),
    }
}

fn finish_csv(w: csv::Writer<Vec<u8>>) -> Result<String, HarnessError> {
    let bytes = w.into_inner().map_err(|e| HarnessError::Format {
        path: "<table csv>".into(),
        message: e.to_string(),
    })?;
    String::from_utf8(bytes).map_err(|e| HarnessError::Format {
        path: "<table csv>".into(),
        message: e.to_string(),
    })
}

/// Builds the table of a sweep directory and writes `table.md`, `table.csv` (paper-shaped)
/// and `cells.csv` (every statistic) into it.
pub fn write_tables(root: &Path) -> Result<(Table, SweepResults), HarnessError> {
    let (table, res) = build_tables(root)?;
    write_table_files(root, &table)?;
    Ok((table, res))
}

/// Loads a sweep directory's results and builds its table, writing nothing (so a caller can
/// check its other arguments against the results before any file changes).
pub fn build_tables(root: &Path) -> Result<(Table, SweepResults), HarnessError> {
    let res = load_results(root)?;
    if res.records.is_empty() {
        return Err(HarnessError::Invalid {
            what: "results directory".into(),
            value: root.display().to_string(),
            accepted: format!(
                "a sweep directory with at least one finished evaluation ({EVAL_INFO} with a \
                 `sweep_job` block); run `segbench sweep` first"
            ),
        });
    }
    let mut table = build_table(&res.records, &res.tasks, &res.variants);
    table.paper = res.paper.clone();
    Ok((table, res))
}

/// Writes a built table's three files, each atomically.
fn write_table_files(root: &Path, table: &Table) -> Result<(), HarnessError> {
    write_atomic(&root.join(TABLE_FILES[0]), table.markdown().as_bytes())?;
    write_atomic(&root.join(TABLE_FILES[1]), table.wide_csv()?.as_bytes())?;
    write_atomic(&root.join(TABLE_FILES[2]), table.long_csv()?.as_bytes())?;
    Ok(())
}

/// `segbench table DIR [--timing] [--speed] [--paired A,B ...] [--paper SWEEP]`: prints the Markdown table
/// and writes the table files (with `--timing`, also the success / time table,
/// [`super::timing_table`]; with `--speed`, the speed / DTE-branch diagnostics,
/// [`super::speed_table`]; with `--paired`, rows compared episode by episode,
/// [`super::paired`]). Every `--paired` row is checked against the results before any file
/// is written.
///
/// `paper`: a sweep file whose `[paper]` numbers replace the plan's (the plan holds those of
/// the last sweep file run into DIR, so a directory that merged several sweeps, or a
/// narrowed file without a `[paper]` table, prints the full table's with
/// `--paper configs/sweeps/robomimic_mid.toml`).
pub fn run(
    dir: &Path,
    timing: bool,
    speed: bool,
    paired: &[String],
    paper: Option<&Path>,
) -> Result<(), HarnessError> {
    let paper_cells = paper
        .map(|p| crate::sweep::graph::load_sweep(p).map(|(g, _)| g.paper))
        .transpose()?;
    let (mut table, res) = build_tables(dir)?;
    if let (Some(cells), Some(p)) = (paper_cells, paper) {
        let matched = cells
            .iter()
            .filter(|c| {
                table.rows.iter().any(|r| {
                    r.variant == c.variant
                        && r.n_demos == c.n_demos
                        && table.tasks.contains(&c.task)
                })
            })
            .count();
        eprintln!(
            "paper numbers from {}: {matched} of its {} cells match a row of this table",
            p.display(),
            cells.len()
        );
        table.paper = cells;
    }
    let pairs = paired
        .iter()
        .map(|p| super::paired::parse_pair(p, &res.variants))
        .collect::<Result<Vec<_>, _>>()?;
    let paired_md = if pairs.is_empty() {
        None
    } else {
        Some(super::paired::paired_markdown(dir, &res, &pairs)?)
    };
    write_table_files(dir, &table)?;
    for s in &res.skipped {
        eprintln!("skipped {s}");
    }
    print!("{}", table.markdown());
    if timing {
        println!();
        print!("{}", super::timing_table::write_timing(dir, &table, &res)?);
        println!(
            "wrote {}",
            dir.join(super::timing_table::TIMING_FILE).display()
        );
    }
    if speed {
        println!();
        print!("{}", super::speed_table::write_speed(dir, &table, &res)?);
        println!(
            "wrote {}",
            dir.join(super::speed_table::SPEED_FILE).display()
        );
    }
    if let Some(md) = paired_md {
        super::paired::write_paired_file(dir, &md)?;
        println!();
        print!("{md}");
        println!("wrote {}", dir.join(super::paired::PAIRED_FILE).display());
    }
    println!(
        "wrote {}",
        TABLE_FILES
            .iter()
            .map(|f| dir.join(f).display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_versions_of_a_task_keep_their_full_ids() {
        let tasks: Vec<String> = ["lift_cube-v0", "lift_cube-v1", "package-v0", "python:m:C"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        assert_eq!(
            column_names(&tasks),
            ["lift_cube-v0", "lift_cube-v1", "package", "python:m:C"]
        );
    }
}
