//! SegDiff: Segmented Trajectory Modeling (training on `t -> next keypose` segments
//! resampled to length L) and Dynamic Temporal Ensembling (DDIM-inversion-validated action
//! buffers at inference).

pub mod bench;
pub mod config;
pub mod dte;
pub mod fit;
pub mod keypose_hold;
pub mod model;
pub mod policy;
pub mod recon;
pub mod samples;
pub mod speed;
pub mod time_aware;

pub use config::{DeltaSpec, ReconConfig, ReconStats, SegDiffConfig, SegDiffInference};
pub use dte::{Branch, DteMode};
pub use model::{train_segdiff, SegDiffMeta, SegDiffModel, POLICY_NAME};
pub use policy::SegDiffPolicy;
pub use samples::build_segdiff_samples;
pub use time_aware::BufferUpdate;

use crate::api::{entry, PolicyEntry};

/// The registry line of SegDiff.
pub const fn registry_entry() -> PolicyEntry {
    entry::<SegDiffModel>(
        "SegDiff: segmented trajectory diffusion with dynamic temporal ensembling",
    )
    .with_bench(&bench::BENCH)
    .with_fit(fit::fit_entry)
}
