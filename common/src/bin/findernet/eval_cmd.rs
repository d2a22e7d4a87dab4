//! `findernet eval`: loop detection on a sequence never trained on, the model against
//! Scan Context and two ablations, on the same frames, under every protocol.

use std::path::Path;

use anyhow::{Context, Result};
use burn::prelude::*;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde_json::{Value, json};

use findernet::baseline::scancontext::{MAX_RADIUS, ScanContext};
use findernet::dem::Dem;
use findernet::eval::place::{
    LatentScorer, MethodResult, PlaceEvalConfig, Truth, evaluate_learned, evaluate_scancontext,
};
use findernet::eval::pr::write_pr_svg;
use findernet::model::{FinderNet, latents_to_vecs};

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

/// `findernet eval`.
pub fn run_eval(dir: &Path, model: &FinderNet, out: Option<&Path>, as_json: bool, cfg: PlaceEvalConfig) -> Result<()> {
    let device = Device::flex();
    let (seq, dems) = load_dems(dir, model.config.dem)?;
    let poses =
        seq.poses.as_ref().with_context(|| format!("{}: evaluation needs poses.txt (ground truth)", dir.display()))?;
    let positions: Vec<_> = poses.iter().map(|p| p.translation.vector).collect();
    let yaws: Vec<f64> = poses.iter().map(|p| p.rotation.euler_angles().2).collect();
    let truth = Truth { positions: &positions, yaws: &yaws };

    // One pass over the scans for what needs points: Scan Context and the unlevelled DEMs.
    let b = bar(seq.len(), "scans for the baselines");
    let per_frame: Vec<(ScanContext, Vec<f32>)> = (0..seq.len())
        .into_par_iter()
        .map(|i| {
            let scan = seq.read_scan(i)?.cloud;
            let c = dems.canon[i];
            let sc = ScanContext::from_canonical(&scan, &c.canonical(), MAX_RADIUS);
            let flat = Dem::from_scan(&scan, &c.unlevelled(), model.config.dem).data;
            b.inc(1);
            Ok((sc, flat))
        })
        .collect::<Result<_, findernet::cloud::CloudError>>()?;
    b.finish_and_clear();
    let (scs, flat): (Vec<ScanContext>, Vec<Vec<f32>>) = per_frame.into_iter().unzip();

    let b = bar(2 * seq.len(), "encoding");
    let levelled: Vec<&[f32]> = (0..dems.len()).map(|i| dems.dem(i)).collect();
    let latents = encode_all(model, &levelled, &device, &b);
    let flat_refs: Vec<&[f32]> = flat.iter().map(Vec::as_slice).collect();
    let flat_latents = encode_all(model, &flat_refs, &device, &b);
    b.finish_and_clear();

    let started = std::time::Instant::now();
    let ours = evaluate_learned(
        "findernet",
        &LatentScorer { model, latents: &latents, align: true, device: device.clone() },
        &truth,
        &cfg,
    );
    let no_dyt = evaluate_learned(
        "findernet without DYT",
        &LatentScorer { model, latents: &latents, align: false, device: device.clone() },
        &truth,
        &cfg,
    );
    let no_canon = evaluate_learned(
        "findernet without canonicalisation",
        &LatentScorer { model, latents: &flat_latents, align: true, device },
        &truth,
        &cfg,
    );
    let sc = evaluate_scancontext("Scan Context", scs, &truth, &cfg);
    tracing::info!(seconds = started.elapsed().as_secs_f64(), "methods evaluated");

    let mut report = method_json(&ours);
    report["sequence"] = json!(dir.display().to_string());
    report["frames"] = json!(seq.len());
    report["protocol"] = json!(cfg);
    report["baselines"] = json!({
        "scancontext": method_json(&sc),
        "no_canonicalisation": method_json(&no_canon),
        "no_dyt": method_json(&no_dyt),
    });
    if let Some(out) = out {
        std::fs::create_dir_all(out).with_context(|| out.display().to_string())?;
        for (file, r) in [("findernet", &ours), ("no_dyt", &no_dyt), ("no_canon", &no_canon), ("scancontext", &sc)] {
            r.report.write_svg(&out.join(format!("pr_{file}.svg")))?;
        }
        let curves = [
            ("findernet", &ours.report.curve_fn),
            ("Scan Context", &sc.report.curve_fn),
            ("no canonicalisation", &no_canon.report.curve_fn),
            ("no DYT", &no_dyt.report.curve_fn),
        ];
        write_pr_svg(&out.join("pr_ap_fn.svg"), &curves, "AP-FN (LCDNet protocol 2)")?;
        std::fs::write(out.join("report.json"), serde_json::to_string_pretty(&report)? + "\n")?;
    }
    if as_json {
        println!("{report}");
        return Ok(());
    }
    println!(
        "{} frames of {}; top-1 protocols: queries >= {}, database < i - {}, loop within {} m; top-{} pre-filter",
        seq.len(),
        dir.display(),
        cfg.protocol.min_query,
        cfg.protocol.exclude_recent,
        cfg.protocol.positive_radius,
        cfg.k
    );
    for r in [&ours, &sc, &no_canon, &no_dyt] {
        println!("{}", r.report.summary());
        if let Some(y) = r.yaw_err_deg {
            println!("    yaw error on true loops: median {:.2} deg, p95 {:.2} deg", y.median, y.p95);
        }
        if let Some(k) = r.recall_at_k {
            println!("    pre-filter recall@{}: {:.3}", cfg.k, k);
        }
    }
    Ok(())
}
