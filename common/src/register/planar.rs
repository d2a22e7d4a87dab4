//! The planar motion between two prepared DEMs: the learned or classical keypoints of
//! each side matched, RANSAC given a yaw away from the window's edge, the dense refinement;
//! the best of several yaw hypotheses, and the dense translation search when none finds a
//! consensus.

use super::correlation::correlate_hypotheses;
use super::keypoints::{describe_points, match_features};
use super::se2::{Se2, ransac_given_yaw, refine_dense};
use super::{KeypointMethod, Keypoints, PlanarMatch, PreparedDem, RegisterConfig, RegisterError};
use crate::keynet::features::{LearnedFeatures, match_learned};
use crate::keynet::features_turned;

/// Planar motion between two prepared DEMs (`resolution` metres per cell), seeded by `yaw`:
/// the rotation that turns DEM b onto DEM a. Only b's side is computed here: its learned
/// features on the DEM turned by the yaw, or its classical descriptors steered by the yaw.
pub fn register_prepared_dems(
    a: &PreparedDem,
    b: &PreparedDem,
    yaw: f32,
    resolution: f32,
    cfg: &RegisterConfig,
    keypoints: Keypoints,
) -> Result<PlanarMatch, RegisterError> {
    let Keypoints::Learned(net) = keypoints else { return planar_classical(a, b, yaw, resolution, cfg) };
    let (fa, fb) = match &a.learned {
        Some(fa) => (fa.clone(), features_turned(net, &[(&b.raw, yaw)], &cfg.learned).remove(0)),
        // Both sides in one batched pass of the network.
        None => {
            let mut f = features_turned(net, &[(&a.raw, 0.0), (&b.raw, yaw)], &cfg.learned);
            let fb = f.pop().expect("two feature sets");
            (f.pop().expect("two feature sets"), fb)
        }
    };
    planar_learned(a, b, &fa, &fb, yaw, resolution, cfg)
}

/// The learned keypoints' planar motion from both sides' features (b's on its DEM turned by
/// `yaw`), with the classical fallback when they find no consensus and the configuration
/// asks for it.
pub(super) fn planar_learned(
    a: &PreparedDem,
    b: &PreparedDem,
    fa: &LearnedFeatures,
    fb: &LearnedFeatures,
    yaw: f32,
    resolution: f32,
    cfg: &RegisterConfig,
) -> Result<PlanarMatch, RegisterError> {
    let matches = match_learned(fa, fb, &cfg.learned);
    let (pa, pb) = matched_points(&matches, &fa.points, &fb.points, a.raw.n, cfg);
    match planar_motion(a, b, &pa, &pb, yaw, resolution, cfg, [fa.len(), fb.len()], KeypointMethod::Learned) {
        Err(RegisterError::NoConsensus { .. }) if cfg.fallback => planar_classical(a, b, yaw, resolution, cfg),
        other => other,
    }
}

/// The classical keypoints' planar motion (a's upright features and b's keypoints computed
/// now if they were not yet, and kept).
fn planar_classical(
    a: &PreparedDem,
    b: &PreparedDem,
    yaw: f32,
    resolution: f32,
    cfg: &RegisterConfig,
) -> Result<PlanarMatch, RegisterError> {
    let fa = a.upright(&cfg.keypoints);
    let fb = describe_points(&b.smooth, b.corners(&cfg.keypoints).to_vec(), yaw, &cfg.keypoints);
    let matches = match_features(fa, &fb, &cfg.keypoints);
    let (pa, pb) = matched_points(&matches, &fa.points, &fb.points, a.raw.n, cfg);
    let found = [fa.points.len(), fb.points.len()];
    planar_motion(a, b, &pa, &pb, yaw, resolution, cfg, found, KeypointMethod::Classical)
}

/// The matched points of each side, less the matches with a point within the window's
/// margin of its edge ([`super::se2::Se2Config::in_window`]; all of them with no window).
fn matched_points(
    matches: &[(usize, usize)],
    a: &[[f32; 2]],
    b: &[[f32; 2]],
    n: usize,
    cfg: &RegisterConfig,
) -> (Vec<[f32; 2]>, Vec<[f32; 2]>) {
    let margin = cfg.se2.window_margin_cells;
    matches
        .iter()
        .map(|&(i, j)| (a[i], b[j]))
        .filter(|(p, q)| cfg.se2.in_window(*p, n, margin) && cfg.se2.in_window(*q, n, margin))
        .unzip()
}

/// RANSAC given the yaw on matched points, checked against the required inliers, then the
/// dense refinement; the motion in metres.
#[allow(clippy::too_many_arguments)]
fn planar_motion(
    a: &PreparedDem,
    b: &PreparedDem,
    pa: &[[f32; 2]],
    pb: &[[f32; 2]],
    yaw: f32,
    resolution: f32,
    cfg: &RegisterConfig,
    keypoints: [usize; 2],
    method: KeypointMethod,
) -> Result<PlanarMatch, RegisterError> {
    let matches = pa.len();
    let no_consensus = |inliers| RegisterError::NoConsensus { inliers, matches, required: cfg.min_inliers };
    let (motion, inliers) = ransac_given_yaw(pa, pb, yaw, &cfg.se2, cfg.min_inliers).ok_or_else(|| no_consensus(0))?;
    if inliers.len() < cfg.min_inliers {
        return Err(no_consensus(inliers.len()));
    }
    let refined = refine_dense(&a.smooth, &b.smooth, motion, &cfg.se2);
    Ok(PlanarMatch {
        motion: Se2 { yaw: refined.yaw, t: [refined.t[0] * resolution, refined.t[1] * resolution] },
        inliers: inliers.len(),
        matches,
        keypoints,
        method,
    })
}

/// [`register_prepared_dems`] from each yaw hypothesis in turn (most likely first), then
/// from the spectral ones the configuration asks ([`RegisterConfig::with_spectral`]); the
/// motion with the most inliers wins, with the yaw that seeded it. The error of the first
/// hypothesis is returned when none registers.
pub fn register_hypotheses(
    a: &PreparedDem,
    b: &PreparedDem,
    yaws: &[f32],
    resolution: f32,
    cfg: &RegisterConfig,
    keypoints: Keypoints,
) -> Result<(f32, PlanarMatch), RegisterError> {
    let yaws = cfg.with_spectral(yaws, a, b);
    let found = best_hypothesis(&yaws, cfg, |_, yaw| register_prepared_dems(a, b, yaw, resolution, cfg, keypoints));
    or_correlation(found, a, b, &yaws, resolution, cfg)
}

/// `found`, or when it is a missing consensus and the configuration asks for it, the dense
/// translation search over the same yaws; the keypoints' error when that scores below its
/// line too.
pub(super) fn or_correlation(
    found: Result<(f32, PlanarMatch), RegisterError>,
    a: &PreparedDem,
    b: &PreparedDem,
    yaws: &[f32],
    resolution: f32,
    cfg: &RegisterConfig,
) -> Result<(f32, PlanarMatch), RegisterError> {
    let c = &cfg.correlation;
    match found {
        Err(e @ RegisterError::NoConsensus { .. }) if c.enabled() => {
            let max_shift = c.max_shift_m / resolution;
            let found = correlate_hypotheses(&a.smooth, &b.smooth, yaws, max_shift, c, &cfg.se2).ok_or(e)?;
            let m = found.motion;
            let motion = Se2 { yaw: m.yaw, t: [m.t[0] * resolution, m.t[1] * resolution] };
            let keypoints = [0, 0];
            Ok((
                found.seed_yaw,
                PlanarMatch { motion, inliers: 0, matches: 0, keypoints, method: KeypointMethod::Correlation },
            ))
        }
        other => other,
    }
}

/// The motion with the most inliers over the yaw hypotheses (tried in turn by `one`), with
/// the yaw that seeded it; the first error when none registers.
pub(super) fn best_hypothesis(
    yaws: &[f32],
    cfg: &RegisterConfig,
    mut one: impl FnMut(usize, f32) -> Result<PlanarMatch, RegisterError>,
) -> Result<(f32, PlanarMatch), RegisterError> {
    let mut best: Option<(f32, PlanarMatch)> = None;
    let mut first_error = None;
    for (k, &yaw) in yaws.iter().enumerate() {
        match one(k, yaw) {
            Ok(m) if best.as_ref().is_none_or(|(_, b)| m.inliers > b.inliers) => best = Some((yaw, m)),
            Ok(_) => {}
            Err(e) => {
                first_error.get_or_insert(e);
            }
        }
    }
    best.ok_or_else(|| {
        first_error.unwrap_or(RegisterError::NoConsensus { inliers: 0, matches: 0, required: cfg.min_inliers })
    })
}
