//! ACT-style configuration: the CVAE transformer, its training objective and the
//! chunked execution with exponential temporal ensembling.
//!
//! Defaults (`paper` profile) are the ACT reference's (Zhao et al. 2023, `imitate_episodes`
//! / `detr` defaults): chunk size 100, hidden 512, 8 heads, feed-forward 3200, 4 encoder
//! layers, 7 decoder layers, latent 32, dropout 0.1, kl_weight 10, AdamW lr 1e-5 and weight
//! decay 1e-4, batch 8, temporal ensembling `w_i = exp(-0.01 i)`. The paper takes its ACT
//! rows from other work and gives no ACT table, so the training budget follows its DP
//! column (100k iterations). `quick` is CI scale.

use serde::{Deserialize, Serialize};

use crate::api::{InferenceOverrides, Profile, RegistryConfig};
use crate::common::checks;
use crate::common::error::Result;
use crate::common::optim::{LrScheduleKind, OptimConfig};
use crate::cond_model::NormConfig;
use crate::nets::blocks::BlockDims;

/// Sizes of the CVAE transformer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActNetConfig {
    /// Model width d. Default 512.
    pub hidden_dim: usize,
    /// Attention heads (divides `hidden_dim`). Default 8.
    pub n_head: usize,
    /// Feed-forward width. Default 3200.
    pub ff_dim: usize,
    /// Layers of the CVAE (style) encoder over `[CLS, proprio, actions]`. Default 4.
    pub cvae_layers: usize,
    /// Encoder layers over the decoder's memory `[z, observation tokens]`. Default 4.
    pub enc_layers: usize,
    /// Decoder layers (learned queries cross-attending to the memory). Default 7.
    pub dec_layers: usize,
    /// Dimension of the latent z. Default 32.
    pub latent_dim: usize,
    /// Dropout in attention and feed-forward blocks. Default 0.1.
    pub dropout: f64,
}

impl Default for ActNetConfig {
    fn default() -> Self {
        ActNetConfig {
            hidden_dim: 512,
            n_head: 8,
            ff_dim: 3200,
            cvae_layers: 4,
            enc_layers: 4,
            dec_layers: 7,
            latent_dim: 32,
            dropout: 0.1,
        }
    }
}

impl ActNetConfig {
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
        checks::at_least_one(&[("net.hidden_dim", self.hidden_dim as u64)])?;
        checks::head_divides("net.n_head", self.n_head, "hidden_dim", self.hidden_dim)?;
        checks::at_least_one(&[
            ("net.ff_dim", self.ff_dim as u64),
            ("net.cvae_layers", self.cvae_layers as u64),
            ("net.enc_layers", self.enc_layers as u64),
            ("net.dec_layers", self.dec_layers as u64),
            ("net.latent_dim", self.latent_dim as u64),
        ])?;
        checks::probability("net.dropout", self.dropout)
    }
}

/// Inference-time settings of ACT; changing them never requires retraining.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActInference {
    /// Re-plan every step and blend every prediction for the current step with
    /// `w_i = exp(-m * i)`, `i = 0` the oldest (ACT's `temporal_agg`). When false, execute
    /// `n_action_steps` actions of each chunk, then re-plan. Default true.
    #[serde(alias = "te")]
    pub temporal_ensembling: bool,
    /// m of the ensembling weights. Default 0.01 (ACT); 0 is uniform, negative favours the
    /// newest prediction. Any finite number.
    #[serde(alias = "m")]
    pub ensemble_m: f64,
    /// Actions executed per chunk without temporal ensembling, `1 ..= chunk_size`.
    /// Default: the chunk size (ACT's `query_frequency` without `temporal_agg`).
    pub n_action_steps: usize,
}

impl Default for ActInference {
    fn default() -> Self {
        ActInference {
            temporal_ensembling: true,
            ensemble_m: 0.01,
            n_action_steps: 100,
        }
    }
}

impl ActInference {
    /// Checks ranges against the chunk size.
    pub fn validate(&self, chunk_size: usize) -> Result<()> {
        checks::finite("ensemble_m", self.ensemble_m)?;
        checks::steps_per_chunk("n_action_steps", self.n_action_steps, chunk_size)
    }
}

/// Everything that defines an ACT model and its default inference.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActConfig {
    /// Actions per predicted chunk, starting at the current step. Default 100.
    pub chunk_size: usize,
    /// Weight of the KL term of the CVAE objective. Default 10.
    pub kl_weight: f64,
    /// Network sizes.
    pub net: ActNetConfig,
    /// AdamW and its schedule. Default lr 1e-5, weight decay 1e-4, betas (0.9, 0.999),
    /// constant rate (ACT).
    pub optim: OptimConfig,
    /// Seed of initialisation, data order, dropout and the reparameterisation noise.
    /// Default 0 (the registry sets it from `--seed`).
    pub seed: u64,
    /// Range floors of the min-max normalizers (see [`NormConfig`]).
    pub normalizer: NormConfig,
    /// Batch size. Default 8.
    pub batch_size: usize,
    /// Optimisation steps. Default 100000.
    pub train_steps: u64,
    /// Default inference settings stored with the checkpoint.
    pub inference: ActInference,
}

impl Default for ActConfig {
    fn default() -> Self {
        Self::paper()
    }
}

impl ActConfig {
    /// The ACT reference's hyperparameters (see the module docs).
    pub fn paper() -> Self {
        ActConfig {
            chunk_size: 100,
            kl_weight: 10.0,
            net: ActNetConfig::default(),
            optim: OptimConfig {
                lr: 1e-5,
                betas: [0.9, 0.999],
                eps: 1e-8,
                weight_decay: 1e-4,
                lr_schedule: LrScheduleKind::Constant,
                lr_warmup_steps: 0,
                max_grad_norm: None,
            },
            seed: 0,
            normalizer: NormConfig::default(),
            batch_size: 8,
            train_steps: 100_000,
            inference: ActInference::default(),
        }
    }

    /// CI scale: chunk 10, d 64, 4 heads, ff 256, one layer each (CVAE encoder, encoder,
    /// decoder), latent 32, no dropout, lr 1e-3 with 100 warm-up steps then cosine, batch
    /// 64, 1000 steps.
    pub fn quick() -> Self {
        let mut c = Self::paper();
        c.chunk_size = 10;
        c.net = ActNetConfig {
            hidden_dim: 64,
            n_head: 4,
            ff_dim: 256,
            cvae_layers: 1,
            enc_layers: 1,
            dec_layers: 1,
            latent_dim: 32,
            dropout: 0.0,
        };
        c.optim.lr = 1e-3;
        c.optim.lr_schedule = LrScheduleKind::Cosine;
        c.optim.lr_warmup_steps = 100;
        c.batch_size = 64;
        c.train_steps = 1000;
        c.inference.n_action_steps = c.chunk_size;
        c
    }

    /// robosuite at CPU scale (`configs/sweeps/robomimic_mid.toml`), the budget of the
    /// other policies' `robomimic_mid`: the quick profile at d 128, ff 512, two encoder and
    /// decoder layers, 6000 steps.
    pub fn robomimic_mid() -> Self {
        let mut c = Self::quick();
        c.net.hidden_dim = 128;
        c.net.ff_dim = 512;
        c.net.enc_layers = 2;
        c.net.dec_layers = 2;
        c.train_steps = 6000;
        c
    }

    /// Checks every field, naming the bad value.
    pub fn validate(&self) -> Result<()> {
        self.normalizer.check()?;
        checks::at_least_one(&[
            ("chunk_size", self.chunk_size as u64),
            ("batch_size", self.batch_size as u64),
            ("train_steps", self.train_steps),
        ])?;
        checks::non_negative("kl_weight", self.kl_weight)?;
        self.net.validate()?;
        self.optim.validate()?;
        self.inference.validate(self.chunk_size)
    }
}

impl RegistryConfig for ActConfig {
    fn check_layout(&self, layout: &segbench_core::ObsLayout) -> Result<()> {
        self.normalizer.check_layout(layout)
    }
    type Inference = ActInference;
    const PROFILES: &'static [Profile<Self>] = &[
        ("quick", Self::quick),
        ("paper", Self::paper),
        ("robomimic_mid", Self::robomimic_mid),
    ];
    fn seed_mut(&mut self) -> &mut u64 {
        &mut self.seed
    }
    fn check(&self) -> Result<()> {
        ActConfig::validate(self)
    }
    fn batch_size(&self) -> usize {
        self.batch_size
    }
    fn train_steps(&self) -> u64 {
        self.train_steps
    }
    fn inference(&self) -> &ActInference {
        &self.inference
    }
}

impl InferenceOverrides for ActInference {
    fn check(&self) -> Result<()> {
        checks::finite("ensemble_m", self.ensemble_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn profiles_and_overrides() {
        ActConfig::quick().validate().unwrap();
        ActConfig::paper().validate().unwrap();
        let p = ActConfig::paper();
        assert_eq!(
            (p.chunk_size, p.net.latent_dim, p.kl_weight),
            (100, 32, 10.0)
        );
        assert_eq!(p.inference.ensemble_m, 0.01);
        assert!(ActConfig::named_profile("paper_robomimic").is_err());
        let mut c = ActConfig::quick();
        c.inference.n_action_steps = 11;
        let err = c.validate().unwrap_err().to_string();
        assert!(
            err.contains("n_action_steps") && err.contains("1 ..= 10"),
            "{err}"
        );
        let sets: Vec<(String, String)> = [("te", "false"), ("m", "0.1")]
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        let mut i = crate::api::with_overrides(&ActInference::default(), &sets).unwrap();
        assert!(!i.temporal_ensembling && i.ensemble_m == 0.1);
        let bad = vec![("sampling_steps".to_string(), "3".to_string())];
        let err = crate::api::with_overrides(&i, &bad)
            .unwrap_err()
            .to_string();
        assert!(err.contains("ensemble_m"), "{err}");
        i.ensemble_m = f64::NAN;
        assert!(i.validate(10).is_err());
        let n = ActNetConfig {
            n_head: 7,
            ..Default::default()
        };
        assert!(n.validate().unwrap_err().to_string().contains("n_head"));
    }
}
