//! `findernet encode`: the keyframe an agent would send for one scan.

use std::path::Path;

use anyhow::{Context, Result};
use burn::prelude::*;
use serde_json::json;

use findernet::cloud::CloudFormat;
use findernet::model::FinderNet;
use findernet::pipeline::keyframe_of;

use crate::scan_cmds::load;

/// `findernet encode`.
pub fn run_encode(
    path: &Path,
    format: Option<CloudFormat>,
    model: &FinderNet,
    out: Option<&Path>,
    bits: u8,
    as_json: bool,
) -> Result<()> {
    let device = Device::flex();
    let loaded = load(path, format)?;
    let (kf, _) = keyframe_of(model, &loaded.cloud, bits, &device).with_context(|| path.display().to_string())?;
    let encoded = kf.encoded();
    let bytes = encoded.to_vec();
    let payloads: serde_json::Map<String, serde_json::Value> =
        kf.payload_sizes().into_iter().map(|(coder, size)| (coder.to_string(), json!(size))).collect();
    let raw = loaded.cloud.len() * 16;
    if let Some(out) = out {
        std::fs::write(out, &bytes).with_context(|| out.display().to_string())?;
    }
    let ratio = raw as f64 / bytes.len() as f64;
    if as_json {
        println!(
            "{}",
            json!({"bytes": bytes.len(), "raw_bytes": raw, "ratio": ratio, "points": loaded.cloud.len(),
                "latent_shape": kf.latent.shape, "bits": bits, "coder": encoded.coder(), "payload_bytes": payloads,
                "output": out.map(|o| o.display().to_string())})
        );
    } else {
        println!(
            "keyframe {} bytes (whole message, {} payload), scan {} bytes as float32 x, y, z, intensity: {ratio:.0}x smaller",
            bytes.len(),
            encoded.coder(),
            raw
        );
        if let Some(out) = out {
            println!("written to {}", out.display());
        }
    }
    Ok(())
}
