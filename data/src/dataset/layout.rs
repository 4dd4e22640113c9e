//! The observation layout of a foreign file (no `segbench_obs_layout` attribute), inferred
//! from its first demo's `obs` keys.

use segbench_core::ObsLayout;

use super::read::obs_group;
use crate::h5::{h5, Msg};

/// Layout from the sorted (byte-wise) `obs` keys of demo `first`: each `(T,)` dataset a
/// field of length 1, each `(T, len)` dataset a field of length `len`; higher-rank datasets
/// (images) go to `skipped`.
pub(super) fn infer_layout(
    data: &hdf5::Group,
    first: &str,
    skipped: &mut Vec<String>,
) -> Msg<ObsLayout> {
    let g = h5(&format!("opening `data/{first}`"), data.group(first))?;
    let og = obs_group(&g, first)?;
    let mut keys = h5(&format!("listing `data/{first}/obs`"), og.member_names())?;
    keys.sort();
    let mut sizes: Vec<(String, usize)> = Vec::new();
    for k in keys {
        let ds = h5(&format!("opening `data/{first}/obs/{k}`"), og.dataset(&k))?;
        match ds.shape().as_slice() {
            [_] => sizes.push((k, 1)),
            [_, w] => sizes.push((k, *w)),
            _ => skipped.push(k),
        }
    }
    let refs: Vec<(&str, usize)> = sizes.iter().map(|(k, w)| (k.as_str(), *w)).collect();
    Ok(ObsLayout::from_sizes(&refs))
}
