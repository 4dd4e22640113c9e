//! End to end on MuJoCo through pyo3 (feature `python`; needs the venv from
//! `bash scripts/setup_python.sh`): collect scripted-expert demos of robosuite Lift, train
//! SegDiff at a small scale through the policy registry, evaluate on held-out seeds
//! (100000 + i) and require a success rate above a floor.
//!
//! Scale: the `quick` profile with 3000 steps and L = 10. Measured with exactly this setup
//! (20 demos, 20 held-out episodes): 35% with training seed 0 and 45% with seed 1 through the
//! release CLI, 25% for seed 0 in this test's own (test-profile) build; 2000 steps
//! gave 20%, and the plain quick profile (1000 steps, L 25) 0 of 20 (its gripper closes above
//! the cube), a model that has not learned the task. [`FLOOR`] sits above that and well below
//! the measurements. Cost: about 11 CPU-seconds to collect, 60 to train and 75 to evaluate,
//! so about 2.5 minutes on an idle core; 9 minutes were measured with 5+ other busy
//! processes sharing the 2 cores.
//!
//! Run: `cargo test --release -p segbench-tests --features python --test e2e -- robosuite_lift`.

#![cfg(feature = "python")]

use segbench::cmd::collect::collect;
use segbench::cmd::eval::{eval, EvalJob};
use segbench::cmd::train::{train, TrainJob};
use segbench::rollout::RolloutConfig;

/// Expert demos to train on (demo seeds 0..).
const DEMOS: usize = 20;
/// Evaluation episodes, all in one lockstep batch.
const EPISODES: usize = 20;
/// Training overrides on top of the quick profile.
const SETS: &[(&str, &str)] = &[("train_steps", "3000"), ("interp_len", "10")];
/// Minimum success rate (2 of 20): see the module docs for what was measured. At a true
/// rate of 35% the chance of falling below it is about 0.2%, at 25% about 2.4%.
const FLOOR: f64 = 0.1;

#[test]
fn segdiff_lifts_the_cube_in_robosuite() {
    let dir = tempfile::tempdir().unwrap();
    let demos = dir.path().join("lift.hdf5");
    let report = collect("robosuite_lift", DEMOS, &demos, false).unwrap();
    assert_eq!(report.task, "robosuite_lift-v0");
    assert_eq!(report.kept, DEMOS);

    let out = dir.path().join("model");
    let job = TrainJob {
        policy: "segdiff".into(),
        task: Some("robosuite_lift".into()),
        demos,
        max_demos: None,
        profile: "quick".into(),
        config: None,
        sets: SETS
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect(),
        seed: 0,
        out: out.clone(),
        dump_recon: None,
    };
    let mut losses = Vec::new();
    let info = train(&job, &mut |p| losses.push(p.mean_loss)).unwrap();
    assert_eq!(info.task, "robosuite_lift-v0");
    assert!(
        losses.last().unwrap() < &(0.5 * losses[0]),
        "training loss did not fall: {losses:?}"
    );

    let job = EvalJob {
        checkpoint: out,
        task: None,
        overrides: vec![],
        rollout: RolloutConfig {
            episodes: EPISODES,
            n_envs: EPISODES,
            ..Default::default()
        },
        out: Some(dir.path().join("eval_info.json")),
        demos: None,
    };
    let info = eval(&job, &mut |_| {}).unwrap();
    assert_eq!(info.task, "robosuite_lift-v0");
    let agg = &info.aggregated;
    let rate = agg.success_rate;
    eprintln!(
        "SegDiff on robosuite_lift-v0: success {rate} over {EPISODES} episodes, {:.1} s per \
         episode (lockstep batch of {EPISODES})",
        agg.eval_ep_s
    );
    assert!(
        rate >= FLOOR,
        "SegDiff on robosuite_lift-v0: success {rate} < floor {FLOOR}"
    );
}
