//! DDPM training of a noise network (epsilon prediction), deterministic from one seed.
//!
//! One step on a batch `x0` `(B, T, D)` (already normalised to `[-1, 1]`) and `cond`
//! `(B, C)`: draw `k ~ U{0..K-1}` per row and `eps ~ N(0, I)`, form
//! `x_k = sqrt(abar_k) x0 + sqrt(1 - abar_k) eps`, predict with the network in training
//! mode, take `loss = mean((eps_theta - eps)^2)`, backpropagate, clip (if configured),
//! step AdamW at the scheduled learning rate and update the EMA copy. All randomness
//! (timesteps, noise, dropout) comes from one ChaCha8 stream seeded by
//! [`TrainConfig::seed`] and initial weights from the same seed ([`ParamBuilder`] streams),
//! so two runs with the same seed, data order and thread count produce bit-identical losses
//! and weights.

use candle_core::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::common::ema::{Ema, EmaConfig};
use crate::common::error::{EngineError, Result};
use crate::common::optim::{OptimConfig, Optimizer};
use crate::common::params::{ParamBuilder, ParamStore};
use crate::common::random::{randn, uniform_timesteps};
use crate::common::train_loop::check_finite_loss;
use crate::diffusion::schedule::{DiffusionConfig, NoiseSchedule};
use crate::nets::{NetConfig, NetShape, NoiseModel, NoiseNet};

/// Stream id of the training RNG (distinct from every per-parameter init stream in practice).
const TRAIN_STREAM: u64 = 0x7261_696e_7374_7265;

/// Training hyperparameters of the diffusion engine.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Seed of weight initialisation and of every training draw. Default 0.
    pub seed: u64,
    /// Optimizer and learning-rate schedule.
    pub optim: OptimConfig,
    /// Keep an EMA copy of the weights for sampling. Default true.
    pub use_ema: bool,
    /// EMA hyperparameters.
    pub ema: EmaConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            optim: OptimConfig::default(),
            use_ema: true,
            ema: EmaConfig::default(),
        }
    }
}

impl TrainConfig {
    /// Checks the nested configs.
    pub fn validate(&self) -> Result<()> {
        self.optim.validate()?;
        self.ema.validate()
    }
}

/// What one training step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainStepStats {
    /// 0-based index of this step.
    pub step: u64,
    /// Mean squared epsilon error of the batch.
    pub loss: f32,
    /// Learning rate used.
    pub lr: f64,
    /// Global gradient norm before clipping.
    pub grad_norm: f64,
    /// EMA decay used (None without EMA).
    pub ema_decay: Option<f64>,
}

/// A noise network with its parameters, optimizer, EMA copy and training RNG.
pub struct DiffusionTrainer<N> {
    schedule: NoiseSchedule,
    params: ParamStore,
    net: N,
    ema: Option<(Ema, N)>,
    optim: Optimizer,
    rng: ChaCha8Rng,
}

impl<N: NoiseModel> DiffusionTrainer<N> {
    /// Builds the network twice through `build` (once over fresh parameters initialised from
    /// `train.seed`, once over the EMA copy) and an optimizer scheduled over `total_steps`.
    pub fn new<B>(
        build: B,
        diffusion: &DiffusionConfig,
        train: &TrainConfig,
        total_steps: u64,
        device: &Device,
    ) -> Result<Self>
    where
        B: Fn(&mut ParamBuilder) -> Result<N>,
    {
        train.validate()?;
        let schedule = NoiseSchedule::from_config(diffusion)?;
        let mut params = ParamStore::new(device);
        let net = build(&mut params.builder(train.seed))?;
        let ema = if train.use_ema {
            let ema = Ema::new(train.ema.clone(), &params)?;
            let mut averaged = ema.averaged().clone();
            let before = averaged.len();
            let ema_net = build(&mut averaged.builder(train.seed))?;
            if averaged.len() != before {
                return Err(EngineError::invalid(
                    "network builder",
                    "created new parameters on the second build",
                    "a builder that creates the same parameter names every time",
                ));
            }
            Some((ema, ema_net))
        } else {
            None
        };
        let optim = Optimizer::new(&train.optim, &params, total_steps)?;
        let mut rng = ChaCha8Rng::seed_from_u64(train.seed);
        rng.set_stream(TRAIN_STREAM);
        Ok(Self {
            schedule,
            params,
            net,
            ema,
            optim,
            rng,
        })
    }

    /// The epsilon-MSE of `net` on `x0` noised at `timesteps` with `eps`, in evaluation mode
    /// (no dropout, no gradient needed): a validation loss with caller-chosen draws.
    pub fn eval_loss(
        &self,
        net: &N,
        x0: &Tensor,
        cond: &Tensor,
        timesteps: &[usize],
        eps: &Tensor,
    ) -> Result<f32> {
        let xk = self.schedule.add_noise(x0, eps, timesteps)?;
        let ts = timestep_tensor(timesteps, x0.device())?;
        let pred = net.forward(&xk, &ts, cond)?;
        Ok((pred - eps)?.sqr()?.mean_all()?.to_scalar::<f32>()?)
    }

    /// One training step (see the module docs).
    pub fn train_step(&mut self, x0: &Tensor, cond: &Tensor) -> Result<TrainStepStats> {
        let b = x0.dims().first().copied().unwrap_or(0);
        if b == 0 {
            return Err(EngineError::shape(
                "training batch x0",
                "(B >= 1, T, D)",
                x0.dims(),
            ));
        }
        let step = self.optim.step_count();
        let timesteps = uniform_timesteps(&mut self.rng, b, self.schedule.num_train_timesteps())?;
        let eps = randn(&mut self.rng, x0.dims(), x0.device())?;
        let xk = self.schedule.add_noise(x0, &eps, &timesteps)?;
        let ts = timestep_tensor(&timesteps, x0.device())?;
        let pred = self.net.forward_train(&xk, &ts, cond, &mut self.rng)?;
        let loss = (pred - &eps)?.sqr()?.mean_all()?;
        let loss_value = loss.to_scalar::<f32>()?;
        check_finite_loss("training loss", step, loss_value)?;
        let stats = self.optim.backward_step(&loss)?;
        let ema_decay = match &mut self.ema {
            Some((ema, _)) => Some(ema.update(&self.params)?),
            None => None,
        };
        Ok(TrainStepStats {
            step,
            loss: loss_value,
            lr: stats.lr,
            grad_norm: stats.grad_norm,
            ema_decay,
        })
    }

    /// The noise schedule.
    pub fn schedule(&self) -> &NoiseSchedule {
        &self.schedule
    }

    /// The trained (raw) parameters.
    pub fn params(&self) -> &ParamStore {
        &self.params
    }

    /// The network over the raw parameters.
    pub fn net(&self) -> &N {
        &self.net
    }

    /// The EMA parameters, if EMA is on.
    pub fn ema_params(&self) -> Option<&ParamStore> {
        self.ema.as_ref().map(|(e, _)| e.averaged())
    }

    /// The network to sample with: over the EMA parameters if EMA is on, else the raw ones.
    pub fn eval_net(&self) -> &N {
        self.ema.as_ref().map(|(_, n)| n).unwrap_or(&self.net)
    }

    /// The parameters of [`eval_net`](Self::eval_net) (what a checkpoint should store).
    pub fn eval_params(&self) -> &ParamStore {
        self.ema_params().unwrap_or(&self.params)
    }

    /// Steps taken so far.
    pub fn step_count(&self) -> u64 {
        self.optim.step_count()
    }
}

impl DiffusionTrainer<NoiseNet> {
    /// A trainer for the network a [`NetConfig`] describes.
    pub fn for_net(
        net: &NetConfig,
        shape: &NetShape,
        diffusion: &DiffusionConfig,
        train: &TrainConfig,
        total_steps: u64,
        device: &Device,
    ) -> Result<Self> {
        Self::new(
            |pb| NoiseNet::new(net, shape, pb),
            diffusion,
            train,
            total_steps,
            device,
        )
    }
}

/// `(B,)` f32 timesteps tensor.
fn timestep_tensor(timesteps: &[usize], device: &Device) -> Result<Tensor> {
    let v: Vec<f32> = timesteps.iter().map(|&t| t as f32).collect();
    Ok(Tensor::from_vec(v, timesteps.len(), device)?)
}
