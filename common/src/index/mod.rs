//! Retrieval pre-filter: a rotation-invariant key per keyframe (statistics over the polar
//! rings of its latent), returning the top-K candidates for the DYT and the learned distance
//! to re-rank.
//!
//! [`KeyIndex`] searches exactly, by a scan of every key: on the broker's distinct places a
//! kd-tree does not prune in this many dimensions (at 20,000 realistic keys, kiddo's tree
//! took 0.62 ms a query for 5 neighbours against 0.65 ms for a plain scan), and a scan can
//! be restricted to any prefix `0..end` of the insertion order (the evaluation's "database
//! = frames before i - 50") and to the keys a predicate keeps. The distance is summed in
//! eight lanes, which the compiler vectorises, and the scan is compiled for the vector unit
//! the machine has, chosen at run time (pulp's `Arch`: AVX2 on most x86-64 CPUs, the
//! portable build's SSE2 otherwise); indexes past 131,072 keys are scanned on rayon's
//! threads.
//!
//! From [`SKETCH_FROM`] keys on, each key also has a [`sketch`] of a few values whose
//! distance bounds the key distance from below. The scan computes the bounds of eight keys
//! at a time in vector lanes and a full distance only where the bound could still enter
//! the result, so the result stays exactly that of the plain scan.

pub mod ringkey;
pub mod sketch;

use pulp::{Arch, Simd, WithSimd};
use rayon::prelude::*;

pub use ringkey::{KEY_DIM, RingKey, ring_key};
use sketch::{LANES, SketchBlocks, SketchQuery, Sketcher};

/// Keys scanned by one thread: indexes up to this size are scanned on the calling thread.
/// In the broker's search, between model calls, waking rayon's threads cost more than they
/// saved at 100,000 sketched keys: in runs of `cargo bench --workspace --bench query` during
/// the change, the pre-filter took 0.72-0.84 ms split over two threads against about 0.6 ms
/// on one, though the index alone, back to back, was faster split.
const CHUNK: usize = 1 << 17;

/// The index sketches its keys once it holds this many, and fits the sketch's axes again
/// each time it has grown four times.
pub const SKETCH_FROM: usize = 4096;

/// Keys of dimension `K` with exact prefix-restricted nearest-neighbour queries.
#[derive(Default)]
pub struct KeyIndex<const K: usize> {
    keys: Vec<[f32; K]>,
    sketcher: Option<Sketcher<K>>,
    /// The sketch of every key, once `sketcher` is fitted.
    sketches: SketchBlocks,
    /// Never sketch: every query computes every distance ([`KeyIndex::plain`]).
    plain: bool,
}

/// Whether the axes are fitted when the index reaches `n` keys: at `SKETCH_FROM` and at
/// every fourfold growth after it.
fn refit_at(n: usize) -> bool {
    n >= SKETCH_FROM && n.is_power_of_two() && (n / SKETCH_FROM).trailing_zeros().is_multiple_of(2)
}

/// Squared Euclidean distance, summed in eight lanes and then in a fixed order: every query
/// uses this one function, so equal keys tie the same way everywhere.
#[inline(always)]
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

/// Squared length.
#[cfg(test)]
fn norm2<const K: usize>(a: &[f32; K]) -> f32 {
    a.iter().map(|v| v * v).sum()
}

/// The distance a key must beat to enter `top` (sorted, at most `k` long): the last one's
/// once `top` is full, infinity before.
#[inline(always)]
fn worst(top: &[(f32, usize)], k: usize) -> f32 {
    if top.len() == k { top.last().map_or(f32::INFINITY, |w| w.0) } else { f32::INFINITY }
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

    /// An empty index that never sketches its keys: every query computes every full
    /// distance (the baseline the sketches are measured against; same results).
    pub fn plain() -> Self {
        Self { plain: true, ..Self::default() }
    }

    /// Append a key; returns its index.
    pub fn add(&mut self, key: [f32; K]) -> usize {
        self.keys.push(key);
        if !self.plain && refit_at(self.keys.len()) {
            let sketcher = Sketcher::fit(&self.keys);
            self.sketches = SketchBlocks::default();
            let stored: Vec<_> = self.keys.par_iter().map(|k| sketcher.stored(k)).collect();
            for s in &stored {
                self.sketches.push(s);
            }
            self.sketcher = Some(sketcher);
        } else if let Some(sketcher) = &self.sketcher {
            self.sketches.push(&sketcher.stored(&key));
        }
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
        self.scan(key, end, k, &keep).0
    }

    /// [`Self::nearest`] with the scan compiled for the baseline x86-64 vector unit (SSE2)
    /// whatever the CPU has: the same result, the baseline the run-time choice is measured
    /// against (`cargo bench --workspace --bench index`).
    pub fn nearest_portable(&self, key: &[f32; K], end: usize, k: usize) -> Vec<usize> {
        self.scored_on(Arch::Scalar, key, end, k, &|_| true).0.into_iter().map(|(_, j)| j).collect()
    }

    /// [`Self::nearest_where`] with each key's squared distance to `key`.
    pub fn nearest_scored_where(
        &self,
        key: &[f32; K],
        end: usize,
        k: usize,
        keep: impl Fn(usize) -> bool + Sync,
    ) -> Vec<(f32, usize)> {
        self.scored(key, end, k, &keep).0
    }

    /// [`Self::nearest_where`], and how many full-length distances the scan computed.
    fn scan(
        &self,
        key: &[f32; K],
        end: usize,
        k: usize,
        keep: &(impl Fn(usize) -> bool + Sync),
    ) -> (Vec<usize>, usize) {
        let (found, full) = self.scored(key, end, k, keep);
        (found.into_iter().map(|(_, j)| j).collect(), full)
    }

    /// The nearest kept keys with their squared distances, and how many full-length
    /// distances the scan computed.
    fn scored(
        &self,
        key: &[f32; K],
        end: usize,
        k: usize,
        keep: &(impl Fn(usize) -> bool + Sync),
    ) -> (Vec<(f32, usize)>, usize) {
        self.scored_on(Arch::new(), key, end, k, keep)
    }

    /// [`Self::scored`] with the scan compiled for `arch` (the machine's widest vector
    /// unit, or [`Arch::Scalar`], the portable code; both give the same result).
    fn scored_on(
        &self,
        arch: Arch,
        key: &[f32; K],
        end: usize,
        k: usize,
        keep: &(impl Fn(usize) -> bool + Sync),
    ) -> (Vec<(f32, usize)>, usize) {
        let end = end.min(self.keys.len());
        if k == 0 {
            return (Vec::new(), 0);
        }
        // A query with a non-finite value is not bounded: every distance is computed.
        let bound =
            self.sketcher.as_ref().filter(|_| key.iter().all(|v| v.is_finite())).map(|s| s.query(key, &self.sketches));
        let scan = |from: usize, to: usize| {
            arch.dispatch(RangeScan { index: self, key, bound: bound.as_ref(), from, to, k, keep })
        };
        let (mut found, full) = if end <= CHUNK {
            scan(0, end)
        } else {
            (0..end.div_ceil(CHUNK)).into_par_iter().map(|c| scan(c * CHUNK, ((c + 1) * CHUNK).min(end))).reduce(
                || (Vec::new(), 0),
                |(mut a, n), (b, m)| {
                    a.extend(b);
                    (a, n + m)
                },
            )
        };
        found.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        found.truncate(k);
        (found, full)
    }
}

/// One thread's part of a query: the nearest kept keys among `from..to` (bounded by their
/// sketches when `bound` is given), and how many full distances that took. Run through
/// [`Arch::dispatch`], so the scan is compiled for the machine's vector unit (AVX2 and FMA
/// where the CPU has them: eight lanes of f32 in one register, twice SSE2's). No
/// floating-point operation is fused or reordered by that, so the distances, and the
/// result, are the portable code's to the bit.
struct RangeScan<'a, const K: usize, F> {
    index: &'a KeyIndex<K>,
    key: &'a [f32; K],
    bound: Option<&'a SketchQuery>,
    from: usize,
    to: usize,
    k: usize,
    keep: &'a F,
}

impl<const K: usize, F: Fn(usize) -> bool> WithSimd for RangeScan<'_, K, F> {
    type Output = (Vec<(f32, usize)>, usize);

    #[inline(always)]
    fn with_simd<S: Simd>(self, _: S) -> Self::Output {
        let Self { index, key, bound, from, to, k, keep } = self;
        let mut top: Vec<(f32, usize)> = Vec::with_capacity(k + 1);
        let mut full = 0;
        let mut visit = |j: usize, top: &mut Vec<(f32, usize)>| {
            full += 1;
            let d = squared(key, &index.keys[j]);
            let enters = top.len() < k || top.last().is_some_and(|w: &(f32, usize)| d < w.0);
            if enters && keep(j) {
                offer(top, k, d, j);
            }
        };
        match bound {
            None => (from..to).for_each(|j| visit(j, &mut top)),
            // `from` is a multiple of CHUNK, so of LANES: blocks start at `from`.
            Some(q) => {
                for b in from / LANES..to.div_ceil(LANES) {
                    let may = q.may_beat(index.sketches.block(b), worst(&top, k));
                    if may == 0 {
                        continue;
                    }
                    for lane in (0..LANES).filter(|&l| (may >> l) & 1 == 1) {
                        let j = b * LANES + lane;
                        if j < to {
                            visit(j, &mut top);
                        }
                    }
                }
            }
        }
        (top, full)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Plain scans of a small index (no sketches yet) agree with brute force for every prefix.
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
            brute.truncate(10);
            let want: Vec<usize> = brute.iter().map(|x| x.1).collect();
            assert_eq!(idx.nearest(&q, end, 10), want, "prefix {end}");
            // The scored scan gives the same keys with their squared distances.
            let scored = idx.nearest_scored_where(&q, end, 10, |_| true);
            assert_eq!(scored.iter().map(|x| x.1).collect::<Vec<_>>(), want, "prefix {end}");
            for ((d, _), (b, _)) in scored.iter().zip(&brute) {
                assert!((d - b).abs() <= 1e-5 * b.max(1.0), "prefix {end}: {d} against {b}");
            }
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

    /// Unit keys near a 5-dimensional subspace, as ring keys are: the sketches skip most full
    /// distances there, and the result is still the brute-force one. Queried while the index
    /// grows (before the first fit, after it, after the refit at 16,384 keys), for prefixes
    /// that end inside a block of eight, for fresh keys, for the key just past the prefix
    /// (it must not leak in) and with a predicate.
    #[test]
    fn sketched_scans_of_structured_keys_match_brute_force() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let basis: Vec<[f32; KEY_DIM]> = (0..5).map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0))).collect();
        let make = |rng: &mut rand_chacha::ChaCha8Rng| -> [f32; KEY_DIM] {
            let w: Vec<f32> = (0..5).map(|_| rng.random_range(-1.0..1.0)).collect();
            let mut key: [f32; KEY_DIM] = std::array::from_fn(|i| {
                (0..5).map(|b| w[b] * basis[b][i]).sum::<f32>() + rng.random_range(-0.01..0.01)
            });
            let n = norm2(&key).sqrt();
            key.iter_mut().for_each(|v| *v /= n);
            key
        };
        let keys: Vec<[f32; KEY_DIM]> = (0..4 * SKETCH_FROM + 3000).map(|_| make(&mut rng)).collect();
        let mut idx = KeyIndex::<KEY_DIM>::new();
        let keep = |j: usize| j.is_multiple_of(2);
        let mut added = 0;
        // The last key is never added: it is the key just past the last prefix.
        for size in [SKETCH_FROM - 1, SKETCH_FROM, 9001, 4 * SKETCH_FROM, keys.len() - 1] {
            for k in &keys[added..size] {
                idx.add(*k);
            }
            added = size;
            assert_eq!(idx.sketcher.is_some(), size >= SKETCH_FROM);
            for end in [size, size - 5] {
                for q in [make(&mut rng), keys[end], keys[end / 3]] {
                    let mut brute: Vec<(f32, usize)> =
                        (0..end).filter(|&j| keep(j)).map(|j| (squared(&q, &keys[j]), j)).collect();
                    brute.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                    let want: Vec<usize> = brute.into_iter().take(5).map(|x| x.1).collect();
                    let (got, full) = idx.scan(&q, end, 5, &keep);
                    assert_eq!(got, want, "index of {size}, prefix {end}");
                    if size >= SKETCH_FROM {
                        assert!(full * 4 < end, "{full} full distances of {end}");
                    }
                }
            }
        }
    }

    /// The scan compiled for the machine's vector unit and the portable scan give the same
    /// neighbours with the same squared distances to the bit and the same count of full
    /// distances, sketched and plain. (Where the CPU has no AVX2, both are the portable one.)
    #[test]
    fn the_vector_unit_scan_is_the_portable_one_to_the_bit() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
        let (mut sketched, mut plain) = (KeyIndex::<KEY_DIM>::new(), KeyIndex::<KEY_DIM>::plain());
        let basis: Vec<[f32; KEY_DIM]> = (0..3).map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0))).collect();
        for _ in 0..2 * SKETCH_FROM + 5 {
            let w: [f32; 3] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            let key =
                std::array::from_fn(|i| (0..3).map(|b| w[b] * basis[b][i]).sum::<f32>() + rng.random_range(0.0..0.05));
            sketched.add(key);
            plain.add(key);
        }
        let keep = |j: usize| j % 5 != 2;
        for q in 0..20 {
            let key =
                if q % 2 == 0 { *plain.key(q * 400) } else { std::array::from_fn(|_| rng.random_range(-0.5..0.5)) };
            for index in [&sketched, &plain] {
                let end = index.len() - q;
                let fast = index.scored_on(Arch::new(), &key, end, 6, &keep);
                let portable = index.scored_on(Arch::Scalar, &key, end, 6, &keep);
                assert_eq!(fast.1, portable.1, "full distances, query {q}");
                let bits = |v: &[(f32, usize)]| v.iter().map(|(d, j)| (d.to_bits(), *j)).collect::<Vec<_>>();
                assert_eq!(bits(&fast.0), bits(&portable.0), "query {q}");
            }
        }
    }

    /// A key or a query with a non-finite value gives the plain scan's answer.
    #[test]
    fn non_finite_keys_and_queries_are_answered_as_by_the_plain_scan() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let (mut sketched, mut plain) = (KeyIndex::<KEY_DIM>::new(), KeyIndex::<KEY_DIM>::plain());
        for j in 0..SKETCH_FROM + 100 {
            let mut key: [f32; KEY_DIM] = std::array::from_fn(|_| rng.random_range(0.0..1.0));
            if j % 1000 == 7 {
                key[4] = f32::NAN;
            }
            sketched.add(key);
            plain.add(key);
        }
        let mut fresh: [f32; KEY_DIM] = std::array::from_fn(|_| rng.random_range(0.0..1.0));
        for q in [*plain.key(10), *plain.key(1007), fresh] {
            assert_eq!(sketched.nearest(&q, plain.len(), 5), plain.nearest(&q, plain.len(), 5));
        }
        fresh[0] = f32::INFINITY;
        assert_eq!(sketched.nearest(&fresh, plain.len(), 5), plain.nearest(&fresh, plain.len(), 5));
    }
}
