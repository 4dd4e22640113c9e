//! Rollout traces and the HTML report on a real (toy) sweep: tracing never changes an
//! episode, every traced step is there with what the policy predicted, and `segbench report`
//! writes a page that loads in headless Chromium (Debian's, driven by playwright-core;
//! `scripts/setup_browser.sh` installs both) with no console error, every image decoded and
//! the table rows the sweep has. The screenshot is kept in the test's target directory.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use segbench::results::{read_result, EvalInfo};
use segbench::sweep::config::parse;
use segbench::sweep::graph::expand;
use segbench::sweep::run::{run_sweep, RunOptions};
use segbench::trace::{read_trace, trace_path};

use crate::common::{files_named, segbench, text, toy_sweep};

const VARIANTS: &str = r#"
[[variant]]
label = "SegDiff"

[[variant]]
label = "RAND"
eval_sets = { mode = "rand" }

[[variant]]
label = "DP"
policy = "dp"
"#;

/// The toy sweep (3 cells, 6 episodes each, 2 seeds' worth of models is not needed here),
/// with `trace` traced episodes.
fn sweep(trace: usize) -> String {
    let t = toy_sweep("traced", "[0]", 6, 60, VARIANTS);
    if trace == 0 {
        t
    } else {
        t.replace("n_envs = 6", &format!("n_envs = 6\ntrace = {trace}"))
    }
}

fn run(out: &Path, text: &str) {
    let graph = expand(&parse(text, "traced.toml").unwrap()).unwrap();
    let s = run_sweep(
        &graph,
        text,
        &RunOptions {
            progress: false,
            ..RunOptions::new(out)
        },
    )
    .unwrap();
    assert!(s.failed.is_empty(), "{:?}", s.failed);
}

/// Per cell (path relative to the root): each episode's (success, steps, return bits).
fn episodes(root: &Path) -> BTreeMap<PathBuf, Vec<(bool, usize, u32)>> {
    files_named(root, "eval_info.json")
        .into_iter()
        .map(|p| {
            let info: EvalInfo = read_result(&p).unwrap();
            let eps = info
                .per_episode
                .iter()
                .map(|e| (e.success, e.steps, e.episode_return.to_bits()))
                .collect();
            (
                p.parent()
                    .unwrap()
                    .strip_prefix(root)
                    .unwrap()
                    .to_path_buf(),
                eps,
            )
        })
        .collect()
}

#[test]
fn traces_change_nothing_and_hold_every_step() {
    let dir = tempfile::tempdir().unwrap();
    let (plain, traced) = (dir.path().join("plain"), dir.path().join("traced"));
    run(&plain, &sweep(0));
    run(&traced, &sweep(2));
    let (a, b) = (episodes(&plain), episodes(&traced));
    assert_eq!(a.len(), 3);
    assert_eq!(a, b, "tracing changed an episode");

    for (cell, eps) in &b {
        let eval_dir = traced.join(cell);
        let info: EvalInfo = read_result(&eval_dir.join("eval_info.json")).unwrap();
        for (i, &(success, steps, _)) in eps.iter().enumerate().take(2) {
            let t = read_trace(&trace_path(&eval_dir, i)).unwrap();
            assert_eq!((t.episode, t.success, t.steps.len()), (i, success, steps));
            assert_eq!(t.seed, info.per_episode[i].seed);
            assert_eq!(t.task, "reach_target-v0");
            let path = t.eef_path().expect("native layouts name eef_pos");
            assert_eq!(path.len(), steps);
            assert!(t.steps.iter().enumerate().all(|(k, s)| s.t == k));
            let names: Vec<&str> = t
                .steps
                .iter()
                .flat_map(|s| s.plans.iter().map(|p| p.name.as_str()))
                .collect();
            let cell_name = cell.to_string_lossy();
            if cell_name.contains("/DP/") {
                assert!(names.contains(&"chunk"), "{cell_name}: {names:?}");
            } else {
                // SegDiff predicts each step: the executed trajectory and a fresh sample on
                // the first step, DTE's inputs later.
                assert!(names.contains(&"executed") && names.contains(&"tau_rand"));
                let with_buffer = t
                    .steps
                    .iter()
                    .any(|s| s.plans.iter().any(|p| p.name == "buffer"));
                assert!(with_buffer, "{cell_name}: no step had a buffer");
                if cell_name.contains("/SegDiff/") {
                    assert!(t.steps.iter().any(|s| s.values.contains_key("d_valid")));
                }
                assert!(t.steps.iter().all(|s| s.branch.is_some()));
                assert!(t.steps.iter().any(|s| s.target.is_some()));
            }
        }
        // Only the first two episodes are traced.
        assert!(!trace_path(&eval_dir, 2).exists());
    }
}

fn browser_check(report: &Path, shot: &Path, extra: &[&str]) -> std::process::Output {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/browser_check.sh");
    Command::new("bash")
        .arg(script)
        .arg(report)
        .arg(shot)
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn report_loads_in_chromium_with_every_image_and_row() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("traced");
    run(&out, &sweep(2));
    let o = segbench(&["report", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    // The success / time table: one row per variant, SegDiff with its inversion time, DP
    // (which inverts nothing) with a `-` there.
    let o = segbench(&["table", out.to_str().unwrap(), "--timing"]);
    assert!(o.status.success(), "{}", text(&o));
    let timing = std::fs::read_to_string(out.join("timing.md")).unwrap();
    let rows: Vec<&str> = timing
        .lines()
        .filter(|l| l.starts_with("| ") && !l.starts_with("| Method"))
        .collect();
    assert_eq!(rows.len(), 3, "{timing}");
    assert!(
        timing.contains("inversion (ms)") && timing.contains("total (ms)"),
        "{timing}"
    );
    let dp = rows.iter().find(|r| r.starts_with("| DP |")).unwrap();
    let segdiff = rows.iter().find(|r| r.starts_with("| SegDiff |")).unwrap();
    assert!(dp.contains("| - |"), "{dp}");
    assert!(!segdiff.contains("| - |"), "{segdiff}");
    let report = out.join("report.html");
    let html = std::fs::read_to_string(&report).unwrap();
    // Self-contained: every image inlined, nothing fetched.
    assert!(html.contains("data:image/png;base64,"));
    assert!(!html.contains("src=\"http") && !html.contains("src=\"plots/"));
    // Every cell has a successful or failed traced episode figure; the report's own files too.
    assert!(out.join("plots/training_loss.png").is_file());
    let trace_pngs = files_named(&out.join("plots/traces"), "success_vs_failure.png").len()
        + std::fs::read_dir(out.join("plots/traces")).unwrap().count();
    assert!(trace_pngs >= 3, "trace figures: {trace_pngs}");

    let shot = Path::new(env!("CARGO_TARGET_TMPDIR")).join("report_screenshot.png");
    let o = browser_check(
        &report,
        &shot,
        &["--rows", "3", "--branch-rows", "3", "--min-images", "5"],
    );
    assert!(
        o.status.success(),
        "the report failed in Chromium (run scripts/setup_browser.sh if it is missing):\n{}",
        text(&o)
    );
    let summary: serde_json::Value =
        serde_json::from_slice(o.stdout.trim_ascii()).expect("a JSON summary");
    assert_eq!(summary["rows"], 3);
    assert_eq!(summary["cells"], 3);
    assert!(
        std::fs::metadata(&shot).unwrap().len() > 10_000,
        "screenshot {shot:?}"
    );

    // The check can fail: a page with an image that does not decode and a wrong row count.
    let broken = out.join("broken.html");
    let first = html.find("data:image/png;base64,").unwrap();
    let mut bad = html.clone();
    bad.replace_range(first..first + 30, "data:image/png;base64,AAAA");
    std::fs::write(&broken, bad).unwrap();
    let o = browser_check(&broken, &dir.path().join("b.png"), &["--rows", "4"]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(
        t.contains("image did not load") && t.contains("expected 4"),
        "{t}"
    );
}
