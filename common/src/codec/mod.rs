//! Latent codec and the versioned keyframe wire format.
//!
//! - [`quantise`]: per-channel 8-bit quantisation of a latent, with an optional row-delta
//!   filter that makes the bytes more compressible;
//! - [`context`]: the context-model coder of the quantised codes (a range coder with
//!   adaptive binary contexts of the neighbouring codes), smaller than zstd on latents;
//! - [`keyframe`]: the keyframe message an agent sends (header, canonical frame, quantised
//!   latent compressed by the context coder or zstd, CRC-32), and its strict decoder;
//! - [`reply`]: the loop reply the broker sends (the two keyframes, relative SE(3) pose,
//!   distance, inliers);
//! - [`pose`]: the pose update the broker sends after each optimisation of the swarm map
//!   (an agent's corrected latest pose and its frame in the common frame);
//! - [`ack`]: the broker's acknowledgement of one keyframe, and [`BrokerMessage`], any of
//!   the broker's three messages;
//! - [`seal`]: the signature envelope that authenticates an agent's messages (and the
//!   broker's replies to it), and the key files.

pub mod ack;
pub mod context;
pub mod keyframe;
pub mod pose;
pub mod quantise;
pub mod reply;
pub mod seal;
pub mod tls;

pub use ack::{Ack, AckStatus, BrokerMessage};
pub use keyframe::{
    CodecError, EncodedKeyframe, Keyframe, MAX_MESSAGE_BYTES, OLDEST_WIRE_VERSION, Odometry, WIRE_VERSION,
};
pub use pose::PoseUpdate;
pub use quantise::QuantisedLatent;
pub use reply::{KeyframeId, LoopReply, MAX_REPLY_BYTES};
