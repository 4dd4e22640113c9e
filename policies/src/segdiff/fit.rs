//! SegDiff's sampling fit ([`crate::fit`]): trajectories sampled from fresh noise under a
//! demonstration frame's observation history, against the STM target of that frame (paper
//! Eq. (STM samples): the demonstrated sub-trajectory to the next keypose, resampled to L).
//!
//! This is the RAND branch's prediction (DDIM sampling with SS steps from N(0, I), no
//! buffer), so it isolates the model's fit from the buffer update and from DTE. Errors are
//! in physical units after un-normalising and decoding: the keypose (the last of the L
//! points, the paper's `a_{k_m}`) and the first point (what RAND executes) in millimetres
//! and degrees, the trajectory's mean point distance, the keypose's gripper command, the
//! RMSE in normalised units (the unit of the reconstruction statistics behind delta) and,
//! for the time-aware update, the predicted remaining duration's error and signed bias in
//! control steps. The
//! position and angle errors do not depend on L's resampling (every L puts its last point
//! on the keypose), so rows of an L study compare directly.

use std::path::Path;

use candle_core::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use segbench_core::rotation::quat_geodesic_distance;
use segbench_core::Action;

use crate::api::RegisteredModel;
use crate::codec::{decode_all, ENC_DIM};
use crate::common::error::{EngineError, Result};
use crate::common::random::randn;
use crate::fit::{strided, FitMetric, FitReport, FitRequest, FIT_FORMAT};
use crate::samples::{SampleSet, TrainEpisode};
use crate::segdiff::model::{training_samples, SegDiffModel, POLICY_NAME};
use crate::segdiff::time_aware::{duration_estimate, split_time_to_go, BufferUpdate};

/// The registry's fit entry: loads the checkpoint and measures it on `episodes`.
pub fn fit_entry(
    weights: &Path,
    device: &Device,
    episodes: &[TrainEpisode],
    req: &FitRequest,
) -> Result<FitReport> {
    let model = SegDiffModel::load(weights, device)?;
    measure_fit(&model, episodes, req)
}

/// Per-sample errors of one batch, in the report's metric order.
#[derive(Debug, Default)]
struct Errors {
    keypose_pos_mm: Vec<f64>,
    keypose_rot_deg: Vec<f64>,
    keypose_gripper: Vec<f64>,
    first_pos_mm: Vec<f64>,
    traj_pos_mm: Vec<f64>,
    rmse: Vec<f64>,
    duration_steps: Vec<f64>,
    duration_bias_steps: Vec<f64>,
}

fn dist_mm(a: &Action, b: &Action) -> f64 {
    let (p, q) = (a.pos(), b.pos());
    let d2: f32 = (0..3).map(|k| (p[k] - q[k]) * (p[k] - q[k])).sum();
    f64::from(d2.sqrt()) * 1000.0
}

/// Splits one sample's `L x point_dim` values into decoded poses and, with the time-aware
/// update, its time-to-go channel.
fn decode_sample(values: &[f32], update: BufferUpdate) -> Result<(Vec<Action>, Option<Vec<f32>>)> {
    let (pose, tau) = match update {
        BufferUpdate::Literal => (values.to_vec(), None),
        BufferUpdate::TimeAware => {
            let (p, t) = split_time_to_go(values);
            (p, Some(t))
        }
    };
    debug_assert_eq!(pose.len() % ENC_DIM, 0);
    let actions = decode_all(&pose)
        .map_err(|e| EngineError::invalid("sampled trajectory", e, "decodable poses"))?;
    Ok((actions, tau))
}

/// Measures `model`'s sampling fit on the STM samples `episodes` give under its config.
pub fn measure_fit(
    model: &SegDiffModel,
    episodes: &[TrainEpisode],
    req: &FitRequest,
) -> Result<FitReport> {
    let cfg = &model.meta.config;
    let k = cfg.diffusion.num_train_timesteps;
    let ss = req.sampling_steps.unwrap_or(cfg.inference.sampling_steps);
    if ss == 0 || ss > k {
        return Err(EngineError::invalid(
            "sampling_steps",
            ss,
            format!("1 ..= {k} (the number of training diffusion steps K)"),
        ));
    }
    if req.batch_size == 0 {
        return Err(EngineError::invalid("batch_size", 0, "1 or more"));
    }
    let samples = training_samples(cfg, episodes, &model.meta.obs_layout)?;
    let idx = strided(samples.n, req.max_samples);
    let mut rng = ChaCha8Rng::seed_from_u64(req.seed);
    let mut errs = Errors::default();
    for chunk in idx.chunks(req.batch_size) {
        measure_chunk(model, &samples, chunk, ss, &mut rng, &mut errs)?;
    }
    let time_aware = cfg.buffer_update == BufferUpdate::TimeAware;
    let mut metrics = vec![
        FitMetric::of(
            "keypose_pos_mm",
            "keypose (last point) position error, mm",
            &errs.keypose_pos_mm,
        ),
        FitMetric::of(
            "keypose_rot_deg",
            "keypose orientation error (geodesic), degrees",
            &errs.keypose_rot_deg,
        ),
        FitMetric::of(
            "keypose_gripper",
            "keypose gripper command error, |g - g*| (0-1)",
            &errs.keypose_gripper,
        ),
        FitMetric::of(
            "first_pos_mm",
            "first point (the executed action) position error, mm",
            &errs.first_pos_mm,
        ),
        FitMetric::of(
            "traj_pos_mm",
            "mean position error over the L points, mm",
            &errs.traj_pos_mm,
        ),
        FitMetric::of(
            "rmse",
            "RMSE to the target in normalised units (the reconstruction statistics' unit)",
            &errs.rmse,
        ),
    ];
    if time_aware {
        metrics.push(FitMetric::of(
            "duration_steps",
            "remaining-duration error |T_hat - T|, control steps (time-aware update)",
            &errs.duration_steps,
        ));
        // Signed: the time-aware update cuts the curve at n_exec (L - 1) / T_hat, so a
        // model that predicts too little time left (negative) executes faster than the demos.
        metrics.push(FitMetric::of(
            "duration_bias_steps",
            "remaining-duration bias T_hat - T, control steps (negative: predicts less time \
             left than the demo took, so the update runs ahead)",
            &errs.duration_bias_steps,
        ));
    }
    Ok(FitReport {
        format: FIT_FORMAT.into(),
        policy: POLICY_NAME.into(),
        samples_total: samples.n,
        samples: idx.len(),
        sampling_steps: ss,
        seed: req.seed,
        metrics,
    })
}

/// Samples the `chunk` rows of `samples` from noise drawn in row order and appends their
/// errors; the noise of a row depends only on its position in the measured order, so the
/// batch size changes the report only by float rounding.
fn measure_chunk(
    model: &SegDiffModel,
    samples: &SampleSet,
    chunk: &[usize],
    ss: usize,
    rng: &mut ChaCha8Rng,
    errs: &mut Errors,
) -> Result<()> {
    let cond_model = &model.model;
    let (l, pdim) = (samples.horizon, samples.point_dim());
    let (tdim, cdim) = (samples.target_dim(), samples.cond_dim);
    let b = chunk.len();
    let mut noise = Vec::with_capacity(b);
    let mut c = Vec::with_capacity(b * cdim);
    for &i in chunk {
        noise.push(randn(rng, &[1, l, pdim], cond_model.device())?);
        c.extend_from_slice(&samples.cond[i * cdim..(i + 1) * cdim]);
    }
    let x_init = Tensor::cat(&noise, 0)?;
    let cond = cond_model.cond_tensor(&c)?;
    let sampled = cond_model.sample(&x_init, &cond, ss)?;
    let normalised = sampled.flatten_all()?.to_vec1::<f32>()?;
    let mut physical = normalised.clone();
    cond_model.spec.act_norm.unnormalize_slice(&mut physical)?;
    let update = model.meta.config.buffer_update;
    for (j, &i) in chunk.iter().enumerate() {
        let target = &samples.target[i * tdim..(i + 1) * tdim];
        let mut target_norm = target.to_vec();
        cond_model.spec.act_norm.normalize_slice(&mut target_norm)?;
        let got_norm = &normalised[j * tdim..(j + 1) * tdim];
        errs.rmse
            .push(f64::from(crate::segdiff::dte::rmse(got_norm, &target_norm)));
        let (got, got_tau) = decode_sample(&physical[j * tdim..(j + 1) * tdim], update)?;
        let (want, want_tau) = decode_sample(target, update)?;
        let (g_last, w_last) = (&got[got.len() - 1], &want[want.len() - 1]);
        errs.keypose_pos_mm.push(dist_mm(g_last, w_last));
        errs.keypose_rot_deg
            .push(f64::from(quat_geodesic_distance(g_last.quat(), w_last.quat())).to_degrees());
        errs.keypose_gripper
            .push(f64::from((g_last.gripper() - w_last.gripper()).abs()));
        errs.first_pos_mm.push(dist_mm(&got[0], &want[0]));
        let mean: f64 = got
            .iter()
            .zip(&want)
            .map(|(g, w)| dist_mm(g, w))
            .sum::<f64>()
            / got.len() as f64;
        errs.traj_pos_mm.push(mean);
        if let (Some(gt), Some(wt)) = (got_tau, want_tau) {
            let bias = f64::from(duration_estimate(&gt) - wt[0]);
            errs.duration_steps.push(bias.abs());
            errs.duration_bias_steps.push(bias);
        }
    }
    Ok(())
}
