//! The rotation-invariant retrieval key of a latent: bilinear samples on `RINGS` rings of
//! `ANGLES` angles, summarised per ring by statistics over the whole circle (so a yaw of
//! the scan, which only shifts the angles, leaves the key unchanged up to resampling).

/// Rings sampled.
pub const RINGS: usize = 16;
/// Angles sampled on each ring.
pub const ANGLES: usize = 64;
/// Statistics per ring: mean, standard deviation, and mean over angles of the channel maximum,
/// over all channels and angles.
pub const STATS: usize = 3;
/// Dimension of the key.
pub const KEY_DIM: usize = RINGS * STATS;

/// A retrieval key.
pub type RingKey = [f32; KEY_DIM];

/// Bilinear sample of channel plane `plane` (`side x side`) at fractional (row, col), zero
/// outside (burn's `grid_sample` with zero padding).
pub(crate) fn bilinear(plane: &[f32], side: usize, row: f32, col: f32) -> f32 {
    gather(plane, &bilinear_taps(side, row, col))
}

/// The four cells and weights [`bilinear`] reads at `(row, col)`: cells outside the grid
/// get weight 0 (and index 0), so `sum w * plane[i]` is the same value.
pub(crate) fn bilinear_taps(side: usize, row: f32, col: f32) -> [(usize, f32); 4] {
    let (r0, c0) = (row.floor(), col.floor());
    let (fr, fc) = (row - r0, col - c0);
    let tap = |r: f32, c: f32, w: f32| {
        if r < 0.0 || c < 0.0 || r >= side as f32 || c >= side as f32 {
            (0, 0.0)
        } else {
            (r as usize * side + c as usize, w)
        }
    };
    [
        tap(r0, c0, (1.0 - fr) * (1.0 - fc)),
        tap(r0, c0 + 1.0, (1.0 - fr) * fc),
        tap(r0 + 1.0, c0, fr * (1.0 - fc)),
        tap(r0 + 1.0, c0 + 1.0, fr * fc),
    ]
}

/// `sum w * plane[i]` over bilinear taps.
pub(crate) fn gather(plane: &[f32], taps: &[(usize, f32); 4]) -> f32 {
    taps.iter().map(|&(i, w)| w * plane[i]).sum()
}

/// The key of a latent of `channels` planes of `side x side` (row-major, channel first),
/// normalised to unit length (all zeros stays zero).
pub fn ring_key(latent: &[f32], channels: usize, side: usize) -> RingKey {
    assert_eq!(latent.len(), channels * side * side, "latent of channels * side^2 values");
    let centre = side as f32 / 2.0 - 0.5;
    let mut key = [0.0f32; KEY_DIM];
    for ring in 0..RINGS {
        let r = (ring as f32 + 0.5) / RINGS as f32 * (side as f32 / 2.0 - 0.5);
        let (mut sum, mut sum2, mut max_mean) = (0.0f32, 0.0f32, 0.0f32);
        for a in 0..ANGLES {
            let t = std::f32::consts::TAU * a as f32 / ANGLES as f32;
            let (row, col) = (centre - r * t.cos(), centre - r * t.sin());
            let mut mx = 0.0f32;
            for c in 0..channels {
                let v = bilinear(&latent[c * side * side..(c + 1) * side * side], side, row, col);
                sum += v;
                sum2 += v * v;
                mx = mx.max(v);
            }
            max_mean += mx;
        }
        let n = (ANGLES * channels) as f32;
        let mean = sum / n;
        key[ring * STATS] = mean;
        key[ring * STATS + 1] = (sum2 / n - mean * mean).max(0.0).sqrt();
        key[ring * STATS + 2] = max_mean / ANGLES as f32;
    }
    let norm = key.iter().map(|v| v * v).sum::<f32>().sqrt();
    if norm > 0.0 {
        key.iter_mut().for_each(|v| *v /= norm);
    }
    key
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Turning a latent by a quarter turn (exact on the grid) leaves its key unchanged, and a
    /// different latent has a different key.
    #[test]
    fn key_is_rotation_invariant() {
        let side = 32;
        let channels = 2;
        let mut a = vec![0.0f32; channels * side * side];
        for (i, v) in a.iter_mut().enumerate() {
            let (c, r, col) = (i / (side * side), (i / side) % side, i % side);
            *v = ((r * 7 + col * 3 + c * 11) % 13) as f32 * 0.1 * ((r as f32 - 15.5).abs() < 10.0) as u8 as f32;
        }
        let mut rot = vec![0.0f32; a.len()];
        for c in 0..channels {
            for r in 0..side {
                for col in 0..side {
                    rot[c * side * side + (side - 1 - col) * side + r] = a[c * side * side + r * side + col];
                }
            }
        }
        let (ka, kr) = (ring_key(&a, channels, side), ring_key(&rot, channels, side));
        let d: f32 = ka.iter().zip(&kr).map(|(x, y)| (x - y).powi(2)).sum::<f32>().sqrt();
        assert!(d < 0.05, "quarter turn moved the key by {d}");
        let other: Vec<f32> = a.iter().enumerate().map(|(i, v)| if i % 5 == 0 { 1.0 } else { *v * 0.2 }).collect();
        let ko = ring_key(&other, channels, side);
        let d2: f32 = ka.iter().zip(&ko).map(|(x, y)| (x - y).powi(2)).sum::<f32>().sqrt();
        assert!(d2 > 5.0 * d, "{d2} vs {d}");
    }
}
