//! Writing a LiDAR flight as a ROS 2 bag: `sensor_msgs/msg/PointCloud2` scans, the ground
//! truth as `geometry_msgs/msg/PoseStamped` and the drifting odometry as
//! `nav_msgs/msg/Odometry`, all CDR with their `ros2msg` schemas (zstd chunks), so that the
//! ROS 2 tools and the Python `mcap-ros2-support` reader open it.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use nalgebra::Isometry3;

use super::BagError;
use super::ros::{Header, ODOMETRY, POINT_CLOUD2, POSE_STAMPED, PointCloud2, StampedPose, schema_text};
use crate::cloud::Point;

/// The topics and frames a flight is written with.
#[derive(Clone, Debug)]
pub struct FlightTopics {
    /// Point clouds.
    pub points: String,
    /// Ground-truth poses (none: not written).
    pub truth: Option<String>,
    /// Odometry (none: not written).
    pub odometry: Option<String>,
    /// The LiDAR's frame.
    pub lidar_frame: String,
    /// The frame of the ground truth.
    pub world_frame: String,
    /// The frame of the odometry.
    pub odometry_frame: String,
}

impl Default for FlightTopics {
    fn default() -> Self {
        Self {
            points: "/lidar/points".into(),
            truth: Some("/ground_truth/pose".into()),
            odometry: Some("/odometry".into()),
            lidar_frame: "lidar".into(),
            world_frame: "world".into(),
            odometry_frame: "odom".into(),
        }
    }
}

/// A bag being written.
pub struct FlightWriter<W: Write + Seek> {
    writer: mcap::Writer<W>,
    topics: FlightTopics,
    channels: [Option<u16>; 3],
    sequence: u32,
}

impl<W: Write + Seek> FlightWriter<W> {
    /// Start a bag on `w` with the channels of `topics`.
    pub fn new(w: W, topics: FlightTopics) -> Result<Self, BagError> {
        let mut writer = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("findernet ", env!("CARGO_PKG_VERSION")))
            .create(w)
            .map_err(BagError::write)?;
        let mut channel = |topic: Option<&String>, schema: &str| -> Result<Option<u16>, BagError> {
            let Some(topic) = topic else { return Ok(None) };
            let text = schema_text(schema).expect("a schema this module writes");
            let id = writer.add_schema(schema, "ros2msg", text.as_bytes()).map_err(BagError::write)?;
            Ok(Some(writer.add_channel(id, topic, "cdr", &BTreeMap::new()).map_err(BagError::write)?))
        };
        let channels = [
            channel(Some(&topics.points), POINT_CLOUD2)?,
            channel(topics.truth.as_ref(), POSE_STAMPED)?,
            channel(topics.odometry.as_ref(), ODOMETRY)?,
        ];
        Ok(Self { writer, topics, channels, sequence: 0 })
    }

    fn write(&mut self, which: usize, stamp_ns: u64, data: &[u8]) -> Result<(), BagError> {
        let Some(channel_id) = self.channels[which] else { return Ok(()) };
        self.sequence += 1;
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: stamp_ns,
            publish_time: stamp_ns,
        };
        self.writer.write_to_known_channel(&header, data).map_err(BagError::write)
    }

    fn header(&self, stamp_ns: u64, frame: &str) -> Header {
        Header { stamp_ns: stamp_ns as i64, frame_id: frame.to_string() }
    }

    /// One scan (sensor frame) at `stamp_ns`.
    pub fn cloud(&mut self, stamp_ns: u64, points: &[Point]) -> Result<(), BagError> {
        let data = PointCloud2::encode(&self.header(stamp_ns, &self.topics.lidar_frame), points);
        self.write(0, stamp_ns, &data)
    }

    /// The true LiDAR pose at `stamp_ns` (no-op without a truth topic).
    pub fn truth(&mut self, stamp_ns: u64, pose: &Isometry3<f64>) -> Result<(), BagError> {
        let header = self.header(stamp_ns, &self.topics.world_frame);
        self.write(1, stamp_ns, &StampedPose { header, pose: *pose }.encode_pose_stamped())
    }

    /// The odometry's LiDAR pose at `stamp_ns` with its per-axis variances (x, y, z, roll,
    /// pitch, yaw; no-op without an odometry topic).
    pub fn odometry(&mut self, stamp_ns: u64, pose: &Isometry3<f64>, variances: [f64; 6]) -> Result<(), BagError> {
        let header = self.header(stamp_ns, &self.topics.odometry_frame);
        let data = StampedPose { header, pose: *pose }.encode_odometry(&self.topics.lidar_frame, variances);
        self.write(2, stamp_ns, &data)
    }

    /// Write the summary and hand the output back.
    pub fn finish(mut self) -> Result<W, BagError> {
        self.writer.finish().map_err(BagError::write)?;
        Ok(self.writer.into_inner())
    }
}
