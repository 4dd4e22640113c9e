//! The trained ACT model: checkpoint metadata, the CVAE training loop (`L1 + kl_weight *
//! KL` on chunks of `chunk_size` actions), prediction with z = 0, checkpoint save / load, and
//! its [`RegisteredModel`] implementation.

use candle_core::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use segbench_core::ObsLayout;

use crate::act::config::{ActConfig, ActInference};
use crate::act::net::{kl_divergence, ActNet, ActTokens};
use crate::act::policy::ActPolicy;
use crate::api::{capped_batch, ModelCard, RegisteredModel, TrainData, Trained};
use crate::codec::{encode_all, ENC_DIM};
use crate::common::error::{EngineError, Result};
use crate::common::normalizer::MinMaxNormalizer;
use crate::common::optim::Optimizer;
use crate::common::params::ParamStore;
use crate::common::random::randn;
use crate::common::train_loop::{LossWindow, ShuffledOrder};
use crate::cond_model::{fit_normalizer, TrainProgress};
use crate::nets::layers::Ctx;
use crate::samples::{action_window, check_episodes};

/// Registry name of the policy (also the checkpoint's `policy` field).
pub const POLICY_NAME: &str = "act";

/// Stream ids of the training RNGs (data order; dropout + reparameterisation noise).
const DATA_STREAM: u64 = 0x6461_7461;
const TRAIN_STREAM: u64 = 0x0061_6374_5f74_726e;

/// What an ACT checkpoint's sidecar carries besides the engine's fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActMeta {
    /// Always [`POLICY_NAME`].
    pub policy: String,
    /// Task id the demos came from.
    pub task: String,
    /// Resolved configuration.
    pub config: ActConfig,
    /// Token layout of the network.
    pub tokens: ActTokens,
    /// Observation normalizer.
    pub obs_norm: MinMaxNormalizer,
    /// Encoded-action normalizer.
    pub act_norm: MinMaxNormalizer,
    /// Observation layout of the task.
    pub obs_layout: ObsLayout,
    /// SHA-256 of the demo file.
    pub dataset_hash: String,
    /// Training samples used.
    pub train_samples: usize,
    /// Mean total loss over the last reporting window.
    pub final_loss: f32,
    /// Mean L1 term over the last reporting window.
    pub final_l1: f32,
    /// Mean KL term (before `kl_weight`) over the last reporting window.
    pub final_kl: f32,
}

/// A trained ACT model.
#[derive(Debug)]
pub struct ActModel {
    /// Sidecar metadata.
    pub meta: ActMeta,
    /// Weights.
    pub params: ParamStore,
    net: ActNet,
    device: Device,
}

impl ActModel {
    /// Builds an untrained model for `meta` (weights initialised from its seed).
    pub fn build(meta: ActMeta, device: &Device) -> Result<Self> {
        let mut params = ParamStore::new(device);
        let net = ActNet::new(
            &meta.config.net,
            &meta.tokens,
            &mut params.builder(meta.config.seed),
        )?;
        Ok(ActModel {
            meta,
            params,
            net,
            device: device.clone(),
        })
    }

    /// The network.
    pub fn net(&self) -> &ActNet {
        &self.net
    }

    /// The device.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Predicts chunks for raw observations (`n * obs_dim` values) with z = 0; returns
    /// `n * chunk_size * 10` unnormalised encoded actions.
    pub fn predict(&self, obs_rows: &[f32]) -> Result<Vec<f32>> {
        let d = self.meta.tokens.obs_dim;
        if obs_rows.is_empty() || !obs_rows.len().is_multiple_of(d) {
            return Err(EngineError::shape(
                "observation rows",
                format!("a positive multiple of {d}"),
                obs_rows.len(),
            ));
        }
        let n = obs_rows.len() / d;
        let mut o = obs_rows.to_vec();
        self.meta.obs_norm.normalize_slice(&mut o)?;
        let obs = Tensor::from_vec(o, (n, d), &self.device)?;
        let z = Tensor::zeros(
            (n, self.meta.config.net.latent_dim),
            candle_core::DType::F32,
            &self.device,
        )?;
        let out = self.net.decode(&obs, &z, &mut Ctx::Eval)?;
        let mut out = out.flatten_all()?.to_vec1::<f32>()?;
        self.meta.act_norm.unnormalize_slice(&mut out)?;
        Ok(out)
    }
}

/// Trains ACT on `episodes`.
pub fn train_act(
    data: &TrainData,
    cfg: &ActConfig,
    progress: &mut dyn FnMut(TrainProgress),
) -> Result<ActModel> {
    let (episodes, device) = (data.episodes, data.device);
    cfg.validate()?;
    let k = cfg.chunk_size;
    let mut obs_rows = Vec::new();
    let mut target = Vec::new();
    let obs_dim = check_episodes(episodes)
        .map_err(|e| EngineError::invalid("demonstrations", e, "episodes usable for ACT"))?;
    for ep in episodes {
        for t in 0..ep.actions.len() {
            obs_rows.extend_from_slice(&ep.obs[t]);
            target.extend(encode_all(&action_window(&ep.actions, t, 1, k)));
        }
    }
    let obs_dim =
        obs_dim.ok_or_else(|| EngineError::invalid("demonstrations", 0, "at least one episode"))?;
    let n = obs_rows.len() / obs_dim;
    let tokens = ActTokens::from_layout(data.obs_layout, obs_dim, k)?;
    let obs_norm = cfg
        .normalizer
        .fit_obs(&obs_rows, obs_dim, data.obs_layout)?;
    let act_norm = fit_normalizer(&target, ENC_DIM, cfg.normalizer.action_range_floor)?;
    obs_norm.normalize_slice(&mut obs_rows)?;
    act_norm.normalize_slice(&mut target)?;
    let pdim = tokens.proprio_dim();
    let proprio: Vec<f32> = obs_rows
        .chunks_exact(obs_dim)
        .flat_map(|o| tokens.proprio_of(o))
        .collect();

    let mut meta = ActMeta {
        policy: POLICY_NAME.to_string(),
        task: data.task.to_string(),
        config: cfg.clone(),
        tokens,
        obs_norm,
        act_norm,
        obs_layout: data.obs_layout.clone(),
        dataset_hash: data.dataset_hash.to_string(),
        train_samples: n,
        final_loss: f32::NAN,
        final_l1: f32::NAN,
        final_kl: f32::NAN,
    };
    let model = ActModel::build(meta.clone(), device)?;
    let mut optim = Optimizer::new(&cfg.optim, &model.params, cfg.train_steps)?;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    rng.set_stream(TRAIN_STREAM);
    let mut data_rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    data_rng.set_stream(DATA_STREAM);
    let mut order = ShuffledOrder::new(n);
    let bs = capped_batch(cfg.batch_size, n);
    let tdim = k * ENC_DIM;
    let latent = cfg.net.latent_dim;
    let mut window = LossWindow::<3>::new(cfg.train_steps);
    for step in 0..cfg.train_steps {
        let [ob, pb, tb] = order.gather(
            &mut data_rng,
            bs,
            [(&obs_rows, obs_dim), (&proprio, pdim), (&target, tdim)],
        );
        let obs_t = Tensor::from_vec(ob, (bs, obs_dim), device)?;
        let prop_t = Tensor::from_vec(pb, (bs, pdim), device)?;
        let act_t = Tensor::from_vec(tb, (bs, k, ENC_DIM), device)?;
        let (mu, logvar) = model
            .net
            .encode(&prop_t, &act_t, &mut Ctx::Train(&mut rng))?;
        let eps = randn(&mut rng, &[bs, latent], device)?;
        let z = (&mu + (logvar.clone() * 0.5)?.exp()?.mul(&eps)?)?;
        let pred = model.net.decode(&obs_t, &z, &mut Ctx::Train(&mut rng))?;
        let l1 = (pred - &act_t)?.abs()?.mean_all()?;
        let kl = kl_divergence(&mu, &logvar)?;
        let loss = (&l1 + (&kl * cfg.kl_weight)?)?;
        let terms = [&loss, &l1, &kl];
        let name = "ACT training loss";
        if let Some([loss, l1, kl]) = window.step(name, step, &mut optim, terms, progress)? {
            (meta.final_loss, meta.final_l1, meta.final_kl) = (loss, l1, kl);
        }
    }
    Ok(ActModel { meta, ..model })
}

impl RegisteredModel for ActModel {
    const NAME: &'static str = POLICY_NAME;
    type Meta = ActMeta;
    type Config = ActConfig;
    type Runtime = ActPolicy;

    fn train(
        data: &TrainData,
        cfg: &ActConfig,
        progress: &mut dyn FnMut(TrainProgress),
    ) -> Result<Trained<Self>> {
        train_act(data, cfg, progress).map(Trained::from)
    }

    fn from_meta(meta: ActMeta, device: &Device) -> Result<Self> {
        meta.config.validate()?;
        // Widths as well as consistency: a shorter normaliser would be applied cyclically.
        meta.obs_norm
            .validate_dim("sidecar `obs_norm`", meta.tokens.obs_dim)?;
        meta.act_norm.validate_dim("sidecar `act_norm`", ENC_DIM)?;
        Self::build(meta, device)
    }

    fn checkpoint_parts(&self) -> (&ActMeta, &ParamStore) {
        (&self.meta, &self.params)
    }

    fn card(&self) -> ModelCard {
        ModelCard {
            train_samples: self.meta.train_samples,
            params: self.params.num_elements(),
            summary: serde_json::json!({
                "policy": POLICY_NAME,
                "train_samples": self.meta.train_samples,
                "train_steps": self.meta.config.train_steps,
                "final_loss": self.meta.final_loss,
                "final_l1": self.meta.final_l1,
                "final_kl": self.meta.final_kl,
                "params": self.params.num_elements(),
            }),
        }
    }

    fn config(&self) -> &ActConfig {
        &self.meta.config
    }

    fn into_runtime(self, inference: ActInference) -> Result<ActPolicy> {
        ActPolicy::new(self, inference)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::samples::testutil;

    fn cfg(steps: u64, seed: u64) -> ActConfig {
        let mut c = ActConfig::quick();
        c.train_steps = steps;
        c.seed = seed;
        c.chunk_size = 4;
        c.inference.n_action_steps = 4;
        c.net.hidden_dim = 32;
        c.net.ff_dim = 64;
        c.net.dropout = 0.1;
        c.batch_size = 8;
        c
    }

    fn train(c: &ActConfig) -> ActModel {
        let eps = testutil::episodes();
        train_act(
            &TrainData {
                episodes: &eps,
                task: "t",
                obs_layout: &testutil::layout(),
                dataset_hash: "h",
                device: &Device::Cpu,
            },
            c,
            &mut |_| {},
        )
        .unwrap()
    }

    #[test]
    fn training_is_deterministic_from_the_seed_and_checkpoints_round_trip() {
        let a = train(&cfg(4, 1));
        let b = train(&cfg(4, 1));
        let c = train(&cfg(4, 2));
        assert_eq!(a.params.to_host().unwrap(), b.params.to_host().unwrap());
        assert_eq!(a.meta.final_loss.to_bits(), b.meta.final_loss.to_bits());
        assert_ne!(a.params.to_host().unwrap(), c.params.to_host().unwrap());
        let dir = tempfile::tempdir().unwrap();
        let w = dir.path().join("model.safetensors");
        a.save(&w).unwrap();
        let l = ActModel::load(&w, &Device::Cpu).unwrap();
        let o = testutil::episodes()[0].obs[3].clone();
        assert_eq!(a.predict(&o).unwrap(), l.predict(&o).unwrap());
        assert_eq!(l.meta.policy, POLICY_NAME);
        assert!(a.predict(&o[..5]).is_err());
    }

    #[test]
    fn l1_falls_while_learning_the_demos() {
        let mut losses = Vec::new();
        let c = ActConfig {
            kl_weight: 1.0,
            ..cfg(150, 0)
        };
        let eps = testutil::episodes();
        let m = train_act(
            &TrainData {
                episodes: &eps,
                task: "t",
                obs_layout: &testutil::layout(),
                dataset_hash: "h",
                device: &Device::Cpu,
            },
            &c,
            &mut |p| losses.push(p.mean_loss),
        )
        .unwrap();
        assert!(m.meta.final_l1 < 0.5 * losses[0], "{losses:?}");
        assert!(m.meta.final_kl.is_finite() && m.meta.final_kl >= 0.0);
        let err = train_act(
            &TrainData {
                episodes: &[],
                task: "t",
                obs_layout: &testutil::layout(),
                dataset_hash: "h",
                device: &Device::Cpu,
            },
            &c,
            &mut |_| {},
        );
        assert!(err.is_err());
    }
}
