//! `findernet register`: the 6-DOF transform between two scans computed from their
//! keyframes alone (as the broker does), optionally checked against a known transform.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use burn::prelude::*;
use nalgebra::Isometry3;
use serde_json::json;

use findernet::baseline::icp::{IcpConfig, IcpResult, icp};
use findernet::cloud::CloudFormat;
use findernet::cloud::poses::read_transform;
use findernet::codec::Keyframe;
use findernet::dem::{Dem, DemConfig};
use findernet::keynet::net::KeyNet;
use findernet::model::{FinderNet, latent_tensor};
use findernet::pipeline::keyframe_of;
use findernet::register::se3::errors;
use findernet::register::spectral::{PolarSpectrum, spectral_yaws};
use findernet::register::{Keypoints, RegisterConfig, Registration, Timings, decode_dems, register_keyframes};

use crate::scan_cmds::load;

/// What `findernet register` was asked to do.
pub struct RegisterArgs {
    /// Reference scan (its frame is the target).
    pub a: PathBuf,
    /// Scan mapped into a's frame.
    pub b: PathBuf,
    /// Forced format of both scans.
    pub format: Option<CloudFormat>,
    /// A known `T_ab` (12 or 16 numbers) to report errors against.
    pub truth: Option<PathBuf>,
    /// Write the DEMs and decoded DEMs of both scans as PNG here.
    pub dump: Option<PathBuf>,
    /// Bits per latent code in the keyframes.
    pub bits: u8,
    /// Also refine with point-to-plane ICP on the raw clouds, started from the result.
    pub refine: bool,
    /// Repeat the registration this many times and report the median timings.
    pub repeat: usize,
    /// Print JSON.
    pub json: bool,
}

fn row_major(t: &Isometry3<f64>) -> Vec<f64> {
    let m = t.to_homogeneous();
    (0..4).flat_map(|r| (0..4).map(move |c| m[(r, c)])).collect()
}

/// The two scans as the broker would get them: keyframes after a trip through the wire
/// format (with their sizes), and the DEMs and clouds they were made of.
struct Encoded {
    keyframes: Vec<(Keyframe, usize)>,
    dems: Vec<Dem>,
    clouds: Vec<findernet::cloud::PointCloud>,
    encode_ms: f64,
}

fn encode_both(model: &FinderNet, args: &RegisterArgs, device: &Device) -> Result<Encoded> {
    let started = Instant::now();
    let (mut keyframes, mut dems, mut clouds) = (Vec::new(), Vec::new(), Vec::new());
    for path in [&args.a, &args.b] {
        let cloud = load(path, args.format)?.cloud;
        let (kf, dem) = keyframe_of(model, &cloud, args.bits, device).with_context(|| path.display().to_string())?;
        let wire = kf.encode();
        keyframes.push((Keyframe::decode(&wire).context("keyframe round trip")?, wire.len()));
        dems.push(dem);
        clouds.push(cloud);
    }
    Ok(Encoded { keyframes, dems, clouds, encode_ms: started.elapsed().as_secs_f64() * 1e3 })
}

/// Register b onto a `repeat` times; the first result with the median timings.
fn register_repeated(
    model: &FinderNet,
    keypoints: Keypoints,
    args: &RegisterArgs,
    cfg: &RegisterConfig,
    (ka, kb): (&Keyframe, &Keyframe),
    device: &Device,
) -> Result<(Registration, usize)> {
    let mut runs = Vec::with_capacity(args.repeat.max(1));
    for _ in 0..args.repeat.max(1) {
        let r = register_keyframes(model, ka, kb, cfg, keypoints, device)
            .with_context(|| format!("registering {} onto {}", args.b.display(), args.a.display()))?;
        runs.push(r);
    }
    let median = |f: fn(&Timings) -> f64| {
        let mut v: Vec<f64> = runs.iter().map(|r| f(&r.timings)).collect();
        findernet::eval::stats::quantile(&mut v, 0.5)
    };
    let mut reg = runs[0];
    reg.timings = Timings {
        decode: median(|t| t.decode),
        dyt: median(|t| t.dyt),
        planar: median(|t| t.planar),
        total: median(|t| t.total),
    };
    Ok((reg, runs.len()))
}

/// Point-to-plane ICP on the raw clouds, started from `start`, and its time (ms).
fn refine(enc: &Encoded, start: Isometry3<f64>) -> Result<(IcpResult, f64)> {
    let t = Instant::now();
    let r = icp(&enc.clouds[1], &enc.clouds[0], start, &IcpConfig::default())
        .with_context(|| "ICP refinement: too few points or a degenerate scene")?;
    Ok((r, t.elapsed().as_secs_f64() * 1e3))
}

/// TE (m), RE about z only and RE (degrees) against a known transform.
type Errors = (f64, f64, f64);

/// Everything `findernet register` reports.
struct Outcome<'a> {
    reg: Registration,
    runs: usize,
    distance: f32,
    /// The DYT's estimate (degrees); the registration's seed may be another yaw of the search.
    dyt_yaw_deg: f32,
    enc: &'a Encoded,
    err: Option<Errors>,
    refined: Option<(IcpResult, f64)>,
    refined_err: Option<Errors>,
}

/// `findernet register`.
pub fn run_register(
    model: &FinderNet,
    keynet: Option<&KeyNet>,
    args: &RegisterArgs,
    cfg: &RegisterConfig,
) -> Result<()> {
    let device = Device::flex();
    let keypoints = keynet.map_or(Keypoints::Classical, Keypoints::Learned);
    let enc = encode_both(model, args, &device)?;
    let (ka, kb) = (&enc.keyframes[0].0, &enc.keyframes[1].0);
    let (la, lb) = (ka.latent.dequantise(), kb.latent.dequantise());
    let c = &model.config;
    let (qa, qb) = (latent_tensor(c, &[&la], &device), latent_tensor(c, &[&lb], &device));
    let dyt_yaw_deg = model.yaw(qa.clone(), qb.clone()).radians()[0].to_degrees();
    let distance = model.pair(qa, qb).distance.into_data().try_into_vec::<f32>().expect("f32 distance")[0];
    // The spectral yaws the search adds (of the decoded DEMs, as the registration computes them).
    let spectral_yaws_deg: Vec<f32> = if cfg.spectral_peaks > 0 {
        let grids = decode_dems(model, &[&la, &lb]);
        let (sa, sb) = (PolarSpectrum::of(&grids[0]), PolarSpectrum::of(&grids[1]));
        spectral_yaws(&sa, &sb, cfg.spectral_peaks).iter().map(|y| y.to_degrees()).collect()
    } else {
        Vec::new()
    };
    let search = json!({"hypotheses": cfg.yaw_hypotheses, "fan_steps": cfg.yaw_fan_steps, "fan_deg": cfg.yaw_fan_deg,
        "spectral_peaks": cfg.spectral_peaks, "spectral_yaws_deg": spectral_yaws_deg});
    // The pictures are written whether or not the registration succeeds.
    if let Some(dir) = &args.dump {
        dump(dir, model, &enc.dems, &[&la, &lb])?;
    }
    let (reg, runs) = match register_repeated(model, keypoints, args, cfg, (ka, kb), &device) {
        Ok(r) => r,
        Err(e) => {
            let reason = e.root_cause().to_string();
            if args.json {
                let bytes = [enc.keyframes[0].1, enc.keyframes[1].1];
                println!(
                    "{}",
                    json!({"registered": false, "reason": reason, "distance": distance, "dyt_yaw_deg": dyt_yaw_deg,
                        "keyframe_bytes": bytes, "yaw_search": search})
                );
            } else {
                println!("not registered: {reason}; DYT yaw {dyt_yaw_deg:.2} deg, loop distance {distance:.3}");
            }
            return Err(e);
        }
    };
    let truth = args.truth.as_deref().map(read_transform).transpose()?;
    // The swarm case has no raw clouds; here they are at hand, so ICP may polish the result.
    let refined = if args.refine { Some(refine(&enc, reg.transform)?) } else { None };
    let out = Outcome {
        err: truth.map(|t| errors(&reg.transform, &t)),
        refined_err: refined.as_ref().and_then(|(r, _)| truth.map(|t| errors(&r.transform, &t))),
        reg,
        runs,
        distance,
        dyt_yaw_deg,
        enc: &enc,
        refined,
    };
    if args.json {
        println!("{}", json_report(&out, search));
    } else {
        print_text(&out, args);
    }
    Ok(())
}

fn with_errors(v: &mut serde_json::Value, err: Option<Errors>) {
    if let Some((te, re_yaw, re)) = err {
        v["te_m"] = json!(te);
        v["re_yaw_deg"] = json!(re_yaw);
        v["re_deg"] = json!(re);
    }
}

/// The report of a registration; `yaw_search` is the search it ran with.
fn json_report(o: &Outcome, yaw_search: serde_json::Value) -> serde_json::Value {
    let (reg, p) = (&o.reg, &o.reg.planar);
    let mut out = json!({
        "registered": true,
        "transform": row_major(&reg.transform),
        "yaw_deg": p.motion.yaw.to_degrees(),
        "dyt_yaw_deg": o.dyt_yaw_deg,
        "seed_yaw_deg": reg.dyt_yaw.to_degrees(),
        "translation_2d_m": p.motion.t,
        "inliers": p.inliers,
        "keypoint_method": p.method,
        "matches": p.matches,
        "keypoints": p.keypoints,
        "distance": o.distance,
        "yaw_search": yaw_search,
        "keyframe_bytes": [o.enc.keyframes[0].1, o.enc.keyframes[1].1],
        "timings_ms": {
            "encode_both_scans": o.enc.encode_ms,
            "decode": reg.timings.decode,
            "dyt": reg.timings.dyt,
            "keypoints_ransac_refine": reg.timings.planar,
            "register_total": reg.timings.total,
            "runs": o.runs,
        },
    });
    with_errors(&mut out, o.err);
    if let Some((r, ms)) = &o.refined {
        out["refined"] = json!({
            "transform": row_major(&r.transform),
            "icp_iterations": r.iterations,
            "icp_correspondences": r.correspondences,
            "icp_ms": ms,
        });
        with_errors(&mut out["refined"], o.refined_err);
    }
    out
}

fn print_matrix(t: &Isometry3<f64>) {
    for row in row_major(t).chunks(4) {
        println!("  {:>10.5} {:>10.5} {:>10.5} {:>10.5}", row[0], row[1], row[2], row[3]);
    }
}

fn print_text(o: &Outcome, args: &RegisterArgs) {
    let (reg, p) = (&o.reg, &o.reg.planar);
    println!("T_ab (maps points of {} into {}):", args.b.display(), args.a.display());
    print_matrix(&reg.transform);
    println!(
        "planar yaw {:.2} deg (DYT {:.2} deg, seeded from {:.2} deg), {} inliers of {} matches ({} / {} keypoints), loop distance {:.3}",
        p.motion.yaw.to_degrees(),
        o.dyt_yaw_deg,
        reg.dyt_yaw.to_degrees(),
        p.inliers,
        p.matches,
        p.keypoints[0],
        p.keypoints[1],
        o.distance
    );
    let t = &reg.timings;
    println!(
        "registration from the keyframes: {:.1} ms (decode {:.1}, DYT {:.1}, keypoints + RANSAC + refinement {:.1}; median of {} runs); keyframes {} and {} bytes",
        t.total, t.decode, t.dyt, t.planar, o.runs, o.enc.keyframes[0].1, o.enc.keyframes[1].1
    );
    if let Some((te, re_yaw, re)) = o.err {
        println!("against the given transform: TE {te:.3} m, RE {re:.3} deg (yaw only {re_yaw:.3} deg)");
    }
    if let Some((r, ms)) = &o.refined {
        println!("refined by ICP on the raw clouds ({} iterations, {ms:.1} ms):", r.iterations);
        print_matrix(&r.transform);
        if let Some((te, re_yaw, re)) = o.refined_err {
            println!("refined, against the given transform: TE {te:.3} m, RE {re:.3} deg (yaw only {re_yaw:.3} deg)");
        }
    }
}

/// DEM, decoded DEM (what the broker sees) for both scans, 10 m full scale.
fn dump(dir: &Path, model: &FinderNet, dems: &[Dem], latents: &[&[f32]]) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| dir.display().to_string())?;
    let decoded = decode_dems(model, latents);
    for (k, (dem, dec)) in dems.iter().zip(&decoded).enumerate() {
        let name = ["a", "b"][k];
        dem.write_png_scaled(&dir.join(format!("{name}_dem.png")), 10.0)?;
        let cfg: DemConfig = model.config.dem;
        Dem { config: cfg, data: dec.data.clone() }.write_png_scaled(&dir.join(format!("{name}_decoded.png")), 10.0)?;
    }
    Ok(())
}
