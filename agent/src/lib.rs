//! The agent's parts that other crates read too: its journal (what it published and what
//! was acknowledged), its outbox of unacknowledged keyframes, and its exit statistics.

pub mod journal;
pub mod outbox;
pub mod stats;
