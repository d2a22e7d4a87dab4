//! Inference of the shipped networks on the CPU without burn's per-call overhead: the
//! decoder, the keypoint network, and the pair scorer (the DYT and the distance head).
//!
//! The broker runs these for every keyframe; burn-flex's convolution spent most of that
//! time copying (its im2col) and a batch of five pairs cost about ten times one pair
//! (`docs/EVALUATION.md`, broker cost). Here each convolution is one im2col copy of row
//! slices and one matrix product (faer, on the calling thread), and the DYT correlates
//! polar spectra ([`crate::model::dyt_fast`]). Weights are read from the burn modules, so
//! there is one source of truth; the tests check every output against burn's `forward`.
//! Training and the autodiff paths stay in burn.
//!
//! - [`layers`]: convolution, the 2 x 2 transposed convolution, fully connected, pooling;
//! - [`nets`]: [`nets::DecoderCpu`], [`nets::KeyNetCpu`], [`nets::PairScorer`].

pub mod layers;
pub mod nets;

pub use layers::Planes;
pub use nets::{DecoderCpu, KeyNetCpu, PairScore, PairScorer, ScoredLatent, rotate_latent};

#[cfg(test)]
mod tests;
