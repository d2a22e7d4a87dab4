//! The acknowledgement: the broker's word to an agent that one of its keyframes is handled
//! (stored durably and searched, already stored, or refused), so the agent stops resending
//! it. An agent resends every keyframe it has no acknowledgement for; that is how nothing
//! is lost when a broker dies between receiving a keyframe and committing it.
//!
//! Wire layout as the keyframe's ([`super::keyframe`]): `b"FNAK"`, the wire version, the
//! postcard body, CRC-32. [`BrokerMessage::decode`] tells an acknowledgement from a loop
//! reply by the magic: both travel on the broker-to-agent channel.

use serde::{Deserialize, Serialize};

use super::keyframe::{CodecError, frame, unframe};
use super::pose::{MAGIC as POSE_MAGIC, PoseUpdate};
use super::reply::{KeyframeId, LoopReply, MAGIC as REPLY_MAGIC, MAX_REPLY_BYTES};

const MAGIC: &[u8; 4] = b"FNAK";

/// What became of an acknowledged keyframe.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum AckStatus {
    /// Stored durably by this message (and searched for loops).
    Stored,
    /// Already stored (a resend): nothing changed.
    Duplicate,
    /// Refused: it decoded but cannot be used (for example a latent of another model's
    /// shape). Resending will not help.
    Refused,
}

impl AckStatus {
    /// Short name (journals and logs).
    pub fn name(self) -> &'static str {
        match self {
            Self::Stored => "stored",
            Self::Duplicate => "duplicate",
            Self::Refused => "refused",
        }
    }
}

/// An acknowledgement of one keyframe.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Ack {
    /// The keyframe.
    pub keyframe: KeyframeId,
    /// What became of it.
    pub status: AckStatus,
}

impl Ack {
    /// Encode to wire bytes.
    pub fn encode(&self) -> Vec<u8> {
        frame(MAGIC, self)
    }

    /// Decode wire bytes strictly.
    pub fn decode(bytes: &[u8]) -> Result<Self, CodecError> {
        unframe(MAGIC, bytes, MAX_REPLY_BYTES)
    }
}

/// A message from the broker to an agent.
#[derive(Clone, Debug, PartialEq)]
pub enum BrokerMessage {
    /// A keyframe is handled.
    Ack(Ack),
    /// A loop was found.
    Loop(LoopReply),
    /// The swarm map was optimised.
    Pose(PoseUpdate),
}

impl BrokerMessage {
    /// Decode any of the messages, chosen by its magic; unknown magic is [`CodecError::BadMagic`].
    pub fn decode(bytes: &[u8]) -> Result<Self, CodecError> {
        match bytes.get(..4) {
            Some(m) if m == MAGIC => Ack::decode(bytes).map(Self::Ack),
            Some(m) if m == REPLY_MAGIC => LoopReply::decode(bytes).map(Self::Loop),
            Some(m) if m == POSE_MAGIC => PoseUpdate::decode(bytes).map(Self::Pose),
            Some(_) => Err(CodecError::BadMagic),
            None => Err(CodecError::TooShort(bytes.len())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn ack(status: AckStatus) -> Ack {
        Ack { keyframe: KeyframeId { agent: 3, seq: 1 << 40 }, status }
    }

    /// Each status survives the wire, and the message is tiny.
    #[test]
    fn round_trip() {
        for status in [AckStatus::Stored, AckStatus::Duplicate, AckStatus::Refused] {
            let bytes = ack(status).encode();
            assert!(bytes.len() <= 24, "{} bytes", bytes.len());
            assert_eq!(Ack::decode(&bytes), Ok(ack(status)));
            assert_eq!(BrokerMessage::decode(&bytes), Ok(BrokerMessage::Ack(ack(status))));
        }
    }

    /// The broker's two messages are told apart; damage, an unknown magic, a wrong version
    /// and a truncated message are refused with the reason.
    #[test]
    fn broker_messages_are_told_apart_and_checked() {
        let reply = LoopReply {
            query: KeyframeId { agent: 1, seq: 2 },
            matched: KeyframeId { agent: 0, seq: 9 },
            transform: nalgebra::Isometry3::identity(),
            distance: 0.5,
            inliers: 12,
        };
        assert!(matches!(BrokerMessage::decode(&reply.encode()), Ok(BrokerMessage::Loop(r)) if r == reply));
        let bytes = ack(AckStatus::Stored).encode();
        let mut damaged = bytes.clone();
        damaged[6] ^= 0x10;
        assert!(matches!(BrokerMessage::decode(&damaged), Err(CodecError::Checksum { .. })));
        let mut other = bytes.clone();
        other[..4].copy_from_slice(b"XXXX");
        assert_eq!(BrokerMessage::decode(&other), Err(CodecError::BadMagic));
        let mut version = bytes.clone();
        version[4] = 99;
        assert!(matches!(BrokerMessage::decode(&version), Err(CodecError::Version { found: 99, .. })));
        assert_eq!(BrokerMessage::decode(&bytes[..3]), Err(CodecError::TooShort(3)));
        assert!(matches!(BrokerMessage::decode(&bytes[..bytes.len() - 1]), Err(CodecError::Checksum { .. })));
    }

    proptest! {
        /// The decoder never panics on arbitrary bytes, framed or not.
        #[test]
        fn decoder_never_panics(body in proptest::collection::vec(any::<u8>(), 0..64)) {
            let _ = BrokerMessage::decode(&body);
            let mut framed = MAGIC.to_vec();
            framed.push(super::super::WIRE_VERSION);
            framed.extend(&body);
            let crc = crc32fast::hash(&framed);
            framed.extend(crc.to_le_bytes());
            let _ = BrokerMessage::decode(&framed);
        }
    }
}
