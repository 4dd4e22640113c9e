//! SegDiff's DTE threshold follows the inference settings (issue 15): delta is the max of
//! the training set's reconstruction RMSE at the IS / SS the evaluation uses, measured at
//! load for a pair the checkpoint does not hold, cached beside the weights, and equal to a
//! direct recomputation; without the demos (and no cache) a new pair is an error naming
//! what is missing.

use candle_core::Device;
use segbench_core::{Action, ObsLayout, Policy};
use segbench_policies::api::LoadData;
use segbench_policies::api::RegisteredModel;
use segbench_policies::common::error::Result;
use segbench_policies::registry;
use segbench_policies::samples::TrainEpisode;
use segbench_policies::segdiff::recon::{cache_path, measure, read_cache};
use segbench_policies::segdiff::SegDiffModel;

use crate::synthetic::{self, Job};

fn layout() -> ObsLayout {
    ObsLayout::from_sizes(&[
        ("eef_pos", 3),
        ("eef_quat", 4),
        ("gripper", 1),
        ("target", 3),
    ])
}

/// Episode `i`: a reach to a target in 8 steps, then the gripper closes (two keyposes).
fn episode(i: usize) -> TrainEpisode {
    let f = i as f32;
    let start = [0.1 * f - 0.15, 0.05 - 0.03 * f, 0.2];
    let target = [0.2 - 0.05 * f, 0.1 * f - 0.1, 0.05 + 0.02 * f];
    let (mut o, mut a) = (Vec::new(), Vec::new());
    let (mut pos, mut g) = (start, 0.0);
    for t in 0..12 {
        let mut v = pos.to_vec();
        v.extend([0.0, 0.0, 0.0, 1.0, g]);
        v.extend(target);
        o.push(v);
        let s = ((t + 1) as f32 / 8.0).min(1.0);
        pos = [0, 1, 2].map(|k| start[k] + s * (target[k] - start[k]));
        g = if t >= 8 { 1.0 } else { 0.0 };
        a.push(Action::new(pos, [0.0, 0.0, 0.0, 1.0], g));
    }
    TrainEpisode { obs: o, actions: a }
}

fn info(p: &dyn Policy) -> (f64, String, usize, usize, usize) {
    let v = p.info();
    (
        v["delta"].as_f64().unwrap(),
        v["recon"]["source"].as_str().unwrap().to_string(),
        v["recon"]["inversion_steps"].as_u64().unwrap() as usize,
        v["recon"]["sampling_steps"].as_u64().unwrap() as usize,
        v["recon"]["samples"].as_u64().unwrap() as usize,
    )
}

fn steps(is: usize, ss: usize) -> Vec<(String, String)> {
    vec![
        ("inversion_steps".into(), is.to_string()),
        ("sampling_steps".into(), ss.to_string()),
    ]
}

#[test]
fn delta_is_measured_at_the_inference_steps_cached_and_equal_to_a_recomputation() {
    segbench_policies::set_compute_threads(1).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let weights = dir.path().join("model.safetensors");
    let episodes: Vec<TrainEpisode> = (0..4).map(episode).collect();
    let layout = layout();
    let entry = registry::lookup("segdiff").unwrap();
    // The quick profile (IS 10 / SS 10), every training sample in the statistics.
    let sets = vec![
        ("train_steps".to_string(), "30".to_string()),
        ("batch_size".to_string(), "8".to_string()),
        ("recon.max_samples".to_string(), "0".to_string()),
    ];
    let job = Job {
        entry,
        profile: "quick",
        sets: &sets,
        seed: 3,
    };
    synthetic::train(&job, &episodes, &layout, &weights).unwrap();
    let model = SegDiffModel::load(&weights, &Device::Cpu).unwrap();
    let stored = model.meta.recon.clone();
    assert_eq!((stored.inversion_steps, stored.sampling_steps), (10, 10));
    assert_eq!(stored.n, model.meta.train_samples, "full training set");

    let calls = std::cell::Cell::new(0);
    let reader = || -> Result<Vec<TrainEpisode>> {
        calls.set(calls.get() + 1);
        Ok(episodes.clone())
    };
    let data = LoadData {
        demos: Some(&reader),
    };

    // IS 10 / SS 10: the checkpoint's statistics, no demos read.
    let p = (entry.load)(&weights, &steps(10, 10), &Device::Cpu, &data).unwrap();
    let (d10, src, is, ss, n) = info(p.as_ref());
    assert_eq!((src.as_str(), is, ss, n), ("checkpoint", 10, 10, stored.n));
    assert_eq!(calls.get(), 0);
    let direct10 = measure(&model, &episodes, 10, 10).unwrap();
    assert_eq!(d10, f64::from(direct10.max), "stored delta = recomputation");

    // IS 50 / SS 50: measured at load from the demos, over every sample, and cached.
    let p = (entry.load)(&weights, &steps(50, 50), &Device::Cpu, &data).unwrap();
    let (d50, src, is, ss, n) = info(p.as_ref());
    assert_eq!((src.as_str(), is, ss, n), ("computed", 50, 50, stored.n));
    assert_eq!(calls.get(), 1);
    let direct50 = measure(&model, &episodes, 50, 50).unwrap();
    assert_eq!(
        d50,
        f64::from(direct50.max),
        "measured delta = recomputation"
    );
    assert_ne!(d10, d50, "delta follows IS / SS");
    let cached = read_cache(&cache_path(&weights)).unwrap();
    assert_eq!(cached.len(), 1);
    assert_eq!(cached[0].stats, direct50);

    // Again: from the cache, without reading the demos, even with none given.
    let p = (entry.load)(&weights, &steps(50, 50), &Device::Cpu, &LoadData::default()).unwrap();
    let (again, src, ..) = info(p.as_ref());
    assert_eq!((again, src.as_str()), (d50, "cache"));
    assert_eq!(calls.get(), 1);

    // A new pair with no demos and nothing cached is an error naming what would do.
    let e = match (entry.load)(&weights, &steps(20, 20), &Device::Cpu, &LoadData::default()) {
        Ok(_) => panic!("IS 20 / SS 20 loaded without demos"),
        Err(e) => e.to_string(),
    };
    assert!(e.contains("IS 20 / SS 20") && e.contains("--demos"), "{e}");
    // A fixed delta needs no statistics.
    let mut fixed = steps(20, 20);
    fixed.push(("delta".into(), "0.05".into()));
    let p = (entry.load)(&weights, &fixed, &Device::Cpu, &LoadData::default()).unwrap();
    assert_eq!(info(p.as_ref()).0, f64::from(0.05f32));

    // Demos other than the training ones are refused (another sample count).
    let fewer: Vec<TrainEpisode> = episodes[..2].to_vec();
    let wrong = || -> Result<Vec<TrainEpisode>> { Ok(fewer.clone()) };
    let e = match (entry.load)(
        &weights,
        &steps(20, 20),
        &Device::Cpu,
        &LoadData {
            demos: Some(&wrong),
        },
    ) {
        Ok(_) => panic!("loaded with the wrong demos"),
        Err(e) => e.to_string(),
    };
    assert!(e.contains("samples the model was trained on"), "{e}");
}
