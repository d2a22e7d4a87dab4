//! Tests of the shared types, format detection and cross-format checks on real data.

use super::*;

/// `range` is the xyz norm and ignores intensity; `is_finite` looks at all four values.
#[test]
fn point_basics() {
    let p = Point::new(3.0, 4.0, 12.0, 100.0);
    assert_eq!(p.range(), 13.0);
    assert!(p.is_finite());
    assert!(!Point::new(0.0, 0.0, 0.0, f32::NAN).is_finite());
    assert!(!Point::new(0.0, f32::NEG_INFINITY, 0.0, 0.0).is_finite());
    assert_eq!(std::mem::size_of::<Point>(), 16);
}

/// `retain_finite` drops exactly the non-finite points, keeps order and returns the count.
#[test]
fn retain_finite_counts() {
    let mut c = PointCloud::from_points(vec![
        Point::new(1.0, 0.0, 0.0, 0.0),
        Point::new(f32::NAN, 0.0, 0.0, 0.0),
        Point::new(2.0, 0.0, 0.0, 0.0),
        Point::new(0.0, 0.0, f32::INFINITY, 0.0),
    ]);
    assert_eq!(c.retain_finite(), 2);
    assert_eq!(c.iter().map(|p| p.x).collect::<Vec<_>>(), vec![1.0, 2.0]);
    assert_eq!(c.retain_finite(), 0);
    assert!(!c.is_empty() && c.len() == 2 && PointCloud::new().is_empty());
}

/// Extensions map to formats (case-insensitive); a `.bin` of 8*odd bytes is NCLT, of 16*k or
/// 17 bytes KITTI; other extensions are `None` and `read_cloud` reports `UnknownFormat`.
#[test]
fn format_from_path() {
    let dir = tempfile::tempdir().unwrap();
    let file = |name: &str, len: usize| {
        let p = dir.path().join(name);
        std::fs::write(&p, vec![0u8; len]).unwrap();
        p
    };
    let f = |p: &Path| CloudFormat::from_path(p);
    assert_eq!(f(Path::new("a.pcd")), Some(CloudFormat::Pcd));
    assert_eq!(f(Path::new("a.PLY")), Some(CloudFormat::Ply));
    assert_eq!(f(&file("k.bin", 32)), Some(CloudFormat::KittiBin));
    assert_eq!(f(&file("n.BIN", 24)), Some(CloudFormat::NcltBin));
    assert_eq!(f(&file("t.bin", 17)), Some(CloudFormat::KittiBin));
    assert_eq!(f(Path::new("/missing/x.bin")), Some(CloudFormat::KittiBin));
    assert_eq!(f(Path::new("a.xyz")), None);
    assert_eq!(f(Path::new("noext")), None);
    let err = read_cloud(&file("c.xyz", 16)).unwrap_err();
    assert!(matches!(err, CloudError::UnknownFormat { .. }) && err.to_string().contains("c.xyz"));
    let err = read_cloud(&file("t2.bin", 17)).unwrap_err();
    assert!(matches!(err, CloudError::Truncated { record: 16, .. }), "{err:?}");
}

/// Format names parse for command lines, and `read_cloud_as` ignores the file name.
#[test]
fn forced_format() {
    assert_eq!("kitti".parse(), Ok(CloudFormat::KittiBin));
    assert_eq!("NCLT_bin".parse(), Ok(CloudFormat::NcltBin));
    assert_eq!("pcd".parse(), Ok(CloudFormat::Pcd));
    assert_eq!("ply".parse(), Ok(CloudFormat::Ply));
    assert!("las".parse::<CloudFormat>().is_err());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scan.dat");
    let cloud = PointCloud::from_points(vec![Point::new(1.0, 2.0, 3.0, 0.5)]);
    write_kitti_bin(&path, &cloud).unwrap();
    let got = read_cloud_as(&path, CloudFormat::KittiBin).unwrap();
    assert_eq!((got.cloud, got.format), (cloud, CloudFormat::KittiBin));
    let err = read_cloud_as(&path, CloudFormat::Pcd).unwrap_err();
    assert!(matches!(err, CloudError::Pcd { .. }), "{err:?}");
}

/// The small_gicp PLYs and fast_gicp PCDs are the same two scans: source.ply is
/// 251371071.pcd and target.ply is 251370668.pcd (matched by count), bit-identical point for
/// point in the same order (x, y, z and intensity).
#[test]
fn real_ply_and_pcd_copies_match() {
    let root = real_data_dir().join("registration_pairs");
    let read = |rel: &str| read_cloud(&root.join(rel)).unwrap();
    let plys = [read("small_gicp/source.ply"), read("small_gicp/target.ply")];
    let pcds = [read("fast_gicp/251370668.pcd"), read("fast_gicp/251371071.pcd")];
    let pairs = [(&plys[0], &pcds[1], "source/251371071"), (&plys[1], &pcds[0], "target/251370668")];
    for (ply, pcd, name) in pairs {
        assert_eq!(ply.cloud.len(), pcd.cloud.len(), "{name}");
        assert_eq!((ply.dropped_non_finite, pcd.dropped_non_finite), (0, 0), "{name}");
        let worst = ply
            .cloud
            .iter()
            .zip(pcd.cloud.iter())
            .map(|(a, b)| {
                let d = [a.x - b.x, a.y - b.y, a.z - b.z, a.intensity - b.intensity];
                d.iter().fold(0.0f32, |m, v| m.max(v.abs()))
            })
            .fold(0.0f32, f32::max);
        assert!(worst <= 1e-6, "{name}: largest difference {worst}");
        assert!(ply.cloud == pcd.cloud, "{name}: close but not bit-identical");
    }
    assert_ne!(plys[0].cloud.len(), plys[1].cloud.len(), "counts identify the pair");
}

/// A file larger than any scan is refused before it is read, with its size and the limit
/// in the message, for every format.
#[test]
fn huge_file_is_refused_before_reading() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["huge.bin", "huge.pcd", "huge.ply"] {
        let path = dir.path().join(name);
        // Sparse: no disk space is used.
        std::fs::File::create(&path).unwrap().set_len(MAX_SCAN_BYTES + 16).unwrap();
        let err = read_cloud(&path).unwrap_err();
        assert!(matches!(err, CloudError::TooLarge { .. }), "{name}: {err:?}");
        assert!(err.to_string().contains(name) && err.to_string().contains("limit"), "{err}");
    }
}
