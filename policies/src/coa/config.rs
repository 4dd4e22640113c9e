//! Chain-of-Action configuration: keyframe segmentation, the encoder-decoder with its
//! multi-token-prediction heads, the training objective, and the inference settings of
//! dynamic stopping and the reverse temporal ensemble.
//!
//! The `paper` profile is the authors' open-source configuration (Zhang et al., NeurIPS
//! 2025, `ByteDance-Seed/Chain-of-Action`; `shared/research/baselines.md` 2.7): width 512,
//! 4 encoder and 6 decoder layers, 8 heads, feed-forward 3200, dropout 0.1, 2 MTP heads,
//! AdamW lr 1e-4 / weight decay 1e-4, gradient clip 1, constant rate, batch 128, 20k steps;
//! stop threshold 0.01, ensemble gain 0.01, progress guard 0.002. `quick` is CI scale.

use serde::{Deserialize, Serialize};

use segbench_core::traj::KeyposeConfig;

use crate::api::{FieldNeed, InferenceOverrides, Profile, RegistryConfig, EEF_POS, EEF_QUAT};
use crate::common::checks;
use crate::common::error::{EngineError, Result};
use crate::common::optim::{LrScheduleKind, OptimConfig};
use crate::cond_model::NormConfig;
use crate::nets::blocks::BlockDims;

/// Sizes of the encoder-decoder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CoaNetConfig {
    /// Model width d (even, for the sinusoidal positions). Default 512.
    pub hidden_dim: usize,
    /// Attention heads (divides `hidden_dim`). Default 8.
    pub n_head: usize,
    /// Feed-forward width. Default 3200.
    pub ff_dim: usize,
    /// Encoder layers over the observation and proprio tokens. Default 4.
    pub enc_layers: usize,
    /// Causal decoder layers shared by every MTP head. Default 6.
    pub dec_layers: usize,
    /// Multi-token-prediction heads: head j at chain position i predicts step i + j. Default 2
    /// (the open-source code; the paper used 5).
    pub mtp_heads: usize,
    /// Dropout in attention and feed-forward blocks. Default 0.1.
    pub dropout: f64,
}

impl Default for CoaNetConfig {
    fn default() -> Self {
        CoaNetConfig {
            hidden_dim: 512,
            n_head: 8,
            ff_dim: 3200,
            enc_layers: 4,
            dec_layers: 6,
            mtp_heads: 2,
            dropout: 0.1,
        }
    }
}

impl CoaNetConfig {
    /// Sizes of one encoder / decoder block.
    pub fn block(&self) -> BlockDims {
        BlockDims {
            dim: self.hidden_dim,
            n_head: self.n_head,
            ff_dim: self.ff_dim,
            p_drop: self.dropout,
        }
    }

    /// Checks the sizes, naming the bad one.
    pub fn validate(&self) -> Result<()> {
        if self.hidden_dim < 4 || !self.hidden_dim.is_multiple_of(2) {
            return Err(EngineError::invalid(
                "net.hidden_dim",
                self.hidden_dim,
                "an even number >= 4",
            ));
        }
        checks::head_divides("net.n_head", self.n_head, "hidden_dim", self.hidden_dim)?;
        checks::at_least_one(&[
            ("net.ff_dim", self.ff_dim as u64),
            ("net.enc_layers", self.enc_layers as u64),
            ("net.dec_layers", self.dec_layers as u64),
            ("net.mtp_heads", self.mtp_heads as u64),
        ])?;
        checks::probability("net.dropout", self.dropout)
    }
}

/// Inference settings of CoA; changing them never requires retraining.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CoaInference {
    /// Dynamic stopping: the chain ends once `|k - p| - |k - c| < stop_threshold` (and
    /// `(k - p) . (k - c) >= 0`), on normalised xyz, with k the predicted keyframe, c the
    /// newest action and p the current position. Default 0.01 (`execute_threshold`).
    #[serde(alias = "execute_threshold")]
    pub stop_threshold: f32,
    /// Apply the stop rule (default true). False generates every chain to
    /// `max_chain_len`: fixed-length chains, the ablation without dynamic stopping and the
    /// setting `segbench bench` times against the PyTorch reference (whose loop has the same
    /// length then). Absent from saved configs when true.
    #[serde(skip_serializing_if = "is_true")]
    pub dynamic_stop: bool,
    /// Longest chain generated; 0 (default) is the longest training segment, the cap the
    /// model was trained for. Larger values are clamped to it.
    #[serde(alias = "chain_cap")]
    pub max_chain_len: usize,
    /// Reverse temporal ensemble over every prediction of the segment (default true);
    /// false executes the first action of each chain after dropping leading actions that
    /// make too little progress (the authors' variant without ensembling).
    #[serde(alias = "te")]
    pub temporal_ensemble: bool,
    /// Ensemble weights `exp(-gain * i)`, `i = 0` the oldest prediction. Default 0.01.
    #[serde(alias = "gain", alias = "m")]
    pub ensemble_gain: f64,
    /// Progress guard: a candidate must be this much closer (normalised xyz) to the
    /// keyframe than the previous action, else the next column is tried. Default 0.002.
    #[serde(alias = "progress")]
    pub min_progress: f32,
    /// Keyframe hold, a departure from the paper for controllers that lag (robosuite's OSC):
    /// once the keyframe column is executed, the keyframe action is repeated for up to this
    /// many further control steps, ending early when the end effector is within
    /// `keyframe_hold_tol` of it, before the next segment's first chain. 0 (default, and the
    /// `paper` profile): the next chain starts at the next step, as the authors' code does
    /// (under a motion planner every action is reached before the next). Absent from saved
    /// configs when 0, so models trained before it keep their keys.
    #[serde(skip_serializing_if = "is_zero")]
    pub keyframe_hold: usize,
    /// Arrival distance that ends a keyframe hold early, in metres of end-effector position.
    /// Default 0.01 (SegDiff's `delta_r`). Absent from saved configs at the default.
    #[serde(skip_serializing_if = "is_default_hold_tol")]
    pub keyframe_hold_tol: f32,
}

/// Default [`CoaInference::keyframe_hold_tol`] (metres).
pub const DEFAULT_HOLD_TOL: f32 = 0.01;

fn is_zero(v: &usize) -> bool {
    *v == 0
}

fn is_default_hold_tol(v: &f32) -> bool {
    *v == DEFAULT_HOLD_TOL
}

impl Default for CoaInference {
    fn default() -> Self {
        CoaInference {
            stop_threshold: 0.01,
            dynamic_stop: true,
            max_chain_len: 0,
            temporal_ensemble: true,
            ensemble_gain: 0.01,
            min_progress: 0.002,
            keyframe_hold: 0,
            keyframe_hold_tol: DEFAULT_HOLD_TOL,
        }
    }
}

fn is_true(v: &bool) -> bool {
    *v
}

impl InferenceOverrides for CoaInference {
    fn check(&self) -> Result<()> {
        checks::non_negative("stop_threshold", self.stop_threshold)?;
        checks::finite("ensemble_gain", self.ensemble_gain)?;
        checks::non_negative("min_progress", self.min_progress)?;
        checks::non_negative("keyframe_hold_tol", self.keyframe_hold_tol)?;
        Ok(())
    }
}

/// Everything that defines a CoA model and its default inference.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CoaConfig {
    /// PerAct-style keyframe thresholds (the segmentation SegDiff uses too).
    pub keypose: KeyposeConfig,
    /// Place a stop keyframe at the first frame of its stopped run, as PerAct's own rule
    /// does, instead of the extractor's last frame (the dwell then starts the next segment).
    /// Default false: on push_button (50 demos, 3000 steps, one seed, 25 episodes) it gave
    /// 88% against 96% for the extractor's frame.
    pub keyframe_at_arrival: bool,
    /// CoA's start rule: a first keyframe earlier than this frame is merged into frame 0,
    /// otherwise frame 0 is prepended. Default 10.
    pub first_keyframe_min: usize,
    /// Cap on the chain length (actions per segment, both ends included); a demonstrated
    /// segment longer than this is an error naming the demo. 0 (default) takes the
    /// longest segment of the data, as the authors' `num_queries`.
    pub max_chain_len: usize,
    /// Weight of the latent-consistency L1 term. Default 1.
    pub latent_weight: f64,
    /// Network sizes.
    pub net: CoaNetConfig,
    /// AdamW. Default lr 1e-4, betas (0.9, 0.999), weight decay 1e-4, constant rate, clip 1.
    pub optim: OptimConfig,
    /// Seed of initialisation, data draws and dropout. Default 0 (set from `--seed`).
    pub seed: u64,
    /// Range floors of the min-max normalizers (see [`NormConfig`]).
    pub normalizer: NormConfig,
    /// Batch size. Default 128.
    pub batch_size: usize,
    /// Optimisation steps. Default 20000.
    pub train_steps: u64,
    /// Default inference settings stored with the checkpoint.
    pub inference: CoaInference,
}

impl Default for CoaConfig {
    fn default() -> Self {
        Self::paper()
    }
}

impl CoaConfig {
    /// The authors' open-source hyperparameters (see the module docs).
    pub fn paper() -> Self {
        CoaConfig {
            keypose: KeyposeConfig::default(),
            keyframe_at_arrival: false,
            first_keyframe_min: 10,
            max_chain_len: 0,
            latent_weight: 1.0,
            net: CoaNetConfig::default(),
            optim: OptimConfig {
                lr: 1e-4,
                betas: [0.9, 0.999],
                eps: 1e-8,
                weight_decay: 1e-4,
                lr_schedule: LrScheduleKind::Constant,
                lr_warmup_steps: 0,
                max_grad_norm: Some(1.0),
            },
            seed: 0,
            normalizer: NormConfig::default(),
            batch_size: 128,
            train_steps: 20_000,
            inference: CoaInference::default(),
        }
    }

    /// CI scale: d 64, 4 heads, ff 256, one encoder and two decoder layers, 2 MTP heads, no
    /// dropout, lr 1e-3 with 100 warm-up steps then cosine, batch 32, 1000 steps (about 1.6
    /// CPU-minutes on 50 reach_target demos; 500 steps at batch 64 left the keyframe
    /// predictions centimetres off and reached 12%, 1000 x 32 reached 100%).
    pub fn quick() -> Self {
        let mut c = Self::paper();
        c.net = CoaNetConfig {
            hidden_dim: 64,
            n_head: 4,
            ff_dim: 256,
            enc_layers: 1,
            dec_layers: 2,
            mtp_heads: 2,
            dropout: 0.0,
        };
        c.optim.lr = 1e-3;
        c.optim.lr_schedule = LrScheduleKind::Cosine;
        c.optim.lr_warmup_steps = 100;
        c.batch_size = 32;
        c.train_steps = 1000;
        c
    }

    /// robosuite at CPU scale (`configs/sweeps/robomimic_mid.toml`), the budget of the
    /// other policies' `robomimic_mid`: the quick profile at d 128, ff 512, two encoder and
    /// three decoder layers, batch 64, 6000 steps.
    pub fn robomimic_mid() -> Self {
        let mut c = Self::quick();
        c.net.hidden_dim = 128;
        c.net.ff_dim = 512;
        c.net.enc_layers = 2;
        c.net.dec_layers = 3;
        c.batch_size = 64;
        c.train_steps = 6000;
        c
    }

    /// Checks every field, naming the bad value.
    pub fn validate(&self) -> Result<()> {
        self.normalizer.check()?;
        self.keypose
            .validate()
            .map_err(|e| EngineError::invalid("keypose", e, "valid keypose thresholds"))?;
        if self.max_chain_len == 1 {
            return Err(EngineError::invalid(
                "max_chain_len",
                1,
                "0 (from the data) or 2 or more",
            ));
        }
        checks::non_negative("latent_weight", self.latent_weight)?;
        checks::at_least_one(&[
            ("batch_size", self.batch_size as u64),
            ("train_steps", self.train_steps),
        ])?;
        self.net.validate()?;
        self.optim.validate()?;
        self.inference.check()
    }
}

impl RegistryConfig for CoaConfig {
    fn check_layout(&self, layout: &segbench_core::ObsLayout) -> Result<()> {
        self.normalizer.check_layout(layout)
    }
    type Inference = CoaInference;
    const PROFILES: &'static [Profile<Self>] = &[
        ("quick", Self::quick),
        ("paper", Self::paper),
        ("robomimic_mid", Self::robomimic_mid),
    ];
    fn seed_mut(&mut self) -> &mut u64 {
        &mut self.seed
    }
    fn check(&self) -> Result<()> {
        CoaConfig::validate(self)
    }
    fn batch_size(&self) -> usize {
        self.batch_size
    }
    fn train_steps(&self) -> u64 {
        self.train_steps
    }
    fn effective_batch(&self, _train_samples: usize) -> usize {
        // Every row draws a segment, then a start inside it, with replacement: the batch is
        // never capped by the number of segments.
        self.batch_size
    }
    fn inference(&self) -> &CoaInference {
        &self.inference
    }
    fn required_fields(&self) -> Vec<FieldNeed> {
        // The proprio token and the stop rule compare actions with the end-effector pose.
        vec![EEF_POS, EEF_QUAT]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn profiles_checks_and_aliases() {
        CoaConfig::quick().validate().unwrap();
        let p = CoaConfig::paper();
        p.validate().unwrap();
        assert_eq!(
            (
                p.net.hidden_dim,
                p.net.enc_layers,
                p.net.dec_layers,
                p.net.ff_dim
            ),
            (512, 4, 6, 3200)
        );
        assert_eq!((p.batch_size, p.train_steps), (128, 20_000));
        assert_eq!(p.optim.max_grad_norm, Some(1.0));
        assert!(CoaConfig::named_profile("huge").is_err());
        let mut c = CoaConfig::quick();
        c.net.hidden_dim = 63;
        assert!(c.validate().unwrap_err().to_string().contains("hidden_dim"));
        let mut c = CoaConfig::quick();
        c.max_chain_len = 1;
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("max_chain_len"));
        let sets: Vec<(String, String)> = [
            ("te", "false"),
            ("gain", "0.1"),
            ("execute_threshold", "0.02"),
        ]
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
        let i = crate::api::with_overrides(&CoaInference::default(), &sets).unwrap();
        assert!(!i.temporal_ensemble && i.ensemble_gain == 0.1 && i.stop_threshold == 0.02);
        let bad = vec![("min_progress".to_string(), "-1".to_string())];
        let err = crate::api::with_overrides(&i, &bad)
            .unwrap_err()
            .to_string();
        assert!(err.contains("min_progress"), "{err}");
    }
}
