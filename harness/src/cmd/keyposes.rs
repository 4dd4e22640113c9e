//! `segbench keyposes`: the keyposes (segment ends) a demo file yields under PerAct's rule or
//! AWE's waypoint selection, per demo (indices and count) and in total (the keypose:frame
//! ratio AWE's authors aim at about 1:8 for). It is how a user checks what SegDiff's
//! `keypose.method` and DP+AWE's relabelling will see before training on a file;
//! `--plot FILE.png` draws one demo's observed end-effector path (top and side views) with
//! both methods' keyposes marked.

use std::path::{Path, PathBuf};

use plotters::prelude::*;
use serde::Serialize;

use segbench_core::traj::{AweConfig, AweSelection, AweSummary, KeyposeConfig, KeyposeMethod};
use segbench_policies::samples::{episode_keyposes, EefFields};

use crate::cmd::plot::{draw_err, pad_range, DrawResult};
use crate::cmd::train::load_episodes;
use crate::error::HarnessError;

/// What to extract.
#[derive(Debug, Clone)]
pub struct KeyposeJob {
    /// Demo file (segbench's own or a robomimic low-dim file).
    pub dataset: PathBuf,
    /// `peract` or `awe`.
    pub method: KeyposeMethod,
    /// AWE's error budget (metres + radians); ignored by PerAct.
    pub eps: f64,
    /// AWE's selection (`dp`, the authors' default, or `greedy`).
    pub selection: AweSelection,
    /// Only the first N demos.
    pub max_demos: Option<usize>,
    /// Draw demo `plot_demo`'s path with both methods' keyposes into this PNG.
    pub plot: Option<PathBuf>,
    /// The demo `plot` draws.
    pub plot_demo: usize,
}

/// The keyposes of one demo.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DemoKeyposes {
    /// Demo index in the file.
    pub demo: usize,
    /// Frames of the demo.
    pub frames: usize,
    /// Keypose frame indices (frame 0, the start, not included).
    pub keyposes: Vec<usize>,
}

fn keypose_config(job: &KeyposeJob, method: KeyposeMethod) -> KeyposeConfig {
    KeyposeConfig {
        method,
        awe: AweConfig {
            eps: job.eps,
            method: job.selection,
        },
        ..KeyposeConfig::default()
    }
}

/// Extracts the keyposes of every demo; bad settings are errors before the file is read.
pub fn keyposes(job: &KeyposeJob) -> Result<(Vec<DemoKeyposes>, AweSummary), HarnessError> {
    let cfg = keypose_config(job, job.method);
    cfg.validate().map_err(|e| HarnessError::Invalid {
        what: "keypose settings".into(),
        value: e.to_string(),
        accepted: "eps a finite number > 0".into(),
    })?;
    let (episodes, ds, _) = load_episodes(&job.dataset, job.max_demos)?;
    let keys =
        episode_keyposes(&episodes, &ds.layout, &cfg).map_err(|e| HarnessError::Invalid {
            what: format!("demos of {}", job.dataset.display()),
            value: e.to_string(),
            accepted: "demos with end-effector observations and 2+ frames".into(),
        })?;
    let mut summary = AweSummary::default();
    let demos = keys
        .into_iter()
        .zip(&episodes)
        .enumerate()
        .map(|(demo, (k, ep))| {
            summary.add(&k, ep.actions.len());
            DemoKeyposes {
                demo,
                frames: ep.actions.len(),
                keyposes: k,
            }
        })
        .collect();
    Ok((demos, summary))
}

/// `peract` / `awe`; anything else is an error naming the accepted values.
pub fn parse_method(s: &str) -> Result<KeyposeMethod, HarnessError> {
    match s {
        "peract" => Ok(KeyposeMethod::Peract),
        "awe" => Ok(KeyposeMethod::Awe),
        other => Err(HarnessError::Invalid {
            what: "keypose method".into(),
            value: other.into(),
            accepted: KeyposeMethod::ACCEPTED.into(),
        }),
    }
}

/// `dp` / `greedy`; anything else is an error naming the accepted values.
pub fn parse_selection(s: &str) -> Result<AweSelection, HarnessError> {
    match s {
        "dp" => Ok(AweSelection::Dp),
        "greedy" => Ok(AweSelection::Greedy),
        other => Err(HarnessError::Invalid {
            what: "AWE selection".into(),
            value: other.into(),
            accepted: "dp, greedy".into(),
        }),
    }
}

/// The subcommand: prints one line per demo and the totals.
pub fn run(job: &KeyposeJob) -> Result<(), HarnessError> {
    let (demos, summary) = keyposes(job)?;
    let method = match job.method {
        KeyposeMethod::Peract => "PerAct".to_string(),
        KeyposeMethod::Awe => format!("AWE (eps {}, {:?})", job.eps, job.selection),
    };
    println!("# {} keyposes of {}", method, job.dataset.display());
    println!("| demo | frames | keyposes | indices |");
    println!("|---:|---:|---:|---|");
    for d in &demos {
        let idx: Vec<String> = d.keyposes.iter().map(usize::to_string).collect();
        println!(
            "| {} | {} | {} | {} |",
            d.demo,
            d.frames,
            d.keyposes.len(),
            idx.join(" ")
        );
    }
    println!(
        "total: {summary}; {:.2} keyposes per demo",
        summary.waypoints as f64 / summary.demos.max(1) as f64
    );
    if let Some(path) = &job.plot {
        plot_demo(job, path)?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

/// Draws demo `job.plot_demo`: the observed end-effector path in a top (x-y) and a side
/// (x-z) view, PerAct keyposes as red circles and AWE waypoints as blue crosses. Written to
/// a temporary file beside `path` and renamed, so `path` is whole or untouched.
pub fn plot_demo(job: &KeyposeJob, path: &Path) -> Result<(), HarnessError> {
    let (episodes, ds, _) = load_episodes(
        &job.dataset,
        Some(job.plot_demo + 1).filter(|_| job.max_demos.is_none_or(|m| job.plot_demo < m)),
    )?;
    let ep = std::slice::from_ref(&episodes[job.plot_demo]);
    let bad = |e: segbench_core::CoreError| HarnessError::Invalid {
        what: format!("demo {} of {}", job.plot_demo, job.dataset.display()),
        value: e.to_string(),
        accepted: "a demo with end-effector observations".into(),
    };
    let (pos, _) = EefFields::from_layout(&ds.layout)
        .and_then(|f| f.poses(&ep[0]))
        .map_err(bad)?;
    let marks: Vec<(String, Vec<usize>)> = [KeyposeMethod::Peract, KeyposeMethod::Awe]
        .into_iter()
        .map(|m| {
            let keys = episode_keyposes(ep, &ds.layout, &keypose_config(job, m))
                .map_err(bad)?
                .remove(0);
            let name = match m {
                KeyposeMethod::Peract => format!("PerAct ({})", keys.len()),
                KeyposeMethod::Awe => format!("AWE eps {} ({})", job.eps, keys.len()),
            };
            Ok((name, keys))
        })
        .collect::<Result<_, HarnessError>>()?;
    crate::atomic::check_output(path, "--plot")?;
    let tmp = path.with_file_name(format!(
        ".{}.tmp-{}.png",
        path.file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("keyposes"),
        std::process::id()
    ));
    let title = format!("demo {} of {}", job.plot_demo, job.dataset.display());
    draw_paths(&tmp, &title, &pos, &marks).map_err(|e| draw_err(path, e))?;
    std::fs::rename(&tmp, path).map_err(|source| {
        let _ = std::fs::remove_file(&tmp);
        HarnessError::Io {
            path: path.display().to_string(),
            source,
        }
    })
}

fn draw_paths(
    path: &Path,
    title: &str,
    pos: &[[f32; 3]],
    marks: &[(String, Vec<usize>)],
) -> DrawResult<()> {
    let root = BitMapBackend::new(path, (1000, 480)).into_drawing_area();
    root.fill(&WHITE)?;
    let body = root.titled(title, ("sans-serif", 22))?;
    let areas = body.split_evenly((1, 2));
    let range = |k: usize| {
        let v = pos.iter().map(|p| f64::from(p[k]));
        pad_range(
            v.clone().fold(f64::INFINITY, f64::min),
            v.fold(f64::NEG_INFINITY, f64::max),
        )
    };
    for (area, (axis, label)) in areas
        .iter()
        .zip([(1usize, "y (top view)"), (2, "z (side view)")])
    {
        let (x0, x1) = range(0);
        let (y0, y1) = range(axis);
        let mut chart = ChartBuilder::on(area)
            .caption(label, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        chart
            .configure_mesh()
            .x_desc("x (m)")
            .y_desc(label.split(' ').next().unwrap_or("m"))
            .draw()?;
        let xy = |t: usize| (f64::from(pos[t][0]), f64::from(pos[t][axis]));
        chart
            .draw_series(LineSeries::new(
                (0..pos.len()).map(xy),
                BLACK.stroke_width(1),
            ))?
            .label("observed path")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
        for (i, (name, keys)) in marks.iter().enumerate() {
            let keys = keys.iter().copied().filter(|&t| t < pos.len());
            if i == 0 {
                chart
                    .draw_series(keys.map(|t| Circle::new(xy(t), 7, RED.stroke_width(2))))?
                    .label(name.as_str())
                    .legend(|(x, y)| Circle::new((x + 10, y), 5, RED.stroke_width(2)));
            } else {
                chart
                    .draw_series(keys.map(|t| Cross::new(xy(t), 6, BLUE.stroke_width(2))))?
                    .label(name.as_str())
                    .legend(|(x, y)| Cross::new((x + 10, y), 5, BLUE.stroke_width(2)));
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
    }
    root.present()?;
    Ok(())
}
