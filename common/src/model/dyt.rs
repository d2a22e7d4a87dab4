//! The differentiable yaw transformer (DYT).
//!
//! 1. Cartesian-to-polar resampling of a latent (bilinear `grid_sample`): `[N, C, R, A]`,
//!    `A` angles counter-clockwise from the forward axis, `R` radii out to the grid edge.
//! 2. Circular correlation along the angle axis: the query's polar map, padded circularly
//!    (it is repeated, not flipped as in the official code), is convolved with the
//!    candidate's polar map as the kernel (one group per pair), giving `A` shift scores.
//! 3. Softmax over the shifts and a soft-argmax on the circle: the yaw is the direction of
//!    the probability-weighted mean of the unit vectors of the shift angles, so its cosine
//!    and sine are smooth functions of the latents (the gradient is never cut).
//! 4. A rotation sampler (`affine_grid_2d` + bilinear `grid_sample`) turns the candidate's
//!    latent by that yaw onto the query.
//!
//! Convention: `yaw(q, c)` is the angle by which the candidate scan must be rotated (about
//! the vertical axis, counter-clockwise) to look like the query.

use burn::prelude::*;
use burn::tensor::activation::softmax;
use burn::tensor::grid::affine_grid_2d;
use burn::tensor::module::conv2d;
use burn::tensor::ops::{ConvOptions, GridSampleOptions, GridSamplePaddingMode, InterpolateMode};

/// The yaw of each pair as a unit vector, and the shift probabilities.
#[derive(Debug, Clone)]
pub struct YawEstimate {
    /// `cos(yaw)`, `[N]`.
    pub cos: Tensor<1>,
    /// `sin(yaw)`, `[N]`.
    pub sin: Tensor<1>,
    /// Softmax over the `A` shifts, `[N, A]`.
    pub probs: Tensor<2>,
}

impl YawEstimate {
    /// Up to `k` yaw hypotheses per pair (radians), most likely first ([`peak_hypotheses`]).
    pub fn hypotheses(&self, k: usize) -> Vec<Vec<f32>> {
        let main = self.radians();
        let [n, a] = self.probs.dims();
        let p = self.probs.clone().into_data().try_into_vec::<f32>().expect("f32 tensor");
        (0..n).map(|i| peak_hypotheses(main[i], &p[i * a..(i + 1) * a], k)).collect()
    }

    /// The yaws in radians, `(-pi, pi]`, read back to the CPU.
    pub fn radians(&self) -> Vec<f32> {
        let c = self.cos.clone().into_data().try_into_vec::<f32>().expect("f32 tensor");
        let s = self.sin.clone().into_data().try_into_vec::<f32>().expect("f32 tensor");
        c.iter().zip(&s).map(|(c, s)| s.atan2(*c)).collect()
    }
}

/// Up to `k` yaw hypotheses (radians) of one pair, most likely first: the soft-argmax yaw
/// `main`, then the centres of the other local maxima of the shift probabilities `probs`
/// (bin `s` is the angle `s * 360 / A`), by probability, each at least 3 bins from every
/// hypothesis already taken.
pub fn peak_hypotheses(main: f32, probs: &[f32], k: usize) -> Vec<f32> {
    let a = probs.len();
    let bin = std::f32::consts::TAU / a as f32;
    let mut peaks: Vec<(f32, usize)> = (0..a)
        .filter(|&s| probs[s] >= probs[(s + a - 1) % a] && probs[s] > probs[(s + 1) % a])
        .map(|s| (probs[s], s))
        .collect();
    peaks.sort_by(|x, y| y.0.total_cmp(&x.0));
    let mut out = vec![main];
    for (_, s) in peaks {
        if out.len() >= k {
            break;
        }
        let yaw = s as f32 * bin;
        if out.iter().all(|&h| crate::geom::angle_diff(h as f64, yaw as f64) >= 3.0 * bin as f64) {
            out.push(if yaw > std::f32::consts::PI { yaw - std::f32::consts::TAU } else { yaw });
        }
    }
    out
}

fn sample_options() -> GridSampleOptions {
    GridSampleOptions::new(InterpolateMode::Bilinear)
        .with_padding_mode(GridSamplePaddingMode::Zeros)
        .with_align_corners(true)
}

/// The polar sampling grid `[N, R, A, 2]` in normalised image coordinates (x = column,
/// y = row, both in [-1, 1]). Angle `theta` and radius `r` (1 = grid edge) sample the cell
/// at world `(r cos theta, r sin theta)`, which the DEM layout puts at column `-r sin theta`
/// and row `-r cos theta`.
pub fn polar_grid(n: usize, radii: usize, angles: usize, device: &Device) -> Tensor<4> {
    let mut g = Vec::with_capacity(radii * angles * 2);
    for j in 0..radii {
        let r = (j as f32 + 0.5) / radii as f32;
        for k in 0..angles {
            let t = std::f32::consts::TAU * k as f32 / angles as f32;
            g.push(-r * t.sin());
            g.push(-r * t.cos());
        }
    }
    Tensor::<4>::from_data(TensorData::new(g, [1, radii, angles, 2]), device).repeat_dim(0, n)
}

/// Resample latents `[N, C, H, W]` to polar maps `[N, C, R, A]`.
pub fn to_polar(latent: Tensor<4>, radii: usize, angles: usize) -> Tensor<4> {
    let [n, _, _, _] = latent.dims();
    let grid = polar_grid(n, radii, angles, &latent.device());
    latent.grid_sample_2d(grid, sample_options())
}

/// Zero-mean, unit-norm polar maps (per sample), so shift scores are correlations.
fn standardise(p: Tensor<4>) -> Tensor<4> {
    let [n, c, r, a] = p.dims();
    let flat = p.reshape([n, c * r * a]);
    let centred = flat.clone() - flat.mean_dim(1);
    // eps inside the root: a constant map (a dead latent) must give a finite gradient, not NaN.
    let norm = centred.clone().square().sum_dim(1).add_scalar(1e-12).sqrt();
    (centred / norm).reshape([n, c, r, a])
}

/// Circular correlation scores `[N, A]`: `score[s] = sum q[(a + s) mod A] * c[a]`.
pub fn shift_scores(query_polar: Tensor<4>, cand_polar: Tensor<4>) -> Tensor<2> {
    let [n, c, r, a] = query_polar.dims();
    let q = standardise(query_polar);
    let k = standardise(cand_polar);
    let padded = Tensor::cat(vec![q.clone(), q.narrow(3, 0, a - 1)], 3);
    let input = padded.reshape([1, n * c, r, 2 * a - 1]);
    let out = conv2d(input, k, None, ConvOptions::new([1, 1], [0, 0], [1, 1], n));
    out.reshape([n, a])
}

/// Yaw of each (query, candidate) pair from their polar maps, with softmax temperature `t`.
pub fn estimate_yaw(query_polar: Tensor<4>, cand_polar: Tensor<4>, temperature: f32) -> YawEstimate {
    let scores = shift_scores(query_polar, cand_polar);
    let [_, a] = scores.dims();
    let probs = softmax(scores.div_scalar(temperature), 1);
    let device = probs.device();
    let angles = Tensor::<1, Int>::arange(0..a as i64, &device).float().mul_scalar(std::f32::consts::TAU / a as f32);
    let cx = (probs.clone() * angles.clone().cos().unsqueeze::<2>()).sum_dim(1).squeeze_dim::<1>(1);
    let sx = (probs.clone() * angles.sin().unsqueeze::<2>()).sum_dim(1).squeeze_dim::<1>(1);
    let norm = (cx.clone().square() + sx.clone().square()).add_scalar(1e-12).sqrt();
    YawEstimate { cos: cx / norm.clone(), sin: sx / norm, probs }
}

/// Rotate latents `[N, C, H, W]` counter-clockwise (seen from above) by the yaws given as
/// unit vectors, with bilinear resampling; cells from outside the grid are zero.
pub fn rotate(latent: Tensor<4>, cos: Tensor<1>, sin: Tensor<1>) -> Tensor<4> {
    let dims = latent.dims();
    let n = dims[0];
    let zeros = cos.zeros_like();
    // Output (x, y) samples the input at (cos x - sin y, sin x + cos y): see the module docs.
    let row0 = Tensor::stack::<2>(vec![cos.clone(), sin.clone().neg(), zeros.clone()], 1);
    let row1 = Tensor::stack::<2>(vec![sin, cos, zeros], 1);
    let theta = Tensor::stack::<3>(vec![row0, row1], 1);
    debug_assert_eq!(theta.dims(), [n, 2, 3]);
    let grid = affine_grid_2d(theta, dims);
    latent.grid_sample_2d(grid, sample_options())
}
