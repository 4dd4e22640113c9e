//! The time-aware buffer update: an option of the `segdiff` policy (`buffer_update =
//! "time_aware"`, off in every shipped profile), built to test issue 15's explanation of
//! why long L hurts.
//!
//! The paper's update executes the first point of the chosen trajectory and resamples "the
//! remaining trajectory" to L. A trajectory's L points are evenly spaced in time over the T
//! control steps left to the keypose, so the next buffer starts T / (L - 1) steps ahead:
//! far from the keypose (T > L - 1) the buffer runs ahead of the demonstrations, near it
//! (T < L - 1) it advances less than a step per step and crawls, and both effects grow
//! with L. With the time-aware update every trajectory point carries one more channel, its
//! time-to-go `tau_k = T (1 - k / (L - 1))` in control steps (training targets take T from
//! the demo's frame count; the diffusion model predicts the channel with the pose, and DTE
//! blends and validates it like any other). The buffer is then the chosen trajectory cut
//! at exactly `n_exec` control steps: the curve from `u = n_exec (L - 1) / T_hat` to the
//! keypose, resampled to L, its time-to-go restarting from `T_hat - n_exec`, where `T_hat`
//! is the least-squares fit of the predicted channel.

use serde::{Deserialize, Serialize};

use segbench_core::traj::{sample_actions_at, Interpolation};
use segbench_core::{Action, CoreError};

use crate::codec::ENC_DIM;

/// How the buffer advances after a control step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BufferUpdate {
    /// The paper's: drop the executed points, resample the remaining points to L.
    #[default]
    Literal,
    /// Predict each point's time-to-go and cut the trajectory one control step ahead
    /// (module header).
    TimeAware,
}

impl BufferUpdate {
    /// Serde helper: the literal update stays out of serialised configs, so content keys
    /// of every existing SegDiff job are unchanged.
    pub fn is_literal(&self) -> bool {
        *self == BufferUpdate::Literal
    }

    /// Values each trajectory point carries beyond the pose encoding.
    pub fn extra_channels(self) -> usize {
        match self {
            BufferUpdate::Literal => 0,
            BufferUpdate::TimeAware => 1,
        }
    }
}

/// Values per trajectory point with the time-to-go channel.
pub const TIMED_DIM: usize = ENC_DIM + 1;

/// Encoded pose rows (`L x ENC_DIM`) with `tau_k = steps (1 - k / (L - 1))` appended to
/// each row (`L x TIMED_DIM`).
pub fn with_time_to_go(encoded: &[f32], steps: f32) -> Vec<f32> {
    let l = encoded.len() / ENC_DIM;
    let last = l.saturating_sub(1).max(1) as f32;
    let mut out = Vec::with_capacity(l * TIMED_DIM);
    for (k, row) in encoded.chunks_exact(ENC_DIM).enumerate() {
        out.extend_from_slice(row);
        out.push(steps * (1.0 - k as f32 / last));
    }
    out
}

/// Splits `L x TIMED_DIM` rows into the pose rows (`L x ENC_DIM`) and the channel.
pub fn split_time_to_go(points: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let l = points.len() / TIMED_DIM;
    let mut pose = Vec::with_capacity(l * ENC_DIM);
    let mut tau = Vec::with_capacity(l);
    for row in points.chunks_exact(TIMED_DIM) {
        pose.extend_from_slice(&row[..ENC_DIM]);
        tau.push(row[ENC_DIM]);
    }
    (pose, tau)
}

/// The remaining duration `T_hat` (control steps, >= 0) that best explains a predicted
/// channel: the least-squares `T` of `tau_k = T (1 - k / (L - 1))`. Using every point,
/// not only `tau_0`, averages the sampler's noise over the trajectory.
pub fn duration_estimate(tau: &[f32]) -> f32 {
    let last = tau.len().saturating_sub(1).max(1) as f64;
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for (k, &t) in tau.iter().enumerate() {
        let w = 1.0 - k as f64 / last;
        num += w * f64::from(t);
        den += w * w;
    }
    if den > 0.0 && num.is_finite() {
        (num / den).max(0.0) as f32
    } else {
        0.0
    }
}

/// One time-aware step of a chosen trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct Advance {
    /// The actions of the next `n_exec` control steps (the curve at `0, 1, ...` steps).
    pub executed: Vec<Action>,
    /// The next buffer's L poses: the curve from `n_exec` steps on to the keypose.
    pub next: Vec<Action>,
    /// Its remaining duration, `max(T_hat - n_exec, 0)` control steps.
    pub next_duration: f32,
}

/// Cuts `actions` (the chosen trajectory's L poses, evenly spaced over `duration` control
/// steps) at `n_exec` steps: see the module header. A duration at or below `n_exec` puts
/// the whole next buffer on the keypose.
pub fn advance(
    actions: &[Action],
    duration: f32,
    n_exec: usize,
    interp: Interpolation,
) -> Result<Advance, CoreError> {
    let l = actions.len();
    if l < 2 {
        return Err(CoreError::Trajectory(format!(
            "time-aware update needs a trajectory of 2+ points, got {l}"
        )));
    }
    let last = (l - 1) as f64;
    let duration = f64::from(duration);
    // Curve position (in points) of `s` control steps from now.
    let at_step = |s: f64| -> f64 {
        if s <= 0.0 {
            0.0
        } else if duration > 0.0 && duration.is_finite() {
            (s * last / duration).min(last)
        } else {
            last
        }
    };
    let exec_us: Vec<f64> = (0..n_exec).map(|j| at_step(j as f64)).collect();
    let start = at_step(n_exec as f64);
    let next_us: Vec<f64> = (0..l)
        .map(|k| start + k as f64 * (last - start) / last)
        .collect();
    Ok(Advance {
        executed: sample_actions_at(actions, &exec_us, interp)?,
        next: sample_actions_at(actions, &next_us, interp)?,
        next_duration: (duration - n_exec as f64).max(0.0) as f32,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::encode_all;

    fn line(l: usize, step: f32) -> Vec<Action> {
        (0..l)
            .map(|k| Action::new([k as f32 * step, 0.0, 0.5], [0.0, 0.0, 0.0, 1.0], 0.0))
            .collect()
    }

    #[test]
    fn channel_round_trips_and_the_fit_recovers_the_duration() {
        let enc = encode_all(&line(5, 0.1));
        let timed = with_time_to_go(&enc, 8.0);
        assert_eq!(timed.len(), 5 * TIMED_DIM);
        let (pose, tau) = split_time_to_go(&timed);
        assert_eq!(pose, enc);
        assert_eq!(tau, vec![8.0, 6.0, 4.0, 2.0, 0.0]);
        assert!((duration_estimate(&tau) - 8.0).abs() < 1e-5);
        // Noise on the channel averages out; a negative prediction means "no time left".
        let noisy = [8.3, 5.8, 4.1, 1.9, 0.1];
        assert!((duration_estimate(&noisy) - 8.0).abs() < 0.3);
        assert_eq!(duration_estimate(&[-3.0, -2.0, -1.0]), 0.0);
    }

    #[test]
    fn the_cut_is_one_control_step_ahead_whatever_l() {
        // 10 cm over 20 steps (5 mm per step) at L 5 and L 25: the next buffer starts 5 mm
        // on in both, where the literal update would start 25 mm or ~4.2 mm on.
        for l in [5usize, 25] {
            let traj = line(l, 0.1 / (l - 1) as f32);
            let a = advance(&traj, 20.0, 1, Interpolation::Cubic).unwrap();
            assert_eq!(a.executed, vec![traj[0]]);
            assert_eq!(a.next.len(), l);
            assert!((a.next[0].pos()[0] - 0.005).abs() < 1e-6, "L {l}");
            assert_eq!(a.next[l - 1], traj[l - 1]);
            assert_eq!(a.next_duration, 19.0);
        }
        // Two executed steps at 4 steps per trajectory interval.
        let traj = line(3, 0.1);
        let a = advance(&traj, 8.0, 2, Interpolation::Linear).unwrap();
        assert_eq!(a.executed[0], traj[0]);
        assert!((a.executed[1].pos()[0] - 0.025).abs() < 1e-6);
        assert!((a.next[0].pos()[0] - 0.05).abs() < 1e-6);
    }

    #[test]
    fn no_time_left_puts_the_buffer_on_the_keypose() {
        let traj = line(4, 0.1);
        for d in [0.5, 0.0, -2.0, f32::NAN] {
            let a = advance(&traj, d, 1, Interpolation::Cubic).unwrap();
            assert_eq!(a.executed, vec![traj[0]]);
            assert!(a.next.iter().all(|p| *p == traj[3]), "duration {d}");
            assert!(a.next_duration == 0.0 || d.is_nan());
        }
        assert!(advance(&traj[..1], 3.0, 1, Interpolation::Cubic).is_err());
    }
}
