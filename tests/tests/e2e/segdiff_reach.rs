//! End to end at CI scale: collect expert demos of reach_target, train the quick SegDiff
//! profile, evaluate on held-out seeds (100000 + i) and require >= 90% success; then check
//! that a checkpoint reloads into bit-identical actions for the same seed.

use segbench::checkpoint::Checkpoint;
use segbench::cmd::collect::collect;
use segbench::cmd::eval::{eval, EvalJob};
use segbench::cmd::train::{train, TrainJob};
use segbench::results::weights_path;
use segbench::rollout::RolloutConfig;
use segbench_core::ObsHistory;

#[test]
fn quick_segdiff_solves_reach_target() {
    let dir = tempfile::tempdir().unwrap();
    let demos = dir.path().join("reach.hdf5");
    let report = collect("reach_target", 50, &demos, false).unwrap();
    assert_eq!(report.kept, 50);
    // Demo seeds are 0.. and never overlap evaluation seeds.
    assert!(report.seeds.iter().all(|&s| s < 100_000));

    let out = dir.path().join("model");
    let job = TrainJob {
        policy: "segdiff".into(),
        task: Some("reach_target".into()),
        demos: demos.clone(),
        max_demos: None,
        profile: "quick".into(),
        config: None,
        sets: vec![],
        seed: 0,
        out: out.clone(),
        dump_recon: Some(dir.path().join("recon.csv")),
    };
    let mut losses = Vec::new();
    train(&job, &mut |p| losses.push(p.mean_loss)).unwrap();
    assert!(
        losses.last().unwrap() < &(0.2 * losses[0]),
        "training loss did not fall: {losses:?}"
    );
    // The reconstruction statistics (delta candidates) are ordered and of the paper's order.
    let recon = Checkpoint::open(&out).unwrap().meta.recon.unwrap();
    let (max, p99, p95) = (recon.max, recon.p99, recon.p95);
    assert!(p95 <= p99 && p99 <= max && max < 0.5, "{recon:?}");
    let csv = std::fs::read_to_string(dir.path().join("recon.csv")).unwrap();
    assert!(csv.lines().count() > 100);

    let job = EvalJob {
        checkpoint: out.clone(),
        task: None,
        overrides: vec![],
        rollout: RolloutConfig {
            episodes: 20,
            n_envs: 20,
            ..Default::default()
        },
        out: Some(dir.path().join("eval_info.json")),
        demos: None,
    };
    let info = eval(&job, &mut |_| {}).unwrap();
    let rate = info.aggregated.success_rate;
    assert!(rate >= 0.9, "SegDiff quick on reach_target: success {rate}");
    assert!(info.aggregated.counters["branch.no_buffer"] >= 20.0);

    // Reloading the checkpoint gives bit-identical actions for the same seed.
    let dev = candle_core::Device::Cpu;
    let w = weights_path(&out);
    let mut env = segbench_envs::registry::make("reach_target").unwrap();
    let obs = env.reset(100_007).unwrap();
    let hist = ObsHistory { frames: vec![obs] };
    let run = || {
        let mut p = segbench_policies::registry::load_checkpoint_policy(&w, &[], &dev).unwrap();
        p.reset(1, 100_007).unwrap();
        let a = p.act(std::slice::from_ref(&hist)).unwrap();
        let b = p.act(std::slice::from_ref(&hist)).unwrap();
        (a, b)
    };
    assert_eq!(run(), run());
}

#[test]
fn loading_a_checkpoint_into_the_wrong_policy_fails_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let bogus = dir.path().join("model.safetensors");
    std::fs::write(&bogus, b"not a safetensors file").unwrap();
    let dev = candle_core::Device::Cpu;
    let err = match segbench_policies::registry::load_checkpoint_policy(&bogus, &[], &dev) {
        Ok(_) => panic!("a corrupt checkpoint loaded"),
        Err(e) => e.to_string(),
    };
    assert!(
        err.contains("model.json") || err.contains("sidecar"),
        "{err}"
    );
}
