//! Retrieval pre-filter: a rotation-invariant key per keyframe (statistics over the polar
//! rings of its latent) in a kd-tree (kiddo), returning the top-K candidates for the DYT
//! and the learned distance to re-rank.
//!
//! [`KeyIndex`] keeps one immutable kiddo tree per block of 512 keys (built when a block
//! fills) plus a linear scan of the rest, so a query can be restricted exactly to any
//! prefix `0..end` of the insertion order (the evaluation's "database = frames before
//! i - 50"), from `&self`, in parallel. kiddo's mutable tree is not used: its `add` fails
//! when a bucket fills with equal coordinates, common for keys with empty outer rings.

pub mod ringkey;

use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};

pub use ringkey::{KEY_DIM, RingKey, ring_key};

const BLOCK: usize = 512;

/// Keys of dimension `K` with exact prefix-restricted nearest-neighbour queries.
pub struct KeyIndex<const K: usize> {
    keys: Vec<[f32; K]>,
    blocks: Vec<Option<ImmutableKdTree<f32, K>>>,
}

impl<const K: usize> Default for KeyIndex<K> {
    fn default() -> Self {
        Self { keys: Vec::new(), blocks: Vec::new() }
    }
}

impl<const K: usize> KeyIndex<K> {
    /// An empty index.
    pub fn new() -> Self {
        Self::default()
    }

    /// Append a key; returns its index.
    pub fn add(&mut self, key: [f32; K]) -> usize {
        self.keys.push(key);
        let n = self.keys.len();
        if n.is_multiple_of(BLOCK) {
            // On a construction error that block is scanned linearly instead.
            self.blocks.push(ImmutableKdTree::new_from_slice(&self.keys[n - BLOCK..]).ok());
        }
        n - 1
    }

    /// Number of keys.
    pub fn len(&self) -> usize {
        self.keys.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    /// Full blocks that have a kd-tree (the others are scanned linearly).
    pub fn trees(&self) -> usize {
        self.blocks.iter().filter(|b| b.is_some()).count()
    }

    /// Key `i`.
    pub fn key(&self, i: usize) -> &[f32; K] {
        &self.keys[i]
    }

    /// The `k` keys among `0..end` nearest to `key` (exact; nearest first, ties by index).
    pub fn nearest(&self, key: &[f32; K], end: usize, k: usize) -> Vec<usize> {
        let end = end.min(self.keys.len());
        let Some(nk) = NonZeroUsize::new(k) else { return Vec::new() };
        let sq = |j: usize| -> f32 { key.iter().zip(&self.keys[j]).map(|(a, b)| (a - b) * (a - b)).sum() };
        let full = end / BLOCK;
        let mut found: Vec<(f32, usize)> = Vec::with_capacity((full + 1) * k + BLOCK);
        for (b, tree) in self.blocks[..full].iter().enumerate() {
            match tree {
                // Tree distances are recomputed with `sq` so that ties order the same everywhere.
                Some(t) => found.extend(
                    t.query(key)
                        .nearest_n::<SquaredEuclidean<f32>>(nk)
                        .execute()
                        .into_iter()
                        .map(|r| b * BLOCK + r.item as usize)
                        .map(|j| (sq(j), j)),
                ),
                None => found.extend((b * BLOCK..(b + 1) * BLOCK).map(|j| (sq(j), j))),
            }
        }
        found.extend((full * BLOCK..end).map(|j| (sq(j), j)));
        found.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        found.into_iter().take(k).map(|(_, j)| j).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Tree queries agree with brute force for every prefix, across block boundaries.
    #[test]
    fn nearest_matches_brute_force() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut idx = KeyIndex::<8>::new();
        let keys: Vec<[f32; 8]> = (0..1300).map(|_| std::array::from_fn(|_| rng.random_range(0.0..1.0))).collect();
        for k in &keys {
            idx.add(*k);
        }
        for end in [0, 10, 511, 512, 700, 1024, 1300] {
            let q: [f32; 8] = std::array::from_fn(|_| rng.random_range(0.0..1.0));
            let mut brute: Vec<(f32, usize)> =
                (0..end).map(|j| (keys[j].iter().zip(&q).map(|(a, b)| (a - b) * (a - b)).sum(), j)).collect();
            brute.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            let want: Vec<usize> = brute.into_iter().take(10).map(|x| x.1).collect();
            assert_eq!(idx.nearest(&q, end, 10), want, "prefix {end}");
        }
    }
}
