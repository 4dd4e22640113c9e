//! The regression reference CSV: its cells, parsing with line-numbered errors, and
//! rendering with the provenance header (regeneration command, sweep file and SHA-256,
//! rollout, commit, UTC date, machine).
//!
//! The file is `# key: value` comment lines, then the header [`COLUMNS`], then one row per
//! (task, variant, demos, seed) cell. The last two columns keep every episode's outcome
//! (`seed_base` and a string of `0`/`1`, episode i from env seed `seed_base + i`) so that a
//! check can pair episodes; files of the older 8-column layout ([`LEGACY_COLUMNS`], counts
//! only) still read, and their cells fall back to the unpaired test. Parsing checks what a
//! hand edit could break: field counts, integers, successes <= episodes, a `rate` that agrees
//! with the counts, outcomes that agree with both, hex keys and duplicate cells.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use sha2::{Digest, Sha256};

use crate::error::HarnessError;

/// Columns of a reference CSV, in order.
pub const COLUMNS: [&str; 10] = [
    "task",
    "variant",
    "n_demos",
    "seed",
    "successes",
    "episodes",
    "rate",
    "eval_key",
    "seed_base",
    "outcomes",
];
/// Columns of the older layout without per-episode outcomes (still read): the first eight.
pub const LEGACY_COLUMNS: &[&str] = COLUMNS.split_at(8).0;
/// Largest disagreement accepted between a reference row's `rate` and its counts (the file
/// writes four decimals).
const RATE_TOLERANCE: f64 = 1e-4;
/// The sweep and reference of `make regress` / `make regress-update`.
const MAKE_SWEEP: &str = "configs/sweeps/gate.toml";
const MAKE_REFERENCE: &str = "results/reference/gate.csv";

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
    /// Every episode's outcome, when known (a legacy reference has none).
    pub outcomes: Option<Outcomes>,
}

/// Per-episode successes of a cell: episode i was rolled out from env seed `seed_base + i`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Outcomes {
    /// Env seed of episode 0.
    pub seed_base: u64,
    /// Success of each episode, in seed order.
    pub success: Vec<bool>,
}

impl Outcomes {
    /// As written in the CSV: one `0` / `1` per episode.
    pub fn bits(&self) -> String {
        self.success
            .iter()
            .map(|&s| if s { '1' } else { '0' })
            .collect()
    }

    /// Parses [`Outcomes::bits`]; `None` for any character other than `0` / `1`.
    pub fn from_bits(seed_base: u64, bits: &str) -> Option<Outcomes> {
        let success = bits
            .chars()
            .map(|c| match c {
                '1' => Some(true),
                '0' => Some(false),
                _ => None,
            })
            .collect::<Option<Vec<bool>>>()?;
        Some(Outcomes { seed_base, success })
    }

    /// Whether episode i of both sides started from the same seed (same base and count).
    pub fn pairs_with(&self, other: &Outcomes) -> bool {
        self.seed_base == other.seed_base && self.success.len() == other.success.len()
    }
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
    let mut width = COLUMNS.len();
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
            if fields == COLUMNS {
                width = COLUMNS.len();
            } else if fields == LEGACY_COLUMNS {
                width = LEGACY_COLUMNS.len();
            } else {
                return Err(line_err(
                    origin,
                    n,
                    format!(
                        "expected the column header `{}` (or the older `{}`), found `{line}`",
                        COLUMNS.join(","),
                        LEGACY_COLUMNS.join(",")
                    ),
                ));
            }
            header_seen = true;
            continue;
        }
        if fields.len() != width {
            return Err(line_err(
                origin,
                n,
                format!(
                    "{} fields, expected {} ({})",
                    fields.len(),
                    width,
                    COLUMNS[..width].join(",")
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
        let no_outcomes =
            width < COLUMNS.len() || (fields[8].trim().is_empty() && fields[9].trim().is_empty());
        let outcomes = if !no_outcomes {
            let seed_base = int(8)?;
            let bits = fields[9].trim();
            let o = Outcomes::from_bits(seed_base, bits).ok_or_else(|| {
                line_err(
                    origin,
                    n,
                    "column `outcomes`: only `0` and `1` are accepted, one per episode",
                )
            })?;
            let ones = o.success.iter().filter(|&&x| x).count() as u64;
            if o.success.len() as u64 != episodes || ones != successes {
                return Err(line_err(
                    origin,
                    n,
                    format!(
                        "column `outcomes`: {} episodes with {ones} successes, but the counts \
                         say {successes}/{episodes} (regenerate the file rather than editing it)",
                        o.success.len()
                    ),
                ));
            }
            Some(o)
        } else {
            None
        };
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
            outcomes,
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
    /// CPU model alone (its own header line, compared by `regress`).
    pub cpu: String,
    /// Lines describing the gate's test and power (from [`super::power`]), one per line.
    pub gate: Vec<String>,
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
    line(format!("cpu: {}", prov.cpu));
    for g in &prov.gate {
        line(g.clone());
    }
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
            c.outcomes
                .as_ref()
                .map(|o| o.seed_base.to_string())
                .unwrap_or_default(),
            c.outcomes.as_ref().map(Outcomes::bits).unwrap_or_default(),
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

/// Hex SHA-256 of a text (the sweep file's, in the header).
pub fn sha256_hex(text: &str) -> String {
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

/// Now as `YYYY-MM-DDTHH:MM:SSZ`.
pub fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    utc_string(secs)
}

/// The machine line of the header: host, cores, CPU, platform, compute threads.
pub fn machine(threads: usize) -> String {
    let host = crate::machine::hostname().unwrap_or_else(|| "unknown host".into());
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
pub(crate) mod tests {
    use super::*;

    /// A cell of 20 demos, seed 0, with a fixed key.
    pub(crate) fn cell(task: &str, variant: &str, s: usize, n: usize) -> CellCount {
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
            outcomes: None,
        }
    }

    /// A cell with per-episode outcomes from seed 100000 (`bits`: one `0` / `1` each).
    pub(crate) fn paired(task: &str, variant: &str, bits: &str) -> CellCount {
        let o = Outcomes::from_bits(100_000, bits).unwrap();
        let s = o.success.iter().filter(|&&x| x).count();
        CellCount {
            outcomes: Some(o),
            ..cell(task, variant, s, bits.len())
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
            cpu: "Test CPU".into(),
            gate: vec!["- power line".into()],
            rollout: "10 episodes".into(),
        }
    }

    #[test]
    fn reference_round_trips_with_header() {
        let cells = vec![
            cell("reach_target-v0", "SegDiff", 9, 10),
            // Commas and quotes in labels survive the CSV quoting.
            cell("push_button-v0", "eta=0.5 [mode=rand, \"x\"]", 0, 10),
            paired("banana-v0", "RAND", "0110"),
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
        assert_eq!(r.meta["cpu"], "Test CPU");
        assert!(text.contains("banana-v0,RAND,20,0,2,4,0.5000,0123456789abcdef,100000,0110\n"));
        // The older 8-column layout still reads, without outcomes.
        let legacy = "task,variant,n_demos,seed,successes,episodes,rate,eval_key\n\
                      a,S,20,0,9,10,0.9000,ab\n";
        let r = parse_reference(legacy, "old.csv").unwrap();
        assert_eq!(r.cells[0].outcomes, None);
        assert_eq!(r.cells[0].successes, 9);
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
        let new_head = format!("{}\n", COLUMNS.join(","));
        let err10 = |body: &str| {
            parse_reference(&format!("{new_head}{body}"), "ref.csv")
                .unwrap_err()
                .to_string()
        };
        let e = err10("a,S,20,0,2,3,0.6667,ab,100000,1101\n");
        assert!(
            e.contains("line 2: column `outcomes`: 4 episodes with 3 successes"),
            "{e}"
        );
        let e = err10("a,S,20,0,2,4,0.5000,ab,100000,1101\n");
        assert!(e.contains("but the counts say 2/4"), "{e}");
        let e = err10("a,S,20,0,2,4,0.5000,ab,100000,1x10\n");
        assert!(e.contains("only `0` and `1`"), "{e}");
        let e = err10("a,S,20,0,2,4,0.5000,ab,-1,1010\n");
        assert!(e.contains("`seed_base`: `-1`"), "{e}");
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
    fn civil_dates() {
        assert_eq!(utc_string(0), "1970-01-01T00:00:00Z");
        assert_eq!(utc_string(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(utc_string(1_798_761_599), "2026-12-31T23:59:59Z");
        assert_eq!(civil_from_days(-1), (1969, 12, 31));
    }
}
