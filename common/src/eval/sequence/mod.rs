//! `findernet eval` as a library: loop detection and loop closure on one sequence never
//! trained on, the model against Scan Context, ICP, inference-time ablations (parts removed
//! from the model, not retrained) and retrained ablations (models trained without a part,
//! when given; [`ablations`]) on the same frames and labels (loops in plan), under every
//! protocol. [`run`] returns a typed [`SequenceReport`]; the command only parses its flags
//! and prints.

pub mod ablations;
pub mod closure;
pub mod report;

use std::path::{Path, PathBuf};

use burn::prelude::*;
use indicatif::ProgressBar;
use nalgebra::Isometry3;
use rayon::prelude::*;

pub use report::{
    Baselines, ClosureFigures, ClosureProtocol, ClosureSection, PlaceFigures, PlaceSection, Sanity, SequenceReport,
};

use crate::baseline::scancontext::{MAX_RADIUS, REFERENCE_LIDAR_HEIGHT, ScanContext};
use crate::canon::Canonical;
use crate::cloud::CloudError;
use crate::codec::{Keyframe, QuantisedLatent};
use crate::dataset::{DatasetError, Sequence};
use crate::dem::Dem;
use crate::demcache::{CacheError, DemSet};
use crate::eval::closure::ClosureResult;
use crate::eval::external::{PeerRun, PeerRunError};
use crate::eval::place::{
    LatentScorer, MethodResult, PlaceEvalConfig, Reference, Truth, evaluate_learned, evaluate_reference,
    evaluate_scancontext,
};
use crate::eval::pr::{PrCurve, write_pr_svg};
use crate::keynet::net::KeyNet;
use crate::model::{Ablation, FinderNet, latents_to_vecs};
use crate::progress::bar;
use crate::register::RegisterConfig;
use crate::register::correlation::CorrelationConfig;

/// What to evaluate and how.
#[derive(Clone, Debug)]
pub struct SequenceEvalConfig {
    /// Protocols and pre-filter of loop detection.
    pub place: PlaceEvalConfig,
    /// Run loop detection.
    pub run_place: bool,
    /// Run loop closure (registration of the true loops).
    pub run_closure: bool,
    /// Register every n-th true loop.
    pub closure_step: usize,
    /// The registration settings of loop closure (ours and its keypoint variants).
    pub register: RegisterConfig,
    /// Bits per latent code on the wire.
    pub bits: u8,
    /// Only the method itself: no baselines or ablations (for rate-distortion sweeps).
    pub only_ours: bool,
    /// MapClosures' per-frame candidates (`scripts/peers/map_closures.sh`), scored as a peer.
    pub map_closures: Option<PathBuf>,
    /// Folders of retrained ablations (models whose `ablation` says what they were trained
    /// without), scored beside the model on the same frames (`baselines.retrained_*`).
    pub ablation_models: Vec<PathBuf>,
}

/// The registration settings of the evaluation's loop closure: the library's, with a fan of
/// 3 extra yaws each way 2 degrees apart around the DYT's estimate, the most successful of
/// the yaw searches tried on the development world 5 (`docs/results/dev_luf5_closure_*.json`:
/// 53.6 % of its true loops against 40.2 % with the estimate alone), and the dense
/// translation search up to 10 m from an overlap correlation of 0.2 when no keypoints agree
/// (`dev_luf5_closure_h1_f3x2_c0*.json`: 53.4 % without it, 59.2 % from 0.2 and from 0.1, the
/// stricter of the two kept).
pub fn closure_register_config() -> RegisterConfig {
    RegisterConfig {
        yaw_fan_steps: 3,
        yaw_fan_deg: 2.0,
        correlation: CorrelationConfig { max_shift_m: 10.0, min_score: 0.2, peaks: 1, ..CorrelationConfig::default() },
        ..RegisterConfig::default()
    }
}

impl Default for SequenceEvalConfig {
    fn default() -> Self {
        Self {
            place: PlaceEvalConfig::default(),
            run_place: true,
            run_closure: true,
            closure_step: 1,
            register: closure_register_config(),
            bits: crate::pipeline::DEFAULT_BITS,
            only_ours: false,
            map_closures: None,
            ablation_models: Vec::new(),
        }
    }
}

/// Why a sequence could not be evaluated.
#[derive(Debug, thiserror::Error)]
pub enum SequenceEvalError {
    /// The sequence folder.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// Its DEM cache.
    #[error(transparent)]
    Cache(#[from] CacheError),
    /// A scan read for the baselines.
    #[error(transparent)]
    Cloud(#[from] CloudError),
    /// A peer's run read from a file.
    #[error(transparent)]
    Peer(#[from] PeerRunError),
    /// A model of `--model` or `--ablation-model` that cannot be read or does not fit.
    #[error("{path}: {message}")]
    Model {
        /// The model folder.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// The evaluation needs ground truth.
    #[error("{0}: evaluation needs poses.txt (ground truth)")]
    NoPoses(String),
    /// Writing the report or a figure.
    #[error("writing {path}: {source}")]
    Write {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
}

/// One method of loop detection, with the curves behind its figures.
pub struct PlaceMethod {
    /// File stem of its figure (`pr_<file>.svg`).
    pub file: &'static str,
    /// Its name in the joint figure.
    pub legend: &'static str,
    /// What it scored.
    pub result: MethodResult,
}

/// The outcome of [`run`]: the report, and what its figures and terminal lines are drawn from.
pub struct SequenceEval {
    /// The typed report.
    pub report: SequenceReport,
    /// Loop detection per method, the model first.
    pub place: Vec<PlaceMethod>,
    /// Loop closure per method, the model first.
    pub closure: Vec<ClosureResult>,
    /// The configuration it ran with.
    pub config: SequenceEvalConfig,
}

/// What every part of the evaluation reads.
pub struct Inputs<'a> {
    /// The model.
    pub model: &'a FinderNet,
    /// The keypoint network of loop closure.
    pub keynet: &'a KeyNet,
    /// The sequence (scans).
    pub seq: &'a Sequence,
    /// Its ground-truth poses.
    pub poses: &'a [Isometry3<f64>],
    /// Its DEMs and canonical frames.
    pub dems: &'a DemSet,
    /// Latents as encoded (float).
    pub float_latents: &'a [Vec<f32>],
    /// Latents after the wire quantisation.
    pub latents: &'a [Vec<f32>],
    /// Bits per latent code on the wire.
    pub bits: u8,
    /// Retrained ablations, each with what it was trained without.
    pub ablations: &'a [(Ablation, FinderNet)],
}

impl Inputs<'_> {
    /// The keyframe of frame `i` as an agent would send it.
    pub fn keyframe(&self, i: usize) -> Keyframe {
        let shape = latent_shape(self.model);
        let mut k = Keyframe::of_latent(QuantisedLatent::quantise_bits(&self.float_latents[i], shape, self.bits));
        (k.seq, k.ground) = (i as u64, self.dems.ground[i].unwrap_or_default());
        k
    }
}

fn latent_shape(model: &FinderNet) -> [u16; 3] {
    let c = &model.config;
    [c.latent_channels as u16, c.latent_side() as u16, c.latent_side() as u16]
}

/// Encode DEMs (`cells^2` heights each) into latents, in batches.
pub fn encode_all(model: &FinderNet, dems: &[&[f32]], device: &Device, progress: &ProgressBar) -> Vec<Vec<f32>> {
    let mut out = Vec::with_capacity(dems.len());
    for chunk in dems.chunks(32) {
        out.extend(latents_to_vecs(model.encode(model.dem_tensor(chunk, device))));
        progress.inc(chunk.len() as u64);
    }
    out
}

/// Latents after the trip through the keyframe's quantisation.
fn wire(model: &FinderNet, latents: &[Vec<f32>], bits: u8) -> Vec<Vec<f32>> {
    let shape = latent_shape(model);
    latents.iter().map(|l| QuantisedLatent::quantise_bits(l, shape, bits).dequantise()).collect()
}

/// The sensor positions in plan, `(x, y, 0)`: loops are labelled by planar distance (the
/// literature's label for a quadrotor, whose DEM is taken relative to the ground, so a
/// revisit flown higher is the same place; for a ground vehicle it changes nothing).
pub fn plan_positions(poses: &[Isometry3<f64>]) -> Vec<nalgebra::Vector3<f64>> {
    poses.iter().map(|p| nalgebra::Vector3::new(p.translation.x, p.translation.y, 0.0)).collect()
}

/// Open a sequence and load (or build and cache) its DEMs, with a progress bar.
pub fn load_dems(dir: &Path, config: crate::dem::DemConfig) -> Result<(Sequence, DemSet), SequenceEvalError> {
    let seq = Sequence::open(dir)?;
    let b = bar(seq.len() as u64, format!("DEMs of {}", dir.display()), "scans");
    let set = DemSet::load_or_compute(&seq, config, &|| b.inc(1))?;
    b.finish_and_clear();
    let failed = set.ground.iter().filter(|g| g.is_none()).count();
    if failed > 0 {
        tracing::warn!(sequence = %dir.display(), failed, "frames without a ground plane are left out");
    }
    Ok((seq, set))
}

/// [`load_dems`], then the DEMs as `model` reads them: unlevelled for a model trained
/// without canonicalisation ([`DemSet::unlevelled`]), else the cached levelled ones.
pub fn load_model_dems(dir: &Path, model: &crate::model::ModelConfig) -> Result<(Sequence, DemSet), SequenceEvalError> {
    let (seq, dems) = load_dems(dir, model.dem)?;
    if model.ablation != Some(Ablation::NoCanonicalisation) {
        return Ok((seq, dems));
    }
    let b = bar(seq.len() as u64, format!("unlevelled DEMs of {}", dir.display()), "scans");
    let flat = dems.unlevelled(&seq, &|| b.inc(1))?;
    b.finish_and_clear();
    Ok((seq, flat))
}

/// Evaluate the sequence in `dir`: every latent-reading method gets what the broker
/// receives, the latents quantised to `config.bits`.
pub fn run(
    dir: &Path,
    model: &FinderNet,
    keynet: &KeyNet,
    config: &SequenceEvalConfig,
) -> Result<SequenceEval, SequenceEvalError> {
    let device = Device::flex();
    // A peer's file and the ablations are read first, so that a bad one fails before the
    // long part.
    let peer = config.map_closures.as_deref().map(PeerRun::load).transpose()?;
    let ablations = ablations::load_ablations(model, &config.ablation_models, &device)?;
    let (seq, dems) = load_dems(dir, model.config.dem)?;
    peer.as_ref().map(|p| p.check_frames(seq.len())).transpose()?;
    let poses = seq.poses.clone().ok_or_else(|| SequenceEvalError::NoPoses(dir.display().to_string()))?;
    let b = bar(dems.len() as u64, "encoding", "DEMs");
    let levelled: Vec<&[f32]> = (0..dems.len()).map(|i| dems.dem(i)).collect();
    let float_latents = encode_all(model, &levelled, &device, &b);
    b.finish_and_clear();
    let latents = wire(model, &float_latents, config.bits);
    let inputs = Inputs {
        model,
        keynet,
        seq: &seq,
        poses: &poses,
        dems: &dems,
        float_latents: &float_latents,
        latents: &latents,
        bits: config.bits,
        ablations: &ablations,
    };
    // Bytes on the wire: every frame's whole keyframe message at this quantisation.
    let bytes: Vec<usize> = (0..dems.len()).into_par_iter().map(|i| inputs.keyframe(i).encode().len()).collect();
    let mut report = SequenceReport {
        provenance: crate::eval::provenance::Provenance::now(),
        sequence: dir.display().to_string(),
        frames: seq.len(),
        bits: config.bits,
        bytes_per_keyframe: bytes.iter().sum::<usize>() as f64 / bytes.len().max(1) as f64,
        place: None,
        closure: None,
        baselines: Baselines::default(),
    };
    let place = if config.run_place { run_place(&inputs, config, peer.as_ref(), &mut report)? } else { Vec::new() };
    let mut closure = Vec::new();
    if config.run_closure {
        let b = bar(0, "loop closure", "pairs");
        closure = closure::evaluate(&inputs, config, &b);
        b.finish_and_clear();
        fill_closure(&mut report, &closure, config);
    }
    Ok(SequenceEval { report, place, closure, config: config.clone() })
}

/// The closure figures of ours at the top of the report, the others under `baselines`.
fn fill_closure(report: &mut SequenceReport, results: &[ClosureResult], config: &SequenceEvalConfig) {
    let fig = |k: usize| results.get(k).map(ClosureFigures::from);
    let closure_protocol = ClosureProtocol::every(config.closure_step, &config.register);
    report.closure = fig(0).map(|ours| ClosureSection { ours, closure_protocol });
    let b = &mut report.baselines;
    (b.closure_learned_no_fallback, b.closure_classical_keypoints, b.closure_no_refinement) = (fig(1), fig(2), fig(3));
    (b.closure_uncompressed_dems, b.icp, b.icp_from_scancontext_yaw) = (fig(4), fig(5), fig(6));
}

/// Scan Context as published (C++), as the authors' Python port, on our canonical frame,
/// and the unlevelled DEMs.
struct BaselineInputs {
    sc: Vec<ScanContext>,
    sc_python: Vec<ScanContext>,
    sc_canon: Vec<ScanContext>,
    flat: Vec<Vec<f32>>,
}

/// What the baselines need from the points, in one pass over the scans: Scan Context as
/// published (sensor frame + 2 m) and as the Python port, Scan Context on our canonical frame,
/// and the unlevelled DEMs (for the ablation without canonicalisation).
fn baseline_inputs(inputs: &Inputs<'_>) -> Result<BaselineInputs, CloudError> {
    let Inputs { model, seq, dems, .. } = *inputs;
    let b = bar(seq.len() as u64, "scans for the baselines", "scans");
    let per_frame: Vec<(ScanContext, ScanContext, ScanContext, Vec<f32>)> = (0..seq.len())
        .into_par_iter()
        .map(|i| {
            let scan = seq.read_scan(i)?.cloud;
            let g = dems.ground[i].unwrap_or_default();
            let sc = ScanContext::from_sensor(&scan, REFERENCE_LIDAR_HEIGHT, MAX_RADIUS);
            let sc_python = ScanContext::from_sensor_python(&scan, REFERENCE_LIDAR_HEIGHT, MAX_RADIUS);
            let sc_canon = ScanContext::from_canonical(&scan, &Canonical::of(g), MAX_RADIUS);
            let flat = Dem::from_scan(&scan, &Canonical::unlevelled(g), model.config.dem).data;
            b.inc(1);
            Ok((sc, sc_python, sc_canon, flat))
        })
        .collect::<Result<_, CloudError>>()?;
    b.finish_and_clear();
    let n = per_frame.len();
    let mut out = BaselineInputs {
        sc: Vec::with_capacity(n),
        sc_python: Vec::with_capacity(n),
        sc_canon: Vec::with_capacity(n),
        flat: Vec::with_capacity(n),
    };
    for (sc, sc_python, sc_canon, dem) in per_frame {
        out.sc.push(sc);
        out.sc_python.push(sc_python);
        out.sc_canon.push(sc_canon);
        out.flat.push(dem);
    }
    Ok(out)
}

/// Loop detection: the model, MapClosures when its run is given, then (unless only ours)
/// Scan Context as published (C++ and the Python port) and on our canonical frame, and the
/// two ablations. Fills the report's place section and baselines.
fn run_place(
    inputs: &Inputs<'_>,
    config: &SequenceEvalConfig,
    peer: Option<&PeerRun>,
    report: &mut SequenceReport,
) -> Result<Vec<PlaceMethod>, SequenceEvalError> {
    let Inputs { model, seq, latents, poses, dems, .. } = *inputs;
    let cfg = &config.place;
    let present: Vec<bool> = dems.ground.iter().map(Option::is_some).collect();
    let device = Device::flex();
    let positions = plan_positions(poses);
    let yaws: Vec<f64> = poses.iter().map(|p| p.rotation.euler_angles().2).collect();
    let truth = Truth { positions: &positions, yaws: &yaws };
    let sanity = Sanity {
        oracle: (&evaluate_reference("oracle (true distances)", Reference::Oracle, &truth, cfg)).into(),
        shuffled: (&evaluate_reference("shuffled", Reference::Shuffled(2023), &truth, cfg)).into(),
    };
    let learned = |name, latents, align| {
        let scorer = LatentScorer { model, latents, present: &present, align, device: device.clone() };
        evaluate_learned(name, &scorer, &truth, cfg)
    };
    let ours = learned("findernet", latents, true);
    report.place = Some(PlaceSection { ours: (&ours).into(), protocol: *cfg, sanity });
    let mut methods = vec![PlaceMethod { file: "findernet", legend: "findernet", result: ours }];
    if let Some(peer) = peer {
        let mc = peer.evaluate(&truth, cfg)?;
        report.baselines.map_closures = Some((&mc).into());
        methods.push(PlaceMethod { file: "map_closures", legend: "MapClosures", result: mc });
    }
    if config.only_ours {
        return Ok(methods);
    }
    let BaselineInputs { sc: scs, sc_python: scs_python, sc_canon: scs_canon, flat } = baseline_inputs(inputs)?;
    let b = bar(seq.len() as u64, "encoding unlevelled DEMs", "DEMs");
    let flat_refs: Vec<&[f32]> = flat.iter().map(Vec::as_slice).collect();
    let flat_latents = wire(model, &encode_all(model, &flat_refs, &device, &b), config.bits);
    b.finish_and_clear();
    let started = std::time::Instant::now();
    let no_dyt = learned("findernet without DYT", latents, false);
    let no_canon = learned("findernet without canonicalisation", &flat_latents, true);
    let sc = evaluate_scancontext("Scan Context (as published: sensor frame)", scs, &truth, cfg);
    let sc_python =
        evaluate_scancontext("Scan Context, the authors' Python port (sensor frame)", scs_python, &truth, cfg);
    let sc_canon = evaluate_scancontext("Scan Context on our canonical frame", scs_canon, &truth, cfg);
    tracing::info!(seconds = started.elapsed().as_secs_f64(), "methods evaluated");
    let b = &mut report.baselines;
    (b.scancontext, b.scancontext_canonical) = (Some((&sc).into()), Some((&sc_canon).into()));
    b.scancontext_python = Some((&sc_python).into());
    (b.no_canonicalisation, b.no_dyt) = (Some((&no_canon).into()), Some((&no_dyt).into()));
    methods.extend([
        PlaceMethod { file: "scancontext", legend: "Scan Context", result: sc },
        PlaceMethod { file: "scancontext_python", legend: "Scan Context, Python port", result: sc_python },
        PlaceMethod { file: "scancontext_canonical", legend: "Scan Context, canonical frame", result: sc_canon },
        PlaceMethod { file: "no_canon", legend: "no canonicalisation", result: no_canon },
        PlaceMethod { file: "no_dyt", legend: "no DYT", result: no_dyt },
    ]);
    methods.extend(ablations::run_retrained(inputs, &flat, &truth, &present, config, &mut report.baselines));
    Ok(methods)
}

impl SequenceEval {
    /// Write `report.json`, each method's precision-recall curves (`pr_<method>.svg`) and
    /// their AP-FN curves in one figure (`pr_ap_fn.svg`) into `dir`.
    pub fn write(&self, dir: &Path) -> Result<(), SequenceEvalError> {
        let io = |path: &Path| {
            let path = path.display().to_string();
            move |source| SequenceEvalError::Write { path, source }
        };
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let json = serde_json::to_string_pretty(&self.report).expect("a report serialises") + "\n";
        let path = dir.join("report.json");
        std::fs::write(&path, json).map_err(io(&path))?;
        for m in &self.place {
            let path = dir.join(format!("pr_{}.svg", m.file));
            m.result.report.write_svg(&path).map_err(io(&path))?;
        }
        if self.place.len() > 1 {
            let curves: Vec<(&str, &PrCurve)> =
                self.place.iter().map(|m| (m.legend, &m.result.report.curve_fn)).collect();
            let path = dir.join("pr_ap_fn.svg");
            write_pr_svg(&path, &curves, "AP-FN (LCDNet protocol 2)").map_err(io(&path))?;
        }
        Ok(())
    }

    /// The terminal lines: the keyframe size, then each method's figures.
    pub fn text(&self) -> String {
        let (r, cfg) = (&self.report, &self.config.place);
        let mut lines =
            vec![format!("{} bits per latent code: {:.0} bytes per keyframe on average", r.bits, r.bytes_per_keyframe)];
        if !self.place.is_empty() {
            let p = &cfg.protocol;
            lines.push(format!(
                "{} frames of {}; top-1 protocols: queries >= {}, database < i - {}, loop within {} m; top-{} pre-filter",
                r.frames, r.sequence, p.min_query, p.exclude_recent, p.positive_radius, cfg.k
            ));
        }
        for m in &self.place {
            lines.push(m.result.report.summary());
            if let Some(y) = m.result.yaw_err_deg {
                lines.push(format!("    yaw error on true loops: median {:.2} deg, p95 {:.2} deg", y.median, y.p95));
            }
            if let Some(k) = m.result.recall_at_k {
                lines.push(format!("    pre-filter recall@{}: {k:.3}", cfg.k));
                if let (Some(a), Some(b)) = (m.result.key_recall_at_10, m.result.reranked_recall_at_10) {
                    lines.push(format!("    recall@10: key {a:.3}, re-ranked by the learned distance {b:.3}"));
                }
            }
        }
        if let Some(c) = &r.closure {
            let p = c.closure_protocol;
            lines.push(format!(
                "loop closure on the true loops of {} (success: TE <= {} m, RE <= {} deg):",
                r.sequence, p.success_te_m, p.success_re_deg
            ));
            lines.extend(self.closure.iter().map(ClosureResult::summary));
        }
        lines.join("\n")
    }
}
