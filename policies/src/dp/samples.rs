//! Diffusion Policy's sliding-window training samples.
//!
//! diffusion_policy's convention: the sample whose current step is `t` pairs the
//! observation history `o_{t-To+1..=t}` with the window of `T = horizon` actions
//! `a_{t-To+1}, ..., a_{t-To+T}`, indices clamped to the episode (the first / last action
//! repeated, diffusion_policy's `SequenceSampler` padding). The action executed at step `t`
//! is window index `To - 1`. Unlike diffusion_policy, whose `pad_after = Ta - 1` drops the
//! last `T - Ta - To + 1` current steps of every episode, every frame `t` of every episode
//! is a sample here: short scripted demos would otherwise never teach the final approach,
//! and windows past the end teach "hold the final pose".

use segbench_core::CoreError;

use crate::codec::{encode_all, ENC_DIM};
use crate::samples::{action_window, check_episodes, obs_history, SampleSet, TrainEpisode};

/// Builds DP's training samples: one per frame, `horizon` encoded actions each.
pub fn build_dp_samples(
    episodes: &[TrainEpisode],
    n_obs_steps: usize,
    horizon: usize,
) -> Result<SampleSet, CoreError> {
    if n_obs_steps == 0 || horizon < n_obs_steps {
        return Err(CoreError::Trajectory(format!(
            "DP window: horizon {horizon} and n_obs_steps {n_obs_steps} (need 1 <= n_obs_steps <= horizon)"
        )));
    }
    let mut set = SampleSet {
        horizon,
        n_obs_steps,
        ..Default::default()
    };
    let obs_dim = check_episodes(episodes)?;
    for (i, ep) in episodes.iter().enumerate() {
        let n = ep.actions.len();
        for t in 0..n {
            set.target.extend(encode_all(&action_window(
                &ep.actions,
                t,
                n_obs_steps,
                horizon,
            )));
            set.cond.extend(obs_history(&ep.obs, t, n_obs_steps));
            set.episode.push(i);
            set.n += 1;
        }
    }
    set.cond_dim = obs_dim.unwrap_or(0) * n_obs_steps;
    if set.n == 0 {
        return Err(CoreError::Trajectory(
            "no training samples: no episodes".into(),
        ));
    }
    debug_assert_eq!(set.target.len(), set.n * horizon * ENC_DIM);
    Ok(set)
}

#[cfg(test)]
mod tests {
    use super::*;
    use segbench_core::Action;

    #[test]
    fn one_sample_per_frame_with_padded_history() {
        let actions: Vec<Action> = (0..6)
            .map(|t| Action::new([t as f32 * 0.1, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], 0.0))
            .collect();
        let obs: Vec<Vec<f32>> = (0..6).map(|t| vec![t as f32, -1.0]).collect();
        let ep = TrainEpisode { obs, actions };
        let set = build_dp_samples(&[ep.clone(), ep], 2, 4).unwrap();
        assert_eq!(set.n, 12);
        assert_eq!((set.cond_dim, set.n_obs_steps, set.horizon), (4, 2, 4));
        assert_eq!(set.target.len(), 12 * 4 * ENC_DIM);
        // Sample t = 0: history [o_0, o_0], window [a_0, a_0, a_1, a_2].
        assert_eq!(&set.cond[..4], &[0.0, -1.0, 0.0, -1.0]);
        let x: Vec<f32> = (0..4).map(|j| set.target[j * ENC_DIM]).collect();
        assert_eq!(x, vec![0.0, 0.0, 0.1, 0.2]);
        // Sample t = 5 (last): window [a_4, a_5, a_5, a_5].
        let row = &set.target[5 * 4 * ENC_DIM..6 * 4 * ENC_DIM];
        let x: Vec<f32> = (0..4).map(|j| row[j * ENC_DIM]).collect();
        assert!((x[0] - 0.4).abs() < 1e-6 && x[1..].iter().all(|&v| (v - 0.5).abs() < 1e-6));
        assert_eq!(set.episode[6], 1);
        assert!(build_dp_samples(&[], 1, 4).is_err());
        assert!(build_dp_samples(
            &[TrainEpisode {
                obs: vec![],
                actions: vec![]
            }],
            1,
            4
        )
        .is_err());
        let err = build_dp_samples(&[], 3, 2).unwrap_err().to_string();
        assert!(err.contains("horizon 2"), "{err}");
    }
}
