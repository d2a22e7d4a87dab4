//! The broker's loop: receive keyframes, validate, store durably, search loops, reply to
//! both agents of a loop, and keep counters.

mod sharded;

use std::collections::{BTreeMap, VecDeque};
use std::io::Write;
use std::sync::Arc;
use std::time::{Duration, Instant};

use findernet::codec::reply::KeyframeId;
use findernet::codec::seal::{Direction, Keyring, is_sealed};
use findernet::codec::{Ack, AckStatus, CodecError, Keyframe};
use findernet::eval::stats::quantile;
use findernet_link::{BrokerLink, LinkError, Traffic};
use serde::Serialize;

use crate::db::{DbError, PlaceDb};
use crate::map::{MapConfig, MapStats, SwarmMap};
use crate::places::{Places, SearchCost};
use crate::shard::{Role, ShardStats, Shards};
use crate::verified::VerifiedMessages;

/// A query's decoded DEM, if its search needed it.
type Prepared = Option<std::sync::Arc<findernet::register::PreparedKeyframe>>;

/// The cost of this run's loop searches, summed ([`SearchCost`]), and of the database
/// commits (the batches' keyframes and the loops).
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct SearchTotals {
    /// Searches run.
    pub searches: u64,
    /// Summed stage times and counts.
    #[serde(flatten)]
    pub cost: SearchCost,
    /// Durable commits of keyframes and loops (ms).
    pub commit_ms: f64,
}

impl SearchTotals {
    fn add(&mut self, c: &SearchCost) {
        self.searches += 1;
        self.cost.add(c);
    }
}

/// What the broker found in its database when it started.
#[derive(Clone, Copy, Debug, Default, Serialize, PartialEq, Eq)]
pub struct DbCheck {
    /// Keyframes stored (all of them re-indexed unless damaged).
    pub keyframes: u64,
    /// Loops stored.
    pub loops: u64,
    /// Stored keyframes that no longer decode or fit the model (not indexed).
    pub damaged_keyframes: u64,
    /// Stored loops that no longer decode.
    pub damaged_loops: u64,
}

impl DbCheck {
    /// Whether everything stored is intact.
    pub fn consistent(&self) -> bool {
        self.damaged_keyframes == 0 && self.damaged_loops == 0
    }
}

/// Counters of a broker run (also its stats file).
#[derive(Clone, Debug, Default, Serialize)]
pub struct BrokerStats {
    /// Messages received.
    pub received: u64,
    /// Keyframes stored durably (accepted).
    pub stored: u64,
    /// Messages refused, by reason (a message that fails authentication is refused before
    /// it is decoded: `unsigned`, `unknown_agent`, `bad_signature`, `agent_mismatch`, ...).
    pub rejected: BTreeMap<String, u64>,
    /// Whether messages must be signed by an agent of the keyring.
    pub authenticated: bool,
    /// What each transport carried (payload bytes).
    pub traffic: BTreeMap<String, Traffic>,
    /// Keyframes received again after they were stored (an agent's retry).
    pub duplicates: u64,
    /// Loops found (this run).
    pub loops: u64,
    /// Keyframes stored at a place already indexed, so not indexed again (this run).
    pub merged: u64,
    /// Loop replies delivered to an agent.
    pub replies_sent: u64,
    /// Loop replies that reached no agent.
    pub replies_undelivered: u64,
    /// Acknowledgements delivered.
    pub acks_sent: u64,
    /// Acknowledgements that reached no agent (it resends and is acknowledged again).
    pub acks_undelivered: u64,
    /// Places in the index (including earlier runs; merged keyframes are not places).
    pub places: u64,
    /// The database as found at start.
    pub db_check: DbCheck,
    /// Time from receiving a keyframe to its replies sent (ms), over the most recent
    /// keyframes: median and 99th percentile.
    pub handle_ms_p50: f64,
    /// See `handle_ms_p50`.
    pub handle_ms_p99: f64,
    /// The swarm map (pose graph).
    pub map: MapStats,
    /// Pose updates (after map optimisations) delivered to an agent.
    pub pose_updates_sent: u64,
    /// Pose updates that reached no agent.
    pub pose_updates_undelivered: u64,
    /// The loop searches of this run: what they did and where the time went.
    pub search: SearchTotals,
    /// This process's CPU time and peak memory.
    pub usage: Option<findernet_link::procstats::ProcessUsage>,
    /// This broker's part in a set of shards (absent when it holds the database alone).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shard: Option<ShardStats>,
}

/// Handling times kept for the percentiles (the most recent ones).
const HANDLE_WINDOW: usize = 4096;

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
        CodecError::Odometry => "bad_odometry",
    }
}

/// The broker.
pub struct Broker<L: BrokerLink> {
    link: L,
    db: Arc<PlaceDb>,
    places: Places,
    stats: BrokerStats,
    handle_ms: VecDeque<f64>,
    next_loop: u64,
    loop_log: Option<std::fs::File>,
    keyring: Option<Keyring>,
    verified: Option<VerifiedMessages>,
    map: Option<SwarmMap>,
    /// Where to write the keyframes' DEM images at stop, and every how many.
    dem_images: Option<(std::path::PathBuf, usize)>,
    /// The other shards, when the database is sharded.
    shards: Option<Shards>,
}

/// A loop a search found, waiting for its batch's loops to be filed.
struct FoundLoop {
    reply: findernet::codec::reply::LoopReply,
    /// Whether the query is at its matched place (merged, not indexed).
    at_place: bool,
}

/// A keyframe that passed validation, waiting for its batch's commit.
struct Accepted {
    arrived: Instant,
    id: KeyframeId,
    keyframe: Keyframe,
    bytes: Vec<u8>,
    /// Whether this broker searches it (it owns it) or only stores it.
    owned: bool,
}

impl<L: BrokerLink> Broker<L> {
    /// A broker over `link` that checks everything already in `db` and rebuilds its index
    /// from it, and, unless `map` is disabled, the swarm map: a pose graph of every keyframe
    /// with odometry and every loop, starting from what the database holds (a restarted
    /// broker has the same graph).
    pub fn new(
        link: L,
        db: Arc<PlaceDb>,
        mut places: Places,
        loop_log: Option<std::fs::File>,
        cfg: &MapConfig,
    ) -> Result<Self, BrokerError> {
        let map = cfg.enabled.then(|| SwarmMap::start(cfg.clone()));
        let stored = db.keyframes()?;
        let merged = db.merged()?;
        let mut check = DbCheck { keyframes: stored.len() as u64, ..DbCheck::default() };
        for (agent, seq, bytes) in &stored {
            // Stored bytes passed validation when they arrived; a failure here is damage.
            match Keyframe::decode(bytes) {
                Ok(kf) if places.fits(&kf) && (kf.agent, kf.seq) == (*agent, *seq) => {
                    if let Some(m) = &map {
                        m.add_keyframe(&kf);
                    }
                    if !merged.contains(&(*agent, *seq)) {
                        places.insert(KeyframeId { agent: *agent, seq: *seq }, &kf, None)
                    }
                }
                Ok(_) => {
                    tracing::error!(agent, seq, "stored keyframe does not fit the model or its key");
                    check.damaged_keyframes += 1;
                }
                Err(e) => {
                    tracing::error!(agent, seq, error = %e, "stored keyframe is damaged");
                    check.damaged_keyframes += 1;
                }
            }
        }
        let loops = db.loops()?;
        check.loops = loops.len() as u64;
        for bytes in &loops {
            match findernet::codec::LoopReply::decode(bytes) {
                Ok(reply) => map.iter().for_each(|m| m.add_loop(&reply)),
                Err(_) => check.damaged_loops += 1,
            }
        }
        let stats = BrokerStats { places: places.len() as u64, db_check: check, ..BrokerStats::default() };
        tracing::info!(
            keyframes = check.keyframes,
            loops = check.loops,
            damaged_keyframes = check.damaged_keyframes,
            damaged_loops = check.damaged_loops,
            "database checked; place index rebuilt"
        );
        let next_loop = db.next_loop_id()?;
        let dem_images =
            cfg.out.clone().filter(|_| cfg.enabled && cfg.dem_images_every > 0).map(|d| (d, cfg.dem_images_every));
        Ok(Self {
            link,
            db,
            places,
            stats,
            handle_ms: VecDeque::new(),
            next_loop,
            loop_log,
            keyring: None,
            verified: None,
            map,
            dem_images,
            shards: None,
        })
    }

    /// Accept only messages signed by an agent of `keyring`, and sign every reply with
    /// its agent's key.
    pub fn with_keyring(mut self, keyring: Keyring) -> Self {
        tracing::info!(agents = keyring.len(), "only agents of the keyring are accepted");
        self.stats.authenticated = true;
        self.keyring = Some(keyring);
        self
    }

    /// Take the messages the link already verified with the same keyring from `verified`
    /// instead of checking their signatures again.
    pub fn with_verified(mut self, verified: VerifiedMessages) -> Self {
        self.verified = Some(verified);
        self
    }

    /// The counters so far.
    pub fn stats(&self) -> BrokerStats {
        let mut s = self.stats.clone();
        let mut v: Vec<f64> = self.handle_ms.iter().copied().collect();
        let mut q = |p: f64| if v.is_empty() { 0.0 } else { quantile(&mut v, p) };
        (s.handle_ms_p50, s.handle_ms_p99) = (q(0.5), q(0.99));
        s.traffic = self.link.traffic().into_iter().map(|(name, t)| (name.to_owned(), t)).collect();
        s.map = self.map.as_ref().map(SwarmMap::stats).unwrap_or_default();
        s.usage = findernet_link::procstats::self_usage();
        s.shard = self.shards.as_ref().map(|x| x.stats.clone());
        s
    }

    /// Serve until a stop is requested; `on_tick` gets the counters every `tick`.
    pub fn run(&mut self, tick: Duration, on_tick: &mut dyn FnMut(&BrokerStats)) -> Result<(), BrokerError> {
        let mut last = Instant::now();
        loop {
            let mut batch: Vec<(Instant, Vec<u8>)> = Vec::new();
            let stopping = match self
                .link
                .receive_keyframes(Duration::from_millis(100), &mut |m| batch.push((Instant::now(), m.to_vec())))
            {
                Ok(_) => false,
                Err(LinkError::Stopped) => true,
                Err(e) => return Err(e.into()),
            };
            // What was taken before a stop request is handled (and acknowledged) first.
            self.handle_batch(batch)?;
            self.shard_upkeep()?;
            self.send_pose_updates();
            if stopping {
                break;
            }
            if last.elapsed() >= tick {
                if self.shards.is_some() {
                    self.link.maintain();
                }
                on_tick(&self.stats());
                last = Instant::now();
            }
        }
        if let Some(map) = &mut self.map {
            map.finish();
        }
        if let Some((dir, every)) = &self.dem_images {
            let path = dir.join(crate::map::DEMS_MCAP);
            let written = match self.db.keyframes() {
                Ok(stored) => {
                    crate::map::write_dem_images(&path, &stored, &self.places, *every).map_err(|e| e.to_string())
                }
                Err(e) => Err(e.to_string()),
            };
            match written {
                Ok(n) => tracing::info!(images = n, path = %path.display(), "keyframe DEMs written"),
                Err(e) => tracing::error!(error = %e, "the keyframe DEMs were not written"),
            }
        }
        on_tick(&self.stats());
        Ok(())
    }

    /// Validate, store (one durable commit for the batch's keyframes), search each, store
    /// the loops found (one durable commit for the batch's loops), then send the loops to
    /// their agents and acknowledge each keyframe.
    fn handle_batch(&mut self, batch: Vec<(Instant, Vec<u8>)>) -> Result<(), BrokerError> {
        let mut valid: Vec<Accepted> = Vec::new();
        let mut in_batch: Vec<KeyframeId> = Vec::new();
        for (arrived, bytes) in batch {
            self.stats.received += 1;
            let Some((keyframe, bytes)) = self.open(bytes) else { continue };
            let id = KeyframeId { agent: keyframe.agent, seq: keyframe.seq };
            // Merged keyframes are not in the index: the database knows every stored one.
            let stored = self.places.contains(id) || self.db.contains(id.agent, id.seq)?;
            match self.shards.as_mut().map(|s| (s.role(id), s)) {
                None | Some((Role::Owner, _)) => {}
                Some((Role::Skip, s)) => {
                    s.stats.skipped += 1;
                    continue;
                }
                Some((Role::Keep, s)) => {
                    // Stored beside its owner; the owner answers the agent.
                    if !stored && !valid.iter().any(|a| a.id == id) && self.places.fits(&keyframe) {
                        s.stats.kept += 1;
                        valid.push(Accepted { arrived, id, keyframe, bytes, owned: false });
                    }
                    continue;
                }
            }
            if stored {
                self.stats.duplicates += 1;
                self.acknowledge(id, AckStatus::Duplicate);
                continue;
            }
            if valid.iter().any(|a| a.id == id) {
                // A resend in the same batch as its original: acknowledged after the commit,
                // never before (a broker killed in between must not have said "have it").
                self.stats.duplicates += 1;
                in_batch.push(id);
                continue;
            }
            if self.places.fits(&keyframe) {
                valid.push(Accepted { arrived, id, keyframe, bytes, owned: true });
            } else {
                let detail =
                    format!("agent {} keyframe {}: latent of shape {:?}", id.agent, id.seq, keyframe.latent.shape);
                self.reject("does_not_fit_model", &format!("{detail} does not fit the model"), bytes.len());
                self.acknowledge(id, AckStatus::Refused);
            }
        }
        if valid.is_empty() {
            return Ok(());
        }
        self.store_and_search(valid, in_batch)
    }

    /// Store the batch's valid keyframes in one durable commit, acknowledge the resends among
    /// them, search each keyframe this broker owns, file the loops found, and acknowledge.
    fn store_and_search(&mut self, valid: Vec<Accepted>, in_batch: Vec<KeyframeId>) -> Result<(), BrokerError> {
        let rows: Vec<(u32, u64, &[u8])> = valid.iter().map(|a| (a.id.agent, a.id.seq, a.bytes.as_slice())).collect();
        let t = Instant::now();
        self.db.insert_keyframes(&rows)?;
        self.stats.search.commit_ms += t.elapsed().as_secs_f64() * 1e3;
        self.stats.stored += valid.iter().filter(|a| a.owned).count() as u64;
        for id in in_batch {
            self.acknowledge(id, AckStatus::Duplicate);
        }
        let mut found = Vec::new();
        let mut searched = Vec::new();
        for a in valid {
            if let Some(map) = &self.map {
                map.add_keyframe(&a.keyframe);
            }
            if !a.owned {
                continue;
            }
            let (prepared, new_loop) = self.search(a.id, &a.keyframe);
            if let Some(prepared) = prepared {
                self.places.insert(a.id, &a.keyframe, prepared);
            }
            found.extend(new_loop);
            searched.push((a.id, a.arrived));
        }
        self.file_and_reply(found)?;
        for (id, arrived) in searched {
            self.acknowledge(id, AckStatus::Stored);
            if self.handle_ms.len() == HANDLE_WINDOW {
                self.handle_ms.pop_front();
            }
            self.handle_ms.push_back(arrived.elapsed().as_secs_f64() * 1e3);
        }
        self.stats.places = self.places.len() as u64;
        Ok(())
    }

    /// The keyframe a message carries and its bytes without the signature envelope, after
    /// its signature and its decoding; None, counted by reason, when it is refused.
    fn open(&mut self, bytes: Vec<u8>) -> Option<(Keyframe, Vec<u8>)> {
        let (sender, start) = match self.authenticate(&bytes) {
            Ok(opened) => opened,
            Err((why, detail)) => {
                self.reject(why, &detail, bytes.len());
                return None;
            }
        };
        let keyframe = match Keyframe::decode(&bytes[start..]) {
            Ok(kf) => kf,
            Err(e) => {
                self.reject(reason(&e), &e.to_string(), bytes.len());
                return None;
            }
        };
        if sender.is_some_and(|a| a != keyframe.agent) {
            let detail = format!("signed by agent {} but names agent {}", sender.unwrap_or(0), keyframe.agent);
            self.reject("agent_mismatch", &detail, bytes.len());
            return None;
        }
        // What is stored is the keyframe itself, without its envelope.
        let bytes = if start == 0 { bytes } else { bytes[start..].to_vec() };
        Some((keyframe, bytes))
    }

    /// The signing agent (with a keyring) and where the message inside `bytes` starts, or
    /// why they are refused.
    fn authenticate(&self, bytes: &[u8]) -> Result<(Option<u32>, usize), (&'static str, String)> {
        if let Some((agent, inner)) = self.verified.as_ref().and_then(|v| v.take(bytes)) {
            return Ok((Some(agent), inner));
        }
        match &self.keyring {
            Some(ring) => ring
                .open(bytes)
                .map(|(agent, m)| (Some(agent), bytes.len() - m.len()))
                .map_err(|e| (e.reason(), e.to_string())),
            None if is_sealed(bytes) => {
                Err(("signed_without_keyring", "a signed message, and this broker holds no keyring".into()))
            }
            None => Ok((None, 0)),
        }
    }

    /// Count a refused message; log the first few of each reason, then every thousandth (a
    /// flood of bad messages must not flood the log).
    fn reject(&mut self, why: &'static str, detail: &str, len: usize) {
        let n = self.stats.rejected.entry(why.into()).or_default();
        *n += 1;
        if *n <= 10 || n.is_multiple_of(1000) {
            tracing::warn!(reason = why, count = *n, bytes = len, "message rejected: {detail}");
        }
    }

    /// Send `bytes` to `agent`, sealed with its key when the broker has a keyring.
    fn send_to(&mut self, agent: u32, bytes: &[u8]) -> Result<(), LinkError> {
        match &self.keyring {
            None => self.link.send_reply(agent, bytes),
            Some(ring) => match ring.get(agent) {
                Some(key) => self.link.send_reply(agent, &key.seal(Direction::ToAgent, bytes)),
                None => Err(LinkError::NoReceiver(format!("agent {agent} (no key in the keyring)"))),
            },
        }
    }

    /// Look for the loop of a stored keyframe. The query's decoded DEM when it is a new
    /// place (None when its loop puts it at its matched place, within the merge radius: it
    /// is then recorded as merged and must not be indexed), and the loop found, to be filed
    /// with the batch's others.
    fn search(&mut self, id: KeyframeId, keyframe: &Keyframe) -> (Option<Prepared>, Option<FoundLoop>) {
        let db = &self.db;
        let fetch = |k: KeyframeId| match db.keyframe(k.agent, k.seq) {
            Ok(Some(bytes)) => Keyframe::decode(&bytes).ok(),
            Ok(None) => None,
            Err(e) => {
                tracing::warn!(agent = k.agent, seq = k.seq, error = %e, "candidate not read back");
                None
            }
        };
        let found = match &self.shards {
            None => self.places.search(id, keyframe, &fetch),
            Some(s) => self.places.search_with(id, keyframe, &fetch, &|q, key| s.nearest(q, key)),
        };
        self.stats.search.add(&found.cost);
        let Some(reply) = found.reply else { return (Some(found.prepared), None) };
        let at_place = reply.transform.translation.vector.norm() <= self.places.config().merge_radius;
        ((!at_place).then_some(found.prepared), Some(FoundLoop { reply, at_place }))
    }

    /// Store a batch's loops in one durable commit (a loop is on disk before anyone is told
    /// of it), then give them to the map and shard 0, log them, and send each to both of its
    /// agents.
    fn file_and_reply(&mut self, found: Vec<FoundLoop>) -> Result<(), BrokerError> {
        if found.is_empty() {
            return Ok(());
        }
        let encoded: Vec<Vec<u8>> = found.iter().map(|f| f.reply.encode()).collect();
        let rows: Vec<_> = found
            .iter()
            .zip(&encoded)
            .enumerate()
            .map(|(k, (f, bytes))| {
                let (q, m) = (f.reply.query, f.reply.matched);
                let merged = f.at_place.then_some(((q.agent, q.seq), (m.agent, m.seq)));
                (self.next_loop + k as u64, bytes.as_slice(), merged)
            })
            .collect();
        let t = Instant::now();
        self.db.insert_loops(&rows)?;
        self.stats.search.commit_ms += t.elapsed().as_secs_f64() * 1e3;
        self.next_loop += found.len() as u64;
        for (f, bytes) in found.iter().zip(&encoded) {
            self.reply(f, bytes)?;
        }
        Ok(())
    }

    /// Tell the map, shard 0, the loop log and both agents of a filed loop.
    fn reply(&mut self, found: &FoundLoop, bytes: &[u8]) -> Result<(), BrokerError> {
        let reply = &found.reply;
        self.stats.loops += 1;
        self.stats.merged += u64::from(found.at_place);
        if let Some(map) = &self.map {
            map.add_loop(reply);
        }
        if let Some(s) = self.shards.as_mut().filter(|s| s.me() != 0) {
            s.share_loop(found.at_place, bytes);
        }
        if let Some(log) = &mut self.loop_log {
            writeln!(log, "{}", loop_json(reply))?;
        }
        tracing::info!(query = ?reply.query, matched = ?reply.matched, distance = reply.distance, inliers = reply.inliers, "loop found");
        let agents = [reply.query.agent, reply.matched.agent];
        for (k, &agent) in agents.iter().enumerate() {
            if k == 1 && agents[0] == agents[1] {
                break;
            }
            match self.send_to(agent, bytes) {
                Ok(()) => self.stats.replies_sent += 1,
                Err(e) => {
                    self.stats.replies_undelivered += 1;
                    tracing::warn!(agent, error = %e, "loop reply not delivered");
                }
            }
        }
        Ok(())
    }

    /// Send each agent the corrected pose the latest map optimisation gave it.
    fn send_pose_updates(&mut self) {
        let updates = self.map.as_ref().map(SwarmMap::take_updates).unwrap_or_default();
        for u in updates {
            match self.send_to(u.keyframe.agent, &u.encode()) {
                Ok(()) => self.stats.pose_updates_sent += 1,
                Err(e) => {
                    self.stats.pose_updates_undelivered += 1;
                    tracing::debug!(agent = u.keyframe.agent, error = %e, "pose update not delivered");
                }
            }
        }
    }

    /// Tell an agent what became of its keyframe (an agent that is gone resends it later).
    fn acknowledge(&mut self, keyframe: KeyframeId, status: AckStatus) {
        match self.send_to(keyframe.agent, &Ack { keyframe, status }.encode()) {
            Ok(()) => self.stats.acks_sent += 1,
            Err(e) => {
                self.stats.acks_undelivered += 1;
                tracing::debug!(agent = keyframe.agent, error = %e, "acknowledgement not delivered");
            }
        }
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

#[cfg(test)]
mod tests {
    /// The links carry the wire format's largest message in its signature envelope.
    #[test]
    fn the_links_carry_the_largest_signed_message() {
        let largest = findernet::codec::MAX_MESSAGE_BYTES + findernet::codec::seal::SEAL_BYTES;
        assert!(largest <= findernet_link::DEFAULT_MAX_MESSAGE, "{largest} bytes do not fit the links' default");
    }
}
