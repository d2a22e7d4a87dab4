//! The arguments of the larger `findernet` commands, and how each command is run from them.

use std::path::PathBuf;

use anyhow::{Context, Result};
use findernet::eval::place::{Calibration, PlaceEvalConfig};
use findernet::eval::sequence::closure_register_config;
use findernet::keynet::net::KeyNetConfig;
use findernet::keynet::train::KeyTrainConfig;
use findernet::model::ModelConfig;
use findernet::model::train::TrainConfig;
use findernet::model::train_decoder::DecoderTrainConfig;
use findernet::register::RegisterConfig;

use crate::{KeypointArgs, bev_cmd, keynet_cmd, model_cmds, register_cmd};

/// Train the model on LUF-like training sequences (1-3; never the test sequence).
#[derive(clap::Args)]
pub struct TrainArgs {
    /// Training sequence folders (KITTI layout with poses.txt).
    #[arg(long = "seq", required = true, num_args = 1..)]
    seqs: Vec<PathBuf>,
    /// Output folder (model.bpk, model.json, metrics.csv, loss.svg, checkpoint/).
    #[arg(short, long)]
    output: PathBuf,
    /// Passes over the triplets.
    #[arg(long, default_value_t = TrainConfig::default().epochs)]
    epochs: usize,
    /// Triplets per step.
    #[arg(long, default_value_t = TrainConfig::default().batch)]
    batch: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = TrainConfig::default().lr)]
    lr: f64,
    /// Triplet margin.
    #[arg(long, default_value_t = TrainConfig::default().margin)]
    margin: f32,
    /// Weight of the reconstruction MSE.
    #[arg(long, default_value_t = TrainConfig::default().recon_weight)]
    recon_weight: f32,
    /// Weight of the yaw term on positives (0 = the paper's loss only).
    #[arg(long, default_value_t = TrainConfig::default().yaw_weight)]
    yaw_weight: f32,
    /// Triplets sampled per epoch (0 = all).
    #[arg(long, default_value_t = TrainConfig::default().triplets_per_epoch)]
    triplets_per_epoch: usize,
    /// Seed of initialisation, mining and shuffling.
    #[arg(long, default_value_t = TrainConfig::default().seed)]
    seed: u64,
    /// DEM cells per side (the latent is cells/4).
    #[arg(long, default_value_t = findernet::dem::DemConfig::default().cells)]
    cells: usize,
    /// DEM metres per cell.
    #[arg(long, default_value_t = findernet::dem::DemConfig::default().resolution)]
    resolution: f32,
    /// Latent channels.
    #[arg(long, default_value_t = ModelConfig::default().latent_channels)]
    latent_channels: usize,
    /// Continue from the checkpoint in the output folder.
    #[arg(long)]
    resume: bool,
}

/// The yaw search of a registration from keyframes, defaulting to the one chosen for the
/// closure on the development world 5 (`closure_register_config`).
#[derive(clap::Args)]
pub struct YawSearchArgs {
    /// Yaw hypotheses from the DYT each registration tries (its estimate, then the other
    /// peaks of its shift probabilities).
    #[arg(long, default_value_t = closure_register_config().yaw_hypotheses)]
    yaw_hypotheses: usize,
    /// Also try the DYT yaw turned by +-k times `--yaw-fan-deg`, k = 1..=this.
    #[arg(long, default_value_t = closure_register_config().yaw_fan_steps)]
    yaw_fan_steps: usize,
    /// Spacing of those extra yaws (degrees).
    #[arg(long, default_value_t = closure_register_config().yaw_fan_deg)]
    yaw_fan_deg: f32,
    /// Also try the yaws of this many peaks of the decoded DEMs' spectral correlation, each
    /// with its half-turn twin (independent of the scans' offset; 0: none).
    #[arg(long, default_value_t = closure_register_config().spectral_peaks)]
    yaw_spectral_peaks: usize,
    /// One registration setting over the flags' (repeatable): a field of the broker's
    /// `[places.register]` table by its dotted path, the value as JSON, e.g.
    /// `--register-set correlation.max_shift_m=0` (no dense translation search, which is on
    /// here from a score of 0.2) or `--register-set se2.inlier_cells=3`.
    #[arg(long, value_name = "FIELD=VALUE")]
    register_set: Vec<String>,
}

impl YawSearchArgs {
    /// The closure's registration settings with this yaw search, refused by name when it
    /// cannot run.
    fn register_config(&self) -> Result<RegisterConfig> {
        let register = RegisterConfig {
            yaw_hypotheses: self.yaw_hypotheses,
            yaw_fan_steps: self.yaw_fan_steps,
            yaw_fan_deg: self.yaw_fan_deg,
            spectral_peaks: self.yaw_spectral_peaks,
            ..closure_register_config()
        };
        let register = bev_cmd::with_register_sets(register, &self.register_set)?;
        register.check_yaw_search().context("--yaw-hypotheses, --yaw-fan-steps, --yaw-fan-deg")?;
        Ok(register)
    }
}

/// Loop detection on a sequence never trained on: AP-FP, AP-FN, AP-Pairs and the
/// official ground-truth-gated AP, DYT yaw error, against Scan Context, MapClosures, the
/// inference-time ablations and retrained ones.
#[derive(clap::Args)]
pub struct EvalArgs {
    /// Sequence folder (KITTI layout with poses.txt for labelling).
    #[arg(long)]
    seq: PathBuf,
    /// Model folder (model.bpk + model.json); the shipped model by default.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Write PR curves (SVG) and report.json here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Candidates from the retrieval pre-filter, re-ranked by the learned distance (Scan
    /// Context's ring-key candidates too).
    #[arg(long, default_value_t = PlaceEvalConfig::default().k)]
    k: usize,
    /// AP-Pairs scores all pairs of every N-th query.
    #[arg(long, default_value_t = PlaceEvalConfig::default().pairs_query_step)]
    pairs_query_step: usize,
    /// How the model's distances of different queries are made comparable: none, or each
    /// divided by the median distance of the query's pre-filter candidates.
    #[arg(long, value_enum, default_value_t = PlaceEvalConfig::default().calibration)]
    calibration: Calibration,
    /// Skip loop detection (AP, Scan Context, ablations).
    #[arg(long)]
    no_place: bool,
    /// Skip loop closure (TE/RE of the true loops, the ICP baselines).
    #[arg(long)]
    no_closure: bool,
    /// Register every n-th true loop only.
    #[arg(long, default_value_t = 1)]
    closure_step: usize,
    #[command(flatten)]
    yaw_search: YawSearchArgs,
    /// Bits per latent code on the wire (1-8; fewer bits, smaller keyframes).
    #[arg(long, default_value_t = findernet::pipeline::DEFAULT_BITS, value_parser = clap::value_parser!(u8).range(1..=8))]
    bits: u8,
    /// Only our method: skip Scan Context, the ablations and the registration baselines.
    #[arg(long)]
    only_ours: bool,
    /// Keypoint network for loop closure; the shipped network by default.
    #[arg(long)]
    keynet: Option<PathBuf>,
    /// MapClosures' run on this sequence (the JSON of `scripts/peers/map_closures.sh`),
    /// scored as a peer with the same protocol and labels (`baselines.map_closures`).
    #[arg(long, value_name = "FILE")]
    map_closures: Option<PathBuf>,
    /// A retrained ablation (`findernet train-place --ablate`), scored beside the model on
    /// the same frames (`baselines.retrained_no_canonicalisation`, `retrained_no_dyt`);
    /// repeat for both.
    #[arg(long, value_name = "DIR", conflicts_with = "only_ours")]
    ablation_model: Vec<PathBuf>,
    /// Print the report as JSON (the model's ap_fp, ap_fn, recall_at_1, ap_pairs,
    /// yaw_err_median_deg, ms_per_query, te_median_m, re_median_deg, success_rate, ... at the
    /// top level; every peer and ablation under baselines.<name>).
    #[arg(long)]
    json: bool,
}

/// Train only the decoder (encoder, DYT and head frozen) on quantised latents of training
/// sequences, so DEMs decoded from keyframes are good enough for loop closure.
#[derive(clap::Args)]
pub struct TrainDecoderArgs {
    /// Training sequence folders (KITTI layout; never the test sequence).
    #[arg(long = "seq", required = true, num_args = 1..)]
    seqs: Vec<PathBuf>,
    /// Starting model folder; the shipped model by default.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Decoder channels at the DEM's resolution (a new width starts the decoder afresh).
    #[arg(long)]
    decoder_channels: Option<usize>,
    /// Output folder (model.bpk, model.json, decoder_metrics.csv).
    #[arg(short, long)]
    output: PathBuf,
    /// Passes over the training frames.
    #[arg(long, default_value_t = DecoderTrainConfig::default().epochs)]
    epochs: usize,
    /// Frames per step.
    #[arg(long, default_value_t = DecoderTrainConfig::default().batch)]
    batch: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = DecoderTrainConfig::default().lr)]
    lr: f64,
    /// Extra loss weight of cells higher than 0.2 m.
    #[arg(long, default_value_t = DecoderTrainConfig::default().occupied_weight)]
    occupied_weight: f32,
    /// Use every n-th frame.
    #[arg(long, default_value_t = DecoderTrainConfig::default().frame_step)]
    frame_step: usize,
    /// Seed of the shuffling.
    #[arg(long, default_value_t = DecoderTrainConfig::default().seed)]
    seed: u64,
}

/// Train the keypoint network self-supervised on DEMs decoded from keyframes of training
/// sequences (random planar warps of each DEM as the supervision), then compare its
/// matches with the classical keypoints' on held-out warped pairs.
#[derive(clap::Args)]
pub struct TrainKeypointsArgs {
    /// Training sequence folders (KITTI layout; never the test sequence).
    #[arg(long = "seq", num_args = 1.., required_unless_present = "images")]
    seqs: Vec<PathBuf>,
    /// Train on BEV density images instead (`--images DIR --poses FILE`; the model must
    /// be a BEV model); frames of `--bev-frames` only.
    #[command(flatten)]
    bev: Option<bev_cmd::BevInput>,
    /// With BEV images: the frames used (training and the held-out last tenth).
    #[arg(long, default_value = "0..3000", value_parser = bev_cmd::parse_range)]
    bev_frames: std::ops::Range<usize>,
    /// Model whose decoder makes the DEMs; the shipped model (with `--images`, the
    /// shipped BEV model) by default.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Output folder (keynet.json, keynet.bpk, keynet_metrics.csv).
    #[arg(short, long)]
    output: PathBuf,
    /// Bits per latent code of the keyframes the DEMs are decoded from.
    #[arg(long, default_value_t = findernet::pipeline::DEFAULT_BITS, value_parser = clap::value_parser!(u8).range(1..=8))]
    bits: u8,
    /// Use every n-th frame.
    #[arg(long, default_value_t = 2)]
    frame_step: usize,
    /// Optimiser steps.
    #[arg(long, default_value_t = KeyTrainConfig::default().steps)]
    steps: usize,
    /// Pairs per step.
    #[arg(long, default_value_t = KeyTrainConfig::default().batch)]
    batch: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = KeyTrainConfig::default().lr)]
    lr: f64,
    /// Largest residual yaw between the DEMs of a training pair (degrees).
    #[arg(long, default_value_t = KeyTrainConfig::default().max_yaw_deg)]
    max_yaw_deg: f32,
    /// Descriptor length.
    #[arg(long, default_value_t = KeyNetConfig::default().descriptor_dim)]
    descriptor_dim: usize,
    /// Channels of the trunk at full, half and quarter resolution.
    #[arg(long, num_args = 3, value_names = ["FULL", "HALF", "QUARTER"], default_values_t = KeyNetConfig::default().channels)]
    channels: Vec<usize>,
    /// Benchmark every this many steps.
    #[arg(long, default_value_t = KeyTrainConfig::default().eval_every)]
    eval_every: usize,
    /// Seed of everything random.
    #[arg(long, default_value_t = KeyTrainConfig::default().seed)]
    seed: u64,
}

/// The 6-DOF transform between two scans from their keyframes alone (decoded DEMs,
/// DYT yaw, keypoints, RANSAC, lift to SE(3)), as the broker computes it.
#[derive(clap::Args)]
pub struct RegisterFlags {
    /// Reference scan A (the result maps B's points into A's frame).
    scan_a: PathBuf,
    /// Scan B.
    scan_b: PathBuf,
    /// Force the format of both scans (kitti, nclt, pcd, ply).
    #[arg(long)]
    format: Option<findernet::cloud::CloudFormat>,
    /// Model folder; the shipped model by default.
    #[arg(long)]
    model: Option<PathBuf>,
    /// A known transform mapping B into A (12 or 16 numbers, row-major) to report TE/RE.
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Write each scan's DEM and the DEM decoded from its keyframe as PNG here.
    #[arg(long)]
    dump: Option<PathBuf>,
    /// Also refine with point-to-plane ICP on the raw clouds, started from the result
    /// (reported separately under `refined`; the swarm has no raw clouds).
    #[arg(long)]
    refine: bool,
    /// Register this many times and report median stage timings (a quick benchmark).
    #[arg(long, default_value_t = 1)]
    repeat: usize,
    /// Bits per latent code in the keyframes (1-8).
    #[arg(long, default_value_t = findernet::pipeline::DEFAULT_BITS, value_parser = clap::value_parser!(u8).range(1..=8))]
    bits: u8,
    #[command(flatten)]
    keypoints: KeypointArgs,
    #[command(flatten)]
    yaw_search: YawSearchArgs,
    /// Print JSON (keys transform, yaw_deg, inliers, distance, timings_ms, ...).
    #[arg(long)]
    json: bool,
}

/// `findernet train`.
pub fn train(args: TrainArgs) -> Result<()> {
    let TrainArgs {
        seqs,
        output,
        epochs,
        batch,
        lr,
        margin,
        recon_weight,
        yaw_weight,
        triplets_per_epoch,
        seed,
        cells,
        resolution,
        latent_channels,
        resume,
    } = args;
    if cells == 0 || !cells.is_multiple_of(4) || batch == 0 || epochs == 0 {
        anyhow::bail!("--cells must be a positive multiple of 4, --batch and --epochs positive");
    }
    let dem = findernet::dem::DemConfig { cells, resolution, ..Default::default() };
    let model_cfg = ModelConfig { dem, latent_channels, ..ModelConfig::default() };
    let cfg = TrainConfig { epochs, batch, lr, margin, recon_weight, yaw_weight, seed, triplets_per_epoch };
    model_cmds::run_train(&seqs, &output, model_cfg, cfg, resume)
}

/// `findernet eval`.
pub fn eval(args: EvalArgs) -> Result<()> {
    let EvalArgs {
        seq,
        model,
        out,
        k,
        pairs_query_step,
        calibration,
        no_place,
        no_closure,
        closure_step,
        yaw_search,
        bits,
        only_ours,
        keynet,
        map_closures,
        ablation_model,
        json,
    } = args;
    if k == 0 {
        anyhow::bail!("--k must be at least 1 (the pre-filter's candidates)");
    }
    let register = yaw_search.register_config()?;
    let device = burn::prelude::Device::flex();
    let model = findernet::model::weights::load_or_embedded(model.as_deref(), &device)?;
    let keynet = findernet::keynet::load_or_embedded(keynet.as_deref(), &device)?;
    let place = PlaceEvalConfig { k, pairs_query_step, calibration, ..Default::default() };
    let config = findernet::eval::sequence::SequenceEvalConfig {
        place,
        run_place: !no_place,
        run_closure: !no_closure,
        closure_step,
        register,
        bits,
        only_ours,
        map_closures,
        ablation_models: ablation_model,
    };
    let eval = findernet::eval::sequence::run(&seq, &model, &keynet, &config)?;
    if let Some(out) = &out {
        eval.write(out)?;
    }
    if json {
        println!("{}", serde_json::to_string(&eval.report)?);
    } else {
        println!("{}", eval.text());
    }
    Ok(())
}

/// `findernet train-decoder`.
pub fn train_decoder(args: TrainDecoderArgs) -> Result<()> {
    let TrainDecoderArgs {
        seqs,
        model,
        decoder_channels,
        output,
        epochs,
        batch,
        lr,
        occupied_weight,
        frame_step,
        seed,
    } = args;
    let cfg = DecoderTrainConfig { epochs, batch, lr, occupied_weight, frame_step, seed };
    model_cmds::run_train_decoder(&seqs, model.as_deref(), &output, decoder_channels, &cfg)
}

/// `findernet train-keypoints`.
pub fn train_keypoints(args: TrainKeypointsArgs) -> Result<()> {
    let TrainKeypointsArgs {
        seqs,
        bev,
        bev_frames,
        model,
        output,
        bits,
        frame_step,
        steps,
        batch,
        lr,
        max_yaw_deg,
        descriptor_dim,
        channels,
        eval_every,
        seed,
    } = args;
    let device = burn::prelude::Device::flex();
    let model = match (&model, &bev) {
        (None, Some(_)) => findernet::model::weights::embedded_bev(&device)?,
        _ => findernet::model::weights::load_or_embedded(model.as_deref(), &device)?,
    };
    let cfg = KeyTrainConfig { steps, batch, lr, max_yaw_deg, eval_every, seed, ..KeyTrainConfig::default() };
    let channels: [usize; 3] =
        channels.try_into().map_err(|c| anyhow::anyhow!("--channels takes 3 values, got {c:?}"))?;
    let net = KeyNetConfig { descriptor_dim, channels, ..KeyNetConfig::default() };
    let args = keynet_cmd::KeynetArgs { seqs, bev: bev.map(|b| (b, bev_frames)), output, bits, frame_step, net };
    keynet_cmd::run_train_keypoints(&model, &args, &cfg)
}

/// `findernet register`.
pub fn register(args: RegisterFlags) -> Result<()> {
    let RegisterFlags { scan_a, scan_b, format, model, truth, dump, refine, repeat, bits, keypoints, yaw_search, json } =
        args;
    let register = yaw_search.register_config()?;
    let model = findernet::model::weights::load_whole_or_embedded(model.as_deref(), &burn::prelude::Device::flex())?;
    let keynet = keypoints.load()?;
    let args = register_cmd::RegisterArgs { a: scan_a, b: scan_b, format, truth, dump, refine, repeat, bits, json };
    register_cmd::run_register(&model, keynet.as_ref(), &args, &register)
}
