//! Determinism: the same sweep with the same seeds, run twice into separate directories (once
//! in this process, once by the `segbench` binary as two `--jobs 2` worker processes), gives
//! byte-identical tables, identical evaluation results apart from timings and paths, and
//! bit-identical models. This is what lets `segbench regress` expect an unchanged build to
//! reproduce its reference, and `sweep --jobs N` promise the results of `--jobs 1`.

use std::path::Path;
use std::process::Command;

use segbench::sweep::config::parse;
use segbench::sweep::graph::expand;
use segbench::sweep::run::{run_sweep, RunOptions};

use crate::common::{contents, eval_results, text, toy_sweep};

/// A quick-sweep-shaped grid at toy scale: SegDiff (DTE and RAND) and DP (with and without
/// temporal ensembling) on reach_target, with MLP noise nets of width 32, 30 training steps,
/// 3 demos and 3 evaluation episodes.
fn sweep() -> String {
    toy_sweep(
        "det",
        "[0]",
        3,
        30,
        r#"
[[variant]]
label = "SegDiff"

[[variant]]
label = "RAND"
eval_sets = { mode = "rand" }

[[variant]]
label = "DP (w/ TE)"
policy = "dp"
eval_sets = { temporal_ensembling = true }

[[variant]]
label = "DP (w/o TE)"
policy = "dp"
eval_sets = { temporal_ensembling = false }
"#,
    )
}

#[test]
fn two_runs_of_a_sweep_give_identical_tables_results_and_models() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("det.toml");
    let sweep = sweep();
    std::fs::write(&cfg, &sweep).unwrap();

    // Run 1: in this process, through the library.
    let a = dir.path().join("a");
    let graph = expand(&parse(&sweep, "det.toml").unwrap()).unwrap();
    assert_eq!((graph.trains.len(), graph.evals.len()), (2, 4));
    let s = run_sweep(
        &graph,
        &sweep,
        &RunOptions {
            progress: false,
            ..RunOptions::new(&a)
        },
    )
    .unwrap();
    assert!(s.failed.is_empty(), "{:?}", s.failed);

    // Run 2: `segbench sweep --jobs 2` (two worker processes, one model each) into another
    // directory.
    let b = dir.path().join("b");
    let run = Command::new(env!("CARGO_BIN_EXE_segbench"))
        .args(["sweep", cfg.to_str().unwrap(), "--out", b.to_str().unwrap()])
        .args(["--jobs", "2"])
        .output()
        .unwrap();
    let out = text(&run);
    assert!(run.status.success(), "{out}");
    assert!(
        out.contains("[worker 0]") && out.contains("[worker 1]") && out.contains("2 worker(s)"),
        "{out}"
    );
    // The parent recorded the shard as done; the workers wrote no record of their own.
    let shards: Vec<_> = std::fs::read_dir(b.join("shards"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert_eq!(shards, vec!["0-of-1.json".to_string()]);
    let rec = std::fs::read_to_string(b.join("shards/0-of-1.json")).unwrap();
    assert!(rec.contains("\"done\""), "{rec}");

    // The tables, byte for byte.
    let (table, res) = segbench::cmd::table::write_tables(&a).unwrap();
    segbench::cmd::table::write_tables(&b).unwrap();
    assert_eq!(res.records.len(), 4);
    assert_eq!(
        table
            .rows
            .iter()
            .map(|r| r.label.as_str())
            .collect::<Vec<_>>(),
        ["SegDiff", "RAND", "DP (w/ TE)", "DP (w/o TE)"]
    );
    for f in segbench::results::TABLE_FILES {
        let (ta, tb) = (
            std::fs::read_to_string(a.join(f)).unwrap(),
            std::fs::read_to_string(b.join(f)).unwrap(),
        );
        assert_eq!(ta, tb, "{f} differs between the two runs");
    }

    // Every evaluation, episode by episode (success, steps, return, DTE counters), apart
    // from timings and the checkpoint's absolute path.
    let (ea, eb) = (eval_results(&a), eval_results(&b));
    assert_eq!(ea.len(), 4);
    for (p, j) in &ea {
        let eps = j["per_episode"].as_array().unwrap();
        assert_eq!(eps.len(), 3, "{}", p.display());
        assert!(eps.iter().all(|e| e["steps"].as_u64().unwrap() > 0));
        assert_eq!(
            Some(j),
            eb.get(p),
            "{} differs between the runs",
            p.display()
        );
    }
    assert_eq!(ea.len(), eb.len());

    // The models themselves, and SegDiff's per-sample DDIM reconstruction errors.
    let read = |p: &Path| std::fs::read(p).unwrap();
    let (ma, mb) = (
        contents(&a, "model.safetensors", read),
        contents(&b, "model.safetensors", read),
    );
    assert_eq!(ma.len(), 2);
    assert!(ma == mb, "model weights differ between the runs");
    let (ra, rb) = (
        contents(&a, "recon.csv", read),
        contents(&b, "recon.csv", read),
    );
    assert!(
        !ra.is_empty() && ra == rb,
        "recon.csv differs between the runs"
    );
}
