//! The frames of a BEV sequence as the broker holds them: each image (masked to the 25 m
//! disc, turned by its variant's yaw) encoded into a keyframe, and the keyframe decoded again
//! into its dequantised latent, its retrieval key and its prepared DEM (decoded, smoothed,
//! classical keypoints with upright descriptors, learned keypoints).

use burn::prelude::*;
use indicatif::ProgressBar;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::baseline::scancontext::ScanContext;
use crate::bev::BevImage;
use crate::bev::sequence::BevSequence;
use crate::codec::{Keyframe, QuantisedLatent};
use crate::keynet::features::LearnedFeatures;
use crate::keynet::features_turned;
use crate::keynet::net::KeyNet;
use crate::model::dyt_fast::{PolarFft, PolarSpectrum};
use crate::model::{FinderNet, latent_tensor, latents_to_vecs};
use crate::register::grid::Grid;
use crate::register::{Keypoints, PreparedDem, RegisterConfig, decode_dems};

/// Plain images, or every image turned by its own random yaw (BEVPlace's rotated variant).
#[derive(Clone, Debug)]
pub struct Variant {
    /// `"plain"` or `"rotated"`.
    pub name: &'static str,
    /// The yaw each frame's image is turned by (radians).
    pub turns: Vec<f32>,
}

impl Variant {
    /// No frame turned.
    pub fn plain(frames: usize) -> Self {
        Self { name: "plain", turns: vec![0.0; frames] }
    }

    /// Each frame turned by a yaw drawn uniformly from the circle, seeded.
    pub fn rotated(frames: usize, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        Self {
            name: "rotated",
            turns: (0..frames).map(|_| rng.random_range(-std::f32::consts::PI..std::f32::consts::PI)).collect(),
        }
    }
}

/// One frame as the broker holds it.
#[derive(Clone, Debug)]
pub struct PreparedFrame {
    /// Bytes of its keyframe on the wire.
    pub bytes: usize,
    /// The dequantised latent.
    pub latent: Vec<f32>,
    /// The retrieval key from that latent.
    pub key: Vec<f32>,
    /// The decoded DEM, prepared with classical (and learned) keypoints.
    pub dem: PreparedDem,
    /// The latent's polar spectrum for the fast DYT.
    pub spectrum: PolarSpectrum,
    /// The Scan-Context-style polar descriptor of the decoded DEM (the second key of the
    /// multi-key search).
    pub polar: ScanContext,
}

/// The polar descriptor of a decoded DEM: each occupied cell a point at its centre with its
/// value as the height, over the disc of the DEM's half side.
pub fn decoded_polar(grid: &Grid, resolution: f32) -> ScanContext {
    let n = grid.n;
    let points = (0..n * n).filter(|&i| grid.data[i] > 0.05).map(|i| {
        let [x, y] = grid.cell_xy(i / n, i % n);
        [x * resolution, y * resolution, grid.data[i]]
    });
    ScanContext::from_ground_points(points, n as f32 * 0.5 * resolution)
}

/// The image of frame `i` in a variant: masked to the disc, turned.
pub fn variant_image(seq: &BevSequence, i: usize, turn: f32, disc_px: f32) -> Result<BevImage, crate::bev::BevError> {
    let img = seq.image(i)?.masked_to_disc(disc_px);
    Ok(if turn == 0.0 { img } else { img.rotated(turn) })
}

/// The keyframe of one DEM-slot raster: encoded, quantised to `bits`.
pub fn keyframes_of(model: &FinderNet, slots: &[Vec<f32>], bits: u8, device: &Device) -> Vec<Keyframe> {
    let refs: Vec<&[f32]> = slots.iter().map(Vec::as_slice).collect();
    let latents = latents_to_vecs(model.encode(model.dem_tensor(&refs, device)));
    let c = &model.config;
    let shape = [c.latent_channels as u16, c.latent_side() as u16, c.latent_side() as u16];
    latents.iter().map(|l| Keyframe::of_latent(QuantisedLatent::quantise_bits(l, shape, bits))).collect()
}

/// Prepare keyframes as the broker does on arrival: dequantise, key, polar spectrum,
/// decode, classical keypoints and, with `keynet`, learned keypoints.
pub fn prepare(
    model: &FinderNet,
    keynet: Option<&KeyNet>,
    keyframes: &[Keyframe],
    cfg: &RegisterConfig,
    device: &Device,
) -> Vec<PreparedFrame> {
    let c = &model.config;
    let latents: Vec<Vec<f32>> = keyframes.iter().map(|k| k.latent.dequantise()).collect();
    let refs: Vec<&[f32]> = latents.iter().map(Vec::as_slice).collect();
    let keys = model.keys(latent_tensor(c, &refs, device)).expect("a model with a key head");
    let [n, d] = keys.dims();
    let keys = keys.into_data().try_into_vec::<f32>().expect("f32 keys");
    let grids: Vec<Grid> = decode_dems(model, &refs);
    let learned: Vec<Option<LearnedFeatures>> = match keynet {
        Some(net) => {
            let upright: Vec<(&Grid, f32)> = grids.iter().map(|g| (g, 0.0)).collect();
            features_turned(net, &upright, &cfg.learned).into_iter().map(Some).collect()
        }
        None => vec![None; n],
    };
    let fft = PolarFft::new(c);
    let dems = PreparedDem::prepare(grids, cfg, Keypoints::Classical);
    (0..n)
        .zip(dems.into_iter().zip(learned))
        .zip(latents)
        .map(|((i, (mut dem, learned)), latent)| {
            dem.learned = learned;
            let spectrum = fft.spectrum(&latent, c.latent_channels, c.latent_side());
            let key = keys[i * d..(i + 1) * d].to_vec();
            let polar = decoded_polar(&dem.raw, c.dem.resolution);
            PreparedFrame { bytes: keyframes[i].encode().len(), latent, key, dem, spectrum, polar }
        })
        .collect()
}

/// Every frame of a sequence in a variant, prepared (batches of 32, with a progress bar).
pub fn prepare_all(
    seq: &BevSequence,
    variant: &Variant,
    model: &FinderNet,
    keynet: &KeyNet,
    cfg: &super::BevEvalConfig,
    bar: &ProgressBar,
) -> Result<Vec<PreparedFrame>, crate::bev::BevError> {
    let device = Device::flex();
    let cells = model.config.dem.cells;
    let disc_px = cfg.disc_radius_m / model.config.dem.resolution;
    let bits = cfg.bits;
    let mut out = Vec::with_capacity(seq.len());
    let ids: Vec<usize> = (0..seq.len()).collect();
    for chunk in ids.chunks(32) {
        let slots = chunk
            .iter()
            .map(|&i| Ok(variant_image(seq, i, variant.turns[i], disc_px)?.slot(cells)))
            .collect::<Result<Vec<_>, crate::bev::BevError>>()?;
        out.extend(prepare(model, Some(keynet), &keyframes_of(model, &slots, bits, &device), &cfg.register, &device));
        bar.inc(chunk.len() as u64);
    }
    Ok(out)
}
