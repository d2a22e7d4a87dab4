//! `findernet`: the offline command-line tool (canonicalise, DEM, inspect, evaluate).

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

/// Options shared by the commands that read one scan.
#[derive(clap::Args)]
struct ScanArg {
    /// Scan file: KITTI or NCLT .bin, .pcd (ascii, binary, binary_compressed), .ply.
    scan: PathBuf,
    /// Force the format instead of guessing from the extension (kitti, nclt, pcd, ply).
    #[arg(long)]
    format: Option<findernet::cloud::CloudFormat>,
}

#[derive(Subcommand)]
enum Command {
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
    /// Print point counts, extent, ranges and dropped points of a scan.
    Inspect {
        #[command(flatten)]
        scan: ScanArg,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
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
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()))
        .with_writer(std::io::stderr)
        .init();
    match Cli::parse().command {
        Command::Canon { scan, json } => scan_cmds::canon(&scan.scan, scan.format, json),
        Command::Dem { scan, output, raw, cells, resolution, png_scale, json } => {
            let cfg = findernet::dem::DemConfig { cells, resolution, ..Default::default() };
            scan_cmds::dem(&scan.scan, scan.format, &output, raw.as_deref(), cfg, png_scale, json)
        }
        Command::Inspect { scan, json } => scan_cmds::inspect(&scan.scan, scan.format, json),
        Command::CanonEval { seq, stride, limit, json } => scan_cmds::canon_eval(&seq, stride, limit, json),
    }
}
