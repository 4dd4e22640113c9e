//! End to end at CI scale for the baselines: collect expert demos of reach_target once, train
//! the quick Diffusion Policy (w/o TE, its profile default), DP+AWE (DP on demos relabelled
//! with AWE waypoints, issue 13), the quick ACT-style policy, plain BC and Chain-of-Action
//! (issue 14) on them, evaluate
//! each on held-out seeds (100000 + i) and require >= 80% success (issue #4). The demos are
//! collected once per test binary; one test per policy, so the harness trains two at a time
//! on CI's two cores (each training is single-threaded).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use segbench::cmd::collect::collect;
use segbench::cmd::eval::{eval, EvalJob};
use segbench::cmd::train::{train, TrainJob};
use segbench::rollout::RolloutConfig;

/// Trains `policy` at `profile` with the `sets` overrides (seed 0) on `demos`, returns the
/// training losses.
fn train_quick(
    policy: &str,
    profile: &str,
    sets: &[(&str, &str)],
    demos: &Path,
    out: &Path,
) -> Vec<f32> {
    let job = TrainJob {
        policy: policy.into(),
        task: Some("reach_target".into()),
        demos: demos.to_path_buf(),
        max_demos: None,
        profile: profile.into(),
        config: None,
        sets: sets
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect(),
        seed: 0,
        out: out.to_path_buf(),
        dump_recon: None,
    };
    let mut losses = Vec::new();
    let info = train(&job, &mut |p| losses.push(p.mean_loss)).unwrap();
    assert_eq!(info.policy, policy, "{info:?}");
    losses
}

/// Success rate of the checkpoint in `model` over 20 held-out episodes.
fn success(model: &Path, json: &Path) -> f64 {
    let job = EvalJob {
        checkpoint: model.to_path_buf(),
        task: None,
        overrides: vec![],
        rollout: RolloutConfig {
            episodes: 20,
            n_envs: 20,
            ..Default::default()
        },
        out: Some(json.to_path_buf()),
        demos: None,
    };
    let info = eval(&job, &mut |_| {}).unwrap();
    assert_eq!(info.aggregated.n_episodes, 20, "{info:?}");
    info.aggregated.success_rate
}

/// The 50 expert demos of reach_target, collected once per test binary and shared by the
/// per-policy tests (which the test harness runs two at a time on CI's two cores). They
/// live in cargo's per-target scratch folder (`CARGO_TARGET_TMPDIR`) under one fixed name:
/// each run collects into a file of its own and renames it over that name (same seeds,
/// same bytes), so runs do not pile up files and a concurrent run never reads half a file.
fn demos() -> &'static Path {
    static DEMOS: OnceLock<PathBuf> = OnceLock::new();
    DEMOS.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR"));
        let fresh = dir.join(format!("baselines_reach-{}.hdf5", std::process::id()));
        let report = collect("reach_target", 50, &fresh, false).unwrap();
        assert_eq!(report.kept, 50);
        assert!(report.seeds.iter().all(|&s| s < 100_000));
        let demos = dir.join("baselines_reach-demos50.hdf5");
        std::fs::rename(&fresh, &demos).unwrap();
        demos
    })
}

/// Trains `policy` at `profile` (with `sets`) on the shared demos, requires the loss to fall
/// and >= 80% held-out success.
fn solves_reach(policy: &str, profile: &str, sets: &[(&str, &str)]) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join(format!("{policy}-{profile}"));
    let losses = train_quick(policy, profile, sets, demos(), &out);
    assert!(
        losses.last().unwrap() < &(0.5 * losses[0]),
        "{policy} {profile}: training loss did not fall: {losses:?}"
    );
    let rate = success(&out, &out.join("eval.json"));
    eprintln!("{policy} {profile} {sets:?} on reach_target: success {rate}");
    assert!(
        rate >= 0.8,
        "{policy} {profile} on reach_target: success {rate} < 0.8"
    );
}

/// Training budgets sized by what the tests must show (CI time, issue 22): reach_target is
/// the easiest task, and these budgets are a fraction of the profiles' defaults with the
/// success measured well above the floor (README "Policies"). DP's quick profile trains
/// 3000 steps; 1000 (SegDiff quick's budget, also the CI regression sweep's DP budget) is
/// enough here.
const DP_STEPS: &[(&str, &str)] = &[("train_steps", "1000")];
/// CoA quick trains 1000 steps at ~0.1 s a step. 600 gave 0.75 (< 0.8) on an AMD EPYC in CI
/// on 2026-12-22 (it passed on the Intel machine it was sized on), so the profile's 1000.
const COA_STEPS: &[(&str, &str)] = &[("train_steps", "1000")];

#[test]
fn quick_dp_solves_reach_target() {
    solves_reach("dp", "quick", DP_STEPS);
}

#[test]
fn quick_dp_awe_solves_reach_target() {
    solves_reach("dp", "quick_awe", DP_STEPS);
}

#[test]
fn quick_act_solves_reach_target() {
    solves_reach("act", "quick", &[]);
}

#[test]
fn quick_bc_solves_reach_target() {
    solves_reach("bc", "quick", &[]);
}

#[test]
fn quick_coa_solves_reach_target() {
    solves_reach("coa", "quick", COA_STEPS);
}
