//! Training the decoder alone, with the encoder frozen, on the latents the broker really
//! receives (encoded, 8-bit quantised, dequantised). Loop closure reads DEMs decoded from
//! keyframes, so the decoder must reconstruct structure (walls, trees, cars), not only the
//! mean height; the loss is an MSE that weighs occupied cells more than bare ground.
//!
//! The encoder, the DYT and the distance head are untouched, so loop detection results do
//! not change. Output: `model.bpk` + `model.json`, `decoder_metrics.csv`.

use std::path::Path;
use std::time::Instant;

use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::train::TrainError;
use super::weights;
use super::{FinderNet, latent_tensor, latents_to_vecs};
use crate::codec::QuantisedLatent;
use crate::demcache::DemSet;

/// Decoder training settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DecoderTrainConfig {
    /// Passes over the training frames.
    pub epochs: usize,
    /// Frames per step.
    pub batch: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Extra weight of cells higher than 0.2 m in the loss (0 = plain MSE).
    pub occupied_weight: f32,
    /// Use every n-th frame of each sequence (1 = all).
    pub frame_step: usize,
    /// Seed of the shuffling.
    pub seed: u64,
}

impl Default for DecoderTrainConfig {
    fn default() -> Self {
        Self { epochs: 15, batch: 16, lr: 2e-3, occupied_weight: 4.0, frame_step: 1, seed: 11 }
    }
}

/// Results of one epoch.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DecoderEpoch {
    /// Epoch (1-based).
    pub epoch: usize,
    /// Mean weighted training loss.
    pub loss: f64,
    /// Validation RMS height error over all cells (metres).
    pub val_rmse_m: f64,
    /// Validation RMS height error over occupied cells (metres).
    pub val_rmse_occupied_m: f64,
    /// Wall time (seconds).
    pub seconds: f64,
}

/// One training or validation frame: its sequence and index.
type Frame = (usize, usize);

/// Latents as the broker sees them: quantised to 8 bits per channel and back.
fn wire_latents(model: &FinderNet, sets: &[DemSet], frames: &[Frame], device: &Device) -> Vec<Vec<f32>> {
    let c = &model.config;
    let shape = [c.latent_channels as u16, c.latent_side() as u16, c.latent_side() as u16];
    let mut out = Vec::with_capacity(frames.len());
    for chunk in frames.chunks(32) {
        let dems: Vec<&[f32]> = chunk.iter().map(|&(s, i)| sets[s].dem(i)).collect();
        let z = latents_to_vecs(model.encode(model.dem_tensor(&dems, device)));
        out.extend(z.iter().map(|l| QuantisedLatent::quantise(l, shape).dequantise()));
    }
    out
}

struct Batch {
    loss: Tensor<1>,
    sq_all: f64,
    sq_occupied: f64,
    occupied: f64,
    cells: f64,
}

fn batch(
    model: &FinderNet,
    sets: &[DemSet],
    frames: &[Frame],
    latents: &[&[f32]],
    cfg: &DecoderTrainConfig,
    device: &Device,
) -> Batch {
    let dems: Vec<&[f32]> = frames.iter().map(|&(s, i)| sets[s].dem(i)).collect();
    let target = model.dem_tensor(&dems, device);
    let pred = model.decode(latent_tensor(&model.config, latents, device));
    let scale = model.config.height_scale;
    let occupied = target.clone().greater_elem(0.2 / scale).float();
    let sq = (pred - target).square();
    let weight = occupied.clone().mul_scalar(cfg.occupied_weight).add_scalar(1.0);
    let loss = (sq.clone() * weight).mean();
    let cells = sq.dims().iter().product::<usize>() as f64;
    let s2 = (scale * scale) as f64;
    Batch {
        loss,
        sq_all: sq.clone().sum().into_scalar::<f32>() as f64 * s2,
        sq_occupied: (sq * occupied.clone()).sum().into_scalar::<f32>() as f64 * s2,
        occupied: occupied.sum().into_scalar::<f32>() as f64,
        cells,
    }
}

/// Train `model`'s decoder on the usable frames of `sets`; the last tenth of every sequence
/// validates. `on_step(epoch, step, steps, loss)` reports progress. The trained model is
/// saved in `out`.
pub fn train_decoder(
    model: FinderNet,
    sets: &[DemSet],
    cfg: &DecoderTrainConfig,
    out: &Path,
    on_step: &mut dyn FnMut(usize, usize, usize, f64),
) -> Result<(FinderNet, Vec<DecoderEpoch>), TrainError> {
    let device = Device::flex().autodiff();
    device.seed(cfg.seed);
    let (mut train, mut val) = (Vec::new(), Vec::new());
    for (s, set) in sets.iter().enumerate() {
        let split = set.len() * 9 / 10;
        for i in (0..set.len()).step_by(cfg.frame_step.max(1)).filter(|&i| set.ground[i].is_some()) {
            if i < split { train.push((s, i)) } else { val.push((s, i)) }
        }
    }
    if train.is_empty() || val.is_empty() {
        return Err(TrainError::NoFrames);
    }
    let plain = Device::flex();
    let frozen = model.valid();
    let train_latents = wire_latents(&frozen, sets, &train, &plain);
    let val_latents = wire_latents(&frozen, sets, &val, &plain);
    let mut model = model;
    let mut optim: ModuleOptimizer = AdamConfig::new().init();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut order: Vec<usize> = (0..train.len()).collect();
    let mut history = Vec::new();
    for epoch in 1..=cfg.epochs {
        let started = Instant::now();
        order.shuffle(&mut rng);
        let steps = order.len().div_ceil(cfg.batch);
        let mut m = DecoderEpoch { epoch, ..Default::default() };
        for (step, idx) in order.chunks(cfg.batch).enumerate() {
            let frames: Vec<Frame> = idx.iter().map(|&k| train[k]).collect();
            let lats: Vec<&[f32]> = idx.iter().map(|&k| train_latents[k].as_slice()).collect();
            let b = batch(&model, sets, &frames, &lats, cfg, &device);
            let loss = b.loss.clone().into_scalar::<f32>() as f64;
            m.loss += loss / steps as f64;
            // Only the decoder gets gradients: the latents are plain data.
            let grads = GradientsParams::from_grads(b.loss.backward(), &model);
            model = optim.step(cfg.lr, model, grads);
            on_step(epoch, step + 1, steps, loss);
        }
        let valid = model.valid();
        let (mut all, mut occ, mut n_occ, mut n) = (0.0, 0.0, 0.0, 0.0);
        for (k, frames) in val.chunks(cfg.batch).enumerate() {
            let lats: Vec<&[f32]> = (0..frames.len()).map(|j| val_latents[k * cfg.batch + j].as_slice()).collect();
            let b = batch(&valid, sets, frames, &lats, cfg, &plain);
            (all, occ, n_occ, n) = (all + b.sq_all, occ + b.sq_occupied, n_occ + b.occupied, n + b.cells);
        }
        m.val_rmse_m = (all / n.max(1.0)).sqrt();
        m.val_rmse_occupied_m = (occ / n_occ.max(1.0)).sqrt();
        m.seconds = started.elapsed().as_secs_f64();
        tracing::info!(?m, "decoder epoch done");
        history.push(m);
        write_metrics(out, &history)?;
    }
    let model = model.valid();
    weights::save(&model, out)?;
    Ok((model, history))
}

fn write_metrics(out: &Path, history: &[DecoderEpoch]) -> Result<(), TrainError> {
    std::fs::create_dir_all(out)
        .map_err(|e| TrainError::Io { path: out.display().to_string(), message: e.to_string() })?;
    let path = out.join("decoder_metrics.csv");
    let mut csv = String::from("epoch,loss,val_rmse_m,val_rmse_occupied_m,seconds\n");
    for m in history {
        csv +=
            &format!("{},{:.6},{:.4},{:.4},{:.1}\n", m.epoch, m.loss, m.val_rmse_m, m.val_rmse_occupied_m, m.seconds);
    }
    std::fs::write(&path, csv).map_err(|e| TrainError::Io { path: path.display().to_string(), message: e.to_string() })
}
