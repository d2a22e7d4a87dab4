//! `findernet train-place`: the whole model with its retrieval key, trained for place
//! recognition on the DEMs of simulated training sequences and validated on the revisits of
//! the development world.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use findernet::eval::sequence::load_model_dems;
use findernet::model::place_data::SequenceFrames;
use findernet::model::train_place::{PlaceTrainConfig, train_place};
use findernet::model::{Ablation, ModelConfig, weights};

use crate::bev_cmd::PlaceTrainingArgs;

/// Train the model (encoder, decoder, DYT, distance head and retrieval key) on simulated
/// sequences, keeping the checkpoint with the best recall@1 on the development world.
#[derive(clap::Args)]
pub struct TrainPlaceArgs {
    /// Training sequences (KITTI layout with poses.txt; the LUF-like worlds 1-3).
    #[arg(long, num_args = 1.., required = true)]
    pub seq: Vec<PathBuf>,
    /// The development sequence whose revisit queries choose the checkpoint (world 5).
    #[arg(long)]
    pub val: PathBuf,
    /// Output folder (model.bpk, model.json, place_metrics.csv).
    #[arg(short, long)]
    pub output: PathBuf,
    #[command(flatten)]
    pub training: PlaceTrainingArgs,
    /// Positives lie within this planar distance (metres): the loop label's radius.
    #[arg(long, default_value_t = 4.0)]
    pub positive_radius: f64,
    /// Negatives lie beyond this planar distance (metres).
    #[arg(long, default_value_t = PlaceTrainConfig::default().negative_radius)]
    pub negative_radius: f64,
    /// Validation queries: frames with an earlier frame at least this many frames back
    /// within the positive radius (the loop label's 50 frames).
    #[arg(long, default_value_t = 50)]
    pub val_gap: usize,
    /// Every N-th frame of the development world is tried as a validation query.
    #[arg(long, default_value_t = 2)]
    pub val_step: usize,
    /// Decoder channels at the DEM's resolution.
    #[arg(long, default_value_t = 8)]
    pub decoder_channels: usize,
    /// Train an ablation: the model without this part of the method, in training
    /// and at inference (`findernet eval --ablation-model` scores it beside the whole model).
    #[arg(long, value_enum)]
    pub ablate: Option<Ablation>,
}

/// Run `findernet train-place`.
pub fn run(args: &TrainPlaceArgs) -> Result<()> {
    args.training.check()?;
    if args.negative_radius <= args.positive_radius {
        bail!("--negative-radius must be larger than --positive-radius");
    }
    let model_cfg = ModelConfig {
        latent_channels: args.training.latent_channels,
        decoder_channels: Some(args.decoder_channels),
        key: Some(args.training.key()),
        ablation: args.ablate,
        ..ModelConfig::default()
    };
    let mut loaded = Vec::new();
    for dir in args.seq.iter().chain([&args.val]) {
        let (seq, dems) = load_model_dems(dir, &model_cfg)?;
        let poses = seq.poses.clone().with_context(|| format!("{}: training needs poses.txt", dir.display()))?;
        loaded.push((dems, poses));
    }
    let refs: Vec<_> = loaded.iter().map(|(d, p)| (d, p.as_slice())).collect();
    let frames = SequenceFrames::collect(&refs);
    let dev = args.seq.len();
    let train: Vec<usize> = frames.ranges[..dev].iter().flat_map(|r| r.clone()).collect();
    let val = frames.revisit_validation(dev, args.val_gap, args.positive_radius, args.val_step);
    let cfg = args.training.apply(PlaceTrainConfig {
        positive_radius: args.positive_radius,
        negative_radius: args.negative_radius,
        ..PlaceTrainConfig::default()
    });
    eprintln!(
        "training on {} frames of {} sequences ({} without a ground plane left out); validation: {} revisit \
         queries of {}",
        train.len(),
        dev,
        frames.without_ground[..dev].iter().sum::<usize>(),
        val.queries.len(),
        args.val.display()
    );
    std::fs::create_dir_all(&args.output).with_context(|| format!("creating {}", args.output.display()))?;
    let bar = findernet::progress::bar(cfg.steps as u64, "training", "steps");
    let started = std::time::Instant::now();
    let (_, history) =
        train_place(model_cfg, &frames.frames, &train, &val, &cfg, &args.output, &mut |step, _, loss| {
            bar.set_position(step as u64);
            bar.set_message(format!("training (loss {loss:.3})"));
        })?;
    bar.finish_and_clear();
    let best = history.iter().max_by(|a, b| a.val_recall_1.total_cmp(&b.val_recall_1)).context("no validation ran")?;
    let cfg_path = args.output.join("train_place.json");
    std::fs::write(&cfg_path, serde_json::to_string_pretty(&cfg)?).with_context(|| cfg_path.display().to_string())?;
    eprintln!(
        "kept the model of step {} (validation recall@1 {:.3}, @10 {:.3}); {:.1} min; {}",
        best.step,
        best.val_recall_1,
        best.val_recall_10,
        started.elapsed().as_secs_f64() / 60.0,
        args.output.display()
    );
    weights::load(&args.output, &burn::prelude::Device::flex()).context("reading back the kept model")?;
    Ok(())
}
