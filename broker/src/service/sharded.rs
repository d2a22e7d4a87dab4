//! The broker's part in a set of shards: joining (the keyframes it owns that others
//! accepted while it was away), which places it indexes as the live set changes, and the
//! loops the other shards send to shard 0's map.

use std::collections::BTreeSet;
use std::io::Write;
use std::time::Instant;

use findernet::codec::reply::KeyframeId;
use findernet::codec::{Keyframe, LoopReply};
use findernet_link::BrokerLink;

use super::{Broker, BrokerError, loop_json};
use crate::db::Merged;
use crate::shard::{Role, Shards};

impl<L: BrokerLink> Broker<L> {
    /// Share the place database with the other shards of `shards`: wait for them, take
    /// the keyframes this shard owns that only they hold, and index exactly the places
    /// this shard owns.
    pub fn with_shards(mut self, shards: Shards) -> Result<Self, BrokerError> {
        if !shards.wait_for_all() {
            tracing::warn!(alive = ?shards.mesh_alive(), "not every shard came: starting with those alive");
        }
        let missing: Vec<(KeyframeId, Vec<u8>)> = shards
            .homed_elsewhere()
            .into_iter()
            .filter(|(id, _)| !self.db.contains(id.agent, id.seq).unwrap_or(false))
            .filter(|(id, bytes)| Keyframe::decode(bytes).is_ok_and(|k| (k.agent, k.seq) == (id.agent, id.seq)))
            .collect();
        let rows: Vec<(u32, u64, &[u8])> = missing.iter().map(|(id, b)| (id.agent, id.seq, b.as_slice())).collect();
        self.db.insert_keyframes(&rows)?;
        let mut shards = shards;
        shards.stats.synced = rows.len() as u64;
        tracing::info!(shard = shards.me(), synced = rows.len(), "joined the shards");
        self.shards = Some(shards);
        self.reassign()?;
        // What the first assignment indexed or dropped is the start, not a change of owner
        // or of the live set.
        if let Some(s) = self.shards.as_mut() {
            (s.stats.taken_over, s.stats.handed_back, s.stats.membership_changes) = (0, 0, 0);
        }
        Ok(self)
    }

    /// React to shards coming and going, and file the loops the others found (shard 0).
    pub(super) fn shard_upkeep(&mut self) -> Result<(), BrokerError> {
        let Some(s) = self.shards.as_mut() else { return Ok(()) };
        let changed = s.changed();
        let loops = if s.me() == 0 { s.take_loops() } else { Vec::new() };
        if changed {
            // A shard that died left its shared-memory ports behind: remove them, or the
            // agents' sends wait on its full queue.
            self.link.maintain();
            self.reassign()?;
        }
        self.file_shared_loops(loops)
    }

    /// Index exactly the stored keyframes this shard owns among the live shards.
    fn reassign(&mut self) -> Result<(), BrokerError> {
        let Some(s) = self.shards.as_mut() else { return Ok(()) };
        let alive: BTreeSet<u32> = s.alive();
        let owned = |id: KeyframeId| s.role_among(id, &alive) == Role::Owner;
        let dropped = self.places.retain(owned);
        let merged = self.db.merged()?;
        let mut taken = 0u64;
        for (agent, seq, bytes) in self.db.keyframes()? {
            let id = KeyframeId { agent, seq };
            if !owned(id) || self.places.contains(id) || merged.contains(&(agent, seq)) {
                continue;
            }
            match Keyframe::decode(&bytes) {
                Ok(kf) if self.places.fits(&kf) => {
                    self.places.insert(id, &kf, None);
                    taken += 1;
                }
                _ => tracing::error!(agent, seq, "a stored keyframe does not decode or fit the model"),
            }
        }
        s.stats.membership_changes += 1;
        s.stats.taken_over += taken;
        s.stats.handed_back += dropped as u64;
        self.stats.places = self.places.len() as u64;
        tracing::info!(alive = ?alive, places = self.places.len(), taken, dropped, "shard places reassigned");
        Ok(())
    }

    /// Store the loops other shards found (one durable commit), and give them to the map.
    fn file_shared_loops(&mut self, loops: Vec<(bool, Vec<u8>)>) -> Result<(), BrokerError> {
        let mut replies: Vec<(LoopReply, bool, Vec<u8>)> = Vec::new();
        for (merged, bytes) in loops {
            match LoopReply::decode(&bytes) {
                Ok(r) => replies.push((r, merged, bytes)),
                Err(e) => tracing::warn!(error = %e, "a shard's loop refused"),
            }
        }
        if replies.is_empty() {
            return Ok(());
        }
        let first = self.next_loop;
        let rows: Vec<(u64, &[u8], Option<Merged>)> = replies
            .iter()
            .enumerate()
            .map(|(k, (r, merged, bytes))| {
                let (q, m) = (r.query, r.matched);
                (first + k as u64, bytes.as_slice(), merged.then_some(((q.agent, q.seq), (m.agent, m.seq))))
            })
            .collect();
        let t = Instant::now();
        self.db.insert_loops(&rows)?;
        self.stats.search.commit_ms += t.elapsed().as_secs_f64() * 1e3;
        self.next_loop += replies.len() as u64;
        for (reply, _, _) in &replies {
            if let Some(map) = &self.map {
                map.add_loop(reply);
            }
            if let Some(log) = &mut self.loop_log {
                writeln!(log, "{}", loop_json(reply))?;
            }
        }
        Ok(())
    }
}
