//! Loop-closure speed on this machine: register one candidate pair from its keyframes
//! (dequantise + decode + DYT + keypoints + RANSAC + dense refinement + SE(3)), with the
//! learned and with the classical keypoints, against
//! point-to-plane ICP on the raw clouds of the same pair in the same run.
//!
//! Also the broker's per-candidate cost once both keyframes are prepared (decoded, smoothed,
//! keypoints detected) when stored.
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
use findernet::model::weights;
use findernet::pipeline::keyframe_of;
use findernet::register::{Keypoints, RegisterConfig, prepare_keyframes, register_keyframes, register_prepared};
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
        let prepared = prepare_keyframes(&model, &[&kfs[0], &kfs[1]], &cfg, keypoints, &device).expect("prepares");
        c.bench_function(&format!("register_pair_prepared_keyframes_{name}"), |b| {
            b.iter(|| {
                register_prepared(&model, black_box(&prepared[0]), black_box(&prepared[1]), &cfg, keypoints, &device)
                    .expect("registers")
            })
        });
    }
    // The keypoint network alone on decoded DEMs, one DEM and two in a batch (a pair).
    let dems = findernet::register::decode_dems(
        &model,
        &[kfs[0].latent.dequantise().as_slice(), kfs[1].latent.dequantise().as_slice()],
        &device,
    );
    c.bench_function("keynet_dense_1", |b| b.iter(|| net.dense(&[black_box(&dems[0])], &device)));
    c.bench_function("keynet_dense_2", |b| b.iter(|| net.dense(&[black_box(&dems[0]), black_box(&dems[1])], &device)));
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
