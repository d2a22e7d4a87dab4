//! The CPU networks against burn's `forward` of the same modules, on real KITTI DEMs with
//! the shipped weights and on freshly initialised networks of other widths.

use burn::prelude::*;

use super::*;
use crate::canon::canonicalise;
use crate::dem::Dem;
use crate::keynet::net::{KeyNet, KeyNetConfig};
use crate::model::{FinderNet, ModelConfig, latent_tensor, latents_to_vecs, weights};
use crate::register::grid::Grid;

/// Latents of the four real KITTI 00 samples (94, 95, 198, 199), encoded by `model`.
fn real_latents(model: &FinderNet, device: &Device) -> Vec<Vec<f32>> {
    let root = crate::cloud::real_data_dir().join("kitti00_samples");
    let dems: Vec<Vec<f32>> = ["000094.bin", "000095.bin", "000198.bin", "000199.bin"]
        .iter()
        .map(|f| {
            let scan = crate::cloud::read_cloud(&root.join(f)).unwrap().cloud;
            Dem::from_scan(&scan, &canonicalise(&scan).unwrap(), model.config.dem).data
        })
        .collect();
    let refs: Vec<&[f32]> = dems.iter().map(Vec::as_slice).collect();
    latents_to_vecs(model.encode(model.dem_tensor(&refs, device)))
}

/// A seeded pseudo-random latent in [-1, 2) (a freshly initialised network's input).
fn noise(len: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    (0..len)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 40) as f32 / (1u64 << 24) as f32 * 3.0 - 1.0
        })
        .collect()
}

fn largest_difference(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "same length");
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

fn burn_decode(model: &FinderNet, latents: &[&[f32]], device: &Device) -> Vec<f32> {
    model.decode(latent_tensor(&model.config, latents, device)).into_data().try_into_vec::<f32>().unwrap()
}

fn check_decoder(model: &FinderNet, latents: &[Vec<f32>], device: &Device) {
    let c = &model.config;
    let cpu = DecoderCpu::of(&model.decoder);
    for (k, l) in latents.iter().enumerate() {
        let want = burn_decode(model, &[l], device);
        let got = cpu.forward(l, c.latent_channels, c.latent_side());
        let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1.0);
        let d = largest_difference(&got, &want);
        assert!(d <= 1e-5 * scale, "latent {k}: decoded DEMs differ by {d} (largest value {scale})");
    }
}

/// The CPU decoder gives burn's DEM, with the shipped weights on real latents and with a
/// freshly initialised decoder of another width on random latents.
#[test]
fn the_cpu_decoder_matches_burn() {
    let device = Device::flex();
    let shipped = weights::embedded(&device).unwrap();
    check_decoder(&shipped, &real_latents(&shipped, &device), &device);
    let other = FinderNet::new(ModelConfig { decoder_channels: Some(12), ..ModelConfig::default() }, &device);
    let len = other.config.latent_len();
    check_decoder(&other, &[noise(len, 1), noise(len, 2)], &device);
}

fn check_keynet(net: &KeyNet, grids: &[Grid], device: &Device) {
    let cpu = KeyNetCpu::of(net);
    for (k, g) in grids.iter().enumerate() {
        let want = net.dense_burn(&[g], device).remove(0);
        let got = cpu.dense(g);
        assert_eq!((got.n, got.dim), (want.n, want.dim), "grid {k}: shapes");
        let dh = largest_difference(&got.heat, &want.heat);
        let dd = largest_difference(&got.descriptors, &want.descriptors);
        assert!(dh <= 1e-5 && dd <= 1e-5, "grid {k}: heatmaps differ by {dh}, descriptors by {dd}");
    }
}

/// The CPU keypoint network gives burn's heatmap and descriptors, with the shipped network on
/// decoded real DEMs and with a freshly initialised wider one.
#[test]
fn the_cpu_keypoint_network_matches_burn() {
    let device = Device::flex();
    let model = weights::embedded(&device).unwrap();
    let c = &model.config;
    let decoder = DecoderCpu::of(&model.decoder);
    let n = c.dem.cells;
    let grids: Vec<Grid> = real_latents(&model, &device)
        .iter()
        .map(|l| Grid {
            n,
            data: decoder
                .forward(l, c.latent_channels, c.latent_side())
                .iter()
                .map(|h| (h * c.height_scale).max(0.0))
                .collect(),
        })
        .collect();
    check_keynet(&crate::keynet::embedded(&device).unwrap(), &grids, &device);
    let wide =
        KeyNet::new(KeyNetConfig { channels: [4, 12, 24], descriptor_dim: 16, ..KeyNetConfig::default() }, &device);
    let random = Grid { n: 32, data: noise(32 * 32, 3).iter().map(|v| (v + 1.0) * 3.0).collect() };
    check_keynet(&wide, &[random, grids[0].clone()], &device);
}

fn check_pairs(model: &FinderNet, pairs: &[(&[f32], &[f32])], device: &Device) {
    let scorer = PairScorer::of(model);
    for (k, (q, cand)) in pairs.iter().enumerate() {
        let out = model.pair(latent_tensor(&model.config, &[q], device), latent_tensor(&model.config, &[cand], device));
        let want_d = out.distance.into_data().try_into_vec::<f32>().unwrap()[0];
        let want_yaw = out.yaw.radians()[0];
        let got = scorer.score(&scorer.query(q), cand);
        let dy = crate::geom::angle_diff(got.yaw.yaw as f64, want_yaw as f64);
        assert!(dy < 1e-3, "pair {k}: yaw {} against burn's {want_yaw}", got.yaw.yaw);
        assert!(
            (got.distance - want_d).abs() <= 1e-3 * want_d.max(1.0),
            "pair {k}: distance {} against burn's {want_d}",
            got.distance
        );
    }
}

/// The CPU pair scorer gives burn's DYT yaw and learned distance: the shipped model on real
/// pairs (a true loop, two other places, a latent against itself turned) and a freshly
/// initialised model on random latents.
#[test]
fn the_cpu_pair_scorer_matches_burn() {
    let device = Device::flex();
    let model = weights::embedded(&device).unwrap();
    let l = real_latents(&model, &device);
    let c = &model.config;
    let turned = rotate_latent(&l[1], c.latent_channels, c.latent_side(), 0.9);
    check_pairs(&model, &[(&l[0], &l[1]), (&l[0], &l[2]), (&l[3], &l[1]), (&l[1], &turned)], &device);
    let fresh = FinderNet::new(ModelConfig::default(), &device);
    let len = fresh.config.latent_len();
    let (a, b) = (noise(len, 4), noise(len, 5));
    check_pairs(&fresh, &[(&a, &b), (&b, &a)], &device);
}

/// The CPU rotation turns a latent as burn's rotation sampler does.
#[test]
fn the_cpu_rotation_matches_the_rotation_sampler() {
    let device = Device::flex();
    let (channels, side) = (3, 16);
    let latent = noise(channels * side * side, 6);
    for yaw in [0.0f32, 0.4, -2.5] {
        let t = Tensor::<4>::from_data(TensorData::new(latent.clone(), [1, channels, side, side]), &device);
        let want = crate::model::dyt::rotate(
            t,
            Tensor::from_data([yaw.cos()], &device),
            Tensor::from_data([yaw.sin()], &device),
        )
        .into_data()
        .try_into_vec::<f32>()
        .unwrap();
        let d = largest_difference(&rotate_latent(&latent, channels, side, yaw), &want);
        assert!(d < 1e-5, "yaw {yaw}: differs by {d}");
    }
}

/// Each convolution path (1 x 1, "same" 3 x 3 and 5 x 5 without the im2col copy, a strided
/// one through it) and the 2 x 2 max pooling give burn's output, on maps of odd sizes.
#[test]
fn the_cpu_layers_match_burn_on_odd_sizes() {
    use burn::nn::PaddingConfig2d;
    use burn::nn::conv::Conv2dConfig;
    use burn::nn::pool::MaxPool2dConfig;
    let device = Device::flex();
    let (c, h, w) = (3, 13, 9);
    let x = noise(c * h * w, 7);
    let input = Tensor::<4>::from_data(TensorData::new(x.clone(), [1, c, h, w]), &device);
    let planes = Planes::new(c, h, w, x);
    let cases = [
        Conv2dConfig::new([c, 5], [1, 1]),
        Conv2dConfig::new([c, 4], [3, 3]).with_padding(PaddingConfig2d::Same),
        Conv2dConfig::new([c, 2], [5, 5]).with_padding(PaddingConfig2d::Same),
        Conv2dConfig::new([c, 4], [3, 3]).with_stride([2, 2]).with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1)),
    ];
    for (k, cfg) in cases.iter().enumerate() {
        let layer = cfg.init(&device);
        let want = layer.forward(input.clone());
        let [_, oc, oh, ow] = want.dims();
        let got = layers::Conv::of(&layer).forward(&planes);
        assert_eq!((got.c, got.h, got.w), (oc, oh, ow), "convolution {k}: output shape");
        let d = largest_difference(&got.data, &want.into_data().try_into_vec::<f32>().unwrap());
        assert!(d <= 1e-5, "convolution {k}: outputs differ by {d}");
    }
    let want = MaxPool2dConfig::new([2, 2]).init().forward(input);
    let [_, _, ph, pw] = want.dims();
    let got = planes.max_pool2();
    assert_eq!((got.c, got.h, got.w), (c, ph, pw), "pooled shape (odd rows and columns dropped)");
    assert_eq!(got.data, want.into_data().try_into_vec::<f32>().unwrap(), "pooled values");
}
