//! Round trips, masks, the writer's checks and the reader's errors on foreign and corrupt
//! files.

use std::collections::BTreeMap;
use std::path::PathBuf;

use segbench_core::{Action, ObsLayout, Observation, ACTION_DIM};

use super::{dataset_hash, train_valid_split, write_dataset, Dataset, DatasetWriter, Demo};
use crate::h5::{write_1d, write_2d};

fn layout() -> ObsLayout {
    ObsLayout::from_sizes(&[
        ("eef_pos", 3),
        ("eef_quat", 4),
        ("gripper", 1),
        ("object", 7),
    ])
}

/// A demo with values that exercise every bit pattern class we care about (negative,
/// tiny, large, non-representable decimals), deterministic in `seed`.
fn demo(seed: u32, t: usize) -> Demo {
    let dim = layout().dim();
    let v = |i: usize, j: usize| {
        let x = (seed as f64 + 1.0) * 0.1234567 + i as f64 * 0.7654321 - j as f64 * 1.1e-3;
        x.sin() * 10f64.powi((j % 5) as i32 - 2)
    };
    let observations: Vec<Observation> = (0..=t)
        .map(|i| Observation::new((0..dim).map(|j| v(i, j) as f32).collect()))
        .collect();
    let actions = (0..t)
        .map(|i| {
            let mut a = [0f32; ACTION_DIM];
            for (j, x) in a.iter_mut().enumerate() {
                *x = v(i, j + 100) as f32;
            }
            Action(a)
        })
        .collect();
    let rewards = (0..t).map(|i| (i + 1 == t) as u8 as f32).collect();
    let dones = (0..t).map(|i| i + 1 == t).collect();
    let states = (0..t)
        .map(|i| (0..5).map(|j| v(i, j + 200)).collect())
        .collect();
    let mut d = Demo::from_rollout(observations, actions, rewards, dones, states).unwrap();
    d.model_file = (seed == 1).then(|| "<mujoco model=\"x\"/>".to_string());
    d
}

fn env_args() -> serde_json::Value {
    serde_json::json!({"env_name": "lift_cube-v0", "type": "segbench", "env_kwargs": {"control_hz": 20}})
}

#[test]
fn round_trip_is_bit_identical() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("nested/dir/demos.hdf5");
    let demos = vec![demo(0, 7), demo(1, 1), demo(2, 12)];
    let out = write_dataset(&path, &env_args(), &layout(), &demos).unwrap();
    assert_eq!(out, path);
    let tmp = format!("nested/dir/demos.hdf5.tmp{}", std::process::id());
    assert!(!dir.path().join(tmp).exists());
    let ds = Dataset::open(&path).unwrap();
    assert_eq!(ds.demo_names, vec!["demo_0", "demo_1", "demo_2"]);
    assert_eq!(ds.layout, layout());
    assert!(!ds.layout_inferred);
    assert_eq!(ds.env_args, env_args());
    assert_eq!(ds.total_samples(), 20);
    // Bit-identical: compare the raw bits, not just PartialEq on floats.
    for (a, b) in ds.demos.iter().zip(&demos) {
        assert_eq!(a, b);
        let bits = |d: &Demo| -> Vec<u32> {
            d.obs
                .iter()
                .chain(&d.next_obs)
                .flat_map(|o| o.state.iter().map(|x| x.to_bits()))
                .chain(d.actions.iter().flat_map(|x| x.0.map(f32::to_bits)))
                .chain(d.rewards.iter().map(|x| x.to_bits()))
                .collect()
        };
        assert_eq!(bits(a), bits(b));
        let sb =
            |d: &Demo| -> Vec<u64> { d.states.iter().flatten().map(|x| x.to_bits()).collect() };
        assert_eq!(sb(a), sb(b));
    }
    // 3 demos, 10% -> no valid demo; masks present either way.
    assert_eq!(ds.masks["train"], vec!["demo_0", "demo_1", "demo_2"]);
    assert!(ds.masks["valid"].is_empty());
    assert_eq!(ds.mask_indices("train").unwrap(), vec![0, 1, 2]);
    assert!(ds
        .mask_indices("nope")
        .unwrap_err()
        .to_string()
        .contains("train, valid"));
    // Hash: stable and 64 hex chars, changes with content.
    let h = dataset_hash(&path).unwrap();
    assert_eq!(h.len(), 64);
    assert_eq!(h, dataset_hash(&path).unwrap());
    // Re-writing the read dataset reproduces the same content.
    let path2 = dir.path().join("copy.hdf5");
    ds.write(&path2).unwrap();
    let ds2 = Dataset::open(&path2).unwrap();
    assert_eq!(ds2.demos, ds.demos);
    assert_eq!(ds2.masks, ds.masks);
}

#[test]
fn numeric_demo_order_and_masks() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("d.hdf5");
    let mut w = DatasetWriter::create(&path, &env_args(), &layout()).unwrap();
    // Written out of order, with numbers that sort differently as strings.
    for i in [
        10u32, 2, 1, 0, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13, 14, 15, 16, 17, 18, 19,
    ] {
        w.write_demo_as(&format!("demo_{i}"), &demo(i, 3)).unwrap();
    }
    assert_eq!(w.write_demo(&demo(99, 2)).unwrap(), "demo_20");
    assert!(w.write_demo_as("demo_3", &demo(0, 2)).is_err());
    assert!(w.write_demo_as("episode_3", &demo(0, 2)).is_err());
    w.finish().unwrap();
    let ds = Dataset::open(&path).unwrap();
    let expect: Vec<String> = (0..=20).map(|i| format!("demo_{i}")).collect();
    assert_eq!(ds.demo_names, expect);
    assert_eq!(ds.demos[10], demo(10, 3));
    // 21 demos, 10%: 2 valid, spread out (the last of each block).
    assert_eq!(ds.masks["valid"], vec!["demo_10", "demo_20"]);
    assert_eq!(ds.masks["train"].len(), 19);
    assert_eq!(train_valid_split(10, 0.1), ((0..9).collect(), vec![9]));
    assert_eq!(train_valid_split(4, 0.5), (vec![0, 2], vec![1, 3]));
}

#[test]
fn writer_rejects_bad_demos_and_cleans_up() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.hdf5");
    let tmp = segbench_core::temp_names::private_temp(&path, "tmp");
    {
        let mut w = DatasetWriter::create(&path, &env_args(), &layout()).unwrap();
        assert!(tmp.exists());
        let mut d = demo(0, 4);
        d.rewards.pop();
        let e = w.write_demo(&d).unwrap_err().to_string();
        assert!(
            e.contains("`rewards` has 3 rows but `actions` has 4"),
            "{e}"
        );
        let mut d = demo(0, 4);
        d.obs[2].state.push(1.0);
        let e = w.write_demo(&d).unwrap_err().to_string();
        assert!(
            e.contains("`obs` row 2 has 16 values but the layout has 15"),
            "{e}"
        );
        // dropped unfinished
    }
    assert!(!tmp.exists() && !path.exists());
    assert!(DatasetWriter::create(&path, &serde_json::json!([1]), &layout()).is_err());
    let mut w = DatasetWriter::create(&path, &env_args(), &layout()).unwrap();
    w.write_demo(&demo(0, 2)).unwrap();
    w.set_masks(BTreeMap::from([(
        "train".to_string(),
        vec!["demo_7".to_string()],
    )]));
    let e = w.finish().unwrap_err().to_string();
    assert!(e.contains("demo_7"), "{e}");
    assert!(!tmp.exists() && !path.exists());
    assert!(Demo::from_rollout(vec![], vec![], vec![], vec![], vec![]).is_err());
}

#[test]
fn foreign_and_corrupt_files_give_named_errors() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.hdf5");
    let e = Dataset::open(&missing).unwrap_err().to_string();
    assert!(
        e.contains("missing.hdf5") && e.contains("does not exist"),
        "{e}"
    );

    let text = dir.path().join("notes.hdf5");
    std::fs::write(&text, "this is not hdf5\n").unwrap();
    let e = Dataset::open(&text).unwrap_err().to_string();
    assert!(
        e.contains("notes.hdf5") && e.contains("not a readable HDF5 file"),
        "{e}"
    );

    let nodata = dir.path().join("nodata.hdf5");
    {
        let f = hdf5::File::create(&nodata).unwrap();
        f.create_group("other").unwrap();
    }
    let e = Dataset::open(&nodata).unwrap_err().to_string();
    assert!(e.contains("no `data` group") && e.contains("other"), "{e}");

    // Build files with one defect each by hand, as a foreign writer would.
    let make = |name: &str, f: &dyn Fn(&hdf5::Group)| -> PathBuf {
        let p = dir.path().join(name);
        let file = hdf5::File::create(&p).unwrap();
        let g = file.create_group("data/demo_0").unwrap();
        let og = g.create_group("obs").unwrap();
        write_2d(&og, "robot0_eef_pos", &[0.0f64; 6], 2, 3).unwrap();
        write_1d(&g, "rewards", &[0.0f64, 1.0]).unwrap();
        write_1d(&g, "dones", &[0i64, 1]).unwrap();
        f(&g);
        p
    };
    let p = make("noactions.hdf5", &|_| {});
    let e = Dataset::open(&p).unwrap_err().to_string();
    assert!(e.contains("`data/demo_0` is missing `actions`"), "{e}");
    let p = make("seven.hdf5", &|g| {
        write_2d(g, "actions", &[0.0f64; 14], 2, 7).unwrap()
    });
    let e = Dataset::open(&p).unwrap_err().to_string();
    assert!(
        e.contains("shape [2, 7], expected [T, 8]") && e.contains("7-d delta"),
        "{e}"
    );
    let p = make("short.hdf5", &|g| {
        write_2d(g, "actions", &[0.0f64; 24], 3, 8).unwrap();
    });
    let e = Dataset::open(&p).unwrap_err().to_string();
    assert!(
        e.contains("`data/demo_0/rewards` has shape [2] but `actions` has 3 rows"),
        "{e}"
    );
    let p = make("obsshort.hdf5", &|g| {
        g.unlink("rewards").unwrap();
        g.unlink("dones").unwrap();
        write_1d(g, "rewards", &[0.0f64, 0.0, 1.0]).unwrap();
        write_1d(g, "dones", &[0i64, 0, 1]).unwrap();
        write_2d(g, "actions", &[0.0f64; 24], 3, 8).unwrap();
    });
    let e = Dataset::open(&p).unwrap_err().to_string();
    assert!(
        e.contains("`data/demo_0/obs/robot0_eef_pos` has shape [2, 3], expected [3, 3]"),
        "{e}"
    );
    let p = make("stray.hdf5", &|g| {
        write_2d(g, "actions", &[0.0f64; 16], 2, 8).unwrap();
        g.file().unwrap().create_group("data/junk").unwrap();
    });
    let e = Dataset::open(&p).unwrap_err().to_string();
    assert!(e.contains("unexpected member `data/junk`"), "{e}");
    // And the well-formed foreign file: f64 data, no layout attribute, no next_obs.
    let p = make("ok.hdf5", &|g| {
        let a: Vec<f64> = (0..16).map(|i| i as f64 * 0.25).collect();
        write_2d(g, "actions", &a, 2, 8).unwrap();
        let og = g.group("obs").unwrap();
        write_1d(&og, "a_scalar", &[5.0f64, 6.0]).unwrap();
        let img = og
            .new_dataset::<u8>()
            .shape((2, 4, 4, 3))
            .create("agentview_image")
            .unwrap();
        img.write_raw(&[0u8; 96][..]).unwrap();
    });
    let ds = Dataset::open(&p).unwrap();
    assert!(ds.layout_inferred);
    assert_eq!(
        ds.layout,
        ObsLayout::from_sizes(&[("a_scalar", 1), ("robot0_eef_pos", 3)])
    );
    assert_eq!(ds.skipped_obs_keys, vec!["agentview_image"]);
    assert_eq!(ds.demos[0].actions[1].0[0], 2.0);
    assert_eq!(ds.demos[0].obs[1].state[0], 6.0);
    assert_eq!(ds.demos[0].next_obs[0], ds.demos[0].obs[1]);
    assert_eq!(ds.demos[0].dones, vec![false, true]);
    assert_eq!(ds.env_args, serde_json::Value::Null);
    assert!(ds.masks.is_empty());
}

/// A forged layout attribute (a field of 10^12 values, overlapping fields) fails with an
/// error naming the attribute, before anything is allocated from it (issue 18: a 1 MB file
/// used to drive `train` into the OOM killer).
#[test]
fn forged_layout_attributes_fail_before_allocation() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("forged.hdf5");
    write_dataset(&path, &env_args(), &layout(), &[demo(0, 5)]).unwrap();
    for forged in [
        r#"{"fields":[{"name":"eef_pos","start":0,"len":1000000000000}]}"#,
        r#"{"fields":[{"name":"eef_pos","start":0,"len":3},{"name":"eef_quat","start":1,"len":4}]}"#,
        r#"{"fields":[{"name":"eef_pos","start":18446744073709551610,"len":3}]}"#,
    ] {
        {
            let f = hdf5::File::open_rw(&path).unwrap();
            let data = f.group("data").unwrap();
            data.delete_attr(super::LAYOUT_ATTR).unwrap();
            crate::h5::write_string_attr(&data, super::LAYOUT_ATTR, forged).unwrap();
        }
        // An edit on purpose: record the new checksum so the parser meets the forgery.
        crate::seal::seal(&path).unwrap();
        let e = Dataset::open(&path).unwrap_err().to_string();
        assert!(
            e.contains("segbench_obs_layout") && e.contains("contiguous fields"),
            "{forged}: {e}"
        );
    }
}

/// `collect --out` on a symlink or a device is refused before any demo is written, and the
/// link and its target are left alone (issue 18: a rename used to replace them).
#[test]
fn the_writer_refuses_to_replace_links_and_devices() {
    let dir = tempfile::tempdir().unwrap();
    let target = dir.path().join("target.txt");
    std::fs::write(&target, "keep").unwrap();
    let link = dir.path().join("link.hdf5");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    for p in [link.clone(), PathBuf::from("/dev/null")] {
        let e = match DatasetWriter::create(&p, &env_args(), &layout()) {
            Ok(_) => panic!("{} was accepted", p.display()),
            Err(e) => e.to_string(),
        };
        assert!(e.contains("refusing to replace it"), "{e}");
    }
    assert_eq!(std::fs::read_to_string(&target).unwrap(), "keep");
    assert!(std::fs::symlink_metadata(&link)
        .unwrap()
        .file_type()
        .is_symlink());
}

/// robomimic's Gym wrapper hands policies `{"flat": obs}`: the writer can add that key, the
/// whole observation in layout order, and the reader still reads the layout's fields only.
#[test]
fn the_flat_obs_key_holds_the_whole_vector_and_is_ignored_on_read() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("flat.hdf5");
    let demos = vec![demo(0, 6), demo(3, 4)];
    let mut w = DatasetWriter::create(&path, &env_args(), &layout()).unwrap();
    w.set_flat_obs_key("flat").unwrap();
    for d in &demos {
        w.write_demo(d).unwrap();
    }
    w.finish().unwrap();
    let ds = Dataset::open(&path).unwrap();
    assert_eq!(ds.layout, layout());
    assert_eq!(ds.demos, demos);
    let file = hdf5::File::open(&path).unwrap();
    for (i, d) in demos.iter().enumerate() {
        for (group, rows) in [("obs", &d.obs), ("next_obs", &d.next_obs)] {
            let ds = file
                .dataset(&format!("data/demo_{i}/{group}/flat"))
                .unwrap();
            assert_eq!(ds.shape(), vec![d.len(), layout().dim()]);
            let want: Vec<u32> = rows
                .iter()
                .flat_map(|o| o.state.iter().map(|v| v.to_bits()))
                .collect();
            let got: Vec<u32> = ds
                .read_raw::<f32>()
                .unwrap()
                .iter()
                .map(|v| v.to_bits())
                .collect();
            assert_eq!(got, want, "{group} of demo {i}");
        }
    }
    let mut w = DatasetWriter::create(dir.path().join("bad.hdf5"), &env_args(), &layout()).unwrap();
    let err = w.set_flat_obs_key("gripper").unwrap_err().to_string();
    assert!(
        err.contains("key: gripper (accepted") && err.contains("eef_pos, eef_quat"),
        "{err}"
    );
    assert!(w.set_flat_obs_key("").is_err());
}

/// Byte-level mutation of a dataset segbench wrote, seeded: for each case, 1-8 bytes are
/// overwritten at random offsets (half of them inside the first 4 KiB, where HDF5 keeps its
/// superblock and the root group's metadata), or the file is truncated. Odd cases keep the
/// original seal, which must catch every change before parsing (an error naming the
/// checksum); even cases get a fresh seal over the mutated bytes, so the parser itself meets
/// the damage. Every case must end as a value or an error naming the file, in this process: a
/// mutation that crashes libhdf5 is contained by the checking child (`crate::contain`).
/// `SEGBENCH_FUZZ_CASES` sets the count (CI: the default; a longer run:
/// `SEGBENCH_FUZZ_CASES=20000 cargo test --release -p segbench-data -- fuzz`).
#[test]
fn fuzzed_datasets_never_crash_the_reader() {
    let cases: usize = std::env::var("SEGBENCH_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(400);
    let dir = tempfile::tempdir().unwrap();
    let clean = dir.path().join("clean.hdf5");
    write_dataset(&clean, &env_args(), &layout(), &[demo(0, 5), demo(1, 3)]).unwrap();
    let bytes = std::fs::read(&clean).unwrap();
    let path = dir.path().join("mutated.hdf5");
    // A small deterministic generator (xorshift64*): the cases are the same on every run.
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = move |n: usize| {
        state ^= state >> 12;
        state ^= state << 25;
        state ^= state >> 27;
        (state.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as usize % n.max(1)
    };
    let block = crate::seal::USER_BLOCK as usize;
    let (mut ok, mut errors, mut crashes, mut caught) = (0, 0, 0, 0);
    for case in 0..cases {
        let mut m = bytes.clone();
        if case % 10 == 9 {
            m.truncate(next(m.len()));
        } else {
            for _ in 0..1 + next(8) {
                let at = if next(2) == 0 {
                    next(4096.min(m.len()))
                } else {
                    next(m.len())
                };
                m[at] = next(256) as u8;
            }
        }
        let resealed = case % 2 == 0 && m.len() > block;
        if resealed {
            let header = crate::seal::header_for(&m[block..]);
            m[..block].copy_from_slice(&header);
        }
        std::fs::write(&path, &m).unwrap();
        if !resealed && m != bytes {
            match Dataset::open(&path) {
                Err(e) => {
                    let e = e.to_string();
                    assert!(e.contains("mutated.hdf5"), "case {case}: {e}");
                    caught += 1;
                }
                // Only a header damaged past recognition reads as an unsealed file, and then
                // the data after it must be intact.
                Ok(_) => assert_eq!(m[block..], bytes[block..], "case {case}: uncaught"),
            }
            continue;
        }
        // The importer's entry point (format detection first) must hold too.
        if let Err(e) = crate::robomimic::open_any(&path) {
            assert!(e.to_string().contains("mutated.hdf5"), "case {case}: {e}");
        }
        match Dataset::open(&path) {
            Ok(_) => ok += 1,
            Err(e) => {
                let e = e.to_string();
                assert!(e.contains("mutated.hdf5"), "case {case}: {e}");
                if e.contains("checking process") {
                    crashes += 1;
                } else {
                    errors += 1;
                }
            }
        }
    }
    eprintln!(
        "{cases} mutated datasets: {caught} caught by the seal; resealed: {ok} read, {errors} \
         errors, {crashes} contained crashes / hangs"
    );
    assert!(
        caught > cases / 3,
        "the seal caught only {caught} of {cases}"
    );
}
