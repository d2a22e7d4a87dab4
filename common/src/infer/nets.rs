//! The decoder, the keypoint network and the pair scorer (DYT + distance head) as plain CPU
//! code over [`super::layers`], built from the burn modules they stand for.

use crate::index::ringkey::{bilinear_taps, gather};
use crate::keynet::net::{BLOCK, DenseKeypoints, KeyNet, depth_to_space};
use crate::model::dyt_fast::{FastYaw, PolarFft, PolarSpectrum, yaw_of};
use crate::model::encoder::Decoder;
use crate::model::head::DistanceHead;
use crate::model::{FinderNet, ModelConfig};
use crate::register::grid::Grid;

use super::layers::{Conv, Dense, Planes, Upsample2};

/// The latent-to-DEM decoder.
#[derive(Clone, Debug)]
pub struct DecoderCpu {
    expand: Conv,
    upsample1: Upsample2,
    smooth1: Conv,
    upsample2: Upsample2,
    smooth2: Conv,
    to_height: Conv,
}

impl DecoderCpu {
    /// The decoder of a burn model.
    pub fn of(d: &Decoder) -> Self {
        Self {
            expand: Conv::of(&d.expand),
            upsample1: Upsample2::of(&d.upsample1),
            smooth1: Conv::of(&d.smooth1),
            upsample2: Upsample2::of(&d.upsample2),
            smooth2: Conv::of(&d.smooth2),
            to_height: Conv::of(&d.to_height),
        }
    }

    /// The normalised DEM (`4 side x 4 side`, row-major) of one latent `[channels, side, side]`.
    pub fn forward(&self, latent: &[f32], channels: usize, side: usize) -> Vec<f32> {
        let z = Planes::new(channels, side, side, latent.to_vec());
        let x = self.expand.forward(&z).relu();
        let x = self.smooth1.forward(&self.upsample1.forward(&x).relu()).relu();
        let x = self.smooth2.forward(&self.upsample2.forward(&x).relu()).relu();
        self.to_height.forward(&x).data
    }
}

/// The keypoint network.
#[derive(Clone, Debug)]
pub struct KeyNetCpu {
    convs: [Conv; 4],
    detector: Conv,
    descriptor: Conv,
    clip: f32,
    scale: f32,
}

impl KeyNetCpu {
    /// The network of a burn keypoint network.
    pub fn of(net: &KeyNet) -> Self {
        Self {
            convs: [&net.conv1, &net.conv2, &net.conv3, &net.conv4].map(Conv::of),
            detector: Conv::of(&net.detector),
            descriptor: Conv::of(&net.descriptor),
            clip: net.config.height_clip,
            scale: net.config.height_scale,
        }
    }

    /// Heatmap and unit descriptors of one DEM grid (heights in metres, side a multiple of 4).
    pub fn dense(&self, dem: &Grid) -> DenseKeypoints {
        let n = dem.n;
        let input = dem.data.iter().map(|h| h.clamp(0.0, self.clip) / self.scale).collect();
        let [c1, c2, c3, c4] = &self.convs;
        let x = c1.forward(&Planes::new(1, n, n, input)).relu().max_pool2();
        let x = c2.forward(&x).relu().max_pool2();
        let x = c4.forward(&c3.forward(&x).relu()).relu();
        let logits = self.detector.forward(&x);
        let mut desc = self.descriptor.forward(&x);
        let s = x.h * x.w;
        // Softmax over the classes of each block, class by class (each block's sums run
        // over the classes in order, as they would block by block).
        let mut probs = logits.data;
        let mut top = vec![f32::NEG_INFINITY; s];
        for class in probs.chunks_exact(s) {
            top.iter_mut().zip(class).for_each(|(t, &v)| *t = t.max(v));
        }
        let mut total = vec![0.0f32; s];
        for class in probs.chunks_exact_mut(s) {
            for ((v, t), sum) in class.iter_mut().zip(&top).zip(total.iter_mut()) {
                *v = (*v - t).exp();
                *sum += *v;
            }
        }
        for class in probs.chunks_exact_mut(s) {
            class.iter_mut().zip(&total).for_each(|(v, sum)| *v /= sum);
        }
        // Unit length per block, with burn's 1e-12 inside the root.
        let dim = desc.c;
        let mut norm = vec![0.0f32; s];
        for channel in desc.data.chunks_exact(s) {
            norm.iter_mut().zip(channel).for_each(|(n, v)| *n += v.powi(2));
        }
        norm.iter_mut().for_each(|n| *n = (*n + 1e-12).sqrt());
        for channel in desc.data.chunks_exact_mut(s) {
            channel.iter_mut().zip(&norm).for_each(|(v, n)| *v /= n);
        }
        DenseKeypoints { n, heat: depth_to_space(&probs, n / BLOCK), dim, descriptors: desc.data }
    }
}

/// A latent made ready for pair scoring: its DYT spectrum and its head features.
#[derive(Clone, Debug)]
pub struct ScoredLatent {
    spectrum: PolarSpectrum,
    features: Planes,
}

/// One pair's DYT yaw and learned distance.
#[derive(Clone, Debug, PartialEq)]
pub struct PairScore {
    /// The learned distance.
    pub distance: f32,
    /// The DYT's yaw of the candidate relative to the query.
    pub yaw: FastYaw,
}

/// The DYT and the distance head of a model: [`FinderNet::pair`] without burn.
pub struct PairScorer {
    fft: PolarFft,
    temperature: f32,
    channels: usize,
    side: usize,
    feat1: Conv,
    feat2: Conv,
    diff1: Conv,
    diff2: Conv,
    fc1: Dense,
    fc2: Dense,
}

impl PairScorer {
    /// The scorer of a burn model.
    pub fn of(model: &FinderNet) -> Self {
        let c: &ModelConfig = &model.config;
        let h: &DistanceHead = &model.head;
        Self {
            fft: PolarFft::new(c),
            temperature: c.dyt_temperature,
            channels: c.latent_channels,
            side: c.latent_side(),
            feat1: Conv::of(&h.feat1),
            feat2: Conv::of(&h.feat2),
            diff1: Conv::of(&h.diff1),
            diff2: Conv::of(&h.diff2),
            fc1: Dense::of(&h.fc1),
            fc2: Dense::of(&h.fc2),
        }
    }

    /// A query's side of its pairs (a flat latent of the model's shape).
    pub fn query(&self, latent: &[f32]) -> ScoredLatent {
        ScoredLatent {
            spectrum: self.fft.spectrum(latent, self.channels, self.side),
            features: self.features(latent.to_vec()),
        }
    }

    /// The yaw and distance of a candidate latent against a prepared query.
    pub fn score(&self, query: &ScoredLatent, cand: &[f32]) -> PairScore {
        let spectrum = self.fft.spectrum(cand, self.channels, self.side);
        let yaw = yaw_of(&self.fft, &query.spectrum, &spectrum, self.temperature);
        let aligned = self.features(rotate_latent(cand, self.channels, self.side, yaw.yaw));
        let (fq, fc) = (&query.features, &aligned);
        let p = fq.h * fq.w;
        // All pairs: D[c, i, j] = |fq[c, i] - fc[c, j]|.
        let mut d = Vec::with_capacity(fq.c * p * p);
        for c in 0..fq.c {
            let (a, b) = (fq.plane(c), fc.plane(c));
            for &x in a {
                d.extend(b.iter().map(|&y| (x - y).abs()));
            }
        }
        let x = self.diff1.forward(&Planes::new(fq.c, p, p, d)).relu();
        let x = self.diff2.forward(&x).relu();
        let hidden: Vec<f32> = self.fc1.forward(&x.data).into_iter().map(|v| v.max(0.0)).collect();
        let out = self.fc2.forward(&hidden)[0];
        PairScore { distance: softplus(out), yaw }
    }

    fn features(&self, latent: Vec<f32>) -> Planes {
        let z = Planes::new(self.channels, self.side, self.side, latent);
        let x = self.feat1.forward(&z).relu().max_pool2();
        self.feat2.forward(&x).relu().max_pool2()
    }
}

/// burn's softplus with beta 1: `ln(1 + e^x)`, linear above 20 (as burn/PyTorch's threshold).
fn softplus(x: f32) -> f32 {
    if x > 20.0 { x } else { x.exp().ln_1p() }
}

/// A latent `[channels, side, side]` turned by `yaw` (radians) as the DYT's rotation sampler
/// turns it ([`crate::model::dyt::rotate`]: an affine grid and bilinear sampling with aligned
/// corners, zero outside).
pub fn rotate_latent(latent: &[f32], channels: usize, side: usize, yaw: f32) -> Vec<f32> {
    assert_eq!(latent.len(), channels * side * side, "latent of channels * side^2 values");
    let (s, c) = yaw.sin_cos();
    let half = (side - 1) as f32 / 2.0;
    let taps: Vec<[(usize, f32); 4]> = (0..side * side)
        .map(|cell| {
            let (y, x) = ((cell / side) as f32 / half - 1.0, (cell % side) as f32 / half - 1.0);
            let (gx, gy) = (c * x - s * y, s * x + c * y);
            bilinear_taps(side, (gy + 1.0) * half, (gx + 1.0) * half)
        })
        .collect();
    latent.chunks_exact(side * side).flat_map(|p| taps.iter().map(move |t| gather(p, t))).collect()
}
