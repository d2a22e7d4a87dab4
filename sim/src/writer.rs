//! Write a simulated sequence in KITTI odometry layout (or its scans as one ROS 2 bag,
//! [`ScanLayout::Mcap`]): `velodyne/NNNNNN.bin`, `poses.txt`
//! (the ground truth: LiDAR pose in the world frame, 12 columns), `odometry.txt` (the same
//! trajectory as a drifting odometry would estimate it, same format), `times.txt` and
//! `meta.json` (seed, sensor, world and motion parameters, revisit statistics, drift). The output is a pure function of the
//! spec: the same seed gives byte-identical files.

use std::path::Path;

use nalgebra::Isometry3;
use serde::Serialize;

use findernet::bag::{BagError, FlightTopics, FlightWriter};
use findernet::cloud::{CloudError, PointCloud, write_kitti_bin, write_kitti_poses};

use rand::SeedableRng;

use crate::lidar::{LidarConfig, scan_moving};
use crate::odometry::{Drift, draw_drift, drifting};
use crate::sequence::{RevisitStats, SequenceSpec, revisit_stats};
use crate::trajectory::TimedPose;
use crate::trajectory::pose_between;
use crate::world::{ObjectKind, World};

/// Why writing failed.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// Creating a folder or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// File or folder.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// Writing a scan or the poses failed.
    #[error(transparent)]
    Cloud(#[from] CloudError),
    /// Writing the bag failed.
    #[error(transparent)]
    Bag(#[from] BagError),
}

/// The metadata written beside a sequence.
#[derive(Serialize)]
pub struct Meta<'a> {
    /// Program that wrote it.
    pub generator: &'static str,
    /// Its version.
    pub version: &'static str,
    /// The spec (world, sensor, motion).
    pub spec: &'a SequenceSpec,
    /// Which quadrotor of the world.
    pub agent: usize,
    /// Scans written.
    pub frames: usize,
    /// Mean returns per scan.
    pub mean_points: f64,
    /// Objects in the world by kind.
    pub objects: Vec<(ObjectKind, usize)>,
    /// Revisits (>= 50 frames apart, < 4 m in plan).
    pub revisits: RevisitStats,
    /// The drift of `odometry.txt`.
    pub odometry_drift: Drift,
}

/// Seed of the sensor noise of frame `frame` of agent `agent` in a world seeded `seed`.
pub fn noise_seed(seed: u64, agent: usize, frame: usize) -> u64 {
    seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ ((agent as u64) << 48) ^ frame as u64
}

/// Write `odometry.txt` in `out`: the drifting odometry of agent `agent` flying `truth`, its
/// drift drawn from `spec.odometry` (seeded by the world and the agent); returns the drift
/// and the poses.
pub fn write_odometry(
    out: &Path,
    spec: &SequenceSpec,
    agent: usize,
    truth: &[Isometry3<f64>],
) -> Result<(Drift, Vec<Isometry3<f64>>), WriteError> {
    let mut odo_rng =
        rand_chacha::ChaCha8Rng::seed_from_u64(noise_seed(spec.world.seed ^ 0x0D0, agent, usize::MAX >> 1));
    let drift = draw_drift(&spec.odometry, &mut odo_rng);
    let poses = drifting(truth, &drift, &spec.odometry, &mut odo_rng);
    write_kitti_poses(&out.join("odometry.txt"), &poses, None)?;
    Ok((drift, poses))
}

/// How the scans of a sequence are stored.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum ScanLayout {
    /// `velodyne/NNNNNN.bin`, KITTI's layout.
    #[default]
    Kitti,
    /// One ROS 2 bag, `flight.mcap`: `sensor_msgs/msg/PointCloud2` on `/lidar/points`, the
    /// ground truth (`geometry_msgs/msg/PoseStamped`, `/ground_truth/pose`) and the drifting
    /// odometry (`nav_msgs/msg/Odometry`, `/odometry`, covariance unknown: zeros).
    Mcap,
}

/// The file name of a sequence's bag.
pub const BAG_NAME: &str = "flight.mcap";

/// Where the scans go as they are made.
enum ScanSink {
    Folder(std::path::PathBuf),
    Bag(Box<FlightWriter<std::io::BufWriter<std::fs::File>>>),
}

impl ScanSink {
    /// Start the scans of `layout` in `out`, removing those of the other layout a past run
    /// left there (the folder would hold two flights).
    fn open(out: &Path, layout: ScanLayout) -> Result<Self, WriteError> {
        let io = |p: &Path| {
            let path = p.display().to_string();
            move |source| WriteError::Io { path, source }
        };
        let (velo, bag) = (out.join("velodyne"), out.join(BAG_NAME));
        Ok(match layout {
            ScanLayout::Kitti => {
                if bag.exists() {
                    std::fs::remove_file(&bag).map_err(io(&bag))?;
                }
                std::fs::create_dir_all(&velo).map_err(io(&velo))?;
                ScanSink::Folder(velo)
            }
            ScanLayout::Mcap => {
                if velo.exists() {
                    std::fs::remove_dir_all(&velo).map_err(io(&velo))?;
                }
                let file = std::fs::File::create(&bag).map_err(io(&bag))?;
                ScanSink::Bag(Box::new(FlightWriter::new(std::io::BufWriter::new(file), FlightTopics::default())?))
            }
        })
    }

    /// Scan `k`, taken at `tp`, with the odometry's pose then.
    fn scan(
        &mut self,
        k: usize,
        tp: &TimedPose,
        cloud: &PointCloud,
        odometry: &Isometry3<f64>,
    ) -> Result<(), WriteError> {
        match self {
            ScanSink::Folder(velo) => Ok(write_kitti_bin(&velo.join(format!("{k:06}.bin")), cloud)?),
            ScanSink::Bag(w) => {
                let t = (tp.time.max(0.0) * 1e9).round() as u64;
                w.cloud(t, &cloud.points)?;
                w.truth(t, &tp.pose)?;
                Ok(w.odometry(t, odometry, [0.0; 6])?)
            }
        }
    }

    /// Close the bag; a folder drops the scans of a longer past run.
    fn finish(self, frames: usize) -> Result<(), WriteError> {
        match self {
            ScanSink::Folder(velo) => remove_scans_from(&velo, frames)
                .map_err(|source| WriteError::Io { path: velo.display().to_string(), source }),
            ScanSink::Bag(w) => w.finish().map(drop).map_err(WriteError::from),
        }
    }
}

/// Scan and write every pose into `out` (the scans as `layout` says; `poses.txt`,
/// `odometry.txt`, `times.txt` and `meta.json` beside them either way), returning the
/// revisit statistics. `progress` is called after each scan.
pub fn write_sequence(
    out: &Path,
    layout: ScanLayout,
    spec: &SequenceSpec,
    world: &World,
    agent: usize,
    poses: &[TimedPose],
    progress: &dyn Fn(usize),
) -> Result<RevisitStats, WriteError> {
    let io = |p: &Path| {
        let path = p.display().to_string();
        move |source| WriteError::Io { path, source }
    };
    std::fs::create_dir_all(out).map_err(io(out))?;
    let iso: Vec<_> = poses.iter().map(|p| p.pose).collect();
    let (drift, odometry) = write_odometry(out, spec, agent, &iso)?;
    let mut sink = ScanSink::open(out, layout)?;
    let lidar: &LidarConfig = &spec.lidar;
    let dirs = lidar.directions();
    let mut points = 0usize;
    for (k, tp) in poses.iter().enumerate() {
        let pose_at = |dt: f64| pose_between(poses, k, dt);
        let cloud =
            scan_moving(&world.scene_at(tp.time), lidar, &dirs, &pose_at, noise_seed(spec.world.seed, agent, k));
        points += cloud.len();
        sink.scan(k, tp, &cloud, &odometry[k])?;
        progress(k + 1);
    }
    sink.finish(poses.len())?;
    write_kitti_poses(&out.join("poses.txt"), &iso, None)?;
    let times: String = poses.iter().map(|p| format!("{:.6}\n", p.time)).collect();
    let times_path = out.join("times.txt");
    std::fs::write(&times_path, times).map_err(io(&times_path))?;
    let revisits = revisit_stats(&iso, 50, 4.0);
    let kinds = [ObjectKind::Building, ObjectKind::Tree, ObjectKind::Pole, ObjectKind::Wall, ObjectKind::Car];
    let meta = Meta {
        generator: "findernet-sim",
        version: env!("CARGO_PKG_VERSION"),
        spec,
        agent,
        frames: poses.len(),
        mean_points: points as f64 / poses.len().max(1) as f64,
        objects: kinds.iter().map(|k| (*k, world.count(*k))).collect(),
        revisits: revisits.clone(),
        odometry_drift: drift,
    };
    let meta_path = out.join("meta.json");
    let json = serde_json::to_string_pretty(&meta).expect("metadata serialises");
    std::fs::write(&meta_path, json + "\n").map_err(io(&meta_path))?;
    Ok(revisits)
}

/// Remove the scans numbered `first` and on from `velo`: a folder written again with fewer
/// poses must not keep the scans of its longer past (the sequence would not open).
fn remove_scans_from(velo: &Path, first: usize) -> std::io::Result<()> {
    for entry in std::fs::read_dir(velo)? {
        let path = entry?.path();
        let frame = path.file_stem().and_then(|s| s.to_str()).and_then(|s| s.parse::<usize>().ok());
        if path.extension().is_some_and(|e| e == "bin") && frame.is_some_and(|f| f >= first) {
            std::fs::remove_file(&path)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sequence::{Realism, agent_poses, build_world, luf_with};

    /// The first `frames` scans of agent 1 in world `seq`, flown low (without the geometry factor,
    /// whose high flights see little within a realistic sensor's range).
    fn write_frames(dir: &Path, seq: u32, frames: usize) {
        let spec = luf_with(seq, Realism::all().without("geometry").unwrap()).unwrap();
        let world = build_world(&spec).unwrap();
        let poses = agent_poses(&spec, &world, 1, None);
        write_sequence(dir, ScanLayout::Kitti, &spec, &world, 1, &poses[..frames], &|_| {}).unwrap();
    }

    /// A folder written again with fewer poses holds only the new scans, and opens.
    #[test]
    fn a_shorter_rewrite_leaves_no_stale_scans() {
        let dir = tempfile::tempdir().unwrap();
        write_frames(dir.path(), 3, 3);
        write_frames(dir.path(), 3, 2);
        let scans: Vec<String> = files(dir.path()).into_iter().map(|f| f.0).filter(|n| n.ends_with(".bin")).collect();
        assert_eq!(scans, ["000000.bin", "000001.bin"]);
        assert_eq!(findernet::dataset::Sequence::open(dir.path()).unwrap().len(), 2);
    }

    fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
        let mut out = Vec::new();
        for sub in [dir.to_path_buf(), dir.join("velodyne")] {
            let mut names: Vec<_> =
                std::fs::read_dir(&sub).unwrap().map(|e| e.unwrap().path()).filter(|p| p.is_file()).collect();
            names.sort();
            out.extend(
                names
                    .into_iter()
                    .map(|p| (p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read(&p).unwrap())),
            );
        }
        out
    }

    /// The same seed writes byte-identical files; the layout is KITTI's and it reads back.
    #[test]
    fn same_seed_gives_identical_bytes() {
        let (a, b, c) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        write_frames(a.path(), 3, 3);
        write_frames(b.path(), 3, 3);
        write_frames(c.path(), 2, 3);
        let fa = files(a.path());
        let names: Vec<&str> = fa.iter().map(|f| f.0.as_str()).collect();
        assert_eq!(
            names,
            ["meta.json", "odometry.txt", "poses.txt", "times.txt", "000000.bin", "000001.bin", "000002.bin"]
        );
        assert!(fa == files(b.path()), "same seed, same bytes");
        let first_scan = |f: &[(String, Vec<u8>)]| f.iter().find(|(n, _)| n == "000000.bin").unwrap().1.clone();
        assert!(first_scan(&fa) != first_scan(&files(c.path())), "another world, other scans");
        let seq = findernet::dataset::Sequence::open(a.path()).unwrap();
        assert_eq!(seq.len(), 3);
        assert_eq!(seq.poses.as_ref().unwrap().len(), 3);
        assert!(seq.read_scan(0).unwrap().cloud.len() > 20_000);
    }
}
