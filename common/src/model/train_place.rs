//! Training the whole model for place recognition on any rasters with poses (DEMs of
//! simulated scans, or real BEV density images): a contrastive loss on the learned key with
//! hard negatives mined from the key itself, a fixed-margin loss on the learned distance (so
//! one threshold means the same for every query), the DYT's yaw against the true relative
//! yaw, and the decoder's reconstruction.
//!
//! Every sample is a training frame turned by a random yaw (the rasters are turned about the
//! sensor, so rotation invariance is learned for the whole circle); positives are frames
//! within `positive_radius` in plan, negatives are frames beyond `negative_radius`. The model
//! with the best validation recall@1 of its key is kept.
//!
//! Output folder: `model.bpk` + `model.json` (the kept model) and `place_metrics.csv`.

use std::path::Path;
use std::time::Instant;

use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::activation::log_softmax;
use rand::seq::IndexedRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::train::TrainError;
use super::{Ablation, FinderNet, ModelConfig, weights};
use crate::dem::rotate_cells;

/// The training frames: rasters in the DEM slot, planar positions and headings.
#[derive(Clone, Debug, Default)]
pub struct PlaceFrames {
    /// Cells along each side of a raster.
    pub cells: usize,
    /// `cells * cells` values per frame, concatenated.
    pub rasters: Vec<f32>,
    /// Planar position of each frame (metres).
    pub xy: Vec<[f64; 2]>,
    /// Heading of each frame (radians, counter-clockwise about the vertical).
    pub yaw: Vec<f64>,
}

impl PlaceFrames {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.xy.len()
    }

    /// Whether there is no frame.
    pub fn is_empty(&self) -> bool {
        self.xy.is_empty()
    }

    /// Raster of frame `i`.
    pub fn raster(&self, i: usize) -> &[f32] {
        let n = self.cells * self.cells;
        &self.rasters[i * n..(i + 1) * n]
    }

    /// Planar distance between frames `i` and `j`.
    pub fn distance(&self, i: usize, j: usize) -> f64 {
        (self.xy[i][0] - self.xy[j][0]).hypot(self.xy[i][1] - self.xy[j][1])
    }
}

/// A validation query: a frame and the database frames that are its positives.
#[derive(Clone, Debug)]
pub struct ValQuery {
    /// The query frame.
    pub frame: usize,
    /// Database frames within the positive radius.
    pub positives: Vec<usize>,
    /// Only database frames below this index are candidates (a revisit query of a sequence
    /// searches the frames enough before it; `usize::MAX`: the whole database).
    pub before: usize,
}

/// Validation: queries against a database, both frames of the [`PlaceFrames`].
#[derive(Clone, Debug, Default)]
pub struct Validation {
    /// Database frames.
    pub database: Vec<usize>,
    /// Queries with their positives.
    pub queries: Vec<ValQuery>,
}

/// Hyper-parameters of the place training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlaceTrainConfig {
    /// Optimiser steps.
    pub steps: usize,
    /// Anchors per step (each with a positive and a negative).
    pub batch: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Seed of initialisation, sampling and turns.
    pub seed: u64,
    /// Positives lie within this planar distance (metres).
    pub positive_radius: f64,
    /// Negatives lie beyond this planar distance (metres).
    pub negative_radius: f64,
    /// Share of negatives taken among the hardest ones the key finds.
    pub hard_fraction: f64,
    /// Hardest negatives kept per anchor at each mining.
    pub hard_pool: usize,
    /// Steps between minings of hard negatives (and validations).
    pub mine_every: usize,
    /// Softmax temperature of the key's contrastive loss.
    pub temperature: f32,
    /// Weight of the fixed-margin loss on the learned distance.
    pub head_weight: f32,
    /// The learned distance of a positive is pushed below this, of a negative above
    /// `head_negative_margin`.
    pub head_positive_margin: f32,
    /// See `head_positive_margin`.
    pub head_negative_margin: f32,
    /// Weight of the DYT yaw term.
    pub yaw_weight: f32,
    /// Weight of the reconstruction loss (on the anchors).
    pub recon_weight: f32,
    /// Extra weight of occupied cells in the reconstruction loss.
    pub occupied_weight: f32,
    /// Turn every sample by a random yaw.
    pub random_yaw: bool,
    /// The learning rate falls along a cosine from `lr` to this share of it at the end.
    pub final_lr_fraction: f64,
}

impl Default for PlaceTrainConfig {
    fn default() -> Self {
        Self {
            steps: 1500,
            batch: 16,
            lr: 1e-3,
            seed: 23,
            positive_radius: 5.0,
            negative_radius: 7.0,
            hard_fraction: 0.5,
            hard_pool: 20,
            mine_every: 250,
            temperature: 0.05,
            head_weight: 0.5,
            head_positive_margin: 1.0,
            head_negative_margin: 3.0,
            yaw_weight: 0.5,
            recon_weight: 1.0,
            occupied_weight: 4.0,
            random_yaw: true,
            final_lr_fraction: 0.1,
        }
    }
}

/// Figures of one validation.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PlaceMetrics {
    /// Steps done.
    pub step: usize,
    /// Mean total loss since the last validation.
    pub loss: f64,
    /// Mean key loss.
    pub key: f64,
    /// Mean distance-head loss.
    pub head: f64,
    /// Mean yaw term.
    pub yaw: f64,
    /// Mean reconstruction loss.
    pub recon: f64,
    /// Validation recall@1 of the key.
    pub val_recall_1: f64,
    /// Validation recall@10 of the key.
    pub val_recall_10: f64,
    /// Wall time since the start (seconds).
    pub seconds: f64,
}

/// One training sample: an anchor, a positive and a negative, each with its turn.
struct Sample {
    frames: [usize; 3],
    turns: [f32; 3],
}

/// Positives of every frame (within the radius, itself excluded).
fn positives(frames: &PlaceFrames, train: &[usize], radius: f64) -> Vec<Vec<usize>> {
    let mut out = vec![Vec::new(); frames.len()];
    for &a in train {
        out[a] = train.iter().copied().filter(|&j| j != a && frames.distance(a, j) < radius).collect();
    }
    out
}

/// The rasters of `frames` turned by `turns`, as a normalised model input.
fn input(model: &FinderNet, frames: &PlaceFrames, ids: &[usize], turns: &[f32], device: &Device) -> Tensor<4> {
    let turned: Vec<Vec<f32>> = ids
        .iter()
        .zip(turns)
        .map(
            |(&i, &t)| {
                if t == 0.0 { frames.raster(i).to_vec() } else { rotate_cells(frames.raster(i), frames.cells, t) }
            },
        )
        .collect();
    let refs: Vec<&[f32]> = turned.iter().map(Vec::as_slice).collect();
    model.dem_tensor(&refs, device)
}

/// Unit keys of frames (inference, in batches), one `Vec` per frame.
pub fn frame_keys(model: &FinderNet, frames: &PlaceFrames, ids: &[usize], device: &Device) -> Vec<Vec<f32>> {
    let mut out = Vec::with_capacity(ids.len());
    for chunk in ids.chunks(32) {
        let x = input(model, frames, chunk, &vec![0.0; chunk.len()], device);
        let keys = model.keys(model.encode(x)).expect("a model with a key head");
        let [n, d] = keys.dims();
        let v = keys.into_data().try_into_vec::<f32>().expect("f32 keys");
        out.extend((0..n).map(|k| v[k * d..(k + 1) * d].to_vec()));
    }
    out
}

fn sq_dist(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Recall@1 and @10 of the key on the validation queries (exact search).
pub fn validate(model: &FinderNet, frames: &PlaceFrames, val: &Validation, device: &Device) -> (f64, f64) {
    if val.queries.is_empty() {
        return (0.0, 0.0);
    }
    let db = frame_keys(model, frames, &val.database, device);
    let qs: Vec<usize> = val.queries.iter().map(|q| q.frame).collect();
    let qk = frame_keys(model, frames, &qs, device);
    let (mut r1, mut r10) = (0, 0);
    for (q, k) in val.queries.iter().zip(&qk) {
        let mut order: Vec<(f32, usize)> =
            db.iter().zip(&val.database).filter(|&(_, &j)| j < q.before).map(|(d, &j)| (sq_dist(k, d), j)).collect();
        order.sort_by(|a, b| a.0.total_cmp(&b.0));
        let hit = |n: usize| order.iter().take(n).any(|(_, j)| q.positives.contains(j));
        r1 += hit(1) as usize;
        r10 += hit(10) as usize;
    }
    let n = val.queries.len() as f64;
    (r1 as f64 / n, r10 as f64 / n)
}

/// The hardest negatives of every training frame: the `pool` nearest keys farther than the
/// negative radius.
fn mine_hard(
    model: &FinderNet,
    frames: &PlaceFrames,
    train: &[usize],
    cfg: &PlaceTrainConfig,
    device: &Device,
) -> Vec<Vec<usize>> {
    let keys = frame_keys(model, frames, train, device);
    let mut out = vec![Vec::new(); frames.len()];
    for (a_pos, &a) in train.iter().enumerate() {
        let mut near: Vec<(f32, usize)> = train
            .iter()
            .enumerate()
            .filter(|&(_, &j)| frames.distance(a, j) > cfg.negative_radius)
            .map(|(j_pos, &j)| (sq_dist(&keys[a_pos], &keys[j_pos]), j))
            .collect();
        let pool = cfg.hard_pool.min(near.len());
        if pool > 0 {
            near.select_nth_unstable_by(pool - 1, |x, y| x.0.total_cmp(&y.0));
            out[a] = near[..pool].iter().map(|(_, j)| *j).collect();
        }
    }
    out
}

/// A training frame farther than `radius` from `a`: a few random draws, then the first one
/// in order (every anchor has one: `train_place` keeps only those).
fn random_negative(frames: &PlaceFrames, a: usize, train: &[usize], radius: f64, rng: &mut ChaCha8Rng) -> usize {
    (0..64)
        .map(|_| *train.choose(rng).expect("training frames"))
        .find(|&j| frames.distance(a, j) > radius)
        .or_else(|| train.iter().copied().find(|&j| frames.distance(a, j) > radius))
        .expect("anchors have negatives")
}

fn draw_samples(
    frames: &PlaceFrames,
    anchors: &[usize],
    train: &[usize],
    pos: &[Vec<usize>],
    hard: &[Vec<usize>],
    cfg: &PlaceTrainConfig,
    rng: &mut ChaCha8Rng,
) -> Vec<Sample> {
    let mut out = Vec::with_capacity(cfg.batch);
    while out.len() < cfg.batch {
        let a = *anchors.choose(rng).expect("anchors");
        let p = *pos[a].choose(rng).expect("anchors have positives");
        let n = match hard[a].choose(rng) {
            Some(&h) if rng.random_bool(cfg.hard_fraction) => h,
            _ => random_negative(frames, a, train, cfg.negative_radius, rng),
        };
        let mut turn =
            || if cfg.random_yaw { rng.random_range(-std::f32::consts::PI..std::f32::consts::PI) } else { 0.0 };
        out.push(Sample { frames: [a, p, n], turns: [turn(), turn(), turn()] });
    }
    out
}

struct StepLoss {
    total: Tensor<1>,
    parts: [Tensor<1>; 4],
}

fn step_loss(
    model: &FinderNet,
    frames: &PlaceFrames,
    batch: &[Sample],
    cfg: &PlaceTrainConfig,
    device: &Device,
) -> StepLoss {
    let b = batch.len();
    let ids: Vec<usize> = (0..3).flat_map(|k| batch.iter().map(move |s| s.frames[k])).collect();
    let turns: Vec<f32> = (0..3).flat_map(|k| batch.iter().map(move |s| s.turns[k])).collect();
    let x = input(model, frames, &ids, &turns, device);
    let z = model.encode(x.clone());
    let (za, zp, zn) = (z.clone().narrow(0, 0, b), z.clone().narrow(0, b, b), z.clone().narrow(0, 2 * b, b));
    // Reconstruction on the anchors, occupied cells weighted more.
    let xa = x.narrow(0, 0, b);
    let occupied = xa.clone().greater_elem(0.05).float().mul_scalar(cfg.occupied_weight).add_scalar(1.0);
    let recon = ((model.decode(za.clone()) - xa).square() * occupied).mean();
    // Key: each anchor against every positive and negative of the batch (InfoNCE), frames
    // closer than the negative radius masked out except its own positive.
    // Candidates of anchor i: every positive, negative and other anchor of the batch; its
    // own positive is the target, the others closer than the negative radius (and itself)
    // are masked out.
    let keys = model.keys(z).expect("a model with a key head");
    let ka = keys.clone().narrow(0, 0, b);
    let kc = Tensor::cat(vec![keys.clone().narrow(0, b, 2 * b), ka.clone()], 0);
    let logits = ka.matmul(kc.transpose()).div_scalar(cfg.temperature);
    let cand_frames: Vec<usize> = ids[b..].iter().chain(&ids[..b]).copied().collect();
    let m = 3 * b;
    let mut mask = vec![false; b * m];
    let mut target = vec![0.0f32; b * m];
    for (i, s) in batch.iter().enumerate() {
        for (j, &c) in cand_frames.iter().enumerate() {
            mask[i * m + j] = j != i && (j == 2 * b + i || frames.distance(s.frames[0], c) <= cfg.negative_radius);
        }
        target[i * m + i] = 1.0;
    }
    let mask = Tensor::<2, Bool>::from_data(TensorData::new(mask, [b, m]), device);
    let target = Tensor::<2>::from_data(TensorData::new(target, [b, m]), device);
    let key = (log_softmax(logits.mask_fill(mask, -1e4), 1) * target).sum().neg().div_scalar(b as f32);
    let (pos_distance, neg_distance, yaw) = pair_terms(model, frames, batch, [za, zp, zn], device);
    let head = (pos_distance.sub_scalar(cfg.head_positive_margin).clamp_min(0.0)
        + neg_distance.neg().add_scalar(cfg.head_negative_margin).clamp_min(0.0))
    .mean();
    let total = key.clone()
        + head.clone().mul_scalar(cfg.head_weight)
        + yaw.clone().mul_scalar(cfg.yaw_weight)
        + recon.clone().mul_scalar(cfg.recon_weight);
    StepLoss { total, parts: [key, head, yaw, recon] }
}

/// The learned distances of the positive and negative pairs, and the DYT's yaw term: one
/// minus the cosine of its error against the truth (the positive's scan turned by
/// yaw_p - yaw_a, plus the sample turns, lands on the anchor's). A model trained without
/// the DYT scores its pairs unturned and has no yaw term (zero).
fn pair_terms(
    model: &FinderNet,
    frames: &PlaceFrames,
    batch: &[Sample],
    [za, zp, zn]: [Tensor<4>; 3],
    device: &Device,
) -> (Tensor<1>, Tensor<1>, Tensor<1>) {
    if model.config.ablation == Some(Ablation::NoDyt) {
        let (dp, dn) = (model.pair_unaligned(za.clone(), zp), model.pair_unaligned(za, zn));
        return (dp, dn, Tensor::<1>::zeros([1], device));
    }
    let b = batch.len();
    let pos = model.pair(za.clone(), zp);
    let neg = model.pair(za, zn);
    let (gc, gs): (Vec<f32>, Vec<f32>) = batch
        .iter()
        .map(|s| {
            let [a, p, _] = s.frames;
            let yaw = (frames.yaw[p] - frames.yaw[a]) as f32 + s.turns[0] - s.turns[1];
            (yaw.cos(), yaw.sin())
        })
        .unzip();
    let gc = Tensor::<1>::from_data(TensorData::new(gc, [b]), device);
    let gs = Tensor::<1>::from_data(TensorData::new(gs, [b]), device);
    let yaw = (pos.yaw.cos * gc + pos.yaw.sin * gs).neg().add_scalar(1.0).mean();
    (pos.distance, neg.distance, yaw)
}

/// Train a model of configuration `model_cfg` (which must have a key) on the `train` frames
/// of `frames`, validating on `val` every `mine_every` steps; the model with the best
/// validation recall@1 goes to `out`. `on_step(step, steps, loss)` reports progress.
pub fn train_place(
    model_cfg: ModelConfig,
    frames: &PlaceFrames,
    train: &[usize],
    val: &Validation,
    cfg: &PlaceTrainConfig,
    out: &Path,
    on_step: &mut dyn FnMut(usize, usize, f64),
) -> Result<(FinderNet, Vec<PlaceMetrics>), TrainError> {
    let pos = positives(frames, train, cfg.positive_radius);
    // Anchors: frames with a positive and a negative among the training frames.
    let anchors: Vec<usize> = train
        .iter()
        .copied()
        .filter(|&a| !pos[a].is_empty() && train.iter().any(|&j| frames.distance(a, j) > cfg.negative_radius))
        .collect();
    if anchors.is_empty() || model_cfg.key.is_none() {
        return Err(TrainError::NoTriplets);
    }
    let device = Device::flex().autodiff();
    device.seed(cfg.seed);
    let mut model = FinderNet::new(model_cfg, &device);
    let mut optim = AdamConfig::new().init();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut hard = vec![Vec::new(); frames.len()];
    let (started, mut history, mut best) = (Instant::now(), Vec::new(), -1.0f64);
    let mut sums = [0.0f64; 5];
    for step in 1..=cfg.steps {
        let batch = draw_samples(frames, &anchors, train, &pos, &hard, cfg, &mut rng);
        let l = step_loss(&model, frames, &batch, cfg, &device);
        let total = l.total.clone().into_scalar::<f32>() as f64;
        sums[0] += total;
        for (s, p) in sums[1..].iter_mut().zip(l.parts) {
            *s += p.into_scalar::<f32>() as f64;
        }
        let grads = GradientsParams::from_grads(l.total.backward(), &model);
        model = optim.step(learning_rate(cfg, step), model, grads);
        on_step(step, cfg.steps, total);
        if step % cfg.mine_every == 0 || step == cfg.steps {
            let valid = model.valid();
            let plain = device.clone().without_autodiff();
            let (r1, r10) = validate(&valid, frames, val, &plain);
            let k = (step - history.len() * cfg.mine_every).max(1) as f64;
            let [loss, key, head, yaw, recon] = sums.map(|s| s / k);
            let m = PlaceMetrics {
                step,
                loss,
                key,
                head,
                yaw,
                recon,
                val_recall_1: r1,
                val_recall_10: r10,
                seconds: started.elapsed().as_secs_f64(),
            };
            tracing::info!(?m, "validation");
            if r1 > best {
                best = r1;
                weights::save(&valid, out)?;
            }
            history.push(m);
            write_metrics(out, &history)?;
            sums = [0.0; 5];
            if cfg.hard_fraction > 0.0 && step < cfg.steps {
                hard = mine_hard(&valid, frames, train, cfg, &plain);
            }
        }
    }
    let kept = weights::load(out, &Device::flex())?;
    Ok((kept, history))
}

/// The learning rate at `step` (1-based): a cosine from `lr` down to `final_lr_fraction`
/// of it at the last step.
fn learning_rate(cfg: &PlaceTrainConfig, step: usize) -> f64 {
    let progress = (step - 1) as f64 / (cfg.steps.max(2) - 1) as f64;
    let f = cfg.final_lr_fraction;
    cfg.lr * (f + (1.0 - f) * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos()))
}

fn write_metrics(out: &Path, history: &[PlaceMetrics]) -> Result<(), TrainError> {
    let path = out.join("place_metrics.csv");
    let mut csv = String::from("step,loss,key,head,yaw,recon,val_recall_1,val_recall_10,seconds\n");
    for m in history {
        csv += &format!(
            "{},{:.5},{:.5},{:.5},{:.5},{:.5},{:.4},{:.4},{:.1}\n",
            m.step, m.loss, m.key, m.head, m.yaw, m.recon, m.val_recall_1, m.val_recall_10, m.seconds
        );
    }
    std::fs::create_dir_all(out)
        .map_err(|e| TrainError::Io { path: out.display().to_string(), message: e.to_string() })?;
    std::fs::write(&path, csv).map_err(|e| TrainError::Io { path: path.display().to_string(), message: e.to_string() })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::key::KeyConfig;

    /// `n` frames 1 m apart on a line, with random rasters.
    fn line(n: usize) -> PlaceFrames {
        let cells = ModelConfig::default().dem.cells;
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        PlaceFrames {
            cells,
            rasters: (0..n * cells * cells).map(|_| rng.random_range(0.0..3.0)).collect(),
            xy: (0..n).map(|i| [i as f64, 0.0]).collect(),
            yaw: vec![0.0; n],
        }
    }

    fn small_model() -> ModelConfig {
        ModelConfig { key: Some(KeyConfig::default()), ..ModelConfig::default() }
    }

    /// The model trained without the DYT scores its pairs unturned and has no yaw term;
    /// the whole model's pair terms are the DYT-aligned distances.
    #[test]
    fn a_model_without_the_dyt_scores_pairs_unturned() {
        let _guard = crate::model::test_rng_lock();
        let device = Device::flex();
        device.seed(3);
        let frames = line(3);
        let batch = [Sample { frames: [0, 1, 2], turns: [0.0, 1.0, -0.5] }];
        for ablation in [None, Some(Ablation::NoDyt)] {
            let model = FinderNet::new(ModelConfig { ablation, ..small_model() }, &device);
            let z = model.encode(input(&model, &frames, &[0, 1, 2], &batch[0].turns, &device));
            let zs = [0, 1, 2].map(|k| z.clone().narrow(0, k, 1));
            let (dp, dn, yaw) = pair_terms(&model, &frames, &batch, zs.clone(), &device);
            let [za, zp, zn] = zs;
            let (wp, wn) = match ablation {
                None => (model.pair(za.clone(), zp).distance, model.pair(za, zn).distance),
                Some(_) => (model.pair_unaligned(za.clone(), zp), model.pair_unaligned(za, zn)),
            };
            let close = |a: Tensor<1>, b: Tensor<1>| (a - b).abs().into_scalar::<f32>() < 1e-5;
            assert!(close(dp, wp) && close(dn, wn), "{ablation:?}");
            let yaw = yaw.into_scalar::<f32>();
            assert_eq!(yaw == 0.0, ablation.is_some(), "{ablation:?}: yaw term {yaw}");
        }
    }

    /// Frames that all lie within the negative radius of each other give no triplet: the
    /// training says so instead of searching for a negative forever; with frames far enough
    /// apart, it trains and writes its model and metrics.
    #[test]
    fn training_needs_negatives_and_then_runs() {
        // Training seeds and draws from burn's one global random source.
        let _guard = crate::model::test_rng_lock();
        let out = tempfile::tempdir().unwrap();
        let cfg = PlaceTrainConfig { steps: 1, batch: 2, mine_every: 1, ..PlaceTrainConfig::default() };
        let near = line(6);
        let val = Validation {
            database: vec![0, 1],
            queries: vec![ValQuery { frame: 5, positives: vec![4], before: usize::MAX }],
        };
        let err = train_place(small_model(), &near, &[0, 1, 2, 3, 4], &val, &cfg, out.path(), &mut |_, _, _| {});
        assert!(matches!(err, Err(TrainError::NoTriplets)), "{:?}", err.as_ref().err());
        let far = line(12);
        let train: Vec<usize> = (0..10).collect();
        let (_, metrics) = train_place(small_model(), &far, &train, &val, &cfg, out.path(), &mut |_, _, _| {}).unwrap();
        assert_eq!(metrics.len(), 1);
        assert!(out.path().join("place_metrics.csv").is_file());
    }
}
