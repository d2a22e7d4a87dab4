//! KITTI odometry poses and the velodyne-to-camera calibration `Tr`.
//!
//! A pose line is a row-major 3x4 matrix `[R | t]` (12 numbers), optionally preceded by a
//! timestamp in seconds (13 numbers). Line k is the pose of camera 0 at frame k in the camera-0
//! frame of frame 0. The rotation is re-orthonormalised to the nearest rotation (SVD) because
//! files store about 7 significant digits. With `Tr` (velodyne -> cam0):
//! `P_velo_k = inv(Tr) * P_cam_k * Tr` and `T_i_j = inv(Tr) * inv(P_cam_i) * P_cam_j * Tr`.

use std::fmt::Write as _;
use std::path::Path;

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};

use super::{CloudError, io_error};

/// Largest tolerated `max |RᵀR - I|` of a stored rotation before it is called malformed.
const ORTHONORMAL_TOLERANCE: f64 = 1e-2;

/// The poses of a KITTI pose file, one per frame.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseFile {
    /// Pose of frame k (camera 0 in the frame-0 camera frame for ground-truth files).
    pub poses: Vec<Isometry3<f64>>,
    /// Timestamps in seconds when the file has 13 columns.
    pub timestamps: Option<Vec<f64>>,
}

/// Reads a KITTI pose file (12 or 13 columns).
pub fn read_kitti_poses(path: &Path) -> Result<PoseFile, CloudError> {
    let text = std::fs::read_to_string(path).map_err(|e| io_error(path, e))?;
    parse_kitti_poses(&text, path)
}

/// Parses the text of a KITTI pose file; `path` is only used in error messages.
///
/// Blank lines are ignored; every other line must have the column count of the first (12, or
/// 13 with a leading timestamp).
pub fn parse_kitti_poses(text: &str, path: &Path) -> Result<PoseFile, CloudError> {
    let mut poses = Vec::new();
    let mut timestamps = Vec::new();
    let mut columns = None;
    for (k, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let values = parse_numbers(line, path, k + 1)?;
        let malformed = |message: String| malformed(path, k + 1, message);
        let want = *columns.get_or_insert(values.len());
        if values.len() != want {
            return Err(malformed(format!("{} columns, but earlier lines have {want}", values.len())));
        }
        let (stamp, pose) = match values.len() {
            12 => (None, &values[..]),
            13 => (Some(values[0]), &values[1..]),
            n => return Err(malformed(format!("{n} columns, expected 12 or 13"))),
        };
        timestamps.extend(stamp);
        poses.push(isometry_from_row_major(pose).map_err(malformed)?);
    }
    Ok(PoseFile { poses, timestamps: (columns == Some(13)).then_some(timestamps) })
}

/// Writes poses as KITTI lines (12 columns, or 13 with `timestamps` first).
///
/// Numbers use the shortest representation that reads back exactly.
pub fn write_kitti_poses(path: &Path, poses: &[Isometry3<f64>], timestamps: Option<&[f64]>) -> Result<(), CloudError> {
    if let Some(ts) = timestamps
        && ts.len() != poses.len()
    {
        return Err(CloudError::Invalid {
            path: path.to_path_buf(),
            message: format!("{} timestamps for {} poses", ts.len(), poses.len()),
        });
    }
    let mut out = String::new();
    for (k, pose) in poses.iter().enumerate() {
        let m = pose.to_homogeneous();
        let mut fields: Vec<f64> = timestamps.map(|ts| ts[k]).into_iter().collect();
        for r in 0..3 {
            fields.extend((0..4).map(|c| m[(r, c)]));
        }
        for (i, v) in fields.iter().enumerate() {
            let sep = if i == 0 { "" } else { " " };
            let _ = write!(out, "{sep}{v}");
        }
        out.push('\n');
    }
    std::fs::write(path, out).map_err(|e| io_error(path, e))
}

/// The top 3 x 4 of `p`'s homogeneous matrix, row-major (the inverse of
/// [`isometry_from_row_major`]).
pub fn row_major(p: &Isometry3<f64>) -> [f64; 12] {
    let m = p.to_homogeneous();
    std::array::from_fn(|k| m[(k / 4, k % 4)])
}

/// Builds an isometry from a row-major 3x4 `[R | t]`, projecting R to the nearest rotation.
///
/// Fails when a value is not finite or R is far from orthonormal.
pub fn isometry_from_row_major(m: &[f64]) -> Result<Isometry3<f64>, String> {
    if m.len() != 12 {
        return Err(format!("{} numbers, expected 12 (row-major 3x4)", m.len()));
    }
    if let Some(v) = m.iter().find(|v| !v.is_finite()) {
        return Err(format!("non-finite value {v}"));
    }
    let r = Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]);
    let err = (r.transpose() * r - Matrix3::identity()).abs().max();
    if err > ORTHONORMAL_TOLERANCE {
        return Err(format!("rotation part is not orthonormal (max |RᵀR - I| = {err:.3e})"));
    }
    let rot = nearest_rotation(&r).ok_or("rotation part has a negative determinant")?;
    Ok(Isometry3::from_parts(Translation3::new(m[3], m[7], m[11]), UnitQuaternion::from_rotation_matrix(&rot)))
}

/// Reads one rigid transform from a text file: 12 (row-major 3x4) or 16 (row-major 4x4,
/// last row `0 0 0 1`) whitespace-separated numbers, as `T_target_source.txt`.
pub fn read_transform(path: &Path) -> Result<Isometry3<f64>, CloudError> {
    let text = std::fs::read_to_string(path).map_err(|e| CloudError::Io { path: path.to_path_buf(), source: e })?;
    // `#` starts a comment that runs to the end of its line.
    let text: String = text.lines().map(|l| l.split('#').next().unwrap_or("")).collect::<Vec<_>>().join("\n");
    let m = parse_numbers(&text, path, 1)?;
    let m = match m.len() {
        16 if m[12..] == [0.0, 0.0, 0.0, 1.0] => &m[..12],
        16 => return Err(malformed(path, 4, "the last row of a 4x4 rigid transform must be 0 0 0 1".into())),
        _ => &m[..],
    };
    isometry_from_row_major(m).map_err(|message| malformed(path, 1, message))
}

/// The rotation closest to `m` in Frobenius norm (`U Vᵀ` of its SVD); `None` if `det(m) < 0`.
fn nearest_rotation(m: &Matrix3<f64>) -> Option<Rotation3<f64>> {
    if m.determinant() <= 0.0 {
        return None;
    }
    let svd = m.svd(true, true);
    let r = svd.u? * svd.v_t?;
    Some(Rotation3::from_matrix_unchecked(r))
}

/// Reads the velodyne -> cam0 transform `Tr` for `sequence` from a calibration file.
///
/// Accepts a KITTI odometry `calib.txt` (line `Tr: 12 numbers`; `sequence` is then ignored) or
/// a per-sequence table with lines `00-02: 12 numbers` / `05: 12 numbers` and `#` comments,
/// where the line whose range contains `sequence` is used.
pub fn read_kitti_calib_tr(path: &Path, sequence: Option<u32>) -> Result<Isometry3<f64>, CloudError> {
    let text = std::fs::read_to_string(path).map_err(|e| io_error(path, e))?;
    parse_kitti_calib_tr(&text, path, sequence)
}

/// Parses the text of a calibration file; see [`read_kitti_calib_tr`].
pub fn parse_kitti_calib_tr(text: &str, path: &Path, sequence: Option<u32>) -> Result<Isometry3<f64>, CloudError> {
    let mut ranges = Vec::new();
    let mut chosen = None;
    for (k, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        let Some((key, rest)) = line.split_once(':') else {
            continue;
        };
        let key = key.trim();
        let take = if key == "Tr" || key == "Tr_velo_to_cam" {
            true
        } else if let Some((lo, hi)) = parse_range(key) {
            ranges.push(key.to_string());
            sequence.is_some_and(|s| (lo..=hi).contains(&s))
        } else {
            false
        };
        if take {
            let values = parse_numbers(rest, path, k + 1)?;
            let tr = isometry_from_row_major(&values).map_err(|m| malformed(path, k + 1, m))?;
            if !key.starts_with(|c: char| c.is_ascii_digit()) {
                return Ok(tr);
            }
            chosen.get_or_insert(tr);
        }
    }
    chosen.ok_or_else(|| CloudError::Invalid {
        path: path.to_path_buf(),
        message: match sequence {
            _ if ranges.is_empty() => "no 'Tr:' line and no per-sequence lines".to_string(),
            None => format!("per-sequence Tr ({}): a sequence number is required", ranges.join(", ")),
            Some(s) => format!("no Tr line covers sequence {s:02} (have {})", ranges.join(", ")),
        },
    })
}

/// Parses `"04-10"` or `"05"` into an inclusive range.
fn parse_range(key: &str) -> Option<(u32, u32)> {
    let (lo, hi) = key.split_once('-').unwrap_or((key, key));
    Some((lo.trim().parse().ok()?, hi.trim().parse().ok()?))
}

/// LiDAR poses from camera poses: `P_velo_k = inv(Tr) * P_cam_k * Tr`.
pub fn velo_poses_from_cam(cam_poses: &[Isometry3<f64>], tr: &Isometry3<f64>) -> Vec<Isometry3<f64>> {
    let tr_inv = tr.inverse();
    cam_poses.iter().map(|p| tr_inv * p * tr).collect()
}

/// The transform mapping LiDAR points of frame j into the LiDAR frame of frame i:
/// `inv(Tr) * inv(P_cam_i) * P_cam_j * Tr`.
pub fn relative_velo(cam_i: &Isometry3<f64>, cam_j: &Isometry3<f64>, tr: &Isometry3<f64>) -> Isometry3<f64> {
    tr.inverse() * cam_i.inverse() * cam_j * tr
}

fn parse_numbers(text: &str, path: &Path, line: usize) -> Result<Vec<f64>, CloudError> {
    text.split_ascii_whitespace()
        .map(|t| t.parse::<f64>().map_err(|_| malformed(path, line, format!("'{t}' is not a number"))))
        .collect()
}

fn malformed(path: &Path, line: usize, message: String) -> CloudError {
    CloudError::Malformed { path: path.to_path_buf(), line, message }
}

#[cfg(test)]
mod tests;
