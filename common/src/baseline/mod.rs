//! Baselines, run on the same frames and scored with the same protocols as our method:
//! Scan Context for loop detection ([`crate::eval::loops`]) and point-to-plane ICP on the
//! raw clouds for registration.

pub mod icp;
pub mod scancontext;
