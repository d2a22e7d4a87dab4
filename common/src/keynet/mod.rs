//! Learned keypoints on DEMs, SuperPoint-style: a small network gives a keypoint heatmap and
//! dense descriptors, trained self-supervised on DEMs decoded from keyframes, with random
//! planar warps of the same DEM as the supervision (homographic adaptation restricted to
//! rotations and translations).
//!
//! - [`net`]: the network and its dense output;
//! - [`features`]: keypoints and descriptors from the dense output, matching;
//! - [`warp`]: planar warps of grids and points;
//! - [`train`]: pseudo-labels, losses, the training loop and the matching benchmark.
//!
//! At registration time the candidate DEM is first turned by the DYT yaw into the query's
//! orientation ([`features_turned`]), so the network only has to cope with the yaw error
//! and the translation, and keypoints are reported back in the candidate's own frame.

pub mod features;
pub mod net;
pub mod train;
pub mod warp;

use std::path::Path;

use burn::prelude::*;

use crate::model::weights::{WeightsError, load_weights, read_module_files, save_module};
use crate::register::grid::Grid;
use features::{LearnedConfig, LearnedFeatures, extract};
use net::{KeyNet, KeyNetConfig};
use warp::Warp;

/// The shipped keypoint network's configuration (`common/weights/keynet.json`).
pub const EMBEDDED_CONFIG: &[u8] = include_bytes!("../../weights/keynet.json");
/// The shipped keypoint network's weights (`common/weights/keynet.bpk`); see `docs/MODEL.md`.
pub const EMBEDDED_WEIGHTS: &[u8] = include_bytes!("../../weights/keynet.bpk");

/// The shipped keypoint network, embedded in the binary.
pub fn embedded(device: &Device) -> Result<KeyNet, WeightsError> {
    from_bytes(EMBEDDED_CONFIG, EMBEDDED_WEIGHTS, "embedded keypoint network", device)
}

/// The shipped keypoint network for BEV density images (`common/weights/bev/keynet.*`).
pub const EMBEDDED_BEV_CONFIG: &[u8] = include_bytes!("../../weights/bev/keynet.json");
/// Its weights.
pub const EMBEDDED_BEV_WEIGHTS: &[u8] = include_bytes!("../../weights/bev/keynet.bpk");

/// The shipped keypoint network for BEV density images.
pub fn embedded_bev(device: &Device) -> Result<KeyNet, WeightsError> {
    from_bytes(EMBEDDED_BEV_CONFIG, EMBEDDED_BEV_WEIGHTS, "embedded BEV keypoint network", device)
}

/// The keypoint network in `dir` (`keynet.json` + `keynet.bpk`), or the embedded one.
pub fn load_or_embedded(dir: Option<&Path>, device: &Device) -> Result<KeyNet, WeightsError> {
    match dir {
        Some(d) => {
            let (json, weights, name) = read_module_files(d, "keynet")?;
            from_bytes(&json, &weights, &name, device)
        }
        None => embedded(device),
    }
}

/// Save a keypoint network into `dir` as `keynet.json` + `keynet.bpk`.
pub fn save(net: &KeyNet, dir: &Path) -> Result<(), WeightsError> {
    save_module(net, &net.config, dir, "keynet")
}

/// A keypoint network from the bytes of its configuration and weights; `name` labels errors.
pub fn from_bytes(config_json: &[u8], weights: &[u8], name: &str, device: &Device) -> Result<KeyNet, WeightsError> {
    let config: KeyNetConfig =
        serde_json::from_slice(config_json).map_err(|source| WeightsError::Config { path: name.into(), source })?;
    load_weights(KeyNet::new(config, device), weights, name)
}

/// Learned features of DEMs, each first turned by its yaw (radians: the rotation that takes
/// that DEM into the reference orientation, 0 for the reference itself); keypoint positions
/// are in each DEM's own frame.
pub fn features_turned(net: &KeyNet, dems: &[(&Grid, f32)], cfg: &LearnedConfig) -> Vec<LearnedFeatures> {
    let turned: Vec<Grid> =
        dems.iter().map(|&(g, yaw)| if yaw == 0.0 { g.clone() } else { Warp { yaw, t: [0.0, 0.0] }.grid(g) }).collect();
    let refs: Vec<&Grid> = turned.iter().collect();
    net.dense(&refs)
        .iter()
        .zip(dems)
        .map(|(dense, &(_, yaw))| {
            let mut f = extract(dense, cfg);
            if yaw != 0.0 {
                let back = Warp { yaw, t: [0.0, 0.0] }.inverse();
                f.points.iter_mut().for_each(|p| *p = back.apply(*p));
            }
            f
        })
        .collect()
}
