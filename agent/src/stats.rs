//! What an agent reports at exit.

use std::collections::BTreeMap;

use findernet::codec::PoseUpdate;
use findernet::codec::reply::LoopReply;
use serde::{Deserialize, Serialize};

/// One loop reply as the agent received it.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct ReplyRecord {
    /// Querying agent and keyframe.
    pub query: (u32, u64),
    /// Matched agent and keyframe.
    pub matched: (u32, u64),
    /// `T_query_matched`, row-major 4 x 4.
    pub transform: Vec<f64>,
    /// Learned distance.
    pub distance: f32,
    /// Registration inliers.
    pub inliers: u32,
    /// Scan read to reply received (ms), when this agent made the query.
    pub latency_ms: Option<f64>,
}

impl ReplyRecord {
    /// The record of a reply.
    pub fn of(r: &LoopReply, latency_ms: Option<f64>) -> Self {
        let m = r.transform.to_homogeneous();
        Self {
            query: (r.query.agent, r.query.seq),
            matched: (r.matched.agent, r.matched.seq),
            transform: (0..16).map(|k| m[(k / 4, k % 4)]).collect(),
            distance: r.distance,
            inliers: r.inliers,
            latency_ms,
        }
    }
}

/// The latest pose update the agent received from the swarm map.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct PoseRecord {
    /// This agent's keyframe the pose is of.
    pub seq: u64,
    /// Its corrected pose in the common frame, row-major 4 x 4.
    pub pose: Vec<f64>,
    /// The agent whose odometry frame is the common frame.
    pub reference: u32,
    /// `T_reference_agent`, row-major 4 x 4.
    pub frame: Vec<f64>,
    /// The map optimisation it comes from.
    pub optimisation: u64,
}

fn row_major(p: &nalgebra::Isometry3<f64>) -> Vec<f64> {
    let m = p.to_homogeneous();
    (0..16).map(|k| m[(k / 4, k % 4)]).collect()
}

impl PoseRecord {
    /// The record of an update.
    pub fn of(u: &PoseUpdate) -> Self {
        Self {
            seq: u.keyframe.seq,
            pose: row_major(&u.pose),
            reference: u.reference,
            frame: row_major(&u.frame),
            optimisation: u.optimisation,
        }
    }
}

/// An agent's counters.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct AgentStats {
    /// Agent number.
    pub agent: u32,
    /// Keyframes made by this incarnation (again for those an earlier one left unacknowledged).
    pub made: u64,
    /// Keyframes delivered to the broker (each counted once, however often resent).
    pub published: u64,
    /// Deliveries of keyframes that were already delivered once (no acknowledgement came in
    /// time, or a restarted agent resending).
    pub resent: u64,
    /// Acknowledgements received, by status (stored, duplicate, refused).
    pub acknowledged: BTreeMap<String, u64>,
    /// Keyframes made and still unacknowledged at exit (sent or not).
    pub unacknowledged: u64,
    /// Of those, keyframes the link never took.
    pub never_sent: u64,
    /// Messages sent as given by `--inject` (not counted as published).
    pub injected: u64,
    /// Sequence numbers without a keyframe, by reason (`backlog`, or why the scan gave none).
    pub skipped: BTreeMap<String, u64>,
    /// Wire bytes of the delivered keyframes (first deliveries).
    pub bytes_total: u64,
    /// File bytes of the raw scans of the keyframes.
    pub raw_bytes_total: u64,
    /// Scan (frame) index of each keyframe sequence number (also of scans that gave none).
    pub keyframe_frames: Vec<usize>,
    /// Loop replies received.
    pub replies: Vec<ReplyRecord>,
    /// Replies that did not decode (or, with a key, were not signed by the broker).
    pub bad_replies: u64,
    /// Loop replies received again (a replay, or a resend): counted, not recorded twice.
    #[serde(default)]
    pub duplicate_replies: u64,
    /// Pose updates received from the swarm map.
    #[serde(default)]
    pub pose_updates: u64,
    /// The latest of them (the highest optimisation number).
    #[serde(default)]
    pub latest_pose: Option<PoseRecord>,
    /// The link used (`iceoryx2` or `zenoh`).
    pub link: String,
    /// What the link carried: payload bytes, every resend and reply included.
    pub traffic: findernet_link::Traffic,
    /// Scan read to acknowledgement (ms) of each keyframe this incarnation made.
    pub ack_latency_ms: Vec<f64>,
    /// CPU time and peak memory.
    pub usage: Option<findernet_link::procstats::ProcessUsage>,
}
