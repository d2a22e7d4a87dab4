//! Tests of the PCD reader: golden ascii, binary and binary_compressed files, and errors.

use super::*;
use crate::cloud::{PointCloud, real_data_dir};
use pcd_rs::{DynWriter, Schema, ValueKind, WriterInit};

const HEADER_XYZI: &str = "# .PCD v0.7 - Point Cloud Data file format
VERSION 0.7
FIELDS x y z intensity
SIZE 4 4 4 4
TYPE F F F F
COUNT 1 1 1 1
WIDTH 3
HEIGHT 1
VIEWPOINT 0 0 0 1 0 0 0
POINTS 3
";

fn golden() -> Vec<Point> {
    vec![Point::new(1.5, -2.25, 0.125, 0.5), Point::new(-80.0, 0.003, -1.73, 0.0), Point::new(12.0, 1.0, 2.0, 0.75)]
}

/// Writes `points` with pcd-rs's own writer (x, y, z, intensity as F32).
fn write_with_pcd_rs(path: &Path, points: &[Point], kind: DataKind) {
    let schema = Schema::from_iter([
        ("x", ValueKind::F32, 1),
        ("y", ValueKind::F32, 1),
        ("z", ValueKind::F32, 1),
        ("intensity", ValueKind::F32, 1),
    ]);
    let mut writer: DynWriter<_> = WriterInit {
        width: points.len() as u64,
        height: 1,
        viewpoint: Default::default(),
        data_kind: kind,
        schema: Some(schema),
        version: None,
    }
    .create(path)
    .unwrap();
    for p in points {
        let rec = DynRecord(vec![
            Field::F32(vec![p.x]),
            Field::F32(vec![p.y]),
            Field::F32(vec![p.z]),
            Field::F32(vec![p.intensity]),
        ]);
        writer.push(&rec).unwrap();
    }
    writer.finish().unwrap();
}

/// A handwritten ascii PCD reads to the golden points; the NaN line is dropped and counted.
#[test]
fn ascii_golden() {
    let text = format!("{HEADER_XYZI}DATA ascii\n1.5 -2.25 0.125 0.5\n-80 0.003 -1.73 0\nnan 1 2 3\n");
    let got = parse_pcd(text.as_bytes(), Path::new("mem.pcd")).unwrap();
    assert_eq!(got.format, CloudFormat::Pcd);
    assert_eq!(got.cloud.points, golden()[..2].to_vec());
    assert_eq!(got.dropped_non_finite, 1);
}

/// Ascii with f64 coordinates, a padding field, an rgb field and intensity named `i` (u8):
/// every numeric type converts to f32 and the right columns are picked.
#[test]
fn ascii_mixed_types_and_alias() {
    let text = "VERSION .7\nFIELDS rgb x _ y z i\nSIZE 4 8 4 8 8 1\nTYPE U F F F F U\n\
                COUNT 1 1 1 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n\
                7 1.25 9 -2.5 3.0 200\n8 0 9 0 -1e2 0\n";
    let got = parse_pcd(text.as_bytes(), Path::new("mem.pcd")).unwrap();
    assert_eq!(got.cloud.points, vec![Point::new(1.25, -2.5, 3.0, 200.0), Point::new(0.0, 0.0, -100.0, 0.0)]);
}

/// A cloud without any intensity field reads intensity 0.
#[test]
fn missing_intensity_is_zero() {
    let text = "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nHEIGHT 1\n\
                POINTS 1\nDATA ascii\n1 2 3\n";
    let got = parse_pcd(text.as_bytes(), Path::new("mem.pcd")).unwrap();
    assert_eq!(got.cloud.points, vec![Point::new(1.0, 2.0, 3.0, 0.0)]);
}

/// Binary and binary_compressed files written by pcd-rs to a tempfile read back identically.
#[test]
fn binary_and_compressed_from_pcd_rs_writer() {
    let dir = tempfile::tempdir().unwrap();
    for (kind, name) in [(DataKind::Binary, "b.pcd"), (DataKind::BinaryCompressed, "c.pcd")] {
        let path = dir.path().join(name);
        write_with_pcd_rs(&path, &golden(), kind);
        let got = read_pcd(&path).unwrap();
        assert_eq!(got.cloud, PointCloud::from_points(golden()), "{kind:?}");
    }
}

/// A hand-built binary PCD (f64 x y z, u16 intensity) decodes to the golden values.
#[test]
fn binary_handbuilt_f64_u16() {
    let mut bytes = b"VERSION 0.7\nFIELDS x y z intensity\nSIZE 8 8 8 2\nTYPE F F F U\n\
                      COUNT 1 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA binary\n"
        .to_vec();
    for (x, y, z, i) in [(1.5f64, -2.0f64, 0.25f64, 7u16), (100.0, 0.0, -3.5, 65535)] {
        for v in [x, y, z] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        bytes.extend_from_slice(&i.to_le_bytes());
    }
    let got = parse_pcd(&bytes, Path::new("mem.pcd")).unwrap();
    assert_eq!(got.cloud.points, vec![Point::new(1.5, -2.0, 0.25, 7.0), Point::new(100.0, 0.0, -3.5, 65535.0)]);
}

/// A hand-built binary_compressed PCD (one LZF literal run holding PCL's column-major layout
/// x0 x1 y0 y1 z0 z1 i0 i1) decodes to the golden values, independent of pcd-rs's writer.
#[test]
fn compressed_handbuilt_literal_run() {
    let pts = &golden()[..2];
    let mut soa = Vec::new();
    for f in [|p: &Point| p.x, |p: &Point| p.y, |p: &Point| p.z, |p: &Point| p.intensity] {
        for p in pts {
            soa.extend_from_slice(&f(p).to_le_bytes());
        }
    }
    assert_eq!(soa.len(), 32);
    let mut bytes = HEADER_XYZI.replace("3\n", "2\n").into_bytes();
    bytes.extend_from_slice(b"DATA binary_compressed\n");
    bytes.extend_from_slice(&33u32.to_le_bytes());
    bytes.extend_from_slice(&32u32.to_le_bytes());
    bytes.push(31); // literal run of 32 bytes
    bytes.extend_from_slice(&soa);
    let got = parse_pcd(&bytes, Path::new("mem.pcd")).unwrap();
    assert_eq!(got.cloud.points, pts.to_vec());
}

/// A binary PCD whose data is missing is an error naming the file and the shortfall.
#[test]
fn binary_header_without_data_is_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("empty_data.pcd");
    std::fs::write(&path, format!("{HEADER_XYZI}DATA binary\n")).unwrap();
    let err = read_pcd(&path).unwrap_err();
    assert!(matches!(err, CloudError::Pcd { .. }), "{err:?}");
    let msg = err.to_string();
    assert!(msg.contains("empty_data.pcd") && msg.contains("48 bytes"), "{msg}");
}

/// Ascii and compressed files with missing data, and a header cut before DATA, are errors
/// naming the file (not panics).
#[test]
fn truncated_variants_are_errors() {
    let cases = [
        format!("{HEADER_XYZI}DATA ascii\n1 2 3 4\n"),
        format!("{HEADER_XYZI}DATA binary_compressed\n"),
        format!("{HEADER_XYZI}DATA binary_compressed\n\x05\0\0\0\x30\0\0\0ab"),
        format!("{HEADER_XYZI}DATA binary_compressed\n\x01\0\0\0\x30\0\0\0\0"),
        HEADER_XYZI.to_string(),
    ];
    for text in cases {
        let err = parse_pcd(text.as_bytes(), Path::new("cut.pcd")).unwrap_err();
        assert!(matches!(err, CloudError::Pcd { .. }), "{err:?}");
        assert!(err.to_string().starts_with("cut.pcd: "), "{err}");
    }
}

/// A PCD without `x` is `MissingField { field: "x" }`; `x` with COUNT 3 is rejected.
#[test]
fn missing_or_vector_x_is_error() {
    let text = "VERSION 0.7\nFIELDS y z\nSIZE 4 4\nTYPE F F\nWIDTH 1\nHEIGHT 1\n\
                POINTS 1\nDATA ascii\n1 2\n";
    let err = parse_pcd(text.as_bytes(), Path::new("nox.pcd")).unwrap_err();
    assert!(matches!(&err, CloudError::MissingField { field, .. } if field == "x"), "{err:?}");
    let text = "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 3 1 1\nWIDTH 1\n\
                HEIGHT 1\nPOINTS 1\nDATA ascii\n1 1 1 2 3\n";
    let err = parse_pcd(text.as_bytes(), Path::new("vec.pcd")).unwrap_err();
    assert!(err.to_string().contains("COUNT 3"), "{err}");
}

/// The real fast_gicp PCDs read completely (binary, x y z intensity) with their header counts.
#[test]
fn real_pcds_read() {
    let root = real_data_dir().join("registration_pairs/fast_gicp");
    for (name, n) in [("251370668.pcd", 69088), ("251371071.pcd", 69792)] {
        let got = read_pcd(&root.join(name)).unwrap();
        assert_eq!(got.cloud.len() + got.dropped_non_finite, n, "{name}");
        assert!(got.cloud.iter().all(|p| p.range() < 200.0), "{name}");
    }
}

proptest::proptest! {
    /// Arbitrary data after a valid header never panics the reader (binary, compressed, ascii):
    /// it either errors or returns the declared 3 points (kept + dropped).
    #[test]
    fn arbitrary_data_never_panics(
        kind in 0usize..3,
        tail in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..120),
    ) {
        let data = ["ascii", "binary", "binary_compressed"][kind];
        let mut bytes = format!("{HEADER_XYZI}DATA {data}\n").into_bytes();
        bytes.extend_from_slice(&tail);
        if let Ok(got) = parse_pcd(&bytes, Path::new("fuzz.pcd")) {
            proptest::prop_assert_eq!(got.cloud.len() + got.dropped_non_finite, 3);
        }
    }
}
