//! Building blocks of the noise networks, written for candle's CPU backend.
//!
//! Three candle facts shape this file. (1) candle's fused `layer_norm` and
//! `softmax_last_dim` kernels are not differentiable (they return tensors detached from
//! the graph, and `candle_nn::LayerNorm::forward` takes that path for contiguous input),
//! so training through them silently freezes everything upstream. Every block takes a
//! [`Ctx`] (evaluation, or training with a dropout stream) and the normalisation and
//! softmax go through [`fused`], which is differentiable on every device. (2) The
//! element-wise chains (bias add, GELU, Mish, LayerNorm, softmax) cost more than the
//! matrix products in candle's node-by-node backward; on the CPU [`fused`] replaces each
//! with one kernel and a one-pass backward. (3) `Linear` on 3-D input goes through a
//! broadcast batched matmul that is ~5x slower in training than one 2-D product, so
//! [`Linear::forward`] flattens all leading dimensions first (DESIGN.md).

use candle_core::Tensor;
use rand_chacha::ChaCha8Rng;

use crate::common::error::{EngineError, Result};
use crate::common::params::{Init, ParamBuilder};
use crate::common::random::dropout_keep;
use crate::nets::{attention, fused};

/// Additive mask value for disallowed attention pairs (finite, so no inf - inf anywhere).
pub const MASK_VALUE: f32 = -1e9;

/// Additive causal mask `(n, n)` for [`Attention::forward`]: query `i` may attend to keys
/// `j <= i` (0), later keys get [`MASK_VALUE`]. Autoregressive decoders (CoA's action
/// chain) need it so that teacher-forced training sees no future step.
pub fn causal_mask(n: usize, device: &candle_core::Device) -> Result<Tensor> {
    let v: Vec<f32> = (0..n * n)
        .map(|k| if k % n <= k / n { 0.0 } else { MASK_VALUE })
        .collect();
    Ok(Tensor::from_vec(v, (n, n), device)?)
}

/// Forward-pass context: evaluation, or training with a seeded dropout stream.
pub enum Ctx<'a> {
    /// Inference: no dropout.
    Eval,
    /// Training: dropout masks drawn from the stream; differentiable paths off the CPU.
    Train(&'a mut ChaCha8Rng),
}

impl Ctx<'_> {
    /// True in training mode.
    pub fn is_train(&self) -> bool {
        matches!(self, Ctx::Train(_))
    }

    /// Inverted dropout with probability `p` (identity in evaluation or when `p == 0`).
    pub fn dropout(&mut self, x: &Tensor, p: f64) -> Result<Tensor> {
        match self {
            Ctx::Train(rng) if p > 0.0 => {
                let keep = dropout_keep(rng, x.elem_count(), p)?;
                fused::dropout(x, keep, (1.0 / (1.0 - p)) as f32)
            }
            _ => Ok(x.clone()),
        }
    }
}

/// A fully connected layer `y = x W^T + b` over the last dimension.
#[derive(Debug, Clone)]
pub struct Linear {
    weight: Tensor,
    bias: Option<Tensor>,
    in_dim: usize,
    out_dim: usize,
}

impl Linear {
    /// Creates `weight` (out, in, weight-decayed) and optionally `bias` (out, not decayed).
    pub fn new(
        pb: &mut ParamBuilder,
        in_dim: usize,
        out_dim: usize,
        bias: bool,
        weight_init: Init,
        bias_init: Init,
    ) -> Result<Self> {
        let weight = pb.get("weight", &[out_dim, in_dim], weight_init, true)?;
        let bias = if bias {
            Some(pb.get("bias", &[out_dim], bias_init, false)?)
        } else {
            None
        };
        Ok(Self {
            weight,
            bias,
            in_dim,
            out_dim,
        })
    }

    /// PyTorch's default `nn.Linear` initialisation (uniform, bound `1/sqrt(in_dim)`).
    pub fn torch_default(pb: &mut ParamBuilder, in_dim: usize, out_dim: usize) -> Result<Self> {
        let init = Init::torch_linear(in_dim);
        Self::new(pb, in_dim, out_dim, true, init, init)
    }

    /// diffusion_policy's transformer initialisation (weight N(0, 0.02), bias 0).
    pub fn gpt(pb: &mut ParamBuilder, in_dim: usize, out_dim: usize) -> Result<Self> {
        Self::new(
            pb,
            in_dim,
            out_dim,
            true,
            Init::Normal { std: 0.02 },
            Init::Zeros,
        )
    }

    /// Output width.
    pub fn out_dim(&self) -> usize {
        self.out_dim
    }

    /// Applies the layer to `(..., in_dim)`, flattening leading dimensions into one 2-D product.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let dims = x.dims();
        let Some((&last, lead)) = dims.split_last() else {
            return Err(EngineError::shape("Linear input", "rank >= 1", dims));
        };
        if last != self.in_dim {
            return Err(EngineError::shape(
                "Linear input (last dim)",
                self.in_dim,
                dims,
            ));
        }
        let rows: usize = lead.iter().product();
        crate::nets::flops::add(2 * (rows * self.in_dim * self.out_dim) as u64);
        match &self.bias {
            Some(b) => fused::linear(x, &self.weight, b),
            None => {
                let y = x.reshape((rows, self.in_dim))?.matmul(&self.weight.t()?)?;
                let mut out_shape = lead.to_vec();
                out_shape.push(self.out_dim);
                Ok(y.reshape(out_shape)?)
            }
        }
    }
}

/// Layer normalisation over the last dimension (eps 1e-5, affine), PyTorch semantics.
#[derive(Debug, Clone)]
pub struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
    eps: f64,
}

impl LayerNorm {
    /// Creates `weight` (ones) and `bias` (zeros), neither weight-decayed.
    pub fn new(pb: &mut ParamBuilder, dim: usize) -> Result<Self> {
        Ok(Self {
            weight: pb.get("weight", &[dim], Init::Ones, false)?,
            bias: pb.get("bias", &[dim], Init::Zeros, false)?,
            eps: 1e-5,
        })
    }

    /// Normalises `x` (differentiable; see [`fused::layer_norm`]).
    pub fn forward(&self, x: &Tensor, ctx: &Ctx) -> Result<Tensor> {
        fused::layer_norm(x, &self.weight, &self.bias, self.eps, ctx.is_train())
    }
}

/// Softmax over the last dimension (differentiable; see [`fused::softmax_last`]).
pub fn softmax_last(x: &Tensor, ctx: &Ctx) -> Result<Tensor> {
    fused::softmax_last(x, ctx.is_train())
}

/// Mish, `x * tanh(softplus(x))` (see [`fused::mish`]).
pub fn mish(x: &Tensor) -> Result<Tensor> {
    fused::mish(x)
}

/// Hidden activations of the MLP.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// `x * tanh(softplus(x))` (diffusion_policy's choice).
    #[default]
    Mish,
    /// `x * sigmoid(x)`.
    Silu,
}

impl Activation {
    /// Applies the activation.
    pub fn apply(self, x: &Tensor) -> Result<Tensor> {
        match self {
            Activation::Mish => mish(x),
            Activation::Silu => Ok(x.silu()?),
        }
    }
}

/// Sinusoidal embedding of `(B,)` f32 timesteps into `(B, dim)`: `[sin(t w_i), cos(t w_i)]`
/// with `w_i = exp(-ln(10000) i / (dim/2 - 1))`, diffusion_policy's `SinusoidalPosEmb`.
/// `dim` must be even and at least 4.
pub fn sinusoidal_embedding(t: &Tensor, dim: usize) -> Result<Tensor> {
    if dim < 4 || !dim.is_multiple_of(2) {
        return Err(EngineError::invalid(
            "time embedding dim",
            dim,
            "an even number >= 4",
        ));
    }
    let half = dim / 2;
    let scale = (10000f64).ln() / (half - 1) as f64;
    let freqs: Vec<f32> = (0..half)
        .map(|i| (-(i as f64) * scale).exp() as f32)
        .collect();
    let freqs = Tensor::from_vec(freqs, (1, half), t.device())?;
    let args = t.unsqueeze(1)?.broadcast_mul(&freqs)?;
    Ok(Tensor::cat(&[args.sin()?, args.cos()?], 1)?)
}

/// Multi-head scaled dot-product attention with separate query and key/value sources.
///
/// Self-attention packs Q, K, V into one `(3d, d)` projection (`qkv`); cross-attention
/// uses `q` `(d, d)` and `kv` `(2d, d)`. Masks are additive `(T, S)` tensors.
#[derive(Debug, Clone)]
pub struct Attention {
    qkv: Option<Linear>,
    q: Option<Linear>,
    kv: Option<Linear>,
    out: Linear,
    n_head: usize,
    dim: usize,
    p_drop: f64,
}

impl Attention {
    /// Self-attention over `dim` features with `n_head` heads and attention-prob dropout `p_drop`.
    pub fn new_self(pb: &mut ParamBuilder, dim: usize, n_head: usize, p_drop: f64) -> Result<Self> {
        Ok(Self {
            qkv: Some(Linear::gpt(&mut pb.sub("qkv"), dim, 3 * dim)?),
            q: None,
            kv: None,
            out: Linear::gpt(&mut pb.sub("out"), dim, dim)?,
            n_head,
            dim,
            p_drop,
        })
    }

    /// Cross-attention from queries to a memory, both with `dim` features.
    pub fn new_cross(
        pb: &mut ParamBuilder,
        dim: usize,
        n_head: usize,
        p_drop: f64,
    ) -> Result<Self> {
        Ok(Self {
            qkv: None,
            q: Some(Linear::gpt(&mut pb.sub("q"), dim, dim)?),
            kv: Some(Linear::gpt(&mut pb.sub("kv"), dim, 2 * dim)?),
            out: Linear::gpt(&mut pb.sub("out"), dim, dim)?,
            n_head,
            dim,
            p_drop,
        })
    }

    /// `(B, L, k*d)` -> `k` tensors `(B, H, L, d/H)`, contiguous.
    fn heads(&self, x: &Tensor, k: usize) -> Result<Vec<Tensor>> {
        let (b, l, _) = x.dims3()?;
        let hd = self.dim / self.n_head;
        let x = x
            .reshape((b, l, k, self.n_head, hd))?
            .permute((2, 0, 3, 1, 4))?
            .contiguous()?;
        (0..k).map(|i| Ok(x.get(i)?)).collect()
    }

    /// Attends from `x` `(B, T, d)` to `memory` `(B, S, d)` (pass `None` for self-attention).
    /// On the CPU the heads run in one fused op ([`attention`]) unless dropout on the
    /// probabilities is active or the scores or heads are large; elsewhere the composite path.
    pub fn forward(
        &self,
        x: &Tensor,
        memory: Option<&Tensor>,
        mask: Option<&Tensor>,
        ctx: &mut Ctx,
    ) -> Result<Tensor> {
        let (b, t, _) = x.dims3()?;
        let s = match memory {
            Some(m) => m.dim(1)?,
            None => t,
        };
        // Scores and weighted values: two products of 2 B T S d FLOPs (d = H d_h).
        crate::nets::flops::add(4 * (b * t * s * self.dim) as u64);
        let dropout_live = ctx.is_train() && self.p_drop > 0.0;
        let fuse = !dropout_live && attention::fusable(x, t, s, self.dim / self.n_head, mask);
        let (q, k, v) = match (&self.qkv, &self.q, &self.kv, memory) {
            (Some(qkv), _, _, None) if fuse => {
                let y = attention::self_attention(&qkv.forward(x)?, self.n_head, mask)?;
                return self.out.forward(&y);
            }
            (_, Some(q), Some(kv), Some(m)) if fuse => {
                let y =
                    attention::cross_attention(&q.forward(x)?, &kv.forward(m)?, self.n_head, mask)?;
                return self.out.forward(&y);
            }
            (Some(qkv), _, _, None) => {
                let h = self.heads(&qkv.forward(x)?, 3)?;
                (h[0].clone(), h[1].clone(), h[2].clone())
            }
            (_, Some(q), Some(kv), Some(m)) => {
                let q = self.heads(&q.forward(x)?, 1)?.remove(0);
                let h = self.heads(&kv.forward(m)?, 2)?;
                (q, h[0].clone(), h[1].clone())
            }
            _ => {
                return Err(EngineError::invalid(
                    "attention call",
                    "memory given to self-attention or missing for cross-attention",
                    "self-attention without memory, cross-attention with memory",
                ))
            }
        };
        let hd = self.dim / self.n_head;
        let q = (q * (1.0 / (hd as f64).sqrt()))?;
        let mut att = q.matmul(&k.t()?)?;
        if let Some(m) = mask {
            att = att.broadcast_add(m)?;
        }
        let p = softmax_last(&att, ctx)?;
        let p = ctx.dropout(&p, self.p_drop)?;
        let y = p.matmul(&v)?.transpose(1, 2)?.reshape((b, t, self.dim))?;
        self.out.forward(&y)
    }
}

/// Position-wise feed-forward block `Linear(d, ff) -> GELU(erf) -> dropout -> Linear(ff, d)`.
#[derive(Debug, Clone)]
pub struct FeedForward {
    linear1: Linear,
    linear2: Linear,
    p_drop: f64,
}

impl FeedForward {
    /// A block of width `ff_dim` over `dim` features.
    pub fn new(pb: &mut ParamBuilder, dim: usize, ff_dim: usize, p_drop: f64) -> Result<Self> {
        Ok(Self {
            linear1: Linear::gpt(&mut pb.sub("linear1"), dim, ff_dim)?,
            linear2: Linear::gpt(&mut pb.sub("linear2"), ff_dim, dim)?,
            p_drop,
        })
    }

    /// Applies the block.
    pub fn forward(&self, x: &Tensor, ctx: &mut Ctx) -> Result<Tensor> {
        let h = fused::gelu(&self.linear1.forward(x)?)?;
        let h = ctx.dropout(&h, self.p_drop)?;
        self.linear2.forward(&h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::common::params::ParamStore;
    use candle_core::Device;
    use rand::SeedableRng;

    #[test]
    fn layer_norm_train_and_eval_agree_and_train_has_grads() {
        let dev = Device::Cpu;
        let mut store = ParamStore::new(&dev);
        let ln = LayerNorm::new(&mut store.builder(0).sub("ln"), 8).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let x = crate::common::random::randn(&mut rng, &[3, 5, 8], &dev).unwrap();
        let e = ln.forward(&x, &Ctx::Eval).unwrap();
        let t = ln.forward(&x, &Ctx::Train(&mut rng)).unwrap();
        let diff = (e - &t)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(diff < 1e-5, "{diff}");
        let grads = t.sqr().unwrap().sum_all().unwrap().backward().unwrap();
        for (name, var) in store.iter() {
            assert!(
                grads.get(var.as_tensor()).is_some(),
                "no gradient for {name}"
            );
        }
    }

    #[test]
    fn softmax_and_mish() {
        let dev = Device::Cpu;
        let x = Tensor::new(&[[1f32, 2.0, 3.0], [0.0, MASK_VALUE, 0.0]], &dev).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let a = softmax_last(&x, &Ctx::Eval)
            .unwrap()
            .to_vec2::<f32>()
            .unwrap();
        let b = softmax_last(&x, &Ctx::Train(&mut rng))
            .unwrap()
            .to_vec2::<f32>()
            .unwrap();
        for (r, s) in a.iter().zip(&b) {
            for (u, v) in r.iter().zip(s) {
                assert!((u - v).abs() < 1e-6);
            }
        }
        assert_eq!(a[1][1], 0.0);
        let m = mish(&Tensor::new(&[0f32, 1.0, 100.0, -100.0], &dev).unwrap())
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert_eq!(m[0], 0.0);
        assert!((m[1] - 0.865_098_4).abs() < 1e-5);
        assert_eq!(m[2], 100.0);
        assert!(m[3].abs() < 1e-6);
    }

    #[test]
    fn causal_mask_hides_the_future() {
        let dev = Device::Cpu;
        let m = causal_mask(3, &dev).unwrap().to_vec2::<f32>().unwrap();
        assert_eq!(m[0], [0.0, MASK_VALUE, MASK_VALUE]);
        assert_eq!(m[1], [0.0, 0.0, MASK_VALUE]);
        assert_eq!(m[2], [0.0, 0.0, 0.0]);
        // Through attention: changing a later token leaves earlier outputs unchanged.
        let mut store = ParamStore::new(&dev);
        let att = Attention::new_self(&mut store.builder(1).sub("a"), 8, 2, 0.0).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let x = crate::common::random::randn(&mut rng, &[1, 4, 8], &dev).unwrap();
        let y = crate::common::random::randn(&mut rng, &[1, 1, 8], &dev).unwrap();
        let x2 = Tensor::cat(&[&x.narrow(1, 0, 3).unwrap(), &y], 1).unwrap();
        let mask = causal_mask(4, &dev).unwrap();
        let a = att.forward(&x, None, Some(&mask), &mut Ctx::Eval).unwrap();
        let b = att.forward(&x2, None, Some(&mask), &mut Ctx::Eval).unwrap();
        let d = (a.narrow(1, 0, 3).unwrap() - b.narrow(1, 0, 3).unwrap())
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(d < 1e-6, "{d}");
        let last = (a.narrow(1, 3, 1).unwrap() - b.narrow(1, 3, 1).unwrap())
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(last > 1e-4, "{last}");
    }

    #[test]
    fn sinusoidal_values() {
        let dev = Device::Cpu;
        let t = Tensor::new(&[0f32, 5.0], &dev).unwrap();
        let e = sinusoidal_embedding(&t, 8)
            .unwrap()
            .to_vec2::<f32>()
            .unwrap();
        assert_eq!(e[0][..4], [0.0; 4]);
        assert_eq!(e[0][4..], [1.0; 4]);
        assert!((e[1][0] - 5f32.sin()).abs() < 1e-6);
        assert!((e[1][4] - 5f32.cos()).abs() < 1e-6);
        // Last frequency is 1/10000.
        assert!((e[1][3] - (5e-4f32).sin()).abs() < 1e-7);
        assert!(sinusoidal_embedding(&t, 3).is_err());
    }
}
