//! End to end at CI scale on a two-keypose task: collect 100 expert demos of lift_cube, train
//! the quick SegDiff network for 6000 steps (its profile default is 1000, sized for
//! reach_target), evaluate DTE on 40 held-out seeds (100000 + i) and require >= 80% success
//! (issue #3). The run must go through both segments: the grasp keypose (gripper toggles,
//! executed and held at the segment end) and the lift.
//! Measured on this 2-vCPU machine: 97.5% (seed 0) and 95% (seed 1), about 2 minutes of
//! training.

use segbench::cmd::collect::collect;
use segbench::cmd::eval::{eval, EvalJob};
use segbench::cmd::train::{train, TrainJob};
use segbench::rollout::RolloutConfig;

#[test]
fn quick_segdiff_lifts_the_cube() {
    let dir = tempfile::tempdir().unwrap();
    let demos = dir.path().join("lift.hdf5");
    let report = collect("lift_cube", 100, &demos, false).unwrap();
    assert_eq!(report.kept, 100);

    let out = dir.path().join("model");
    let job = TrainJob {
        policy: "segdiff".into(),
        task: Some("lift_cube".into()),
        demos,
        max_demos: None,
        profile: "quick".into(),
        config: None,
        sets: vec![("train_steps".into(), "6000".into())],
        seed: 0,
        out: out.clone(),
        dump_recon: None,
    };
    train(&job, &mut |_| {}).unwrap();

    let job = EvalJob {
        checkpoint: out,
        task: None,
        overrides: vec![],
        rollout: RolloutConfig {
            episodes: 40,
            n_envs: 20,
            ..Default::default()
        },
        out: Some(dir.path().join("eval_info.json")),
        demos: None,
    };
    let info = eval(&job, &mut |_| {}).unwrap();
    let rate = info.aggregated.success_rate;
    assert!(rate >= 0.8, "SegDiff quick on lift_cube: success {rate}");
    // Every episode started a segment from scratch and executed at least one keypose (the
    // grasp), and the buffer was refined by DTE rather than re-sampled from scratch.
    let counters = &info.aggregated.counters;
    let count = |k: &str| counters.get(k).copied().unwrap_or(0.0);
    assert!(count("branch.no_buffer") >= 40.0, "{counters:?}");
    assert!(count("branch.keypose") >= 40.0, "{counters:?}");
    assert!(
        count("branch.blend_rand") + count("branch.blend_prior") > count("branch.no_buffer"),
        "{counters:?}"
    );
}
