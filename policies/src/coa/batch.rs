//! CoA training batches and their loss (`baselines.md` 2.2). A batch is a set of drawn
//! `(segment, start)` pairs; its rows are sorted by chain length and split into
//! [`LENGTH_GROUPS`] contiguous groups, each zero-padded only to its own longest chain
//! instead of the data's longest segment (`chain_len`). The decoder is causal and padded
//! positions carry zero loss weight, so the loss is the one of padding every row to
//! `chain_len` (a unit test holds it to that); only the dropout draws, which follow the
//! tensors' shapes, differ. Why: draws start uniformly inside a segment, so most chains are
//! a fraction of the longest (Square: 75 actions), and the decoder's cost scales with the
//! padded length.

use candle_core::{Device, Tensor};

use crate::coa::config::CoaConfig;
use crate::coa::net::CoaNet;
use crate::coa::samples::{chain_target, mtp_targets, Segment};
use crate::codec::ENC_DIM;
use crate::common::error::Result;
use crate::nets::layers::Ctx;

/// Groups a batch's rows are split into by chain length. More groups pad less but run
/// more, smaller decoder passes. Measured on robosuite Square, 100 demos (`chain_len` 75),
/// `robomimic_mid`, batch 64, one AMD EPYC core: 0.56 s per step padded to `chain_len`,
/// 0.40 s padded to the batch's longest chain, 0.21 s with 4 groups, 0.17 s with 8.
pub(crate) const LENGTH_GROUPS: usize = 8;

/// Normalised training data: per-frame observations, encoded actions and proprio states of
/// every demo (demo `e`'s frames start at `offsets[e]`), and the segments.
pub(crate) struct ChainData {
    pub obs: Vec<f32>,
    pub actions: Vec<f32>,
    pub proprio: Vec<f32>,
    pub offsets: Vec<usize>,
    pub segments: Vec<Segment>,
}

/// Rows of a batch sharing one padded chain width: reversed chains `(R, m, 10)`, their
/// multi-token targets `(R, m, H, 10)` and mask `(R, m, H, 1)`.
pub(crate) struct ChainGroup {
    pub seq: Tensor,
    pub targets: Tensor,
    pub mask: Tensor,
}

impl ChainGroup {
    /// A group from per-row chains `(seq, mask)` of width `m` (`m * 10` and `m` values).
    pub fn from_rows(rows: &[(Vec<f32>, Vec<f32>)], heads: usize, device: &Device) -> Result<Self> {
        let r = rows.len();
        let m = rows.first().map_or(0, |(_, mask)| mask.len());
        let (mut sb, mut tb, mut mb) = (
            Vec::with_capacity(r * m * ENC_DIM),
            Vec::with_capacity(r * m * heads * ENC_DIM),
            Vec::with_capacity(r * m * heads),
        );
        for (seq, mask) in rows {
            let (t, mk) = mtp_targets(seq, mask, heads);
            sb.extend_from_slice(seq);
            tb.extend(t);
            mb.extend(mk);
        }
        Ok(ChainGroup {
            seq: Tensor::from_vec(sb, (r, m, ENC_DIM), device)?,
            targets: Tensor::from_vec(tb, (r, m, heads, ENC_DIM), device)?,
            mask: Tensor::from_vec(mb, (r, m, heads, 1), device)?,
        })
    }
}

/// One training batch: normalised observations `(B, obs_dim)` and proprio states `(B, 10)`,
/// and the chain groups, whose rows follow the observation rows in order.
pub(crate) struct ChainBatch {
    pub obs: Tensor,
    pub proprio: Tensor,
    pub groups: Vec<ChainGroup>,
}

/// The sizes a batch is built to.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ChainShape {
    /// Observation width.
    pub obs_dim: usize,
    /// Longest chain (the network's `chain_len`): chains are capped at it.
    pub chain_len: usize,
    /// Multi-token prediction heads.
    pub heads: usize,
    /// Length groups ([`LENGTH_GROUPS`] in training).
    pub groups: usize,
}

impl ChainBatch {
    /// The batch of `draws` (`(segment index, start index)` pairs) from `data`, rows sorted
    /// by chain length (stable, so deterministic) into `shape.groups` groups; chains are
    /// capped at `shape.chain_len` actions.
    pub fn build(
        data: &ChainData,
        draws: &[(usize, usize)],
        shape: ChainShape,
        device: &Device,
    ) -> Result<Self> {
        let ChainShape {
            obs_dim,
            chain_len: n,
            heads,
            groups,
        } = shape;
        let chain = |&(s, idx): &(usize, usize)| (data.segments[s].len() - idx).clamp(1, n);
        let mut order: Vec<&(usize, usize)> = draws.iter().collect();
        order.sort_by_key(|d| chain(d));
        let (mut ob, mut pb) = (
            Vec::with_capacity(draws.len() * obs_dim),
            Vec::with_capacity(draws.len() * ENC_DIM),
        );
        for &&(s, idx) in &order {
            let seg = data.segments[s];
            let frame = data.offsets[seg.episode] + seg.start + idx;
            ob.extend_from_slice(&data.obs[frame * obs_dim..(frame + 1) * obs_dim]);
            pb.extend_from_slice(&data.proprio[frame * ENC_DIM..(frame + 1) * ENC_DIM]);
        }
        let per_group = draws.len().div_ceil(groups.max(1)).max(1);
        let groups = order
            .chunks(per_group)
            .map(|rows| {
                let m = rows.iter().map(|d| chain(d)).max().unwrap_or(1);
                let chains: Vec<_> = rows
                    .iter()
                    .map(|&&(s, idx)| {
                        let seg = data.segments[s];
                        let enc = &data.actions[data.offsets[seg.episode] * ENC_DIM..];
                        chain_target(enc, &seg, idx, m)
                    })
                    .collect();
                ChainGroup::from_rows(&chains, heads, device)
            })
            .collect::<Result<_>>()?;
        Ok(ChainBatch {
            obs: Tensor::from_vec(ob, (draws.len(), obs_dim), device)?,
            proprio: Tensor::from_vec(pb, (draws.len(), ENC_DIM), device)?,
            groups,
        })
    }
}

/// CoA's training loss on one batch: the masked L1 of the decoded actions against the
/// multi-token targets plus `latent_weight` times the masked L1 of the latents against the
/// targets' embeddings, each averaged over the real (unmasked) entries of the whole batch;
/// returns `[total, action L1, latent L1]`. The encoder runs once over all rows; the
/// decoder once per group on that group's rows of the memory.
pub(crate) fn chain_loss(
    net: &CoaNet,
    b: &ChainBatch,
    cfg: &CoaConfig,
    ctx: &mut Ctx,
) -> Result<[Tensor; 3]> {
    let memory = net.encode(&b.obs, &b.proprio, ctx)?;
    // Sums start from zero (0 + x is exact, so the loss is the one summed from the first).
    let zero = Tensor::new(0.0f32, memory.device())?;
    let (mut act_sum, mut lat_sum, mut valid) = (zero.clone(), zero, 0.0f32);
    let mut row = 0;
    for g in &b.groups {
        let rows = g.seq.dim(0)?;
        let mem = memory.narrow(0, row, rows)?;
        row += rows;
        let x = net.teacher_forced(&mem, &g.seq, ctx)?;
        let a_hat = net.to_action(&x)?;
        valid += g.mask.sum_all()?.to_scalar::<f32>()?;
        let act = (a_hat - &g.targets)?
            .abs()?
            .broadcast_mul(&g.mask)?
            .sum_all()?;
        let lat = (x - net.embed(&g.targets)?)?
            .abs()?
            .broadcast_mul(&g.mask)?
            .sum_all()?;
        act_sum = (act_sum + act)?;
        lat_sum = (lat_sum + lat)?;
    }
    let valid = valid.max(1.0);
    let d = cfg.net.hidden_dim;
    let l_act = (act_sum / f64::from(valid * ENC_DIM as f32))?;
    let l_lat = (lat_sum / f64::from(valid * d as f32))?;
    let loss = (&l_act + (&l_lat * cfg.latent_weight)?)?;
    Ok([loss, l_act, l_lat])
}
