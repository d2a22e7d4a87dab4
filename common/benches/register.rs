//! Loop-closure speed on this machine: register one candidate pair from its keyframes
//! (dequantise + decode + DYT + keypoints + RANSAC + dense refinement + SE(3)), with the
//! learned and with the classical keypoints, against
//! point-to-plane ICP on the raw clouds of the same pair in the same run.
//!
//! Also the broker's per-candidate cost once both keyframes are prepared (decoded, smoothed,
//! keypoints detected) when stored, and each stage of a learned registration alone.
//!
//! Run: `cargo bench --workspace --bench register`. Uses the shipped model and the real
//! KITTI 00 pair 94/95.

mod support;

use std::hint::black_box;

use burn::prelude::*;
use criterion::{Criterion, criterion_group, criterion_main};
use findernet::baseline::icp::{IcpConfig, icp};
use findernet::cloud::read_cloud;
use findernet::codec::Keyframe;
use findernet::keynet::features::match_learned;
use findernet::keynet::features_turned;
use findernet::model::latent_tensor;
use findernet::model::weights;
use findernet::pipeline::keyframe_of;
use findernet::register::se2::{ransac_given_yaw, refine_dense};
use findernet::register::{
    Keypoints, RegisterConfig, decode_dems, prepare_keyframes, register_keyframes, register_prepared,
};
use nalgebra::Isometry3;

fn bench(c: &mut Criterion) {
    let device = Device::flex();
    let model = weights::embedded(&device).expect("shipped model loads");
    let clouds: Vec<_> = ["000094.bin", "000095.bin"]
        .iter()
        .map(|f| read_cloud(&support::kitti_sample(f)).expect("real scan").cloud)
        .collect();
    let kfs: Vec<Keyframe> = clouds
        .iter()
        .map(|cl| {
            Keyframe::decode(
                &keyframe_of(&model, cl, findernet::pipeline::DEFAULT_BITS, &device).expect("ground").0.encode(),
            )
            .expect("round trip")
        })
        .collect();
    let cfg = RegisterConfig::default();
    let net = findernet::keynet::embedded(&device).expect("shipped keypoint network loads");
    for (name, keypoints) in [("learned", Keypoints::Learned(&net)), ("classical", Keypoints::Classical)] {
        c.bench_function(&format!("register_pair_from_keyframes_{name}"), |b| {
            b.iter(|| {
                register_keyframes(&model, black_box(&kfs[0]), black_box(&kfs[1]), &cfg, keypoints, &device)
                    .expect("registers")
            })
        });
        // The broker's case: both keyframes decoded and prepared once, when stored.
        let prepared = prepare_keyframes(&model, &[&kfs[0], &kfs[1]], &cfg, keypoints).expect("prepares");
        c.bench_function(&format!("register_pair_prepared_keyframes_{name}"), |b| {
            b.iter(|| {
                register_prepared(&model, black_box(&prepared[0]), black_box(&prepared[1]), &cfg, keypoints, &device)
                    .expect("registers")
            })
        });
    }
    // The keypoint network alone on decoded DEMs, one DEM and two in a batch (a pair).
    let dems = decode_dems(&model, &[kfs[0].latent.dequantise().as_slice(), kfs[1].latent.dequantise().as_slice()]);
    c.bench_function("keynet_dense_1", |b| b.iter(|| net.dense(&[black_box(&dems[0])])));
    c.bench_function("keynet_dense_2", |b| b.iter(|| net.dense(&[black_box(&dems[0]), black_box(&dems[1])])));
    // The same network read from burn once (the broker's case), against the above in this run.
    let cpu = findernet::infer::KeyNetCpu::of(&net);
    c.bench_function("keynet_cpu_built_once_1", |b| b.iter(|| cpu.dense(black_box(&dems[0]))));
    // The other stages of a learned registration, one by one.
    let latents: Vec<Vec<f32>> = kfs.iter().map(|k| k.latent.dequantise()).collect();
    let refs: Vec<&[f32]> = latents.iter().map(Vec::as_slice).collect();
    c.bench_function("stage_decode_2", |b| b.iter(|| decode_dems(&model, black_box(&refs))));
    let mc = &model.config;
    c.bench_function("stage_dyt_yaw", |b| {
        b.iter(|| {
            model
                .yaw(
                    latent_tensor(mc, &[black_box(refs[0])], &device),
                    latent_tensor(mc, &[black_box(refs[1])], &device),
                )
                .radians()
        })
    });
    let yaw = model.yaw(latent_tensor(mc, &[refs[0]], &device), latent_tensor(mc, &[refs[1]], &device)).radians()[0];
    let features = features_turned(&net, &[(&dems[0], 0.0), (&dems[1], yaw)], &cfg.learned);
    c.bench_function("stage_match_learned", |b| {
        b.iter(|| match_learned(black_box(&features[0]), black_box(&features[1]), &cfg.learned))
    });
    let matches = match_learned(&features[0], &features[1], &cfg.learned);
    let (pa, pb): (Vec<_>, Vec<_>) =
        matches.iter().map(|&(i, j)| (features[0].points[i], features[1].points[j])).unzip();
    c.bench_function("stage_ransac", |b| {
        b.iter(|| ransac_given_yaw(black_box(&pa), black_box(&pb), yaw, &cfg.se2, cfg.min_inliers))
    });
    let (motion, _) = ransac_given_yaw(&pa, &pb, yaw, &cfg.se2, cfg.min_inliers).expect("consensus");
    let smooth: Vec<_> = dems.iter().map(|g| g.blurred(cfg.keypoints.smooth_sigma)).collect();
    c.bench_function("stage_refine_dense", |b| {
        b.iter(|| refine_dense(black_box(&smooth[0]), black_box(&smooth[1]), motion, &cfg.se2))
    });
    let icp_cfg = IcpConfig::default();
    let mut group = c.benchmark_group("baseline");
    group.sample_size(10);
    group.bench_function("icp_point_to_plane_raw_clouds", |b| {
        b.iter(|| icp(black_box(&clouds[1]), black_box(&clouds[0]), Isometry3::identity(), &icp_cfg).expect("icp"))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
