//! Helpers shared by the benchmarks.

use std::path::PathBuf;

/// A file of the real KITTI 00 samples (`$FINDERNET_REAL_DATA` or `../shared/data/real`).
pub fn kitti_sample(name: &str) -> PathBuf {
    let root = std::env::var_os("FINDERNET_REAL_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/real").into());
    root.join("kitti00_samples").join(name)
}
