//! Loop closure from compressed data alone: the 6-DOF transform between two keyframes from
//! their latents and canonical frames (paper, section Loop Closure).
//!
//! Pipeline ([`register_keyframes`]): decode both latents to DEMs with the model's decoder,
//! the DYT yaw between them, keypoints on the decoded DEMs matched in the query's
//! orientation: the learned network's ([`crate::keynet`], on the candidate turned by the
//! yaw) or the classical Harris + BRIEF steered by the yaw ([`keypoints`]), which is also
//! the fallback when the learned matches find no consensus; then 1-point RANSAC given the
//! yaw and least squares on the inliers ([`se2`]), a dense Gauss-Newton refinement on the
//! decoded heights, and the lift to SE(3) with both scans' roll, pitch and ground height
//! ([`se3`]).
//!
//! When no keypoint hypothesis finds a consensus, the configuration can ask for a dense
//! translation search over the same yaws instead ([`correlation`]).
//!
//! - [`grid`]: the height grid with metric coordinates and bilinear sampling.

pub mod correlation;
pub mod grid;
pub mod keypoints;
pub mod matching;
pub mod ncc;
mod planar;
pub mod se2;
pub mod se3;
pub mod spectral;

use std::sync::OnceLock;
use std::time::Instant;

use burn::prelude::*;
use nalgebra::Isometry3;
use serde::Serialize;

use crate::codec::Keyframe;
use crate::keynet::features::{LearnedConfig, LearnedFeatures};
use crate::keynet::features_turned;
use crate::keynet::net::KeyNet;
use crate::model::dyt::YawEstimate;
use crate::model::{FinderNet, latent_tensor};
use correlation::CorrelationConfig;
use grid::Grid;
use keypoints::{Features, KeypointConfig, describe_points, detect};
use se2::{Se2, Se2Config};
use se3::{GroundFrame, lift};
use spectral::PolarSpectrum;

use planar::{best_hypothesis, or_correlation, planar_learned};
pub use planar::{register_hypotheses, register_prepared_dems};

/// All registration settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RegisterConfig {
    /// Classical detector, descriptor and matching.
    pub keypoints: KeypointConfig,
    /// Learned keypoint extraction and matching.
    pub learned: LearnedConfig,
    /// With learned keypoints: retry with the classical ones when they find no consensus.
    pub fallback: bool,
    /// RANSAC and refinement.
    pub se2: Se2Config,
    /// Fewest RANSAC inliers for a registration (below it: [`RegisterError::NoConsensus`]).
    pub min_inliers: usize,
    /// Yaw hypotheses tried from the DYT (its estimate, then the other peaks of its shift
    /// probabilities); the one with the most inliers wins.
    pub yaw_hypotheses: usize,
    /// Also try the DYT estimate turned by +-k times `yaw_fan_deg`, k = 1..=this (the DYT
    /// errs by more than the RANSAC yaw gate when the two scans are metres apart).
    pub yaw_fan_steps: usize,
    /// Spacing of those extra hypotheses (degrees).
    pub yaw_fan_deg: f32,
    /// Also try the yaws of this many peaks of the decoded DEMs' spectral correlation, each
    /// with its half-turn twin ([`spectral`]: it does not depend on the scans' offset, which
    /// the DYT's does); 0 tries none.
    pub spectral_peaks: usize,
    /// The dense translation search over the yaw hypotheses when no keypoints find a
    /// consensus (off by default).
    pub correlation: CorrelationConfig,
}

impl Default for RegisterConfig {
    /// The default keypoint and RANSAC settings, the classical fallback on, at least 6
    /// inliers required, and the DYT's estimate as the only yaw hypothesis.
    fn default() -> Self {
        Self {
            keypoints: KeypointConfig::default(),
            learned: LearnedConfig::default(),
            fallback: true,
            se2: Se2Config::default(),
            min_inliers: 6,
            yaw_hypotheses: 1,
            yaw_fan_steps: 0,
            yaw_fan_deg: 0.0,
            spectral_peaks: 0,
            correlation: CorrelationConfig::default(),
        }
    }
}

/// A spectral yaw hypothesis this close to one already tried (degrees) is not tried again.
pub const SAME_YAW_DEG: f32 = 1.0;

/// A yaw search that cannot be run.
#[derive(Debug, thiserror::Error)]
pub enum YawSearchError {
    /// Not even the DYT's estimate is tried.
    #[error("the yaw search needs at least 1 hypothesis (the DYT's estimate)")]
    NoHypothesis,
    /// The fan's spacing is negative, not a number, or zero with fan steps.
    #[error("the yaw fan's spacing must be a positive number of degrees with fan steps (got {0})")]
    Fan(f32),
}

impl RegisterConfig {
    /// Whether the yaw search (hypotheses and fan) can be run as configured.
    pub fn check_yaw_search(&self) -> Result<(), YawSearchError> {
        if self.yaw_hypotheses == 0 {
            return Err(YawSearchError::NoHypothesis);
        }
        let deg = self.yaw_fan_deg;
        if !(deg.is_finite() && deg >= 0.0) || (self.yaw_fan_steps > 0 && deg == 0.0) {
            return Err(YawSearchError::Fan(deg));
        }
        Ok(())
    }

    /// The yaw hypotheses of every pair of a DYT estimate, in the order they are tried: the
    /// estimate, its fan, then the other peaks.
    pub fn yaw_hypotheses_of(&self, estimate: &YawEstimate) -> Vec<Vec<f32>> {
        estimate.hypotheses(self.yaw_hypotheses).into_iter().map(|h| self.with_fan(h)).collect()
    }

    /// `yaws` followed by the spectral hypotheses of the pair ([`RegisterConfig::spectral_peaks`])
    /// that are not within [`SAME_YAW_DEG`] of a yaw already listed.
    pub fn with_spectral(&self, yaws: &[f32], a: &PreparedDem, b: &PreparedDem) -> Vec<f32> {
        let mut out = yaws.to_vec();
        if self.spectral_peaks == 0 {
            return out;
        }
        for yaw in spectral::spectral_yaws(a.spectrum(), b.spectrum(), self.spectral_peaks) {
            if out.iter().all(|&y| crate::geom::angle_diff(yaw as f64, y as f64).to_degrees() > SAME_YAW_DEG as f64) {
                out.push(yaw);
            }
        }
        out
    }

    /// One pair's DYT hypotheses (estimate first) with the fan around the estimate.
    pub fn with_fan(&self, peaks: Vec<f32>) -> Vec<f32> {
        let mut out = vec![peaks[0]];
        for k in 1..=self.yaw_fan_steps {
            let d = (k as f32 * self.yaw_fan_deg).to_radians();
            out.extend([peaks[0] + d, peaks[0] - d]);
        }
        out.extend(&peaks[1..]);
        out
    }
}

/// Which keypoints a registration uses.
#[derive(Clone, Copy, Debug)]
pub enum Keypoints<'a> {
    /// The keypoint network's (with the classical fallback if the configuration asks).
    Learned(&'a KeyNet),
    /// Harris corners with yaw-steered BRIEF descriptors.
    Classical,
}

/// The keypoints that gave a registration.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum KeypointMethod {
    /// The keypoint network's.
    Learned,
    /// The classical ones (chosen, or the fallback).
    Classical,
    /// None: the dense translation search ([`correlation`]), after the keypoints found no
    /// consensus.
    Correlation,
}

/// The planar motion between two DEMs and how well it is supported.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct PlanarMatch {
    /// `p_a = R(yaw) p_b + t`, translation in metres.
    pub motion: Se2,
    /// RANSAC inliers (0 from the dense translation search).
    pub inliers: usize,
    /// Matches that entered RANSAC.
    pub matches: usize,
    /// Keypoints found in each DEM.
    pub keypoints: [usize; 2],
    /// Which keypoints gave the motion.
    pub method: KeypointMethod,
}

/// Time spent per stage (milliseconds).
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct Timings {
    /// Dequantise and decode both latents, smooth the DEMs, detect the query's keypoints.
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

/// A DEM made ready for registration: smoothed, with its classical keypoints and their
/// upright descriptors, and its learned features when a network is used (its side of a pair
/// when it is the reference).
///
/// The classical keypoints and descriptors are kept once computed, so a DEM registered
/// against several others (a query against its candidates, a cached place against later
/// queries) detects and describes them once; they are those of the first keypoint
/// configuration asked (a DEM is prepared and registered under one configuration).
#[derive(Clone, Debug)]
pub struct PreparedDem {
    /// The DEM as decoded (heights in metres): what the keypoint network reads.
    pub raw: Grid,
    /// The DEM smoothed by the keypoint configuration's sigma.
    pub smooth: Grid,
    /// Classical keypoints with upright descriptors (with [`Keypoints::Classical`]; with
    /// learned keypoints they are computed when the fallback first needs them).
    upright: OnceLock<Features>,
    /// The classical keypoints alone (a candidate's side describes them steered by the yaw).
    corners: OnceLock<Vec<[f32; 2]>>,
    /// Learned keypoints and descriptors, upright (with [`Keypoints::Learned`]).
    pub learned: Option<LearnedFeatures>,
    /// The decoded DEM's polar spectrum (computed when a spectral yaw is first asked).
    spectrum: OnceLock<PolarSpectrum>,
}

impl PreparedDem {
    /// Prepare DEMs: smooth each, detect and describe its classical keypoints upright and,
    /// with a network, its learned features (one batched forward pass).
    pub fn prepare(dems: Vec<Grid>, cfg: &RegisterConfig, keypoints: Keypoints) -> Vec<Self> {
        let n = dems.len();
        Self::prepare_first(dems, cfg, keypoints, n)
    }

    /// As [`PreparedDem::prepare`], with learned features for the first `learned` DEMs only
    /// (a candidate's are computed per pair, on the DEM turned by the yaw).
    pub(crate) fn prepare_first(
        dems: Vec<Grid>,
        cfg: &RegisterConfig,
        keypoints: Keypoints,
        learned: usize,
    ) -> Vec<Self> {
        let mut learned: Vec<Option<LearnedFeatures>> = match keypoints {
            Keypoints::Learned(net) => {
                let upright: Vec<(&Grid, f32)> = dems.iter().take(learned).map(|g| (g, 0.0)).collect();
                features_turned(net, &upright, &cfg.learned).into_iter().map(Some).collect()
            }
            Keypoints::Classical => Vec::new(),
        };
        learned.resize(dems.len(), None);
        let classical = matches!(keypoints, Keypoints::Classical);
        dems.into_iter()
            .zip(learned)
            .map(|(raw, learned)| {
                let smooth = raw.blurred(cfg.keypoints.smooth_sigma);
                let dem = Self {
                    raw,
                    smooth,
                    upright: OnceLock::new(),
                    corners: OnceLock::new(),
                    learned,
                    spectrum: OnceLock::new(),
                };
                if classical {
                    dem.upright(&cfg.keypoints);
                }
                dem
            })
            .collect()
    }

    /// The classical keypoints of the smoothed DEM (detected on first use, then kept).
    pub fn corners(&self, cfg: &KeypointConfig) -> &[[f32; 2]] {
        self.corners.get_or_init(|| detect(&self.smooth, cfg))
    }

    /// The polar spectrum of the decoded DEM (computed on first use, then kept).
    pub fn spectrum(&self) -> &PolarSpectrum {
        self.spectrum.get_or_init(|| PolarSpectrum::of(&self.raw))
    }

    /// The classical keypoints with their upright descriptors (computed on first use, then
    /// kept): the reference side of a classical registration.
    pub fn upright(&self, cfg: &KeypointConfig) -> &Features {
        self.upright.get_or_init(|| describe_points(&self.smooth, self.corners(cfg).to_vec(), 0.0, cfg))
    }
}

/// A candidate's learned features on its DEM turned by each yaw hypothesis, computed ahead
/// of [`register_turned`] (a broker computes them beside the query's own features).
pub fn turned_features(
    net: &KeyNet,
    b: &PreparedDem,
    yaws: &[f32],
    cfg: &RegisterConfig,
) -> Vec<(f32, LearnedFeatures)> {
    let turned: Vec<(&Grid, f32)> = yaws.iter().map(|&yaw| (&b.raw, yaw)).collect();
    yaws.iter().copied().zip(features_turned(net, &turned, &cfg.learned)).collect()
}

/// [`register_given_yaws`] with learned keypoints whose candidate side is already computed
/// ([`turned_features`], one entry per yaw hypothesis, most likely first); a's upright
/// learned features are computed here unless they were prepared, and so is the candidate
/// side of the spectral hypotheses the configuration asks. The same registration as
/// [`register_given_yaws`] with [`Keypoints::Learned`] gives for those hypotheses.
pub fn register_turned(
    resolution: f32,
    a: &PreparedKeyframe,
    b: &PreparedKeyframe,
    turned: &[(f32, LearnedFeatures)],
    cfg: &RegisterConfig,
    net: &KeyNet,
) -> Result<Registration, RegisterError> {
    let start = Instant::now();
    let computed;
    let fa = match &a.dem.learned {
        Some(f) => f,
        None => {
            computed = features_turned(net, &[(&a.dem.raw, 0.0)], &cfg.learned).remove(0);
            &computed
        }
    };
    let given: Vec<f32> = turned.iter().map(|(yaw, _)| *yaw).collect();
    // The spectral hypotheses need both DEMs, so their candidate side is computed here.
    let yaws = cfg.with_spectral(&given, &a.dem, &b.dem);
    let spectral = turned_features(net, &b.dem, &yaws[given.len()..], cfg);
    let features = |k: usize| if k < given.len() { &turned[k].1 } else { &spectral[k - given.len()].1 };
    let found =
        best_hypothesis(&yaws, cfg, |k, yaw| planar_learned(&a.dem, &b.dem, fa, features(k), yaw, resolution, cfg));
    let (yaw, planar) = or_correlation(found, &a.dem, &b.dem, &yaws, resolution, cfg)?;
    Ok(registration(a, b, yaw, planar, ms(start)))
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

/// Decode keyframes and smooth their DEMs, without keypoints: a candidate's side of a
/// learned registration (its features come from its DEM turned by the yaw, per pair).
pub fn prepare_candidates(
    model: &FinderNet,
    keynet: &KeyNet,
    keyframes: &[&Keyframe],
    cfg: &RegisterConfig,
) -> Result<Vec<PreparedKeyframe>, RegisterError> {
    prepare_first_keyframes(model, keyframes, cfg, Keypoints::Learned(keynet), 0)
}

/// Prepare keyframes (decode, smooth, keypoints); fails if a latent does not fit the model.
pub fn prepare_keyframes(
    model: &FinderNet,
    keyframes: &[&Keyframe],
    cfg: &RegisterConfig,
    keypoints: Keypoints,
) -> Result<Vec<PreparedKeyframe>, RegisterError> {
    prepare_first_keyframes(model, keyframes, cfg, keypoints, keyframes.len())
}

fn prepare_first_keyframes(
    model: &FinderNet,
    keyframes: &[&Keyframe],
    cfg: &RegisterConfig,
    keypoints: Keypoints,
    learned: usize,
) -> Result<Vec<PreparedKeyframe>, RegisterError> {
    let c = &model.config;
    let expected = [c.latent_channels as u16, c.latent_side() as u16, c.latent_side() as u16];
    if let Some(k) = keyframes.iter().find(|k| k.latent.shape != expected) {
        return Err(RegisterError::Shape { found: k.latent.shape, expected });
    }
    let latents: Vec<Vec<f32>> = keyframes.iter().map(|k| k.latent.dequantise()).collect();
    let refs: Vec<&[f32]> = latents.iter().map(Vec::as_slice).collect();
    let dems = PreparedDem::prepare_first(decode_dems(model, &refs), cfg, keypoints, learned);
    Ok(latents
        .into_iter()
        .zip(dems)
        .zip(keyframes)
        .map(|((latent, dem), k)| PreparedKeyframe { latent, dem, ground: k.ground })
        .collect())
}

/// Register prepared keyframe b onto prepared keyframe a (DYT yaw, keypoints, RANSAC,
/// refinement, lift). The decode timing is zero: it happened in [`prepare_keyframes`].
pub fn register_prepared(
    model: &FinderNet,
    a: &PreparedKeyframe,
    b: &PreparedKeyframe,
    cfg: &RegisterConfig,
    keypoints: Keypoints,
    device: &Device,
) -> Result<Registration, RegisterError> {
    let c = &model.config;
    let start = Instant::now();
    let estimate = model.yaw(latent_tensor(c, &[&a.latent], device), latent_tensor(c, &[&b.latent], device));
    let yaws = cfg.yaw_hypotheses_of(&estimate).swap_remove(0);
    let dyt = ms(start);
    let mut r = register_given_yaws(c.dem.resolution, a, b, &yaws, cfg, keypoints)?;
    r.timings.dyt = dyt;
    r.timings.total = ms(start);
    Ok(r)
}

/// [`register_prepared`] with the DYT's yaw hypotheses already known (most likely first), as
/// a caller that scored the pair has them; `resolution` is the DEM's metres per cell.
pub fn register_given_yaws(
    resolution: f32,
    a: &PreparedKeyframe,
    b: &PreparedKeyframe,
    yaws: &[f32],
    cfg: &RegisterConfig,
    keypoints: Keypoints,
) -> Result<Registration, RegisterError> {
    let start = Instant::now();
    let (yaw, planar) = register_hypotheses(&a.dem, &b.dem, yaws, resolution, cfg, keypoints)?;
    let planar_ms = ms(start);
    Ok(registration(a, b, yaw, planar, planar_ms))
}

/// The registration of a planar match: its lift to SE(3) with both canonical frames.
fn registration(
    a: &PreparedKeyframe,
    b: &PreparedKeyframe,
    yaw: f32,
    planar: PlanarMatch,
    planar_ms: f64,
) -> Registration {
    let m = planar.motion;
    let transform = lift(&a.ground, &b.ground, m.yaw as f64, [m.t[0] as f64, m.t[1] as f64]);
    Registration {
        transform,
        dyt_yaw: yaw,
        planar,
        timings: Timings { decode: 0.0, dyt: 0.0, planar: planar_ms, total: planar_ms },
    }
}

/// Decode latents (flat, the model's latent shape) to DEM grids in metres.
/// Computed on the CPU without burn ([`crate::infer::DecoderCpu`], the same DEMs as the
/// model's `decode`).
pub fn decode_dems(model: &FinderNet, latents: &[&[f32]]) -> Vec<Grid> {
    let c = &model.config;
    let decoder = crate::infer::DecoderCpu::of(&model.decoder);
    latents
        .iter()
        .map(|l| {
            let heights = decoder.forward(l, c.latent_channels, c.latent_side());
            Grid { n: c.dem.cells, data: heights.iter().map(|h| (h * c.height_scale).max(0.0)).collect() }
        })
        .collect()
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
    keypoints: Keypoints,
    device: &Device,
) -> Result<Registration, RegisterError> {
    let start = Instant::now();
    // No learned features yet: both come from one batched pass once the yaw is known (b's
    // on its DEM turned by the yaw).
    let prepared = prepare_first_keyframes(model, &[a, b], cfg, keypoints, 0)?;
    let decode = ms(start);
    let mut r = register_prepared(model, &prepared[0], &prepared[1], cfg, keypoints, device)?;
    r.timings.decode = decode;
    r.timings.total = ms(start);
    Ok(r)
}

#[cfg(test)]
mod tests;
