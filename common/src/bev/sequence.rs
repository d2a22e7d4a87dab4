//! A sequence of BEV images with their LiDAR poses, and BEVPlace's place-recognition
//! protocol over it.
//!
//! On disk: a folder of `NNNNNN.png` images (frame numbers, every frame from 0 without gaps)
//! and a pose file of one line per image. The poses are 12-column LiDAR poses (as in the
//! BEVPlace folders' `pose.txt`), or KITTI camera poses (12 or 13 columns) turned into LiDAR
//! poses with the calibration `Tr` (`P_velo = inv(Tr) P_cam Tr`).

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Vector3};

use super::{BevError, BevImage};
use crate::cloud::{CloudError, read_kitti_calib_tr, read_kitti_poses, velo_poses_from_cam};

/// Why a BEV sequence could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum SequenceError {
    /// The image folder cannot be listed.
    #[error("{path}: cannot list BEV images: {message}")]
    Folder {
        /// Folder.
        path: String,
        /// Cause.
        message: String,
    },
    /// No `NNNNNN.png` in the folder.
    #[error("{0}: no BEV images (NNNNNN.png)")]
    Empty(String),
    /// The frame numbers have a gap.
    #[error("{path}: frame {missing} is missing (images must be numbered from 0 without gaps)")]
    Gap {
        /// Folder.
        path: String,
        /// First missing frame.
        missing: usize,
    },
    /// Poses and images differ in number.
    #[error("{poses} poses for {images} images")]
    Count {
        /// Poses read.
        poses: usize,
        /// Images found.
        images: usize,
    },
    /// A pose or calibration file is malformed.
    #[error(transparent)]
    Poses(#[from] CloudError),
    /// An image is unreadable.
    #[error(transparent)]
    Image(#[from] BevError),
}

/// The images of a sequence (paths, read on demand) and the LiDAR pose of each.
#[derive(Clone, Debug)]
pub struct BevSequence {
    /// Image of frame k.
    pub images: Vec<PathBuf>,
    /// LiDAR pose of frame k in the LiDAR frame of frame 0.
    pub poses: Vec<Isometry3<f64>>,
}

impl BevSequence {
    /// Open a folder of images with its pose file; with `calib` (and the KITTI sequence
    /// number that picks its `Tr` line) the poses are camera poses and are converted.
    pub fn open(images: &Path, poses: &Path, calib: Option<(&Path, Option<u32>)>) -> Result<Self, SequenceError> {
        let list = list_frames(images)?;
        let cam_or_velo = read_kitti_poses(poses)?.poses;
        let poses = match calib {
            Some((file, seq)) => velo_poses_from_cam(&cam_or_velo, &read_kitti_calib_tr(file, seq)?),
            None => cam_or_velo,
        };
        if poses.len() != list.len() {
            return Err(SequenceError::Count { poses: poses.len(), images: list.len() });
        }
        Ok(Self { images: list, poses })
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.images.len()
    }

    /// Whether there is no frame.
    pub fn is_empty(&self) -> bool {
        self.images.is_empty()
    }

    /// Read frame `i`'s image.
    pub fn image(&self, i: usize) -> Result<BevImage, BevError> {
        BevImage::read_png(&self.images[i])
    }

    /// Positions of all frames (metres).
    pub fn positions(&self) -> Vec<Vector3<f64>> {
        self.poses.iter().map(|p| p.translation.vector).collect()
    }
}

/// The frames `000000.png, 000001.png, ...` of a folder, in order; other files are ignored.
fn list_frames(dir: &Path) -> Result<Vec<PathBuf>, SequenceError> {
    let folder = |e: std::io::Error| SequenceError::Folder { path: dir.display().to_string(), message: e.to_string() };
    let mut frames: Vec<(usize, PathBuf)> = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(folder)? {
        let path = entry.map_err(folder)?.path();
        let is_png = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("png"));
        let number = path.file_stem().and_then(|s| s.to_str()).and_then(|s| s.parse::<usize>().ok());
        if let (true, Some(k)) = (is_png, number) {
            frames.push((k, path));
        }
    }
    if frames.is_empty() {
        return Err(SequenceError::Empty(dir.display().to_string()));
    }
    frames.sort();
    if let Some(missing) = frames.iter().enumerate().find(|(i, (k, _))| i != k).map(|(i, _)| i) {
        return Err(SequenceError::Gap { path: dir.display().to_string(), missing });
    }
    Ok(frames.into_iter().map(|(_, p)| p).collect())
}

/// BEVPlace's place-recognition protocol on one sequence: database frames `[0, split)`,
/// queries `[split + gap, end)` with at least one database frame within the radius
/// (planar distance) and at least `positive_gap` frames earlier; the others are dropped.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct BevProtocol {
    /// First frame that is not in the database.
    pub split: usize,
    /// Frames after the split that are neither database nor query (BEVPlace: 200).
    pub gap: usize,
    /// A database frame within this planar distance of a query is a positive (metres).
    pub positive_radius: f64,
    /// Fewest frames between a query and a positive (BEVPlace: 0, as its 200-frame gap
    /// already keeps the query's own pass out of the database). A validation split inside
    /// one sequence needs it, or the frames just before the split answer the first queries.
    pub positive_gap: usize,
}

impl BevProtocol {
    /// BEVPlace's split of KITTI sequence `seq` (00: 3000, 02: 3400, 05: 1000, 06: 600),
    /// with the 200-frame gap and 5 m positives; `None` for other sequences.
    pub fn kitti(seq: u32) -> Option<Self> {
        let split = match seq {
            0 => 3000,
            2 => 3400,
            5 => 1000,
            6 => 600,
            _ => return None,
        };
        Some(Self::with_split(split))
    }

    /// The protocol with database `[0, split)`, the 200-frame gap and 5 m positives.
    pub fn with_split(split: usize) -> Self {
        Self { split, gap: 200, positive_radius: 5.0, positive_gap: 0 }
    }

    /// The queries of a sequence of these `positions`: each with its positives (database
    /// frames within the radius, nearest first).
    pub fn queries(&self, positions: &[Vector3<f64>]) -> Vec<BevQuery> {
        let db = self.split.min(positions.len());
        let r = self.positive_radius;
        (self.split + self.gap..positions.len())
            .filter_map(|q| {
                // Positives j <= q - positive_gap.
                let end = db.min((q + 1).saturating_sub(self.positive_gap));
                let mut pos: Vec<(usize, f64)> =
                    (0..end).map(|j| (j, planar(&positions[q], &positions[j]))).filter(|(_, d)| *d < r).collect();
                pos.sort_by(|a, b| a.1.total_cmp(&b.1));
                (!pos.is_empty()).then(|| BevQuery { frame: q, positives: pos.into_iter().map(|(j, _)| j).collect() })
            })
            .collect()
    }
}

/// Planar (x, y) distance.
pub fn planar(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    (a.x - b.x).hypot(a.y - b.y)
}

/// One query of the protocol.
#[derive(Clone, Debug, PartialEq)]
pub struct BevQuery {
    /// Query frame.
    pub frame: usize,
    /// Its database frames within the radius, nearest first.
    pub positives: Vec<usize>,
}
