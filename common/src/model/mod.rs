//! The learned FinderNet model (burn 0.22): encoder/decoder, the differentiable yaw
//! transformer, and the loop-distance head, with its configuration stored beside the
//! weights and a trained model embedded as the default.
//!
//! - [`encoder`]: DEM to latent and back;
//! - [`dyt`]: polar resampling, circular correlation, soft-argmax yaw, rotation sampler;
//! - [`head`]: shared feature CNN, all-pairs absolute difference, distance;
//! - [`weights`]: saving, loading, the embedded default model;
//! - [`triplets`] and [`train`]: triplet mining from poses and the training loop.

pub mod dyt;
pub mod dyt_fast;
pub mod encoder;
pub mod head;
pub mod key;
pub mod place_data;
pub mod train;
pub mod train_decoder;
pub mod train_place;
pub mod triplets;
pub mod weights;

use burn::prelude::*;
use serde::{Deserialize, Serialize};

use crate::dem::DemConfig;
use dyt::{YawEstimate, estimate_yaw, rotate, to_polar};
use encoder::{Decoder, Encoder};
use head::DistanceHead;
use key::{KeyConfig, KeyHead};

/// What the model's input raster (the DEM slot) holds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RasterKind {
    /// Heights above the ground plane in metres ([`crate::dem`]).
    #[default]
    Height,
    /// Point density levels 0-10 of a BEV image ([`crate::bev`]).
    Density,
}

/// A part of the method a model was trained without (a retrained ablation).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Ablation {
    /// DEMs taken in the sensor frame shifted to the ground height, not levelled on the
    /// ground plane (no roll/pitch canonicalisation), in training and at inference.
    NoCanonicalisation,
    /// Candidates scored without the DYT: the distance head sees them unturned, and there
    /// is no yaw term in training.
    NoDyt,
}

/// Everything that fixes the model's shapes; stored with the weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// The DEM grid the model reads.
    pub dem: DemConfig,
    /// Heights are clipped to this (metres) before the network sees them.
    pub height_clip: f32,
    /// Heights are divided by this (metres) before the network sees them.
    pub height_scale: f32,
    /// Channels inside the encoder and decoder.
    pub hidden_channels: usize,
    /// Channels of the decoder at the DEM's resolution (`None`: `hidden_channels`); the
    /// decoder's cost is mostly there.
    #[serde(default)]
    pub decoder_channels: Option<usize>,
    /// Latent channels `C` (the latent is `C x cells/4 x cells/4`).
    pub latent_channels: usize,
    /// Angles of the DYT's polar map.
    pub polar_angles: usize,
    /// Radii of the DYT's polar map.
    pub polar_radii: usize,
    /// Softmax temperature over the DYT's shift correlations.
    pub dyt_temperature: f32,
    /// Feature channels of the distance head.
    pub head_features: usize,
    /// Hidden units of the distance head's fully connected layer.
    pub head_hidden: usize,
    /// What the input raster holds (heights unless the configuration says otherwise).
    #[serde(default)]
    pub raster: RasterKind,
    /// The learned retrieval key, if the model has one (older models use the ring key).
    #[serde(default)]
    pub key: Option<KeyConfig>,
    /// The part of the method this model was trained without (none: the whole method).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ablation: Option<Ablation>,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            dem: DemConfig::default(),
            height_clip: 12.0,
            height_scale: 4.0,
            hidden_channels: 16,
            decoder_channels: None,
            latent_channels: 4,
            polar_angles: 120,
            polar_radii: 16,
            dyt_temperature: 0.02,
            head_features: 8,
            head_hidden: 32,
            raster: RasterKind::Height,
            key: None,
            ablation: None,
        }
    }
}

impl ModelConfig {
    /// Channels of the decoder at the DEM's resolution.
    pub fn decoder_width(&self) -> usize {
        self.decoder_channels.unwrap_or(self.hidden_channels)
    }

    /// Side of the latent (cells / 4).
    pub fn latent_side(&self) -> usize {
        self.dem.cells / 4
    }

    /// Values in one latent.
    pub fn latent_len(&self) -> usize {
        self.latent_channels * self.latent_side() * self.latent_side()
    }

    /// Width of one DYT angular bin (degrees).
    pub fn yaw_bin_deg(&self) -> f32 {
        360.0 / self.polar_angles as f32
    }
}

/// Encoder, decoder and distance head (the DYT has no parameters).
#[derive(Module, Debug)]
pub struct FinderNet {
    /// DEM to latent.
    pub encoder: Encoder,
    /// Latent to DEM.
    pub decoder: Decoder,
    /// Learned loop distance.
    pub head: DistanceHead,
    /// Learned rotation-invariant retrieval key (when the configuration has one).
    pub key: Option<KeyHead>,
    /// Shapes and DYT settings.
    #[module(skip)]
    pub config: ModelConfig,
}

/// Distance and yaw of a batch of pairs.
#[derive(Debug, Clone)]
pub struct PairOutput {
    /// Learned distances `[N]`.
    pub distance: Tensor<1>,
    /// DYT yaw of each pair.
    pub yaw: YawEstimate,
}

impl FinderNet {
    /// A freshly initialised model.
    pub fn new(config: ModelConfig, device: &Device) -> Self {
        let c = &config;
        Self {
            encoder: Encoder::new(c.hidden_channels, c.latent_channels, device),
            decoder: Decoder::new(c.hidden_channels, c.decoder_width(), c.latent_channels, device),
            head: DistanceHead::new(c.latent_channels, c.latent_side(), c.head_features, c.head_hidden, device),
            key: c.key.map(|k| KeyHead::new(c.latent_channels, &k, device)),
            config,
        }
    }

    /// Normalise DEM heights (metres, `cells^2` each) into a `[N, 1, cells, cells]` tensor.
    pub fn dem_tensor(&self, dems: &[&[f32]], device: &Device) -> Tensor<4> {
        let n = self.config.dem.cells;
        let (clip, scale) = (self.config.height_clip, self.config.height_scale);
        let mut v = Vec::with_capacity(dems.len() * n * n);
        for d in dems {
            assert_eq!(d.len(), n * n, "DEM of the model's grid");
            v.extend(d.iter().map(|h| h.clamp(0.0, clip) / scale));
        }
        Tensor::<4>::from_data(TensorData::new(v, [dems.len(), 1, n, n]), device)
    }

    /// Latents of normalised DEMs.
    pub fn encode(&self, dems: Tensor<4>) -> Tensor<4> {
        self.encoder.forward(dems)
    }

    /// Normalised DEMs from latents.
    pub fn decode(&self, latents: Tensor<4>) -> Tensor<4> {
        self.decoder.forward(latents)
    }

    /// Unit retrieval keys `[N, dim]` of latents, if the model has a key head.
    pub fn keys(&self, latents: Tensor<4>) -> Option<Tensor<2>> {
        self.key.as_ref().map(|k| k.forward(latents))
    }

    /// DYT yaw of candidate latents relative to query latents.
    pub fn yaw(&self, query: Tensor<4>, cand: Tensor<4>) -> YawEstimate {
        let (r, a) = (self.config.polar_radii, self.config.polar_angles);
        estimate_yaw(to_polar(query, r, a), to_polar(cand, r, a), self.config.dyt_temperature)
    }

    /// Align each candidate to its query with the DYT, then score the pair.
    pub fn pair(&self, query: Tensor<4>, cand: Tensor<4>) -> PairOutput {
        let yaw = self.yaw(query.clone(), cand.clone());
        let aligned = rotate(cand, yaw.cos.clone(), yaw.sin.clone());
        PairOutput { distance: self.head.forward(query, aligned), yaw }
    }

    /// Score pairs without the DYT (the "no DYT" ablation): the candidate is not turned.
    pub fn pair_unaligned(&self, query: Tensor<4>, cand: Tensor<4>) -> Tensor<1> {
        self.head.forward(query, cand)
    }
}

#[cfg(test)]
impl FinderNet {
    /// Sum of |gradient| of the encoder's first convolution (tests).
    pub(crate) fn encoder_conv1_weight_grad(&self, grads: &burn::tensor::Gradients) -> f32 {
        self.encoder.conv1_weight_grad(grads)
    }
}

#[cfg(test)]
mod tests;

/// burn's random source is one global: tests that seed it and then draw from it (model
/// initialisation, training) hold this lock so parallel tests cannot interleave their draws.
#[cfg(test)]
pub(crate) fn test_rng_lock() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// Latent tensor `[N, C, h, w]` from flat latents of `config.latent_len()` values each.
pub fn latent_tensor(config: &ModelConfig, latents: &[&[f32]], device: &Device) -> Tensor<4> {
    let s = config.latent_side();
    let v: Vec<f32> = latents.iter().flat_map(|l| l.iter().copied()).collect();
    Tensor::<4>::from_data(TensorData::new(v, [latents.len(), config.latent_channels, s, s]), device)
}

/// Flatten a latent tensor `[N, C, h, w]` into one vector per sample.
pub fn latents_to_vecs(t: Tensor<4>) -> Vec<Vec<f32>> {
    let [n, c, h, w] = t.dims();
    let v = t.into_data().try_into_vec::<f32>().expect("f32 latent");
    v.chunks_exact(c * h * w).take(n).map(<[f32]>::to_vec).collect()
}
