//! `findernet train-bev` and `findernet eval-bev`: the model trained and scored on real BEV
//! density images.

use std::ops::Range;
use std::path::PathBuf;

use anyhow::{Context, Result};
use findernet::bev::sequence::{BevProtocol, BevSequence};
use findernet::dem::DemConfig;
use findernet::eval::bev::BevEvalConfig;
use findernet::eval::bev::place::{Choice, SearchConfig};
use findernet::model::key::KeyConfig;
use findernet::model::train_place::{PlaceFrames, PlaceTrainConfig, ValQuery, Validation, train_place};
use findernet::model::{ModelConfig, RasterKind};
use findernet::register::KeypointMethod;
use rayon::prelude::*;

/// Where the BEV images and their poses are.
#[derive(clap::Args, Clone, Debug)]
pub struct BevInput {
    /// Folder of BEV images `NNNNNN.png` (151 x 151, 0.4 m per pixel, point density).
    #[arg(long, required = false)]
    pub images: PathBuf,
    /// LiDAR poses, one 12-column line per image (KITTI camera poses with `--calib`).
    #[arg(long, required = false)]
    pub poses: PathBuf,
    /// KITTI calibration file with `Tr`: the poses are camera poses and are converted.
    #[arg(long, requires = "kitti_seq")]
    pub calib: Option<PathBuf>,
    /// KITTI sequence number that picks the `Tr` line of the calibration file.
    #[arg(long)]
    pub kitti_seq: Option<u32>,
}

impl BevInput {
    /// Open the sequence.
    pub fn open(&self) -> Result<BevSequence> {
        let calib = self.calib.as_deref().map(|c| (c, self.kitti_seq));
        BevSequence::open(&self.images, &self.poses, calib).context("opening the BEV sequence")
    }
}

/// `cfg` with each `FIELD=VALUE` of `sets` over it (dotted field paths, JSON values).
pub fn with_register_sets(
    cfg: findernet::register::RegisterConfig,
    sets: &[String],
) -> Result<findernet::register::RegisterConfig> {
    let mut tree = serde_json::to_value(cfg)?;
    for set in sets {
        let (path, value) =
            set.split_once('=').with_context(|| format!("--register-set `{set}` is not FIELD=VALUE"))?;
        let value: serde_json::Value = serde_json::from_str(value.trim())
            .with_context(|| format!("--register-set `{set}`: `{}` is not a JSON value", value.trim()))?;
        let mut node = &mut tree;
        for key in path.trim().split('.') {
            node = node.get_mut(key).with_context(|| {
                format!("--register-set `{set}`: no setting `{key}` (the fields of the broker's [places.register])")
            })?;
        }
        *node = value;
    }
    serde_json::from_value(tree).context("--register-set: a value of the wrong type")
}

/// A fraction in [0, 1] (for `--verify-fraction`).
pub fn parse_fraction(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("`{s}` is not a number: {e}"))?;
    if (0.0..=1.0).contains(&v) { Ok(v) } else { Err(format!("{v} is not between 0 and 1")) }
}

/// A frame range `A..B` on the command line.
pub fn parse_range(s: &str) -> Result<Range<usize>, String> {
    let (a, b) = s.split_once("..").ok_or_else(|| format!("'{s}' is not a range A..B"))?;
    let (a, b) = (a.parse::<usize>().map_err(|e| e.to_string())?, b.parse::<usize>().map_err(|e| e.to_string())?);
    if a >= b {
        return Err(format!("empty range {s}"));
    }
    Ok(a..b)
}

/// Train the model on BEV images (KITTI 00 frames 0-2999 in the BEVPlace protocol).
#[derive(clap::Args)]
pub struct TrainBevArgs {
    #[command(flatten)]
    pub input: BevInput,
    /// Frames that may be used at all (training and validation).
    #[arg(long, default_value = "0..3000", value_parser = parse_range)]
    pub frames: Range<usize>,
    /// Frames held out of training for validation (repeatable); the validation queries are
    /// the held-out frames with a training frame within the positive radius at least
    /// `--val-gap` frames earlier (revisits).
    #[arg(long = "holdout", default_values = ["1500..1700", "2400..2500"], value_parser = parse_range)]
    pub holdout: Vec<Range<usize>>,
    /// Smallest frame gap between a validation query and its positives.
    #[arg(long, default_value_t = 200)]
    pub val_gap: usize,
    /// Output folder (model.bpk, model.json, place_metrics.csv).
    #[arg(short, long)]
    pub output: PathBuf,
    #[command(flatten)]
    pub training: PlaceTrainingArgs,
}

/// The optimiser and size flags shared by `train-bev` and `train-place`.
#[derive(clap::Args)]
pub struct PlaceTrainingArgs {
    /// Optimiser steps (the shipped BEV model: 2000, about 45 minutes on 2 cores).
    #[arg(long, default_value_t = 2000)]
    pub steps: usize,
    /// Anchors per step (each with a positive and a negative).
    #[arg(long, default_value_t = PlaceTrainConfig::default().batch)]
    pub batch: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = PlaceTrainConfig::default().lr)]
    pub lr: f64,
    /// Steps between hard-negative minings and validations.
    #[arg(long, default_value_t = PlaceTrainConfig::default().mine_every)]
    pub mine_every: usize,
    /// Seed of everything random.
    #[arg(long, default_value_t = PlaceTrainConfig::default().seed)]
    pub seed: u64,
    /// Latent channels.
    #[arg(long, default_value_t = ModelConfig::default().latent_channels)]
    pub latent_channels: usize,
    /// Key dimension.
    #[arg(long, default_value_t = KeyConfig::default().dim)]
    pub key_dim: usize,
    /// Key CNN channels.
    #[arg(long, default_value_t = KeyConfig::default().channels)]
    pub key_channels: usize,
    /// Weight of the DYT's yaw term in the loss (the key's contrastive term weighs 1).
    #[arg(long, default_value_t = PlaceTrainConfig::default().yaw_weight)]
    pub yaw_weight: f32,
    /// Weight of the learned distance's fixed-margin term in the loss.
    #[arg(long, default_value_t = PlaceTrainConfig::default().head_weight)]
    pub head_weight: f32,
}

impl PlaceTrainingArgs {
    /// Refuse flags no training can run with.
    pub fn check(&self) -> Result<()> {
        if self.steps == 0 || self.batch < 2 {
            anyhow::bail!("--steps must be positive and --batch at least 2");
        }
        for (flag, weight) in [("--yaw-weight", self.yaw_weight), ("--head-weight", self.head_weight)] {
            if !(weight.is_finite() && weight >= 0.0) {
                anyhow::bail!("{flag} must be a finite weight of at least 0, not {weight}");
            }
        }
        Ok(())
    }

    /// The place key these flags ask for.
    pub fn key(&self) -> KeyConfig {
        KeyConfig { dim: self.key_dim, channels: self.key_channels, ..KeyConfig::default() }
    }

    /// `base` with these flags' steps, batch, learning rate, mining period, seed and loss
    /// weights.
    pub fn apply(&self, base: PlaceTrainConfig) -> PlaceTrainConfig {
        PlaceTrainConfig {
            steps: self.steps,
            batch: self.batch,
            lr: self.lr,
            mine_every: self.mine_every,
            seed: self.seed,
            yaw_weight: self.yaw_weight,
            head_weight: self.head_weight,
            ..base
        }
    }
}

/// The model configuration for BEV density images: the DEM slot of 128 cells of 0.4 m
/// holding density levels 0-10, scaled to 0-3 like heights are; the decoder has 8 channels
/// at full resolution, as the shipped DEM model (it sets the decode time).
pub fn bev_model_config(latent_channels: usize, key: KeyConfig) -> ModelConfig {
    ModelConfig {
        dem: DemConfig { cells: 128, resolution: 0.4, max_height: findernet::bev::MAX_LEVEL },
        height_clip: findernet::bev::MAX_LEVEL,
        height_scale: findernet::bev::MAX_LEVEL / 3.0,
        latent_channels,
        decoder_channels: Some(8),
        raster: RasterKind::Density,
        key: Some(key),
        ..ModelConfig::default()
    }
}

/// Read the DEM slots of the frames `ids` of a sequence (in parallel, with a progress bar).
pub fn read_frames(seq: &BevSequence, cells: usize) -> Result<PlaceFrames> {
    let bar = findernet::progress::bar(seq.len() as u64, "reading BEV images", "images");
    let rasters: Vec<Vec<f32>> = (0..seq.len())
        .into_par_iter()
        .map(|i| {
            let img = seq.image(i)?;
            bar.inc(1);
            Ok(img.slot(cells))
        })
        .collect::<Result<_, findernet::bev::BevError>>()?;
    bar.finish_and_clear();
    Ok(PlaceFrames {
        cells,
        rasters: rasters.concat(),
        xy: seq.poses.iter().map(|p| [p.translation.x, p.translation.y]).collect(),
        yaw: seq.poses.iter().map(|p| p.rotation.euler_angles().2).collect(),
    })
}

/// The training frames and the validation of `args` (see `TrainBevArgs::holdout`).
fn split(frames: &PlaceFrames, args: &TrainBevArgs, radius: f64) -> (Vec<usize>, Validation) {
    let end = args.frames.end.min(frames.len());
    let held = |i: usize| args.holdout.iter().any(|r| r.contains(&i));
    let train: Vec<usize> = (args.frames.start..end).filter(|&i| !held(i)).collect();
    let queries = (args.frames.start..end)
        .filter(|&i| held(i))
        .filter_map(|q| {
            let positives: Vec<usize> =
                train.iter().copied().filter(|&j| j + args.val_gap <= q && frames.distance(q, j) < radius).collect();
            (!positives.is_empty()).then_some(ValQuery { frame: q, positives, before: usize::MAX })
        })
        .collect();
    (train.clone(), Validation { database: train, queries })
}

/// Run `findernet train-bev`.
pub fn run_train_bev(args: &TrainBevArgs) -> Result<()> {
    args.training.check()?;
    let seq = args.input.open()?;
    let model_cfg = bev_model_config(args.training.latent_channels, args.training.key());
    let frames = read_frames(&seq, model_cfg.dem.cells)?;
    let cfg = args.training.apply(PlaceTrainConfig::default());
    let (train, val) = split(&frames, args, cfg.positive_radius);
    eprintln!(
        "training on {} frames of {}; validation: {} revisit queries against them",
        train.len(),
        args.input.images.display(),
        val.queries.len()
    );
    std::fs::create_dir_all(&args.output).with_context(|| format!("creating {}", args.output.display()))?;
    let bar = findernet::progress::bar(cfg.steps as u64, "training", "steps");
    let started = std::time::Instant::now();
    let (_, history) = train_place(model_cfg, &frames, &train, &val, &cfg, &args.output, &mut |step, _, loss| {
        bar.set_position(step as u64);
        bar.set_message(format!("training (loss {loss:.3})"));
    })?;
    bar.finish_and_clear();
    let best = history.iter().max_by(|a, b| a.val_recall_1.total_cmp(&b.val_recall_1)).context("no validation ran")?;
    eprintln!(
        "kept the model of step {} (validation recall@1 {:.3}, @10 {:.3}); {:.1} min; {}",
        best.step,
        best.val_recall_1,
        best.val_recall_10,
        started.elapsed().as_secs_f64() / 60.0,
        args.output.display()
    );
    Ok(())
}

/// Evaluate place recognition and registration on BEV images (BEVPlace's protocol).
#[derive(clap::Args)]
pub struct EvalBevArgs {
    #[command(flatten)]
    pub input: BevInput,
    /// First frame that is not in the database (KITTI: 00 3000, 02 3400, 05 1000, 06 600;
    /// taken from `--kitti-seq` when not given).
    #[arg(long)]
    pub split: Option<usize>,
    /// Frames after the split that are neither database nor query.
    #[arg(long, default_value_t = 200)]
    pub gap: usize,
    /// Fewest frames between a query and a positive (0 under BEVPlace's protocol, where the
    /// gap keeps the query's pass out; a validation split inside one sequence takes 200, the
    /// revisits `train-bev --val-gap` validates on).
    #[arg(long, default_value_t = 0)]
    pub positive_gap: usize,
    /// A database frame this close to a query is a positive (metres; BEVPlace: 5). A
    /// validation of the registration at larger offsets may take more.
    #[arg(long, default_value_t = 5.0)]
    pub positive_radius: f64,
    /// Only the first N frames of the sequence (a validation split inside KITTI 00's
    /// training frames, one of the two parts `train-bev` holds out: `--frames 1700 --split
    /// 1500 --gap 0 --positive-gap 200`).
    #[arg(long)]
    pub frames: Option<usize>,
    /// Sequence name in the report (the image folder's parent by default).
    #[arg(long)]
    pub name: Option<String>,
    /// Model folder (model.json + model.bpk, with a retrieval key); the shipped BEV model
    /// by default.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Keypoint network folder (keynet.json + keynet.bpk); the model folder's if it holds
    /// one, else the shipped BEV keypoint network.
    #[arg(long)]
    pub keynet: Option<PathBuf>,
    /// Bits per latent code in the keyframes.
    #[arg(long, default_value_t = findernet::pipeline::DEFAULT_BITS, value_parser = clap::value_parser!(u8).range(1..=8))]
    pub bits: u8,
    /// Candidates from the learned key that are verified.
    #[arg(long, default_value_t = SearchConfig::default().k)]
    pub k: usize,
    /// Extra candidates from the second key (the polar descriptor of the decoded DEM).
    #[arg(long, default_value_t = SearchConfig::default().polar_k)]
    pub polar_k: usize,
    /// Keys per database frame, N: the upright key and the latent's keys turned by j/N of a
    /// quarter turn, j = 1..N-1 (the key is invariant to quarter turns; 1: the upright key
    /// alone).
    #[arg(long, default_value_t = SearchConfig::default().key_turns, value_parser = clap::builder::TypedValueParser::map(clap::value_parser!(u16).range(1..=16), usize::from))]
    pub key_turns: usize,
    /// DYT yaw hypotheses each verification of a candidate tries (the spectral ones are
    /// added; the registration of the positive pairs takes `--yaw-hypotheses`).
    #[arg(long, default_value_t = SearchConfig::default().verify_yaw_hypotheses, value_parser = clap::builder::TypedValueParser::map(clap::value_parser!(u16).range(1..=8), usize::from))]
    pub verify_yaw_hypotheses: usize,
    /// A candidate is verified when its RANSAC inliers reach this share of the best
    /// candidate's (and `--min-inliers`); the verified one registered nearest wins (1: the
    /// candidate with the most inliers).
    #[arg(long, default_value_t = SearchConfig::default().verify_fraction, value_parser = parse_fraction)]
    pub verify_fraction: f64,
    /// Fewest RANSAC inliers of a verified candidate.
    #[arg(long, default_value_t = SearchConfig::default().min_inliers)]
    pub min_inliers: usize,
    /// Which verified candidate answers: the one registered nearest (`offset`), or the one
    /// whose decoded raster correlates best with the query's under its registration
    /// (`overlap`).
    #[arg(long, value_enum, default_value_t = SearchConfig::default().choose)]
    pub choose: Choice,
    /// Yaw hypotheses from the DYT tried by each registration of a positive pair (its
    /// estimate, then the other peaks of its shift probabilities; a candidate's verification
    /// takes `--verify-yaw-hypotheses`).
    #[arg(long, default_value_t = BevEvalConfig::default().register.yaw_hypotheses)]
    pub yaw_hypotheses: usize,
    /// Also try the DYT yaw turned by +-k times `--yaw-fan-deg`, k = 1..=this.
    #[arg(long, default_value_t = BevEvalConfig::default().register.yaw_fan_steps)]
    pub yaw_fan_steps: usize,
    /// Spacing of those hypotheses (degrees).
    #[arg(long, default_value_t = BevEvalConfig::default().register.yaw_fan_deg)]
    pub yaw_fan_deg: f32,
    /// Also try the yaws of this many peaks of the two rasters' spectral correlation, each
    /// with its half-turn twin (independent of the offset between the scans; 0: none).
    #[arg(long, default_value_t = BevEvalConfig::default().register.spectral_peaks)]
    pub yaw_spectral_peaks: usize,
    /// One registration setting over the flags' (repeatable): a field of the broker's
    /// `[places.register]` table by its dotted path, the value as JSON, e.g.
    /// `--register-set keypoints.ratio=0.9` or `--register-set se2.inlier_cells=3`.
    #[arg(long, value_name = "FIELD=VALUE")]
    pub register_set: Vec<String>,
    /// Register every n-th positive pair (0: skip the registration).
    #[arg(long, default_value_t = 1)]
    pub pair_step: usize,
    /// Skip the rotated variant.
    #[arg(long)]
    pub no_rotated: bool,
    /// Skip the control registration of each query against its own pass (the frames within
    /// 5 m at most 100 frames away, whose ground truth is accurate locally).
    #[arg(long)]
    pub no_same_pass: bool,
    /// Skip LCDNet's AP over all revisits.
    #[arg(long)]
    pub no_ap: bool,
    /// Skip the baselines.
    #[arg(long)]
    pub no_baselines: bool,
    /// Write report.json here (and pairs_plain.csv, pairs_rotated.csv: every registered
    /// positive pair with its errors).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print the report as JSON (keys queries, recall_at_1, recall_at_5, recall_at_10,
    /// rotated.recall_at_1, ap_fn, ap_fp, registration.success_rate, query_ms_median, ...).
    #[arg(long)]
    pub json: bool,
}

/// Run `findernet eval-bev`.
pub fn run_eval_bev(args: &EvalBevArgs) -> Result<()> {
    let device = burn::prelude::Device::flex();
    let mut seq = args.input.open()?;
    if let Some(n) = args.frames {
        seq.images.truncate(n);
        seq.poses.truncate(n);
    }
    let mut protocol = match (args.split, args.input.kitti_seq) {
        (Some(split), _) => BevProtocol::with_split(split),
        (None, Some(k)) => {
            BevProtocol::kitti(k).with_context(|| format!("no BEVPlace split for KITTI {k:02}; give --split"))?
        }
        (None, None) => anyhow::bail!("give --split (or --kitti-seq for BEVPlace's KITTI splits)"),
    };
    protocol.gap = args.gap;
    protocol.positive_gap = args.positive_gap;
    anyhow::ensure!(
        args.positive_radius.is_finite() && args.positive_radius > 0.0,
        "--positive-radius must be a positive number of metres (got {})",
        args.positive_radius
    );
    protocol.positive_radius = args.positive_radius;
    let (model, keynet) = load_bev_models(args.model.as_deref(), args.keynet.as_deref(), &device)?;
    let cfg = BevEvalConfig {
        bits: args.bits,
        search: SearchConfig {
            k: args.k,
            polar_k: args.polar_k,
            key_turns: args.key_turns,
            verify_yaw_hypotheses: args.verify_yaw_hypotheses,
            verify_fraction: args.verify_fraction,
            min_inliers: args.min_inliers,
            choose: args.choose,
        },
        pair_step: args.pair_step,
        lcdnet_ap: !args.no_ap,
        baselines: !args.no_baselines,
        rotated: !args.no_rotated,
        same_pass: !args.no_same_pass,
        register: with_register_sets(
            findernet::register::RegisterConfig {
                yaw_hypotheses: args.yaw_hypotheses,
                yaw_fan_steps: args.yaw_fan_steps,
                yaw_fan_deg: args.yaw_fan_deg,
                spectral_peaks: args.yaw_spectral_peaks,
                ..BevEvalConfig::default().register
            },
            &args.register_set,
        )?,
        ..BevEvalConfig::default()
    };
    cfg.register.check_yaw_search().context("--yaw-hypotheses, --yaw-fan-steps, --yaw-fan-deg")?;
    let name = args.name.clone().unwrap_or_else(|| {
        args.input
            .images
            .parent()
            .and_then(|p| p.file_name())
            .map_or("bev".into(), |n| n.to_string_lossy().into_owned())
    });
    let bar = findernet::progress::bar(seq.len() as u64 * (1 + cfg.rotated as u64), "preparing keyframes", "images");
    let report = findernet::eval::bev::run(&seq, &name, &protocol, &model, &keynet, &cfg, &bar)?;
    bar.finish_and_clear();
    let json = serde_json::to_string_pretty(&report)?;
    if let Some(out) = &args.out {
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        std::fs::write(out.join("report.json"), &json).with_context(|| format!("writing {}", out.display()))?;
        for (name, v) in [("plain", Some(&report.plain)), ("rotated", report.rotated.as_ref())] {
            if let Some(v) = v.filter(|v| !v.pair_rows.is_empty()) {
                write_pair_rows(&out.join(format!("pairs_{name}.csv")), &v.pair_rows)?;
            }
        }
    }
    if args.json {
        println!("{json}");
    } else {
        print_bev_summary(&report);
    }
    Ok(())
}

/// The BEV model and keypoint network: from the folders given, the keypoint network from
/// the model's folder when it holds one, the shipped BEV ones otherwise.
pub fn load_bev_models(
    model: Option<&std::path::Path>,
    keynet: Option<&std::path::Path>,
    device: &burn::prelude::Device,
) -> Result<(findernet::model::FinderNet, findernet::keynet::net::KeyNet)> {
    let m = match model {
        Some(dir) => findernet::model::weights::load_whole_or_embedded(Some(dir), device)?,
        None => findernet::model::weights::embedded_bev(device)?,
    };
    let keynet_dir = keynet.or(model.filter(|d| d.join("keynet.json").exists()));
    let k = match keynet_dir {
        Some(dir) => findernet::keynet::load_or_embedded(Some(dir), device)?,
        None => findernet::keynet::embedded_bev(device)?,
    };
    Ok((m, k))
}

fn write_pair_rows(path: &std::path::Path, rows: &[findernet::eval::bev::pairs::PairRow]) -> Result<()> {
    let opt = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:.4}"));
    let mut csv = String::from(
        "a,b,true_yaw_deg,true_offset_m,dyt_yaw_err_deg,te_m,yaw_err_deg,est_offset_m,te_along_m,method\n",
    );
    for r in rows {
        let method = r.method.map_or("", |m| match m {
            KeypointMethod::Learned => "learned",
            KeypointMethod::Classical => "classical",
            KeypointMethod::Correlation => "correlation",
        });
        csv += &format!(
            "{},{},{:.3},{:.3},{:.3},{},{},{},{},{method}\n",
            r.a,
            r.b,
            r.true_yaw_deg,
            r.true_offset_m,
            r.dyt_yaw_err_deg,
            opt(r.te_m),
            opt(r.yaw_err_deg),
            opt(r.est_offset_m),
            opt(r.te_along_m)
        );
    }
    std::fs::write(path, csv).with_context(|| format!("writing {}", path.display()))
}

fn print_bev_summary(r: &findernet::eval::bev::BevReport) {
    let pct = |v: f64| format!("{:.1}", 100.0 * v);
    println!("{}: {} frames, database {}, {} queries", r.sequence, r.frames, r.database, r.queries);
    let line = |name: &str, v: &findernet::eval::bev::VariantReport| {
        println!(
            "  {name:<8} R@1 {} R@5 {} R@10 {} (key alone R@1 {}, key candidates hold a positive {}), query {:.1} ms median / {:.1} p99 (search {:.1})",
            pct(v.recall_at_1),
            pct(v.recall_at_5),
            pct(v.recall_at_10),
            pct(v.key_recall_at_1),
            pct(v.key_recall_at_k),
            v.query_ms_median,
            v.query_ms_p99,
            v.search_ms_median
        );
        if let (Some(f), Some(p)) = (v.ap_fn, v.ap_fp) {
            println!("           LCDNet AP-FN {f:.3} AP-FP {p:.3}");
        }
        let kinds = [
            ("ours", &v.registration),
            ("learned", &v.registration_learned),
            ("classical", &v.registration_classical),
            ("ours, own pass", &v.same_pass_registration),
        ];
        for (what, reg) in kinds {
            if let Some(g) = reg {
                println!(
                    "           registration ({what}): success {} % of {} pairs ({} by the dense search), TE median {:.3} m, yaw median {:.3} deg (DYT yaw error median {:.2} / p95 {:.1} deg)",
                    pct(g.success_rate),
                    g.pairs,
                    g.by_correlation,
                    g.te_median_m,
                    g.yaw_median_deg,
                    g.dyt_yaw_err_deg.median,
                    g.dyt_yaw_err_deg.p95
                );
            }
        }
    };
    line("plain", &r.plain);
    if let Some(rot) = &r.rotated {
        line("rotated", rot);
    }
    for (name, b) in &r.baselines {
        let rot = b.rotated_recall_at_1.map_or(String::new(), |v| format!(", rotated R@1 {}", pct(v)));
        println!(
            "  baseline {name}: R@1 {} R@5 {} R@10 {}{rot}",
            pct(b.recall_at_1),
            pct(b.recall_at_5),
            pct(b.recall_at_10)
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use findernet::register::RegisterConfig;

    /// Dotted settings reach nested fields and leave the rest as given; an unknown field, a
    /// value that is not JSON and one of the wrong type are refused, naming what is wrong.
    #[test]
    fn register_sets_reach_nested_fields_and_refuse_bad_ones() {
        let base = RegisterConfig { yaw_hypotheses: 3, ..RegisterConfig::default() };
        let sets = ["keypoints.ratio=0.9", "se2.inlier_cells = 3", "min_inliers=5"].map(String::from);
        let cfg = with_register_sets(base, &sets).unwrap();
        assert_eq!(cfg.keypoints.ratio, 0.9);
        assert_eq!(cfg.se2.inlier_cells, 3.0);
        assert_eq!(cfg.min_inliers, 5);
        assert_eq!(cfg.yaw_hypotheses, 3, "a flag's value stays");
        assert_eq!(cfg.keypoints.max_keypoints, base.keypoints.max_keypoints);
        let err = |set: &str| format!("{:#}", with_register_sets(base, &[set.to_owned()]).unwrap_err());
        assert!(err("keypoints.ratoi=0.9").contains("no setting `ratoi`"), "{}", err("keypoints.ratoi=0.9"));
        assert!(err("min_inliers").contains("not FIELD=VALUE"));
        assert!(err("min_inliers=five").contains("not a JSON value"));
        assert!(err("min_inliers=-1").contains("wrong type"), "{}", err("min_inliers=-1"));
    }

    /// Fractions outside [0, 1] and non-numbers are refused.
    #[test]
    fn fractions_are_between_zero_and_one() {
        assert_eq!(parse_fraction("0.6"), Ok(0.6));
        assert_eq!(parse_fraction("1"), Ok(1.0));
        assert!(parse_fraction("1.5").is_err());
        assert!(parse_fraction("NaN").is_err());
        assert!(parse_fraction("most").is_err());
    }
}
