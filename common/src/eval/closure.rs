//! Loop-closure accuracy on the true loops of a sequence: translation and rotation errors of
//! an estimated relative transform against the ground-truth poses (DESIGN.md section 3):
//! TE = |t_gt - t_est|, RE yaw-only (as LCDNet) and the full 3-D geodesic angle; a pair
//! succeeds with TE <= 2 m and 3-D RE <= 5 deg. The pairs revisited in the same direction and
//! in reverse (headings more than 90 degrees apart) are also summarised apart.

use nalgebra::{Isometry3, Vector3};
use serde::{Deserialize, Serialize};

use crate::eval::loops::LoopProtocol;
use crate::eval::stats::{Summary, summarise};
use crate::register::se3::errors;

/// Success thresholds.
pub const SUCCESS_TE_M: f64 = 2.0;
/// Success thresholds.
pub const SUCCESS_RE_DEG: f64 = 5.0;

/// Errors of one registered pair.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PairError {
    /// Translation error (m).
    pub te: f64,
    /// Yaw error (deg).
    pub re_yaw: f64,
    /// 3-D rotation error (deg).
    pub re_3d: f64,
}

impl PairError {
    /// Errors of `estimate` against `truth`.
    pub fn of(estimate: &Isometry3<f64>, truth: &Isometry3<f64>) -> Self {
        let (te, re_yaw, re_3d) = errors(estimate, truth);
        Self { te, re_yaw, re_3d }
    }

    /// Within the success thresholds.
    pub fn success(&self) -> bool {
        self.te <= SUCCESS_TE_M && self.re_3d <= SUCCESS_RE_DEG
    }
}

/// What one registration method achieved on the true loops.
#[derive(Clone, Debug, Serialize)]
pub struct ClosureResult {
    /// Method.
    pub name: String,
    /// True loop pairs tried.
    pub pairs: usize,
    /// Pairs the method returned a transform for.
    pub registered: usize,
    /// TE over all pairs (m); a pair without a transform counts as infinitely wrong.
    pub te: Summary,
    /// Yaw RE over all pairs (deg), failures infinite.
    pub re_yaw: Summary,
    /// 3-D RE over all pairs (deg), failures infinite.
    pub re_3d: Summary,
    /// Share of all pairs within TE <= 2 m and RE <= 5 deg.
    pub success_rate: f64,
    /// Mean TE (m) over the successful pairs.
    pub te_mean_successful: f64,
    /// Mean 3-D RE (deg) over the successful pairs.
    pub re_mean_successful: f64,
    /// Mean wall time per pair (ms).
    pub ms_per_pair: f64,
    /// The pairs revisited in the same direction and those in reverse, apart.
    pub by_direction: ByDirection,
}

/// Heading difference (degrees) beyond which a revisit is in reverse.
pub const REVERSE_HEADING_DEG: f64 = 90.0;

/// Whether the true relative transform of a pair turns the sensor's heading (its x axis in
/// the plane) by more than [`REVERSE_HEADING_DEG`].
pub fn is_reverse(truth: &Isometry3<f64>) -> bool {
    let x = truth.rotation * Vector3::x();
    x.y.atan2(x.x).to_degrees().abs() > REVERSE_HEADING_DEG
}

/// Closure figures of the pairs revisited in one direction.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DirectionFigures {
    /// Pairs tried.
    pub pairs: usize,
    /// Share of them within the success thresholds.
    pub success_rate: f64,
    /// Median translation error (m), failures infinitely wrong; none when over half failed
    /// or there is no pair.
    pub te_median_m: Option<f64>,
    /// Median 3-D rotation error (degrees), as the translation's.
    pub re_median_deg: Option<f64>,
}

/// Closure figures in the same direction and in reverse.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ByDirection {
    /// Headings within [`REVERSE_HEADING_DEG`] of each other.
    pub same: DirectionFigures,
    /// Headings further apart.
    pub reverse: DirectionFigures,
}

impl ByDirection {
    /// Split the errors of the pairs by `reverse` (one flag per pair).
    pub fn of(errs: &[Option<PairError>], reverse: &[bool]) -> Self {
        let figures = |want: bool| {
            let part: Vec<Option<PairError>> =
                errs.iter().zip(reverse).filter(|(_, r)| **r == want).map(|(e, _)| *e).collect();
            let median = |f: fn(&PairError) -> f64| {
                let v: Vec<f64> = part.iter().map(|e| e.as_ref().map_or(f64::INFINITY, f)).collect();
                Some(summarise(&v).median).filter(|m| m.is_finite())
            };
            DirectionFigures {
                pairs: part.len(),
                success_rate: part.iter().flatten().filter(|e| e.success()).count() as f64 / part.len().max(1) as f64,
                te_median_m: median(|e| e.te),
                re_median_deg: median(|e| e.re_3d),
            }
        };
        Self { same: figures(false), reverse: figures(true) }
    }
}

/// Summarise the errors of one method (`None`: no transform returned); `reverse` flags the
/// pairs revisited in reverse.
pub fn summarise_closure(name: &str, errs: &[Option<PairError>], reverse: &[bool], seconds: f64) -> ClosureResult {
    let pick =
        |f: fn(&PairError) -> f64| -> Vec<f64> { errs.iter().map(|e| e.as_ref().map_or(f64::INFINITY, f)).collect() };
    let ok: Vec<&PairError> = errs.iter().flatten().filter(|e| e.success()).collect();
    let mean = |v: Vec<f64>| if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 };
    ClosureResult {
        name: name.to_owned(),
        pairs: errs.len(),
        registered: errs.iter().flatten().count(),
        te: summarise(&pick(|e| e.te)),
        re_yaw: summarise(&pick(|e| e.re_yaw)),
        re_3d: summarise(&pick(|e| e.re_3d)),
        success_rate: ok.len() as f64 / errs.len().max(1) as f64,
        te_mean_successful: mean(ok.iter().map(|e| e.te).collect()),
        re_mean_successful: mean(ok.iter().map(|e| e.re_3d).collect()),
        ms_per_pair: seconds * 1e3 / errs.len().max(1) as f64,
        by_direction: ByDirection::of(errs, reverse),
    }
}

impl ClosureResult {
    /// One line for the terminal.
    pub fn summary(&self) -> String {
        format!(
            "{:<44} TE median {:.3} m, RE median {:.3} deg (yaw {:.3}), success {:.1} % of {} pairs ({} registered; same direction {:.1} % of {}, reverse {:.1} % of {}), {:.1} ms/pair",
            self.name,
            self.te.median,
            self.re_3d.median,
            self.re_yaw.median,
            100.0 * self.success_rate,
            self.pairs,
            self.registered,
            100.0 * self.by_direction.same.success_rate,
            self.by_direction.same.pairs,
            100.0 * self.by_direction.reverse.success_rate,
            self.by_direction.reverse.pairs,
            self.ms_per_pair
        )
    }
}

/// The true loops of a sequence under `protocol`: each query with a real loop and its
/// nearest database frame (by ground-truth position).
pub fn true_loop_pairs(positions: &[Vector3<f64>], protocol: &LoopProtocol) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for i in protocol.queries(positions.len()) {
        let Some(end) = protocol.database_end(i) else { continue };
        let best = (0..end)
            .map(|j| (j, (positions[j] - positions[i]).norm()))
            .filter(|(_, d)| *d <= protocol.positive_radius)
            .min_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((j, _)) = best {
            out.push((i, j));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    /// Failures count as infinitely wrong in the medians and as failures in the rate.
    #[test]
    fn failures_count_against_the_method() {
        let truth = Isometry3::identity();
        let near = Isometry3::from_parts(Translation3::new(0.1, 0.0, 0.0), UnitQuaternion::identity());
        let far = Isometry3::from_parts(Translation3::new(3.0, 0.0, 0.0), UnitQuaternion::identity());
        let errs = [Some(PairError::of(&near, &truth)), Some(PairError::of(&far, &truth)), None, None];
        let r = summarise_closure("x", &errs, &[false; 4], 1.0);
        assert_eq!((r.pairs, r.registered), (4, 2));
        assert!((r.success_rate - 0.25).abs() < 1e-12);
        assert!(r.te.median.is_infinite(), "two of four failed: the median is a failure");
        assert!((r.te_mean_successful - 0.1).abs() < 1e-12);
    }

    /// A pair is in reverse when the true transform turns the heading by more than 90
    /// degrees either way, whatever its roll, pitch and translation.
    #[test]
    fn reverse_revisits_are_the_ones_turned_past_ninety_degrees() {
        let turned = |yaw_deg: f64, roll: f64| {
            let r = UnitQuaternion::from_euler_angles(roll, 0.05, yaw_deg.to_radians());
            Isometry3::from_parts(Translation3::new(4.0, -2.0, 0.3), r)
        };
        for (yaw, reverse) in [(0.0, false), (89.0, false), (-89.0, false), (91.0, true), (-149.0, true), (180.0, true)]
        {
            assert_eq!(is_reverse(&turned(yaw, 0.1)), reverse, "yaw {yaw} deg");
        }
    }

    /// The split summarises each direction's own pairs: rates and medians of the pairs in
    /// that direction only, no median when over half of them failed or there is none.
    #[test]
    fn the_direction_split_summarises_each_directions_pairs() {
        let truth = Isometry3::identity();
        let off = |x: f64| Some(PairError::of(&Isometry3::translation(x, 0.0, 0.0), &truth));
        let errs = [off(0.1), off(0.3), off(3.0), None, off(0.2)];
        let reverse = [false, false, false, true, true];
        let r = summarise_closure("x", &errs, &reverse, 1.0).by_direction;
        assert_eq!((r.same.pairs, r.reverse.pairs), (3, 2));
        assert!((r.same.success_rate - 2.0 / 3.0).abs() < 1e-12);
        assert!((r.same.te_median_m.unwrap() - 0.3).abs() < 1e-12);
        assert!((r.reverse.success_rate - 0.5).abs() < 1e-12);
        assert_eq!(r.reverse.te_median_m, None, "one of two failed: the median is a failure");
        let none = ByDirection::of(&errs[..3], &[false; 3]).reverse;
        assert_eq!((none.pairs, none.success_rate, none.te_median_m), (0, 0.0, None));
    }
}
