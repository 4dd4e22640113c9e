//! The replay gate: a collected dataset replays open loop to 100% from its recorded seeds; a
//! file whose actions no longer reproduce its demos fails `segbench replay` and stops the
//! sweep's cells on it before any training, naming the file; `replay_min_success = 0` turns
//! the gate off and out-of-range values are refused before compute.

use std::path::{Path, PathBuf};

use segbench::cmd::replay::{replay, ReplayJob, ReplayReport, ReplayStart};
use segbench::results::read_result;
use segbench::sweep::config::parse;
use segbench::sweep::graph::expand;
use segbench::sweep::run::{run_sweep, RunOptions};
use segbench_core::Action;
use segbench_data::{Dataset, DatasetWriter};

use crate::common::{collect_reach, files_named, segbench, text, toy_sweep};

fn collect(dir: &Path, n: &str) -> PathBuf {
    let path = dir.join("demos.hdf5");
    collect_reach(&path, n);
    path
}

/// A copy of `src` in which every demo after the first `keep` repeats its first action
/// throughout, so the arm never leaves the start (the drift a changed controller causes).
fn frozen_copy(src: &Path, dst: &Path, keep: usize) {
    let ds = Dataset::open(src).unwrap();
    let mut w = DatasetWriter::create(dst, &ds.env_args, &ds.layout).unwrap();
    for (i, d) in ds.demos.iter().enumerate() {
        let mut d = d.clone();
        if i >= keep {
            // The start position, not the first target: the arm stays where it was reset.
            let s = &d.obs[0].state;
            let a0 = d.actions[0];
            let still = Action::new([s[0], s[1], s[2]], a0.quat(), a0.gripper());
            d.actions.iter_mut().for_each(|a| *a = still);
        }
        w.write_demo(&d).unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn collected_demos_replay_from_their_seeds() {
    let dir = tempfile::tempdir().unwrap();
    let file = collect(dir.path(), "4");
    let r = replay(&ReplayJob {
        dataset: file.clone(),
        task: None,
        max_demos: None,
        min_success: 0.95,
    })
    .unwrap();
    assert_eq!((r.demos, r.succeeded), (4, 4), "{r:?}");
    assert_eq!(r.start, ReplayStart::Seed);
    assert!(r.passed && r.failures.is_empty());
    assert_eq!(r.task, "reach_target-v0");
    // The same seed gives the same start, bit for bit.
    assert_eq!(r.max_start_obs_diff, 0.0);

    // The CLI prints the verdict and writes the report; it refuses the dataset as --out.
    let out = dir.path().join("replay.json");
    let o = segbench(&[
        "replay",
        "--dataset",
        file.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("4 succeeded (100.0%)"), "{}", text(&o));
    let back: ReplayReport = read_result(&out).unwrap();
    assert_eq!(
        back,
        ReplayReport {
            wall_s: back.wall_s,
            ..r
        }
    );
    let o = segbench(&[
        "replay",
        "--dataset",
        file.to_str().unwrap(),
        "--out",
        file.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("a path other than the dataset's"),
        "{}",
        text(&o)
    );
    let o = segbench(&[
        "replay",
        "--dataset",
        file.to_str().unwrap(),
        "--min-success",
        "1.5",
    ]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("1.5") && text(&o).contains("[0, 1]"),
        "{}",
        text(&o)
    );
}

#[test]
fn a_file_that_no_longer_replays_stops_its_sweep_cells() {
    let dir = tempfile::tempdir().unwrap();
    let good = collect(dir.path(), "4");
    let bad = dir.path().join("frozen.hdf5");
    frozen_copy(&good, &bad, 1);

    // 1 of 4 demos reproduces: the CLI fails, naming the file, the rate and a failing demo.
    let o = segbench(&["replay", "--dataset", bad.to_str().unwrap()]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(
        t.contains("frozen.hdf5")
            && t.contains("1 of 4 demos (25.0%)")
            && t.contains("demo_1 (seed 1)"),
        "{t}"
    );
    // A gate of 0.25 passes it.
    let o = segbench(&[
        "replay",
        "--dataset",
        bad.to_str().unwrap(),
        "--min-success",
        "0.25",
    ]);
    assert!(o.status.success(), "{}", text(&o));

    let sweep = |gate: &str| {
        let mut t = toy_sweep("gate", "[0]", 2, 30, "\n[[variant]]\nlabel = \"SegDiff\"\n");
        let at = t.find("[eval]").unwrap();
        t.insert_str(
            at,
            &format!(
                "{gate}[datasets]\nreach_target = {:?}\n\n",
                bad.to_str().unwrap()
            ),
        );
        t
    };
    let opts = |out: &Path| RunOptions {
        progress: false,
        ..RunOptions::new(out)
    };
    // The gate runs before the training, which never starts; the report stays for reading.
    let text_on = sweep("");
    let g = expand(&parse(&text_on, "gate.toml").unwrap()).unwrap();
    assert_eq!(g.replay_min_success, 0.95);
    let out = dir.path().join("on");
    let s = run_sweep(&g, &text_on, &opts(&out)).unwrap();
    assert!(
        s.failed
            .iter()
            .any(|f| f.kind == "collect" && f.error.contains("frozen.hdf5")),
        "{:?}",
        s.failed
    );
    assert!(s.failed.iter().any(|f| f.kind == "train"), "{:?}", s.failed);
    assert!(files_named(&out, "train_info.json").is_empty());
    let report = std::fs::read_dir(out.join("data"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.to_string_lossy().ends_with(".replay.json"))
        .expect("the gate's report");
    let report: ReplayReport = read_result(&report).unwrap();
    // The sweep trains on 3 demos, so the gate replays those 3.
    assert!(
        !report.passed && report.succeeded == 1 && report.demos == 3,
        "{report:?}"
    );

    // Off: the same sweep trains and evaluates.
    let text_off = sweep("replay_min_success = 0\n");
    let g = expand(&parse(&text_off, "gate.toml").unwrap()).unwrap();
    let out = dir.path().join("off");
    let s = run_sweep(&g, &text_off, &opts(&out)).unwrap();
    assert!(s.failed.is_empty(), "{:?}", s.failed);
    assert_eq!(files_named(&out, "eval_info.json").len(), 1);

    // Out of range: refused when the sweep is expanded (so in --dry-run too).
    let e = expand(&parse(&sweep("replay_min_success = 1.5\n"), "gate.toml").unwrap())
        .unwrap_err()
        .to_string();
    assert!(e.contains("replay_min_success") && e.contains("1.5"), "{e}");
}
