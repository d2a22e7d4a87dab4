//! The findernet broker: keyframes from every agent of a swarm, a durable place database,
//! loop search (retrieval, DYT + learned distance, registration) and replies to both agents
//! of each loop.
//!
//! - [`config`]: the settings file and the flags over it;
//! - [`db`]: the redb place database;
//! - [`keys`]: the place keys, shared with a shard's server thread;
//! - [`places`]: the in-memory index and the loop search;
//! - [`map`]: the swarm's pose graph on its own thread, and the trajectories it writes;
//! - [`service`]: the receive / store / search / reply loop and its counters;
//! - [`shard`]: several brokers holding one place database between them (roles, the
//!   mesh's requests);
//! - [`verified`]: signatures checked once when the dual link has checked them.

pub mod config;
pub mod db;
pub mod keys;
pub mod map;
pub mod places;
pub mod service;
pub mod shard;
pub mod verified;
