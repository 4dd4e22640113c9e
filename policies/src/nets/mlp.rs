//! A small MLP noise network for CI-scale runs.
//!
//! `eps = head(act(... act(W_1 [flatten(x_k); temb(k); cond]) ...))`, reshaped to
//! `(B, T, D)`. The timestep embedding is diffusion_policy's diffusion-step encoder:
//! sinusoidal features of width `time_emb_dim`, then `Linear(e, 4e) -> Mish -> Linear(4e, e)`.
//! Layers use PyTorch's default `nn.Linear` initialisation.

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use crate::common::error::{EngineError, Result};
use crate::common::params::ParamBuilder;
use crate::nets::layers::{mish, sinusoidal_embedding, Activation, Ctx, Linear};
use crate::nets::NetShape;

/// MLP hyperparameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MlpConfig {
    /// Widths of the hidden layers. Default `[256, 256, 256]`.
    pub hidden: Vec<usize>,
    /// Width of the timestep embedding (even, >= 4). Default 64.
    pub time_emb_dim: usize,
    /// Hidden activation, `mish` or `silu`. Default `mish`.
    pub activation: Activation,
}

impl Default for MlpConfig {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256, 256],
            time_emb_dim: 64,
            activation: Activation::Mish,
        }
    }
}

impl MlpConfig {
    /// Checks the hyperparameters.
    pub fn validate(&self) -> Result<()> {
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return Err(EngineError::invalid(
                "mlp.hidden",
                format!("{:?}", self.hidden),
                "a non-empty list of positive widths",
            ));
        }
        if self.time_emb_dim < 4 || !self.time_emb_dim.is_multiple_of(2) {
            return Err(EngineError::invalid(
                "mlp.time_emb_dim",
                self.time_emb_dim,
                "an even number >= 4",
            ));
        }
        Ok(())
    }
}

/// The MLP noise network.
#[derive(Debug, Clone)]
pub struct MlpNet {
    shape: NetShape,
    time_emb_dim: usize,
    time1: Linear,
    time2: Linear,
    layers: Vec<Linear>,
    head: Linear,
    activation: Activation,
}

impl MlpNet {
    /// Builds the network (parameters under `time_mlp.{0,1}`, `layers.{i}`, `head`).
    pub fn new(config: &MlpConfig, shape: &NetShape, pb: &mut ParamBuilder) -> Result<Self> {
        config.validate()?;
        shape.validate()?;
        let e = config.time_emb_dim;
        let flat = shape.horizon * shape.action_dim;
        let time1 = Linear::torch_default(&mut pb.sub("time_mlp.0"), e, 4 * e)?;
        let time2 = Linear::torch_default(&mut pb.sub("time_mlp.1"), 4 * e, e)?;
        let mut layers = Vec::with_capacity(config.hidden.len());
        let mut width = flat + e + shape.cond_dim;
        for (i, &h) in config.hidden.iter().enumerate() {
            layers.push(Linear::torch_default(
                &mut pb.sub(format!("layers.{i}")),
                width,
                h,
            )?);
            width = h;
        }
        let head = Linear::torch_default(&mut pb.sub("head"), width, flat)?;
        Ok(Self {
            shape: shape.clone(),
            time_emb_dim: e,
            time1,
            time2,
            layers,
            head,
            activation: config.activation,
        })
    }

    /// The data shape.
    pub fn shape(&self) -> &NetShape {
        &self.shape
    }

    /// Forward pass in the given context (see [`crate::nets::NoiseModel`]).
    pub fn forward_ctx(
        &self,
        x: &Tensor,
        timesteps: &Tensor,
        cond: &Tensor,
        _ctx: &mut Ctx,
    ) -> Result<Tensor> {
        let b = self.shape.check_inputs(x, timesteps, cond)?;
        let flat = self.shape.horizon * self.shape.action_dim;
        let temb = sinusoidal_embedding(timesteps, self.time_emb_dim)?;
        let temb = self.time2.forward(&mish(&self.time1.forward(&temb)?)?)?;
        let xf = x.reshape((b, flat))?;
        let mut h = if self.shape.cond_dim > 0 {
            Tensor::cat(&[&xf, &temb, cond], 1)?
        } else {
            Tensor::cat(&[&xf, &temb], 1)?
        };
        for l in &self.layers {
            h = self.activation.apply(&l.forward(&h)?)?;
        }
        Ok(self
            .head
            .forward(&h)?
            .reshape((b, self.shape.horizon, self.shape.action_dim))?)
    }
}
