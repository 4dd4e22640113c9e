//! Noise-prediction networks `eps_theta(x_k, k, cond)`.
//!
//! A network maps noisy trajectories `x_k` `(B, T, D)`, f32 timesteps `(B,)` and a flat
//! condition `(B, C)` to predicted noise `(B, T, D)` ([`NoiseModel`]). Two architectures,
//! chosen by the serde [`NetConfig`] (`kind = "mlp" | "transformer"`): a small MLP for CI
//! scale ([`mlp`]) and diffusion_policy's TransformerForDiffusion shape ([`transformer`]).
//! The data-dependent sizes (T, D, C and how C splits into observation tokens) are a
//! separate [`NetShape`], fixed by the policy, not by the user.

pub mod attention;
pub mod blocks;
pub mod flops;
pub mod fused;
pub mod layers;
pub mod mlp;
pub mod simd;
pub mod skinny;
pub mod tokens;
pub mod transformer;
pub mod vexp;

use candle_core::Tensor;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::common::error::{EngineError, Result};
use crate::common::params::ParamBuilder;
pub use layers::Activation;
use layers::Ctx;
pub use mlp::{MlpConfig, MlpNet};
pub use transformer::{TransformerConfig, TransformerNet};

/// A noise-prediction network.
pub trait NoiseModel {
    /// The data shape the network was built for.
    fn shape(&self) -> &NetShape;

    /// Inference: `x` `(B, T, D)`, `timesteps` `(B,)` f32, `cond` `(B, C)` -> eps `(B, T, D)`.
    /// No dropout. Off the CPU it uses candle's fused LayerNorm/softmax kernels, which are
    /// not differentiable: train with [`forward_train`](NoiseModel::forward_train). The
    /// result is detached from the autograd graph: the weights are `Var`s, so an attached
    /// epsilon would keep every activation of the pass alive, and a DDIM loop chains its
    /// steps through `x`, so a whole sampling run's activations (17 GB for SegDiff's paper
    /// net at 25 environments, SS 50) would live until its output is dropped.
    fn forward(&self, x: &Tensor, timesteps: &Tensor, cond: &Tensor) -> Result<Tensor>;

    /// Training: differentiable everywhere, dropout masks drawn from `rng`.
    fn forward_train(
        &self,
        x: &Tensor,
        timesteps: &Tensor,
        cond: &Tensor,
        rng: &mut ChaCha8Rng,
    ) -> Result<Tensor>;
}

/// The data-dependent sizes of a noise network.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetShape {
    /// T: trajectory length (SegDiff: L, DP: horizon).
    pub horizon: usize,
    /// D: values per trajectory step.
    pub action_dim: usize,
    /// C: length of the flat condition vector (0 for an unconditional model).
    pub cond_dim: usize,
    /// Number of observation tokens C splits into (the transformer's `n_obs_steps`;
    /// `C / cond_tokens` values each). Must be 0 iff `cond_dim` is 0. The MLP ignores it.
    pub cond_tokens: usize,
}

impl NetShape {
    /// Checks that the sizes are positive and that `cond_dim` splits into `cond_tokens`.
    pub fn validate(&self) -> Result<()> {
        if self.horizon == 0 {
            return Err(EngineError::invalid("net shape horizon", 0, "1 or more"));
        }
        if self.action_dim == 0 {
            return Err(EngineError::invalid("net shape action_dim", 0, "1 or more"));
        }
        let ok = if self.cond_dim == 0 {
            self.cond_tokens == 0
        } else {
            self.cond_tokens > 0 && self.cond_dim.is_multiple_of(self.cond_tokens)
        };
        if !ok {
            return Err(EngineError::invalid(
                "net shape cond_tokens",
                format!("{} (cond_dim {})", self.cond_tokens, self.cond_dim),
                "a positive divisor of cond_dim, or 0 when cond_dim is 0",
            ));
        }
        Ok(())
    }

    /// Checks a forward call's inputs; returns the batch size.
    pub fn check_inputs(&self, x: &Tensor, timesteps: &Tensor, cond: &Tensor) -> Result<usize> {
        let b = x.dims().first().copied().unwrap_or(0);
        if x.dims() != [b, self.horizon, self.action_dim] {
            return Err(EngineError::shape(
                "x_k",
                ["B", &self.horizon.to_string(), &self.action_dim.to_string()],
                x.dims(),
            ));
        }
        if timesteps.dims() != [b] {
            return Err(EngineError::shape("timesteps", [b], timesteps.dims()));
        }
        if cond.dims() != [b, self.cond_dim] {
            return Err(EngineError::shape("cond", [b, self.cond_dim], cond.dims()));
        }
        Ok(b)
    }
}

/// Which network to build, with its hyperparameters. Serialised with a `kind` tag:
/// `{"kind": "mlp", "hidden": [256, 256]}` or `{"kind": "transformer", "n_layer": 4}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum NetConfig {
    /// [`MlpNet`].
    Mlp(MlpConfig),
    /// [`TransformerNet`].
    Transformer(TransformerConfig),
}

impl Default for NetConfig {
    fn default() -> Self {
        NetConfig::Mlp(MlpConfig::default())
    }
}

impl NetConfig {
    /// Checks the hyperparameters.
    pub fn validate(&self) -> Result<()> {
        match self {
            NetConfig::Mlp(c) => c.validate(),
            NetConfig::Transformer(c) => c.validate(),
        }
    }

    /// The `kind` name.
    pub fn kind(&self) -> &'static str {
        match self {
            NetConfig::Mlp(_) => "mlp",
            NetConfig::Transformer(_) => "transformer",
        }
    }
}

/// A network built from a [`NetConfig`].
#[derive(Debug, Clone)]
pub enum NoiseNet {
    /// MLP.
    Mlp(MlpNet),
    /// Transformer.
    Transformer(TransformerNet),
}

impl NoiseNet {
    /// Builds (or, for names already in the builder's store, re-binds) the network.
    pub fn new(config: &NetConfig, shape: &NetShape, pb: &mut ParamBuilder) -> Result<Self> {
        config.validate()?;
        shape.validate()?;
        Ok(match config {
            NetConfig::Mlp(c) => NoiseNet::Mlp(MlpNet::new(c, shape, pb)?),
            NetConfig::Transformer(c) => NoiseNet::Transformer(TransformerNet::new(c, shape, pb)?),
        })
    }
}

impl NoiseModel for NoiseNet {
    fn shape(&self) -> &NetShape {
        match self {
            NoiseNet::Mlp(n) => n.shape(),
            NoiseNet::Transformer(n) => n.shape(),
        }
    }

    fn forward(&self, x: &Tensor, timesteps: &Tensor, cond: &Tensor) -> Result<Tensor> {
        let eps = match self {
            NoiseNet::Mlp(n) => n.forward_ctx(x, timesteps, cond, &mut Ctx::Eval),
            NoiseNet::Transformer(n) => n.forward_ctx(x, timesteps, cond, &mut Ctx::Eval),
        }?;
        Ok(eps.detach())
    }

    fn forward_train(
        &self,
        x: &Tensor,
        timesteps: &Tensor,
        cond: &Tensor,
        rng: &mut ChaCha8Rng,
    ) -> Result<Tensor> {
        match self {
            NoiseNet::Mlp(n) => n.forward_ctx(x, timesteps, cond, &mut Ctx::Train(rng)),
            NoiseNet::Transformer(n) => n.forward_ctx(x, timesteps, cond, &mut Ctx::Train(rng)),
        }
    }
}

macro_rules! impl_noise_model {
    ($t:ty) => {
        impl NoiseModel for $t {
            fn shape(&self) -> &NetShape {
                <$t>::shape(self)
            }
            fn forward(&self, x: &Tensor, timesteps: &Tensor, cond: &Tensor) -> Result<Tensor> {
                Ok(self
                    .forward_ctx(x, timesteps, cond, &mut Ctx::Eval)?
                    .detach())
            }
            fn forward_train(
                &self,
                x: &Tensor,
                timesteps: &Tensor,
                cond: &Tensor,
                rng: &mut ChaCha8Rng,
            ) -> Result<Tensor> {
                self.forward_ctx(x, timesteps, cond, &mut Ctx::Train(rng))
            }
        }
    };
}
impl_noise_model!(MlpNet);
impl_noise_model!(TransformerNet);
