//! NCLT packed velodyne `.bin` (`velodyne_sync`): 8-byte little-endian records
//! `u16 x, u16 y, u16 z, u8 intensity, u8 laser id`; metres = `value * 0.005 - 100`.
//!
//! NCLT's Velodyne frame is x forward, y right, z **down**. The reader converts it to the
//! convention of every other cloud here (KITTI's: x forward, y left, z up) by turning it
//! half a turn about x: `(x, y, z) -> (x, -y, -z)`.

use std::io::Read;
use std::path::Path;

use super::{CloudError, CloudFormat, LoadedCloud, Point, read_bytes};

/// Bytes per NCLT point record.
pub const NCLT_RECORD_BYTES: usize = 8;
/// Metres per count of the packed coordinates.
pub const NCLT_SCALE: f32 = 0.005;
/// Offset subtracted after scaling, metres.
pub const NCLT_OFFSET: f32 = 100.0;

/// Reads an NCLT packed `.bin` file.
pub fn read_nclt_bin(path: &Path) -> Result<LoadedCloud, CloudError> {
    parse_nclt_bin(&read_bytes(path)?, path)
}

/// Parses the bytes of an NCLT packed `.bin`; `path` is only used in error messages.
///
/// Intensity is mapped to `[0, 1]` by `/ 255`; the laser id is ignored. Fails with
/// [`CloudError::Truncated`] when the length is not a multiple of 8.
pub fn parse_nclt_bin(bytes: &[u8], path: &Path) -> Result<LoadedCloud, CloudError> {
    if !bytes.len().is_multiple_of(NCLT_RECORD_BYTES) {
        return Err(CloudError::Truncated {
            path: path.to_path_buf(),
            len: bytes.len() as u64,
            record: NCLT_RECORD_BYTES,
            format: CloudFormat::NcltBin,
        });
    }
    let coord = |lo: u8, hi: u8| f32::from(u16::from_le_bytes([lo, hi])) * NCLT_SCALE - NCLT_OFFSET;
    let points = bytes
        .chunks_exact(NCLT_RECORD_BYTES)
        .map(|r| Point::new(coord(r[0], r[1]), -coord(r[2], r[3]), -coord(r[4], r[5]), f32::from(r[6]) / 255.0))
        .collect();
    Ok(LoadedCloud::from_raw(points, CloudFormat::NcltBin))
}

/// True when `head` (the start of a `.bin` whose length is a multiple of 16) looks like NCLT
/// rather than KITTI data.
///
/// Read as KITTI, fewer than half of the 16-byte records are non-finite or within 1000 m,
/// and read as NCLT, every 8-byte record has a laser id below 64. Real NCLT scans fail the
/// KITTI test badly (about 4 % of records plausible) while real KITTI scans pass it.
pub fn looks_like_nclt(head: &[u8]) -> bool {
    let kitti: Vec<&[u8]> = head.chunks_exact(16).collect();
    if kitti.is_empty() {
        return false;
    }
    let plausible = kitti
        .iter()
        .filter(|r| {
            let f = |i: usize| f32::from_le_bytes([r[i], r[i + 1], r[i + 2], r[i + 3]]);
            // A KITTI record is plausible when it is within 1 km, or non-finite: NaN and
            // inf are what a damaged KITTI scan holds (dropped and counted on read), while
            // NCLT records read as floats are finite but huge.
            let p = Point::new(f(0), f(4), f(8), f(12));
            !p.is_finite() || (p.x.abs() < 1000.0 && p.y.abs() < 1000.0 && p.z.abs() < 1000.0)
        })
        .count();
    if plausible * 2 >= kitti.len() {
        return false;
    }
    head.chunks_exact(NCLT_RECORD_BYTES).all(|r| r[7] < 64)
}

/// The `.bin` format of `path`: see [`CloudFormat::from_path`].
pub(crate) fn sniff_bin(path: &Path) -> CloudFormat {
    const HEAD_BYTES: u64 = 64 * 1024;
    let Ok(len) = std::fs::metadata(path).map(|m| m.len()) else {
        return CloudFormat::KittiBin;
    };
    if !len.is_multiple_of(16) {
        return if len.is_multiple_of(8) { CloudFormat::NcltBin } else { CloudFormat::KittiBin };
    }
    let mut head = Vec::new();
    let read = std::fs::File::open(path).and_then(|f| f.take(HEAD_BYTES).read_to_end(&mut head));
    if read.is_ok() && looks_like_nclt(&head) { CloudFormat::NcltBin } else { CloudFormat::KittiBin }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::real_data_dir;

    fn record(x: u16, y: u16, z: u16, i: u8, laser: u8) -> [u8; 8] {
        let mut r = [0u8; 8];
        r[0..2].copy_from_slice(&x.to_le_bytes());
        r[2..4].copy_from_slice(&y.to_le_bytes());
        r[4..6].copy_from_slice(&z.to_le_bytes());
        r[6] = i;
        r[7] = laser;
        r
    }

    /// Golden decoding: 20000 counts is 0 m, 20200 is +1 m, 0 is -100 m; intensity 255 is 1.0.
    #[test]
    fn decodes_packed_records() {
        let mut bytes = Vec::new();
        bytes.extend_from_slice(&record(20000, 20200, 0, 255, 3));
        bytes.extend_from_slice(&record(u16::MAX, 19800, 20000, 0, 31));
        let got = parse_nclt_bin(&bytes, Path::new("mem.bin")).unwrap();
        assert_eq!(got.format, CloudFormat::NcltBin);
        assert_eq!(got.dropped_non_finite, 0);
        let p = &got.cloud.points;
        assert_eq!(p.len(), 2);
        // y and z flip sign: NCLT's z-down frame becomes z up, y left.
        assert!((p[0].x - 0.0).abs() < 1e-4 && (p[0].y + 1.0).abs() < 1e-4);
        assert!((p[0].z - 100.0).abs() < 1e-4 && p[0].intensity == 1.0);
        assert!((p[1].x - 227.675).abs() < 1e-3 && (p[1].y - 1.0).abs() < 1e-4);
        assert!(p[1].z.abs() < 1e-4 && p[1].intensity == 0.0);
    }

    /// A length that is not a multiple of 8 is `Truncated`, naming the file and NCLT layout.
    #[test]
    fn truncated_is_error() {
        let err = parse_nclt_bin(&[0u8; 13], Path::new("scan.bin")).unwrap_err();
        assert!(matches!(err, CloudError::Truncated { len: 13, record: 8, .. }), "{err:?}");
        let msg = err.to_string();
        assert!(msg.contains("scan.bin") && msg.contains("NCLT") && msg.contains("multiple of 8"));
    }

    /// The real NCLT HDL-32E scan decodes to plausible geometry: all |coord| < 150 m, most
    /// points within 100 m, laser ids 0..31, and it is auto-detected as NCLT although its length
    /// (188368 bytes) is also a multiple of 16.
    #[test]
    fn real_nclt_scan_is_plausible_and_detected() {
        let path = real_data_dir().join("other/nclt_1326652795280148.bin");
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(bytes.len() % 16, 0, "the sample is ambiguous by length alone");
        assert!(bytes.chunks_exact(8).all(|r| r[7] < 32), "HDL-32E laser ids");
        let got = read_nclt_bin(&path).unwrap();
        assert_eq!(got.cloud.len(), bytes.len() / 8);
        let pts = &got.cloud.points;
        assert!(pts.iter().all(|p| p.x.abs() < 150.0 && p.y.abs() < 150.0 && p.z.abs() < 150.0));
        let within = pts.iter().filter(|p| p.range() < 100.0).count();
        assert!(within * 10 >= pts.len() * 9, "{within} of {} within 100 m", pts.len());
        assert!(pts.iter().all(|p| (0.0..=1.0).contains(&p.intensity)));
        assert_eq!(CloudFormat::from_path(&path), Some(CloudFormat::NcltBin));
    }

    /// Real KITTI scans are not mistaken for NCLT by the content sniff.
    #[test]
    fn real_kitti_is_not_sniffed_as_nclt() {
        let path = real_data_dir().join("kitti00_samples/000094.bin");
        assert_eq!(CloudFormat::from_path(&path), Some(CloudFormat::KittiBin));
        let head = &std::fs::read(&path).unwrap()[..64 * 1024];
        assert!(!looks_like_nclt(head));
    }
}
