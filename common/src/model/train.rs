//! Training on the flex backend: triplet hinge loss on the learned distance (DYT-aligned
//! pairs), plus reconstruction MSE on the encoder/decoder, plus (our addition to the paper)
//! a yaw term `1 - cos(yaw - yaw_true)` on the positives. No data augmentation of any kind:
//! every sample is a real DEM of a training sequence.
//!
//! Output folder: `model.bpk` + `model.json` (the final model), `metrics.csv`, `loss.svg`,
//! and `checkpoint/` (model, optimiser state and progress after every epoch, for `resume`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::triplets::Triplet;
use super::weights::{self, WeightsError};
use super::{FinderNet, ModelConfig};
use crate::chart::line_chart_svg;
use crate::demcache::DemSet;

/// Training hyper-parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Passes over the training triplets.
    pub epochs: usize,
    /// Triplets per step.
    pub batch: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Triplet hinge margin.
    pub margin: f32,
    /// Weight of the reconstruction MSE.
    pub recon_weight: f32,
    /// Weight of the yaw term on the positives (0 disables it).
    pub yaw_weight: f32,
    /// Seed of initialisation and shuffling.
    pub seed: u64,
    /// Triplets per epoch (sampled from the mined ones each epoch; 0 = all).
    pub triplets_per_epoch: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            epochs: 12,
            batch: 8,
            lr: 1e-3,
            margin: 1.0,
            recon_weight: 1.0,
            yaw_weight: 0.5,
            seed: 7,
            triplets_per_epoch: 1200,
        }
    }
}

/// Losses of one epoch.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EpochMetrics {
    /// Epoch (1-based).
    pub epoch: usize,
    /// Mean total loss.
    pub loss: f64,
    /// Mean triplet loss.
    pub triplet: f64,
    /// Mean reconstruction MSE.
    pub recon: f64,
    /// Mean yaw term.
    pub yaw: f64,
    /// Validation triplet accuracy: share of triplets with d(a, p) < d(a, n).
    pub val_accuracy: f64,
    /// Validation triplet loss.
    pub val_triplet: f64,
    /// Wall time of the epoch (seconds).
    pub seconds: f64,
}

/// Progress saved after each epoch.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct Progress {
    epochs_done: usize,
    history: Vec<EpochMetrics>,
}

/// Why training stopped.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// No triplets to learn from.
    #[error("no training triplets: the sequences need revisits or neighbours within the positive radius")]
    NoTriplets,
    /// No usable frames (with a ground plane) for training or validation.
    #[error("no usable frames: training and validation need frames with a ground plane")]
    NoFrames,
    /// Saving or loading weights failed.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// Writing metrics or checkpoints failed.
    #[error("{path}: {message}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        message: String,
    },
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> TrainError {
    TrainError::Io { path: path.display().to_string(), message: e.to_string() }
}

/// The losses of one batch (all scalars `[1]`), plus the triplet accuracy.
struct BatchLoss {
    total: Tensor<1>,
    triplet: Tensor<1>,
    recon: Tensor<1>,
    yaw: Tensor<1>,
    correct: usize,
}

fn batch_loss(model: &FinderNet, sets: &[DemSet], batch: &[Triplet], cfg: &TrainConfig, device: &Device) -> BatchLoss {
    let b = batch.len();
    let mut dems: Vec<&[f32]> = Vec::with_capacity(3 * b);
    dems.extend(batch.iter().map(|t| sets[t.seq].dem(t.anchor)));
    dems.extend(batch.iter().map(|t| sets[t.seq].dem(t.positive)));
    dems.extend(batch.iter().map(|t| sets[t.seq].dem(t.negative)));
    let x = model.dem_tensor(&dems, device);
    let z = model.encode(x.clone());
    let recon = (model.decode(z.clone()) - x).square().mean();
    let (za, zp, zn) = (z.clone().narrow(0, 0, b), z.clone().narrow(0, b, b), z.narrow(0, 2 * b, b));
    let pos = model.pair(za.clone(), zp);
    let neg = model.pair(za, zn);
    let dp = pos.distance.clone().into_data().try_into_vec::<f32>().expect("f32");
    let dn = neg.distance.clone().into_data().try_into_vec::<f32>().expect("f32");
    let correct = dp.iter().zip(&dn).filter(|(p, n)| p < n).count();
    let triplet = (pos.distance - neg.distance).add_scalar(cfg.margin).clamp_min(0.0).mean();
    let (gc, gs): (Vec<f32>, Vec<f32>) = batch.iter().map(|t| (t.yaw.cos(), t.yaw.sin())).unzip();
    let gc = Tensor::<1>::from_data(TensorData::new(gc, [b]), device);
    let gs = Tensor::<1>::from_data(TensorData::new(gs, [b]), device);
    let yaw = (pos.yaw.cos * gc + pos.yaw.sin * gs).neg().add_scalar(1.0).mean();
    let total = triplet.clone() + recon.clone().mul_scalar(cfg.recon_weight) + yaw.clone().mul_scalar(cfg.yaw_weight);
    BatchLoss { total, triplet, recon, yaw, correct }
}

fn scalar(t: Tensor<1>) -> f64 {
    t.into_scalar::<f32>() as f64
}

/// What to train on: the DEMs of the training sequences and the mined triplets.
pub struct TrainData<'a> {
    /// DEMs of each training sequence (indexed by `Triplet::seq`).
    pub sets: &'a [DemSet],
    /// Training triplets.
    pub train: &'a [Triplet],
    /// Validation triplets (checked after every epoch).
    pub val: &'a [Triplet],
}

/// Train a model on `sets` (the DEMs of the training sequences) with the mined `train`
/// triplets, checking on `val` after each epoch; results go to `out`. With `resume`, an
/// existing checkpoint in `out` is continued. `on_step(epoch, step, steps, loss)` reports
/// progress.
pub fn train(
    model_cfg: ModelConfig,
    data: &TrainData<'_>,
    cfg: &TrainConfig,
    out: &Path,
    resume: bool,
    on_step: &mut dyn FnMut(usize, usize, usize, f64),
) -> Result<(FinderNet, Vec<EpochMetrics>), TrainError> {
    let (sets, train, val) = (data.sets, data.train, data.val);
    if train.is_empty() {
        return Err(TrainError::NoTriplets);
    }
    let device = Device::flex().autodiff();
    device.seed(cfg.seed);
    let ckpt = out.join("checkpoint");
    let progress_path = ckpt.join("progress.json");
    let (mut model, mut optim, mut progress) = if resume && progress_path.exists() {
        let p: Progress =
            serde_json::from_slice(&std::fs::read(&progress_path).map_err(|e| io_err(&progress_path, e))?)
                .map_err(|e| io_err(&progress_path, e))?;
        let model = weights::load(&ckpt, &device)?;
        let optim_path = ckpt.join("optim.bpk");
        let optim: ModuleOptimizer =
            AdamConfig::new().init().load(&optim_path).map_err(|e| io_err(&optim_path, format!("{e:?}")))?;
        tracing::info!(epochs_done = p.epochs_done, "resuming from checkpoint");
        (model, optim, p)
    } else {
        (FinderNet::new(model_cfg, &device), AdamConfig::new().init(), Progress::default())
    };
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ progress.epochs_done as u64);
    for epoch in progress.epochs_done + 1..=cfg.epochs {
        let started = Instant::now();
        let mut order: Vec<Triplet> = train.to_vec();
        order.shuffle(&mut rng);
        if cfg.triplets_per_epoch > 0 {
            order.truncate(cfg.triplets_per_epoch);
        }
        let steps = order.len().div_ceil(cfg.batch);
        let mut m = EpochMetrics { epoch, ..Default::default() };
        for (step, batch) in order.chunks(cfg.batch).enumerate() {
            let l = batch_loss(&model, sets, batch, cfg, &device);
            let total = scalar(l.total.clone());
            m.loss += total;
            m.triplet += scalar(l.triplet);
            m.recon += scalar(l.recon);
            m.yaw += scalar(l.yaw);
            let grads = GradientsParams::from_grads(l.total.backward(), &model);
            model = optim.step(cfg.lr, model, grads);
            on_step(epoch, step + 1, steps, total);
        }
        for v in [&mut m.loss, &mut m.triplet, &mut m.recon, &mut m.yaw] {
            *v /= steps as f64;
        }
        let valid = model.valid();
        let (mut correct, mut vt) = (0usize, 0.0f64);
        for batch in val.chunks(cfg.batch) {
            let l = batch_loss(&valid, sets, batch, cfg, &valid_device(&device));
            correct += l.correct;
            vt += scalar(l.triplet) * batch.len() as f64;
        }
        m.val_accuracy = correct as f64 / val.len().max(1) as f64;
        m.val_triplet = vt / val.len().max(1) as f64;
        m.seconds = started.elapsed().as_secs_f64();
        tracing::info!(?m, "epoch done");
        progress.history.push(m);
        progress.epochs_done = epoch;
        weights::save(&model, &ckpt)?;
        let optim_path = ckpt.join("optim.bpk");
        optim.save(&optim_path).map_err(|e| io_err(&optim_path, format!("{e:?}")))?;
        std::fs::write(&progress_path, serde_json::to_vec_pretty(&progress).expect("serialises"))
            .map_err(|e| io_err(&progress_path, e))?;
        write_metrics(out, &progress.history)?;
    }
    let model = model.valid();
    weights::save(&model, out)?;
    Ok((model, progress.history))
}

fn valid_device(device: &Device) -> Device {
    device.clone().without_autodiff()
}

fn write_metrics(out: &Path, history: &[EpochMetrics]) -> Result<(), TrainError> {
    let csv_path: PathBuf = out.join("metrics.csv");
    let mut csv = String::from("epoch,loss,triplet,recon,yaw,val_accuracy,val_triplet,seconds\n");
    for m in history {
        csv += &format!(
            "{},{:.6},{:.6},{:.6},{:.6},{:.4},{:.6},{:.1}\n",
            m.epoch, m.loss, m.triplet, m.recon, m.yaw, m.val_accuracy, m.val_triplet, m.seconds
        );
    }
    std::fs::write(&csv_path, csv).map_err(|e| io_err(&csv_path, e))?;
    let pts = |f: fn(&EpochMetrics) -> f64| history.iter().map(|m| (m.epoch as f64, f(m))).collect::<Vec<_>>();
    let svg = line_chart_svg(
        "findernet training",
        "epoch",
        "loss",
        &[
            ("total", pts(|m| m.loss)),
            ("triplet", pts(|m| m.triplet)),
            ("val triplet", pts(|m| m.val_triplet)),
            ("recon", pts(|m| m.recon)),
            ("yaw", pts(|m| m.yaw)),
        ],
    );
    let svg_path = out.join("loss.svg");
    std::fs::write(&svg_path, svg).map_err(|e| io_err(&svg_path, e))
}
