//! The DYT at inference, on the CPU without burn: the same polar resampling, standardising,
//! circular correlation, softmax and soft-argmax as [`super::dyt`], with the correlation
//! computed through the FFT of each polar row. A keyframe's [`PolarSpectrum`] is computed
//! once (a broker can keep it with the place), so one candidate's yaw costs one pass over
//! the spectra and one inverse FFT of the angles instead of a grouped convolution in burn
//! (measured in `benches/model.rs`).

use std::sync::Arc;

use rustfft::num_complex::Complex32;
use rustfft::{Fft, FftPlanner};

use super::ModelConfig;
use crate::index::ringkey::{bilinear_taps, gather};

/// A latent's standardised polar map, Fourier-transformed along the angles.
#[derive(Clone, Debug)]
pub struct PolarSpectrum {
    /// Polar rows (channels x radii).
    rows: usize,
    /// Angles per row.
    angles: usize,
    /// `rows * angles` spectrum values, row-major.
    spectrum: Vec<Complex32>,
}

/// The FFT plans of one polar size, and where the polar map samples a latent of the
/// model's side (bilinear taps per radius and angle, computed once).
pub struct PolarFft {
    forward: Arc<dyn Fft<f32>>,
    inverse: Arc<dyn Fft<f32>>,
    angles: usize,
    radii: usize,
    side: usize,
    taps: Vec<[(usize, f32); 4]>,
}

impl PolarFft {
    /// Plans for the model's polar map.
    pub fn new(cfg: &ModelConfig) -> Self {
        let mut planner = FftPlanner::new();
        let (radii, angles, side) = (cfg.polar_radii, cfg.polar_angles, cfg.latent_side());
        let taps = polar_points(side, radii, angles).map(|(row, col)| bilinear_taps(side, row, col)).collect();
        Self {
            forward: planner.plan_fft_forward(angles),
            inverse: planner.plan_fft_inverse(angles),
            angles,
            radii,
            side,
            taps,
        }
    }

    /// The spectrum of a flat latent `[channels, side, side]`.
    pub fn spectrum(&self, latent: &[f32], channels: usize, side: usize) -> PolarSpectrum {
        assert_eq!(side, self.side, "a latent of the model's side");
        assert_eq!(latent.len(), channels * side * side, "latent of channels * side^2 values");
        let mut polar: Vec<f32> =
            latent.chunks_exact(side * side).flat_map(|p| self.taps.iter().map(move |t| gather(p, t))).collect();
        standardise(&mut polar);
        let mut spectrum: Vec<Complex32> = polar.iter().map(|&v| Complex32::new(v, 0.0)).collect();
        for row in spectrum.chunks_exact_mut(self.angles) {
            self.forward.process(row);
        }
        PolarSpectrum { rows: channels * self.radii, angles: self.angles, spectrum }
    }

    /// Shift scores `score[s] = sum q[(a + s) mod A] c[a]` of a query and a candidate.
    pub fn shift_scores(&self, query: &PolarSpectrum, cand: &PolarSpectrum) -> Vec<f32> {
        let a = self.angles;
        assert_eq!(
            (query.rows, query.angles, cand.rows, cand.angles),
            (cand.rows, a, query.rows, a),
            "same polar size"
        );
        let mut sum = vec![Complex32::new(0.0, 0.0); a];
        for (q, c) in query.spectrum.chunks_exact(a).zip(cand.spectrum.chunks_exact(a)) {
            for ((s, q), c) in sum.iter_mut().zip(q).zip(c) {
                *s += q * c.conj();
            }
        }
        self.inverse.process(&mut sum);
        sum.iter().map(|v| v.re / a as f32).collect()
    }
}

/// The DYT's answer for one pair.
#[derive(Clone, Debug, PartialEq)]
pub struct FastYaw {
    /// The soft-argmax yaw (radians, `(-pi, pi]`).
    pub yaw: f32,
    /// Softmax over the shifts.
    pub probs: Vec<f32>,
}

impl FastYaw {
    /// Up to `k` yaw hypotheses, most likely first (see [`super::dyt::peak_hypotheses`]).
    pub fn hypotheses(&self, k: usize) -> Vec<f32> {
        super::dyt::peak_hypotheses(self.yaw, &self.probs, k)
    }
}

/// The yaw of a candidate relative to a query (the same convention as
/// [`super::dyt::estimate_yaw`]), with softmax temperature `temperature`.
pub fn yaw_of(fft: &PolarFft, query: &PolarSpectrum, cand: &PolarSpectrum, temperature: f32) -> FastYaw {
    let scores = fft.shift_scores(query, cand);
    let top = scores.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut probs: Vec<f32> = scores.iter().map(|s| ((s - top) / temperature).exp()).collect();
    let total: f32 = probs.iter().sum();
    probs.iter_mut().for_each(|p| *p /= total);
    let step = std::f32::consts::TAU / probs.len() as f32;
    let (c, s) = probs.iter().enumerate().fold((0.0f32, 0.0f32), |(c, s), (k, p)| {
        let t = k as f32 * step;
        (c + p * t.cos(), s + p * t.sin())
    });
    FastYaw { yaw: s.atan2(c), probs }
}

/// The (row, col) cell coordinates the polar map samples, radius-major: where
/// [`super::dyt::polar_grid`] samples a latent (normalised coordinates, aligned corners).
fn polar_points(side: usize, radii: usize, angles: usize) -> impl Iterator<Item = (f32, f32)> {
    let half = (side - 1) as f32 * 0.5;
    (0..radii).flat_map(move |j| {
        let r = (j as f32 + 0.5) / radii as f32;
        (0..angles).map(move |k| {
            let t = std::f32::consts::TAU * k as f32 / angles as f32;
            let (x, y) = (-r * t.sin(), -r * t.cos());
            ((y + 1.0) * half, (x + 1.0) * half)
        })
    })
}

/// Zero mean, unit norm (the norm's root taken of the sum plus 1e-12, as in burn).
fn standardise(v: &mut [f32]) {
    let mean = v.iter().sum::<f32>() / v.len() as f32;
    v.iter_mut().for_each(|x| *x -= mean);
    let norm = (v.iter().map(|x| x * x).sum::<f32>() + 1e-12).sqrt();
    v.iter_mut().for_each(|x| *x /= norm);
}

#[cfg(test)]
mod tests {
    use burn::prelude::*;

    use super::*;
    use crate::model::dyt::{estimate_yaw, to_polar};

    /// The fast DYT gives burn's probabilities and yaw on latents of real structure turned by
    /// several yaws.
    #[test]
    fn matches_burns_dyt() {
        let cfg = ModelConfig::default();
        let (c, side) = (cfg.latent_channels, cfg.latent_side());
        let device = Device::flex();
        let query: Vec<f32> = (0..c * side * side).map(|i| ((i * 7919 % 101) as f32 / 101.0).powi(3)).collect();
        let fft = PolarFft::new(&cfg);
        let qs = fft.spectrum(&query, c, side);
        for turn in [0.0f32, 0.4, -2.0, 3.0] {
            let cand: Vec<f32> = (0..c)
                .flat_map(|k| crate::dem::rotate_cells(&query[k * side * side..(k + 1) * side * side], side, turn))
                .collect();
            assert_eq!(cand.len(), query.len());
            let fast = yaw_of(&fft, &qs, &fft.spectrum(&cand, c, side), cfg.dyt_temperature);
            let t = |v: &[f32]| Tensor::<4>::from_data(TensorData::new(v.to_vec(), [1, c, side, side]), &device);
            let (r, a) = (cfg.polar_radii, cfg.polar_angles);
            let slow = estimate_yaw(to_polar(t(&query), r, a), to_polar(t(&cand), r, a), cfg.dyt_temperature);
            let probs = slow.probs.clone().into_data().try_into_vec::<f32>().unwrap();
            let worst = probs.iter().zip(&fast.probs).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
            assert!(worst < 1e-3, "turn {turn}: probabilities differ by {worst}");
            let yaw = slow.radians()[0];
            assert!(crate::geom::angle_diff(yaw as f64, fast.yaw as f64) < 1e-3, "turn {turn}: {yaw} vs {}", fast.yaw);
        }
    }
}
