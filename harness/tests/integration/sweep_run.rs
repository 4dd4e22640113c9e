//! Running real (tiny) sweeps: a sweep process killed mid-run resumes without redoing
//! finished jobs, reruns skip everything, shards split the work, stale results are refused,
//! results are deterministic, and the table and plots come out of a real results tree.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant, SystemTime};

use segbench::cmd::plot::{default_curves, plot_sweep};
use segbench::results::{read_result, EvalInfo, TrainInfo};
use segbench::sweep::config::parse;
use segbench::sweep::graph::expand;
use segbench::sweep::run::{run_sweep, RunOptions};
use segbench::sweep::shard::Shard;
use segbench::sweep::workers::partition;

use crate::common::{files_named, toy_sweep};

/// Tiny training so that a sweep takes a few seconds (see [`toy_sweep`]), 2 evaluation
/// episodes; the L = 15 variant trains a second model per seed.
fn sweep_text(name: &str, seeds: &str, train_steps: u32) -> String {
    toy_sweep(
        name,
        seeds,
        2,
        train_steps,
        r#"
[[variant]]
label = "SegDiff"

[[variant]]
label = "RAND"
eval_sets = { mode = "rand" }

[[variant]]
label = "L={interp_len} (w/o DTE)"
train_grid = { interp_len = [15] }
eval_sets = { mode = "rand" }
"#,
    )
}

fn snapshot(files: &[PathBuf]) -> BTreeMap<PathBuf, (SystemTime, Vec<u8>)> {
    files
        .iter()
        .map(|p| {
            let m = std::fs::metadata(p).unwrap().modified().unwrap();
            (p.clone(), (m, std::fs::read(p).unwrap()))
        })
        .collect()
}

fn opts(out: &Path) -> RunOptions {
    RunOptions {
        progress: false,
        ..RunOptions::new(out)
    }
}

/// The success of each episode of each evaluation, by job directory.
fn outcomes(root: &Path) -> BTreeMap<PathBuf, Vec<bool>> {
    files_named(root, "eval_info.json")
        .into_iter()
        .map(|p| {
            let info: EvalInfo = read_result(&p).unwrap();
            let s = info.per_episode.iter().map(|e| e.success).collect();
            (p.strip_prefix(root).unwrap().to_path_buf(), s)
        })
        .collect()
}

#[test]
fn killed_sweep_resumes_without_redoing_finished_jobs() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("kill.toml");
    std::fs::write(&cfg, sweep_text("kill", "[0, 1]", 60)).unwrap();
    let out = dir.path().join("out");
    let bin = env!("CARGO_BIN_EXE_segbench");
    let mut child = Command::new(bin)
        .args([
            "sweep",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Kill it as soon as the first evaluation has been published.
    let t0 = Instant::now();
    loop {
        if !files_named(&out, "eval_info.json").is_empty() {
            break;
        }
        if let Some(status) = child.try_wait().unwrap() {
            panic!("sweep finished ({status}) before it could be killed");
        }
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no result after 120 s"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let evals_before = files_named(&out, "eval_info.json");
    let trains_before = files_named(&out, "job.json");
    let finished: Vec<PathBuf> = evals_before.iter().chain(&trains_before).cloned().collect();
    let before = snapshot(&finished);
    assert!(!evals_before.is_empty());

    // 3 variants x 2 seeds; models: default L and L = 15 per seed.
    let rerun = Command::new(bin)
        .args([
            "sweep",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&rerun.stdout);
    assert!(
        rerun.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&rerun.stderr)
    );
    let evals_after = files_named(&out, "eval_info.json");
    assert_eq!(evals_after.len(), 3 * 2, "{stdout}");
    assert_eq!(files_named(&out, "job.json").len(), 2 * 2, "{stdout}");
    assert!(
        evals_before.len() < evals_after.len(),
        "the kill must have interrupted the sweep: {stdout}"
    );
    // Finished jobs were neither rewritten nor touched.
    for (p, (mtime, bytes)) in &before {
        let now = std::fs::metadata(p).unwrap().modified().unwrap();
        assert_eq!(*mtime, now, "{} was rewritten", p.display());
        assert_eq!(bytes, &std::fs::read(p).unwrap(), "{} changed", p.display());
    }
    // The rerun says how many it skipped (the collection plus at least the finished jobs),
    // and ran exactly the others.
    let line = stdout
        .lines()
        .find(|l| l.contains("already finished"))
        .unwrap();
    let skipped: usize = line
        .split(", ")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{line}"));
    assert!(
        skipped >= finished.len(),
        "{line} vs {} finished",
        finished.len()
    );
    // What the killed process had published was complete.
    for p in &evals_before {
        let info: EvalInfo = read_result(p).unwrap();
        assert!(info.sweep_job.is_some(), "{}", p.display());
    }
}

#[test]
fn rerun_skips_shards_split_and_results_are_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let text = sweep_text("det", "[0, 1]", 30);
    let graph = expand(&parse(&text, "det.toml").unwrap()).unwrap();
    assert_eq!(graph.evals.len(), 6);
    assert_eq!(graph.trains.len(), 4);

    // Whole sweep in one go.
    let a = dir.path().join("a");
    let s = run_sweep(&graph, &text, &opts(&a)).unwrap();
    assert!(s.failed.is_empty(), "{:?}", s.failed);
    assert_eq!((s.collect.ran, s.train.ran, s.eval.ran), (1, 4, 6));
    // A rerun does nothing.
    let s = run_sweep(&graph, &text, &opts(&a)).unwrap();
    assert_eq!((s.collect.ran, s.train.ran, s.eval.ran), (0, 0, 0));
    assert_eq!((s.train.skipped, s.eval.skipped), (4, 6));

    // The same sweep as two shards into another directory: together they run each job
    // once, and the results are identical to the unsharded run.
    let b = dir.path().join("b");
    let mut trained = 0;
    let mut evaluated = 0;
    for i in 0..2 {
        let o = RunOptions {
            shard: Shard { index: i, count: 2 },
            ..opts(&b)
        };
        let s = run_sweep(&graph, &text, &o).unwrap();
        assert!(s.failed.is_empty(), "{:?}", s.failed);
        trained += s.train.ran;
        evaluated += s.eval.ran;
    }
    assert_eq!((trained, evaluated), (4, 6));
    let (oa, ob) = (outcomes(&a), outcomes(&b));
    assert_eq!(oa.len(), 6);
    assert_eq!(oa, ob, "same seeds, same episodes");

    // Changing the rollout changes every evaluation: the old directories are refused...
    let text2 = text.replace("episodes = 2", "episodes = 3");
    let graph2 = expand(&parse(&text2, "det.toml").unwrap()).unwrap();
    let err = run_sweep(&graph2, &text2, &opts(&a))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("another configuration") && err.contains("--replace-stale"),
        "{err}"
    );
    // ...unless asked to replace them; the models are reused (inference-only change).
    let o = RunOptions {
        replace_stale: true,
        ..opts(&a)
    };
    let s = run_sweep(&graph2, &text2, &o).unwrap();
    assert_eq!((s.train.ran, s.eval.ran), (0, 6));
    assert!(outcomes(&a).values().all(|v| v.len() == 3));

    // The table and the plots come out of the real results tree.
    let (table, res) = segbench::cmd::table::write_tables(&a).unwrap();
    assert_eq!(res.records.len(), 6);
    assert_eq!(
        table
            .rows
            .iter()
            .map(|r| r.label.as_str())
            .collect::<Vec<_>>(),
        ["SegDiff", "RAND", "L=15 (w/o DTE)"]
    );
    for r in &table.rows {
        let c = r.cells[0].as_ref().unwrap();
        assert_eq!((c.per_seed.len(), c.episodes), (2, 6));
    }
    for f in segbench::results::TABLE_FILES {
        assert!(a.join(f).is_file(), "{f}");
    }
    let report = plot_sweep(&a, &default_curves(), None).unwrap();
    let names: Vec<String> = report
        .written
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    // L from the RAND row's resolved config (10) and the L=15 row; no eta series here.
    assert_eq!(names, ["ablation_L.png", "recon_hist.png"], "{report:?}");
    for p in &report.written {
        let bytes = std::fs::read(p).unwrap();
        assert!(
            bytes.len() > 1000 && bytes.starts_with(b"\x89PNG"),
            "{}",
            p.display()
        );
    }
}

#[test]
fn existing_datasets_replace_collection_and_are_keyed_by_content() {
    let dir = tempfile::tempdir().unwrap();
    let collect = |n: &str, name: &str| {
        let path = dir.path().join(name);
        crate::common::collect_reach(&path, n);
        path
    };
    let four = collect("4", "four.hdf5");
    let with_dataset = |path: &Path| {
        let mut text = sweep_text("ds", "[0]", 30);
        // Before the first [[variant]], so the table belongs to the sweep, not a variant.
        let at = text.find("[defaults.segdiff]").unwrap();
        text.insert_str(
            at,
            &format!(
                "[datasets]\nreach_target = {:?}\n\n",
                path.to_str().unwrap()
            ),
        );
        text
    };
    let text = with_dataset(&four);
    let graph = expand(&parse(&text, "ds.toml").unwrap()).unwrap();
    assert_eq!(graph.collects.len(), 1);
    assert_eq!(graph.collects[0].source.as_deref(), Some(four.as_path()));

    // Nothing is collected; every training reads the file's first 3 demos.
    let out = dir.path().join("out");
    let s = run_sweep(&graph, &text, &opts(&out)).unwrap();
    assert!(s.failed.is_empty(), "{:?}", s.failed);
    assert_eq!(s.collect.ran, 0);
    // The data directory holds only the replay gate's report.
    let data: Vec<String> = std::fs::read_dir(out.join("data"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        data.len() == 1 && data[0].ends_with(".replay.json"),
        "an existing dataset was collected: {data:?}"
    );
    let infos = files_named(&out, "train_info.json");
    assert_eq!(infos.len(), 2);
    for p in &infos {
        let info: TrainInfo = read_result(p).unwrap();
        assert_eq!(info.num_demos, 3, "{}", p.display());
        assert_eq!(info.demos, four.to_str().unwrap());
    }
    assert_eq!(outcomes(&out).len(), 3);

    // The key follows the file's content: the same demos elsewhere share it, other demos not.
    let copy = dir.path().join("copy.hdf5");
    std::fs::copy(&four, &copy).unwrap();
    let same = expand(&parse(&with_dataset(&copy), "ds.toml").unwrap()).unwrap();
    assert_eq!(same.trains[0].key, graph.trains[0].key);
    let five = collect("5", "five.hdf5");
    let other = expand(&parse(&with_dataset(&five), "ds.toml").unwrap()).unwrap();
    assert_ne!(other.collects[0].key, graph.collects[0].key);
    assert_ne!(other.trains[0].key, graph.trains[0].key);

    // A file with too few demos fails the trainings with both counts; bad entries fail early.
    let two = collect("2", "two.hdf5");
    let text = with_dataset(&two);
    let g = expand(&parse(&text, "ds.toml").unwrap()).unwrap();
    let s = run_sweep(&g, &text, &opts(&dir.path().join("out2"))).unwrap();
    assert_eq!(s.failed.iter().filter(|f| f.kind == "train").count(), 2);
    assert!(
        s.failed[0].error.contains('3') && s.failed[0].error.contains("the 2 demos"),
        "{:?}",
        s.failed
    );
    let err = |text: &str| {
        expand(&parse(text, "ds.toml").unwrap())
            .unwrap_err()
            .to_string()
    };
    let e = err(&with_dataset(&dir.path().join("missing.hdf5")));
    assert!(
        e.contains("datasets.reach_target") && e.contains("missing.hdf5"),
        "{e}"
    );
    let e = err(&with_dataset(&four).replace("reach_target = ", "lift_cube = "));
    assert!(
        e.contains("datasets.lift_cube") && e.contains("reach_target-v0"),
        "{e}"
    );
}

#[test]
fn a_resumed_jobs_2_run_splits_only_the_unfinished_trainings() {
    let dir = tempfile::tempdir().unwrap();
    let text = sweep_text("resume", "[0, 1]", 20);
    let cfg = dir.path().join("resume.toml");
    std::fs::write(&cfg, &text).unwrap();
    let graph = expand(&parse(&text, "resume.toml").unwrap()).unwrap();
    assert_eq!(graph.trains.len(), 4);
    let out = dir.path().join("out");
    let s = run_sweep(&graph, &text, &opts(&out)).unwrap();
    assert!(s.failed.is_empty(), "{:?}", s.failed);
    // Undo worker 1's half of the full split: a worker splitting all four trainings again
    // would find its own two finished and leave worker 1 both pending ones.
    let keys: Vec<&str> = graph.trains.iter().map(|t| t.key.as_str()).collect();
    let parts = partition(&graph, &keys, 2);
    assert_eq!(parts[1].len(), 2, "{parts:?}");
    for k in &parts[1] {
        let t = graph.train(k).unwrap();
        std::fs::remove_dir_all(out.join(t.rel_dir())).unwrap();
        for e in graph.evals.iter().filter(|e| &e.train_key == k) {
            let _ = std::fs::remove_dir_all(out.join(e.rel_dir()));
        }
    }
    let run = Command::new(env!("CARGO_BIN_EXE_segbench"))
        .args([
            "sweep",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .args(["--jobs", "2"])
        .output()
        .unwrap();
    let log = format!(
        "{}{}",
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(run.status.success(), "{log}");
    for w in 0..2 {
        let prefix = format!("[worker {w}]");
        let trained = log
            .lines()
            .filter(|l| l.starts_with(&prefix) && l.contains(" train "))
            .count();
        assert_eq!(trained, 1, "worker {w} should train one model:\n{log}");
    }
}
