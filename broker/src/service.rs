//! The broker's loop: receive keyframes, validate, store durably, search loops, reply to
//! both agents of a loop, and keep counters.

use std::collections::BTreeMap;
use std::io::Write;
use std::time::{Duration, Instant};

use findernet::codec::reply::KeyframeId;
use findernet::codec::{CodecError, Keyframe};
use findernet::link::{BrokerLink, LinkError};
use serde::Serialize;

use crate::db::{DbError, PlaceDb};
use crate::places::Places;

/// Counters of a broker run (also its stats file).
#[derive(Clone, Debug, Default, Serialize)]
pub struct BrokerStats {
    /// Messages received.
    pub received: u64,
    /// Keyframes stored durably (accepted).
    pub stored: u64,
    /// Messages refused, by reason.
    pub rejected: BTreeMap<String, u64>,
    /// Keyframes received again after they were stored (an agent's retry).
    pub duplicates: u64,
    /// Loops found.
    pub loops: u64,
    /// Loop replies delivered to an agent.
    pub replies_sent: u64,
    /// Loop replies that reached no agent.
    pub replies_undelivered: u64,
    /// Keyframes in the database (including earlier runs).
    pub places: u64,
    /// Time from receiving a keyframe to its replies sent (ms): median and 99th percentile.
    pub handle_ms_p50: f64,
    /// See `handle_ms_p50`.
    pub handle_ms_p99: f64,
    /// This process's CPU time and peak memory.
    pub usage: Option<findernet::procstats::ProcessUsage>,
}

/// Why the broker stopped abnormally.
#[derive(Debug, thiserror::Error)]
pub enum BrokerError {
    /// The database failed.
    #[error(transparent)]
    Db(#[from] DbError),
    /// The link failed.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// The loop log could not be written.
    #[error("loop log: {0}")]
    Log(#[from] std::io::Error),
}

/// A short name of why a message was refused.
pub fn reason(e: &CodecError) -> &'static str {
    match e {
        CodecError::TooLarge { .. } => "too_large",
        CodecError::TooShort(_) => "too_short",
        CodecError::BadMagic => "bad_magic",
        CodecError::Version { .. } => "wrong_version",
        CodecError::Checksum { .. } => "checksum",
        CodecError::Malformed(_) => "malformed",
        CodecError::Shape { .. } => "bad_shape",
        CodecError::Quantisation(_) => "bad_quantisation",
        CodecError::Payload { .. } => "bad_payload",
        CodecError::NonFinite(_) => "non_finite",
    }
}

/// The broker.
pub struct Broker<L: BrokerLink> {
    link: L,
    db: PlaceDb,
    places: Places,
    stats: BrokerStats,
    handle_ms: Vec<f64>,
    loop_log: Option<std::fs::File>,
}

impl<L: BrokerLink> Broker<L> {
    /// A broker over `link` that rebuilds its index from everything already in `db`.
    pub fn new(link: L, db: PlaceDb, mut places: Places, loop_log: Option<std::fs::File>) -> Result<Self, BrokerError> {
        let stored = db.keyframes()?;
        for (agent, seq, bytes) in &stored {
            // Stored bytes passed validation when they arrived; a failure here is damage.
            match Keyframe::decode(bytes) {
                Ok(kf) if places.fits(&kf) => places.insert(KeyframeId { agent: *agent, seq: *seq }, kf),
                Ok(_) => tracing::error!(agent, seq, "stored keyframe does not fit the model"),
                Err(e) => tracing::error!(agent, seq, error = %e, "stored keyframe is damaged"),
            }
        }
        let stats = BrokerStats { places: places.len() as u64, ..BrokerStats::default() };
        tracing::info!(places = places.len(), "place index rebuilt from the database");
        Ok(Self { link, db, places, stats, handle_ms: Vec::new(), loop_log })
    }

    /// The counters so far.
    pub fn stats(&self) -> BrokerStats {
        let mut s = self.stats.clone();
        let mut v = self.handle_ms.clone();
        v.sort_by(f64::total_cmp);
        let q = |p: f64| if v.is_empty() { 0.0 } else { v[((v.len() - 1) as f64 * p).round() as usize] };
        (s.handle_ms_p50, s.handle_ms_p99) = (q(0.5), q(0.99));
        s.usage = findernet::procstats::self_usage();
        s
    }

    /// Serve until a stop is requested; `on_tick` gets the counters every `tick`.
    pub fn run(&mut self, tick: Duration, on_tick: &mut dyn FnMut(&BrokerStats)) -> Result<(), BrokerError> {
        let mut last = Instant::now();
        loop {
            let mut batch: Vec<(Instant, Vec<u8>)> = Vec::new();
            match self
                .link
                .receive_keyframes(Duration::from_millis(100), &mut |m| batch.push((Instant::now(), m.to_vec())))
            {
                Ok(_) => {}
                Err(LinkError::Stopped) => break,
                Err(e) => return Err(e.into()),
            }
            self.handle_batch(batch)?;
            if last.elapsed() >= tick {
                on_tick(&self.stats());
                last = Instant::now();
            }
        }
        on_tick(&self.stats());
        Ok(())
    }

    /// Validate, store (one durable commit for the batch), then search and reply.
    fn handle_batch(&mut self, batch: Vec<(Instant, Vec<u8>)>) -> Result<(), BrokerError> {
        let mut valid = Vec::new();
        for (arrived, bytes) in batch {
            self.stats.received += 1;
            let kf = match Keyframe::decode(&bytes) {
                Ok(kf) => kf,
                Err(e) => {
                    tracing::warn!(reason = reason(&e), error = %e, bytes = bytes.len(), "keyframe rejected");
                    *self.stats.rejected.entry(reason(&e).into()).or_default() += 1;
                    continue;
                }
            };
            let id = KeyframeId { agent: kf.agent, seq: kf.seq };
            if self.places.contains(id) || valid.iter().any(|(_, i, _, _, _)| *i == id) {
                self.stats.duplicates += 1;
                continue;
            }
            match self.places.prepare(&kf) {
                Ok(p) => valid.push((arrived, id, kf, p, bytes)),
                Err(e) => {
                    tracing::warn!(agent = id.agent, seq = id.seq, error = %e, "keyframe rejected");
                    *self.stats.rejected.entry("does_not_fit_model".into()).or_default() += 1;
                }
            }
        }
        if valid.is_empty() {
            return Ok(());
        }
        let rows: Vec<(u32, u64, &[u8])> =
            valid.iter().map(|(_, id, _, _, b)| (id.agent, id.seq, b.as_slice())).collect();
        self.db.insert_keyframes(&rows)?;
        self.stats.stored += valid.len() as u64;
        for (arrived, id, kf, prepared, _) in valid {
            if let Some(reply) = self.places.search(id, &prepared) {
                self.stats.loops += 1;
                let bytes = reply.encode();
                self.db.insert_loop(self.stats.loops - 1, &bytes)?;
                if let Some(log) = &mut self.loop_log {
                    writeln!(log, "{}", loop_json(&reply))?;
                }
                tracing::info!(query = ?reply.query, matched = ?reply.matched, distance = reply.distance, inliers = reply.inliers, "loop found");
                let agents = [reply.query.agent, reply.matched.agent];
                for (k, &agent) in agents.iter().enumerate() {
                    if k == 1 && agents[0] == agents[1] {
                        break;
                    }
                    match self.link.send_reply(agent, &bytes) {
                        Ok(()) => self.stats.replies_sent += 1,
                        Err(e) => {
                            self.stats.replies_undelivered += 1;
                            tracing::warn!(agent, error = %e, "loop reply not delivered");
                        }
                    }
                }
            }
            self.places.insert(id, kf);
            self.handle_ms.push(arrived.elapsed().as_secs_f64() * 1e3);
        }
        self.stats.places = self.places.len() as u64;
        Ok(())
    }
}

/// One line of the loop log.
pub fn loop_json(r: &findernet::codec::reply::LoopReply) -> serde_json::Value {
    let m = r.transform.to_homogeneous();
    serde_json::json!({
        "query": {"agent": r.query.agent, "seq": r.query.seq},
        "matched": {"agent": r.matched.agent, "seq": r.matched.seq},
        "transform": (0..16).map(|k| m[(k / 4, k % 4)]).collect::<Vec<f64>>(),
        "distance": r.distance,
        "inliers": r.inliers,
    })
}
