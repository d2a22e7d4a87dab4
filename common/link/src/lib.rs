//! findernet-link: transport of keyframes (agents to broker) and loop replies (broker to
//! agents), the stop signal both links obey, and the process usage the services report.
//!
//! This crate knows nothing of keyframes, DEMs or models (it does not depend on the
//! `findernet` science crate), and the science crate knows no transport.
//!
//! The two ends are traits, so the agent and the broker do not care how bytes travel:
//! [`ipc`] implements them over iceoryx2 shared memory on one machine, [`zenoh`] over TCP
//! between machines, [`dual`] joins two broker ends (the broker listens on both at once),
//! and [`mesh`] joins the shards of one broker. Messages are opaque byte strings here; `findernet::codec` gives them meaning. Nothing may be lost silently:
//! a send that reaches no receiver is an error the caller can retry, and queues are sized
//! so a fast sender waits instead of overwriting.

pub mod config;
pub mod dual;
pub mod ipc;
pub mod memory;
pub mod mesh;
pub mod procstats;
mod stop;
pub mod zenoh;

use std::time::Duration;

/// Most messages one receive call hands over: a sender as fast as its receiver cannot keep
/// the receiver in one call (the rest wait for the next).
pub const MAX_BATCH: usize = 4096;

/// The largest message either link carries by default: the wire format's largest keyframe
/// (64 KiB) with room for its signature envelope. The broker's tests check that
/// `findernet::codec::MAX_MESSAGE_BYTES` plus the envelope fits.
pub const DEFAULT_MAX_MESSAGE: usize = 64 * 1024 + 64;

/// Why a message could not be sent or received.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// Setting up the transport failed (node, service or port creation).
    #[error("cannot set up the link: {0}")]
    Setup(String),
    /// No receiver is connected: the message was not delivered (retry later).
    #[error("no receiver connected for {0}")]
    NoReceiver(String),
    /// The message is larger than the link carries.
    #[error("message of {len} bytes exceeds the link's {max}-byte limit")]
    TooLarge {
        /// Message size.
        len: usize,
        /// Limit.
        max: usize,
    },
    /// Sending failed in the transport.
    #[error("send failed: {0}")]
    Send(String),
    /// Receiving failed in the transport.
    #[error("receive failed: {0}")]
    Receive(String),
    /// The process was asked to stop (SIGINT or SIGTERM) while waiting.
    #[error("stop requested")]
    Stopped,
}

/// Messages and payload bytes one end of a link sent and received (the transport's own
/// framing not included).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Traffic {
    /// Messages sent.
    pub messages_sent: u64,
    /// Payload bytes sent.
    pub bytes_sent: u64,
    /// Messages received.
    pub messages_received: u64,
    /// Payload bytes received.
    pub bytes_received: u64,
}

impl Traffic {
    /// Count one message of `len` bytes sent.
    pub fn sent(&mut self, len: usize) {
        self.messages_sent += 1;
        self.bytes_sent += len as u64;
    }

    /// Count one message of `len` bytes received.
    pub fn received(&mut self, len: usize) {
        self.messages_received += 1;
        self.bytes_received += len as u64;
    }
}

/// The agent's end of a link.
pub trait AgentLink {
    /// Publish one keyframe message of `len` bytes, which `write` fills in place.
    fn send_keyframe(&mut self, len: usize, write: &mut dyn FnMut(&mut [u8])) -> Result<(), LinkError>;

    /// Hand every loop reply that has arrived to `on_reply`, waiting up to `timeout` for the
    /// first one; returns how many were handed over.
    fn receive_replies(&mut self, timeout: Duration, on_reply: &mut dyn FnMut(&[u8])) -> Result<usize, LinkError>;

    /// What this end carried so far.
    fn traffic(&self) -> Traffic;
}

/// The broker's end of a link.
pub trait BrokerLink {
    /// Hand every keyframe message that has arrived to `on_keyframe`, waiting up to
    /// `timeout` for the first one; returns how many were handed over. The bytes are only
    /// borrowed for the call (they may live in shared memory).
    fn receive_keyframes(&mut self, timeout: Duration, on_keyframe: &mut dyn FnMut(&[u8])) -> Result<usize, LinkError>;

    /// Send a loop reply to one agent.
    fn send_reply(&mut self, agent: u32, bytes: &[u8]) -> Result<(), LinkError>;

    /// What this end carried so far, by transport (`iceoryx2`, `zenoh`).
    fn traffic(&self) -> Vec<(&'static str, Traffic)>;

    /// Housekeeping the broker asks for every tick and when another broker of its shard
    /// set died: shared memory removes what dead processes left behind.
    fn maintain(&mut self) {}
}
