//! The robomimic importer against robosuite itself (feature `python`; needs the venv from
//! `bash scripts/setup_python.sh`, h5py included).
//!
//! `segbench_py.robomimic_export` (a separate Python process) rolls our Lift expert out
//! through robosuite's OSC_POSE controller in robomimic's *delta* mode, writes the episode in
//! robomimic's layout with h5py (7-d commands, observations regenerated from the MuJoCo
//! states), and records what the controller actually did with each command: its goal
//! position and orientation. The converted absolute actions must equal those goals, must
//! equal the expert's own targets wherever the `[-1, 1]` clip did not bite, and replayed in
//! `robosuite_lift-v0` (absolute control) from the same seeds they must lift the cube. The
//! absolute-input variant (`control_delta: false`) checks the hand-to-grip-site offset, and a
//! short training run checks that `segbench train` takes the file as it is.
//!
//! Run: `cargo test --release -p segbench-tests --features python --test e2e -- robomimic_import`.

#![cfg(feature = "python")]

use std::path::{Path, PathBuf};
use std::process::Command;

use segbench::checkpoint::Checkpoint;
use segbench::cmd::replay::{replay, ReplayJob, ReplayStart};
use segbench::cmd::train::{train, TrainJob};
use segbench_core::rotation::{quat_geodesic_distance, quat_to_rotmat};
use segbench_core::Action;
use segbench_data::robomimic::{self, DatasetFormat, PANDA_HAND_TO_SITE};

/// Position tolerance (m): f32 storage of metre-scale values rounds at ~6e-8.
const POS_TOL: f64 = 2e-6;
/// Orientation tolerance (rad).
const ROT_TOL: f64 = 2e-5;

/// Runs the exporter in the venv's Python; returns the reference JSON.
fn export(control: &str, demos: usize, out: &Path) -> serde_json::Value {
    let venv = segbench_envs::python::find_venv().expect("venv (bash scripts/setup_python.sh)");
    let scripts = segbench_envs::python::find_scripts().unwrap();
    let reference = out.with_extension("json");
    let o = Command::new(venv.join("bin").join("python"))
        .args(["-m", "segbench_py.robomimic_export", "--task", "lift"])
        .args(["--control", control, "--demos", &demos.to_string()])
        .arg("--out")
        .arg(out)
        .arg("--reference")
        .arg(&reference)
        .current_dir(&scripts)
        .output()
        .expect("running the venv's python");
    assert!(
        o.status.success(),
        "robomimic_export failed:\n{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_str(&std::fs::read_to_string(&reference).unwrap()).unwrap()
}

fn rows<const N: usize>(v: &serde_json::Value) -> Vec<[f64; N]> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|r| {
            let mut out = [0.0; N];
            for (o, x) in out.iter_mut().zip(r.as_array().unwrap()) {
                *o = x.as_f64().unwrap();
            }
            out
        })
        .collect()
}

fn pos_err(a: &Action, p: &[f64]) -> f64 {
    (0..3)
        .map(|i| (f64::from(a.0[i]) - p[i]).abs())
        .fold(0.0, f64::max)
}

fn rot_err(a: &Action, q: [f64; 4]) -> f64 {
    quat_geodesic_distance(a.quat().map(f64::from), q)
}

#[test]
fn delta_actions_convert_to_the_goals_robosuite_set() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("lift_delta.hdf5");
    let reference = export("delta", 2, &file);

    // The constants the importer relies on, against the live simulator.
    let h = rows::<3>(&reference["hand_to_site"]);
    let m = quat_to_rotmat(PANDA_HAND_TO_SITE);
    for i in 0..3 {
        for j in 0..3 {
            assert!(
                (h[i][j] - m[i][j]).abs() < 1e-9,
                "hand_to_site {h:?} vs {m:?}"
            );
        }
    }
    let base: Vec<f64> = reference["base_quat_wxyz"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(base, [1.0, 0.0, 0.0, 0.0], "robot base rotated (wxyz)");

    assert_eq!(
        robomimic::detect_format(&file).unwrap(),
        DatasetFormat::Robomimic
    );
    let (ds, report) = robomimic::import(&file).unwrap();
    assert_eq!(report.task, "robosuite_lift-v0");
    assert!(report.controller.delta && report.controller.from_env_args);
    let refs = reference["demos"].as_array().unwrap();
    assert_eq!(ds.demos.len(), refs.len());
    let mut clipped_total = 0;
    let mut unclipped = 0;
    for (demo, r) in ds.demos.iter().zip(refs) {
        let goal_pos = rows::<3>(&r["goal_pos"]);
        let goal_quat = rows::<4>(&r["goal_hand_quat"]);
        let expert = rows::<8>(&r["expert_actions"]);
        let clipped: Vec<bool> = r["clipped"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c.as_bool().unwrap())
            .collect();
        assert_eq!(demo.len(), goal_pos.len());
        for t in 0..demo.len() {
            let a = &demo.actions[t];
            // Every step: the goal robosuite derived from the command.
            assert!(
                pos_err(a, &goal_pos[t]) < POS_TOL,
                "step {t}: {a:?} vs goal {:?}",
                goal_pos[t]
            );
            assert!(rot_err(a, goal_quat[t]) < ROT_TOL, "step {t}");
            assert_eq!(f64::from(a.gripper()), expert[t][7], "step {t}");
            // Unclipped steps: the expert's own absolute target.
            if !clipped[t] {
                unclipped += 1;
                let q = [expert[t][3], expert[t][4], expert[t][5], expert[t][6]];
                assert!(pos_err(a, &expert[t]) < POS_TOL, "step {t}");
                assert!(rot_err(a, q) < ROT_TOL, "step {t}");
            }
        }
        clipped_total += clipped.iter().filter(|&&c| c).count();
    }
    assert_eq!(report.saturated_commands, clipped_total);
    assert!(unclipped > ds.total_samples() / 2);

    // Replayed as absolute actions from the same seeds, the converted demos succeed.
    let mut env = segbench_envs::registry::make("robosuite_lift-v0").unwrap();
    for (demo, r) in ds.demos.iter().zip(refs) {
        let seed = r["seed"].as_u64().unwrap();
        let obs = env.reset(seed).unwrap();
        // Same observation layout and values as the env (reset state, regenerated by the
        // exporter from the MuJoCo state).
        assert_eq!(ds.layout, env.spec().obs_layout);
        let worst = obs
            .state
            .iter()
            .zip(&demo.obs[0].state)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-5, "seed {seed}: reset obs differs by {worst}");
        let mut success = false;
        for a in &demo.actions {
            let step = env.step(a).unwrap();
            if step.terminated || step.truncated {
                success = step.success;
                break;
            }
        }
        assert!(success, "replay of seed {seed} did not lift the cube");
    }

    // The replay gate on the file as robomimic wrote it: no demo seeds, so each demo starts
    // from its first recorded MuJoCo state (robosuite's set_state path) and must still lift
    // the cube; the start observation matches the file's to f32 rounding.
    let gate = replay(&ReplayJob {
        dataset: file.clone(),
        task: None,
        max_demos: None,
        min_success: 1.0,
    })
    .unwrap();
    assert_eq!(gate.start, ReplayStart::State, "{gate:?}");
    assert!(gate.passed && gate.succeeded == ds.demos.len(), "{gate:?}");
    assert!(gate.max_start_obs_diff < 1e-4, "{gate:?}");

    // `segbench train` reads the file directly and records our task id.
    let out = dir.path().join("model");
    let job = TrainJob {
        policy: "segdiff".into(),
        task: Some("robosuite_lift".into()),
        demos: file.clone(),
        max_demos: None,
        profile: "quick".into(),
        config: None,
        sets: vec![
            ("train_steps".into(), "20".into()),
            ("recon.max_samples".into(), "16".into()),
        ],
        seed: 0,
        out: out.clone(),
        dump_recon: None,
    };
    let info = train(&job, &mut |_| {}).unwrap();
    assert_eq!(info.task, "robosuite_lift-v0");
    assert_eq!(info.dataset_format, DatasetFormat::Robomimic);
    assert_eq!(info.import.unwrap().steps, ds.total_samples());
    assert_eq!(
        Checkpoint::open(&out).unwrap().meta.task,
        "robosuite_lift-v0"
    );
}

#[test]
fn absolute_actions_account_for_the_grip_site_offset() {
    let dir = tempfile::tempdir().unwrap();
    let file: PathBuf = dir.path().join("lift_abs.hdf5");
    let reference = export("absolute", 1, &file);
    let (ds, report) = robomimic::import(&file).unwrap();
    assert!(!report.controller.delta);
    assert_eq!(report.saturated_commands, 0);
    let expert = rows::<8>(&reference["demos"][0]["expert_actions"]);
    let demo = &ds.demos[0];
    assert_eq!(demo.len(), expert.len());
    for (t, (a, e)) in demo.actions.iter().zip(&expert).enumerate() {
        assert!(pos_err(a, e) < POS_TOL, "step {t}");
        assert!(rot_err(a, [e[3], e[4], e[5], e[6]]) < ROT_TOL, "step {t}");
        assert_eq!(f64::from(a.gripper()), e[7]);
    }
}
