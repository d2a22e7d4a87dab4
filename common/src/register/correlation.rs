//! A dense translation search given a yaw, for the pairs whose keypoints find no consensus:
//! the candidate's DEM turned by the yaw is correlated with the reference over every shift
//! at once (phase correlation: Kuglin and Hines 1975), the highest peak within the allowed
//! shift gives the translation, the dense refinement of [`super::se2`] polishes it, and the
//! zero-mean correlation of the two DEMs over the cells where either has structure scores
//! it. It needs no keypoint that repeats between the two scans, only the layout of the
//! scene (long walls, hedges, kerbs), which is what a drive past a place at a few metres'
//! offset keeps when its corners do not.

use std::sync::{Arc, Mutex, OnceLock};

use rustfft::num_complex::Complex32;
use rustfft::{Fft, FftPlanner};

use super::grid::Grid;
use super::se2::{Se2, Se2Config, refine_dense};
use crate::keynet::warp::Warp;

/// Settings of the dense translation search.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CorrelationConfig {
    /// Largest translation searched (metres); 0 turns the search off.
    pub max_shift_m: f32,
    /// Lowest overlap correlation (in [-1, 1]) that counts as a registration.
    pub min_score: f32,
    /// Peaks of the phase correlation refined and scored per yaw hypothesis (the best
    /// score wins; at least 1).
    pub peaks: usize,
}

impl Default for CorrelationConfig {
    /// Off (the keypoints alone register); when it is turned on, a score line of 0.5 and
    /// the highest peak alone.
    fn default() -> Self {
        Self { max_shift_m: 0.0, min_score: 0.5, peaks: 1 }
    }
}

impl CorrelationConfig {
    /// Whether the search runs.
    pub fn enabled(&self) -> bool {
        self.max_shift_m > 0.0
    }
}

/// The translation the correlation found for one yaw, refined, and its overlap score.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Correlated {
    /// The yaw hypothesis that seeded it (radians).
    pub seed_yaw: f32,
    /// `p_a = R(yaw) p_b + t`, translation in cells.
    pub motion: Se2,
    /// Zero-mean correlation of a and the moved b over the cells where either has structure.
    pub score: f32,
}

/// Cells whose value is above this count as structure (the dense refinement's line).
const STRUCTURE: f32 = 0.05;

/// A DEM's 2-D Fourier transform, zero-padded to twice its side (so that a shift does not
/// wrap onto the other edge), in the transposed layout [`fft2`] leaves.
struct Spectrum2 {
    side: usize,
    data: Vec<Complex32>,
}

/// The transform of `side` points, planned once per length.
fn plan(side: usize, inverse: bool) -> Arc<dyn Fft<f32>> {
    static PLANNER: OnceLock<Mutex<FftPlanner<f32>>> = OnceLock::new();
    let mut planner = PLANNER.get_or_init(|| Mutex::new(FftPlanner::new())).lock().unwrap_or_else(|e| e.into_inner());
    if inverse { planner.plan_fft_inverse(side) } else { planner.plan_fft_forward(side) }
}

/// Transpose a square `m x m` matrix in place.
fn transpose(data: &mut [Complex32], m: usize) {
    for r in 0..m {
        for c in r + 1..m {
            data.swap(r * m + c, c * m + r);
        }
    }
}

/// Rows, transpose, rows: the forward transform leaves `[k_col][k_row]`, and the inverse of
/// that layout gives back `[row][col]`.
fn fft2(data: &mut [Complex32], m: usize, inverse: bool) {
    let fft = plan(m, inverse);
    fft.process(data);
    transpose(data, m);
    fft.process(data);
}

impl Spectrum2 {
    /// The transform of `grid` less its mean over the cells with structure (empty cells
    /// stay 0, so the padding and the unseen parts weigh nothing).
    fn of(grid: &Grid) -> Self {
        let (n, m) = (grid.n, 2 * grid.n);
        let (sum, count) =
            grid.data.iter().filter(|v| **v > STRUCTURE).fold((0.0f32, 0usize), |(s, k), v| (s + v, k + 1));
        let mean = sum / count.max(1) as f32;
        let mut data = vec![Complex32::new(0.0, 0.0); m * m];
        for r in 0..n {
            for c in 0..n {
                let v = grid.data[r * n + c];
                if v > STRUCTURE {
                    data[r * m + c] = Complex32::new(v - mean, 0.0);
                }
            }
        }
        fft2(&mut data, m, false);
        Self { side: n, data }
    }
}

/// Peaks of the phase correlation closer than this (cells, in both axes) to a stronger one
/// are the same peak.
const PEAK_SEPARATION: isize = 2;

/// The phase correlation's `peaks` highest separated peaks within `max_shift` cells, best
/// first: each the translation (cells, sub-cell by a parabola through the peak's
/// neighbours) that moves `b_turned` onto a.
fn peak_shifts(a: &Spectrum2, b_turned: &Spectrum2, max_shift: f32, peaks: usize) -> Vec<[f32; 2]> {
    let (n, m) = (a.side, 2 * a.side);
    if b_turned.side != n {
        return Vec::new();
    }
    let mut cross: Vec<Complex32> = a
        .data
        .iter()
        .zip(&b_turned.data)
        .map(|(x, y)| {
            let p = x * y.conj();
            p / (p.norm() + 1e-9)
        })
        .collect();
    fft2(&mut cross, m, true);
    let limit = (max_shift.floor() as isize).min(n as isize - 1);
    let wrap = |d: isize| d.rem_euclid(m as isize) as usize;
    let value = |dr: isize, dc: isize| cross[wrap(dr) * m + wrap(dc)].re;
    let mut cells: Vec<(f32, isize, isize)> = (-limit..=limit)
        .flat_map(|dr| (-limit..=limit).map(move |dc| (dr, dc)))
        .filter(|&(dr, dc)| ((dr * dr + dc * dc) as f32).sqrt() <= max_shift)
        .map(|(dr, dc)| (value(dr, dc), dr, dc))
        .collect();
    cells.sort_by(|x, y| y.0.total_cmp(&x.0));
    let mut kept: Vec<(f32, isize, isize)> = Vec::new();
    for c in cells {
        if kept.len() == peaks {
            break;
        }
        if kept.iter().all(|k| (k.1 - c.1).abs() > PEAK_SEPARATION || (k.2 - c.2).abs() > PEAK_SEPARATION) {
            kept.push(c);
        }
    }
    kept.into_iter()
        .map(|(v, dr, dc)| {
            let vertex = |lo: f32, hi: f32| {
                let denom = lo - 2.0 * v + hi;
                if denom < 0.0 { (0.5 * (lo - hi) / denom).clamp(-0.5, 0.5) } else { 0.0 }
            };
            let fr = dr as f32 + vertex(value(dr - 1, dc), value(dr + 1, dc));
            let fc = dc as f32 + vertex(value(dr, dc - 1), value(dr, dc + 1));
            // a(row, col) matches b_turned(row - fr, col - fc); x falls as the row grows, y
            // as the column grows, so the translation in metric cells is (-fr, -fc).
            [-fr, -fc]
        })
        .collect()
}

/// Zero-mean correlation of `a` and `b` moved by `m` (`b(R^T (x - t))`), over the cells of
/// a where either has structure; 0 when fewer than 2 cells take part or one side is flat.
pub fn overlap_score(a: &Grid, b: &Grid, m: &Se2) -> f32 {
    let (s, c) = m.yaw.sin_cos();
    let mut pairs = Vec::new();
    for r in 0..a.n {
        for col in 0..a.n {
            let [x, y] = a.cell_xy(r, col);
            let (dx, dy) = (x - m.t[0], y - m.t[1]);
            let (va, vb) = (a.data[r * a.n + col], b.sample(c * dx + s * dy, -s * dx + c * dy));
            if va > STRUCTURE || vb > STRUCTURE {
                pairs.push((va as f64, vb as f64));
            }
        }
    }
    let k = pairs.len() as f64;
    if pairs.len() < 2 {
        return 0.0;
    }
    let (ma, mb) = pairs.iter().fold((0.0, 0.0), |(x, y), p| (x + p.0 / k, y + p.1 / k));
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (va, vb) in pairs {
        sab += (va - ma) * (vb - mb);
        saa += (va - ma) * (va - ma);
        sbb += (vb - mb) * (vb - mb);
    }
    if saa <= 0.0 || sbb <= 0.0 { 0.0 } else { (sab / (saa * sbb).sqrt()) as f32 }
}

/// For each yaw (radians), the translations of the phase correlation's `cfg.peaks` best
/// peaks within `max_shift` cells, each refined densely; the best-scoring one at or above
/// `cfg.min_score`. `a` and `b` are the smoothed DEMs.
pub fn correlate_hypotheses(
    a: &Grid,
    b: &Grid,
    yaws: &[f32],
    max_shift: f32,
    cfg: &CorrelationConfig,
    se2: &Se2Config,
) -> Option<Correlated> {
    if a.n != b.n || yaws.is_empty() || max_shift <= 0.0 {
        return None;
    }
    let spectrum_a = Spectrum2::of(a);
    let mut best: Option<Correlated> = None;
    for &yaw in yaws {
        for t in
            peak_shifts(&spectrum_a, &Spectrum2::of(&Warp { yaw, t: [0.0, 0.0] }.grid(b)), max_shift, cfg.peaks.max(1))
        {
            let motion = refine_dense(a, b, Se2 { yaw, t }, se2);
            let score = overlap_score(a, b, &motion);
            if score >= cfg.min_score && best.is_none_or(|c| score > c.score) {
                best = Some(Correlated { seed_yaw: yaw, motion, score });
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::register::keypoints::tests::scene;

    /// The search on, with the default score line and one peak.
    fn on() -> CorrelationConfig {
        CorrelationConfig { max_shift_m: 10.0, ..CorrelationConfig::default() }
    }

    /// The boxes scene turned and shifted is found again from the true yaw alone, to a
    /// tenth of a cell, with a high score; a shift beyond the search is not found.
    #[test]
    fn correlation_recovers_a_turned_and_shifted_scene() {
        let (yaw, shift) = (0.3f32, [7.0f32, -5.0f32]);
        let a = scene(96, [0.0, 0.0], 0.0).blurred(1.0);
        let b = scene(96, shift, yaw).blurred(1.0);
        // b shows a's point p at R(yaw) p + shift, so p_a = R(-yaw) (p_b - shift).
        let (s, c) = (-yaw).sin_cos();
        let t = [-(c * shift[0] - s * shift[1]), -(s * shift[0] + c * shift[1])];
        let found = correlate_hypotheses(&a, &b, &[-yaw], 12.0, &on(), &Se2Config::default()).expect("registered");
        let m = found.motion;
        assert!((m.t[0] - t[0]).abs() < 0.1 && (m.t[1] - t[1]).abs() < 0.1, "{m:?} against {t:?}");
        assert!(found.score > 0.9, "{found:?}");
        assert!(correlate_hypotheses(&a, &b, &[-yaw], 4.0, &on(), &Se2Config::default()).is_none());
    }

    /// Of several yaws, the true one wins; a wrong yaw alone scores below the line.
    #[test]
    fn the_true_yaw_scores_best() {
        let a = scene(96, [0.0, 0.0], 0.0).blurred(1.0);
        let b = scene(96, [3.0, 2.0], 0.0).blurred(1.0);
        let found = correlate_hypotheses(&a, &b, &[0.6, 0.0, -0.6], 10.0, &on(), &Se2Config::default()).unwrap();
        assert!(found.motion.yaw.abs() < 0.01, "{found:?}");
        assert!((found.motion.t[0] + 3.0).abs() < 0.1 && (found.motion.t[1] + 2.0).abs() < 0.1, "{found:?}");
        assert!(correlate_hypotheses(&a, &b, &[0.6], 10.0, &on(), &Se2Config::default()).is_none());
    }

    /// Several peaks come best first, the first the single best one, and no two within the
    /// separation of each other.
    #[test]
    fn peaks_are_separated_and_best_first() {
        let a = scene(96, [0.0, 0.0], 0.0).blurred(1.0);
        let b = scene(96, [3.0, 2.0], 0.0).blurred(1.0);
        let (sa, sb) = (Spectrum2::of(&a), Spectrum2::of(&b));
        let one = peak_shifts(&sa, &sb, 10.0, 1);
        let three = peak_shifts(&sa, &sb, 10.0, 3);
        assert_eq!((one.len(), three.len()), (1, 3));
        assert_eq!(one[0], three[0]);
        assert!((one[0][0] + 3.0).abs() < 0.2 && (one[0][1] + 2.0).abs() < 0.2, "{one:?}");
        for (i, p) in three.iter().enumerate() {
            for q in &three[i + 1..] {
                let apart = (p[0] - q[0]).abs().max((p[1] - q[1]).abs());
                assert!(apart > PEAK_SEPARATION as f32 - 1.0, "{three:?}");
            }
        }
    }

    /// The overlap score is 1 for a grid against itself, 0 against a flat grid.
    #[test]
    fn overlap_score_is_a_correlation() {
        let a = scene(64, [0.0, 0.0], 0.0);
        let zero = Se2 { yaw: 0.0, t: [0.0, 0.0] };
        assert!((overlap_score(&a, &a, &zero) - 1.0).abs() < 1e-5);
        let flat = Grid { n: 64, data: vec![0.0; 64 * 64] };
        assert_eq!(overlap_score(&a, &flat, &zero), 0.0);
    }
}
