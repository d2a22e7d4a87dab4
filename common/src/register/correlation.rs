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
use super::ncc::masked_ncc;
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
    /// Peaks of the correlation refined and scored per yaw hypothesis (the best score
    /// wins; at least 1).
    pub peaks: usize,
    /// The correlation whose peaks are the candidate shifts.
    pub statistic: Statistic,
}

impl Default for CorrelationConfig {
    /// Off (the keypoints alone register); when it is turned on, a score line of 0.5, the
    /// highest peak alone, of the phase correlation.
    fn default() -> Self {
        Self { max_shift_m: 0.0, min_score: 0.5, peaks: 1, statistic: Statistic::Phase }
    }
}

/// The correlation over every shift that proposes the dense search's translations.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Statistic {
    /// Phase correlation of the cells with structure (Kuglin and Hines 1975).
    #[default]
    Phase,
    /// Normalised cross-correlation over the cells both DEMs saw at each shift
    /// ([`super::ncc`]): each DEM's square and the window of [`Se2Config`].
    MaskedNcc,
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
pub(super) fn fft2(data: &mut [Complex32], m: usize, inverse: bool) {
    let fft = plan(m, inverse);
    fft.process(data);
    transpose(data, m);
    fft.process(data);
}

impl Spectrum2 {
    /// The transform of `grid` less its mean over the cells with structure inside the
    /// window (empty cells and those outside stay 0, so the padding and the unseen parts
    /// weigh nothing).
    fn of(grid: &Grid, window: &Se2Config) -> Self {
        let n = grid.n;
        let seen = |i: usize| grid.data[i] > STRUCTURE && window.in_window(grid.cell_xy(i / n, i % n), n, 0.0);
        let (sum, count) =
            (0..n * n).filter(|&i| seen(i)).fold((0.0f32, 0usize), |(s, k), i| (s + grid.data[i], k + 1));
        let mean = sum / count.max(1) as f32;
        Self { side: n, data: padded_spectrum(n, |i| if seen(i) { grid.data[i] - mean } else { 0.0 }) }
    }
}

/// The `n x n` field `value` (row-major) zero-padded to twice its side and transformed, in
/// the layout [`fft2`] leaves.
pub(super) fn padded_spectrum(n: usize, value: impl Fn(usize) -> f32) -> Vec<Complex32> {
    let m = 2 * n;
    let mut data = vec![Complex32::new(0.0, 0.0); m * m];
    for r in 0..n {
        for c in 0..n {
            data[r * m + c] = Complex32::new(value(r * n + c), 0.0);
        }
    }
    fft2(&mut data, m, false);
    data
}

/// Peaks of the phase correlation closer than this (cells, in both axes) to a stronger one
/// are the same peak.
const PEAK_SEPARATION: isize = 2;

/// The phase correlation of a and `b_turned` over every shift: `m x m` values (`m` twice
/// the side), row-major, a shift of `(dr, dc)` cells at `(dr mod m, dc mod m)`.
fn phase_surface(a: &Spectrum2, b_turned: &Spectrum2) -> Vec<f32> {
    let m = 2 * a.side;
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
    cross.iter().map(|c| c.re).collect()
}

/// The `peaks` highest separated peaks of a correlation surface of an `n x n` pair (laid
/// out as [`phase_surface`]'s) within `max_shift` cells, best first: each the translation
/// (cells, sub-cell by a parabola through the peak's neighbours) that moves b onto a.
pub(super) fn surface_peaks(surface: &[f32], n: usize, max_shift: f32, peaks: usize) -> Vec<[f32; 2]> {
    let m = 2 * n;
    if surface.len() != m * m {
        return Vec::new();
    }
    let limit = (max_shift.floor() as isize).min(n as isize - 1);
    let wrap = |d: isize| d.rem_euclid(m as isize) as usize;
    let value = |dr: isize, dc: isize| surface[wrap(dr) * m + wrap(dc)];
    let mut cells: Vec<(f32, isize, isize)> = (-limit..=limit)
        .flat_map(|dr| (-limit..=limit).map(move |dc| (dr, dc)))
        .filter(|&(dr, dc)| ((dr * dr + dc * dc) as f32).sqrt() <= max_shift)
        .map(|(dr, dc)| (value(dr, dc), dr, dc))
        .filter(|c| c.0.is_finite())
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
                if denom < 0.0 && denom.is_finite() { (0.5 * (lo - hi) / denom).clamp(-0.5, 0.5) } else { 0.0 }
            };
            let fr = dr as f32 + vertex(value(dr - 1, dc), value(dr + 1, dc));
            let fc = dc as f32 + vertex(value(dr, dc - 1), value(dr, dc + 1));
            // a(row, col) matches b(row - fr, col - fc); x falls as the row grows, y as the
            // column grows, so the translation in metric cells is (-fr, -fc).
            [-fr, -fc]
        })
        .collect()
}

/// The phase correlation's `peaks` best peaks within `max_shift` cells ([`surface_peaks`]).
fn peak_shifts(a: &Spectrum2, b_turned: &Spectrum2, max_shift: f32, peaks: usize) -> Vec<[f32; 2]> {
    if b_turned.side != a.side {
        return Vec::new();
    }
    surface_peaks(&phase_surface(a, b_turned), a.side, max_shift, peaks)
}

/// Zero-mean correlation of `a` and `b` moved by `m` (`b(R^T (x - t))`), over the cells of
/// a where either has structure and both saw the place ([`Se2Config::both_in_window`]); 0
/// when fewer than 2 cells take part or one side is flat.
pub fn overlap_score(a: &Grid, b: &Grid, m: &Se2, window: &Se2Config) -> f32 {
    let (s, c) = m.yaw.sin_cos();
    let mut pairs = Vec::new();
    for r in 0..a.n {
        for col in 0..a.n {
            let [x, y] = a.cell_xy(r, col);
            let (dx, dy) = (x - m.t[0], y - m.t[1]);
            let xy_b = [c * dx + s * dy, -s * dx + c * dy];
            let (va, vb) = (a.data[r * a.n + col], b.sample(xy_b[0], xy_b[1]));
            if (va > STRUCTURE || vb > STRUCTURE) && window.both_in_window([x, y], xy_b, a.n) {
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
    let spectrum_a = (cfg.statistic == Statistic::Phase).then(|| Spectrum2::of(a, se2));
    let seen_a: Vec<bool> = (0..a.n * a.n).map(|i| se2.in_window(a.cell_xy(i / a.n, i % a.n), a.n, 0.0)).collect();
    let mut best: Option<Correlated> = None;
    for &yaw in yaws {
        let warp = Warp { yaw, t: [0.0, 0.0] };
        let turned = warp.grid(b);
        let shifts = match &spectrum_a {
            Some(spectrum_a) => peak_shifts(spectrum_a, &Spectrum2::of(&turned, se2), max_shift, cfg.peaks.max(1)),
            None => {
                let back = warp.inverse();
                let seen_b: Vec<bool> = (0..b.n * b.n)
                    .map(|i| {
                        let [x, y] = back.apply(b.cell_xy(i / b.n, i % b.n));
                        b.inside(x, y, 0.0) && se2.in_window([x, y], b.n, 0.0)
                    })
                    .collect();
                surface_peaks(&masked_ncc(a, &seen_a, &turned, &seen_b), a.n, max_shift, cfg.peaks.max(1))
            }
        };
        for t in shifts {
            let motion = refine_dense(a, b, Se2 { yaw, t }, se2);
            let score = overlap_score(a, b, &motion, se2);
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
        let window = Se2Config::default();
        let (sa, sb) = (Spectrum2::of(&a, &window), Spectrum2::of(&b, &window));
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

    /// A corridor seen through a disc of `radius` cells about the sensor: two walls along x
    /// that run through the whole disc, and posts on the centre line every 23 cells; the
    /// scene moved `along` cells in x.
    fn corridor(n: usize, along: f32, radius: f32) -> Grid {
        let mut g = Grid::new(n, vec![0.0; n * n]).unwrap();
        for r in 0..n {
            for col in 0..n {
                let [x, y] = g.cell_xy(r, col);
                let wx = x - along;
                let wall = (y.abs() - 12.0).abs() <= 1.0;
                let post = (wx.rem_euclid(23.0) - 11.5).abs() <= 1.0 && y.abs() <= 1.0;
                if x * x + y * y <= radius * radius {
                    g.data[r * n + col] = if post {
                        5.0
                    } else if wall {
                        3.0
                    } else {
                        0.0
                    };
                }
            }
        }
        g.blurred(1.0)
    }

    /// Driving 8 cells down a corridor seen through a disc. The walls, cut at the same
    /// place around the sensor in both views, overlap best at no shift: the phase
    /// correlation's highest peak stays there, with the truth second. The masked NCC over
    /// the disc compares only what both saw, so the posts decide and its highest peak is
    /// the truth; the overlap score over the disc also tells the truth from no shift by
    /// far more than over the whole grid.
    #[test]
    fn over_the_window_a_corridor_does_not_pull_the_shift_to_zero() {
        let (n, radius) = (96, 40.0);
        let (a, b) = (corridor(n, 0.0, radius), corridor(n, 8.0, radius));
        let (plain, disc) = (Se2Config::default(), Se2Config { window_radius_cells: radius, ..Se2Config::default() });
        let phase = peak_shifts(&Spectrum2::of(&a, &plain), &Spectrum2::of(&b, &plain), 12.0, 2);
        assert!(phase[0][0].abs() < 1.0 && (phase[1][0] + 8.0).abs() < 0.5, "{phase:?}");
        let loose = CorrelationConfig { min_score: -1.0, statistic: Statistic::MaskedNcc, ..on() };
        let found = correlate_hypotheses(&a, &b, &[0.0], 12.0, &loose, &disc).expect("a peak");
        let t = found.motion.t;
        assert!((t[0] + 8.0).abs() < 0.5 && t[1].abs() < 0.5, "{found:?}");
        let (truth, zero) = (Se2 { yaw: 0.0, t: [-8.0, 0.0] }, Se2 { yaw: 0.0, t: [0.0, 0.0] });
        let lead = |w: &Se2Config| overlap_score(&a, &b, &truth, w) - overlap_score(&a, &b, &zero, w);
        assert!(lead(&disc) > 0.2 && lead(&disc) > 5.0 * lead(&plain), "{} against {}", lead(&disc), lead(&plain));
    }

    /// The overlap score is 1 for a grid against itself, 0 against a flat grid.
    #[test]
    fn overlap_score_is_a_correlation() {
        let a = scene(64, [0.0, 0.0], 0.0);
        let zero = Se2 { yaw: 0.0, t: [0.0, 0.0] };
        assert!((overlap_score(&a, &a, &zero, &Se2Config::default()) - 1.0).abs() < 1e-5);
        let flat = Grid { n: 64, data: vec![0.0; 64 * 64] };
        assert_eq!(overlap_score(&a, &flat, &zero, &Se2Config::default()), 0.0);
    }
}
