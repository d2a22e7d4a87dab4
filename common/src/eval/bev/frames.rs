//! The frames of a BEV sequence as the broker holds them: each image (masked to the 25 m
//! disc, turned by its variant's yaw) encoded into a keyframe, and the keyframe decoded again
//! into its dequantised latent, its retrieval key and its prepared DEM (decoded, smoothed,
//! classical keypoints with upright descriptors, learned keypoints).

use burn::prelude::*;
use indicatif::ProgressBar;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::baseline::scancontext::ScanContext;
use crate::bev::BevImage;
use crate::bev::sequence::BevSequence;
use crate::codec::{Keyframe, QuantisedLatent};
use crate::keynet::features::LearnedFeatures;
use crate::keynet::features_turned;
use crate::keynet::net::KeyNet;
use crate::model::dyt::rotate;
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
    /// Bytes of its keyframe on the wire (set by [`prepare_all`]; 0 for a query prepared
    /// alone, whose timed preparation need not compress it again).
    pub bytes: usize,
    /// The dequantised latent.
    pub latent: Vec<f32>,
    /// The retrieval key from that latent.
    pub key: Vec<f32>,
    /// Keys of the latent turned by the fractions of a quarter turn the search asks for
    /// (`SearchConfig::key_turns`; empty for a query, which needs only its upright key).
    pub turned_keys: Vec<Vec<f32>>,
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

impl PreparedFrame {
    /// Squared distance from a query's key to this frame's nearest key (upright or turned).
    pub fn key_distance(&self, query: &[f32]) -> f32 {
        self.turned_keys.iter().fold(sq_dist(query, &self.key), |best, k| best.min(sq_dist(query, k)))
    }
}

/// Squared Euclidean distance of two keys.
fn sq_dist(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Keys `[n][dim]` of latents: flat rows of the key head's output.
fn key_rows(model: &FinderNet, latents: Tensor<4>) -> Vec<Vec<f32>> {
    let keys = model.keys(latents).expect("a model with a key head");
    let [_, d] = keys.dims();
    keys.into_data().try_into_vec::<f32>().expect("f32 keys").chunks_exact(d).map(<[f32]>::to_vec).collect()
}

/// For each latent, its keys turned by `j / turns` of a quarter turn, `j = 1..turns` (the
/// DYT's bilinear turn of the latent): the key is invariant to quarter turns by
/// construction, so these fill the gaps between them. Empty lists for `turns <= 1`.
fn turned_keys(model: &FinderNet, latents: &Tensor<4>, turns: usize) -> Vec<Vec<Vec<f32>>> {
    let [n, _, _, _] = latents.dims();
    let mut out: Vec<Vec<Vec<f32>>> = (0..n).map(|_| Vec::with_capacity(turns.saturating_sub(1))).collect();
    for j in 1..turns {
        let angle = std::f32::consts::FRAC_PI_2 * j as f32 / turns as f32;
        let filled = |v: f32| Tensor::<1>::from_data(TensorData::new(vec![v; n], [n]), &latents.device());
        let turned = rotate(latents.clone(), filled(angle.cos()), filled(angle.sin()));
        for (frame, key) in out.iter_mut().zip(key_rows(model, turned)) {
            frame.push(key);
        }
    }
    out
}

/// Prepare keyframes as the broker does on arrival: dequantise, key (and `key_turns - 1`
/// turned keys), polar spectrum, decode, classical keypoints and, with `keynet`, learned
/// keypoints. The frames' `bytes` are left at 0 (a caller that reports sizes sets them, as
/// [`prepare_all`] does).
pub fn prepare(
    model: &FinderNet,
    keynet: Option<&KeyNet>,
    keyframes: &[Keyframe],
    cfg: &RegisterConfig,
    key_turns: usize,
    device: &Device,
) -> Vec<PreparedFrame> {
    let c = &model.config;
    let latents: Vec<Vec<f32>> = keyframes.iter().map(|k| k.latent.dequantise()).collect();
    let refs: Vec<&[f32]> = latents.iter().map(Vec::as_slice).collect();
    let tensor = latent_tensor(c, &refs, device);
    let mut turned = turned_keys(model, &tensor, key_turns).into_iter();
    let keys = key_rows(model, tensor);
    let n = keys.len();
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
    if cfg.spectral_peaks > 0 {
        // Kept with the frame on arrival, as the DEM's keypoints are.
        dems.par_iter().for_each(|d| {
            d.spectrum();
        });
    }
    (0..n)
        .zip(dems.into_iter().zip(learned))
        .zip(latents)
        .map(|((i, (mut dem, learned)), latent)| {
            dem.learned = learned;
            let spectrum = fft.spectrum(&latent, c.latent_channels, c.latent_side());
            let key = keys[i].clone();
            let turned_keys = turned.next().unwrap_or_default();
            let polar = decoded_polar(&dem.raw, c.dem.resolution);
            PreparedFrame { bytes: 0, latent, key, turned_keys, dem, spectrum, polar }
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
        let keyframes = keyframes_of(model, &slots, bits, &device);
        let mut prepared = prepare(model, Some(keynet), &keyframes, &cfg.register, cfg.search.key_turns, &device);
        for (frame, keyframe) in prepared.iter_mut().zip(&keyframes) {
            frame.bytes = keyframe.encode().len();
        }
        out.extend(prepared);
        bar.inc(chunk.len() as u64);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ModelConfig;
    use crate::model::key::KeyConfig;

    /// With three keys per frame each prepared frame holds two turned keys besides its
    /// upright one (the same upright key as with one key per frame, which holds none), and
    /// its key distance to a query is the smallest over the three.
    #[test]
    fn turned_keys_are_kept_and_the_nearest_counts() {
        let _guard = crate::model::test_rng_lock();
        let device = Device::flex();
        let model = FinderNet::new(ModelConfig { key: Some(KeyConfig::default()), ..ModelConfig::default() }, &device);
        let cells = model.config.dem.cells;
        let block =
            |s: usize, i: usize| if (i / cells / 16 + i % cells / 16 + s).is_multiple_of(3) { 3.0 } else { 0.0 };
        let slots: Vec<Vec<f32>> = (0..2).map(|s| (0..cells * cells).map(|i| block(s, i)).collect()).collect();
        let keyframes = keyframes_of(&model, &slots, 6, &device);
        let cfg = RegisterConfig::default();
        let three = prepare(&model, None, &keyframes, &cfg, 3, &device);
        let one = prepare(&model, None, &keyframes, &cfg, 1, &device);
        for (a, b) in three.iter().zip(&one) {
            assert_eq!(a.turned_keys.len(), 2);
            assert!(b.turned_keys.is_empty());
            assert_eq!(a.key, b.key);
            assert!(a.turned_keys.iter().all(|k| sq_dist(k, &a.key) > 1e-8), "a turned key is the upright one");
        }
        let (query, frame) = (&one[1].key, &three[0]);
        let nearest = std::iter::once(&frame.key)
            .chain(&frame.turned_keys)
            .map(|k| sq_dist(query, k))
            .fold(f32::INFINITY, f32::min);
        assert_eq!(frame.key_distance(query), nearest);
        assert_eq!(one[0].key_distance(query), sq_dist(query, &one[0].key));
    }
}
