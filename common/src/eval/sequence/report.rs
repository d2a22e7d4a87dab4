//! The typed report of `findernet eval` (its JSON is `report.json` and `--json`): the model's
//! figures at the top level, every peer and ablation under `baselines`.

use serde::{Deserialize, Serialize};

use crate::eval::closure::{ByDirection, ClosureResult, SUCCESS_RE_DEG, SUCCESS_TE_M};
use crate::eval::place::{MethodResult, PlaceEvalConfig};
use crate::eval::provenance::Provenance;
use crate::register::RegisterConfig;
use crate::register::correlation::CorrelationConfig;
use crate::register::se2::Se2Config;

/// Loop-detection figures of one method.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlaceFigures {
    /// LCDNet protocol 1.
    pub ap_fp: f64,
    /// LCDNet protocol 2.
    pub ap_fn: f64,
    /// Share of the queries with a real loop whose top-1 candidate is one.
    pub recall_at_1: f64,
    /// AP over every scored pair.
    pub ap_pairs: Option<f64>,
    /// Yaw error on true loops (degrees), for methods that estimate a yaw.
    pub yaw_err_median_deg: Option<f64>,
    /// Its 95th percentile.
    pub yaw_err_p95_deg: Option<f64>,
    /// Share of queries with a loop whose pre-filter candidates hold a true match.
    pub recall_at_k: Option<f64>,
    /// The share for the pre-filter's first 10 candidates alone (absent in older reports).
    #[serde(default)]
    pub key_recall_at_10: Option<f64>,
    /// The share for the first 10 candidates after the learned distance re-ranked all of
    /// them (absent in older reports).
    #[serde(default)]
    pub reranked_recall_at_10: Option<f64>,
    /// FinderNet's gated AP, which reads the ground truth (optimistic).
    pub gated_ap_uses_ground_truth: Option<f64>,
    /// Its top-1 variant.
    pub gated_top1_ap_uses_ground_truth: Option<f64>,
    /// Query frames.
    pub queries: usize,
    /// Queries with a real loop.
    pub queries_with_loop: usize,
    /// Mean time of one query's search (ms); none for the reference rankings.
    pub ms_per_query: Option<f64>,
}

impl From<&MethodResult> for PlaceFigures {
    fn from(r: &MethodResult) -> Self {
        Self {
            ap_fp: r.report.ap_fp,
            ap_fn: r.report.ap_fn,
            recall_at_1: r.report.recall_at_1,
            ap_pairs: r.report.ap_pairs,
            yaw_err_median_deg: r.yaw_err_deg.map(|s| s.median),
            yaw_err_p95_deg: r.yaw_err_deg.map(|s| s.p95),
            recall_at_k: r.recall_at_k,
            key_recall_at_10: r.key_recall_at_10,
            reranked_recall_at_10: r.reranked_recall_at_10,
            gated_ap_uses_ground_truth: r.report.gated_ap,
            gated_top1_ap_uses_ground_truth: r.report.gated_top1_ap,
            queries: r.report.queries,
            queries_with_loop: r.report.queries_with_loop,
            ms_per_query: r.ms_per_query,
        }
    }
}

/// The evaluation's own check on the same labels: the oracle must score 1, a shuffled
/// ranking the base rate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sanity {
    /// Ranking by the true distance.
    pub oracle: PlaceFigures,
    /// A seeded random ranking.
    pub shuffled: PlaceFigures,
}

/// Loop detection by the model, with the protocol and the sanity check.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlaceSection {
    /// The model's figures (at the top level of the JSON).
    #[serde(flatten)]
    pub ours: PlaceFigures,
    /// The protocols and the pre-filter size.
    pub protocol: PlaceEvalConfig,
    /// Oracle and shuffled rankings.
    pub sanity: Sanity,
}

/// Loop-closure figures of one method over the true loops.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClosureFigures {
    /// Median translation error (m); none when over half the pairs failed (a failure is
    /// infinitely wrong).
    pub te_median_m: Option<f64>,
    /// Mean translation error of the successful pairs (m); none without a success.
    pub te_mean_successful_m: Option<f64>,
    /// Median 3-D rotation error (degrees).
    pub re_median_deg: Option<f64>,
    /// Median yaw error (degrees).
    pub re_yaw_median_deg: Option<f64>,
    /// Mean rotation error of the successful pairs (degrees).
    pub re_mean_successful_deg: Option<f64>,
    /// Share of pairs within the success thresholds.
    pub success_rate: f64,
    /// Pairs tried.
    pub pairs: usize,
    /// Pairs that returned a transform.
    pub registered: usize,
    /// Mean wall time per pair (ms).
    pub ms_per_pair: f64,
    /// The pairs revisited in the same direction and in reverse, apart (older reports: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub by_direction: Option<ByDirection>,
}

impl From<&ClosureResult> for ClosureFigures {
    fn from(r: &ClosureResult) -> Self {
        Self {
            te_median_m: finite(r.te.median),
            te_mean_successful_m: finite(r.te_mean_successful),
            re_median_deg: finite(r.re_3d.median),
            re_yaw_median_deg: finite(r.re_yaw.median),
            re_mean_successful_deg: finite(r.re_mean_successful),
            success_rate: r.success_rate,
            pairs: r.pairs,
            registered: r.registered,
            ms_per_pair: r.ms_per_pair,
            by_direction: Some(r.by_direction),
        }
    }
}

/// A figure that is a number (a median over mostly failed pairs is infinite, a mean over
/// no pair is NaN): JSON has neither.
fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// What counts as a successful closure, and which loops were tried.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClosureProtocol {
    /// Largest translation error of a success (m).
    pub success_te_m: f64,
    /// Largest rotation error of a success (degrees).
    pub success_re_deg: f64,
    /// Every n-th true loop is registered.
    pub every_nth_true_loop: usize,
    /// The registration's yaw search: the DYT's hypotheses tried, and the fan of extra
    /// yaws around its estimate (steps of `yaw_fan_deg` each way). Older reports: the
    /// estimate alone.
    #[serde(default)]
    pub yaw_search: YawSearch,
    /// The dense translation search when no keypoints agree (older reports: off).
    #[serde(default)]
    pub correlation: CorrelationConfig,
    /// RANSAC, the dense refinement and the window (older reports: not recorded).
    #[serde(default)]
    pub se2: Option<Se2Config>,
}

impl ClosureProtocol {
    /// The thresholds of [`crate::eval::closure`], every `step`-th loop, with the yaw search of
    /// `register`.
    pub fn every(step: usize, register: &RegisterConfig) -> Self {
        Self {
            success_te_m: SUCCESS_TE_M,
            success_re_deg: SUCCESS_RE_DEG,
            every_nth_true_loop: step,
            yaw_search: YawSearch::of(register),
            correlation: register.correlation,
            se2: Some(register.se2),
        }
    }
}

/// Which yaws a registration tries.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct YawSearch {
    /// Peaks of the DYT's shift probabilities tried, the estimate first.
    pub yaw_hypotheses: usize,
    /// Extra yaws each way around the estimate.
    pub yaw_fan_steps: usize,
    /// Their spacing (degrees).
    pub yaw_fan_deg: f32,
    /// Peaks of the decoded DEMs' spectral correlation tried, each with its half-turn twin
    /// (older reports: none).
    #[serde(default)]
    pub spectral_peaks: usize,
}

impl YawSearch {
    /// The search of `register`.
    pub fn of(register: &RegisterConfig) -> Self {
        Self {
            yaw_hypotheses: register.yaw_hypotheses,
            yaw_fan_steps: register.yaw_fan_steps,
            yaw_fan_deg: register.yaw_fan_deg,
            spectral_peaks: register.spectral_peaks,
        }
    }
}

impl Default for YawSearch {
    fn default() -> Self {
        Self::of(&RegisterConfig::default())
    }
}

/// Loop closure by the model (the keyframes as sent), with the protocol.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClosureSection {
    /// The model's figures (at the top level of the JSON).
    #[serde(flatten)]
    pub ours: ClosureFigures,
    /// Thresholds and sampling.
    pub closure_protocol: ClosureProtocol,
}

/// Peers and ablations on the same frames and labels; absent when not run.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Baselines {
    /// Scan Context as published (sensor frame, 2 m lidar height).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scancontext: Option<PlaceFigures>,
    /// Scan Context as the authors' Python port computes it (sensor frame, 2 m lidar height,
    /// 0.5 m voxels, far points in the last ring, heights below zero read as empty).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scancontext_python: Option<PlaceFigures>,
    /// Scan Context on our canonical frame.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scancontext_canonical: Option<PlaceFigures>,
    /// MapClosures (its own odometry, local maps, BEV density, ORB, RANSAC), run by
    /// `scripts/peers/map_closures.sh`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub map_closures: Option<PlaceFigures>,
    /// The model on DEMs that are not levelled.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub no_canonicalisation: Option<PlaceFigures>,
    /// The model without the yaw alignment.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub no_dyt: Option<PlaceFigures>,
    /// A model retrained without canonicalisation (unlevelled DEMs in training and here).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub retrained_no_canonicalisation: Option<PlaceFigures>,
    /// A model retrained without the DYT (its head trained and used on unturned pairs).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub retrained_no_dyt: Option<PlaceFigures>,
    /// Learned keypoints without the classical fallback.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub closure_learned_no_fallback: Option<ClosureFigures>,
    /// Classical keypoints alone.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub closure_classical_keypoints: Option<ClosureFigures>,
    /// Without the dense refinement.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub closure_no_refinement: Option<ClosureFigures>,
    /// Keypoints on the DEMs before compression.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub closure_uncompressed_dems: Option<ClosureFigures>,
    /// Point-to-plane ICP from the identity on the raw clouds.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub icp: Option<ClosureFigures>,
    /// Point-to-plane ICP on the raw clouds from Scan Context's yaw (canonical frames).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub icp_from_scancontext_yaw: Option<ClosureFigures>,
}

/// The whole report of one sequence.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SequenceReport {
    /// Commit, date, machine and command of the run.
    pub provenance: Provenance,
    /// The sequence folder.
    pub sequence: String,
    /// Its frames.
    pub frames: usize,
    /// Bits per latent code on the wire.
    pub bits: u8,
    /// Mean size of a whole keyframe message at those bits.
    pub bytes_per_keyframe: f64,
    /// Loop detection, when run.
    #[serde(flatten)]
    pub place: Option<PlaceSection>,
    /// Loop closure, when run.
    #[serde(flatten)]
    pub closure: Option<ClosureSection>,
    /// Peers and ablations.
    pub baselines: Baselines,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn figures(ap: f64) -> PlaceFigures {
        PlaceFigures {
            ap_fp: ap,
            ap_fn: ap,
            recall_at_1: ap,
            ap_pairs: None,
            yaw_err_median_deg: Some(1.5),
            yaw_err_p95_deg: Some(4.0),
            recall_at_k: Some(0.9),
            key_recall_at_10: Some(0.8),
            reranked_recall_at_10: Some(0.85),
            gated_ap_uses_ground_truth: None,
            gated_top1_ap_uses_ground_truth: None,
            queries: 10,
            queries_with_loop: 4,
            ms_per_query: Some(1.5),
        }
    }

    /// The model's figures sit at the top level and the peers under `baselines`, as the
    /// committed reports and `scripts/rate_distortion.py` read them; a part not run leaves
    /// no key behind, and the JSON reads back into the same report.
    #[test]
    fn json_layout_is_flat_and_round_trips() {
        let report = SequenceReport {
            provenance: Provenance::now(),
            sequence: "seq".into(),
            frames: 170,
            bits: 8,
            bytes_per_keyframe: 1234.0,
            place: Some(PlaceSection {
                ours: figures(0.9),
                protocol: PlaceEvalConfig::default(),
                sanity: Sanity { oracle: figures(1.0), shuffled: figures(0.1) },
            }),
            closure: None,
            baselines: Baselines { scancontext: Some(figures(0.8)), ..Baselines::default() },
        };
        let v = serde_json::to_value(&report).unwrap();
        assert_eq!(v["ap_fn"], 0.9);
        assert_eq!(v["sanity"]["oracle"]["ap_fn"], 1.0);
        assert_eq!(v["baselines"]["scancontext"]["ap_fn"], 0.8);
        assert!(v.get("te_median_m").is_none() && v.get("closure_protocol").is_none(), "{v}");
        assert!(v["baselines"].get("icp").is_none(), "{v}");
        let back: SequenceReport = serde_json::from_value(v).unwrap();
        assert_eq!(back, report);
    }
}
