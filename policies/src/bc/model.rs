//! The trained BC model: checkpoint metadata, the MLP (Linear + Mish layers), the
//! mean-squared-error training loop on normalised (history, chunk) pairs, prediction,
//! checkpoint save / load and its [`RegisteredModel`] implementation.

use candle_core::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use segbench_core::ObsLayout;

use crate::api::{capped_batch, ModelCard, RegisteredModel, TrainData, TrainProgress, Trained};
use crate::bc::config::{BcConfig, BcInference};
use crate::bc::policy::BcPolicy;
use crate::codec::{encode_all, ENC_DIM};
use crate::common::error::{EngineError, Result};
use crate::common::normalizer::{fit_normalizer, MinMaxNormalizer};
use crate::common::optim::Optimizer;
use crate::common::params::ParamStore;
use crate::common::train_loop::{LossWindow, ShuffledOrder};
use crate::nets::layers::{mish, Linear};
use crate::samples::{action_window, check_episodes, obs_history};

/// Registry name of the policy (also the checkpoint's `policy` field).
pub const POLICY_NAME: &str = "bc";

/// Stream id of the data-order RNG.
const DATA_STREAM: u64 = 0x6263_6461_7461;

/// What a BC checkpoint's sidecar carries besides the engine's fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BcMeta {
    /// Always [`POLICY_NAME`].
    pub policy: String,
    /// Task id the demos came from.
    pub task: String,
    /// Resolved configuration.
    pub config: BcConfig,
    /// Observation values per frame.
    pub obs_dim: usize,
    /// Observation normalizer (per frame dimension).
    pub obs_norm: MinMaxNormalizer,
    /// Encoded-action normalizer (per encoded action dimension).
    pub act_norm: MinMaxNormalizer,
    /// Observation layout of the task.
    pub obs_layout: ObsLayout,
    /// SHA-256 of the demo file.
    pub dataset_hash: String,
    /// Training samples used.
    pub train_samples: usize,
    /// Mean loss over the last reporting window.
    pub final_loss: f32,
}

/// A trained (or freshly initialised) BC model.
#[derive(Debug)]
pub struct BcModel {
    /// Sidecar metadata.
    pub meta: BcMeta,
    /// Weights.
    pub params: ParamStore,
    layers: Vec<Linear>,
    device: Device,
}

impl BcModel {
    /// Builds the MLP for `meta` (weights initialised from its seed, PyTorch's default).
    pub fn build(meta: BcMeta, device: &Device) -> Result<Self> {
        let c = &meta.config;
        let mut widths = vec![c.n_obs_steps * meta.obs_dim];
        widths.extend(&c.hidden);
        widths.push(c.chunk_size * ENC_DIM);
        let mut params = ParamStore::new(device);
        let mut pb = params.builder(c.seed);
        let layers = widths
            .windows(2)
            .enumerate()
            .map(|(i, w)| Linear::torch_default(&mut pb.sub(format!("mlp.{i}")), w[0], w[1]))
            .collect::<Result<_>>()?;
        Ok(BcModel {
            meta,
            params,
            layers,
            device: device.clone(),
        })
    }

    /// Values per input row (`n_obs_steps * obs_dim`).
    pub fn cond_dim(&self) -> usize {
        self.meta.config.n_obs_steps * self.meta.obs_dim
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for (i, layer) in self.layers.iter().enumerate() {
            h = layer.forward(&h)?;
            if i + 1 < self.layers.len() {
                h = mish(&h)?;
            }
        }
        Ok(h)
    }

    /// Predicts chunks for raw observation histories (`n * cond_dim` values); returns
    /// `n * chunk_size * ENC_DIM` unnormalised encoded actions.
    pub fn predict(&self, cond_rows: &[f32]) -> Result<Vec<f32>> {
        let d = self.cond_dim();
        if cond_rows.is_empty() || !cond_rows.len().is_multiple_of(d) {
            return Err(EngineError::shape("BC input rows", d, cond_rows.len()));
        }
        let mut x = cond_rows.to_vec();
        self.meta.obs_norm.normalize_slice(&mut x)?;
        let n = x.len() / d;
        let out = self.forward(&Tensor::from_vec(x, (n, d), &self.device)?)?;
        let mut y = out.flatten_all()?.to_vec1::<f32>()?;
        self.meta.act_norm.unnormalize_slice(&mut y)?;
        Ok(y)
    }
}

/// Trains BC on `episodes`: one sample per frame `t`, input `o_{t-h+1..=t}` (padded with
/// `o_0`), target `a_t .. a_{t+k-1}` (padded with the last action).
pub fn train_bc(
    data: &TrainData,
    cfg: &BcConfig,
    progress: &mut dyn FnMut(TrainProgress),
) -> Result<BcModel> {
    let (episodes, device) = (data.episodes, data.device);
    cfg.validate()?;
    let (h, k) = (cfg.n_obs_steps, cfg.chunk_size);
    let obs_dim = check_episodes(episodes)
        .map_err(|e| EngineError::invalid("demonstrations", e, "episodes usable for BC"))?
        .ok_or_else(|| EngineError::invalid("demonstrations", 0, "at least one episode"))?;
    let frames: Vec<f32> = episodes.iter().flat_map(|e| e.obs.concat()).collect();
    let obs_norm = cfg.normalizer.fit_obs(&frames, obs_dim, data.obs_layout)?;
    let (mut cond, mut target) = (Vec::new(), Vec::new());
    for ep in episodes {
        for t in 0..ep.actions.len() {
            cond.extend(obs_history(&ep.obs, t, h));
            target.extend(encode_all(&action_window(&ep.actions, t, 1, k)));
        }
    }
    let act_norm = fit_normalizer(&target, ENC_DIM, cfg.normalizer.action_range_floor)?;
    obs_norm.normalize_slice(&mut cond)?;
    act_norm.normalize_slice(&mut target)?;
    let (cdim, tdim) = (h * obs_dim, k * ENC_DIM);
    let n = cond.len() / cdim;
    let mut meta = BcMeta {
        policy: POLICY_NAME.to_string(),
        task: data.task.to_string(),
        config: cfg.clone(),
        obs_dim,
        obs_norm,
        act_norm,
        obs_layout: data.obs_layout.clone(),
        dataset_hash: data.dataset_hash.to_string(),
        train_samples: n,
        final_loss: f32::NAN,
    };
    let model = BcModel::build(meta.clone(), device)?;
    let mut optim = Optimizer::new(&cfg.optim, &model.params, cfg.train_steps)?;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    rng.set_stream(DATA_STREAM);
    let mut order = ShuffledOrder::new(n);
    let bs = capped_batch(cfg.batch_size, n);
    let mut window = LossWindow::<1>::new(cfg.train_steps);
    for step in 0..cfg.train_steps {
        let [xb, yb] = order.gather(&mut rng, bs, [(&cond, cdim), (&target, tdim)]);
        let x = Tensor::from_vec(xb, (bs, cdim), device)?;
        let y = Tensor::from_vec(yb, (bs, tdim), device)?;
        let loss = (model.forward(&x)? - y)?.sqr()?.mean_all()?;
        let name = "BC training loss";
        if let Some([mean]) = window.step(name, step, &mut optim, [&loss], progress)? {
            meta.final_loss = mean;
        }
    }
    Ok(BcModel { meta, ..model })
}

impl RegisteredModel for BcModel {
    const NAME: &'static str = POLICY_NAME;
    type Meta = BcMeta;
    type Config = BcConfig;
    type Runtime = BcPolicy;

    fn train(
        data: &TrainData,
        cfg: &BcConfig,
        progress: &mut dyn FnMut(TrainProgress),
    ) -> Result<Trained<Self>> {
        train_bc(data, cfg, progress).map(Trained::from)
    }

    fn from_meta(meta: BcMeta, device: &Device) -> Result<Self> {
        meta.config.validate()?;
        meta.obs_norm.validate()?;
        meta.act_norm.validate()?;
        if meta.obs_norm.dim() != meta.obs_dim || meta.act_norm.dim() != ENC_DIM {
            return Err(EngineError::invalid(
                "checkpoint normalizer widths (obs / action)",
                format!("{} / {}", meta.obs_norm.dim(), meta.act_norm.dim()),
                format!("obs_dim / {ENC_DIM}: {} / {ENC_DIM}", meta.obs_dim),
            ));
        }
        Self::build(meta, device)
    }

    fn checkpoint_parts(&self) -> (&BcMeta, &ParamStore) {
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
                "params": self.params.num_elements(),
            }),
        }
    }

    fn config(&self) -> &BcConfig {
        &self.meta.config
    }

    fn into_runtime(self, inference: BcInference) -> Result<BcPolicy> {
        BcPolicy::new(self, inference)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::samples::testutil;

    fn cfg(steps: u64, seed: u64) -> BcConfig {
        BcConfig {
            hidden: vec![32, 32],
            batch_size: 8,
            train_steps: steps,
            seed,
            chunk_size: 2,
            n_obs_steps: 2,
            ..BcConfig::quick()
        }
    }

    fn train(c: &BcConfig, losses: &mut Vec<f32>) -> BcModel {
        let eps = testutil::episodes();
        train_bc(
            &TrainData {
                episodes: &eps,
                task: "t",
                obs_layout: &testutil::layout(),
                dataset_hash: "h",
                device: &Device::Cpu,
            },
            c,
            &mut |p| losses.push(p.mean_loss),
        )
        .unwrap()
    }

    #[test]
    fn training_is_seeded_learns_and_round_trips() {
        let (a, b, c) = (
            train(&cfg(5, 1), &mut Vec::new()),
            train(&cfg(5, 1), &mut Vec::new()),
            train(&cfg(5, 2), &mut Vec::new()),
        );
        assert_eq!(a.params.to_host().unwrap(), b.params.to_host().unwrap());
        assert_ne!(a.params.to_host().unwrap(), c.params.to_host().unwrap());
        let dir = tempfile::tempdir().unwrap();
        let w = dir.path().join("model.safetensors");
        a.save(&w).unwrap();
        let l = BcModel::load(&w, &Device::Cpu).unwrap();
        let o = obs_history(&testutil::episodes()[0].obs, 3, 2);
        assert_eq!(a.predict(&o).unwrap(), l.predict(&o).unwrap());
        assert!(a.predict(&o[..5]).is_err());
        let mut losses = Vec::new();
        let m = train(&cfg(300, 0), &mut losses);
        assert!(m.meta.final_loss < 0.2 * losses[0], "{losses:?}");
        let err = train_bc(
            &TrainData {
                episodes: &[],
                task: "t",
                obs_layout: &testutil::layout(),
                dataset_hash: "h",
                device: &Device::Cpu,
            },
            &cfg(5, 0),
            &mut |_| {},
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("at least one episode"), "{err}");
    }
}
