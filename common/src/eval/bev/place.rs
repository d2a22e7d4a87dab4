//! Answering a place query as the broker does: the learned key's exact nearest neighbours
//! in the database, the DYT yaw of each candidate, keypoint verification (RANSAC inliers
//! given the yaw, no dense refinement), and the choice among the verified candidates.
//!
//! Among the candidates whose inliers reach `verify_fraction` of the best candidate's (and
//! `min_inliers`), the one the registration puts nearest to the query wins (what a place
//! query asks for: the nearest place), or with [`Choice::Overlap`] the one whose decoded
//! raster, moved by its registration, correlates best with the query's. Both use only the
//! two keyframes. Without any verified candidate the key's nearest stands.

use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;

use super::frames::PreparedFrame;
use crate::baseline::scancontext::{CANDIDATES, ScanContextDb, pair_distance};
use crate::keynet::net::KeyNet;
use crate::model::FinderNet;
use crate::model::dyt_fast::{PolarFft, yaw_of};
use crate::register::correlation::overlap_score;
use crate::register::se2::Se2;
use crate::register::{Keypoints, RegisterConfig, register_hypotheses};

/// How a query is answered.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct SearchConfig {
    /// Candidates from the key.
    pub k: usize,
    /// Fewest RANSAC inliers for a verified candidate.
    pub min_inliers: usize,
    /// Candidates with at least this share of the best candidate's inliers are verified.
    pub verify_fraction: f64,
    /// Extra candidates from the second key, the polar descriptor of the decoded DEM (its
    /// ring key's 10 nearest, re-ranked by its column-shift distance, the best this many);
    /// 0 turns the second key off. 5 by default: on the 00 validation split it adds the
    /// missing positive to the candidates of rotated queries (0.968 to 0.976) at no loss.
    pub polar_k: usize,
    /// Keys per database frame: its latent's key and those of the latent turned by
    /// `j / key_turns` of a quarter turn (`j = 1..key_turns`); a query's distance to a frame is
    /// to the nearest of them. 1, the upright key alone, by default: on the validation split
    /// 2 and 3 left the candidates' positives as they were, lowered the key's own Recall@1,
    /// and 3 lowered the rotated images' Recall@1 (`docs/results/bev_val_search.json`).
    pub key_turns: usize,
    /// DYT yaw hypotheses each verification tries (with the spectral ones the registration
    /// settings ask for); the pairs' registration keeps its own count. 1 by default: on the
    /// 00 validation split 1, 2 and 3 gave the same Recall@1, plain and rotated, and 1 costs
    /// the least (`docs/results/bev_val_search.json`).
    pub verify_yaw_hypotheses: usize,
    /// Which verified candidate answers.
    pub choose: Choice,
}

impl Default for SearchConfig {
    fn default() -> Self {
        Self {
            k: 10,
            min_inliers: 8,
            verify_fraction: 0.6,
            polar_k: 5,
            key_turns: 1,
            verify_yaw_hypotheses: 1,
            choose: Choice::Offset,
        }
    }
}

/// How the answer is chosen among the verified candidates.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Choice {
    /// The shortest registered translation.
    #[default]
    Offset,
    /// The highest overlap correlation of the two decoded rasters under the registered
    /// motion ([`crate::register::correlation::overlap_score`]).
    Overlap,
}

/// The frames a query is answered against, with the ring-key index of their polar
/// descriptors.
pub struct Database<'a> {
    /// The frames, in insertion order.
    pub frames: &'a [PreparedFrame],
    polar: ScanContextDb,
}

impl<'a> Database<'a> {
    /// Index `frames`.
    pub fn new(frames: &'a [PreparedFrame]) -> Self {
        let mut polar = ScanContextDb::default();
        frames.iter().for_each(|f| {
            polar.add(f.polar.clone());
        });
        Self { frames, polar }
    }

    /// The candidates of `query` among the first `end` frames: the key's `k` nearest, then
    /// the second key's best `polar_k` not among them, each with its squared key distance.
    pub fn candidates(&self, query: &PreparedFrame, end: usize, search: &SearchConfig) -> Vec<(usize, f32)> {
        let mut near = nearest_keys(&query.key, self.frames, end, search.k);
        if search.polar_k > 0 {
            let mut scored: Vec<(f64, usize)> = self
                .polar
                .candidates(query.polar.ring_key(), end, CANDIDATES)
                .into_iter()
                .map(|j| (pair_distance(&query.polar, &self.frames[j].polar).0, j))
                .collect();
            scored.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            for (_, j) in scored.into_iter().take(search.polar_k) {
                if !near.iter().any(|c| c.0 == j) {
                    near.push((j, self.frames[j].key_distance(&query.key)));
                }
            }
        }
        near
    }
}

/// Which keypoints verify candidates.
#[derive(Clone, Copy, Debug)]
pub enum Verify<'a> {
    /// No verification: the key's order.
    None,
    /// Classical Harris + yaw-steered BRIEF.
    Classical,
    /// The keypoint network (the candidate's DEM turned by the DYT yaw).
    Learned(&'a KeyNet),
}

/// One verified candidate.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Verified {
    /// Database frame.
    pub frame: usize,
    /// RANSAC inliers.
    pub inliers: usize,
    /// Length of the registered translation (metres).
    pub offset_m: f64,
    /// Overlap correlation of the two smoothed rasters under the registered motion (with
    /// [`Choice::Overlap`] only).
    pub overlap: Option<f32>,
}

/// The answer to one query.
#[derive(Clone, Debug)]
pub struct Answer {
    /// Database frames, best first: the verified candidates in the order of the choice, then the other
    /// candidates by key distance.
    pub ranked: Vec<usize>,
    /// Detection score of the first (a distance: smaller is more confident): `1 / (1 +
    /// inliers)` when verified, `1 + key distance` otherwise.
    pub score: f64,
    /// Wall time (milliseconds): search, DYT and verification.
    pub ms: f64,
}

/// The `k` database frames among `database` nearest to `query` by key (each frame's
/// nearest key, upright or turned), with their squared key distances (exact search).
pub fn nearest_keys(query: &[f32], database: &[PreparedFrame], end: usize, k: usize) -> Vec<(usize, f32)> {
    let mut all: Vec<(usize, f32)> =
        database[..end].iter().enumerate().map(|(j, f)| (j, f.key_distance(query))).collect();
    let k = k.min(all.len());
    if k == 0 {
        return Vec::new();
    }
    all.select_nth_unstable_by(k - 1, |a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
    all.truncate(k);
    all.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
    all
}

/// Answer `query` against the first `end` frames of `db`.
#[allow(clippy::too_many_arguments)]
pub fn answer(
    model: &FinderNet,
    query: &PreparedFrame,
    db: &Database,
    end: usize,
    search: &SearchConfig,
    verify: Verify,
    cfg: &RegisterConfig,
) -> Answer {
    let start = Instant::now();
    let database = db.frames;
    let near = db.candidates(query, end, search);
    let key_order: Vec<usize> = near.iter().map(|c| c.0).collect();
    let keypoints = match verify {
        Verify::None => None,
        Verify::Classical => Some(Keypoints::Classical),
        Verify::Learned(net) => Some(Keypoints::Learned(net)),
    };
    let (Some(keypoints), false) = (keypoints, near.is_empty()) else {
        let score = near.first().map_or(f64::INFINITY, |c| 1.0 + c.1 as f64);
        return Answer { ranked: key_order, score, ms: ms(start) };
    };
    let c = &model.config;
    let fft = PolarFft::new(c);
    let mut verified: Vec<Verified> = near
        .par_iter()
        .filter_map(|&(j, _)| {
            let dyt = yaw_of(&fft, &query.spectrum, &database[j].spectrum, c.dyt_temperature);
            let yaws = cfg.with_fan(dyt.hypotheses(cfg.yaw_hypotheses));
            let b = &database[j].dem;
            let (_, m) = register_hypotheses(&query.dem, b, &yaws, c.dem.resolution, cfg, keypoints).ok()?;
            let overlap = (search.choose == Choice::Overlap).then(|| {
                let t = m.motion.t.map(|v| v / c.dem.resolution);
                overlap_score(&query.dem.smooth, &b.smooth, &Se2 { yaw: m.motion.yaw, t }, &cfg.se2)
            });
            Some(Verified {
                frame: j,
                inliers: m.inliers,
                offset_m: (m.motion.t[0] as f64).hypot(m.motion.t[1] as f64),
                overlap,
            })
        })
        .collect();
    let most = verified.iter().map(|v| v.inliers).max().unwrap_or(0);
    let bar = search.min_inliers.max((search.verify_fraction * most as f64).ceil() as usize);
    verified.retain(|v| v.inliers >= bar);
    match search.choose {
        Choice::Offset => verified.sort_by(|a, b| a.offset_m.total_cmp(&b.offset_m).then(a.frame.cmp(&b.frame))),
        Choice::Overlap => {
            let overlap = |v: &Verified| v.overlap.unwrap_or(f32::NEG_INFINITY);
            verified.sort_by(|a, b| overlap(b).total_cmp(&overlap(a)).then(a.frame.cmp(&b.frame)))
        }
    }
    let mut ranked: Vec<usize> = verified.iter().map(|v| v.frame).collect();
    let rest: Vec<usize> = key_order.iter().copied().filter(|j| !ranked.contains(j)).collect();
    ranked.extend(rest);
    let score = match verified.first() {
        Some(v) => 1.0 / (1.0 + v.inliers as f64),
        None => 1.0 + near[0].1 as f64,
    };
    Answer { ranked, score, ms: ms(start) }
}

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}

/// The registration settings of verification: the given ones without the dense
/// refinement (only the inliers and the rough offset are needed), without the fan of yaw
/// hypotheses (a true place seldom needs it; the cost is per candidate), without fallback,
/// with any 2 inliers a motion (the search's own `min_inliers` judges them) and with the
/// search's count of DYT hypotheses; the spectral yaw hypotheses are kept (they lifted
/// Recall@1 on the validation split).
pub fn verification_config(cfg: &RegisterConfig, search: &SearchConfig) -> RegisterConfig {
    let mut v = *cfg;
    v.yaw_hypotheses = search.verify_yaw_hypotheses.max(1);
    v.se2.refine_iterations = 0;
    v.yaw_fan_steps = 0;
    v.fallback = false;
    // Candidates are ranked by their inliers, which the dense search does not have.
    v.correlation.max_shift_m = 0.0;
    v.min_inliers = 2;
    v
}
