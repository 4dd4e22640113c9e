//! Segmented Trajectory Modeling: turning demonstrations into SegDiff training samples.
//!
//! Paper Eq. (STM samples): `{(o_{t-h:t}, s_t, a_{t:k_m}) | k_{m-1} <= t < k_m}`. For every
//! frame `t` of every segment the target is the demonstrated sub-trajectory from `a_t` to
//! the next keypose `a_{k_m}`, resampled to the fixed length `L` (natural cubic spline for
//! translation, slerp for rotation, or linear translation for the ablation), then encoded
//! (position + rot6d + gripper). The condition is the flattened observation history of `h`
//! frames, padded at the episode start by repeating the first frame. With the time-aware
//! buffer update each target point also carries its time-to-go in control steps
//! ([`crate::segdiff::time_aware`]), from the demo's own frame count.

use segbench_core::traj::{resample_actions, segment_samples, segment_slice};
use segbench_core::traj::{Interpolation, KeyposeConfig};
use segbench_core::{CoreError, ObsLayout};

use crate::codec::encode_all;
use crate::samples::{check_episodes, episode_keyposes, obs_history, SampleSet, TrainEpisode};
use crate::segdiff::time_aware::{with_time_to_go, BufferUpdate};

/// What shapes SegDiff's training samples (the matching fields of `SegDiffConfig`).
#[derive(Debug, Clone, Copy)]
pub struct StmShape<'a> {
    /// Observation frames per condition.
    pub n_obs_steps: usize,
    /// L.
    pub interp_len: usize,
    /// Translation interpolation.
    pub interpolation: Interpolation,
    /// Keypose extraction.
    pub keypose: &'a KeyposeConfig,
    /// Whether targets carry the time-to-go channel.
    pub buffer_update: BufferUpdate,
}

/// Builds SegDiff's training samples.
pub fn build_segdiff_samples(
    episodes: &[TrainEpisode],
    shape: StmShape<'_>,
    layout: &ObsLayout,
) -> Result<SampleSet, CoreError> {
    let StmShape {
        n_obs_steps,
        interp_len,
        interpolation,
        keypose,
        buffer_update,
    } = shape;
    let all_keys = episode_keyposes(episodes, layout, keypose)?;
    let mut set = SampleSet {
        horizon: interp_len,
        extra_channels: buffer_update.extra_channels(),
        ..Default::default()
    };
    let obs_dim = check_episodes(episodes)?;
    for (i, ep) in episodes.iter().enumerate() {
        let keys = &all_keys[i];
        set.keyposes_per_episode.push(keys.len());
        for s in segment_samples(keys, ep.actions.len())? {
            let sub = segment_slice(&ep.actions, &s)?;
            let resampled = resample_actions(sub, interp_len, interpolation)?;
            let encoded = encode_all(&resampled);
            match buffer_update {
                BufferUpdate::Literal => set.target.extend(encoded),
                BufferUpdate::TimeAware => set
                    .target
                    .extend(with_time_to_go(&encoded, s.steps_to_keypose() as f32)),
            }
            set.cond.extend(obs_history(&ep.obs, s.t, n_obs_steps));
            set.episode.push(i);
            set.n += 1;
        }
    }
    set.cond_dim = obs_dim.unwrap_or(0) * n_obs_steps;
    set.n_obs_steps = n_obs_steps;
    if set.n == 0 {
        return Err(CoreError::Trajectory(
            "no training samples: every episode is a single frame".into(),
        ));
    }
    Ok(set)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::ENC_DIM;
    use segbench_core::Action;

    fn episode() -> TrainEpisode {
        // Move along x for 10 steps with a min-jerk-like ease, dwell 3 steps, then close.
        let mut actions = Vec::new();
        for t in 0..=10 {
            let s = t as f32 / 10.0;
            let x = s * s * (3.0 - 2.0 * s) * 0.2;
            actions.push(Action::new([x, 0.0, 0.1], [0.0, 0.0, 0.0, 1.0], 0.0));
        }
        for _ in 0..3 {
            actions.push(Action::new([0.2, 0.0, 0.1], [0.0, 0.0, 0.0, 1.0], 0.0));
        }
        for _ in 0..4 {
            actions.push(Action::new([0.2, 0.0, 0.1], [0.0, 0.0, 0.0, 1.0], 1.0));
        }
        let obs = (0..actions.len()).map(|t| vec![t as f32, 1.0]).collect();
        TrainEpisode { obs, actions }
    }

    #[test]
    fn samples_cover_every_frame_and_end_at_keypose() {
        let ep = episode();
        let kp = KeyposeConfig::default();
        let set = build_segdiff_samples(
            std::slice::from_ref(&ep),
            shape(2, &kp, BufferUpdate::Literal),
            &ObsLayout::from_sizes(&[("t", 1), ("one", 1)]),
        )
        .unwrap();
        // One sample per frame before the last keypose (the last frame).
        assert_eq!(set.n, ep.actions.len() - 1);
        assert_eq!(set.cond_dim, 4);
        assert_eq!(set.target.len(), set.n * 8 * ENC_DIM);
        // The first sample's target starts at a_0 and its last point is a keypose on the
        // x = 0.2 plateau.
        let first = &set.target[..8 * ENC_DIM];
        assert!(first[0].abs() < 1e-6);
        assert!((first[7 * ENC_DIM] - 0.2).abs() < 1e-6);
        // History at t = 0 is padded with o_0.
        assert_eq!(&set.cond[..4], &[0.0, 1.0, 0.0, 1.0]);
        assert_eq!(&set.cond[4..8], &[0.0, 1.0, 1.0, 1.0]);
    }

    #[test]
    fn mismatched_episode_is_an_error() {
        let mut ep = episode();
        ep.obs.pop();
        let layout = ObsLayout::from_sizes(&[("t", 1), ("one", 1)]);
        let kp = KeyposeConfig::default();
        let err = build_segdiff_samples(&[ep], shape(1, &kp, BufferUpdate::Literal), &layout)
            .unwrap_err();
        assert!(err.to_string().contains("episode 0"), "{err}");
    }

    #[test]
    fn time_aware_targets_carry_the_steps_to_the_keypose() {
        let ep = episode();
        let kp = KeyposeConfig::default();
        let layout = ObsLayout::from_sizes(&[("t", 1), ("one", 1)]);
        let plain = build_segdiff_samples(
            std::slice::from_ref(&ep),
            shape(1, &kp, BufferUpdate::Literal),
            &layout,
        )
        .unwrap();
        let timed = build_segdiff_samples(
            std::slice::from_ref(&ep),
            shape(1, &kp, BufferUpdate::TimeAware),
            &layout,
        )
        .unwrap();
        assert_eq!(timed.point_dim(), ENC_DIM + 1);
        assert_eq!(timed.n, plain.n);
        for i in 0..plain.n {
            let p = &plain.target[i * plain.target_dim()..(i + 1) * plain.target_dim()];
            let t = &timed.target[i * timed.target_dim()..(i + 1) * timed.target_dim()];
            let (pose, tau) = crate::segdiff::time_aware::split_time_to_go(t);
            assert_eq!(pose, p);
            // The last point is the keypose (0 steps to go), the first `k_m - t` steps.
            assert_eq!(tau[7], 0.0);
            assert!(tau[0] >= 1.0 && tau[0].fract() == 0.0, "{tau:?}");
        }
        // Sample 0 starts at frame 0 and its keypose is the episode's last frame (the
        // default extractor finds one keypose here): 17 steps to go, then 17 (1 - k / 7).
        let tau0 = crate::segdiff::time_aware::split_time_to_go(&timed.target[..8 * 11]).1;
        assert_eq!(tau0[0], 17.0);
        assert!((tau0[1] - 17.0 * 6.0 / 7.0).abs() < 1e-5);
    }

    fn shape(h: usize, kp: &KeyposeConfig, buffer_update: BufferUpdate) -> StmShape<'_> {
        StmShape {
            n_obs_steps: h,
            interp_len: 8,
            interpolation: Interpolation::Cubic,
            keypose: kp,
            buffer_update,
        }
    }
}
