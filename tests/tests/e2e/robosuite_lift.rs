//! End to end on MuJoCo through pyo3 (feature `python`; needs the venv from
//! `bash scripts/setup_python.sh`): collect scripted-expert demos of robosuite Lift, train
//! SegDiff at a small scale through the policy registry, evaluate on held-out seeds
//! (100000 + i) and require a success rate above a floor.
//!
//! Scale: the `robomimic_mid` profile (d 128 transformer, settled arrival) cut to 3000 steps.
//! Measured with exactly this setup (20 demos, 20 held-out episodes, through the release CLI,
//! `configs/sweeps/robosuite_lift_ci.toml`, AMD EPYC 2-vCPU, load 2): 100 / 80 / 90% on
//! training seeds 0 / 1 / 2; at 1500 steps 85 / 75 / 40%, too wide a spread to set a floor
//! on. The test's earlier setup (the `quick` network, 3000 steps, L 10) measured 35 / 45% on
//! seeds 0 / 1 and 25% in a test-profile build, its gripper closing above the cube
//! (results/reference/robomimic_report.md). [`FLOOR`] sits above every measurement of that
//! old setup and well below the new one. Cost on that machine: about 10 CPU-seconds to
//! collect, 345-370 to train and 80-145 to evaluate, about 8 minutes on a busy core.
//! The keypose hold's finger reading changed those numbers (same three models, README
//! deviation 1): 95 / 95 / 100% with a one-step hold, 80 / 85 / 80% reading the normaliser's
//! floored range, 95 / 75 / 95% with the demos' finger range and decisive commands held.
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
/// The training profile and the overrides on top of it.
const PROFILE: &str = "robomimic_mid";
const SETS: &[(&str, &str)] = &[("train_steps", "3000")];
/// Minimum success rate (10 of 20): see the module docs for what was measured. At a true
/// rate of 80% the chance of falling below it is about 0.06%, at 70% about 1.7%; the old setup
/// (25-45%) falls below it with probability 0.59 (at 45%) to 0.99 (at 25%).
const FLOOR: f64 = 0.5;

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
        profile: PROFILE.into(),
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
    // The keypose hold read the fingers between the demos' own extremes, stored at training:
    // open about 0.04 m, closed on the 4.2 cm cube about 0.02 m (measured 0.0396 / 0.0203).
    let fingers = &info.policy_info["finger_reading"];
    assert_eq!(fingers["reading"], "data", "{fingers}");
    let (open, closed) = (
        fingers["open"].as_f64().unwrap(),
        fingers["closed"].as_f64().unwrap(),
    );
    assert!(
        (0.035..=0.041).contains(&open) && (0.015..=0.025).contains(&closed),
        "{fingers}"
    );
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
