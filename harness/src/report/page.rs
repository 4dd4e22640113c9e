//! What the HTML report shows, gathered from a sweep directory into typed, serialisable
//! structs (the template's whole context): nothing in the template reads a file or guesses
//! a key.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use base64::Engine;
use serde::Serialize;

use super::figures::{cell_traces, draw_loss, LossSeries};
use crate::cmd::plot::{default_curves, plot_sweep};
use crate::cmd::table::{format_avg, format_cell, write_tables, Table};
use crate::error::HarnessError;
use crate::machine::{cpu_model, git_commit, hostname};
use crate::results::{
    read_result, EvalInfo, EvalRecord, TrainInfo, EVAL_INFO, PLOTS_DIR, TRAIN_INFO,
};

/// The template's context.
#[derive(Debug, Clone, Serialize)]
pub struct Page {
    /// Sweep name (plan.json), else the directory name.
    pub title: String,
    /// The sweep's description, if its plan has one.
    pub description: String,
    /// The results directory as given.
    pub results_dir: String,
    /// When the page was generated (UTC, RFC 3339).
    pub generated: String,
    /// Where and with what it was generated.
    pub machine: Vec<(String, String)>,
    /// The sweep file as run (`sweep.toml`, the copy every run writes), if present.
    pub sweep_toml: String,
    /// plan.json, pretty-printed (the sweep's expanded, resolved jobs).
    pub plan_json: String,
    /// The paper-shaped success table.
    pub table: HtmlTable,
    /// Every figure of `segbench plot` and the training curves.
    pub figures: Vec<Figure>,
    /// Branch names seen in any cell (the branch table's columns).
    pub branch_names: Vec<String>,
    /// One section per (task, variant, demos) cell.
    pub cells: Vec<CellSection>,
    /// Files that were skipped or figures that could not be drawn, with the reason.
    pub notes: Vec<String>,
}

/// The success table as rows of printed cells.
#[derive(Debug, Clone, Serialize)]
pub struct HtmlTable {
    /// Column names (`Method`, tasks, `Avg`).
    pub header: Vec<String>,
    /// Rows in table order.
    pub rows: Vec<HtmlRow>,
}

/// One row of [`HtmlTable`].
#[derive(Debug, Clone, Serialize)]
pub struct HtmlRow {
    /// Row label (variant, with demos where the sweep has several counts).
    pub label: String,
    /// One per task: printed value and the anchor of its cell section.
    pub cells: Vec<HtmlCell>,
    /// The `Avg` column.
    pub avg: String,
}

/// One task cell of a row.
#[derive(Debug, Clone, Serialize)]
pub struct HtmlCell {
    /// `mean ± std [lo, hi]` in percent, or `-`.
    pub text: String,
    /// Anchor of the cell's section (empty when there is none).
    pub anchor: String,
}

/// An inlined image.
#[derive(Debug, Clone, Serialize)]
pub struct Figure {
    /// Caption.
    pub title: String,
    /// `data:image/png;base64,...`.
    pub src: String,
    /// The PNG's path relative to the results directory.
    pub file: String,
}

/// One cell (task x variant x demos) over its seeds.
#[derive(Debug, Clone, Serialize)]
pub struct CellSection {
    /// HTML id.
    pub anchor: String,
    /// `variant on task (N demos)`.
    pub title: String,
    /// Successes over episodes, all seeds pooled.
    pub successes: usize,
    /// Episodes, all seeds pooled.
    pub episodes: usize,
    /// Steps per branch, all seeds and episodes pooled, in [`Page::branch_names`] order.
    pub branch_counts: Vec<u64>,
    /// One entry per training seed.
    pub seeds: Vec<SeedEntry>,
    /// Trace figures of this cell (a success, a failure, the pair).
    pub traces: Vec<Figure>,
}

/// One seed's evaluation of a cell.
#[derive(Debug, Clone, Serialize)]
pub struct SeedEntry {
    /// Training seed.
    pub seed: u64,
    /// Successes.
    pub successes: usize,
    /// Episodes.
    pub episodes: usize,
    /// Mean policy latency per step (ms).
    pub latency_ms: f64,
    /// The evaluation directory, relative to the results directory.
    pub dir: String,
    /// Traced episodes found.
    pub traced: usize,
}

pub(crate) fn data_uri(path: &Path) -> Result<String, HarnessError> {
    let bytes = std::fs::read(path).map_err(|source| HarnessError::Io {
        path: path.display().to_string(),
        source,
    })?;
    Ok(format!(
        "data:image/png;base64,{}",
        base64::engine::general_purpose::STANDARD.encode(bytes)
    ))
}

pub(crate) fn figure(root: &Path, path: &Path, title: String) -> Result<Figure, HarnessError> {
    Ok(Figure {
        title,
        src: data_uri(path)?,
        file: path
            .strip_prefix(root)
            .unwrap_or(path)
            .display()
            .to_string(),
    })
}

/// A name usable as an HTML id and a file name.
pub(crate) fn slug(s: &str) -> String {
    s.chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
        .collect()
}

fn html_table(table: &Table, anchors: &BTreeMap<(String, String), String>) -> HtmlTable {
    let mut header = vec!["Method".to_string()];
    header.extend(crate::cmd::table::column_names(&table.tasks));
    header.push("Avg".into());
    let rows = table
        .rows
        .iter()
        .map(|r| HtmlRow {
            label: r.label.clone(),
            cells: r
                .cells
                .iter()
                .zip(&table.tasks)
                .map(|(c, t)| HtmlCell {
                    text: c.as_ref().map(format_cell).unwrap_or_else(|| "-".into()),
                    anchor: anchors
                        .get(&(r.label.clone(), t.clone()))
                        .cloned()
                        .unwrap_or_default(),
                })
                .collect(),
            avg: r.avg.as_ref().map(format_avg).unwrap_or_else(|| "-".into()),
        })
        .collect();
    HtmlTable { header, rows }
}

/// The label a record's row has in the table (variant, plus demos when counts differ).
fn row_label(r: &EvalRecord, several_demo_counts: bool) -> String {
    if several_demo_counts {
        format!("{} ({} demos)", r.job.variant, r.job.n_demos)
    } else {
        r.job.variant.clone()
    }
}

/// Gathers everything the page shows; draws the sweep plots, the training curves and the
/// trace figures into `root/plots/` on the way.
pub fn build_page(root: &Path) -> Result<Page, HarnessError> {
    let (table, res) = write_tables(root)?;
    let mut notes: Vec<String> = res.skipped.clone();
    let plots = plot_sweep(root, &default_curves(), None)?;
    notes.extend(plots.skipped.iter().map(|s| format!("no plot {s}")));
    let mut figures = Vec::new();
    for p in &plots.written {
        let title = p
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("plot")
            .replace('_', " ");
        figures.push(figure(root, p, title)?);
    }

    // Cells: (row label, task) -> records, in table order.
    let demo_counts: BTreeSet<usize> = res.records.iter().map(|r| r.job.n_demos).collect();
    let several = demo_counts.len() > 1;
    let mut groups: BTreeMap<(String, String), Vec<&EvalRecord>> = BTreeMap::new();
    for r in &res.records {
        groups
            .entry((row_label(r, several), r.job.task.clone()))
            .or_default()
            .push(r);
    }
    let mut order: Vec<(String, String)> = Vec::new();
    for row in &table.rows {
        for t in &table.tasks {
            let k = (row.label.clone(), t.clone());
            if groups.contains_key(&k) {
                order.push(k);
            }
        }
    }
    let anchors: BTreeMap<(String, String), String> = order
        .iter()
        .map(|(l, t)| {
            (
                (l.clone(), t.clone()),
                format!("cell-{}-{}", slug(t), slug(l)),
            )
        })
        .collect();

    let mut branch_names = BTreeSet::new();
    let mut raw_cells = Vec::new();
    let mut losses: Vec<LossSeries> = Vec::new();
    let mut seen_models = BTreeSet::new();
    for key in &order {
        let recs = &groups[key];
        let mut counts: BTreeMap<String, u64> = BTreeMap::new();
        let mut seeds = Vec::new();
        for r in recs {
            let dir = root.join(&r.dir);
            let info: EvalInfo = read_result(&dir.join(EVAL_INFO))?;
            for ep in &info.per_episode {
                for (k, v) in &ep.counters {
                    if let Some(b) = k.strip_prefix("branch.") {
                        *counts.entry(b.to_string()).or_default() += *v as u64;
                        branch_names.insert(b.to_string());
                    }
                }
            }
            let traced = std::fs::read_dir(dir.join(crate::trace::TRACE_DIR))
                .map(|d| d.filter_map(|e| e.ok()).count())
                .unwrap_or(0);
            seeds.push(SeedEntry {
                seed: r.job.seed,
                successes: r.successes,
                episodes: r.episodes,
                latency_ms: info.aggregated.mean_latency_ms,
                dir: r.dir.display().to_string(),
                traced,
            });
            // Training curves, one per model (eval-only variants share a model).
            let train_dir = root.join(&r.job.train_dir);
            if seen_models.insert(train_dir.clone()) {
                match read_result::<TrainInfo>(&train_dir.join(TRAIN_INFO)) {
                    Ok(t) if !t.loss_curve.is_empty() => losses.push(LossSeries {
                        task: r.job.task.clone(),
                        label: format!("{} {} seed {}", t.policy, t.profile, t.seed),
                        points: t.loss_curve,
                    }),
                    Ok(_) => notes.push(format!(
                        "{}: no loss curve (trained before curves were logged)",
                        r.job.train_dir
                    )),
                    Err(e) => notes.push(format!("training curve of {}: {e}", r.job.train_dir)),
                }
            }
        }
        let traces = cell_traces(root, &anchors[key], recs, &mut notes)?;
        raw_cells.push((key.clone(), counts, seeds, traces));
    }
    let branch_names: Vec<String> = branch_names.into_iter().collect();
    let cells = raw_cells
        .into_iter()
        .map(|((label, task), counts, seeds, traces)| CellSection {
            anchor: anchors[&(label.clone(), task.clone())].clone(),
            title: format!("{label} on {task}"),
            successes: seeds.iter().map(|s| s.successes).sum(),
            episodes: seeds.iter().map(|s| s.episodes).sum(),
            branch_counts: branch_names
                .iter()
                .map(|b| counts.get(b).copied().unwrap_or(0))
                .collect(),
            seeds,
            traces,
        })
        .collect();

    if !losses.is_empty() {
        let path = root.join(PLOTS_DIR).join("training_loss.png");
        draw_loss(&path, &losses)?;
        figures.push(figure(root, &path, "training loss".into())?);
    }

    let plan_path = root.join("plan.json");
    let (title, description, plan_json) = match std::fs::read_to_string(&plan_path) {
        Ok(text) => {
            let v: serde_json::Value =
                serde_json::from_str(&text).map_err(|e| HarnessError::Format {
                    path: plan_path.display().to_string(),
                    message: e.to_string(),
                })?;
            let s = |k: &str| v.get(k).and_then(|x| x.as_str()).unwrap_or("").to_string();
            let pretty = serde_json::to_string_pretty(&v).unwrap_or(text);
            (s("name"), s("description"), pretty)
        }
        Err(_) => (String::new(), String::new(), "(no plan.json)".to_string()),
    };
    let title = if title.is_empty() {
        root.file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("sweep")
            .to_string()
    } else {
        title
    };
    let machine = vec![
        (
            "segbench".to_string(),
            env!("CARGO_PKG_VERSION").to_string(),
        ),
        ("commit".into(), git_commit()),
        (
            "host".into(),
            hostname().unwrap_or_else(|| "unknown".into()),
        ),
        (
            "CPU".into(),
            cpu_model().unwrap_or_else(|| "unknown".into()),
        ),
        (
            "cores".into(),
            std::thread::available_parallelism()
                .map(|n| n.get().to_string())
                .unwrap_or_else(|_| "unknown".into()),
        ),
        (
            "OS".into(),
            format!("{} {}", std::env::consts::OS, std::env::consts::ARCH),
        ),
    ];
    let mut machine = machine;
    // Versions as pinned in the workspace's [workspace.dependencies] (what checkpoints
    // record, plus the simulator and the dataset library).
    machine.extend(segbench_policies::common::checkpoint::framework_versions());
    machine.push(("rapier3d".into(), "0.36".into()));
    machine.push(("hdf5 (hdf5-metno)".into(), "0.15".into()));
    let sweep_toml =
        std::fs::read_to_string(root.join(crate::results::SWEEP_COPY)).unwrap_or_default();
    Ok(Page {
        title,
        description,
        sweep_toml,
        results_dir: root.display().to_string(),
        generated: crate::regress::reference::utc_now(),
        machine,
        plan_json,
        table: html_table(&table, &anchors),
        figures,
        branch_names,
        cells,
        notes,
    })
}
