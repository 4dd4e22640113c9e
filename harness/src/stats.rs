//! Statistics for success rates: mean / std over seeds, Wilson score intervals for one
//! binomial cell, and a seeded percentile bootstrap for averages over tasks.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// z for a two-sided 95% interval.
pub const Z95: f64 = 1.959_963_984_540_054;

/// Mean of a slice (0 for an empty slice).
pub fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// Sample standard deviation (n - 1 in the denominator; 0 for fewer than two values).
pub fn std_dev(v: &[f64]) -> f64 {
    if v.len() < 2 {
        return 0.0;
    }
    let m = mean(v);
    (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
}

/// Wilson score interval for `successes` out of `n` at normal quantile `z`.
pub fn wilson(successes: usize, n: usize, z: f64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let n_f = n as f64;
    let p = successes as f64 / n_f;
    let z2 = z * z;
    let denom = 1.0 + z2 / n_f;
    let centre = (p + z2 / (2.0 * n_f)) / denom;
    let half = z * ((p * (1.0 - p) / n_f + z2 / (4.0 * n_f * n_f)).sqrt()) / denom;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// Percentile bootstrap 95% interval of the mean of `values`, resampling with a seeded RNG.
pub fn bootstrap_mean_ci(values: &[f64], resamples: usize, seed: u64) -> (f64, f64) {
    if values.is_empty() {
        return (0.0, 0.0);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = values.len();
    let mut means: Vec<f64> = (0..resamples.max(1))
        .map(|_| (0..n).map(|_| values[rng.random_range(0..n)]).sum::<f64>() / n as f64)
        .collect();
    means.sort_by(|a, b| a.total_cmp(b));
    let q = |p: f64| means[((p * (means.len() - 1) as f64).round() as usize).min(means.len() - 1)];
    (q(0.025), q(0.975))
}

/// Standard normal quantile: the z with P(Z <= z) = `p`, for 0 < p < 1 (Acklam's rational
/// approximation, relative error below 1.2e-9: ample for choosing an interval's z).
/// Returns NaN outside (0, 1).
pub fn normal_quantile(p: f64) -> f64 {
    if !(p > 0.0 && p < 1.0) {
        return f64::NAN;
    }
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    const P_LOW: f64 = 0.024_25;
    // The tails use a rational function of sqrt(-2 ln p); the centre one of (p - 1/2)^2.
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < P_LOW {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - P_LOW {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

/// Interval for the difference of two binomial rates, `s2/n2 - s1/n1`, from the Wilson
/// intervals of both at normal quantile `z` (Newcombe's hybrid score interval, his method
/// 10). Unlike the Wald interval it stays sensible at rates of 0 and 1 and with a few
/// episodes, and it widens with the uncertainty of *both* sides. Each bound on its own is
/// a one-sided bound at the confidence of `z` (z = 1.645: 95% one-sided).
pub fn rate_diff_interval(s1: usize, n1: usize, s2: usize, n2: usize, z: f64) -> (f64, f64) {
    let rate = |s: usize, n: usize| if n == 0 { 0.0 } else { s as f64 / n as f64 };
    let (p1, p2) = (rate(s1, n1), rate(s2, n2));
    let (l1, u1) = wilson(s1, n1, z);
    let (l2, u2) = wilson(s2, n2, z);
    let d = p2 - p1;
    let lo = d - ((p2 - l2).powi(2) + (u1 - p1).powi(2)).sqrt();
    let hi = d + ((u2 - p2).powi(2) + (p1 - l1).powi(2)).sqrt();
    (lo.max(-1.0), hi.min(1.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_std_known_values() {
        assert_eq!(mean(&[1.0, 2.0, 3.0]), 2.0);
        assert!((std_dev(&[1.0, 2.0, 3.0]) - 1.0).abs() < 1e-12);
        assert_eq!(std_dev(&[5.0]), 0.0);
    }

    #[test]
    fn wilson_known_values() {
        // 8 of 10 at 95%: (0.4902, 0.9433) from the closed form.
        let (lo, hi) = wilson(8, 10, Z95);
        assert!((lo - 0.4902).abs() < 1e-3, "{lo}");
        assert!((hi - 0.9433).abs() < 1e-3, "{hi}");
        let (lo, hi) = wilson(0, 20, Z95);
        assert_eq!(lo, 0.0);
        assert!((hi - 0.1611).abs() < 1e-3, "{hi}");
    }

    #[test]
    fn bootstrap_is_seeded_and_brackets_mean() {
        let v = [0.2, 0.4, 0.9, 1.0, 0.6];
        let a = bootstrap_mean_ci(&v, 2000, 7);
        let b = bootstrap_mean_ci(&v, 2000, 7);
        assert_eq!(a, b);
        assert!(a.0 <= mean(&v) && mean(&v) <= a.1);
        assert!(a.0 >= 0.2 && a.1 <= 1.0);
    }

    #[test]
    fn normal_quantile_known_values() {
        for (p, z) in [
            (0.5, 0.0),
            (0.95, 1.644_853_626_951_472),
            (0.975, Z95),
            (0.99, 2.326_347_874_040_841),
            (0.999, 3.090_232_306_167_813),
            (0.01, -2.326_347_874_040_841),
            (1e-6, -4.753_424_308_822_899),
        ] {
            let q = normal_quantile(p);
            assert!((q - z).abs() < 1e-8 * z.abs().max(1.0), "p {p}: {q} vs {z}");
        }
        assert!(normal_quantile(0.0).is_nan() && normal_quantile(1.0).is_nan());
        assert!(normal_quantile(f64::NAN).is_nan());
    }

    #[test]
    fn rate_diff_interval_known_values() {
        // Worked examples of Newcombe (1998, Statist. Med. 17:873), method 10, 95%:
        // 56/70 - 48/80 in (0.0524, 0.3339) and 5/56 - 0/29 in (-0.0381, 0.1926).
        let (lo, hi) = rate_diff_interval(48, 80, 56, 70, Z95);
        assert!(
            (lo - 0.0524).abs() < 1e-4 && (hi - 0.3339).abs() < 1e-4,
            "{lo} {hi}"
        );
        let (lo, hi) = rate_diff_interval(0, 29, 5, 56, Z95);
        assert!(
            (lo + 0.0381).abs() < 1e-4 && (hi - 0.1926).abs() < 1e-4,
            "{lo} {hi}"
        );
        // Swapping the sides mirrors the interval.
        let (lo, hi) = rate_diff_interval(56, 70, 48, 80, Z95);
        assert!(
            (lo + 0.3339).abs() < 1e-4 && (hi + 0.0524).abs() < 1e-4,
            "{lo} {hi}"
        );
        // Equal counts bracket 0; the interval narrows with more episodes on either side.
        let (lo, hi) = rate_diff_interval(5, 10, 5, 10, Z95);
        assert!(lo < 0.0 && hi > 0.0 && (lo + hi).abs() < 1e-12);
        let wide = rate_diff_interval(9, 10, 9, 10, 1.645);
        let narrow = rate_diff_interval(90, 100, 9, 10, 1.645);
        assert!(narrow.1 - narrow.0 < wide.1 - wide.0);
        // 0 of n and n of n stay inside [-1, 1].
        let (lo, hi) = rate_diff_interval(10, 10, 0, 10, Z95);
        assert!(
            (-1.0..-0.5).contains(&lo) && (-1.0..0.0).contains(&hi),
            "{lo} {hi}"
        );
    }
}
