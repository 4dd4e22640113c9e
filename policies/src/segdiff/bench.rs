//! SegDiff's hooks for `segbench bench policies`: the DTE variants timed (IS 10 / SS 50,
//! the paper's default, and IS 10 / SS 10) and the PyTorch reference spec of a checkpoint.

use std::path::Path;

use crate::api::{BenchHooks, BenchVariant, TorchWorkload};
use crate::common::error::Result;
use crate::segdiff::model::{SegDiffMeta, POLICY_NAME};

/// SegDiff's segment-end distance during the bench (metres): small enough that no segment
/// ends, so DTE inverts on every step that has a buffer (the steady-state DTE step, not one
/// thinned by an untrained net's predictions "arriving" early).
const NEVER_ARRIVE_M: f64 = 1e-6;

/// The hooks of the registry line.
pub static BENCH: BenchHooks = BenchHooks {
    // Few reconstruction samples after the timing run: that pass is not what is timed.
    train_sets: &[("recon.max_samples", "8")],
    variants,
    torch_spec,
};

fn variants(_size: &str) -> Result<Vec<BenchVariant>> {
    Ok([(10usize, 50usize), (10, 10)]
        .iter()
        .map(|&(is, ss)| {
            BenchVariant::new(
                &format!("dte_is{is}_ss{ss}"),
                format!("DTE IS {is} / SS {ss}"),
                &[
                    ("mode", "dte".into()),
                    ("inversion_steps", is.to_string()),
                    ("sampling_steps", ss.to_string()),
                    ("delta_r", NEVER_ARRIVE_M.to_string()),
                ],
                Some(TorchWorkload::SegdiffDte {
                    inversion_steps: is,
                    sampling_steps: ss,
                }),
            )
        })
        .collect())
}

fn torch_spec(weights: &Path) -> Result<serde_json::Value> {
    let meta: SegDiffMeta = crate::common::checkpoint::load_sidecar(weights, POLICY_NAME)?;
    meta.model.torch_spec(&meta.config.train)
}
