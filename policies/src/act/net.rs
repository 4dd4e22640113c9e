//! The ACT-style CVAE transformer (Zhao et al. 2023) over low-dimensional observations.
//!
//! - **CVAE encoder** (training only): tokens `[CLS, proprio, a_t, ..., a_{t+k-1}]`
//!   (`Linear` projections of the proprioceptive slice of the observation and of each
//!   encoded action, a learned CLS token, learned position embeddings) through
//!   `cvae_layers` transformer encoder layers; the CLS output goes through
//!   `Linear(d, 2 * latent)` to `(mu, logvar)` of the style variable z.
//! - **Decoder**: memory tokens `[Linear(z), one token per observation field]` (each field
//!   of the [`ObsLayout`](segbench_core::ObsLayout), e.g. `eef_pos`, `gripper`, `target_pos`,
//!   gets its own `Linear(len, d)`, standing in for ACT's image-feature tokens) plus learned
//!   position embeddings, through `enc_layers` encoder layers; `chunk_size` learned query
//!   embeddings go through `dec_layers` decoder layers (self-attention, cross-attention to
//!   the memory, feed-forward) and `Linear(d, 10)` gives the chunk of encoded actions.
//!
//! Layers are pre-norm with a final LayerNorm (ACT's default is post-norm; pre-norm trains
//! more reliably at the CI profile's higher learning rate) and use GELU feed-forwards (the
//! engine's block; ACT uses ReLU). The DETR decoder's "zero target plus query position at
//! every layer" is simplified to "target = query embedding". Initialisation: Linear weights
//! and embeddings N(0, 0.02), biases 0.

use candle_core::{Tensor, D};
use serde::{Deserialize, Serialize};

use crate::act::config::ActNetConfig;
use crate::codec::ENC_DIM;
use crate::common::error::{EngineError, Result};
use crate::common::params::{Init, ParamBuilder};
use crate::nets::blocks::{DecoderBlock, EncoderBlock};
use crate::nets::layers::{Ctx, LayerNorm, Linear};

/// Which observation values feed which token (fixed at training time, stored in the
/// checkpoint).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActTokens {
    /// Values per observation.
    pub obs_dim: usize,
    /// `(name, start, len)` of every observation token, in layout order.
    pub obs_tokens: Vec<(String, usize, usize)>,
    /// `(start, len)` ranges concatenated into the CVAE encoder's proprio token.
    pub proprio: Vec<(usize, usize)>,
    /// Actions per chunk.
    pub chunk_size: usize,
}

impl ActTokens {
    /// Tokens from an observation layout: one per field inside `0..obs_dim` (any values the
    /// layout does not cover become a `rest` token); proprio = `eef_pos`, `eef_quat`,
    /// `gripper` when present, else the whole observation.
    pub fn from_layout(
        layout: &segbench_core::ObsLayout,
        obs_dim: usize,
        chunk_size: usize,
    ) -> Result<Self> {
        if obs_dim == 0 {
            return Err(EngineError::invalid(
                "observation width",
                0,
                "1 or more values",
            ));
        }
        let mut fields: Vec<_> = layout
            .fields
            .iter()
            .filter(|f| f.len > 0 && f.start + f.len <= obs_dim)
            .map(|f| (f.name.clone(), f.start, f.len))
            .collect();
        fields.sort_by_key(|f| f.1);
        let mut covered = vec![false; obs_dim];
        let mut obs_tokens = Vec::new();
        for (name, start, len) in fields {
            if covered[start..start + len].iter().any(|&c| c) {
                continue; // overlapping field: the first one wins
            }
            covered[start..start + len]
                .iter_mut()
                .for_each(|c| *c = true);
            obs_tokens.push((name, start, len));
        }
        // Uncovered values, as contiguous `rest` runs.
        let mut i = 0;
        while i < obs_dim {
            if covered[i] {
                i += 1;
                continue;
            }
            let s = i;
            while i < obs_dim && !covered[i] {
                i += 1;
            }
            obs_tokens.push((format!("rest{s}"), s, i - s));
        }
        let mut proprio: Vec<(usize, usize)> = ["eef_pos", "eef_quat", "gripper"]
            .iter()
            .filter_map(|n| obs_tokens.iter().find(|t| t.0 == *n).map(|t| (t.1, t.2)))
            .collect();
        if proprio.is_empty() {
            proprio.push((0, obs_dim));
        }
        Ok(ActTokens {
            obs_dim,
            obs_tokens,
            proprio,
            chunk_size,
        })
    }

    /// Width of the proprio token's input.
    pub fn proprio_dim(&self) -> usize {
        self.proprio.iter().map(|p| p.1).sum()
    }

    /// The proprio values of one observation.
    pub fn proprio_of(&self, obs: &[f32]) -> Vec<f32> {
        self.proprio
            .iter()
            .flat_map(|&(s, l)| obs[s..s + l].iter().copied())
            .collect()
    }
}

/// The CVAE transformer.
#[derive(Debug, Clone)]
pub struct ActNet {
    config: ActNetConfig,
    tokens: ActTokens,
    // CVAE encoder.
    cls: Tensor,
    proprio_proj: Linear,
    action_proj: Linear,
    cvae_pos: Tensor,
    cvae_layers: Vec<EncoderBlock>,
    cvae_norm: LayerNorm,
    latent_proj: Linear,
    // Decoder side.
    latent_in: Linear,
    obs_proj: Vec<Linear>,
    mem_pos: Tensor,
    enc_layers: Vec<EncoderBlock>,
    enc_norm: LayerNorm,
    queries: Tensor,
    dec_layers: Vec<DecoderBlock>,
    dec_norm: LayerNorm,
    head: Linear,
}

impl ActNet {
    /// Builds (or re-binds) the network's parameters under `pb`.
    pub fn new(config: &ActNetConfig, tokens: &ActTokens, pb: &mut ParamBuilder) -> Result<Self> {
        config.validate()?;
        if tokens.chunk_size == 0 || tokens.obs_tokens.is_empty() {
            return Err(EngineError::invalid(
                "ACT tokens",
                format!(
                    "chunk {} / {} observation tokens",
                    tokens.chunk_size,
                    tokens.obs_tokens.len()
                ),
                "a chunk of 1+ actions and 1+ observation tokens",
            ));
        }
        let d = config.hidden_dim;
        let k = tokens.chunk_size;
        let emb = Init::Normal { std: 0.02 };
        let obs_proj = tokens
            .obs_tokens
            .iter()
            .enumerate()
            .map(|(i, t)| Linear::gpt(&mut pb.sub(format!("obs_proj.{i}")), t.2, d))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            cls: pb.get("cvae.cls", &[1, 1, d], emb, false)?,
            proprio_proj: Linear::gpt(&mut pb.sub("cvae.proprio_proj"), tokens.proprio_dim(), d)?,
            action_proj: Linear::gpt(&mut pb.sub("cvae.action_proj"), ENC_DIM, d)?,
            cvae_pos: pb.get("cvae.pos", &[1, 2 + k, d], emb, false)?,
            cvae_layers: (0..config.cvae_layers)
                .map(|i| EncoderBlock::new(&mut pb.sub(format!("cvae.layers.{i}")), config.block()))
                .collect::<Result<_>>()?,
            cvae_norm: LayerNorm::new(&mut pb.sub("cvae.norm"), d)?,
            latent_proj: Linear::gpt(&mut pb.sub("cvae.latent_proj"), d, 2 * config.latent_dim)?,
            latent_in: Linear::gpt(&mut pb.sub("latent_in"), config.latent_dim, d)?,
            mem_pos: pb.get("mem_pos", &[1, 1 + obs_proj.len(), d], emb, false)?,
            obs_proj,
            enc_layers: (0..config.enc_layers)
                .map(|i| {
                    EncoderBlock::new(&mut pb.sub(format!("encoder.layers.{i}")), config.block())
                })
                .collect::<Result<_>>()?,
            enc_norm: LayerNorm::new(&mut pb.sub("encoder.norm"), d)?,
            queries: pb.get("queries", &[1, k, d], emb, false)?,
            dec_layers: (0..config.dec_layers)
                .map(|i| {
                    DecoderBlock::new(
                        &mut pb.sub(format!("decoder.layers.{i}")),
                        config.block(),
                        false,
                    )
                })
                .collect::<Result<_>>()?,
            dec_norm: LayerNorm::new(&mut pb.sub("decoder.norm"), d)?,
            head: Linear::gpt(&mut pb.sub("head"), d, ENC_DIM)?,
            config: config.clone(),
            tokens: tokens.clone(),
        })
    }

    /// The token layout.
    pub fn tokens(&self) -> &ActTokens {
        &self.tokens
    }

    /// `(mu, logvar)` `(B, latent)` of z given proprio `(B, P)` and actions `(B, k, 10)`
    /// (both normalised).
    pub fn encode(
        &self,
        proprio: &Tensor,
        actions: &Tensor,
        ctx: &mut Ctx,
    ) -> Result<(Tensor, Tensor)> {
        let b = proprio.dim(0)?;
        let d = self.config.hidden_dim;
        let k = self.tokens.chunk_size;
        if actions.dims() != [b, k, ENC_DIM] {
            return Err(EngineError::shape(
                "ACT action chunk",
                [b, k, ENC_DIM],
                actions.dims(),
            ));
        }
        let cls = self.cls.broadcast_as((b, 1, d))?.contiguous()?;
        let p = self.proprio_proj.forward(proprio)?.unsqueeze(1)?;
        let a = self.action_proj.forward(actions)?;
        let x = Tensor::cat(&[&cls, &p, &a], 1)?.broadcast_add(&self.cvae_pos)?;
        let mut x = x;
        for l in &self.cvae_layers {
            x = l.forward(&x, ctx)?;
        }
        let x = self.cvae_norm.forward(&x, ctx)?;
        let cls_out = x.narrow(1, 0, 1)?.squeeze(1)?;
        let stats = self.latent_proj.forward(&cls_out)?;
        let z = self.config.latent_dim;
        Ok((stats.narrow(1, 0, z)?, stats.narrow(1, z, z)?))
    }

    /// The predicted chunk `(B, k, 10)` (normalised) given observations `(B, obs_dim)`
    /// (normalised) and z `(B, latent)`.
    pub fn decode(&self, obs: &Tensor, z: &Tensor, ctx: &mut Ctx) -> Result<Tensor> {
        let b = obs.dim(0)?;
        if obs.dims() != [b, self.tokens.obs_dim] {
            return Err(EngineError::shape(
                "ACT observation",
                [b, self.tokens.obs_dim],
                obs.dims(),
            ));
        }
        if z.dims() != [b, self.config.latent_dim] {
            return Err(EngineError::shape(
                "ACT latent",
                [b, self.config.latent_dim],
                z.dims(),
            ));
        }
        let d = self.config.hidden_dim;
        let mut mem = vec![self.latent_in.forward(z)?.unsqueeze(1)?];
        for (proj, (_, start, len)) in self.obs_proj.iter().zip(&self.tokens.obs_tokens) {
            mem.push(
                proj.forward(&obs.narrow(1, *start, *len)?.contiguous()?)?
                    .unsqueeze(1)?,
            );
        }
        let mut m = Tensor::cat(&mem, 1)?.broadcast_add(&self.mem_pos)?;
        for l in &self.enc_layers {
            m = l.forward(&m, ctx)?;
        }
        let m = self.enc_norm.forward(&m, ctx)?;
        let mut x = self
            .queries
            .broadcast_as((b, self.tokens.chunk_size, d))?
            .contiguous()?;
        for l in &self.dec_layers {
            x = l.forward(&x, &m, None, None, ctx)?;
        }
        let x = self.dec_norm.forward(&x, ctx)?;
        self.head.forward(&x)
    }
}

/// `KL(N(mu, exp(logvar)) || N(0, I))` summed over latent dims, averaged over the batch
/// (ACT's `kl_divergence(...)[0]`).
pub fn kl_divergence(mu: &Tensor, logvar: &Tensor) -> Result<Tensor> {
    let t = ((logvar + 1.0)? - mu.sqr()?)?.sub(&logvar.exp()?)?;
    Ok((t.sum(D::Minus1)? * -0.5)?.mean_all()?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::common::params::ParamStore;
    use candle_core::Device;
    use segbench_core::ObsLayout;

    #[test]
    fn tokens_follow_the_layout() {
        let l = ObsLayout::from_sizes(&[
            ("eef_pos", 3),
            ("eef_quat", 4),
            ("gripper", 1),
            ("target", 3),
        ]);
        let t = ActTokens::from_layout(&l, 13, 5).unwrap();
        let names: Vec<&str> = t.obs_tokens.iter().map(|x| x.0.as_str()).collect();
        assert_eq!(
            names,
            vec!["eef_pos", "eef_quat", "gripper", "target", "rest11"]
        );
        assert_eq!(t.obs_tokens[4], ("rest11".to_string(), 11, 2));
        assert_eq!(t.proprio, vec![(0, 3), (3, 4), (7, 1)]);
        assert_eq!(
            t.proprio_of(&(0..13).map(|i| i as f32).collect::<Vec<_>>())
                .len(),
            8
        );
        let bare = ActTokens::from_layout(&ObsLayout::default(), 4, 5).unwrap();
        assert_eq!(bare.obs_tokens, vec![("rest0".to_string(), 0, 4)]);
        assert_eq!(bare.proprio, vec![(0, 4)]);
        assert!(ActTokens::from_layout(&l, 0, 5).is_err());
    }

    #[test]
    fn shapes_kl_and_gradients() {
        let dev = Device::Cpu;
        let l = ObsLayout::from_sizes(&[("eef_pos", 3), ("target", 2)]);
        let tokens = ActTokens::from_layout(&l, 5, 4).unwrap();
        let cfg = ActNetConfig {
            hidden_dim: 16,
            n_head: 2,
            ff_dim: 32,
            cvae_layers: 1,
            enc_layers: 1,
            dec_layers: 1,
            latent_dim: 4,
            dropout: 0.0,
        };
        let mut store = ParamStore::new(&dev);
        let net = ActNet::new(&cfg, &tokens, &mut store.builder(3)).unwrap();
        let obs = Tensor::ones((2, 5), candle_core::DType::F32, &dev).unwrap();
        let prop = Tensor::ones((2, 3), candle_core::DType::F32, &dev).unwrap();
        let acts = Tensor::zeros((2, 4, ENC_DIM), candle_core::DType::F32, &dev).unwrap();
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
        let mut ctx = Ctx::Train(&mut rng);
        let (mu, lv) = net.encode(&prop, &acts, &mut ctx).unwrap();
        assert_eq!(mu.dims(), [2, 4]);
        let out = net.decode(&obs, &mu, &mut ctx).unwrap();
        assert_eq!(out.dims(), [2, 4, ENC_DIM]);
        let loss =
            (out.abs().unwrap().mean_all().unwrap() + kl_divergence(&mu, &lv).unwrap()).unwrap();
        let grads = loss.backward().unwrap();
        for (name, var) in store.iter() {
            assert!(
                grads.get(var.as_tensor()).is_some(),
                "no gradient for {name}"
            );
        }
        // KL of N(0, 1) is 0; of N(1, 1) in 4 dims is 2.
        let z = Tensor::zeros((3, 4), candle_core::DType::F32, &dev).unwrap();
        let kl0 = kl_divergence(&z, &z).unwrap().to_scalar::<f32>().unwrap();
        let kl1 = kl_divergence(&(&z + 1.0).unwrap(), &z)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(kl0.abs() < 1e-7 && (kl1 - 2.0).abs() < 1e-6, "{kl0} {kl1}");
        // Wrong shapes are errors, not panics.
        assert!(net.decode(&prop, &mu, &mut Ctx::Eval).is_err());
    }
}
