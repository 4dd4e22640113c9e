//! The importer on hand-written robomimic-style files: conversion, round trip through
//! segbench's format, and the errors of files it cannot convert.

use std::path::Path;

use hdf5::types::VarLenUnicode;

use super::controller::tests::close;
use super::*;
use crate::h5::{write_1d, write_2d, write_string_attr};

/// A robomimic-style low-dim file as h5py writes it (float64 arrays, int64 dones,
/// variable-length string attributes), with extra obs keys.
fn write_robomimic(path: &Path, env_args: &str, object_dim: usize, quat_key: &str) {
    let f = hdf5::File::create(path).unwrap();
    let data = f.create_group("data").unwrap();
    write_string_attr(&data, "env_args", env_args).unwrap();
    let h = std::f64::consts::FRAC_1_SQRT_2;
    for (d, t) in [(0usize, 3usize), (1, 2)] {
        let g = data.create_group(&format!("demo_{d}")).unwrap();
        let og = g.create_group("obs").unwrap();
        let put = |g: &hdf5::Group, k: &str, w: usize, v: Vec<f64>| {
            write_2d(g, k, &v, t, w).unwrap();
        };
        let pos: Vec<f64> = (0..t).flat_map(|i| [0.1 * i as f64, 0.0, 1.0]).collect();
        put(&og, "robot0_eef_pos", 3, pos);
        put(&og, quat_key, 4, [h, h, 0.0, 0.0].repeat(t));
        put(&og, "robot0_gripper_qpos", 2, vec![0.02; 2 * t]);
        put(&og, "object", object_dim, vec![d as f64; object_dim * t]);
        put(&og, "robot0_joint_pos", 7, vec![0.0; 7 * t]);
        let grip = |i: usize| if i == 0 { -1.0 } else { 1.0 };
        let act: Vec<f64> = (0..t)
            .flat_map(|i| [0.2, 0.0, -0.2, 0.0, 0.0, 0.0, grip(i)])
            .collect();
        put(&g, "actions", 7, act);
        write_1d(&g, "rewards", &vec![0.0f64; t]).unwrap();
        let mut dones = vec![0i64; t];
        dones[t - 1] = 1;
        write_1d(&g, "dones", &dones).unwrap();
        put(&g, "states", 5, vec![0.5; 5 * t]);
    }
    // Variable-length strings, as h5py writes a list of `str` (the writer's are fixed-length).
    let mg = f.create_group("mask").unwrap();
    let names: Vec<VarLenUnicode> = vec!["demo_1".parse().unwrap()];
    write_1d(&mg, "valid", &names).unwrap();
}

const LIFT_ARGS: &str = r#"{"env_name": "Lift", "type": 1, "env_kwargs":
    {"controller_configs": {"type": "OSC_POSE", "control_delta": true}}}"#;

#[test]
fn a_robomimic_file_converts_and_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("low_dim.hdf5");
    write_robomimic(&src, LIFT_ARGS, 10, "robot0_eef_quat");
    assert_eq!(detect_format(&src).unwrap(), DatasetFormat::Robomimic);
    let (ds, report) = open_any(&src).unwrap();
    let report = report.unwrap();
    assert_eq!(report.task, "robosuite_lift-v0");
    assert_eq!((report.demos, report.steps), (2, 5));
    assert_eq!(ds.env_args["segbench_id"], "robosuite_lift-v0");
    assert_eq!(ds.env_args["env_name"], "Lift");
    let names: Vec<&str> = ds.layout.fields.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(names, OBS_KEYS);
    assert_eq!(ds.layout.dim(), 19);
    let d = &ds.demos[0];
    // obs row 1: eef at x = 0.1; the action adds 0.2 * 0.05 in x, -0.01 in z.
    assert!(close(&d.actions[1].0[..3], &[0.11, 0.0, 0.99], 1e-6));
    assert_eq!(d.actions[0].gripper(), 0.0);
    assert_eq!(d.actions[1].gripper(), 1.0);
    assert_eq!(d.obs[1].state[..3], [0.1f32, 0.0, 1.0]);
    assert_eq!(d.next_obs[0], d.obs[1]);
    assert_eq!(d.dones, vec![false, false, true]);
    assert_eq!(d.states[0], vec![0.5; 5]);
    assert_eq!(ds.demos[1].obs[0].state[9..], [1.0f32; 10]);
    assert_eq!(ds.masks["valid"], vec!["demo_1".to_string()]);

    // The converted file is a segbench dataset that reopens unchanged.
    let dst = dir.path().join("converted.hdf5");
    convert_file(&src, &dst).unwrap();
    assert_eq!(detect_format(&dst).unwrap(), DatasetFormat::Segbench);
    let (back, none) = open_any(&dst).unwrap();
    assert!(none.is_none());
    assert_eq!(back.demos, ds.demos);
    assert_eq!(back.layout, ds.layout);
    assert_eq!(back.env_args["segbench_id"], "robosuite_lift-v0");
}

#[test]
fn bad_robomimic_files_name_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let case = |name: &str, args: &str, object_dim: usize, quat_key: &str| {
        let p = dir.path().join(name);
        write_robomimic(&p, args, object_dim, quat_key);
        import(&p).unwrap_err().to_string()
    };
    let e = case(
        "tool.hdf5",
        r#"{"env_name": "ToolHang", "type": 1}"#,
        10,
        "robot0_eef_quat",
    );
    assert!(e.contains("ToolHang") && e.contains("PickPlaceCan"), "{e}");
    let e = case("wide.hdf5", LIFT_ARGS, 14, "robot0_eef_quat");
    assert!(
        e.contains("data/demo_0/obs/object") && e.contains("[3, 10]"),
        "{e}"
    );
    let e = case("noquat.hdf5", LIFT_ARGS, 10, "robot0_eef_quat_site");
    assert!(
        e.contains("`data/demo_0/obs/robot0_eef_quat` is missing"),
        "{e}"
    );
    let e = case(
        "gym.hdf5",
        r#"{"env_name": "Lift", "type": 2}"#,
        10,
        "robot0_eef_quat",
    );
    assert!(e.contains("type 1"), "{e}");
    // Opening goes through the dataset reader's checks.
    let e = import(&dir.path().join("none.hdf5"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("cannot parse") && e.contains("none.hdf5") && e.contains("does not exist"),
        "{e}"
    );
}
