//! Trace figures (plotters): one episode's end-effector path over the demonstrations' paths
//! with the keyposes it headed to, coloured by the policy's branch; its telemetry over time
//! (d_valid / d_mode against delta, gripper, distance to the keypose); the executed actions'
//! speed against the demos' speed; and a failed episode beside a successful one of the same
//! cell (`segbench plot-trace`, and the HTML report).

use std::collections::BTreeMap;
use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use segbench_data::dataset::Dataset;

use super::EpisodeTrace;
use crate::cmd::plot::{draw_err, draw_legend_sized, pad_range, publish, DrawResult};
use crate::error::HarnessError;

/// Demonstrations drawn under a trace: end-effector paths and commanded positions.
#[derive(Debug, Clone, Default)]
pub struct DemoPaths {
    /// Observed end-effector positions per demo.
    pub eef: Vec<Vec<[f32; 3]>>,
    /// Commanded action positions per demo (for speed).
    pub action_pos: Vec<Vec<[f32; 3]>>,
}

/// Most demos drawn behind a trace (more only darken the background).
pub const MAX_DEMOS_DRAWN: usize = 20;

impl DemoPaths {
    /// The first [`MAX_DEMOS_DRAWN`] demos of `ds`; empty if its layout has no end-effector
    /// position.
    pub fn from_dataset(ds: &Dataset) -> Self {
        let Ok(f) = ds
            .layout
            .field("eef_pos")
            .or_else(|_| ds.layout.field("robot0_eef_pos"))
        else {
            return DemoPaths::default();
        };
        let r = f.start..f.start + 3;
        let mut out = DemoPaths::default();
        for d in ds.demos.iter().take(MAX_DEMOS_DRAWN) {
            let path: Option<Vec<[f32; 3]>> = d
                .obs
                .iter()
                .map(|o| o.state.get(r.clone()).map(|p| [p[0], p[1], p[2]]))
                .collect();
            if let Some(p) = path {
                out.eef.push(p);
                out.action_pos
                    .push(d.actions.iter().map(|a| a.pos()).collect());
            }
        }
        out
    }
}

/// Colour of a branch: fixed for SegDiff's and CoA's names (so figures compare), else from
/// the palette by first appearance.
fn branch_color(name: &str, others: &mut BTreeMap<String, RGBColor>) -> RGBColor {
    match name {
        "no_buffer" => RGBColor(31, 119, 180),
        "blend_rand" => RGBColor(44, 160, 44),
        "blend_prior" => RGBColor(255, 127, 14),
        "discard" => RGBColor(214, 39, 40),
        "keypose" => RGBColor(148, 103, 189),
        "stop_rule" => RGBColor(44, 160, 44),
        "stop_cap" => RGBColor(214, 39, 40),
        _ => {
            let n = others.len();
            *others.entry(name.to_string()).or_insert_with(|| {
                let c = Palette99::pick(n + 10).to_rgba();
                RGBColor(c.0, c.1, c.2)
            })
        }
    }
}

const GREY: RGBColor = RGBColor(190, 190, 190);

fn speeds(pos: &[[f32; 3]]) -> Vec<f64> {
    pos.windows(2)
        .map(|w| {
            let d: f32 = (0..3).map(|k| (w[1][k] - w[0][k]).powi(2)).sum();
            f64::from(d.sqrt())
        })
        .collect()
}

fn dist(a: [f32; 3], b: [f32; 3]) -> f64 {
    f64::from((0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f32>().sqrt())
}

fn bounds(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
            (l.min(v), h.max(v))
        });
    if lo.is_finite() {
        pad_range(lo, hi)
    } else {
        (0.0, 1.0)
    }
}

/// A view of the path: axes `a` and `b` of the positions (0 = x, 1 = y, 2 = z).
fn draw_view<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    (a, b): (usize, usize),
    trace: &EpisodeTrace,
    demos: &DemoPaths,
) -> DrawResult<()>
where
    DB::ErrorType: 'static,
{
    let path = trace.eef_path().unwrap_or_default();
    let targets: Vec<[f32; 3]> = trace
        .steps
        .iter()
        .filter_map(|s| s.target.map(|t| t.pos()))
        .collect();
    let all = || {
        path.iter()
            .chain(demos.eef.iter().flatten())
            .chain(targets.iter())
    };
    let (x0, x1) = bounds(all().map(|p| f64::from(p[a])));
    let (y0, y1) = bounds(all().map(|p| f64::from(p[b])));
    let axis = ["x", "y", "z"];
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 18))
        .margin(8)
        .x_label_area_size(32)
        .y_label_area_size(48)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc(axis[a])
        .y_desc(axis[b])
        .light_line_style(WHITE)
        .draw()?;
    for d in &demos.eef {
        chart.draw_series(LineSeries::new(
            d.iter().map(|p| (f64::from(p[a]), f64::from(p[b]))),
            GREY.stroke_width(1),
        ))?;
    }
    let mut others = BTreeMap::new();
    let mut seen = BTreeMap::new();
    for (w, s) in path.windows(2).zip(&trace.steps) {
        let name = s.branch.as_deref().unwrap_or("step");
        let c = branch_color(name, &mut others);
        let series = chart.draw_series(LineSeries::new(
            w.iter().map(|p| (f64::from(p[a]), f64::from(p[b]))),
            c.stroke_width(3),
        ))?;
        if seen.insert(name.to_string(), ()).is_none() {
            series.label(name).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(3))
            });
        }
    }
    // Each distinct keypose once (consecutive steps head to the same one).
    let mut dedup: Vec<[f32; 3]> = Vec::new();
    for t in &targets {
        if dedup.last().is_none_or(|l| dist(*l, *t) > 1e-4) {
            dedup.push(*t);
        }
    }
    chart
        .draw_series(
            dedup
                .iter()
                .map(|p| Cross::new((f64::from(p[a]), f64::from(p[b])), 6, BLACK.stroke_width(2))),
        )?
        .label("predicted keypose")
        .legend(|(x, y)| Cross::new((x + 9, y), 5, BLACK.stroke_width(2)));
    if let Some(p) = path.first() {
        chart.draw_series(std::iter::once(Circle::new(
            (f64::from(p[a]), f64::from(p[b])),
            5,
            BLACK.filled(),
        )))?;
    }
    draw_legend_sized(&mut chart, SeriesLabelPosition::UpperRight, 12)?;
    Ok(())
}

/// A time-series panel: `series` are (label, colour, dashed, points).
type Series = (String, RGBColor, bool, Vec<(f64, f64)>);

fn draw_series_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    y_label: &str,
    series: &[Series],
    background: &[Vec<(f64, f64)>],
) -> DrawResult<()>
where
    DB::ErrorType: 'static,
{
    let xs = series
        .iter()
        .flat_map(|s| s.3.iter().map(|p| p.0))
        .chain(background.iter().flatten().map(|p| p.0));
    let (x0, x1) = bounds(xs);
    let ys = series
        .iter()
        .flat_map(|s| s.3.iter().map(|p| p.1))
        .chain(background.iter().flatten().map(|p| p.1));
    let (y0, y1) = bounds(ys);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 18))
        .margin(8)
        .x_label_area_size(32)
        .y_label_area_size(56)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc("step")
        .y_desc(y_label)
        .light_line_style(WHITE)
        .draw()?;
    for b in background {
        chart.draw_series(LineSeries::new(b.iter().copied(), GREY.stroke_width(1)))?;
    }
    for (label, color, dashed, pts) in series {
        let c = *color;
        let style = c.stroke_width(2);
        let s = if *dashed {
            chart.draw_series(DashedLineSeries::new(pts.iter().copied(), 6, 4, style))?
        } else {
            chart.draw_series(LineSeries::new(pts.iter().copied(), style))?
        };
        s.label(label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
    }
    if !series.is_empty() {
        draw_legend_sized(&mut chart, SeriesLabelPosition::UpperRight, 12)?;
    }
    Ok(())
}

fn value_series(trace: &EpisodeTrace, key: &str) -> Vec<(f64, f64)> {
    trace
        .steps
        .iter()
        .filter_map(|s| s.values.get(key).map(|v| (s.t as f64, *v)))
        .filter(|p| p.1.is_finite())
        .collect()
}

/// d_valid / d_mode against delta (SegDiff); other policies' numeric telemetry otherwise.
fn dte_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    trace: &EpisodeTrace,
) -> DrawResult<()>
where
    DB::ErrorType: 'static,
{
    let mut series: Vec<Series> = Vec::new();
    for (key, color, dashed) in [
        ("d_valid", RGBColor(31, 119, 180), false),
        ("d_mode", RGBColor(255, 127, 14), false),
        ("delta", BLACK, true),
    ] {
        let pts = value_series(trace, key);
        if !pts.is_empty() {
            series.push((key.to_string(), color, dashed, pts));
        }
    }
    if series.is_empty() {
        for (i, key) in ["chain_len", "replanned"].iter().enumerate() {
            let pts = value_series(trace, key);
            if !pts.is_empty() {
                let c = Palette99::pick(i).to_rgba();
                series.push((key.to_string(), RGBColor(c.0, c.1, c.2), false, pts));
            }
        }
    }
    draw_series_panel(area, "DTE distances vs delta", "distance", &series, &[])
}

fn gripper_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    trace: &EpisodeTrace,
) -> DrawResult<()>
where
    DB::ErrorType: 'static,
{
    let mut series: Vec<Series> = vec![(
        "commanded".into(),
        RGBColor(214, 39, 40),
        true,
        trace
            .steps
            .iter()
            .map(|s| (s.t as f64, f64::from(s.action.gripper())))
            .collect(),
    )];
    if let Some(g) = trace.gripper() {
        series.push((
            "observed".into(),
            RGBColor(31, 119, 180),
            false,
            g.iter()
                .enumerate()
                .map(|(t, v)| (t as f64, f64::from(*v)))
                .collect(),
        ));
    }
    draw_series_panel(area, "Gripper", "closure", &series, &[])
}

fn distance_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    trace: &EpisodeTrace,
) -> DrawResult<()>
where
    DB::ErrorType: 'static,
{
    let path = trace.eef_path().unwrap_or_default();
    let pts: Vec<(f64, f64)> = trace
        .steps
        .iter()
        .zip(&path)
        .filter_map(|(s, p)| s.target.map(|t| (s.t as f64, dist(*p, t.pos()))))
        .collect();
    let series: Vec<Series> = vec![("to keypose".into(), RGBColor(148, 103, 189), false, pts)];
    draw_series_panel(area, "Distance to the keypose", "m", &series, &[])
}

fn speed_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    trace: &EpisodeTrace,
    demos: &DemoPaths,
) -> DrawResult<()>
where
    DB::ErrorType: 'static,
{
    let executed: Vec<[f32; 3]> = trace.steps.iter().map(|s| s.action.pos()).collect();
    let pts: Vec<(f64, f64)> = speeds(&executed)
        .into_iter()
        .enumerate()
        .map(|(t, v)| ((t + 1) as f64, v))
        .collect();
    let background: Vec<Vec<(f64, f64)>> = demos
        .action_pos
        .iter()
        .map(|d| {
            speeds(d)
                .into_iter()
                .enumerate()
                .map(|(t, v)| ((t + 1) as f64, v))
                .collect()
        })
        .collect();
    let series: Vec<Series> = vec![("executed".into(), RGBColor(31, 119, 180), false, pts)];
    draw_series_panel(
        area,
        "Action speed (grey: demos)",
        "m / step",
        &series,
        &background,
    )
}

fn title_of(trace: &EpisodeTrace) -> String {
    format!(
        "{} on {}: episode {} (seed {}), {} in {} steps",
        trace.policy,
        trace.task,
        trace.episode,
        trace.seed,
        if trace.success { "success" } else { "failure" },
        trace.steps.len()
    )
}

/// One episode's figure: top and side views of the path, the speed against the demos'; DTE
/// distances against delta, gripper, distance to the keypose.
pub fn draw_trace(
    path: &Path,
    trace: &EpisodeTrace,
    demos: &DemoPaths,
) -> Result<(), HarnessError> {
    publish(path, |tmp| {
        let draw = || -> DrawResult<()> {
            let root = BitMapBackend::new(tmp, (1500, 900)).into_drawing_area();
            root.fill(&WHITE)?;
            let body = root.titled(&title_of(trace), ("sans-serif", 22))?;
            let areas = body.split_evenly((2, 3));
            draw_view(&areas[0], "Top view (x-y)", (0, 1), trace, demos)?;
            draw_view(&areas[1], "Side view (x-z)", (0, 2), trace, demos)?;
            speed_panel(&areas[2], trace, demos)?;
            dte_panel(&areas[3], trace)?;
            gripper_panel(&areas[4], trace)?;
            distance_panel(&areas[5], trace)?;
            root.present()?;
            Ok(())
        };
        draw().map_err(|e| draw_err(path, e))
    })
}

/// A successful and a failed episode of the same cell side by side: per column the top
/// view, the side view and the DTE distances.
pub fn draw_pair(
    path: &Path,
    success: &EpisodeTrace,
    failure: &EpisodeTrace,
    demos: &DemoPaths,
) -> Result<(), HarnessError> {
    publish(path, |tmp| {
        let draw = || -> DrawResult<()> {
            let root = BitMapBackend::new(tmp, (1200, 1200)).into_drawing_area();
            root.fill(&WHITE)?;
            let body = root.titled(
                &format!(
                    "{} on {}: success (left) vs failure (right)",
                    success.policy, success.task
                ),
                ("sans-serif", 22),
            )?;
            let cols = body.split_evenly((1, 2));
            for (col, t) in cols.iter().zip([success, failure]) {
                let col = col.titled(
                    &format!(
                        "episode {} (seed {}), {} steps",
                        t.episode,
                        t.seed,
                        t.steps.len()
                    ),
                    ("sans-serif", 16),
                )?;
                let rows = col.split_evenly((3, 1));
                draw_view(&rows[0], "Top view (x-y)", (0, 1), t, demos)?;
                draw_view(&rows[1], "Side view (x-z)", (0, 2), t, demos)?;
                dte_panel(&rows[2], t)?;
            }
            root.present()?;
            Ok(())
        };
        draw().map_err(|e| draw_err(path, e))
    })
}
