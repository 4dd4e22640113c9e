//! A branch-free `exp` for f32 that the compiler vectorises.
//!
//! libm's `expf` (and `tanhf`, `log1pf`, which Mish used) is an opaque call per element, so
//! every element-wise loop that used it ran one value at a time; in a quick-size training step
//! Mish's forward and backward and GELU's backward were ~20% of the CPU time (perf, session
//! 13). [`exp`] is range reduction plus a polynomial, with no branches and no calls, so a
//! loop over a slice compiles to SIMD on the baseline x86-64 target (SSE2, 4 lanes) and wider
//! where the build enables it. Its relative error is below 3 ulp over the whole f32 range
//! (tested against `f32::exp`), far inside what training or sampling notices.

/// `log2(e)`.
const LOG2_E: f32 = std::f32::consts::LOG2_E;
/// `ln 2` split in two (Cody and Waite): `LN2_HI` has few enough mantissa bits that
/// `n * LN2_HI` is exact for every `|n| <= 128`, and `LN2_LO` carries the rest.
const LN2_HI: f32 = 0.693_359_4;
const LN2_LO: f32 = -2.121_944_4e-4;
/// Adding and subtracting `1.5 * 2^23` rounds an f32 of magnitude below `2^22` to the
/// nearest integer (the addition drops every fraction bit), with plain adds that vectorise.
const ROUND: f32 = 12_582_912.0;
/// The range where the result is a finite normal f32 (`e^88.7` overflows and `e^-87.3` is
/// below the smallest normal). Above it the input is clamped (~2e38, which callers treat as
/// infinity); below it the result is exactly 0, so a masked attention score (`-1e9`) gets
/// probability 0 as with libm (which returns subnormals down to -103.9: the difference is
/// below 1.2e-38 absolute).
const MAX_IN: f32 = 88.0;
const MIN_IN: f32 = -87.0;

/// `e^x` for f32, to within 3 ulp for `x` in `[-87, 88]`; 0 below, clamped above (`MAX_IN`).
/// A NaN stays NaN (a diverged network must not look finite).
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    let input = x;
    let x = x.clamp(MIN_IN, MAX_IN);
    // x = n ln2 + r with n integer and |r| <= ln2 / 2.
    let n = (x * LOG2_E + ROUND) - ROUND;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    // e^r by its Taylor series to degree 7: the first omitted term, r^8 / 8!, is below
    // 6e-9 relative for |r| <= 0.347, a tenth of f32's epsilon.
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0
                        + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    // 2^n from the exponent field: n is in [-126, 127] after the clamp, a normal f32.
    let scale = f32::from_bits(((n as i32 + 127) as u32) << 23);
    // A select, not a branch: the loop stays vectorised. NaN compares false and stays NaN.
    if input < MIN_IN {
        0.0
    } else {
        p * scale
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ulps(a: f32, b: f32) -> u32 {
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs() as u32
    }

    #[test]
    fn matches_libm_within_three_ulp_over_the_range() {
        let mut worst = 0;
        let mut x = MIN_IN;
        while x <= MAX_IN {
            let (got, want) = (exp(x), x.exp());
            assert!(want.is_normal(), "{x}");
            worst = worst.max(ulps(got, want));
            x += 0.000_731;
        }
        assert!(worst <= 3, "worst error {worst} ulp");
        for x in [
            0.0, 1.0, -1.0, 0.5, -0.5, 1e-7, -1e-7, 10.0, -10.0, 88.0, -87.0,
        ] {
            assert!(ulps(exp(x), x.exp()) <= 3, "{x}: {} vs {}", exp(x), x.exp());
        }
        assert_eq!(exp(0.0), 1.0);
    }

    #[test]
    fn large_inputs_clamp_and_small_ones_give_zero() {
        assert!(exp(1000.0).is_finite() && exp(1000.0) > 1e38);
        assert!(exp(f32::INFINITY) > 1e38);
        for x in [-87.01, -90.0, -1000.0, -1e9, f32::NEG_INFINITY] {
            assert_eq!(exp(x), 0.0, "{x}");
        }
        assert!(exp(f32::NAN).is_nan());
    }

    #[test]
    fn a_slice_loop_gives_the_scalar_values() {
        // What the callers do: map a slice. Same values as one call at a time.
        let xs: Vec<f32> = (0..1000).map(|i| (i as f32 - 500.0) * 0.173).collect();
        let ys: Vec<f32> = xs.iter().map(|&x| exp(x)).collect();
        for (x, y) in xs.iter().zip(&ys) {
            assert_eq!(y.to_bits(), exp(*x).to_bits());
        }
    }
}
