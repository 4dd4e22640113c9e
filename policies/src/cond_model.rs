//! A trained conditional diffusion model over action trajectories, shared by SegDiff and DP.
//!
//! It bundles what inference needs: the noise network with its (EMA) weights, the DDIM
//! sampler/inverter, and the min-max normalizers of observations and encoded actions. The
//! training loop here is the DDPM objective (paper Eq. L_DP / L_SegDiff: `||eps -
//! eps_theta(a^k, k, o)||^2`) over a [`SampleSet`], shuffled per epoch from the seed, so
//! training is bit-identical for a given config, data and thread count.

use candle_core::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use segbench_core::ObsLayout;

use crate::api::capped_batch;
use crate::common::error::{EngineError, Result};
use crate::common::normalizer::MinMaxNormalizer;
use crate::common::params::ParamStore;
use crate::common::train_loop::{LossWindow, ShuffledOrder};
use crate::diffusion::ddim::Ddim;
use crate::diffusion::schedule::DiffusionConfig;
use crate::diffusion::train::{DiffusionTrainer, TrainConfig};
use crate::nets::{NetConfig, NetShape, NoiseModel, NoiseNet};
use crate::samples::SampleSet;

/// Stream id of the data-order RNG (distinct from the engine's training stream).
const DATA_STREAM: u64 = 0x6461_7461;

/// Everything needed to rebuild a [`CondModel`] (stored in checkpoint sidecars).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CondModelSpec {
    /// Network hyperparameters.
    pub net: NetConfig,
    /// Data shape.
    pub shape: NetShape,
    /// Noise schedule.
    pub diffusion: DiffusionConfig,
    /// Observation normalizer (per observation dimension).
    pub obs_norm: MinMaxNormalizer,
    /// Encoded-action normalizer (per encoded action dimension).
    pub act_norm: MinMaxNormalizer,
    /// Observation values per frame.
    pub obs_dim: usize,
    /// Seed the weights were initialised from (parameter naming only matters on load).
    pub seed: u64,
}

impl CondModelSpec {
    /// What the PyTorch reference (`scripts/torch_reference.py`) needs to rebuild this
    /// diffusion model and its training: network, data shape, noise schedule, optimiser and
    /// EMA. SegDiff and DP share it (they share the conditional model).
    pub fn torch_spec(&self, train: &TrainConfig) -> Result<serde_json::Value> {
        let j = |v: serde_json::Result<serde_json::Value>| {
            v.map_err(|e| EngineError::invalid("torch spec", e, "serialisable config"))
        };
        Ok(serde_json::json!({
            "net": j(serde_json::to_value(&self.net))?,
            "shape": j(serde_json::to_value(&self.shape))?,
            "diffusion": j(serde_json::to_value(&self.diffusion))?,
            "optim": j(serde_json::to_value(&train.optim))?,
            "use_ema": train.use_ema,
            "ema": j(serde_json::to_value(&train.ema))?,
        }))
    }
}

pub use crate::api::TrainProgress;
pub use crate::common::normalizer::{fit_normalizer, NormConfig};

/// A trained conditional diffusion model.
pub struct CondModel {
    /// How it was built.
    pub spec: CondModelSpec,
    /// The weights used for inference (EMA when enabled).
    pub params: ParamStore,
    net: NoiseNet,
    ddim: Ddim,
    device: Device,
}

impl std::fmt::Debug for CondModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CondModel")
            .field("spec", &self.spec)
            .finish_non_exhaustive()
    }
}

impl CondModel {
    /// Builds an untrained model with the spec's architecture (weights from `spec.seed`);
    /// call [`crate::common::checkpoint::load_checkpoint`] on `params` to fill it.
    pub fn build(spec: CondModelSpec, device: &Device) -> Result<Self> {
        // A spec read from a sidecar: the normalisers must match the widths they serve.
        spec.shape.validate()?;
        spec.obs_norm
            .validate_dim("sidecar `obs_norm`", spec.obs_dim)?;
        spec.act_norm
            .validate_dim("sidecar `act_norm`", spec.shape.action_dim)?;
        let mut params = ParamStore::new(device);
        let net = NoiseNet::new(&spec.net, &spec.shape, &mut params.builder(spec.seed))?;
        let ddim = Ddim::new(&spec.diffusion)?;
        Ok(CondModel {
            spec,
            params,
            net,
            ddim,
            device: device.clone(),
        })
    }

    /// The device tensors live on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The DDIM sampler / inverter.
    pub fn ddim(&self) -> &Ddim {
        &self.ddim
    }

    /// Normalises flat observation-history rows (`n * cond_dim`) into a `(n, C)` tensor.
    pub fn cond_tensor(&self, rows: &[f32]) -> Result<Tensor> {
        let c = self.spec.shape.cond_dim;
        if c == 0 || !rows.len().is_multiple_of(c) {
            return Err(EngineError::shape(
                "condition rows",
                format!("multiple of {c}"),
                rows.len(),
            ));
        }
        let mut v = rows.to_vec();
        self.spec.obs_norm.normalize_slice(&mut v)?;
        Ok(Tensor::from_vec(v, (rows.len() / c, c), &self.device)?)
    }

    /// Noise prediction closure input: `(x, ts)` under condition `cond`.
    fn eps(&self, x: &Tensor, ts: &Tensor, cond: &Tensor) -> Result<Tensor> {
        self.net.forward(x, ts, cond)
    }

    /// DDIM sampling from `x_init` `(B, T, D)` under `cond` `(B, C)` with `steps` steps.
    pub fn sample(&self, x_init: &Tensor, cond: &Tensor, steps: usize) -> Result<Tensor> {
        self.ddim
            .sample(x_init, steps, |x, ts| self.eps(x, ts, cond))
    }

    /// DDIM inversion of clean normalised trajectories `x0` under `cond` with `steps` steps.
    pub fn invert(&self, x0: &Tensor, cond: &Tensor, steps: usize) -> Result<Tensor> {
        self.ddim.invert(x0, steps, |x, ts| self.eps(x, ts, cond))
    }

    /// Trains on `samples` for `steps` steps of `batch_size` and returns the EMA model.
    #[allow(clippy::too_many_arguments)]
    pub fn train(
        samples: &SampleSet,
        net: &NetConfig,
        diffusion: &DiffusionConfig,
        train: &TrainConfig,
        norm: &NormConfig,
        layout: &ObsLayout,
        batch_size: usize,
        steps: u64,
        device: &Device,
        progress: &mut dyn FnMut(TrainProgress),
    ) -> Result<CondModel> {
        if samples.n == 0 || samples.cond_dim == 0 {
            return Err(EngineError::invalid(
                "training samples",
                samples.n,
                "at least one sample with a non-empty observation",
            ));
        }
        let n_obs = samples.cond_dim;
        // cond rows are `n_obs_steps` frames of `obs_dim` values: fit per observation dim.
        let obs_dim = samples.cond_dim / samples.cond_tokens().max(1);
        let obs_norm = norm.fit_obs(&samples.cond, obs_dim, layout)?;
        let act_norm = norm.fit_actions(&samples.target, samples.point_dim())?;
        let mut cond = samples.cond.clone();
        obs_norm.normalize_slice(&mut cond)?;
        let mut target = samples.target.clone();
        act_norm.normalize_slice(&mut target)?;
        let shape = NetShape {
            horizon: samples.horizon,
            action_dim: samples.point_dim(),
            cond_dim: n_obs,
            cond_tokens: samples.cond_tokens().max(1),
        };
        let mut trainer = DiffusionTrainer::for_net(net, &shape, diffusion, train, steps, device)?;
        let mut rng = ChaCha8Rng::seed_from_u64(train.seed);
        rng.set_stream(DATA_STREAM);
        let mut order = ShuffledOrder::new(samples.n);
        let bs = capped_batch(batch_size, samples.n);
        let tdim = samples.target_dim();
        let mut window = LossWindow::<1>::new(steps);
        for step in 0..steps {
            let [xb, cb] = order.gather(&mut rng, bs, [(&target, tdim), (&cond, n_obs)]);
            let x0 = Tensor::from_vec(xb, (bs, samples.horizon, samples.point_dim()), device)?;
            let c = Tensor::from_vec(cb, (bs, n_obs), device)?;
            let s = trainer.train_step(&x0, &c)?;
            window.push(step, [s.loss], progress);
        }
        let spec = CondModelSpec {
            net: net.clone(),
            shape,
            diffusion: diffusion.clone(),
            obs_norm,
            act_norm,
            obs_dim,
            seed: train.seed,
        };
        let model = CondModel::build(spec, device)?;
        model.params.copy_values_from(trainer.eval_params())?;
        Ok(model)
    }
}

impl SampleSet {
    /// Number of observation frames per condition row (set by the sample builder).
    pub fn cond_tokens(&self) -> usize {
        self.n_obs_steps
    }
}
