//! The pre-norm transformer blocks segbench's transformers are stacked from: an encoder
//! block (self-attention, then feed-forward) and a decoder block (self-attention, cross-
//! attention over a memory, feed-forward, and optionally a second feed-forward sublayer,
//! the shape of Chain-of-Action's multi-token-prediction heads). Each sublayer is
//! `x + dropout(sublayer(LayerNorm(x)))` (the `norm_first = True` layout of PyTorch's
//! `TransformerEncoderLayer` / `TransformerDecoderLayer`, which diffusion_policy, ACT and
//! CoA all use). Parameter names (`norm1`, `self_attn`, ...) match those layers' so
//! checkpoints and seeded initialisation stay the same wherever a block is used.

use candle_core::Tensor;

use crate::common::error::Result;
use crate::common::params::ParamBuilder;
use crate::nets::layers::{Attention, Ctx, FeedForward, LayerNorm};

/// Sizes of one block.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlockDims {
    /// Model width.
    pub dim: usize,
    /// Attention heads (divides `dim`).
    pub n_head: usize,
    /// Feed-forward hidden width.
    pub ff_dim: usize,
    /// Dropout on attention probabilities, feed-forward hidden units and residual branches.
    pub p_drop: f64,
}

/// Self-attention + feed-forward, pre-norm.
#[derive(Debug, Clone)]
pub struct EncoderBlock {
    norm1: LayerNorm,
    self_attn: Attention,
    norm2: LayerNorm,
    ff: FeedForward,
    p_drop: f64,
}

impl EncoderBlock {
    /// A block of `d`'s sizes under `pb`.
    pub fn new(pb: &mut ParamBuilder, d: BlockDims) -> Result<Self> {
        Ok(Self {
            norm1: LayerNorm::new(&mut pb.sub("norm1"), d.dim)?,
            self_attn: Attention::new_self(&mut pb.sub("self_attn"), d.dim, d.n_head, d.p_drop)?,
            norm2: LayerNorm::new(&mut pb.sub("norm2"), d.dim)?,
            ff: FeedForward::new(&mut pb.sub("ff"), d.dim, d.ff_dim, d.p_drop)?,
            p_drop: d.p_drop,
        })
    }

    /// `(B, L, dim)` -> `(B, L, dim)`.
    pub fn forward(&self, x: &Tensor, ctx: &mut Ctx) -> Result<Tensor> {
        let h = self
            .self_attn
            .forward(&self.norm1.forward(x, ctx)?, None, None, ctx)?;
        let x = (x + ctx.dropout(&h, self.p_drop)?)?;
        let h = self.ff.forward(&self.norm2.forward(&x, ctx)?, ctx)?;
        Ok((x + ctx.dropout(&h, self.p_drop)?)?)
    }
}

/// Self-attention + cross-attention + feed-forward (+ an optional second feed-forward),
/// pre-norm.
#[derive(Debug, Clone)]
pub struct DecoderBlock {
    norm1: LayerNorm,
    self_attn: Attention,
    norm2: LayerNorm,
    cross_attn: Attention,
    norm3: LayerNorm,
    ff: FeedForward,
    extra: Option<(LayerNorm, FeedForward)>,
    p_drop: f64,
}

impl DecoderBlock {
    /// A block of `d`'s sizes under `pb`; `extra_ff` adds the second feed-forward sublayer
    /// (`norm4`, `ff2`).
    pub fn new(pb: &mut ParamBuilder, d: BlockDims, extra_ff: bool) -> Result<Self> {
        let extra = if extra_ff {
            Some((
                LayerNorm::new(&mut pb.sub("norm4"), d.dim)?,
                FeedForward::new(&mut pb.sub("ff2"), d.dim, d.ff_dim, d.p_drop)?,
            ))
        } else {
            None
        };
        Ok(Self {
            norm1: LayerNorm::new(&mut pb.sub("norm1"), d.dim)?,
            self_attn: Attention::new_self(&mut pb.sub("self_attn"), d.dim, d.n_head, d.p_drop)?,
            norm2: LayerNorm::new(&mut pb.sub("norm2"), d.dim)?,
            cross_attn: Attention::new_cross(&mut pb.sub("cross_attn"), d.dim, d.n_head, d.p_drop)?,
            norm3: LayerNorm::new(&mut pb.sub("norm3"), d.dim)?,
            ff: FeedForward::new(&mut pb.sub("ff"), d.dim, d.ff_dim, d.p_drop)?,
            extra,
            p_drop: d.p_drop,
        })
    }

    /// `x` `(B, L, dim)` attending to `memory` `(B, M, dim)`; `tgt_mask` masks the
    /// self-attention (e.g. causal), `mem_mask` the cross-attention.
    pub fn forward(
        &self,
        x: &Tensor,
        memory: &Tensor,
        tgt_mask: Option<&Tensor>,
        mem_mask: Option<&Tensor>,
        ctx: &mut Ctx,
    ) -> Result<Tensor> {
        let h = self
            .self_attn
            .forward(&self.norm1.forward(x, ctx)?, None, tgt_mask, ctx)?;
        let x = (x + ctx.dropout(&h, self.p_drop)?)?;
        let h =
            self.cross_attn
                .forward(&self.norm2.forward(&x, ctx)?, Some(memory), mem_mask, ctx)?;
        let x = (x + ctx.dropout(&h, self.p_drop)?)?;
        let h = self.ff.forward(&self.norm3.forward(&x, ctx)?, ctx)?;
        let mut x = (x + ctx.dropout(&h, self.p_drop)?)?;
        if let Some((norm, ff)) = &self.extra {
            let h = ff.forward(&norm.forward(&x, ctx)?, ctx)?;
            x = (x + ctx.dropout(&h, self.p_drop)?)?;
        }
        Ok(x)
    }
}
