//! The Chain-of-Action network (Zhang et al. 2025, "Model"; `baselines.md` 2.3): a
//! DETR-style encoder-decoder without a CVAE that generates the action chain
//! autoregressively, keyframe first.
//!
//! - **Encoder.** Memory tokens: one `Linear(len, d)` per observation field (from
//!   [`crate::nets::tokens`], standing in for the authors' image-feature tokens) plus one
//!   proprio token embedded by the SAME `Linear(10, d)` as the action tokens (`E`), so the
//!   state and the chain live in one embedding space; learned position embeddings; then
//!   `enc_layers` pre-norm self-attention layers and a LayerNorm.
//! - **Decoder.** Input `[SOS, E(a_0), ..., E(a_{n-2})]` (teacher forcing shifted right by
//!   one; at inference the previous step's latent takes `E(a)`'s place) plus sinusoidal
//!   position embeddings, through `dec_layers` causal pre-norm decoder layers
//!   (self-attention under a causal mask, cross-attention to the memory, feed-forward).
//! - **Multi-token prediction.** `mtp_heads` extra decoder layers, each with a second
//!   feed-forward sublayer, run in parallel on the trunk's output; head j at position i
//!   predicts `a_{i+j}`. A shared final LayerNorm gives the latents `x`, and the action is
//!   `Linear(d, 10)(x)`.
//!
//! Simplifications against the authors' PyTorch layers: positions are added to the tokens
//! once at the input rather than to queries and keys in every layer (our attention block
//! projects one input), and the feed-forward is GELU (the engine's block). Initialisation:
//! Linear weights and embeddings N(0, 0.02), biases 0.

use candle_core::{DType, Tensor};
use serde::{Deserialize, Serialize};

use crate::coa::config::CoaNetConfig;
use crate::codec::ENC_DIM;
use crate::common::error::{EngineError, Result};
use crate::common::params::{Init, ParamBuilder};
use crate::nets::blocks::{DecoderBlock, EncoderBlock};
use crate::nets::layers::{causal_mask, sinusoidal_embedding, Ctx, LayerNorm, Linear};
use crate::nets::tokens::FieldToken;

/// Data-dependent sizes of the network (fixed at training time, stored in the checkpoint).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CoaTokens {
    /// Values per observation.
    pub obs_dim: usize,
    /// Observation tokens, in storage order.
    pub obs_tokens: Vec<FieldToken>,
    /// Chain positions n (the longest segment, CoA's `num_queries`).
    pub chain_len: usize,
}

/// The CoA encoder-decoder.
#[derive(Debug, Clone)]
pub struct CoaNet {
    config: CoaNetConfig,
    tokens: CoaTokens,
    obs_proj: Vec<Linear>,
    action_embed: Linear,
    mem_pos: Tensor,
    enc_layers: Vec<EncoderBlock>,
    enc_norm: LayerNorm,
    sos: Tensor,
    query_pos: Tensor,
    dec_layers: Vec<DecoderBlock>,
    heads: Vec<DecoderBlock>,
    out_norm: LayerNorm,
    action_head: Linear,
    causal: Tensor,
}

impl CoaNet {
    /// Builds (or re-binds) the network's parameters under `pb`.
    pub fn new(config: &CoaNetConfig, tokens: &CoaTokens, pb: &mut ParamBuilder) -> Result<Self> {
        config.validate()?;
        if tokens.chain_len < 2 || tokens.obs_tokens.is_empty() {
            return Err(EngineError::invalid(
                "CoA tokens",
                format!(
                    "chain {} / {} observation tokens",
                    tokens.chain_len,
                    tokens.obs_tokens.len()
                ),
                "a chain of 2+ actions and 1+ observation tokens",
            ));
        }
        let d = config.hidden_dim;
        let n = tokens.chain_len;
        let emb = Init::Normal { std: 0.02 };
        let dev = pb.device().clone();
        let obs_proj = tokens
            .obs_tokens
            .iter()
            .enumerate()
            .map(|(i, t)| Linear::gpt(&mut pb.sub(format!("obs_proj.{i}")), t.len, d))
            .collect::<Result<Vec<_>>>()?;
        let positions: Vec<f32> = (0..n).map(|i| i as f32).collect();
        let query_pos =
            sinusoidal_embedding(&Tensor::from_vec(positions, n, &dev)?, d)?.unsqueeze(0)?;
        Ok(Self {
            action_embed: Linear::gpt(&mut pb.sub("action_embed"), ENC_DIM, d)?,
            mem_pos: pb.get("mem_pos", &[1, obs_proj.len() + 1, d], emb, false)?,
            obs_proj,
            enc_layers: (0..config.enc_layers)
                .map(|i| {
                    EncoderBlock::new(&mut pb.sub(format!("encoder.layers.{i}")), config.block())
                })
                .collect::<Result<_>>()?,
            enc_norm: LayerNorm::new(&mut pb.sub("encoder.norm"), d)?,
            sos: pb.get("sos", &[1, 1, d], emb, false)?,
            query_pos,
            dec_layers: (0..config.dec_layers)
                .map(|i| {
                    DecoderBlock::new(
                        &mut pb.sub(format!("decoder.layers.{i}")),
                        config.block(),
                        false,
                    )
                })
                .collect::<Result<_>>()?,
            heads: (0..config.mtp_heads)
                .map(|j| DecoderBlock::new(&mut pb.sub(format!("mtp.{j}")), config.block(), true))
                .collect::<Result<_>>()?,
            out_norm: LayerNorm::new(&mut pb.sub("out_norm"), d)?,
            action_head: Linear::gpt(&mut pb.sub("action_head"), d, ENC_DIM)?,
            causal: causal_mask(n, &dev)?,
            config: config.clone(),
            tokens: tokens.clone(),
        })
    }

    /// The token layout.
    pub fn tokens(&self) -> &CoaTokens {
        &self.tokens
    }

    /// `E`: normalised encoded actions (or proprio states) `(..., 10)` to `(..., d)`.
    pub fn embed(&self, a: &Tensor) -> Result<Tensor> {
        self.action_embed.forward(a)
    }

    /// The action of latents `(..., d)`: `(..., 10)`.
    pub fn to_action(&self, x: &Tensor) -> Result<Tensor> {
        self.action_head.forward(x)
    }

    /// Encoder memory `(B, S, d)` from normalised observations `(B, obs_dim)` and proprio
    /// states `(B, 10)`.
    pub fn encode(&self, obs: &Tensor, proprio: &Tensor, ctx: &mut Ctx) -> Result<Tensor> {
        let b = obs.dim(0)?;
        if obs.dims() != [b, self.tokens.obs_dim] || proprio.dims() != [b, ENC_DIM] {
            return Err(EngineError::shape(
                "CoA observation / proprio",
                format!("[{b}, {}] / [{b}, {ENC_DIM}]", self.tokens.obs_dim),
                format!("{:?} / {:?}", obs.dims(), proprio.dims()),
            ));
        }
        let mut mem = Vec::with_capacity(self.obs_proj.len() + 1);
        for (proj, t) in self.obs_proj.iter().zip(&self.tokens.obs_tokens) {
            let slice = obs.narrow(1, t.start, t.len)?.contiguous()?;
            mem.push(proj.forward(&slice)?.unsqueeze(1)?);
        }
        mem.push(self.embed(proprio)?.unsqueeze(1)?);
        let mut m = Tensor::cat(&mem, 1)?.broadcast_add(&self.mem_pos)?;
        for l in &self.enc_layers {
            m = l.forward(&m, ctx)?;
        }
        self.enc_norm.forward(&m, ctx)
    }

    /// Latents `(B, m, H, d)` of the first `heads` MTP heads for decoder inputs `(B, m, d)`
    /// (the SOS token first), `m <= chain_len`.
    pub fn decode(
        &self,
        memory: &Tensor,
        inputs: &Tensor,
        heads: usize,
        ctx: &mut Ctx,
    ) -> Result<Tensor> {
        let (b, m, d) = inputs.dims3()?;
        if m == 0 || m > self.tokens.chain_len || d != self.config.hidden_dim || heads == 0 {
            return Err(EngineError::shape(
                "CoA decoder input",
                format!(
                    "[B, 1..={}, {}] and 1..={} heads",
                    self.tokens.chain_len,
                    self.config.hidden_dim,
                    self.heads.len()
                ),
                format!("{:?}, {heads} heads", inputs.dims()),
            ));
        }
        let mask = self.causal.narrow(0, 0, m)?.narrow(1, 0, m)?.contiguous()?;
        let pos = self.query_pos.narrow(1, 0, m)?;
        let mut x = inputs.broadcast_add(&pos)?;
        for l in &self.dec_layers {
            x = l.forward(&x, memory, Some(&mask), None, ctx)?;
        }
        let outs = self
            .heads
            .iter()
            .take(heads)
            .map(|h| h.forward(&x, memory, Some(&mask), None, ctx))
            .collect::<Result<Vec<_>>>()?;
        let stacked = Tensor::stack(&outs, 2)?;
        debug_assert_eq!(stacked.dims(), [b, m, heads.min(self.heads.len()), d]);
        self.out_norm.forward(&stacked, ctx)
    }

    /// Teacher forcing over a chain: inputs `[SOS, E(seq_0), ..., E(seq_{m-2})]` for the
    /// normalised chain `seq` `(B, m, 10)`, `m <= chain_len` (training pads a batch only to
    /// its longest chain); latents of every head `(B, m, H, d)`.
    pub fn teacher_forced(&self, memory: &Tensor, seq: &Tensor, ctx: &mut Ctx) -> Result<Tensor> {
        let (b, n, a) = seq.dims3()?;
        if n == 0 || n > self.tokens.chain_len || a != ENC_DIM {
            return Err(EngineError::shape(
                "CoA chain",
                format!("[{b}, 1..={}, {ENC_DIM}]", self.tokens.chain_len),
                format!("{:?}", seq.dims()),
            ));
        }
        let inputs = self.chain_inputs(seq)?;
        self.decode(memory, &inputs, self.heads.len(), ctx)
    }

    /// The SOS token for `b` rows, `(b, 1, d)`.
    pub fn sos(&self, b: usize) -> Result<Tensor> {
        Ok(self
            .sos
            .broadcast_as((b, 1, self.config.hidden_dim))?
            .contiguous()?)
    }

    fn chain_inputs(&self, seq: &Tensor) -> Result<Tensor> {
        let (b, n, _) = seq.dims3()?;
        let shifted = self.embed(&seq.narrow(1, 0, n - 1)?.contiguous()?)?;
        Ok(Tensor::cat(&[&self.sos(b)?, &shifted], 1)?)
    }

    /// Number of MTP heads.
    pub fn n_heads(&self) -> usize {
        self.heads.len()
    }

    /// A zero proprio row batch `(b, 10)` (tests and shape probes).
    pub fn zeros_proprio(&self, b: usize) -> Result<Tensor> {
        Ok(Tensor::zeros((b, ENC_DIM), DType::F32, self.sos.device())?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::common::params::ParamStore;
    use candle_core::Device;

    fn net(store: &mut ParamStore) -> CoaNet {
        let cfg = CoaNetConfig {
            hidden_dim: 16,
            n_head: 2,
            ff_dim: 32,
            enc_layers: 1,
            dec_layers: 1,
            mtp_heads: 2,
            dropout: 0.0,
        };
        let tokens = CoaTokens {
            obs_dim: 5,
            obs_tokens: vec![
                FieldToken {
                    name: "a".into(),
                    start: 0,
                    len: 3,
                },
                FieldToken {
                    name: "b".into(),
                    start: 3,
                    len: 2,
                },
            ],
            chain_len: 4,
        };
        CoaNet::new(&cfg, &tokens, &mut store.builder(2)).unwrap()
    }

    #[test]
    fn decoding_is_causal_and_every_parameter_gets_a_gradient() {
        let dev = Device::Cpu;
        let mut store = ParamStore::new(&dev);
        let net = net(&mut store);
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
        let obs = crate::common::random::randn(&mut rng, &[2, 5], &dev).unwrap();
        let mem = net
            .encode(&obs, &net.zeros_proprio(2).unwrap(), &mut Ctx::Eval)
            .unwrap();
        let seq = crate::common::random::randn(&mut rng, &[2, 4, ENC_DIM], &dev).unwrap();
        let x = net.teacher_forced(&mem, &seq, &mut Ctx::Eval).unwrap();
        assert_eq!(x.dims(), [2, 4, 2, 16]);
        // The prefix of length 2 decodes to the same latents as the full chain's first two.
        let inputs = net.chain_inputs(&seq).unwrap();
        let short = net
            .decode(&mem, &inputs.narrow(1, 0, 2).unwrap(), 1, &mut Ctx::Eval)
            .unwrap();
        let d = (short - x.narrow(1, 0, 2).unwrap().narrow(2, 0, 1).unwrap())
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(d < 1e-5, "{d}");
        let a = net.to_action(&x).unwrap();
        let loss = (a.abs().unwrap().mean_all().unwrap()
            + (x - net
                .embed(&seq.unsqueeze(2).unwrap())
                .unwrap()
                .broadcast_as((2, 4, 2, 16))
                .unwrap())
            .unwrap()
            .abs()
            .unwrap()
            .mean_all()
            .unwrap())
        .unwrap();
        let grads = loss.backward().unwrap();
        for (name, var) in store.iter() {
            assert!(
                grads.get(var.as_tensor()).is_some(),
                "no gradient for {name}"
            );
        }
        assert!(net.decode(&mem, &inputs, 1, &mut Ctx::Eval).is_ok());
        assert!(net
            .decode(
                &mem,
                &net.sos(2).unwrap().repeat((1, 5, 1)).unwrap(),
                1,
                &mut Ctx::Eval
            )
            .is_err());
    }
}
