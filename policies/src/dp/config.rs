//! Diffusion Policy configuration: training (sliding-window targets) and inference
//! (receding horizon with or without vanilla temporal ensembling).
//!
//! Names follow diffusion_policy: `horizon` (T, actions per predicted window),
//! `n_obs_steps` (To, observation history), `n_action_steps` (Ta, actions executed per
//! prediction without temporal ensembling). Three profiles:
//! - `quick`: CI scale (small transformer, horizon 16 / 8 executed, To 1, K 50, SS 10,
//!   1500 steps);
//! - `paper`: the paper's RLBench column of Tab. "Hyperparameters for SegDiff and DP on
//!   RLBench" (transformer d 256 / ff 1024, To 1, action sequence length 20, K 50, SS 50,
//!   batch 128, lr 1e-4, wd 1e-4, 100k iterations, n = 1 with vanilla temporal ensembling);
//! - `paper_robomimic`: the RoboMimic column (horizon 10, 8 executed, To 2, K 100, SS 100,
//!   batch 64, lr 1e-4, wd 1e-3, 2000 epochs, no temporal ensembling).

use serde::{Deserialize, Serialize};

use segbench_core::traj::AweConfig;

use crate::api::{FieldNeed, InferenceOverrides, Profile, RegistryConfig, EEF_POS, EEF_QUAT};
use crate::common::checks;
use crate::common::error::{EngineError, Result};
use crate::common::optim::OptimConfig;
use crate::cond_model::NormConfig;
use crate::diffusion::schedule::DiffusionConfig;
use crate::diffusion::train::TrainConfig;
use crate::nets::{NetConfig, TransformerConfig};

/// Inference-time settings of DP; changing them never requires retraining.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DpInference {
    /// Re-plan every step and average every still-valid prediction for the current step
    /// (the paper's "vanilla temporal ensembling", DP w/ TE), with the weights of
    /// `ensemble_m`. When false, execute `n_action_steps` actions of each prediction, then
    /// re-plan (DP w/o TE). Default false (the `paper` profile sets true).
    #[serde(alias = "te")]
    pub temporal_ensembling: bool,
    /// Ensembling weights `w_i = exp(-m * i)`, `i = 0` the oldest prediction for the step:
    /// 0 (default) is the uniform average, m > 0 favours older predictions (ACT uses
    /// 0.01), m < 0 favours newer ones. Any finite number.
    #[serde(alias = "m")]
    pub ensemble_m: f64,
    /// Ta: actions executed per prediction without temporal ensembling, taken from window
    /// index `n_obs_steps - 1` on (the current step). `1 ..= horizon - n_obs_steps + 1`.
    /// Ignored with temporal ensembling (which re-plans every step). Default 8.
    pub n_action_steps: usize,
    /// DDIM sampling steps SS (`1 ..= K`). Default 50.
    #[serde(alias = "ss")]
    pub sampling_steps: usize,
    /// Control steps each executed action is held for: the AWE authors' evaluation
    /// `multiplier` (10 on RoboMimic Lift / Square with waypoint labels, 1 elsewhere; see
    /// [`crate::common::hold`]). The policy decides every `hold_steps` control steps and
    /// conditions on the frames of its decisions. `1 ..= 100`; default 1, plain execution
    /// (and then absent from saved configs, so older content keys stay valid).
    #[serde(skip_serializing_if = "is_one")]
    pub hold_steps: usize,
    /// With `hold_steps > 1`, walk the command from the previous action to the new one
    /// over the hold (position linearly, orientation by slerp, the gripper at once), as
    /// robosuite's linear interpolator does under AWE's multiplier; else command the action
    /// unchanged for the whole hold. Default false.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub hold_interpolate: bool,
}

/// Largest accepted `hold_steps`.
pub const MAX_HOLD_STEPS: usize = 100;

fn is_one(v: &usize) -> bool {
    *v == 1
}

/// Checks `hold_steps` against `1 ..= MAX_HOLD_STEPS`.
fn check_hold(steps: usize) -> Result<()> {
    if steps == 0 || steps > MAX_HOLD_STEPS {
        return Err(EngineError::invalid(
            "hold_steps",
            steps,
            format!("1 ..= {MAX_HOLD_STEPS} (control steps per executed action)"),
        ));
    }
    Ok(())
}

impl Default for DpInference {
    fn default() -> Self {
        DpInference {
            temporal_ensembling: false,
            ensemble_m: 0.0,
            n_action_steps: 8,
            sampling_steps: 50,
            hold_steps: 1,
            hold_interpolate: false,
        }
    }
}

impl DpInference {
    /// Checks ranges against the model's window and diffusion steps, naming the bad value.
    pub fn validate(&self, horizon: usize, n_obs_steps: usize, train_steps: usize) -> Result<()> {
        let max_exec = (horizon + 1).saturating_sub(n_obs_steps);
        if self.n_action_steps == 0 || self.n_action_steps > max_exec {
            return Err(EngineError::invalid(
                "n_action_steps",
                self.n_action_steps,
                format!("1 ..= {max_exec} (horizon {horizon} - n_obs_steps {n_obs_steps} + 1)"),
            ));
        }
        checks::finite("ensemble_m", self.ensemble_m)?;
        check_hold(self.hold_steps)?;
        if self.sampling_steps == 0 || self.sampling_steps > train_steps {
            return Err(EngineError::invalid(
                "sampling_steps",
                self.sampling_steps,
                format!("1 ..= {train_steps} (the number of training diffusion steps K)"),
            ));
        }
        Ok(())
    }
}

/// Everything that defines a DP model and its default inference.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DpConfig {
    /// To: observation frames per condition (padded at the episode start with the first
    /// frame). Default 1 (paper, RLBench).
    pub n_obs_steps: usize,
    /// T: actions per predicted window; the window starts at `t - n_obs_steps + 1`.
    /// Default 20 (paper, RLBench "action sequence length").
    pub horizon: usize,
    /// Noise network.
    pub net: NetConfig,
    /// Noise schedule (K = `num_train_timesteps`, default 50 as on RLBench).
    pub diffusion: DiffusionConfig,
    /// Optimizer, EMA and the training seed.
    pub train: TrainConfig,
    /// Range floors of the min-max normalizers (see [`NormConfig`]).
    pub normalizer: NormConfig,
    /// Batch size. Default 128.
    pub batch_size: usize,
    /// Optimisation steps. Default 100000 (paper, RLBench). Ignored when `epochs` is set.
    pub train_steps: u64,
    /// Train for this many passes over the samples instead (`epochs * ceil(n / batch)`
    /// steps), as the paper's RoboMimic column counts. Default none.
    pub epochs: Option<u64>,
    /// DP+AWE (Shi et al. 2023): when set, each demo's actions are relabelled before
    /// training with the absolute action of the next AWE waypoint after each step
    /// ([`segbench_core::traj::relabel_to_waypoints`]); the sampler, network and executor
    /// are DP's, unchanged. `None` (default): plain DP. Not serialised when `None`, so DP
    /// configs keep their content hash. The `*_awe` profiles set it (eps 0.005, DP selection).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub awe: Option<AweConfig>,
    /// Default inference settings stored with the checkpoint.
    pub inference: DpInference,
}

impl Default for DpConfig {
    fn default() -> Self {
        Self::paper()
    }
}

impl DpConfig {
    /// Paper profile, RLBench column: transformer d 256 / ff 1024, To 1, horizon 20, K 50,
    /// SS 50, batch 128, lr 1e-4, weight decay 1e-4, 100k iterations, vanilla temporal
    /// ensembling re-planning every step (n = 1); without TE it executes 8.
    pub fn paper() -> Self {
        DpConfig {
            n_obs_steps: 1,
            horizon: 20,
            net: NetConfig::Transformer(TransformerConfig::paper()),
            diffusion: DiffusionConfig {
                num_train_timesteps: 50,
                ..Default::default()
            },
            train: TrainConfig {
                optim: OptimConfig {
                    lr: 1e-4,
                    weight_decay: 1e-4,
                    ..Default::default()
                },
                ..Default::default()
            },
            normalizer: NormConfig::default(),
            batch_size: 128,
            train_steps: 100_000,
            epochs: None,
            awe: None,
            inference: DpInference {
                temporal_ensembling: true,
                ensemble_m: 0.0,
                n_action_steps: 8,
                sampling_steps: 50,
                ..DpInference::default()
            },
        }
    }

    /// Paper profile, RoboMimic column (diffusion_policy's robomimic transformer setting):
    /// horizon 10, 8 executed, To 2, K 100, SS 100, batch 64, lr 1e-4, weight decay 1e-3,
    /// 2000 epochs, no temporal ensembling.
    pub fn paper_robomimic() -> Self {
        let mut c = Self::paper();
        c.n_obs_steps = 2;
        c.horizon = 10;
        c.diffusion.num_train_timesteps = 100;
        c.batch_size = 64;
        c.train.optim.weight_decay = 1e-3;
        c.epochs = Some(2000);
        c.inference = DpInference {
            temporal_ensembling: false,
            ensemble_m: 0.0,
            n_action_steps: 8,
            sampling_steps: 100,
            ..DpInference::default()
        };
        c
    }

    /// CI-scale profile: a small transformer noise net (d 64, 4 heads, 2 layers, ff 256, no
    /// dropout), To 1, horizon 16 with 8 executed without TE (diffusion_policy's window),
    /// K 50, SS 10, batch 64, lr 1e-3 (100 warm-up steps), 1500 steps. On reach_target an
    /// MLP noise net (3 x 512, even at 10k steps) and shorter windows did much worse.
    pub fn quick() -> Self {
        let mut c = Self::paper();
        c.horizon = 16;
        c.net = NetConfig::Transformer(TransformerConfig {
            n_emb: 64,
            n_head: 4,
            n_layer: 2,
            ff_dim: 256,
            p_drop_attn: 0.0,
            ..TransformerConfig::paper()
        });
        c.batch_size = 64;
        c.train_steps = 1500;
        c.train.optim.lr = 1e-3;
        c.train.optim.lr_warmup_steps = 100;
        c.train.optim.weight_decay = 1e-6;
        c.inference = DpInference {
            temporal_ensembling: false,
            ensemble_m: 0.0,
            n_action_steps: 8,
            sampling_steps: 10,
            ..DpInference::default()
        };
        c
    }

    /// robosuite at CPU scale (`configs/sweeps/robomimic_mid.toml`), the same budget as
    /// SegDiff's `robomimic_mid`: the quick profile with the mid transformer (d 128, 4
    /// layers, ff 512) and 6000 steps.
    pub fn robomimic_mid() -> Self {
        let mut c = Self::quick();
        c.net = NetConfig::Transformer(TransformerConfig::mid());
        c.train_steps = 6000;
        c
    }

    /// `base` as DP+AWE with the authors' RoboMimic budget (eps 0.005, DP selection).
    pub fn with_awe(base: Self) -> Self {
        DpConfig {
            awe: Some(AweConfig::default()),
            ..base
        }
    }

    /// Optimisation steps for `n_samples` training samples (`epochs` wins when set).
    pub fn total_steps(&self, n_samples: usize) -> u64 {
        match self.epochs {
            Some(e) => {
                let bs = self.batch_size.clamp(1, n_samples.max(1)) as u64;
                (e * (n_samples as u64).div_ceil(bs)).max(1)
            }
            None => self.train_steps,
        }
    }

    /// Checks every field, naming the bad value.
    pub fn validate(&self) -> Result<()> {
        self.normalizer.check()?;
        if let Some(awe) = &self.awe {
            awe.validate()?;
        }
        if self.n_obs_steps == 0 {
            return Err(EngineError::invalid("n_obs_steps", 0, "1 or more"));
        }
        if self.horizon < self.n_obs_steps {
            return Err(EngineError::invalid(
                "horizon",
                self.horizon,
                format!(">= n_obs_steps ({})", self.n_obs_steps),
            ));
        }
        if self.batch_size == 0 {
            return Err(EngineError::invalid("batch_size", 0, "1 or more"));
        }
        if self.train_steps == 0 && self.epochs.is_none() {
            return Err(EngineError::invalid("train_steps", 0, "1 or more"));
        }
        if self.epochs == Some(0) {
            return Err(EngineError::invalid("epochs", 0, "1 or more, or absent"));
        }
        self.net.validate()?;
        self.diffusion.validate()?;
        self.train.validate()?;
        self.inference.validate(
            self.horizon,
            self.n_obs_steps,
            self.diffusion.num_train_timesteps,
        )
    }
}

impl RegistryConfig for DpConfig {
    fn check_layout(&self, layout: &segbench_core::ObsLayout) -> Result<()> {
        self.normalizer.check_layout(layout)
    }
    type Inference = DpInference;
    const PROFILES: &'static [Profile<Self>] = &[
        ("quick", Self::quick),
        ("paper", Self::paper),
        ("paper_robomimic", Self::paper_robomimic),
        ("quick_awe", || Self::with_awe(Self::quick())),
        ("paper_robomimic_awe", || {
            Self::with_awe(Self::paper_robomimic())
        }),
        ("robomimic_mid", Self::robomimic_mid),
        (
            "robomimic_mid_awe",
            || Self::with_awe(Self::robomimic_mid()),
        ),
    ];
    fn seed_mut(&mut self) -> &mut u64 {
        &mut self.train.seed
    }
    fn check(&self) -> Result<()> {
        DpConfig::validate(self)
    }
    fn batch_size(&self) -> usize {
        self.batch_size
    }
    fn train_steps(&self) -> u64 {
        self.train_steps
    }
    fn inference(&self) -> &DpInference {
        &self.inference
    }
    fn required_fields(&self) -> Vec<FieldNeed> {
        // AWE selects waypoints on the observed end-effector path; plain DP reads no field.
        if self.awe.is_some() {
            vec![EEF_POS, EEF_QUAT]
        } else {
            Vec::new()
        }
    }
}

impl InferenceOverrides for DpInference {
    fn check(&self) -> Result<()> {
        checks::finite("ensemble_m", self.ensemble_m)?;
        check_hold(self.hold_steps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn profiles_validate_and_match_the_paper() {
        for p in ["quick", "paper", "paper_robomimic"] {
            DpConfig::named_profile(p).unwrap().validate().unwrap();
        }
        let p = DpConfig::paper();
        assert_eq!((p.horizon, p.n_obs_steps, p.batch_size), (20, 1, 128));
        assert_eq!(p.diffusion.num_train_timesteps, 50);
        assert!(p.inference.temporal_ensembling);
        let r = DpConfig::paper_robomimic();
        assert_eq!(
            (r.horizon, r.n_obs_steps, r.inference.n_action_steps),
            (10, 2, 8)
        );
        assert_eq!(r.diffusion.num_train_timesteps, 100);
        assert_eq!(r.total_steps(640), 2000 * 10);
        let err = DpConfig::named_profile("huge").unwrap_err().to_string();
        assert!(err.contains("paper_robomimic"), "{err}");
    }

    #[test]
    fn validation_and_overrides_name_the_bad_value() {
        let mut c = DpConfig::quick();
        c.inference.n_action_steps = 17;
        let err = c.validate().unwrap_err().to_string();
        assert!(
            err.contains("n_action_steps") && err.contains("1 ..= 16"),
            "{err}"
        );
        let mut c = DpConfig::paper_robomimic();
        c.inference.n_action_steps = 10;
        assert!(c.validate().unwrap_err().to_string().contains("1 ..= 9"));
        let ov = |pairs: &[(&str, &str)]| {
            let sets: Vec<(String, String)> = pairs
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect();
            crate::api::with_overrides(&DpInference::default(), &sets)
        };
        let i = ov(&[("te", "true"), ("n_action_steps", "3"), ("ss", "5")]).unwrap();
        assert!(i.temporal_ensembling);
        assert_eq!((i.n_action_steps, i.sampling_steps), (3, 5));
        // The full name after an alias (and vice versa) sets the same field.
        let i = ov(&[("ss", "5"), ("sampling_steps", "7")]).unwrap();
        assert_eq!(i.sampling_steps, 7);
        let err = ov(&[("eta", "0.5")]).unwrap_err().to_string();
        assert!(
            err.contains("eta") && err.contains("temporal_ensembling"),
            "{err}"
        );
        assert!(ov(&[("te", "maybe")]).is_err());
        let err = ov(&[("n_action_steps", "-1")]).unwrap_err().to_string();
        assert!(err.contains("n_action_steps=-1"), "{err}");
        let i = ov(&[("hold_steps", "10"), ("hold_interpolate", "true")]).unwrap();
        assert_eq!((i.hold_steps, i.hold_interpolate), (10, true));
        for bad in ["0", "101"] {
            let err = ov(&[("hold_steps", bad)]).unwrap_err().to_string();
            assert!(
                err.contains("hold_steps") && err.contains("1 ..= 100"),
                "{err}"
            );
        }
    }

    #[test]
    fn default_hold_is_absent_from_saved_configs() {
        // Content keys hash the serialised config: the default hold must not change them.
        let plain = toml::to_string(&DpInference::default()).unwrap();
        assert!(!plain.contains("hold"), "{plain}");
        let held = DpInference {
            hold_steps: 10,
            hold_interpolate: true,
            ..DpInference::default()
        };
        let text = toml::to_string(&held).unwrap();
        assert!(text.contains("hold_steps = 10") && text.contains("hold_interpolate = true"));
        assert_eq!(toml::from_str::<DpInference>(&text).unwrap(), held);
    }
}
