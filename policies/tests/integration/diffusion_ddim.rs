//! Closed-form checks of DDIM sampling and inversion with the exact epsilon of Gaussian data.
//!
//! For `x0 ~ N(mu, s^2)` per dimension, `x_k = sqrt(a) x0 + sqrt(1 - a) eps` is Gaussian and
//! jointly Gaussian with `eps`, so the optimal predictor is the regression
//! `E[eps | x_k] = Cov(eps, x_k) / Var(x_k) (x_k - E x_k)
//!             = sqrt(1 - a) (x_k - sqrt(a) mu) / (a s^2 + 1 - a)`.
//! With it the only error left is the samplers' discretisation, which these tests measure.

use candle_core::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use segbench_policies::common::randn;
use segbench_policies::diffusion::{
    concat_batches, split_batches, Ddim, DiffusionConfig, NoiseSchedule,
};
use segbench_policies::Result;

const MU: f64 = 0.3;
const STD: f64 = 0.2;

fn exact_eps<'a>(
    sched: &'a NoiseSchedule,
    mu: f64,
    s: f64,
) -> impl FnMut(&Tensor, &Tensor) -> Result<Tensor> + 'a {
    move |x, ts| {
        let t = ts.get(0)?.to_scalar::<f32>()? as usize;
        let a = sched.alphas_cumprod()[t];
        let c = (1.0 - a).sqrt() / (a * s * s + 1.0 - a);
        Ok(x.affine(c, -c * a.sqrt() * mu)?)
    }
}

fn gaussian_data(seed: u64, mu: f64, s: f64) -> Tensor {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    randn(&mut rng, &[512, 4, 8], &Device::Cpu)
        .unwrap()
        .affine(s, mu)
        .unwrap()
}

fn rmse(a: &Tensor, b: &Tensor) -> f64 {
    f64::from(
        (a - b)
            .unwrap()
            .sqr()
            .unwrap()
            .mean_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap(),
    )
    .sqrt()
}

fn moments(x: &Tensor) -> (f64, f64) {
    let v = x.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let n = v.len() as f64;
    let m = v.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
    let var = v.iter().map(|&x| (f64::from(x) - m).powi(2)).sum::<f64>() / n;
    (m, var.sqrt())
}

fn ddim() -> Ddim {
    Ddim::new(&DiffusionConfig::default()).unwrap()
}

#[test]
fn round_trip_error_matches_design_numbers() {
    let d = ddim();
    let x0 = gaussian_data(1, MU, STD);
    // (IS, SS, DESIGN.md's RMSE)
    let cases = [
        (10, 10, 0.085),
        (10, 50, 0.063),
        (50, 50, 0.022),
        (100, 100, 0.012),
    ];
    let mut got = Vec::new();
    for (is, ss, reference) in cases {
        let noise = d.invert(&x0, is, exact_eps(d.schedule(), MU, STD)).unwrap();
        let back = d
            .sample_with_clip(&noise, ss, None, exact_eps(d.schedule(), MU, STD))
            .unwrap();
        let e = rmse(&x0, &back);
        println!("round trip IS {is:3} / SS {ss:3}: RMSE {e:.4} (DESIGN.md {reference})");
        assert!(
            e > reference / 1.5 && e < reference * 1.5,
            "IS {is} / SS {ss}: RMSE {e} not within 1.5x of {reference}"
        );
        got.push(e);
    }
    assert!(
        got.windows(2).all(|w| w[1] < w[0]),
        "ordering broken: {got:?}"
    );
}

#[test]
fn sampling_from_noise_matches_the_data_distribution() {
    let d = ddim();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let noise = randn(&mut rng, &[512, 4, 8], &Device::Cpu).unwrap();
    let mut stds = Vec::new();
    for ss in [10, 50, 100] {
        let x = d
            .sample(&noise, ss, exact_eps(d.schedule(), MU, STD))
            .unwrap();
        let (m, s) = moments(&x);
        println!("sampling SS {ss:3}: mean {m:.4} std {s:.4} (data {MU} / {STD})");
        assert!((m - MU).abs() < 0.01, "SS {ss}: mean {m}");
        stds.push(s);
    }
    // Discretisation shrinks the spread at few steps (0.151 at 10); 100 steps is within 5 %.
    assert!((stds[2] - STD).abs() < 0.01, "SS 100 std {}", stds[2]);
    assert!(stds[0] < stds[1] && stds[1] < stds[2], "{stds:?}");
    assert!(stds[0] > 0.12, "{stds:?}");
}

#[test]
fn clipping_applies_to_sampling_only() {
    // Data outside the [-1, 1] box: mean 2.0.
    let d = ddim();
    let (mu, s) = (2.0, 0.2);
    let x0 = gaussian_data(3, mu, s);
    let noise = d.invert(&x0, 50, exact_eps(d.schedule(), mu, s)).unwrap();
    // Unclipped sampling recovers the data (0.058 here, discretisation error grows with
    // |x|): inversion did not clip, which would have pulled everything to 1 (RMSE ~1).
    let back = d
        .sample_with_clip(&noise, 50, None, exact_eps(d.schedule(), mu, s))
        .unwrap();
    assert!(rmse(&x0, &back) < 0.1, "{}", rmse(&x0, &back));
    // Default sampling clips the clean estimate; the last step returns it.
    let clipped = d
        .sample(&noise, 50, exact_eps(d.schedule(), mu, s))
        .unwrap();
    let max = clipped.max_all().unwrap().to_scalar::<f32>().unwrap();
    assert!(max <= 1.0, "{max}");
}

#[test]
fn batched_rows_are_independent() {
    let d = ddim();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let noise = randn(&mut rng, &[3, 4, 8], &Device::Cpu).unwrap();
    let x0 = gaussian_data(5, MU, STD).narrow(0, 0, 2).unwrap();
    let prior = d.invert(&x0, 10, exact_eps(d.schedule(), MU, STD)).unwrap();
    let both = concat_batches(&[&noise, &prior]).unwrap();
    let out = d
        .sample(&both, 10, exact_eps(d.schedule(), MU, STD))
        .unwrap();
    let parts = split_batches(&out, &[3, 2]).unwrap();
    let rand_alone = d
        .sample(&noise, 10, exact_eps(d.schedule(), MU, STD))
        .unwrap();
    let prior_alone = d
        .sample(&prior, 10, exact_eps(d.schedule(), MU, STD))
        .unwrap();
    assert_eq!(rmse(&parts[0], &rand_alone), 0.0);
    assert_eq!(rmse(&parts[1], &prior_alone), 0.0);
}

#[test]
fn predictor_shape_errors_are_reported() {
    let d = ddim();
    let x = Tensor::zeros((2, 3), candle_core::DType::F32, &Device::Cpu).unwrap();
    let err = d
        .sample(&x, 10, |x, _| Ok(x.narrow(1, 0, 2)?))
        .unwrap_err()
        .to_string();
    assert!(err.contains("epsilon"), "{err}");
    assert!(d.invert(&x, 0, |x, _| Ok(x.clone())).is_err());
}
