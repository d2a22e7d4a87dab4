//! The keyframe message: what an agent sends for one scan.
//!
//! Wire layout: `b"FNKF"`, one version byte ([`WIRE_VERSION`]), the postcard encoding of
//! [`Keyframe`]'s fields with the compressed codes, then the CRC-32 (little-endian) of
//! everything before it. The codes go through whichever is smallest of the context-model
//! coder ([`super::context`], version 4 on) and zstd with or without the row-delta filter.
//! This build reads versions [`OLDEST_WIRE_VERSION`] to [`WIRE_VERSION`]: version 3 is
//! version 4 without the context coder, so a place database written before still loads.
//! Every message (keyframe, reply, acknowledgement, pose update) is written at
//! [`WIRE_VERSION`], so an older build refuses a newer one's by name: a swarm upgrades its
//! agents and brokers together.
//!
//! Decoding is strict: size limits first, then magic, version and checksum, then the body,
//! then the shape and the decompressed size; every failure is a [`CodecError`] variant
//! naming what was wrong.

use serde::{Deserialize, Serialize};

use super::context;
use super::quantise::QuantisedLatent;
use crate::geom::GroundFrame;

/// Version of the wire format written by this build.
pub const WIRE_VERSION: u8 = 4;
/// Oldest version this build reads (its messages are this version's without the
/// context-coded payload).
pub const OLDEST_WIRE_VERSION: u8 = 3;
/// First version with the context-coded payload.
const CONTEXT_CODER_VERSION: u8 = 4;
/// Largest message accepted (bytes).
pub const MAX_MESSAGE_BYTES: usize = 64 * 1024;
/// Largest latent accepted (values).
pub const MAX_LATENT_VALUES: usize = 64 * 1024;
const MAGIC: &[u8; 4] = b"FNKF";
/// The zstd level of the payloads the context coder is chosen against (and of version 3).
pub const ZSTD_LEVEL: i32 = 19;

/// One keyframe: who sent it, where the scan's canonical frame is, and its latent.
#[derive(Clone, Debug, PartialEq)]
pub struct Keyframe {
    /// Sending agent.
    pub agent: u32,
    /// Keyframe sequence number of that agent.
    pub seq: u64,
    /// Scan time (nanoseconds, sender's clock).
    pub stamp_ns: u64,
    /// The agent's odometry at this scan, when it has one.
    pub odometry: Option<Odometry>,
    /// The scan's ground frame (roll, pitch, sensor height), carried as f32.
    pub ground: GroundFrame,
    /// The quantised latent.
    pub latent: QuantisedLatent,
}

/// A keyframe's odometry: the agent's own estimate of its pose, in its odometry frame, and
/// how uncertain the step from its previous keyframe is.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Odometry {
    /// Pose: translation (m) then unit quaternion (x, y, z, w).
    pub pose: [f32; 7],
    /// Standard deviations of the step from the agent's previous keyframe: rotation (rad,
    /// about x, y, z), then translation (m, along x, y, z). A diagonal covariance.
    pub step_sigma: [f32; 6],
}

impl Odometry {
    /// The odometry of a pose and the deviations of its step (rotation, then translation).
    pub fn new(pose: &nalgebra::Isometry3<f64>, step_sigma: [f64; 6]) -> Self {
        let (t, q) = (pose.translation.vector, pose.rotation.coords);
        Self {
            pose: [t[0], t[1], t[2], q[0], q[1], q[2], q[3]].map(|v| v as f32),
            step_sigma: step_sigma.map(|v| v as f32),
        }
    }

    /// The pose as an isometry.
    pub fn isometry(&self) -> nalgebra::Isometry3<f64> {
        let p = self.pose.map(f64::from);
        nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(p[0], p[1], p[2]),
            nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(p[6], p[3], p[4], p[5])),
        )
    }

    /// Whether every value is finite, the quaternion is not zero and every deviation is
    /// positive.
    pub fn is_valid(&self) -> bool {
        let q = &self.pose[3..];
        self.pose.iter().chain(&self.step_sigma).all(|v| v.is_finite())
            && q.iter().map(|v| v * v).sum::<f32>() > 1e-6
            && self.step_sigma.iter().all(|s| *s > 0.0)
    }
}

/// How the codes were filtered before compression.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
enum Filter {
    None,
    RowDelta,
    /// The context-model coder of [`super::context`] (wire version 4 on), not zstd.
    Context,
}

impl Filter {
    fn name(self) -> &'static str {
        match self {
            Filter::None => "zstd",
            Filter::RowDelta => "zstd_row_delta",
            Filter::Context => "context",
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
struct Body {
    agent: u32,
    seq: u64,
    stamp_ns: u64,
    odometry: Option<Odometry>,
    roll: f32,
    pitch: f32,
    ground_height: f32,
    shape: [u16; 3],
    ranges: Vec<(f32, f32)>,
    bits: u8,
    filter: Filter,
    payload: Vec<u8>,
}

/// Why a message was rejected.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CodecError {
    /// Longer than [`MAX_MESSAGE_BYTES`].
    #[error("message of {len} bytes is larger than the {max}-byte limit")]
    TooLarge {
        /// Bytes received.
        len: usize,
        /// Limit.
        max: usize,
    },
    /// Shorter than a header and checksum.
    #[error("message of {0} bytes is too short for a keyframe")]
    TooShort(usize),
    /// Does not start with the magic of the expected message.
    #[error("not a findernet message of this kind (bad magic)")]
    BadMagic,
    /// Written by an incompatible version.
    #[error("wire version {found}, this build reads versions {oldest} to {supported}")]
    Version {
        /// Version in the message.
        found: u8,
        /// Oldest version read.
        oldest: u8,
        /// Newest version read (the one written).
        supported: u8,
    },
    /// The CRC does not match: the message was damaged.
    #[error("checksum mismatch: message says {expected:08x}, content gives {actual:08x}")]
    Checksum {
        /// CRC in the message.
        expected: u32,
        /// CRC of the content.
        actual: u32,
    },
    /// The body does not parse.
    #[error("malformed keyframe body: {0}")]
    Malformed(String),
    /// The latent shape or its ranges are impossible.
    #[error("bad latent shape {shape:?} with {ranges} channel ranges")]
    Shape {
        /// Shape in the message.
        shape: [u16; 3],
        /// Channel ranges in the message.
        ranges: usize,
    },
    /// The code width is impossible, or a code exceeds it.
    #[error("bad quantisation: {0}")]
    Quantisation(String),
    /// The payload does not decompress to exactly the latent size.
    #[error("payload does not decompress to {expected} codes: {message}")]
    Payload {
        /// Codes expected from the shape.
        expected: usize,
        /// What happened.
        message: String,
    },
    /// A number in the header is NaN or infinite.
    #[error("non-finite value in the keyframe header ({0})")]
    NonFinite(&'static str),
    /// The odometry has a value that is not finite, a zero quaternion or a deviation that
    /// is not positive.
    #[error("bad odometry: a value not finite, a zero quaternion or a deviation not positive")]
    Odometry,
}

/// Bytes of a framed message around a body of `body_len` bytes: magic, version, CRC.
const FRAMING_BYTES: usize = 4 + 1 + 4;

/// Length of the postcard encoding of `body`.
fn body_len(body: &impl Serialize) -> usize {
    postcard::serialize_with_flavor(body, postcard::ser_flavors::Size::default()).expect("postcard sizes in memory")
}

/// Write `magic`, [`WIRE_VERSION`], the postcard encoding of `body` and the CRC-32 of all
/// before it into `out`, which must be exactly `body_len + FRAMING_BYTES` long.
fn write_frame(magic: &[u8; 4], body: &impl Serialize, out: &mut [u8]) {
    let (content, crc) = out.split_at_mut(out.len() - 4);
    content[..4].copy_from_slice(magic);
    content[4] = WIRE_VERSION;
    let used = postcard::to_slice(body, &mut content[5..]).expect("the buffer has the body's size").len();
    assert_eq!(used + 5, content.len(), "frame buffer of the body's size");
    crc.copy_from_slice(&crc32fast::hash(content).to_le_bytes());
}

/// `magic`, [`WIRE_VERSION`], the postcard encoding of `body`, CRC-32 of all before it.
pub(crate) fn frame(magic: &[u8; 4], body: &impl Serialize) -> Vec<u8> {
    let mut out = vec![0; body_len(body) + FRAMING_BYTES];
    write_frame(magic, body, &mut out);
    out
}

/// A keyframe compressed for the wire, with its exact size known before it is written, so a
/// transport can loan a buffer of that size (a shared-memory sample) and have the message
/// written straight into it.
#[derive(Debug)]
pub struct EncodedKeyframe {
    body: Body,
    body_len: usize,
}

impl EncodedKeyframe {
    /// Size on the wire (bytes, headers and checksum included).
    pub fn len(&self) -> usize {
        self.body_len + FRAMING_BYTES
    }

    /// The coder of the payload: `context`, `zstd_row_delta` or `zstd`.
    pub fn coder(&self) -> &'static str {
        self.body.filter.name()
    }

    /// Whether the message is empty (never: it has at least its framing).
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Write the message into `out`, which must be exactly [`EncodedKeyframe::len`] long.
    pub fn write_to(&self, out: &mut [u8]) {
        assert_eq!(out.len(), self.len(), "buffer of the keyframe's wire size");
        write_frame(MAGIC, &self.body, out);
    }

    /// The message as a new vector.
    pub fn to_vec(&self) -> Vec<u8> {
        let mut out = vec![0; self.len()];
        self.write_to(&mut out);
        out
    }
}

/// The body of a framed message, after the size, magic, version and checksum checks.
pub(crate) fn unframe<T: serde::de::DeserializeOwned>(
    magic: &[u8; 4],
    bytes: &[u8],
    max: usize,
) -> Result<T, CodecError> {
    unframe_versioned(magic, bytes, max).map(|(_, body)| body)
}

/// [`unframe`], with the message's wire version.
fn unframe_versioned<T: serde::de::DeserializeOwned>(
    magic: &[u8; 4],
    bytes: &[u8],
    max: usize,
) -> Result<(u8, T), CodecError> {
    if bytes.len() > max {
        return Err(CodecError::TooLarge { len: bytes.len(), max });
    }
    if bytes.len() < magic.len() + 1 + 4 {
        return Err(CodecError::TooShort(bytes.len()));
    }
    if &bytes[..4] != magic {
        return Err(CodecError::BadMagic);
    }
    let version = bytes[4];
    if !(OLDEST_WIRE_VERSION..=WIRE_VERSION).contains(&version) {
        return Err(CodecError::Version { found: version, oldest: OLDEST_WIRE_VERSION, supported: WIRE_VERSION });
    }
    let (content, tail) = bytes.split_at(bytes.len() - 4);
    let expected = u32::from_le_bytes(tail.try_into().expect("4 bytes"));
    let actual = crc32fast::hash(content);
    if expected != actual {
        return Err(CodecError::Checksum { expected, actual });
    }
    let (body, rest): (T, &[u8]) =
        postcard::take_from_bytes(&content[5..]).map_err(|e| CodecError::Malformed(e.to_string()))?;
    if !rest.is_empty() {
        return Err(CodecError::Malformed(format!("{} trailing bytes", rest.len())));
    }
    Ok((version, body))
}

/// The agent a keyframe message names, read from its header alone (nothing verified:
/// for routing replies, never for trust).
pub fn peek_agent(bytes: &[u8]) -> Option<u32> {
    if !bytes.starts_with(MAGIC) || bytes.len() <= 5 {
        return None;
    }
    postcard::take_from_bytes::<u32>(&bytes[5..]).ok().map(|(agent, _)| agent)
}

impl Keyframe {
    /// A keyframe of `latent` for agent 0, number 0, level (roll and pitch 0), ground height
    /// 0, no time stamp and no odometry: set the fields that matter after.
    pub fn of_latent(latent: QuantisedLatent) -> Self {
        Self { agent: 0, seq: 0, stamp_ns: 0, odometry: None, ground: GroundFrame::default(), latent }
    }

    /// Encode to wire bytes (the smallest payload of the context coder and zstd with and
    /// without the row-delta filter).
    pub fn encode(&self) -> Vec<u8> {
        self.encoded().to_vec()
    }

    /// The latent's payload by each coder (the context coder's is `None` when the codes do
    /// not fit their bit width).
    fn payloads(&self) -> [(Filter, Option<Vec<u8>>); 3] {
        let width = self.latent.shape[2] as usize;
        let plain = zstd::bulk::compress(&self.latent.codes, ZSTD_LEVEL).expect("zstd compresses in memory");
        let delta = zstd::bulk::compress(&QuantisedLatent::row_delta(&self.latent.codes, width), ZSTD_LEVEL)
            .expect("zstd compresses in memory");
        let modelled = context::compress(&self.latent.codes, self.latent.shape, self.latent.bits);
        // In this order, so that of equal sizes the context coder wins, then plain zstd.
        [(Filter::Context, modelled), (Filter::None, Some(plain)), (Filter::RowDelta, Some(delta))]
    }

    /// The payload's size (bytes) by each coder, for reports: `context`, `zstd` and
    /// `zstd_row_delta` (the message carries the smallest).
    pub fn payload_sizes(&self) -> Vec<(&'static str, Option<usize>)> {
        self.payloads().into_iter().map(|(f, p)| (f.name(), p.map(|p| p.len()))).collect()
    }

    /// Compress for the wire without writing the message yet (see [`EncodedKeyframe`]).
    pub fn encoded(&self) -> EncodedKeyframe {
        let (filter, payload) = self
            .payloads()
            .into_iter()
            .filter_map(|(f, p)| Some((f, p?)))
            .min_by_key(|(_, p)| p.len())
            .expect("the zstd payloads are always there");
        let body = Body {
            agent: self.agent,
            seq: self.seq,
            stamp_ns: self.stamp_ns,
            odometry: self.odometry,
            roll: self.ground.roll as f32,
            pitch: self.ground.pitch as f32,
            ground_height: self.ground.height as f32,
            shape: self.latent.shape,
            ranges: self.latent.ranges.clone(),
            bits: self.latent.bits,
            filter,
            payload,
        };
        EncodedKeyframe { body_len: body_len(&body), body }
    }

    /// Decode wire bytes strictly (see the module documentation).
    pub fn decode(bytes: &[u8]) -> Result<Self, CodecError> {
        let (version, body): (u8, Body) = unframe_versioned(MAGIC, bytes, MAX_MESSAGE_BYTES)?;
        if version < CONTEXT_CODER_VERSION && body.filter == Filter::Context {
            return Err(CodecError::Malformed(format!("a context-coded payload in a version {version} keyframe")));
        }
        for (v, name) in [(body.roll, "roll"), (body.pitch, "pitch"), (body.ground_height, "ground height")] {
            if !v.is_finite() {
                return Err(CodecError::NonFinite(name));
            }
        }
        if body.odometry.is_some_and(|o| !o.is_valid()) {
            return Err(CodecError::Odometry);
        }
        let [c, h, w] = body.shape.map(usize::from);
        let values = c * h * w;
        if values == 0
            || values > MAX_LATENT_VALUES
            || body.ranges.len() != c
            || body.ranges.iter().any(|(lo, hi)| !lo.is_finite() || !hi.is_finite() || hi < lo)
        {
            return Err(CodecError::Shape { shape: body.shape, ranges: body.ranges.len() });
        }
        if !(1..=8).contains(&body.bits) {
            return Err(CodecError::Quantisation(format!("{} bits per code (1 to 8 allowed)", body.bits)));
        }
        let payload_error = |message: String| CodecError::Payload { expected: values, message };
        let raw = match body.filter {
            Filter::Context => {
                context::decompress(&body.payload, body.shape, body.bits).map_err(|e| payload_error(e.to_string()))?
            }
            Filter::None | Filter::RowDelta => {
                zstd::bulk::decompress(&body.payload, values).map_err(|e| payload_error(e.to_string()))?
            }
        };
        if raw.len() != values {
            return Err(payload_error(format!("got {} codes", raw.len())));
        }
        let codes = match body.filter {
            Filter::None | Filter::Context => raw,
            Filter::RowDelta => QuantisedLatent::row_undelta(&raw, w),
        };
        if let Some(c) = codes.iter().find(|&&c| c > QuantisedLatent::max_code(body.bits)) {
            return Err(CodecError::Quantisation(format!("code {c} does not fit in {} bits", body.bits)));
        }
        Ok(Self {
            agent: body.agent,
            seq: body.seq,
            stamp_ns: body.stamp_ns,
            odometry: body.odometry,
            ground: GroundFrame { roll: body.roll as f64, pitch: body.pitch as f64, height: body.ground_height as f64 },
            latent: QuantisedLatent { shape: body.shape, ranges: body.ranges, bits: body.bits, codes },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sample() -> Keyframe {
        let latent: Vec<f32> = (0..4 * 8 * 8).map(|i| if i % 3 == 0 { 0.0 } else { (i % 17) as f32 * 0.3 }).collect();
        Keyframe {
            agent: 3,
            seq: 42,
            stamp_ns: 1_000_000_007,
            odometry: Some(Odometry {
                pose: [1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0],
                step_sigma: [0.01, 0.01, 0.01, 0.05, 0.05, 0.05],
            }),
            ground: GroundFrame { roll: 0.125, pitch: -0.25, height: 4.5 },
            latent: QuantisedLatent::quantise(&latent, [4, 8, 8]),
        }
    }

    #[test]
    fn round_trip() {
        let k = sample();
        assert_eq!(Keyframe::decode(&k.encode()).unwrap(), k);
        let mut four = sample();
        four.latent = QuantisedLatent::quantise_bits(&four.latent.dequantise(), [4, 8, 8], 4);
        assert_eq!(Keyframe::decode(&four.encode()).unwrap(), four);
    }

    #[test]
    fn the_agent_is_read_from_the_header_and_from_a_seal() {
        for agent in [0, 5, 300, u32::MAX] {
            let mut k = sample();
            k.agent = agent;
            let bytes = k.encode();
            assert_eq!(peek_agent(&bytes), Some(agent));
            let sealed =
                crate::codec::seal::AgentKey::generate(agent).seal(crate::codec::seal::Direction::ToBroker, &bytes);
            assert_eq!(crate::codec::seal::envelope_agent(&sealed), Some(agent));
            assert_eq!(peek_agent(&bytes), Some(agent));
        }
        assert_eq!(peek_agent(b"FNLR\x01\x05"), None, "a reply is not a keyframe");
    }

    /// The size announced before writing is the size written, and writing in place into a
    /// dirty buffer (as a loaned sample may be) gives the same bytes as `encode`.
    #[test]
    fn encoded_size_is_known_before_writing_in_place() {
        let k = sample();
        let enc = k.encoded();
        let mut buf = vec![0xAB; enc.len()];
        enc.write_to(&mut buf);
        assert_eq!(buf, k.encode());
        assert_eq!(Keyframe::decode(&buf).unwrap(), k);
    }

    /// A version 3 message (zstd payload, the same body) still decodes, so a place database
    /// written before the context coder loads; a context-coded payload claiming version 3 is
    /// refused.
    #[test]
    fn version_3_keyframes_are_read_without_the_context_coder() {
        let k = sample();
        let encoded = k.encoded();
        let as_version_3 = |filter: Filter, payload: Vec<u8>| {
            let body = Body { filter, payload, ..encoded.body.clone() };
            let mut bytes = frame(MAGIC, &body);
            bytes[4] = 3;
            let at = bytes.len() - 4;
            let crc = crc32fast::hash(&bytes[..at]);
            bytes[at..].copy_from_slice(&crc.to_le_bytes());
            bytes
        };
        let zstd = zstd::bulk::compress(&k.latent.codes, ZSTD_LEVEL).unwrap();
        assert_eq!(Keyframe::decode(&as_version_3(Filter::None, zstd)).unwrap(), k);
        let modelled = context::compress(&k.latent.codes, k.latent.shape, k.latent.bits).unwrap();
        let err = Keyframe::decode(&as_version_3(Filter::Context, modelled)).unwrap_err();
        assert!(err.to_string().contains("context-coded payload in a version 3"), "{err}");
    }

    /// A latent like the encoder's: per channel, smooth bumps with noise over a constant
    /// background, one channel dead.
    fn latent_like() -> Keyframe {
        let mut state = 0x9e37_79b9_u32;
        let mut noise = || {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            (state % 1000) as f32 / 1000.0
        };
        let mut latent = Vec::new();
        for c in 0..4 {
            for y in 0..32 {
                for x in 0..32 {
                    let (fx, fy) = (x as f32 / 5.0, y as f32 / 7.0);
                    let bump = ((fx + c as f32).sin() * fy.cos()).max(0.0) * 3.0;
                    latent.push(if c == 3 { 0.0 } else { 0.2 + bump * (0.5 + noise()) });
                }
            }
        }
        Keyframe::of_latent(QuantisedLatent::quantise_bits(&latent, [4, 32, 32], 6))
    }

    /// A keyframe written by the version 3 build (fe4bd8a, `findernet encode` of world 5's
    /// frame 25, zstd payload) decodes, and written again it is a smaller version 4
    /// message of the same keyframe.
    #[test]
    fn a_keyframe_of_the_version_3_build_still_decodes() {
        let old: &[u8] = include_bytes!("../../tests/fixtures/keyframe_v3_world5.kf");
        assert_eq!(old[4], 3);
        let k = Keyframe::decode(old).unwrap();
        assert_eq!((k.latent.shape, k.latent.bits), ([4, 32, 32], 6));
        let new = k.encode();
        assert_eq!(new[4], WIRE_VERSION);
        assert!(new.len() < old.len(), "{} against {}", new.len(), old.len());
        assert_eq!(Keyframe::decode(&new).unwrap(), k);
    }

    /// On a latent-like sample the context coder is the payload written, and it is smaller
    /// than zstd's.
    #[test]
    fn the_context_coder_wins_on_a_latent_like_sample() {
        let k = latent_like();
        assert_eq!(Keyframe::decode(&k.encode()).unwrap(), k);
        let encoded = k.encoded();
        assert_eq!(encoded.body.filter, Filter::Context);
        let plain = zstd::bulk::compress(&k.latent.codes, ZSTD_LEVEL).unwrap();
        let delta = zstd::bulk::compress(&QuantisedLatent::row_delta(&k.latent.codes, 32), ZSTD_LEVEL).unwrap();
        let zstd = plain.len().min(delta.len());
        assert!(encoded.body.payload.len() < zstd, "{} against {zstd}", encoded.body.payload.len());
        assert_eq!(encoded.coder(), "context");
        let sizes = k.payload_sizes();
        assert_eq!(sizes[0], ("context", Some(encoded.body.payload.len())));
        assert_eq!(sizes[1..], [("zstd", Some(plain.len())), ("zstd_row_delta", Some(delta.len()))]);
    }

    /// A code wider than the message's bit width is refused (the CRC is recomputed so only
    /// the content is wrong).
    #[test]
    fn codes_beyond_the_bit_width_are_rejected() {
        let mut k = sample();
        k.latent.bits = 4;
        k.latent.codes[5] = 200;
        let err = Keyframe::decode(&k.encode()).unwrap_err();
        assert!(matches!(err, CodecError::Quantisation(_)), "{err}");
        assert!(err.to_string().contains("4 bits"), "{err}");
    }

    /// Damaged, truncated, oversized and wrong-version messages are rejected with the reason.
    #[test]
    fn bad_messages_are_rejected_with_reasons() {
        let good = sample().encode();
        let mut flipped = good.clone();
        flipped[good.len() / 2] ^= 0x40;
        assert!(matches!(Keyframe::decode(&flipped), Err(CodecError::Checksum { .. })));
        assert!(matches!(Keyframe::decode(&good[..good.len() - 1]), Err(CodecError::Checksum { .. })));
        assert_eq!(Keyframe::decode(&good[..3]), Err(CodecError::TooShort(3)));
        // Version 2, before the odometry carried its deviation, is refused by name, as is
        // a version from the future.
        for old_or_new in [2, WIRE_VERSION + 1] {
            let mut other = good.clone();
            other[4] = old_or_new;
            let crc = crc32fast::hash(&other[..other.len() - 4]);
            let at = other.len() - 4;
            other[at..].copy_from_slice(&crc.to_le_bytes());
            let err = Keyframe::decode(&other).unwrap_err();
            assert_eq!(err, CodecError::Version { found: old_or_new, oldest: 3, supported: 4 });
            assert!(err.to_string().contains("reads versions 3 to 4"), "{err}");
        }
        // Odometry with a deviation that is not positive, or a zero quaternion.
        for bad in [
            Odometry { pose: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], step_sigma: [0.0; 6] },
            Odometry { pose: [0.0; 7], step_sigma: [0.1; 6] },
        ] {
            let k = Keyframe { odometry: Some(bad), ..sample() };
            assert_eq!(Keyframe::decode(&k.encode()), Err(CodecError::Odometry));
        }
        assert_eq!(Keyframe::decode(b"XXXXXXXXXXXX"), Err(CodecError::BadMagic));
        let big = vec![0u8; MAX_MESSAGE_BYTES + 1];
        assert!(matches!(Keyframe::decode(&big), Err(CodecError::TooLarge { .. })));
    }

    proptest! {
        /// The decoder never panics on arbitrary bytes, with or without a valid frame around them.
        #[test]
        fn decoder_never_panics(body in proptest::collection::vec(any::<u8>(), 0..600)) {
            let _ = Keyframe::decode(&body);
            let mut framed = b"FNKF".to_vec();
            framed.push(WIRE_VERSION);
            framed.extend(&body);
            let crc = crc32fast::hash(&framed);
            framed.extend(crc.to_le_bytes());
            let _ = Keyframe::decode(&framed);
        }
    }
}
