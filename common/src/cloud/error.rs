//! The error type shared by every reader and writer in [`crate::cloud`].

use std::path::PathBuf;

use super::CloudFormat;

/// What went wrong while reading or writing a point cloud, pose or calibration file.
///
/// Every variant names the file, so the `Display` message can be shown to a user as is.
#[derive(Debug, thiserror::Error)]
pub enum CloudError {
    /// The file could not be opened, read or written.
    #[error("{}: {source}", .path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying I/O error.
        source: std::io::Error,
    },
    /// The file is larger than any scan ([`super::MAX_SCAN_BYTES`]).
    #[error("{}: {len} bytes is larger than the {max}-byte limit of one scan", .path.display())]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// Its length in bytes.
        len: u64,
        /// The limit.
        max: u64,
    },
    /// A fixed-record binary file (KITTI or NCLT `.bin`) whose size is not a whole number of records.
    #[error(
        "{}: {} .bin is {len} bytes, not a multiple of {record} ({})",
        .path.display(),
        format_name(*.format),
        record_layout(*.format)
    )]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Its length in bytes.
        len: u64,
        /// The size of one point record in bytes (16 for KITTI, 8 for NCLT).
        record: usize,
        /// The format the file was read as.
        format: CloudFormat,
    },
    /// The format could not be told from the file name; use `read_cloud_as` to force one.
    #[error(
        "{}: unknown point cloud format (expected a .bin, .pcd or .ply extension)",
        .path.display()
    )]
    UnknownFormat {
        /// The file.
        path: PathBuf,
    },
    /// The PCD header or data is invalid (wraps the `pcd-rs` error).
    #[error("{}: invalid PCD file: {message}", .path.display())]
    Pcd {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
    /// The PLY header or data is invalid (wraps the `ply-rs-bw` error).
    #[error("{}: invalid PLY file: {message}", .path.display())]
    Ply {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
    /// A required field (such as `x`) is not declared in the file.
    #[error("{}: required field '{field}' is missing", .path.display())]
    MissingField {
        /// The file.
        path: PathBuf,
        /// The missing field.
        field: String,
    },
    /// A line of a text file (poses, calibration) could not be parsed.
    #[error("{}:{line}: {message}", .path.display())]
    Malformed {
        /// The file.
        path: PathBuf,
        /// The 1-based line number.
        line: usize,
        /// What was wrong.
        message: String,
    },
    /// The file is well formed but unusable for the request (e.g. no calibration for a sequence).
    #[error("{}: {message}", .path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
}

fn format_name(format: CloudFormat) -> &'static str {
    match format {
        CloudFormat::KittiBin => "KITTI",
        CloudFormat::NcltBin => "NCLT",
        CloudFormat::Pcd => "PCD",
        CloudFormat::Ply => "PLY",
        CloudFormat::Ros2PointCloud2 => "PointCloud2",
    }
}

fn record_layout(format: CloudFormat) -> &'static str {
    match format {
        CloudFormat::KittiBin => "x, y, z, intensity as f32",
        CloudFormat::NcltBin => "x, y, z as u16, intensity and laser id as u8",
        CloudFormat::Pcd | CloudFormat::Ply | CloudFormat::Ros2PointCloud2 => "fixed-size records",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The KITTI truncation message names the file, the byte count and the record layout.
    #[test]
    fn truncated_message_is_readable() {
        let e = CloudError::Truncated {
            path: PathBuf::from("/data/000001.bin"),
            len: 1234567,
            record: 16,
            format: CloudFormat::KittiBin,
        };
        assert_eq!(
            e.to_string(),
            "/data/000001.bin: KITTI .bin is 1234567 bytes, not a multiple of 16 \
             (x, y, z, intensity as f32)"
        );
    }

    /// Malformed text errors are `path:line: message`, like compilers print them.
    #[test]
    fn malformed_message_has_line() {
        let e = CloudError::Malformed { path: PathBuf::from("00.txt"), line: 7, message: "bad number 'x'".into() };
        assert_eq!(e.to_string(), "00.txt:7: bad number 'x'");
    }
}
