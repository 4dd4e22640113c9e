//! Conformance of every registered policy (`registry::POLICIES`): each one trains a few
//! steps on a tiny synthetic dataset, saves, loads through the registry, acts
//! deterministically for a seed, gives the same actions batched over N slots as in N
//! single-slot runs, rejects a checkpoint of another policy, and rejects unknown inference
//! overrides. A new policy passes these without changes to this file as long as its config
//! accepts the registry-wide `train_steps` and `batch_size` keys.

use std::path::PathBuf;
use std::sync::OnceLock;

use crate::synthetic::{self, Job};
use candle_core::Device;
use segbench_core::{Action, ObsHistory, ObsLayout, Observation, Policy};
use segbench_policies::registry::{self, POLICIES};
use segbench_policies::samples::TrainEpisode;

/// Observation layout of the synthetic task: proprioception plus a target position.
fn layout() -> ObsLayout {
    ObsLayout::from_sizes(&[
        ("eef_pos", 3),
        ("eef_quat", 4),
        ("gripper", 1),
        ("target", 3),
    ])
}

const QUAT: [f32; 4] = [0.0, 0.0, 0.0, 1.0];

fn obs(pos: [f32; 3], gripper: f32, target: [f32; 3]) -> Vec<f32> {
    let mut v = pos.to_vec();
    v.extend(QUAT);
    v.push(gripper);
    v.extend(target);
    v
}

/// Episode `i`: a straight line from a start to a target in 8 steps, then the gripper
/// closes and the pose is held for 4 steps (a keypose at the toggle and at the end).
fn episode(i: usize) -> TrainEpisode {
    let f = i as f32;
    let start = [0.1 * f - 0.15, 0.05 - 0.03 * f, 0.2];
    let target = [0.2 - 0.05 * f, 0.1 * f - 0.1, 0.05 + 0.02 * f];
    let mut pos = start;
    let mut gripper = 0.0;
    let (mut o, mut a) = (Vec::new(), Vec::new());
    for t in 0..12 {
        o.push(obs(pos, gripper, target));
        let s = ((t + 1) as f32 / 8.0).min(1.0);
        let p = [0, 1, 2].map(|k| start[k] + s * (target[k] - start[k]));
        let g = if t >= 8 { 1.0 } else { 0.0 };
        a.push(Action::new(p, QUAT, g));
        pos = p;
        gripper = g;
    }
    TrainEpisode { obs: o, actions: a }
}

/// Training overrides of a conformance case, `(key, value)`.
type Sets = &'static [(&'static str, &'static str)];

/// Extra `(policy, profile, sets)` cases of the conformance checks.
const EXTRA_PROFILES: &[(&str, &str, Sets)] = &[
    ("dp", "quick_awe", &[]),
    // SegDiff's time-aware buffer update adds a channel to the trajectories it models.
    ("segdiff", "quick", &[("buffer_update", "time_aware")]),
];

struct Trained {
    _dir: tempfile::TempDir,
    weights: Vec<(&'static str, PathBuf)>,
}

/// Every registered policy trained once (3 steps) and saved; shared by the tests.
fn trained() -> &'static Trained {
    static CELL: OnceLock<Trained> = OnceLock::new();
    CELL.get_or_init(|| {
        segbench_policies::set_compute_threads(1).expect("one compute thread");
        let dir = tempfile::tempdir().expect("temp dir");
        let episodes: Vec<TrainEpisode> = (0..4).map(episode).collect();
        let layout = layout();
        let sets = vec![
            ("train_steps".to_string(), "3".to_string()),
            ("batch_size".to_string(), "8".to_string()),
        ];
        let mut weights = Vec::new();
        // Every registered policy at its `quick` profile, plus the profiles that change how
        // a policy trains (DP+AWE relabels the demos with AWE waypoints).
        let none: Sets = &[];
        let cases = POLICIES
            .iter()
            .map(|p| (p, "quick", none))
            .chain(EXTRA_PROFILES.iter().map(|&(name, profile, extra)| {
                (registry::lookup(name).expect("registered"), profile, extra)
            }));
        for (i, (p, profile, extra)) in cases.enumerate() {
            let out = dir
                .path()
                .join(format!("{i}-{}-{profile}", p.name))
                .join("model.safetensors");
            let mut sets = sets.clone();
            sets.extend(extra.iter().map(|&(k, v)| (k.to_string(), v.to_string())));
            std::fs::create_dir_all(out.parent().unwrap()).unwrap();
            let job = Job {
                entry: p,
                profile,
                sets: &sets,
                seed: 5,
            };
            let res = synthetic::train(&job, &episodes, &layout, &out)
                .unwrap_or_else(|e| panic!("training `{}` ({profile}) failed: {e}", p.name));
            assert_eq!(res.weights, out);
            assert!(
                out.exists() && out.with_extension("json").exists(),
                "{}",
                p.name
            );
            weights.push((p.name, out));
        }
        Trained { _dir: dir, weights }
    })
}

fn load(weights: &std::path::Path, overrides: &[(String, String)]) -> Box<dyn Policy> {
    registry::load_checkpoint_policy(weights, overrides, &Device::Cpu)
        .unwrap_or_else(|e| panic!("loading {}: {e}", weights.display()))
}

/// A kinematic stand-in for an environment: the end effector moves toward the commanded
/// position by at most 4 cm per step and the gripper follows its command.
#[derive(Clone)]
struct Sim {
    pos: [f32; 3],
    gripper: f32,
    target: [f32; 3],
    history: ObsHistory,
}

impl Sim {
    fn new(i: usize) -> Self {
        let f = i as f32;
        let pos = [0.05 * f - 0.1, 0.02 * f, 0.18];
        let target = [0.1 - 0.04 * f, 0.03 * f, 0.1];
        let first = Observation::new(obs(pos, 0.0, target));
        Sim {
            pos,
            gripper: 0.0,
            target,
            history: ObsHistory {
                frames: vec![first],
            },
        }
    }

    fn step(&mut self, a: &Action) {
        let p = a.pos();
        let d: Vec<f32> = (0..3).map(|k| p[k] - self.pos[k]).collect();
        let n = d.iter().map(|v| v * v).sum::<f32>().sqrt();
        let s = if n > 0.04 { 0.04 / n } else { 1.0 };
        for (x, dk) in self.pos.iter_mut().zip(&d) {
            *x += s * dk;
        }
        self.gripper = a.gripper();
        self.history
            .frames
            .push(Observation::new(obs(self.pos, self.gripper, self.target)));
        if self.history.frames.len() > 4 {
            self.history.frames.remove(0);
        }
    }
}

const STEPS: usize = 7;

/// Runs `sims.len()` slots in lockstep from episode seeds `seeds`; returns every slot's actions.
fn rollout(policy: &mut dyn Policy, sims: &mut [Sim], seeds: &[u64]) -> Vec<Vec<Action>> {
    policy.reset(sims.len(), 999).unwrap();
    for (i, &s) in seeds.iter().enumerate() {
        policy.reset_slot(i, s).unwrap();
    }
    let mut out = vec![Vec::new(); sims.len()];
    for _ in 0..STEPS {
        let hist: Vec<ObsHistory> = sims.iter().map(|s| s.history.clone()).collect();
        let actions = policy.act(&hist).unwrap();
        assert_eq!(actions.len(), sims.len());
        assert_eq!(policy.telemetry().len(), sims.len(), "{}", policy.name());
        for ((sim, a), o) in sims.iter_mut().zip(&actions).zip(out.iter_mut()) {
            assert!(a.check_finite().is_ok(), "{}: {a:?}", policy.name());
            sim.step(a);
            o.push(*a);
        }
    }
    out
}

fn bits(actions: &[Action]) -> Vec<u32> {
    actions.iter().flat_map(|a| a.0.map(f32::to_bits)).collect()
}

#[test]
fn every_policy_trains_saves_loads_and_acts_deterministically() {
    let t = trained();
    assert_eq!(t.weights.len(), POLICIES.len() + EXTRA_PROFILES.len());
    for (name, w) in &t.weights {
        assert_eq!(registry::checkpoint_policy_name(w).unwrap(), *name);
        let mut a = load(w, &[]);
        let mut b = load(w, &[]);
        assert_eq!(a.name(), *name);
        assert!(a.n_obs_steps() >= 1);
        let ra = rollout(a.as_mut(), &mut [Sim::new(0)], &[42]);
        let rb = rollout(b.as_mut(), &mut [Sim::new(0)], &[42]);
        assert_eq!(
            bits(&ra[0]),
            bits(&rb[0]),
            "{name}: same seed, different actions"
        );
        // Re-running the same policy object after a reset reproduces the episode too.
        let rc = rollout(a.as_mut(), &mut [Sim::new(0)], &[42]);
        assert_eq!(
            bits(&ra[0]),
            bits(&rc[0]),
            "{name}: reset does not restore the episode"
        );
        // act before reset and a wrong batch size are errors, not panics.
        let mut fresh = load(w, &[]);
        assert!(fresh.act(&[Sim::new(0).history]).is_err(), "{name}");
        fresh.reset(2, 0).unwrap();
        assert!(fresh.act(&[Sim::new(0).history]).is_err(), "{name}");
        assert!(fresh.reset_slot(5, 0).is_err(), "{name}");
    }
}

/// Largest absolute difference between two action sequences.
fn max_diff(a: &[Action], b: &[Action]) -> f32 {
    a.iter()
        .zip(b)
        .flat_map(|(x, y)| x.0.iter().zip(y.0.iter()).map(|(u, v)| (u - v).abs()))
        .fold(0.0, f32::max)
}

#[test]
fn batched_act_equals_single_slot_calls() {
    let t = trained();
    let seeds = [11u64, 12, 13];
    for (name, w) in &t.weights {
        let mut batched = load(w, &[]);
        let mut sims: Vec<Sim> = (0..seeds.len()).map(Sim::new).collect();
        let rb = rollout(batched.as_mut(), &mut sims, &seeds);
        for (i, &s) in seeds.iter().enumerate() {
            let mut single = load(w, &[]);
            let rs = rollout(single.as_mut(), &mut [Sim::new(i)], &[s]);
            // Rows of a batched matrix product are not guaranteed to be summed in the same
            // order as a one-row product (the gemm kernels block differently by row
            // count), so equality is asserted to 1e-5 rather than bit for bit.
            let d = max_diff(&rb[i], &rs[0]);
            assert!(
                d <= 1e-5,
                "{name}: slot {i} batched vs single differ by {d}"
            );
        }
    }
}

#[test]
fn a_checkpoint_does_not_load_as_another_policy() {
    let t = trained();
    for (name, w) in &t.weights {
        for other in POLICIES.iter().filter(|p| p.name != *name) {
            let err = match (other.load)(w, &[], &Device::Cpu, &Default::default()) {
                Ok(_) => panic!("`{name}` checkpoint loaded as `{}`", other.name),
                Err(e) => e.to_string(),
            };
            assert!(err.contains(name), "{}: {err}", other.name);
        }
    }
}

#[test]
fn unknown_inference_overrides_are_errors() {
    let t = trained();
    for (name, w) in &t.weights {
        let bad = vec![("no_such_knob".to_string(), "1".to_string())];
        let err = match registry::load_checkpoint_policy(w, &bad, &Device::Cpu) {
            Ok(_) => panic!("{name} accepted an unknown override"),
            Err(e) => e.to_string(),
        };
        assert!(err.contains("no_such_knob"), "{name}: {err}");
    }
}

#[test]
fn every_policy_resolves_its_profiles_with_the_seed() {
    for p in POLICIES {
        let sets = vec![("batch_size".to_string(), "16".to_string())];
        let v = (p.resolve)("quick", None, &sets, 7).unwrap();
        assert_eq!(v["batch_size"], 16, "{}", p.name);
        assert!(v.to_string().contains("\"seed\":7"), "{}: {v}", p.name);
        (p.resolve)("paper", None, &[], 0).unwrap();
        let err = (p.resolve)("quick", None, &[("nope".into(), "1".into())], 0)
            .unwrap_err()
            .to_string();
        assert!(err.contains("nope"), "{}: {err}", p.name);
        assert!((p.resolve)("no_such_profile", None, &[], 0).is_err());
    }
}

/// The registry-wide budget keys are bounded for every policy, and a value out of range is
/// an error naming the key, the value and the range, at resolution (before any data is read).
#[test]
fn every_policy_bounds_its_training_budget() {
    use segbench_policies::api::{MAX_BATCH_SIZE, MAX_TRAIN_STEPS};
    for p in POLICIES {
        let resolve = |k: &str, v: &str| (p.resolve)("quick", None, &[(k.into(), v.into())], 0);
        resolve("train_steps", &MAX_TRAIN_STEPS.to_string()).unwrap();
        for bad in ["0", "1000000000000"] {
            let err = resolve("train_steps", bad).unwrap_err().to_string();
            assert!(
                err.contains("train_steps") && err.contains(bad) && err.contains("10000000"),
                "{}: {err}",
                p.name
            );
        }
        let too_big = (MAX_BATCH_SIZE + 1).to_string();
        for bad in ["0", too_big.as_str()] {
            let err = resolve("batch_size", bad).unwrap_err().to_string();
            assert!(
                err.contains("batch_size") && err.contains(bad) && err.contains("65536"),
                "{}: {err}",
                p.name
            );
        }
    }
}

/// Truncates every `obs_norm` normaliser in a sidecar to its first dimension (consistent
/// lengths, so only a width check can catch it).
fn shorten_obs_norm(v: &mut serde_json::Value) -> usize {
    let mut n = 0;
    match v {
        serde_json::Value::Object(m) => {
            for (k, x) in m.iter_mut() {
                if k == "obs_norm" {
                    if let serde_json::Value::Object(norm) = x {
                        for arr in norm.values_mut() {
                            if let serde_json::Value::Array(a) = arr {
                                a.truncate(1);
                            }
                        }
                        n += 1;
                    }
                } else {
                    n += shorten_obs_norm(x);
                }
            }
        }
        serde_json::Value::Array(a) => {
            for x in a {
                n += shorten_obs_norm(x);
            }
        }
        _ => {}
    }
    n
}

/// A sidecar whose observation normaliser is narrower than the model's input fails to load,
/// naming it (issue 18: it used to be applied cyclically and evaluation "succeeded").
#[test]
fn a_normaliser_narrower_than_the_model_fails_to_load() {
    let t = trained();
    let dir = tempfile::tempdir().unwrap();
    for (name, w) in &t.weights {
        let copy = dir.path().join(format!("{name}.safetensors"));
        std::fs::copy(w, &copy).unwrap();
        let mut side: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(w.with_extension("json")).unwrap())
                .unwrap();
        if shorten_obs_norm(&mut side) == 0 {
            continue; // a policy without an observation normaliser
        }
        // An edit on purpose: without its checksum field the sidecar is read unchecked.
        side.as_object_mut()
            .unwrap()
            .remove(segbench_policies::common::checkpoint::SIDECAR_SHA_FIELD);
        std::fs::write(copy.with_extension("json"), side.to_string()).unwrap();
        let err = match registry::load_checkpoint_policy(&copy, &[], &Device::Cpu) {
            Ok(_) => panic!("`{name}`: a 1-wide obs_norm loaded"),
            Err(e) => e.to_string(),
        };
        assert!(
            err.contains("obs_norm") || err.contains("normalizer widths"),
            "{name}: {err}"
        );
    }
}
