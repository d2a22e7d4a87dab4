//! `findernet eval`: loop detection on a sequence never trained on, the model against
//! Scan Context and two ablations, on the same frames, under every protocol.

use std::path::Path;

use anyhow::{Context, Result};
use burn::prelude::*;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde_json::{Value, json};

use findernet::baseline::scancontext::{MAX_RADIUS, REFERENCE_LIDAR_HEIGHT, ScanContext};
use findernet::dem::Dem;
use findernet::eval::place::{
    LatentScorer, MethodResult, PlaceEvalConfig, Reference, Truth, evaluate_learned, evaluate_reference,
    evaluate_scancontext,
};
use findernet::eval::pr::{PrCurve, write_pr_svg};
use findernet::keynet::net::KeyNet;
use findernet::model::{FinderNet, latents_to_vecs};

use findernet::codec::QuantisedLatent;
use findernet::dataset::Sequence;
use findernet::demcache::DemSet;
use findernet::eval::closure::{SUCCESS_RE_DEG, SUCCESS_TE_M};

use crate::closure_cmd::{closure_json, evaluate_closure};
use crate::model_cmds::load_dems;

fn bar(len: usize, what: &str) -> ProgressBar {
    let b = ProgressBar::new(len as u64).with_style(
        ProgressStyle::with_template("{msg} {bar:40} {pos}/{len} [{elapsed_precise}]").expect("valid template"),
    );
    b.set_message(what.to_owned());
    b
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
fn wire(model: &FinderNet, latents: Vec<Vec<f32>>, bits: u8) -> Vec<Vec<f32>> {
    let c = &model.config;
    let shape = [c.latent_channels as u16, c.latent_side() as u16, c.latent_side() as u16];
    latents.iter().map(|l| QuantisedLatent::quantise_bits(l, shape, bits).dequantise()).collect()
}

fn method_json(r: &MethodResult) -> Value {
    json!({
        "ap_fp": r.report.ap_fp,
        "ap_fn": r.report.ap_fn,
        "ap_pairs": r.report.ap_pairs,
        "yaw_err_median_deg": r.yaw_err_deg.map(|s| s.median),
        "yaw_err_p95_deg": r.yaw_err_deg.map(|s| s.p95),
        "recall_at_k": r.recall_at_k,
        "gated_ap_uses_ground_truth": r.report.gated_ap,
        "gated_top1_ap_uses_ground_truth": r.report.gated_top1_ap,
        "queries": r.report.queries,
        "queries_with_loop": r.report.queries_with_loop,
    })
}

/// Which parts of the evaluation to run.
#[derive(Clone, Copy, Debug)]
pub struct EvalTasks {
    /// Loop detection (place recognition).
    pub place: bool,
    /// Loop closure (registration of the true loops).
    pub closure: bool,
    /// Register every n-th true loop.
    pub closure_step: usize,
    /// Bits per latent code on the wire.
    pub bits: u8,
    /// Only the method itself: no baselines or ablations (for rate-distortion sweeps).
    pub only_ours: bool,
}

/// What every part of the evaluation reads.
pub struct EvalData<'a> {
    /// The model.
    pub model: &'a FinderNet,
    /// The keypoint network of loop closure.
    pub keynet: &'a KeyNet,
    /// The sequence (scans and ground-truth poses).
    pub seq: &'a Sequence,
    /// Its DEMs and canonical frames.
    pub dems: &'a DemSet,
    /// Latents as encoded (float).
    pub float_latents: &'a [Vec<f32>],
    /// Latents after the wire quantisation.
    pub latents: &'a [Vec<f32>],
}

/// `findernet eval`.
pub fn run_eval(
    dir: &Path,
    model: &FinderNet,
    keynet: &KeyNet,
    out: Option<&Path>,
    as_json: bool,
    cfg: PlaceEvalConfig,
    tasks: EvalTasks,
) -> Result<()> {
    let device = Device::flex();
    let (seq, dems) = load_dems(dir, model.config.dem)?;
    seq.poses.as_ref().with_context(|| format!("{}: evaluation needs poses.txt (ground truth)", dir.display()))?;
    let b = bar(dems.len(), "encoding");
    let levelled: Vec<&[f32]> = (0..dems.len()).map(|i| dems.dem(i)).collect();
    // Every method that reads latents gets what the broker receives: 8-bit quantised.
    let float_latents = encode_all(model, &levelled, &device, &b);
    b.finish_and_clear();
    let latents = wire(model, float_latents.clone(), tasks.bits);
    // Bytes on the wire: every frame's whole keyframe message at this quantisation.
    let bytes: Vec<usize> = (0..dems.len())
        .into_par_iter()
        .map(|i| crate::closure_cmd::keyframe(model, &dems, &float_latents, tasks.bits, i).encode().len())
        .collect();
    let bytes_per_keyframe = bytes.iter().sum::<usize>() as f64 / bytes.len().max(1) as f64;
    let mut report = json!({
        "sequence": dir.display().to_string(),
        "frames": seq.len(),
        "bits": tasks.bits,
        "bytes_per_keyframe": bytes_per_keyframe,
        "baselines": {},
    });
    let mut lines =
        vec![format!("{} bits per latent code: {bytes_per_keyframe:.0} bytes per keyframe on average", tasks.bits)];
    let data = EvalData { model, keynet, seq: &seq, dems: &dems, float_latents: &float_latents, latents: &latents };
    if tasks.place {
        let place = run_place(&data, out, cfg, tasks, &mut lines)?;
        merge(&mut report, place);
    }
    if tasks.closure {
        let b = bar(0, "loop closure");
        let results = evaluate_closure(&data, &cfg.protocol, tasks, &b)?;
        b.finish_and_clear();
        let keys = [
            "findernet_closure",
            "closure_learned_no_fallback",
            "closure_classical_keypoints",
            "closure_no_refinement",
            "closure_uncompressed_dems",
            "icp",
        ];
        let mut closure = closure_json(&results[0]);
        closure["closure_protocol"] = json!({"success_te_m": SUCCESS_TE_M, "success_re_deg": SUCCESS_RE_DEG, "every_nth_true_loop": tasks.closure_step});
        closure["baselines"] =
            keys[1..].iter().zip(&results[1..]).map(|(k, r)| (k.to_string(), closure_json(r))).collect();
        merge(&mut report, closure);
        lines.push(format!(
            "loop closure on the true loops of {} (success: TE <= {SUCCESS_TE_M} m, RE <= {SUCCESS_RE_DEG} deg):",
            dir.display()
        ));
        lines.extend(results.iter().map(|r| r.summary()));
    }
    if let Some(out) = out {
        std::fs::create_dir_all(out).with_context(|| out.display().to_string())?;
        std::fs::write(out.join("report.json"), serde_json::to_string_pretty(&report)? + "\n")?;
    }
    if as_json {
        println!("{report}");
    } else {
        println!("{}", lines.join("\n"));
    }
    Ok(())
}

/// Merge the keys of `extra` into `report`, and its baselines into `report.baselines`.
fn merge(report: &mut Value, mut extra: Value) {
    if let (Some(Value::Object(b)), Some(Value::Object(into))) =
        (extra.get_mut("baselines").map(Value::take), report.get_mut("baselines"))
    {
        into.extend(b);
    }
    if let (Value::Object(e), Value::Object(r)) = (extra, report) {
        r.extend(e.into_iter().filter(|(k, _)| k != "baselines"));
    }
}

/// Scan Context as published, Scan Context on the canonical frame, unlevelled DEMs.
type BaselineInputs = (Vec<ScanContext>, Vec<ScanContext>, Vec<Vec<f32>>);

/// What the baselines need from the points, in one pass over the scans: Scan Context as
/// published (sensor frame + 2 m), Scan Context on our canonical frame, and the unlevelled
/// DEMs (for the ablation without canonicalisation).
fn baseline_inputs(data: &EvalData<'_>) -> Result<BaselineInputs> {
    let EvalData { model, seq, dems, .. } = *data;
    let b = bar(seq.len(), "scans for the baselines");
    let per_frame: Vec<(ScanContext, ScanContext, Vec<f32>)> = (0..seq.len())
        .into_par_iter()
        .map(|i| {
            let scan = seq.read_scan(i)?.cloud;
            let c = dems.canon[i];
            let sc = ScanContext::from_sensor(&scan, REFERENCE_LIDAR_HEIGHT, MAX_RADIUS);
            let sc_canon = ScanContext::from_canonical(&scan, &c.canonical(), MAX_RADIUS);
            let flat = Dem::from_scan(&scan, &c.unlevelled(), model.config.dem).data;
            b.inc(1);
            Ok((sc, sc_canon, flat))
        })
        .collect::<Result<_, findernet::cloud::CloudError>>()?;
    b.finish_and_clear();
    let mut out = (Vec::with_capacity(per_frame.len()), Vec::with_capacity(per_frame.len()), Vec::new());
    for (sc, sc_canon, dem) in per_frame {
        out.0.push(sc);
        out.1.push(sc_canon);
        out.2.push(dem);
    }
    Ok(out)
}

/// Each method's precision-recall curves, and their AP-FN curves in one figure.
fn write_place_figures(out: &Path, methods: &[(&str, &str, &MethodResult)]) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| out.display().to_string())?;
    for (file, _, r) in methods {
        r.report.write_svg(&out.join(format!("pr_{file}.svg")))?;
    }
    let curves: Vec<(&str, &PrCurve)> = methods.iter().map(|(_, legend, r)| (*legend, &r.report.curve_fn)).collect();
    write_pr_svg(&out.join("pr_ap_fn.svg"), &curves, "AP-FN (LCDNet protocol 2)")?;
    Ok(())
}

/// The terminal lines of loop detection: the protocol, then each method's figures.
fn place_lines(
    lines: &mut Vec<String>,
    seq: &Sequence,
    cfg: &PlaceEvalConfig,
    methods: &[(&str, &str, &MethodResult)],
) {
    let dir = &seq.root;
    lines.push(format!(
        "{} frames of {}; top-1 protocols: queries >= {}, database < i - {}, loop within {} m; top-{} pre-filter",
        seq.len(),
        dir.display(),
        cfg.protocol.min_query,
        cfg.protocol.exclude_recent,
        cfg.protocol.positive_radius,
        cfg.k
    ));
    for (_, _, r) in methods {
        lines.push(r.report.summary());
        if let Some(y) = r.yaw_err_deg {
            lines.push(format!("    yaw error on true loops: median {:.2} deg, p95 {:.2} deg", y.median, y.p95));
        }
        if let Some(k) = r.recall_at_k {
            lines.push(format!("    pre-filter recall@{}: {:.3}", cfg.k, k));
        }
    }
}

/// Loop detection: the model, Scan Context (as published and on our canonical frame) and
/// the two ablations; returns the JSON part and pushes the terminal lines.
fn run_place(
    data: &EvalData<'_>,
    out: Option<&Path>,
    cfg: PlaceEvalConfig,
    tasks: EvalTasks,
    lines: &mut Vec<String>,
) -> Result<Value> {
    let EvalData { model, seq, latents, .. } = *data;
    let device = Device::flex();
    let poses = seq.poses.as_ref().expect("checked by run_eval");
    let positions: Vec<_> = poses.iter().map(|p| p.translation.vector).collect();
    let yaws: Vec<f64> = poses.iter().map(|p| p.rotation.euler_angles().2).collect();
    let truth = Truth { positions: &positions, yaws: &yaws };
    // The evaluation's own check: the oracle must score 1, the shuffled ranking the base rate.
    let sanity = json!({
        "oracle": method_json(&evaluate_reference("oracle (true distances)", Reference::Oracle, &truth, &cfg)),
        "shuffled": method_json(&evaluate_reference("shuffled", Reference::Shuffled(2023), &truth, &cfg)),
    });
    let ours = evaluate_learned(
        "findernet",
        &LatentScorer { model, latents, align: true, device: device.clone() },
        &truth,
        &cfg,
    );
    if tasks.only_ours {
        let mut report = method_json(&ours);
        report["protocol"] = json!(cfg);
        report["sanity"] = sanity;
        lines.push(ours.report.summary());
        return Ok(report);
    }

    let (scs, scs_canon, flat) = baseline_inputs(data)?;
    let b = bar(seq.len(), "encoding unlevelled DEMs");
    let flat_refs: Vec<&[f32]> = flat.iter().map(Vec::as_slice).collect();
    let flat_latents = wire(model, encode_all(model, &flat_refs, &device, &b), tasks.bits);
    b.finish_and_clear();

    let started = std::time::Instant::now();
    let no_dyt = evaluate_learned(
        "findernet without DYT",
        &LatentScorer { model, latents, align: false, device: device.clone() },
        &truth,
        &cfg,
    );
    let no_canon = evaluate_learned(
        "findernet without canonicalisation",
        &LatentScorer { model, latents: &flat_latents, align: true, device },
        &truth,
        &cfg,
    );
    let sc = evaluate_scancontext("Scan Context (as published: sensor frame)", scs, &truth, &cfg);
    let sc_canon = evaluate_scancontext("Scan Context on our canonical frame", scs_canon, &truth, &cfg);
    tracing::info!(seconds = started.elapsed().as_secs_f64(), "methods evaluated");

    let mut report = method_json(&ours);
    report["protocol"] = json!(cfg);
    report["sanity"] = sanity;
    report["baselines"] = json!({
        "scancontext": method_json(&sc),
        "scancontext_canonical": method_json(&sc_canon),
        "no_canonicalisation": method_json(&no_canon),
        "no_dyt": method_json(&no_dyt),
    });
    // (file name, legend, result)
    let methods = [
        ("findernet", "findernet", &ours),
        ("scancontext", "Scan Context", &sc),
        ("scancontext_canonical", "Scan Context, canonical frame", &sc_canon),
        ("no_canon", "no canonicalisation", &no_canon),
        ("no_dyt", "no DYT", &no_dyt),
    ];
    if let Some(out) = out {
        write_place_figures(out, &methods)?;
    }
    place_lines(lines, seq, &cfg, &methods);
    Ok(report)
}
