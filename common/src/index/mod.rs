//! Retrieval pre-filter: a rotation-invariant key per keyframe (statistics over the polar
//! rings of its latent), returning the top-K candidates for the DYT and the learned distance
//! to re-rank.
//!
//! [`KeyIndex`] searches exactly, by a scan of every key: on the broker's distinct places a
//! kd-tree does not prune in this many dimensions (at 20,000 realistic keys, kiddo's tree
//! took 0.62 ms a query for 5 neighbours against 0.65 ms for a plain scan), and a scan can
//! be restricted to any prefix `0..end` of the insertion order (the evaluation's "database
//! = frames before i - 50") and to the keys a predicate keeps. The distance is summed in
//! eight lanes, which the compiler vectorises; large indexes are scanned on rayon's threads.

pub mod ringkey;

use rayon::prelude::*;

pub use ringkey::{KEY_DIM, RingKey, ring_key};

/// Keys scanned by one thread: indexes up to this size are scanned on the calling thread.
const CHUNK: usize = 16_384;

/// Keys of dimension `K` with exact prefix-restricted nearest-neighbour queries.
#[derive(Default)]
pub struct KeyIndex<const K: usize> {
    keys: Vec<[f32; K]>,
}

/// Squared Euclidean distance, summed in eight lanes and then in a fixed order: every query
/// uses this one function, so equal keys tie the same way everywhere.
fn squared<const K: usize>(a: &[f32; K], b: &[f32; K]) -> f32 {
    let mut lanes = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let rest: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| (x - y) * (x - y)).sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            let d = x[l] - y[l];
            lanes[l] += d * d;
        }
    }
    lanes.iter().sum::<f32>() + rest
}

/// Keep the `k` best `(distance, index)` pairs in `top`, sorted (ties by index).
fn offer(top: &mut Vec<(f32, usize)>, k: usize, d: f32, j: usize) {
    let better = |x: &(f32, usize)| x.0.total_cmp(&d).then(x.1.cmp(&j)).is_lt();
    if top.len() == k && top.last().is_some_and(&better) {
        return;
    }
    let at = top.partition_point(better);
    top.insert(at, (d, j));
    top.truncate(k);
}

impl<const K: usize> KeyIndex<K> {
    /// An empty index.
    pub fn new() -> Self {
        Self::default()
    }

    /// Append a key; returns its index.
    pub fn add(&mut self, key: [f32; K]) -> usize {
        self.keys.push(key);
        self.keys.len() - 1
    }

    /// Number of keys.
    pub fn len(&self) -> usize {
        self.keys.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    /// Key `i`.
    pub fn key(&self, i: usize) -> &[f32; K] {
        &self.keys[i]
    }

    /// The `k` keys among `0..end` nearest to `key` (exact; nearest first, ties by index).
    pub fn nearest(&self, key: &[f32; K], end: usize, k: usize) -> Vec<usize> {
        self.nearest_where(key, end, k, |_| true)
    }

    /// The `k` keys among `0..end` that `keep` accepts nearest to `key` (exact; nearest
    /// first, ties by index). `keep` is asked only of keys near enough to enter the result.
    pub fn nearest_where(
        &self,
        key: &[f32; K],
        end: usize,
        k: usize,
        keep: impl Fn(usize) -> bool + Sync,
    ) -> Vec<usize> {
        let end = end.min(self.keys.len());
        if k == 0 {
            return Vec::new();
        }
        let scan = |from: usize, to: usize| {
            let mut top = Vec::with_capacity(k + 1);
            for (j, other) in self.keys[from..to].iter().enumerate().map(|(o, x)| (from + o, x)) {
                let d = squared(key, other);
                let enters = top.len() < k || top.last().is_some_and(|w: &(f32, usize)| d < w.0);
                if enters && keep(j) {
                    offer(&mut top, k, d, j);
                }
            }
            top
        };
        let mut found = if end <= CHUNK {
            scan(0, end)
        } else {
            (0..end.div_ceil(CHUNK))
                .into_par_iter()
                .flat_map_iter(|c| scan(c * CHUNK, ((c + 1) * CHUNK).min(end)))
                .collect()
        };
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

    /// Past one thread's share (the scan split over rayon's threads) and with a predicate,
    /// the result is the brute-force one: the nearest kept keys of the prefix, ties by index.
    #[test]
    fn a_parallel_filtered_scan_matches_brute_force() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut idx = KeyIndex::<KEY_DIM>::new();
        // Coarse values, so that many distances tie exactly.
        let keys: Vec<[f32; KEY_DIM]> =
            (0..2 * CHUNK + 700).map(|_| std::array::from_fn(|_| f32::from(rng.random_range(0u8..4)))).collect();
        for k in &keys {
            idx.add(*k);
        }
        let keep = |j: usize| j % 3 != 1;
        for end in [100, CHUNK, CHUNK + 1, keys.len()] {
            let q: [f32; KEY_DIM] = std::array::from_fn(|_| f32::from(rng.random_range(0u8..4)));
            let mut brute: Vec<(f32, usize)> =
                (0..end).filter(|&j| keep(j)).map(|j| (squared(&q, &keys[j]), j)).collect();
            brute.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            let want: Vec<usize> = brute.into_iter().take(7).map(|x| x.1).collect();
            assert_eq!(idx.nearest_where(&q, end, 7, keep), want, "prefix {end}");
        }
        assert!(idx.nearest(idx.key(3), keys.len(), 0).is_empty());
    }
}
