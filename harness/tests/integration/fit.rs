//! `segbench fit` end to end (issue 15's keypose-fit probe): a trained SegDiff checkpoint's
//! samples land closer to its demonstrated keyposes than a barely trained one's; the report
//! is typed, records whether the demos are the training set, and does not depend on the
//! batch size; held-out demos come from `collect --first-seed`; a policy without a probe,
//! bad settings and an existing `--out` are refused before anything is measured.

use std::path::{Path, PathBuf};

use segbench::cmd::fit::FitInfo;

use crate::common::{segbench, text};

fn collect(path: &Path, n: &str, first_seed: &str) {
    collect_task("reach_target", path, n, first_seed);
}

fn collect_task(task: &str, path: &Path, n: &str, first_seed: &str) {
    let o = segbench(&[
        "collect",
        "--task",
        task,
        "--episodes",
        n,
        "--first-seed",
        first_seed,
        "--out",
        path.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
}

/// Quick-profile training at a few hundred steps (the toy MLP of the sweep tests does not
/// learn reach_target's keyposes in that budget; the quick transformer does).
fn train(policy: &str, demos: &Path, out: &Path, steps: &str) {
    let steps = format!("train_steps={steps}");
    let mut args = vec![
        "train",
        "--policy",
        policy,
        "--demos",
        demos.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--set",
        &steps,
        "--set",
        "batch_size=16",
    ];
    if policy == "segdiff" {
        args.extend(["--set", "recon.max_samples=16"]);
    }
    let o = segbench(&args);
    assert!(o.status.success(), "{}", text(&o));
}

fn fit(args: &[&str]) -> (std::process::Output, Option<Vec<FitInfo>>) {
    let mut all = vec!["fit"];
    all.extend_from_slice(args);
    let o = segbench(&all);
    let out = args
        .iter()
        .position(|a| *a == "--out")
        .map(|i| PathBuf::from(args[i + 1]));
    let infos = out
        .filter(|p| o.status.success() && p.is_file())
        .map(|p| serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap());
    (o, infos)
}

#[test]
fn fit_probe_measures_keypose_errors_of_segdiff_checkpoints() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (demos, held_out) = (d.join("demos.hdf5"), d.join("held_out.hdf5"));
    collect(&demos, "4", "0");
    collect(&held_out, "2", "50000");
    let (trained, barely, dp) = (d.join("trained"), d.join("barely"), d.join("dp"));
    train("segdiff", &demos, &trained, "400");
    train("segdiff", &demos, &barely, "6");
    train("dp", &demos, &dp, "6");
    let s = |p: &Path| p.to_str().unwrap().to_string();

    // Training demos (from train_info.json), both models, one report each, in order.
    let out = d.join("fit.json");
    let (o, infos) = fit(&[&s(&trained), &s(&barely), "--out", &s(&out)]);
    assert!(o.status.success(), "{}", text(&o));
    let infos = infos.unwrap();
    assert_eq!(infos.len(), 2);
    assert!(
        text(&o).contains("| keypose_pos_mm mean / p95 |"),
        "{}",
        text(&o)
    );
    for i in &infos {
        assert!(i.training_set, "{i:?}");
        assert_eq!(i.num_demos, 4);
        assert_eq!(
            i.report.samples, i.report.samples_total,
            "under the 2048 cap"
        );
        assert_eq!(i.report.sampling_steps, 10, "the quick profile's stored SS");
        assert!(
            i.report.metric("duration_steps").is_none(),
            "literal update"
        );
    }
    let kp = |i: &FitInfo| i.report.metric("keypose_pos_mm").unwrap().mean;
    assert!(
        kp(&infos[0]) * 2.0 < kp(&infos[1]),
        "trained {} mm vs barely trained {} mm",
        kp(&infos[0]),
        kp(&infos[1])
    );

    // Another batch size draws the same noise per sample, so the report agrees up to the
    // products' float rounding (their blocking depends on the row count); another seed
    // draws other noise.
    let out_b = d.join("fit_b.json");
    let (o, again) = fit(&[&s(&trained), "--batch-size", "3", "--out", &s(&out_b)]);
    assert!(o.status.success(), "{}", text(&o));
    for (a, b) in again.unwrap()[0]
        .report
        .metrics
        .iter()
        .zip(&infos[0].report.metrics)
    {
        for (x, y) in [(a.mean, b.mean), (a.p95, b.p95), (a.max, b.max)] {
            assert!((x - y).abs() <= 1e-4 * y.abs().max(1e-3), "{a:?} vs {b:?}");
        }
    }
    let out_s = d.join("fit_s.json");
    let (_, seeded) = fit(&[&s(&trained), "--seed", "7", "--out", &s(&out_s)]);
    assert_ne!(seeded.unwrap()[0].report.metrics, infos[0].report.metrics);

    // Held-out demos: not the training set; a cap strides the samples.
    let out_h = d.join("fit_h.json");
    let (o, held) = fit(&[
        &s(&trained),
        "--demos",
        &s(&held_out),
        "--samples",
        "5",
        "--sampling-steps",
        "2",
        "--out",
        &s(&out_h),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let held = held.unwrap();
    assert!(!held[0].training_set);
    assert_eq!((held[0].num_demos, held[0].report.samples), (2, 5));
    assert_eq!(held[0].report.sampling_steps, 2);

    // Refusals, before any measurement: an existing --out (left as it was), a policy
    // without a probe (named with those that have one), out-of-range steps, batch 0.
    let before = std::fs::read(&out).unwrap();
    let (o, _) = fit(&[&s(&trained), "--out", &s(&out)]);
    assert!(!o.status.success());
    assert!(text(&o).contains("--force"), "{}", text(&o));
    assert_eq!(std::fs::read(&out).unwrap(), before);
    let (o, _) = fit(&[&s(&trained), &s(&dp), "--out", &s(&d.join("x.json"))]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("policy `dp`") && text(&o).contains("fit probe: segdiff"),
        "{}",
        text(&o)
    );
    assert!(
        !d.join("x.json").exists(),
        "nothing written when one checkpoint is refused"
    );
    // Demos of another task, refused while planning, whichever checkpoint they are paired with.
    let other = d.join("other_task.hdf5");
    collect_task("push_button", &other, "1", "0");
    let (o, _) = fit(&[&s(&trained), &s(&barely), "--demos", &s(&other)]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("demos of task `push_button")
            && text(&o).contains("checkpoint's task `reach_target"),
        "{}",
        text(&o)
    );
    assert!(
        !text(&o).contains("| keypose_pos_mm"),
        "no table: nothing measured"
    );
    for (flag, v, says) in [
        ("--sampling-steps", "0", "1 ..="),
        ("--sampling-steps", "100000", "training diffusion steps K"),
        ("--batch-size", "0", "1 or more"),
    ] {
        let (o, _) = fit(&[&s(&trained), flag, v]);
        assert!(!o.status.success(), "{flag} {v}");
        assert!(
            text(&o).contains(v) && text(&o).contains(says),
            "{}",
            text(&o)
        );
    }
}

/// `fit --sweep`: every SegDiff model of a toy sweep (DP's are skipped: no probe) measured
/// on its training demos and on a held-out file of its task, one row per training variant
/// in the sweep's order; a second run reads the reports back, another seed measures again.
#[test]
fn fit_sweep_measures_every_probed_model_and_resumes() {
    use segbench::cmd::fit_sweep::{SweepFitFile, FIT_DIR, FIT_TABLE};
    use segbench::sweep::config::parse;
    use segbench::sweep::graph::expand;
    use segbench::sweep::run::{run_sweep, RunOptions};

    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("sweep");
    let variants = "\n[[variant]]\nlabel = \"SegDiff L {interp_len}\"\ntrain_grid = { interp_len = [8, 4] }\n\n[[variant]]\nlabel = \"DP\"\npolicy = \"dp\"\n";
    let text_toml = crate::common::toy_sweep("fitted", "[0, 1]", 2, 30, variants);
    let graph = expand(&parse(&text_toml, "fitted.toml").unwrap()).unwrap();
    let s = run_sweep(
        &graph,
        &text_toml,
        &RunOptions {
            progress: false,
            ..RunOptions::new(&root)
        },
    )
    .unwrap();
    assert!(s.failed.is_empty(), "{:?}", s.failed);
    let held = dir.path().join("held.hdf5");
    collect(&held, "2", "60000");
    let run = |seed: &str| {
        let o = segbench(&[
            "fit",
            "--sweep",
            root.to_str().unwrap(),
            "--held-out",
            held.to_str().unwrap(),
            "--samples",
            "8",
            "--seed",
            seed,
        ]);
        assert!(o.status.success(), "{}", text(&o));
        text(&o)
    };
    let first = run("0");
    let table = std::fs::read_to_string(root.join(FIT_TABLE)).unwrap();
    assert!(first.contains(&table), "{first}");
    let rows: Vec<&str> = table
        .lines()
        .filter(|l| l.starts_with("| SegDiff"))
        .collect();
    assert_eq!(rows.len(), 2, "{table}");
    assert!(
        rows[0].starts_with("| SegDiff L 8 |") && rows[0].contains("| 0, 1 |"),
        "{table}"
    );
    assert!(
        rows[1].starts_with("| SegDiff L 4 |"),
        "sweep order, not label order: {table}"
    );
    assert!(!table.contains("| DP"), "{table}");
    // One report per SegDiff model: training demos, then the held-out file.
    let reports: Vec<PathBuf> = std::fs::read_dir(root.join(FIT_DIR))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(reports.len(), 4, "2 L x 2 seeds: {reports:?}");
    let f: SweepFitFile = serde_json::from_slice(&std::fs::read(&reports[0]).unwrap()).unwrap();
    assert_eq!(f.infos.len(), 2);
    assert!(f.infos[0].training_set && !f.infos[1].training_set);
    assert_eq!(f.infos[1].num_demos, 2);
    // Resumed: same settings read back (no "fit ..." progress line); a new seed re-measures.
    assert!(first.contains("fit reach_target-v0"), "{first}");
    let again = run("0");
    assert!(!again.contains("fit reach_target-v0"), "{again}");
    let reseeded = run("3");
    assert!(reseeded.contains("fit reach_target-v0"), "{reseeded}");
    let f3: SweepFitFile = serde_json::from_slice(&std::fs::read(&reports[0]).unwrap()).unwrap();
    assert_eq!(f3.request.seed, 3);
}
