//! A yaw between two DEMs that does not depend on how far apart they were taken: the
//! magnitude of a grid's 2-D Fourier transform is unchanged when its content moves and turns
//! when it turns (the Fourier-Mellin idea: Reddy and Chatterji, IEEE TIP 1996).
//!
//! Each DEM, less its mean and under a radial Hann window (round, so that the window itself
//! prefers no direction), is transformed; its log-magnitude spectrum is sampled on a polar
//! grid over half a turn (the spectrum of a real grid is point-symmetric), and the two polar
//! images are correlated circularly over the angle. The correlation peaks at the yaw, modulo
//! half a turn, so each peak gives two hypotheses; keypoints and RANSAC tell which holds.
//! The DYT's polar correlation of the latents is taken about each scan's own centre, which
//! a sideways offset of metres breaks; this one is not.

use std::f32::consts::PI;
use std::sync::{Arc, OnceLock};

use rustfft::num_complex::Complex32;
use rustfft::{Fft, FftPlanner};

use super::grid::Grid;

/// Angle bins over half a turn (1 degree each).
pub const ANGLE_BINS: usize = 180;
/// Lowest spatial frequency sampled (cycles per grid side): below it the spectrum holds the
/// window and the scene's overall slope, not its structure.
const MIN_RADIUS: usize = 3;

/// Fourier coefficients kept per radius of a real angular profile of `ANGLE_BINS` values:
/// the rest follow by Hermitian symmetry.
const HALF_BINS: usize = ANGLE_BINS / 2 + 1;

/// A DEM's log-magnitude spectrum on a polar grid, less its mean and scaled to unit norm, so
/// that the correlation of two is in [-1, 1]. It is kept as the Fourier transform over the
/// angle of each radius's profile (the non-redundant half), so that a correlation over
/// every angle costs one product per coefficient and one inverse transform.
#[derive(Clone, Debug, PartialEq)]
pub struct PolarSpectrum {
    radii: usize,
    /// Radius-major: `HALF_BINS` coefficients of radius 0, then of radius 1, ...
    angular: Vec<Complex32>,
}

/// The forward and inverse transforms over the angle bins.
struct AnglePlans {
    forward: Arc<dyn Fft<f32>>,
    inverse: Arc<dyn Fft<f32>>,
}

/// The transforms over the angle bins, planned once.
fn angle_ffts() -> &'static AnglePlans {
    static PLANS: OnceLock<AnglePlans> = OnceLock::new();
    PLANS.get_or_init(|| {
        let mut planner = FftPlanner::<f32>::new();
        AnglePlans { forward: planner.plan_fft_forward(ANGLE_BINS), inverse: planner.plan_fft_inverse(ANGLE_BINS) }
    })
}

impl PolarSpectrum {
    /// The polar spectrum of a grid.
    pub fn of(grid: &Grid) -> Self {
        let values = polar_values(grid);
        let radii = values.len() / ANGLE_BINS;
        let forward = &angle_ffts().forward;
        let mut angular = Vec::with_capacity(radii * HALF_BINS);
        let mut profile = vec![Complex32::new(0.0, 0.0); ANGLE_BINS];
        for r in 0..radii {
            for (bin, p) in profile.iter_mut().enumerate() {
                *p = Complex32::new(values[bin * radii + r], 0.0);
            }
            forward.process(&mut profile);
            angular.extend_from_slice(&profile[..HALF_BINS]);
        }
        Self { radii, angular }
    }

    /// Circular correlation with `b` turned by each angle bin: entry `s` is high when this
    /// spectrum is `b`'s turned by `s` bins, that is `sum_i sum_r a[i][r] b[i - s][r]`.
    fn correlation(&self, b: &Self) -> Vec<f32> {
        let r = self.radii.min(b.radii);
        let mut product = vec![Complex32::new(0.0, 0.0); ANGLE_BINS];
        for radius in 0..r {
            let (pa, pb) = (&self.angular[radius * HALF_BINS..], &b.angular[radius * HALF_BINS..]);
            for k in 0..HALF_BINS {
                product[k] += pa[k] * pb[k].conj();
            }
        }
        // The correlation is real: its upper coefficients mirror the lower ones.
        for k in HALF_BINS..ANGLE_BINS {
            product[k] = product[ANGLE_BINS - k].conj();
        }
        angle_ffts().inverse.process(&mut product);
        product.iter().map(|c| c.re / ANGLE_BINS as f32).collect()
    }
}

/// A grid's centred log-magnitude spectrum sampled on the polar grid (angle-major: each
/// angle bin's radii in turn), less its mean, at unit norm.
fn polar_values(grid: &Grid) -> Vec<f32> {
    let n = grid.n;
    let shifted = log_magnitude_centred(grid);
    let max_radius = (n / 2).saturating_sub(2);
    let radii = max_radius.saturating_sub(MIN_RADIUS) + 1;
    let centre = (n / 2) as f32;
    let mut values = Vec::with_capacity(ANGLE_BINS * radii);
    for bin in 0..ANGLE_BINS {
        let (s, c) = (bin as f32 * PI / ANGLE_BINS as f32).sin_cos();
        for r in MIN_RADIUS..MIN_RADIUS + radii {
            values.push(bilinear(&shifted, n, centre + r as f32 * c, centre + r as f32 * s));
        }
    }
    let mean = values.iter().sum::<f32>() / values.len().max(1) as f32;
    values.iter_mut().for_each(|v| *v -= mean);
    let norm = values.iter().map(|v| v * v).sum::<f32>().sqrt();
    if norm > 0.0 {
        values.iter_mut().for_each(|v| *v /= norm);
    }
    values
}

/// The yaws (radians, in (-pi, pi]) that turn DEM b onto DEM a by the `peaks` highest local
/// maxima of the spectra's correlation, best first, each followed by its half-turn twin.
pub fn spectral_yaws(a: &PolarSpectrum, b: &PolarSpectrum, peaks: usize) -> Vec<f32> {
    let c = a.correlation(b);
    let at = |k: isize| c[k.rem_euclid(ANGLE_BINS as isize) as usize];
    let mut maxima: Vec<(f32, f32)> = (0..ANGLE_BINS as isize)
        .filter(|&k| at(k) > at(k - 1) && at(k) >= at(k + 1))
        .map(|k| {
            // A parabola through the peak and its neighbours places it between bins.
            let (l, m, r) = (at(k - 1), at(k), at(k + 1));
            let curvature = l - 2.0 * m + r;
            let offset = if curvature < 0.0 { (0.5 * (l - r) / curvature).clamp(-0.5, 0.5) } else { 0.0 };
            (m, (k as f32 + offset) * PI / ANGLE_BINS as f32)
        })
        .collect();
    maxima.sort_by(|x, y| y.0.total_cmp(&x.0));
    maxima.iter().take(peaks).flat_map(|&(_, yaw)| [wrap(yaw), wrap(yaw + PI)]).collect()
}

/// An angle in (-pi, pi].
fn wrap(a: f32) -> f32 {
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w <= -PI { w + 2.0 * PI } else { w }
}

/// `ln(1 + |F|)` of the windowed grid, row-major with the zero frequency at `(n/2, n/2)`:
/// entry `(n/2 + u, n/2 + v)` holds row frequency `u` and column frequency `v`.
fn log_magnitude_centred(grid: &Grid) -> Vec<f32> {
    let n = grid.n;
    let half = (n as f32 - 1.0) / 2.0;
    let radius = n as f32 / 2.0;
    let window: Vec<f32> = (0..n * n)
        .map(|k| {
            let (r, c) = ((k / n) as f32 - half, (k % n) as f32 - half);
            let rho = (r * r + c * c).sqrt() / radius;
            if rho < 1.0 { 0.5 * (1.0 + (PI * rho).cos()) } else { 0.0 }
        })
        .collect();
    let weight: f32 = window.iter().sum();
    let mean = grid.data.iter().zip(&window).map(|(h, w)| h * w).sum::<f32>() / weight.max(f32::MIN_POSITIVE);
    let mut buf: Vec<Complex32> =
        grid.data.iter().zip(&window).map(|(h, w)| Complex32::new((h - mean) * w, 0.0)).collect();
    let fft = FftPlanner::<f32>::new().plan_fft_forward(n);
    // Along the rows (over columns), then along the columns of the transposed result.
    buf.chunks_exact_mut(n).for_each(|row| fft.process(row));
    let mut transposed: Vec<Complex32> = (0..n * n).map(|k| buf[(k % n) * n + k / n]).collect();
    transposed.chunks_exact_mut(n).for_each(|col| fft.process(col));
    // transposed[v * n + u] holds row frequency u, column frequency v.
    let mut out = vec![0.0; n * n];
    for u in 0..n {
        for v in 0..n {
            let (su, sv) = ((u + n / 2) % n, (v + n / 2) % n);
            out[su * n + sv] = transposed[v * n + u].norm().ln_1p();
        }
    }
    out
}

/// Bilinear sample of a row-major `n x n` image at fractional `(row, col)`, 0 outside.
fn bilinear(img: &[f32], n: usize, row: f32, col: f32) -> f32 {
    let last = (n - 1) as f32;
    if !(row >= 0.0 && col >= 0.0 && row <= last && col <= last) {
        return 0.0;
    }
    let (r0, c0) = ((row.floor() as usize).min(n - 2), (col.floor() as usize).min(n - 2));
    let (fr, fc) = (row - r0 as f32, col - c0 as f32);
    let at = |r: usize, c: usize| img[r * n + c];
    let top = at(r0, c0) + (at(r0, c0 + 1) - at(r0, c0)) * fc;
    let bottom = at(r0 + 1, c0) + (at(r0 + 1, c0 + 1) - at(r0 + 1, c0)) * fc;
    top + (bottom - top) * fr
}

#[cfg(test)]
mod tests;
