//! branchfilter: real-time topology-guided structural filtering of tree-branch masks.
//!
//! The filter of the paper's Algorithm A1 (opening, small-component removal, Zhang–Suen
//! skeleton, junction and overlap buffers, spur removal), bit-identical to the reference
//! `branchfilter.reference` built from OpenCV and scikit-image, with rayon-parallel thinning;
//! medial clearance, the orientation-invariant stage 5 of the product's defaults (`clearance`);
//! and one point per junction, where its branches meet (`junction_points`).
//!
//! Modules are algorithm families; [`filter`] chains them. The Python bindings live in
//! `python/` behind the `python` feature, so `cargo test` and `cargo bench` need no Python.

mod clearance;
pub mod contract;
pub mod error;
pub mod filter;
pub mod graph;
mod image;
mod junction_points;
mod label;
mod morphology;
pub mod parallel;
pub mod synth;
pub mod thinning;
mod topology;

#[cfg(feature = "python")]
mod python;

pub use error::{Error, Result};
pub use filter::{
    filter_mask, filter_mask_hinted, filter_mask_layers, FilterOutput, FilterParams, FilterStats,
    Hint, JunctionSource, Layers, OverlapRule, StageTimings, Stat,
};
pub use thinning::{skeletonize, thin};
