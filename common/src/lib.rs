//! findernet: LiDAR loop detection and loop closure from compressed elevation maps.
//!
//! The science lives in this crate as plain modules that do no IPC (the transports are in
//! the `findernet-link` crate, which this one does not depend on):
//! - [`cloud`]: point-cloud type, readers (KITTI, NCLT, PCD, PLY), KITTI poses and calibration;
//! - [`bag`]: ROS 2 bags (MCAP, `sensor_msgs/msg/PointCloud2` in CDR) read as scan sequences and written;
//! - [`canon`]: ground-plane canonicalisation (RANSAC, closed-form roll/pitch, Gauss-Newton);
//! - [`dem`]: the digital elevation map of a canonical scan, with PNG and raw exports;
//! - [`graph`]: the swarm's pose graph (odometry and loops, consistency check, optimisation);
//! - [`eval`]: evaluation of the pipeline stages against ground truth.
//!
//! See `docs/ARCHITECTURE.md` for the code map and the invariants.

pub mod bag;
pub mod baseline;
pub mod bev;
pub mod canon;
pub mod chart;
pub mod cloud;
pub mod codec;
pub mod dataset;
pub mod dem;
pub mod demcache;
pub mod eval;
pub mod geom;
pub mod graph;
pub mod index;
pub mod infer;
pub mod keynet;
pub mod logging;
pub mod model;
pub mod pipeline;
pub mod progress;
pub mod register;
