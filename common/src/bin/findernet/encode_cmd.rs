//! `findernet encode`: the keyframe an agent would send for one scan.

use std::path::Path;

use anyhow::{Context, Result};
use burn::prelude::*;
use serde_json::json;

use findernet::canon::canonicalise;
use findernet::cloud::CloudFormat;
use findernet::codec::{Keyframe, QuantisedLatent};
use findernet::dem::Dem;
use findernet::model::{FinderNet, latents_to_vecs};

use crate::scan_cmds::load;

/// Canonicalise, build the DEM, encode, quantise and frame one scan.
pub fn keyframe_of(model: &FinderNet, cloud: &findernet::cloud::PointCloud, device: &Device) -> Result<Keyframe> {
    let c = canonicalise(cloud)?;
    let dem = Dem::from_scan(cloud, &c, model.config.dem);
    let latent = latents_to_vecs(model.encode(model.dem_tensor(&[&dem.data], device))).swap_remove(0);
    let side = model.config.latent_side() as u16;
    Ok(Keyframe {
        agent: 0,
        seq: 0,
        stamp_ns: 0,
        odometry: None,
        roll: c.roll as f32,
        pitch: c.pitch as f32,
        ground_height: c.ground_height as f32,
        latent: QuantisedLatent::quantise(&latent, [model.config.latent_channels as u16, side, side]),
    })
}

/// `findernet encode`.
pub fn run_encode(
    path: &Path,
    format: Option<CloudFormat>,
    model: &FinderNet,
    out: Option<&Path>,
    as_json: bool,
) -> Result<()> {
    let device = Device::flex();
    let loaded = load(path, format)?;
    let kf = keyframe_of(model, &loaded.cloud, &device).with_context(|| path.display().to_string())?;
    let bytes = kf.encode();
    let raw = loaded.cloud.len() * 16;
    if let Some(out) = out {
        std::fs::write(out, &bytes).with_context(|| out.display().to_string())?;
    }
    let ratio = raw as f64 / bytes.len() as f64;
    if as_json {
        println!(
            "{}",
            json!({"bytes": bytes.len(), "raw_bytes": raw, "ratio": ratio, "points": loaded.cloud.len(), "latent_shape": kf.latent.shape, "output": out.map(|o| o.display().to_string())})
        );
    } else {
        println!(
            "keyframe {} bytes (whole message), scan {} bytes as float32 x, y, z, intensity: {ratio:.0}x smaller",
            bytes.len(),
            raw
        );
        if let Some(out) = out {
            println!("written to {}", out.display());
        }
    }
    Ok(())
}
