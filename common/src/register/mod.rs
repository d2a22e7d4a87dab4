//! Loop closure from compressed data alone: the 6-DOF transform between two keyframes from
//! their latents and canonical frames (paper, section Loop Closure).
//!
//! Pipeline ([`register_keyframes`]): decode both latents to DEMs with the model's decoder,
//! the DYT yaw between them, classical keypoints on the decoded DEMs with descriptors
//! steered by that yaw ([`keypoints`]), 1-point RANSAC given the yaw and least squares on
//! the inliers ([`se2`]), a dense Gauss-Newton refinement on the decoded heights, and the
//! lift to SE(3) with both scans' roll, pitch and ground height ([`se3`]).
//!
//! - [`grid`]: the height grid with metric coordinates and bilinear sampling.

pub mod grid;
pub mod keypoints;
pub mod se2;
pub mod se3;

use std::time::Instant;

use burn::prelude::*;
use nalgebra::Isometry3;
use serde::Serialize;

use crate::codec::Keyframe;
use crate::model::{FinderNet, latent_tensor};
use grid::Grid;
use keypoints::{Features, KeypointConfig, describe_points, detect, match_features};
use se2::{Se2, Se2Config, ransac_given_yaw, refine_dense};
use se3::{GroundFrame, lift};

/// All registration settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct RegisterConfig {
    /// Detector, descriptor and matching.
    pub keypoints: KeypointConfig,
    /// RANSAC and refinement.
    pub se2: Se2Config,
    /// Fewest RANSAC inliers for a registration (below it: [`RegisterError::NoConsensus`]).
    pub min_inliers: usize,
}

impl Default for RegisterConfig {
    /// The default keypoint and RANSAC settings, with at least 6 inliers required.
    fn default() -> Self {
        Self { keypoints: KeypointConfig::default(), se2: Se2Config::default(), min_inliers: 6 }
    }
}

/// The planar motion between two DEMs and how well it is supported.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct PlanarMatch {
    /// `p_a = R(yaw) p_b + t`, translation in metres.
    pub motion: Se2,
    /// RANSAC inliers.
    pub inliers: usize,
    /// Matches that entered RANSAC.
    pub matches: usize,
    /// Keypoints found in each DEM.
    pub keypoints: [usize; 2],
}

/// Time spent per stage (milliseconds).
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct Timings {
    /// Dequantise and decode both latents, smooth the DEMs and detect their keypoints.
    pub decode: f64,
    /// DYT yaw.
    pub dyt: f64,
    /// The candidate's steered descriptors, matching, RANSAC and the dense refinement.
    pub planar: f64,
    /// Everything.
    pub total: f64,
}

/// A registration of keyframe b onto keyframe a.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Registration {
    /// `T_ab`: maps points of scan b into scan a's sensor frame.
    #[serde(skip)]
    pub transform: Isometry3<f64>,
    /// DYT yaw (radians) that seeded the planar search.
    pub dyt_yaw: f32,
    /// The planar motion between the canonical frames.
    pub planar: PlanarMatch,
    /// Stage timings.
    pub timings: Timings,
}

/// Why two DEMs or keyframes could not be registered.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RegisterError {
    /// A latent does not have the model's shape.
    #[error("latent of shape {found:?} does not fit the model's {expected:?}")]
    Shape {
        /// Shape in the keyframe.
        found: [u16; 3],
        /// Shape of the model's latent.
        expected: [u16; 3],
    },
    /// A DEM grid is not square with the expected cells.
    #[error("DEM of {len} values is not {cells} x {cells}")]
    Grid {
        /// Values given.
        len: usize,
        /// Cells per side expected.
        cells: usize,
    },
    /// Too few keypoint matches agree on one motion.
    #[error("no consensus: {inliers} inliers of {matches} matches (at least {required} needed)")]
    NoConsensus {
        /// Best inlier count.
        inliers: usize,
        /// Matches found.
        matches: usize,
        /// Required inliers.
        required: usize,
    },
}

/// A DEM made ready for registration: smoothed, with its keypoints and their upright
/// descriptors (its side of a pair when it is the reference).
#[derive(Clone, Debug)]
pub struct PreparedDem {
    /// The DEM smoothed by the keypoint configuration's sigma (heights in metres).
    pub smooth: Grid,
    /// Keypoints with upright descriptors.
    pub upright: Features,
}

impl PreparedDem {
    /// Smooth a DEM, detect its keypoints and describe them upright.
    pub fn new(dem: &Grid, cfg: &RegisterConfig) -> Self {
        let smooth = dem.blurred(cfg.keypoints.smooth_sigma);
        let points = detect(&smooth, &cfg.keypoints);
        let upright = describe_points(&smooth, points, 0.0, &cfg.keypoints);
        Self { smooth, upright }
    }
}

/// Planar motion between two prepared DEMs (`resolution` metres per cell), seeded by `yaw`:
/// the rotation that turns DEM b onto DEM a. Only b's descriptors are computed here (steered
/// by the yaw).
pub fn register_prepared_dems(
    a: &PreparedDem,
    b: &PreparedDem,
    yaw: f32,
    resolution: f32,
    cfg: &RegisterConfig,
) -> Result<PlanarMatch, RegisterError> {
    let fa = &a.upright;
    let fb = describe_points(&b.smooth, b.upright.points.clone(), yaw, &cfg.keypoints);
    let matches = match_features(fa, &fb, &cfg.keypoints);
    let pa: Vec<[f32; 2]> = matches.iter().map(|&(i, _)| fa.points[i]).collect();
    let pb: Vec<[f32; 2]> = matches.iter().map(|&(_, j)| fb.points[j]).collect();
    let no_consensus =
        |inliers| RegisterError::NoConsensus { inliers, matches: matches.len(), required: cfg.min_inliers };
    let (motion, inliers) =
        ransac_given_yaw(&pa, &pb, yaw, &cfg.se2, cfg.min_inliers).ok_or_else(|| no_consensus(0))?;
    if inliers.len() < cfg.min_inliers {
        return Err(no_consensus(inliers.len()));
    }
    let refined = refine_dense(&a.smooth, &b.smooth, motion, &cfg.se2);
    Ok(PlanarMatch {
        motion: Se2 { yaw: refined.yaw, t: [refined.t[0] * resolution, refined.t[1] * resolution] },
        inliers: inliers.len(),
        matches: matches.len(),
        keypoints: [fa.points.len(), fb.points.len()],
    })
}

/// Planar motion between two DEMs (heights in metres, `cells x cells`, `resolution` metres
/// per cell), seeded by `yaw`: the rotation that turns DEM b onto DEM a.
pub fn register_dems(
    a: &Grid,
    b: &Grid,
    yaw: f32,
    resolution: f32,
    cfg: &RegisterConfig,
) -> Result<PlanarMatch, RegisterError> {
    register_prepared_dems(&PreparedDem::new(a, cfg), &PreparedDem::new(b, cfg), yaw, resolution, cfg)
}

/// A keyframe made ready for registration, as a broker keeps it: its dequantised latent,
/// its decoded and prepared DEM, and its canonical frame. Preparing once per keyframe
/// takes the decoder out of the per-candidate cost.
#[derive(Clone, Debug)]
pub struct PreparedKeyframe {
    /// The dequantised latent.
    pub latent: Vec<f32>,
    /// The decoded DEM, prepared.
    pub dem: PreparedDem,
    /// The canonical frame.
    pub ground: GroundFrame,
}

/// Prepare keyframes (one batched decode); fails if a latent does not fit the model.
pub fn prepare_keyframes(
    model: &FinderNet,
    keyframes: &[&Keyframe],
    cfg: &RegisterConfig,
    device: &Device,
) -> Result<Vec<PreparedKeyframe>, RegisterError> {
    let c = &model.config;
    let expected = [c.latent_channels as u16, c.latent_side() as u16, c.latent_side() as u16];
    if let Some(k) = keyframes.iter().find(|k| k.latent.shape != expected) {
        return Err(RegisterError::Shape { found: k.latent.shape, expected });
    }
    let latents: Vec<Vec<f32>> = keyframes.iter().map(|k| k.latent.dequantise()).collect();
    let refs: Vec<&[f32]> = latents.iter().map(Vec::as_slice).collect();
    let dems = decode_dems(model, &refs, device);
    Ok(latents
        .into_iter()
        .zip(dems)
        .zip(keyframes)
        .map(|((latent, dem), k)| PreparedKeyframe {
            latent,
            dem: PreparedDem::new(&dem, cfg),
            ground: ground_frame(k),
        })
        .collect())
}

/// Register prepared keyframe b onto prepared keyframe a (DYT yaw, keypoints, RANSAC,
/// refinement, lift). The decode timing is zero: it happened in [`prepare_keyframes`].
pub fn register_prepared(
    model: &FinderNet,
    a: &PreparedKeyframe,
    b: &PreparedKeyframe,
    cfg: &RegisterConfig,
    device: &Device,
) -> Result<Registration, RegisterError> {
    let c = &model.config;
    let start = Instant::now();
    let yaw = model.yaw(latent_tensor(c, &[&a.latent], device), latent_tensor(c, &[&b.latent], device)).radians()[0];
    let dyt = ms(start);
    let t = Instant::now();
    let planar = register_prepared_dems(&a.dem, &b.dem, yaw, c.dem.resolution, cfg)?;
    let planar_ms = ms(t);
    let m = planar.motion;
    let transform = lift(&a.ground, &b.ground, m.yaw as f64, [m.t[0] as f64, m.t[1] as f64]);
    Ok(Registration {
        transform,
        dyt_yaw: yaw,
        planar,
        timings: Timings { decode: 0.0, dyt, planar: planar_ms, total: ms(start) },
    })
}

/// Decode latents (flat, the model's latent shape) to DEM grids in metres.
pub fn decode_dems(model: &FinderNet, latents: &[&[f32]], device: &Device) -> Vec<Grid> {
    let n = model.config.dem.cells;
    let out = model.decode(latent_tensor(&model.config, latents, device)).mul_scalar(model.config.height_scale);
    let v = out.into_data().try_into_vec::<f32>().expect("f32 DEM");
    v.chunks_exact(n * n).map(|c| Grid { n, data: c.iter().map(|h| h.max(0.0)).collect() }).collect()
}

fn ground_frame(k: &Keyframe) -> GroundFrame {
    GroundFrame { roll: k.roll as f64, pitch: k.pitch as f64, height: k.ground_height as f64 }
}

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}

/// Register keyframe b onto keyframe a from what they carry: their quantised latents and
/// canonical frames. No point cloud is read. (Prepare both, then [`register_prepared`].)
pub fn register_keyframes(
    model: &FinderNet,
    a: &Keyframe,
    b: &Keyframe,
    cfg: &RegisterConfig,
    device: &Device,
) -> Result<Registration, RegisterError> {
    let start = Instant::now();
    let prepared = prepare_keyframes(model, &[a, b], cfg, device)?;
    let decode = ms(start);
    let mut r = register_prepared(model, &prepared[0], &prepared[1], cfg, device)?;
    r.timings.decode = decode;
    r.timings.total = ms(start);
    Ok(r)
}

#[cfg(test)]
mod tests;
