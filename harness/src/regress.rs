//! `segbench regress`: CI's success-rate regression check against a committed reference.
//!
//! It runs a sweep (by default into a fresh `results/regress/<sweep>`), reads one
//! (task, variant, demos, seed) cell per evaluation, and compares each cell's success count
//! with the reference CSV's (`results/reference/<sweep>.csv`). A cell is a DROP when the
//! current rate is significantly below the reference rate: the one-sided upper bound of
//! `current - reference` (Newcombe's hybrid score interval built from the Wilson intervals of
//! both cells, so the episode counts of both sides count) is below zero. With 10 episodes a
//! side that takes a fall of about 40 points, so only real breakage fails CI; the sweep is
//! deterministic on one machine, so with unchanged code the reference is reproduced exactly.
//! `--update` rewrites the reference (atomically) from the run, with a header giving the
//! regeneration command, commit, date and machine. `--jobs N` runs the sweep as N worker
//! processes on disjoint sets of training jobs (each job is deterministic and
//! single-threaded, so the results do not depend on N).

use std::collections::{BTreeMap, HashMap, HashSet};
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use sha2::{Digest, Sha256};

use crate::atomic::{write_atomic, write_json_atomic};
use crate::error::HarnessError;
use crate::stats::{normal_quantile, rate_diff_interval};
use crate::sweep::graph::{load_sweep, short, JobGraph};
use crate::sweep::run::{eval_status, run_sweep, RunOptions, Status as JobStatus, EVAL_INFO, PLAN};

/// Columns of a reference CSV, in order.
pub const COLUMNS: [&str; 8] = [
    "task",
    "variant",
    "n_demos",
    "seed",
    "successes",
    "episodes",
    "rate",
    "eval_key",
];
/// Default one-sided confidence of the per-cell drop test.
pub const DEFAULT_CONFIDENCE: f64 = 0.95;
/// The comparison report written into the sweep's output directory.
pub const REPORT_FILE: &str = "regress.md";
/// Largest disagreement accepted between a reference row's `rate` and its counts (the file
/// writes four decimals).
const RATE_TOLERANCE: f64 = 1e-4;
/// The sweep and reference of `make regress` / `make regress-update`.
const MAKE_SWEEP: &str = "configs/sweeps/quick.toml";
const MAKE_REFERENCE: &str = "results/reference/quick.csv";
/// Cost weight of one evaluation episode relative to one training step, for balancing
/// `--jobs` workers (measured: 0.04-0.7 s per episode against ~0.06 s per step).
const EPISODE_COST_STEPS: f64 = 5.0;

/// `segbench regress` arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct RegressArgs {
    /// Sweep file to run (configs/sweeps/*.toml).
    #[arg(long)]
    pub sweep: PathBuf,
    /// Reference CSV (results/reference/SWEEP.csv).
    #[arg(long)]
    pub reference: PathBuf,
    /// Rewrite the reference from this run instead of checking against it.
    #[arg(long)]
    pub update: bool,
    /// Output directory of the sweep (default results/regress/SWEEP_NAME, started afresh
    /// on every run; a directory given here that already holds results needs --fresh or
    /// --reuse).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// When the output directory already holds results: keep its finished jobs and run only
    /// the missing ones (finished jobs are not re-run, even if the code changed since).
    #[arg(long, conflicts_with = "fresh")]
    pub reuse: bool,
    /// When the output directory already holds a sweep's results: delete them first.
    #[arg(long)]
    pub fresh: bool,
    /// One-sided confidence of the per-cell drop test, in (0.5, 1).
    #[arg(long, default_value_t = DEFAULT_CONFIDENCE)]
    pub confidence: f64,
    /// Worker processes running the sweep side by side (each single-threaded). The results
    /// do not depend on it.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Internal: run worker i of n of a `--jobs n` run.
    #[arg(long, hide = true)]
    pub worker: Option<String>,
}

/// One cell of a regression check.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct CellId {
    /// Resolved task id (`reach_target-v0`).
    pub task: String,
    /// Variant label.
    pub variant: String,
    /// Demo count.
    pub n_demos: usize,
    /// Training seed.
    pub seed: u64,
}

impl std::fmt::Display for CellId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} / {} / {} demos / seed {}",
            self.task, self.variant, self.n_demos, self.seed
        )
    }
}

/// A cell's success count.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CellCount {
    /// Which cell.
    pub id: CellId,
    /// Successful episodes.
    pub successes: usize,
    /// Episodes run (>= 1).
    pub episodes: usize,
    /// First 16 hex digits of the evaluation's content key (empty when unknown): equal keys
    /// mean the same resolved configuration, rollout and dataset.
    pub eval_key: String,
}

impl CellCount {
    /// Success fraction.
    pub fn rate(&self) -> f64 {
        self.successes as f64 / self.episodes.max(1) as f64
    }
}

/// A parsed reference file.
#[derive(Debug, Clone, Default)]
pub struct Reference {
    /// `# key: value` lines before the column header (`sweep`, `commit`, `date`, ...).
    pub meta: BTreeMap<String, String>,
    /// The cells, in file order.
    pub cells: Vec<CellCount>,
}

fn line_err(origin: &str, line: usize, message: impl std::fmt::Display) -> HarnessError {
    HarnessError::Format {
        path: origin.to_string(),
        message: format!("line {line}: {message}"),
    }
}

fn split_csv_line(line: &str) -> Result<Vec<String>, String> {
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .from_reader(line.as_bytes());
    let mut rec = csv::StringRecord::new();
    match rdr.read_record(&mut rec) {
        Ok(true) => Ok(rec.iter().map(str::to_string).collect()),
        Ok(false) => Ok(Vec::new()),
        Err(e) => Err(format!("not a CSV line ({e})")),
    }
}

/// Parses a reference CSV; `origin` names it in errors, which give the line number.
pub fn parse_reference(text: &str, origin: &str) -> Result<Reference, HarnessError> {
    let mut reference = Reference::default();
    let mut header_seen = false;
    let mut first_seen: HashMap<CellId, usize> = HashMap::new();
    let mut last_line = 0;
    for (i, raw) in text.lines().enumerate() {
        let n = i + 1;
        last_line = n;
        let line = raw.trim_end_matches('\r');
        if line.trim().is_empty() {
            continue;
        }
        if let Some(comment) = line.strip_prefix('#') {
            if !header_seen {
                if let Some((k, v)) = comment.split_once(':') {
                    let k = k.trim();
                    if !k.is_empty()
                        && k.chars()
                            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
                    {
                        reference.meta.insert(k.to_string(), v.trim().to_string());
                    }
                }
            }
            continue;
        }
        let fields = split_csv_line(line).map_err(|m| line_err(origin, n, m))?;
        if !header_seen {
            if fields != COLUMNS {
                return Err(line_err(
                    origin,
                    n,
                    format!(
                        "expected the column header `{}`, found `{line}`",
                        COLUMNS.join(",")
                    ),
                ));
            }
            header_seen = true;
            continue;
        }
        if fields.len() != COLUMNS.len() {
            return Err(line_err(
                origin,
                n,
                format!(
                    "{} fields, expected {} ({})",
                    fields.len(),
                    COLUMNS.len(),
                    COLUMNS.join(",")
                ),
            ));
        }
        let int = |col: usize| -> Result<u64, HarnessError> {
            fields[col].trim().parse::<u64>().map_err(|_| {
                line_err(
                    origin,
                    n,
                    format!(
                        "column `{}`: `{}` is not a non-negative integer",
                        COLUMNS[col], fields[col]
                    ),
                )
            })
        };
        for col in [0, 1] {
            if fields[col].trim().is_empty() {
                return Err(line_err(
                    origin,
                    n,
                    format!("column `{}` is empty", COLUMNS[col]),
                ));
            }
        }
        let (n_demos, seed, successes, episodes) = (int(2)?, int(3)?, int(4)?, int(5)?);
        if episodes == 0 {
            return Err(line_err(
                origin,
                n,
                "column `episodes`: 0 (accepted: 1 or more)",
            ));
        }
        if successes > episodes {
            return Err(line_err(
                origin,
                n,
                format!("{successes} successes out of {episodes} episodes"),
            ));
        }
        let rate: f64 = fields[6].trim().parse().map_err(|_| {
            line_err(
                origin,
                n,
                format!("column `rate`: `{}` is not a number", fields[6]),
            )
        })?;
        let expected = successes as f64 / episodes as f64;
        if (rate - expected).abs() > RATE_TOLERANCE {
            return Err(line_err(
                origin,
                n,
                format!(
                    "rate {rate} disagrees with successes/episodes = {successes}/{episodes} = \
                     {expected:.4} (the counts are what is checked; regenerate the file \
                     rather than editing it)"
                ),
            ));
        }
        let eval_key = fields[7].trim().to_string();
        if !eval_key.chars().all(|c| c.is_ascii_hexdigit()) || eval_key.len() > 64 {
            return Err(line_err(
                origin,
                n,
                format!("column `eval_key`: `{eval_key}` is not a hex key (or empty)"),
            ));
        }
        let id = CellId {
            task: fields[0].clone(),
            variant: fields[1].clone(),
            n_demos: n_demos as usize,
            seed,
        };
        if let Some(first) = first_seen.get(&id) {
            return Err(line_err(
                origin,
                n,
                format!("duplicate cell {id} (first on line {first})"),
            ));
        }
        first_seen.insert(id.clone(), n);
        reference.cells.push(CellCount {
            id,
            successes: successes as usize,
            episodes: episodes as usize,
            eval_key,
        });
    }
    if !header_seen {
        return Err(line_err(
            origin,
            last_line.max(1),
            format!("no column header `{}` found", COLUMNS.join(",")),
        ));
    }
    if reference.cells.is_empty() {
        return Err(line_err(
            origin,
            last_line,
            "no cells after the header (a reference checks at least one cell)",
        ));
    }
    Ok(reference)
}

/// Reads and parses a reference CSV.
pub fn read_reference(path: &Path) -> Result<Reference, HarnessError> {
    let text = std::fs::read_to_string(path).map_err(|source| HarnessError::Io {
        path: path.display().to_string(),
        source,
    })?;
    parse_reference(&text, &path.display().to_string())
}

/// Where a reference came from: written into its header.
#[derive(Debug, Clone)]
pub struct Provenance {
    /// Sweep name.
    pub sweep_name: String,
    /// Sweep file as given on the command line.
    pub sweep_path: String,
    /// Reference file as given on the command line.
    pub reference_path: String,
    /// SHA-256 of the sweep file's text.
    pub sweep_sha256: String,
    /// Git commit of the working tree (and whether it had uncommitted changes).
    pub commit: String,
    /// UTC date and time.
    pub date: String,
    /// Host, cores, CPU model, platform, compute threads.
    pub machine: String,
    /// The rollout settings in words.
    pub rollout: String,
}

/// The command that checks against (`update = false`) or regenerates a reference.
pub fn command_line(sweep: &str, reference: &str, update: bool) -> String {
    let quote = |s: &str| {
        if s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "/._-=+:".contains(c))
        {
            s.to_string()
        } else {
            format!("'{}'", s.replace('\'', r"'\''"))
        }
    };
    format!(
        "segbench regress --sweep {} --reference {}{}",
        quote(sweep),
        quote(reference),
        if update { " --update" } else { "" }
    )
}

/// The reference CSV text of `cells`, with its provenance header.
pub fn render_reference(cells: &[CellCount], prov: &Provenance) -> Result<String, HarnessError> {
    let mut s = String::new();
    let mut line = |l: String| {
        s.push_str("# ");
        s.push_str(&l);
        s.push('\n');
    };
    line(format!(
        "segbench regression reference: per-cell success counts of sweep `{}`, written by the code.",
        prov.sweep_name
    ));
    line(format!(
        "regenerate: {}",
        command_line(&prov.sweep_path, &prov.reference_path, true)
    ));
    let make = if prov.sweep_path == MAKE_SWEEP && prov.reference_path == MAKE_REFERENCE {
        "(or `make regress-update`, which also runs 2 workers); "
    } else {
        ""
    };
    line(format!(
        "  {make}commit the new file together with the change that moved the numbers."
    ));
    line(format!(
        "check: {}",
        command_line(&prov.sweep_path, &prov.reference_path, false)
    ));
    line(format!("sweep: {}", prov.sweep_name));
    line(format!("sweep_file: {}", prov.sweep_path));
    line(format!("sweep_sha256: {}", prov.sweep_sha256));
    line(format!("rollout: {}", prov.rollout));
    line(format!("commit: {}", prov.commit));
    line(format!("date: {}", prov.date));
    line(format!("machine: {}", prov.machine));
    let mut w = csv::Writer::from_writer(Vec::new());
    let csv_err = |e: csv::Error| HarnessError::Format {
        path: prov.reference_path.clone(),
        message: e.to_string(),
    };
    w.write_record(COLUMNS).map_err(csv_err)?;
    for c in cells {
        w.write_record([
            c.id.task.clone(),
            c.id.variant.clone(),
            c.id.n_demos.to_string(),
            c.id.seed.to_string(),
            c.successes.to_string(),
            c.episodes.to_string(),
            format!("{:.4}", c.rate()),
            c.eval_key.clone(),
        ])
        .map_err(csv_err)?;
    }
    let bytes = w.into_inner().map_err(|e| HarnessError::Format {
        path: prov.reference_path.clone(),
        message: e.to_string(),
    })?;
    s.push_str(&String::from_utf8_lossy(&bytes));
    Ok(s)
}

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

fn count_cell(c: Option<&CellCount>) -> String {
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

/// What to do with an output directory that already holds results.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Existing {
    /// Refuse, naming the options (default).
    Refuse,
    /// Keep finished jobs; run the missing ones.
    Reuse,
    /// Delete it first (only if it is a sweep directory: it has plan.json).
    Fresh,
}

/// A regression run.
#[derive(Debug, Clone)]
pub struct RegressOptions {
    /// Sweep file.
    pub sweep: PathBuf,
    /// Reference CSV.
    pub reference: PathBuf,
    /// Rewrite the reference instead of checking.
    pub update: bool,
    /// Sweep output directory (default `results/regress/<sweep name>`).
    pub out: Option<PathBuf>,
    /// Handling of an existing output directory.
    pub existing: Existing,
    /// One-sided confidence of each cell's test.
    pub confidence: f64,
    /// Worker processes (1: run in this process).
    pub jobs: usize,
    /// Compute threads of each worker process.
    pub threads: usize,
    /// The `segbench` executable that runs workers (needed when `jobs > 1`).
    pub exe: Option<PathBuf>,
    /// Draw progress bars (hidden anyway when stderr is not a terminal).
    pub progress: bool,
}

impl RegressOptions {
    /// A check of `sweep` against `reference` with the defaults.
    pub fn new(sweep: impl Into<PathBuf>, reference: impl Into<PathBuf>) -> Self {
        RegressOptions {
            sweep: sweep.into(),
            reference: reference.into(),
            update: false,
            out: None,
            existing: Existing::Refuse,
            confidence: DEFAULT_CONFIDENCE,
            jobs: 1,
            threads: 1,
            exe: None,
            progress: false,
        }
    }
}

/// What a regression run found.
#[derive(Debug, Clone)]
pub struct RegressOutcome {
    /// The comparison (against the old reference with `--update`, all `new` if none).
    pub report: Report,
    /// The sweep's output directory.
    pub out: PathBuf,
    /// This run's cells.
    pub current: Vec<CellCount>,
    /// Whether the reference was (re)written.
    pub updated: bool,
    /// Things worth saying that do not fail the check.
    pub notes: Vec<String>,
    /// Wall time of the sweep in seconds.
    pub sweep_s: f64,
}

/// The default output directory of a sweep's regression run.
pub fn default_out(sweep_name: &str) -> PathBuf {
    Path::new("results").join("regress").join(sweep_name)
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> HarnessError + '_ {
    move |source| HarnessError::Io {
        path: path.display().to_string(),
        source,
    }
}

fn prepare_out(out: &Path, existing: Existing) -> Result<(), HarnessError> {
    if out.exists() && !out.is_dir() {
        return Err(HarnessError::Invalid {
            what: "regress output directory".into(),
            value: out.display().to_string(),
            accepted: "a directory (this is a file)".into(),
        });
    }
    let non_empty = out.is_dir()
        && std::fs::read_dir(out)
            .map_err(io_err(out))?
            .next()
            .is_some();
    if !non_empty {
        return Ok(());
    }
    match existing {
        Existing::Reuse => Ok(()),
        Existing::Fresh if out.join(PLAN).is_file() => {
            std::fs::remove_dir_all(out).map_err(io_err(out))
        }
        Existing::Fresh => Err(HarnessError::Invalid {
            what: "regress output directory for --fresh".into(),
            value: out.display().to_string(),
            accepted: format!(
                "a sweep results directory (with {PLAN}); refusing to delete anything else"
            ),
        }),
        Existing::Refuse => Err(HarnessError::Invalid {
            what: "regress output directory".into(),
            value: format!("{} (already holds results)", out.display()),
            accepted: "a new or empty directory; --fresh to delete it first, --reuse to keep \
                       its finished jobs (they are not re-run, so results of an older build \
                       stay), or another --out"
                .into(),
        }),
    }
}

/// Estimated cost of a training job and its evaluations, in training steps.
fn train_cost(graph: &JobGraph, train_key: &str) -> f64 {
    let steps = graph
        .train(train_key)
        .and_then(|t| t.train_steps())
        .unwrap_or(1000) as f64;
    let episodes: usize = graph
        .evals
        .iter()
        .filter(|e| e.train_key == train_key)
        .map(|e| e.rollout.episodes)
        .sum();
    steps + EPISODE_COST_STEPS * episodes as f64
}

/// Splits the training jobs (with their evaluations) over `n` workers: longest first, each
/// to the least-loaded worker (ties to the lowest index), so the split is deterministic.
pub fn partition(graph: &JobGraph, n: usize) -> Vec<Vec<String>> {
    let n = n.max(1);
    let mut order: Vec<(f64, usize)> = graph
        .trains
        .iter()
        .enumerate()
        .map(|(i, t)| (train_cost(graph, &t.key), i))
        .collect();
    order.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    let mut load = vec![0.0f64; n];
    let mut parts: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (cost, i) in order {
        let w = (0..n)
            .min_by(|&a, &b| load[a].total_cmp(&load[b]).then(a.cmp(&b)))
            .unwrap_or(0);
        load[w] += cost;
        parts[w].push(i);
    }
    parts
        .into_iter()
        .map(|mut p| {
            p.sort();
            p.into_iter().map(|i| graph.trains[i].key.clone()).collect()
        })
        .collect()
}

/// The part of `graph` made of these training jobs, their evaluations and datasets.
pub fn sub_graph(graph: &JobGraph, train_keys: &[String]) -> JobGraph {
    let keys: HashSet<&str> = train_keys.iter().map(String::as_str).collect();
    let mut g = graph.clone();
    g.trains.retain(|t| keys.contains(t.key.as_str()));
    g.evals.retain(|e| keys.contains(e.train_key.as_str()));
    let collects: HashSet<&str> = g.trains.iter().map(|t| t.collect_key.as_str()).collect();
    g.collects.retain(|c| collects.contains(c.key.as_str()));
    g
}

fn parse_worker(s: &str) -> Result<(usize, usize), HarnessError> {
    let bad = || HarnessError::Invalid {
        what: "--worker".into(),
        value: s.to_string(),
        accepted: "i/n with 0 <= i < n (set by `segbench regress --jobs n`)".into(),
    };
    let (i, n) = s.split_once('/').ok_or_else(bad)?;
    let i: usize = i.trim().parse().map_err(|_| bad())?;
    let n: usize = n.trim().parse().map_err(|_| bad())?;
    if n == 0 || i >= n {
        return Err(bad());
    }
    Ok((i, n))
}

fn run_graph(graph: &JobGraph, text: &str, out: &Path, progress: bool) -> Result<(), HarnessError> {
    let opts = RunOptions {
        progress,
        ..RunOptions::new(out)
    };
    let summary = run_sweep(graph, text, &opts)?;
    if summary.failed.is_empty() {
        return Ok(());
    }
    let list: Vec<String> = summary
        .failed
        .iter()
        .map(|f| format!("{} {}: {}", f.kind, f.job, f.error))
        .collect();
    Err(HarnessError::Invalid {
        what: format!("sweep `{}` in `{}`", graph.name, out.display()),
        value: format!("{} failed job(s): {}", list.len(), list.join("; ")),
        accepted: "every job succeeding (a regression check needs every cell)".into(),
    })
}

/// Runs worker `worker` (`i/n`) of a `--jobs n` regression run: its part of the sweep.
pub fn run_worker(sweep: &Path, out: &Path, worker: &str) -> Result<(), HarnessError> {
    let (i, n) = parse_worker(worker)?;
    let (graph, text) = load_sweep(sweep)?;
    let parts = partition(&graph, n);
    run_graph(&sub_graph(&graph, &parts[i]), &text, out, false)
}

fn forward_lines(
    stream: impl Read + Send + 'static,
    prefix: String,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        for line in BufReader::new(stream).lines() {
            match line {
                Ok(l) => println!("{prefix}{l}"),
                Err(_) => break,
            }
        }
    })
}

fn run_parallel(graph: &JobGraph, opts: &RegressOptions, out: &Path) -> Result<(), HarnessError> {
    let exe = opts.exe.as_ref().ok_or_else(|| HarnessError::Invalid {
        what: "--jobs".into(),
        value: opts.jobs.to_string(),
        accepted: "1, unless the segbench executable is known (the CLI passes itself)".into(),
    })?;
    std::fs::create_dir_all(out).map_err(io_err(out))?;
    let parts = partition(graph, opts.jobs);
    let n = parts.len();
    let mut children = Vec::new();
    for (i, part) in parts.iter().enumerate() {
        if part.is_empty() {
            continue;
        }
        println!(
            "worker {i}/{n}: {} training job(s) with their evaluations",
            part.len()
        );
        let mut child = Command::new(exe)
            .arg("--threads")
            .arg(opts.threads.max(1).to_string())
            .arg("regress")
            .arg("--sweep")
            .arg(&opts.sweep)
            .arg("--reference")
            .arg(&opts.reference)
            .arg("--out")
            .arg(out)
            .arg("--worker")
            .arg(format!("{i}/{n}"))
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(io_err(exe))?;
        let prefix = format!("[worker {i}] ");
        let mut threads = Vec::new();
        if let Some(o) = child.stdout.take() {
            threads.push(forward_lines(o, prefix.clone()));
        }
        if let Some(e) = child.stderr.take() {
            threads.push(forward_lines(e, prefix));
        }
        children.push((i, child, threads));
    }
    let mut failed = Vec::new();
    for (i, mut child, threads) in children {
        let status = child.wait().map_err(io_err(exe))?;
        for t in threads {
            let _ = t.join();
        }
        if !status.success() {
            failed.push(format!("worker {i} ({status})"));
        }
    }
    // Each worker wrote its own part as plan.json; the table wants the whole sweep's.
    write_json_atomic(&out.join(PLAN), graph)?;
    if failed.is_empty() {
        Ok(())
    } else {
        Err(HarnessError::Invalid {
            what: format!("sweep `{}` in `{}`", graph.name, out.display()),
            value: format!("{} failed (their output is above)", failed.join(", ")),
            accepted: "every worker succeeding".into(),
        })
    }
}

/// This run's cell counts, one per evaluation of the sweep, in sweep order.
pub fn current_cells(graph: &JobGraph, out: &Path) -> Result<Vec<CellCount>, HarnessError> {
    let mut cells = Vec::new();
    for e in &graph.evals {
        let path = out.join(e.rel_dir()).join(EVAL_INFO);
        if eval_status(out, e) != JobStatus::Done {
            return Err(HarnessError::Invalid {
                what: "sweep result".into(),
                value: path.display().to_string(),
                accepted: "a finished evaluation of this sweep's configuration".into(),
            });
        }
        let rec = crate::table::parse_record(out, &path)?.ok_or_else(|| HarnessError::Format {
            path: path.display().to_string(),
            message: "no `sweep_job` block".into(),
        })?;
        cells.push(CellCount {
            id: CellId {
                task: e.task.clone(),
                variant: e.variant.clone(),
                n_demos: e.n_demos,
                seed: e.seed,
            },
            successes: rec.successes,
            episodes: rec.episodes,
            eval_key: short(&e.key).to_string(),
        });
    }
    Ok(cells)
}

/// Runs the sweep and compares its cells with the reference, or (`update`) rewrites the
/// reference. Drops do not make this fail (see [`Report::failed`]); a missing or malformed
/// reference, a reference of another sweep, or a failed job do.
pub fn regress(opts: &RegressOptions) -> Result<RegressOutcome, HarnessError> {
    let confidence = check_confidence(opts.confidence)?;
    let (graph, text) = load_sweep(&opts.sweep)?;
    let mut notes = Vec::new();
    // Read the reference before spending any compute.
    let reference = if opts.update {
        match opts
            .reference
            .is_file()
            .then(|| read_reference(&opts.reference))
        {
            Some(Ok(r)) => Some(r),
            Some(Err(e)) => {
                notes.push(format!(
                    "the old reference is unreadable ({e}); replacing it"
                ));
                None
            }
            None => None,
        }
    } else {
        if !opts.reference.is_file() {
            return Err(HarnessError::Invalid {
                what: "reference".into(),
                value: format!("{} (no such file)", opts.reference.display()),
                accepted: format!(
                    "an existing reference CSV; create one with `{}`",
                    command_line(
                        &opts.sweep.display().to_string(),
                        &opts.reference.display().to_string(),
                        true
                    )
                ),
            });
        }
        Some(read_reference(&opts.reference)?)
    };
    if let Some(r) = &reference {
        let origin = opts.reference.display().to_string();
        match r.meta.get("sweep") {
            Some(name) if name != &graph.name && !opts.update => {
                return Err(HarnessError::Invalid {
                    what: format!("reference `{origin}`"),
                    value: format!("made for sweep `{name}`"),
                    accepted: format!("a reference of sweep `{}`", graph.name),
                });
            }
            _ => {}
        }
        if let Some(sha) = r.meta.get("sweep_sha256") {
            if sha != &sha256_hex(&text) {
                notes.push(format!(
                    "{} changed since the reference was made (cells whose configuration \
                     changed say so in the `config` column)",
                    opts.sweep.display()
                ));
            }
        }
    }
    let out = opts.out.clone().unwrap_or_else(|| default_out(&graph.name));
    prepare_out(&out, opts.existing)?;
    let t0 = Instant::now();
    if opts.jobs <= 1 {
        run_graph(&graph, &text, &out, opts.progress)?;
    } else {
        run_parallel(&graph, opts, &out)?;
    }
    let sweep_s = t0.elapsed().as_secs_f64();
    let current = current_cells(&graph, &out)?;
    let old: &[CellCount] = reference
        .as_ref()
        .map(|r| r.cells.as_slice())
        .unwrap_or(&[]);
    let report = compare(old, &current, confidence)?;
    if opts.update {
        let prov = Provenance {
            sweep_name: graph.name.clone(),
            sweep_path: opts.sweep.display().to_string(),
            reference_path: opts.reference.display().to_string(),
            sweep_sha256: sha256_hex(&text),
            commit: git_commit(),
            date: utc_now(),
            machine: machine(opts.threads),
            rollout: format!(
                "{} episodes per cell, env seeds {} + i, {} envs in lockstep",
                graph.rollout.episodes, graph.rollout.seed_base, graph.rollout.n_envs
            ),
        };
        write_atomic(
            &opts.reference,
            render_reference(&current, &prov)?.as_bytes(),
        )?;
    }
    write_atomic(&out.join(REPORT_FILE), report.markdown().as_bytes())?;
    Ok(RegressOutcome {
        report,
        out,
        current,
        updated: opts.update,
        notes,
        sweep_s,
    })
}

/// `segbench regress ...`: prints the comparison; fails on a DROP or MISSING cell.
pub fn cli(args: &RegressArgs, threads: usize) -> Result<(), HarnessError> {
    if let Some(w) = &args.worker {
        let out = args.out.clone().ok_or_else(|| HarnessError::Invalid {
            what: "--worker".into(),
            value: w.clone(),
            accepted: "only with --out (set by `segbench regress --jobs n`)".into(),
        })?;
        return run_worker(&args.sweep, &out, w);
    }
    if args.jobs == 0 {
        return Err(HarnessError::Invalid {
            what: "--jobs".into(),
            value: "0".into(),
            accepted: "1 or more worker processes".into(),
        });
    }
    let opts = RegressOptions {
        sweep: args.sweep.clone(),
        reference: args.reference.clone(),
        update: args.update,
        out: args.out.clone(),
        // The default directory is regress's own scratch space: a rerun starts it afresh.
        // A directory named with --out may hold anything, so it is only replaced on request.
        existing: if args.reuse {
            Existing::Reuse
        } else if args.fresh || args.out.is_none() {
            Existing::Fresh
        } else {
            Existing::Refuse
        },
        confidence: args.confidence,
        jobs: args.jobs,
        threads,
        exe: std::env::current_exe().ok(),
        progress: true,
    };
    let o = regress(&opts)?;
    println!();
    print!("{}", o.report.markdown());
    for n in &o.notes {
        println!("note: {n}");
    }
    let reference = args.reference.display();
    println!(
        "regress {} vs {reference}: {} (sweep {:.0}s, results in {})",
        args.sweep.display(),
        o.report.summary(),
        o.sweep_s,
        o.out.display()
    );
    if o.updated {
        println!(
            "wrote {reference} ({} cells); commit it with the change that moved the numbers",
            o.current.len()
        );
        return Ok(());
    }
    if o.report.count(Status::New) > 0 {
        println!(
            "warning: {} cell(s) are not in the reference and were not checked; add them with \
             `{}`",
            o.report.count(Status::New),
            command_line(
                &args.sweep.display().to_string(),
                &reference.to_string(),
                true
            )
        );
    }
    if !o.report.failed() {
        return Ok(());
    }
    println!("\nFailing cells:\n{}", o.report.failures_markdown());
    let list: Vec<String> = o
        .report
        .rows
        .iter()
        .filter(|r| r.status.fails())
        .map(|r| {
            format!(
                "{} {}: {} -> {}",
                r.status.label(),
                r.id,
                count_cell(r.reference.as_ref()),
                count_cell(r.current.as_ref())
            )
        })
        .collect();
    Err(HarnessError::Invalid {
        what: format!("success rates of `{}`", args.sweep.display()),
        value: list.join("; "),
        accepted: format!(
            "every reference cell present and none significantly below its reference rate \
             (one-sided {:.0}% per cell); if the change is intended, regenerate the reference \
             with `{}` and commit it",
            100.0 * o.report.confidence,
            command_line(
                &args.sweep.display().to_string(),
                &reference.to_string(),
                true
            )
        ),
    })
}

fn sha256_hex(text: &str) -> String {
    hex::encode(Sha256::digest(text.as_bytes()))
}

pub use crate::machine::git_commit;

/// Days since 1970-01-01 as a (year, month, day) civil date (proleptic Gregorian).
pub fn civil_from_days(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y, m, d)
}

/// Seconds since the Unix epoch as `YYYY-MM-DDTHH:MM:SSZ`.
pub fn utc_string(secs: u64) -> String {
    let (y, m, d) = civil_from_days((secs / 86_400) as i64);
    let r = secs % 86_400;
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        r / 3600,
        (r % 3600) / 60,
        r % 60
    )
}

fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    utc_string(secs)
}

fn machine(threads: usize) -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .or_else(|_| std::fs::read_to_string("/etc/hostname"))
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown host".into());
    let cpu = crate::machine::cpu_model().unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(0);
    format!(
        "{host}, {cores} cores, {cpu}, {}-{}, {threads} compute thread(s) per process",
        std::env::consts::ARCH,
        std::env::consts::OS
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell(task: &str, variant: &str, s: usize, n: usize) -> CellCount {
        CellCount {
            id: CellId {
                task: task.into(),
                variant: variant.into(),
                n_demos: 20,
                seed: 0,
            },
            successes: s,
            episodes: n,
            eval_key: "0123456789abcdef".into(),
        }
    }

    fn prov() -> Provenance {
        Provenance {
            sweep_name: "quick".into(),
            sweep_path: "configs/sweeps/quick.toml".into(),
            reference_path: "results/reference/quick.csv".into(),
            sweep_sha256: "ab".repeat(32),
            commit: "deadbeef".into(),
            date: utc_string(0),
            machine: "test".into(),
            rollout: "10 episodes".into(),
        }
    }

    #[test]
    fn reference_round_trips_with_header() {
        let cells = vec![
            cell("reach_target-v0", "SegDiff", 9, 10),
            // Commas and quotes in labels survive the CSV quoting.
            cell("push_button-v0", "eta=0.5 [mode=rand, \"x\"]", 0, 10),
        ];
        let text = render_reference(&cells, &prov()).unwrap();
        assert!(text.contains(
            "# regenerate: segbench regress --sweep configs/sweeps/quick.toml --reference \
             results/reference/quick.csv --update"
        ));
        let r = parse_reference(&text, "ref.csv").unwrap();
        assert_eq!(r.cells, cells);
        assert_eq!(r.meta["sweep"], "quick");
        assert_eq!(r.meta["commit"], "deadbeef");
        assert_eq!(r.meta["date"], "1970-01-01T00:00:00Z");
    }

    #[test]
    fn malformed_references_name_the_line() {
        let head = "# sweep: quick\ntask,variant,n_demos,seed,successes,episodes,rate,eval_key\n";
        let err = |body: &str| {
            parse_reference(&format!("{head}{body}"), "ref.csv")
                .unwrap_err()
                .to_string()
        };
        let e = err("reach,SegDiff,20,0,9,10,0.9000,ab\nreach,SegDiff,20,0,x,10,0.9,ab\n");
        assert!(
            e.contains("ref.csv") && e.contains("line 4") && e.contains("`successes`: `x`"),
            "{e}"
        );
        let e = err("reach,SegDiff,20,0,9,10,0.9\n");
        assert!(e.contains("line 3: 7 fields, expected 8"), "{e}");
        let e = err("reach,SegDiff,20,0,11,10,1.1,ab\n");
        assert!(e.contains("line 3: 11 successes out of 10"), "{e}");
        let e = err("reach,SegDiff,20,0,9,10,0.5,ab\n");
        assert!(e.contains("line 3: rate 0.5 disagrees"), "{e}");
        let e = err("reach,SegDiff,20,0,0,0,0,ab\n");
        assert!(e.contains("line 3: column `episodes`: 0"), "{e}");
        let e = err("reach,SegDiff,20,0,9,10,0.9,ab\n\nreach,SegDiff,20,0,8,10,0.8,ab\n");
        assert!(
            e.contains(
                "line 5: duplicate cell reach / SegDiff / 20 demos / seed 0 (first on line 3)"
            ),
            "{e}"
        );
        let e = err("reach,SegDiff,20,0,9,10,0.9,xyz\n");
        assert!(e.contains("line 3: column `eval_key`"), "{e}");
        let e = err("");
        assert!(e.contains("no cells"), "{e}");
        let e = parse_reference("# only a comment\ntask,variant,seed\n", "r.csv")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 2: expected the column header"), "{e}");
        let e = parse_reference("", "r.csv").unwrap_err().to_string();
        assert!(e.contains("no column header"), "{e}");
    }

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

    #[test]
    fn civil_dates() {
        assert_eq!(utc_string(0), "1970-01-01T00:00:00Z");
        assert_eq!(utc_string(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(utc_string(1_798_761_599), "2026-12-31T23:59:59Z");
        assert_eq!(civil_from_days(-1), (1969, 12, 31));
    }

    #[test]
    fn worker_specs() {
        assert_eq!(parse_worker("1/2").unwrap(), (1, 2));
        for bad in ["2/2", "0/0", "x", "1"] {
            assert!(parse_worker(bad).is_err(), "{bad}");
        }
    }
}
