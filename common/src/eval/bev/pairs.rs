//! SE(2) registration of every positive pair of the protocol from the two keyframes alone
//! (decoded DEMs, DYT yaw, keypoints, RANSAC, dense refinement), against the ground-truth
//! relative pose of the two LiDAR frames.

use std::time::Instant;

use nalgebra::Isometry3;
use rayon::prelude::*;
use serde::Serialize;

use super::frames::PreparedFrame;
use crate::eval::closure::{SUCCESS_RE_DEG, SUCCESS_TE_M};
use crate::eval::stats::{Summary, summarise};
use crate::geom::angle_diff;
use crate::model::FinderNet;
use crate::model::dyt_fast::{PolarFft, yaw_of};
use crate::register::{KeypointMethod, Keypoints, RegisterConfig, register_hypotheses};

/// The planar relative pose `T_ab` (maps b's points into a's frame) as (yaw, [x, y]),
/// with frame a turned by `turn_a` and frame b by `turn_b` (the rotated variant).
pub fn planar_truth(a: &Isometry3<f64>, b: &Isometry3<f64>, turn_a: f64, turn_b: f64) -> (f64, [f64; 2]) {
    let t = a.inverse() * b;
    let yaw = t.rotation.euler_angles().2 + turn_a - turn_b;
    let (s, c) = turn_a.sin_cos();
    let (x, y) = (t.translation.x, t.translation.y);
    (yaw, [c * x - s * y, s * x + c * y])
}

/// Errors of one pair: translation (m) and yaw (deg); `None` when nothing registered.
pub type PairErrors = Option<(f64, f64)>;

/// One pair's outcome.
#[derive(Clone, Copy, Debug)]
struct PairOutcome {
    /// The DYT's yaw error (deg).
    dyt: f64,
    /// The registration's errors.
    errs: PairErrors,
    /// What registered it.
    method: Option<KeypointMethod>,
    /// The registered translation (m), `None` when nothing registered.
    estimate: Option<[f64; 2]>,
}

/// One registered pair, for a per-pair table.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct PairRow {
    /// Frame a (the query).
    pub a: usize,
    /// Frame b (the database frame).
    pub b: usize,
    /// True relative yaw (deg).
    pub true_yaw_deg: f64,
    /// True planar offset (m).
    pub true_offset_m: f64,
    /// The DYT's yaw error (deg).
    pub dyt_yaw_err_deg: f64,
    /// Translation error (m), `None` when nothing registered.
    pub te_m: Option<f64>,
    /// Yaw error (deg), `None` when nothing registered.
    pub yaw_err_deg: Option<f64>,
    /// Length of the registered translation (m): near 0 when the registration stayed
    /// where it started.
    pub est_offset_m: Option<f64>,
    /// The translation error along the true offset's direction (m; negative: the
    /// registration fell short of the true offset, `-true_offset_m` when it found none).
    pub te_along_m: Option<f64>,
    /// What registered the pair (learned or classical keypoints, or the dense translation
    /// search), `None` when nothing did.
    pub method: Option<KeypointMethod>,
}

/// Registration accuracy of one method over the positive pairs.
#[derive(Clone, Debug, Serialize)]
pub struct RegistrationResult {
    /// Pairs tried.
    pub pairs: usize,
    /// Pairs that gave a motion.
    pub registered: usize,
    /// Of them, those the dense translation search registered after the keypoints found no
    /// consensus.
    pub by_correlation: usize,
    /// Share within 2 m and 5 degrees.
    pub success_rate: f64,
    /// Median translation error (m), a failure counting as infinite.
    pub te_median_m: f64,
    /// Median yaw error (deg), a failure counting as infinite.
    pub yaw_median_deg: f64,
    /// Translation error over the registered pairs (m).
    pub te_m: Summary,
    /// Yaw error over the registered pairs (deg).
    pub yaw_deg: Summary,
    /// The DYT's yaw error before registration (deg), every pair.
    pub dyt_yaw_err_deg: Summary,
    /// Wall time per pair (ms): the run's wall time over the pairs (pairs run in parallel).
    pub ms_per_pair: f64,
    /// Success by the pairs' true planar offset, in bands of 1 m from 0.
    pub by_offset: Vec<OffsetBand>,
}

/// The pairs whose true offset lies in `[from_m, from_m + 1)` and how many succeeded.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct OffsetBand {
    /// Lower edge of the band (m).
    pub from_m: f64,
    /// Pairs in the band.
    pub pairs: usize,
    /// Share of them within 2 m and 5 degrees.
    pub success_rate: f64,
}

/// Whether a pair's errors are within the success line (2 m, 5 degrees).
fn succeeded(errs: &PairErrors) -> bool {
    errs.is_some_and(|(te, re)| te <= SUCCESS_TE_M && re <= SUCCESS_RE_DEG)
}

/// Success per 1 m band of the true offsets (bands without pairs are left out).
fn offset_bands(offsets: &[f64], errs: &[PairErrors]) -> Vec<OffsetBand> {
    let mut bands: std::collections::BTreeMap<u32, (usize, usize)> = std::collections::BTreeMap::new();
    for (offset, e) in offsets.iter().zip(errs) {
        let band = bands.entry(offset.max(0.0) as u32).or_default();
        band.0 += 1;
        band.1 += succeeded(e) as usize;
    }
    bands
        .into_iter()
        .map(|(b, (pairs, ok))| OffsetBand { from_m: b as f64, pairs, success_rate: ok as f64 / pairs as f64 })
        .collect()
}

/// Summarise per-pair errors (with the DYT's yaw errors, degrees, the pairs' true offsets,
/// metres, and how many of them the dense translation search registered).
pub fn summarise_pairs(
    errs: &[PairErrors],
    dyt: &[f64],
    offsets: &[f64],
    by_correlation: usize,
    seconds: f64,
) -> RegistrationResult {
    let inf = |f: fn(&(f64, f64)) -> f64| errs.iter().map(|e| e.as_ref().map_or(f64::INFINITY, f)).collect::<Vec<_>>();
    let ok = errs.iter().filter(|e| succeeded(e)).count();
    RegistrationResult {
        pairs: errs.len(),
        registered: errs.iter().flatten().count(),
        by_correlation,
        success_rate: ok as f64 / errs.len().max(1) as f64,
        te_median_m: summarise(&inf(|e| e.0)).median,
        yaw_median_deg: summarise(&inf(|e| e.1)).median,
        te_m: summarise(&errs.iter().flatten().map(|e| e.0).collect::<Vec<_>>()),
        yaw_deg: summarise(&errs.iter().flatten().map(|e| e.1).collect::<Vec<_>>()),
        dyt_yaw_err_deg: summarise(dyt),
        ms_per_pair: seconds * 1e3 / errs.len().max(1) as f64,
        by_offset: offset_bands(offsets, errs),
    }
}

/// Register frame b onto frame a (both prepared) and compare with the truth.
#[allow(clippy::too_many_arguments)]
fn pair_errors(
    model: &FinderNet,
    a: &PreparedFrame,
    b: &PreparedFrame,
    truth: (f64, [f64; 2]),
    cfg: &RegisterConfig,
    keypoints: Keypoints,
) -> PairOutcome {
    let c = &model.config;
    let dyt = yaw_of(&PolarFft::new(c), &a.spectrum, &b.spectrum, c.dyt_temperature);
    let yaws = cfg.with_fan(dyt.hypotheses(cfg.yaw_hypotheses));
    let dyt = angle_diff(yaws[0] as f64, truth.0).to_degrees();
    let found = register_hypotheses(&a.dem, &b.dem, &yaws, c.dem.resolution, cfg, keypoints).ok();
    let estimate = found.map(|(_, m)| [m.motion.t[0] as f64, m.motion.t[1] as f64]);
    let errs = found.zip(estimate).map(|((_, m), t)| {
        let te = (t[0] - truth.1[0]).hypot(t[1] - truth.1[1]);
        (te, angle_diff(m.motion.yaw as f64, truth.0).to_degrees())
    });
    PairOutcome { dyt, errs, method: found.map(|(_, m)| m.method), estimate }
}

/// The error of `estimate` along the direction of `truth` (m); the whole error when the
/// truth is no offset.
fn error_along(estimate: [f64; 2], truth: [f64; 2]) -> f64 {
    let (d, len) = ([estimate[0] - truth[0], estimate[1] - truth[1]], truth[0].hypot(truth[1]));
    if len < 1e-9 { d[0].hypot(d[1]) } else { (d[0] * truth[0] + d[1] * truth[1]) / len }
}

/// Register every `(a, b)` pair of `pairs` (frame indices into `frames`) with `keypoints`
/// and summarise against `truth[k]` for pair k. Pairs run in parallel.
pub fn register_pairs(
    model: &FinderNet,
    frames: &[PreparedFrame],
    pairs: &[(usize, usize)],
    truth: &[(f64, [f64; 2])],
    cfg: &RegisterConfig,
    keypoints: Keypoints,
) -> (RegistrationResult, Vec<PairRow>) {
    let start = Instant::now();
    let outcomes: Vec<PairOutcome> = pairs
        .par_iter()
        .zip(truth)
        .map(|(&(a, b), &t)| pair_errors(model, &frames[a], &frames[b], t, cfg, keypoints))
        .collect();
    let seconds = start.elapsed().as_secs_f64();
    let dyt: Vec<f64> = outcomes.iter().map(|o| o.dyt).collect();
    let errs: Vec<PairErrors> = outcomes.iter().map(|o| o.errs).collect();
    let offsets: Vec<f64> = truth.iter().map(|t| t.1[0].hypot(t.1[1])).collect();
    let rows = pairs
        .iter()
        .zip(truth.iter().zip(&offsets))
        .zip(&outcomes)
        .map(|((&(a, b), (t, &offset)), o)| PairRow {
            a,
            b,
            true_yaw_deg: t.0.to_degrees(),
            true_offset_m: offset,
            dyt_yaw_err_deg: o.dyt,
            te_m: o.errs.map(|e| e.0),
            yaw_err_deg: o.errs.map(|e| e.1),
            est_offset_m: o.estimate.map(|e| e[0].hypot(e[1])),
            te_along_m: o.estimate.map(|e| error_along(e, t.1)),
            method: o.method,
        })
        .collect();
    let by_correlation = outcomes.iter().filter(|o| o.method == Some(KeypointMethod::Correlation)).count();
    (summarise_pairs(&errs, &dyt, &offsets, by_correlation, seconds), rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The error along the true offset is negative when the registration falls short of
    /// it (the whole offset when it stays at no shift), 0 for an error across it, and the
    /// error's length for a pair with no offset.
    #[test]
    fn the_error_is_measured_along_the_true_offset() {
        assert!((error_along([0.0, 0.0], [3.0, 4.0]) + 5.0).abs() < 1e-12);
        assert!(error_along([3.0 - 4.0, 4.0 + 3.0], [3.0, 4.0]).abs() < 1e-12);
        assert!((error_along([6.0, 8.0], [3.0, 4.0]) - 5.0).abs() < 1e-12);
        assert!((error_along([0.3, -0.4], [0.0, 0.0]) - 0.5).abs() < 1e-12);
    }

    /// Pairs fall into 1 m bands of their true offset; a failure, an unregistered pair and
    /// a yaw beyond the line count against their band's success.
    #[test]
    fn success_is_counted_per_metre_of_offset() {
        let offsets = [0.2, 0.9, 1.0, 4.99, 4.5, 4.1];
        let errs = [Some((0.1, 0.2)), Some((2.5, 0.1)), Some((0.3, 0.3)), None, Some((0.2, 6.0)), Some((1.9, 4.9))];
        let bands = offset_bands(&offsets, &errs);
        let got: Vec<(f64, usize, f64)> = bands.iter().map(|b| (b.from_m, b.pairs, b.success_rate)).collect();
        assert_eq!(got, vec![(0.0, 2, 0.5), (1.0, 1, 1.0), (4.0, 3, 1.0 / 3.0)]);
        let summary = summarise_pairs(&errs, &[0.0; 6], &offsets, 0, 1.0);
        assert_eq!(summary.by_offset.len(), 3);
        assert!((summary.success_rate - 3.0 / 6.0).abs() < 1e-12);
    }
}
