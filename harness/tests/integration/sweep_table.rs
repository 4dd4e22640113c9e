//! Tables and plots from a results tree with known outcomes: every printed number is
//! checked against values computed by hand (mean, sample std, Wilson interval, bootstrap
//! over tasks), and the curve series and figures come from the expected evaluations.

use std::collections::BTreeMap;
use std::path::Path;

use segbench::cmd::paired::{sweep_pairs, write_paired, PairedCount, PAIRED_FILE};
use segbench::cmd::plot::{curves, default_curves, plot_sweep};
use segbench::cmd::speed_table::speed_markdown;
use segbench::cmd::table::{build_table, write_tables};
use segbench::results::{
    load_results, write_plan, write_result, Aggregated, EvalInfo, PaperCell, ResolvedConfig,
    SweepJob, EVAL_INFO, RESOLVED_CONFIG,
};
use segbench::rollout::RolloutConfig;
use segbench::sweep::{JobGraph, Variant};
use segbench_core::EpisodeRecord;

fn map(pairs: &[(&str, &str)]) -> BTreeMap<String, String> {
    pairs
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
}

/// An evaluation of `episodes` episodes, the first `successes` of them successful.
fn eval_info(task: &str, successes: usize, episodes: usize, job: Option<SweepJob>) -> EvalInfo {
    let per_episode: Vec<EpisodeRecord> = (0..episodes)
        .map(|i| EpisodeRecord {
            seed: 100_000 + i as u64,
            success: i < successes,
            steps: 10,
            ..Default::default()
        })
        .collect();
    EvalInfo {
        task: task.into(),
        policy: "segdiff".into(),
        checkpoint: "model.safetensors".into(),
        overrides: job
            .as_ref()
            .map(|j| j.eval_sets.clone())
            .unwrap_or_default(),
        rollout: RolloutConfig {
            episodes,
            n_envs: episodes,
            ..Default::default()
        },
        aggregated: Aggregated::of(&per_episode, 0.0),
        per_episode,
        sweep_job: job,
        policy_info: serde_json::Value::Null,
    }
}

/// Writes an eval_info.json (with its resolved_config.json) as a sweep would.
#[allow(clippy::too_many_arguments)]
fn write_eval(
    root: &Path,
    task: &str,
    variant: &str,
    index: usize,
    n_demos: usize,
    seed: u64,
    successes: usize,
    episodes: usize,
    eval_sets: &[(&str, &str)],
    interp_len: usize,
) {
    let job_dir = Path::new(task)
        .join(variant.replace(' ', "_"))
        .join(format!("demos{n_demos}"))
        .join(format!("seed{seed}"));
    let dir = root.join(&job_dir);
    // A non-default L is a training override, as in a real sweep.
    let l = interp_len.to_string();
    let train_sets = if interp_len == 25 {
        map(&[])
    } else {
        map(&[("interp_len", &l)])
    };
    let job = SweepJob {
        sweep: "t".into(),
        variant: variant.into(),
        variant_index: index,
        task: task.into(),
        n_demos,
        seed,
        policy: "segdiff".into(),
        profile: "quick".into(),
        train_sets,
        eval_sets: map(eval_sets),
        eval_key: format!("{variant}{task}{seed}"),
        train_key: "k".into(),
        collect_key: "c".into(),
        job_dir: job_dir.display().to_string(),
        train_dir: format!("train/{task}{seed}"),
    };
    let info = eval_info(task, successes, episodes, Some(job.clone()));
    let resolved = ResolvedConfig {
        overrides: job.eval_sets.clone(),
        sweep_job: job,
        train_config: serde_json::json!({
            "interp_len": interp_len,
            "inference": {"eta": 0.25, "mode": "dte"},
        }),
        rollout: info.rollout.clone(),
    };
    write_result(&dir.join(RESOLVED_CONFIG), &resolved).unwrap();
    write_result(&dir.join(EVAL_INFO), &info).unwrap();
}

/// A plan giving the column (task) and row (variant) order.
/// (With the paper's numbers for some cells.)
fn write_order_with(root: &Path, tasks: &[&str], labels: &[&str], paper: Vec<PaperCell>) {
    let variants = labels
        .iter()
        .enumerate()
        .map(|(index, l)| Variant {
            index,
            label: l.to_string(),
            slug: l.replace(' ', "_"),
            policy: "segdiff".into(),
            profile: "quick".into(),
            train_sets: vec![],
            eval_sets: vec![],
            tasks: tasks.iter().map(|t| t.to_string()).collect(),
            demos: vec![50],
            seeds: vec![0, 1],
        })
        .collect();
    let plan = JobGraph {
        name: "t".into(),
        description: String::new(),
        tasks: tasks.iter().map(|t| t.to_string()).collect(),
        rollout: RolloutConfig::default(),
        variants,
        collects: vec![],
        trains: vec![],
        evals: vec![],
        replay_min_success: 0.95,
        paper,
        narrowed: None,
    };
    write_plan(root, &plan).unwrap();
}

const A: &str = "reach_target-v0";
const B: &str = "lift_cube-v0";

/// SegDiff on A (seed 0 8/10, seed 1 6/10) and B (seed 0 10/10); RAND on A seed 0 (5/10).
fn write_segdiff_and_rand(r: &Path) {
    write_eval(r, A, "SegDiff", 0, 50, 0, 8, 10, &[], 25);
    write_eval(r, A, "SegDiff", 0, 50, 1, 6, 10, &[], 25);
    write_eval(r, B, "SegDiff", 0, 50, 0, 10, 10, &[], 25);
    write_eval(r, A, "RAND", 1, 50, 0, 5, 10, &[("mode", "rand")], 25);
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 5e-5
}

#[test]
fn table_matches_hand_computed_numbers() {
    let dir = tempfile::tempdir().unwrap();
    let r = dir.path();
    // SegDiff: A 8/10 and 6/10, B 10/10 and 9/10. RAND: A seed 0 only, 5/10; no B.
    write_segdiff_and_rand(r);
    write_eval(r, B, "SegDiff", 0, 50, 1, 9, 10, &[], 25);
    // The paper's number for one cell is printed beside ours.
    let paper = PaperCell {
        variant: "SegDiff".into(),
        task: B.into(),
        n_demos: 50,
        success: 0.86,
    };
    write_order_with(r, &[A, B], &["SegDiff", "RAND"], vec![paper]);
    // An eval_info.json that no sweep wrote (`segbench eval --out`) is skipped, not counted.
    write_result(&r.join("loose").join(EVAL_INFO), &eval_info(A, 1, 2, None)).unwrap();

    let (table, res) = write_tables(r).unwrap();
    assert_eq!(res.records.len(), 5);
    assert_eq!(res.skipped.len(), 1, "{:?}", res.skipped);
    assert_eq!(table.tasks, [A, B]);
    assert_eq!(table.rows.len(), 2);

    let sd = &table.rows[0];
    assert_eq!(sd.label, "SegDiff");
    let a = sd.cells[0].as_ref().unwrap();
    assert!(close(a.mean, 0.70) && close(a.std, 0.141_421), "{a:?}");
    assert_eq!((a.successes, a.episodes), (14, 20));
    assert!(
        close(a.ci.0, 0.481_027) && close(a.ci.1, 0.854_523),
        "{a:?}"
    );
    let b = sd.cells[1].as_ref().unwrap();
    assert!(close(b.mean, 0.95) && close(b.std, 0.070_711), "{b:?}");
    assert!(
        close(b.ci.0, 0.763_869) && close(b.ci.1, 0.991_119),
        "{b:?}"
    );
    let avg = sd.avg.as_ref().unwrap();
    // Task means 0.70, 0.95; per-seed task averages 0.90 and 0.75.
    assert!(
        close(avg.mean, 0.825) && close(avg.std, 0.106_066),
        "{avg:?}"
    );
    assert_eq!(avg.seeds, [0, 1]);
    assert!(avg.complete);
    // Bootstrap of two task means: resampled means are 0.70, 0.825 or 0.95 (p = 1/4, 1/2,
    // 1/4), so the 2.5% and 97.5% quantiles are the extremes.
    assert_eq!(avg.ci, (0.70, 0.95));

    let rd = &table.rows[1];
    assert_eq!(rd.label, "RAND");
    assert!(rd.cells[1].is_none());
    let a = rd.cells[0].as_ref().unwrap();
    assert!(close(a.mean, 0.5) && a.std == 0.0 && a.per_seed.len() == 1);
    assert!(
        close(a.ci.0, 0.236_593) && close(a.ci.1, 0.763_407),
        "{a:?}"
    );
    let avg = rd.avg.as_ref().unwrap();
    assert!(!avg.complete && avg.n_tasks == 1);
    // One task: its Wilson interval.
    assert_eq!(avg.ci, a.ci);

    let md = std::fs::read_to_string(r.join("table.md")).unwrap();
    assert!(
        md.starts_with("| Method | reach_target | lift_cube | Avg |\n"),
        "{md}"
    );
    assert!(
        md.contains(
            "| SegDiff | 70.0 ± 14.1 [48, 85] | 95.0 ± 7.1 [76, 99] (paper 86.0) | 82.5 ± 10.6 [70, 95] |"
        ),
        "{md}"
    );
    assert!(
        md.contains("| RAND | 50.0 [24, 76] | — | 50.0 [24, 76]* |"),
        "{md}"
    );
    assert!(
        md.contains("* averages only the tasks with results"),
        "{md}"
    );
    assert!(md.contains("(paper x): the paper's success rate"), "{md}");
    let wide = std::fs::read_to_string(r.join("table.csv")).unwrap();
    assert_eq!(
        wide,
        format!("method,{A},{B},Avg\nSegDiff,0.7000,0.9500,0.8250\nRAND,0.5000,,0.5000\n")
    );
    let long = std::fs::read_to_string(r.join("cells.csv")).unwrap();
    assert!(
        long.contains(&format!(
            "SegDiff,SegDiff,50,{A},2,0 1,20,14,0.700000,0.141421,0.481027,0.854523,0.8000 0.6000"
        )),
        "{long}"
    );
    assert!(
        long.contains("SegDiff,SegDiff,50,Avg,2,0 1,,,0.825000,0.106066,0.700000,0.950000,"),
        "{long}"
    );
}

#[test]
fn demo_counts_split_rows_and_feed_curves() {
    let dir = tempfile::tempdir().unwrap();
    let r = dir.path();
    let none: &[(&str, &str)] = &[];
    for (n, k) in [(10usize, 2usize), (30, 6), (100, 9)] {
        write_eval(r, A, "SegDiff", 0, n, 0, k, 10, none, 25);
    }
    let res = load_results(r).unwrap();
    let t = build_table(&res.records, &res.tasks, &res.variants);
    let labels: Vec<&str> = t.rows.iter().map(|r| r.label.as_str()).collect();
    assert_eq!(
        labels,
        [
            "SegDiff (10 demos)",
            "SegDiff (30 demos)",
            "SegDiff (100 demos)"
        ]
    );
    let c = curves(&res.records, "n_demos", &res.tasks);
    assert_eq!(c.len(), 1);
    let xs: Vec<(f64, f64)> = c[0].points.iter().map(|p| (p.x, p.avg.0)).collect();
    assert_eq!(xs.len(), 3);
    for (p, w) in xs.iter().zip([(10.0, 0.2), (30.0, 0.6), (100.0, 0.9)]) {
        assert!(p.0 == w.0 && close(p.1, w.1), "{xs:?}");
    }
}

/// The speed table from hand-set telemetry counters and demo speeds: the policy's mean per
/// phase pools every episode's sums, the demos' profile is read once per dataset, and
/// branch shares divide by all control steps.
#[test]
fn speed_table_pools_phase_speeds_branches_and_demo_profiles() {
    let dir = tempfile::tempdir().unwrap();
    let r = dir.path();
    write_order_with(r, &[B], &["SegDiff"], vec![]);
    for seed in [0u64, 1] {
        write_eval(r, B, "SegDiff", 0, 50, seed, 1, 2, &[], 25);
        let path = r
            .join(B)
            .join("SegDiff")
            .join("demos50")
            .join(format!("seed{seed}"))
            .join(EVAL_INFO);
        let mut info: EvalInfo =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        // Seed 0: 2 mm per step in q1 over 4 reports per episode; seed 1: 5 mm over 2.
        // Discards: 2 per 10-step episode.
        let (sum, n) = if seed == 0 { (0.008, 4.0) } else { (0.01, 2.0) };
        for ep in &mut info.per_episode {
            ep.counters = [
                ("sum.speed_phase0".to_string(), sum),
                ("n.speed_phase0".to_string(), n),
                ("branch.discard".to_string(), 2.0),
            ]
            .into();
        }
        write_result(&path, &info).unwrap();
        // The dataset's demos (both seeds train on it): 2.5 mm per step in q1 over 40 steps.
        // Seed 1's file disagrees and must not be read: one profile per dataset.
        let (mean, steps) = if seed == 0 { (0.0025, 40) } else { (0.009, 1) };
        let train = r.join("train").join(format!("{B}{seed}"));
        std::fs::create_dir_all(&train).unwrap();
        let ti = serde_json::json!({
            "policy": "segdiff", "task": B, "demos": "d", "dataset_format": "segbench",
            "import": null, "num_demos": 50, "dataset_sha256": "0", "seed": seed,
            "profile": "quick", "config": {}, "train_s": 1.0, "weights": "w",
            "summary": {"demo_speed": {"mean_m_per_step": [mean, 0.0, 0.0, 0.0],
                                        "steps": [steps, 0, 0, 0]}},
        });
        std::fs::write(train.join("train_info.json"), ti.to_string()).unwrap();
    }
    let res = load_results(r).unwrap();
    let t = build_table(&res.records, &res.tasks, &res.variants);
    let md = speed_markdown(r, &t, &res).unwrap();
    let row = md.lines().find(|l| l.starts_with("| SegDiff")).unwrap();
    let cells: Vec<&str> = row.split('|').map(str::trim).collect();
    // Policy q1: (2 x 0.008 + 2 x 0.01) / (2 x 4 + 2 x 2) = 3 mm; demos: 2.5 mm, read
    // once for the row's one dataset; ratio 1.2. Later quarters report nothing.
    assert_eq!(cells[3], "3.0 / 2.5 (1.20x)", "{md}");
    assert_eq!(cells[4], "-", "{md}");
    // Discard share: 8 of 40 steps; no other branch counted; 10 steps per episode (the
    // hand-written profiles give no demo length).
    assert_eq!(
        cells[7..13],
        ["0.0", "0.0", "0.0", "20.0", "0.0", "10"],
        "{md}"
    );
}

#[test]
fn curves_take_x_from_overrides_or_resolved_config() {
    let dir = tempfile::tempdir().unwrap();
    let r = dir.path();
    let none: &[(&str, &str)] = &[];
    let rand = &[("mode", "rand")];
    // The paper's rows: SegDiff (eta 0.25 by default), eta = 0 / 1, RAND (L 25 by
    // default), L = 10 w/o DTE, and a row identical to RAND under another label.
    for seed in [0, 1] {
        for (task, base) in [(A, 0usize), (B, 2)] {
            write_eval(r, task, "SegDiff", 0, 50, seed, 8 + base / 2, 10, none, 25);
            write_eval(r, task, "eta=0", 1, 50, seed, 4, 10, &[("eta", "0")], 25);
            write_eval(r, task, "eta=1", 2, 50, seed, 6, 10, &[("eta", "1")], 25);
            write_eval(r, task, "RAND", 3, 50, seed, 7, 10, rand, 25);
            write_eval(r, task, "L=25 again", 4, 50, seed, 7, 10, rand, 25);
            write_eval(r, task, "L=10", 5, 50, seed, 3, 10, rand, 10);
        }
    }
    let res = load_results(r).unwrap();
    let eta = curves(&res.records, "eta", &res.tasks);
    assert_eq!(eta.len(), 1, "{eta:?}");
    let pts: Vec<(f64, f64)> = eta[0].points.iter().map(|p| (p.x, p.avg.0)).collect();
    // SegDiff: A 8/10, B 9/10 -> 0.85 at eta 0.25.
    let want = [(0.0, 0.4), (0.25, 0.85), (1.0, 0.6)];
    assert_eq!(pts.len(), 3);
    for (p, w) in pts.iter().zip(want) {
        assert!(p.0 == w.0 && close(p.1, w.1), "{pts:?}");
    }
    let l = curves(&res.records, "interp_len", &res.tasks);
    // Series "mode=rand" (L 10 and 25); the SegDiff / eta rows have one L only.
    assert_eq!(l.len(), 1, "{l:?}");
    assert_eq!(l[0].label, "segdiff");
    let pts: Vec<(f64, usize)> = l[0].points.iter().map(|p| (p.x, p.tasks.len())).collect();
    assert_eq!(pts, [(10.0, 2), (25.0, 2)]);
    // RAND and its duplicate count once: the interval is that of 2 seeds x 10 episodes.
    let p25 = &l[0].points[1];
    let (m, lo, hi) = p25.tasks[A];
    assert!(
        close(m, 0.7) && close(lo, 0.481_027) && close(hi, 0.854_523),
        "{p25:?}"
    );

    let report = plot_sweep(r, &default_curves(), None).unwrap();
    let names: Vec<String> = report
        .written
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["ablation_L.png", "ablation_eta.png"]);
    // No recon CSVs here, no train_steps or demo series.
    assert_eq!(report.skipped.len(), 3, "{:?}", report.skipped);
    for p in &report.written {
        let bytes = std::fs::read(p).unwrap();
        assert!(bytes.starts_with(b"\x89PNG") && bytes.len() > 1000);
    }
}

#[test]
fn a_missing_or_renamed_field_names_file_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let r = dir.path();
    write_eval(r, A, "SegDiff", 0, 50, 0, 8, 10, &[], 25);
    let info = r.join(A).join("SegDiff/demos50/seed0").join(EVAL_INFO);
    let good = std::fs::read_to_string(&info).unwrap();
    for (from, to, field) in [
        ("\"success_rate\"", "\"rate\"", "success_rate"),
        ("\"variant_index\"", "\"variant_idx\"", "variant_index"),
    ] {
        std::fs::write(&info, good.replacen(from, to, 1)).unwrap();
        let e = write_tables(r).unwrap_err().to_string();
        assert!(
            e.contains(&info.display().to_string()) && e.contains(&format!("`{field}`")),
            "{e}"
        );
    }
    // A job directory without its resolved_config.json is an error too, naming the file.
    std::fs::write(&info, &good).unwrap();
    let resolved = info.with_file_name(RESOLVED_CONFIG);
    std::fs::remove_file(&resolved).unwrap();
    let e = write_tables(r).unwrap_err().to_string();
    assert!(e.contains(&resolved.display().to_string()), "{e}");
}

#[test]
fn paired_rows_count_hand_checked_discordant_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let r = dir.path();
    // Episode i succeeds when i < successes: SegDiff solves 8 of A seed 0, RAND the first 5
    // of them, so 3 discordant pairs, all SegDiff's. B and seed 1 have no RAND partner.
    write_segdiff_and_rand(r);
    write_order_with(r, &[A, B], &["SegDiff", "RAND"], vec![]);
    let res = load_results(r).unwrap();
    let rows = sweep_pairs(r, &res, "SegDiff", "RAND").unwrap();
    let tasks: Vec<&str> = rows.iter().map(|(t, _)| t.as_str()).collect();
    assert_eq!(tasks, [A, "pooled"]);
    let want = PairedCount {
        episodes: 10,
        a_successes: 8,
        b_successes: 5,
        a_only: 3,
        b_only: 0,
        unpaired: 0,
    };
    assert_eq!(rows[0].1, want);
    assert_eq!(rows[1].1, want);
    // 3 of 3 discordant pairs one way: 2 * (1/2)^3.
    assert!((want.p_value() - 0.25).abs() < 1e-12);
    let md = write_paired(r, &res, &[("SegDiff".into(), "RAND".into())]).unwrap();
    assert!(
        md.contains("| reach_target | 10 | 80.0% | 50.0% | 3 | 0 | 0.25 |"),
        "{md}"
    );
    assert_eq!(std::fs::read_to_string(r.join(PAIRED_FILE)).unwrap(), md);
    // A row the sweep does not have names the rows it does.
    let e = sweep_pairs(r, &res, "SegDiff", "INV")
        .unwrap_err()
        .to_string();
    assert!(e.contains("INV") && e.contains("SegDiff, RAND"), "{e}");
}

#[test]
fn a_bad_paired_row_is_refused_before_any_table_file_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let r = dir.path();
    write_segdiff_and_rand(r);
    write_order_with(r, &[A, B], &["SegDiff", "RAND"], vec![]);
    let e = segbench::cmd::table::run(r, false, false, &["SegDiff,INV".to_string()], None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("INV") && e.contains("SegDiff, RAND"), "{e}");
    for f in ["table.md", "table.csv", "cells.csv", PAIRED_FILE] {
        assert!(!r.join(f).exists(), "{f} was written before the check");
    }
    // The same call with known rows writes all four.
    segbench::cmd::table::run(r, false, false, &["SegDiff,RAND".to_string()], None).unwrap();
    for f in ["table.md", "table.csv", "cells.csv", PAIRED_FILE] {
        assert!(r.join(f).exists(), "{f} missing");
    }
}

#[test]
fn paper_numbers_come_from_the_named_sweep_file_over_the_plans() {
    let dir = tempfile::tempdir().unwrap();
    let r = dir.path();
    write_segdiff_and_rand(r);
    // The plan (the last sweep run into r) gives SegDiff on A 70%.
    let plan_paper = vec![PaperCell {
        variant: "SegDiff".into(),
        task: A.into(),
        n_demos: 50,
        success: 0.7,
    }];
    write_order_with(r, &[A, B], &["SegDiff", "RAND"], plan_paper);
    let sweep = r.join("full.toml");
    std::fs::write(
        &sweep,
        r#"
name = "full"
tasks = ["reach_target", "lift_cube"]
demos = [50]
seeds = [0, 1]

[[variant]]
label = "SegDiff"

[[variant]]
label = "RAND"
eval_sets = { mode = "rand" }

[paper.SegDiff]
lift_cube = { 50 = 0.55 }

[paper.RAND]
reach_target = { 50 = 0.25 }
"#,
    )
    .unwrap();
    segbench::cmd::table::run(r, false, false, &[], None).unwrap();
    let md = std::fs::read_to_string(r.join("table.md")).unwrap();
    assert!(
        md.contains("(paper 70.0)") && !md.contains("(paper 55.0)"),
        "{md}"
    );
    segbench::cmd::table::run(r, false, false, &[], Some(&sweep)).unwrap();
    let md = std::fs::read_to_string(r.join("table.md")).unwrap();
    assert!(
        md.contains("(paper 55.0)") && md.contains("(paper 25.0)") && !md.contains("(paper 70.0)"),
        "{md}"
    );
    // A bad sweep file is refused before any table file changes.
    std::fs::write(r.join("bad.toml"), "name = \"x\"\nbogus = 1\n").unwrap();
    let e = segbench::cmd::table::run(r, false, false, &[], Some(&r.join("bad.toml")))
        .unwrap_err()
        .to_string();
    assert!(e.contains("bogus"), "{e}");
    assert_eq!(std::fs::read_to_string(r.join("table.md")).unwrap(), md);
}

#[test]
fn the_cli_pairs_two_eval_files_and_refuses_a_task_mismatch() {
    use crate::common::{segbench, text};
    let dir = tempfile::tempdir().unwrap();
    let (a, b, c) = (
        dir.path().join("a.json"),
        dir.path().join("b"),
        dir.path().join("c.json"),
    );
    write_result(&a, &eval_info(A, 9, 12, None)).unwrap();
    write_result(&b.join(EVAL_INFO), &eval_info(A, 2, 12, None)).unwrap();
    write_result(&c, &eval_info(B, 2, 12, None)).unwrap();
    // A directory stands for its eval_info.json; 7 discordant pairs one way: 2 / 128.
    let o = segbench(&["paired", a.to_str().unwrap(), b.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("| reach_target | 12 | 75.0% | 16.7% | 7 | 0 | 0.0156 |"),
        "{out}"
    );
    let o = segbench(&["paired", a.to_str().unwrap(), c.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("lift_cube-v0") && text(&o).contains("reach_target-v0"),
        "{}",
        text(&o)
    );
}
