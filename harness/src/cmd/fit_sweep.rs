//! `segbench fit --sweep DIR`: the sampling-fit probe ([`crate::cmd::fit`]) on every trained
//! model of a sweep, summarised per training variant and task.
//!
//! Each finished training job (`train/<key>/job.json` with its weights) of a policy that has
//! a probe is measured on its training demos and on every `--held-out` file of its task;
//! the reports go to `fit/<key>.json` ([`SweepFitFile`], atomically) and a later run with
//! the same settings, held-out files and report format reads them instead of measuring
//! again (resumable, like the sweep). The table (`fit.md`, also printed) has one row per training variant and
//! task: the mean over seeds of each metric's mean, training demos then held-out demos.
//! Rows follow the sweep's variant order (`plan.json`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use segbench_policies::fit::FitRequest;
use segbench_policies::registry;

use crate::atomic::write_atomic;
use crate::cmd::fit::{fit_cached, short, DemoCache, FitInfo, FitJob};
use crate::error::{io_err, HarnessError};
use crate::results::{
    read_plan, read_result, write_result, TrainMarker, TRAIN_DIR, TRAIN_MARKER, WEIGHTS,
};

/// Directory of the per-model reports inside the sweep.
pub const FIT_DIR: &str = "fit";
/// The summary table inside the sweep.
pub const FIT_TABLE: &str = "fit.md";

/// `fit/<key>.json`: one model's reports and what they were measured with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepFitFile {
    /// The probe's settings.
    pub request: FitRequest,
    /// Held-out files measured (those of the model's task), in order.
    pub held_out: Vec<String>,
    /// Training demos first, then each held-out file.
    pub infos: Vec<FitInfo>,
}

/// What to measure.
#[derive(Debug, Clone)]
pub struct SweepFitJob {
    /// Sweep output directory.
    pub dir: PathBuf,
    /// Demo files measured beside the training demos, each on the models of its task.
    pub held_out: Vec<PathBuf>,
    /// The probe's settings.
    pub request: FitRequest,
}

struct Model {
    dir: PathBuf,
    marker: TrainMarker,
}

fn models(root: &Path) -> Result<(Vec<Model>, usize), HarnessError> {
    let train = root.join(TRAIN_DIR);
    if !train.is_dir() {
        return Err(HarnessError::Invalid {
            what: "--sweep".into(),
            value: root.display().to_string(),
            accepted: format!("a sweep output directory (with {TRAIN_DIR}/)"),
        });
    }
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(&train)
        .map_err(io_err(&train))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join(TRAIN_MARKER).is_file() && p.join(WEIGHTS).is_file())
        .collect();
    dirs.sort();
    let (mut out, mut skipped) = (Vec::new(), 0);
    for dir in dirs {
        let marker: TrainMarker = read_result(&dir.join(TRAIN_MARKER))?;
        let probed = registry::lookup(&marker.policy)
            .map(|e| e.fit.is_some())
            .unwrap_or(false);
        if probed {
            out.push(Model { dir, marker });
        } else {
            skipped += 1;
        }
    }
    Ok((out, skipped))
}

/// Measures (or reads back) every model; returns the files with their models' markers.
pub fn fit_sweep(job: &SweepFitJob) -> Result<Vec<(TrainMarker, SweepFitFile)>, HarnessError> {
    let (models, skipped) = models(&job.dir)?;
    if models.is_empty() {
        return Err(HarnessError::Invalid {
            what: "--sweep".into(),
            value: format!(
                "{} ({skipped} finished model(s), none of a policy with a fit probe)",
                job.dir.display()
            ),
            accepted: "a sweep with finished models of: ".to_string()
                + &registry::entries()
                    .iter()
                    .filter(|e| e.fit.is_some())
                    .map(|e| e.name)
                    .collect::<Vec<_>>()
                    .join(", "),
        });
    }
    // Each held-out file read once (kept for every model of its task), before any measurement.
    let mut cache = DemoCache::default();
    let mut held: Vec<(PathBuf, String)> = Vec::new();
    for p in &job.held_out {
        let task = cache.task_of(p)?.ok_or_else(|| HarnessError::Invalid {
            what: "--held-out".into(),
            value: p.display().to_string(),
            accepted: "a demo file that records its task (segbench collect writes it)".into(),
        })?;
        held.push((p.clone(), task));
    }
    let fit_dir = job.dir.join(FIT_DIR);
    std::fs::create_dir_all(&fit_dir).map_err(io_err(&fit_dir))?;
    let mut out = Vec::with_capacity(models.len());
    for m in models {
        let files: Vec<&PathBuf> = held
            .iter()
            .filter(|(_, t)| *t == m.marker.task)
            .map(|(p, _)| p)
            .collect();
        let names: Vec<String> = files.iter().map(|p| p.display().to_string()).collect();
        let path = fit_dir.join(format!("{}.json", crate::sweep::keys::short(&m.marker.key)));
        if path.is_file() {
            if let Ok(done) = read_result::<SweepFitFile>(&path) {
                let current = done
                    .infos
                    .iter()
                    .all(|i| i.report.format == segbench_policies::fit::FIT_FORMAT);
                if current && done.request == job.request && done.held_out == names {
                    out.push((m.marker, done));
                    continue;
                }
            }
        }
        let mut one = |demos: Option<PathBuf>| -> Result<FitInfo, HarnessError> {
            let mut infos = fit_cached(
                &FitJob {
                    checkpoints: vec![m.dir.clone()],
                    demos,
                    max_demos: None,
                    request: job.request.clone(),
                    out: None,
                    force: false,
                },
                &mut cache,
            )?;
            Ok(infos.remove(0))
        };
        let mut infos = vec![one(None)?];
        for f in &files {
            infos.push(one(Some((*f).clone()))?);
        }
        let file = SweepFitFile {
            request: job.request.clone(),
            held_out: names,
            infos,
        };
        write_result(&path, &file)?;
        eprintln!("fit {}: {}", m.marker.task, m.marker.variants.join(" / "));
        out.push((m.marker, file));
    }
    Ok(out)
}

/// Mean over a row's models of one metric's mean in report `which` (0 = training demos).
fn mean_of(files: &[&SweepFitFile], which: usize, metric: &str) -> Option<f64> {
    let v: Vec<f64> = files
        .iter()
        .filter_map(|f| f.infos.get(which)?.report.metric(metric).map(|m| m.mean))
        .collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// The per-variant table of `results` in the order of `variant_order` (labels).
pub fn sweep_table(results: &[(TrainMarker, SweepFitFile)], variant_order: &[String]) -> String {
    let mut rows: BTreeMap<(usize, String, String), Vec<&SweepFitFile>> = BTreeMap::new();
    let mut seeds: BTreeMap<(usize, String, String), Vec<u64>> = BTreeMap::new();
    for (marker, file) in results {
        let label = marker.variants.join(" / ");
        let pos = marker
            .variants
            .iter()
            .filter_map(|v| variant_order.iter().position(|o| o == v))
            .min()
            .unwrap_or(usize::MAX);
        let key = (pos, label, marker.task.clone());
        rows.entry(key.clone()).or_default().push(file);
        seeds.entry(key).or_default().push(marker.seed);
    }
    let metrics = [
        ("keypose_pos_mm", "keypose mm"),
        ("first_pos_mm", "first point mm"),
        ("traj_pos_mm", "trajectory mm"),
        ("keypose_rot_deg", "keypose deg"),
        ("rmse", "RMSE (norm.)"),
        ("duration_steps", "duration steps"),
        ("duration_bias_steps", "duration bias steps"),
    ];
    let held = results.iter().any(|(_, f)| f.infos.len() > 1);
    let mut s = String::from("| model (its variants) | task | seeds |");
    for (_, name) in metrics {
        s.push_str(&format!(" {name} |"));
    }
    s.push_str("\n|---|---|---|");
    s.push_str(&"---:|".repeat(metrics.len()));
    s.push('\n');
    for (key, files) in &rows {
        let (_, label, task) = key;
        let mut sd = seeds[key].clone();
        sd.sort_unstable();
        s.push_str(&format!(
            "| {label} | {task} | {} |",
            sd.iter()
                .map(|x| x.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ));
        for (m, _) in metrics {
            let cell = match (mean_of(files, 0, m), mean_of(files, 1, m)) {
                (None, _) => "-".to_string(),
                (Some(a), Some(b)) if held => format!("{} / {}", short(a), short(b)),
                (Some(a), _) => short(a),
            };
            s.push_str(&format!(" {cell} |"));
        }
        s.push('\n');
    }
    s.push_str(&format!(
        "\nSampling fit ({}): mean over the row's models of each error's mean over the \
         measured samples (`fit/<key>.json`), {}. Samples from fresh noise under the frame's \
         observation, compared with the frame's training target.\n",
        results
            .first()
            .map(|(_, f)| format!(
                "{} samples per model, SS {}, noise seed {}",
                f.infos[0].report.samples, f.infos[0].report.sampling_steps, f.request.seed
            ))
            .unwrap_or_default(),
        if held {
            "training demos / held-out demos (`--held-out`, the first file of the task)"
        } else {
            "training demos"
        }
    ));
    s
}

/// `segbench fit --sweep DIR [--held-out FILE ...]`: measures, writes `fit.md`, prints it.
pub fn run(job: SweepFitJob) -> Result<(), HarnessError> {
    let results = fit_sweep(&job)?;
    let order: Vec<String> = read_plan(&job.dir)?
        .map(|g| g.variants.into_iter().map(|v| v.label).collect())
        .unwrap_or_default();
    let table = sweep_table(&results, &order);
    let path = job.dir.join(FIT_TABLE);
    write_atomic(&path, table.as_bytes())?;
    print!("{table}");
    println!("wrote {}", path.display());
    Ok(())
}
