//! BC configuration: the MLP, its training run and its chunked execution. `quick` is CI
//! scale; `paper` is robomimic's BC low-dim size (two hidden layers of 1024, lr 1e-4,
//! batch 100), the usual plain-regression baseline of the robomimic study.

use serde::{Deserialize, Serialize};

use crate::api::{InferenceOverrides, Profile, RegistryConfig};
use crate::common::checks;
use crate::common::error::{EngineError, Result};
use crate::common::normalizer::NormConfig;
use crate::common::optim::{LrScheduleKind, OptimConfig};

/// Inference-time settings of BC; changing them never requires retraining.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BcInference {
    /// Actions executed per predicted chunk, `1 ..= chunk_size`. Default 1 (re-plan every
    /// step, plain BC).
    #[serde(alias = "n_exec")]
    pub n_action_steps: usize,
}

impl Default for BcInference {
    fn default() -> Self {
        BcInference { n_action_steps: 1 }
    }
}

impl BcInference {
    /// Checks ranges against the chunk size, naming the bad value.
    pub fn validate(&self, chunk_size: usize) -> Result<()> {
        checks::steps_per_chunk("n_action_steps", self.n_action_steps, chunk_size)
    }
}

/// Everything that defines a BC model and its default inference.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BcConfig {
    /// Observation frames in the input (history, padded with the first frame). Default 1.
    pub n_obs_steps: usize,
    /// Actions per predicted chunk, starting at the current step. Default 1.
    pub chunk_size: usize,
    /// Widths of the hidden layers (Mish activations). Default `[1024, 1024]`.
    pub hidden: Vec<usize>,
    /// Normalisation range floors.
    pub normalizer: NormConfig,
    /// AdamW and its schedule.
    pub optim: OptimConfig,
    /// Batch size. Default 100.
    pub batch_size: usize,
    /// Optimisation steps. Default 100000.
    pub train_steps: u64,
    /// Seed of weight initialisation and data order.
    pub seed: u64,
    /// Default inference settings stored with the checkpoint.
    pub inference: BcInference,
}

impl Default for BcConfig {
    fn default() -> Self {
        BcConfig {
            n_obs_steps: 1,
            chunk_size: 1,
            hidden: vec![1024, 1024],
            normalizer: NormConfig::default(),
            optim: OptimConfig {
                lr: 1e-4,
                betas: [0.9, 0.999],
                weight_decay: 0.0,
                lr_schedule: LrScheduleKind::Constant,
                lr_warmup_steps: 0,
                ..OptimConfig::default()
            },
            batch_size: 100,
            train_steps: 100_000,
            seed: 0,
            inference: BcInference::default(),
        }
    }
}

impl BcConfig {
    /// The paper-scale profile (robomimic BC low-dim sizes).
    pub fn paper() -> Self {
        Self::default()
    }

    /// CI scale: two hidden layers of 256, a higher learning rate, 1500 steps.
    pub fn quick() -> Self {
        BcConfig {
            hidden: vec![256, 256],
            optim: OptimConfig {
                lr: 1e-3,
                ..Self::default().optim
            },
            batch_size: 64,
            train_steps: 1500,
            ..Self::default()
        }
    }

    /// Checks every field, naming the bad one.
    pub fn validate(&self) -> Result<()> {
        self.normalizer.check()?;
        checks::at_least_one(&[
            ("n_obs_steps", self.n_obs_steps as u64),
            ("chunk_size", self.chunk_size as u64),
            ("batch_size", self.batch_size as u64),
            ("train_steps", self.train_steps),
        ])?;
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return Err(EngineError::invalid(
                "hidden",
                format!("{:?}", self.hidden),
                "a non-empty list of positive widths",
            ));
        }
        self.optim.validate()?;
        self.inference.validate(self.chunk_size)
    }
}

impl RegistryConfig for BcConfig {
    fn check_layout(&self, layout: &segbench_core::ObsLayout) -> Result<()> {
        self.normalizer.check_layout(layout)
    }
    type Inference = BcInference;
    const PROFILES: &'static [Profile<Self>] = &[("quick", Self::quick), ("paper", Self::paper)];
    fn seed_mut(&mut self) -> &mut u64 {
        &mut self.seed
    }
    fn check(&self) -> Result<()> {
        BcConfig::validate(self)
    }
    fn batch_size(&self) -> usize {
        self.batch_size
    }
    fn train_steps(&self) -> u64 {
        self.train_steps
    }
    fn inference(&self) -> &BcInference {
        &self.inference
    }
}

impl InferenceOverrides for BcInference {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn profiles_validate_and_bad_values_are_named() {
        BcConfig::quick().validate().unwrap();
        BcConfig::paper().validate().unwrap();
        assert!(BcConfig::named_profile("huge")
            .unwrap_err()
            .to_string()
            .contains("quick"));
        let c = BcConfig {
            hidden: vec![],
            ..BcConfig::quick()
        };
        assert!(c.validate().unwrap_err().to_string().contains("hidden"));
        let c = BcConfig {
            inference: BcInference { n_action_steps: 2 },
            ..BcConfig::quick()
        };
        assert!(c.validate().unwrap_err().to_string().contains("1 ..= 1"));
    }
}
