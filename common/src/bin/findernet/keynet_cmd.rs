//! `findernet train-keypoints`: decoded DEMs of training sequences, self-supervised
//! training of the keypoint network, and the matching benchmark against classical keypoints.

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use burn::prelude::Device;

use findernet::codec::QuantisedLatent;
use findernet::keynet::features::LearnedConfig;
use findernet::keynet::net::KeyNetConfig;
use findernet::keynet::train::{KeyTrainConfig, benchmark_pairs, match_benchmark, train_keynet};
use findernet::model::{FinderNet, latents_to_vecs};
use findernet::register::decode_dems;
use findernet::register::grid::Grid;
use findernet::register::keypoints::KeypointConfig;

use findernet::eval::sequence::load_dems;

/// What `train-keypoints` needs besides the training settings.
pub struct KeynetArgs {
    /// Training sequence folders.
    pub seqs: Vec<PathBuf>,
    /// Or BEV images with the frames to use.
    pub bev: Option<(crate::bev_cmd::BevInput, std::ops::Range<usize>)>,
    /// Output folder.
    pub output: PathBuf,
    /// Bits per latent code of the keyframes the DEMs are decoded from.
    pub bits: u8,
    /// Use every n-th frame.
    pub frame_step: usize,
    /// Network shape.
    pub net: KeyNetConfig,
}

/// DEMs as the broker sees them: encoded, quantised to `bits`, decoded.
fn decoded(model: &FinderNet, dems: &[&[f32]], bits: u8, device: &Device) -> Vec<Grid> {
    let c = &model.config;
    let shape = [c.latent_channels as u16, c.latent_side() as u16, c.latent_side() as u16];
    let mut out = Vec::with_capacity(dems.len());
    for chunk in dems.chunks(32) {
        let z = latents_to_vecs(model.encode(model.dem_tensor(chunk, device)));
        let wire: Vec<Vec<f32>> =
            z.iter().map(|l| QuantisedLatent::quantise_bits(l, shape, bits).dequantise()).collect();
        out.extend(decode_dems(model, &wire.iter().map(Vec::as_slice).collect::<Vec<_>>()));
    }
    out
}

/// `findernet train-keypoints`.
pub fn run_train_keypoints(model: &FinderNet, args: &KeynetArgs, cfg: &KeyTrainConfig) -> Result<()> {
    let device = Device::flex();
    let (mut train, mut val) = (Vec::new(), Vec::new());
    if let Some((input, frames)) = &args.bev {
        let seq = input.open()?;
        let slots = crate::bev_cmd::read_frames(&seq, model.config.dem.cells)?;
        let end = frames.end.min(seq.len());
        // The last tenth of the frames is held out for the matching benchmark.
        let split = frames.start + (end - frames.start) * 9 / 10;
        let pick = |lo: usize, hi: usize| -> Vec<&[f32]> {
            (lo..hi).step_by(args.frame_step.max(1)).map(|i| slots.raster(i)).collect()
        };
        train.extend(decoded(model, &pick(frames.start, split), args.bits, &device));
        val.extend(decoded(model, &pick(split, end), args.bits, &device));
    } else if args.seqs.is_empty() {
        bail!("give at least one training sequence with --seq, or BEV images with --images and --poses");
    }
    for dir in &args.seqs {
        let (_, set) = load_dems(dir, model.config.dem)?;
        // The last tenth of every sequence is held out for the matching benchmark.
        let split = set.len() * 9 / 10;
        let pick = |lo: usize, hi: usize| -> Vec<&[f32]> {
            (lo..hi).step_by(args.frame_step.max(1)).filter(|&i| set.ground[i].is_some()).map(|i| set.dem(i)).collect()
        };
        train.extend(decoded(model, &pick(0, split), args.bits, &device));
        val.extend(decoded(model, &pick(split, set.len()), args.bits, &device));
        tracing::info!(sequence = %dir.display(), train = train.len(), val = val.len(), "DEMs decoded");
    }
    println!("{} training and {} held-out decoded DEMs ({} bits)", train.len(), val.len(), args.bits);
    let bar = findernet::progress::bar(cfg.steps as u64, "keypoints", "steps");
    let mut smoothed = f64::NAN;
    let kp = KeypointConfig::default();
    let (net, history) = train_keynet(&train, &val, args.net, cfg, &kp, &args.output, &mut |step, loss| {
        smoothed = if smoothed.is_nan() { loss } else { 0.95 * smoothed + 0.05 * loss };
        bar.set_message(format!("loss {smoothed:.3}"));
        bar.set_position(step as u64);
    })?;
    bar.finish();
    let columns = findernet::keynet::train::KeyTrainRecord::COLUMNS;
    println!("{}", columns.iter().map(|c| format!("{c:>13}")).collect::<String>());
    for r in &history {
        println!("{}", r.values().iter().map(|v| format!("{v:>13.3}")).collect::<String>());
    }
    let pairs = benchmark_pairs(&val, cfg.eval_pairs, cfg, cfg.seed + 1);
    let learned = LearnedConfig::default();
    for (name, stats) in [
        ("learned", match_benchmark(Some(&net), &pairs, &learned, &kp)),
        ("classical", match_benchmark(None, &pairs, &learned, &kp)),
    ] {
        println!(
            "{name:>9} on {} held-out pairs: {:.1} keypoints, {:.1} matches, {:.1} correct, precision {:.3}",
            stats.pairs, stats.keypoints, stats.matches, stats.correct, stats.precision
        );
    }
    print_written(&args.output);
    Ok(())
}

fn print_written(out: &Path) {
    println!("keypoint network written to {} (keynet.json, keynet.bpk, keynet_metrics.csv)", out.display());
}
