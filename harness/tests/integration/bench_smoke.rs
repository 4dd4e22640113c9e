//! Structure and behaviour of `segbench bench policies`, never its timings: one tiny real run
//! (quick networks, two demos, one or two timed steps per row) must produce every row, really
//! invert on the DTE path, and hand the PyTorch reference the networks it trained; ratios and
//! flags must follow from a given PyTorch result file.

use std::sync::OnceLock;

use segbench::bench::policies::{bench_policies, variants, PolicyBench, PolicyBenchConfig};
use segbench::bench::reference::{compare, torch_spec, TorchResults};
use segbench::bench::report::{render_markdown, BenchReport, MachineInfo, TorchStatus};
use segbench::bench::targets::{targets, PEAK_SHARE_TARGET};

fn tiny() -> PolicyBenchConfig {
    PolicyBenchConfig {
        demos: 2,
        sizes: vec!["quick".into()],
        batches: vec![1, 2],
        warmup: 1,
        min_iters: 1,
        max_iters: 20,
        budget_s: 0.0,
        train_warmup: 1,
        train_steps: 2,
        eval_episodes: 2,
        ..PolicyBenchConfig::default()
    }
}

/// `<policy>/quick` for every registered policy, in registry order.
fn registered_cases() -> Vec<String> {
    segbench_policies::registry::policy_names()
        .iter()
        .map(|p| format!("{p}/quick"))
        .collect()
}

/// The tiny run, shared by the tests of this file.
fn bench() -> &'static PolicyBench {
    static RUN: OnceLock<PolicyBench> = OnceLock::new();
    RUN.get_or_init(|| {
        let mut seen = Vec::new();
        let b = bench_policies(&tiny(), &mut |_| {}, &mut |c| {
            seen.push(c.id.clone());
            Ok(())
        })
        .expect("tiny policy bench");
        // Each case is handed over once, in order, as soon as it is measured: every
        // registered policy, with no bench edits for a new one.
        assert_eq!(seen, registered_cases());
        b
    })
}

#[test]
fn every_policy_variant_and_batch_has_a_row() {
    let b = bench();
    let ids: Vec<String> = b.cases.iter().map(|c| c.id.clone()).collect();
    assert_eq!(ids, registered_cases());
    for case in &b.cases {
        let vs = variants(&case.policy, &case.size).unwrap();
        let got: Vec<(String, usize)> = case
            .inference
            .iter()
            .map(|r| (r.variant.clone(), r.batch))
            .collect();
        let want: Vec<(String, usize)> = vs
            .iter()
            .flat_map(|v| [(v.name.clone(), 1), (v.name.clone(), 2)])
            .collect();
        assert_eq!(got, want, "{}", case.id);
        assert!(case.params > 0);
        assert_eq!(case.train.step.n, 2, "{}: timed training steps", case.id);
        assert!(case.train.batch >= 1);
        // Trainers that shuffle samples cap the batch at their count; CoA draws segments
        // with replacement and keeps its profile's batch.
        if case.policy == "coa" {
            let quick = segbench_policies::coa::CoaConfig::quick().batch_size;
            assert_eq!(case.train.batch, quick, "{}", case.id);
        } else {
            assert!(case.train.batch <= case.train.train_samples, "{}", case.id);
        }
        assert!(case.train.samples_per_s > 0.0);
        // The batched-evaluation row: both ways ran, and every episode matched.
        let e = case
            .batched_eval
            .as_ref()
            .expect("quick size has the eval row");
        assert_eq!((e.episodes, e.n_envs), (2, 2), "{}", case.id);
        assert!(
            e.identical,
            "{}: lockstep and one-at-a-time episodes differ",
            case.id
        );
        assert!(e.batched_s > 0.0 && e.single_s > 0.0 && e.mean_steps >= 1.0);
        // The arithmetic of the one-at-a-time run was counted (the policy runs on the
        // measuring thread), and the bound is its time over that arithmetic at the peak.
        let g = e.single_gflop.expect("arithmetic counted");
        assert!(g > 0.0, "{}: no network products counted", case.id);
        let bound = e.speedup_bound(100.0).unwrap();
        assert!(
            (bound - e.single_s * 100.0 / g).abs() <= 1e-9 * bound,
            "{}",
            case.id
        );
        assert_eq!(e.speedup_bound(0.0), None);
        // Each run's seconds are split between the policy, the environments and the rest,
        // and the parts fit in the run's wall time; the bound with the environments' seconds
        // is the tighter one.
        for (split, wall) in [(e.batched_split, e.batched_s), (e.single_split, e.single_s)] {
            let split = split.expect("the run's time split");
            assert!(
                split.policy_s > 0.0 && split.env_s > 0.0,
                "{}: {split:?}",
                case.id
            );
            assert!(
                split.policy_s + split.env_s <= wall,
                "{}: {split:?} of {wall}",
                case.id
            );
        }
        let with_envs = e.speedup_bound_with_envs(100.0).unwrap();
        let env_s = e.batched_split.unwrap().env_s;
        assert!(
            (with_envs - e.single_s / (g / 100.0 + env_s)).abs() <= 1e-9 * with_envs,
            "{}",
            case.id
        );
        assert!(with_envs < bound, "{}", case.id);
        for r in &case.inference {
            let p = r
                .prediction
                .as_ref()
                .unwrap_or_else(|| panic!("{} {} b{}: no prediction", case.id, r.variant, r.batch));
            assert!(p.n >= 1 && r.control_step.n >= p.n);
            assert!(r.control_step.p50_ms <= r.control_step.p95_ms);
            assert!(r.network_ms.is_some(), "{} {}", case.id, r.variant);
            // Every prediction runs the network, so its products were counted.
            let gflop = r
                .gflop_per_step
                .expect("full-batch predictions have a FLOP count");
            assert!(
                gflop > 0.0 && r.gflops.unwrap() > 0.0,
                "{} {}",
                case.id,
                r.variant
            );
        }
    }
    assert!(b.sgemm_peak_gflops.unwrap() > 0.0);
    let names: Vec<&str> = b.cases[0]
        .inference
        .iter()
        .map(|r| r.variant.as_str())
        .collect();
    assert_eq!(
        names,
        [
            "dte_is10_ss50",
            "dte_is10_ss50",
            "dte_is10_ss10",
            "dte_is10_ss10"
        ]
    );
}

#[test]
fn dte_rows_really_invert_and_split_like_the_paper() {
    for r in &bench().cases[0].inference {
        let inv = r.inverted_fraction.expect("SegDiff rows report inversion");
        // Every step after the warm-up has a buffer (segments never end in the bench).
        assert!(inv > 0.9, "{} b{}: {inv}", r.variant, r.batch);
        let s = r.split.as_ref().expect("SegDiff rows have the split");
        assert!(s.inversion_ms > 0.0 && s.sampling_ms > 0.0 && s.interp_ms >= 0.0);
        assert!(s.total_ms >= s.inversion_ms + s.sampling_ms);
    }
    for case in &bench().cases[1..] {
        for r in &case.inference {
            assert!(r.inverted_fraction.is_none() && r.split.is_none());
        }
    }
    // DP without temporal ensembling predicts once every Ta steps, so most timed steps
    // are not predictions; with it, every step is.
    let dp = &bench().cases[1];
    let wo = dp.inference.iter().find(|r| r.variant == "wo_te").unwrap();
    let w = dp.inference.iter().find(|r| r.variant == "w_te").unwrap();
    assert!(wo.control_step.n > wo.prediction.as_ref().unwrap().n);
    assert_eq!(w.control_step.n, w.prediction.as_ref().unwrap().n);
}

#[test]
fn the_reference_gets_the_trained_networks() {
    let b = bench();
    let spec = torch_spec(&b.config, &b.cases.iter().collect::<Vec<_>>());
    assert_eq!(spec["threads"], 1);
    assert_eq!(spec["batches"], serde_json::json!([1, 2]));
    let cases = spec["cases"].as_array().unwrap();
    // Every policy with a PyTorch reference (not BC), in registry order.
    let referenced: Vec<_> = b.cases.iter().filter(|c| c.torch_spec.is_some()).collect();
    let ids: Vec<&str> = referenced.iter().map(|c| c.id.as_str()).collect();
    assert_eq!(ids, ["segdiff/quick", "dp/quick", "act/quick", "coa/quick"]);
    assert_eq!(cases.len(), 4);
    for (s, c) in cases.iter().zip(referenced) {
        assert_eq!(s["id"], c.id.as_str());
        assert_eq!(s["param_count"], c.params);
        assert_eq!(s["train_batch"], c.train.batch);
        assert!(s["optim"]["lr"].as_f64().unwrap() > 0.0);
    }
    let keys = |i: usize| -> Vec<String> {
        cases[i]["workloads"]
            .as_array()
            .unwrap()
            .iter()
            .map(|w| w["key"].as_str().unwrap().to_string())
            .collect()
    };
    assert_eq!(keys(0), ["segdiff_dte_is10_ss50", "segdiff_dte_is10_ss10"]);
    // DP's two variants run the same prediction: one workload.
    assert_eq!(keys(1), ["dp_ss10"]);
    assert_eq!(keys(2), ["act"]);
    // CoA's dynamic-stop default has no workload; its full-chain variant has one.
    assert_eq!(keys(3), ["coa_chain"]);
    assert_eq!(cases[3]["net"]["mtp_heads"], 2);
    assert!(cases[3]["tokens"]["chain_len"].as_u64().unwrap() >= 2);
    assert_eq!(cases[0]["net"]["kind"], "transformer");
    assert_eq!(
        cases[0]["shape"]["horizon"],
        segbench_policies::segdiff::SegDiffConfig::quick().interp_len
    );
    assert!(cases[2]["tokens"]["obs_tokens"].as_array().unwrap().len() >= 2);
}

/// PyTorch results with every prediction taking `latency_ms` (CPU half of it) and training
/// at `samples_per_s`, for every (workload, batch) the run has.
fn torch_json(b: &PolicyBench, latency_ms: f64, samples_per_s: f64) -> serde_json::Value {
    let stats = |ms: f64| serde_json::json!({"n": 3, "mean_ms": ms, "p50_ms": ms, "p95_ms": ms, "cpu_mean_ms": ms / 2.0});
    let cases: Vec<serde_json::Value> = b
        .cases
        .iter()
        .filter(|c| c.torch_spec.is_some())
        .map(|c| {
            let mut inference = Vec::new();
            for r in c.inference.iter().filter(|r| r.workload.is_some()) {
                let row = serde_json::json!({
                    "workload": r.workload, "batch": r.batch, "stats": stats(latency_ms),
                });
                if !inference.contains(&row) {
                    inference.push(row);
                }
            }
            let step_ms = 1e3 * c.train.batch as f64 / samples_per_s;
            serde_json::json!({
                "id": c.id, "param_count": c.params,
                "train": {"batch": c.train.batch, "samples_per_s": samples_per_s,
                          "step": stats(step_ms)},
                "inference": inference,
            })
        })
        .collect();
    serde_json::json!({"torch_version": "2.x", "threads": 1, "python": "3.11",
                       "notes": [], "cases": cases})
}

fn parse(v: &serde_json::Value) -> TorchResults {
    TorchResults::from_json(&v.to_string(), "test.json").unwrap()
}

#[test]
fn ratios_come_from_the_given_results() {
    let b = bench();
    // Absurd PyTorch numbers, so which targets are met does not depend on this machine:
    // a 1e9 ms prediction (every latency target met) and 1e12 samples/s (every training
    // target missed).
    let (lat, sps) = (1e9, 1e12);
    let c = compare(b, &parse(&torch_json(b, lat, sps)));
    assert!(c.warnings.is_empty(), "{:?}", c.warnings);
    // SegDiff, DP, ACT and CoA have a PyTorch reference; policies without one (BC) get no
    // ratios, nor do variants without a workload (CoA's dynamic-length default).
    assert_eq!(c.cases.len(), 4);
    for k in &c.cases {
        assert!(k.params_match);
        let case = b.cases.iter().find(|x| x.id == k.id).unwrap();
        let t = k.train.as_ref().unwrap();
        assert!((t.ratio - case.train.samples_per_s / sps).abs() < 1e-12 * t.ratio.max(1e-30));
        let torch_cpu_per_sample =
            (1e3 * case.train.batch as f64 / sps) / 2.0 / case.train.batch as f64;
        let ours = case.train.step.cpu_mean_ms / case.train.batch as f64;
        assert!((t.cpu_ratio - torch_cpu_per_sample / ours).abs() <= 1e-9 * t.cpu_ratio.abs());
        let referenced: Vec<_> = case
            .inference
            .iter()
            .filter(|r| r.workload.is_some())
            .collect();
        assert_eq!(k.inference.len(), referenced.len());
        for (i, r) in k.inference.iter().zip(referenced) {
            let p = r.prediction.as_ref().unwrap();
            assert_eq!((i.variant.as_str(), i.batch), (r.variant.as_str(), r.batch));
            assert!((i.ratio - p.mean_ms / lat).abs() <= 1e-9 * i.ratio);
            assert!((i.cpu_ratio - p.cpu_mean_ms / (lat / 2.0)).abs() <= 1e-9 * i.cpu_ratio.abs());
        }
    }
    let t = targets(b, Some(&c));
    let batched: Vec<_> = b
        .cases
        .iter()
        .filter_map(|k| k.batched_eval.as_ref().map(|e| (k, e)))
        .collect();
    assert!(!batched.is_empty());
    // The latency target names ACT and DP at paper size only: none at quick size.
    assert_eq!(
        t.len(),
        4 + batched.len(),
        "4 training checks + one batched-evaluation check per policy"
    );
    let (ratios, evals) = t.split_at(4);
    let missed: Vec<&str> = ratios
        .iter()
        .filter(|t| !t.met)
        .map(|t| t.what.as_str())
        .collect();
    assert_eq!(missed.len(), 4, "{missed:?}");
    assert!(missed.iter().all(|m| m.contains("training")), "{missed:?}");
    // Quick size: the training target is 1.5x.
    assert!(ratios[0].target == ">= 1.5", "{:?}", ratios[0]);
    for (check, (k, e)) in evals.iter().zip(&batched) {
        assert!(check.what.starts_with(&k.id), "{check:?}");
        assert_eq!(check.value, e.speedup);
        assert_eq!(check.met, e.speedup >= 5.0);
    }
    // No PyTorch: the checks that need none remain, and no run here has paper-size rows.
    assert_eq!(targets(b, None).len(), batched.len());
    // ACT and DP relabelled to paper size: their batch-1 rows with a reference are checked
    // against 0.6x (met: the reference's 1e9 ms), SegDiff's and CoA's are not.
    let mut paper = b.clone();
    for k in paper.cases.iter_mut() {
        k.size = "paper".into();
    }
    let latency: Vec<_> = targets(&paper, Some(&c))
        .into_iter()
        .filter(|t| t.what.contains("latency"))
        .collect();
    let expected: usize = c
        .cases
        .iter()
        .filter(|k| k.id.starts_with("act/") || k.id.starts_with("dp/"))
        .map(|k| k.inference.iter().filter(|i| i.batch == 1).count())
        .sum();
    assert!(expected > 0);
    assert_eq!(latency.len(), expected, "{latency:?}");
    assert!(latency
        .iter()
        .all(|t| t.target == "<= 0.6" && t.met && !t.what.starts_with("segdiff")));
}

#[test]
fn paper_size_batch_1_rows_are_checked_against_the_runs_sgemm_peak() {
    let mut b = bench().clone();
    let dp = b.cases.iter_mut().find(|k| k.policy == "dp").unwrap();
    dp.size = "paper".into();
    let rates: Vec<f64> = dp
        .inference
        .iter()
        .filter(|r| r.batch == 1)
        .filter_map(|r| r.gflops)
        .collect();
    assert!(!rates.is_empty(), "the DP rows record their GFLOP/s");
    // A peak that puts the first row above the target and the others where they fall.
    let peak = rates[0] / (PEAK_SHARE_TARGET + 0.05);
    b.sgemm_peak_gflops = Some(peak);
    let shares: Vec<_> = targets(&b, None)
        .into_iter()
        .filter(|t| t.what.contains("sgemm peak"))
        .collect();
    assert_eq!(shares.len(), rates.len());
    for (s, r) in shares.iter().zip(&rates) {
        assert!(s.what.starts_with("dp/quick"), "{s:?}");
        assert!((s.value - r / peak).abs() < 1e-12);
        assert_eq!(s.met, r / peak >= PEAK_SHARE_TARGET);
    }
    assert!(shares[0].met);
    // ACT / SegDiff stay at quick size here: no checks for them, nor for CoA ever.
    b.sgemm_peak_gflops = None;
    assert!(targets(&b, None)
        .iter()
        .all(|t| !t.what.contains("sgemm peak")));
}

#[test]
fn mismatches_and_gaps_are_flagged() {
    let b = bench();
    let mut v = torch_json(b, 1e9, 1e12);
    v["cases"][1]["param_count"] = serde_json::json!(b.cases[1].params + 1);
    v["cases"][2]["inference"] = serde_json::json!([]);
    v["threads"] = serde_json::json!(2);
    let c = compare(b, &parse(&v));
    let dp = c.cases.iter().find(|k| k.id == "dp/quick").unwrap();
    assert!(!dp.params_match);
    let all = c.warnings.join("\n");
    assert!(
        all.contains("parameter count mismatch for dp/quick"),
        "{all}"
    );
    assert!(all.contains("no act at batch 1 for act/quick"), "{all}");
    assert!(all.contains("2 threads"), "{all}");
    assert!(c
        .cases
        .iter()
        .find(|k| k.id == "act/quick")
        .unwrap()
        .inference
        .is_empty());
    let report = BenchReport {
        command: "segbench bench policies".into(),
        machine: MachineInfo::probe(1),
        envs: None,
        env_failures: Vec::new(),
        policies: Some(b.clone()),
        torch: TorchStatus {
            note: "2.x".into(),
            results: None,
            comparison: Some(c),
        },
    };
    let md = render_markdown(&report);
    assert!(md.contains("MISMATCH"), "{md}");
    assert!(md.contains("warning: parameter count mismatch"), "{md}");
    assert!(
        bad_results_are_errors(),
        "a truncated results file must not parse"
    );
}

fn bad_results_are_errors() -> bool {
    let e = TorchResults::from_json("{\"torch_version\": 1", "bad.json").unwrap_err();
    e.to_string().contains("bad.json")
}

#[test]
fn markdown_has_every_row_and_says_when_there_is_no_reference() {
    let b = bench();
    let report = BenchReport {
        command: "segbench bench policies --sizes quick".into(),
        machine: MachineInfo::probe(1),
        envs: None,
        env_failures: Vec::new(),
        policies: Some(b.clone()),
        torch: TorchStatus {
            note: "not run".into(),
            results: None,
            comparison: None,
        },
    };
    let md = render_markdown(&report);
    assert!(md.contains("Generated by `segbench bench policies --sizes quick`"));
    let arithmetic = md
        .split("### Arithmetic per control step")
        .nth(1)
        .expect("the arithmetic table")
        .split("###")
        .next()
        .unwrap();
    let n_rows: usize = b.cases.iter().map(|c| c.inference.len()).sum();
    let table_rows = arithmetic.lines().filter(|l| l.starts_with("| ")).count();
    assert_eq!(
        table_rows,
        n_rows + 1,
        "one row per inference row plus the header"
    );
    assert!(arithmetic.contains("GFLOP/s, 2048 x 2048 f32"));
    // The batched-evaluation rows carry the counted arithmetic and the bound it implies.
    let evals = md
        .split("### Batched evaluation")
        .nth(1)
        .expect("the batched-evaluation table")
        .split("###")
        .next()
        .unwrap();
    assert!(
        evals.contains("| GFLOP | bound | bound w/ envs | policy s | envs s | other s | same |"),
        "{evals}"
    );
    let eval_rows: Vec<&str> = evals
        .lines()
        .filter(|l| l.starts_with("| "))
        .skip(1)
        .collect();
    assert!(!eval_rows.is_empty());
    for row in eval_rows {
        let cells: Vec<&str> = row.split('|').map(str::trim).collect();
        assert!(cells[cells.len() - 7].ends_with('x'), "bound in {row}");
        assert!(
            cells[cells.len() - 6].ends_with('x'),
            "bound w/ envs in {row}"
        );
        assert!(cells[cells.len() - 3].contains(" / "), "split in {row}");
    }
    assert!(md.contains("No PyTorch reference in this run"));
    let section = md
        .split("### Inference latency per control step")
        .nth(1)
        .unwrap()
        .split("###")
        .next()
        .unwrap();
    let rows = section
        .lines()
        .filter(|l| l.starts_with("| segdiff") || l.starts_with("| dp") || l.starts_with("| act"))
        .count();
    assert_eq!(rows, 4 + 4 + 2);
    let split = md.split("### SegDiff control step split").nth(1).unwrap();
    assert_eq!(split.lines().filter(|l| l.starts_with("| DTE")).count(), 4);
    // The JSON form round-trips.
    let j = serde_json::to_string(&report).unwrap();
    let back: BenchReport = serde_json::from_str(&j).unwrap();
    assert_eq!(
        back.policies.as_ref().unwrap().cases.len(),
        segbench_policies::registry::POLICIES.len()
    );
}

#[test]
fn bad_settings_name_the_value() {
    let mut c = tiny();
    c.sizes = vec!["huge".into()];
    let e = c.validate().unwrap_err().to_string();
    assert!(e.contains("huge") && e.contains("quick, paper"), "{e}");
    let mut c = tiny();
    c.train_steps = 60;
    let e = c.validate().unwrap_err().to_string();
    assert!(e.contains("1 + 60") && e.contains("50"), "{e}");
    let mut c = tiny();
    c.batches = vec![0];
    assert!(c.validate().unwrap_err().to_string().contains("[0]"));
}

#[test]
fn a_saved_report_re_renders_to_the_same_markdown_without_measuring() {
    use clap::Parser;
    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: segbench::cmd::bench::BenchArgs,
    }
    let report = BenchReport {
        command: "segbench bench policies --sizes quick".into(),
        machine: MachineInfo::probe(1),
        envs: None,
        env_failures: Vec::new(),
        policies: Some(bench().clone()),
        torch: TorchStatus {
            note: "not run".into(),
            results: None,
            comparison: None,
        },
    };
    let dir = tempfile::tempdir().unwrap();
    let (saved, out) = (dir.path().join("saved"), dir.path().join("out"));
    std::fs::create_dir_all(&saved).unwrap();
    segbench::bench::report::write_report(&saved, &report).unwrap();
    let json = saved.join("bench.json");
    let args = Cli::parse_from([
        "bench".as_ref(),
        "--render".as_ref(),
        json.as_os_str(),
        "--out-dir".as_ref(),
        out.as_os_str(),
    ]);
    segbench::cmd::bench::run(&args.args, 1).unwrap();
    assert_eq!(
        std::fs::read_to_string(out.join("bench.md")).unwrap(),
        render_markdown(&report)
    );
    // Measurement options beside --render are refused before anything is written.
    let bad = Cli::parse_from([
        "bench".as_ref(),
        "policies".as_ref(),
        "--render".as_ref(),
        json.as_os_str(),
        "--out-dir".as_ref(),
        dir.path().join("bad").as_os_str(),
    ]);
    let err = segbench::cmd::bench::run(&bad.args, 1)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("--render") && err.contains("policies"),
        "{err}"
    );
    assert!(!dir.path().join("bad").exists());
}
