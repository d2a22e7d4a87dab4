//! The learned retrieval key: a rotation-invariant global descriptor of a latent, trained
//! with the model so the pre-filter's top-K holds the true loops.
//!
//! The latent is turned by the four quarter turns (exact on the grid: transposes and
//! flips); each copy goes through one small CNN whose feature map is pooled over all
//! positions by generalised-mean (GeM) pooling, which forgets where a feature is (so a
//! shift of the scan changes little); the maximum over the four copies is invariant to the
//! quarter turns, and random yaws in training teach the rest of the circle. The CNN halves
//! the resolution after each of its first two 3x3 convolutions (a 32 x 32 latent ends at
//! 8 x 8), which keeps it cheap next to the encoder. A linear layer
//! maps it to the key, normalised to unit length: keys are compared by Euclidean distance
//! (equivalently cosine similarity).

use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{Linear, LinearConfig, PaddingConfig2d, Relu};
use burn::prelude::*;
use serde::{Deserialize, Serialize};

/// Shapes of the key head; stored in the model's configuration.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct KeyConfig {
    /// Channels of the key CNN (first layer; the second has twice as many).
    pub channels: usize,
    /// Dimension of the key.
    pub dim: usize,
    /// Exponent of the GeM pooling.
    pub gem_p: f32,
}

impl Default for KeyConfig {
    fn default() -> Self {
        Self { channels: 32, dim: 128, gem_p: 3.0 }
    }
}

/// Latent `[N, C, h, w]` to unit keys `[N, dim]`.
#[derive(Module, Debug)]
pub struct KeyHead {
    conv1: Conv2d,
    conv2: Conv2d,
    conv3: Conv2d,
    project: Linear,
    pool: MaxPool2d,
    act: Relu,
    #[module(skip)]
    gem_p: f32,
}

/// The latent and its three quarter turns, stacked along the batch: `[4N, C, h, w]` for a
/// square latent, in the order 0, 90, 180, 270 degrees (counter-clockwise from above).
pub fn quarter_turns(z: Tensor<4>) -> Tensor<4> {
    // A counter-clockwise quarter turn of the DEM layout (row 0 ahead, column 0 left) takes
    // cell (r, c) to (n - 1 - c, r): transpose, then flip the rows.
    let turn = |x: Tensor<4>| x.swap_dims(2, 3).flip([2]);
    let z90 = turn(z.clone());
    let z180 = turn(z90.clone());
    let z270 = turn(z180.clone());
    Tensor::cat(vec![z, z90, z180, z270], 0)
}

impl KeyHead {
    /// A key head over latents of `latent` channels.
    pub fn new(latent: usize, cfg: &KeyConfig, device: &Device) -> Self {
        let conv = |i, o| Conv2dConfig::new([i, o], [3, 3]).with_padding(PaddingConfig2d::Same).init(device);
        let c = cfg.channels;
        Self {
            conv1: conv(latent, c),
            conv2: conv(c, 2 * c),
            conv3: conv(2 * c, 2 * c),
            project: LinearConfig::new(2 * c, cfg.dim).init(device),
            pool: MaxPool2dConfig::new([2, 2]).init(),
            act: Relu::new(),
            gem_p: cfg.gem_p,
        }
    }

    /// GeM-pooled features of each latent `[N, F]` (no rotation pooling).
    fn pooled(&self, z: Tensor<4>) -> Tensor<2> {
        let x = self.pool.forward(self.act.forward(self.conv1.forward(z)));
        let x = self.pool.forward(self.act.forward(self.conv2.forward(x)));
        let x = self.act.forward(self.conv3.forward(x));
        let [n, f, h, w] = x.dims();
        let p = self.gem_p;
        x.clamp_min(1e-6).powf_scalar(p).reshape([n, f, h * w]).mean_dim(2).reshape([n, f]).powf_scalar(1.0 / p)
    }

    /// Unit keys `[N, dim]` of latents `[N, C, h, w]`.
    pub fn forward(&self, z: Tensor<4>) -> Tensor<2> {
        let [n, _, _, _] = z.dims();
        let pooled = self.pooled(quarter_turns(z));
        let [_, f] = pooled.dims();
        // Rows k * n + i hold turn k of latent i: the maximum over the turns.
        let invariant = pooled.reshape([4, n, f]).max_dim(0).reshape([n, f]);
        let key = self.project.forward(invariant);
        let norm = key.clone().square().sum_dim(1).add_scalar(1e-12).sqrt();
        key / norm
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn latent(device: &Device) -> Tensor<4> {
        let v: Vec<f32> = (0..2 * 4 * 8 * 8).map(|i| ((i * 37 % 101) as f32 / 101.0).powi(2)).collect();
        Tensor::<4>::from_data(TensorData::new(v, [2, 4, 8, 8]), device)
    }

    /// A quarter turn of the DEM layout moves the cell ahead of the centre to its left.
    #[test]
    fn quarter_turn_is_counter_clockwise() {
        let device = Device::flex();
        let mut v = vec![0.0f32; 16];
        v[1] = 1.0; // row 0 (ahead), column 1
        let z = Tensor::<4>::from_data(TensorData::new(v, [1, 1, 4, 4]), &device);
        let t = quarter_turns(z).narrow(0, 1, 1).into_data().try_into_vec::<f32>().unwrap();
        // (r, c) = (0, 1) -> (n - 1 - c, r) = (2, 0): left of centre, below the middle row.
        assert_eq!(t.iter().position(|x| *x == 1.0), Some(2 * 4));
    }

    /// Keys are unit vectors, the same for a latent and its quarter turns, and differ
    /// between different latents.
    #[test]
    fn keys_are_unit_and_invariant_to_quarter_turns() {
        let _guard = crate::model::test_rng_lock();
        let device = Device::flex();
        let head = KeyHead::new(4, &KeyConfig { channels: 8, dim: 16, gem_p: 3.0 }, &device);
        let z = latent(&device);
        let keys = head.forward(z.clone()).into_data().try_into_vec::<f32>().unwrap();
        let turned = quarter_turns(z).narrow(0, 2, 2); // both latents turned by 90 degrees
        let keys_t = head.forward(turned).into_data().try_into_vec::<f32>().unwrap();
        let norm: f32 = keys[..16].iter().map(|v| v * v).sum::<f32>().sqrt();
        assert!((norm - 1.0).abs() < 1e-4, "{norm}");
        let d: f32 = keys.iter().zip(&keys_t).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(d < 1e-5, "turning moved the key by {d}");
        let between: f32 = keys[..16].iter().zip(&keys[16..]).map(|(a, b)| (a - b).powi(2)).sum();
        assert!(between > 1e-4, "two different latents share a key");
    }
}
