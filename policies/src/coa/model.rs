//! The trained Chain-of-Action model: checkpoint metadata, the training loop (Zhang et al.
//! 2025, "Loss"; `baselines.md` 2.4), autoregressive chain generation with dynamic stopping
//! ("Inference", 2.5), checkpoint save / load, and its [`RegisteredModel`] implementation.
//!
//! Loss: masked L1 between every MTP head's actions and their targets, plus
//! `latent_weight` times the masked L1 between the latents and `E(target)` (latent
//! consistency, no stop-gradient on `E`): inference feeds latents back instead of
//! re-embedded actions, and this term keeps teacher forcing and inference consistent.
//! Each term is a mean over the unmasked values.

use candle_core::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use segbench_core::ObsLayout;

use crate::api::{ModelCard, RegisteredModel, TrainData, Trained};
use crate::coa::batch::{chain_loss, ChainBatch, ChainData, ChainShape, LENGTH_GROUPS};
use crate::coa::config::{CoaConfig, CoaInference};
use crate::coa::net::{CoaNet, CoaTokens};
use crate::coa::policy::CoaPolicy;
use crate::coa::samples::{build_segments, draw, ProprioMap};
use crate::codec::{encode_all, ENC_DIM};
use crate::common::error::{EngineError, Result};
use crate::common::normalizer::MinMaxNormalizer;
use crate::common::optim::Optimizer;
use crate::common::params::ParamStore;
use crate::common::train_loop::LossWindow;
use crate::cond_model::{fit_normalizer, TrainProgress};
use crate::nets::layers::Ctx;
use crate::nets::tokens::field_tokens;
use crate::samples::check_episodes;

/// Registry name of the policy (also the checkpoint's `policy` field).
pub const POLICY_NAME: &str = "coa";

/// Stream ids of the training RNGs (segment / start draws; dropout).
const DATA_STREAM: u64 = 0x636f_615f_6461_7461;
const TRAIN_STREAM: u64 = 0x636f_615f_7472_6e00;

/// What a CoA checkpoint's sidecar carries besides the engine's fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CoaMeta {
    /// Always [`POLICY_NAME`].
    pub policy: String,
    /// Task id the demos came from.
    pub task: String,
    /// Resolved configuration.
    pub config: CoaConfig,
    /// Token layout and chain length of the network.
    pub tokens: CoaTokens,
    /// Where the proprio state sits in an observation.
    pub proprio: ProprioMap,
    /// Observation normalizer.
    pub obs_norm: MinMaxNormalizer,
    /// Normalizer of encoded actions and proprio states (one shared space).
    pub act_norm: MinMaxNormalizer,
    /// Observation layout of the task.
    pub obs_layout: ObsLayout,
    /// SHA-256 of the demo file.
    pub dataset_hash: String,
    /// Training samples: the segments (CoA's dataset unit; every draw picks a segment,
    /// then a start inside it). The harness reads this field from every sidecar.
    pub train_samples: usize,
    /// Mean total loss over the last reporting window.
    pub final_loss: f32,
    /// Mean action L1 over the last reporting window.
    pub final_action_l1: f32,
    /// Mean latent-consistency L1 over the last reporting window.
    pub final_latent_l1: f32,
}

/// Why a chain ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// The stop rule fired: the chain came back to the current position.
    Rule,
    /// The chain reached its cap.
    Cap,
}

/// One generated chain, normalised, in execution order (current -> keyframe).
#[derive(Debug, Clone, PartialEq)]
pub struct Chain {
    /// `len * ENC_DIM` values.
    pub actions: Vec<f32>,
    /// Why generation stopped.
    pub stop: StopReason,
}

impl Chain {
    /// Actions in the chain.
    pub fn len(&self) -> usize {
        self.actions.len() / ENC_DIM
    }

    /// True for an empty chain (never produced by [`CoaModel::predict_chains`]).
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }
}

/// CoA's dynamic stop rule on normalised xyz (`baselines.md` 2.5): with `k` the keyframe,
/// `c` the newest action and `p` the current position, stop once `|k - p| - |k - c| <
/// threshold` and `(k - p) . (k - c) >= 0`, i.e. the chain, walking back from the keyframe,
/// has come as far from it as the arm is now, on the arm's side.
pub fn should_stop(k: &[f32], c: &[f32], p: &[f32], threshold: f32) -> bool {
    let sp = [k[0] - p[0], k[1] - p[1], k[2] - p[2]];
    let sc = [k[0] - c[0], k[1] - c[1], k[2] - c[2]];
    let n = |v: &[f32; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let dot = sp[0] * sc[0] + sp[1] * sc[1] + sp[2] * sc[2];
    n(&sp) - n(&sc) < threshold && dot >= 0.0
}

/// A trained CoA model.
#[derive(Debug)]
pub struct CoaModel {
    /// Sidecar metadata.
    pub meta: CoaMeta,
    /// Weights.
    pub params: ParamStore,
    net: CoaNet,
    device: Device,
}

impl CoaModel {
    /// Builds an untrained model for `meta` (weights initialised from its seed).
    pub fn build(meta: CoaMeta, device: &Device) -> Result<Self> {
        let mut params = ParamStore::new(device);
        let net = CoaNet::new(
            &meta.config.net,
            &meta.tokens,
            &mut params.builder(meta.config.seed),
        )?;
        Ok(CoaModel {
            meta,
            params,
            net,
            device: device.clone(),
        })
    }

    /// The network.
    pub fn net(&self) -> &CoaNet {
        &self.net
    }

    /// Normalised observation rows and proprio rows of raw observations (`n * obs_dim`).
    pub fn inputs(&self, obs_rows: &[f32]) -> Result<(Tensor, Tensor)> {
        let d = self.meta.tokens.obs_dim;
        if obs_rows.is_empty() || !obs_rows.len().is_multiple_of(d) {
            return Err(EngineError::shape(
                "observation rows",
                format!("a positive multiple of {d}"),
                obs_rows.len(),
            ));
        }
        let n = obs_rows.len() / d;
        let mut prop: Vec<f32> = obs_rows
            .chunks_exact(d)
            .flat_map(|o| self.meta.proprio.encode(o))
            .collect();
        self.meta.act_norm.normalize_slice(&mut prop)?;
        let mut o = obs_rows.to_vec();
        self.meta.obs_norm.normalize_slice(&mut o)?;
        Ok((
            Tensor::from_vec(o, (n, d), &self.device)?,
            Tensor::from_vec(prop, (n, ENC_DIM), &self.device)?,
        ))
    }

    /// Generates one chain per raw observation row: head 0 only, feeding each latent back
    /// as the next input, keyframe first, until [`should_stop`] fires at `threshold` (never
    /// with None) or `cap` actions (at most the trained chain length); returned reversed,
    /// current -> keyframe.
    pub fn predict_chains(
        &self,
        obs_rows: &[f32],
        cap: usize,
        threshold: Option<f32>,
    ) -> Result<Vec<Chain>> {
        let (obs, prop) = self.inputs(obs_rows)?;
        let n = obs.dim(0)?;
        let cap = cap.clamp(1, self.meta.tokens.chain_len);
        let prop_host = prop.to_vec2::<f32>()?;
        let mut memory = self.net.encode(&obs, &prop, &mut Ctx::Eval)?;
        let mut seq = self.net.sos(n)?;
        // `active[r]`: the output row behind batch row r; finished rows leave the batch.
        let mut active: Vec<usize> = (0..n).collect();
        let mut out: Vec<Vec<f32>> = vec![Vec::new(); n];
        let mut stops = vec![StopReason::Cap; n];
        for step in 0..cap {
            let lat = self.net.decode(&memory, &seq, 1, &mut Ctx::Eval)?;
            let m = lat.dim(1)?;
            let z = lat.narrow(1, m - 1, 1)?.squeeze(2)?; // (b, 1, d)
            let acts = self.net.to_action(&z)?.squeeze(1)?.to_vec2::<f32>()?;
            let mut keep = Vec::with_capacity(active.len());
            for (r, &row) in active.iter().enumerate() {
                out[row].extend_from_slice(&acts[r]);
                let k = &out[row][..3];
                if threshold.is_some_and(|t| should_stop(k, &acts[r], &prop_host[row], t)) {
                    stops[row] = StopReason::Rule;
                } else if step + 1 < cap {
                    keep.push(r);
                }
            }
            if keep.is_empty() {
                break;
            }
            seq = Tensor::cat(&[&seq, &z], 1)?;
            if keep.len() < active.len() {
                let idx = Tensor::from_vec(
                    keep.iter().map(|&r| r as u32).collect::<Vec<_>>(),
                    keep.len(),
                    &self.device,
                )?;
                seq = seq.index_select(&idx, 0)?;
                memory = memory.index_select(&idx, 0)?;
                active = keep.iter().map(|&r| active[r]).collect();
            }
        }
        Ok(out
            .into_iter()
            .zip(stops)
            .map(|(keyframe_first, stop)| Chain {
                actions: keyframe_first
                    .chunks_exact(ENC_DIM)
                    .rev()
                    .flatten()
                    .copied()
                    .collect(),
                stop,
            })
            .collect())
    }

    /// Teacher-forced head-0 actions `(chain_len * ENC_DIM)` for one raw observation and a
    /// normalised keyframe-first chain (tests, diagnostics).
    pub fn teacher_forced_actions(&self, obs_row: &[f32], chain: &[f32]) -> Result<Vec<f32>> {
        let (obs, prop) = self.inputs(obs_row)?;
        let memory = self.net.encode(&obs, &prop, &mut Ctx::Eval)?;
        let n = self.meta.tokens.chain_len;
        let seq = Tensor::from_vec(chain.to_vec(), (1, n, ENC_DIM), &self.device)?;
        let x = self.net.teacher_forced(&memory, &seq, &mut Ctx::Eval)?;
        let a = self.net.to_action(&x.narrow(2, 0, 1)?.squeeze(2)?)?;
        Ok(a.flatten_all()?.to_vec1::<f32>()?)
    }
}

/// Trains CoA on `episodes`.
pub fn train_coa(
    source: &TrainData,
    cfg: &CoaConfig,
    progress: &mut dyn FnMut(TrainProgress),
) -> Result<CoaModel> {
    let (episodes, device) = (source.episodes, source.device);
    cfg.validate()?;
    let obs_dim = check_episodes(episodes)
        .map_err(|e| EngineError::invalid("demonstrations", e, "episodes usable for CoA"))?
        .ok_or_else(|| EngineError::invalid("demonstrations", 0, "at least one episode"))?;
    let demos: Vec<_> = episodes.iter().map(|e| e.actions.clone()).collect();
    let (segments, chain_len) = build_segments(
        &demos,
        &cfg.keypose,
        cfg.first_keyframe_min,
        cfg.keyframe_at_arrival,
        cfg.max_chain_len,
    )?;
    let proprio_map = ProprioMap::from_layout(source.obs_layout, obs_dim)?;
    let mut data = ChainData {
        obs: Vec::new(),
        actions: Vec::new(),
        proprio: Vec::new(),
        offsets: Vec::with_capacity(episodes.len()),
        segments,
    };
    for ep in episodes {
        data.offsets.push(data.obs.len() / obs_dim);
        for o in &ep.obs {
            data.obs.extend_from_slice(o);
            data.proprio.extend(proprio_map.encode(o));
        }
        data.actions.extend(encode_all(&ep.actions));
    }
    let obs_norm = cfg
        .normalizer
        .fit_obs(&data.obs, obs_dim, source.obs_layout)?;
    // One space for actions and proprio states: the stop rule and the shared embedding
    // compare them directly.
    let both: Vec<f32> = data.actions.iter().chain(&data.proprio).copied().collect();
    let act_norm = fit_normalizer(&both, ENC_DIM, cfg.normalizer.action_range_floor)?;
    obs_norm.normalize_slice(&mut data.obs)?;
    act_norm.normalize_slice(&mut data.actions)?;
    act_norm.normalize_slice(&mut data.proprio)?;

    let tokens = CoaTokens {
        obs_dim,
        obs_tokens: field_tokens(source.obs_layout, obs_dim)?,
        chain_len,
    };
    let mut meta = CoaMeta {
        policy: POLICY_NAME.to_string(),
        task: source.task.to_string(),
        config: cfg.clone(),
        tokens,
        proprio: proprio_map,
        obs_norm,
        act_norm,
        obs_layout: source.obs_layout.clone(),
        dataset_hash: source.dataset_hash.to_string(),
        train_samples: data.segments.len(),
        final_loss: f32::NAN,
        final_action_l1: f32::NAN,
        final_latent_l1: f32::NAN,
    };
    let model = CoaModel::build(meta.clone(), device)?;
    let mut optim = Optimizer::new(&cfg.optim, &model.params, cfg.train_steps)?;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    rng.set_stream(TRAIN_STREAM);
    let mut data_rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    data_rng.set_stream(DATA_STREAM);
    let bs = cfg.batch_size;
    let heads = cfg.net.mtp_heads;
    let n = chain_len;
    let mut window = LossWindow::<3>::new(cfg.train_steps);
    for step in 0..cfg.train_steps {
        // Chains are padded per length group, not to `chain_len` (`batch.rs` says why).
        let draws: Vec<(usize, usize)> = (0..bs)
            .map(|_| draw(&mut data_rng, &data.segments))
            .collect();
        let shape = ChainShape {
            obs_dim,
            chain_len: n,
            heads,
            groups: LENGTH_GROUPS,
        };
        let batch = ChainBatch::build(&data, &draws, shape, device)?;
        let [loss, l_act, l_lat] = chain_loss(&model.net, &batch, cfg, &mut Ctx::Train(&mut rng))?;
        let terms = [&loss, &l_act, &l_lat];
        let name = "CoA training loss";
        if let Some([loss, a, z]) = window.step(name, step, &mut optim, terms, progress)? {
            (meta.final_loss, meta.final_action_l1, meta.final_latent_l1) = (loss, a, z);
        }
    }
    Ok(CoaModel { meta, ..model })
}

impl RegisteredModel for CoaModel {
    const NAME: &'static str = POLICY_NAME;
    type Meta = CoaMeta;
    type Config = CoaConfig;
    type Runtime = CoaPolicy;

    fn train(
        data: &TrainData,
        cfg: &CoaConfig,
        progress: &mut dyn FnMut(TrainProgress),
    ) -> Result<Trained<Self>> {
        train_coa(data, cfg, progress).map(Trained::from)
    }

    fn from_meta(meta: CoaMeta, device: &Device) -> Result<Self> {
        meta.config.validate()?;
        // Widths as well as consistency: a shorter normaliser would be applied cyclically.
        meta.obs_norm
            .validate_dim("sidecar `obs_norm`", meta.tokens.obs_dim)?;
        meta.act_norm.validate_dim("sidecar `act_norm`", ENC_DIM)?;
        Self::build(meta, device)
    }

    fn checkpoint_parts(&self) -> (&CoaMeta, &ParamStore) {
        (&self.meta, &self.params)
    }

    fn card(&self) -> ModelCard {
        ModelCard {
            train_samples: self.meta.train_samples,
            params: self.params.num_elements(),
            summary: serde_json::json!({
                "policy": POLICY_NAME,
                "segments": self.meta.train_samples,
                "chain_len": self.meta.tokens.chain_len,
                "train_steps": self.meta.config.train_steps,
                "final_loss": self.meta.final_loss,
                "final_action_l1": self.meta.final_action_l1,
                "final_latent_l1": self.meta.final_latent_l1,
                "params": self.params.num_elements(),
            }),
        }
    }

    fn config(&self) -> &CoaConfig {
        &self.meta.config
    }

    fn into_runtime(self, inference: CoaInference) -> Result<CoaPolicy> {
        CoaPolicy::new(self, inference)
    }
}

#[cfg(test)]
mod tests;
