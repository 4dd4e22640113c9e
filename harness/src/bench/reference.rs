//! The PyTorch reference of the policy benchmark: the spec handed to
//! `scripts/torch_reference.py`, the results it returns, and the segbench / PyTorch ratios.
//!
//! The Rust side knows the exact networks it trained (configs, data shapes, token layout,
//! parameter counts), so it writes them as a JSON spec and the Python script rebuilds the
//! same networks, loss, AdamW and DDIM loops in PyTorch on CPU with the same thread count.
//! Comparing the parameter counts both sides report catches a reference that drifted from
//! the engine; a mismatch is flagged in the report rather than silently producing ratios
//! of different networks. The script is optional (PyTorch is a multi-gigabyte install that
//! CI never needs): without it the report simply has no ratio columns.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde::{Deserialize, Serialize};

use super::policies::{CaseBench, LatencyStats, PolicyBench, PolicyBenchConfig};
use crate::atomic::write_json_atomic;
use crate::error::HarnessError;

/// The script, relative to the repository root.
pub const SCRIPT: &str = "scripts/torch_reference.py";
/// How to install PyTorch into the venv (printed whenever it is missing).
pub const INSTALL_HINT: &str =
    "install it with `bash scripts/setup_torch.sh` (CPU PyTorch into the project venv, several GB; never needed by CI)";

/// The JSON the script reads: the timing rules of `c` plus one entry per given case.
pub fn torch_spec(c: &PolicyBenchConfig, cases: &[&CaseBench]) -> serde_json::Value {
    serde_json::json!({
        "threads": c.threads,
        "warmup": c.warmup,
        "min_iters": c.min_iters,
        "max_iters": c.max_iters,
        "budget_s": c.budget_s,
        "train_warmup": c.train_warmup,
        "train_steps": c.train_steps,
        "batches": c.batches,
        "cases": cases.iter().filter_map(|k| k.torch_spec.clone()).collect::<Vec<_>>(),
    })
}

/// Training timing of one case in PyTorch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TorchTrain {
    /// Batch trained on.
    pub batch: usize,
    /// Per-step timing.
    pub step: LatencyStats,
    /// `steps * batch / seconds`.
    pub samples_per_s: f64,
}

/// Inference timing of one workload at one batch size in PyTorch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TorchInfer {
    /// Workload key (see [`super::policies::Workload::key`]).
    pub workload: String,
    /// Batch (environments).
    pub batch: usize,
    /// Per-prediction timing.
    pub stats: LatencyStats,
}

/// One case of the script's results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TorchCase {
    /// `policy/size`, as in the spec.
    pub id: String,
    /// Parameter count of the PyTorch network.
    pub param_count: usize,
    /// Training timing.
    pub train: TorchTrain,
    /// Inference timings.
    pub inference: Vec<TorchInfer>,
}

/// What `scripts/torch_reference.py` writes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TorchResults {
    /// `torch.__version__`.
    pub torch_version: String,
    /// `torch.get_num_threads()` during the run.
    pub threads: usize,
    /// Python version.
    pub python: String,
    /// Implementation choices worth knowing (AdamW variant, ...).
    pub notes: Vec<String>,
    /// One entry per spec case.
    pub cases: Vec<TorchCase>,
}

impl TorchResults {
    /// Parses the script's JSON; `path` names the source in errors.
    pub fn from_json(text: &str, path: &str) -> Result<Self, HarnessError> {
        serde_json::from_str(text).map_err(|e| HarnessError::Format {
            path: path.to_string(),
            message: e.to_string(),
        })
    }

    /// Reads the script's JSON file.
    pub fn read(path: &Path) -> Result<Self, HarnessError> {
        let text = std::fs::read_to_string(path).map_err(|source| HarnessError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_json(&text, &path.display().to_string())
    }
}

impl TorchResults {
    /// Joins per-case runs of the script into one result (first run's versions; notes and
    /// cases concatenated, notes without repeats).
    pub fn merge(runs: Vec<TorchResults>) -> Option<TorchResults> {
        let mut it = runs.into_iter();
        let mut all = it.next()?;
        for r in it {
            for n in r.notes {
                if !all.notes.contains(&n) {
                    all.notes.push(n);
                }
            }
            all.cases.extend(r.cases);
        }
        Some(all)
    }
}

/// Training comparison of one case.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainComparison {
    /// PyTorch samples/s.
    pub torch_samples_per_s: f64,
    /// segbench samples/s / PyTorch samples/s (target >= 1).
    pub ratio: f64,
    /// The same in CPU time: PyTorch CPU ms per sample / segbench CPU ms per sample.
    pub cpu_ratio: f64,
}

/// Inference comparison of one variant at one batch size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InferComparison {
    /// Variant id.
    pub variant: String,
    /// Batch.
    pub batch: usize,
    /// PyTorch per-prediction timing.
    pub torch: LatencyStats,
    /// segbench full-batch prediction mean / PyTorch mean (target <= 0.6 at batch 1 for ACT and
    /// DP at paper size).
    pub ratio: f64,
    /// The same in CPU time.
    pub cpu_ratio: f64,
}

/// Comparison of one case.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaseComparison {
    /// `policy/size`.
    pub id: String,
    /// segbench parameter count.
    pub params: usize,
    /// PyTorch parameter count.
    pub torch_params: usize,
    /// Whether the counts agree (ratios of different networks mean nothing).
    pub params_match: bool,
    /// Training.
    pub train: Option<TrainComparison>,
    /// Inference rows that have a PyTorch counterpart.
    pub inference: Vec<InferComparison>,
}

/// Everything the reference adds to a report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Comparison {
    /// `torch.__version__`.
    pub torch_version: String,
    /// PyTorch's thread count.
    pub torch_threads: usize,
    /// Per case.
    pub cases: Vec<CaseComparison>,
    /// Mismatches and missing entries, one line each.
    pub warnings: Vec<String>,
}

fn ratio(a: f64, b: f64) -> f64 {
    if b > 0.0 && a.is_finite() && b.is_finite() {
        a / b
    } else {
        f64::NAN
    }
}

/// Joins a run with the PyTorch results: ratios per row, and a warning for every case or
/// row the reference lacks, every parameter-count mismatch and a different thread count.
pub fn compare(bench: &PolicyBench, torch: &TorchResults) -> Comparison {
    let mut warnings = Vec::new();
    if torch.threads != bench.config.threads {
        warnings.push(format!(
            "PyTorch ran with {} threads, segbench with {}",
            torch.threads, bench.config.threads
        ));
    }
    let mut cases = Vec::new();
    // A policy without a PyTorch reference (no torch spec) expects no results.
    for case in bench.cases.iter().filter(|c| c.torch_spec.is_some()) {
        let Some(t) = torch.cases.iter().find(|t| t.id == case.id) else {
            warnings.push(format!("PyTorch results have no case {}", case.id));
            continue;
        };
        let params_match = t.param_count == case.params;
        if !params_match {
            warnings.push(format!(
                "parameter count mismatch for {}: segbench {} vs PyTorch {} (the reference network differs; its ratios are not comparable)",
                case.id, case.params, t.param_count
            ));
        }
        let train = if t.train.batch == case.train.batch {
            let cpu_per_sample = |cpu_ms: f64, batch: usize| cpu_ms / batch.max(1) as f64;
            Some(TrainComparison {
                torch_samples_per_s: t.train.samples_per_s,
                ratio: ratio(case.train.samples_per_s, t.train.samples_per_s),
                cpu_ratio: ratio(
                    cpu_per_sample(t.train.step.cpu_mean_ms, t.train.batch),
                    cpu_per_sample(case.train.step.cpu_mean_ms, case.train.batch),
                ),
            })
        } else {
            warnings.push(format!(
                "{}: PyTorch trained at batch {}, segbench at {}",
                case.id, t.train.batch, case.train.batch
            ));
            None
        };
        let mut inference = Vec::new();
        for row in &case.inference {
            // A variant without a PyTorch workload has no ratio by design.
            let Some(workload) = &row.workload else {
                continue;
            };
            let Some(ti) = t
                .inference
                .iter()
                .find(|ti| ti.workload == *workload && ti.batch == row.batch)
            else {
                warnings.push(format!(
                    "PyTorch results have no {workload} at batch {} for {}",
                    row.batch, case.id
                ));
                continue;
            };
            let Some(pred) = &row.prediction else {
                warnings.push(format!(
                    "{} {} batch {}: no full-batch prediction was timed",
                    case.id, row.variant, row.batch
                ));
                continue;
            };
            inference.push(InferComparison {
                variant: row.variant.clone(),
                batch: row.batch,
                torch: ti.stats.clone(),
                ratio: ratio(pred.mean_ms, ti.stats.mean_ms),
                cpu_ratio: ratio(pred.cpu_mean_ms, ti.stats.cpu_mean_ms),
            });
        }
        cases.push(CaseComparison {
            id: case.id.clone(),
            params: case.params,
            torch_params: t.param_count,
            params_match,
            train,
            inference,
        });
    }
    Comparison {
        torch_version: torch.torch_version.clone(),
        torch_threads: torch.threads,
        cases,
        warnings,
    }
}

/// How the reference is used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TorchMode {
    /// Run it when the Python has torch; otherwise say how to install it and go on.
    Auto,
    /// Never run it.
    Off,
    /// Fail when it cannot run.
    Require,
}

impl TorchMode {
    /// Parses `auto` / `off` / `require`.
    pub fn parse(s: &str) -> Result<Self, HarnessError> {
        match s {
            "auto" => Ok(TorchMode::Auto),
            "off" => Ok(TorchMode::Off),
            "require" => Ok(TorchMode::Require),
            other => Err(HarnessError::Invalid {
                what: "--torch".into(),
                value: other.into(),
                accepted: "auto, off, require".into(),
            }),
        }
    }
}

/// The venv's Python: `$SEGBENCH_VENV/bin/python`, else `.venv/bin/python` (the same places
/// the robosuite bridge looks).
pub fn default_python() -> PathBuf {
    match std::env::var_os("SEGBENCH_VENV") {
        Some(v) => PathBuf::from(v).join("bin/python"),
        None => PathBuf::from(".venv/bin/python"),
    }
}

/// `torch.__version__` from `python`, or why it cannot be imported.
pub fn torch_version(python: &Path) -> Result<String, String> {
    let out = Command::new(python)
        .args(["-c", "import torch; print(torch.__version__)"])
        .output()
        .map_err(|e| format!("cannot run {}: {e}", python.display()))?;
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).trim().to_string())
    } else {
        let err = String::from_utf8_lossy(&out.stderr);
        let last = err.lines().last().unwrap_or("").trim().to_string();
        Err(format!("{} cannot import torch ({last})", python.display()))
    }
}

/// The script: `scripts/torch_reference.py` under the working directory, else under the
/// source tree this binary was built from.
pub fn script_path() -> PathBuf {
    let local = PathBuf::from(SCRIPT);
    if local.exists() {
        return local;
    }
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(SCRIPT)
}

/// Writes the spec, runs the script (its output goes to this process's stdout/stderr) with
/// the same thread count, and reads its results.
pub fn run_reference(
    python: &Path,
    spec: &serde_json::Value,
) -> Result<TorchResults, HarnessError> {
    let dir = std::env::temp_dir().join(format!("segbench-torch-{}", std::process::id()));
    let spec_path = dir.join("spec.json");
    let out_path = dir.join("torch.json");
    write_json_atomic(&spec_path, spec)?;
    let threads = spec["threads"].as_u64().unwrap_or(1).to_string();
    let script = script_path();
    let status = Command::new(python)
        .arg(&script)
        .arg("--spec")
        .arg(&spec_path)
        .arg("--out")
        .arg(&out_path)
        .env("OMP_NUM_THREADS", &threads)
        .env("MKL_NUM_THREADS", &threads)
        .status()
        .map_err(|source| HarnessError::Io {
            path: python.display().to_string(),
            source,
        });
    let result = status.and_then(|s| {
        if s.success() {
            TorchResults::read(&out_path)
        } else {
            Err(HarnessError::Invalid {
                what: "PyTorch reference".into(),
                value: format!("{} exited with {s}", script.display()),
                accepted: "a successful run".into(),
            })
        }
    });
    let _ = std::fs::remove_dir_all(&dir);
    result
}
