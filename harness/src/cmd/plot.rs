//! `segbench plot`: PNG figures of a sweep's results (plotters, bitmap backend).
//!
//! * Curves of success against a numeric setting: interpolation length L and update factor
//!   eta (the paper's ablation figure), training steps (learning curves: separate models
//!   trained for different `train_steps`) and demo count. A *series* is a set of
//!   evaluations that agree on every setting except the plotted one (policy, profile, the
//!   other training and inference overrides, demo count); the x value comes from the
//!   overrides, else from the resolved training config (so the default L = 25 of the
//!   "RAND" row joins the "L=10 (w/o DTE)" rows). Series with fewer than two x values are
//!   left out. Each figure has an "Average over tasks" panel and one panel per task; error
//!   bars are the table's 95% intervals (Wilson per task, bootstrap over tasks for the
//!   average).
//! * The reconstruction-distance histogram per task (the paper's threshold figure) from
//!   the training directories' `recon.csv`, with the max / p99 / p95 thresholds marked.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use plotters::prelude::*;

use super::table::{avg_of, cells_by_task};
use crate::error::HarnessError;
use crate::results::{load_results, EvalRecord, SweepResults, PLOTS_DIR, RECON_CSV};

/// A plotted curve family: x key, file stem, title and axis label.
#[derive(Debug, Clone)]
pub struct CurveSpec {
    /// Setting on the x axis: a training or inference key, or `n_demos`.
    pub key: String,
    /// Output file stem (`plots/<stem>.png`).
    pub stem: String,
    /// Figure title.
    pub title: String,
    /// x axis label.
    pub x_label: String,
}

impl CurveSpec {
    /// A curve over `key` with generic names.
    pub fn generic(key: &str) -> Self {
        CurveSpec {
            key: key.to_string(),
            stem: format!("curve_{}", key.replace('.', "_")),
            title: format!("Success vs {key}"),
            x_label: key.to_string(),
        }
    }
}

/// The default figures: L, eta, training steps, demo count.
pub fn default_curves() -> Vec<CurveSpec> {
    vec![
        CurveSpec {
            key: "interp_len".into(),
            stem: "ablation_L".into(),
            title: "Success vs interpolation length L".into(),
            x_label: "L".into(),
        },
        CurveSpec {
            key: "eta".into(),
            stem: "ablation_eta".into(),
            title: "Success vs update factor eta".into(),
            x_label: "eta".into(),
        },
        CurveSpec {
            key: "train_steps".into(),
            stem: "learning_curve".into(),
            title: "Success vs training steps".into(),
            x_label: "training steps".into(),
        },
        CurveSpec {
            key: "n_demos".into(),
            stem: "demos".into(),
            title: "Success vs number of demonstrations".into(),
            x_label: "demos".into(),
        },
    ]
}

/// One point of a curve.
#[derive(Debug, Clone, PartialEq)]
pub struct CurvePoint {
    /// x value.
    pub x: f64,
    /// Per task: (mean, ci_lo, ci_hi) as fractions.
    pub tasks: BTreeMap<String, (f64, f64, f64)>,
    /// Average over tasks: (mean, ci_lo, ci_hi).
    pub avg: (f64, f64, f64),
}

/// A series of points sharing every setting but x.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    /// Legend label.
    pub label: String,
    /// Points, by increasing x.
    pub points: Vec<CurvePoint>,
}

fn lookup_path<'a>(v: &'a serde_json::Value, dotted: &str) -> Option<&'a serde_json::Value> {
    let mut cur = v;
    for p in dotted.split('.') {
        cur = cur.get(p)?;
    }
    Some(cur)
}

/// The numeric value of setting `key` for a record (None when it has none).
pub fn x_value(r: &EvalRecord, key: &str) -> Option<f64> {
    let job = &r.job;
    if key == "n_demos" {
        return Some(job.n_demos as f64);
    }
    if let Some(v) = job.eval_sets.get(key).or_else(|| job.train_sets.get(key)) {
        return v.parse().ok();
    }
    let cfg = &r.train_config;
    lookup_path(cfg, key)
        .or_else(|| lookup_path(cfg, &format!("inference.{key}")))
        .and_then(|v| v.as_f64())
}

/// The curves of `key` over the records.
pub fn curves(records: &[EvalRecord], key: &str, tasks: &[String]) -> Vec<Curve> {
    type SeriesKey = (
        String,
        String,
        Vec<(String, String)>,
        Vec<(String, String)>,
        Option<usize>,
    );
    let series_of = |r: &EvalRecord| -> SeriesKey {
        let strip = |m: &BTreeMap<String, String>| -> Vec<(String, String)> {
            m.iter()
                .filter(|(k, _)| k.as_str() != key)
                .map(|(k, v)| (k.clone(), v.clone()))
                .collect()
        };
        (
            r.job.policy.clone(),
            r.job.profile.clone(),
            strip(&r.job.train_sets),
            strip(&r.job.eval_sets),
            (key != "n_demos").then_some(r.job.n_demos),
        )
    };
    // Series in order of first appearance (records come in plan order).
    let mut order: Vec<SeriesKey> = Vec::new();
    let mut groups: BTreeMap<SeriesKey, BTreeMap<u64, Vec<&EvalRecord>>> = BTreeMap::new();
    for r in records {
        let Some(x) = x_value(r, key) else { continue };
        if !x.is_finite() {
            continue;
        }
        let s = series_of(r);
        if !order.contains(&s) {
            order.push(s.clone());
        }
        let at = groups.entry(s).or_default().entry(x.to_bits()).or_default();
        // Two variants with identical settings (e.g. "RAND" and an explicit "L=25" row) are
        // the same evaluation; count each (task, seed) once.
        if !at
            .iter()
            .any(|o| o.job.task == r.job.task && o.job.seed == r.job.seed)
        {
            at.push(r);
        }
    }
    order.retain(|s| groups[s].len() >= 2);
    let demo_counts: BTreeSet<Option<usize>> = order.iter().map(|s| s.4).collect();
    let profiles: BTreeSet<&String> = order.iter().map(|s| &s.1).collect();
    let policies: BTreeSet<&String> = order.iter().map(|s| &s.0).collect();
    // Legends name only what tells the series apart.
    let common: BTreeSet<(String, String)> = order
        .iter()
        .map(|s| s.2.iter().chain(&s.3).cloned().collect::<BTreeSet<_>>())
        .reduce(|a, b| a.intersection(&b).cloned().collect())
        .unwrap_or_default();
    let mut out = Vec::new();
    for s in &order {
        let by_x = &groups[s];
        let mut points: Vec<CurvePoint> = by_x
            .iter()
            .map(|(bits, rs)| {
                let cells = cells_by_task(rs, tasks);
                let avg = avg_of(&cells)
                    .map(|a| (a.mean, a.ci.0, a.ci.1))
                    .unwrap_or_default();
                CurvePoint {
                    x: f64::from_bits(*bits),
                    tasks: tasks
                        .iter()
                        .zip(&cells)
                        .filter_map(|(t, c)| {
                            c.as_ref().map(|c| (t.clone(), (c.mean, c.ci.0, c.ci.1)))
                        })
                        .collect(),
                    avg,
                }
            })
            .collect();
        points.sort_by(|a, b| a.x.total_cmp(&b.x));
        let mut parts = Vec::new();
        if policies.len() > 1 || order.len() == 1 {
            parts.push(s.0.clone());
        }
        if profiles.len() > 1 {
            parts.push(format!("({})", s.1));
        }
        for (k, v) in s.2.iter().chain(&s.3) {
            if !common.contains(&(k.clone(), v.clone())) {
                parts.push(format!("{k}={v}"));
            }
        }
        if demo_counts.len() > 1 {
            if let Some(n) = s.4 {
                parts.push(format!("{n} demos"));
            }
        }
        let label = if parts.is_empty() {
            s.0.clone()
        } else {
            parts.join(" ")
        };
        out.push(Curve { label, points });
    }
    out
}

pub(crate) type DrawResult<T> = Result<T, Box<dyn std::error::Error>>;

pub(crate) fn draw_err(path: &Path, e: Box<dyn std::error::Error>) -> HarnessError {
    HarnessError::Format {
        path: path.display().to_string(),
        message: format!("drawing the plot: {e}"),
    }
}

fn grid_shape(n: usize) -> (usize, usize) {
    let cols = n.clamp(1, 3);
    (n.div_ceil(cols), cols)
}

fn bare(id: &str) -> &str {
    segbench_envs::registry::split_version(id)
        .map(|(n, _)| n)
        .unwrap_or(id)
}

/// A tick label without trailing zeros (`10`, `0.25`).
fn tick(v: f64) -> String {
    let s = format!("{v:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

pub(crate) fn pad_range(lo: f64, hi: f64) -> (f64, f64) {
    if (hi - lo).abs() < 1e-12 {
        (lo - 1.0, hi + 1.0)
    } else {
        let p = 0.06 * (hi - lo);
        (lo - p, hi + p)
    }
}

/// The series legend of a panel, boxed at `position`.
fn draw_legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
) -> DrawResult<()>
where
    DB::ErrorType: 'static,
{
    draw_legend_sized(chart, position, 14)
}

/// [`draw_legend`] with labels of `font` pixels (the trace and report figures' small
/// panels use 12).
pub(crate) fn draw_legend_sized<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
    font: u32,
) -> DrawResult<()>
where
    DB::ErrorType: 'static,
{
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(position)
        .label_font(("sans-serif", font))
        .draw()?;
    Ok(())
}

/// Draws one curve figure: an average panel plus one panel per task.
pub fn draw_curves(
    path: &Path,
    spec: &CurveSpec,
    curves: &[Curve],
    tasks: &[String],
) -> Result<(), HarnessError> {
    let panels: Vec<Option<&String>> = std::iter::once(None)
        .chain(tasks.iter().map(Some))
        .collect();
    let (rows, cols) = grid_shape(panels.len());
    let (w, h) = (460 * cols as u32, 360 * rows as u32 + 50);
    let draw = || -> DrawResult<()> {
        let root = BitMapBackend::new(path, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let body = root.titled(&spec.title, ("sans-serif", 28))?;
        let areas = body.split_evenly((rows, cols));
        let xs: Vec<f64> = curves
            .iter()
            .flat_map(|c| c.points.iter().map(|p| p.x))
            .collect();
        let (x0, x1) = pad_range(
            xs.iter().copied().fold(f64::INFINITY, f64::min),
            xs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        );
        for (area, panel) in areas.iter().zip(&panels) {
            let caption = match panel {
                None => "Average over tasks".to_string(),
                Some(t) => bare(t).to_string(),
            };
            let mut chart = ChartBuilder::on(area)
                .caption(caption, ("sans-serif", 20))
                .margin(10)
                .x_label_area_size(40)
                .y_label_area_size(50)
                .build_cartesian_2d(x0..x1, 0f64..105f64)?;
            chart
                .configure_mesh()
                .x_desc(spec.x_label.as_str())
                .x_label_formatter(&|v| tick(*v))
                .y_desc("success %")
                .y_label_formatter(&|v| format!("{v:.0}"))
                .draw()?;
            for (i, c) in curves.iter().enumerate() {
                let color = Palette99::pick(i).to_rgba();
                let pts: Vec<(f64, f64, f64, f64)> = c
                    .points
                    .iter()
                    .filter_map(|p| {
                        let v = match panel {
                            None => Some(p.avg),
                            Some(t) => p.tasks.get(*t).copied(),
                        };
                        v.map(|(m, lo, hi)| (p.x, 100.0 * m, 100.0 * lo, 100.0 * hi))
                    })
                    .collect();
                if pts.is_empty() {
                    continue;
                }
                let series = chart.draw_series(LineSeries::new(
                    pts.iter().map(|p| (p.0, p.1)),
                    color.stroke_width(2),
                ))?;
                if panel.is_none() {
                    series.label(c.label.clone()).legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                    });
                }
                chart.draw_series(
                    pts.iter()
                        .map(|p| Circle::new((p.0, p.1), 4, color.filled())),
                )?;
                chart.draw_series(pts.iter().map(|p| {
                    ErrorBar::new_vertical(p.0, p.2, p.1, p.3, color.stroke_width(1), 8)
                }))?;
            }
            if panel.is_none() {
                draw_legend(&mut chart, SeriesLabelPosition::LowerRight)?;
            }
        }
        root.present()?;
        Ok(())
    };
    draw().map_err(|e| draw_err(path, e))
}

/// Reads the RMSE column of a `recon.csv`.
pub fn read_recon(path: &Path) -> Result<Vec<f32>, HarnessError> {
    let mut rd = csv::Reader::from_path(path).map_err(|e| HarnessError::Format {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    let mut out = Vec::new();
    for rec in rd.records() {
        let rec = rec.map_err(|e| HarnessError::Format {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        let v: f32 = rec
            .get(1)
            .and_then(|s| s.trim().parse().ok())
            .ok_or_else(|| HarnessError::Format {
                path: path.display().to_string(),
                message: format!(
                    "line {:?}: expected `sample,rmse`",
                    rec.position().map(|p| p.line())
                ),
            })?;
        out.push(v);
    }
    Ok(out)
}

/// Per task: the variant whose models were measured and the pooled RMSE values.
pub type ReconData = Vec<(String, String, Vec<f32>)>;

/// Collects reconstruction RMSE per task from the models of `variant` (default: per task,
/// the first variant in sweep order whose models have a non-empty recon.csv), pooling
/// that variant's training seeds.
pub fn recon_data(
    root: &Path,
    res: &SweepResults,
    variant: Option<&str>,
) -> Result<ReconData, HarnessError> {
    let mut out = Vec::new();
    for task in &res.tasks {
        let candidates: Vec<&String> = match variant {
            Some(v) => res.variants.iter().filter(|l| l.as_str() == v).collect(),
            None => res.variants.iter().collect(),
        };
        for v in candidates {
            let dirs: BTreeSet<&String> = res
                .records
                .iter()
                .filter(|r| &r.job.task == task && &r.job.variant == v)
                .map(|r| &r.job.train_dir)
                .collect();
            let mut values = Vec::new();
            for d in dirs {
                let p = root.join(d).join(RECON_CSV);
                if p.is_file() {
                    values.extend(read_recon(&p)?);
                }
            }
            if !values.is_empty() {
                out.push((task.clone(), v.clone(), values));
                break;
            }
        }
    }
    Ok(out)
}

/// Draws the reconstruction-distance histograms, one panel per task.
pub fn draw_recon(path: &Path, data: &ReconData) -> Result<(), HarnessError> {
    let (rows, cols) = grid_shape(data.len());
    let (w, h) = (460 * cols as u32, 340 * rows as u32 + 50);
    let draw = || -> DrawResult<()> {
        let root = BitMapBackend::new(path, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let title = if cols >= 2 {
            "Reconstruction distance (DDIM inversion + sampling RMSE) on the training set"
        } else {
            "Reconstruction distance (training set)"
        };
        let body = root.titled(title, ("sans-serif", 24))?;
        let areas = body.split_evenly((rows, cols));
        for (area, (task, variant, values)) in areas.iter().zip(data) {
            let stats = segbench_policies::segdiff::ReconStats::from_values(values, 0, 0);
            let hi = f64::from(stats.max).max(1e-6) * 1.08;
            const BINS: usize = 30;
            let width = hi / BINS as f64;
            let mut counts = [0usize; BINS];
            for &v in values {
                let b = ((f64::from(v) / width) as usize).min(BINS - 1);
                counts[b] += 1;
            }
            let top = counts.iter().copied().max().unwrap_or(1).max(1) as f64 * 1.15;
            let mut chart = ChartBuilder::on(area)
                .caption(
                    format!("{} ({}, n={})", bare(task), variant, stats.n),
                    ("sans-serif", 18),
                )
                .margin(10)
                .x_label_area_size(40)
                .y_label_area_size(50)
                .build_cartesian_2d(0f64..hi, 0f64..top)?;
            chart
                .configure_mesh()
                .x_desc("RMSE (normalised actions)")
                .y_desc("samples")
                .y_label_formatter(&|v| format!("{v:.0}"))
                .draw()?;
            chart.draw_series(counts.iter().enumerate().map(|(i, &c)| {
                let x0 = i as f64 * width;
                Rectangle::new([(x0, 0.0), (x0 + width, c as f64)], BLUE.mix(0.5).filled())
            }))?;
            for (name, v, color) in [
                ("max", stats.max, RED),
                ("p99", stats.p99, MAGENTA),
                ("p95", stats.p95, GREEN),
            ] {
                let x = f64::from(v);
                chart
                    .draw_series(LineSeries::new(
                        vec![(x, 0.0), (x, top)],
                        color.stroke_width(2),
                    ))?
                    .label(format!("{name} = {v:.3}"))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                    });
            }
            draw_legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
        }
        root.present()?;
        Ok(())
    };
    draw().map_err(|e| draw_err(path, e))
}

/// What `plot_sweep` wrote and what it left out.
#[derive(Debug, Clone, Default)]
pub struct PlotReport {
    /// PNG files written.
    pub written: Vec<PathBuf>,
    /// Figures without data, with the reason.
    pub skipped: Vec<String>,
}

/// Draws into a temporary `.png` sibling (the backend picks the format from the
/// extension) and renames it over `path`, so a figure is never seen half-written.
pub(crate) fn publish(
    path: &Path,
    draw: impl FnOnce(&Path) -> Result<(), HarnessError>,
) -> Result<(), HarnessError> {
    crate::atomic::check_output(path, "plot path")?;
    let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("plot");
    let tmp = path.with_file_name(format!("{stem}.tmp{}.png", std::process::id()));
    if let Err(e) = draw(&tmp) {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    std::fs::rename(&tmp, path).map_err(|source| HarnessError::Io {
        path: path.display().to_string(),
        source,
    })
}

/// Draws every figure the results support into `<root>/plots/`.
pub fn plot_sweep(
    root: &Path,
    specs: &[CurveSpec],
    recon_variant: Option<&str>,
) -> Result<PlotReport, HarnessError> {
    let res = load_results(root)?;
    let dir = root.join(PLOTS_DIR);
    std::fs::create_dir_all(&dir).map_err(|source| HarnessError::Io {
        path: dir.display().to_string(),
        source,
    })?;
    let mut report = PlotReport::default();
    let tasks: Vec<String> = res
        .tasks
        .iter()
        .filter(|t| res.records.iter().any(|r| &r.job.task == *t))
        .cloned()
        .collect();
    for spec in specs {
        let cs = curves(&res.records, &spec.key, &tasks);
        if cs.is_empty() {
            report.skipped.push(format!(
                "{}: no series of evaluations differing only in `{}` with two or more values",
                spec.stem, spec.key
            ));
            continue;
        }
        let path = dir.join(format!("{}.png", spec.stem));
        publish(&path, |tmp| draw_curves(tmp, spec, &cs, &tasks))?;
        report.written.push(path);
    }
    let data = recon_data(root, &res, recon_variant)?;
    if data.is_empty() {
        report
            .skipped
            .push("recon_hist: no training directory with a non-empty recon.csv".into());
    } else {
        let path = dir.join("recon_hist.png");
        publish(&path, |tmp| draw_recon(tmp, &data))?;
        report.written.push(path);
    }
    Ok(report)
}

/// `segbench plot DIR [--x KEY ...] [--recon-variant LABEL]`: the default curves plus one
/// per extra key, and the reconstruction histogram.
pub fn run(
    dir: &Path,
    extra_x: &[String],
    recon_variant: Option<&str>,
) -> Result<(), HarnessError> {
    let mut specs = default_curves();
    for k in extra_x {
        if !specs.iter().any(|s| &s.key == k) {
            specs.push(CurveSpec::generic(k));
        }
    }
    let report = plot_sweep(dir, &specs, recon_variant)?;
    for s in &report.skipped {
        println!("no plot {s}");
    }
    for p in &report.written {
        println!("wrote {}", p.display());
    }
    Ok(())
}
