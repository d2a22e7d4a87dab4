//! Transport of keyframes (agents to broker) and loop replies (broker to agents).
//!
//! The two ends are traits, so the agent and the broker do not care how bytes travel:
//! [`ipc`] implements them over iceoryx2 shared memory on one machine. Messages are opaque
//! byte strings here; [`crate::codec`] gives them meaning. Nothing may be lost silently:
//! a send that reaches no receiver is an error the caller can retry, and queues are sized
//! so a fast sender waits instead of overwriting.

pub mod ipc;

use std::time::Duration;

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

/// The agent's end of a link.
pub trait AgentLink {
    /// Publish one keyframe message of `len` bytes, which `write` fills in place.
    fn send_keyframe(&mut self, len: usize, write: &mut dyn FnMut(&mut [u8])) -> Result<(), LinkError>;

    /// Hand every loop reply that has arrived to `on_reply`, waiting up to `timeout` for the
    /// first one; returns how many were handed over.
    fn receive_replies(&mut self, timeout: Duration, on_reply: &mut dyn FnMut(&[u8])) -> Result<usize, LinkError>;
}

/// The broker's end of a link.
pub trait BrokerLink {
    /// Hand every keyframe message that has arrived to `on_keyframe`, waiting up to
    /// `timeout` for the first one; returns how many were handed over. The bytes are only
    /// borrowed for the call (they may live in shared memory).
    fn receive_keyframes(&mut self, timeout: Duration, on_keyframe: &mut dyn FnMut(&[u8])) -> Result<usize, LinkError>;

    /// Send a loop reply to one agent.
    fn send_reply(&mut self, agent: u32, bytes: &[u8]) -> Result<(), LinkError>;
}
