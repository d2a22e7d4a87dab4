//! A short sketch of each key whose distances bound the keys' distances from below, so that
//! an exact scan can skip most of the full-length distances.
//!
//! The sketch of a key `x` is its coordinates along the leading principal axes of the keys
//! (`P (x - mean)`), followed by the length of the rest (`|Q (x - mean)|`, where
//! `Q = I - P^T P`). Because `|z|^2 = |P z|^2 + |Q z|^2` and `| |Qa| - |Qb| | <= |Q (a - b)|`,
//! the distance of two sketches is at most the distance of their keys, for any orthonormal
//! axes. The axes only decide how tight the bound is, never the result.
//!
//! Stored sketches are quantised to one byte per value, and each keeps the exact length of
//! its quantisation error `e`: by the triangle inequality the distance from a query's exact
//! sketch to the stored one, less `e`, still bounds the key distance from below. A sketch
//! then takes 12 bytes against a key's 192, and a scan of 100,000 of them stays in cache.

use nalgebra::{DMatrix, SymmetricEigen};

/// Values in a sketch: `SKETCH - 1` principal coordinates and the residual length.
pub const SKETCH: usize = 8;

/// Keys sampled to fit the axes (evenly spaced over the index).
const FIT_SAMPLE: usize = 16_384;

/// Rounding slack of a bound per unit of the magnitudes involved (the keys, the mean and
/// the sketches): f32 sums, square roots and dequantisation round by less than this.
const SLACK: f32 = 1e-5;

/// The mean and leading principal axes of a set of keys of dimension `K`, and the range
/// each sketch value is quantised over.
#[derive(Clone, Debug)]
pub struct Sketcher<const K: usize> {
    mean: [f32; K],
    /// Length of `mean` (scales the rounding slack).
    mean_norm: f32,
    axes: [[f32; K]; SKETCH - 1],
    /// Value of code 0, per sketch value.
    lo: [f32; SKETCH],
    /// Value step per code, per sketch value.
    step: [f32; SKETCH],
}

impl<const K: usize> Sketcher<K> {
    /// The mean and the `SKETCH - 1` leading principal axes of `keys` (at most
    /// [`FIT_SAMPLE`] of them, evenly spaced, are used; keys with a non-finite value are
    /// left out), and the range of their sketches. Needs keys of at least `SKETCH - 1`
    /// dimensions.
    pub fn fit(keys: &[[f32; K]]) -> Self {
        assert!(K >= SKETCH - 1, "keys of at least SKETCH - 1 dimensions");
        let step = keys.len().div_ceil(FIT_SAMPLE).max(1);
        let sample: Vec<&[f32; K]> = keys.iter().step_by(step).filter(|k| k.iter().all(|v| v.is_finite())).collect();
        let n = sample.len().max(1) as f64;
        let mut mean = [0f64; K];
        for key in &sample {
            for (m, v) in mean.iter_mut().zip(key.iter()) {
                *m += f64::from(*v) / n;
            }
        }
        let mut cov = DMatrix::<f64>::zeros(K, K);
        for key in &sample {
            let c: Vec<f64> = key.iter().zip(&mean).map(|(v, m)| f64::from(*v) - m).collect();
            for i in 0..K {
                for j in i..K {
                    cov[(i, j)] += c[i] * c[j] / n;
                }
            }
        }
        cov.fill_lower_triangle_with_upper_triangle();
        let eigen = SymmetricEigen::new(cov);
        let mut order: Vec<usize> = (0..K).collect();
        order.sort_by(|&a, &b| eigen.eigenvalues[b].total_cmp(&eigen.eigenvalues[a]));
        let axes = std::array::from_fn(|a| {
            let col = eigen.eigenvectors.column(order[a]);
            std::array::from_fn(|i| col[i] as f32)
        });
        let mean = mean.map(|m| m as f32);
        let mean_norm = norm(&mean);
        let mut sketcher = Self { mean, mean_norm, axes, lo: [0.0; SKETCH], step: [1.0; SKETCH] };
        // The sample's range, a tenth wider on each side; values outside are clamped (their
        // larger error is in their `e`).
        let sketches: Vec<[f32; SKETCH]> = sample.iter().map(|k| sketcher.sketch(k)).collect();
        for v in 0..SKETCH {
            // From 0: an empty sample (no finite key) still gives a finite range.
            let (min, max) = sketches.iter().fold((0.0f32, 0.0f32), |(a, b), s| (a.min(s[v]), b.max(s[v])));
            let margin = 0.1 * (max - min) + 1e-6;
            sketcher.lo[v] = min - margin;
            sketcher.step[v] = (max - min + 2.0 * margin) / 255.0;
        }
        sketcher
    }

    /// The exact sketch of `key`.
    pub fn sketch(&self, key: &[f32; K]) -> [f32; SKETCH] {
        let mut rest: [f32; K] = std::array::from_fn(|i| key[i] - self.mean[i]);
        let mut out = [0f32; SKETCH];
        for (o, axis) in out.iter_mut().zip(&self.axes) {
            *o = axis.iter().zip(&rest).map(|(a, c)| a * c).sum();
        }
        for (o, axis) in out.iter().zip(&self.axes) {
            for (r, a) in rest.iter_mut().zip(axis) {
                *r -= o * a;
            }
        }
        out[SKETCH - 1] = norm(&rest);
        out
    }

    /// The stored form of `key`'s sketch. A key with a non-finite value gets an infinite
    /// error: its bound never skips it, so the scan treats it as the plain scan does.
    pub fn stored(&self, key: &[f32; K]) -> StoredSketch {
        let exact = self.sketch(key);
        if !exact.iter().all(|v| v.is_finite()) {
            return StoredSketch { codes: [0; SKETCH], error: f32::INFINITY, scale: 0.0 };
        }
        let codes: [u8; SKETCH] =
            std::array::from_fn(|v| ((exact[v] - self.lo[v]) / self.step[v]).round().clamp(0.0, 255.0) as u8);
        let error = (0..SKETCH).map(|v| (self.value(v, codes[v]) - exact[v]).powi(2)).sum::<f32>().sqrt();
        if !error.is_finite() {
            return StoredSketch { codes, error: f32::INFINITY, scale: 0.0 };
        }
        StoredSketch { codes, error, scale: norm(&exact) + norm(key) + error }
    }

    /// The value code `c` stands for in sketch value `v`.
    fn value(&self, v: usize, c: u8) -> f32 {
        self.lo[v] + self.step[v] * f32::from(c)
    }

    /// A query against stored sketches: its exact sketch, and the rounding slack of its
    /// bounds against `blocks`.
    pub fn query(&self, key: &[f32; K], blocks: &SketchBlocks) -> SketchQuery {
        let exact = self.sketch(key);
        let scale = norm(&exact) + norm(key) + self.mean_norm + blocks.max_scale + 1.0;
        SketchQuery { offset: std::array::from_fn(|v| exact[v] - self.lo[v]), step: self.step, slack: SLACK * scale }
    }
}

/// Euclidean length.
fn norm(v: &[f32]) -> f32 {
    v.iter().map(|x| x * x).sum::<f32>().sqrt()
}

/// A key's sketch as the index stores it ([`Sketcher::stored`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StoredSketch {
    /// One code per sketch value.
    codes: [u8; SKETCH],
    /// Length of the difference between the values the codes stand for and the exact sketch.
    error: f32,
    /// The magnitudes the sketch was computed from (the key's and the sketch's lengths).
    scale: f32,
}

/// A query's sketch made ready for [`SketchQuery::may_beat`].
#[derive(Clone, Debug)]
pub struct SketchQuery {
    /// The exact sketch less each value's `lo`.
    offset: [f32; SKETCH],
    step: [f32; SKETCH],
    slack: f32,
}

/// Keys per [`SketchBlock`].
pub const LANES: usize = 8;

/// The stored sketches of `LANES` consecutive keys, value by value (`codes[v][lane]`),
/// so that the bounds of a block are computed in vector lanes.
#[derive(Clone, Copy, Debug)]
pub struct SketchBlock {
    codes: [[u8; LANES]; SKETCH],
    error: [f32; LANES],
}

/// Stored sketches in blocks of [`LANES`] keys (the last block padded).
#[derive(Clone, Debug, Default)]
pub struct SketchBlocks {
    blocks: Vec<SketchBlock>,
    len: usize,
    /// The largest scale of a finite stored sketch (scales the slack).
    max_scale: f32,
}

impl SketchBlocks {
    /// Append the stored sketch of the next key.
    pub fn push(&mut self, &StoredSketch { codes, error, scale }: &StoredSketch) {
        let lane = self.len % LANES;
        if lane == 0 {
            self.blocks.push(SketchBlock { codes: [[0; LANES]; SKETCH], error: [0.0; LANES] });
        }
        let block = self.blocks.last_mut().expect("a block was pushed");
        for (values, c) in block.codes.iter_mut().zip(codes) {
            values[lane] = c;
        }
        block.error[lane] = error;
        self.max_scale = self.max_scale.max(scale);
        self.len += 1;
    }

    /// Sketches held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether none is held.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Block `b` (keys `b * LANES ..`).
    #[inline(always)]
    pub fn block(&self, b: usize) -> &SketchBlock {
        &self.blocks[b]
    }
}

impl SketchQuery {
    /// The squared distance from the query's exact sketch to each stored sketch of `block`
    /// (summed in two halves, even and odd values, so that the additions of a block do not
    /// wait for each other in one long chain).
    #[inline(always)]
    fn block_squared(&self, block: &SketchBlock) -> [f32; LANES] {
        let mut halves = [[0f32; LANES]; 2];
        for v in 0..SKETCH {
            let (codes, off, step) = (&block.codes[v], self.offset[v], self.step[v]);
            let acc = &mut halves[v % 2];
            for l in 0..LANES {
                let d = f32::from(codes[l]) * step - off;
                acc[l] += d * d;
            }
        }
        std::array::from_fn(|l| halves[0][l] + halves[1][l])
    }

    /// For each key of `block`, a number at most its key's distance (not squared) from
    /// the query (it can be negative).
    #[cfg(test)]
    pub fn lower_bounds(&self, block: &SketchBlock) -> [f32; LANES] {
        let acc = self.block_squared(block);
        std::array::from_fn(|l| acc[l].sqrt() - block.error[l] - self.slack)
    }

    /// Which keys of `block` have a lower bound that, squared, can be at most `beat` (a
    /// squared distance; infinity keeps every key): bit `l` for lane `l`. The same test as
    /// on [`Self::lower_bounds`], without a square root per key, and a mask rather than an
    /// array so that a block none of whose keys can enter is one comparison with zero.
    #[inline(always)]
    pub fn may_beat(&self, block: &SketchBlock, beat: f32) -> u8 {
        let acc = self.block_squared(block);
        let root = beat.sqrt() + self.slack;
        let mut reach2 = [0f32; LANES];
        for (r, e) in reach2.iter_mut().zip(&block.error) {
            *r = (root + e) * (root + e);
        }
        // Whether any lane may enter, as one vector comparison and a test; the lanes' bits
        // only for the few blocks where one may.
        let mut any = false;
        for l in 0..LANES {
            any |= acc[l] <= reach2[l];
        }
        if !any {
            return 0;
        }
        (0..LANES).filter(|&l| acc[l] <= reach2[l]).fold(0, |m, l| m | 1 << l)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn squared(a: &[f32], b: &[f32]) -> f32 {
        a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
    }

    fn distance(a: &[f32], b: &[f32]) -> f32 {
        squared(a, b).sqrt()
    }

    /// `key`'s stored sketch alone in a block.
    fn stored<const K: usize>(s: &Sketcher<K>, key: &[f32; K]) -> SketchBlocks {
        let mut blocks = SketchBlocks::default();
        blocks.push(&s.stored(key));
        blocks
    }

    proptest! {
        /// The sketches' distance never exceeds the keys', and neither does the bound from a
        /// stored (quantised) sketch: whatever keys the axes were fitted on, for keys far
        /// outside their range, for keys centred far from the origin, and for keys that
        /// (nearly) coincide, where only the rounding slack keeps the bound below.
        #[test]
        fn a_sketch_bounds_the_key_distance_from_below(
            fit in prop::collection::vec(prop::array::uniform16(-1.0f32..1.0), 1..40),
            a in prop::array::uniform16(-1.0f32..1.0),
            b in prop::array::uniform16(-3.0f32..3.0),
            nudge in prop::array::uniform16(-1e-4f32..1e-4),
            centre in -1000.0f32..1000.0,
        ) {
            let shift = |k: &[f32; 16]| -> [f32; 16] { std::array::from_fn(|i| k[i] + centre) };
            let s = Sketcher::<16>::fit(&fit.iter().map(shift).collect::<Vec<_>>());
            let (a, b) = (shift(&a), shift(&b));
            let near: [f32; 16] = std::array::from_fn(|i| a[i] + nudge[i]);
            for other in [b, near, a] {
                let exact = distance(&a, &other);
                let sketched = distance(&s.sketch(&a), &s.sketch(&other));
                prop_assert!(sketched <= exact * (1.0 + 1e-5) + 1e-5 * (1.0 + centre.abs()), "{sketched} > {exact}");
                let blocks = stored(&s, &other);
                let bound = s.query(&a, &blocks).lower_bounds(blocks.block(0))[0];
                prop_assert!(bound <= exact, "{bound} > {exact}");
            }
        }
    }

    /// A key with a non-finite value is never skipped by its bound (the plain scan's
    /// treatment), it does not spoil the fit of the others, and a fit with no finite key
    /// still gives valid bounds.
    #[test]
    fn a_non_finite_key_is_never_skipped() {
        let keys: Vec<[f32; 16]> = (0..20).map(|k| std::array::from_fn(|v| ((k + v) % 5) as f32 * 0.2)).collect();
        let mut with_nan = keys.clone();
        with_nan[3][2] = f32::NAN;
        let s = Sketcher::<16>::fit(&with_nan);
        assert!(s.sketch(&keys[0]).iter().all(|v| v.is_finite()));
        let blocks = stored(&s, &with_nan[3]);
        assert_eq!(s.query(&keys[0], &blocks).may_beat(blocks.block(0), 0.0) & 1, 1);
        // Axes fitted on no finite key at all still bound finite keys from below.
        let s = Sketcher::<16>::fit(&[[f32::NAN; 16]; 3]);
        let blocks = stored(&s, &keys[1]);
        let bound = s.query(&keys[0], &blocks).lower_bounds(blocks.block(0))[0];
        assert!(bound <= distance(&keys[0], &keys[1]), "{bound}");
    }

    /// Each lane of a block, also of a partial one, gets the bound its key alone gets, and
    /// a key close to the fitted ones is bounded tightly (within the quantisation error).
    #[test]
    fn each_lane_of_a_block_is_bounded_as_its_key_alone() {
        let keys: Vec<[f32; 16]> =
            (0..LANES + 3).map(|k| std::array::from_fn(|v| ((k * 7 + v * 3) % 11) as f32 * 0.1)).collect();
        let s = Sketcher::<16>::fit(&keys);
        let mut blocks = SketchBlocks::default();
        for k in &keys {
            blocks.push(&s.stored(k));
        }
        assert_eq!(blocks.len(), LANES + 3);
        let q: [f32; 16] = std::array::from_fn(|v| v as f32 * 0.05);
        for (k, key) in keys.iter().enumerate() {
            let alone = stored(&s, key);
            let want = s.query(&q, &alone).lower_bounds(alone.block(0))[0];
            let got = s.query(&q, &blocks).lower_bounds(blocks.block(k / LANES))[k % LANES];
            assert!((got - want).abs() < 1e-4, "key {k}: {got} against {want}");
            let sketched = distance(&s.sketch(&q), &s.sketch(key));
            assert!(got <= sketched && sketched - got < 0.05, "key {k}: {got} against {sketched}");
            let lane = k % LANES;
            let block = blocks.block(k / LANES);
            let query = s.query(&q, &blocks);
            for beat in [got * got * 0.99 - 1e-3, got * got + 1e-3, f32::INFINITY] {
                let by_bound = got.max(0.0) * got.max(0.0) <= beat;
                assert_eq!((query.may_beat(block, beat) >> lane) & 1 == 1, by_bound, "key {k}, beat {beat}");
            }
        }
    }

    /// On keys that lie in a plane, two axes capture them: the sketch distance equals the
    /// key distance, and the residual length is zero.
    #[test]
    fn keys_in_the_leading_axes_are_sketched_without_loss() {
        let plane =
            |u: f32, v: f32| -> [f32; 16] { std::array::from_fn(|i| u * (i as f32).sin() + v * (i as f32).cos()) };
        let keys: Vec<[f32; 16]> = (0..50).map(|i| plane((i as f32 * 0.37).sin(), (i as f32 * 0.91).cos())).collect();
        let s = Sketcher::<16>::fit(&keys);
        let (a, b) = (plane(0.3, -0.2), plane(-0.5, 0.7));
        let (sa, sb) = (s.sketch(&a), s.sketch(&b));
        assert!((squared(&sa, &sb) - squared(&a, &b)).abs() < 1e-4 * squared(&a, &b));
        assert!(sa[SKETCH - 1] < 1e-3, "residual {}", sa[SKETCH - 1]);
    }
}
