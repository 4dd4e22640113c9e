//! DDPM training: bit-exact determinism from the seed, and learning a small conditional
//! dataset well enough that DDIM samples hit the conditional targets.

use candle_core::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use segbench_policies::common::{randn, HostParam, LrScheduleKind, OptimConfig};
use segbench_policies::diffusion::{Ddim, DiffusionConfig, DiffusionTrainer, TrainConfig};
use segbench_policies::nets::{MlpConfig, NetConfig, NetShape, NoiseModel, TransformerConfig};

const T: usize = 4;
const D: usize = 2;
const C: usize = 2;

fn shape() -> NetShape {
    NetShape {
        horizon: T,
        action_dim: D,
        cond_dim: C,
        cond_tokens: 1,
    }
}

/// The deterministic target trajectory for condition `c` (inside [-1, 1]).
fn target(c: [f32; C]) -> Vec<f32> {
    (0..T)
        .flat_map(|t| {
            let s = (t + 1) as f32 / T as f32;
            [0.8 * c[0] * s, 0.6 * c[1] * (1.0 - s) + 0.2 * c[0]]
        })
        .collect()
}

/// A batch of `b` (x0, cond) pairs drawn from `rng`.
fn batch(rng: &mut ChaCha8Rng, b: usize) -> (Tensor, Tensor) {
    let mut xs = Vec::with_capacity(b * T * D);
    let mut cs = Vec::with_capacity(b * C);
    for _ in 0..b {
        let c = [
            rng.random_range(-1.0f32..1.0),
            rng.random_range(-1.0f32..1.0),
        ];
        xs.extend(target(c));
        cs.extend(c);
    }
    (
        Tensor::from_vec(xs, (b, T, D), &Device::Cpu).unwrap(),
        Tensor::from_vec(cs, (b, C), &Device::Cpu).unwrap(),
    )
}

fn train_config(seed: u64, lr: f64) -> TrainConfig {
    TrainConfig {
        seed,
        optim: OptimConfig {
            lr,
            lr_warmup_steps: 20,
            lr_schedule: LrScheduleKind::Cosine,
            max_grad_norm: Some(1.0),
            ..OptimConfig::default()
        },
        ..TrainConfig::default()
    }
}

fn run(net: &NetConfig, seed: u64, steps: usize) -> (Vec<u32>, Vec<HostParam>) {
    let diffusion = DiffusionConfig::default();
    let mut tr = DiffusionTrainer::for_net(
        net,
        &shape(),
        &diffusion,
        &train_config(seed, 1e-3),
        steps as u64,
        &Device::Cpu,
    )
    .unwrap();
    let mut data = ChaCha8Rng::seed_from_u64(1234);
    let mut losses = Vec::new();
    for _ in 0..steps {
        let (x, c) = batch(&mut data, 16);
        losses.push(tr.train_step(&x, &c).unwrap().loss.to_bits());
    }
    let mut weights = tr.params().to_host().unwrap();
    weights.extend(tr.ema_params().unwrap().to_host().unwrap());
    (losses, weights)
}

#[test]
fn same_seed_same_bits() {
    let dropout = TransformerConfig {
        p_drop_attn: 0.1,
        p_drop_emb: 0.1,
        ..TransformerConfig::quick()
    };
    for net in [
        NetConfig::Mlp(MlpConfig {
            hidden: vec![32, 32],
            ..MlpConfig::default()
        }),
        NetConfig::Transformer(dropout),
    ] {
        let a = run(&net, 7, 6);
        let b = run(&net, 7, 6);
        assert_eq!(a.0, b.0, "{}: losses differ", net.kind());
        assert_eq!(a.1, b.1, "{}: weights differ", net.kind());
        let c = run(&net, 8, 6);
        assert_ne!(a.0, c.0, "{}: seed has no effect", net.kind());
    }
}

#[test]
fn mlp_learns_a_conditional_dataset() {
    let net = NetConfig::Mlp(MlpConfig {
        hidden: vec![128, 128],
        time_emb_dim: 32,
        ..MlpConfig::default()
    });
    let diffusion = DiffusionConfig::default();
    let steps = 400;
    let mut tr = DiffusionTrainer::for_net(
        &net,
        &shape(),
        &diffusion,
        &train_config(0, 2e-3),
        steps,
        &Device::Cpu,
    )
    .unwrap();
    let mut data = ChaCha8Rng::seed_from_u64(99);
    let mut losses = Vec::new();
    for _ in 0..steps {
        let (x, c) = batch(&mut data, 64);
        losses.push(f64::from(tr.train_step(&x, &c).unwrap().loss));
    }
    let first = losses[..20].iter().sum::<f64>() / 20.0;
    let last = losses[losses.len() - 50..].iter().sum::<f64>() / 50.0;
    println!("loss: first 20 steps {first:.4}, last 50 steps {last:.4}");
    assert!(last < 0.35 * first, "loss {first} -> {last}");

    // DDIM samples from the EMA network land on the conditional targets.
    let ddim = Ddim::new(&diffusion).unwrap();
    let (x_true, cond) = batch(&mut data, 32);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let noise = randn(&mut rng, &[32, T, D], &Device::Cpu).unwrap();
    let net = tr.eval_net();
    let x = ddim
        .sample(&noise, 10, |x, t| net.forward(x, t, &cond))
        .unwrap();
    let rmse = f64::from(
        (x - &x_true)
            .unwrap()
            .sqr()
            .unwrap()
            .mean_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap(),
    )
    .sqrt();
    let spread = f64::from(
        x_true
            .sqr()
            .unwrap()
            .mean_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap(),
    )
    .sqrt();
    println!("conditional sample RMSE {rmse:.4} (target RMS {spread:.4})");
    assert!(
        rmse < 0.3 * spread,
        "sample RMSE {rmse} vs target RMS {spread}"
    );
}
