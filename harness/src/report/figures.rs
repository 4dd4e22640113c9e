//! The report's own figures: the training curves of every model of the sweep, and per cell
//! the trace figures of its first traced success and first traced failure (and the pair).

use std::path::Path;

use plotters::prelude::*;

use super::page::{figure, Figure};
use crate::cmd::plot::{draw_err, draw_legend_sized, publish, DrawResult};
use crate::error::HarnessError;
use crate::results::{dataset_rel, EvalRecord, LossPoint, PLOTS_DIR};
use crate::sweep::keys::short;
use crate::trace::plot::{draw_pair, draw_trace, DemoPaths};
use crate::trace::{read_trace, EpisodeTrace, TRACE_DIR};

/// Most trace files read per cell while looking for a success and a failure.
const MAX_TRACES_SCANNED: usize = 64;

/// One model's learning curve.
#[derive(Debug, Clone)]
pub struct LossSeries {
    /// Task it was trained on (one panel per task).
    pub task: String,
    /// Legend label.
    pub label: String,
    /// Mean loss per reporting window.
    pub points: Vec<LossPoint>,
}

/// Training loss against steps, one panel per task, log-scaled loss.
pub fn draw_loss(path: &Path, series: &[LossSeries]) -> Result<(), HarnessError> {
    let mut tasks: Vec<&str> = Vec::new();
    for s in series {
        if !tasks.contains(&s.task.as_str()) {
            tasks.push(&s.task);
        }
    }
    let cols = tasks.len().clamp(1, 3);
    let rows = tasks.len().div_ceil(cols);
    let (w, h) = (520 * cols as u32, 380 * rows as u32 + 50);
    publish(path, |tmp| {
        let draw = || -> DrawResult<()> {
            let root = BitMapBackend::new(tmp, (w, h)).into_drawing_area();
            root.fill(&WHITE)?;
            let body = root.titled(
                "Training loss (mean per 1/50 of the run)",
                ("sans-serif", 24),
            )?;
            let areas = body.split_evenly((rows, cols));
            for (area, task) in areas.iter().zip(&tasks) {
                let mine: Vec<&LossSeries> = series.iter().filter(|s| s.task == *task).collect();
                let pts = mine.iter().flat_map(|s| s.points.iter());
                let x1 = pts.clone().map(|p| p.step as f64).fold(1.0, f64::max);
                let lo = pts
                    .clone()
                    .map(|p| f64::from(p.loss))
                    .filter(|v| *v > 0.0)
                    .fold(f64::INFINITY, f64::min);
                let hi = pts.map(|p| f64::from(p.loss)).fold(0.0, f64::max);
                let (lo, hi) = if lo.is_finite() && hi > lo {
                    (lo * 0.8, hi * 1.25)
                } else {
                    (1e-4, 1.0)
                };
                let mut chart = ChartBuilder::on(area)
                    .caption(*task, ("sans-serif", 18))
                    .margin(8)
                    .x_label_area_size(32)
                    .y_label_area_size(60)
                    .build_cartesian_2d(0f64..x1, (lo..hi).log_scale())?;
                chart
                    .configure_mesh()
                    .x_desc("step")
                    .y_desc("loss")
                    .draw()?;
                for (i, s) in mine.iter().enumerate() {
                    let c = Palette99::pick(i).to_rgba();
                    chart
                        .draw_series(LineSeries::new(
                            s.points
                                .iter()
                                .filter(|p| p.loss > 0.0)
                                .map(|p| (p.step as f64, f64::from(p.loss))),
                            c.stroke_width(2),
                        ))?
                        .label(s.label.as_str())
                        .legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2))
                        });
                }
                draw_legend_sized(&mut chart, SeriesLabelPosition::UpperRight, 12)?;
            }
            root.present()?;
            Ok(())
        };
        draw().map_err(|e| draw_err(path, e))
    })
}

/// The trace files of one evaluation directory, in episode order.
fn trace_files(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut files: Vec<_> = std::fs::read_dir(dir.join(TRACE_DIR))
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.path())
                .filter(|p| p.to_string_lossy().ends_with(".json.gz"))
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    files
}

/// Draws the cell's first traced success and first traced failure (over its seeds, in seed
/// order) and, when it has both, the pair; returns them as figures. Unreadable traces and
/// missing demos become notes, not errors: the rest of the report still renders.
pub fn cell_traces(
    root: &Path,
    anchor: &str,
    recs: &[&EvalRecord],
    notes: &mut Vec<String>,
) -> Result<Vec<Figure>, HarnessError> {
    // (training seed, trace): two seeds' episode 0 share an env seed.
    let mut success: Option<(u64, EpisodeTrace)> = None;
    let mut failure: Option<(u64, EpisodeTrace)> = None;
    let mut demos_key = None;
    let mut scanned = 0;
    'outer: for r in recs {
        for f in trace_files(&root.join(&r.dir)) {
            if scanned == MAX_TRACES_SCANNED || (success.is_some() && failure.is_some()) {
                break 'outer;
            }
            scanned += 1;
            match read_trace(&f) {
                Ok(t) => {
                    demos_key.get_or_insert_with(|| r.job.collect_key.clone());
                    let slot = if t.success {
                        &mut success
                    } else {
                        &mut failure
                    };
                    if slot.is_none() {
                        *slot = Some((r.job.seed, t));
                    }
                }
                Err(e) => notes.push(format!("trace skipped: {e}")),
            }
        }
    }
    if success.is_none() && failure.is_none() {
        return Ok(Vec::new());
    }
    let demos = match demos_key {
        Some(k) => {
            let ds_path = root.join(dataset_rel(short(&k)));
            match segbench_data::Dataset::open(&ds_path) {
                Ok(ds) => DemoPaths::from_dataset(&ds),
                Err(e) => {
                    notes.push(format!(
                        "{anchor}: demos not drawn under the traces ({}: {e})",
                        ds_path.display()
                    ));
                    DemoPaths::default()
                }
            }
        }
        None => DemoPaths::default(),
    };
    let dir = root.join(PLOTS_DIR).join("traces").join(anchor);
    let mut out = Vec::new();
    for (train_seed, t) in [&success, &failure].into_iter().flatten() {
        let path = dir.join(format!("seed{train_seed}_episode{:04}.png", t.episode));
        std::fs::create_dir_all(&dir).map_err(|source| HarnessError::Io {
            path: dir.display().to_string(),
            source,
        })?;
        draw_trace(&path, t, &demos)?;
        let what = if t.success { "success" } else { "failure" };
        out.push(figure(
            root,
            &path,
            format!(
                "{what}: training seed {train_seed}, episode {} (env seed {}), {} steps",
                t.episode,
                t.seed,
                t.steps.len()
            ),
        )?);
    }
    if let (Some((_, s)), Some((_, f))) = (&success, &failure) {
        let path = dir.join("success_vs_failure.png");
        draw_pair(&path, s, f, &demos)?;
        out.push(figure(root, &path, "success vs failure".into())?);
    }
    Ok(out)
}
