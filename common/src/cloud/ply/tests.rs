//! Tests of the PLY reader and writer: round trips, golden handwritten files, errors.

use super::*;
use crate::cloud::real_data_dir;

fn sample() -> PointCloud {
    PointCloud::from_points(vec![
        Point::new(1.5, -2.25, 0.125, 0.5),
        Point::new(-80.0, 0.003, -1.73, 0.0),
        Point::new(1.0e-30, 3.402_823e38, -7.0e-5, 0.999_999_9),
        Point::new(0.1, 0.2, 0.3, 1.0),
    ])
}

/// Writing ascii and binary (LE via the file writers, BE via `ply_bytes`) and reading back
/// gives bit-identical points.
#[test]
fn round_trip_ascii_and_binary() {
    let dir = tempfile::tempdir().unwrap();
    let cloud = sample();
    let a = dir.path().join("a.ply");
    let b = dir.path().join("b.ply");
    write_ply_ascii(&a, &cloud).unwrap();
    write_ply_binary(&b, &cloud).unwrap();
    assert!(std::fs::read_to_string(&a).unwrap().contains("format ascii 1.0"));
    let bin = std::fs::read(&b).unwrap();
    assert!(bin.windows(20).any(|w| w == b"binary_little_endian"));
    for path in [&a, &b] {
        let got = read_ply(path).unwrap();
        assert_eq!(got.format, CloudFormat::Ply);
        assert_eq!(got.dropped_non_finite, 0);
        let bits = |c: &PointCloud| -> Vec<[u32; 4]> {
            c.iter().map(|p| [p.x, p.y, p.z, p.intensity].map(f32::to_bits)).collect()
        };
        assert_eq!(bits(&got.cloud), bits(&cloud), "{}", path.display());
    }
    let be = ply_bytes(&cloud, PlyEncoding::BinaryBigEndian);
    assert_eq!(parse_ply(&be, Path::new("be.ply")).unwrap().cloud, cloud);
}

/// A handwritten ascii PLY with an element before `vertex` (holding a list), double and int
/// coordinates and `reflectance` as intensity reads to the golden points.
#[test]
fn ascii_golden_with_other_elements() {
    let text = "ply\nformat ascii 1.0\ncomment test\nelement camera 1\n\
                property list uchar int ids\nproperty float f\n\
                element vertex 2\nproperty double x\nproperty int y\nproperty float z\n\
                property uchar red\nproperty uchar reflectance\n\
                element face 1\nproperty list uchar int vertex_indices\nend_header\n\
                3 1 2 3 0.5\n1.25 -3 0.5 10 200\n-1e2 7 0 0 0\n3 0 1 1\n";
    let got = parse_ply(text.as_bytes(), Path::new("mem.ply")).unwrap();
    assert_eq!(got.cloud.points, vec![Point::new(1.25, -3.0, 0.5, 200.0), Point::new(-100.0, 7.0, 0.0, 0.0)]);
}

/// Intensity aliases are used in preference order; with none the intensity is 0.
#[test]
fn intensity_aliases_and_default() {
    let make = |props: &str, row: &str| {
        format!(
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
             property float z\n{props}end_header\n{row}\n"
        )
    };
    let cases = [
        ("", "1 2 3", 0.0),
        ("property float i\n", "1 2 3 0.25", 0.25),
        ("property float i\nproperty float scalar_intensity\n", "1 2 3 0.25 0.5", 0.5),
        ("property float reflectance\nproperty float intensity\n", "1 2 3 0.5 0.75", 0.75),
    ];
    for (props, row, want) in cases {
        let got = parse_ply(make(props, row).as_bytes(), Path::new("m.ply")).unwrap();
        assert_eq!(got.cloud.points, vec![Point::new(1.0, 2.0, 3.0, want)], "{props}");
    }
}

/// NaN and infinite values in binary PLY are dropped on read and counted; ascii PLY cannot
/// hold them (the grammar rejects `NaN`), so the ascii writer refuses and the reader errors.
#[test]
fn non_finite_dropped_and_counted() {
    let mut cloud = sample();
    cloud.points.insert(1, Point::new(f32::NAN, 0.0, 0.0, 0.0));
    cloud.points.push(Point::new(0.0, 0.0, 0.0, f32::INFINITY));
    for enc in [PlyEncoding::BinaryLittleEndian, PlyEncoding::BinaryBigEndian] {
        let got = parse_ply(&ply_bytes(&cloud, enc), Path::new("nan.ply")).unwrap();
        assert_eq!(got.dropped_non_finite, 2, "{enc:?}");
        assert_eq!(got.cloud, sample(), "{enc:?}");
    }
    let err = parse_ply(&ply_bytes(&cloud, PlyEncoding::Ascii), Path::new("nan.ply"));
    assert!(err.unwrap_err().to_string().starts_with("nan.ply: invalid PLY file"));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("nan.ply");
    let err = write_ply_ascii(&path, &cloud).unwrap_err();
    assert!(err.to_string().contains("2 non-finite points"), "{err}");
    assert!(!path.exists());
}

/// A vertex element without `x` is `MissingField { field: "x" }` naming the file.
#[test]
fn missing_x_is_missing_field() {
    let text = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float y\nproperty float z\n\
                end_header\n1 2\n";
    let err = parse_ply(text.as_bytes(), Path::new("nox.ply")).unwrap_err();
    assert!(matches!(&err, CloudError::MissingField { field, .. } if field == "x"), "{err:?}");
    assert!(err.to_string().contains("nox.ply"));
}

/// No vertex element, a list-typed `x`, truncated binary data and a garbage header are errors
/// naming the file, not panics.
#[test]
fn malformed_files_are_errors() {
    let no_vertex = "ply\nformat ascii 1.0\nelement point 1\nproperty float x\nend_header\n1\n";
    let list_x = "ply\nformat ascii 1.0\nelement vertex 1\nproperty list uchar float x\n\
                  property float y\nproperty float z\nend_header\n1 1 2 3\n";
    let mut cut = ply_bytes(&sample(), PlyEncoding::BinaryLittleEndian);
    cut.truncate(cut.len() - 5);
    let cases: [&[u8]; 4] = [no_vertex.as_bytes(), list_x.as_bytes(), &cut, b"not a ply\n"];
    for bytes in cases {
        let err = parse_ply(bytes, Path::new("bad.ply")).unwrap_err();
        assert!(err.to_string().starts_with("bad.ply: "), "{err}");
    }
}

/// The real small_gicp PLYs (CloudCompare binary, `scalar_intensity`) read completely.
#[test]
fn real_plys_read() {
    let root = real_data_dir().join("registration_pairs/small_gicp");
    for (name, n) in [("source.ply", 69792), ("target.ply", 69088)] {
        let got = read_ply(&root.join(name)).unwrap();
        assert_eq!(got.cloud.len() + got.dropped_non_finite, n, "{name}");
        assert!(got.cloud.iter().any(|p| p.intensity != 0.0), "{name}: intensity read");
    }
}

proptest::proptest! {
    /// Arbitrary data after a valid binary header never panics: error or all 4 points.
    #[test]
    fn arbitrary_data_never_panics(
        tail in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..100),
    ) {
        let full = ply_bytes(&sample(), PlyEncoding::BinaryLittleEndian);
        let header_len = full.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
        let mut bytes = full[..header_len].to_vec();
        bytes.extend_from_slice(&tail);
        if let Ok(got) = parse_ply(&bytes, Path::new("fuzz.ply")) {
            proptest::prop_assert_eq!(got.cloud.len() + got.dropped_non_finite, 4);
        }
    }
}
