//! `out += x W^T` for few rows of `x`, without packing `W`: the inference-time Linear.
//!
//! At inference a control step runs the network on a handful of rows (batch 1 or 2 times the
//! 25 trajectory steps), and the `gemm` crate then spends most of a Linear layer repacking
//! the row-major `(out, in)` weight into its column panels: profiling the paper-size
//! transformer at batch 1 showed ~53% of the forward pass in that packing against ~16% in
//! the multiply kernel. Here every output is a dot product of an `x` row with a `W` row, both
//! contiguous, computed in register blocks of FMA accumulators, so the weight is streamed
//! once and never copied (paper-size forward pass at batch 1: 13.9 ms -> 9.1 ms of CPU with
//! AVX2). Two builds, chosen at run time: 16-lane AVX-512 (4 x 6 blocks of the 32 `zmm`
//! registers) where the CPU has AVX-512F, else 8-lane AVX2 (4 x 3 blocks of the 16 `ymm`
//! registers); `SEGBENCH_SIMD=avx2` forces the AVX2 build and `portable` leaves every product
//! to `gemm` ([`crate::nets::simd::level`]). Each output's summation order depends only on
//! `k` and the build, not on the other rows, so a row's result does not depend on the batch it
//! is in; the two builds differ from each other at float-rounding level (16 partial sums
//! against 8). Used only where the row count is small; everything else stays on `gemm`.
//!
//! The paper-size networks' weights (36 MB for SegDiff / DP) do not fit in cache, so at
//! batch 1 every forward pass streams them from memory; each build prefetches the next
//! block of weight rows while its second block of `x` rows computes on the current one, so
//! the streaming overlaps the arithmetic (DP's paper-size DDIM loop at batch 1: 205 -> 150
//! ms with AVX-512, 313 -> 203 ms with AVX2, AMD EPYC). Prefetching changes no result.

/// Row counts up to this use the AVX2 build: above it `gemm`'s packing pays for itself (at
/// 100 rows, ACT's paper-size decoder, `gemm` was faster; at 50 the kernel still wins).
pub const MAX_ROWS: usize = 64;

/// Row counts up to this use the AVX-512 build: ACT's paper-size forward pass at batch 1
/// (100-row decoder) took 84 ms with it against 106-110 ms on `gemm` (AMD EPYC, AVX-512).
pub const MAX_ROWS_AVX512: usize = 128;

/// Adds `x W^T` to `out` (`rows x n`, row-major, already holding the bias) when the kernel
/// applies (a SIMD build for this CPU and at most [`MAX_ROWS`] rows, [`MAX_ROWS_AVX512`]
/// with AVX-512); returns whether it did.
///
/// `x` is `rows x k` and `w` is `n x k`, both row-major.
pub fn linear_rows(x: &[f32], w: &[f32], out: &mut [f32], rows: usize, n: usize, k: usize) -> bool {
    linear_rows_at(crate::nets::simd::level(), x, w, out, rows, n, k)
}

/// [`linear_rows`] with the build named (a level this CPU lacks is refused, returning
/// false): lets the tests run both builds on the same inputs.
fn linear_rows_at(
    level: crate::nets::simd::Level,
    x: &[f32],
    w: &[f32],
    out: &mut [f32],
    rows: usize,
    n: usize,
    k: usize,
) -> bool {
    use crate::nets::simd::Level;
    let max_rows = if level == Level::Avx512 {
        MAX_ROWS_AVX512
    } else {
        MAX_ROWS
    };
    if rows == 0 || rows > max_rows || k == 0 || level > crate::nets::simd::detected() {
        return false;
    }
    assert!(
        x.len() >= rows * k && w.len() >= n * k && out.len() >= rows * n,
        "linear_rows: buffers too small for {rows}x{k} * ({n}x{k})^T"
    );
    match level {
        Level::Portable => false,
        #[cfg(target_arch = "x86_64")]
        Level::Avx2 => {
            // SAFETY: `detected()` reports AVX2 and FMA (checked above) and the buffer sizes
            // are asserted.
            unsafe { avx2::linear_rows(x, w, out, rows, n, k) };
            true
        }
        #[cfg(target_arch = "x86_64")]
        Level::Avx512 => {
            // SAFETY: `detected()` reports AVX-512F (checked above) and the buffer sizes are
            // asserted.
            unsafe { avx512::linear_rows(x, w, out, rows, n, k) };
            true
        }
        #[cfg(not(target_arch = "x86_64"))]
        _ => false,
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    /// Rows of `x` per register block.
    pub const R: usize = 4;
    /// Rows of `w` per register block. `R * J` accumulators + `J` weight vectors + 1 input
    /// vector = 21 of the 32 vector registers: a 4 x 6 block (31 registers) measured 35%
    /// slower than this one, the compiler spilling accumulators.
    pub const J: usize = 4;

    /// One `RB x JB` block: rows `r0..r0+RB` of `x` against rows `j0..j0+JB` of `w`.
    ///
    /// # Safety
    /// AVX-512F must be available; `x`, `w`, `out` must hold the indexed ranges.
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn block<const RB: usize, const JB: usize>(
        x: *const f32,
        w: *const f32,
        out: *mut f32,
        r0: usize,
        j0: usize,
        n: usize,
        k: usize,
        tail: __mmask16,
        prefetch: bool,
    ) {
        let mut acc = [[_mm512_setzero_ps(); JB]; RB];
        let full = k / 16 * 16;
        let mut kk = 0;
        // The next block of weight rows, fetched while this one computes (it lies right
        // after this block's rows: `w` is row-major).
        let next = w.add((j0 + JB) * k);
        let next_len = n.saturating_sub(j0 + JB).min(J) * k;
        while kk < full {
            if prefetch {
                for j in 0..J {
                    let off = j * k + kk;
                    if off < next_len {
                        _mm_prefetch::<_MM_HINT_T0>(next.add(off) as *const i8);
                    }
                }
            }
            let mut wv = [_mm512_setzero_ps(); JB];
            for (j, v) in wv.iter_mut().enumerate() {
                *v = _mm512_loadu_ps(w.add((j0 + j) * k + kk));
            }
            for (r, row) in acc.iter_mut().enumerate() {
                let xv = _mm512_loadu_ps(x.add((r0 + r) * k + kk));
                for (a, v) in row.iter_mut().zip(&wv) {
                    *a = _mm512_fmadd_ps(xv, *v, *a);
                }
            }
            kk += 16;
        }
        if kk < k {
            let mut wv = [_mm512_setzero_ps(); JB];
            for (j, v) in wv.iter_mut().enumerate() {
                *v = _mm512_maskz_loadu_ps(tail, w.add((j0 + j) * k + kk));
            }
            for (r, row) in acc.iter_mut().enumerate() {
                let xv = _mm512_maskz_loadu_ps(tail, x.add((r0 + r) * k + kk));
                for (a, v) in row.iter_mut().zip(&wv) {
                    *a = _mm512_fmadd_ps(xv, *v, *a);
                }
            }
        }
        if RB == R && JB == J {
            // A full block: the 16 sums in one pass of shuffles (`sum_4x4`).
            let flat: [__m512; 16] = std::array::from_fn(|i| acc[i / J][i % J]);
            let sums = sum_4x4(&flat);
            for r in 0..R {
                let o = out.add((r0 + r) * n + j0);
                let row = match r {
                    0 => _mm512_extractf32x4_ps::<0>(sums),
                    1 => _mm512_extractf32x4_ps::<1>(sums),
                    2 => _mm512_extractf32x4_ps::<2>(sums),
                    _ => _mm512_extractf32x4_ps::<3>(sums),
                };
                _mm_storeu_ps(o, _mm_add_ps(_mm_loadu_ps(o), row));
            }
        } else {
            for (r, row) in acc.iter().enumerate() {
                for (j, a) in row.iter().enumerate() {
                    *out.add((r0 + r) * n + j0 + j) += hsum(*a);
                }
            }
        }
    }

    /// The sum of one accumulator's 16 lanes, in the order [`sum_4x4`] uses for each of
    /// its 16 (so a row's outputs have the same bits whichever block shape computed them):
    /// `q_i = (a_i + a_{i+8}) + (a_{i+4} + a_{i+12})`, then `(q_0 + q_1) + (q_2 + q_3)`.
    ///
    /// # Safety
    /// AVX-512F must be available.
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn hsum(a: __m512) -> f32 {
        let hi = _mm256_castpd_ps(_mm512_extractf64x4_pd::<1>(_mm512_castps_pd(a)));
        let h = _mm256_add_ps(_mm512_castps512_ps256(a), hi);
        let q = _mm_add_ps(_mm256_castps256_ps128(h), _mm256_extractf128_ps::<1>(h));
        // p_0 = q_0 + q_1, p_2 = q_2 + q_3.
        let p = _mm_add_ps(q, _mm_shuffle_ps::<0b10_11_00_01>(q, q));
        _mm_cvtss_f32(_mm_add_ss(p, _mm_movehl_ps(p, p)))
    }

    /// The lane sums of a 4 x 4 block of accumulators (`acc[4 r + j]`), as one vector whose
    /// element `4 r + j` is `acc[4 r + j]`'s sum: 30 shuffles and 15 additions for the 16
    /// sums instead of a full reduction each. Each sum's order is [`hsum`]'s.
    ///
    /// # Safety
    /// AVX-512F must be available.
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn sum_4x4(acc: &[__m512; 16]) -> __m512 {
        // [a.lo256 + a.hi256, b.lo256 + b.hi256]: element i is lane i + lane i + 8.
        let fold256 = |a: __m512, b: __m512| {
            _mm512_add_ps(
                _mm512_shuffle_f32x4::<0x44>(a, b),
                _mm512_shuffle_f32x4::<0xEE>(a, b),
            )
        };
        // 128-bit lanes [c0 + c1, c2 + c3, d0 + d1, d2 + d3].
        let fold128 = |c: __m512, d: __m512| {
            _mm512_add_ps(
                _mm512_shuffle_f32x4::<0x88>(c, d),
                _mm512_shuffle_f32x4::<0xDD>(c, d),
            )
        };
        // Within each 128-bit lane: [e0 + e1, e2 + e3, f0 + f1, f2 + f3].
        let pairs = |e: __m512, f: __m512| {
            _mm512_add_ps(
                _mm512_shuffle_ps::<0x88>(e, f),
                _mm512_shuffle_ps::<0xDD>(e, f),
            )
        };
        // e[j]: 128-bit lane r holds the four partial sums q of acc[4 r + j].
        let e: [__m512; 4] = std::array::from_fn(|j| {
            fold128(
                fold256(acc[j], acc[4 + j]),
                fold256(acc[8 + j], acc[12 + j]),
            )
        });
        pairs(pairs(e[0], e[1]), pairs(e[2], e[3]))
    }

    /// See [`super::linear_rows`].
    ///
    /// # Safety
    /// AVX-512F must be available; `x` holds `rows * k`, `w` `n * k`, `out` `rows * n` values.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn linear_rows(
        x: &[f32],
        w: &[f32],
        out: &mut [f32],
        rows: usize,
        n: usize,
        k: usize,
    ) {
        // Lane i of the last, partial 16 values is loaded when bit i is set.
        let tail: __mmask16 = ((1u32 << (k % 16)) - 1) as __mmask16;
        let (x, w, o) = (x.as_ptr(), w.as_ptr(), out.as_mut_ptr());
        macro_rules! rows_of {
            ($jb:literal, $j0:expr) => {{
                // The next weight block is prefetched during the second row block (the
                // first waits on this block's weights), or the first when there is one.
                let pf_at = if rows > R { R } else { 0 };
                let mut r0 = 0;
                while r0 + R <= rows {
                    block::<R, $jb>(x, w, o, r0, $j0, n, k, tail, r0 == pf_at);
                    r0 += R;
                }
                match rows - r0 {
                    1 => block::<1, $jb>(x, w, o, r0, $j0, n, k, tail, r0 == pf_at),
                    2 => block::<2, $jb>(x, w, o, r0, $j0, n, k, tail, r0 == pf_at),
                    3 => block::<3, $jb>(x, w, o, r0, $j0, n, k, tail, r0 == pf_at),
                    _ => {}
                }
            }};
        }
        let mut j0 = 0;
        while j0 + J <= n {
            rows_of!(4, j0);
            j0 += J;
        }
        match n - j0 {
            1 => rows_of!(1, j0),
            2 => rows_of!(2, j0),
            3 => rows_of!(3, j0),
            _ => {}
        }
    }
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
        prefetch: bool,
    ) {
        let mut acc = [[_mm256_setzero_ps(); JB]; RB];
        let full = k / 8 * 8;
        let mut kk = 0;
        // The next block of weight rows, fetched while this one computes (one cache line of
        // each row every second step: 16 floats).
        let next = w.add((j0 + JB) * k);
        let next_len = n.saturating_sub(j0 + JB).min(J) * k;
        while kk < full {
            if prefetch && kk % 16 == 0 {
                for j in 0..J {
                    let off = j * k + kk;
                    if off < next_len {
                        _mm_prefetch::<_MM_HINT_T0>(next.add(off) as *const i8);
                    }
                }
            }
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
                // As in the AVX-512 build: the next weight block is prefetched during the
                // second row block, or the first when there is one.
                let pf_at = if rows > R { R } else { 0 };
                let mut r0 = 0;
                while r0 + R <= rows {
                    block::<R, $jb>(x, w, o, r0, $j0, n, k, tail, r0 == pf_at);
                    r0 += R;
                }
                match rows - r0 {
                    1 => block::<1, $jb>(x, w, o, r0, $j0, n, k, tail, r0 == pf_at),
                    2 => block::<2, $jb>(x, w, o, r0, $j0, n, k, tail, r0 == pf_at),
                    3 => block::<3, $jb>(x, w, o, r0, $j0, n, k, tail, r0 == pf_at),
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
    fn every_build_matches_the_plain_product_on_every_block_and_tail_shape() {
        use crate::nets::simd::{detected, Level};
        let mut seed = 1u32;
        let mut next = || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (seed >> 8) as f32 / (1u32 << 24) as f32 - 0.5
        };
        let levels: Vec<Level> = [Level::Avx2, Level::Avx512]
            .into_iter()
            .filter(|&l| l <= detected())
            .collect();
        if levels.is_empty() {
            eprintln!("no AVX2 + FMA here: every product goes to gemm, tested elsewhere");
        }
        for &(rows, n, k) in &[
            (1, 1, 1),
            (3, 5, 10),
            (25, 256, 256),
            (7, 10, 33),
            (64, 6, 1024),
            (50, 13, 11),
            (9, 17, 47),
            (5, 7, 16),
            (100, 9, 40),
        ] {
            let x: Vec<f32> = (0..rows * k).map(|_| next()).collect();
            let w: Vec<f32> = (0..n * k).map(|_| next()).collect();
            let b: Vec<f32> = (0..n).map(|_| next()).collect();
            let want = reference(&x, &w, &b, rows, n, k);
            let mut per_level = Vec::new();
            for &level in &levels {
                if level == Level::Avx2 && rows > MAX_ROWS {
                    continue; // gemm's rows
                }
                let mut out: Vec<f32> = (0..rows).flat_map(|_| b.iter().copied()).collect();
                assert!(linear_rows_at(level, &x, &w, &mut out, rows, n, k));
                for (i, (a, e)) in out.iter().zip(&want).enumerate() {
                    assert!(
                        (a - e).abs() <= 1e-5 * (1.0 + e.abs()),
                        "{level:?} {rows}x{n}x{k} at {i}: {a} vs {e}"
                    );
                }
                // A row's result does not depend on the other rows in the call.
                let mut one = b.clone();
                assert!(linear_rows_at(level, &x[..k], &w, &mut one, 1, n, k));
                assert_eq!(&one[..], &out[..n], "{level:?} {rows}x{n}x{k}");
                per_level.push(out);
            }
            // The builds agree with each other to rounding (same inputs, 8 vs 16 partial sums).
            if let [a, b] = &per_level[..] {
                for (i, (p, q)) in a.iter().zip(b).enumerate() {
                    assert!(
                        (p - q).abs() <= 1e-5 * (1.0 + p.abs()),
                        "AVX2 vs AVX-512 {rows}x{n}x{k} at {i}: {p} vs {q}"
                    );
                }
            }
        }
        let mut out = vec![0f32; MAX_ROWS_AVX512 + 1];
        for (level, max) in [(Level::Avx2, MAX_ROWS), (Level::Avx512, MAX_ROWS_AVX512)] {
            let x = vec![0f32; max + 1];
            assert!(
                !linear_rows_at(level, &x, &[0.0], &mut out, max + 1, 1, 1),
                "too many rows for {level:?}"
            );
        }
        assert!(
            !linear_rows_at(Level::Portable, &[1.0], &[1.0], &mut out, 1, 1, 1),
            "the portable build leaves products to gemm"
        );
    }

    #[test]
    fn simd_levels_parse_and_refuse_unknown_values() {
        use crate::nets::simd::Level;
        assert_eq!(Level::parse("avx512").unwrap(), Level::Avx512);
        assert_eq!(Level::parse("avx2").unwrap(), Level::Avx2);
        assert_eq!(Level::parse("portable").unwrap(), Level::Portable);
        let err = Level::parse("AVX-512").unwrap_err().to_string();
        assert!(
            err.contains("\"AVX-512\"") && err.contains("portable, avx2, avx512"),
            "{err}"
        );
    }
}
