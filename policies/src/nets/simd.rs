//! AVX2 and AVX-512 builds of the element-wise and attention kernels, chosen at run time.
//!
//! segbench compiles for the baseline x86-64 target (SSE2, 4 f32 lanes), so the loops the
//! compiler vectorises in [`crate::nets::fused`] and [`crate::nets::attention`] ran at half
//! the width of every CPU we run on (gemm dispatches its own AVX2 kernels; our code did
//! not). `avx2_dispatch!` compiles one kernel body three times, for the baseline, with AVX2
//! and with AVX-512F / VL enabled, and picks the widest the CPU reports. The builds give
//! bit-identical results: the bodies contain no fused multiply-adds (Rust never contracts
//! `a * b + c`), every vectorised loop is element-wise, and sums keep their sequential
//! order; the kernels' tests check that on the same inputs. [`Level`] is the process's
//! choice: what the CPU has, lowered by `SEGBENCH_SIMD` (`portable` forces the baseline
//! builds, for debugging and for comparing; `avx2` caps every kernel at AVX2, which changes
//! bits only in the small-row product, `nets/skinny.rs`, whose builds sum differently).

use std::sync::atomic::{AtomicU8, Ordering};

/// The widest SIMD build a kernel may use, in increasing order of width.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    /// The baseline target's code (SSE2 on x86-64); products go to `gemm`.
    Portable,
    /// AVX2 + FMA builds (8 f32 lanes).
    Avx2,
    /// AVX-512F / VL builds (16 f32 lanes): the small-row product and the element-wise
    /// and attention kernels.
    Avx512,
}

/// `SEGBENCH_SIMD` names no level this build knows.
#[derive(Debug, thiserror::Error)]
#[error("SEGBENCH_SIMD={value:?} is not a SIMD level: accepted values are {accepted} (or unset: use what the CPU has)")]
pub struct UnknownLevel {
    /// The variable's value.
    pub value: String,
    /// The accepted values, comma-separated.
    pub accepted: &'static str,
}

impl Level {
    /// The `SEGBENCH_SIMD` spellings, in [`Level`] order.
    pub const NAMES: &'static str = "portable, avx2, avx512";

    /// Parses a `SEGBENCH_SIMD` value.
    pub fn parse(value: &str) -> Result<Level, UnknownLevel> {
        match value {
            "portable" => Ok(Level::Portable),
            "avx2" => Ok(Level::Avx2),
            "avx512" => Ok(Level::Avx512),
            other => Err(UnknownLevel {
                value: other.to_string(),
                accepted: Level::NAMES,
            }),
        }
    }
}

/// Checks `SEGBENCH_SIMD` (unset is fine); binaries call this before any compute so that a
/// misspelt value is refused instead of silently ignored.
pub fn check_env() -> Result<(), UnknownLevel> {
    match std::env::var("SEGBENCH_SIMD") {
        Ok(v) if !v.is_empty() => Level::parse(&v).map(|_| ()),
        _ => Ok(()),
    }
}

/// The level the kernels run at: what the CPU has ([`detected`]), lowered by
/// `SEGBENCH_SIMD` (a level above the CPU's is capped at it; an unknown value, which
/// [`check_env`] refuses in the binaries, counts as unset). Decided once per process.
pub fn level() -> Level {
    use std::sync::OnceLock;
    static CHOSEN: OnceLock<Level> = OnceLock::new();
    *CHOSEN.get_or_init(|| {
        let asked = std::env::var("SEGBENCH_SIMD")
            .ok()
            .and_then(|v| Level::parse(&v).ok());
        asked.map_or(detected(), |a| a.min(detected()))
    })
}

/// The element-wise builds' switch: 0 not decided yet, else 1 + the [`Level`] they run at.
/// Kept apart from [`level`] so that the tests can flip it ([`force_level`]) while other test
/// threads run: the element-wise builds give the same bits, the small-row product's do not.
static CHOICE: AtomicU8 = AtomicU8::new(0);

fn elementwise_level() -> Level {
    match CHOICE.load(Ordering::Relaxed) {
        1 => Level::Portable,
        2 => Level::Avx2,
        3 => Level::Avx512,
        _ => {
            let l = level();
            CHOICE.store(1 + l as u8, Ordering::Relaxed);
            l
        }
    }
}

/// Whether the AVX2 (or wider) builds of the element-wise and attention kernels run.
#[inline]
pub fn avx2_enabled() -> bool {
    elementwise_level() >= Level::Avx2
}

/// Whether the AVX-512 builds of the element-wise and attention kernels run: the same
/// bodies as the AVX2 builds compiled with AVX-512F / VL, so element-wise loops get 16 lanes
/// (the 8-partial-sum reductions keep their order and their bits).
#[inline]
pub fn avx512_enabled() -> bool {
    elementwise_level() == Level::Avx512
}

/// The widest level this CPU supports.
#[cfg(target_arch = "x86_64")]
pub fn detected() -> Level {
    use std::sync::OnceLock;
    static DETECTED: OnceLock<Level> = OnceLock::new();
    *DETECTED.get_or_init(|| {
        let avx2 = std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma");
        // The AVX-512 builds also enable VL and AVX2 (`avx2_dispatch!`): all must be present.
        if avx2
            && std::is_x86_feature_detected!("avx512f")
            && std::is_x86_feature_detected!("avx512vl")
        {
            Level::Avx512
        } else if avx2 {
            Level::Avx2
        } else {
            Level::Portable
        }
    })
}

/// The widest level this CPU supports.
#[cfg(not(target_arch = "x86_64"))]
pub fn detected() -> Level {
    Level::Portable
}

/// Forces the element-wise builds to `Some(level)` (capped at the CPU's) or back to the
/// process's choice (`None`); for tests that compare the builds. Results are bit-identical
/// at every level, so other threads running kernels meanwhile are unaffected.
#[cfg(test)]
pub fn force_level(level: Option<Level>) {
    CHOICE.store(
        level.map_or(0, |l| 1 + l.min(detected()) as u8),
        Ordering::Relaxed,
    );
}

/// `fn NAME(args) -> RET { BODY }` compiled three times, for the baseline target, with AVX2
/// and with AVX-512, dispatched by [`avx512_enabled`] / [`avx2_enabled`]. Helpers the body calls must be `#[inline(always)]` to be
/// compiled into the AVX2 build.
macro_rules! avx2_dispatch {
    ($(#[$meta:meta])* $vis:vis fn $name:ident $(<$g:ident: $bound:path>)? ($($arg:ident: $ty:ty),* $(,)?) -> $ret:ty $body:block) => {
        $(#[$meta])*
        $vis fn $name $(<$g: $bound>)? ($($arg: $ty),*) -> $ret {
            #[inline(always)]
            fn body $(<$g: $bound>)? ($($arg: $ty),*) -> $ret $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                unsafe fn avx2 $(<$g: $bound>)? ($($arg: $ty),*) -> $ret {
                    body $(::<$g>)? ($($arg),*)
                }
                #[target_feature(enable = "avx512f,avx512vl,avx2")]
                unsafe fn avx512 $(<$g: $bound>)? ($($arg: $ty),*) -> $ret {
                    body $(::<$g>)? ($($arg),*)
                }
                if $crate::nets::simd::avx512_enabled() {
                    // SAFETY: `avx512_enabled` checked that this CPU supports AVX-512F.
                    return unsafe { avx512 $(::<$g>)? ($($arg),*) };
                }
                if $crate::nets::simd::avx2_enabled() {
                    // SAFETY: `avx2_enabled` checked that this CPU supports AVX2.
                    return unsafe { avx2 $(::<$g>)? ($($arg),*) };
                }
            }
            body $(::<$g>)? ($($arg),*)
        }
    };
}

pub(crate) use avx2_dispatch;

/// Eight lanes, copied into a local array: the compiler cannot prove that two slices of
/// the same buffers never overlap once these helpers are inlined, and without that proof
/// it leaves short unrolled loops scalar; on a local array it emits one SIMD op.
#[inline(always)]
pub(crate) fn lanes(x: &[f32]) -> [f32; 8] {
    let mut out = [0f32; 8];
    out.copy_from_slice(x);
    out
}

/// Folds eight partial sums in a fixed order.
#[inline(always)]
fn fold8(acc: [f32; 8]) -> f32 {
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]))
}

/// `sum_i f(a_i, b_i)` over two equally long slices with eight partial sums in a fixed order:
/// a reduction the compiler vectorises (it never reassociates a sequential f32 sum), with
/// the same bits in both builds.
#[inline(always)]
pub fn sum_pairs(a: &[f32], b: &[f32], f: impl Fn(f32, f32) -> f32) -> f32 {
    let mut acc = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(&x, &y)| f(x, y))
        .sum();
    for (x, y) in ca.zip(cb) {
        let (x, y) = (lanes(x), lanes(y));
        for i in 0..8 {
            acc[i] += f(x[i], y[i]);
        }
    }
    fold8(acc) + tail
}

/// `sum_i f(a_i)` with eight partial sums (as [`sum_pairs`]).
#[inline(always)]
pub fn sum_map(a: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    sum_pairs(a, a, |x, _| f(x))
}

/// `a . b` (as [`sum_pairs`]).
#[inline(always)]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    sum_pairs(a, b, |x, y| x * y)
}

/// `y += a x`.
#[inline(always)]
pub fn axpy(y: &mut [f32], a: f32, x: &[f32]) {
    let mut cy = y.chunks_exact_mut(8);
    let mut cx = x.chunks_exact(8);
    for (yc, xc) in (&mut cy).zip(&mut cx) {
        let (mut yv, xv) = (lanes(yc), lanes(xc));
        for i in 0..8 {
            yv[i] += a * xv[i];
        }
        yc.copy_from_slice(&yv);
    }
    for (yi, xi) in cy.into_remainder().iter_mut().zip(cx.remainder()) {
        *yi += a * xi;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::fused;
    use candle_core::{Device, Tensor, Var};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// Every dispatched kernel's value and gradient, as bits.
    fn run_kernels(x: &Var, w: &Var, b: &Var) -> Vec<Vec<u32>> {
        let (xt, wt, bt) = (x.as_tensor(), w.as_tensor(), b.as_tensor());
        let ln = fused::layer_norm(xt, wt, bt, 1e-5, true).unwrap();
        let act = (fused::gelu(&ln).unwrap() + fused::mish(xt).unwrap()).unwrap();
        let biased = fused::add_bias(&act, bt).unwrap();
        let (bs, t, d) = xt.dims3().unwrap();
        let qkv = Tensor::cat(&[&biased, xt, &ln], 2).unwrap();
        let att = crate::nets::attention::self_attention(&qkv, 4, None).unwrap();
        let loss = (att.sqr().unwrap().sum_all().unwrap() + biased.sum_all().unwrap()).unwrap();
        let grads = loss.backward().unwrap();
        let bits = |t: &Tensor| -> Vec<u32> {
            t.flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
                .iter()
                .map(|v| v.to_bits())
                .collect()
        };
        assert_eq!((bs, t, d), (3, 10, 32));
        let mut out = vec![bits(&att), bits(&biased)];
        for v in [x, w, b] {
            out.push(bits(grads.get(v.as_tensor()).unwrap()));
        }
        out
    }

    #[test]
    fn every_build_gives_the_portable_builds_bits() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let dev = Device::Cpu;
        let var = |rng: &mut ChaCha8Rng, dims: &[usize]| {
            Var::from_tensor(&crate::common::random::randn(rng, dims, &dev).unwrap()).unwrap()
        };
        // Width 32 (4 heads of 8) plus odd tails are covered by the kernels' own tests.
        let (x, w, b) = (
            var(&mut rng, &[3, 10, 32]),
            var(&mut rng, &[32]),
            var(&mut rng, &[32]),
        );
        force_level(Some(Level::Portable));
        let portable = run_kernels(&x, &w, &b);
        let mut compared = 0;
        for l in [Level::Avx2, Level::Avx512] {
            if l > detected() {
                eprintln!("no {l:?} on this CPU: that build is not compared");
                continue;
            }
            force_level(Some(l));
            assert_eq!(elementwise_level(), l);
            let wide = run_kernels(&x, &w, &b);
            assert_eq!(portable.len(), wide.len());
            for (i, (p, a)) in portable.iter().zip(&wide).enumerate() {
                assert!(
                    p == a,
                    "output {i} differs between the portable and {l:?} builds"
                );
            }
            compared += 1;
        }
        force_level(None);
        eprintln!("compared {compared} SIMD build(s) with the portable one");
    }
}
