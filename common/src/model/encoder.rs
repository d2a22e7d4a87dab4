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

/// Latent `[N, C, h, w]` to DEM `[N, 1, 4h, 4w]`: a 3x3 convolution over the latent, then
/// twice a 2x2 transposed convolution (stride 2) followed by a 3x3 convolution, so every
/// output cell sees a neighbourhood of latent cells, and a final 3x3 convolution to heights.
#[derive(Module, Debug)]
pub struct Decoder {
    pub(crate) expand: Conv2d,
    pub(crate) upsample1: ConvTranspose2d,
    pub(crate) smooth1: Conv2d,
    pub(crate) upsample2: ConvTranspose2d,
    pub(crate) smooth2: Conv2d,
    pub(crate) to_height: Conv2d,
    act: Relu,
}

impl Decoder {
    /// A decoder from `latent` channels with `hidden` channels inside (twice that at the
    /// latent's resolution) and `full` channels at the DEM's resolution.
    pub fn new(hidden: usize, full: usize, latent: usize, device: &Device) -> Self {
        let up = |i, o| ConvTranspose2dConfig::new([i, o], [2, 2]).with_stride([2, 2]).init(device);
        let conv = |i, o| Conv2dConfig::new([i, o], [3, 3]).with_padding(PaddingConfig2d::Same).init(device);
        Self {
            expand: conv(latent, 2 * hidden),
            upsample1: up(2 * hidden, hidden),
            smooth1: conv(hidden, hidden),
            upsample2: up(hidden, full),
            smooth2: conv(full, full),
            to_height: conv(full, 1),
            act: Relu::new(),
        }
    }

    /// Decode latents to normalised DEMs. The last layer is linear: a ReLU there can leave a
    /// freshly initialised decoder all zeros with no gradient (it did, at 8 channels), and
    /// readers of decoded DEMs clamp negative heights to 0 anyway.
    pub fn forward(&self, z: Tensor<4>) -> Tensor<4> {
        let a = |x| self.act.forward(x);
        let x = a(self.expand.forward(z));
        let x = a(self.smooth1.forward(a(self.upsample1.forward(x))));
        let x = a(self.smooth2.forward(a(self.upsample2.forward(x))));
        self.to_height.forward(x)
    }
}
