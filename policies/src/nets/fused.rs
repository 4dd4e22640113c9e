//! Fused CPU kernels with single-pass backward for the element-wise hot spots of training.
//!
//! candle differentiates composite ops node by node, and every node's backward allocates a
//! zero gradient and adds into it; a bias add's backward is a scalar column reduction; GELU's
//! backward is eight tensor ops. Profiling the paper transformer's training step showed
//! these element-wise chains cost more than the matrix products. Each function here runs
//! one custom op on the CPU (f32, contiguous) whose backward is a second custom op doing the
//! whole derivative in one pass, and falls back to candle's composite ops on other devices,
//! so the CUDA build works unchanged. Forward values equal candle's kernels up to float
//! rounding (GELU's `erf` is a 2e-6-accurate polynomial instead of libm's); tests compare
//! values and gradients against the composite references.

use candle_core::{
    bail, CpuStorage, CustomOp1, CustomOp2, CustomOp3, DType, Layout, Shape, Tensor, D,
};

use crate::common::error::Result;
use crate::nets::simd::{self, avx2_dispatch};
use crate::nets::vexp;

const INV_SQRT_2PI: f32 = 0.398_942_3;

/// The f32 values of a contiguous CPU tensor (shared by the custom ops here and in
/// `attention/`); other dtypes and strided layouts are errors naming `op`.
pub(crate) fn slice<'a>(s: &'a CpuStorage, l: &Layout, op: &str) -> candle_core::Result<&'a [f32]> {
    let v = match s {
        CpuStorage::F32(v) => v,
        _ => bail!("{op}: only f32 tensors are supported"),
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => bail!("{op}: input must be contiguous"),
    }
}

fn last_dim(l: &Layout, op: &str) -> candle_core::Result<usize> {
    match l.dims().last() {
        Some(&d) if d > 0 => Ok(d),
        _ => bail!("{op}: needs a non-empty last dimension, got {:?}", l.dims()),
    }
}

fn same_shape(a: &Layout, b: &Layout, op: &str) -> candle_core::Result<()> {
    if a.dims() != b.dims() {
        bail!("{op}: shape mismatch {:?} vs {:?}", a.dims(), b.dims());
    }
    Ok(())
}

fn fused(t: &Tensor) -> bool {
    t.device().is_cpu() && t.dtype() == DType::F32
}

/// `erf(x)` by Abramowitz & Stegun 7.1.28 (Hastings): `1 - (1 + a1 x + ... + a6 x^6)^-16`
/// for `x >= 0`, odd extension; absolute error 3e-7 in exact arithmetic, below 2e-6 in f32
/// (the 16th power amplifies rounding), far inside what training notices. Unlike libm's
/// `erff` it has no branches or calls, so the compiler vectorises the GELU loops.
#[inline(always)]
fn erf(x: f32) -> f32 {
    const A: [f32; 6] = [
        0.070_523_08,
        0.042_282_01,
        0.009_270_527,
        0.000_152_014_3,
        0.000_276_567_2,
        0.000_043_063_8,
    ];
    let z = x.abs();
    let p = 1.0 + z * (A[0] + z * (A[1] + z * (A[2] + z * (A[3] + z * (A[4] + z * A[5])))));
    let p2 = p * p;
    let p4 = p2 * p2;
    let p8 = p4 * p4;
    (1.0 - 1.0 / (p8 * p8)).copysign(x)
}

/// The standard normal CDF.
#[inline(always)]
fn cdf(x: f32) -> f32 {
    0.5 * (1.0 + erf(x * std::f32::consts::FRAC_1_SQRT_2))
}

// ---------------------------------------------------------------- element-wise activations

/// An element-wise activation with its derivative, run as one fused op forward ([`Act`]) and
/// one backward ([`ActGrad`]: `grad * f'(x)`), both monomorphised per activation.
trait Activation: Send + Sync + 'static {
    /// Name of the forward op.
    const NAME: &'static str;
    /// Name of the backward op.
    const GRAD_NAME: &'static str;
    /// `f(x)`.
    fn value(x: f32) -> f32;
    /// `f'(x)`.
    fn derivative(x: f32) -> f32;
}

struct Act<A: Activation>(std::marker::PhantomData<A>);
struct ActGrad<A: Activation>(std::marker::PhantomData<A>);

impl<A: Activation> Act<A> {
    fn new() -> Self {
        Act(std::marker::PhantomData)
    }
}

impl<A: Activation> CustomOp1 for Act<A> {
    fn name(&self) -> &'static str {
        A::NAME
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = slice(s, l, self.name())?;
        Ok((CpuStorage::F32(act_forward::<A>(x)), l.shape().clone()))
    }
    fn bwd(
        &self,
        arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let op = ActGrad::<A>(std::marker::PhantomData);
        Ok(Some(arg.apply_op2_no_bwd(&grad.contiguous()?, &op)?))
    }
}

impl<A: Activation> CustomOp2 for ActGrad<A> {
    fn name(&self) -> &'static str {
        A::GRAD_NAME
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        same_shape(l1, l2, self.name())?;
        let x = slice(s1, l1, self.name())?;
        let g = slice(s2, l2, self.name())?;
        Ok((CpuStorage::F32(act_backward::<A>(x, g)), l1.shape().clone()))
    }
}

avx2_dispatch! {
    /// `f(x)` element-wise.
    fn act_forward<A: Activation>(x: &[f32]) -> Vec<f32> {
        // Index loops into a filled buffer, not `collect`: `collect` runs in a separate
        // generic function that is neither inlined here nor vectorised (perf, session 13).
        let mut y = vec![0f32; x.len()];
        for (yi, &v) in y.iter_mut().zip(x) {
            *yi = A::value(v);
        }
        y
    }
}

avx2_dispatch! {
    /// `g * f'(x)` element-wise.
    fn act_backward<A: Activation>(x: &[f32], g: &[f32]) -> Vec<f32> {
        let mut y = vec![0f32; x.len()];
        for ((yi, &v), &gv) in y.iter_mut().zip(x).zip(g) {
            *yi = gv * A::derivative(v);
        }
        y
    }
}

/// Exact (erf) GELU, `x * Phi(x)`.
struct Gelu;

impl Activation for Gelu {
    const NAME: &'static str = "segbench-gelu";
    const GRAD_NAME: &'static str = "segbench-gelu-grad";
    #[inline(always)]
    fn value(x: f32) -> f32 {
        x * cdf(x)
    }
    #[inline(always)]
    fn derivative(x: f32) -> f32 {
        // x phi(x) is below 1e-80 past |x| = 20; the clamp keeps x^2 finite (NaN passes).
        let xg = x.clamp(-20.0, 20.0);
        cdf(x) + xg * vexp::exp(-0.5 * xg * xg) * INV_SQRT_2PI
    }
}

/// Exact (erf) GELU, `x * Phi(x)`.
pub fn gelu(x: &Tensor) -> Result<Tensor> {
    if fused(x) {
        Ok(x.contiguous()?.apply_op1(Act::<Gelu>::new())?)
    } else {
        Ok(x.gelu_erf()?)
    }
}

/// `tanh(softplus(x))` and `sigmoid(x)` from one exponential: with `e = e^x` and
/// `n = e (e + 2) = (1 + e)^2 - 1`, `tanh(ln(1 + e)) = n / (n + 2)`. The exponent is capped
/// at 20, where the tanh is 1 in f32 (and `n` stays finite); a NaN stays NaN.
#[inline(always)]
fn mish_parts(x: f32) -> (f32, f32, f32) {
    let e = vexp::exp(if x > 20.0 { 20.0 } else { x });
    let n = e * (e + 2.0);
    let t = n / (n + 2.0);
    // 1 - t^2 = 4 (n + 1) / (n + 2)^2, without the cancellation of 1 - t * t near t = 1.
    let one_minus_t2 = 4.0 * (n + 1.0) / ((n + 2.0) * (n + 2.0));
    (t, one_minus_t2, e / (1.0 + e))
}

/// Mish, `x * tanh(softplus(x))`, as one exponential per element ([`mish_parts`]).
struct Mish;

impl Activation for Mish {
    const NAME: &'static str = "segbench-mish";
    const GRAD_NAME: &'static str = "segbench-mish-grad";
    #[inline(always)]
    fn value(x: f32) -> f32 {
        // Below -100 the value is ~-1e-42; clamping keeps x * t from reaching x * 1e-38.
        let (t, _, _) = mish_parts(x);
        (if x < -100.0 { -100.0 } else { x }) * t
    }
    #[inline(always)]
    fn derivative(x: f32) -> f32 {
        // d/dx x tanh(sp(x)) = tanh(sp) + x (1 - tanh(sp)^2) sigmoid(x); the second term is
        // below 1e-15 outside [-100, 20], where the clamp keeps it from growing with x.
        let (t, one_minus_t2, sig) = mish_parts(x);
        t + x.clamp(-100.0, 20.0) * one_minus_t2 * sig
    }
}

/// Mish, `x * tanh(softplus(x))`, numerically stable for large `|x|`.
pub fn mish(x: &Tensor) -> Result<Tensor> {
    if fused(x) {
        return Ok(x.contiguous()?.apply_op1(Act::<Mish>::new())?);
    }
    // Composite fallback: capping the exponent at 20, where tanh(softplus) is 1 in f32,
    // avoids overflow and NaN gradients.
    let sp = (x.clamp(f32::NEG_INFINITY, 20f32)?.exp()? + 1.0)?.log()?;
    Ok((x * sp.tanh()?)?)
}

// ---------------------------------------------------------------- bias add

struct AddBias;
struct SumRows;

avx2_dispatch! {
    /// `x + b` with `b` added to every row of `x` (rows of `b.len()`).
    fn add_rows(x: &[f32], b: &[f32]) -> Vec<f32> {
        let mut y = vec![0f32; x.len()];
        for (yrow, row) in y.chunks_exact_mut(b.len()).zip(x.chunks_exact(b.len())) {
            for ((yi, a), c) in yrow.iter_mut().zip(row).zip(b) {
                *yi = a + c;
            }
        }
        y
    }
}

impl CustomOp2 for AddBias {
    fn name(&self) -> &'static str {
        "segbench-add-bias"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let n = last_dim(l1, self.name())?;
        if l2.dims() != [n] {
            bail!(
                "{}: bias {:?} does not match last dim {n}",
                self.name(),
                l2.dims()
            );
        }
        let x = slice(s1, l1, self.name())?;
        let b = slice(s2, l2, self.name())?;
        Ok((CpuStorage::F32(add_rows(x, b)), l1.shape().clone()))
    }
    fn bwd(
        &self,
        _x: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let g = grad.contiguous()?;
        let gb = g.apply_op1_no_bwd(&SumRows)?;
        Ok((Some(g), Some(gb)))
    }
}

impl CustomOp1 for SumRows {
    fn name(&self) -> &'static str {
        "segbench-sum-rows"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let n = last_dim(l, self.name())?;
        let g = slice(s, l, self.name())?;
        let mut acc = vec![0f32; n];
        for row in g.chunks_exact(n) {
            for (a, v) in acc.iter_mut().zip(row) {
                *a += v;
            }
        }
        Ok((CpuStorage::F32(acc), Shape::from(n)))
    }
}

/// `x + b` with `b` of shape `(x.last_dim,)` broadcast over the leading dimensions.
pub fn add_bias(x: &Tensor, b: &Tensor) -> Result<Tensor> {
    if fused(x) && fused(b) {
        Ok(x.contiguous()?.apply_op2(&b.contiguous()?, AddBias)?)
    } else {
        Ok(x.broadcast_add(b)?)
    }
}

// ---------------------------------------------------------------- Linear

struct LinearOp;

impl CustomOp3 for LinearOp {
    fn name(&self) -> &'static str {
        "segbench-linear"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let k = last_dim(l1, self.name())?;
        let n = match l2.dims() {
            [n, kk] if *kk == k => *n,
            other => bail!(
                "{}: weight {other:?} does not match input width {k}",
                self.name()
            ),
        };
        if l3.dims() != [n] {
            bail!(
                "{}: bias {:?} does not match output width {n}",
                self.name(),
                l3.dims()
            );
        }
        let x = slice(s1, l1, self.name())?;
        let w = slice(s2, l2, self.name())?;
        let b = slice(s3, l3, self.name())?;
        let rows = x.len() / k;
        // Start from the bias in every row and accumulate x W^T on top: one pass over the output.
        let mut out = Vec::with_capacity(rows * n);
        for _ in 0..rows {
            out.extend_from_slice(b);
        }
        // Few rows (inference): a dot-product kernel that does not repack W (see skinny).
        if rows > 0 && n > 0 && !crate::nets::skinny::linear_rows(x, w, &mut out, rows, n, k) {
            let threads = candle_core::utils::get_num_threads();
            let par = if threads > 1 {
                gemm::Parallelism::Rayon(threads)
            } else {
                gemm::Parallelism::None
            };
            // SAFETY: dst is rows x n (row stride n), lhs rows x k (row stride k) and rhs the
            // k x n view W^T of the n x k row-major weight (element (i, j) at j * k + i), all
            // in bounds of their buffers; gemm computes dst = 1 * dst + 1 * lhs * rhs.
            unsafe {
                gemm::gemm(
                    rows,
                    n,
                    k,
                    out.as_mut_ptr(),
                    1,
                    n as isize,
                    true,
                    x.as_ptr(),
                    1,
                    k as isize,
                    w.as_ptr(),
                    k as isize,
                    1,
                    1.0f32,
                    1.0f32,
                    false,
                    false,
                    false,
                    par,
                );
            }
        }
        let mut dims = l1.dims().to_vec();
        if let Some(last) = dims.last_mut() {
            *last = n;
        }
        Ok((CpuStorage::F32(out), Shape::from(dims)))
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (n, k) = w.dims2()?;
        let rows = x.elem_count() / k;
        let g = grad.contiguous()?.reshape((rows, n))?;
        let x2 = x.detach().reshape((rows, k))?;
        let gx = g.matmul(&w.detach())?.reshape(x.shape())?;
        let gw = g.t()?.matmul(&x2)?;
        let gb = g.apply_op1_no_bwd(&SumRows)?;
        Ok((Some(gx), Some(gw), Some(gb)))
    }
}

/// `x W^T + b` over the last dimension of `x` (any rank), as one graph node: no reshape,
/// transpose or broadcast nodes whose backward passes would each re-touch the activations.
pub fn linear(x: &Tensor, weight: &Tensor, bias: &Tensor) -> Result<Tensor> {
    if fused(x) && fused(weight) && fused(bias) {
        return Ok(x.contiguous()?.apply_op3(
            &weight.contiguous()?,
            &bias.contiguous()?,
            LinearOp,
        )?);
    }
    let (n, k) = weight.dims2()?;
    let dims = x.dims();
    let rows = x.elem_count() / k.max(1);
    let y = x
        .reshape((rows, k))?
        .matmul(&weight.t()?)?
        .broadcast_add(bias)?;
    let mut out = dims.to_vec();
    if let Some(last) = out.last_mut() {
        *last = n;
    }
    Ok(y.reshape(out)?)
}

// ---------------------------------------------------------------- dropout

/// Multiplies by `scale` where `keep` is 1 and by 0 elsewhere; its own backward (the same
/// product on the gradient), so the mask is never a graph input that gets a gradient.
struct DropoutOp {
    keep: std::sync::Arc<Vec<u8>>,
    scale: f32,
}

impl DropoutOp {
    fn apply(&self, x: &[f32]) -> Vec<f32> {
        x.iter()
            .zip(self.keep.iter())
            .map(|(&v, &k)| v * f32::from(k) * self.scale)
            .collect()
    }
}

impl CustomOp1 for DropoutOp {
    fn name(&self) -> &'static str {
        "segbench-dropout"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = slice(s, l, self.name())?;
        if x.len() != self.keep.len() {
            bail!(
                "{}: mask has {} entries for {} values",
                self.name(),
                self.keep.len(),
                x.len()
            );
        }
        Ok((CpuStorage::F32(self.apply(x)), l.shape().clone()))
    }
    fn bwd(
        &self,
        _arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let op = DropoutOp {
            keep: self.keep.clone(),
            scale: self.scale,
        };
        Ok(Some(grad.contiguous()?.apply_op1_no_bwd(&op)?))
    }
}

/// Inverted dropout of `x` with the given keep flags (one per element, see
/// `common::random::dropout_keep`) and keep scale `1 / (1 - p)`.
pub fn dropout(x: &Tensor, keep: Vec<u8>, scale: f32) -> Result<Tensor> {
    if keep.len() != x.elem_count() {
        return Err(crate::common::error::EngineError::shape(
            "dropout keep flags",
            x.elem_count(),
            keep.len(),
        ));
    }
    if fused(x) {
        let op = DropoutOp {
            keep: std::sync::Arc::new(keep),
            scale,
        };
        return Ok(x.contiguous()?.apply_op1(op)?);
    }
    let mask: Vec<f32> = keep.into_iter().map(|k| f32::from(k) * scale).collect();
    let mask = Tensor::from_vec(mask, x.dims(), x.device())?;
    Ok((x * mask)?)
}

// ---------------------------------------------------------------- LayerNorm

struct Ln {
    eps: f32,
}
struct LnGradX {
    eps: f32,
}
struct LnGradWb {
    eps: f32,
}

/// Per-row mean and 1/std.
#[inline(always)]
fn row_stats(row: &[f32], eps: f32) -> (f32, f32) {
    let d = row.len() as f32;
    let mean = simd::sum_map(row, |v| v) / d;
    let var = simd::sum_map(row, |v| (v - mean) * (v - mean)) / d;
    (mean, 1.0 / (var + eps).sqrt())
}

avx2_dispatch! {
    /// Layer norm of the rows of `x` (rows of `w.len()`), scaled by `w` and shifted by `b`.
    fn ln_forward(x: &[f32], w: &[f32], b: &[f32], eps: f32) -> Vec<f32> {
        let mut y = vec![0f32; x.len()];
        for (yrow, row) in y.chunks_exact_mut(w.len()).zip(x.chunks_exact(w.len())) {
            let (mean, rstd) = row_stats(row, eps);
            for ((yi, v), (wv, bv)) in yrow.iter_mut().zip(row).zip(w.iter().zip(b)) {
                *yi = (v - mean) * rstd * wv + bv;
            }
        }
        y
    }
}

avx2_dispatch! {
    /// The input gradient of [`ln_forward`] for output gradient `g`.
    fn ln_grad_x(x: &[f32], w: &[f32], g: &[f32], eps: f32) -> Vec<f32> {
        let d = w.len();
        let mut out = vec![0f32; x.len()];
        let mut gxhat = vec![0f32; d];
        for ((orow, row), grow) in out.chunks_exact_mut(d).zip(x.chunks_exact(d)).zip(g.chunks_exact(d)) {
            let (mean, rstd) = row_stats(row, eps);
            // gx = rstd * (gxhat - mean(gxhat) - xhat * mean(gxhat * xhat)), gxhat = g * w.
            for ((gh, gv), wv) in gxhat.iter_mut().zip(grow).zip(w) {
                *gh = gv * wv;
            }
            let m1 = simd::sum_map(&gxhat, |gh| gh) / d as f32;
            let m2 = simd::sum_pairs(&gxhat, row, |gh, v| gh * (v - mean) * rstd) / d as f32;
            for ((oi, gh), v) in orow.iter_mut().zip(&gxhat).zip(row) {
                *oi = rstd * (gh - m1 - (v - mean) * rstd * m2);
            }
        }
        out
    }
}

avx2_dispatch! {
    /// The weight and bias gradients of [`ln_forward`], `(2, d)`: rows `sum g * xhat`, `sum g`.
    fn ln_grad_wb(x: &[f32], g: &[f32], d: usize, eps: f32) -> Vec<f32> {
        let mut out = vec![0f32; 2 * d];
        let (gw, gb) = out.split_at_mut(d);
        for (row, grow) in x.chunks_exact(d).zip(g.chunks_exact(d)) {
            let (mean, rstd) = row_stats(row, eps);
            for j in 0..d {
                gw[j] += grow[j] * (row[j] - mean) * rstd;
                gb[j] += grow[j];
            }
        }
        out
    }
}

impl CustomOp3 for Ln {
    fn name(&self) -> &'static str {
        "segbench-layer-norm"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let d = last_dim(l1, self.name())?;
        if l2.dims() != [d] || l3.dims() != [d] {
            bail!("{}: weight/bias must be ({d},)", self.name());
        }
        let x = slice(s1, l1, self.name())?;
        let w = slice(s2, l2, self.name())?;
        let b = slice(s3, l3, self.name())?;
        Ok((
            CpuStorage::F32(ln_forward(x, w, b, self.eps)),
            l1.shape().clone(),
        ))
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let g = grad.contiguous()?;
        let gx = x.apply_op3_no_bwd(w, &g, &LnGradX { eps: self.eps })?;
        let gwb = x.apply_op2_no_bwd(&g, &LnGradWb { eps: self.eps })?;
        Ok((Some(gx), Some(gwb.get(0)?), Some(gwb.get(1)?)))
    }
}

impl CustomOp3 for LnGradX {
    fn name(&self) -> &'static str {
        "segbench-layer-norm-grad-x"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        same_shape(l1, l3, self.name())?;
        let d = last_dim(l1, self.name())?;
        let x = slice(s1, l1, self.name())?;
        let w = slice(s2, l2, self.name())?;
        let g = slice(s3, l3, self.name())?;
        if w.len() != d {
            bail!(
                "{}: weight {:?} does not match width {d}",
                self.name(),
                l2.dims()
            );
        }
        let out = ln_grad_x(x, w, g, self.eps);
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

impl CustomOp2 for LnGradWb {
    fn name(&self) -> &'static str {
        "segbench-layer-norm-grad-wb"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        same_shape(l1, l2, self.name())?;
        let d = last_dim(l1, self.name())?;
        let x = slice(s1, l1, self.name())?;
        let g = slice(s2, l2, self.name())?;
        let out = ln_grad_wb(x, g, d, self.eps);
        Ok((CpuStorage::F32(out), Shape::from((2, d))))
    }
}

/// Layer normalisation over the last dimension with affine `weight` and `bias`.
/// `train` selects a differentiable path off the CPU (candle's fused kernel is not).
pub fn layer_norm(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    eps: f64,
    train: bool,
) -> Result<Tensor> {
    if fused(x) && fused(weight) && fused(bias) {
        return Ok(x
            .contiguous()?
            .apply_op3(weight, bias, Ln { eps: eps as f32 })?);
    }
    if !train && x.is_contiguous() {
        return Ok(candle_nn::ops::layer_norm(x, weight, bias, eps as f32)?);
    }
    let mean = x.mean_keepdim(D::Minus1)?;
    let xc = x.broadcast_sub(&mean)?;
    let var = xc.sqr()?.mean_keepdim(D::Minus1)?;
    let xn = xc.broadcast_div(&(var + eps)?.sqrt()?)?;
    Ok(xn.broadcast_mul(weight)?.broadcast_add(bias)?)
}

// ---------------------------------------------------------------- softmax

struct Softmax;
struct SoftmaxGrad;

impl CustomOp1 for Softmax {
    fn name(&self) -> &'static str {
        "segbench-softmax"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let n = last_dim(l, self.name())?;
        let x = slice(s, l, self.name())?;
        let mut y = Vec::with_capacity(x.len());
        for row in x.chunks_exact(n) {
            let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let start = y.len();
            // Exponentials first, then their sum: two loops the compiler vectorises.
            y.extend(row.iter().map(|&v| vexp::exp(v - max)));
            let sum: f32 = y[start..].iter().sum();
            let inv = 1.0 / sum;
            for v in &mut y[start..] {
                *v *= inv;
            }
        }
        Ok((CpuStorage::F32(y), l.shape().clone()))
    }
    fn bwd(
        &self,
        _arg: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        Ok(Some(
            res.apply_op2_no_bwd(&grad.contiguous()?, &SoftmaxGrad)?,
        ))
    }
}

impl CustomOp2 for SoftmaxGrad {
    fn name(&self) -> &'static str {
        "segbench-softmax-grad"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        same_shape(l1, l2, self.name())?;
        let n = last_dim(l1, self.name())?;
        let y = slice(s1, l1, self.name())?;
        let g = slice(s2, l2, self.name())?;
        let mut out = Vec::with_capacity(y.len());
        for (yr, gr) in y.chunks_exact(n).zip(g.chunks_exact(n)) {
            let dot: f32 = yr.iter().zip(gr).map(|(a, b)| a * b).sum();
            out.extend(yr.iter().zip(gr).map(|(a, b)| a * (b - dot)));
        }
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

/// Softmax over the last dimension. `train` selects a differentiable path off the CPU.
pub fn softmax_last(x: &Tensor, train: bool) -> Result<Tensor> {
    if fused(x) {
        Ok(x.contiguous()?.apply_op1(Softmax)?)
    } else if train {
        Ok(candle_nn::ops::softmax(x, D::Minus1)?)
    } else {
        Ok(candle_nn::ops::softmax_last_dim(x)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::common::random::randn;
    use candle_core::{Device, Var};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
    }

    /// Value and gradient of `f_fused` and `f_ref` at `x`, under the loss sum(f(x) * r).
    fn check(
        f_fused: impl Fn(&Tensor) -> Tensor,
        f_ref: impl Fn(&Tensor) -> Tensor,
        shape: &[usize],
        scale: f64,
        tol: f32,
    ) {
        let dev = Device::Cpu;
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let x0 = (randn(&mut rng, shape, &dev).unwrap() * scale).unwrap();
        let r = randn(&mut rng, shape, &dev).unwrap();
        let xa = Var::from_tensor(&x0).unwrap();
        let xb = Var::from_tensor(&x0.copy().unwrap()).unwrap();
        let ya = f_fused(xa.as_tensor());
        let yb = f_ref(xb.as_tensor());
        assert!(max_diff(&ya, &yb) < tol, "value {}", max_diff(&ya, &yb));
        let ga = (ya * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let gb = (yb * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let (ga, gb) = (
            ga.get(xa.as_tensor()).unwrap(),
            gb.get(xb.as_tensor()).unwrap(),
        );
        assert!(max_diff(ga, gb) < tol, "grad {}", max_diff(ga, gb));
    }

    #[test]
    fn erf_accuracy() {
        let mut worst = 0f32;
        for i in -80_000..=80_000 {
            let x = i as f32 * 1e-4;
            worst = worst.max((erf(x) - candle_core::cpu::erf::erf_f32(x)).abs());
        }
        assert!(worst < 2e-6, "{worst}");
        assert_eq!(erf(f32::INFINITY), 1.0);
        assert_eq!(erf(-30.0), -1.0);
    }

    #[test]
    fn gelu_matches_candle() {
        check(
            |x| gelu(x).unwrap(),
            |x| x.gelu_erf().unwrap(),
            &[7, 33],
            3.0,
            1e-5,
        );
    }

    #[test]
    fn mish_matches_composite() {
        let reference = |x: &Tensor| {
            let sp = (x.exp().unwrap() + 1.0).unwrap().log().unwrap();
            (x * sp.tanh().unwrap()).unwrap()
        };
        check(|x| mish(x).unwrap(), reference, &[5, 40], 3.0, 1e-5);
        let big = Tensor::new(&[100f32, -100.0], &Device::Cpu).unwrap();
        let v = mish(&big).unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(v[0], 100.0);
        assert!(v[1].abs() < 1e-6);
    }

    #[test]
    fn softmax_matches_candle() {
        check(
            |x| softmax_last(x, true).unwrap(),
            |x| candle_nn::ops::softmax(x, D::Minus1).unwrap(),
            &[2, 3, 4, 9],
            4.0,
            1e-6,
        );
    }

    #[test]
    fn layer_norm_and_bias_match_composite() {
        let dev = Device::Cpu;
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let d = 24;
        let w0 = randn(&mut rng, &[d], &dev).unwrap();
        let b0 = randn(&mut rng, &[d], &dev).unwrap();
        let x0 = (randn(&mut rng, &[6, 5, d], &dev).unwrap() * 2.0).unwrap();
        let r = randn(&mut rng, &[6, 5, d], &dev).unwrap();
        let run = |fused_path: bool| {
            let (w, b, x) = (
                Var::from_tensor(&w0.copy().unwrap()).unwrap(),
                Var::from_tensor(&b0.copy().unwrap()).unwrap(),
                Var::from_tensor(&x0.copy().unwrap()).unwrap(),
            );
            let y = if fused_path {
                let h = layer_norm(&x, &w, &b, 1e-5, true).unwrap();
                add_bias(&h, &b).unwrap()
            } else {
                let mean = x.mean_keepdim(D::Minus1).unwrap();
                let xc = x.broadcast_sub(&mean).unwrap();
                let var = xc.sqr().unwrap().mean_keepdim(D::Minus1).unwrap();
                let xn = xc
                    .broadcast_div(&(var + 1e-5).unwrap().sqrt().unwrap())
                    .unwrap();
                let h = xn.broadcast_mul(&w).unwrap().broadcast_add(&b).unwrap();
                h.broadcast_add(&b).unwrap()
            };
            let g = (&y * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let grads: Vec<Tensor> = [&x, &w, &b]
                .iter()
                .map(|v| g.get(v.as_tensor()).unwrap().clone())
                .collect();
            (y, grads)
        };
        let (ya, ga) = run(true);
        let (yb, gb) = run(false);
        assert!(max_diff(&ya, &yb) < 1e-5);
        for (i, (a, b)) in ga.iter().zip(&gb).enumerate() {
            assert!(max_diff(a, b) < 1e-4, "grad {i}: {}", max_diff(a, b));
        }
    }

    #[test]
    fn dropout_matches_mask_product() {
        let dev = Device::Cpu;
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let x0 = randn(&mut rng, &[3, 7], &dev).unwrap();
        let keep = crate::common::random::dropout_keep(&mut rng, 21, 0.4).unwrap();
        let mask: Vec<f32> = keep.iter().map(|&k| f32::from(k) / 0.6).collect();
        let mask = Tensor::from_vec(mask, (3, 7), &dev).unwrap();
        let x = Var::from_tensor(&x0).unwrap();
        let y = dropout(&x, keep.clone(), 1.0 / 0.6).unwrap();
        let want = (x.as_tensor() * &mask).unwrap();
        assert!(max_diff(&y, &want) < 1e-6);
        let g = y.sum_all().unwrap().backward().unwrap();
        assert!(max_diff(g.get(x.as_tensor()).unwrap(), &mask) < 1e-6);
        assert!(dropout(&x, keep[..20].to_vec(), 1.0).is_err());
    }

    #[test]
    fn linear_matches_composite() {
        let dev = Device::Cpu;
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let x0 = randn(&mut rng, &[4, 3, 5], &dev).unwrap();
        let w0 = randn(&mut rng, &[6, 5], &dev).unwrap();
        let b0 = randn(&mut rng, &[6], &dev).unwrap();
        let r = randn(&mut rng, &[4, 3, 6], &dev).unwrap();
        let run = |fused_path: bool| {
            let vars: Vec<Var> = [&x0, &w0, &b0]
                .iter()
                .map(|t| Var::from_tensor(&t.copy().unwrap()).unwrap())
                .collect();
            let (x, w, b) = (
                vars[0].as_tensor(),
                vars[1].as_tensor(),
                vars[2].as_tensor(),
            );
            let y = if fused_path {
                linear(x, w, b).unwrap()
            } else {
                x.reshape((12, 5))
                    .unwrap()
                    .matmul(&w.t().unwrap())
                    .unwrap()
                    .broadcast_add(b)
                    .unwrap()
                    .reshape((4, 3, 6))
                    .unwrap()
            };
            let g = (&y * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let grads: Vec<Tensor> = vars
                .iter()
                .map(|v| g.get(v.as_tensor()).unwrap().clone())
                .collect();
            (y, grads)
        };
        let (ya, ga) = run(true);
        let (yb, gb) = run(false);
        assert_eq!(ya.dims(), &[4, 3, 6]);
        assert!(max_diff(&ya, &yb) < 1e-5);
        for (i, (a, b)) in ga.iter().zip(&gb).enumerate() {
            assert_eq!(a.dims(), b.dims());
            assert!(max_diff(a, b) < 1e-4, "grad {i}: {}", max_diff(a, b));
        }
    }
}
