//! The commands that work on single scans and the canonicaliser evaluation.

use std::path::Path;

use anyhow::{Context, Result, bail};
use serde_json::json;

use findernet::bag::{BagSequence, BagTopics, summarise};
use findernet::canon::{CanonConfig, canonicalise};
use findernet::cloud::{CloudFormat, LoadedCloud, read_cloud, read_cloud_as};
use findernet::dataset::Sequence;
use findernet::dem::{Dem, DemConfig};
use findernet::eval::canon::evaluate_canon;

/// Read a scan, refusing one without finite points.
pub fn load(path: &Path, format: Option<CloudFormat>) -> Result<LoadedCloud> {
    let loaded = match format {
        Some(f) => read_cloud_as(path, f)?,
        None => read_cloud(path)?,
    };
    if loaded.cloud.is_empty() {
        bail!("{}: the scan has no finite points ({} dropped as NaN/inf)", path.display(), loaded.dropped_non_finite);
    }
    Ok(loaded)
}

/// `findernet canon`.
pub fn canon(path: &Path, format: Option<CloudFormat>, as_json: bool) -> Result<()> {
    let loaded = load(path, format)?;
    let c = canonicalise(&loaded.cloud).with_context(|| path.display().to_string())?;
    if as_json {
        println!(
            "{}",
            json!({
                "roll_deg": c.ground.roll.to_degrees(),
                "pitch_deg": c.ground.pitch.to_degrees(),
                "ground_height_m": c.ground.height,
                "inliers": c.inliers,
                "coarse_roll_deg": c.coarse_roll.to_degrees(),
                "coarse_pitch_deg": c.coarse_pitch.to_degrees(),
                "points": loaded.cloud.len(),
            })
        );
    } else {
        println!(
            "roll            {:8.3} deg  (closed form {:.3})",
            c.ground.roll.to_degrees(),
            c.coarse_roll.to_degrees()
        );
        println!(
            "pitch           {:8.3} deg  (closed form {:.3})",
            c.ground.pitch.to_degrees(),
            c.coarse_pitch.to_degrees()
        );
        println!("ground height   {:8.3} m    (sensor above the ground plane)", c.ground.height);
        println!("ground inliers  {:8}", c.inliers);
    }
    Ok(())
}

/// `findernet dem`.
pub fn dem(
    path: &Path,
    format: Option<CloudFormat>,
    out: &Path,
    raw: Option<&Path>,
    cfg: DemConfig,
    png_scale: f32,
    as_json: bool,
) -> Result<()> {
    if cfg.cells == 0 || cfg.cells > 4096 || cfg.resolution.is_nan() || cfg.resolution <= 0.0 {
        bail!("--cells must be 1 to 4096 and --resolution a positive number of metres");
    }
    if png_scale.is_nan() || png_scale <= 0.0 {
        bail!("--png-scale must be a positive number of metres");
    }
    let loaded = load(path, format)?;
    let c = canonicalise(&loaded.cloud).with_context(|| path.display().to_string())?;
    let dem = Dem::from_scan(&loaded.cloud, &c, cfg);
    dem.write_png_scaled(out, png_scale)?;
    if let Some(raw) = raw {
        dem.write_raw_f32(raw)?;
    }
    let max = dem.data.iter().cloned().fold(0.0f32, f32::max);
    if as_json {
        println!(
            "{}",
            json!({
                "png": out.display().to_string(),
                "raw": raw.map(|r| r.display().to_string()),
                "cells": cfg.cells,
                "resolution_m": cfg.resolution,
                "occupied_cells": dem.occupied(),
                "max_height_m": max,
                "roll_deg": c.ground.roll.to_degrees(),
                "pitch_deg": c.ground.pitch.to_degrees(),
                "ground_height_m": c.ground.height,
            })
        );
    } else {
        println!(
            "wrote {} ({}x{} cells of {} m; {} occupied; highest {max:.2} m)",
            out.display(),
            cfg.cells,
            cfg.cells,
            cfg.resolution,
            dem.occupied(),
        );
    }
    Ok(())
}

/// Whether `path` names a ROS 2 bag.
fn is_bag(path: &Path) -> bool {
    path.extension().is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
}

/// `findernet inspect`: a scan file; a bag's topics; or one scan of a bag's topic.
pub fn inspect(path: &Path, format: Option<CloudFormat>, bag: &BagPick, as_json: bool) -> Result<()> {
    if !is_bag(path) || format.is_some() {
        return print_cloud(&path.display().to_string(), &load(path, format)?, as_json);
    }
    let Some(frame) = bag.frame else { return print_topics(path, as_json) };
    let seq = BagSequence::open(path, &BagTopics { points: bag.topic.clone(), odometry: None })?;
    let loaded = seq.read_scan(frame)?;
    if loaded.cloud.is_empty() {
        bail!("{}: scan {frame} of {} has no finite points", path.display(), seq.topic);
    }
    print_cloud(&format!("{} {} scan {frame}", path.display(), seq.topic), &loaded, as_json)
}

/// Which scan of a bag `findernet inspect` looks at.
pub struct BagPick {
    /// The point-cloud topic (the bag's only one when not given).
    pub topic: Option<String>,
    /// The scan; none lists the topics.
    pub frame: Option<usize>,
}

/// A bag's topics with their types, counts and rates; the damage that cut the count short.
fn print_topics(path: &Path, as_json: bool) -> Result<()> {
    let (topics, damage) = summarise(findernet::bag::open(path)?);
    let damage = damage.map(|e| e.to_string());
    if as_json {
        let list: Vec<_> = topics
            .iter()
            .map(|t| {
                let mut v = serde_json::to_value(t).expect("a topic serialises");
                v["rate_hz"] = json!(t.rate_hz());
                v
            })
            .collect();
        println!("{}", json!({"bag": path.display().to_string(), "topics": list, "damage": damage}));
        return Ok(());
    }
    println!("{}: {} topics", path.display(), topics.len());
    println!("{:<28} {:<34} {:>9} {:>9} {:>9}", "topic", "type", "messages", "rate Hz", "span s");
    for t in &topics {
        let rate = t.rate_hz().map_or("-".to_string(), |r| format!("{r:.2}"));
        let span = (t.last_ns - t.first_ns) as f64 * 1e-9;
        let kind =
            if t.channel.schema.is_empty() { t.channel.message_encoding.clone() } else { t.channel.schema.clone() };
        println!("{:<28} {:<34} {:>9} {:>9} {:>9.1}", t.channel.topic, kind, t.messages, rate, span);
    }
    if let Some(d) = damage {
        println!("the bag ends early (counts are of the messages before): {d}");
    }
    Ok(())
}

/// Point counts, extent, ranges and dropped points of one scan.
fn print_cloud(label: &str, loaded: &LoadedCloud, as_json: bool) -> Result<()> {
    let pts = &loaded.cloud.points;
    let mut lo = [f32::INFINITY; 4];
    let mut hi = [f32::NEG_INFINITY; 4];
    let mut ranges: Vec<f32> = Vec::with_capacity(pts.len());
    for p in pts {
        for (k, v) in [p.x, p.y, p.z, p.intensity].into_iter().enumerate() {
            lo[k] = lo[k].min(v);
            hi[k] = hi[k].max(v);
        }
        ranges.push(p.range());
    }
    ranges.sort_by(f32::total_cmp);
    let median = ranges[ranges.len() / 2];
    let (rmin, rmax) = (ranges[0], ranges[ranges.len() - 1]);
    if as_json {
        println!(
            "{}",
            json!({
                "format": loaded.format,
                "points": pts.len(),
                "dropped_non_finite": loaded.dropped_non_finite,
                "min": [lo[0], lo[1], lo[2]],
                "max": [hi[0], hi[1], hi[2]],
                "intensity": [lo[3], hi[3]],
                "range_m": {"min": rmin, "median": median, "max": rmax},
            })
        );
    } else {
        println!("{label} ({:?})", loaded.format);
        println!("points        {}", pts.len());
        println!("dropped       {} (NaN or infinite)", loaded.dropped_non_finite);
        println!("x             {:9.2} .. {:9.2} m", lo[0], hi[0]);
        println!("y             {:9.2} .. {:9.2} m", lo[1], hi[1]);
        println!("z             {:9.2} .. {:9.2} m", lo[2], hi[2]);
        println!("range         {rmin:9.2} .. {rmax:9.2} m (median {median:.2})");
        println!("intensity     {:9.3} .. {:9.3}", lo[3], hi[3]);
    }
    Ok(())
}

/// `findernet canon-eval`.
pub fn canon_eval(dir: &Path, stride: usize, limit: usize, as_json: bool) -> Result<()> {
    let seq = Sequence::open(dir)?;
    let n = seq.len().div_ceil(stride.max(1)).min(limit);
    let bar = findernet::progress::bar(n as u64, "canonicalising", "scans");
    let report = evaluate_canon(&seq, &CanonConfig::default(), stride, limit, &|| bar.inc(1))?;
    bar.finish_and_clear();
    if as_json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    println!(
        "canonicaliser on {} frames of {} (max true tilt {:.1} deg)",
        report.frames,
        dir.display(),
        report.max_true_tilt_deg
    );
    println!("failures: {}", report.failures.len());
    for (f, e) in report.failures.iter().take(5) {
        println!("  frame {f}: {e}");
    }
    println!("{:<26} {:>8} {:>8} {:>8} {:>8}", "error (deg)", "median", "p95", "mean", "max");
    for (name, s) in [
        ("roll, refined", &report.roll_err_deg),
        ("pitch, refined", &report.pitch_err_deg),
        ("roll, closed form only", &report.coarse_roll_err_deg),
        ("pitch, closed form only", &report.coarse_pitch_err_deg),
    ] {
        println!("{name:<26} {:8.3} {:8.3} {:8.3} {:8.3}", s.median, s.p95, s.mean, s.max);
    }
    Ok(())
}
