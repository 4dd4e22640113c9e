//! Engine micro-benchmark and profiling target (not a test): one workload of one registry
//! network in a tight loop, with no environments or policy bookkeeping around it, so that
//! `perf record` sees only the engine.
//!
//! `cargo run --release -p segbench-policies --example engine_bench -- NET WHAT [BATCH] [REPS] [--default-purge]`
//!
//! - NET: `segdiff-quick`, `segdiff-paper`, `dp-quick`, `dp-paper`, `act-quick`, `act-paper`,
//!   `coa-quick`, `coa-paper` (the registry profiles' networks, shaped for reach_target: 11
//!   observation values, 10-value encoded actions; CoA with a chain of 40 actions);
//! - WHAT: `train` (one optimisation step at BATCH, default the profile's batch size:
//!   DDPM epsilon MSE + AdamW (+ EMA) for SegDiff / DP, L1 + KL + AdamW for ACT, CoA's
//!   teacher-forced action + latent L1 + AdamW), `forward` (one evaluation forward pass at
//!   BATCH, default 1; CoA: encoder + one full-length teacher-forced decode), or `dte` / `sample`
//!   (SegDiff's control step: invert BATCH buffers with IS 10, then sample 2 x BATCH rows
//!   with the profile's SS; `sample`: DP's, BATCH rows with SS).
//!
//! The full per-policy picture (real observations, every variant, batch 1 and 25, the
//! PyTorch reference) is `segbench bench policies`; this example only isolates the engine.
//! It prints the median wall-clock and thread-CPU time over REPS (default 10) runs after two
//! warm-up runs. mimalloc is the allocator, with purging off (`mi_option_purge_delay = -1`)
//! unless `--default-purge` (the default re-faults freed pages, ~1.5x slower here).

use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use segbench_core::ObsLayout;
use segbench_policies::act::{kl_divergence, ActConfig, ActNet, ActTokens};
use segbench_policies::api::RegistryConfig;
use segbench_policies::coa::net::{CoaNet, CoaTokens};
use segbench_policies::coa::CoaConfig;
use segbench_policies::codec::ENC_DIM;
use segbench_policies::common::optim::Optimizer;
use segbench_policies::common::{randn, ParamStore};
use segbench_policies::diffusion::{concat_batches, Ddim, DiffusionTrainer};
use segbench_policies::dp::DpConfig;
use segbench_policies::nets::layers::Ctx;
use segbench_policies::nets::{NetShape, NoiseModel};
use segbench_policies::segdiff::SegDiffConfig;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// `mi_option_purge_delay` in mimalloc v3's `mi_option_e` (libmimalloc-sys names no constant).
const MI_OPTION_PURGE_DELAY: i32 = 15;
/// reach_target's observation layout.
const OBS: &[(&str, usize)] = &[
    ("eef_pos", 3),
    ("eef_quat", 4),
    ("gripper", 1),
    ("target_pos", 3),
];

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// This thread's CPU time in seconds.
fn thread_cpu() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// Median (wall ms, CPU ms) of `reps` runs after two warm-up runs.
fn time<F: FnMut() -> segbench_policies::Result<()>>(
    reps: usize,
    mut f: F,
) -> segbench_policies::Result<(f64, f64)> {
    for _ in 0..2 {
        f()?;
    }
    let (mut wall, mut cpu) = (Vec::new(), Vec::new());
    for _ in 0..reps {
        let (t0, c0) = (Instant::now(), thread_cpu());
        f()?;
        cpu.push(thread_cpu() - c0);
        wall.push(t0.elapsed().as_secs_f64());
    }
    Ok((median(wall) * 1e3, median(cpu) * 1e3))
}

fn usage() -> ! {
    eprintln!(
        "usage: engine_bench NET WHAT [BATCH] [REPS] [--default-purge]\n  NET: segdiff-quick | segdiff-paper | dp-quick | dp-paper | act-quick | act-paper | coa-quick | coa-paper\n  WHAT: train | forward | dte (SegDiff) | sample (DP)"
    );
    std::process::exit(2)
}

fn main() -> segbench_policies::Result<()> {
    segbench_policies::set_compute_threads(1)?;
    let args: Vec<String> = std::env::args().skip(1).collect();
    if !args.iter().any(|a| a == "--default-purge") {
        // SAFETY: setting a mimalloc option is thread-safe and takes effect immediately.
        unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1) };
    }
    let pos: Vec<&String> = args.iter().filter(|a| !a.starts_with("--")).collect();
    let (Some(net), Some(what)) = (pos.first(), pos.get(1)) else {
        usage()
    };
    let (policy, size) = net.split_once('-').unwrap_or_else(|| usage());
    let batch: Option<usize> = pos.get(2).and_then(|s| s.parse().ok());
    let reps: usize = pos.get(3).and_then(|s| s.parse().ok()).unwrap_or(10);
    let dev = Device::Cpu;
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let layout = ObsLayout::from_sizes(OBS);
    let obs_dim = layout.dim();
    let (wall, cpu, params) = if policy == "coa" {
        let c = CoaConfig::named_profile(size)?;
        let tokens = CoaTokens {
            obs_dim,
            obs_tokens: segbench_policies::nets::tokens::field_tokens(&layout, obs_dim)?,
            chain_len: 40,
        };
        let mut store = ParamStore::new(&dev);
        let net = CoaNet::new(&c.net, &tokens, &mut store.builder(0))?;
        let b = batch.unwrap_or(if *what == "train" { c.batch_size } else { 1 });
        let (n, h) = (tokens.chain_len, c.net.mtp_heads);
        let obs = randn(&mut rng, &[b, obs_dim], &dev)?;
        let prop = randn(&mut rng, &[b, ENC_DIM], &dev)?;
        let seq = randn(&mut rng, &[b, n, ENC_DIM], &dev)?;
        let tgt = randn(&mut rng, &[b, n, h, ENC_DIM], &dev)?;
        let (w, cp) = match what.as_str() {
            "forward" => time(reps, || {
                let mem = net.encode(&obs, &prop, &mut Ctx::Eval)?;
                net.teacher_forced(&mem, &seq, &mut Ctx::Eval).map(|_| ())
            })?,
            "train" => {
                let mut opt = Optimizer::new(&c.optim, &store, 1000)?;
                let mut train_rng = ChaCha8Rng::seed_from_u64(1);
                time(reps, || {
                    let mem = net.encode(&obs, &prop, &mut Ctx::Train(&mut train_rng))?;
                    let x = net.teacher_forced(&mem, &seq, &mut Ctx::Train(&mut train_rng))?;
                    let l_act = (net.to_action(&x)? - &tgt)?.abs()?.mean_all()?;
                    let l_lat = (&x - net.embed(&tgt)?)?.abs()?.mean_all()?;
                    let loss = (&l_act + (l_lat * c.latent_weight)?)?;
                    loss.to_scalar::<f32>()?;
                    opt.backward_step(&loss).map(|_| ())
                })?
            }
            _ => usage(),
        };
        (w, cp, store.num_elements())
    } else if policy == "act" {
        let c = ActConfig::named_profile(size)?;
        let tokens = ActTokens::from_layout(&layout, obs_dim, c.chunk_size)?;
        let mut store = ParamStore::new(&dev);
        let net = ActNet::new(&c.net, &tokens, &mut store.builder(0))?;
        let b = batch.unwrap_or(if *what == "train" { c.batch_size } else { 1 });
        let obs = randn(&mut rng, &[b, obs_dim], &dev)?;
        let (w, cp) = match what.as_str() {
            "forward" => {
                let z = Tensor::zeros((b, c.net.latent_dim), DType::F32, &dev)?;
                time(reps, || net.decode(&obs, &z, &mut Ctx::Eval).map(|_| ()))?
            }
            "train" => {
                let prop = randn(&mut rng, &[b, tokens.proprio_dim()], &dev)?;
                let act = randn(&mut rng, &[b, c.chunk_size, ENC_DIM], &dev)?;
                let mut opt = Optimizer::new(&c.optim, &store, 1000)?;
                let mut train_rng = ChaCha8Rng::seed_from_u64(1);
                time(reps, || {
                    let (mu, logvar) = net.encode(&prop, &act, &mut Ctx::Train(&mut train_rng))?;
                    let eps = randn(&mut train_rng, &[b, c.net.latent_dim], &dev)?;
                    let z = (&mu + (logvar.clone() * 0.5)?.exp()?.mul(&eps)?)?;
                    let pred = net.decode(&obs, &z, &mut Ctx::Train(&mut train_rng))?;
                    let l1 = (pred - &act)?.abs()?.mean_all()?;
                    let loss = (&l1 + (kl_divergence(&mu, &logvar)? * c.kl_weight)?)?;
                    loss.to_scalar::<f32>()?;
                    opt.backward_step(&loss).map(|_| ())
                })?
            }
            _ => usage(),
        };
        (w, cp, store.num_elements())
    } else {
        let (net_cfg, horizon, diffusion, train, bs, ss) = match policy {
            "segdiff" => {
                let c = SegDiffConfig::named_profile(size)?;
                let ss = c.inference.sampling_steps;
                (c.net, c.interp_len, c.diffusion, c.train, c.batch_size, ss)
            }
            "dp" => {
                let c = DpConfig::named_profile(size)?;
                let ss = c.inference.sampling_steps;
                (c.net, c.horizon, c.diffusion, c.train, c.batch_size, ss)
            }
            _ => usage(),
        };
        let shape = NetShape {
            horizon,
            action_dim: ENC_DIM,
            cond_dim: obs_dim,
            cond_tokens: 1,
        };
        let mut tr = DiffusionTrainer::for_net(&net_cfg, &shape, &diffusion, &train, 1000, &dev)?;
        let ddim = Ddim::new(&diffusion)?;
        let b = batch.unwrap_or(if *what == "train" { bs } else { 1 });
        let x = randn(&mut rng, &[b, horizon, ENC_DIM], &dev)?.clamp(-1f32, 1f32)?;
        let c = randn(&mut rng, &[b, obs_dim], &dev)?;
        let (w, cp) = match what.as_str() {
            "train" => time(reps, || tr.train_step(&x, &c).map(|_| ()))?,
            "forward" => {
                let t = Tensor::full(10f32, b, &dev)?;
                let net = tr.eval_net();
                time(reps, || net.forward(&x, &t, &c).map(|_| ()))?
            }
            "dte" => {
                let net = tr.eval_net();
                let c2 = concat_batches(&[&c, &c])?;
                time(reps, || {
                    let prior = ddim.invert(&x, 10, |x, t| net.forward(x, t, &c))?;
                    let noise = randn(&mut rng, &[b, horizon, ENC_DIM], &dev)?;
                    let both = concat_batches(&[&noise, &prior])?;
                    ddim.sample(&both, ss, |x, t| net.forward(x, t, &c2))
                        .map(|_| ())
                })?
            }
            "sample" => {
                let net = tr.eval_net();
                time(reps, || {
                    let noise = randn(&mut rng, &[b, horizon, ENC_DIM], &dev)?;
                    ddim.sample(&noise, ss, |x, t| net.forward(x, t, &c))
                        .map(|_| ())
                })?
            }
            _ => usage(),
        };
        (w, cp, tr.params().num_elements())
    };
    println!(
        "{net} {what} batch {}: {:.2}M params, median {wall:.2} ms wall, {cpu:.2} ms CPU ({reps} reps)",
        batch.map_or("default".to_string(), |b| b.to_string()),
        params as f64 / 1e6
    );
    Ok(())
}
