//! `segbench report DIR` (the sweep's HTML page, [`crate::report`]) and `segbench
//! plot-trace TRACE` (one traced episode's figure, [`crate::trace::plot`]).

use std::path::{Path, PathBuf};

use crate::error::HarnessError;
use crate::report::write_report;
use crate::trace::plot::{draw_pair, draw_trace, DemoPaths};
use crate::trace::read_trace;

/// `segbench report DIR`: writes `DIR/report.html` and prints its path.
pub fn run(dir: &Path) -> Result<(), HarnessError> {
    let path = write_report(dir)?;
    println!("wrote {}", path.display());
    Ok(())
}

/// `segbench plot-trace TRACE [--against TRACE2] [--demos DATASET] [--out PNG]`: the
/// episode's figure (with `--against`, the two side by side, the successful one left).
pub fn plot_trace(
    trace: &Path,
    against: Option<&Path>,
    demos: Option<&Path>,
    out: Option<PathBuf>,
) -> Result<(), HarnessError> {
    let a = read_trace(trace)?;
    let b = against.map(read_trace).transpose()?;
    let demos = match demos {
        Some(p) => DemoPaths::from_dataset(&segbench_data::Dataset::open(p)?),
        None => DemoPaths::default(),
    };
    let out = out.unwrap_or_else(|| {
        let name = trace
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("trace")
            .trim_end_matches(".json.gz");
        trace.with_file_name(format!("{name}.png"))
    });
    match b {
        None => draw_trace(&out, &a, &demos)?,
        Some(b) => {
            let (s, f) = if !a.success && b.success {
                (&b, &a)
            } else {
                (&a, &b)
            };
            draw_pair(&out, s, f, &demos)?
        }
    }
    println!("wrote {}", out.display());
    Ok(())
}
