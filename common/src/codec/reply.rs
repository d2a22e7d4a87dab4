//! The loop reply: what the broker sends both agents of a loop.
//!
//! Wire layout as the keyframe's ([`super::keyframe`]): `b"FNLR"`, the wire version, the
//! postcard body, CRC-32. Decoding is strict: size, magic, version and checksum first, then
//! every number must be finite and the rotation orthonormal.

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use super::keyframe::{CodecError, frame, unframe};
use crate::cloud::poses::{isometry_from_row_major, row_major};

pub(crate) const MAGIC: &[u8; 4] = b"FNLR";
/// Largest loop reply accepted (bytes).
pub const MAX_REPLY_BYTES: usize = 512;

/// A keyframe of one agent.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct KeyframeId {
    /// Agent.
    pub agent: u32,
    /// Keyframe sequence number of that agent.
    pub seq: u64,
}

/// A loop found by the broker between a query keyframe and a stored one.
#[derive(Clone, Debug, PartialEq)]
pub struct LoopReply {
    /// The keyframe that was queried.
    pub query: KeyframeId,
    /// The stored keyframe it matches.
    pub matched: KeyframeId,
    /// `T_query_matched`: maps points of the matched scan into the query scan's frame.
    pub transform: Isometry3<f64>,
    /// Learned loop distance (smaller: more alike).
    pub distance: f32,
    /// RANSAC inliers of the registration.
    pub inliers: u32,
}

#[derive(Serialize, Deserialize)]
struct Body {
    query: KeyframeId,
    matched: KeyframeId,
    transform: [f64; 12],
    distance: f32,
    inliers: u32,
}

impl LoopReply {
    /// Encode to wire bytes.
    pub fn encode(&self) -> Vec<u8> {
        let body = Body {
            query: self.query,
            matched: self.matched,
            transform: row_major(&self.transform),
            distance: self.distance,
            inliers: self.inliers,
        };
        frame(MAGIC, &body)
    }

    /// Decode wire bytes strictly.
    pub fn decode(bytes: &[u8]) -> Result<Self, CodecError> {
        let body: Body = unframe(MAGIC, bytes, MAX_REPLY_BYTES)?;
        if !body.distance.is_finite() {
            return Err(CodecError::NonFinite("distance"));
        }
        let transform = isometry_from_row_major(&body.transform)
            .map_err(|e| CodecError::Malformed(format!("loop transform: {e}")))?;
        Ok(Self { query: body.query, matched: body.matched, transform, distance: body.distance, inliers: body.inliers })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};
    use proptest::prelude::*;

    fn sample() -> LoopReply {
        LoopReply {
            query: KeyframeId { agent: 2, seq: 901 },
            matched: KeyframeId { agent: 0, seq: 17 },
            transform: Isometry3::from_parts(
                Translation3::new(1.5, -0.25, 0.125),
                UnitQuaternion::from_euler_angles(0.01, -0.02, 2.5),
            ),
            distance: 0.75,
            inliers: 42,
        }
    }

    /// A reply survives the wire (transform to 1e-12) and is small.
    #[test]
    fn round_trip() {
        let r = sample();
        let bytes = r.encode();
        assert!(bytes.len() < 160, "{} bytes", bytes.len());
        let back = LoopReply::decode(&bytes).unwrap();
        assert_eq!((back.query, back.matched, back.inliers, back.distance), (r.query, r.matched, 42, 0.75));
        assert!((back.transform.to_homogeneous() - r.transform.to_homogeneous()).abs().max() < 1e-12);
    }

    /// A keyframe is not a reply, a damaged reply fails its checksum, a reply with a
    /// non-rotation or a NaN is refused with the reason.
    #[test]
    fn bad_replies_are_rejected() {
        let latent = crate::codec::QuantisedLatent::quantise(&[0.0; 4], [1, 2, 2]);
        let ground = crate::geom::GroundFrame { height: 1.0, ..Default::default() };
        let kf = crate::codec::Keyframe { ground, ..crate::codec::Keyframe::of_latent(latent) };
        assert_eq!(LoopReply::decode(&kf.encode()), Err(CodecError::BadMagic));
        let mut bytes = sample().encode();
        bytes[10] ^= 1;
        assert!(matches!(LoopReply::decode(&bytes), Err(CodecError::Checksum { .. })));
        let mut scaled = Body {
            query: sample().query,
            matched: sample().matched,
            transform: [2.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            distance: 1.0,
            inliers: 3,
        };
        let err = LoopReply::decode(&frame(MAGIC, &scaled)).unwrap_err();
        assert!(err.to_string().contains("orthonormal"), "{err}");
        scaled.transform = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        scaled.distance = f32::NAN;
        assert_eq!(LoopReply::decode(&frame(MAGIC, &scaled)), Err(CodecError::NonFinite("distance")));
    }

    proptest! {
        /// The decoder never panics on arbitrary bytes inside a valid frame.
        #[test]
        fn decoder_never_panics(body in proptest::collection::vec(any::<u8>(), 0..300)) {
            let _ = LoopReply::decode(&body);
            let mut framed = MAGIC.to_vec();
            framed.push(super::super::WIRE_VERSION);
            framed.extend(&body);
            let crc = crc32fast::hash(&framed);
            framed.extend(crc.to_le_bytes());
            let _ = LoopReply::decode(&framed);
        }
    }
}
