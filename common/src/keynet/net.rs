//! The keypoint network: a small fully convolutional net that gives a DEM a keypoint
//! heatmap and dense descriptors (SuperPoint's two heads, on a quarter-resolution trunk).
//!
//! The detector head scores each 4 x 4 block of cells with 17 classes: one per cell of the
//! block and a "no keypoint" bin; a softmax and a depth-to-space give the full-resolution
//! heatmap. The descriptor head gives a unit vector per block, interpolated at keypoints.

use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{PaddingConfig2d, Relu};
use burn::prelude::*;
use serde::{Deserialize, Serialize};

use crate::register::grid::Grid;

/// Side of the block one detector output covers (cells).
pub const BLOCK: usize = 4;
/// Detector classes: one per cell of a block, then the "no keypoint" bin.
pub const CLASSES: usize = BLOCK * BLOCK + 1;

/// Shapes of the network and the input normalisation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct KeyNetConfig {
    /// Channels at full, half and quarter resolution.
    pub channels: [usize; 3],
    /// Descriptor length.
    pub descriptor_dim: usize,
    /// Heights are clipped to this (metres) ...
    pub height_clip: f32,
    /// ... and divided by this.
    pub height_scale: f32,
}

impl Default for KeyNetConfig {
    fn default() -> Self {
        Self { channels: [8, 16, 32], descriptor_dim: 32, height_clip: 12.0, height_scale: 4.0 }
    }
}

/// The keypoint network.
#[derive(Module, Debug)]
pub struct KeyNet {
    pub(crate) conv1: Conv2d,
    pub(crate) conv2: Conv2d,
    pub(crate) conv3: Conv2d,
    pub(crate) conv4: Conv2d,
    pub(crate) detector: Conv2d,
    pub(crate) descriptor: Conv2d,
    pool: MaxPool2d,
    act: Relu,
    /// Shapes and normalisation.
    #[module(skip)]
    pub config: KeyNetConfig,
}

/// Raw outputs for a batch `[N, 1, H, W]`.
#[derive(Clone, Debug)]
pub struct KeyNetOutput {
    /// Detector logits `[N, 17, H/4, W/4]`.
    pub logits: Tensor<4>,
    /// Unit descriptors `[N, D, H/4, W/4]`.
    pub descriptors: Tensor<4>,
}

/// One DEM's network output on the CPU.
#[derive(Clone, Debug, PartialEq)]
pub struct DenseKeypoints {
    /// Cells along each side of the DEM.
    pub n: usize,
    /// Keypoint probability per cell, row-major `n x n`.
    pub heat: Vec<f32>,
    /// Descriptor length.
    pub dim: usize,
    /// Descriptors `[dim, n/4, n/4]`, unit length per block.
    pub descriptors: Vec<f32>,
}

impl KeyNet {
    /// A freshly initialised network.
    pub fn new(config: KeyNetConfig, device: &Device) -> Self {
        let conv = |i, o, k| Conv2dConfig::new([i, o], [k, k]).with_padding(PaddingConfig2d::Same).init(device);
        let [c1, c2, c3] = config.channels;
        Self {
            conv1: conv(1, c1, 3),
            conv2: conv(c1, c2, 3),
            conv3: conv(c2, c3, 3),
            conv4: conv(c3, c3, 3),
            detector: conv(c3, CLASSES, 1),
            descriptor: conv(c3, config.descriptor_dim, 1),
            pool: MaxPool2dConfig::new([2, 2]).init(),
            act: Relu::new(),
            config,
        }
    }

    /// Normalised input `[N, 1, n, n]` from DEM grids of one size (heights in metres).
    pub fn input(&self, dems: &[&Grid], device: &Device) -> Tensor<4> {
        let n = dems.first().map_or(0, |g| g.n);
        let (clip, scale) = (self.config.height_clip, self.config.height_scale);
        let mut v = Vec::with_capacity(dems.len() * n * n);
        for g in dems {
            assert_eq!(g.n, n, "DEMs of one size");
            v.extend(g.data.iter().map(|h| h.clamp(0.0, clip) / scale));
        }
        Tensor::<4>::from_data(TensorData::new(v, [dems.len(), 1, n, n]), device)
    }

    /// Detector logits and unit descriptors of normalised DEMs (sides a multiple of 4).
    pub fn forward(&self, x: Tensor<4>) -> KeyNetOutput {
        let x = self.pool.forward(self.act.forward(self.conv1.forward(x)));
        let x = self.pool.forward(self.act.forward(self.conv2.forward(x)));
        let x = self.act.forward(self.conv3.forward(x));
        let x = self.act.forward(self.conv4.forward(x));
        let logits = self.detector.forward(x.clone());
        let d = self.descriptor.forward(x);
        let norm = d.clone().square().sum_dim(1).add_scalar(1e-12).sqrt();
        KeyNetOutput { logits, descriptors: d / norm }
    }

    /// Heatmaps and descriptors of DEM grids, computed on the CPU without burn
    /// ([`crate::infer::KeyNetCpu`], the same outputs as [`KeyNet::forward`]).
    pub fn dense(&self, dems: &[&Grid]) -> Vec<DenseKeypoints> {
        let cpu = crate::infer::KeyNetCpu::of(self);
        dems.iter().map(|g| cpu.dense(g)).collect()
    }

    /// [`KeyNet::dense`] through burn's forward pass (one batch): the reference of the tests.
    #[cfg(test)]
    pub(crate) fn dense_burn(&self, dems: &[&Grid], device: &Device) -> Vec<DenseKeypoints> {
        if dems.is_empty() {
            return Vec::new();
        }
        let n = dems[0].n;
        let out = self.forward(self.input(dems, device));
        let probs =
            burn::tensor::activation::softmax(out.logits, 1).into_data().try_into_vec::<f32>().expect("f32 logits");
        let desc = out.descriptors.into_data().try_into_vec::<f32>().expect("f32 descriptors");
        let s = n / BLOCK;
        let dim = self.config.descriptor_dim;
        (0..dems.len())
            .map(|k| DenseKeypoints {
                n,
                heat: depth_to_space(&probs[k * CLASSES * s * s..(k + 1) * CLASSES * s * s], s),
                dim,
                descriptors: desc[k * dim * s * s..(k + 1) * dim * s * s].to_vec(),
            })
            .collect()
    }
}

/// Full-resolution heatmap from the block probabilities `[17, s, s]` (the last class, "no
/// keypoint", is dropped).
pub(crate) fn depth_to_space(probs: &[f32], s: usize) -> Vec<f32> {
    let n = s * BLOCK;
    let mut heat = vec![0.0; n * n];
    for k in 0..BLOCK * BLOCK {
        let (dr, dc) = (k / BLOCK, k % BLOCK);
        for br in 0..s {
            for bc in 0..s {
                heat[(br * BLOCK + dr) * n + bc * BLOCK + dc] = probs[(k * s + br) * s + bc];
            }
        }
    }
    heat
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The depth-to-space puts class `k` of block `(br, bc)` at cell
    /// `(4 br + k / 4, 4 bc + k % 4)`.
    #[test]
    fn depth_to_space_places_each_class_in_its_cell() {
        let s = 2;
        let mut probs = vec![0.0; CLASSES * s * s];
        // Class 6 (row 1, col 2 of the block) of block (1, 0).
        probs[(6 * s + 1) * s] = 0.75;
        let heat = depth_to_space(&probs, s);
        let n = s * BLOCK;
        assert_eq!(heat[(BLOCK + 1) * n + 2], 0.75);
        assert_eq!(heat.iter().filter(|&&h| h != 0.0).count(), 1);
    }

    /// Descriptors have unit length and the heatmap holds probabilities.
    #[test]
    fn outputs_are_unit_descriptors_and_probabilities() {
        let device = Device::flex();
        let net = KeyNet::new(KeyNetConfig::default(), &device);
        let g = Grid { n: 32, data: (0..32 * 32).map(|i| ((i * 7919) % 97) as f32 * 0.05).collect() };
        let d = &net.dense(&[&g])[0];
        assert_eq!(d.heat.len(), 32 * 32);
        assert!(d.heat.iter().all(|&p| (0.0..=1.0).contains(&p)));
        let s = 8 * 8;
        for b in 0..s {
            let len: f32 = (0..d.dim).map(|c| d.descriptors[c * s + b].powi(2)).sum::<f32>().sqrt();
            assert!((len - 1.0).abs() < 1e-3, "block {b}: length {len}");
        }
    }
}
