//! Encoder (DEM to latent) and decoder (latent to DEM), sized for a CPU: two 3x3
//! convolutions with 2x2 max pooling, then a 1x1 projection with a ReLU, so the latent is
//! `C x cells/4 x cells/4` with many exact zeros (good for compression).

use burn::nn::conv::{Conv2d, Conv2dConfig, ConvTranspose2d, ConvTranspose2dConfig};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{PaddingConfig2d, Relu};
use burn::prelude::*;

/// DEM `[N, 1, H, W]` to latent `[N, C, H/4, W/4]`.
#[derive(Module, Debug)]
pub struct Encoder {
    conv1: Conv2d,
    conv2: Conv2d,
    project: Conv2d,
    pool: MaxPool2d,
    act: Relu,
}

impl Encoder {
    /// An encoder with `hidden` channels inside and `latent` channels out.
    pub fn new(hidden: usize, latent: usize, device: &Device) -> Self {
        let conv = |i, o, k| Conv2dConfig::new([i, o], [k, k]).with_padding(PaddingConfig2d::Same).init(device);
        Self {
            conv1: conv(1, hidden, 3),
            conv2: conv(hidden, hidden, 3),
            project: conv(hidden, latent, 1),
            pool: MaxPool2dConfig::new([2, 2]).init(),
            act: Relu::new(),
        }
    }

    /// Sum of |gradient| of the first convolution's weights (tests).
    #[cfg(test)]
    pub(crate) fn conv1_weight_grad(&self, grads: &burn::tensor::Gradients) -> f32 {
        self.conv1.weight.grad(grads).map_or(0.0, |g| g.abs().sum().into_scalar::<f32>())
    }

    /// Encode normalised DEMs.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let x = self.pool.forward(self.act.forward(self.conv1.forward(x)));
        let x = self.pool.forward(self.act.forward(self.conv2.forward(x)));
        self.act.forward(self.project.forward(x))
    }
}

/// Latent `[N, C, h, w]` to DEM `[N, 1, 4h, 4w]` (trained with MSE against the input).
#[derive(Module, Debug)]
pub struct Decoder {
    up1: ConvTranspose2d,
    up2: ConvTranspose2d,
    out: Conv2d,
    act: Relu,
}

impl Decoder {
    /// A decoder from `latent` channels with `hidden` channels inside.
    pub fn new(hidden: usize, latent: usize, device: &Device) -> Self {
        let up = |i, o| ConvTranspose2dConfig::new([i, o], [2, 2]).with_stride([2, 2]).init(device);
        Self {
            up1: up(latent, hidden),
            up2: up(hidden, hidden),
            out: Conv2dConfig::new([hidden, 1], [3, 3]).with_padding(PaddingConfig2d::Same).init(device),
            act: Relu::new(),
        }
    }

    /// Decode latents to normalised DEMs.
    pub fn forward(&self, z: Tensor<4>) -> Tensor<4> {
        let x = self.act.forward(self.up1.forward(z));
        let x = self.act.forward(self.up2.forward(x));
        self.act.forward(self.out.forward(x))
    }
}
