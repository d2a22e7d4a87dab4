//! Tests of the KITTI pose and calibration readers.

use super::*;
use crate::cloud::real_data_dir;
use nalgebra::{Vector3, vector};

const TWO_POSES_12: &str = "1 0 0 0.5 0 1 0 -1 0 0 1 2\n\
                            \n\
                            0 -1 0 1 1 0 0 2 0 0 1 3\n";

fn close(a: &Isometry3<f64>, b: &Isometry3<f64>, tol: f64) -> bool {
    (a.to_homogeneous() - b.to_homogeneous()).abs().max() < tol
}

/// A 12-column string (with a blank line) parses to the exact translations and rotations.
#[test]
fn twelve_columns_parse() {
    let f = parse_kitti_poses(TWO_POSES_12, Path::new("p.txt")).unwrap();
    assert_eq!(f.timestamps, None);
    assert_eq!(f.poses.len(), 2);
    assert_eq!(f.poses[0].translation.vector, vector![0.5, -1.0, 2.0]);
    let p = f.poses[1].transform_point(&Vector3::x().into());
    assert!((p.coords - vector![1.0, 3.0, 3.0]).norm() < 1e-12, "{p}");
}

/// 13 columns give timestamps; a line with another column count is `Malformed` with its
/// 1-based line number (blank lines count).
#[test]
fn thirteen_columns_and_mismatch() {
    let text = "0.0 1 0 0 0 0 1 0 0 0 0 1 0\n0.1 1 0 0 1 0 1 0 0 0 0 1 0\n";
    let f = parse_kitti_poses(text, Path::new("p.txt")).unwrap();
    assert_eq!(f.timestamps, Some(vec![0.0, 0.1]));
    assert_eq!(f.poses[1].translation.vector.x, 1.0);
    let bad = format!("{text}\n1 0 0 0 0 1 0 0 0 0 1 0\n");
    let err = parse_kitti_poses(&bad, Path::new("p.txt")).unwrap_err();
    assert!(matches!(err, CloudError::Malformed { line: 4, .. }), "{err:?}");
    assert!(err.to_string().starts_with("p.txt:4: 12 columns"), "{err}");
}

/// A bad number, a wrong column count and a non-rotation are `Malformed` at the right line.
#[test]
fn malformed_lines() {
    let cases = [
        ("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 x 0 0 1 0\n", 2, "'x' is not a number"),
        ("1 0 0 0 0 1 0 0 0 0 1\n", 1, "11 columns"),
        ("2 0 0 0 0 1 0 0 0 0 1 0\n", 1, "not orthonormal"),
        ("1 0 0 0 0 1 0 0 0 0 -1 0\n", 1, "negative determinant"),
        ("1 0 0 nan 0 1 0 0 0 0 1 0\n", 1, "non-finite"),
    ];
    for (text, line, what) in cases {
        let err = parse_kitti_poses(text, Path::new("q.txt")).unwrap_err();
        match &err {
            CloudError::Malformed { line: l, message, .. } => {
                assert_eq!(*l, line, "{err}");
                assert!(message.contains(what), "{err}");
            }
            _ => panic!("{err:?}"),
        }
    }
}

/// A rotation stored with ~1e-7 rounding is projected to an exactly orthonormal one close to it.
#[test]
fn rotation_is_reorthonormalised() {
    let text = "0.9999978 0.0005272628 -0.002066935 -0.04690294 -0.0005296506 0.9999992 \
                -0.001154865 -0.02839928 0.002066324 0.001155958 0.9999971 0.8586941";
    let f = parse_kitti_poses(text, Path::new("p.txt")).unwrap();
    let r = f.poses[0].rotation.to_rotation_matrix().into_inner();
    assert!((r.transpose() * r - Matrix3::identity()).abs().max() < 1e-12);
    assert!((r[(0, 0)] - 0.9999978).abs() < 1e-6 && (r[(2, 0)] - 0.002066324).abs() < 1e-6);
}

/// Poses written and read back agree to 1e-12, with and without timestamps.
#[test]
fn write_read_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("poses.txt");
    let orig = parse_kitti_poses(TWO_POSES_12, Path::new("p.txt")).unwrap().poses;
    for ts in [None, Some(&[0.0, 0.103_6][..])] {
        write_kitti_poses(&path, &orig, ts).unwrap();
        let back = read_kitti_poses(&path).unwrap();
        assert_eq!(back.timestamps.as_deref(), ts);
        assert!(orig.iter().zip(&back.poses).all(|(a, b)| close(a, b, 1e-12)));
    }
    let err = write_kitti_poses(&path, &orig, Some(&[0.0])).unwrap_err();
    assert!(err.to_string().contains("1 timestamps for 2 poses"), "{err}");
}

/// A transform file may hold `#` comments; a word that is not a number is still refused.
#[test]
fn transform_files_take_comments() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("T.txt");
    std::fs::write(&path, "# refined\n0 -1 0 1.5 # yaw 90 deg\n1 0 0 -2\n0 0 1 0\n0 0 0 1\n").unwrap();
    let t = read_transform(&path).unwrap();
    assert!((t.translation.vector - Vector3::new(1.5, -2.0, 0.0)).norm() < 1e-12);
    assert!((t.rotation.euler_angles().2 - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    std::fs::write(&path, "0 -1 0 x\n1 0 0 -2\n0 0 1 0\n").unwrap();
    assert!(read_transform(&path).unwrap_err().to_string().contains("'x' is not a number"));
}

/// `Tr:` lines of a KITTI calib.txt are found among the `P0:`..`P3:` lines.
#[test]
fn calib_txt_tr_line() {
    let text = "P0: 7 0 6 0 0 7 1 0 0 0 1 0\nTr: 0 -1 0 0.1 0 0 -1 0.2 1 0 0 0.3\n";
    let tr = parse_kitti_calib_tr(text, Path::new("calib.txt"), None).unwrap();
    assert_eq!(tr.translation.vector, vector![0.1, 0.2, 0.3]);
    let x = tr.transform_vector(&Vector3::x());
    assert!((x - Vector3::z()).norm() < 1e-12, "velodyne forward is camera z: {x}");
}

/// The real per-sequence table: sequence 0 and 5 pick their lines; 3 and `None` are errors.
#[test]
fn real_tr_table() {
    let path = real_data_dir().join("kitti_calib/Tr_velo_to_cam.txt");
    let tr0 = read_kitti_calib_tr(&path, Some(0)).unwrap();
    assert!(
        (tr0.translation.vector - vector![-1.198459927713e-02, -5.403984729748e-02, -2.921968648686e-01]).norm()
            < 1e-12
    );
    let m = tr0.to_homogeneous();
    assert!((m[(0, 1)] + 9.999672484946e-01).abs() < 1e-7 && (m[(2, 0)] - 9.999738645903e-01).abs() < 1e-7);
    let tr5 = read_kitti_calib_tr(&path, Some(5)).unwrap();
    assert!((tr5.translation.vector.z + 3.339968064433e-01).abs() < 1e-12);
    let err = read_kitti_calib_tr(&path, Some(3)).unwrap_err();
    assert!(err.to_string().contains("sequence 03"), "{err}");
    assert!(read_kitti_calib_tr(&path, None).is_err());
}

/// `relative_velo` equals `inv(P_velo_i) * P_velo_j` from `velo_poses_from_cam`, and the LiDAR
/// pose of frame 0 is the identity when the camera pose is.
#[test]
fn velo_helpers_are_consistent() {
    let cams = parse_kitti_poses(TWO_POSES_12, Path::new("p.txt")).unwrap().poses;
    let cams = [Isometry3::identity(), cams[0], cams[1]];
    let tr = parse_kitti_calib_tr("Tr: 0 -1 0 0.1 0 0 -1 0.2 1 0 0 0.3", Path::new("c"), None).unwrap();
    let velo = velo_poses_from_cam(&cams, &tr);
    assert!(close(&velo[0], &Isometry3::identity(), 1e-12));
    let rel = relative_velo(&cams[1], &cams[2], &tr);
    assert!(close(&rel, &(velo[1].inverse() * velo[2]), 1e-12));
}

/// Real 00.txt: 13 columns with increasing timestamps, 4541 poses starting at the identity;
/// the LiDAR motion from frame 94 to 95 is 0.3-2 m, mostly forward (+x in the LiDAR frame).
#[test]
fn real_sequence_00() {
    let root = real_data_dir();
    let f = read_kitti_poses(&root.join("kitti_poses/00.txt")).unwrap();
    assert_eq!(f.poses.len(), 4541);
    let ts = f.timestamps.as_ref().expect("00.txt has a timestamp column");
    assert_eq!(ts.len(), f.poses.len());
    assert!(ts.windows(2).all(|w| w[1] > w[0]));
    assert!(close(&f.poses[0], &Isometry3::identity(), 1e-6));
    let tr = read_kitti_calib_tr(&root.join("kitti_calib/Tr_velo_to_cam.txt"), Some(0)).unwrap();
    let rel = relative_velo(&f.poses[94], &f.poses[95], &tr);
    let t = rel.translation.vector;
    assert!((0.3..2.0).contains(&t.norm()), "{t}");
    assert!(t.x > 0.9 * t.norm(), "frame 95 is ahead of 94 along +x: {t}");
    assert!(rel.rotation.angle() < 0.1, "{}", rel.rotation.angle());
}
