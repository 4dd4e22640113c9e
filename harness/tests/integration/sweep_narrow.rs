//! Narrowing a sweep from the command line (`--seeds`, `--tasks`, `--demos`, `--variant`):
//! a value the sweep file lacks fails before anything is written, naming it and the
//! accepted ones; a narrowed run writes exactly the kept cells, byte-identical to the full
//! run's (apart from timings and paths; models bit-identical), and the full run into the same directory afterwards runs only the rest. The
//! `--jobs 2` children get the narrowing too (the plan they write records it).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use segbench::results::read_plan;

use crate::common::{contents, eval_results, files_named, toy_sweep};

/// Two seeds, a trained and an inference-only variant (one model per seed between them).
fn sweep_file(dir: &Path) -> PathBuf {
    let text = toy_sweep(
        "narrow",
        "[0, 1]",
        2,
        20,
        r#"
[[variant]]
label = "SegDiff"

[[variant]]
label = "RAND, eta 0"
eval_sets = { mode = "rand" }
"#,
    );
    let cfg = dir.join("narrow.toml");
    std::fs::write(&cfg, text).unwrap();
    cfg
}

fn sweep(cfg: &Path, out: &Path, extra: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_segbench"))
        .args([
            "sweep",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .args(extra)
        .output()
        .unwrap()
}

fn log(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// Every model's weights under `root`, by relative path.
fn models(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    contents(root, "model.safetensors", |p| std::fs::read(p).unwrap())
}

#[test]
fn a_value_the_sweep_lacks_fails_before_anything_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = sweep_file(dir.path());
    let out = dir.path().join("out");
    let cases: [(&[&str], &str, &str); 4] = [
        (&["--seeds", "1,3"], "--seeds", "(0, 1)"),
        (&["--demos", "5"], "--demos", "(3)"),
        (&["--tasks", "lift_cube"], "--tasks", "reach_target-v0"),
        (&["--variant", "RAND"], "--variant", "SegDiff, RAND, eta 0"),
    ];
    for (args, flag, accepted) in cases {
        let o = sweep(&cfg, &out, args);
        let msg = log(&o);
        assert!(!o.status.success(), "{args:?} should fail:\n{msg}");
        assert!(
            msg.contains(flag) && msg.contains(accepted),
            "{args:?}: the error should name {flag} and the accepted values {accepted}:\n{msg}"
        );
        assert!(!out.exists(), "{args:?} wrote {}", out.display());
    }
    // An unknown task name is refused as a task name, with the registry's list.
    let o = sweep(&cfg, &out, &["--tasks", "no_such_task"]);
    assert!(!o.status.success() && log(&o).contains("no_such_task"));
    assert!(!out.exists());
}

#[test]
fn a_narrowed_run_is_the_full_runs_subset_and_the_full_run_does_only_the_rest() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = sweep_file(dir.path());
    let full = dir.path().join("full");
    let o = sweep(&cfg, &full, &[]);
    assert!(o.status.success(), "{}", log(&o));
    let all = eval_results(&full);
    assert_eq!(all.len(), 4, "2 variants x 2 seeds: {:?}", all.keys());

    let part = dir.path().join("part");
    let o = sweep(&cfg, &part, &["--seeds", "1", "--jobs", "2"]);
    assert!(o.status.success(), "{}", log(&o));
    let narrowed = eval_results(&part);
    let seed1: BTreeMap<PathBuf, serde_json::Value> = all
        .iter()
        .filter(|(p, _)| p.to_string_lossy().contains("seed1"))
        .map(|(p, b)| (p.clone(), b.clone()))
        .collect();
    assert_eq!(seed1.len(), 2);
    assert!(
        narrowed == seed1,
        "the narrowed run's results should be the full run's seed-1 evaluations: {:?}",
        narrowed.keys()
    );
    let full_models = models(&full);
    let part_models = models(&part);
    assert_eq!(part_models.len(), 1);
    for (p, w) in &part_models {
        assert!(full_models.get(p) == Some(w), "{} differs", p.display());
    }
    // The plan the workers wrote says it is narrowed, and keeps the file's variants.
    let plan = read_plan(&part).unwrap().unwrap();
    assert_eq!(
        plan.narrowed.as_ref().and_then(|n| n.seeds.clone()),
        Some(vec![1])
    );
    assert!(plan.evals.iter().all(|e| e.seed == 1));
    assert_eq!(plan.variants.len(), 2);

    // The dry run of the full sweep in the same directory: seed 1 done, seed 0 to run.
    let o = sweep(&cfg, &part, &["--dry-run"]);
    let dry = log(&o);
    assert!(o.status.success(), "{dry}");
    assert!(
        dry.contains("done  train segdiff reach_target-v0 demos3 seed1"),
        "{dry}"
    );
    assert!(
        dry.contains("todo  train segdiff reach_target-v0 demos3 seed0"),
        "{dry}"
    );
    // Then the full run: it leaves seed 1's files alone, and the directory equals the full one.
    let mtimes = |root: &Path| -> Vec<std::time::SystemTime> {
        files_named(root, "eval_info.json")
            .into_iter()
            .filter(|p| p.to_string_lossy().contains("seed1"))
            .map(|p| std::fs::metadata(p).unwrap().modified().unwrap())
            .collect()
    };
    let before = mtimes(&part);
    let o = sweep(&cfg, &part, &[]);
    let run = log(&o);
    assert!(o.status.success(), "{run}");
    assert_eq!(mtimes(&part), before, "seed 1 was run again:\n{run}");
    assert!(
        eval_results(&part) == all,
        "the merged directory should equal the full run"
    );
    assert!(models(&part) == full_models);
    let plan = read_plan(&part).unwrap().unwrap();
    assert!(plan.narrowed.is_none());
}
