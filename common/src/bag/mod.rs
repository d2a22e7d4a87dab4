//! ROS 2 bags (MCAP files, the `mcap` crate): a LiDAR flight read as a sequence of scans
//! with its odometry ([`BagSequence`]), every topic counted ([`read::summarise`]), and a
//! flight written as a bag ([`write::FlightWriter`]). Point clouds are
//! `sensor_msgs/msg/PointCloud2` in CDR with any field layout ([`ros::PointCloud2`]).
//!
//! A bag is read front to back as a stream (never whole into memory); a damaged one (cut
//! short, a chunk whose CRC does not match, a record that does not parse) gives up the
//! scans before the damage, and the damage is reported once.

pub mod cdr;
pub mod foxglove;
pub mod read;
pub mod ros;
pub mod write;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use nalgebra::Isometry3;

use crate::cloud::{CloudFormat, LoadedCloud, PointCloud};
pub use cdr::CdrError;
pub use read::{BagMessage, BagReader, ChannelInfo, TopicSummary, summarise};
pub use ros::{ODOMETRY, POINT_CLOUD2, POSE_STAMPED, PointCloud2, StampedPose};
pub use write::{FlightTopics, FlightWriter};

/// What went wrong with a bag.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    /// The file could not be opened or read.
    #[error("{path}: {source}")]
    Io {
        /// The bag.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The MCAP structure is damaged (truncated, bad CRC, unparsable record).
    #[error("{path}: damaged MCAP: {message}")]
    Malformed {
        /// The bag.
        path: String,
        /// What `mcap` found.
        message: String,
    },
    /// A message could not be decoded.
    #[error("{path}: message {index} on {topic}: {source}")]
    Message {
        /// The bag.
        path: String,
        /// Its topic.
        topic: String,
        /// Its number on the topic (from 0).
        index: usize,
        /// The decoding error.
        source: CdrError,
    },
    /// The bag does not hold what was asked for (no such topic, several to choose from,
    /// an unknown message encoding).
    #[error("{path}: {message}")]
    Topic {
        /// The bag.
        path: String,
        /// What is missing or ambiguous.
        message: String,
    },
    /// Writing a bag failed.
    #[error("writing MCAP: {0}")]
    Write(String),
}

impl BagError {
    fn write(e: mcap::McapError) -> Self {
        BagError::Write(e.to_string())
    }
}

/// Open a bag file for streaming.
pub fn open(path: &Path) -> Result<BagReader<BufReader<File>>, BagError> {
    let name = path.display().to_string();
    let file = File::open(path).map_err(|source| BagError::Io { path: name.clone(), source })?;
    Ok(BagReader::new(BufReader::with_capacity(1 << 20, file), &name))
}

/// Which topics a [`BagSequence`] reads.
#[derive(Clone, Debug, Default)]
pub struct BagTopics {
    /// The point-cloud topic (none: the bag's only `PointCloud2` topic).
    pub points: Option<String>,
    /// The odometry topic, `nav_msgs/msg/Odometry` or `geometry_msgs/msg/PoseStamped` (none:
    /// the bag's only `Odometry` topic, if it has exactly one).
    pub odometry: Option<String>,
}

/// Poses further than this from every cloud stamp do not give that cloud a pose (s).
const POSE_GAP_S: f64 = 0.1;

/// The scans of one point-cloud topic of a bag, replayed in order, with their stamps and the
/// odometry at each.
#[derive(Debug)]
pub struct BagSequence {
    /// The bag.
    pub path: PathBuf,
    /// The point-cloud topic.
    pub topic: String,
    /// Each scan's header stamp in seconds (its log time where the stamp is zero).
    pub times: Vec<f64>,
    /// Each scan's message size (bytes).
    pub sizes: Vec<usize>,
    /// The odometry pose at each scan (interpolated between the two nearest messages), when
    /// the bag has an odometry topic that covers every scan.
    pub odometry: Option<Vec<Isometry3<f64>>>,
    /// The damage that ended the bag early, if any (the scans before it are all here).
    pub damage: Option<String>,
    cursor: Mutex<Option<(BagReader<BufReader<File>>, usize)>>,
}

/// A pose topic's messages, by stamp.
type PoseTrack = Vec<(f64, Isometry3<f64>)>;

/// One pass over a bag: every channel, each point-cloud topic's (stamp, size) and each pose
/// topic's poses, and the damage that stopped the pass.
struct Scanned {
    channels: BTreeMap<String, ChannelInfo>,
    clouds: BTreeMap<String, Vec<(f64, usize)>>,
    poses: BTreeMap<String, PoseTrack>,
    damage: Option<BagError>,
}

fn seconds(stamp_ns: i64, log_time: u64) -> f64 {
    if stamp_ns != 0 { stamp_ns as f64 * 1e-9 } else { log_time as f64 * 1e-9 }
}

fn scan_bag(path: &Path) -> Result<Scanned, BagError> {
    let name = path.display().to_string();
    let mut s = Scanned { channels: BTreeMap::new(), clouds: BTreeMap::new(), poses: BTreeMap::new(), damage: None };
    for m in open(path)? {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                s.damage = Some(e);
                break;
            }
        };
        let c = &m.channel;
        s.channels.entry(c.topic.clone()).or_insert_with(|| (**c).clone());
        if c.message_encoding != "cdr" {
            continue;
        }
        match c.schema.as_str() {
            // A cloud whose header does not parse keeps its place (its log time as stamp):
            // reading it later names the damage.
            POINT_CLOUD2 => s.clouds.entry(c.topic.clone()).or_default().push((
                ros::read_header(&m.data).map_or(m.log_time as f64 * 1e-9, |h| seconds(h.stamp_ns, m.log_time)),
                m.data.len(),
            )),
            ODOMETRY | POSE_STAMPED => match StampedPose::decode(&c.schema, &m.data) {
                Ok(p) => {
                    s.poses.entry(c.topic.clone()).or_default().push((seconds(p.header.stamp_ns, m.log_time), p.pose))
                }
                Err(e) => tracing::warn!(bag = %name, topic = %c.topic, error = %e, "pose message skipped"),
            },
            _ => {}
        }
    }
    Ok(s)
}

/// The pose at `t` from a track sorted by time: interpolated between its neighbours, or the
/// nearest end within [`POSE_GAP_S`].
fn pose_at(track: &[(f64, Isometry3<f64>)], t: f64) -> Option<Isometry3<f64>> {
    let k = track.partition_point(|(s, _)| *s < t);
    match (k.checked_sub(1).map(|i| &track[i]), track.get(k)) {
        (Some((t0, p0)), Some((t1, p1))) => {
            let a = if t1 > t0 { (t - t0) / (t1 - t0) } else { 0.0 };
            Some(p0.lerp_slerp(p1, a))
        }
        (Some((t0, p)), None) | (None, Some((t0, p))) => ((t - t0).abs() <= POSE_GAP_S).then_some(*p),
        (None, None) => None,
    }
}

impl BagSequence {
    /// Index the bag at `path` (one pass) and choose its topics.
    pub fn open(path: &Path, topics: &BagTopics) -> Result<Self, BagError> {
        let name = path.display().to_string();
        let mut s = scan_bag(path)?;
        let topic_error = |message: String| BagError::Topic { path: name.clone(), message };
        let of_type = |types: &[&str]| -> Vec<String> {
            s.channels.values().filter(|c| types.contains(&c.schema.as_str())).map(|c| c.topic.clone()).collect()
        };
        let cloud_topics: Vec<String> =
            of_type(&[POINT_CLOUD2]).into_iter().filter(|t| s.channels[t].message_encoding == "cdr").collect();
        let topic = match &topics.points {
            Some(t) => match s.channels.get(t) {
                Some(c) if c.schema == POINT_CLOUD2 && c.message_encoding == "cdr" => t.clone(),
                Some(c) => {
                    return Err(topic_error(format!(
                        "{t} holds {} in {} encoding, not {POINT_CLOUD2} in cdr",
                        c.schema, c.message_encoding
                    )));
                }
                None => return Err(topic_error(format!("no topic {t} (point-cloud topics: {cloud_topics:?})"))),
            },
            None => match cloud_topics.as_slice() {
                [one] => one.clone(),
                [] => {
                    let other: Vec<String> = s
                        .channels
                        .values()
                        .filter(|c| c.schema == POINT_CLOUD2)
                        .map(|c| format!("{} in {} encoding", c.topic, c.message_encoding))
                        .collect();
                    return Err(topic_error(match other.is_empty() {
                        true => format!("no {POINT_CLOUD2} topic (topics: {:?})", s.channels.keys()),
                        false => format!("no {POINT_CLOUD2} topic in cdr encoding, the only one read ({other:?})"),
                    }));
                }
                many => {
                    return Err(topic_error(format!(
                        "{} point-cloud topics, choose one with --topic: {many:?}",
                        many.len()
                    )));
                }
            },
        };
        let clouds = s.clouds.remove(&topic).unwrap_or_default();
        if clouds.is_empty() {
            return Err(topic_error(format!("{topic} has no messages")));
        }
        let odometry_topic = match &topics.odometry {
            Some(t) if of_type(&[ODOMETRY, POSE_STAMPED]).contains(t) => Some(t.clone()),
            Some(t) => return Err(topic_error(format!("no odometry or pose topic {t}"))),
            None => <[String; 1]>::try_from(of_type(&[ODOMETRY])).ok().map(|[t]| t),
        };
        let times: Vec<f64> = clouds.iter().map(|c| c.0).collect();
        let odometry = odometry_topic.and_then(|t| {
            let mut track = s.poses.remove(&t).unwrap_or_default();
            track.sort_by(|a, b| a.0.total_cmp(&b.0));
            let poses: Option<Vec<_>> = times.iter().map(|&ts| pose_at(&track, ts)).collect();
            if poses.is_none() {
                tracing::warn!(topic = %t, "the odometry does not cover every scan: replayed without odometry");
            }
            poses
        });
        let damage = s.damage.map(|e| e.to_string());
        if let Some(d) = &damage {
            tracing::warn!(scans = clouds.len(), damage = %d, "the bag ends early: its scans before the damage are replayed");
        }
        Ok(Self {
            path: path.to_path_buf(),
            topic,
            sizes: clouds.iter().map(|c| c.1).collect(),
            times,
            odometry,
            damage,
            cursor: Mutex::new(None),
        })
    }

    /// Number of scans.
    pub fn len(&self) -> usize {
        self.times.len()
    }

    /// True without scans (never, for an opened bag).
    pub fn is_empty(&self) -> bool {
        self.times.is_empty()
    }

    /// Scan `i`: read on from the last scan read, or from the start of the bag when `i`
    /// lies before it.
    pub fn read_scan(&self, i: usize) -> Result<LoadedCloud, BagError> {
        let name = self.path.display().to_string();
        if i >= self.len() {
            return Err(BagError::Topic {
                path: name,
                message: format!("no scan {i}: {} has {}", self.topic, self.len()),
            });
        }
        let mut cursor = self.cursor.lock().unwrap_or_else(|p| p.into_inner());
        if cursor.as_ref().is_none_or(|(_, next)| *next > i) {
            *cursor = Some((open(&self.path)?, 0));
        }
        let (reader, next) = cursor.as_mut().expect("opened");
        loop {
            let m = match reader.next_message() {
                Some(Ok(m)) => m,
                // The reader stopped there: the next read starts the bag again.
                Some(Err(e)) => {
                    *cursor = None;
                    return Err(e);
                }
                None => {
                    *cursor = None;
                    return Err(BagError::Malformed {
                        path: name,
                        message: format!("scan {i} of {} vanished", self.topic),
                    });
                }
            };
            if m.channel.topic != self.topic {
                continue;
            }
            *next += 1;
            if *next - 1 == i {
                let c = PointCloud2::decode(&m.data).map_err(|source| BagError::Message {
                    path: name,
                    topic: self.topic.clone(),
                    index: i,
                    source,
                })?;
                return Ok(LoadedCloud {
                    cloud: PointCloud::from_points(c.points),
                    format: CloudFormat::Ros2PointCloud2,
                    dropped_non_finite: c.dropped_non_finite,
                });
            }
        }
    }
}

#[cfg(test)]
mod tests;
