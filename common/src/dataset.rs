//! A sequence in KITTI odometry layout: `velodyne/NNNNNN.bin`, and optionally `poses.txt`
//! (one 3x4 LiDAR pose in the world frame per scan, 12 columns, or 13 with a timestamp),
//! `odometry.txt` (the robot's own drifting estimate of the same poses, same format) and
//! `times.txt` (seconds, one line per scan).
//!
//! Poses here are LiDAR poses, as `findernet-sim` writes them. The poses of the real KITTI
//! benchmark are camera poses; convert them with [`crate::cloud::velo_poses_from_cam`].

use std::path::{Path, PathBuf};

use nalgebra::Isometry3;

use crate::cloud::{CloudError, LoadedCloud, read_cloud, read_kitti_poses};

/// Why a sequence could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// The folder or its `velodyne/` folder could not be listed.
    #[error("{path}: cannot list scans: {source}")]
    List {
        /// Folder.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// No `.bin` scans were found.
    #[error("{path}: no scans (expected velodyne/NNNNNN.bin)")]
    NoScans {
        /// Folder.
        path: String,
    },
    /// A poses or times file is unreadable or malformed.
    #[error(transparent)]
    Cloud(#[from] CloudError),
    /// `poses.txt` or `times.txt` has a different number of lines than there are scans.
    #[error("{path}: {what} has {lines} entries but there are {scans} scans")]
    Mismatch {
        /// File.
        path: String,
        /// Which file.
        what: &'static str,
        /// Entries in it.
        lines: usize,
        /// Scans found.
        scans: usize,
    },
}

/// A KITTI-layout sequence on disk.
#[derive(Clone, Debug)]
pub struct Sequence {
    /// The sequence folder.
    pub root: PathBuf,
    /// Scan files in frame order.
    pub scans: Vec<PathBuf>,
    /// LiDAR poses in the world frame, one per scan, when `poses.txt` exists.
    pub poses: Option<Vec<Isometry3<f64>>>,
    /// The robot's odometry (LiDAR pose in its odometry frame), one per scan, when
    /// `odometry.txt` exists.
    pub odometry: Option<Vec<Isometry3<f64>>>,
    /// Timestamps in seconds, one per scan, when `times.txt` exists.
    pub times: Option<Vec<f64>>,
}

impl Sequence {
    /// Open a sequence folder (the one holding `velodyne/`).
    pub fn open(root: &Path) -> Result<Self, DatasetError> {
        let velo = root.join("velodyne");
        let list = |source| DatasetError::List { path: velo.display().to_string(), source };
        let mut scans: Vec<PathBuf> = std::fs::read_dir(&velo)
            .map_err(list)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|e| e == "bin"))
            .collect();
        scans.sort();
        if scans.is_empty() {
            return Err(DatasetError::NoScans { path: root.display().to_string() });
        }
        let poses = optional_poses(root, "poses.txt", scans.len())?;
        let odometry = optional_poses(root, "odometry.txt", scans.len())?;
        let times_path = root.join("times.txt");
        let times = if times_path.exists() {
            let times = read_times(&times_path)?;
            check_len(&times_path, "times.txt", times.len(), scans.len())?;
            Some(times)
        } else {
            None
        };
        Ok(Self { root: root.to_path_buf(), scans, poses, odometry, times })
    }

    /// Number of scans.
    pub fn len(&self) -> usize {
        self.scans.len()
    }

    /// True when the sequence has no scans (never, for an opened sequence).
    pub fn is_empty(&self) -> bool {
        self.scans.is_empty()
    }

    /// Read scan `i`.
    pub fn read_scan(&self, i: usize) -> Result<LoadedCloud, CloudError> {
        read_cloud(&self.scans[i])
    }
}

/// The poses of file `name` in `root`, one per scan, if the file exists.
fn optional_poses(root: &Path, name: &'static str, scans: usize) -> Result<Option<Vec<Isometry3<f64>>>, DatasetError> {
    let path = root.join(name);
    if !path.exists() {
        return Ok(None);
    }
    let poses = read_kitti_poses(&path)?.poses;
    check_len(&path, name, poses.len(), scans)?;
    Ok(Some(poses))
}

fn check_len(path: &Path, what: &'static str, lines: usize, scans: usize) -> Result<(), DatasetError> {
    if lines == scans {
        Ok(())
    } else {
        Err(DatasetError::Mismatch { path: path.display().to_string(), what, lines, scans })
    }
}

fn read_times(path: &Path) -> Result<Vec<f64>, CloudError> {
    let text = std::fs::read_to_string(path).map_err(|source| CloudError::Io { path: path.to_path_buf(), source })?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            l.trim().parse::<f64>().map_err(|e| CloudError::Malformed {
                path: path.to_path_buf(),
                line: i + 1,
                message: format!("not a time in seconds: {e}"),
            })
        })
        .collect()
}

/// Why a scan of a [`Recording`] could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ScanError {
    /// A scan file of a folder.
    #[error(transparent)]
    Cloud(#[from] CloudError),
    /// A message of a bag.
    #[error(transparent)]
    Bag(#[from] crate::bag::BagError),
}

/// Why a recording could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// A sequence folder.
    #[error(transparent)]
    Folder(#[from] DatasetError),
    /// A bag.
    #[error(transparent)]
    Bag(#[from] crate::bag::BagError),
}

/// What a robot replays: a KITTI-layout folder or a ROS 2 bag, scan by scan, with the time
/// and odometry of each scan where the recording has them.
#[derive(Debug)]
pub enum Recording {
    /// A sequence folder.
    Folder(Sequence),
    /// One point-cloud topic of a bag.
    Bag(Box<crate::bag::BagSequence>),
}

impl Recording {
    /// A `.mcap` file is read as a bag (its topics chosen by `topics`), anything else as a
    /// sequence folder.
    pub fn open(path: &Path, topics: &crate::bag::BagTopics) -> Result<Self, RecordingError> {
        if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("mcap")) {
            Ok(Recording::Bag(Box::new(crate::bag::BagSequence::open(path, topics)?)))
        } else {
            Ok(Recording::Folder(Sequence::open(path)?))
        }
    }

    /// Number of scans.
    pub fn len(&self) -> usize {
        match self {
            Recording::Folder(s) => s.len(),
            Recording::Bag(b) => b.len(),
        }
    }

    /// True without scans (never, for an opened recording).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Read scan `i`.
    pub fn read_scan(&self, i: usize) -> Result<LoadedCloud, ScanError> {
        Ok(match self {
            Recording::Folder(s) => s.read_scan(i)?,
            Recording::Bag(b) => b.read_scan(i)?,
        })
    }

    /// The size of scan `i` as recorded (its file, or its message), in bytes.
    pub fn raw_bytes(&self, i: usize) -> u64 {
        match self {
            Recording::Folder(s) => std::fs::metadata(&s.scans[i]).map(|m| m.len()).unwrap_or(0),
            Recording::Bag(b) => b.sizes[i] as u64,
        }
    }

    /// Scan times in seconds, when recorded.
    pub fn times(&self) -> Option<&[f64]> {
        match self {
            Recording::Folder(s) => s.times.as_deref(),
            Recording::Bag(b) => Some(&b.times),
        }
    }

    /// The robot's odometry at each scan, when recorded.
    pub fn odometry(&self) -> Option<&[Isometry3<f64>]> {
        match self {
            Recording::Folder(s) => s.odometry.as_deref(),
            Recording::Bag(b) => b.odometry.as_deref(),
        }
    }
}
