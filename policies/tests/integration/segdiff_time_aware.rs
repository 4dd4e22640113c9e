//! SegDiff's time-aware buffer update (issue 15's L study): the option adds a time-to-go
//! channel to the modelled trajectories and nothing else. A literal model's config
//! serialises without the field (content keys of existing jobs unchanged) and reports no
//! duration; a time-aware model has one more value per point, learns the demos' durations
//! and reports its predicted remaining duration and the phase speeds every step.

use candle_core::Device;
use segbench_core::{Action, ObsHistory, ObsLayout, Observation};
use segbench_policies::api::RegisteredModel;
use segbench_policies::codec::ENC_DIM;
use segbench_policies::fit::FitRequest;
use segbench_policies::registry;
use segbench_policies::samples::TrainEpisode;
use segbench_policies::segdiff::fit::measure_fit;
use segbench_policies::segdiff::speed::telemetry_key;
use segbench_policies::segdiff::{BufferUpdate, SegDiffModel};

use crate::synthetic::{self, Job};

fn layout() -> ObsLayout {
    ObsLayout::from_sizes(&[("eef_pos", 3), ("eef_quat", 4), ("gripper", 1)])
}

fn obs(pos: [f32; 3], g: f32) -> Vec<f32> {
    let mut v = pos.to_vec();
    v.extend([0.0, 0.0, 0.0, 1.0, g]);
    v
}

/// Episode `i`: 16 steps along x at 1 cm per step, then the gripper closes for 4 steps
/// (keyposes at the toggle and at the end; the first segment is 16 steps long).
fn episode(i: usize) -> TrainEpisode {
    let y = 0.02 * i as f32;
    let (mut o, mut a) = (Vec::new(), Vec::new());
    let mut pos = [0.0, y, 0.2];
    for t in 0..20 {
        let g = if t >= 16 { 1.0 } else { 0.0 };
        o.push(obs(pos, if t > 16 { 1.0 } else { 0.0 }));
        pos = [(0.01 * (t + 1) as f32).min(0.16), y, 0.2];
        a.push(Action::new(pos, [0.0, 0.0, 0.0, 1.0], g));
    }
    TrainEpisode { obs: o, actions: a }
}

fn train(dir: &std::path::Path, update: &str, steps: &str) -> SegDiffModel {
    let episodes: Vec<TrainEpisode> = (0..4).map(episode).collect();
    let layout = layout();
    let weights = dir.join(update).join("model.safetensors");
    std::fs::create_dir_all(weights.parent().unwrap()).unwrap();
    let sets = vec![
        ("train_steps".to_string(), steps.to_string()),
        ("batch_size".to_string(), "16".to_string()),
        ("buffer_update".to_string(), update.to_string()),
    ];
    let job = Job {
        entry: registry::lookup("segdiff").unwrap(),
        profile: "quick",
        sets: &sets,
        seed: 1,
    };
    synthetic::train(&job, &episodes, &layout, &weights).unwrap();
    SegDiffModel::load(&weights, &Device::Cpu).unwrap()
}

#[test]
fn time_aware_models_predict_durations_and_literal_configs_are_unchanged() {
    segbench_policies::set_compute_threads(1).unwrap();
    let dir = tempfile::tempdir().unwrap();

    let literal = train(dir.path(), "literal", "3");
    assert_eq!(literal.meta.config.buffer_update, BufferUpdate::Literal);
    assert_eq!(literal.model.spec.shape.action_dim, ENC_DIM);
    let json = serde_json::to_string(&literal.meta.config).unwrap();
    assert!(!json.contains("buffer_update"), "{json}");
    // The demos' speed profile is recorded: 1 cm per step while moving.
    let demo = literal.meta.demo_speed.clone().expect("demo speeds");
    assert!((demo.mean_m_per_step[1] - 0.01).abs() < 1e-6, "{demo:?}");

    let timed = train(dir.path(), "time_aware", "400");
    assert_eq!(timed.meta.config.buffer_update, BufferUpdate::TimeAware);
    assert_eq!(timed.model.spec.shape.action_dim, ENC_DIM + 1);
    let json = serde_json::to_string(&timed.meta.config).unwrap();
    assert!(json.contains("\"buffer_update\":\"time_aware\""), "{json}");

    // The fit probe (`segdiff::fit`) reports a duration error for time-aware models only;
    // trained 400 steps, the model's keyposes and remaining durations are much closer to
    // the demos' than those of the same model trained 3 steps.
    let episodes: Vec<TrainEpisode> = (0..4).map(episode).collect();
    let req = FitRequest::default();
    let barely = train(&dir.path().join("barely"), "time_aware", "3");
    let timed_fit = measure_fit(&timed, &episodes, &req).unwrap();
    let barely_fit = measure_fit(&barely, &episodes, &req).unwrap();
    let literal_fit = measure_fit(&literal, &episodes, &req).unwrap();
    assert!(literal_fit.metric("duration_steps").is_none());
    let bias = timed_fit
        .metric("duration_bias_steps")
        .expect("signed duration error");
    assert!(bias.mean.abs() <= timed_fit.metric("duration_steps").unwrap().mean);
    assert_eq!(
        timed_fit.samples, 76,
        "4 demos x the 19 frames before their last keypose"
    );
    let mean = |f: &segbench_policies::fit::FitReport, m: &str| f.metric(m).unwrap().mean;
    for m in ["duration_steps", "keypose_pos_mm"] {
        assert_eq!(timed_fit.metric(m).unwrap().n, 76);
        assert!(
            mean(&timed_fit, m) < 0.7 * mean(&barely_fit, m),
            "{m}: trained {timed_fit:?} vs barely trained {barely_fit:?}"
        );
    }

    // Roll the time-aware policy forward on a kinematic arm that reaches each command.
    let mut policy = timed.into_runtime(Default::default()).unwrap();
    use segbench_core::Policy;
    policy.reset(1, 0).unwrap();
    policy.reset_slot(0, 7).unwrap();
    let mut pos = [0.0, 0.03, 0.2];
    let mut hist = ObsHistory {
        frames: vec![Observation::new(obs(pos, 0.0))],
    };
    let mut durations = Vec::new();
    let mut speeds = 0;
    for _ in 0..6 {
        let a = policy.act(std::slice::from_ref(&hist)).unwrap();
        let t = &policy.telemetry()[0];
        if let Some(d) = t.values.get("duration_steps") {
            durations.push(*d);
        }
        speeds += (0..4)
            .filter(|&b| t.values.contains_key(&telemetry_key(b)))
            .count();
        pos = a[0].pos();
        hist.frames = vec![Observation::new(obs(pos, 0.0))];
    }
    assert!(speeds >= 4, "a phase speed every step after the first");
    // At the start the demos have 16 steps to go; the model's estimate is in that range
    // and counts down as the arm advances.
    assert!(durations.len() >= 5, "{durations:?}");
    assert!(
        durations[0] > 8.0 && durations[0] < 24.0,
        "predicted remaining duration at the start: {durations:?}"
    );
    assert!(
        durations.last().unwrap() < &durations[0],
        "the remaining duration does not count down: {durations:?}"
    );
}
