//! The learned loop distance: a shared feature CNN on the two aligned latents, the
//! all-pairs absolute difference layer (every feature position of one against every
//! position of the other), and a small convolutional + fully connected head giving a
//! non-negative distance.

use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{Linear, LinearConfig, PaddingConfig2d, Relu};
use burn::prelude::*;
use burn::tensor::activation::softplus;

/// Distance head over latents of `latent` channels and side `side` (divisible by 4).
#[derive(Module, Debug)]
pub struct DistanceHead {
    pub(crate) feat1: Conv2d,
    pub(crate) feat2: Conv2d,
    pub(crate) diff1: Conv2d,
    pub(crate) diff2: Conv2d,
    pub(crate) fc1: Linear,
    pub(crate) fc2: Linear,
    pool: MaxPool2d,
    act: Relu,
}

impl DistanceHead {
    /// A head for latents `[N, latent, side, side]` with `features` feature channels and
    /// `hidden` units in the fully connected layer.
    pub fn new(latent: usize, side: usize, features: usize, hidden: usize, device: &Device) -> Self {
        let same = |i, o| Conv2dConfig::new([i, o], [3, 3]).with_padding(PaddingConfig2d::Same).init(device);
        let stride2 = |i, o| {
            Conv2dConfig::new([i, o], [3, 3])
                .with_stride([2, 2])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(device)
        };
        let positions = (side / 4) * (side / 4);
        let after = positions.div_ceil(2).div_ceil(2);
        Self {
            feat1: same(latent, features),
            feat2: same(features, features),
            diff1: stride2(features, features),
            diff2: stride2(features, features),
            fc1: LinearConfig::new(features * after * after, hidden).init(device),
            fc2: LinearConfig::new(hidden, 1).init(device),
            pool: MaxPool2dConfig::new([2, 2]).init(),
            act: Relu::new(),
        }
    }

    fn features(&self, z: Tensor<4>) -> Tensor<3> {
        let x = self.pool.forward(self.act.forward(self.feat1.forward(z)));
        let x = self.pool.forward(self.act.forward(self.feat2.forward(x)));
        let [n, c, h, w] = x.dims();
        x.reshape([n, c, h * w])
    }

    /// Distances `[N]` between query latents and candidate latents already aligned to them.
    pub fn forward(&self, query: Tensor<4>, aligned: Tensor<4>) -> Tensor<1> {
        let fq = self.features(query);
        let fc = self.features(aligned);
        let [n, c, p] = fq.dims();
        // All pairs: D[c, i, j] = |fq[c, i] - fc[c, j]|.
        let d = (fq.reshape([n, c, p, 1]) - fc.reshape([n, c, 1, p])).abs();
        let x = self.act.forward(self.diff1.forward(d));
        let x = self.act.forward(self.diff2.forward(x));
        let [n, c, h, w] = x.dims();
        let x = self.act.forward(self.fc1.forward(x.reshape([n, c * h * w])));
        softplus(self.fc2.forward(x), 1.0).reshape([n])
    }
}
