//! Fused multi-head attention for the CPU: `softmax(q k^T / sqrt(d_h) + mask) v` per head in
//! one custom op, with a one-pass backward.
//!
//! The composite path ([`crate::nets::layers::Attention`]) builds about a dozen graph nodes
//! per attention (head split: reshape, permute, a copy and three narrows; scale, two batched
//! matmuls over `B * H` tiny matrices, the mask's broadcast add, softmax, the head merge's
//! transpose and copy), and candle's backward allocates a zero gradient and an add for every
//! node. At the quick and mid network sizes (sequences of 10-16 tokens, 16-32 features per
//! head) that bookkeeping, not arithmetic, was the attention's cost. Here the op reads the
//! heads straight out of the projection's output (`(B, T, 3d)` packed q / k / v, or `q`
//! `(B, T, d)` and `kv` `(B, S, 2d)` for cross-attention, head `h` at columns
//! `h * d_h .. (h + 1) * d_h` of each part, as the composite path's reshape reads them) and
//! writes `(B, T, d)` with the heads merged. The backward recomputes the probabilities (they
//! are `T x S` per head, cheaper to recompute than to keep) and returns the gradients in the
//! same packed layouts. Attention-probability dropout is not fused: callers use the composite
//! path while it is active (training with `p_drop > 0`), so the dropout stream is unchanged.

use std::sync::Arc;

use candle_core::{bail, CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Shape, Tensor};

use crate::common::error::Result;
use crate::nets::fused::slice as contiguous;
use crate::nets::simd::{avx2_dispatch, axpy, dot, lanes};
use crate::nets::vexp;

/// One attention's geometry: `heads` heads of `head_dim` features, queries `t`, keys `s`.
#[derive(Debug, Clone)]
struct Geometry {
    batch: usize,
    t: usize,
    s: usize,
    heads: usize,
    head_dim: usize,
    scale: f32,
    /// Additive `(t, s)` mask, row-major, or none.
    mask: Option<Arc<Vec<f32>>>,
}

impl Geometry {
    fn dim(&self) -> usize {
        self.heads * self.head_dim
    }
}

/// Rows of one packed source: row `r` of part `part` starts at `r * stride + part * dim`.
#[derive(Clone, Copy)]
struct Packed<'a> {
    data: &'a [f32],
    stride: usize,
    offset: usize,
}

impl<'a> Packed<'a> {
    /// The `head_dim` features of head `h` in row `row`.
    #[inline(always)]
    fn head(&self, row: usize, h: usize, head_dim: usize) -> &'a [f32] {
        let start = row * self.stride + self.offset + h * head_dim;
        &self.data[start..start + head_dim]
    }
}

/// Softmax probabilities of query `qt` against the keys of head `h`, batch item `b`, into
/// `p` (len `S`), with query row `t`'s mask.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn probabilities(
    g: &Geometry,
    hd: usize,
    qt: &[f32],
    k: Packed,
    b: usize,
    h: usize,
    t: usize,
    p: &mut [f32],
) {
    for (j, pj) in p.iter_mut().enumerate() {
        *pj = g.scale * dot(qt, k.head(b * g.s + j, h, hd));
    }
    if let Some(m) = g.mask.as_deref() {
        for (pj, mj) in p.iter_mut().zip(&m[t * g.s..(t + 1) * g.s]) {
            *pj += mj;
        }
    }
    let max = p.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    for pj in p.iter_mut() {
        *pj = vexp::exp(*pj - max);
    }
    let inv = 1.0 / p.iter().sum::<f32>();
    for pj in p.iter_mut() {
        *pj *= inv;
    }
}

/// One batch item and head's keys (or values) transposed, `kt[c * s_pad + j]` = feature `c`
/// of row `j`, with `S` rounded up to `s_pad`, a multiple of 8 (the padding lanes stay 0):
/// the scores of one query against eight keys are then eight-lane products down the
/// features, with no per-key horizontal sum.
struct KeysT {
    kt: Vec<f32>,
    s_pad: usize,
}

impl KeysT {
    fn new(s: usize, hd: usize) -> Self {
        let s_pad = s.div_ceil(8) * 8;
        Self {
            kt: vec![0f32; hd * s_pad],
            s_pad,
        }
    }

    #[inline(always)]
    fn load(&mut self, g: &Geometry, hd: usize, k: Packed, b: usize, h: usize) {
        for j in 0..g.s {
            for (c, &x) in k.head(b * g.s + j, h, hd).iter().enumerate() {
                self.kt[c * self.s_pad + j] = x;
            }
        }
    }
}

/// `out[j] = dot(x, row_j)` for every row of a transposed block (`out` len `s_pad`; the
/// padding lanes come out 0), bit for bit [`dot`]'s sums: eight partial sums over the
/// features `i`, `i + 8`, ..., folded in [`dot`]'s order, formed for eight rows at once
/// (eight-lane products down the features instead of a horizontal sum per row).
#[inline(always)]
fn dots_t<const HD: usize>(x: &[f32], rows: &KeysT, out: &mut [f32]) {
    let s_pad = rows.s_pad;
    // `dot`'s empty tail (its sum of no remainder terms), added as it adds it.
    let tail: f32 = std::iter::empty::<f32>().sum();
    for jc in (0..s_pad).step_by(8) {
        let mut acc = [[0f32; 8]; 8];
        for m in 0..HD / 8 {
            for (i, acc_i) in acc.iter_mut().enumerate() {
                let c = m * 8 + i;
                let xc = x[c];
                let row = lanes(&rows.kt[c * s_pad + jc..c * s_pad + jc + 8]);
                for l in 0..8 {
                    acc_i[l] += xc * row[l];
                }
            }
        }
        let mut sums = [0f32; 8];
        for (l, sum) in sums.iter_mut().enumerate() {
            let a = |i: usize| acc[i][l];
            *sum = (((a(0) + a(4)) + (a(1) + a(5))) + ((a(2) + a(6)) + (a(3) + a(7)))) + tail;
        }
        out[jc..jc + 8].copy_from_slice(&sums);
    }
}

/// [`probabilities`] of every query of batch item `b`, head `h` (`keys` loaded for them),
/// for a head width `HD` that is a multiple of 8, into `probs` (`T` rows of `s_pad`; the
/// padding lanes come out 0). Bit for bit the same values: each key's score is the sum
/// [`dot`] forms (eight partial sums over the features `i`, `i + 8`, ..., folded in
/// [`dot`]'s order), computed for eight keys at once; the max and the sum run over the keys
/// in the same order; the exponentials are element-wise, here in one loop over all rows,
/// long enough for the compiler to vectorise (per row it stayed scalar).
#[inline(always)]
fn probabilities_rows<const HD: usize>(
    g: &Geometry,
    q: Packed,
    keys: &KeysT,
    b: usize,
    h: usize,
    probs: &mut [f32],
) {
    let (s, s_pad) = (g.s, keys.s_pad);
    for (t, p) in probs.chunks_exact_mut(s_pad).enumerate() {
        dots_t::<HD>(q.head(b * g.t + t, h, HD), keys, p);
        for pj in p.iter_mut() {
            *pj *= g.scale;
        }
        if let Some(m) = g.mask.as_deref() {
            for (pj, mj) in p.iter_mut().zip(&m[t * s..(t + 1) * s]) {
                *pj += mj;
            }
        }
        let max = p[..s].iter().copied().fold(f32::NEG_INFINITY, f32::max);
        for pj in p[..s].iter_mut() {
            *pj -= max;
        }
        for pj in &mut p[s..] {
            *pj = f32::NEG_INFINITY; // exp gives exactly 0
        }
    }
    for pj in probs.iter_mut() {
        *pj = vexp::exp(*pj);
    }
    for p in probs.chunks_exact_mut(s_pad) {
        let inv = 1.0 / p[..s].iter().sum::<f32>();
        for pj in p.iter_mut() {
            *pj *= inv;
        }
    }
}

/// The forward pass for head width `HD` (0: `g.head_dim` at run time). A constant width
/// lets the compiler unroll every per-head loop into straight-line SIMD code: the sequences
/// here are 3-16 tokens, too short for a vectorised loop over them. With a constant width
/// the probabilities come from [`probabilities_rows`] and each output row is summed in
/// registers (an accumulator in memory made every key's update wait on the last one's
/// store); the same operations in the same order as [`axpy`] into the zeroed output.
#[inline(always)]
fn forward_hd<const HD: usize>(g: &Geometry, q: Packed, k: Packed, v: Packed) -> Vec<f32> {
    let (d, hd) = (g.dim(), if HD == 0 { g.head_dim } else { HD });
    let mut out = vec![0f32; g.batch * g.t * d];
    if HD == 0 {
        let mut p = vec![0f32; g.s];
        for b in 0..g.batch {
            for h in 0..g.heads {
                for t in 0..g.t {
                    probabilities(g, hd, q.head(b * g.t + t, h, hd), k, b, h, t, &mut p);
                    let row = (b * g.t + t) * d + h * hd;
                    let o = &mut out[row..row + hd];
                    for (j, &pj) in p.iter().enumerate() {
                        // A masked key's probability is exactly 0 (half of a causal mask).
                        if pj != 0.0 {
                            axpy(o, pj, v.head(b * g.s + j, h, hd));
                        }
                    }
                }
            }
        }
        return out;
    }
    let mut keys = KeysT::new(g.s, HD);
    let mut probs = vec![0f32; g.t * keys.s_pad];
    for b in 0..g.batch {
        for h in 0..g.heads {
            keys.load(g, HD, k, b, h);
            probabilities_rows::<HD>(g, q, &keys, b, h, &mut probs);
            for (t, p) in probs.chunks_exact(keys.s_pad).enumerate() {
                let mut acc = [0f32; HD];
                for (j, &pj) in p[..g.s].iter().enumerate() {
                    if pj != 0.0 {
                        let vj = v.head(b * g.s + j, h, HD);
                        for c in 0..HD {
                            acc[c] += pj * vj[c];
                        }
                    }
                }
                let row = (b * g.t + t) * d + h * HD;
                out[row..row + HD].copy_from_slice(&acc);
            }
        }
    }
    out
}

/// The backward pass for head width `HD` (as [`forward_hd`]).
#[inline(always)]
fn backward_hd<const HD: usize>(
    g: &Geometry,
    q: Packed,
    k: Packed,
    v: Packed,
    dout: &[f32],
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let (d, hd) = (g.dim(), if HD == 0 { g.head_dim } else { HD });
    let mut dq = vec![0f32; g.batch * g.t * d];
    let mut dk = vec![0f32; g.batch * g.s * d];
    let mut dv = vec![0f32; g.batch * g.s * d];
    let mut keys = KeysT::new(g.s, hd);
    let mut values = KeysT::new(g.s, hd);
    let mut probs = vec![0f32; g.t * keys.s_pad];
    let mut p_row = vec![0f32; g.s];
    let mut dp = vec![0f32; keys.s_pad];
    for b in 0..g.batch {
        for h in 0..g.heads {
            if HD != 0 {
                keys.load(g, hd, k, b, h);
                values.load(g, hd, v, b, h);
                probabilities_rows::<HD>(g, q, &keys, b, h, &mut probs);
            }
            for t in 0..g.t {
                let qt = q.head(b * g.t + t, h, hd);
                let p: &[f32] = if HD != 0 {
                    &probs[t * keys.s_pad..t * keys.s_pad + g.s]
                } else {
                    probabilities(g, hd, qt, k, b, h, t, &mut p_row);
                    &p_row
                };
                let row = (b * g.t + t) * d + h * hd;
                let go = &dout[row..row + hd];
                // dP_j = dO . v_j; dS_j = P_j (dP_j - sum_i P_i dP_i) (softmax's Jacobian),
                // times the score scale for the products' gradients.
                if HD != 0 {
                    dots_t::<HD>(go, &values, &mut dp);
                } else {
                    for (j, dpj) in dp[..g.s].iter_mut().enumerate() {
                        *dpj = dot(go, v.head(b * g.s + j, h, hd));
                    }
                }
                let dp = &dp[..g.s];
                let c: f32 = p.iter().zip(dp).map(|(a, b)| a * b).sum();
                // dq's row summed in registers when the width is constant (the same adds in
                // the same order as `axpy` into the zeroed row).
                let mut dq_acc = [0f32; HD];
                for (j, (&dpj, &pj)) in dp.iter().zip(p).enumerate() {
                    if pj == 0.0 {
                        continue; // a masked key: every term below is a multiple of P_j
                    }
                    let w = g.scale * pj * (dpj - c);
                    let kv_row = (b * g.s + j) * d + h * hd;
                    let kj = k.head(b * g.s + j, h, hd);
                    if HD != 0 {
                        for (a, &x) in dq_acc.iter_mut().zip(kj) {
                            *a += w * x;
                        }
                    } else {
                        axpy(&mut dq[row..row + hd], w, kj);
                    }
                    axpy(&mut dk[kv_row..kv_row + hd], w, qt);
                    axpy(&mut dv[kv_row..kv_row + hd], pj, go);
                }
                if HD != 0 {
                    dq[row..row + HD].copy_from_slice(&dq_acc);
                }
            }
        }
    }
    (dq, dk, dv)
}

avx2_dispatch! {
    /// Forward: `(B, T, d)`, heads merged.
    fn forward(g: &Geometry, q: Packed, k: Packed, v: Packed) -> Vec<f32> {
        match g.head_dim {
            8 => forward_hd::<8>(g, q, k, v),
            16 => forward_hd::<16>(g, q, k, v),
            32 => forward_hd::<32>(g, q, k, v),
            64 => forward_hd::<64>(g, q, k, v),
            _ => forward_hd::<0>(g, q, k, v),
        }
    }
}

avx2_dispatch! {
    /// Backward: `(dq (B, T, d), dk (B, S, d), dv (B, S, d))`, each heads-merged.
    fn backward(g: &Geometry, q: Packed, k: Packed, v: Packed, dout: &[f32]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        match g.head_dim {
            8 => backward_hd::<8>(g, q, k, v, dout),
            16 => backward_hd::<16>(g, q, k, v, dout),
            32 => backward_hd::<32>(g, q, k, v, dout),
            64 => backward_hd::<64>(g, q, k, v, dout),
            _ => backward_hd::<0>(g, q, k, v, dout),
        }
    }
}

/// Interleaves `parts` (each `(rows, d)`) into `(rows, parts.len() * d)`.
fn pack(parts: &[&[f32]], d: usize) -> Vec<f32> {
    let rows = parts[0].len() / d;
    let mut out = Vec::with_capacity(rows * d * parts.len());
    for r in 0..rows {
        for part in parts {
            out.extend_from_slice(&part[r * d..(r + 1) * d]);
        }
    }
    out
}

fn dims3(l: &Layout, op: &str) -> candle_core::Result<(usize, usize, usize)> {
    match l.dims() {
        &[a, b, c] => Ok((a, b, c)),
        other => bail!("{op}: expected (B, T, C), got {other:?}"),
    }
}

/// Self-attention over packed `(B, T, 3d)` q / k / v.
struct SelfAttention(Geometry);
/// Cross-attention from `q` `(B, T, d)` to packed `kv` `(B, S, 2d)`.
struct CrossAttention(Geometry);
struct SelfAttentionGrad(Geometry);
struct CrossAttentionGrad(Geometry);

impl SelfAttention {
    fn sources<'a>(&self, x: &'a [f32]) -> (Packed<'a>, Packed<'a>, Packed<'a>) {
        let d = self.0.dim();
        let part = |i| Packed {
            data: x,
            stride: 3 * d,
            offset: i * d,
        };
        (part(0), part(1), part(2))
    }
}

fn check_self(g: &Geometry, l: &Layout, op: &str) -> candle_core::Result<()> {
    let (b, t, c) = dims3(l, op)?;
    if (b, t, t, c) != (g.batch, g.t, g.s, 3 * g.dim()) {
        bail!(
            "{op}: input {:?} does not match the attention's geometry",
            l.dims()
        );
    }
    Ok(())
}

fn check_cross(g: &Geometry, lq: &Layout, lkv: &Layout, op: &str) -> candle_core::Result<()> {
    let (bq, t, cq) = dims3(lq, op)?;
    let (bk, s, ck) = dims3(lkv, op)?;
    if (bq, bk, t, s, cq, ck) != (g.batch, g.batch, g.t, g.s, g.dim(), 2 * g.dim()) {
        bail!(
            "{op}: inputs {:?} and {:?} do not match the attention's geometry",
            lq.dims(),
            lkv.dims()
        );
    }
    Ok(())
}

impl CustomOp1 for SelfAttention {
    fn name(&self) -> &'static str {
        "segbench-self-attention"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        check_self(&self.0, l, self.name())?;
        let x = contiguous(s, l, self.name())?;
        let (q, k, v) = self.sources(x);
        let g = &self.0;
        Ok((
            CpuStorage::F32(forward(g, q, k, v)),
            Shape::from((g.batch, g.t, g.dim())),
        ))
    }
    fn bwd(
        &self,
        arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let op = SelfAttentionGrad(self.0.clone());
        Ok(Some(arg.apply_op2_no_bwd(&grad.contiguous()?, &op)?))
    }
}

impl CustomOp2 for SelfAttentionGrad {
    fn name(&self) -> &'static str {
        "segbench-self-attention-grad"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        check_self(&self.0, l1, self.name())?;
        let x = contiguous(s1, l1, self.name())?;
        let dout = contiguous(s2, l2, self.name())?;
        let g = &self.0;
        if dout.len() != g.batch * g.t * g.dim() {
            bail!("{}: gradient {:?} does not match", self.name(), l2.dims());
        }
        let (q, k, v) = SelfAttention(g.clone()).sources(x);
        let (dq, dk, dv) = backward(g, q, k, v, dout);
        Ok((
            CpuStorage::F32(pack(&[&dq, &dk, &dv], g.dim())),
            l1.shape().clone(),
        ))
    }
}

impl CrossAttention {
    fn sources<'a>(&self, q: &'a [f32], kv: &'a [f32]) -> (Packed<'a>, Packed<'a>, Packed<'a>) {
        let d = self.0.dim();
        (
            Packed {
                data: q,
                stride: d,
                offset: 0,
            },
            Packed {
                data: kv,
                stride: 2 * d,
                offset: 0,
            },
            Packed {
                data: kv,
                stride: 2 * d,
                offset: d,
            },
        )
    }
}

impl CustomOp2 for CrossAttention {
    fn name(&self) -> &'static str {
        "segbench-cross-attention"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        check_cross(&self.0, l1, l2, self.name())?;
        let qs = contiguous(s1, l1, self.name())?;
        let kvs = contiguous(s2, l2, self.name())?;
        let (q, k, v) = self.sources(qs, kvs);
        Ok((
            CpuStorage::F32(forward(&self.0, q, k, v)),
            l1.shape().clone(),
        ))
    }
    fn bwd(
        &self,
        q: &Tensor,
        kv: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        // One pass computes both gradients; they come back side by side in one flat
        // `B*T*d + B*S*2d` buffer and are split here (views, no copy).
        let g = &self.0;
        let op = CrossAttentionGrad(g.clone());
        let packed = q.apply_op3_no_bwd(kv, &grad.contiguous()?, &op)?;
        let nq = g.batch * g.t * g.dim();
        let gq = packed.narrow(0, 0, nq)?.reshape(q.shape())?;
        let gkv = packed
            .narrow(0, nq, packed.dim(0)? - nq)?
            .reshape(kv.shape())?;
        Ok((Some(gq), Some(gkv)))
    }
}

impl CustomOp3 for CrossAttentionGrad {
    fn name(&self) -> &'static str {
        "segbench-cross-attention-grad"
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
        let g = &self.0;
        check_cross(g, l1, l2, self.name())?;
        let d = g.dim();
        let qs = contiguous(s1, l1, self.name())?;
        let kvs = contiguous(s2, l2, self.name())?;
        let dout = contiguous(s3, l3, self.name())?;
        if dout.len() != qs.len() {
            bail!("{}: gradient {:?} does not match", self.name(), l3.dims());
        }
        let (q, k, v) = CrossAttention(g.clone()).sources(qs, kvs);
        let (dq, dk, dv) = backward(g, q, k, v, dout);
        let mut out = dq;
        out.extend_from_slice(&pack(&[&dk, &dv], d));
        let n = out.len();
        Ok((CpuStorage::F32(out), Shape::from(n)))
    }
}

/// Largest `T * S` the fused path takes: past it (ACT's 100-query chunks at paper size) the
/// composite path's matrix products beat this op's per-row loops.
pub const MAX_FUSED_SCORES: usize = 4096;
/// Widest head the fused path takes. At the paper size (64 features per head) gemm's
/// kernels beat the per-row loops (SegDiff DTE at batch 1: ~1 ms of attention per forward
/// fused, ~0.4 ms composite), and training there runs the composite path anyway (dropout).
pub const MAX_FUSED_HEAD_DIM: usize = 32;

fn geometry(
    batch: usize,
    t: usize,
    s: usize,
    heads: usize,
    dim: usize,
    mask: Option<&Tensor>,
) -> Result<Geometry> {
    let mask = match mask {
        Some(m) => Some(Arc::new(m.flatten_all()?.to_vec1::<f32>()?)),
        None => None,
    };
    Ok(Geometry {
        batch,
        t,
        s,
        heads,
        head_dim: dim / heads,
        scale: 1.0 / ((dim / heads) as f32).sqrt(),
        mask,
    })
}

/// Self-attention of packed `qkv` `(B, T, 3 dim)` with an optional additive `(T, T)` mask:
/// `(B, T, dim)`. CPU and f32 only (the caller checks [`fusable`]).
pub fn self_attention(qkv: &Tensor, heads: usize, mask: Option<&Tensor>) -> Result<Tensor> {
    let (b, t, c) = qkv.dims3()?;
    let g = geometry(b, t, t, heads, c / 3, mask)?;
    Ok(qkv.contiguous()?.apply_op1(SelfAttention(g))?)
}

/// Cross-attention from `q` `(B, T, dim)` to packed `kv` `(B, S, 2 dim)` with an optional
/// additive `(T, S)` mask: `(B, T, dim)`. CPU and f32 only (the caller checks [`fusable`]).
pub fn cross_attention(
    q: &Tensor,
    kv: &Tensor,
    heads: usize,
    mask: Option<&Tensor>,
) -> Result<Tensor> {
    let (b, t, d) = q.dims3()?;
    let s = kv.dim(1)?;
    let g = geometry(b, t, s, heads, d, mask)?;
    Ok(q.contiguous()?
        .apply_op2(&kv.contiguous()?, CrossAttention(g))?)
}

/// Whether the fused op can run this attention: f32 on the CPU, `T * S` within
/// [`MAX_FUSED_SCORES`], heads of at most [`MAX_FUSED_HEAD_DIM`] features, and a mask (if
/// any) of shape `(T, S)`.
pub fn fusable(x: &Tensor, t: usize, s: usize, head_dim: usize, mask: Option<&Tensor>) -> bool {
    x.device().is_cpu()
        && x.dtype() == candle_core::DType::F32
        && t * s <= MAX_FUSED_SCORES
        && head_dim <= MAX_FUSED_HEAD_DIM
        && mask.is_none_or(|m| m.dims() == [t, s] && m.dtype() == candle_core::DType::F32)
}

#[cfg(test)]
mod tests;
