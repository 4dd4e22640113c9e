//! Tests of the Python bridge (feature `python`; needs the venv from
//! `bash scripts/setup_python.sh`): the robosuite tasks through the public registry
//! (bit-exact determinism of seeded resets and steps, seed sensitivity, robomimic's observation
//! layout, misuse errors, truncation at the horizon, expert success on a few seeds, the
//! perturbed variants) and the generic `python:<module>:<Class>` plug-in path (protocol,
//! Python exceptions as typed errors with the traceback, unknown modules and classes).
//!
//! Run: `cargo test --release -p segbench-envs --features python --test integration --
//! python_envs`. The `#[ignore]`d `expert_success_rates` measures 50 seeds per task (add
//! `--ignored --nocapture`).

use crate::common::{assert_gripper_toggles_only_while_stopped, assert_keyposes_held, bits};
use segbench_core::{Action, Env, EnvError, Observation};
use segbench_envs::{make, Backend, TASKS};

const ROBOSUITE: &[(&str, usize)] = &[
    ("robosuite_lift-v0", 10),
    ("robosuite_can-v0", 14),
    ("robosuite_square-v0", 14),
];

/// The action holding the current hand pose, gripper open.
fn hold(env: &dyn Env, obs: &Observation) -> Action {
    let l = &env.spec().obs_layout;
    let p = obs.get(l, "robot0_eef_pos").unwrap();
    let q = obs.get(l, "robot0_eef_quat").unwrap();
    Action::new([p[0], p[1], p[2]], [q[0], q[1], q[2], q[3]], 0.0)
}

/// A fixed, seed-independent action sequence: drift 2 cm sideways, then close the gripper.
fn scripted(env: &dyn Env, obs: &Observation, t: usize) -> Action {
    let mut a = hold(env, obs);
    a.0[1] += 0.02;
    a.0[7] = if t >= 5 { 1.0 } else { 0.0 };
    a
}

/// Resets with `seed` and runs `n` scripted steps; returns obs and sim-state bits per step.
fn trace(env: &mut dyn Env, seed: u64, n: usize) -> Vec<(Vec<u32>, Vec<u32>)> {
    let mut obs = env.reset(seed).unwrap();
    let mut out = vec![(bits(&obs.state), bits(&env.sim_state()))];
    for t in 0..n {
        let a = scripted(env, &obs, t);
        let s = env.step(&a).unwrap();
        obs = s.obs;
        out.push((bits(&obs.state), bits(&env.sim_state())));
    }
    out
}

struct Episode {
    success: bool,
    steps: usize,
    actions: Vec<Action>,
    keyposes: Vec<Action>,
    /// The object's xy position after reset and after every step.
    objects: Vec<[f32; 2]>,
}

/// The object's xy position in the `object` field: robosuite's object-state starts with the
/// cube position for Lift, and with the pose relative to the hand (7 values) for Can / Square.
fn object_xy(env: &dyn Env, obs: &Observation) -> [f32; 2] {
    let o = obs.get(&env.spec().obs_layout, "object").unwrap();
    let at = if env.spec().id.contains("lift") { 0 } else { 7 };
    [o[at], o[at + 1]]
}

/// Runs the expert from `seed` until the episode ends, or with `to_plan_end` (success does not
/// terminate, as in demo collection) until the expert has executed its whole plan.
fn run_expert_with(env: &mut dyn Env, seed: u64, to_plan_end: bool) -> Episode {
    assert!(env.set_terminate_on_success(!to_plan_end));
    let mut obs = env.reset(seed).unwrap();
    let mut expert = env.expert().expect("task has an expert");
    let mut ep = Episode {
        success: false,
        steps: 0,
        actions: Vec::new(),
        keyposes: Vec::new(),
        objects: vec![object_xy(env, &obs)],
    };
    loop {
        let a = expert.act(&obs).unwrap();
        let s = env.step(&a).unwrap();
        ep.steps += 1;
        ep.actions.push(a);
        ep.objects.push(object_xy(env, &s.obs));
        obs = s.obs;
        assert_eq!(s.reward, if s.success { 1.0 } else { 0.0 });
        if !to_plan_end {
            assert_eq!(s.terminated, s.success, "terminates exactly on success");
        }
        if s.terminated || s.truncated || (to_plan_end && expert.is_done()) {
            ep.success = s.success;
            break;
        }
    }
    ep.keyposes = expert.planned_keyposes();
    assert!(env.set_terminate_on_success(true));
    ep
}

fn run_expert(env: &mut dyn Env, seed: u64) -> Episode {
    run_expert_with(env, seed, false)
}

#[test]
fn robosuite_tasks_are_registered_as_python() {
    for (id, _) in ROBOSUITE {
        let e = TASKS.iter().find(|t| t.id == *id).expect(id);
        assert_eq!(e.backend, Backend::Python);
        assert_eq!(e.max_episode_steps, 400);
    }
}

#[test]
fn layout_is_robomimic_low_dim() {
    for (id, object_len) in ROBOSUITE {
        let mut env = make(id).unwrap();
        assert_eq!(env.spec().id, *id);
        assert_eq!(env.spec().max_steps, 400);
        assert_eq!(env.spec().control_hz, 20.0);
        let l = env.spec().obs_layout.clone();
        let names: Vec<(&str, usize)> = l.fields.iter().map(|f| (f.name.as_str(), f.len)).collect();
        assert_eq!(
            names,
            vec![
                ("robot0_eef_pos", 3),
                ("robot0_eef_quat", 4),
                ("robot0_gripper_qpos", 2),
                ("object", *object_len),
            ],
            "{id}"
        );
        let obs = env.reset(3).unwrap();
        assert_eq!(obs.state.len(), l.dim(), "{id}");
        let q = obs.get(&l, "robot0_eef_quat").unwrap();
        let n: f32 = q.iter().map(|x| x * x).sum();
        assert!((n - 1.0).abs() < 1e-5, "{id}: quaternion norm^2 {n}");
        // robomimic's env metadata, plus the id that recreates the env here.
        let args = env.env_args();
        assert_eq!(args["type"], 1, "{id}: {args}");
        assert_eq!(args["segbench_id"], *id);
        assert!(args["env_kwargs"]["controller_configs"].is_object(), "{id}");
        // MuJoCo state [time, qpos, qvel].
        assert!(env.sim_state().len() > 20, "{id}");
    }
}

#[test]
fn same_seed_same_bits_different_seed_differs() {
    for (id, _) in ROBOSUITE {
        let mut env = make(id).unwrap();
        let a = trace(env.as_mut(), 11, 12);
        // Another episode in between must not leak into the next one.
        let b = trace(env.as_mut(), 12, 12);
        let c = trace(env.as_mut(), 11, 12);
        assert_eq!(a, c, "{id}: same seed, different bits");
        assert_ne!(a[0].0, b[0].0, "{id}: seeds 11 and 12 start identically");
        // A second instance reproduces the first.
        let mut other = make(id).unwrap();
        assert_eq!(
            trace(other.as_mut(), 11, 12),
            a,
            "{id}: second instance differs"
        );
    }
}

#[test]
fn misuse_is_an_error() {
    let mut env = make("robosuite_lift-v0").unwrap();
    let a = Action::new([0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0], 0.0);
    assert!(matches!(env.step(&a), Err(EnvError::NotReset)));
    let obs = env.reset(0).unwrap();
    let mut nan = hold(env.as_ref(), &obs);
    nan.0[2] = f32::NAN;
    assert!(matches!(
        env.step(&nan),
        Err(EnvError::NonFiniteAction { index: 2, .. })
    ));
    // A rejected action does not end the episode.
    assert!(env.step(&hold(env.as_ref(), &obs)).is_ok());
    // A zero quaternion is refused by the adapter, with the Python traceback.
    let zero = Action::new([0.0, 0.0, 1.0], [0.0; 4], 0.0);
    match env.step(&zero) {
        Err(EnvError::Backend { task, message }) => {
            assert_eq!(task, "robosuite_lift-v0");
            assert!(
                message.contains("Traceback") && message.contains("unit quaternion"),
                "{message}"
            );
        }
        other => panic!("expected a backend error, got {other:?}"),
    }
    assert!(matches!(env.step(&a), Err(EnvError::AfterEnd)));
    assert!(env.reset(1).is_ok(), "reset after a failed step");
}

#[test]
fn holding_still_truncates_at_the_horizon() {
    let mut env = make("robosuite_lift-v0").unwrap();
    let obs = env.reset(5).unwrap();
    let a = hold(env.as_ref(), &obs);
    for t in 1..=400 {
        let s = env.step(&a).unwrap();
        assert!(!s.terminated && !s.success, "no-op succeeded at {t}");
        assert_eq!(s.truncated, t == 400, "truncated flag at step {t}");
    }
    assert!(matches!(env.step(&a), Err(EnvError::AfterEnd)));
}

#[test]
fn experts_succeed_and_stop_at_keyposes() {
    for (id, _) in ROBOSUITE {
        let mut env = make(id).unwrap();
        for (seed, to_plan_end) in [(100_000, false), (100_001, true)] {
            let ep = run_expert_with(env.as_mut(), seed, to_plan_end);
            assert!(
                ep.success,
                "{id} seed {seed}: failed after {} steps",
                ep.steps
            );
            assert!(ep.steps < 300, "{id} seed {seed}: {} steps", ep.steps);
            assert!(
                ep.keyposes.len() >= 4,
                "{id}: {} keyposes",
                ep.keyposes.len()
            );
            // The gripper closes at some keypose and the first keypose is open.
            assert_eq!(ep.keyposes[0].gripper(), 0.0, "{id}");
            assert!(ep.keyposes.iter().any(|k| k.gripper() == 1.0), "{id}");
            if !to_plan_end {
                continue;
            }
            // Run to the plan's end, every keypose is a stop (arrival + a 2-step dwell, as in
            // the native suite) for keypose extraction; the gripper toggles only while stopped.
            assert_keyposes_held(id, &ep.actions, &ep.keyposes, |a, k| a == k);
            assert_gripper_toggles_only_while_stopped(id, &ep.actions);
        }
    }
}

#[test]
fn perturbed_tasks_move_the_object_once_and_the_expert_recovers() {
    for id in ["robosuite_lift_perturb-v0", "robosuite_can_perturb-v0"] {
        let mut env = make(id).unwrap();
        let ep = run_expert(env.as_mut(), 7);
        assert!(ep.success, "{id}: failed after {} steps", ep.steps);
        // Object position jumps (more than 4 cm in one step) exactly once.
        let jumps = ep
            .objects
            .windows(2)
            .filter(|w| {
                let d: f32 = (0..2).map(|i| (w[1][i] - w[0][i]).powi(2)).sum();
                d.sqrt() > 0.04
            })
            .count();
        assert_eq!(jumps, 1, "{id}: {jumps} jumps");
        // The unperturbed task with the same seed never jumps.
        let plain = id.replace("_perturb", "");
        let ep = run_expert(make(&plain).unwrap().as_mut(), 7);
        assert!(ep
            .objects
            .windows(2)
            .all(|w| (w[1][0] - w[0][0]).abs() < 0.04));
    }
}

const POINT: &str = "python:segbench_py.toy_env:PointReach";

#[test]
fn plugin_follows_the_env_contract() {
    let mut env = make(POINT).unwrap();
    assert_eq!(env.spec().id, POINT);
    assert_eq!(env.spec().max_steps, 60);
    let names: Vec<&str> = env
        .spec()
        .obs_layout
        .fields
        .iter()
        .map(|f| f.name.as_str())
        .collect();
    assert_eq!(names, ["eef_pos", "goal"]);
    let a = Action::new([0.0; 3], [0.0, 0.0, 0.0, 1.0], 0.0);
    assert!(matches!(env.step(&a), Err(EnvError::NotReset)));
    let obs = env.reset(4).unwrap();
    let again = env.reset(4).unwrap();
    assert_eq!(bits(&obs.state), bits(&again.state));
    assert_ne!(bits(&env.reset(5).unwrap().state), bits(&obs.state));
    let mut obs = env.reset(4).unwrap();
    let mut expert = env.expert().unwrap();
    let mut steps = 0;
    let last = loop {
        let s = env.step(&expert.act(&obs).unwrap()).unwrap();
        steps += 1;
        obs = s.obs.clone();
        if s.terminated || s.truncated {
            break s;
        }
    };
    assert!(last.success && last.terminated && steps < 60, "{steps}");
    assert_eq!(env.sim_state().len(), 6);
    assert_eq!(expert.planned_keyposes().len(), 1);
    assert!(matches!(env.step(&a), Err(EnvError::AfterEnd)));
    // Holding still never reaches the goal: truncated by the Rust side at 60.
    let obs = env.reset(4).unwrap();
    let stay = Action::new(
        [obs.state[0], obs.state[1], obs.state[2]],
        [0.0, 0.0, 0.0, 1.0],
        0.0,
    );
    let n = (1..)
        .map(|_| env.step(&stay).unwrap())
        .position(|s| s.truncated)
        .unwrap();
    assert_eq!(n + 1, 60);
}

#[test]
fn python_exceptions_become_backend_errors_with_traceback() {
    let id = "python:segbench_py.toy_env:CrashingEnv";
    let mut env = make(id).unwrap();
    let obs = env.reset(0).unwrap();
    let a = Action::new(
        [obs.state[0], obs.state[1], obs.state[2]],
        [0.0, 0.0, 0.0, 1.0],
        0.0,
    );
    env.step(&a).unwrap();
    env.step(&a).unwrap();
    match env.step(&a) {
        Err(EnvError::Backend { task, message }) => {
            assert_eq!(task, id);
            for want in [
                "Traceback",
                "toy_env.py",
                "FloatingPointError",
                "blow-up at step 3",
            ] {
                assert!(message.contains(want), "missing {want:?} in {message}");
            }
        }
        other => panic!("expected a backend error, got {other:?}"),
    }
    // The episode is over, the env is not: reset starts a fresh one.
    assert!(matches!(env.step(&a), Err(EnvError::AfterEnd)));
    assert!(env.reset(1).is_ok());
}

#[test]
fn unknown_plugin_modules_and_classes_are_named() {
    let err = make("python:segbench_py.toy_env:NoSuchEnv")
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("NoSuchEnv") && err.contains("PointReach"),
        "{err}"
    );
    let err = make("python:no_such_module_xyz:Env")
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("no_such_module_xyz") && err.contains("ModuleNotFoundError"),
        "{err}"
    );
    let err = make("python:not a module:Env").err().unwrap().to_string();
    assert!(err.contains("python:<module>:<Class>"), "{err}");
}

#[test]
#[ignore = "slow: 50 expert episodes per task; run with --ignored --nocapture"]
fn expert_success_rates() {
    let ids = [
        "robosuite_lift-v0",
        "robosuite_can-v0",
        "robosuite_square-v0",
        "robosuite_lift_perturb-v0",
        "robosuite_can_perturb-v0",
    ];
    for id in ids {
        let mut env = make(id).unwrap();
        let t0 = std::time::Instant::now();
        let mut steps = 0;
        let ok = (0..50)
            .filter(|&s| {
                let ep = run_expert(env.as_mut(), 100_000 + s);
                steps += ep.steps;
                ep.success
            })
            .count();
        let dt = t0.elapsed().as_secs_f64();
        println!(
            "{id}: expert success {ok}/50, {:.1} steps/episode, {:.2} s/episode, {:.0} steps/s",
            steps as f64 / 50.0,
            dt / 50.0,
            steps as f64 / dt
        );
        assert!(ok >= 45, "{id}: expert success {ok}/50 < 90%");
    }
}

/// Process CPU time (s), read through Python's `time.process_time` (std has no CPU clock):
/// on a shared machine it is steadier than wall time.
fn cpu_seconds() -> f64 {
    use pyo3::prelude::*;
    Python::attach(|py| {
        py.import("time")
            .and_then(|t| t.call_method0("process_time"))
            .and_then(|v| v.extract())
            .unwrap()
    })
}

/// Same loop as `python -m segbench_py.tools bench`: 3 episodes x 100 steps of random absolute
/// targets within 5 cm of the start pose, gripper random; prints env steps/s through pyo3.
#[test]
#[ignore = "benchmark; run with --ignored --nocapture on an idle machine"]
fn bench_steps_per_second() {
    use rand::{Rng, SeedableRng};
    for (id, _) in ROBOSUITE {
        let mut env = make(id).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let start = env.reset(0).unwrap();
        let base = hold(env.as_ref(), &start);
        let mut n = 0usize;
        let t0 = std::time::Instant::now();
        let c0 = cpu_seconds();
        for ep in 0..3 {
            env.reset(ep).unwrap();
            for _ in 0..100 {
                let mut a = base;
                for v in &mut a.0[..3] {
                    *v += rng.random_range(-0.05..0.05);
                }
                a.0[7] = rng.random_range(0.0..1.0);
                let s = env.step(&a).unwrap();
                n += 1;
                if s.terminated || s.truncated {
                    break;
                }
            }
        }
        let dt = t0.elapsed().as_secs_f64();
        let cpu = cpu_seconds() - c0;
        println!(
            "{id}: {:.0} steps/s through pyo3 ({n} steps, {dt:.2} s wall, {:.0} steps per CPU-second)",
            n as f64 / dt,
            n as f64 / cpu
        );
    }
    // The bridge's own cost per step, on an env whose step is a few numpy operations.
    let mut env = make(POINT).unwrap();
    let a = Action::new([0.1, 0.1, 0.1], [0.0, 0.0, 0.0, 1.0], 0.0);
    let n = 20_000;
    let t0 = std::time::Instant::now();
    env.reset(0).unwrap();
    for _ in 0..n {
        if env.step(&a).unwrap().truncated {
            env.reset(0).unwrap();
        }
    }
    let us = t0.elapsed().as_secs_f64() * 1e6 / n as f64;
    println!("{POINT}: {us:.1} us per step through pyo3 (reset every 60 steps)");
}

#[test]
fn demos_can_run_past_success_to_the_end_of_the_plan() {
    let mut env = make("robosuite_lift-v0").unwrap();
    assert!(env.set_terminate_on_success(false));
    let mut obs = env.reset(3).unwrap();
    let mut expert = env.expert().unwrap();
    let mut first_success = None;
    for t in 1..=400 {
        let s = env.step(&expert.act(&obs).unwrap()).unwrap();
        assert!(
            !s.terminated,
            "terminated at {t} with terminate_on_success off"
        );
        if s.success && first_success.is_none() {
            first_success = Some(t);
        }
        obs = s.obs;
        if expert.is_done() {
            let first = first_success.expect("success before the plan ends");
            assert!(s.success && t > first, "done at {t}, first success {first}");
            break;
        }
        assert!(t < 400, "expert never finished its plan");
    }
    // Back on: success ends the episode again.
    assert!(env.set_terminate_on_success(true));
    let mut obs = env.reset(3).unwrap();
    let mut expert = env.expert().unwrap();
    loop {
        let s = env.step(&expert.act(&obs).unwrap()).unwrap();
        obs = s.obs;
        if s.success {
            assert!(s.terminated);
            break;
        }
    }
    // A plug-in without the method does not honour it.
    assert!(!make(POINT).unwrap().set_terminate_on_success(false));
}
