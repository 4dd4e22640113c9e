//! Speed diagnostics per segment phase: how fast the end effector moves at each stage of a
//! segment, for the demonstrations and for the policy's rollouts (issue 15's L study: does
//! the buffer run ahead of the demos far from the keypose and crawl near it?).
//!
//! A segment's phase at an observed end-effector position `p` is `1 - |p - k| / |s - k|`
//! clamped to [0, 1], with `s` the end effector at the segment's start and `k` the
//! keypose's commanded position: 0 at the start, 1 on the keypose. The speed of a step is
//! the distance the observed end effector moved since the previous step (metres per control
//! step). Observed positions, not commands: a sampled command jitters from step to step
//! (each prediction starts from fresh noise), and the controller filters that out, so the
//! commands' step lengths measure jitter as much as progress. Demos: every frame after a
//! segment's start up to its keypose (segments as in STM) whose command moved; frames that
//! hold the command (the expert waiting for its gripper) are the demos' counterpart of the
//! policy's keypose holds, which are not counted either. Rollouts: every step the policy
//! predicts, the phase taken against the keypose the policy itself predicts; each is
//! reported as telemetry value `speed_phase{b}` so the evaluation's counters hold the
//! per-bin means.

use serde::{Deserialize, Serialize};

use segbench_core::traj::KeyposeConfig;
use segbench_core::{Action, CoreError, ObsLayout};

use crate::samples::{episode_keyposes, EefFields, TrainEpisode};

/// Phase bins: quarters of the segment.
pub const PHASE_BINS: usize = 4;

/// Telemetry value name of phase bin `b`.
pub fn telemetry_key(b: usize) -> String {
    format!("speed_phase{b}")
}

fn dist(a: [f32; 3], b: [f32; 3]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Phase of position `p` in the segment from `start` to `keypose` (module header); a
/// segment that starts on its keypose (a gripper-only segment) is all phase 1.
pub fn phase(start: [f32; 3], keypose: [f32; 3], p: [f32; 3]) -> f32 {
    let total = dist(start, keypose);
    if total < 1e-6 {
        return 1.0;
    }
    (1.0 - dist(p, keypose) / total).clamp(0.0, 1.0)
}

/// A demo frame whose command moved less than this (metres) holds it.
const HELD: f32 = 1e-6;

/// Bin of a phase in [0, 1] (the last bin holds phase 1).
pub fn bin(phase: f32) -> usize {
    ((phase * PHASE_BINS as f32) as usize).min(PHASE_BINS - 1)
}

/// Distance between two positions (metres).
pub fn step_length(prev: [f32; 3], now: [f32; 3]) -> f32 {
    dist(prev, now)
}

/// Mean commanded speed per phase bin.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PhaseSpeeds {
    /// Mean step length per bin (metres per control step; 0 where a bin is empty).
    pub mean_m_per_step: [f64; PHASE_BINS],
    /// Steps per bin.
    pub steps: [u64; PHASE_BINS],
    /// Mean frames per demo (the rollouts' episode length compares with it).
    #[serde(default)]
    pub episode_frames: f64,
}

impl PhaseSpeeds {
    /// The demonstrations' speeds. Per episode: the observed end-effector position of every
    /// frame, the actions, and the keypose frames (as STM segments them: the first segment
    /// starts at frame 0, each later one at the previous keypose).
    pub fn of_demos<'a>(
        episodes: impl IntoIterator<Item = (&'a [[f32; 3]], &'a [Action], &'a [usize])>,
    ) -> Self {
        let mut sum = [0.0f64; PHASE_BINS];
        let mut steps = [0u64; PHASE_BINS];
        let (mut demos, mut all_frames) = (0usize, 0usize);
        for (eef, actions, keys) in episodes {
            let frames = eef.len().min(actions.len());
            demos += 1;
            all_frames += actions.len();
            let mut start = 0usize;
            for &k in keys {
                if k >= frames || k <= start {
                    start = start.max(k);
                    continue;
                }
                let kp = actions[k].pos();
                for t in start + 1..=k {
                    if step_length(actions[t - 1].pos(), actions[t].pos()) < HELD {
                        continue;
                    }
                    let b = bin(phase(eef[start], kp, eef[t]));
                    sum[b] += f64::from(step_length(eef[t - 1], eef[t]));
                    steps[b] += 1;
                }
                start = k;
            }
        }
        let mut mean = [0.0; PHASE_BINS];
        for b in 0..PHASE_BINS {
            if steps[b] > 0 {
                mean[b] = sum[b] / steps[b] as f64;
            }
        }
        PhaseSpeeds {
            mean_m_per_step: mean,
            steps,
            episode_frames: all_frames as f64 / demos.max(1) as f64,
        }
    }
}

/// The demos' profile as SegDiff segments them: keyposes by `keypose`, positions from the
/// layout's end-effector field (None when the layout has no end-effector pose).
pub fn demo_profile(
    episodes: &[TrainEpisode],
    layout: &ObsLayout,
    keypose: &KeyposeConfig,
) -> Result<Option<PhaseSpeeds>, CoreError> {
    let Ok(fields) = EefFields::from_layout(layout) else {
        return Ok(None);
    };
    let keys = episode_keyposes(episodes, layout, keypose)?;
    let eef: Vec<Vec<[f32; 3]>> = episodes
        .iter()
        .map(|ep| fields.poses(ep).map(|(pos, _)| pos))
        .collect::<Result<_, _>>()?;
    Ok(Some(PhaseSpeeds::of_demos(
        episodes
            .iter()
            .zip(&eef)
            .zip(&keys)
            .map(|((ep, e), k)| (&e[..], &ep.actions[..], &k[..])),
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(x: f32) -> Action {
        Action::new([x, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], 0.0)
    }

    #[test]
    fn phases_and_bins() {
        let (s, k) = ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0]);
        assert_eq!(phase(s, k, [0.0, 0.0, 0.0]), 0.0);
        assert_eq!(phase(s, k, [0.75, 0.0, 0.0]), 0.75);
        assert_eq!(phase(s, k, [-1.0, 0.0, 0.0]), 0.0);
        assert_eq!(phase(s, s, [0.3, 0.0, 0.0]), 1.0);
        assert_eq!((bin(0.0), bin(0.26), bin(0.74), bin(1.0)), (0, 1, 2, 3));
    }

    #[test]
    fn demo_speeds_follow_the_segment_profile() {
        // One segment 0 -> 1 in 4 steps that slow down (0.5, 0.3125, 0.125, 0.0625), then a
        // gripper-only segment that holds the command (not counted) while the end effector
        // still settles 0.0625 on. Binary fractions keep it exact.
        let xs = [0.0, 0.5, 0.8125, 0.9375, 1.0, 1.0];
        let acts: Vec<Action> = xs.iter().map(|&x| at(x)).collect();
        let mut eef: Vec<[f32; 3]> = acts.iter().map(|a| a.pos()).collect();
        eef[5][0] = 1.0625;
        let s = PhaseSpeeds::of_demos([(&eef[..], &acts[..], &[4usize, 5][..])]);
        // Phases of the positions: 0.5, 0.8125, 0.9375, 1 (bins 2, 3, 3, 3).
        assert_eq!(s.steps, [0, 0, 1, 3]);
        assert_eq!(s.mean_m_per_step[2], 0.5);
        assert_eq!(s.mean_m_per_step[3], 0.5 / 3.0);
        assert_eq!(s.episode_frames, 6.0);
    }
}
