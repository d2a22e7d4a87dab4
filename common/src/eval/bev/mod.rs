//! Place recognition and SE(2) registration on real BEV images under BEVPlace's protocol
//! (database `[0, split)`, queries `[split + 200, end)` with a database frame within 5 m,
//! Recall@1/5/10 by exact search), on plain images and on images turned by their own random
//! yaws, plus LCDNet's AP-FN / AP-FP over all revisits (database `j < i - 50`, 4 m), the
//! registration of every positive pair, and the baselines on the same images.
//!
//! Everything of ours reads keyframes only: each image is encoded and quantised as an agent
//! would send it, and decoded again as the broker does. Ground truth labels results.

pub mod baselines;
pub mod frames;
pub mod pairs;
pub mod place;

use std::collections::BTreeMap;
use std::time::Instant;

use burn::prelude::*;
use indicatif::ProgressBar;
use nalgebra::Vector3;
use rayon::prelude::*;
use serde::Serialize;

use crate::bev::sequence::{BevProtocol, BevQuery, BevSequence};
use crate::eval::loops::{LoopProtocol, TopOne};
use crate::eval::stats::summarise;
use crate::keynet::net::KeyNet;
use crate::model::FinderNet;
use crate::register::correlation::CorrelationConfig;
use crate::register::{Keypoints, RegisterConfig};
use baselines::BaselineResult;
use frames::{PreparedFrame, Variant, keyframes_of, prepare, prepare_all, variant_image};
use pairs::{RegistrationResult, planar_truth, register_pairs};
use place::{SearchConfig, Verify, answer, verification_config};

/// What to evaluate and how.
#[derive(Clone, Debug, Serialize)]
pub struct BevEvalConfig {
    /// Bits per latent code in the keyframes.
    pub bits: u8,
    /// How a query is answered.
    pub search: SearchConfig,
    /// Seed of the rotated variant's yaws.
    pub rotation_seed: u64,
    /// Both variants keep the disc of this radius around the sensor (metres).
    pub disc_radius_m: f32,
    /// Register every n-th positive pair (1 = all; 0 = none).
    pub pair_step: usize,
    /// LCDNet's AP over all revisits.
    pub lcdnet_ap: bool,
    /// The baselines.
    pub baselines: bool,
    /// The rotated variant.
    pub rotated: bool,
    /// Registration settings (verification uses them without the dense refinement).
    pub register: RegisterConfig,
    /// Also register each query against the frames of its own pass within the positive
    /// radius (the control of [`VariantReport::same_pass_registration`]).
    pub same_pass: bool,
}

impl Default for BevEvalConfig {
    fn default() -> Self {
        Self {
            bits: crate::pipeline::DEFAULT_BITS,
            search: SearchConfig::default(),
            rotation_seed: 2023,
            disc_radius_m: 25.0,
            pair_step: 1,
            lcdnet_ap: true,
            baselines: true,
            rotated: true,
            // Chosen on the validation split (docs/results/bev_val_sweep.json): the DYT's 3
            // most likely yaws, each also turned by +-6 and +-12 degrees; and one peak of the
            // rasters' spectral correlation with its twin (bev_val_spectral.json). When no
            // keypoints agree, the dense translation search up to 10 m, kept from an overlap
            // correlation of 0.4 (bev_val_corr.json: on the validation pairs up to 8 m, 0.3
            // and 0.4 registered the most, 0.4 is the stricter; 0.1 and 0.2 add wrong ones).
            register: RegisterConfig {
                yaw_hypotheses: 3,
                yaw_fan_steps: 2,
                yaw_fan_deg: 6.0,
                spectral_peaks: 1,
                correlation: CorrelationConfig {
                    max_shift_m: 10.0,
                    min_score: 0.4,
                    peaks: 1,
                    ..CorrelationConfig::default()
                },
                ..RegisterConfig::default()
            },
            same_pass: true,
        }
    }
}

/// Results on one variant (plain or rotated images).
#[derive(Clone, Debug, Default, Serialize)]
pub struct VariantReport {
    /// Recall@1 under BEVPlace's protocol (fraction).
    pub recall_at_1: f64,
    /// Recall@5.
    pub recall_at_5: f64,
    /// Recall@10.
    pub recall_at_10: f64,
    /// Recall@1 of the learned key alone (no verification).
    pub key_recall_at_1: f64,
    /// Share of queries whose candidates (both keys) hold a positive.
    pub key_recall_at_k: f64,
    /// LCDNet's AP-FN over all revisits (4 m, 50 frames), if computed.
    pub ap_fn: Option<f64>,
    /// LCDNet's AP-FP, if computed.
    pub ap_fp: Option<f64>,
    /// Registration of the positive pairs by our method (learned keypoints, classical
    /// fallback), if computed.
    pub registration: Option<RegistrationResult>,
    /// The same with the learned keypoints alone.
    pub registration_learned: Option<RegistrationResult>,
    /// The same with the classical keypoints alone.
    pub registration_classical: Option<RegistrationResult>,
    /// Our registration of each query against the frames of its own pass within the
    /// positive radius (every `pair_step`-th pair), if computed: the offsets of the
    /// positive pairs, but a ground truth from one drive that is accurate locally, so it
    /// measures the registration apart from any offset between two passes' ground truth.
    pub same_pass_registration: Option<RegistrationResult>,
    /// Median time to answer a query (decode and prepare it, search, verify), ms.
    pub query_ms_median: f64,
    /// 99th percentile of that time, ms.
    pub query_ms_p99: f64,
    /// Median of its search part alone (candidates, DYT, verification; the rest is
    /// decoding and preparing the query), ms.
    pub search_ms_median: f64,
    /// Mean keyframe size on the wire (bytes).
    pub keyframe_bytes_mean: f64,
    /// Every registered pair of our method (not in the JSON report).
    #[serde(skip)]
    pub pair_rows: Vec<pairs::PairRow>,
    /// The queries whose first answer is not a positive.
    pub misses: Vec<Miss>,
}

/// A query whose first answer is wrong.
#[derive(Clone, Debug, Serialize)]
pub struct Miss {
    /// Query frame.
    pub query: usize,
    /// Planar distance to its nearest positive (m).
    pub nearest_positive_m: f64,
    /// The frame answered, if any.
    pub answered: Option<usize>,
    /// Its planar distance from the query (m).
    pub answered_m: Option<f64>,
    /// Whether the key's candidates held a positive.
    pub positive_in_candidates: bool,
}

/// The whole report of one sequence.
#[derive(Clone, Debug, Serialize)]
pub struct BevReport {
    /// Where the report came from.
    pub provenance: crate::eval::provenance::Provenance,
    /// Sequence name.
    pub sequence: String,
    /// Frames in the sequence.
    pub frames: usize,
    /// Database size.
    pub database: usize,
    /// Queries kept by the protocol.
    pub queries: usize,
    /// The protocol.
    pub protocol: BevProtocol,
    /// Plain images.
    #[serde(flatten)]
    pub plain: VariantReport,
    /// Images turned by their own random yaws.
    pub rotated: Option<VariantReport>,
    /// Baselines on the same images, by name.
    pub baselines: BTreeMap<String, BaselineResult>,
    /// Settings.
    pub config: BevEvalConfig,
}

/// Why the evaluation could not run.
#[derive(Debug, thiserror::Error)]
pub enum BevEvalError {
    /// An image could not be read.
    #[error(transparent)]
    Image(#[from] crate::bev::BevError),
    /// The model has no retrieval key.
    #[error("the model has no learned retrieval key (train one with `findernet train-bev`)")]
    NoKey,
    /// No query has a positive.
    #[error("no query of the protocol has a database frame within {0} m")]
    NoQueries(f64),
}

/// Planar positions (z = 0), as the protocols measure distances for a ground vehicle.
fn planar_positions(seq: &BevSequence) -> Vec<Vector3<f64>> {
    seq.positions().iter().map(|p| Vector3::new(p.x, p.y, 0.0)).collect()
}

/// Evaluate one sequence. `bar` shows progress over every frame prepared.
#[allow(clippy::too_many_arguments)]
pub fn run(
    seq: &BevSequence,
    name: &str,
    protocol: &BevProtocol,
    model: &FinderNet,
    keynet: &KeyNet,
    cfg: &BevEvalConfig,
    bar: &ProgressBar,
) -> Result<BevReport, BevEvalError> {
    if model.key.is_none() {
        return Err(BevEvalError::NoKey);
    }
    let queries = protocol.queries(&seq.positions());
    if queries.is_empty() {
        return Err(BevEvalError::NoQueries(protocol.positive_radius));
    }
    let disc_px = cfg.disc_radius_m / model.config.dem.resolution;
    let mut variants = vec![Variant::plain(seq.len())];
    if cfg.rotated {
        variants.push(Variant::rotated(seq.len(), cfg.rotation_seed));
    }
    let mut baselines = BTreeMap::new();
    let mut reports = Vec::new();
    for variant in &variants {
        let frames = prepare_all(seq, variant, model, keynet, cfg, bar)?;
        reports.push(evaluate_variant(seq, variant, &frames, &queries, protocol, model, keynet, cfg, disc_px)?);
        if cfg.baselines {
            baselines::run_all(seq, variant, &frames, &queries, protocol, disc_px, &mut baselines)?;
        }
    }
    let rotated = reports.get(1).cloned();
    Ok(BevReport {
        provenance: crate::eval::provenance::Provenance::now(),
        sequence: name.to_owned(),
        frames: seq.len(),
        database: protocol.split.min(seq.len()),
        queries: queries.len(),
        protocol: *protocol,
        plain: reports.swap_remove(0),
        rotated,
        baselines,
        config: cfg.clone(),
    })
}

/// Recall@1/5/10 and the query times of one variant; the query is decoded and prepared
/// again alone inside the timed part, as a broker does when it arrives.
#[allow(clippy::too_many_arguments)]
fn evaluate_variant(
    seq: &BevSequence,
    variant: &Variant,
    frames: &[PreparedFrame],
    queries: &[BevQuery],
    protocol: &BevProtocol,
    model: &FinderNet,
    keynet: &KeyNet,
    cfg: &BevEvalConfig,
    disc_px: f32,
) -> Result<VariantReport, BevEvalError> {
    let device = Device::flex();
    let reg = cfg.register;
    let verify_cfg = verification_config(&reg, &cfg.search);
    let split = protocol.split.min(frames.len());
    let db = place::Database::new(frames);
    let (mut hits, mut key_hits, mut times) = ([0usize; 3], [0usize; 2], Vec::with_capacity(queries.len()));
    let mut search_times = Vec::with_capacity(queries.len());
    let positions = seq.positions();
    let mut misses = Vec::new();
    for q in queries {
        let slot = variant_image(seq, q.frame, variant.turns[q.frame], disc_px)?.slot(model.config.dem.cells);
        let keyframe = keyframes_of(model, &[slot], cfg.bits, &device);
        let start = Instant::now();
        // Classical verification needs no learned keypoints of the query.
        let prepared = prepare(model, None, &keyframe, &reg, 1, &device).swap_remove(0);
        let a = answer(model, &prepared, &db, split, &cfg.search, Verify::Classical, &verify_cfg);
        times.push(start.elapsed().as_secs_f64() * 1e3);
        search_times.push(a.ms);
        let hit = |n: usize| a.ranked.iter().take(n).any(|j| q.positives.contains(j));
        for (h, n) in hits.iter_mut().zip([1, 5, 10]) {
            *h += hit(n) as usize;
        }
        let keys = db.candidates(&prepared, split, &cfg.search);
        key_hits[0] += keys.first().is_some_and(|(j, _)| q.positives.contains(j)) as usize;
        let in_candidates = keys.iter().any(|(j, _)| q.positives.contains(j));
        key_hits[1] += in_candidates as usize;
        if !hit(1) {
            let dist = |j: usize| crate::bev::sequence::planar(&positions[q.frame], &positions[j]);
            misses.push(Miss {
                query: q.frame,
                nearest_positive_m: dist(q.positives[0]),
                answered: a.ranked.first().copied(),
                answered_m: a.ranked.first().map(|&j| dist(j)),
                positive_in_candidates: in_candidates,
            });
        }
    }
    let n = queries.len() as f64;
    let t = summarise(&times);
    let mut report = VariantReport {
        recall_at_1: hits[0] as f64 / n,
        recall_at_5: hits[1] as f64 / n,
        recall_at_10: hits[2] as f64 / n,
        key_recall_at_1: key_hits[0] as f64 / n,
        key_recall_at_k: key_hits[1] as f64 / n,
        query_ms_median: t.median,
        query_ms_p99: crate::eval::stats::quantile(&mut times.clone(), 0.99),
        search_ms_median: summarise(&search_times).median,
        keyframe_bytes_mean: frames.iter().map(|f| f.bytes as f64).sum::<f64>() / frames.len() as f64,
        misses,
        ..VariantReport::default()
    };
    if cfg.lcdnet_ap {
        let (ap_fp, ap_fn) = lcdnet_ap(seq, frames, model, cfg, &verify_cfg);
        (report.ap_fp, report.ap_fn) = (Some(ap_fp), Some(ap_fn));
    }
    if cfg.pair_step > 0 {
        register_variant(seq, variant, frames, queries, protocol, model, keynet, cfg, &mut report);
    }
    Ok(report)
}

/// Register the positive pairs of one variant (ours, learned alone, classical alone) and,
/// when asked, the own-pass control pairs, into `report`.
#[allow(clippy::too_many_arguments)]
fn register_variant(
    seq: &BevSequence,
    variant: &Variant,
    frames: &[PreparedFrame],
    queries: &[BevQuery],
    protocol: &BevProtocol,
    model: &FinderNet,
    keynet: &KeyNet,
    cfg: &BevEvalConfig,
    report: &mut VariantReport,
) {
    let reg = cfg.register;
    let (pairs, truth) = positive_pairs(seq, variant, queries, cfg.pair_step);
    // Each kind of keypoint alone: no classical fallback, no dense translation search.
    let mut alone = reg;
    alone.fallback = false;
    alone.correlation.max_shift_m = 0.0;
    let (ours, rows) = register_pairs(model, frames, &pairs, &truth, &reg, Keypoints::Learned(keynet));
    (report.registration, report.pair_rows) = (Some(ours), rows);
    report.registration_learned =
        Some(register_pairs(model, frames, &pairs, &truth, &alone, Keypoints::Learned(keynet)).0);
    report.registration_classical = Some(register_pairs(model, frames, &pairs, &truth, &alone, Keypoints::Classical).0);
    if cfg.same_pass {
        let (pairs, truth) = same_pass_pairs(seq, variant, queries, protocol.positive_radius, cfg.pair_step);
        report.same_pass_registration =
            Some(register_pairs(model, frames, &pairs, &truth, &reg, Keypoints::Learned(keynet)).0);
    }
}

/// How far from a query, in frames, its own pass is looked for.
const SAME_PASS_FRAMES: usize = 100;

/// Every `step`-th (query, frame) pair of the queries' own passes: the frames at most
/// [`SAME_PASS_FRAMES`] away in the sequence within `radius` of the query (planar), with
/// their planar ground truth in the variant.
fn same_pass_pairs(
    seq: &BevSequence,
    variant: &Variant,
    queries: &[BevQuery],
    radius: f64,
    step: usize,
) -> (Vec<(usize, usize)>, Vec<PlanarTruth>) {
    let positions = seq.positions();
    let pairs: Vec<(usize, usize)> = queries
        .iter()
        .flat_map(|q| {
            let near = q.frame.saturating_sub(SAME_PASS_FRAMES)..(q.frame + SAME_PASS_FRAMES + 1).min(seq.len());
            let positions = &positions;
            near.filter(move |&j| {
                j != q.frame && crate::bev::sequence::planar(&positions[q.frame], &positions[j]) < radius
            })
            .map(move |j| (q.frame, j))
        })
        .step_by(step.max(1))
        .collect();
    let truth = planar_truths(seq, variant, &pairs);
    (pairs, truth)
}

/// LCDNet's AP-FP and AP-FN over every frame of the sequence as a query (planar 4 m, the
/// last 50 frames excluded), each answered as a broker would.
fn lcdnet_ap(
    seq: &BevSequence,
    frames: &[PreparedFrame],
    model: &FinderNet,
    cfg: &BevEvalConfig,
    verify_cfg: &RegisterConfig,
) -> (f64, f64) {
    let protocol = LoopProtocol::default();
    let positions = planar_positions(seq);
    let db = place::Database::new(frames);
    let top1: Vec<TopOne> = (0..frames.len())
        .into_par_iter()
        .map(|i| {
            let end = protocol.database_end(i)?;
            let a = answer(model, &frames[i], &db, end, &cfg.search, Verify::Classical, verify_cfg);
            a.ranked.first().map(|&j| (j, a.score))
        })
        .collect();
    let curves = protocol.top1_curves(&positions, &top1);
    (curves.ap_fp, curves.ap_fn)
}

/// The planar ground truth of a pair: yaw (radians) and translation (metres).
type PlanarTruth = (f64, [f64; 2]);

/// The planar ground truth of each pair in the variant.
fn planar_truths(seq: &BevSequence, variant: &Variant, pairs: &[(usize, usize)]) -> Vec<PlanarTruth> {
    pairs
        .iter()
        .map(|&(a, b)| planar_truth(&seq.poses[a], &seq.poses[b], variant.turns[a] as f64, variant.turns[b] as f64))
        .collect()
}

/// Every `step`-th (query, positive) pair with its planar ground truth in the variant.
fn positive_pairs(
    seq: &BevSequence,
    variant: &Variant,
    queries: &[BevQuery],
    step: usize,
) -> (Vec<(usize, usize)>, Vec<PlanarTruth>) {
    let pairs: Vec<(usize, usize)> =
        queries.iter().flat_map(|q| q.positives.iter().map(move |&j| (q.frame, j))).step_by(step.max(1)).collect();
    let truth = planar_truths(seq, variant, &pairs);
    (pairs, truth)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    /// A straight drive east at 1 m a frame (300 frames), then back west 3 m aside.
    fn loop_sequence() -> BevSequence {
        let pose = |x: f64, y: f64, yaw: f64| {
            Isometry3::from_parts(Translation3::new(x, y, 0.0), UnitQuaternion::from_euler_angles(0.0, 0.0, yaw))
        };
        let poses: Vec<Isometry3<f64>> = (0..300)
            .map(|i| pose(i as f64, 0.0, 0.0))
            .chain((300..600).map(|i| pose((599 - i) as f64, 3.0, std::f64::consts::PI)))
            .collect();
        BevSequence { images: vec![std::path::PathBuf::new(); poses.len()], poses }
    }

    /// A query's own-pass pairs are its neighbours along its own drive within the radius,
    /// never the earlier pass, with the ground truth of the variant's turns.
    #[test]
    fn same_pass_pairs_stay_on_the_query_s_drive() {
        let seq = loop_sequence();
        let variant = Variant::plain(seq.len());
        let q = BevQuery { frame: 450, positives: vec![149] };
        let (pairs, truth) = same_pass_pairs(&seq, &variant, std::slice::from_ref(&q), 5.0, 1);
        let partners: Vec<usize> = pairs.iter().map(|p| p.1).collect();
        assert_eq!(partners, vec![446, 447, 448, 449, 451, 452, 453, 454], "within 5 m, not itself");
        assert!(pairs.iter().all(|p| p.0 == 450));
        // Frame 446 is 4 m behind the westbound query: x = -4 in its frame.
        let (yaw, [x, y]) = truth[0];
        assert!(yaw.abs() < 1e-9 && (x + 4.0).abs() < 1e-9 && y.abs() < 1e-9, "{:?}", truth[0]);
        let (every_other, _) = same_pass_pairs(&seq, &variant, &[q], 5.0, 2);
        assert_eq!(every_other.len(), 4);
    }
}
