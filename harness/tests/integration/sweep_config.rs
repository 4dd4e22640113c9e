//! Sweep files: validation errors name the field, grid expansion, content-addressed keys
//! (training changes give new keys, inference-only changes share the model) and sharding
//! (the shards partition the jobs). Expansion only: nothing is trained here.

use std::collections::BTreeSet;

use segbench::sweep::config::parse;
use segbench::sweep::graph::{expand, JobGraph};
use segbench::sweep::keys::collect_key;
use segbench::sweep::shard::Shard;

const BASE: &str = r#"
name = "t"
tasks = ["reach_target", "lift_cube"]
demos = [3]
seeds = [0, 1]

[eval]
episodes = 2
n_envs = 2

[defaults.segdiff]
train_sets = { train_steps = 30, net = { kind = "mlp", hidden = [32] }, "recon.max_samples" = 16 }
"#;

fn graph(extra: &str) -> JobGraph {
    let text = format!("{BASE}{extra}");
    let cfg = parse(&text, "t.toml").unwrap_or_else(|e| panic!("{e}\n{text}"));
    expand(&cfg).unwrap_or_else(|e| panic!("{e}\n{text}"))
}

fn error(text: &str) -> String {
    match parse(text, "t.toml").and_then(|c| expand(&c)) {
        Ok(_) => panic!("accepted:\n{text}"),
        Err(e) => e.to_string(),
    }
}

fn error_with(extra: &str) -> String {
    error(&format!("{BASE}{extra}"))
}

#[test]
fn malformed_sweeps_name_the_field() {
    // Unknown key at the top level and inside a variant.
    let e = error_with("bogus = 1\n[[variant]]\nlabel = \"a\"\n");
    assert!(e.contains("bogus") && e.contains("unknown field"), "{e}");
    let e = error_with("[[variant]]\nlabel = \"a\"\neval_set = { mode = \"rand\" }\n");
    assert!(e.contains("eval_set") && e.contains("eval_sets"), "{e}");
    // Wrong type.
    let e = error(&BASE.replace("seeds = [0, 1]", "seeds = \"zero\"") as &str);
    assert!(e.contains("seeds") && e.contains("invalid type"), "{e}");
    let e = error_with("[[variant]]\nlabel = 3\n");
    assert!(e.contains("label") && e.contains("invalid type"), "{e}");
    // Empty grids and lists.
    let e = error_with("[[variant]]\nlabel = \"a\"\ntrain_grid = { interp_len = [] }\n");
    assert!(e.contains("variant[0].train_grid.interp_len"), "{e}");
    let e = error(&BASE.replace("demos = [3]", "demos = []") as &str);
    assert!(e.contains("`demos`"), "{e}");
    let e = error_with("");
    assert!(e.contains("variant"), "{e}");
    // Unknown task, also inside a variant.
    let e = error(
        &format!("{BASE}[[variant]]\nlabel = \"a\"\n").replace("\"lift_cube\"", "\"lift_cub\""),
    );
    assert!(
        e.contains("tasks[1]") && e.contains("lift_cub") && e.contains("reach_target-v0"),
        "{e}"
    );
    let e = error_with("[[variant]]\nlabel = \"a\"\ntasks = [\"push_button\"]\n");
    assert!(
        e.contains("variant[0].tasks[0]") && e.contains("push_button"),
        "{e}"
    );
    // Unknown policy (as a variant's and as a defaults table).
    let e = error_with("[[variant]]\nlabel = \"a\"\npolicy = \"nope\"\n");
    assert!(
        e.contains("variant[0].policy") && e.contains("nope") && e.contains("segdiff"),
        "{e}"
    );
    let e = error_with("[defaults.nope]\n[[variant]]\nlabel = \"a\"\n");
    assert!(e.contains("defaults.nope"), "{e}");
    // A training key the policy's config lacks, and an unknown inference override.
    let e = error_with("[[variant]]\nlabel = \"a\"\ntrain_sets = { intrp_len = 10 }\n");
    assert!(e.contains("variant `a`") && e.contains("intrp_len"), "{e}");
    let e = error_with("[[variant]]\nlabel = \"b\"\neval_sets = { etaa = 0.5 }\n");
    assert!(
        e.contains("eval_sets of variant `b`") && e.contains("etaa") && e.contains("`eta`"),
        "{e}"
    );
    // Bad inference values fail before any compute, as does an inference key under
    // train_sets (it would retrain for nothing).
    let e = error_with("[[variant]]\nlabel = \"b\"\neval_sets = { mode = \"bogus\" }\n");
    assert!(e.contains("bogus") && e.contains("dte"), "{e}");
    let e = error_with("[[variant]]\nlabel = \"b\"\neval_sets = { eta = 7 }\n");
    assert!(e.contains("eta") && e.contains("[0, 1]"), "{e}");
    let e = error_with("[[variant]]\nlabel = \"b\"\ntrain_sets = { eta = 0.5 }\n");
    assert!(
        e.contains("train_sets.eta") && e.contains("eval_sets"),
        "{e}"
    );
    // A value of the wrong type for the policy's field.
    let e = error_with("[[variant]]\nlabel = \"c\"\ntrain_grid = { interp_len = [\"long\"] }\n");
    assert!(e.contains("variant `c`"), "{e}");
    // Duplicate labels, also after grid expansion.
    let e = error_with("[[variant]]\nlabel = \"a\"\n[[variant]]\nlabel = \"a\"\n");
    assert!(e.contains("variant[1].label"), "{e}");
    let e = error_with(
        "[[variant]]\nlabel = \"eta=0\"\n[[variant]]\nlabel = \"eta={eta}\"\neval_grid = { eta = [0, 1] }\n",
    );
    assert!(e.contains("variant[1].label") && e.contains("eta=0"), "{e}");
    // Bad rollout settings.
    let e = error(
        &format!("{BASE}[[variant]]\nlabel = \"a\"\n").replace("episodes = 2", "episodes = 0"),
    );
    assert!(e.contains("eval.episodes"), "{e}");
}

#[test]
fn the_cli_reports_a_bad_sweep_as_a_message_without_a_stack() {
    // RUST_BACKTRACE=1 is set on our machines (and often by users); the error a user sees must
    // still be the message alone, with status 1 and nothing written.
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("bad.toml");
    std::fs::write(&file, format!("{BASE}bogus = 1\n")).unwrap();
    let out_dir = dir.path().join("out");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_segbench"))
        .args([
            "sweep",
            file.to_str().unwrap(),
            "--out",
            out_dir.to_str().unwrap(),
        ])
        .env("RUST_BACKTRACE", "1")
        .env_remove("RUST_LIB_BACKTRACE")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.starts_with("Error: ") && err.contains("bogus"), "{err}");
    assert!(!err.to_lowercase().contains("backtrace"), "{err}");
    assert!(!out_dir.exists(), "{err}");
}

#[test]
fn grid_expands_cartesian_and_labels() {
    let g = graph(
        "[[variant]]\nlabel = \"L={interp_len} eta={eta}\"\ntrain_grid = { interp_len = [15, 50] }\neval_grid = { eta = [0, 0.5, 1] }\n\
         [[variant]]\nlabel = \"mode\"\neval_grid = { mode = [\"rand\", \"inv\"] }\n",
    );
    let labels: Vec<&str> = g.variants.iter().map(|v| v.label.as_str()).collect();
    assert_eq!(
        labels,
        [
            "L=15 eta=0",
            "L=15 eta=0.5",
            "L=15 eta=1",
            "L=50 eta=0",
            "L=50 eta=0.5",
            "L=50 eta=1",
            "mode [mode=rand]",
            "mode [mode=inv]"
        ]
    );
    // 8 variants x 2 tasks x 1 demo count x 2 seeds.
    assert_eq!(g.evals.len(), 8 * 2 * 2);
    // Models: L=15, L=50 and the default L (the `mode` rows), per task and seed.
    assert_eq!(g.trains.len(), 3 * 2 * 2);
    assert_eq!(g.collects.len(), 2);
    let keys: BTreeSet<&str> = g.evals.iter().map(|e| e.key.as_str()).collect();
    assert_eq!(keys.len(), g.evals.len(), "eval keys are unique");
    let dirs: BTreeSet<_> = g.evals.iter().map(|e| e.rel_dir()).collect();
    assert_eq!(dirs.len(), g.evals.len(), "eval directories are unique");
    let e = g
        .evals
        .iter()
        .find(|e| e.variant == "L=15 eta=0.5" && e.seed == 1)
        .unwrap();
    assert_eq!(e.overrides, vec![("eta".to_string(), "0.5".to_string())]);
    assert_eq!(
        e.rel_dir(),
        std::path::Path::new("reach_target-v0/L=15_eta=0.5/demos3/seed1")
    );
    assert!(g
        .train(&e.train_key)
        .unwrap()
        .sets
        .contains(&("interp_len".into(), "15".into())));
}

#[test]
fn keys_follow_content() {
    let v = "[[variant]]\nlabel = \"SegDiff\"\n";
    let a = graph(v);
    let b = graph(v);
    let keys = |g: &JobGraph| -> Vec<(String, String, String)> {
        g.evals
            .iter()
            .map(|e| (e.collect_key.clone(), e.train_key.clone(), e.key.clone()))
            .collect()
    };
    assert_eq!(keys(&a), keys(&b), "same config, same keys");
    assert_eq!(a.trains[0].config, b.trains[0].config);

    // Inference-only variants share the model (and its dataset), not the evaluation.
    let g = graph(
        "[[variant]]\nlabel = \"SegDiff\"\n[[variant]]\nlabel = \"RAND\"\neval_sets = { mode = \"rand\" }\n\
         [[variant]]\nlabel = \"p99\"\neval_sets = { delta = \"p99\", sampling_steps = 5 }\n",
    );
    assert_eq!(g.trains.len(), 2 * 2);
    let of = |label: &str| -> Vec<&segbench::sweep::EvalNode> {
        g.evals.iter().filter(|e| e.variant == label).collect()
    };
    for ((s, r), p) in of("SegDiff").iter().zip(of("RAND")).zip(of("p99")) {
        assert_eq!(s.train_key, r.train_key);
        assert_eq!(s.train_key, p.train_key);
        assert_ne!(s.key, r.key);
        assert_ne!(r.key, p.key);
    }
    assert_eq!(of("SegDiff")[0].train_key, a.evals[0].train_key);

    // Any training-field change gives a new model key; seeds and tasks differ too.
    for change in [
        "train_sets = { interp_len = 15 }",
        "train_sets = { interpolation = \"linear\" }",
        "train_sets = { \"net.hidden\" = [64] }",
        "train_sets = { train_steps = 31 }",
        "train_sets = { \"inference.eta\" = 0.5 }",
        "train_sets = { \"train.optim.lr\" = 0.002 }",
    ] {
        let g = graph(&format!("[[variant]]\nlabel = \"x\"\n{change}\n"));
        for (x, y) in g.evals.iter().zip(&a.evals) {
            assert_ne!(x.train_key, y.train_key, "{change}");
            assert_eq!(x.collect_key, y.collect_key, "{change}");
        }
    }
    let t: BTreeSet<&str> = a.trains.iter().map(|t| t.key.as_str()).collect();
    assert_eq!(t.len(), 4, "2 tasks x 2 seeds, all distinct");
    // An explicit default value resolves to the same config, hence the same model.
    let g = graph("[[variant]]\nlabel = \"x\"\ntrain_sets = { interp_len = 10 }\n");
    assert_eq!(g.evals[0].train_key, a.evals[0].train_key);
    // Rollout settings change the evaluation, not the model.
    let g = &a;
    let text = format!("{BASE}{v}").replace("episodes = 2", "episodes = 3");
    let h = expand(&parse(&text, "t.toml").unwrap()).unwrap();
    assert_eq!(g.evals[0].train_key, h.evals[0].train_key);
    assert_ne!(g.evals[0].key, h.evals[0].key);
    // Demo counts change dataset and model.
    let text = format!("{BASE}{v}").replace("demos = [3]", "demos = [4]");
    let h = expand(&parse(&text, "t.toml").unwrap()).unwrap();
    assert_ne!(g.evals[0].collect_key, h.evals[0].collect_key);
    assert_ne!(g.evals[0].train_key, h.evals[0].train_key);
    assert_eq!(collect_key("reach_target-v0", 3), g.evals[0].collect_key);
    // The paper profile is another model (its network is a transformer: no `net.hidden`).
    let text = format!("{BASE}{v}")
        .replace("net = { kind = \"mlp\", hidden = [32] }, ", "")
        .replace(
            "[defaults.segdiff]",
            "[defaults.segdiff]\nprofile = \"paper\"",
        );
    let h = expand(&parse(&text, "t.toml").unwrap()).unwrap();
    assert_eq!(h.evals[0].profile, "paper");
    assert_ne!(g.evals[0].train_key, h.evals[0].train_key);
    assert_eq!(h.trains[0].config["net"]["kind"], "transformer");
    assert_ne!(
        collect_key("reach_target-v0", 3),
        collect_key("lift_cube-v0", 3)
    );
}

#[test]
fn shards_partition_the_sweep() {
    let g = graph(
        "[[variant]]\nlabel = \"SegDiff\"\n[[variant]]\nlabel = \"RAND\"\neval_sets = { mode = \"rand\" }\n\
         [[variant]]\nlabel = \"L={interp_len}\"\ntrain_grid = { interp_len = [15, 50, 100] }\n\
         [[variant]]\nlabel = \"lin\"\ntrain_sets = { interpolation = \"linear\" }\n",
    );
    // 5 model configs x 2 tasks x 2 seeds.
    assert_eq!(g.trains.len(), 20);
    for n in [1u64, 2, 3, 7] {
        let mut trains = Vec::new();
        let mut evals = Vec::new();
        let mut collects = BTreeSet::new();
        for i in 0..n {
            let s = Shard { index: i, count: n };
            let jobs = s.select(&g);
            // Deterministic: selecting again gives the same jobs.
            let again = s.select(&g);
            assert_eq!(
                jobs.evals.iter().map(|e| &e.key).collect::<Vec<_>>(),
                again.evals.iter().map(|e| &e.key).collect::<Vec<_>>()
            );
            let mine: BTreeSet<&str> = jobs.trains.iter().map(|t| t.key.as_str()).collect();
            for e in &jobs.evals {
                assert!(
                    mine.contains(e.train_key.as_str()),
                    "an eval runs with its model"
                );
            }
            for t in &jobs.trains {
                assert!(jobs.collects.iter().any(|c| c.key == t.collect_key));
            }
            trains.extend(jobs.trains.iter().map(|t| t.key.clone()));
            evals.extend(jobs.evals.iter().map(|e| e.key.clone()));
            collects.extend(jobs.collects.iter().map(|c| c.key.clone()));
        }
        let all_t: BTreeSet<String> = g.trains.iter().map(|t| t.key.clone()).collect();
        let all_e: BTreeSet<String> = g.evals.iter().map(|e| e.key.clone()).collect();
        assert_eq!(
            trains.len(),
            all_t.len(),
            "no training in two shards (n={n})"
        );
        assert_eq!(evals.len(), all_e.len(), "no eval in two shards (n={n})");
        assert_eq!(trains.into_iter().collect::<BTreeSet<_>>(), all_t);
        assert_eq!(evals.into_iter().collect::<BTreeSet<_>>(), all_e);
        assert_eq!(collects.len(), g.collects.len());
    }
    // With several shards the work really is split.
    let sizes: Vec<usize> = (0..3)
        .map(|i| Shard { index: i, count: 3 }.select(&g).trains.len())
        .collect();
    assert!(sizes.iter().all(|&s| s < 20), "{sizes:?}");
}

#[test]
fn shipped_sweeps_expand() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/sweeps");
    let mut names = Vec::new();
    for entry in std::fs::read_dir(&dir).unwrap() {
        let p = entry.unwrap().path();
        if p.extension().and_then(|e| e.to_str()) != Some("toml") {
            continue;
        }
        let (g, _) =
            segbench::sweep::load_sweep(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert!(
            !g.evals.is_empty() && !g.trains.is_empty(),
            "{}",
            p.display()
        );
        names.push(g.name.clone());
        if g.name == "ablation" {
            // Every row of the paper's detailed table; 5 models per task and seed.
            assert_eq!(g.variants.len(), 15);
            assert_eq!(g.trains.len(), 5 * 11 * 3);
            let labels: Vec<&str> = g.variants.iter().map(|v| v.label.as_str()).collect();
            for l in [
                "SegDiff",
                "RAND",
                "INV",
                "L=100 (w/o DTE)",
                "δ=p95",
                "η=0",
                "linear interp",
            ] {
                assert!(labels.contains(&l), "{l} in {labels:?}");
            }
        }
    }
    names.sort();
    for want in [
        "ablation",
        "ablation_paper",
        "baselines",
        "baselines_paper",
        "demos",
        "demos_paper",
        "quick",
    ] {
        assert!(names.iter().any(|n| n == want), "{want} in {names:?}");
    }
}

#[test]
fn paper_numbers_resolve_against_the_sweeps_cells() {
    let rows = "[[variant]]\nlabel = \"SegDiff\"\n\n[[variant]]\nlabel = \"RAND\"\neval_sets = { mode = \"rand\" }\n";
    let g = graph(&format!(
        "{rows}\n[paper.SegDiff]\nlift_cube = {{ 3 = 0.8 }}\nreach_target-v0 = {{ 3 = 1.0 }}\n"
    ));
    let mut cells: Vec<(String, String, usize, f64)> = g
        .paper
        .iter()
        .map(|p| (p.variant.clone(), p.task.clone(), p.n_demos, p.success))
        .collect();
    cells.sort_by(|a, b| a.1.cmp(&b.1));
    assert_eq!(
        cells,
        [
            ("SegDiff".into(), "lift_cube-v0".into(), 3, 0.8),
            ("SegDiff".into(), "reach_target-v0".into(), 3, 1.0)
        ]
    );
    // Each part must name one of the sweep's cells, and the value must be a fraction.
    let e = error_with(&format!("{rows}\n[paper.DP]\nlift_cube = {{ 3 = 0.8 }}\n"));
    assert!(e.contains("paper.DP") && e.contains("SegDiff, RAND"), "{e}");
    let e = error_with(&format!(
        "{rows}\n[paper.SegDiff]\npackage = {{ 3 = 0.8 }}\n"
    ));
    assert!(
        e.contains("paper.SegDiff.package") && e.contains("variant's tasks"),
        "{e}"
    );
    let e = error_with(&format!(
        "{rows}\n[paper.SegDiff]\nlift_cube = {{ 30 = 0.8 }}\n"
    ));
    assert!(
        e.contains("paper.SegDiff.lift_cube.30") && e.contains("[3]"),
        "{e}"
    );
    let e = error_with(&format!(
        "{rows}\n[paper.SegDiff]\nlift_cube = {{ 3 = 86 }}\n"
    ));
    assert!(e.contains("86") && e.contains("[0, 1]"), "{e}");
}

#[test]
fn a_quaternion_slice_is_checked_against_the_task_layout_at_dry_run() {
    // `normalizer.quat_hemisphere` names slices of the observation: a bad one fails at
    // `--dry-run` (before any collection or training), naming the slice and what is
    // accepted; nothing is written. A good one plans, and leaves the other keys alone.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let file = dir.path().join("q.toml");
    let run = |slices: &str| {
        std::fs::write(
            &file,
            format!(
                "name = \"q\"\ntasks = [\"reach_target\"]\ndemos = [3]\nseeds = [0]\n\
                 [[variant]]\nlabel = \"DP\"\npolicy = \"dp\"\nprofile = \"quick\"\n\
                 train_sets = {{ \"normalizer.quat_hemisphere\" = {slices} }}\n"
            ),
        )
        .unwrap();
        let o = crate::common::segbench(&[
            "sweep",
            file.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--dry-run",
        ]);
        (o.status.success(), crate::common::text(&o))
    };
    for (bad, says) in [
        (r#"["eef_quat[1]"]"#, "`eef_quat` has 4 values"),
        (r#"["nope"]"#, "eef_quat"),
        (r#"["eef_quat["]"#, "field[k]"),
    ] {
        let (ok, text) = run(bad);
        let slice = &bad[2..bad.len() - 2];
        assert!(
            !ok && text.contains(slice) && text.contains(says),
            "{bad}: {text}"
        );
        assert!(!out.exists(), "{bad}: nothing may be written");
    }
    let (ok, text) = run(r#"["eef_quat"]"#);
    assert!(ok, "{text}");
    assert!(!out.exists(), "a dry run writes nothing");
}
