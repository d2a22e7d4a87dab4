//! Evaluation of the pipeline stages against ground truth. Ground truth is read here and
//! compared with outputs; it never flows into the stages being evaluated.

pub mod bev;
pub mod canon;
pub mod closure;
pub mod external;
pub mod loops;
pub mod place;
pub mod pr;
pub mod provenance;
pub mod sequence;
pub mod stats;
