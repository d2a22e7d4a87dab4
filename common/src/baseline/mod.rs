//! Baseline loop detectors, run on the same frames and scored with the same protocols
//! ([`crate::eval::loops`]) as our method.

pub mod scancontext;
