//! Trajectory math SegDiff is built on: keypose extraction, segmentation, resampling, RMSE.
//!
//! A demonstration is a sequence of absolute [`crate::Action`]s. [`keypose`] finds the
//! salient frames (gripper toggles, stops, the last frame), [`segment`] turns them into the
//! paper's `(t -> next keypose)` training samples, [`resample`] brings each variable-length
//! sample to the fixed length `L` the diffusion model predicts, and [`mod@rmse`] is the distance
//! Dynamic Temporal Ensembling thresholds.
//!
//! [`awe`] is the AWE baseline's waypoint selection and next-waypoint action relabelling.

pub mod awe;
pub mod keypose;
pub mod resample;
pub mod rmse;
pub mod segment;

pub use awe::{
    extract_waypoints, extract_waypoints_detailed, extract_waypoints_for_demo, forced_waypoints,
    relabel_to_waypoints, shift_waypoints, waypoint_error, waypoint_frame_errors,
    waypoint_label_indices, AweConfig, AweOutcome, AweSelection, AweSummary,
};
pub use keypose::{
    extract_keyposes, extract_keyposes_detailed, keyposes_for_demo, Keypose, KeyposeConfig,
    KeyposeKind, KeyposeMethod,
};
pub use resample::{
    resample_actions, resample_flat, sample_actions_at, solve_tridiagonal, Interpolation,
    NaturalCubicSpline,
};
pub use rmse::{rmse, rmse_actions};
pub use segment::{next_keypose, segment_samples, segment_slice, SegmentSample};
