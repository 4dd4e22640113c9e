//! Chain-of-Action training data (Zhang et al. 2025, "Data"; `baselines.md` 2.2): keyframes,
//! segments, and reversed keyframe-first action chains.
//!
//! Keyframes come from the PerAct rule of [`extract_keyposes_detailed`] (optionally with a
//! stop moved to its first stopped frame, as PerAct's own code marks it:
//! `keyframe_at_arrival`), then CoA's start rule: a
//! first keyframe earlier than `first_keyframe_min` (10) is replaced by frame 0, otherwise
//! frame 0 is prepended, so short approach moves do not make their own tiny segment. Our
//! one exception: a demo's only keyframe is kept even when early (a short reach would
//! otherwise have no segment; the authors' RLBench demos are always long).
//! Segments run from one keyframe to the next with both ends included. Training draws a
//! segment uniformly, then a start `t` uniformly among its frames but the last; the target
//! is `a_t ..= a_keyframe` REVERSED (keyframe first, the action after the current pose
//! last), zero-padded to the longest segment with a padding mask, and the observation is
//! `o_t`. Actions and the proprio state (end-effector pose and gripper, encoded the same
//! way) share one min-max normalised space, so the stop rule can compare them directly.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use segbench_core::rotation::quat_geodesic_distance;
use segbench_core::traj::{extract_keyposes_detailed, KeyposeConfig, KeyposeKind};
use segbench_core::{Action, ObsLayout};

use crate::codec::{encode, ENC_DIM};
use crate::common::error::{EngineError, Result};

/// One segment of one demonstration: frames `start ..= end`, `end` a keyframe.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Segment {
    /// Demonstration index.
    pub episode: usize,
    /// First frame (frame 0 or the previous keyframe).
    pub start: usize,
    /// The keyframe the segment ends at.
    pub end: usize,
}

impl Segment {
    /// Actions in the segment, both ends included.
    pub fn len(&self) -> usize {
        self.end - self.start + 1
    }

    /// Never true (segments hold at least two frames); for clippy's `len` convention.
    pub fn is_empty(&self) -> bool {
        false
    }
}

/// Is frame `t` at rest (position and orientation steps below the keypose thresholds)?
fn at_rest(actions: &[Action], t: usize, cfg: &KeyposeConfig) -> bool {
    if t == 0 {
        return false;
    }
    let (p0, p1) = (actions[t - 1].pos(), actions[t].pos());
    let lin = ((p1[0] - p0[0]).powi(2) + (p1[1] - p0[1]).powi(2) + (p1[2] - p0[2]).powi(2)).sqrt();
    let ang = quat_geodesic_distance(actions[t - 1].quat(), actions[t].quat());
    lin < cfg.linear_speed_threshold && ang < cfg.angular_speed_threshold
}

/// Keyframes of one demonstration with CoA's start rule applied: starts with 0, strictly
/// increasing, the PerAct keyposes after it. With `at_arrival` a stop keypose moves to the
/// first frame of its stopped run. A first keyframe before `first_keyframe_min` is
/// replaced by 0 unless it is the only one.
pub fn coa_keyframes(
    actions: &[Action],
    cfg: &KeyposeConfig,
    first_keyframe_min: usize,
    at_arrival: bool,
) -> Result<Vec<usize>> {
    let detailed = extract_keyposes_detailed(actions, cfg)
        .map_err(|e| EngineError::invalid("keyframes", e, "a demonstration with keyposes"))?;
    let mut keys = Vec::with_capacity(detailed.len());
    for k in detailed {
        let mut i = k.index;
        if at_arrival && k.kind == KeyposeKind::Stop {
            // PerAct marks a stop at its first stopped frame (a refractory buffer then
            // suppresses the dwell); our extractor at its last. Arrival puts the dwell
            // frames, which look alike, in the next segment instead of labelling all but
            // the last of them "stay here".
            let floor = keys.last().map_or(1, |&p: &usize| p + 1);
            while i > floor && at_rest(actions, i - 1, cfg) {
                i -= 1;
            }
        }
        keys.push(i);
    }
    // A one-frame demo reports frame 0 itself; frame 0 is the start, not a keyframe.
    keys.retain(|&k| k != 0);
    match keys.first() {
        // The demo's only keyframe is its goal, never a spurious early stop: keep it (a
        // short demo would otherwise have no segment at all; RLBench demos never are).
        Some(&k) if k < first_keyframe_min && keys.len() > 1 => keys[0] = 0,
        _ => keys.insert(0, 0),
    }
    Ok(keys)
}

/// Every demonstration's segments, and the chain length: `cap` when given (a longer
/// segment is an error naming the demo), else the longest segment. A demo without a
/// segment (no keyframe after its start) is an error naming it.
pub fn build_segments(
    demos: &[Vec<Action>],
    cfg: &KeyposeConfig,
    first_keyframe_min: usize,
    at_arrival: bool,
    cap: usize,
) -> Result<(Vec<Segment>, usize)> {
    let mut segments = Vec::new();
    for (i, actions) in demos.iter().enumerate() {
        let keys = coa_keyframes(actions, cfg, first_keyframe_min, at_arrival)
            .map_err(|e| EngineError::invalid(format!("demonstration {i}"), e, "keyframes"))?;
        if keys.len() < 2 {
            return Err(EngineError::invalid(
                format!("demonstration {i}"),
                format!("no keyframe after frame 0 ({} frames)", actions.len()),
                "a demonstration with at least one keyframe (CoA predicts toward it)",
            ));
        }
        for w in keys.windows(2) {
            let s = Segment {
                episode: i,
                start: w[0],
                end: w[1],
            };
            if cap > 0 && s.len() > cap {
                return Err(EngineError::invalid(
                    format!("demonstration {i}"),
                    format!(
                        "a segment of {} actions (frames {}..={})",
                        s.len(),
                        s.start,
                        s.end
                    ),
                    format!("segments of at most max_chain_len = {cap} actions"),
                ));
            }
            segments.push(s);
        }
    }
    let longest =
        segments.iter().map(Segment::len).max().ok_or_else(|| {
            EngineError::invalid("demonstrations", 0, "at least one demonstration")
        })?;
    Ok((segments, if cap > 0 { cap } else { longest }))
}

/// The reversed, zero-padded chain of `seg` from frame `seg.start + idx`: `n * ENC_DIM`
/// values `[a_end, ..., a_t, 0, ...]` and `n` mask values (1 = real step), from per-frame
/// encoded actions `enc` of the segment's demonstration.
pub fn chain_target(enc: &[f32], seg: &Segment, idx: usize, n: usize) -> (Vec<f32>, Vec<f32>) {
    let t = seg.start + idx;
    let len = seg.end + 1 - t;
    let mut target = vec![0.0; n * ENC_DIM];
    let mut mask = vec![0.0; n];
    for (i, frame) in (t..=seg.end).rev().enumerate().take(n) {
        target[i * ENC_DIM..(i + 1) * ENC_DIM]
            .copy_from_slice(&enc[frame * ENC_DIM..(frame + 1) * ENC_DIM]);
        mask[i] = 1.0;
    }
    debug_assert!(len <= n || mask.iter().all(|&m| m == 1.0));
    (target, mask)
}

/// Multi-token-prediction targets of a chain: `T[i, j] = seq[i + j]` for `j < heads`,
/// `n * heads * ENC_DIM` values and an `n * heads` mask (0 past the chain's end).
pub fn mtp_targets(seq: &[f32], mask: &[f32], heads: usize) -> (Vec<f32>, Vec<f32>) {
    let n = mask.len();
    let mut t = vec![0.0; n * heads * ENC_DIM];
    let mut m = vec![0.0; n * heads];
    for i in 0..n {
        for j in 0..heads {
            let src = i + j;
            if src < n && mask[src] > 0.0 {
                let dst = (i * heads + j) * ENC_DIM;
                t[dst..dst + ENC_DIM].copy_from_slice(&seq[src * ENC_DIM..(src + 1) * ENC_DIM]);
                m[i * heads + j] = 1.0;
            }
        }
    }
    (t, m)
}

/// Draws `(segment, idx)`: a segment uniformly, then a start uniformly among its frames but
/// the keyframe (CoA samples per segment, not per timestep).
pub fn draw(rng: &mut ChaCha8Rng, segments: &[Segment]) -> (usize, usize) {
    let s = rng.random_range(0..segments.len());
    let idx = rng.random_range(0..segments[s].len() - 1);
    (s, idx)
}

/// Where the proprio state sits in an observation: end-effector position and quaternion
/// (xyzw), and the 0..1 gripper closure when the task reports one.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProprioMap {
    /// Start of the 3 position values.
    pub pos: usize,
    /// Start of the 4 quaternion values.
    pub quat: usize,
    /// Index of the gripper closure; `None` (robosuite's finger positions have no 0..1
    /// closure) encodes the gripper as open.
    pub gripper: Option<usize>,
}

impl ProprioMap {
    /// Finds the fields (`eef_pos` / `robot0_eef_pos`, `eef_quat` / `robot0_eef_quat`,
    /// `gripper` of width 1) in the layout.
    pub fn from_layout(layout: &ObsLayout, obs_dim: usize) -> Result<Self> {
        let find = |names: &[&str], len: usize| {
            names.iter().find_map(|n| {
                layout
                    .field(n)
                    .ok()
                    .filter(|f| f.len == len && f.start + f.len <= obs_dim)
                    .map(|f| f.start)
            })
        };
        let missing = |what: &str| {
            EngineError::invalid(
                "observation layout",
                format!(
                    "no {what} (fields: {})",
                    layout
                        .fields
                        .iter()
                        .map(|f| f.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
                "a layout with eef_pos (3) and eef_quat (4), the proprio state CoA embeds",
            )
        };
        Ok(ProprioMap {
            pos: find(&["eef_pos", "robot0_eef_pos"], 3).ok_or_else(|| missing("eef_pos"))?,
            quat: find(&["eef_quat", "robot0_eef_quat"], 4).ok_or_else(|| missing("eef_quat"))?,
            gripper: find(&["gripper"], 1),
        })
    }

    /// The proprio state of one observation, encoded like an action (unnormalised).
    pub fn encode(&self, obs: &[f32]) -> [f32; ENC_DIM] {
        let p = [obs[self.pos], obs[self.pos + 1], obs[self.pos + 2]];
        let q = [
            obs[self.quat],
            obs[self.quat + 1],
            obs[self.quat + 2],
            obs[self.quat + 3],
        ];
        let g = self.gripper.map_or(0.0, |i| obs[i]);
        encode(&Action::new(p, q, g))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn line(n: usize) -> Vec<Action> {
        (0..n)
            .map(|t| Action::new([0.01 * t as f32, 0.0, 0.1], [0.0, 0.0, 0.0, 1.0], 0.0))
            .collect()
    }

    #[test]
    fn first_keyframe_before_10_is_replaced_else_zero_is_prepended() {
        // Moving along x, stopping at frame 4 (held), then moving again to the end.
        let mut a = line(5);
        a.extend(std::iter::repeat_n(a[4], 4));
        for t in 1..=15 {
            a.push(Action::new(
                [0.04 + 0.01 * t as f32, 0.0, 0.1],
                [0.0, 0.0, 0.0, 1.0],
                0.0,
            ));
        }
        let cfg = KeyposeConfig::default();
        let raw = segbench_core::traj::extract_keyposes(&a, &cfg).unwrap();
        // Our extractor ends the stop at its last held frame (8); PerAct at its first (5).
        assert_eq!(raw, vec![8, a.len() - 1]);
        for arrival in [false, true] {
            let k = coa_keyframes(&a, &cfg, 10, arrival).unwrap();
            assert_eq!(k, vec![0, raw[1]]);
        }
        // With a lower threshold the early keyframe survives and 0 is prepended.
        let k = coa_keyframes(&a, &cfg, 3, false).unwrap();
        assert_eq!(k, vec![0, 8, raw[1]]);
        let k = coa_keyframes(&a, &cfg, 3, true).unwrap();
        assert_eq!(k, vec![0, 5, raw[1]]);
        // A demo whose only keyframe is early keeps it (its goal).
        assert_eq!(coa_keyframes(&line(6), &cfg, 10, true).unwrap(), vec![0, 5]);
        // A demo without any keyframe has no segment: an error naming it.
        let none = KeyposeConfig {
            include_last: false,
            ..cfg
        };
        let err = build_segments(&[line(6), line(30)], &none, 10, true, 0)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("demonstration 0") && err.contains("no keyframe"),
            "{err}"
        );
    }

    #[test]
    fn segments_include_both_ends_and_respect_the_cap() {
        let cfg = KeyposeConfig::default();
        let (segs, n) = build_segments(&[line(30), line(21)], &cfg, 10, true, 0).unwrap();
        assert_eq!(
            segs,
            vec![
                Segment {
                    episode: 0,
                    start: 0,
                    end: 29
                },
                Segment {
                    episode: 1,
                    start: 0,
                    end: 20
                },
            ]
        );
        assert_eq!((segs[0].len(), n), (30, 30));
        assert_eq!(
            build_segments(&[line(21)], &cfg, 10, true, 40).unwrap().1,
            40
        );
        let err = build_segments(&[line(21), line(30)], &cfg, 10, true, 25)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("demonstration 1") && err.contains("30 actions"),
            "{err}"
        );
    }

    #[test]
    fn targets_are_reversed_and_padded() {
        // Hand-made segment: frames 2..=5 of a 7-frame demo, encoded value = frame index.
        let enc: Vec<f32> = (0..7)
            .flat_map(|f| std::iter::repeat_n(f as f32, ENC_DIM))
            .collect();
        let seg = Segment {
            episode: 0,
            start: 2,
            end: 5,
        };
        let (t, m) = chain_target(&enc, &seg, 1, 6);
        let firsts: Vec<f32> = t.chunks(ENC_DIM).map(|r| r[0]).collect();
        assert_eq!(firsts, vec![5.0, 4.0, 3.0, 0.0, 0.0, 0.0]);
        assert_eq!(m, vec![1.0, 1.0, 1.0, 0.0, 0.0, 0.0]);
        let (mt, mm) = mtp_targets(&t, &m, 2);
        let firsts: Vec<f32> = mt.chunks(ENC_DIM).map(|r| r[0]).collect();
        // Row i: (seq[i], seq[i + 1]).
        assert_eq!(&firsts[..6], &[5.0, 4.0, 4.0, 3.0, 3.0, 0.0]);
        assert_eq!(&mm[..6], &[1.0, 1.0, 1.0, 1.0, 1.0, 0.0]);
        assert!(mm[6..].iter().all(|&v| v == 0.0));
        // Draws never start at the keyframe itself.
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        for _ in 0..200 {
            let (s, idx) = draw(&mut rng, &[seg]);
            assert!(s == 0 && idx < 3);
        }
    }
}
