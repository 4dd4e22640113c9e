//! `segbench report RESULTS_DIR`: one static HTML page of a sweep that opens from disk with
//! no server and no network: the sweep's plan, the paper-shaped table with intervals, every
//! plot, per cell the DTE branch counts and trace figures of a successful and a failed
//! episode, the training curves, and the machine / commit / versions.
//!
//! The page is rendered from a minijinja template (`page.html`, autoescaped) over the typed
//! [`Page`] built here; every image is inlined as a `data:` URI so `report.html` is one
//! self-contained file that can be mailed or attached to an issue. Figures are drawn into
//! `<dir>/plots/` (the sweep plots, `training_loss.png`, `traces/<cell>/...`) as well, so
//! they are also there as files.

mod figures;
mod page;

pub use page::{build_page, Page};

use std::path::{Path, PathBuf};

use crate::atomic::write_atomic;
use crate::error::HarnessError;

/// The report's file name inside the results directory.
pub const REPORT_FILE: &str = "report.html";

/// The template (autoescaped: its name ends in `.html`; only the `data:` URIs, which this
/// module builds from base64 alone, are marked safe).
const TEMPLATE: &str = include_str!("page.html");

/// Renders `page` to HTML.
pub fn render(page: &Page) -> Result<String, HarnessError> {
    let mut env = minijinja::Environment::new();
    env.set_undefined_behavior(minijinja::UndefinedBehavior::Strict);
    env.add_template("report.html", TEMPLATE)
        .map_err(|e| template_err(&e))?;
    env.get_template("report.html")
        .and_then(|t| t.render(page))
        .map_err(|e| template_err(&e))
}

fn template_err(e: &minijinja::Error) -> HarnessError {
    HarnessError::Format {
        path: "report template".into(),
        message: format!("{e:#}"),
    }
}

/// Builds the page of the sweep in `root` and writes `root/report.html`; returns its path.
pub fn write_report(root: &Path) -> Result<PathBuf, HarnessError> {
    let page = build_page(root)?;
    let html = render(&page)?;
    let path = root.join(REPORT_FILE);
    write_atomic(&path, html.as_bytes())?;
    Ok(path)
}
