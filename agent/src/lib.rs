//! The agent as a library: its settings ([`config`]), its state machine over an injected
//! keyframe source, link and clock ([`core`]), its journal, the ledger of every keyframe's state ([`journal`]), its
//! outbox of unacknowledged keyframes ([`outbox`]) and its exit statistics ([`stats`]).

pub mod config;
pub mod core;
pub mod journal;
pub mod outbox;
pub mod stats;
