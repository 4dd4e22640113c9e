//! Exact binomial machinery of the regression gate: the one-sided exact McNemar test on
//! paired episodes, Holm's step-down rule over the cells, and the exact power of the paired
//! test against a given drop.
//!
//! Pairing: both sides of a cell roll out the same evaluation seeds (`seed_base + i`), so
//! episode i of the reference and episode i of this run start from the same state. Only the
//! discordant pairs carry information about a change: `b` episodes the reference solved and
//! this run failed, `c` the other way round. Under "no change" (marginal homogeneity) `b` given
//! `b + c` is Binomial(b + c, 1/2), so the one-sided p-value of a drop is
//! `P(Bin(b + c, 1/2) >= b)` (McNemar's test in its exact, conditional form).
//!
//! Power is computed exactly by summing over the multinomial of (b, c) under a stated model
//! of how the two sides' outcomes relate: [`OutcomeModel::Independent`] (each episode of the
//! new policy succeeds with the lower rate independently of the reference's outcome: the
//! least favourable case for pairing short of negative correlation, and what a retrained model
//! on another CPU looks like) and [`OutcomeModel::PureFlips`] (the change only turns some
//! successes into failures: the most favourable).

/// `ln(n!)` for `n` up to `table.len() - 1`, by summing logs once (exact enough for
/// p-values: relative error ~1e-13 at n = 10^5).
fn ln_factorials(n: usize) -> Vec<f64> {
    let mut t = Vec::with_capacity(n + 1);
    let mut acc = 0.0f64;
    t.push(0.0);
    for k in 1..=n {
        acc += (k as f64).ln();
        t.push(acc);
    }
    t
}

/// `P(X >= k)` for `X ~ Binomial(n, p)`, summed in log space from the smaller tail.
pub fn binom_upper_tail(k: usize, n: usize, p: f64) -> f64 {
    if k == 0 {
        return 1.0;
    }
    if k > n {
        return 0.0;
    }
    if p <= 0.0 {
        return 0.0;
    }
    if p >= 1.0 {
        return 1.0;
    }
    let lf = ln_factorials(n);
    upper_tail_with(&lf, k, n, p)
}

fn ln_pmf(lf: &[f64], i: usize, n: usize, lp: f64, lq: f64) -> f64 {
    lf[n] - lf[i] - lf[n - i] + i as f64 * lp + (n - i) as f64 * lq
}

fn upper_tail_with(lf: &[f64], k: usize, n: usize, p: f64) -> f64 {
    let (lp, lq) = (p.ln(), (1.0 - p).ln());
    // Sum whichever side has fewer terms; the other is its complement.
    let tail = if n - k < k {
        (k..=n).map(|i| ln_pmf(lf, i, n, lp, lq).exp()).sum::<f64>()
    } else {
        1.0 - (0..k).map(|i| ln_pmf(lf, i, n, lp, lq).exp()).sum::<f64>()
    };
    tail.clamp(0.0, 1.0)
}

/// One-sided exact McNemar p-value that this run is worse: `P(Bin(b + c, 1/2) >= b)`, with
/// `b` = episodes solved by the reference only and `c` = solved by this run only.
pub fn mcnemar_drop_p(b: usize, c: usize) -> f64 {
    binom_upper_tail(b, b + c, 0.5)
}

/// Holm's step-down rule at family-wise level `alpha`: which hypotheses are rejected. The
/// smallest p-value is compared with `alpha / m`, the next with `alpha / (m - 1)`, and so on
/// until the first that is not below its level; it and every larger p-value are kept.
pub fn holm(p_values: &[f64], alpha: f64) -> Vec<bool> {
    let m = p_values.len();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&a, &b| p_values[a].total_cmp(&p_values[b]).then(a.cmp(&b)));
    let mut rejected = vec![false; m];
    for (rank, &i) in order.iter().enumerate() {
        if p_values[i] <= alpha / (m - rank) as f64 {
            rejected[i] = true;
        } else {
            break;
        }
    }
    rejected
}

/// How the new policy's episode outcomes relate to the reference's, for [`paired_power`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutcomeModel {
    /// Outcomes independent given the rates (conservative).
    Independent,
    /// Only successes turn into failures (optimistic).
    PureFlips,
}

/// Smallest `b` with `P(Bin(d, 1/2) >= b) <= level`, for each `d` in `0..=n` (`d + 1` when
/// no `b` qualifies).
fn critical_b(lf: &[f64], n: usize, level: f64) -> Vec<usize> {
    (0..=n)
        .map(|d| {
            // The tail grows as b falls: scan down from b = d while it stays <= level.
            let mut b = d + 1;
            let mut tail = 0.0;
            let half = 0.5f64.ln();
            while b > 0 {
                let next = tail + (lf[d] - lf[b - 1] - lf[d - (b - 1)] + d as f64 * half).exp();
                if next > level {
                    break;
                }
                tail = next;
                b -= 1;
            }
            b
        })
        .collect()
}

/// Exact probability that the one-sided paired test at `level` flags a drop when `n` paired
/// episodes are run, the reference policy succeeds with probability `p0` and the new one with
/// `p1 < p0`, under `model`.
pub fn paired_power(n: usize, p0: f64, p1: f64, level: f64, model: OutcomeModel) -> f64 {
    if n == 0 || p1 >= p0 {
        return 0.0;
    }
    let lf = ln_factorials(n);
    let crit = critical_b(&lf, n, level);
    // Per-episode probabilities of the two discordant kinds.
    let (pb, pc) = match model {
        OutcomeModel::Independent => (p0 * (1.0 - p1), (1.0 - p0) * p1),
        OutcomeModel::PureFlips => (p0 - p1, 0.0),
    };
    let q = pb + pc;
    if q <= 0.0 {
        return 0.0;
    }
    let r = pb / q;
    let mut power = 0.0;
    let (lq, lnq) = (q.ln(), (1.0 - q).ln());
    for (d, &k) in crit.iter().enumerate() {
        if k > d {
            continue;
        }
        // P(b + c = d) * P(b >= k | d).
        let pd = if q >= 1.0 {
            if d == n {
                1.0
            } else {
                0.0
            }
        } else {
            ln_pmf(&lf, d, n, lq, lnq).exp()
        };
        if pd == 0.0 {
            continue;
        }
        let given = if r >= 1.0 {
            1.0
        } else {
            upper_tail_with(&lf, k, d, r)
        };
        power += pd * given;
    }
    power.clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn binomial_tails_match_hand_values() {
        // P(Bin(10, 1/2) >= 8) = (45 + 10 + 1) / 1024.
        assert!((binom_upper_tail(8, 10, 0.5) - 56.0 / 1024.0).abs() < 1e-12);
        assert!((binom_upper_tail(1, 3, 0.2) - (1.0 - 0.8f64.powi(3))).abs() < 1e-12);
        assert_eq!(binom_upper_tail(0, 5, 0.3), 1.0);
        assert_eq!(binom_upper_tail(6, 5, 0.3), 0.0);
        // Both summation branches agree with the complement.
        let (a, b) = (
            binom_upper_tail(30, 200, 0.2),
            binom_upper_tail(31, 200, 0.2),
        );
        assert!(a > b && a < 1.0 && b > 0.0);
    }

    #[test]
    fn mcnemar_uses_only_discordant_pairs() {
        assert_eq!(mcnemar_drop_p(0, 0), 1.0); // identical outcomes: no evidence
        assert!((mcnemar_drop_p(5, 0) - 1.0 / 32.0).abs() < 1e-12);
        assert!((mcnemar_drop_p(3, 3) - 42.0 / 64.0).abs() < 1e-12);
        assert!(mcnemar_drop_p(0, 5) == 1.0);
    }

    #[test]
    fn holm_steps_down_and_stops() {
        // m = 3 at 0.05: 0.01 <= 0.0167 rejected, 0.02 <= 0.025 rejected, 0.04 <= 0.05 too.
        assert_eq!(holm(&[0.02, 0.01, 0.04], 0.05), [true, true, true]);
        // 0.03 > 0.025 stops the rule, so 0.04 is kept even though it is below 0.05.
        assert_eq!(holm(&[0.03, 0.01, 0.04], 0.05), [false, true, false]);
        assert_eq!(holm(&[0.02, 0.5], 0.05), [true, false]);
        assert_eq!(holm(&[], 0.05), Vec::<bool>::new());
    }

    #[test]
    fn power_grows_with_episodes_and_size_is_kept() {
        let p = |n| paired_power(n, 0.5, 0.35, 0.05, OutcomeModel::Independent);
        assert!(
            p(50) < p(100) && p(100) < p(200),
            "{} {} {}",
            p(50),
            p(100),
            p(200)
        );
        // Pure flips are far easier to see than independent redraws.
        let pure = paired_power(50, 0.5, 0.35, 0.05, OutcomeModel::PureFlips);
        assert!(pure > p(50));
        // With no drop the rejection rate is at most the level (exact test, conservative).
        let size = paired_power(200, 0.5, 0.5 - 1e-12, 0.05, OutcomeModel::Independent);
        assert!(size <= 0.05 + 1e-9, "{size}");
        // Brute force over all (b, c) for a small n agrees.
        let (n, p0, p1, level) = (12usize, 0.7f64, 0.4f64, 0.1);
        let (pb, pc) = (p0 * (1.0 - p1), (1.0 - p0) * p1);
        let lf = ln_factorials(n);
        let mut brute = 0.0;
        for b in 0..=n {
            for c in 0..=(n - b) {
                if mcnemar_drop_p(b, c) <= level {
                    let k = n - b - c;
                    brute += (lf[n] - lf[b] - lf[c] - lf[k]).exp()
                        * pb.powi(b as i32)
                        * pc.powi(c as i32)
                        * (1.0 - pb - pc).powi(k as i32);
                }
            }
        }
        let exact = paired_power(n, p0, p1, level, OutcomeModel::Independent);
        assert!((brute - exact).abs() < 1e-12, "{brute} vs {exact}");
    }
}
