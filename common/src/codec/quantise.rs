//! Per-channel 8-bit quantisation: each channel's values map linearly from `[min, max]` onto
//! `0..=255` (the ReLU latent's zeros stay exact zeros when `min = 0`).

use serde::{Deserialize, Serialize};

/// A quantised latent `channels x height x width`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QuantisedLatent {
    /// `[channels, height, width]`.
    pub shape: [u16; 3],
    /// `(min, max)` of each channel.
    pub ranges: Vec<(f32, f32)>,
    /// Codes, channel-major then row-major.
    pub codes: Vec<u8>,
}

impl QuantisedLatent {
    /// Quantise `latent` (`shape` values, channel-major). Non-finite values count as 0.
    pub fn quantise(latent: &[f32], shape: [u16; 3]) -> Self {
        let plane = shape[1] as usize * shape[2] as usize;
        assert_eq!(latent.len(), shape[0] as usize * plane, "latent has channels * height * width values");
        let mut ranges = Vec::with_capacity(shape[0] as usize);
        let mut codes = Vec::with_capacity(latent.len());
        for ch in latent.chunks_exact(plane.max(1)) {
            let finite = |v: &f32| if v.is_finite() { *v } else { 0.0 };
            let lo = ch.iter().map(finite).fold(f32::INFINITY, f32::min).min(0.0);
            let hi = ch.iter().map(finite).fold(f32::NEG_INFINITY, f32::max).max(lo);
            let k = if hi > lo { 255.0 / (hi - lo) } else { 0.0 };
            codes.extend(ch.iter().map(|v| ((finite(v) - lo) * k).round().clamp(0.0, 255.0) as u8));
            ranges.push((lo, hi));
        }
        Self { shape, ranges, codes }
    }

    /// Values back, channel-major (within half a step of the originals).
    pub fn dequantise(&self) -> Vec<f32> {
        let plane = self.shape[1] as usize * self.shape[2] as usize;
        let mut out = Vec::with_capacity(self.codes.len());
        for (ch, &(lo, hi)) in self.codes.chunks_exact(plane.max(1)).zip(&self.ranges) {
            let step = (hi - lo) / 255.0;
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

    #[test]
    fn zeros_stay_exact() {
        let q = QuantisedLatent::quantise(&[0.0, 1.0, 0.0, 2.0], [1, 2, 2]);
        assert_eq!(q.dequantise()[0], 0.0);
        assert_eq!(q.codes, vec![0, 128, 0, 255]);
    }
}
