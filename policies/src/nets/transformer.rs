//! diffusion_policy's `TransformerForDiffusion` (obs_as_cond, time_as_cond variant).
//!
//! - Encoder memory: one time token (sinusoidal embedding of k, width `n_emb`) followed by
//!   `cond_tokens` observation tokens (`Linear(C / cond_tokens, n_emb)` of each slice of the
//!   flat condition), plus a learned position embedding, then either an MLP
//!   (`Linear(d, 4d) -> Mish -> Linear(4d, d)`, `n_cond_layers = 0`, DP's default) or
//!   `n_cond_layers` pre-norm transformer encoder layers.
//! - Decoder: the T action steps, `Linear(D, n_emb)` plus a learned position embedding,
//!   through `n_layer` pre-norm (`norm_first`) decoder layers: masked self-attention,
//!   cross-attention to the memory, GELU (erf) feed-forward of width `ff_dim`; then a final
//!   LayerNorm and `Linear(n_emb, D)`.
//! - `causal_attn`: step i attends to steps `<= i` and to memory tokens `s <= i + 1` (the
//!   time token and the observation tokens up to its own index), DP's masks.
//! - Dropout `p_drop_emb` on both embeddings; `p_drop_attn` on attention probabilities,
//!   sublayer outputs and inside the feed-forward (PyTorch's `dropout` of the layers).
//! - Initialisation as DP: Linear weights and position embeddings N(0, 0.02), biases 0,
//!   LayerNorm 1/0; weight decay on Linear weights only.

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use crate::common::checks;
use crate::common::error::{EngineError, Result};
use crate::common::params::{Init, ParamBuilder};
use crate::nets::blocks::{BlockDims, DecoderBlock, EncoderBlock};
use crate::nets::layers::{mish, sinusoidal_embedding, Ctx, LayerNorm, Linear, MASK_VALUE};
use crate::nets::NetShape;

/// Transformer hyperparameters. Defaults are the paper profile (DP's transformer config:
/// `n_emb` 256, 4 heads, 8 layers, ff 1024, causal, attention dropout 0.3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TransformerConfig {
    /// Model width d (hidden dim). Default 256.
    pub n_emb: usize,
    /// Attention heads (must divide `n_emb`). Default 4.
    pub n_head: usize,
    /// Decoder layers. Default 8.
    pub n_layer: usize,
    /// Feed-forward width. Default 1024 (= 4 * n_emb as in DP).
    pub ff_dim: usize,
    /// Encoder layers over the memory tokens; 0 uses DP's MLP encoder. Default 0.
    pub n_cond_layers: usize,
    /// Causal self-attention and DP's memory mask. Default true.
    pub causal_attn: bool,
    /// Dropout on the token and memory embeddings. Default 0.0.
    pub p_drop_emb: f64,
    /// Dropout in attention and feed-forward blocks. Default 0.3.
    pub p_drop_attn: f64,
}

impl Default for TransformerConfig {
    fn default() -> Self {
        Self::paper()
    }
}

impl TransformerConfig {
    /// Sizes of one encoder / decoder block.
    pub fn block(&self) -> BlockDims {
        BlockDims {
            dim: self.n_emb,
            n_head: self.n_head,
            ff_dim: self.ff_dim,
            p_drop: self.p_drop_attn,
        }
    }

    /// The paper profile (same as `Default`).
    pub fn paper() -> Self {
        Self {
            n_emb: 256,
            n_head: 4,
            n_layer: 8,
            ff_dim: 1024,
            n_cond_layers: 0,
            causal_attn: true,
            p_drop_emb: 0.0,
            p_drop_attn: 0.3,
        }
    }

    /// The CI profile: d 64, 4 heads, 2 layers, ff 256, no dropout.
    pub fn quick() -> Self {
        Self {
            n_emb: 64,
            n_head: 4,
            n_layer: 2,
            ff_dim: 256,
            n_cond_layers: 0,
            causal_attn: true,
            p_drop_emb: 0.0,
            p_drop_attn: 0.0,
        }
    }

    /// Between quick and paper (the `robomimic_mid` profiles): d 128, 4 heads, 4 layers,
    /// ff 512, no dropout.
    pub fn mid() -> Self {
        Self {
            n_emb: 128,
            n_layer: 4,
            ff_dim: 512,
            ..Self::quick()
        }
    }

    /// Checks the hyperparameters.
    pub fn validate(&self) -> Result<()> {
        if self.n_emb < 4 || !self.n_emb.is_multiple_of(2) {
            return Err(EngineError::invalid(
                "transformer.n_emb",
                self.n_emb,
                "an even number >= 4",
            ));
        }
        checks::head_divides("transformer.n_head", self.n_head, "n_emb", self.n_emb)?;
        checks::at_least_one(&[
            ("transformer.n_layer", self.n_layer as u64),
            ("transformer.ff_dim", self.ff_dim as u64),
        ])?;
        checks::probability("transformer.p_drop_emb", self.p_drop_emb)?;
        checks::probability("transformer.p_drop_attn", self.p_drop_attn)
    }
}

#[derive(Debug, Clone)]
enum CondEncoder {
    Mlp(Linear, Linear),
    Layers(Vec<EncoderBlock>),
}

/// The transformer noise network.
#[derive(Debug, Clone)]
pub struct TransformerNet {
    shape: NetShape,
    config: TransformerConfig,
    input_emb: Linear,
    pos_emb: Tensor,
    cond_obs_emb: Option<Linear>,
    cond_pos_emb: Tensor,
    encoder: CondEncoder,
    layers: Vec<DecoderBlock>,
    ln_f: LayerNorm,
    head: Linear,
    tgt_mask: Option<Tensor>,
    mem_mask: Option<Tensor>,
}

impl TransformerNet {
    /// Builds the network (parameters under `input_emb`, `pos_emb`, `cond_obs_emb`,
    /// `cond_pos_emb`, `encoder.*`, `decoder.layers.{i}.*`, `ln_f`, `head`).
    pub fn new(
        config: &TransformerConfig,
        shape: &NetShape,
        pb: &mut ParamBuilder,
    ) -> Result<Self> {
        config.validate()?;
        shape.validate()?;
        let d = config.n_emb;
        let t = shape.horizon;
        let s = 1 + shape.cond_tokens;
        let gpt = Init::Normal { std: 0.02 };
        let input_emb = Linear::gpt(&mut pb.sub("input_emb"), shape.action_dim, d)?;
        let pos_emb = pb.get("pos_emb", &[1, t, d], gpt, false)?;
        // cond_tokens == 0 (validated: iff cond_dim == 0) means no observation tokens.
        let cond_obs_emb = shape
            .cond_dim
            .checked_div(shape.cond_tokens)
            .map(|per_token| Linear::gpt(&mut pb.sub("cond_obs_emb"), per_token, d))
            .transpose()?;
        let cond_pos_emb = pb.get("cond_pos_emb", &[1, s, d], gpt, false)?;
        let encoder = if config.n_cond_layers == 0 {
            CondEncoder::Mlp(
                Linear::gpt(&mut pb.sub("encoder.0"), d, 4 * d)?,
                Linear::gpt(&mut pb.sub("encoder.1"), 4 * d, d)?,
            )
        } else {
            CondEncoder::Layers(
                (0..config.n_cond_layers)
                    .map(|i| {
                        EncoderBlock::new(
                            &mut pb.sub(format!("encoder.layers.{i}")),
                            config.block(),
                        )
                    })
                    .collect::<Result<_>>()?,
            )
        };
        let layers = (0..config.n_layer)
            .map(|i| {
                DecoderBlock::new(
                    &mut pb.sub(format!("decoder.layers.{i}")),
                    config.block(),
                    false,
                )
            })
            .collect::<Result<_>>()?;
        let ln_f = LayerNorm::new(&mut pb.sub("ln_f"), d)?;
        let head = Linear::gpt(&mut pb.sub("head"), d, shape.action_dim)?;
        let (tgt_mask, mem_mask) = if config.causal_attn {
            let dev = pb.device().clone();
            let mask = |rows: usize, cols: usize, allowed: &dyn Fn(usize, usize) -> bool| {
                let v: Vec<f32> = (0..rows * cols)
                    .map(|i| {
                        if allowed(i / cols, i % cols) {
                            0.0
                        } else {
                            MASK_VALUE
                        }
                    })
                    .collect();
                Tensor::from_vec(v, (rows, cols), &dev)
            };
            (
                Some(mask(t, t, &|i, j| j <= i)?),
                Some(mask(t, s, &|i, j| j <= i + 1)?),
            )
        } else {
            (None, None)
        };
        Ok(Self {
            shape: shape.clone(),
            config: config.clone(),
            input_emb,
            pos_emb,
            cond_obs_emb,
            cond_pos_emb,
            encoder,
            layers,
            ln_f,
            head,
            tgt_mask,
            mem_mask,
        })
    }

    /// The data shape.
    pub fn shape(&self) -> &NetShape {
        &self.shape
    }

    /// The hyperparameters.
    pub fn config(&self) -> &TransformerConfig {
        &self.config
    }

    /// Forward pass in the given context (see [`crate::nets::NoiseModel`]).
    pub fn forward_ctx(
        &self,
        x: &Tensor,
        timesteps: &Tensor,
        cond: &Tensor,
        ctx: &mut Ctx,
    ) -> Result<Tensor> {
        let b = self.shape.check_inputs(x, timesteps, cond)?;
        let d = self.config.n_emb;
        let temb = sinusoidal_embedding(timesteps, d)?.unsqueeze(1)?;
        let memory = match &self.cond_obs_emb {
            Some(emb) => {
                let per_token = self.shape.cond_dim / self.shape.cond_tokens;
                let c = cond.reshape((b, self.shape.cond_tokens, per_token))?;
                Tensor::cat(&[&temb, &emb.forward(&c)?], 1)?
            }
            None => temb,
        };
        let memory = memory.broadcast_add(&self.cond_pos_emb)?;
        let mut memory = ctx.dropout(&memory, self.config.p_drop_emb)?;
        match &self.encoder {
            CondEncoder::Mlp(l1, l2) => memory = l2.forward(&mish(&l1.forward(&memory)?)?)?,
            CondEncoder::Layers(layers) => {
                for l in layers {
                    memory = l.forward(&memory, ctx)?;
                }
            }
        }
        let h = self.input_emb.forward(x)?.broadcast_add(&self.pos_emb)?;
        let mut h = ctx.dropout(&h, self.config.p_drop_emb)?;
        for l in &self.layers {
            h = l.forward(
                &h,
                &memory,
                self.tgt_mask.as_ref(),
                self.mem_mask.as_ref(),
                ctx,
            )?;
        }
        let h = self.ln_f.forward(&h, ctx)?;
        self.head.forward(&h)
    }
}
