//! Loop detection on a sequence, for the learned model and for the baselines, on exactly
//! the same frames and under every protocol of [`crate::eval::loops`].
//!
//! Ground truth (positions and yaws) is used here only to label results: the candidates of
//! a query come from the method (pre-filter + re-rank, or Scan Context's own search).

use std::collections::HashMap;

use burn::prelude::*;
use nalgebra::Vector3;
use serde::Serialize;

use crate::baseline::scancontext::{ScanContext, ScanContextDb, pair_distance, shift_to_yaw};
use crate::eval::loops::{GatedProtocol, LoopProtocol, LoopReport, TopOne, gated_ap, gated_pairs};
use crate::eval::stats::{Summary, summarise};
use crate::geom::angle_diff;
use crate::index::{KEY_DIM, KeyIndex, ring_key};
use crate::infer::PairScorer;
use crate::model::{FinderNet, latent_tensor};
use rayon::prelude::*;

/// The depth of the recall@10 figures.
pub const RECALL_DEPTH: usize = 10;

/// Settings shared by every method.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct PlaceEvalConfig {
    /// Top-1 protocols.
    pub protocol: LoopProtocol,
    /// The official gated variant.
    pub gated: GatedProtocol,
    /// Candidates from the pre-filter, re-ranked by the learned distance. 100 by default:
    /// the deepest of 10, 50, 100 and 200 whose query stays within 20 ms on the development
    /// world 5 (`docs/results/dev_luf5_rerank_*.json`).
    pub k: usize,
    /// AP-Pairs scores every pair of every `pairs_query_step`-th query.
    pub pairs_query_step: usize,
    /// How the learned distances of different queries are made comparable (absent in
    /// older reports: none). The candidates' median by default: at K = 100 it raised both
    /// AP-FN and AP-Pairs on the development world 5.
    #[serde(default)]
    pub calibration: Calibration,
}

impl Default for PlaceEvalConfig {
    fn default() -> Self {
        Self {
            protocol: LoopProtocol::default(),
            gated: GatedProtocol::default(),
            k: 100,
            pairs_query_step: 50,
            calibration: Calibration::CandidateMedian,
        }
    }
}

/// How a query's learned distances are put on a scale shared by every query.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Calibration {
    /// The head's distance as it is.
    #[default]
    None,
    /// Each distance of a query divided by the median distance of its pre-filter
    /// candidates: how far the pair stands out from the places the query resembles. Uses
    /// the query's own candidates only, no ground truth.
    CandidateMedian,
}

impl Calibration {
    /// The divisor of each query's distances from the distances of its candidates.
    fn scales(self, candidates: &[(usize, Vec<usize>)], score: &HashMap<(usize, usize), f32>) -> HashMap<usize, f32> {
        match self {
            Self::None => HashMap::new(),
            Self::CandidateMedian => candidates
                .iter()
                .filter_map(|(i, c)| {
                    let mut d: Vec<f32> = c.iter().map(|j| score[&(*i, *j)]).filter(|d| d.is_finite()).collect();
                    d.sort_by(f32::total_cmp);
                    let median = *d.get(d.len() / 2)?;
                    (median > 0.0).then_some((*i, median))
                })
                .collect(),
        }
    }
}

/// What one method achieved.
#[derive(Clone, Debug, Serialize)]
pub struct MethodResult {
    /// APs and curves.
    pub report: LoopReport,
    /// Yaw error on true loops (degrees): each query with a real loop against its nearest
    /// true match.
    pub yaw_err_deg: Option<Summary>,
    /// Share of queries with a real loop whose pre-filter candidates hold a true match.
    pub recall_at_k: Option<f64>,
    /// The same share for the pre-filter's first [`RECALL_DEPTH`] candidates alone (nearest
    /// keys first).
    pub key_recall_at_10: Option<f64>,
    /// The same share for the first [`RECALL_DEPTH`] candidates after the learned distance
    /// has re-ranked all `k` of them: the two-stage retrieval's recall@10.
    pub reranked_recall_at_10: Option<f64>,
    /// Mean time of one query's search (pre-filter and scoring of its candidates), in ms;
    /// none for the reference rankings.
    pub ms_per_query: Option<f64>,
}

/// Ground truth of a sequence, for labelling.
pub struct Truth<'a> {
    /// LiDAR positions.
    pub positions: &'a [Vector3<f64>],
    /// LiDAR yaws (radians).
    pub yaws: &'a [f64],
}

impl Truth<'_> {
    /// For each query with a real loop, its nearest database frame within the radius.
    fn true_matches(&self, p: &LoopProtocol) -> Vec<(usize, usize)> {
        crate::eval::closure::true_loop_pairs(self.positions, p)
    }

    /// True yaw that turns candidate `j` onto query `i`.
    fn yaw(&self, i: usize, j: usize) -> f64 {
        self.yaws[j] - self.yaws[i]
    }
}

/// Scores (query, candidate) pairs of a sequence's latents with the learned model.
pub struct LatentScorer<'a> {
    /// The model.
    pub model: &'a FinderNet,
    /// One latent per frame.
    pub latents: &'a [Vec<f32>],
    /// Whether each frame has a keyframe (its scan had a ground plane). A frame without one
    /// is never a candidate and never answers: as in the service, where no keyframe is made.
    pub present: &'a [bool],
    /// Turn candidates with the DYT (false: the "no DYT" ablation).
    pub align: bool,
    /// Inference device (the ablation without the DYT runs burn's forward).
    pub device: Device,
}

impl LatentScorer<'_> {
    /// Distances and DYT yaws (radians; 0 without alignment) of the pairs; a pair with a
    /// frame without keyframe gets an infinite distance.
    pub fn score(&self, pairs: &[(usize, usize)]) -> (Vec<f32>, Vec<f32>) {
        let (mut d, mut y) = if self.align { self.score_cpu(pairs) } else { self.score_unaligned(pairs) };
        for (k, &(i, j)) in pairs.iter().enumerate() {
            if !(self.present[i] && self.present[j]) {
                (d[k], y[k]) = (f32::INFINITY, 0.0);
            }
        }
        (d, y)
    }

    /// The DYT and the head on the CPU ([`PairScorer`]), each query prepared once per run
    /// of consecutive pairs, the runs in parallel.
    fn score_cpu(&self, pairs: &[(usize, usize)]) -> (Vec<f32>, Vec<f32>) {
        let scorer = PairScorer::of(self.model);
        pairs
            .par_chunk_by(|a, b| a.0 == b.0)
            .flat_map_iter(|run| {
                let q = scorer.query(&self.latents[run[0].0]);
                run.iter()
                    .map(|&(_, j)| scorer.score(&q, &self.latents[j]))
                    .map(|s| (s.distance, s.yaw.yaw))
                    .collect::<Vec<_>>()
            })
            .unzip()
    }

    fn score_unaligned(&self, pairs: &[(usize, usize)]) -> (Vec<f32>, Vec<f32>) {
        let mut d = Vec::with_capacity(pairs.len());
        for chunk in pairs.chunks(128) {
            let q: Vec<&[f32]> = chunk.iter().map(|&(i, _)| self.latents[i].as_slice()).collect();
            let c: Vec<&[f32]> = chunk.iter().map(|&(_, j)| self.latents[j].as_slice()).collect();
            let qt = latent_tensor(&self.model.config, &q, &self.device);
            let ct = latent_tensor(&self.model.config, &c, &self.device);
            d.extend(self.model.pair_unaligned(qt, ct).into_data().try_into_vec::<f32>().expect("f32"));
        }
        (d, vec![0.0; pairs.len()])
    }

    /// The pre-filter's candidates of every query: the `k` nearest learned keys (exact
    /// search) when the model has a retrieval key, else the `k` nearest ring keys.
    fn candidates(&self, p: &LoopProtocol, k: usize) -> Vec<(usize, Vec<usize>)> {
        let n = self.latents.len();
        let queries: Vec<(usize, usize)> =
            p.queries(n).filter(|&i| self.present[i]).filter_map(|i| p.database_end(i).map(|end| (i, end))).collect();
        if self.model.key.is_some() {
            let keys = self.keys();
            return queries
                .into_par_iter()
                .map(|(i, end)| {
                    let mut near: Vec<(f32, usize)> = (0..end)
                        .filter(|&j| self.present[j])
                        .map(|j| (keys[i].iter().zip(&keys[j]).map(|(a, b)| (a - b) * (a - b)).sum(), j))
                        .collect();
                    let k = k.min(near.len());
                    if k > 0 {
                        near.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0));
                    }
                    near.truncate(k);
                    near.sort_by(|a, b| a.0.total_cmp(&b.0));
                    (i, near.into_iter().map(|(_, j)| j).collect())
                })
                .collect();
        }
        let mc = &self.model.config;
        let mut index = KeyIndex::<KEY_DIM>::new();
        for l in self.latents {
            index.add(ring_key(l, mc.latent_channels, mc.latent_side()));
        }
        queries
            .into_iter()
            .map(|(i, end)| {
                // Over-fetch so that frames without a keyframe can be dropped.
                let near = index.nearest(index.key(i), end, k + 32);
                (i, near.into_iter().filter(|&j| self.present[j]).take(k).collect())
            })
            .collect()
    }

    /// The retrieval key of every latent (the model must have a key head).
    fn keys(&self) -> Vec<Vec<f32>> {
        let mut out = Vec::with_capacity(self.latents.len());
        for chunk in self.latents.chunks(64) {
            let refs: Vec<&[f32]> = chunk.iter().map(Vec::as_slice).collect();
            let keys = self.model.keys(latent_tensor(&self.model.config, &refs, &self.device)).expect("a key head");
            let [m, d] = keys.dims();
            let v = keys.into_data().try_into_vec::<f32>().expect("f32 keys");
            out.extend((0..m).map(|r| v[r * d..(r + 1) * d].to_vec()));
        }
        out
    }
}

/// Mean milliseconds per query of a search over `queries` queries started at `started`.
fn per_query_ms(started: std::time::Instant, queries: usize) -> Option<f64> {
    (queries > 0).then(|| started.elapsed().as_secs_f64() * 1e3 / queries as f64)
}

/// Evaluate the learned model (pre-filter on its retrieval key or the ring keys, then DYT +
/// distance re-ranking).
pub fn evaluate_learned(
    name: &str,
    scorer: &LatentScorer<'_>,
    truth: &Truth<'_>,
    cfg: &PlaceEvalConfig,
) -> MethodResult {
    let n = scorer.latents.len();
    let p = &cfg.protocol;
    let started = std::time::Instant::now();
    let candidates = scorer.candidates(p, cfg.k);
    let pairs: Vec<(usize, usize)> = candidates.iter().flat_map(|(i, c)| c.iter().map(move |&j| (*i, j))).collect();
    let (dist, _) = scorer.score(&pairs);
    let score: HashMap<(usize, usize), f32> = pairs.iter().copied().zip(dist).collect();
    let scales = cfg.calibration.scales(&candidates, &score);
    let calibrated = |i: usize, d: f32| (d / scales.get(&i).copied().unwrap_or(1.0)) as f64;
    let mut top1: Vec<TopOne> = vec![None; n];
    for (i, c) in &candidates {
        top1[*i] = c.iter().map(|&j| (j, calibrated(*i, score[&(*i, j)]))).min_by(|a, b| a.1.total_cmp(&b.1));
    }
    let ms_per_query = per_query_ms(started, candidates.len());
    let matches = truth.true_matches(p);
    let recall = RetrievalRecall::of(&candidates, &score, &matches, truth, p.positive_radius);
    let all_pairs: Vec<(usize, usize)> = p.pairs(n, cfg.pairs_query_step);
    let (pd, _) = scorer.score(&all_pairs);
    let scored: Vec<(usize, usize, f64)> =
        all_pairs.iter().zip(&pd).map(|(&(i, j), &d)| (i, j, calibrated(i, d))).collect();
    let gp = gated_pairs(truth.positions, &cfg.gated);
    let (gd, _) = scorer.score(&gp);
    let gmap: HashMap<(usize, usize), f32> = gp.into_iter().zip(gd).collect();
    let gated = gated_ap(truth.positions, &cfg.gated, |i, j| gmap.get(&(i, j)).map_or(f64::NAN, |d| calibrated(i, *d)));
    let yaw_err = scorer.align.then(|| {
        let (_, yaws) = scorer.score(&matches);
        let errs: Vec<f64> =
            matches.iter().zip(&yaws).map(|(&(i, j), &y)| angle_diff(y as f64, truth.yaw(i, j)).to_degrees()).collect();
        summarise(&errs)
    });
    MethodResult {
        report: LoopReport::new(name, p, truth.positions, &top1, Some(&scored), Some(&gated)),
        yaw_err_deg: yaw_err,
        recall_at_k: Some(recall.all),
        key_recall_at_10: Some(recall.key_first),
        reranked_recall_at_10: Some(recall.reranked_first),
        ms_per_query,
    }
}

/// How often the candidates of the queries with a real loop hold a true match.
struct RetrievalRecall {
    /// Among all candidates.
    all: f64,
    /// Among the pre-filter's first [`RECALL_DEPTH`].
    key_first: f64,
    /// Among the first [`RECALL_DEPTH`] by the learned distance.
    reranked_first: f64,
}

impl RetrievalRecall {
    /// `candidates` in the pre-filter's order, `score` the learned distance of each pair,
    /// `matches` one (query, true match) per query with a real loop.
    fn of(
        candidates: &[(usize, Vec<usize>)],
        score: &HashMap<(usize, usize), f32>,
        matches: &[(usize, usize)],
        truth: &Truth<'_>,
        radius: f64,
    ) -> Self {
        let by_query: HashMap<usize, &Vec<usize>> = candidates.iter().map(|(i, c)| (*i, c)).collect();
        let (mut all, mut key_first, mut reranked_first) = (0, 0, 0);
        for &(i, _) in matches {
            let Some(c) = by_query.get(&i) else { continue };
            let hit = |j: &usize| (truth.positions[*j] - truth.positions[i]).norm() <= radius;
            let mut by_distance: Vec<usize> = c.to_vec();
            by_distance.sort_by(|a, b| score[&(i, *a)].total_cmp(&score[&(i, *b)]));
            all += usize::from(c.iter().any(hit));
            key_first += usize::from(c.iter().take(RECALL_DEPTH).any(hit));
            reranked_first += usize::from(by_distance.iter().take(RECALL_DEPTH).any(hit));
        }
        let share = |found: usize| found as f64 / matches.len().max(1) as f64;
        Self { all: share(all), key_first: share(key_first), reranked_first: share(reranked_first) }
    }
}

/// Evaluate Scan Context on descriptors of the same frames (its own ring-key search).
pub fn evaluate_scancontext(
    name: &str,
    descriptors: Vec<ScanContext>,
    truth: &Truth<'_>,
    cfg: &PlaceEvalConfig,
) -> MethodResult {
    let n = descriptors.len();
    let mut db = ScanContextDb::default();
    for d in descriptors {
        db.add(d);
    }
    let p = &cfg.protocol;
    let started = std::time::Instant::now();
    let mut top1: Vec<TopOne> = vec![None; n];
    for i in p.queries(n) {
        top1[i] = db.query(i, p.exclude_recent, cfg.k).map(|(j, d, _)| (j, d));
    }
    let ms_per_query = per_query_ms(started, p.queries(n).count());
    let d = |i: usize, j: usize| pair_distance(db.get(i).expect("stored"), db.get(j).expect("stored"));
    let scored: Vec<(usize, usize, f64)> =
        p.pairs(n, cfg.pairs_query_step).into_iter().map(|(i, j)| (i, j, d(i, j).0)).collect();
    let gated = gated_ap(truth.positions, &cfg.gated, |i, j| d(i, j).0);
    let matches = truth.true_matches(p);
    let errs: Vec<f64> =
        matches.iter().map(|&(i, j)| angle_diff(shift_to_yaw(d(i, j).1), truth.yaw(i, j)).to_degrees()).collect();
    MethodResult {
        report: LoopReport::new(name, p, truth.positions, &top1, Some(&scored), Some(&gated)),
        yaw_err_deg: Some(summarise(&errs)),
        recall_at_k: None,
        key_recall_at_10: None,
        reranked_recall_at_10: None,
        ms_per_query,
    }
}

/// A ranking that checks the evaluation itself rather than a method.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reference {
    /// Ranks by the true distance: every protocol must score 1.
    Oracle,
    /// Ranks at random (seeded): every protocol scores about its share of positives.
    Shuffled(u64),
}

/// A pseudo-random number in [0, 1) from a pair and a seed (splitmix64).
fn hashed(seed: u64, i: usize, j: usize) -> f64 {
    let mut z = seed ^ (((i as u64) << 32) | j as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    (z ^ (z >> 31)) as f64 / (u64::MAX as f64 + 1.0)
}

/// Evaluate a reference ranking under the same protocols as the methods: the oracle's
/// candidate is the nearest database frame and its distance the true one; the shuffled
/// ranking's candidate and distance are random. Ground truth is used on purpose here: these
/// rows bound the metrics and are no method.
pub fn evaluate_reference(name: &str, reference: Reference, truth: &Truth<'_>, cfg: &PlaceEvalConfig) -> MethodResult {
    let n = truth.positions.len();
    let p = &cfg.protocol;
    let score = |i: usize, j: usize| match reference {
        Reference::Oracle => (truth.positions[i] - truth.positions[j]).norm(),
        Reference::Shuffled(seed) => hashed(seed, i, j),
    };
    let mut top1: Vec<TopOne> = vec![None; n];
    for i in p.queries(n) {
        let end = p.database_end(i).unwrap_or(0);
        top1[i] = match reference {
            Reference::Oracle => (0..end).map(|j| (j, score(i, j))).min_by(|a, b| a.1.total_cmp(&b.1)),
            Reference::Shuffled(seed) => (end > 0)
                .then(|| ((hashed(seed ^ 1, i, 0) * end as f64) as usize).min(end - 1))
                .map(|j| (j, score(i, j))),
        };
    }
    let scored: Vec<(usize, usize, f64)> =
        p.pairs(n, cfg.pairs_query_step).into_iter().map(|(i, j)| (i, j, score(i, j))).collect();
    let gated = gated_ap(truth.positions, &cfg.gated, score);
    MethodResult {
        report: LoopReport::new(name, p, truth.positions, &top1, Some(&scored), Some(&gated)),
        yaw_err_deg: None,
        recall_at_k: None,
        key_recall_at_10: None,
        reranked_recall_at_10: None,
        ms_per_query: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A frame without a keyframe never answers and is never a candidate, with the learned
    /// key and with the ring keys; with a key the candidates are exactly the `k` nearest keys
    /// among the frames old enough, nearest first; a pair with such a frame scores infinity.
    #[test]
    fn frames_without_a_keyframe_neither_answer_nor_are_found() {
        use crate::model::ModelConfig;
        use crate::model::key::KeyConfig;
        use rand::{Rng, SeedableRng};
        let device = Device::flex();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let with_key = ModelConfig { key: Some(KeyConfig::default()), ..ModelConfig::default() };
        let size = with_key.latent_channels * with_key.latent_side().pow(2);
        let n = 180;
        let latents: Vec<Vec<f32>> = (0..n).map(|_| (0..size).map(|_| rng.random_range(0.0..1.0)).collect()).collect();
        let present: Vec<bool> = (0..n).map(|i| i % 3 != 1).collect();
        let p = LoopProtocol::default();
        for config in [with_key, ModelConfig::default()] {
            let model = FinderNet::new(config, &device);
            let scorer = LatentScorer {
                model: &model,
                latents: &latents,
                present: &present,
                align: true,
                device: device.clone(),
            };
            let cands = scorer.candidates(&p, 10);
            assert!(!cands.is_empty());
            for (i, c) in &cands {
                let end = p.database_end(*i).unwrap();
                assert!(present[*i], "query {i} has no keyframe");
                assert_eq!(c.len(), 10.min((0..end).filter(|&j| present[j]).count()));
                assert!(c.iter().all(|&j| present[j] && j < end), "query {i}: {c:?}");
            }
            assert!(p.queries(n).filter(|&i| !present[i]).all(|i| cands.iter().all(|(q, _)| *q != i)));
            if model.key.is_some() {
                let keys = scorer.keys();
                let d =
                    |i: usize, j: usize| -> f32 { keys[i].iter().zip(&keys[j]).map(|(a, b)| (a - b) * (a - b)).sum() };
                let (i, c) = &cands[cands.len() / 2];
                let mut all: Vec<usize> = (0..p.database_end(*i).unwrap()).filter(|&j| present[j]).collect();
                all.sort_by(|&a, &b| d(*i, a).total_cmp(&d(*i, b)));
                assert_eq!(&all[..10], c.as_slice());
            }
            let (dist, _) = scorer.score(&[(0, 2), (0, 1), (1, 0)]);
            assert!(dist[0].is_finite() && dist[1] == f32::INFINITY && dist[2] == f32::INFINITY, "{dist:?}");
        }
    }

    /// The three recalls count different lists: a true match twelfth by key is outside
    /// the key's first ten but inside all candidates, and first once the learned distance
    /// ranks it best; a query whose candidates miss every match counts in none.
    #[test]
    fn recalls_count_the_key_order_the_reranked_order_and_all() {
        // Frames 10 m apart; query 30 lies on frame 5, query 31 on frame 6.
        let mut positions: Vec<Vector3<f64>> = (0..40).map(|i| Vector3::new(i as f64 * 10.0, 0.0, 0.0)).collect();
        positions[30] = positions[5];
        positions[31] = positions[6];
        let yaws = vec![0.0; positions.len()];
        let truth = Truth { positions: &positions, yaws: &yaws };
        let found: Vec<usize> = (10..21).chain([5]).collect();
        let missed: Vec<usize> = (10..22).collect();
        let candidates = vec![(30, found.clone()), (31, missed.clone())];
        let mut score = HashMap::new();
        for (q, c) in &candidates {
            for (rank, &j) in c.iter().enumerate() {
                score.insert((*q, j), if j == 5 { 0.0 } else { 1.0 + rank as f32 });
            }
        }
        let r = RetrievalRecall::of(&candidates, &score, &[(30, 5), (31, 6)], &truth, 4.0);
        assert_eq!((r.all, r.key_first, r.reranked_first), (0.5, 0.0, 0.5));
    }

    /// The candidates' median divides each query's distances: a query whose candidates lie
    /// at 1-5 gets 3, one with only infinite distances (no keyframe) none; without
    /// calibration there is no divisor at all.
    #[test]
    fn candidate_median_divides_by_the_median_of_each_querys_candidates() {
        let candidates = vec![(7, vec![0, 1, 2, 3, 4]), (8, vec![0, 1])];
        let mut score = HashMap::new();
        for (j, d) in [5.0, 1.0, 4.0, 2.0, 3.0].into_iter().enumerate() {
            score.insert((7, j), d);
        }
        score.insert((8, 0), f32::INFINITY);
        score.insert((8, 1), f32::INFINITY);
        let scales = Calibration::CandidateMedian.scales(&candidates, &score);
        assert_eq!(scales.get(&7), Some(&3.0));
        assert!(!scales.contains_key(&8), "{scales:?}");
        assert!(Calibration::None.scales(&candidates, &score).is_empty());
    }

    /// Frames on a line out and back: every frame of the way back lies 1 m beside one of
    /// the way out. The oracle scores 1 under every protocol; the shuffled ranking scores
    /// far less, near the share of positives among the scored pairs.
    #[test]
    fn oracle_scores_one_and_shuffled_the_base_rate() {
        let out: Vec<Vector3<f64>> = (0..150).map(|i| Vector3::new(i as f64 * 2.0, 0.0, 0.0)).collect();
        let back: Vec<Vector3<f64>> = (0..150).rev().map(|i| Vector3::new(i as f64 * 2.0, 1.0, 0.0)).collect();
        let positions: Vec<Vector3<f64>> = out.into_iter().chain(back).collect();
        let yaws = vec![0.0; positions.len()];
        let truth = Truth { positions: &positions, yaws: &yaws };
        let cfg = PlaceEvalConfig { pairs_query_step: 1, ..PlaceEvalConfig::default() };
        let o = evaluate_reference("oracle", Reference::Oracle, &truth, &cfg).report;
        assert!(o.queries_with_loop > 100, "{}", o.queries_with_loop);
        for ap in [o.ap_fp, o.ap_fn, o.recall_at_1, o.ap_pairs.unwrap(), o.gated_ap.unwrap()] {
            assert!((ap - 1.0).abs() < 1e-9, "{}", o.summary());
        }
        let s = evaluate_reference("shuffled", Reference::Shuffled(7), &truth, &cfg).report;
        let positives = cfg
            .protocol
            .pairs(positions.len(), 1)
            .iter()
            .filter(|&&(i, j)| (positions[i] - positions[j]).norm() <= 4.0)
            .count();
        let base = positives as f64 / s.pairs as f64;
        let ap_pairs = s.ap_pairs.unwrap();
        assert!((ap_pairs - base).abs() < 0.02 && ap_pairs < 0.1, "AP-Pairs {ap_pairs} against the base rate {base}");
        assert!(s.ap_fn < 0.2, "{}", s.summary());
    }
}
