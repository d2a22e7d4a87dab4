//! Tests of the model: DYT geometry, gradients, persistence, and a tiny training run.

use burn::prelude::*;

use super::dyt::{estimate_yaw, rotate, to_polar};
use super::train::{TrainConfig, TrainData, train};
use super::triplets::Triplet;
use super::{FinderNet, ModelConfig, weights};
use crate::canon::canonicalise;
use crate::dem::{Dem, DemConfig};
use crate::demcache::DemSet;
use crate::geom::GroundFrame;

/// A freshly initialised model, the same for the same seed whatever other tests run.
fn seeded_model(cfg: ModelConfig, device: &Device, seed: u64) -> FinderNet {
    let _guard = super::test_rng_lock();
    device.seed(seed);
    FinderNet::new(cfg, device)
}

fn small_config() -> ModelConfig {
    ModelConfig {
        dem: DemConfig { cells: 64, resolution: 0.8, max_height: 25.5 },
        polar_angles: 90,
        ..ModelConfig::default()
    }
}

/// DEMs of the four real KITTI 00 samples (94, 95, 198, 199) on the given grid.
fn real_dems(cfg: DemConfig) -> Vec<Vec<f32>> {
    let root = crate::cloud::real_data_dir().join("kitti00_samples");
    ["000094.bin", "000095.bin", "000198.bin", "000199.bin"]
        .iter()
        .map(|f| {
            let scan = crate::cloud::read_cloud(&root.join(f)).unwrap().cloud;
            Dem::from_scan(&scan, &canonicalise(&scan).unwrap(), cfg).data
        })
        .collect()
}

fn values(t: Tensor<1>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().unwrap()
}

/// The tensor rotation sampler turns a DEM the same way as rotating its scan: it matches
/// `Dem::rotated` (nearest-neighbour on the CPU) inside the inscribed disc.
#[test]
fn rotation_sampler_matches_scan_rotation() {
    let cfg = DemConfig { cells: 64, resolution: 0.8, max_height: 25.5 };
    let dem = Dem { config: cfg, data: real_dems(cfg).swap_remove(0) };
    let device = Device::flex();
    let yaw = 0.7f32;
    let x = Tensor::<4>::from_data(TensorData::new(dem.data.clone(), [1, 1, 64, 64]), &device);
    let r = rotate(x, Tensor::from_data([yaw.cos()], &device), Tensor::from_data([yaw.sin()], &device));
    let got = r.into_data().try_into_vec::<f32>().unwrap();
    let want = dem.rotated(yaw).data;
    let (mut close, mut total) = (0, 0);
    for row in 0..64 {
        for col in 0..64 {
            let (dr, dc) = (row as f32 - 31.5, col as f32 - 31.5);
            if dr * dr + dc * dc < 28.0 * 28.0 {
                total += 1;
                let v = got[row * 64 + col];
                let w = want[row * 64 + col];
                close += usize::from((v - w).abs() < 0.3 || (v > 0.0) == (w > 0.0) && (v - w).abs() < 0.5 * w.max(v));
            }
        }
    }
    assert!(close * 10 >= total * 8, "{close} of {total} cells agree");
}

/// The DYT recovers a known rotation of a latent to within one angular bin, for yaws all
/// around the circle.
#[test]
fn dyt_recovers_known_rotation_within_one_bin() {
    let cfg = small_config();
    let device = Device::flex();
    let model = seeded_model(cfg.clone(), &device, 3);
    let dems = real_dems(cfg.dem);
    let z = model.encode(model.dem_tensor(&[&dems[0]], &device));
    for yaw in [-2.9f32, -1.3, -0.2, 0.05, 0.9, 2.2, 3.1] {
        let turned =
            rotate(z.clone(), Tensor::from_data([yaw.cos()], &device), Tensor::from_data([yaw.sin()], &device));
        let est = model.yaw(turned, z.clone()).radians()[0];
        let err = crate::geom::angle_diff(est as f64, yaw as f64).to_degrees();
        assert!(err <= cfg.yaw_bin_deg() as f64, "yaw {yaw}: estimated {est}, error {err} deg");
    }
}

/// The yaw is a differentiable function of the latents (the gradient is not cut as in the
/// official code), and the loss gradient reaches the encoder through DYT and head.
#[test]
fn gradient_reaches_yaw_and_encoder() {
    let cfg = small_config();
    let device = Device::flex().autodiff();
    let dems = real_dems(cfg.dem);
    let model = seeded_model(cfg.clone(), &device, 4);
    // d yaw / d latent.
    let zq = model.encode(model.dem_tensor(&[&dems[0]], &device)).detach().require_grad();
    let zc = model.encode(model.dem_tensor(&[&dems[2]], &device)).detach();
    let y = estimate_yaw(
        to_polar(zq.clone(), cfg.polar_radii, cfg.polar_angles),
        to_polar(zc, cfg.polar_radii, cfg.polar_angles),
        cfg.dyt_temperature,
    );
    let grads = y.sin.sum().backward();
    let g = values(zq.grad(&grads).expect("latent has a gradient").abs().sum());
    assert!(g[0].is_finite() && g[0] > 0.0, "yaw does not depend on the latent: |grad| {}", g[0]);
    // d distance / d encoder weights.
    let x = model.dem_tensor(&[&dems[0], &dems[3]], &device);
    let z = model.encode(x);
    let out = model.pair(z.clone().narrow(0, 0, 1), z.narrow(0, 1, 1));
    let grads = (out.distance.sum() + out.yaw.cos.sum()).backward();
    let gw = model.encoder_conv1_weight_grad(&grads);
    assert!(gw > 0.0, "no gradient reaches the encoder");
}

/// A constant latent (a dead encoder output, or a featureless DEM) gives a finite yaw and a
/// finite gradient: the correlation normalisation must not take the root of zero.
#[test]
fn constant_latent_gives_finite_yaw_gradient() {
    let cfg = small_config();
    let device = Device::flex().autodiff();
    let [c, n] = [cfg.latent_channels, cfg.latent_side()];
    let zq = Tensor::<4>::zeros([1, c, n, n], &device).require_grad();
    let zc = Tensor::<4>::ones([1, c, n, n], &device);
    let y = estimate_yaw(
        to_polar(zq.clone(), cfg.polar_radii, cfg.polar_angles),
        to_polar(zc, cfg.polar_radii, cfg.polar_angles),
        cfg.dyt_temperature,
    );
    assert!(values(y.sin.clone())[0].is_finite() && values(y.cos.clone())[0].is_finite());
    let grads = (y.sin.sum() + y.cos.sum()).backward();
    let g = values(zq.grad(&grads).expect("latent has a gradient").abs().sum());
    assert!(g[0].is_finite(), "gradient of a constant latent is {}", g[0]);
}

/// Saved and reloaded weights give identical distances.
#[test]
fn save_and_reload_give_identical_distances() {
    let cfg = small_config();
    let device = Device::flex();
    let dems = real_dems(cfg.dem);
    let model = seeded_model(cfg, &device, 5);
    let score = |m: &FinderNet| {
        let z = m.encode(m.dem_tensor(&[&dems[0], &dems[1], &dems[2]], &device));
        values(m.pair(z.clone().narrow(0, 0, 2), z.narrow(0, 1, 2)).distance)
    };
    let before = score(&model);
    let dir = tempfile::tempdir().unwrap();
    weights::save(&model, dir.path()).unwrap();
    let back = weights::load(dir.path(), &device).unwrap();
    assert_eq!(back.config, model.config);
    assert_eq!(score(&back), before);
}

/// A tiny training run on the real KITTI samples (consecutive frames as positives, the
/// other place as negatives) lowers the training loss.
#[test]
fn tiny_training_run_lowers_the_loss() {
    let cfg = small_config();
    let dems = real_dems(cfg.dem);
    let set = DemSet {
        config: cfg.dem,
        ground: vec![Some(GroundFrame { roll: 0.0, pitch: 0.0, height: 1.7 }.f32_rounded()); 4],
        heights: dems.concat(),
    };
    let t = |a, p, n| Triplet { seq: 0, anchor: a, positive: p, negative: n, yaw: 0.0 };
    let triplets = vec![t(0, 1, 2), t(1, 0, 3), t(2, 3, 0), t(3, 2, 1)];
    let tc = TrainConfig { epochs: 30, batch: 4, lr: 3e-3, seed: 11, triplets_per_epoch: 0, ..TrainConfig::default() };
    let dir = tempfile::tempdir().unwrap();
    let sets = [set];
    let data = TrainData { sets: &sets, train: &triplets, val: &triplets };
    let _guard = super::test_rng_lock();
    let (_, history) = train(cfg, &data, &tc, dir.path(), false, &mut |_, _, _, _| {}).unwrap();
    let (first, last) = (history[0].loss, history.last().unwrap().loss);
    assert!(last < first * 0.9, "loss {first} -> {last}");
    assert!(dir.path().join("metrics.csv").exists() && dir.path().join("loss.svg").exists());
    assert!(dir.path().join("model.bpk").exists() && dir.path().join("checkpoint/optim.bpk").exists());
}

/// Real data check with the shipped model: on the KITTI 00 samples, the consecutive pairs
/// (94/95, 198/199) get a smaller learned distance than the cross pairs (94/198, 95/199).
#[test]
fn shipped_model_separates_real_kitti_places() {
    let device = Device::flex();
    let model = weights::embedded(&device).unwrap();
    let dems = real_dems(model.config.dem);
    let refs: Vec<&[f32]> = dems.iter().map(Vec::as_slice).collect();
    let z = model.encode(model.dem_tensor(&refs, &device));
    let pick = |idx: [usize; 2]| {
        let ids = Tensor::<1, Int>::from_data(
            TensorData::new(idx.iter().map(|&i| i as i64).collect::<Vec<_>>(), [2]),
            &device,
        );
        z.clone().select(0, ids)
    };
    // Queries (94, 198, 94, 95) against candidates (95, 199, 198, 199).
    let d = values(
        model
            .pair(Tensor::cat(vec![pick([0, 2]), pick([0, 1])], 0), Tensor::cat(vec![pick([1, 3]), pick([2, 3])], 0))
            .distance,
    );
    let (same, cross) = ([d[0], d[1]], [d[2], d[3]]);
    assert!(same[0].max(same[1]) < cross[0].min(cross[1]), "consecutive {same:?} vs cross {cross:?}");
}
