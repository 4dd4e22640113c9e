//! The demonstrations every policy trains from, and the pieces of sample building they
//! share: [`TrainEpisode`] (per-step flat observations and absolute actions), [`SampleSet`]
//! (conditions and targets as flat matrices), observation histories padded at the episode
//! start, diffusion_policy-style clamped action windows, and the episode checks.

use segbench_core::traj::{keyposes_for_demo, KeyposeConfig, KeyposeMethod};
use segbench_core::{Action, CoreError, ObsLayout};

use crate::codec::ENC_DIM;

/// One demonstration as the policies see it: per-step flat observations and actions.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainEpisode {
    /// Observation before each action, `obs[t]` of length obs_dim.
    pub obs: Vec<Vec<f32>>,
    /// Absolute actions `a_t`.
    pub actions: Vec<Action>,
}

/// Conditions and targets as flat row-major matrices.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SampleSet {
    /// `n x cond_dim` observation histories (unnormalised).
    pub cond: Vec<f32>,
    /// `n x horizon x point_dim()` target trajectories (unnormalised): encoded poses,
    /// followed per point by `extra_channels` more values.
    pub target: Vec<f32>,
    /// Number of samples.
    pub n: usize,
    /// Values per condition row (`n_obs_steps * obs_dim`).
    pub cond_dim: usize,
    /// Observation frames per condition row.
    pub n_obs_steps: usize,
    /// Steps per target trajectory (L for SegDiff, the horizon for DP).
    pub horizon: usize,
    /// Episode each sample came from.
    pub episode: Vec<usize>,
    /// Number of keyposes found per episode.
    pub keyposes_per_episode: Vec<usize>,
    /// Values per target point beyond the pose encoding (SegDiff's time-to-go channel:
    /// 1, [`crate::segdiff::time_aware`]; 0 for every other policy).
    pub extra_channels: usize,
}

impl SampleSet {
    /// Values per target point.
    pub fn point_dim(&self) -> usize {
        ENC_DIM + self.extra_channels
    }

    /// Values per target row.
    pub fn target_dim(&self) -> usize {
        self.horizon * self.point_dim()
    }
}

/// The flattened history `o_{t-h+1..=t}` (padded with `o_0` at the start).
pub fn obs_history(obs: &[Vec<f32>], t: usize, h: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(h * obs.first().map_or(0, |o| o.len()));
    for i in 0..h {
        let back = h - 1 - i;
        let idx = t.saturating_sub(back);
        out.extend_from_slice(&obs[idx]);
    }
    out
}

/// Checks that an episode is usable and returns its observation width.
pub fn check_episode(i: usize, ep: &TrainEpisode) -> Result<usize, CoreError> {
    if ep.actions.is_empty() || ep.obs.len() != ep.actions.len() {
        return Err(CoreError::Trajectory(format!(
            "episode {i}: {} observations for {} actions (need equal, non-zero counts)",
            ep.obs.len(),
            ep.actions.len()
        )));
    }
    let d = ep.obs[0].len();
    if let Some(t) = ep.obs.iter().position(|o| o.len() != d) {
        return Err(CoreError::Trajectory(format!(
            "episode {i}: observation {t} has {} values, the first has {d}",
            ep.obs[t].len()
        )));
    }
    Ok(d)
}

/// Checks every episode ([`check_episode`]) and that all share one observation width,
/// which it returns (`None` for no episodes).
pub fn check_episodes(episodes: &[TrainEpisode]) -> Result<Option<usize>, CoreError> {
    let mut obs_dim = None;
    for (i, ep) in episodes.iter().enumerate() {
        let d = check_episode(i, ep)?;
        let first = *obs_dim.get_or_insert(d);
        if first != d {
            return Err(CoreError::Trajectory(format!(
                "episode {i}: observation width {d} differs from episode 0's {first}"
            )));
        }
    }
    Ok(obs_dim)
}

/// Where the end-effector pose sits in an observation row: `eef_pos` / `eef_quat` (native
/// tasks) or robosuite's `robot0_eef_pos` / `robot0_eef_quat` (xyzw).
#[derive(Debug, Clone, PartialEq)]
pub struct EefFields {
    pos: usize,
    quat: usize,
}

impl EefFields {
    /// Finds the fields in `layout`; a missing one is an error naming it and the layout.
    pub fn from_layout(layout: &ObsLayout) -> Result<Self, CoreError> {
        let find = |names: [&str; 2], len: usize| {
            names
                .iter()
                .find_map(|n| layout.field(n).ok().filter(|f| f.len == len))
                .map(|f| f.start)
                .ok_or_else(|| {
                    let have: Vec<String> = layout
                        .fields
                        .iter()
                        .map(|f| format!("{} ({})", f.name, f.len))
                        .collect();
                    CoreError::Trajectory(format!(
                        "observation layout has no `{}` or `{}` field of {len} values (fields: {})",
                        names[0],
                        names[1],
                        have.join(", ")
                    ))
                })
        };
        Ok(EefFields {
            pos: find(["eef_pos", "robot0_eef_pos"], 3)?,
            quat: find(["eef_quat", "robot0_eef_quat"], 4)?,
        })
    }

    /// Observed positions and quaternions of every frame of `ep` (rows checked by
    /// [`check_episode`] first, so every row is wide enough when the layout matches).
    pub fn poses(&self, ep: &TrainEpisode) -> Result<EefPoses, CoreError> {
        let mut out = (
            Vec::with_capacity(ep.obs.len()),
            Vec::with_capacity(ep.obs.len()),
        );
        for (t, o) in ep.obs.iter().enumerate() {
            let (p, q) = (
                o.get(self.pos..self.pos + 3),
                o.get(self.quat..self.quat + 4),
            );
            let (Some(p), Some(q)) = (p, q) else {
                return Err(CoreError::Trajectory(format!(
                    "frame {t}: observation of {} values is too short for the end-effector fields",
                    o.len()
                )));
            };
            out.0.push([p[0], p[1], p[2]]);
            out.1.push([q[0], q[1], q[2], q[3]]);
        }
        Ok(out)
    }
}

/// Observed end-effector positions and quaternions (xyzw), one per frame.
pub type EefPoses = (Vec<[f32; 3]>, Vec<[f32; 4]>);

/// The keyposes of every episode by `cfg.method`: PerAct's rule needs only the actions;
/// AWE also reads the observed end-effector poses through `layout`. Errors name the demo.
pub fn episode_keyposes(
    episodes: &[TrainEpisode],
    layout: &ObsLayout,
    cfg: &KeyposeConfig,
) -> Result<Vec<Vec<usize>>, CoreError> {
    cfg.validate()?;
    let eef = match cfg.method {
        KeyposeMethod::Peract => None,
        KeyposeMethod::Awe => Some(EefFields::from_layout(layout)?),
    };
    episodes
        .iter()
        .enumerate()
        .map(|(i, ep)| {
            let (pos, quat) = match &eef {
                Some(f) => f
                    .poses(ep)
                    .map_err(|e| CoreError::Trajectory(format!("demo {i}: {e}")))?,
                None => (Vec::new(), Vec::new()),
            };
            keyposes_for_demo(i, &ep.actions, &pos, &quat, cfg)
        })
        .collect()
}

/// The window of `horizon` actions starting at `t - n_obs_steps + 1`, indices clamped to
/// `0 ..= len - 1` (padding by repetition). `actions` must be non-empty.
pub fn action_window<T: Copy>(
    actions: &[T],
    t: usize,
    n_obs_steps: usize,
    horizon: usize,
) -> Vec<T> {
    let last = actions.len() as isize - 1;
    let start = t as isize - n_obs_steps as isize + 1;
    (0..horizon as isize)
        .map(|j| actions[(start + j).clamp(0, last) as usize])
        .collect()
}

/// Small synthetic demonstrations shared by the policies' unit tests.
#[cfg(test)]
pub(crate) mod testutil {
    use segbench_core::{Action, ObsLayout};

    use super::TrainEpisode;

    /// `[eef_pos, eef_quat, gripper, target]`.
    pub fn layout() -> ObsLayout {
        ObsLayout::from_sizes(&[
            ("eef_pos", 3),
            ("eef_quat", 4),
            ("gripper", 1),
            ("target", 3),
        ])
    }

    /// Three 10-step straight-line reaches followed by a gripper close.
    pub fn episodes() -> Vec<TrainEpisode> {
        (0..3)
            .map(|i| {
                let f = i as f32;
                let target = [0.1 * f - 0.1, 0.05, 0.1 + 0.05 * f];
                let (mut obs, mut actions) = (Vec::new(), Vec::new());
                let mut pos = [0.0f32, 0.0, 0.2];
                for t in 0..10 {
                    let g = if t >= 7 { 1.0 } else { 0.0 };
                    let mut o = pos.to_vec();
                    o.extend([0.0, 0.0, 0.0, 1.0, g]);
                    o.extend(target);
                    obs.push(o);
                    let s = ((t + 1) as f32 / 7.0).min(1.0);
                    pos = [0, 1, 2].map(|k| s * target[k] + (1.0 - s) * [0.0, 0.0, 0.2][k]);
                    actions.push(Action::new(pos, [0.0, 0.0, 0.0, 1.0], g));
                }
                TrainEpisode { obs, actions }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_follows_diffusion_policy_padding() {
        let a: Vec<usize> = (0..5).collect();
        // To 2, T 4: window starts one step back, padded with a_0 at the start ...
        assert_eq!(action_window(&a, 0, 2, 4), vec![0, 0, 1, 2]);
        assert_eq!(action_window(&a, 2, 2, 4), vec![1, 2, 3, 4]);
        // ... and with a_4 past the end.
        assert_eq!(action_window(&a, 4, 2, 4), vec![3, 4, 4, 4]);
        // To 1: the window starts at the current step.
        assert_eq!(action_window(&a, 3, 1, 3), vec![3, 4, 4]);
    }

    #[test]
    fn episode_checks_name_the_episode() {
        use segbench_core::Action;
        let a = Action::new([0.0; 3], [0.0, 0.0, 0.0, 1.0], 0.0);
        let ok = TrainEpisode {
            obs: vec![vec![0.0; 2]; 2],
            actions: vec![a; 2],
        };
        let wide = TrainEpisode {
            obs: vec![vec![0.0; 3]; 2],
            actions: vec![a; 2],
        };
        assert_eq!(check_episodes(std::slice::from_ref(&ok)).unwrap(), Some(2));
        assert_eq!(check_episodes(&[]).unwrap(), None);
        let err = check_episodes(&[ok.clone(), wide]).unwrap_err().to_string();
        assert!(
            err.contains("episode 1") && err.contains("width 3"),
            "{err}"
        );
        let short = TrainEpisode {
            obs: vec![vec![0.0; 2]],
            actions: vec![a; 2],
        };
        let err = check_episodes(&[ok, short]).unwrap_err().to_string();
        assert!(err.contains("episode 1"), "{err}");
    }
}
