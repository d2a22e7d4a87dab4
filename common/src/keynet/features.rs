//! Keypoints and descriptors from the network's dense output, and their matching: non-maximum
//! suppression on the heatmap, descriptors interpolated at the keypoints, mutual nearest
//! neighbours with a distance and a ratio test.

use serde::{Deserialize, Serialize};

use super::net::{BLOCK, DenseKeypoints};
use crate::register::matching::mutual_matches;

/// Extraction and matching settings of the learned keypoints.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnedConfig {
    /// Keep heatmap peaks above this probability.
    pub min_score: f32,
    /// Non-maximum suppression radius (cells).
    pub nms_radius: usize,
    /// At most this many keypoints per DEM (strongest first).
    pub max_keypoints: usize,
    /// Keypoints stay this many cells inside the border.
    pub margin: usize,
    /// Largest descriptor distance (Euclidean, unit vectors) of an accepted match.
    pub max_distance: f32,
    /// Best / second-best distance ratio of an accepted match.
    pub ratio: f32,
}

impl Default for LearnedConfig {
    fn default() -> Self {
        Self { min_score: 0.001, nms_radius: 2, max_keypoints: 400, margin: 4, max_distance: 1.0, ratio: 0.9 }
    }
}

/// Keypoints of one DEM with unit descriptors.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LearnedFeatures {
    /// Positions in metric-cell coordinates (see [`crate::register::grid::Grid`]).
    pub points: Vec<[f32; 2]>,
    /// Descriptor length.
    pub dim: usize,
    /// Descriptors, `dim` values per point.
    pub descriptors: Vec<f32>,
}

impl LearnedFeatures {
    /// Number of keypoints.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether there is no keypoint.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    fn descriptor(&self, i: usize) -> &[f32] {
        &self.descriptors[i * self.dim..(i + 1) * self.dim]
    }
}

/// Heatmap peaks as `(row, col, score)`, strongest first.
pub fn peaks(dense: &DenseKeypoints, cfg: &LearnedConfig) -> Vec<(usize, usize, f32)> {
    let n = dense.n;
    let r = cfg.nms_radius as isize;
    let (lo, hi) = (cfg.margin, n.saturating_sub(cfg.margin));
    let mut out = Vec::new();
    for row in lo..hi {
        for col in lo..hi {
            let v = dense.heat[row * n + col];
            if v < cfg.min_score {
                continue;
            }
            let is_peak = (-r..=r).all(|dr| {
                (-r..=r).all(|dc| {
                    let (rr, cc) = (row as isize + dr, col as isize + dc);
                    if (dr == 0 && dc == 0) || rr < 0 || cc < 0 || rr >= n as isize || cc >= n as isize {
                        return true;
                    }
                    let w = dense.heat[rr as usize * n + cc as usize];
                    // Ties go to the first cell in row-major order.
                    w < v || (w == v && (dr, dc) > (0, 0))
                })
            });
            if is_peak {
                out.push((row, col, v));
            }
        }
    }
    out.sort_by(|a, b| b.2.total_cmp(&a.2));
    out.truncate(cfg.max_keypoints);
    out
}

/// Unit descriptor at cell `(row, col)`, interpolated bilinearly between block centres.
pub fn descriptor_at(dense: &DenseKeypoints, row: f32, col: f32) -> Vec<f32> {
    let s = dense.n / BLOCK;
    let to_block = |p: f32| ((p + 0.5) / BLOCK as f32 - 0.5).clamp(0.0, (s - 1) as f32);
    let (br, bc) = (to_block(row), to_block(col));
    let (r0, c0) = ((br.floor() as usize).min(s.saturating_sub(2)), (bc.floor() as usize).min(s.saturating_sub(2)));
    let (fr, fc) = (br - r0 as f32, bc - c0 as f32);
    let (r1, c1) = ((r0 + 1).min(s - 1), (c0 + 1).min(s - 1));
    let mut d: Vec<f32> = (0..dense.dim)
        .map(|ch| {
            let at = |r: usize, c: usize| dense.descriptors[(ch * s + r) * s + c];
            let top = at(r0, c0) + (at(r0, c1) - at(r0, c0)) * fc;
            let bottom = at(r1, c0) + (at(r1, c1) - at(r1, c0)) * fc;
            top + (bottom - top) * fr
        })
        .collect();
    let len = d.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
    d.iter_mut().for_each(|v| *v /= len);
    d
}

/// Keypoints and descriptors of one DEM's dense output.
pub fn extract(dense: &DenseKeypoints, cfg: &LearnedConfig) -> LearnedFeatures {
    let half = dense.n as f32 * 0.5;
    let mut f = LearnedFeatures { dim: dense.dim, ..LearnedFeatures::default() };
    for (row, col, _) in peaks(dense, cfg) {
        f.points.push([half - row as f32 - 0.5, half - col as f32 - 0.5]);
        f.descriptors.extend(descriptor_at(dense, row as f32, col as f32));
    }
    f
}

/// Dot product with eight independent partial sums, so the compiler can use SIMD lanes (a
/// single running sum forces one add after another).
fn dot(a: &[f32], b: &[f32]) -> f32 {
    const LANES: usize = 8;
    let mut acc = [0.0f32; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let tail: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for k in 0..LANES {
            acc[k] += x[k] * y[k];
        }
    }
    acc.iter().sum::<f32>() + tail
}

fn distance(a: &[f32], b: &[f32]) -> f32 {
    // Unit vectors: |a - b|^2 = 2 - 2 a.b.
    (2.0 - 2.0 * dot(a, b)).max(0.0).sqrt()
}

/// Mutual nearest neighbours that pass the distance and ratio tests: `(index in a, index in b)`.
pub fn match_learned(a: &LearnedFeatures, b: &LearnedFeatures, cfg: &LearnedConfig) -> Vec<(usize, usize)> {
    let dist = |i, j| distance(a.descriptor(i), b.descriptor(j));
    mutual_matches(a.len(), b.len(), dist, cfg.max_distance, cfg.ratio)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dense_with(n: usize, peaks_at: &[(usize, usize, f32)], dim: usize) -> DenseKeypoints {
        let mut heat = vec![0.0; n * n];
        for &(r, c, v) in peaks_at {
            heat[r * n + c] = v;
        }
        let s = n / BLOCK;
        // Descriptor of block b: a one-hot on channel b % dim.
        let mut descriptors = vec![0.0; dim * s * s];
        for b in 0..s * s {
            descriptors[(b % dim) * s * s + b] = 1.0;
        }
        DenseKeypoints { n, heat, dim, descriptors }
    }

    /// NMS keeps the strongest of two close peaks and both of two far ones, strongest
    /// first, and nothing inside the margin.
    #[test]
    fn peaks_suppress_neighbours_and_respect_the_margin() {
        let cfg = LearnedConfig { margin: 2, ..LearnedConfig::default() };
        let d = dense_with(16, &[(5, 5, 0.5), (6, 6, 0.4), (10, 12, 0.8), (1, 8, 0.9)], 4);
        let p = peaks(&d, &cfg);
        assert_eq!(p.iter().map(|&(r, c, _)| (r, c)).collect::<Vec<_>>(), vec![(10, 12), (5, 5)]);
    }

    /// At a block centre the interpolated descriptor is that block's descriptor.
    #[test]
    fn descriptor_at_a_block_centre_is_the_blocks() {
        let d = dense_with(16, &[], 16);
        // Block (1, 2) has its centre at cell (5.5, 9.5); its descriptor is one-hot on 6.
        let v = descriptor_at(&d, 5.5, 9.5);
        assert!((v[6] - 1.0).abs() < 1e-6 && v.iter().map(|x| x.abs()).sum::<f32>() < 1.0 + 1e-5);
    }

    /// The lane-split dot product equals the plain one, with and without a tail.
    #[test]
    fn dot_matches_the_plain_sum() {
        for len in [0, 3, 8, 32, 37] {
            let a: Vec<f32> = (0..len).map(|i| (i as f32 * 0.7).sin()).collect();
            let b: Vec<f32> = (0..len).map(|i| (i as f32 * 1.3).cos()).collect();
            let plain: f32 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
            assert!((dot(&a, &b) - plain).abs() < 1e-5, "length {len}");
        }
    }

    /// Matching pairs identical descriptors and drops an ambiguous one (ratio test).
    #[test]
    fn mutual_matching_with_ratio_test() {
        let f = |v: &[[f32; 2]]| LearnedFeatures {
            points: vec![[0.0, 0.0]; v.len()],
            dim: 2,
            descriptors: v.iter().flat_map(|d| d.iter().copied()).collect(),
        };
        let s = std::f32::consts::FRAC_1_SQRT_2;
        let a = f(&[[1.0, 0.0], [0.0, 1.0]]);
        let b = f(&[[0.0, 1.0], [1.0, 0.0], [s, s]]);
        let cfg = LearnedConfig { ratio: 0.9, ..LearnedConfig::default() };
        assert_eq!(match_learned(&a, &b, &cfg), vec![(0, 1), (1, 0)]);
        let tight = LearnedConfig { ratio: 0.1, ..cfg };
        // a[0] has two near neighbours in b2 (0.10 and 0.14 away): ambiguous at ratio 0.1.
        let b2 = f(&[[0.0, 1.0], [0.99, 0.141], [0.995, 0.0999]]);
        assert_eq!(match_learned(&a, &b2, &tight), vec![(1, 0)]);
    }
}
