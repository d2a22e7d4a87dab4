//! `findernet`: the offline command-line tool (canonicalise, DEM, inspect, evaluate).

mod args;
mod bev_cmd;
mod encode_cmd;
mod keygen_cmd;
mod keynet_cmd;
mod model_cmds;
mod place_cmd;
mod register_cmd;
mod scan_cmds;

use std::path::PathBuf;

use anyhow::Result;
use clap::{Parser, Subcommand};

/// FinderNet LiDAR loop detection and closure: offline tools.
#[derive(Parser)]
#[command(version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Which keypoints registration uses (shared by `register` and `eval`).
#[derive(clap::Args, Clone)]
struct KeypointArgs {
    /// Keypoint network folder (keynet.json + keynet.bpk); the shipped network by default.
    #[arg(long)]
    keynet: Option<PathBuf>,
    /// Use the classical Harris + BRIEF keypoints instead of the learned ones.
    #[arg(long, conflicts_with = "keynet")]
    classical: bool,
}

impl KeypointArgs {
    /// The keypoint network to use, or None for the classical keypoints.
    fn load(&self) -> Result<Option<findernet::keynet::net::KeyNet>> {
        if self.classical {
            return Ok(None);
        }
        Ok(Some(findernet::keynet::load_or_embedded(self.keynet.as_deref(), &burn::prelude::Device::flex())?))
    }
}

/// Options shared by the commands that read one scan.
#[derive(clap::Args)]
struct ScanArg {
    /// Scan file: KITTI or NCLT .bin, .pcd (ascii, binary, binary_compressed), .ply (and for
    /// `inspect`, a ROS 2 bag, .mcap).
    scan: PathBuf,
    /// Force the format instead of guessing from the extension (kitti, nclt, pcd, ply).
    #[arg(long)]
    format: Option<findernet::cloud::CloudFormat>,
}

#[derive(Subcommand)]
enum Command {
    /// Make credentials for a swarm: one key file per agent and the broker's keyring.
    Keygen {
        /// Agent numbers, e.g. `1 2 3`, or a range `1-8`.
        #[arg(required = true, num_args = 1..)]
        agents: Vec<String>,
        /// Folder for the files (`agent-<N>.key` and `swarm.keys`, readable by the owner only).
        #[arg(short, long)]
        out: PathBuf,
        /// Add to an existing keyring in the folder instead of refusing to overwrite it.
        #[arg(long)]
        add: bool,
        /// Also make mutual-TLS certificates in OUT/tls: the swarm's CA (made once, then
        /// added to), the broker's certificate and one per agent (for zenoh's tls/ endpoints).
        #[arg(long)]
        tls: bool,
        /// With --tls: a name or IP address agents reach the broker at (repeat for several).
        #[arg(long = "tls-name", value_name = "HOST", default_values_t = ["localhost".to_string(), "127.0.0.1".to_string()])]
        tls_names: Vec<String>,
    },
    /// Find the ground plane and print the scan's roll, pitch and height above the ground.
    Canon {
        #[command(flatten)]
        scan: ScanArg,
        /// Print JSON (keys roll_deg, pitch_deg, ground_height_m, inliers, ...).
        #[arg(long)]
        json: bool,
    },
    /// Build the digital elevation map of a scan and save it as a grayscale PNG.
    Dem {
        #[command(flatten)]
        scan: ScanArg,
        /// Output PNG.
        #[arg(short, long)]
        output: PathBuf,
        /// Also save the heights as raw little-endian f32 (cells x cells, row-major).
        #[arg(long)]
        raw: Option<PathBuf>,
        /// Cells along each side.
        #[arg(long, default_value_t = findernet::dem::DemConfig::default().cells)]
        cells: usize,
        /// Metres per cell.
        #[arg(long, default_value_t = findernet::dem::DemConfig::default().resolution)]
        resolution: f32,
        /// Height in metres shown as white; 25.5 gives the official one grey level per
        /// decimetre, a smaller value brings out cars and walls.
        #[arg(long, default_value_t = 25.5)]
        png_scale: f32,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Print point counts, extent, ranges and dropped points of a scan; of a ROS 2 bag
    /// (.mcap), its topics with their types, message counts and rates, or with --frame one
    /// scan of its point-cloud topic.
    Inspect {
        #[command(flatten)]
        scan: ScanArg,
        /// Bag: the point-cloud topic of --frame (its only PointCloud2 topic by default).
        #[arg(long)]
        topic: Option<String>,
        /// Bag: inspect this scan (from 0) of the topic instead of listing the topics.
        #[arg(long)]
        frame: Option<usize>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Train the model on LUF-like training sequences (1-3; never the test sequence).
    Train(args::TrainArgs),
    /// Train only the decoder (encoder, DYT and head frozen) on quantised latents of training
    /// sequences, so DEMs decoded from keyframes are good enough for loop closure.
    TrainDecoder(args::TrainDecoderArgs),
    /// Train the keypoint network self-supervised on DEMs decoded from keyframes of training
    /// sequences (random planar warps of each DEM as the supervision), then compare its
    /// matches with the classical keypoints' on held-out warped pairs.
    TrainKeypoints(args::TrainKeypointsArgs),
    /// Train the model (encoder, decoder, DYT, distance head, retrieval key) on real BEV
    /// density images with their poses (BEVPlace's protocol: KITTI 00 frames 0-2999).
    TrainBev(bev_cmd::TrainBevArgs),
    /// Train the model with its retrieval key for place recognition on simulated training
    /// sequences (worlds 1-3), choosing the checkpoint on the development world (5).
    TrainPlace(place_cmd::TrainPlaceArgs),
    /// Place recognition (Recall@1/5/10, plain and rotated images), LCDNet's AP and SE(2)
    /// registration of the positive pairs on BEV images, with baselines, from keyframes.
    EvalBev(bev_cmd::EvalBevArgs),
    /// Write the keyframe an agent would send for a scan (quantised, compressed latent with
    /// its header) and report its size against the raw scan.
    Encode {
        #[command(flatten)]
        scan: ScanArg,
        /// Write the keyframe bytes here.
        #[arg(short, long)]
        output: Option<PathBuf>,
        /// Model folder; the shipped model by default.
        #[arg(long)]
        model: Option<PathBuf>,
        /// Bits per latent code (1-8).
        #[arg(long, default_value_t = findernet::pipeline::DEFAULT_BITS, value_parser = clap::value_parser!(u8).range(1..=8))]
        bits: u8,
        /// Print JSON (keys bytes, raw_bytes, ratio, coder, and payload_bytes by coder:
        /// context, zstd_row_delta, zstd; the message carries the smallest).
        #[arg(long)]
        json: bool,
    },
    /// The 6-DOF transform between two scans from their keyframes alone (decoded DEMs,
    /// DYT yaw, keypoints, RANSAC, lift to SE(3)), as the broker computes it.
    Register(args::RegisterFlags),
    /// Loop detection on a sequence never trained on: AP-FP, AP-FN, AP-Pairs and the
    /// official ground-truth-gated AP, DYT yaw error, against Scan Context, MapClosures, the
    /// inference-time ablations and retrained ones.
    Eval(args::EvalArgs),
    /// Canonicaliser accuracy on a sequence with ground-truth poses (KITTI layout, poses in a
    /// gravity-aligned world, as findernet-sim writes): median and 95th percentile errors.
    CanonEval {
        /// Sequence folder (holding velodyne/ and poses.txt).
        #[arg(long)]
        seq: PathBuf,
        /// Evaluate every N-th frame.
        #[arg(long, default_value_t = 1)]
        stride: usize,
        /// At most this many frames.
        #[arg(long, default_value_t = usize::MAX)]
        limit: usize,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

fn main() -> Result<()> {
    findernet::logging::init("warn");
    match Cli::parse().command {
        Command::Canon { scan, json } => scan_cmds::canon(&scan.scan, scan.format, json),
        Command::Dem { scan, output, raw, cells, resolution, png_scale, json } => {
            let cfg = findernet::dem::DemConfig { cells, resolution, ..Default::default() };
            scan_cmds::dem(&scan.scan, scan.format, &output, raw.as_deref(), cfg, png_scale, json)
        }
        Command::Inspect { scan, topic, frame, json } => {
            scan_cmds::inspect(&scan.scan, scan.format, &scan_cmds::BagPick { topic, frame }, json)
        }
        Command::Train(args) => args::train(args),
        Command::Encode { scan, output, model, bits, json } => {
            let model =
                findernet::model::weights::load_whole_or_embedded(model.as_deref(), &burn::prelude::Device::flex())?;
            encode_cmd::run_encode(&scan.scan, scan.format, &model, output.as_deref(), bits, json)
        }
        Command::Eval(args) => args::eval(args),
        Command::TrainDecoder(args) => args::train_decoder(args),
        Command::TrainKeypoints(args) => args::train_keypoints(args),
        Command::Register(args) => args::register(args),
        Command::CanonEval { seq, stride, limit, json } => scan_cmds::canon_eval(&seq, stride, limit, json),
        Command::Keygen { agents, out, add, tls, tls_names } => {
            keygen_cmd::run(&agents, &out, add)?;
            if tls {
                keygen_cmd::run_tls(&agents, &out.join("tls"), &tls_names)?;
            }
            Ok(())
        }
        Command::TrainBev(args) => bev_cmd::run_train_bev(&args),
        Command::TrainPlace(args) => place_cmd::run(&args),
        Command::EvalBev(args) => bev_cmd::run_eval_bev(&args),
    }
}
