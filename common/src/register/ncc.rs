//! Masked normalised cross-correlation (Padfield, "Masked object registration in the Fourier
//! domain", IEEE TIP 2012): the normalised cross-correlation of two DEMs at every shift, each
//! shift over only the cells that both DEMs saw there, from six correlations computed with
//! FFTs. Unlike the phase correlation, a wall that runs through both views scores the same
//! at every shift along it (its cut ends lie outside the overlap), so the crop does not pull
//! the peak towards no shift; what moves along the wall (posts, gaps, ends) decides.

use rustfft::num_complex::Complex32;

use super::correlation::{fft2, padded_spectrum};
use super::grid::Grid;

/// Shifts whose overlap is smaller than this share of the smaller of the two views are not
/// scored.
const MIN_OVERLAP: f32 = 0.25;

/// The correlations `sum_x p(x) q(x - u)` of two pairs of real fields at every shift `u`,
/// from their spectra, in one inverse transform (the first pair's in the real part, the
/// second's in the imaginary part).
fn correlate_two(pairs: [(&[Complex32], &[Complex32]); 2], m: usize) -> (Vec<f32>, Vec<f32>) {
    let [(p1, q1), (p2, q2)] = pairs;
    let i = Complex32::new(0.0, 1.0);
    let mut data: Vec<Complex32> = (0..m * m).map(|k| p1[k] * q1[k].conj() + i * (p2[k] * q2[k].conj())).collect();
    fft2(&mut data, m, true);
    let scale = 1.0 / (m * m) as f32;
    (data.iter().map(|c| c.re * scale).collect(), data.iter().map(|c| c.im * scale).collect())
}

/// The masked normalised cross-correlation of `a` and `b` (same side) at every shift, laid
/// out as the phase correlation's surface (`2n x 2n`, a shift of `(dr, dc)` cells at
/// `(dr mod 2n, dc mod 2n)`; b's cell `x - u` is compared with a's cell `x`). `seen_a` and
/// `seen_b` mark the cells each DEM saw. A shift where the two views overlap in less than a
/// quarter of the smaller one, or where either side is flat over the overlap, is `-inf`.
pub fn masked_ncc(a: &Grid, seen_a: &[bool], b: &Grid, seen_b: &[bool]) -> Vec<f32> {
    let (n, m) = (a.n, 2 * a.n);
    if b.n != n || seen_a.len() != n * n || seen_b.len() != n * n {
        return Vec::new();
    }
    // Less each DEM's mean over what it saw: the correlation does not change, and the sums
    // of squares lose less to rounding.
    let mean = |g: &Grid, seen: &[bool]| {
        let (s, k) = (0..n * n).filter(|&i| seen[i]).fold((0.0f64, 0usize), |(s, k), i| (s + g.data[i] as f64, k + 1));
        (s / k.max(1) as f64) as f32
    };
    let (mean_a, mean_b) = (mean(a, seen_a), mean(b, seen_b));
    let field = |g: &'_ Grid, seen: &'_ [bool], mean: f32, power: i32| {
        padded_spectrum(n, move |i| if seen[i] { (g.data[i] - mean).powi(power) } else { 0.0 })
    };
    let (fa, ma, fa2) = (field(a, seen_a, mean_a, 1), field(a, seen_a, mean_a, 0), field(a, seen_a, mean_a, 2));
    let (gb, mb, gb2) = (field(b, seen_b, mean_b, 1), field(b, seen_b, mean_b, 0), field(b, seen_b, mean_b, 2));
    let (overlap, sum_a) = correlate_two([(&ma, &mb), (&fa, &mb)], m);
    let (sum_b, sum_ab) = correlate_two([(&ma, &gb), (&fa, &gb)], m);
    let (sum_aa, sum_bb) = correlate_two([(&fa2, &mb), (&ma, &gb2)], m);
    let smaller = seen_a.iter().filter(|s| **s).count().min(seen_b.iter().filter(|s| **s).count()) as f32;
    (0..m * m)
        .map(|k| {
            let count = overlap[k];
            if count < MIN_OVERLAP * smaller || count < 2.0 {
                return f32::NEG_INFINITY;
            }
            let var_a = sum_aa[k] - sum_a[k] * sum_a[k] / count;
            let var_b = sum_bb[k] - sum_b[k] * sum_b[k] / count;
            if var_a <= 1e-6 * count || var_b <= 1e-6 * count {
                return f32::NEG_INFINITY;
            }
            (sum_ab[k] - sum_a[k] * sum_b[k] / count) / (var_a * var_b).sqrt()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::register::keypoints::tests::scene;

    /// The NCC at a shift is the plain correlation coefficient of the cells that overlap
    /// there, computed directly.
    #[test]
    fn masked_ncc_is_the_correlation_over_the_overlap() {
        let n = 24;
        let a = scene(n, [0.0, 0.0], 0.0).blurred(1.0);
        let b = scene(n, [2.0, -3.0], 0.1).blurred(1.0);
        let seen_a: Vec<bool> = (0..n * n).map(|i| i % 7 != 0).collect();
        let seen_b: Vec<bool> = (0..n * n).map(|i| (i / n) < n - 3).collect();
        let surface = masked_ncc(&a, &seen_a, &b, &seen_b);
        let m = 2 * n;
        for (dr, dc) in [(0isize, 0isize), (2, -3), (-4, 1), (5, 5)] {
            let mut pairs = Vec::new();
            for r in 0..n as isize {
                for c in 0..n as isize {
                    let (rb, cb) = (r - dr, c - dc);
                    if rb < 0 || cb < 0 || rb >= n as isize || cb >= n as isize {
                        continue;
                    }
                    let (ia, ib) = ((r as usize) * n + c as usize, (rb as usize) * n + cb as usize);
                    if seen_a[ia] && seen_b[ib] {
                        pairs.push((a.data[ia] as f64, b.data[ib] as f64));
                    }
                }
            }
            let k = pairs.len() as f64;
            let (ma, mb) = pairs.iter().fold((0.0, 0.0), |(x, y), p| (x + p.0 / k, y + p.1 / k));
            let cov: f64 = pairs.iter().map(|p| (p.0 - ma) * (p.1 - mb)).sum();
            let va: f64 = pairs.iter().map(|p| (p.0 - ma).powi(2)).sum();
            let vb: f64 = pairs.iter().map(|p| (p.1 - mb).powi(2)).sum();
            let direct = cov / (va * vb).sqrt();
            let wrap = |d: isize| d.rem_euclid(m as isize) as usize;
            let fast = surface[wrap(dr) * m + wrap(dc)] as f64;
            assert!((fast - direct).abs() < 1e-3, "shift ({dr}, {dc}): {fast} against {direct}");
        }
    }

    /// Shifts that leave too little overlap are not scored, and a flat DEM scores nowhere.
    #[test]
    fn small_overlaps_and_flat_views_are_not_scored() {
        let n = 16;
        let a = scene(n, [0.0, 0.0], 0.0);
        let seen = vec![true; n * n];
        let surface = masked_ncc(&a, &seen, &a, &seen);
        let m = 2 * n;
        assert!((surface[0] - 1.0).abs() < 1e-4, "{}", surface[0]);
        // 15 rows and 15 columns apart: 1 of 256 cells overlaps.
        assert_eq!(surface[15 * m + 15], f32::NEG_INFINITY);
        let flat = Grid { n, data: vec![0.0; n * n] };
        assert!(masked_ncc(&a, &seen, &flat, &seen).iter().all(|v| *v == f32::NEG_INFINITY));
    }
}
