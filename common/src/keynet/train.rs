//! Self-supervised training of the keypoint network on decoded DEMs.
//!
//! - Pseudo-labels by homographic adaptation restricted to SE(2): the classical Harris
//!   detector runs on randomly rotated and shifted copies of each DEM, its detections are
//!   warped back and voted, and the repeatable peaks become the detector's targets.
//! - Each step pairs a DEM (turned to a random heading) with a warped copy (a residual yaw
//!   of a few degrees, a shift of several cells, height noise): a cross-entropy per 4 x 4
//!   block trains the detector on both, and an InfoNCE loss makes each block's descriptor
//!   pick its true correspondence among all blocks of the other DEM (direct neighbours are
//!   left out as negatives).
//! - The matching benchmark ([`match_benchmark`]) measures the share of correct matches on
//!   held-out warped pairs, for the network and for the classical keypoints alike.

use std::f32::consts::PI;
use std::path::Path;
use std::time::Instant;

use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use burn::tensor::activation::log_softmax;
use burn::tensor::ops::{GridSampleOptions, GridSamplePaddingMode, InterpolateMode};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use super::features::{LearnedConfig, match_learned, peaks};
use super::net::{BLOCK, CLASSES, DenseKeypoints, KeyNet, KeyNetConfig};
use super::warp::{Warp, to_row_col};
use super::{features_turned, save};
use crate::model::train::TrainError;
use crate::register::grid::Grid;
use crate::register::keypoints::{KeypointConfig, describe_points, detect, match_features};

/// Training settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KeyTrainConfig {
    /// Optimiser steps.
    pub steps: usize,
    /// Pairs per step.
    pub batch: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Largest residual yaw between the two DEMs of a pair (degrees).
    pub max_yaw_deg: f32,
    /// Largest shift between the two DEMs of a pair (cells).
    pub max_shift: f32,
    /// Standard deviation of the height noise added to each DEM (metres).
    pub noise_m: f32,
    /// Warped copies per DEM for the pseudo-labels (the first is the DEM itself).
    pub adaptation_warps: usize,
    /// Share of the warps a pseudo-label must be seen in (after a small blur of the votes).
    pub label_min_votes: f32,
    /// Softmax temperature of the descriptor loss.
    pub temperature: f32,
    /// Weight of the descriptor loss against the detector loss.
    pub descriptor_weight: f32,
    /// Run the matching benchmark every this many steps.
    pub eval_every: usize,
    /// Held-out pairs of the matching benchmark.
    pub eval_pairs: usize,
    /// Seed of everything random.
    pub seed: u64,
}

impl Default for KeyTrainConfig {
    fn default() -> Self {
        Self {
            steps: 1500,
            batch: 8,
            lr: 1e-3,
            max_yaw_deg: 15.0,
            max_shift: 10.0,
            noise_m: 0.03,
            adaptation_warps: 8,
            label_min_votes: 0.1,
            temperature: 0.1,
            descriptor_weight: 1.0,
            eval_every: 250,
            eval_pairs: 64,
            seed: 17,
        }
    }
}

/// Matching quality on warped pairs (means per pair).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MatchStats {
    /// Pairs measured.
    pub pairs: usize,
    /// Keypoints per DEM.
    pub keypoints: f64,
    /// Accepted matches per pair.
    pub matches: f64,
    /// Matches within 2 cells of the true correspondence, per pair.
    pub correct: f64,
    /// Correct share of all matches.
    pub precision: f64,
}

/// One benchmark point of a training run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct KeyTrainRecord {
    /// Steps done.
    pub step: usize,
    /// Mean loss since the previous record.
    pub loss: f64,
    /// Mean detector loss since the previous record.
    pub detector: f64,
    /// Mean descriptor loss since the previous record.
    pub descriptor: f64,
    /// The network on the held-out pairs.
    pub val: MatchStats,
    /// Wall time since the start (seconds).
    pub seconds: f64,
}

impl KeyTrainRecord {
    /// Names of the [`KeyTrainRecord::values`], the columns of `keynet_metrics.csv`.
    pub const COLUMNS: [&str; 9] = [
        "step",
        "loss",
        "detector",
        "descriptor",
        "val_keypoints",
        "val_matches",
        "val_correct",
        "val_precision",
        "seconds",
    ];

    /// The record as one row of numbers, in the order of [`KeyTrainRecord::COLUMNS`].
    pub fn values(&self) -> [f64; 9] {
        let v = &self.val;
        [
            self.step as f64,
            self.loss,
            self.detector,
            self.descriptor,
            v.keypoints,
            v.matches,
            v.correct,
            v.precision,
            self.seconds,
        ]
    }
}

/// A DEM and a warped, noisy copy: `b = warp(a)`.
#[derive(Clone, Debug)]
pub struct WarpedPair {
    /// The first DEM.
    pub a: Grid,
    /// The warped copy.
    pub b: Grid,
    /// Maps points of `a` onto `b`.
    pub warp: Warp,
}

/// Pseudo-labels of one DEM by homographic adaptation of the Harris detector: metric-cell
/// positions, the most repeatable first.
pub fn pseudo_labels(dem: &Grid, kp: &KeypointConfig, cfg: &KeyTrainConfig, rng: &mut impl Rng) -> Vec<[f32; 2]> {
    let n = dem.n;
    let mut votes = Grid { n, data: vec![0.0; n * n] };
    let warps = cfg.adaptation_warps.max(1);
    for k in 0..warps {
        let w = if k == 0 { Warp::IDENTITY } else { Warp::random(rng, PI, 8.0) };
        let seen = w.grid(dem).blurred(kp.smooth_sigma);
        let back = w.inverse();
        for p in detect(&seen, kp) {
            let [r, c] = to_row_col(n, back.apply(p));
            let (r, c) = (r.round(), c.round());
            if r >= 0.0 && c >= 0.0 && r < n as f32 && c < n as f32 {
                votes.data[r as usize * n + c as usize] += 1.0;
            }
        }
    }
    let votes = votes.blurred(0.7);
    let dense =
        DenseKeypoints { n, heat: votes.data.iter().map(|v| v / warps as f32).collect(), dim: 0, descriptors: vec![] };
    let pick = LearnedConfig {
        min_score: cfg.label_min_votes,
        nms_radius: 2,
        max_keypoints: 300,
        margin: 6,
        ..Default::default()
    };
    let half = n as f32 * 0.5;
    peaks(&dense, &pick).into_iter().map(|(r, c, _)| [half - r as f32 - 0.5, half - c as f32 - 0.5]).collect()
}

fn noisy(g: Grid, sigma: f32, rng: &mut impl Rng) -> Grid {
    if sigma <= 0.0 {
        return g;
    }
    let normal = Normal::new(0.0, sigma).expect("positive sigma");
    Grid { n: g.n, data: g.data.into_iter().map(|h| (h + normal.sample(rng)).max(0.0)).collect() }
}

/// A training pair: the DEM turned to a random heading, and a warped copy; with the labels
/// of both.
fn training_pair(
    dem: &Grid,
    labels: &[[f32; 2]],
    cfg: &KeyTrainConfig,
    rng: &mut impl Rng,
) -> (WarpedPair, [Vec<[f32; 2]>; 2]) {
    let heading = Warp { yaw: rng.random_range(-PI..PI), t: [0.0, 0.0] };
    let a = heading.grid(dem);
    let warp = Warp::random(rng, cfg.max_yaw_deg.to_radians(), cfg.max_shift);
    let b = warp.grid(&a);
    let inside = |g: &Grid, p: &[f32; 2]| g.inside(p[0], p[1], 1.0);
    let la: Vec<[f32; 2]> = labels.iter().map(|&p| heading.apply(p)).filter(|p| inside(&a, p)).collect();
    let lb: Vec<[f32; 2]> = la.iter().map(|&p| warp.apply(p)).filter(|p| inside(&b, p)).collect();
    let pair = WarpedPair { a: noisy(a, cfg.noise_m, rng), b: noisy(b, cfg.noise_m, rng), warp };
    (pair, [la, lb])
}

/// Held-out pairs for [`match_benchmark`]: any yaw (the benchmark gives both methods the
/// true yaw, as the DYT does at registration time), shifts as in training.
pub fn benchmark_pairs(dems: &[Grid], count: usize, cfg: &KeyTrainConfig, seed: u64) -> Vec<WarpedPair> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let step = (dems.len() / count.max(1)).max(1);
    dems.iter()
        .step_by(step)
        .take(count)
        .map(|a| {
            let warp = Warp::random(&mut rng, PI, cfg.max_shift);
            let b = noisy(warp.grid(a), cfg.noise_m, &mut rng);
            WarpedPair { a: noisy(a.clone(), cfg.noise_m, &mut rng), b, warp }
        })
        .collect()
}

/// Matching quality on warped pairs: the network's keypoints (`Some`) or the classical ones
/// (`None`), both given the true yaw. A match is correct within 2 cells.
pub fn match_benchmark(
    net: Option<&KeyNet>,
    pairs: &[WarpedPair],
    learned: &LearnedConfig,
    kp: &KeypointConfig,
) -> MatchStats {
    let mut s = MatchStats { pairs: pairs.len(), ..MatchStats::default() };
    for p in pairs {
        // b's rotation onto a: the inverse of the warp's.
        let yaw = -p.warp.yaw;
        let (pa, pb, matches, keypoints) = match net {
            Some(net) => {
                let f = features_turned(net, &[(&p.a, 0.0), (&p.b, yaw)], learned);
                let m = match_learned(&f[0], &f[1], learned);
                (f[0].points.clone(), f[1].points.clone(), m, f[0].len() + f[1].len())
            }
            None => {
                let (sa, sb) = (p.a.blurred(kp.smooth_sigma), p.b.blurred(kp.smooth_sigma));
                let fa = describe_points(&sa, detect(&sa, kp), 0.0, kp);
                let fb = describe_points(&sb, detect(&sb, kp), yaw, kp);
                let m = match_features(&fa, &fb, kp);
                let k = fa.points.len() + fb.points.len();
                (fa.points, fb.points, m, k)
            }
        };
        let correct = matches
            .iter()
            .filter(|&&(i, j)| {
                let q = p.warp.apply(pa[i]);
                (q[0] - pb[j][0]).hypot(q[1] - pb[j][1]) <= 2.0
            })
            .count();
        s.keypoints += keypoints as f64 / 2.0;
        s.matches += matches.len() as f64;
        s.correct += correct as f64;
    }
    let n = pairs.len().max(1) as f64;
    s.precision = if s.matches > 0.0 { s.correct / s.matches } else { 0.0 };
    (s.keypoints, s.matches, s.correct) = (s.keypoints / n, s.matches / n, s.correct / n);
    s
}

/// Block labels `[N, 17, s, s]` (one-hot; the last class where no label falls).
fn block_targets(labels: &[&[[f32; 2]]], n: usize) -> Vec<f32> {
    let s = n / BLOCK;
    let mut v = vec![0.0; labels.len() * CLASSES * s * s];
    for (k, ls) in labels.iter().enumerate() {
        let mut class = vec![CLASSES - 1; s * s];
        for p in ls.iter().rev() {
            // The most repeatable label wins a block: it comes first, so it is written last.
            let [r, c] = to_row_col(n, *p);
            let (r, c) = (r.round().clamp(0.0, (n - 1) as f32) as usize, c.round().clamp(0.0, (n - 1) as f32) as usize);
            class[(r / BLOCK) * s + c / BLOCK] = (r % BLOCK) * BLOCK + c % BLOCK;
        }
        for (b, &cl) in class.iter().enumerate() {
            v[(k * CLASSES + cl) * s * s + b] = 1.0;
        }
    }
    v
}

/// For each block centre of `a`: where it lands in `b` as a sampling grid `[s, s, 2]` over
/// b's descriptor map (normalised, x = column), whether it lands inside `b`, and whether the
/// block of `b` came from inside `a`.
fn correspondences(n: usize, warp: &Warp) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let s = n / BLOCK;
    let g = Grid { n, data: Vec::new() };
    let norm = |cell: f32| ((cell + 0.5) / BLOCK as f32 - 0.5) / (s - 1) as f32 * 2.0 - 1.0;
    let centre = |br: usize, bc: usize| {
        let off = BLOCK as f32 * 0.5 - 0.5;
        let half = n as f32 * 0.5;
        [half - (br * BLOCK) as f32 - off - 0.5, half - (bc * BLOCK) as f32 - off - 0.5]
    };
    let inv = warp.inverse();
    let (mut grid, mut valid, mut from_a) = (Vec::with_capacity(s * s * 2), vec![0.0; s * s], vec![0.0; s * s]);
    for br in 0..s {
        for bc in 0..s {
            let q = warp.apply(centre(br, bc));
            let [r, c] = to_row_col(n, q);
            grid.extend([norm(c), norm(r)]);
            valid[br * s + bc] = if g.inside(q[0], q[1], 2.0) { 1.0 } else { 0.0 };
            let back = inv.apply(centre(br, bc));
            from_a[br * s + bc] = if g.inside(back[0], back[1], 0.0) { 1.0 } else { 0.0 };
        }
    }
    (grid, valid, from_a)
}

/// `[S, S]` with 1 where two different blocks touch (the negatives left out).
fn neighbour_mask(s: usize) -> Vec<f32> {
    let mut m = vec![0.0; s * s * s * s];
    for i in 0..s * s {
        for j in 0..s * s {
            let (dr, dc) = ((i / s) as isize - (j / s) as isize, (i % s) as isize - (j % s) as isize);
            if i != j && dr.abs() <= 1 && dc.abs() <= 1 {
                m[i * s * s + j] = 1.0;
            }
        }
    }
    m
}

struct Losses {
    total: Tensor<1>,
    detector: f64,
    descriptor: f64,
}

fn batch_loss(
    net: &KeyNet,
    batch: &[(WarpedPair, [Vec<[f32; 2]>; 2])],
    constants: &Constants,
    cfg: &KeyTrainConfig,
    device: &Device,
) -> Losses {
    let n = batch[0].0.a.n;
    let (s, k) = (n / BLOCK, batch.len());
    let big_s = s * s;
    let xa = net.input(&batch.iter().map(|(p, _)| &p.a).collect::<Vec<_>>(), device);
    let xb = net.input(&batch.iter().map(|(p, _)| &p.b).collect::<Vec<_>>(), device);
    let tensor4 = |v: Vec<f32>, shape: [usize; 4]| Tensor::<4>::from_data(TensorData::new(v, shape), device);
    let ta =
        tensor4(block_targets(&batch.iter().map(|(_, l)| l[0].as_slice()).collect::<Vec<_>>(), n), [k, CLASSES, s, s]);
    let tb =
        tensor4(block_targets(&batch.iter().map(|(_, l)| l[1].as_slice()).collect::<Vec<_>>(), n), [k, CLASSES, s, s]);
    let (mut grid, mut valid, mut from_a) = (Vec::new(), Vec::new(), Vec::new());
    for (p, _) in batch {
        let (g, v, f) = correspondences(n, &p.warp);
        grid.extend(g);
        valid.extend(v);
        from_a.extend(f);
    }
    let grid = tensor4(grid, [k, s, s, 2]);
    let valid = Tensor::<2>::from_data(TensorData::new(valid, [k, big_s]), device);
    let from_a = tensor4(from_a, [k, 1, s, s]);

    let (oa, ob) = (net.forward(xa), net.forward(xb));
    let det_a = (log_softmax(oa.logits, 1) * ta).sum().neg().div_scalar((k * big_s) as f32);
    let det_b = (log_softmax(ob.logits, 1) * tb * from_a.clone()).sum().neg() / from_a.sum().add_scalar(1.0);
    let dim = net.config.descriptor_dim;
    let da = oa.descriptors.reshape([k, dim, big_s]).swap_dims(1, 2);
    let options = GridSampleOptions::new(InterpolateMode::Bilinear)
        .with_padding_mode(GridSamplePaddingMode::Border)
        .with_align_corners(true);
    let db = ob.descriptors.grid_sample_2d(grid, options);
    let db = db.clone() / db.square().sum_dim(1).add_scalar(1e-12).sqrt();
    let db = db.reshape([k, dim, big_s]);
    let logits = da.matmul(db).div_scalar(cfg.temperature);
    let invalid = valid.clone().neg().add_scalar(1.0);
    let penalty = constants.neighbours.clone().unsqueeze::<3>()
        + invalid.clone().unsqueeze_dim::<3>(2)
        + invalid.unsqueeze_dim::<3>(1);
    let logits = logits - penalty.mul_scalar(1e4);
    let eye = constants.eye.clone().unsqueeze::<3>();
    let rows = (log_softmax(logits.clone(), 2) * eye.clone()).sum_dim(2).reshape([k, big_s]);
    let cols = (log_softmax(logits, 1) * eye).sum_dim(1).reshape([k, big_s]);
    let desc = ((rows + cols) * valid.clone()).sum().neg() / valid.sum().mul_scalar(2.0).add_scalar(1.0);
    let det = det_a + det_b;
    let detector = det.clone().into_scalar::<f32>() as f64;
    let descriptor = desc.clone().into_scalar::<f32>() as f64;
    Losses { total: det + desc.mul_scalar(cfg.descriptor_weight), detector, descriptor }
}

struct Constants {
    neighbours: Tensor<2>,
    eye: Tensor<2>,
}

/// Train a keypoint network on decoded DEMs (`train`), benchmarking on warped copies of
/// `val`; `on_step(step, loss)` reports progress. Writes `keynet.json`, `keynet.bpk` and
/// `keynet_metrics.csv` into `out`.
pub fn train_keynet(
    train: &[Grid],
    val: &[Grid],
    net_cfg: KeyNetConfig,
    cfg: &KeyTrainConfig,
    kp: &KeypointConfig,
    out: &Path,
    on_step: &mut dyn FnMut(usize, f64),
) -> Result<(KeyNet, Vec<KeyTrainRecord>), TrainError> {
    if train.is_empty() || val.is_empty() {
        return Err(TrainError::NoFrames);
    }
    let started = Instant::now();
    let device = Device::flex().autodiff();
    device.seed(cfg.seed);
    let labels: Vec<Vec<[f32; 2]>> = train
        .iter()
        .enumerate()
        .map(|(i, d)| pseudo_labels(d, kp, cfg, &mut ChaCha8Rng::seed_from_u64(cfg.seed ^ ((i as u64) << 8))))
        .collect();
    let mean_labels = labels.iter().map(Vec::len).sum::<usize>() as f64 / labels.len() as f64;
    tracing::info!(dems = train.len(), mean_labels, seconds = started.elapsed().as_secs_f64(), "pseudo-labels done");
    let pairs = benchmark_pairs(val, cfg.eval_pairs, cfg, cfg.seed + 1);
    let learned = LearnedConfig::default();
    let s = train[0].n / BLOCK;
    let eye: Vec<f32> = (0..s * s * s * s).map(|i| if i / (s * s) == i % (s * s) { 1.0 } else { 0.0 }).collect();
    let constants = Constants {
        neighbours: Tensor::<2>::from_data(TensorData::new(neighbour_mask(s), [s * s, s * s]), &device),
        eye: Tensor::<2>::from_data(TensorData::new(eye, [s * s, s * s]), &device),
    };
    let mut net = KeyNet::new(net_cfg, &device);
    let mut optim: ModuleOptimizer = AdamConfig::new().init();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let (mut history, mut sums, mut count) = (Vec::new(), [0.0f64; 3], 0usize);
    for step in 1..=cfg.steps {
        let batch: Vec<_> = (0..cfg.batch)
            .map(|_| {
                let i = rng.random_range(0..train.len());
                training_pair(&train[i], &labels[i], cfg, &mut rng)
            })
            .collect();
        let l = batch_loss(&net, &batch, &constants, cfg, &device);
        let total = l.total.clone().into_scalar::<f32>() as f64;
        sums = [sums[0] + total, sums[1] + l.detector, sums[2] + l.descriptor];
        count += 1;
        let grads = GradientsParams::from_grads(l.total.backward(), &net);
        net = optim.step(cfg.lr, net, grads);
        on_step(step, total);
        if step % cfg.eval_every.max(1) == 0 || step == cfg.steps {
            let val = match_benchmark(Some(&net.valid()), &pairs, &learned, kp);
            let c = count.max(1) as f64;
            let r = KeyTrainRecord {
                step,
                loss: sums[0] / c,
                detector: sums[1] / c,
                descriptor: sums[2] / c,
                val,
                seconds: started.elapsed().as_secs_f64(),
            };
            tracing::info!(?r, "keypoint network benchmark");
            history.push(r);
            (sums, count) = ([0.0; 3], 0);
            write_metrics(out, &history)?;
        }
    }
    let net = net.valid();
    save(&net, out)?;
    Ok((net, history))
}

fn write_metrics(out: &Path, history: &[KeyTrainRecord]) -> Result<(), TrainError> {
    let io = |p: &Path, e: std::io::Error| TrainError::Io { path: p.display().to_string(), message: e.to_string() };
    std::fs::create_dir_all(out).map_err(|e| io(out, e))?;
    let path = out.join("keynet_metrics.csv");
    let mut csv = KeyTrainRecord::COLUMNS.join(",") + "\n";
    for r in history {
        // Counts as integers, losses and rates to five decimals.
        let cell = |v: &f64| if v.fract() == 0.0 { format!("{v:.0}") } else { format!("{v:.5}") };
        let row: Vec<String> = r.values().iter().map(cell).collect();
        csv += &(row.join(",") + "\n");
    }
    std::fs::write(&path, csv).map_err(|e| io(&path, e))
}

#[cfg(test)]
mod tests;
