//! Shards: several broker processes that hold one place database between them, over a
//! zenoh mesh ([`findernet_link::mesh`]). Every shard sees every keyframe (each subscribes
//! to the agents' keyframes); what it does with one is its [`Role`]:
//!
//! - Keyframe (agent, seq) has a home shard, a hash of the pair modulo the shard count, and a
//!   preference list: home, home + 1, ... (modulo the count). The first live shard of the
//!   list is the keyframe's owner: it stores it, searches its loop, indexes it and
//!   acknowledges it. The second live one stores a replica. Shard 0 also stores every
//!   keyframe and keeps the swarm map, fed the loops the others find (mesh notes).
//! - A search asks every other live shard for its nearest places; the candidates are the
//!   nearest of the union by key distance, so with keyframes arriving one after another
//!   the loops are those of one broker holding every place.
//! - When a shard dies, the next live shard of each of its keyframes' lists becomes their
//!   owner and indexes the replicas it holds; the agents resend what nobody acknowledged.
//!   A shard that starts asks the others for the keyframes it owns and does not hold.

use std::collections::BTreeSet;
use std::sync::Arc;
use std::time::Duration;

use findernet::codec::Keyframe;
use findernet::codec::reply::KeyframeId;
use findernet::index::KEY_DIM;
use findernet_link::LinkError;
use findernet_link::mesh::{Mesh, MeshSettings};
use serde::{Deserialize, Serialize};

use crate::db::PlaceDb;
use crate::keys::{Key, SharedKeys};
use crate::places::{Candidate, PlaceConfig};

/// How this broker shares the place database with others.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ShardConfig {
    /// Brokers sharing the database (1: this broker holds it all).
    pub count: u32,
    /// This broker's number, 0 to count - 1 (shard 0 keeps the swarm map).
    pub index: u32,
    /// Every shard's zenoh endpoint in shard order (`tcp/127.0.0.1:7600`, ...): this one
    /// listens on its own and connects to the others.
    pub endpoints: Vec<String>,
    /// Seconds to wait at start for the other shards (then it starts with those alive).
    pub wait_s: f64,
    /// Longest wait for the other shards' nearest places for one query (ms).
    pub query_timeout_ms: u64,
}

impl Default for ShardConfig {
    fn default() -> Self {
        Self { count: 1, index: 0, endpoints: Vec::new(), wait_s: 20.0, query_timeout_ms: 2000 }
    }
}

impl ShardConfig {
    /// Whether the database is sharded.
    pub fn sharded(&self) -> bool {
        self.count > 1
    }

    /// Why these settings cannot be used, if they cannot.
    pub fn problem(&self) -> Option<String> {
        if !self.sharded() {
            return None;
        }
        if self.index >= self.count {
            return Some(format!("[shard] index {} is not below count {}", self.index, self.count));
        }
        if self.endpoints.len() != self.count as usize {
            return Some(format!(
                "[shard] needs {} endpoints, one per shard, not {}",
                self.count,
                self.endpoints.len()
            ));
        }
        (!(self.wait_s.is_finite() && self.wait_s >= 0.0))
            .then(|| format!("[shard] wait_s {} is not a time", self.wait_s))
    }
}

/// A keyframe's home shard among `count`.
pub fn home(id: KeyframeId, count: u32) -> u32 {
    // splitmix64's finaliser: consecutive keyframes of an agent spread over the shards.
    let mut z = (u64::from(id.agent) << 40 ^ id.seq).wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    ((z ^ (z >> 31)) % u64::from(count.max(1))) as u32
}

/// What a shard does with a keyframe.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// Store, search, index and acknowledge it.
    Owner,
    /// Store it only (a replica, or shard 0's copy for the map).
    Keep,
    /// Leave it to the others.
    Skip,
}

/// Shard `me`'s role for keyframe `id` among `count` shards of which `alive` live.
pub fn role(id: KeyframeId, me: u32, count: u32, alive: &BTreeSet<u32>) -> Role {
    let h = home(id, count);
    let mut live = (0..count).map(|k| (h + k) % count).filter(|s| alive.contains(s));
    match (live.next(), live.next()) {
        (Some(o), _) if o == me => Role::Owner,
        (_, Some(r)) if r == me => Role::Keep,
        _ if me == 0 => Role::Keep,
        _ => Role::Skip,
    }
}

/// Why a shard message was refused.
#[derive(Debug, thiserror::Error)]
pub enum ShardError {
    /// The mesh failed.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// A message between shards is malformed.
    #[error("shard message: {0}")]
    Malformed(String),
}

/// The first bytes of every request between shards, then [`SHARD_VERSION`] and the kind.
const SHARD_MAGIC: [u8; 2] = *b"FS";
/// The version of the requests between shards; a shard refuses another version's.
pub const SHARD_VERSION: u8 = 1;
const NEAREST: u8 = 1;
const SYNC: u8 = 2;

/// A request's header.
fn header(kind: u8) -> Vec<u8> {
    vec![SHARD_MAGIC[0], SHARD_MAGIC[1], SHARD_VERSION, kind]
}

/// A little-endian reader that names what was short.
struct Reader<'a>(&'a [u8]);

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], ShardError> {
        if self.0.len() < n {
            return Err(ShardError::Malformed(format!("{what}: {} bytes left, {n} needed", self.0.len())));
        }
        let (head, rest) = self.0.split_at(n);
        self.0 = rest;
        Ok(head)
    }

    fn u32(&mut self, what: &str) -> Result<u32, ShardError> {
        Ok(u32::from_le_bytes(self.take(4, what)?.try_into().expect("4 bytes")))
    }

    fn u64(&mut self, what: &str) -> Result<u64, ShardError> {
        Ok(u64::from_le_bytes(self.take(8, what)?.try_into().expect("8 bytes")))
    }

    fn f32(&mut self, what: &str) -> Result<f32, ShardError> {
        Ok(f32::from_le_bytes(self.take(4, what)?.try_into().expect("4 bytes")))
    }
}

/// A nearest-places request: the query's id and key.
fn nearest_request(id: KeyframeId, key: &Key) -> Vec<u8> {
    let mut out = header(NEAREST);
    out.extend(id.agent.to_le_bytes());
    out.extend(id.seq.to_le_bytes());
    key.iter().for_each(|v| out.extend(v.to_le_bytes()));
    out
}

/// A place in an answer: squared key distance, id and stored bytes.
fn place_answer(distance: f32, id: KeyframeId, bytes: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(20 + bytes.len());
    out.extend(distance.to_le_bytes());
    out.extend(id.agent.to_le_bytes());
    out.extend(id.seq.to_le_bytes());
    out.extend(bytes);
    out
}

fn read_place(bytes: &[u8]) -> Result<(f32, KeyframeId, &[u8]), ShardError> {
    let mut r = Reader(bytes);
    let d = r.f32("distance")?;
    let id = KeyframeId { agent: r.u32("agent")?, seq: r.u64("seq")? };
    Ok((d, id, r.0))
}

/// Answer another shard's request from these places and this database.
fn serve(
    request: &[u8],
    keys: &SharedKeys,
    db: &PlaceDb,
    cfg: &PlaceConfig,
    answer: &mut dyn FnMut(Vec<u8>),
) -> Result<(), ShardError> {
    let mut r = Reader(request);
    if r.take(2, "magic")? != SHARD_MAGIC {
        return Err(ShardError::Malformed("not a shard request (bad magic)".into()));
    }
    let version = r.take(1, "version")?[0];
    if version != SHARD_VERSION {
        return Err(ShardError::Malformed(format!(
            "shard request version {version}, this shard speaks {SHARD_VERSION}"
        )));
    }
    match r.take(1, "request kind")?[0] {
        NEAREST => {
            let id = KeyframeId { agent: r.u32("agent")?, seq: r.u64("seq")? };
            let mut key = [0f32; KEY_DIM];
            for v in &mut key {
                *v = r.f32("key")?;
            }
            let near = keys.read().nearest(id, &key, cfg.candidates, cfg.own_recent);
            for (d, p) in near {
                match db.keyframe(p.agent, p.seq) {
                    Ok(Some(bytes)) => answer(place_answer(d, p, &bytes)),
                    Ok(None) => tracing::warn!(agent = p.agent, seq = p.seq, "an indexed place is not stored"),
                    Err(e) => tracing::warn!(error = %e, "place not read back for another shard"),
                }
            }
        }
        SYNC => {
            let (from, count) = (r.u32("shard")?, r.u32("count")?);
            for (agent, seq, bytes) in db.keyframes().map_err(|e| ShardError::Malformed(e.to_string()))? {
                let id = KeyframeId { agent, seq };
                if home(id, count) == from {
                    answer(place_answer(0.0, id, &bytes));
                }
            }
        }
        k => return Err(ShardError::Malformed(format!("unknown request kind {k}"))),
    }
    Ok(())
}

/// What this shard did with the mesh (in the broker's stats).
#[derive(Clone, Debug, Default, Serialize)]
pub struct ShardStats {
    /// This shard's number.
    pub index: u32,
    /// Shards in the set.
    pub count: u32,
    /// The live shards at the last look.
    pub alive: Vec<u32>,
    /// Keyframes stored as a replica or as the map's copy (not searched).
    pub kept: u64,
    /// Keyframes left to the other shards.
    pub skipped: u64,
    /// Changes of the live set handled (a shard came or went).
    pub membership_changes: u64,
    /// Stored keyframes indexed because this shard became their owner.
    pub taken_over: u64,
    /// Places dropped from the index because their owner came back.
    pub handed_back: u64,
    /// Keyframes this shard owns that it did not hold at start, from the others.
    pub synced: u64,
    /// Loops sent to shard 0 (the map), or taken from the others there.
    pub loops_shared: u64,
    /// Loops from the others that shard 0's full queue dropped.
    pub loops_dropped: u64,
}

/// This broker's place in a set of shards.
pub struct Shards {
    cfg: ShardConfig,
    mesh: Mesh,
    seen: u64,
    /// The counters so far.
    pub stats: ShardStats,
}

impl Shards {
    /// Join the set's mesh under `prefix`, answering the others' requests from `keys`
    /// and `db` with the search settings `places`.
    pub fn join(
        cfg: &ShardConfig,
        prefix: &str,
        keys: SharedKeys,
        db: Arc<PlaceDb>,
        places: &PlaceConfig,
    ) -> Result<Self, ShardError> {
        if let Some(p) = cfg.problem() {
            return Err(ShardError::Malformed(p));
        }
        let settings = MeshSettings {
            me: cfg.index,
            endpoints: cfg.endpoints.clone(),
            prefix: format!("{prefix}/shards"),
            timeout: Duration::from_millis(cfg.query_timeout_ms.max(1)),
        };
        let places = *places;
        let mesh = Mesh::join(
            &settings,
            Box::new(move |req: &[u8], answer: &mut dyn FnMut(Vec<u8>)| {
                if let Err(e) = serve(req, &keys, &db, &places, answer) {
                    tracing::warn!(error = %e, "another shard's request refused");
                }
            }),
            // Only shard 0 (the map) takes the others' loops.
            cfg.index == 0,
        )?;
        let stats = ShardStats { index: cfg.index, count: cfg.count, ..ShardStats::default() };
        Ok(Self { cfg: cfg.clone(), mesh, seen: 0, stats })
    }

    /// Wait (up to the settings' `wait_s`) for every shard; whether all came.
    pub fn wait_for_all(&self) -> bool {
        self.mesh.wait_for(self.cfg.count as usize, Duration::from_secs_f64(self.cfg.wait_s))
    }

    /// The live shards, as the mesh sees them now.
    pub fn mesh_alive(&self) -> BTreeSet<u32> {
        self.mesh.alive()
    }

    /// This shard's number.
    pub fn me(&self) -> u32 {
        self.cfg.index
    }

    /// The live shards.
    pub fn alive(&mut self) -> BTreeSet<u32> {
        let alive = self.mesh.alive();
        self.stats.alive = alive.iter().copied().collect();
        alive
    }

    /// This shard's role for keyframe `id` now.
    pub fn role(&self, id: KeyframeId) -> Role {
        role(id, self.cfg.index, self.cfg.count, &self.mesh.alive())
    }

    /// This shard's role for `id` if `alive` were the live shards.
    pub fn role_among(&self, id: KeyframeId, alive: &BTreeSet<u32>) -> Role {
        role(id, self.cfg.index, self.cfg.count, alive)
    }

    /// Whether the live set changed since the last call.
    pub fn changed(&mut self) -> bool {
        let now = self.mesh.changes();
        let changed = now != self.seen;
        self.seen = now;
        changed
    }

    /// The other shards' nearest places to a query (a bad answer is skipped and logged).
    pub fn nearest(&self, id: KeyframeId, key: &Key) -> Vec<Candidate> {
        let mut out = Vec::new();
        let asked = self.mesh.ask(&nearest_request(id, key), &mut |from, bytes| match read_place(bytes).and_then(
            |(d, p, kf)| Keyframe::decode(kf).map(|k| (d, p, k)).map_err(|e| ShardError::Malformed(e.to_string())),
        ) {
            Ok(c) => out.push(c),
            Err(e) => tracing::warn!(shard = from, error = %e, "a shard's place refused"),
        });
        if let Err(e) = asked {
            tracing::warn!(error = %e, "the other shards were not asked");
        }
        out
    }

    /// The keyframes the other shards hold whose home is this shard, as stored bytes.
    pub fn homed_elsewhere(&self) -> Vec<(KeyframeId, Vec<u8>)> {
        let mut request = header(SYNC);
        request.extend(self.cfg.index.to_le_bytes());
        request.extend(self.cfg.count.to_le_bytes());
        let mut out = Vec::new();
        let asked = self.mesh.ask(&request, &mut |from, bytes| match read_place(bytes) {
            Ok((_, id, kf)) => out.push((id, kf.to_vec())),
            Err(e) => tracing::warn!(shard = from, error = %e, "a shard's keyframe refused"),
        });
        if let Err(e) = asked {
            tracing::warn!(error = %e, "the other shards were not asked for this shard's keyframes");
        }
        out
    }

    /// Send a loop found here to shard 0's map: whether the query was merged, and the
    /// loop's bytes.
    pub fn share_loop(&mut self, merged: bool, reply: &[u8]) {
        let mut note = vec![u8::from(merged)];
        note.extend(reply);
        match self.mesh.note(&note) {
            Ok(()) => self.stats.loops_shared += 1,
            Err(e) => tracing::warn!(error = %e, "a loop was not sent to the map's shard"),
        }
    }

    /// The loops the other shards sent: (merged, loop bytes).
    pub fn take_loops(&mut self) -> Vec<(bool, Vec<u8>)> {
        let mut out = Vec::new();
        self.mesh.take_notes(&mut |n| match n.split_first() {
            Some((&m, reply)) => out.push((m == 1, reply.to_vec())),
            None => tracing::warn!("an empty loop note refused"),
        });
        self.stats.loops_shared += out.len() as u64;
        self.stats.loops_dropped = self.mesh.notes_dropped();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// With any shards alive, every keyframe has exactly one owner among them, the
        /// first live shard of its list; it is stored on at least two live shards when two
        /// live, and shard 0 keeps a copy of every keyframe while it lives.
        #[test]
        fn each_keyframe_has_one_live_owner_and_a_replica(
            agent in 0u32..64, seq in 0u64..1_000_000, count in 1u32..6, dead in proptest::collection::btree_set(0u32..6, 0..3)
        ) {
            let id = KeyframeId { agent, seq };
            let alive: BTreeSet<u32> = (0..count).filter(|s| !dead.contains(s)).collect();
            let roles: Vec<(u32, Role)> = alive.iter().map(|&s| (s, role(id, s, count, &alive))).collect();
            let owners: Vec<u32> = roles.iter().filter(|r| r.1 == Role::Owner).map(|r| r.0).collect();
            if alive.is_empty() {
                prop_assert!(owners.is_empty());
            } else {
                let h = home(id, count);
                let first = (0..count).map(|k| (h + k) % count).find(|s| alive.contains(s));
                prop_assert_eq!(owners, vec![first.unwrap()]);
                let stored = roles.iter().filter(|r| r.1 != Role::Skip).count();
                prop_assert!(stored >= alive.len().min(2));
                if alive.contains(&0) {
                    prop_assert!(roles[0].1 != Role::Skip);
                }
            }
        }
    }

    /// The home spreads an agent's consecutive keyframes over the shards.
    #[test]
    fn consecutive_keyframes_spread_over_the_shards() {
        let mut per = [0usize; 3];
        for seq in 0..3000 {
            per[home(KeyframeId { agent: 2, seq }, 3) as usize] += 1;
        }
        assert!(per.iter().all(|&n| (900..1100).contains(&n)), "{per:?}");
    }

    /// A request or an answer cut short, or of an unknown kind, is refused with what was
    /// missing named.
    #[test]
    fn malformed_shard_messages_are_refused() {
        let id = KeyframeId { agent: 3, seq: 9 };
        let place = place_answer(1.5, id, b"kf");
        assert_eq!(read_place(&place).unwrap(), (1.5, id, &b"kf"[..]));
        assert!(read_place(&place[..10]).unwrap_err().to_string().contains("seq"));
        let dir = tempfile::tempdir().unwrap();
        let db = PlaceDb::open(&dir.path().join("p.redb")).unwrap();
        let keys = SharedKeys::default();
        let cfg = PlaceConfig::default();
        let mut n = 0;
        let request = nearest_request(id, &[0.0; KEY_DIM]);
        assert!(serve(&request, &keys, &db, &cfg, &mut |_| n += 1).is_ok());
        let short = serve(&request[..40], &keys, &db, &cfg, &mut |_| n += 1).unwrap_err();
        assert!(short.to_string().contains("key"), "{short}");
        let unknown = serve(&header(9), &keys, &db, &cfg, &mut |_| n += 1).unwrap_err();
        assert!(unknown.to_string().contains("unknown request kind 9"), "{unknown}");
        let mut newer = request.clone();
        newer[2] = SHARD_VERSION + 1;
        let err = serve(&newer, &keys, &db, &cfg, &mut |_| n += 1).unwrap_err();
        assert!(err.to_string().contains(&format!("version {}", SHARD_VERSION + 1)), "{err}");
        assert!(serve(b"XX\x01\x01", &keys, &db, &cfg, &mut |_| n += 1).unwrap_err().to_string().contains("magic"));
        assert_eq!(n, 0, "an empty index offers nothing");
    }
}
