//! Registration of real scans from their keyframes alone, against the given transforms.

use burn::prelude::*;
use nalgebra::Isometry3;

use super::se3::errors;
use super::{RegisterConfig, register_keyframes};
use crate::cloud::poses::{read_kitti_calib_tr, read_kitti_poses, read_transform, relative_velo};
use crate::cloud::read_cloud;
use crate::codec::Keyframe;
use crate::model::{FinderNet, weights};
use crate::pipeline::keyframe_of;

/// The keyframe of a scan after a trip through the wire format.
fn wire_keyframe(model: &FinderNet, path: &std::path::Path, device: &Device) -> Keyframe {
    let scan = read_cloud(path).unwrap().cloud;
    let (kf, _) = keyframe_of(model, &scan, crate::pipeline::DEFAULT_BITS, device).unwrap();
    Keyframe::decode(&kf.encode()).unwrap()
}

fn kitti00_truth(i: usize, j: usize) -> Isometry3<f64> {
    let root = crate::cloud::real_data_dir();
    let poses = read_kitti_poses(&root.join("kitti_poses/00.txt")).unwrap().poses;
    let tr = read_kitti_calib_tr(&root.join("kitti_calib/Tr_velo_to_cam.txt"), Some(0)).unwrap();
    relative_velo(&poses[i], &poses[j], &tr)
}

/// Registers b onto a and returns (TE m, 3-D RE deg, inliers).
fn register(model: &FinderNet, a: &std::path::Path, b: &std::path::Path) -> (Isometry3<f64>, usize) {
    let device = Device::flex();
    let (ka, kb) = (wire_keyframe(model, a, &device), wire_keyframe(model, b, &device));
    let r = register_keyframes(model, &ka, &kb, &RegisterConfig::default(), &device).unwrap();
    (r.transform, r.planar.inliers)
}

/// The consecutive KITTI 00 pairs register from their keyframes within 0.3 m and 1 degree
/// of the ground truth (poses + calibration), and with many more inliers than a pair of
/// different places gets (if that pair registers at all).
#[test]
fn kitti_consecutive_pairs_register_from_latents() {
    let model = weights::embedded(&Device::flex()).unwrap();
    let dir = crate::cloud::real_data_dir().join("kitti00_samples");
    let f = |i: usize| dir.join(format!("{i:06}.bin"));
    let mut true_inliers = Vec::new();
    for (i, j) in [(94, 95), (198, 199), (95, 94)] {
        let (t, inliers) = register(&model, &f(i), &f(j));
        let (te, _, re) = errors(&t, &kitti00_truth(i, j));
        assert!(te <= 0.3 && re <= 1.0, "{i}/{j}: TE {te:.3} m, RE {re:.3} deg, {inliers} inliers");
        true_inliers.push(inliers);
    }
    let device = Device::flex();
    let (ka, kb) = (wire_keyframe(&model, &f(94), &device), wire_keyframe(&model, &f(198), &device));
    let cross =
        register_keyframes(&model, &ka, &kb, &RegisterConfig::default(), &device).map_or(0, |r| r.planar.inliers);
    assert!(true_inliers.iter().all(|&n| n >= 2 * cross.max(3)), "true pairs {true_inliers:?}, cross pair {cross}");
}

/// The small_gicp pair (source into target) registers within 0.3 m and 1 degree of its
/// GICP transform.
#[test]
fn small_gicp_pair_registers_from_latents() {
    let model = weights::embedded(&Device::flex()).unwrap();
    let dir = crate::cloud::real_data_dir().join("registration_pairs/small_gicp");
    let truth = read_transform(&dir.join("T_target_source.txt")).unwrap();
    let (t, inliers) = register(&model, &dir.join("target.ply"), &dir.join("source.ply"));
    let (te, _, re) = errors(&t, &truth);
    assert!(te <= 0.3 && re <= 1.0, "TE {te:.3} m, RE {re:.3} deg, {inliers} inliers");
}

/// A latent of the wrong shape is refused with an error naming both shapes.
#[test]
fn wrong_latent_shape_is_an_error() {
    let device = Device::flex();
    let model = weights::embedded(&device).unwrap();
    let dir = crate::cloud::real_data_dir().join("kitti00_samples");
    let ka = wire_keyframe(&model, &dir.join("000094.bin"), &device);
    let mut kb = ka.clone();
    kb.latent = crate::codec::QuantisedLatent::quantise(&[0.0; 4 * 16 * 16], [4, 16, 16]);
    let err = register_keyframes(&model, &ka, &kb, &RegisterConfig::default(), &device).unwrap_err();
    assert!(err.to_string().contains("[4, 16, 16]") && err.to_string().contains("[4, 32, 32]"), "{err}");
}
