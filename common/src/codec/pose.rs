//! The pose update: after each optimisation of the swarm map, the broker tells every agent
//! with keyframes in it the corrected pose of its latest keyframe, and its frame in the
//! common frame of its group (the odometry frame of the group's lowest agent).
//!
//! Wire layout as the keyframe's ([`super::keyframe`]): `b"FNPU"`, the wire version, the
//! postcard body, CRC-32. Decoding is strict: size, magic, version and checksum first, then
//! both transforms must be finite with orthonormal rotations.

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use super::keyframe::{CodecError, frame, unframe};
use super::reply::{KeyframeId, MAX_REPLY_BYTES};
use crate::cloud::poses::{isometry_from_row_major, row_major};

pub(crate) const MAGIC: &[u8; 4] = b"FNPU";

/// The corrected pose of an agent's latest keyframe and the agent's frame.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseUpdate {
    /// The agent's latest keyframe in the map.
    pub keyframe: KeyframeId,
    /// Its corrected pose (LiDAR to the common frame).
    pub pose: Isometry3<f64>,
    /// The agent whose odometry frame is the common frame (the agent itself when it has no
    /// loop to another yet).
    pub reference: u32,
    /// `T_reference_agent`: maps the agent's odometry frame into the common frame.
    pub frame: Isometry3<f64>,
    /// Number of the map optimisation this comes from (grows; a later one supersedes).
    pub optimisation: u64,
}

#[derive(Serialize, Deserialize)]
struct Body {
    keyframe: KeyframeId,
    pose: [f64; 12],
    reference: u32,
    frame: [f64; 12],
    optimisation: u64,
}

impl PoseUpdate {
    /// Encode to wire bytes.
    pub fn encode(&self) -> Vec<u8> {
        let body = Body {
            keyframe: self.keyframe,
            pose: row_major(&self.pose),
            reference: self.reference,
            frame: row_major(&self.frame),
            optimisation: self.optimisation,
        };
        frame(MAGIC, &body)
    }

    /// Decode wire bytes strictly.
    pub fn decode(bytes: &[u8]) -> Result<Self, CodecError> {
        let body: Body = unframe(MAGIC, bytes, MAX_REPLY_BYTES)?;
        let iso = |m: &[f64; 12], what: &str| {
            isometry_from_row_major(m).map_err(|e| CodecError::Malformed(format!("pose update {what}: {e}")))
        };
        Ok(Self {
            keyframe: body.keyframe,
            pose: iso(&body.pose, "pose")?,
            reference: body.reference,
            frame: iso(&body.frame, "frame")?,
            optimisation: body.optimisation,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn sample() -> PoseUpdate {
        PoseUpdate {
            keyframe: KeyframeId { agent: 3, seq: 77 },
            pose: Isometry3::from_parts(
                Translation3::new(10.5, -3.0, 6.0),
                UnitQuaternion::from_euler_angles(0.0, 0.1, 1.0),
            ),
            reference: 0,
            frame: Isometry3::from_parts(
                Translation3::new(-40.0, 2.0, 0.0),
                UnitQuaternion::from_euler_angles(0.0, 0.0, -0.5),
            ),
            optimisation: 12,
        }
    }

    /// An update survives the wire (to 1e-12) and is small.
    #[test]
    fn round_trip() {
        let u = sample();
        let bytes = u.encode();
        assert!(bytes.len() <= 256, "{} bytes", bytes.len());
        let back = PoseUpdate::decode(&bytes).unwrap();
        assert_eq!((back.keyframe, back.reference, back.optimisation), (u.keyframe, u.reference, u.optimisation));
        for (a, b) in [(back.pose, u.pose), (back.frame, u.frame)] {
            assert!((a.to_homogeneous() - b.to_homogeneous()).abs().max() < 1e-12);
        }
    }

    /// A frame that is not a rigid motion is refused with what was wrong.
    #[test]
    fn a_non_rigid_frame_is_refused() {
        let body = Body {
            keyframe: KeyframeId { agent: 1, seq: 2 },
            pose: row_major(&Isometry3::identity()),
            reference: 0,
            frame: [2.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            optimisation: 1,
        };
        let e = PoseUpdate::decode(&frame(MAGIC, &body)).unwrap_err();
        assert!(matches!(&e, CodecError::Malformed(m) if m.contains("frame")), "{e}");
    }
}
