//! Point clouds: the [`Point`] / [`PointCloud`] types, readers and writers for KITTI and NCLT
//! velodyne `.bin`, PCD and PLY files, and KITTI poses and calibration ([`poses`]).
//!
//! # Reading policy
//!
//! Every reader drops the points that have a non-finite (NaN or infinite) x, y, z or intensity
//! and reports how many it dropped in [`LoadedCloud::dropped_non_finite`]. Nothing else is
//! filtered: no range limits, no deduplication, no removal of points at the origin. Point order
//! is the file order. Intensity is `f32` as stored, except NCLT whose `u8` is mapped to
//! `[0, 1]`; formats without an intensity field read it as 0.
//!
//! # Format detection
//!
//! [`read_cloud`] picks the format with [`CloudFormat::from_path`]; [`read_cloud_as`] forces
//! one (and [`CloudFormat`] parses from names such as `"kitti"` for command lines).

mod error;
pub mod kitti;
pub mod nclt;
pub mod pcd;
pub mod ply;
pub mod poses;

use std::path::Path;
use std::str::FromStr;

pub use error::CloudError;
pub use kitti::{kitti_bin_bytes, parse_kitti_bin, read_kitti_bin, write_kitti_bin};
pub use nclt::{parse_nclt_bin, read_nclt_bin};
pub use pcd::{parse_pcd, read_pcd};
pub use ply::{PlyEncoding, parse_ply, ply_bytes, read_ply, write_ply_ascii, write_ply_binary};
pub use poses::{
    PoseFile, parse_kitti_calib_tr, parse_kitti_poses, read_kitti_calib_tr, read_kitti_poses, relative_velo,
    velo_poses_from_cam, write_kitti_poses,
};

/// One LiDAR return: position in metres in the sensor frame and intensity.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Point {
    /// Forward (KITTI convention), metres.
    pub x: f32,
    /// Left, metres.
    pub y: f32,
    /// Up, metres.
    pub z: f32,
    /// Reflectance / intensity as stored by the format (KITTI: `[0, 1]`).
    pub intensity: f32,
}

impl Point {
    /// A point from its coordinates and intensity.
    pub const fn new(x: f32, y: f32, z: f32, intensity: f32) -> Self {
        Self { x, y, z, intensity }
    }

    /// True when x, y, z and intensity are all finite.
    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.z.is_finite() && self.intensity.is_finite()
    }

    /// Distance from the sensor origin, `sqrt(x² + y² + z²)`.
    pub fn range(&self) -> f32 {
        (self.x * self.x + self.y * self.y + self.z * self.z).sqrt()
    }
}

/// An ordered set of points (one scan).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointCloud {
    /// The points, in file order.
    pub points: Vec<Point>,
}

impl PointCloud {
    /// An empty cloud.
    pub fn new() -> Self {
        Self::default()
    }

    /// A cloud owning `points`.
    pub fn from_points(points: Vec<Point>) -> Self {
        Self { points }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when there are no points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Iterates over the points.
    pub fn iter(&self) -> std::slice::Iter<'_, Point> {
        self.points.iter()
    }

    /// Drops every point with a non-finite coordinate or intensity; returns how many were dropped.
    pub fn retain_finite(&mut self) -> usize {
        let before = self.points.len();
        self.points.retain(Point::is_finite);
        before - self.points.len()
    }
}

impl<'a> IntoIterator for &'a PointCloud {
    type Item = &'a Point;
    type IntoIter = std::slice::Iter<'a, Point>;

    fn into_iter(self) -> Self::IntoIter {
        self.points.iter()
    }
}

/// A point cloud file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum CloudFormat {
    /// KITTI velodyne `.bin`: little-endian `f32` x, y, z, intensity (16 bytes per point).
    KittiBin,
    /// NCLT packed velodyne `.bin`: `u16` x, y, z, `u8` intensity, `u8` laser id (8 bytes).
    NcltBin,
    /// PCL `.pcd` (ascii, binary or binary_compressed).
    Pcd,
    /// Stanford `.ply` (ascii or binary, either endianness).
    Ply,
    /// A `sensor_msgs/msg/PointCloud2` message of a ROS 2 bag (read through
    /// [`crate::bag::BagSequence`]: a bag holds many scans, never read as one file).
    Ros2PointCloud2,
}

impl CloudFormat {
    /// Guesses the format from the extension (case-insensitive): `.pcd`, `.ply`, `.bin`.
    ///
    /// A `.bin` is [`CloudFormat::KittiBin`] unless its byte length is a multiple of 8 but not
    /// of 16, or (length a multiple of 16) its first records are implausible as KITTI floats but
    /// plausible as NCLT records (see [`nclt::looks_like_nclt`]); then it is
    /// [`CloudFormat::NcltBin`]. A `.bin` that cannot be inspected is taken as KITTI, so the
    /// reader reports the I/O error. Returns `None` for any other extension.
    pub fn from_path(path: &Path) -> Option<CloudFormat> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "pcd" => Some(CloudFormat::Pcd),
            "ply" => Some(CloudFormat::Ply),
            "bin" => Some(nclt::sniff_bin(path)),
            _ => None,
        }
    }
}

impl FromStr for CloudFormat {
    type Err = String;

    /// Parses `kitti` / `kitti_bin`, `nclt` / `nclt_bin`, `pcd`, `ply` (case-insensitive).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().replace('-', "_").as_str() {
            "kitti" | "kitti_bin" | "kittibin" => Ok(CloudFormat::KittiBin),
            "nclt" | "nclt_bin" | "ncltbin" => Ok(CloudFormat::NcltBin),
            "pcd" => Ok(CloudFormat::Pcd),
            "ply" => Ok(CloudFormat::Ply),
            _ => Err(format!("unknown point cloud format '{s}' (expected kitti, nclt, pcd or ply)")),
        }
    }
}

/// A cloud as read from a file, with its format and how many non-finite points were dropped.
#[derive(Clone, Debug, PartialEq)]
pub struct LoadedCloud {
    /// The finite points, in file order.
    pub cloud: PointCloud,
    /// The format the file was read as.
    pub format: CloudFormat,
    /// Number of points dropped because a coordinate or the intensity was NaN or infinite.
    pub dropped_non_finite: usize,
}

impl LoadedCloud {
    /// Builds the result of a reader: drops the non-finite points of `points` and counts them.
    pub(crate) fn from_raw(points: Vec<Point>, format: CloudFormat) -> Self {
        let mut cloud = PointCloud::from_points(points);
        let dropped_non_finite = cloud.retain_finite();
        Self { cloud, format, dropped_non_finite }
    }
}

/// Reads a point cloud, choosing the format with [`CloudFormat::from_path`].
pub fn read_cloud(path: &Path) -> Result<LoadedCloud, CloudError> {
    let format = CloudFormat::from_path(path).ok_or_else(|| CloudError::UnknownFormat { path: path.to_path_buf() })?;
    read_cloud_as(path, format)
}

/// Reads a point cloud as `format`, whatever the file is called.
pub fn read_cloud_as(path: &Path, format: CloudFormat) -> Result<LoadedCloud, CloudError> {
    // Refuse a file too large to be one scan before reading it (a 128-beam scan is ~5 MB).
    let len = std::fs::metadata(path).map_err(|source| io_error(path, source))?.len();
    if len > MAX_SCAN_BYTES {
        return Err(CloudError::TooLarge { path: path.to_path_buf(), len, max: MAX_SCAN_BYTES });
    }
    let loaded = match format {
        CloudFormat::KittiBin => read_kitti_bin(path)?,
        CloudFormat::NcltBin => read_nclt_bin(path)?,
        CloudFormat::Pcd => read_pcd(path)?,
        CloudFormat::Ply => read_ply(path)?,
        CloudFormat::Ros2PointCloud2 => {
            return Err(CloudError::Invalid {
                path: path.to_path_buf(),
                message: "a ROS 2 bag holds many scans: replay it (findernet-agent --replay BAG) or list it (findernet inspect BAG)".into(),
            });
        }
    };
    if loaded.dropped_non_finite > 0 {
        tracing::debug!(
            path = %path.display(),
            dropped = loaded.dropped_non_finite,
            "dropped non-finite points"
        );
    }
    Ok(loaded)
}

/// Largest point-cloud file read (bytes): 256 MiB, 16.7 million KITTI points.
pub const MAX_SCAN_BYTES: u64 = 256 << 20;

/// Reads a whole file, mapping the error to [`CloudError::Io`].
pub(crate) fn read_bytes(path: &Path) -> Result<Vec<u8>, CloudError> {
    std::fs::read(path).map_err(|source| io_error(path, source))
}

/// Wraps an I/O error with its path.
pub(crate) fn io_error(path: &Path, source: std::io::Error) -> CloudError {
    CloudError::Io { path: path.to_path_buf(), source }
}

/// The real test data folder: `$FINDERNET_REAL_DATA` or `<repo>/../shared/data/real`.
///
/// Panics (fails the test) when the folder is missing, saying where it looked.
#[cfg(test)]
pub(crate) fn real_data_dir() -> std::path::PathBuf {
    let dir = std::env::var_os("FINDERNET_REAL_DATA")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/real").into());
    assert!(
        dir.is_dir(),
        "real test data not found: looked in {} (set FINDERNET_REAL_DATA to its folder)",
        dir.display()
    );
    dir
}

#[cfg(test)]
mod tests;
