//! `out += x W^T` for few rows of `x`, without packing `W`: the inference-time Linear.
//!
//! At inference a control step runs the network on a handful of rows (batch 1 or 2 times the
//! 25 trajectory steps), and the `gemm` crate then spends most of a Linear layer repacking
//! the row-major `(out, in)` weight into its column panels: profiling the paper-size
//! transformer at batch 1 showed ~53% of the forward pass in that packing against ~16% in
//! the multiply kernel. Here every output is a dot product of an `x` row with a `W` row, both
//! contiguous, computed in 4 x 3 register blocks of 8-lane AVX2 FMA accumulators, so the
//! weight is streamed once and never copied (paper-size forward pass at batch 1: 13.9 ms ->
//! 9.1 ms of CPU; an AVX-512 variant reached 8.0 ms but needs Rust 1.89, above the
//! workspace's MSRV). Each output's summation order depends only on `k`, not on the other
//! rows, so a row's result does not depend on the batch it is in. Used only where AVX2 and
//! FMA are available at run time and the row count is small; everything else stays on `gemm`.

/// Row counts up to this use the kernel: above it `gemm`'s packing pays for itself (at 100
/// rows, ACT's paper-size decoder, `gemm` was faster; at 50 the kernel still wins).
pub const MAX_ROWS: usize = 64;

/// Adds `x W^T` to `out` (`rows x n`, row-major, already holding the bias) when the kernel
/// applies (`rows <= MAX_ROWS`, AVX2 and FMA present); returns whether it did.
///
/// `x` is `rows x k` and `w` is `n x k`, both row-major.
pub fn linear_rows(x: &[f32], w: &[f32], out: &mut [f32], rows: usize, n: usize, k: usize) -> bool {
    if rows == 0 || rows > MAX_ROWS || k == 0 {
        return false;
    }
    assert!(
        x.len() >= rows * k && w.len() >= n * k && out.len() >= rows * n,
        "linear_rows: buffers too small for {rows}x{k} * ({n}x{k})^T"
    );
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: AVX2 and FMA are present (checked above) and the buffer sizes are
            // asserted.
            unsafe { avx2::linear_rows(x, w, out, rows, n, k) };
            return true;
        }
    }
    false
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    /// Rows of `x` per register block.
    pub const R: usize = 4;
    /// Rows of `w` per register block: `R * J` accumulators + `J` weight vectors + 1 input
    /// vector fill the 16 vector registers.
    pub const J: usize = 3;

    /// Sum of the 8 lanes (a fixed order, so results are reproducible).
    ///
    /// # Safety
    /// AVX must be available.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn hsum(v: __m256) -> f32 {
        let s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
        let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
        let s = _mm_add_ss(s, _mm_shuffle_ps(s, s, 0b01));
        _mm_cvtss_f32(s)
    }

    /// One `RB x JB` block: rows `r0..r0+RB` of `x` against rows `j0..j0+JB` of `w`.
    ///
    /// # Safety
    /// AVX2 and FMA must be available; `x`, `w`, `out` must hold the indexed ranges.
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn block<const RB: usize, const JB: usize>(
        x: *const f32,
        w: *const f32,
        out: *mut f32,
        r0: usize,
        j0: usize,
        n: usize,
        k: usize,
        tail: __m256i,
    ) {
        let mut acc = [[_mm256_setzero_ps(); JB]; RB];
        let full = k / 8 * 8;
        let mut kk = 0;
        while kk < full {
            let mut wv = [_mm256_setzero_ps(); JB];
            for (j, v) in wv.iter_mut().enumerate() {
                *v = _mm256_loadu_ps(w.add((j0 + j) * k + kk));
            }
            for (r, row) in acc.iter_mut().enumerate() {
                let xv = _mm256_loadu_ps(x.add((r0 + r) * k + kk));
                for (a, v) in row.iter_mut().zip(&wv) {
                    *a = _mm256_fmadd_ps(xv, *v, *a);
                }
            }
            kk += 8;
        }
        if kk < k {
            let mut wv = [_mm256_setzero_ps(); JB];
            for (j, v) in wv.iter_mut().enumerate() {
                *v = _mm256_maskload_ps(w.add((j0 + j) * k + kk), tail);
            }
            for (r, row) in acc.iter_mut().enumerate() {
                let xv = _mm256_maskload_ps(x.add((r0 + r) * k + kk), tail);
                for (a, v) in row.iter_mut().zip(&wv) {
                    *a = _mm256_fmadd_ps(xv, *v, *a);
                }
            }
        }
        for (r, row) in acc.iter().enumerate() {
            for (j, a) in row.iter().enumerate() {
                *out.add((r0 + r) * n + j0 + j) += hsum(*a);
            }
        }
    }

    /// See [`super::linear_rows`].
    ///
    /// # Safety
    /// AVX2 and FMA must be available; `x` holds `rows * k`, `w` `n * k`, `out` `rows * n`
    /// values.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn linear_rows(
        x: &[f32],
        w: &[f32],
        out: &mut [f32],
        rows: usize,
        n: usize,
        k: usize,
    ) {
        let rem = (k % 8) as i32;
        // Lane i is loaded when its mask element has the sign bit set.
        let tail = _mm256_setr_epi32(
            -i32::from(rem > 0),
            -i32::from(rem > 1),
            -i32::from(rem > 2),
            -i32::from(rem > 3),
            -i32::from(rem > 4),
            -i32::from(rem > 5),
            -i32::from(rem > 6),
            0,
        );
        let (x, w, o) = (x.as_ptr(), w.as_ptr(), out.as_mut_ptr());
        macro_rules! rows_of {
            ($jb:literal, $j0:expr) => {{
                let mut r0 = 0;
                while r0 + R <= rows {
                    block::<R, $jb>(x, w, o, r0, $j0, n, k, tail);
                    r0 += R;
                }
                match rows - r0 {
                    1 => block::<1, $jb>(x, w, o, r0, $j0, n, k, tail),
                    2 => block::<2, $jb>(x, w, o, r0, $j0, n, k, tail),
                    3 => block::<3, $jb>(x, w, o, r0, $j0, n, k, tail),
                    _ => {}
                }
            }};
        }
        let mut j0 = 0;
        while j0 + J <= n {
            rows_of!(3, j0);
            j0 += J;
        }
        match n - j0 {
            1 => rows_of!(1, j0),
            2 => rows_of!(2, j0),
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reference(x: &[f32], w: &[f32], b: &[f32], rows: usize, n: usize, k: usize) -> Vec<f32> {
        let mut out = Vec::with_capacity(rows * n);
        for r in 0..rows {
            for j in 0..n {
                let dot: f64 = (0..k)
                    .map(|i| f64::from(x[r * k + i]) * f64::from(w[j * k + i]))
                    .sum();
                out.push(b[j] + dot as f32);
            }
        }
        out
    }

    #[test]
    fn matches_the_plain_product_on_every_block_and_tail_shape() {
        let mut seed = 1u32;
        let mut next = || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (seed >> 8) as f32 / (1u32 << 24) as f32 - 0.5
        };
        for &(rows, n, k) in &[
            (1, 1, 1),
            (3, 5, 10),
            (25, 256, 256),
            (7, 10, 33),
            (64, 6, 1024),
            (50, 13, 11),
        ] {
            let x: Vec<f32> = (0..rows * k).map(|_| next()).collect();
            let w: Vec<f32> = (0..n * k).map(|_| next()).collect();
            let b: Vec<f32> = (0..n).map(|_| next()).collect();
            let mut out: Vec<f32> = (0..rows).flat_map(|_| b.iter().copied()).collect();
            if !linear_rows(&x, &w, &mut out, rows, n, k) {
                // No AVX2 + FMA here: the gemm path is used and tested elsewhere.
                return;
            }
            let want = reference(&x, &w, &b, rows, n, k);
            for (i, (a, e)) in out.iter().zip(&want).enumerate() {
                assert!(
                    (a - e).abs() <= 1e-5 * (1.0 + e.abs()),
                    "{rows}x{n}x{k} at {i}: {a} vs {e}"
                );
            }
            // A row's result does not depend on the other rows in the call.
            let mut one = b.clone();
            assert!(linear_rows(&x[..k], &w, &mut one, 1, n, k));
            assert_eq!(&one[..], &out[..n]);
        }
        let mut out = vec![0f32; 65];
        assert!(
            !linear_rows(&[0.0; 65], &[0.0], &mut out, 65, 1, 1),
            "too many rows"
        );
    }
}
