//! `findernet train`: DEM caches, triplet mining and the training loop.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use rand::SeedableRng;

use findernet::eval::sequence::load_dems;
use findernet::model::ModelConfig;
use findernet::model::train::{TrainConfig, TrainData, train};
use findernet::model::train_decoder::{DecoderTrainConfig, train_decoder};
use findernet::model::triplets::{Triplet, TripletConfig, mine};
use findernet::progress::bar;

/// `findernet train`.
pub fn run_train(seqs: &[PathBuf], out: &Path, model_cfg: ModelConfig, cfg: TrainConfig, resume: bool) -> Result<()> {
    if seqs.is_empty() {
        bail!("give at least one training sequence with --seq");
    }
    let mut sets = Vec::new();
    let (mut train_t, mut val_t) = (Vec::new(), Vec::new());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
    for (k, dir) in seqs.iter().enumerate() {
        let (seq, set) = load_dems(dir, model_cfg.dem)?;
        let poses = seq.poses.as_ref().with_context(|| format!("{}: training needs poses.txt", dir.display()))?;
        let usable: Vec<bool> = set.ground.iter().map(Option::is_some).collect();
        // The last tenth of every sequence validates; triplets never mix the two parts.
        let split = seq.len() * 9 / 10;
        let all = mine(k, poses, &usable, &TripletConfig::default(), &mut rng);
        let inside =
            |t: &Triplet, lo: usize, hi: usize| [t.anchor, t.positive, t.negative].iter().all(|&f| f >= lo && f < hi);
        let before = train_t.len();
        train_t.extend(all.iter().filter(|t| inside(t, 0, split)).copied());
        val_t.extend(all.iter().filter(|t| inside(t, split, seq.len())).copied());
        tracing::info!(sequence = %dir.display(), train = train_t.len() - before, "triplets mined");
        sets.push(set);
    }
    if val_t.is_empty() {
        val_t = train_t.iter().step_by(10).copied().collect();
        tracing::warn!("no triplet inside the validation tails; validating on every tenth training triplet");
    }
    let steps = cfg.triplets_per_epoch.min(train_t.len()).max(1).div_ceil(cfg.batch) as u64;
    let bar = bar(steps * cfg.epochs as u64, "epoch", "steps");
    let mut smoothed = f64::NAN;
    let data = TrainData { sets: &sets, train: &train_t, val: &val_t };
    let (_, history) = train(model_cfg, &data, &cfg, out, resume, &mut |epoch, step, _, loss| {
        smoothed = if smoothed.is_nan() { loss } else { 0.95 * smoothed + 0.05 * loss };
        bar.set_message(format!("{epoch}/{} loss {smoothed:.4}", cfg.epochs));
        bar.set_position((epoch as u64 - 1) * steps + step as u64);
    })?;
    bar.finish();
    println!(
        "{:>5} {:>9} {:>9} {:>9} {:>9} {:>8} {:>8}",
        "epoch", "loss", "triplet", "recon", "yaw", "val_acc", "seconds"
    );
    for m in &history {
        println!(
            "{:>5} {:>9.4} {:>9.4} {:>9.5} {:>9.4} {:>8.3} {:>8.0}",
            m.epoch, m.loss, m.triplet, m.recon, m.yaw, m.val_accuracy, m.seconds
        );
    }
    println!("model written to {} ({} training and {} validation triplets)", out.display(), train_t.len(), val_t.len());
    Ok(())
}

/// `findernet train-decoder`.
pub fn run_train_decoder(
    seqs: &[PathBuf],
    model: Option<&Path>,
    out: &Path,
    decoder_channels: Option<usize>,
    cfg: &DecoderTrainConfig,
) -> Result<()> {
    let device = burn::prelude::Device::flex().autodiff();
    let (mut model, fresh) = findernet::model::weights::load_for_decoder_training(model, &device)?;
    if fresh {
        println!("the starting weights have an earlier decoder: it starts from scratch");
    }
    if let Some(d) = decoder_channels.filter(|&d| d != model.config.decoder_width()) {
        println!("decoder with {d} channels at full resolution: it starts from scratch");
        model.config.decoder_channels = Some(d);
        let c = &model.config;
        model.decoder = findernet::model::encoder::Decoder::new(c.hidden_channels, d, c.latent_channels, &device);
    }
    let mut sets = Vec::new();
    for dir in seqs {
        sets.push(load_dems(dir, model.config.dem)?.1);
    }
    let frames: usize = sets.iter().map(|s| s.len().div_ceil(cfg.frame_step.max(1))).sum();
    let steps = (frames * 9 / 10).div_ceil(cfg.batch).max(1) as u64;
    let bar = bar(steps * cfg.epochs as u64, "decoder epoch", "steps");
    let mut smoothed = f64::NAN;
    let (_, history) = train_decoder(model, &sets, cfg, out, &mut |epoch, step, steps, loss| {
        smoothed = if smoothed.is_nan() { loss } else { 0.95 * smoothed + 0.05 * loss };
        bar.set_message(format!("{epoch}/{} loss {smoothed:.4}", cfg.epochs));
        bar.set_position((epoch as u64 - 1) * steps as u64 + step as u64);
    })?;
    bar.finish();
    println!("{:>5} {:>9} {:>11} {:>15} {:>8}", "epoch", "loss", "val_rmse_m", "val_rmse_occ_m", "seconds");
    for m in &history {
        println!(
            "{:>5} {:>9.5} {:>11.4} {:>15.4} {:>8.0}",
            m.epoch, m.loss, m.val_rmse_m, m.val_rmse_occupied_m, m.seconds
        );
    }
    println!("model written to {}", out.display());
    Ok(())
}
