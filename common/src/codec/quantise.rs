//! Per-channel quantisation to `bits` bits (1 to 8, 8 by default): each channel's values map
//! linearly from `[min, max]` onto `0..=2^bits - 1` (the ReLU latent's zeros stay exact
//! zeros when `min = 0`). Codes are stored one per byte; fewer bits make them more
//! compressible, which is how the rate is traded against accuracy.

use serde::{Deserialize, Serialize};

/// A quantised latent `channels x height x width`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QuantisedLatent {
    /// `[channels, height, width]`.
    pub shape: [u16; 3],
    /// `(min, max)` of each channel.
    pub ranges: Vec<(f32, f32)>,
    /// Bits per code (1 to 8): codes run from 0 to `2^bits - 1`.
    pub bits: u8,
    /// Codes, channel-major then row-major.
    pub codes: Vec<u8>,
}

impl QuantisedLatent {
    /// Quantise `latent` (`shape` values, channel-major) to 8 bits. Non-finite values count as 0.
    pub fn quantise(latent: &[f32], shape: [u16; 3]) -> Self {
        Self::quantise_bits(latent, shape, 8)
    }

    /// Largest code for `bits` bits.
    pub fn max_code(bits: u8) -> u8 {
        ((1u16 << bits.clamp(1, 8)) - 1) as u8
    }

    /// Quantise `latent` to `bits` bits (clamped to 1..=8).
    pub fn quantise_bits(latent: &[f32], shape: [u16; 3], bits: u8) -> Self {
        let bits = bits.clamp(1, 8);
        let top = Self::max_code(bits) as f32;
        let plane = shape[1] as usize * shape[2] as usize;
        assert_eq!(latent.len(), shape[0] as usize * plane, "latent has channels * height * width values");
        let mut ranges = Vec::with_capacity(shape[0] as usize);
        let mut codes = Vec::with_capacity(latent.len());
        for ch in latent.chunks_exact(plane.max(1)) {
            let finite = |v: &f32| if v.is_finite() { *v } else { 0.0 };
            let lo = ch.iter().map(finite).fold(f32::INFINITY, f32::min).min(0.0);
            let hi = ch.iter().map(finite).fold(f32::NEG_INFINITY, f32::max).max(lo);
            let k = if hi > lo { top / (hi - lo) } else { 0.0 };
            codes.extend(ch.iter().map(|v| ((finite(v) - lo) * k).round().clamp(0.0, top) as u8));
            ranges.push((lo, hi));
        }
        Self { shape, ranges, bits, codes }
    }

    /// Values back, channel-major (within half a step of the originals).
    pub fn dequantise(&self) -> Vec<f32> {
        let plane = self.shape[1] as usize * self.shape[2] as usize;
        let mut out = Vec::with_capacity(self.codes.len());
        let top = Self::max_code(self.bits) as f32;
        for (ch, &(lo, hi)) in self.codes.chunks_exact(plane.max(1)).zip(&self.ranges) {
            let step = (hi - lo) / top;
            out.extend(ch.iter().map(|&c| lo + c as f32 * step));
        }
        out
    }

    /// Replace each code by its difference to the left neighbour in the row (wrapping).
    pub fn row_delta(codes: &[u8], width: usize) -> Vec<u8> {
        let mut out = codes.to_vec();
        for row in out.chunks_exact_mut(width.max(1)) {
            for k in (1..row.len()).rev() {
                row[k] = row[k].wrapping_sub(row[k - 1]);
            }
        }
        out
    }

    /// Undo [`Self::row_delta`].
    pub fn row_undelta(deltas: &[u8], width: usize) -> Vec<u8> {
        let mut out = deltas.to_vec();
        for row in out.chunks_exact_mut(width.max(1)) {
            for k in 1..row.len() {
                row[k] = row[k].wrapping_add(row[k - 1]);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Dequantised values are within half a quantisation step of the originals, and the
        /// row-delta filter is lossless.
        #[test]
        fn round_trip_within_half_a_step(v in proptest::collection::vec(0.0f32..50.0, 2 * 3 * 5)) {
            let q = QuantisedLatent::quantise(&v, [2, 3, 5]);
            let back = q.dequantise();
            for (c, ch) in v.chunks(15).enumerate() {
                let (lo, hi) = q.ranges[c];
                let half = (hi - lo) / 255.0 / 2.0 + 1e-5;
                for (k, x) in ch.iter().enumerate() {
                    prop_assert!((back[c * 15 + k] - x).abs() <= half);
                }
            }
            let d = QuantisedLatent::row_delta(&q.codes, 5);
            prop_assert_eq!(QuantisedLatent::row_undelta(&d, 5), q.codes);
        }
    }

    /// With fewer bits the codes stay within range and the error within half a (larger) step.
    #[test]
    fn fewer_bits_coarser_steps() {
        let v: Vec<f32> = (0..64).map(|i| i as f32 * 0.37).collect();
        for bits in [2u8, 4, 6] {
            let q = QuantisedLatent::quantise_bits(&v, [1, 8, 8], bits);
            let top = QuantisedLatent::max_code(bits);
            assert!(q.codes.iter().all(|&c| c <= top) && q.codes.contains(&top));
            let half = (q.ranges[0].1 - q.ranges[0].0) / top as f32 / 2.0 + 1e-5;
            assert!(q.dequantise().iter().zip(&v).all(|(a, b)| (a - b).abs() <= half), "{bits} bits");
        }
    }

    #[test]
    fn zeros_stay_exact() {
        let q = QuantisedLatent::quantise(&[0.0, 1.0, 0.0, 2.0], [1, 2, 2]);
        assert_eq!(q.dequantise()[0], 0.0);
        assert_eq!(q.codes, vec![0, 128, 0, 255]);
    }
}
