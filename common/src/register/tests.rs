//! Registration of real scans from their keyframes alone, against the given transforms.

use burn::prelude::*;
use nalgebra::Isometry3;

use super::se3::errors;
use super::{KeypointMethod, Keypoints, RegisterConfig, YawSearchError, register_keyframes};
use crate::cloud::poses::{read_kitti_calib_tr, read_kitti_poses, read_transform, relative_velo};
use crate::cloud::read_cloud;
use crate::codec::Keyframe;
use crate::keynet::net::KeyNet;
use crate::model::{FinderNet, weights};
use crate::pipeline::keyframe_of;

/// The keyframe of a scan after a trip through the wire format.
fn wire_keyframe(model: &FinderNet, path: &std::path::Path, device: &Device) -> Keyframe {
    let scan = read_cloud(path).unwrap().cloud;
    let (kf, _) = keyframe_of(model, &scan, crate::pipeline::DEFAULT_BITS, device).unwrap();
    Keyframe::decode(&kf.encode()).unwrap()
}

/// The wire keyframes of the consecutive KITTI 00 samples 94 and 95.
fn consecutive_keyframes(model: &FinderNet, device: &Device) -> (Keyframe, Keyframe) {
    let dir = crate::cloud::real_data_dir().join("kitti00_samples");
    (wire_keyframe(model, &dir.join("000094.bin"), device), wire_keyframe(model, &dir.join("000095.bin"), device))
}

fn kitti00_truth(i: usize, j: usize) -> Isometry3<f64> {
    let root = crate::cloud::real_data_dir();
    let poses = read_kitti_poses(&root.join("kitti_poses/00.txt")).unwrap().poses;
    let tr = read_kitti_calib_tr(&root.join("kitti_calib/Tr_velo_to_cam.txt"), Some(0)).unwrap();
    relative_velo(&poses[i], &poses[j], &tr)
}

/// The shipped model and keypoint network on the CPU.
fn shipped() -> (Device, FinderNet, KeyNet) {
    let device = Device::flex();
    let model = weights::embedded(&device).unwrap();
    let net = crate::keynet::embedded(&device).unwrap();
    (device, model, net)
}

/// Both keypoint kinds, each alone (no fallback): the learned ones must stand on their own.
fn methods(net: &KeyNet) -> [(Keypoints<'_>, KeypointMethod); 2] {
    [(Keypoints::Learned(net), KeypointMethod::Learned), (Keypoints::Classical, KeypointMethod::Classical)]
}

fn alone() -> RegisterConfig {
    RegisterConfig { fallback: false, ..RegisterConfig::default() }
}

/// Registers b onto a and returns (TE m, 3-D RE deg, inliers); checks which keypoints did it.
fn register(
    model: &FinderNet,
    keypoints: (Keypoints, KeypointMethod),
    a: &std::path::Path,
    b: &std::path::Path,
) -> (Isometry3<f64>, usize) {
    let device = Device::flex();
    let (ka, kb) = (wire_keyframe(model, a, &device), wire_keyframe(model, b, &device));
    let r = register_keyframes(model, &ka, &kb, &alone(), keypoints.0, &device).unwrap();
    assert_eq!(r.planar.method, keypoints.1);
    (r.transform, r.planar.inliers)
}

/// With learned and with classical keypoints, the consecutive KITTI 00 pairs register from
/// their keyframes within 0.3 m and 1 degree of the ground truth (poses + calibration), and
/// with many more inliers than a pair of different places gets (if that pair registers).
#[test]
fn kitti_consecutive_pairs_register_from_latents() {
    let (device, model, net) = shipped();
    let dir = crate::cloud::real_data_dir().join("kitti00_samples");
    let f = |i: usize| dir.join(format!("{i:06}.bin"));
    let (ka, kb) = (wire_keyframe(&model, &f(94), &device), wire_keyframe(&model, &f(198), &device));
    for m in methods(&net) {
        let mut true_inliers = Vec::new();
        for (i, j) in [(94, 95), (198, 199), (95, 94)] {
            let (t, inliers) = register(&model, m, &f(i), &f(j));
            let (te, _, re) = errors(&t, &kitti00_truth(i, j));
            assert!(te <= 0.3 && re <= 1.0, "{:?} {i}/{j}: TE {te:.3} m, RE {re:.3} deg, {inliers} inliers", m.1);
            true_inliers.push(inliers);
        }
        let cross = register_keyframes(&model, &ka, &kb, &alone(), m.0, &device).map_or(0, |r| r.planar.inliers);
        assert!(
            true_inliers.iter().all(|&n| n >= 2 * cross.max(3)),
            "{:?}: true pairs {true_inliers:?}, cross pair {cross}",
            m.1
        );
    }
}

/// With learned and with classical keypoints, the small_gicp pair (source into target)
/// registers within 0.3 m and 1 degree of its GICP transform.
#[test]
fn small_gicp_pair_registers_from_latents() {
    let (_, model, net) = shipped();
    let dir = crate::cloud::real_data_dir().join("registration_pairs/small_gicp");
    let truth = read_transform(&dir.join("T_target_source.txt")).unwrap();
    for m in methods(&net) {
        let (t, inliers) = register(&model, m, &dir.join("target.ply"), &dir.join("source.ply"));
        let (te, _, re) = errors(&t, &truth);
        assert!(te <= 0.3 && re <= 1.0, "{:?}: TE {te:.3} m, RE {re:.3} deg, {inliers} inliers", m.1);
    }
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
    let err =
        register_keyframes(&model, &ka, &kb, &RegisterConfig::default(), Keypoints::Classical, &device).unwrap_err();
    assert!(err.to_string().contains("[4, 16, 16]") && err.to_string().contains("[4, 32, 32]"), "{err}");
}

/// The candidate's side computed ahead ([`super::turned_features`]) gives the registration
/// [`super::register_given_yaws`] computes itself, over a fan of yaw hypotheses and the
/// spectral ones (so a feature set paired with the wrong yaw would show), for a true pair and
/// for two different places.
#[test]
fn candidate_side_computed_ahead_registers_alike() {
    use super::{prepare_candidates, register_given_yaws, register_turned, turned_features};
    let (device, model, net) = shipped();
    let dir = crate::cloud::real_data_dir().join("kitti00_samples");
    let kf = |i: usize| wire_keyframe(&model, &dir.join(format!("{i:06}.bin")), &device);
    // With spectral hypotheses too, whose candidate side register_turned computes itself.
    let cfg = RegisterConfig { yaw_fan_steps: 2, yaw_fan_deg: 4.0, spectral_peaks: 1, ..RegisterConfig::default() };
    let resolution = model.config.dem.resolution;
    for (i, j) in [(94, 95), (94, 198)] {
        let (a, b) = (kf(i), kf(j));
        let p = prepare_candidates(&model, &net, &[&a, &b], &cfg).unwrap();
        let yaws = cfg.with_fan(vec![0.05]);
        let given = register_given_yaws(resolution, &p[0], &p[1], &yaws, &cfg, Keypoints::Learned(&net));
        let turned = turned_features(&net, &p[1].dem, &yaws, &cfg);
        assert_eq!(turned.iter().map(|t| t.0).collect::<Vec<_>>(), yaws);
        let ahead = register_turned(resolution, &p[0], &p[1], &turned, &cfg, &net);
        assert_same_registration(given, ahead, &format!("{i}/{j}"));
    }
}

/// Two registrations agree: the same transform, yaw, inliers and keypoints, or the same error.
fn assert_same_registration(
    g: Result<super::Registration, super::RegisterError>,
    h: Result<super::Registration, super::RegisterError>,
    what: &str,
) {
    match (g, h) {
        (Ok(g), Ok(h)) => {
            assert_eq!(
                (g.transform, g.dyt_yaw, g.planar.inliers),
                (h.transform, h.dyt_yaw, h.planar.inliers),
                "{what}"
            );
            assert_eq!(g.planar.method, h.planar.method, "{what}");
        }
        (Err(g), Err(h)) => assert_eq!(g.to_string(), h.to_string(), "{what}"),
        (g, h) => panic!("{what}: {:?} against {:?}", g.map(|r| r.planar.inliers), h.map(|r| r.planar.inliers)),
    }
}

/// A DEM prepared for learned keypoints computes no classical ones ahead; they are computed
/// when a registration first needs them and kept, and registrations from the kept ones,
/// under another yaw each time, are those of DEMs freshly prepared (so a query registered
/// against several candidates detects and describes its corners once).
#[test]
fn classical_keypoints_are_kept_and_register_alike() {
    use super::{prepare_candidates, register_given_yaws};
    let (device, model, net) = shipped();
    let (a, b) = consecutive_keyframes(&model, &device);
    let cfg = RegisterConfig::default();
    let resolution = model.config.dem.resolution;
    let kept = prepare_candidates(&model, &net, &[&a, &b], &cfg).unwrap();
    assert!(kept[0].dem.corners.get().is_none() && kept[1].dem.corners.get().is_none(), "no classical keypoints ahead");
    for yaw in [0.02f32, -0.4, 0.02] {
        let fresh = prepare_candidates(&model, &net, &[&a, &b], &cfg).unwrap();
        let once = register_given_yaws(resolution, &fresh[0], &fresh[1], &[yaw], &cfg, Keypoints::Classical);
        let again = register_given_yaws(resolution, &kept[0], &kept[1], &[yaw], &cfg, Keypoints::Classical);
        assert!(kept[0].dem.corners.get().is_some() && kept[1].dem.corners.get().is_some(), "kept after use");
        assert_same_registration(once, again, &format!("yaw {yaw}"));
    }
}

/// A yaw search without the DYT's estimate, with a negative or non-finite fan, or with fan
/// steps but no spacing is refused; the library's and a fanned search pass.
#[test]
fn yaw_searches_that_cannot_run_are_refused() {
    let with = |yaw_hypotheses, yaw_fan_steps, yaw_fan_deg| {
        RegisterConfig { yaw_hypotheses, yaw_fan_steps, yaw_fan_deg, ..RegisterConfig::default() }.check_yaw_search()
    };
    assert!(RegisterConfig::default().check_yaw_search().is_ok());
    assert!(with(1, 3, 2.0).is_ok());
    assert!(matches!(with(0, 0, 0.0), Err(YawSearchError::NoHypothesis)));
    for deg in [-1.0, f32::NAN, f32::INFINITY] {
        assert!(matches!(with(1, 0, deg), Err(YawSearchError::Fan(_))), "{deg}");
    }
    assert!(matches!(with(1, 2, 0.0), Err(YawSearchError::Fan(_))));
}

/// Seeded with a yaw 40 degrees wrong (more than the RANSAC gate and any fan we use), a true
/// pair does not register within 0.3 m / 1 degree from that yaw alone; with one spectral
/// peak of its decoded DEMs (two hypotheses) it does, and the spectral yaw is not tried
/// again when the seed already lies within a degree of it.
#[test]
fn spectral_hypotheses_recover_a_wrong_seed_yaw() {
    use super::{prepare_candidates, register_given_yaws};
    let (device, model, net) = shipped();
    let (a, b) = consecutive_keyframes(&model, &device);
    let truth = kitti00_truth(94, 95);
    let resolution = model.config.dem.resolution;
    let wrong = [40.0f32.to_radians()];
    let lands = |cfg: &RegisterConfig| {
        let p = prepare_candidates(&model, &net, &[&a, &b], cfg).unwrap();
        register_given_yaws(resolution, &p[0], &p[1], &wrong, cfg, Keypoints::Learned(&net)).is_ok_and(|r| {
            let (te, _, re) = errors(&r.transform, &truth);
            te <= 0.3 && re <= 1.0
        })
    };
    assert!(!lands(&RegisterConfig::default()), "a 40 degree seed alone should not land");
    let spectral = RegisterConfig { spectral_peaks: 1, ..RegisterConfig::default() };
    assert!(lands(&spectral), "the spectral hypotheses should recover the yaw");
    let p = prepare_candidates(&model, &net, &[&a, &b], &spectral).unwrap();
    let found = spectral.with_spectral(&wrong, &p[0].dem, &p[1].dem);
    assert_eq!(found.len(), 3, "the seed and the peak's two yaws: {found:?}");
    assert_eq!(spectral.with_spectral(&found[1..2], &p[0].dem, &p[1].dem).len(), 2, "no yaw tried twice");
}
