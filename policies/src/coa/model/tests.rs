//! Unit tests of the CoA model: the stop rule, memorising a chain under teacher forcing and
//! regenerating it with latent feedback, determinism from the seed, checkpoints, bad data,
//! and the policy's telemetry.

use super::*;
use crate::api::{entry, TrainRequest};
use crate::coa::batch::{chain_loss, ChainBatch, ChainGroup};
use crate::coa::samples::{chain_target, ProprioMap, Segment};
use crate::samples::TrainEpisode;
use segbench_core::{Action, ObsHistory, Observation, Policy};

const QUAT: [f32; 4] = [0.0, 0.0, 0.0, 1.0];

fn layout() -> ObsLayout {
    ObsLayout::from_sizes(&[
        ("eef_pos", 3),
        ("eef_quat", 4),
        ("gripper", 1),
        ("target", 3),
    ])
}

/// Demo `i`: 14 eased steps from a start to a target, then 4 held frames (one segment of
/// 18 actions ending at the last frame).
fn episode(i: usize) -> TrainEpisode {
    let f = i as f32;
    let start = [0.0, 0.05 * f, 0.2];
    let target = [0.15 - 0.1 * f, 0.1, 0.05 + 0.05 * f];
    let (mut obs, mut actions) = (Vec::new(), Vec::new());
    let mut pos = start;
    for t in 0..18 {
        let mut o = pos.to_vec();
        o.extend(QUAT);
        o.push(0.0);
        o.extend(target);
        obs.push(o);
        let s = ((t + 1) as f32 / 14.0).min(1.0);
        let e = s * (2.0 - s); // ease-out, as the scripted experts
        let p = [0, 1, 2].map(|k| start[k] + e * (target[k] - start[k]));
        actions.push(Action::new(p, QUAT, 0.0));
        pos = p;
    }
    TrainEpisode { obs, actions }
}

fn cfg(steps: u64, seed: u64) -> CoaConfig {
    let mut c = CoaConfig::quick();
    c.train_steps = steps;
    c.seed = seed;
    c.net.hidden_dim = 32;
    c.net.ff_dim = 64;
    c.net.dec_layers = 1;
    c.batch_size = 16;
    c
}

fn train(eps: &[TrainEpisode], c: &CoaConfig) -> CoaModel {
    train_coa(
        &TrainData {
            episodes: eps,
            task: "t",
            obs_layout: &layout(),
            dataset_hash: "h",
            device: &Device::Cpu,
        },
        c,
        &mut |_| {},
    )
    .unwrap()
}

#[test]
fn the_stop_rule_fires_where_a_straight_chain_returns_to_the_current_position() {
    let k = [0.6f32, -0.2, 0.3];
    let p = [-0.4f32, 0.3, 0.1];
    // Walking back from k through p in tenths of k - p.
    let at = |j: usize| [0, 1, 2].map(|d| k[d] + 0.1 * j as f32 * (p[d] - k[d]));
    let stop = (0..20).find(|&j| should_stop(&k, &at(j), &p, 0.01));
    assert_eq!(stop, Some(10));
    // Already at the keyframe: the one-action chain stops at once.
    assert!(should_stop(&k, &k, &[k[0] + 0.001, k[1], k[2]], 0.01));
    // A chain walking away from p (the far side of k) never stops by the rule.
    let away = |j: usize| [0, 1, 2].map(|d| k[d] - 0.1 * j as f32 * (p[d] - k[d]));
    assert!((1..40).all(|j| !should_stop(&k, &away(j), &p, 0.01)));
}

#[test]
fn teacher_forced_head_0_reproduces_a_memorised_chain_and_generation_follows_it() {
    let eps = vec![episode(0)];
    let mut c = cfg(600, 0);
    c.optim.lr_warmup_steps = 20;
    let mut curve = Vec::new();
    let m = train_coa(
        &TrainData {
            episodes: &eps,
            task: "t",
            obs_layout: &layout(),
            dataset_hash: "h",
            device: &Device::Cpu,
        },
        &c,
        &mut |p| curve.push(p.mean_loss),
    )
    .unwrap();
    assert!(m.meta.final_action_l1 < 0.03, "{curve:?}");
    // The full-segment chain from frame 0, normalised, keyframe first.
    let n = m.meta.tokens.chain_len;
    assert_eq!(n, 18);
    let mut enc = encode_all(&eps[0].actions);
    m.meta.act_norm.normalize_slice(&mut enc).unwrap();
    let seg = Segment {
        episode: 0,
        start: 0,
        end: 17,
    };
    for idx in [0, 6, 12] {
        let (seq, mask) = chain_target(&enc, &seg, idx, n);
        let pred = m.teacher_forced_actions(&eps[0].obs[idx], &seq).unwrap();
        let err = seq
            .iter()
            .zip(&pred)
            .enumerate()
            .filter(|(i, _)| mask[i / ENC_DIM] > 0.0)
            .map(|(_, (a, b))| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(err < 0.08, "start {idx}: max error {err}");
    }
    // Free generation from the first frame: keyframe first, ends near the start pose.
    let chain = &m.predict_chains(&eps[0].obs[0], n, Some(0.01)).unwrap()[0];
    let key = &chain.actions[(chain.len() - 1) * ENC_DIM..];
    let err = (0..3)
        .map(|d| (key[d] - enc[17 * ENC_DIM + d]).abs())
        .fold(0f32, f32::max);
    assert!(err < 0.1, "keyframe off by {err}");
    assert_eq!((chain.len(), chain.stop), (18, StopReason::Cap));
    // From frame 6 the demonstrated chain a_6 ..= a_17 has 12 actions; generation stops by
    // the rule once it is back level with the arm (one step behind a_6 at most).
    let chain = &m.predict_chains(&eps[0].obs[6], n, Some(0.01)).unwrap()[0];
    assert_eq!(chain.stop, StopReason::Rule);
    assert!(
        (12..=13).contains(&chain.len()),
        "chain of {} actions",
        chain.len()
    );
    // Without the stop rule the same chain runs to the cap; its keyframe-first prefix is
    // the stopped chain (the same decoding steps).
    let full = &m.predict_chains(&eps[0].obs[6], n, None).unwrap()[0];
    assert_eq!((full.len(), full.stop), (n, StopReason::Cap));
    let tail = &full.actions[(n - chain.len()) * ENC_DIM..];
    assert_eq!(tail, &chain.actions[..]);
}

#[test]
fn training_is_deterministic_from_the_seed_and_checkpoints_round_trip() {
    let eps: Vec<_> = (0..3).map(episode).collect();
    let mut c1 = cfg(4, 1);
    c1.net.dropout = 0.1;
    let a = train(&eps, &c1);
    let b = train(&eps, &c1);
    let mut c2 = c1.clone();
    c2.seed = 2;
    let c = train(&eps, &c2);
    assert_eq!(a.params.to_host().unwrap(), b.params.to_host().unwrap());
    assert_eq!(a.meta.final_loss.to_bits(), b.meta.final_loss.to_bits());
    assert_ne!(a.params.to_host().unwrap(), c.params.to_host().unwrap());
    let dir = tempfile::tempdir().unwrap();
    let w = dir.path().join("model.safetensors");
    a.save(&w).unwrap();
    let l = CoaModel::load(&w, &Device::Cpu).unwrap();
    assert_eq!(l.meta, a.meta);
    let o = eps[1].obs[3].clone();
    assert_eq!(
        a.predict_chains(&o, 18, Some(0.01)).unwrap(),
        l.predict_chains(&o, 18, Some(0.01)).unwrap()
    );
    assert!(a.predict_chains(&o[..5], 18, Some(0.01)).is_err());
    // The shared action / proprio space holds both.
    let p = ProprioMap::from_layout(&layout(), 11).unwrap();
    assert_eq!((p.pos, p.quat, p.gripper), (0, 3, Some(7)));
}

#[test]
fn bad_demonstrations_are_errors_naming_the_demo_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("model.safetensors");
    let e = entry::<CoaModel>("test");
    let run = |eps: &[TrainEpisode], sets: &[(String, String)]| {
        let req = TrainRequest {
            data: TrainData {
                episodes: eps,
                task: "t",
                obs_layout: &layout(),
                dataset_hash: "h",
                device: &Device::Cpu,
            },
            profile: "quick",
            config_toml: None,
            sets,
            seed: 0,
            out: &out,
        };
        (e.train)(&req, &mut |_| {})
            .map(|_| ())
            .unwrap_err()
            .to_string()
    };
    let cap = vec![("max_chain_len".to_string(), "12".to_string())];
    let err = run(&[episode(0), episode(1)], &cap);
    assert!(
        err.contains("demonstration 0") && err.contains("18 actions"),
        "{err}"
    );
    // Without the last frame as a keyframe a constant-speed demo has none.
    let mut flat = episode(2);
    for (t, a) in flat.actions.iter_mut().enumerate() {
        *a = Action::new([0.01 * t as f32, 0.0, 0.1], QUAT, 0.0);
    }
    let no_last = vec![("keypose.include_last".to_string(), "false".to_string())];
    let err = run(&[episode(0), flat], &no_last);
    assert!(
        err.contains("demonstration 1") && err.contains("no keyframe"),
        "{err}"
    );
    assert!(!out.exists() && !out.with_extension("json").exists());
}

#[test]
fn the_policy_reports_chain_stop_and_guard_telemetry() {
    let eps: Vec<_> = (0..2).map(episode).collect();
    let m = train(&eps, &cfg(3, 0));
    let mut p = CoaPolicy::new(m, CoaInference::default()).unwrap();
    p.reset(2, 7).unwrap();
    let hist = |o: &Vec<f32>| ObsHistory {
        frames: vec![Observation::new(o.clone())],
    };
    for t in 0..3 {
        let a = p
            .act(&[hist(&eps[0].obs[t]), hist(&eps[1].obs[t])])
            .unwrap();
        assert_eq!(a.len(), 2);
        for tel in p.telemetry() {
            let branch = tel.branch.as_deref().unwrap();
            assert!(branch == "stop_rule" || branch == "stop_cap", "{branch}");
            let len = tel.values["chain_len"];
            assert!((1.0..=18.0).contains(&len));
            for k in [
                "guard_advances",
                "ensemble_rows",
                "keyframe_reset",
                "inference_ms",
            ] {
                assert!(tel.values.contains_key(k), "{k}");
            }
        }
    }
    assert_eq!(p.chain_cap(), 18);
}

#[test]
fn a_keyframe_hold_repeats_the_executed_keyframe_then_starts_a_new_segment() {
    let eps: Vec<_> = (0..2).map(episode).collect();
    let m = train(&eps, &cfg(3, 0));
    let hold = 3;
    let inf = CoaInference {
        keyframe_hold: hold,
        // Never "arrived": the observation below does not move.
        keyframe_hold_tol: 0.0,
        ..CoaInference::default()
    };
    let mut p = CoaPolicy::new(m, inf).unwrap();
    p.reset(1, 7).unwrap();
    let hist = ObsHistory {
        frames: vec![Observation::new(eps[0].obs[0].clone())],
    };
    let mut steps = Vec::new();
    for _ in 0..60 {
        let a = p.act(std::slice::from_ref(&hist)).unwrap()[0];
        let tel = &p.telemetry()[0];
        let branch = tel.branch.clone().unwrap();
        let reset = tel.values.get("keyframe_reset").copied() == Some(1.0);
        steps.push((a, branch, reset));
    }
    let first = steps
        .iter()
        .position(|s| s.2)
        .expect("no keyframe reset in 60 steps: the test needs one");
    assert!(first + hold < steps.len());
    for s in &steps[first + 1..=first + hold] {
        assert_eq!(s.1, "keyframe_hold");
        assert_eq!(
            s.0, steps[first].0,
            "a held step must repeat the keyframe action"
        );
    }
    // Then a new segment's chain runs again.
    assert_ne!(steps[first + hold + 1].1, "keyframe_hold");
    // The default (0) never holds.
    assert!(CoaInference::default().keyframe_hold == 0);
}

#[test]
fn length_grouped_padding_gives_the_loss_of_padding_to_chain_len() {
    // Training pads each length group of a batch only to its longest chain; with the causal
    // decoder and zero-weight padding the loss must equal the one of a single group padded
    // to the network's chain_len.
    let eps: Vec<_> = (0..3).map(episode).collect();
    let c = cfg(1, 0);
    let model = train(&eps, &c);
    let n = model.meta.tokens.chain_len;
    let heads = c.net.mtp_heads;
    let lens = [2usize, 3, 5];
    assert!(
        lens[2] < n,
        "the test needs chains shorter than chain_len {n}"
    );
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let dev = Device::Cpu;
    let obs = crate::common::random::randn(&mut rng, &[3, 11], &dev).unwrap();
    let proprio = crate::common::random::randn(&mut rng, &[3, ENC_DIM], &dev).unwrap();
    let vals = crate::common::random::randn(&mut rng, &[3 * n * ENC_DIM], &dev)
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    // Row r's chain padded to `width`.
    let row = |r: usize, width: usize| {
        let mut seq = vec![0.0; width * ENC_DIM];
        let mut mask = vec![0.0; width];
        for i in 0..lens[r].min(width) {
            let src = (r * n + i) * ENC_DIM;
            seq[i * ENC_DIM..(i + 1) * ENC_DIM].copy_from_slice(&vals[src..src + ENC_DIM]);
            mask[i] = 1.0;
        }
        (seq, mask)
    };
    let loss = |groups: &[(std::ops::Range<usize>, usize)]| {
        let groups = groups
            .iter()
            .map(|(rows, width)| {
                let chains: Vec<_> = rows.clone().map(|r| row(r, *width)).collect();
                ChainGroup::from_rows(&chains, heads, &dev).unwrap()
            })
            .collect();
        let batch = ChainBatch {
            obs: obs.clone(),
            proprio: proprio.clone(),
            groups,
        };
        chain_loss(&model.net, &batch, &c, &mut Ctx::Eval)
            .map(|ts| ts.map(|t| t.to_scalar::<f32>().unwrap()))
    };
    let full = loss(&[(0..3, n)]).unwrap();
    for cut in [
        vec![(0..3, 5)],
        vec![(0..2, 3), (2..3, 5)],
        vec![(0..1, 2), (1..3, 5)],
    ] {
        let cut = loss(&cut).unwrap();
        for (f, k) in full.iter().zip(&cut) {
            assert!(
                (f - k).abs() <= 1e-6 * f.abs().max(1.0),
                "{full:?} vs {cut:?}"
            );
        }
    }
    // Cutting a real action off changes the loss; a chain longer than the network's is
    // refused.
    let short = loss(&[(0..2, 3), (2..3, 4)]).unwrap();
    assert!((short[0] - full[0]).abs() > 1e-6, "{short:?} vs {full:?}");
    assert!(loss(&[(0..3, n + 1)]).is_err());
}
