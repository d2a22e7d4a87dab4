//! KITTI velodyne `.bin`: a headerless array of little-endian `f32` records `x, y, z, intensity`.

use std::path::Path;

use super::{CloudError, CloudFormat, LoadedCloud, Point, PointCloud, io_error, read_bytes};

/// Bytes per KITTI point record.
pub const KITTI_RECORD_BYTES: usize = 16;

/// Reads a KITTI `.bin` file (non-finite points are dropped and counted).
pub fn read_kitti_bin(path: &Path) -> Result<LoadedCloud, CloudError> {
    parse_kitti_bin(&read_bytes(path)?, path)
}

/// Parses the bytes of a KITTI `.bin`; `path` is only used in error messages.
///
/// Fails with [`CloudError::Truncated`] when the length is not a multiple of 16.
pub fn parse_kitti_bin(bytes: &[u8], path: &Path) -> Result<LoadedCloud, CloudError> {
    if !bytes.len().is_multiple_of(KITTI_RECORD_BYTES) {
        return Err(CloudError::Truncated {
            path: path.to_path_buf(),
            len: bytes.len() as u64,
            record: KITTI_RECORD_BYTES,
            format: CloudFormat::KittiBin,
        });
    }
    let mut points = Vec::with_capacity(bytes.len() / KITTI_RECORD_BYTES);
    let mut dropped_non_finite = 0;
    for rec in bytes.chunks_exact(KITTI_RECORD_BYTES) {
        let f = |i: usize| f32::from_le_bytes([rec[i], rec[i + 1], rec[i + 2], rec[i + 3]]);
        let p = Point::new(f(0), f(4), f(8), f(12));
        if p.is_finite() {
            points.push(p);
        } else {
            dropped_non_finite += 1;
        }
    }
    Ok(LoadedCloud { cloud: PointCloud::from_points(points), format: CloudFormat::KittiBin, dropped_non_finite })
}

/// The KITTI `.bin` encoding of `cloud` (16 bytes per point, little-endian `f32`).
pub fn kitti_bin_bytes(cloud: &PointCloud) -> Vec<u8> {
    let mut out = Vec::with_capacity(cloud.len() * KITTI_RECORD_BYTES);
    for p in cloud {
        for v in [p.x, p.y, p.z, p.intensity] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// Writes `cloud` as a KITTI `.bin` file.
pub fn write_kitti_bin(path: &Path, cloud: &PointCloud) -> Result<(), CloudError> {
    std::fs::write(path, kitti_bin_bytes(cloud)).map_err(|e| io_error(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::real_data_dir;
    use proptest::prelude::*;

    fn sample_cloud() -> PointCloud {
        PointCloud::from_points(vec![
            Point::new(1.5, -2.25, 0.125, 0.5),
            Point::new(-80.0, 3.0e-3, -1.73, 0.0),
            Point::new(f32::MAX, f32::MIN_POSITIVE, -0.0, 1.0),
        ])
    }

    /// Writing a cloud and reading it back gives bit-identical points, 16 bytes each.
    #[test]
    fn write_read_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cloud.bin");
        let cloud = sample_cloud();
        write_kitti_bin(&path, &cloud).unwrap();
        assert_eq!(std::fs::metadata(&path).unwrap().len(), 3 * 16);
        let back = read_kitti_bin(&path).unwrap();
        assert_eq!(back.cloud, cloud);
        assert_eq!(back.format, CloudFormat::KittiBin);
        assert_eq!(back.dropped_non_finite, 0);
    }

    /// The byte layout is little-endian f32 in x, y, z, intensity order.
    #[test]
    fn byte_layout_is_little_endian_xyzi() {
        let bytes = kitti_bin_bytes(&PointCloud::from_points(vec![Point::new(1.0, 2.0, 3.0, 0.5)]));
        assert_eq!(&bytes[0..4], &1.0f32.to_le_bytes());
        assert_eq!(&bytes[4..8], &2.0f32.to_le_bytes());
        assert_eq!(&bytes[8..12], &3.0f32.to_le_bytes());
        assert_eq!(&bytes[12..16], &0.5f32.to_le_bytes());
    }

    /// A 17-byte file is rejected with `Truncated`, and the message names the file and size.
    #[test]
    fn truncated_file_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("short.bin");
        std::fs::write(&path, [0u8; 17]).unwrap();
        let err = read_kitti_bin(&path).unwrap_err();
        assert!(matches!(err, CloudError::Truncated { len: 17, record: 16, .. }), "{err:?}");
        let msg = err.to_string();
        assert!(msg.contains("short.bin"), "{msg}");
        assert!(msg.contains("17 bytes, not a multiple of 16"), "{msg}");
    }

    /// A missing file gives an `Io` error naming the path.
    #[test]
    fn missing_file_is_io_error() {
        let err = read_kitti_bin(Path::new("/nonexistent/dir/x.bin")).unwrap_err();
        assert!(matches!(err, CloudError::Io { .. }), "{err:?}");
        assert!(err.to_string().contains("/nonexistent/dir/x.bin"));
    }

    /// NaN and infinite coordinates or intensities are dropped and counted; the rest keep order.
    #[test]
    fn non_finite_points_are_dropped_and_counted() {
        let cloud = PointCloud::from_points(vec![
            Point::new(1.0, 0.0, 0.0, 0.1),
            Point::new(f32::NAN, 0.0, 0.0, 0.1),
            Point::new(2.0, f32::INFINITY, 0.0, 0.1),
            Point::new(3.0, 0.0, 0.0, f32::NEG_INFINITY),
            Point::new(4.0, 0.0, 0.0, 0.2),
        ]);
        let got = parse_kitti_bin(&kitti_bin_bytes(&cloud), Path::new("mem.bin")).unwrap();
        assert_eq!(got.dropped_non_finite, 3);
        let xs: Vec<f32> = got.cloud.iter().map(|p| p.x).collect();
        assert_eq!(xs, vec![1.0, 4.0]);
    }

    /// The real KITTI scans read completely: exactly file_len / 16 points, about 120k each,
    /// all finite, intensity in [0, 1].
    #[test]
    fn real_kitti_scans_read_with_exact_counts() {
        let root = real_data_dir();
        for name in [
            "kitti00_samples/000094.bin",
            "kitti00_samples/000095.bin",
            "kitti00_samples/000198.bin",
            "kitti00_samples/000199.bin",
            "kitti_consecutive_patchwork/000000.bin",
        ] {
            let path = root.join(name);
            let len = std::fs::metadata(&path).unwrap().len() as usize;
            let got = read_kitti_bin(&path).unwrap();
            assert_eq!(got.cloud.len() + got.dropped_non_finite, len / 16, "{name}");
            assert_eq!(got.dropped_non_finite, 0, "{name}");
            assert!((110_000..135_000).contains(&got.cloud.len()), "{name}: {}", got.cloud.len());
            assert!(got.cloud.iter().all(|p| (0.0..=1.0).contains(&p.intensity)), "{name}");
            assert!(got.cloud.iter().all(|p| p.range() < 200.0), "{name}");
        }
    }

    proptest! {
        /// Arbitrary bytes never panic: either `Truncated` (length not a multiple of 16) or
        /// kept + dropped points equal len / 16.
        #[test]
        fn parse_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
            match parse_kitti_bin(&bytes, Path::new("fuzz.bin")) {
                Ok(got) => {
                    prop_assert_eq!(bytes.len() % 16, 0);
                    prop_assert_eq!(got.cloud.len() + got.dropped_non_finite, bytes.len() / 16);
                    prop_assert!(got.cloud.iter().all(Point::is_finite));
                }
                Err(CloudError::Truncated { len, .. }) => {
                    prop_assert_ne!(bytes.len() % 16, 0);
                    prop_assert_eq!(len as usize, bytes.len());
                }
                Err(e) => prop_assert!(false, "unexpected error {e}"),
            }
        }
    }
}
