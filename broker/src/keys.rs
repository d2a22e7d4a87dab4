//! The place keys: which keyframes are places and their retrieval keys. They are shared
//! (behind a read-write lock) between the broker's loop, which adds places, and a shard's
//! server thread, which answers the other shards' nearest-place queries while the loop
//! searches.

use std::collections::HashMap;
use std::sync::{Arc, PoisonError, RwLock, RwLockReadGuard, RwLockWriteGuard};

use findernet::codec::reply::KeyframeId;
use findernet::index::{KEY_DIM, KeyIndex};

/// A retrieval key.
pub type Key = [f32; KEY_DIM];

/// The place keys, shared.
#[derive(Clone, Default)]
pub struct SharedKeys(Arc<RwLock<PlaceKeys>>);

impl SharedKeys {
    /// Read access (a writer that panicked leaves consistent keys: each write is one push).
    pub fn read(&self) -> RwLockReadGuard<'_, PlaceKeys> {
        self.0.read().unwrap_or_else(PoisonError::into_inner)
    }

    /// Write access.
    pub fn write(&self) -> RwLockWriteGuard<'_, PlaceKeys> {
        self.0.write().unwrap_or_else(PoisonError::into_inner)
    }
}

/// The places (keyframe ids) in the order indexed, and their keys.
#[derive(Default)]
pub struct PlaceKeys {
    places: Vec<KeyframeId>,
    index: KeyIndex<KEY_DIM>,
    by_id: HashMap<KeyframeId, usize>,
}

impl PlaceKeys {
    /// Places held.
    pub fn len(&self) -> usize {
        self.places.len()
    }

    /// Whether no place is held.
    pub fn is_empty(&self) -> bool {
        self.places.is_empty()
    }

    /// Whether keyframe `id` is a place.
    pub fn contains(&self, id: KeyframeId) -> bool {
        self.by_id.contains_key(&id)
    }

    /// Add place `id` with its key (a place already held is not added again).
    pub fn add(&mut self, id: KeyframeId, key: Key) {
        if self.contains(id) {
            return;
        }
        self.index.add(key);
        self.by_id.insert(id, self.places.len());
        self.places.push(id);
    }

    /// The `k` places nearest to `key` that may be a loop of keyframe `query` (an agent's
    /// own keyframes less than `own_recent` back are not), nearest first, with their squared
    /// key distances.
    pub fn nearest(&self, query: KeyframeId, key: &Key, k: usize, own_recent: u64) -> Vec<(f32, KeyframeId)> {
        let eligible = |j: usize| {
            let p = self.places[j];
            p.agent != query.agent || p.seq + own_recent <= query.seq
        };
        self.index
            .nearest_scored_where(key, self.index.len(), k, eligible)
            .into_iter()
            .map(|(d, j)| (d, self.places[j]))
            .collect()
    }

    /// Keep only the places `keep` accepts (the index is rebuilt); how many were dropped.
    pub fn retain(&mut self, keep: impl Fn(KeyframeId) -> bool) -> usize {
        let old = std::mem::take(self);
        for (j, id) in old.places.iter().enumerate() {
            if keep(*id) {
                self.add(*id, *old.index.key(j));
            }
        }
        old.len() - self.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn id(agent: u32, seq: u64) -> KeyframeId {
        KeyframeId { agent, seq }
    }

    fn key(v: f32) -> Key {
        std::array::from_fn(|i| if i == 0 { v } else { 0.0 })
    }

    /// Nearest first with squared distances, an agent's own recent keyframes left out, a
    /// place added twice held once, and `retain` drops exactly the places it refuses.
    #[test]
    fn nearest_eligible_places_and_retain() {
        let mut keys = PlaceKeys::default();
        for (a, s, v) in [(0, 0, 1.0), (1, 0, 2.0), (0, 90, 0.5), (2, 3, 4.0)] {
            keys.add(id(a, s), key(v));
        }
        keys.add(id(1, 0), key(9.0));
        assert_eq!(keys.len(), 4);
        let got = keys.nearest(id(0, 100), &key(0.0), 3, 50);
        assert_eq!(got, vec![(1.0, id(0, 0)), (4.0, id(1, 0)), (16.0, id(2, 3))], "(0, 90) is too recent");
        assert_eq!(keys.retain(|p| p.agent != 1), 1);
        assert!(!keys.contains(id(1, 0)) && keys.contains(id(2, 3)));
        let got = keys.nearest(id(5, 0), &key(0.0), 2, 50);
        assert_eq!(got, vec![(0.25, id(0, 90)), (1.0, id(0, 0))]);
    }
}
