//! Classical keypoints on a (decoded) DEM: Harris corners and binary BRIEF descriptors
//! steered by a known yaw, matched by Hamming distance with a mutual-nearest and ratio test.
//!
//! This is the ORB recipe MapClosures applies to its density maps, with one change: instead
//! of an intensity-centroid orientation per keypoint, the descriptor pattern of the
//! candidate DEM is turned by the DYT yaw, so both DEMs are described in the same (query)
//! orientation. Heights rather than intensities are compared; the DEM is smoothed first.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::grid::Grid;
use super::matching::mutual_matches;

/// Detector and descriptor settings.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeypointConfig {
    /// Gaussian smoothing of the DEM before anything else (cells).
    pub smooth_sigma: f32,
    /// Gaussian window of the Harris structure tensor (cells).
    pub window_sigma: f32,
    /// Harris `k`.
    pub harris_k: f32,
    /// Keep responses above this share of the strongest one.
    pub min_relative_response: f32,
    /// Non-maximum suppression radius (cells).
    pub nms_radius: usize,
    /// At most this many keypoints per DEM (strongest first).
    pub max_keypoints: usize,
    /// Radius of the BRIEF sampling pattern (cells).
    pub patch_radius: f32,
    /// Largest Hamming distance of an accepted match (of 256 bits).
    pub max_hamming: u32,
    /// Best / second-best distance ratio of an accepted match.
    pub ratio: f32,
}

impl Default for KeypointConfig {
    fn default() -> Self {
        Self {
            smooth_sigma: 1.0,
            window_sigma: 1.5,
            harris_k: 0.04,
            min_relative_response: 1e-5,
            nms_radius: 2,
            max_keypoints: 400,
            patch_radius: 12.0,
            max_hamming: 90,
            ratio: 0.9,
        }
    }
}

/// A 256-bit binary descriptor.
pub type Descriptor = [u64; 4];

/// Keypoints of one DEM with their descriptors.
#[derive(Clone, Debug, Default)]
pub struct Features {
    /// Positions in metric-cell coordinates (see [`Grid`]).
    pub points: Vec<[f32; 2]>,
    /// One descriptor per point.
    pub descriptors: Vec<Descriptor>,
}

/// The BRIEF test pattern: 256 pairs of offsets (cells), Gaussian around the keypoint,
/// fixed by a seed so every process describes the same way.
fn pattern(radius: f32) -> Vec<([f32; 2], [f32; 2])> {
    let mut rng = ChaCha8Rng::seed_from_u64(0xB41EF);
    let normal = rand_distr::Normal::new(0.0f32, radius / 2.0).expect("valid sigma");
    let mut draw = || loop {
        let p = [rng.sample(normal), rng.sample(normal)];
        if p[0].hypot(p[1]) <= radius {
            return p;
        }
    };
    (0..256).map(|_| (draw(), draw())).collect()
}

/// Running maximum over `2 radius + 1` neighbours along rows (`stride` 1) or columns
/// (`stride` n).
fn max_filter(v: &[f32], n: usize, radius: usize, along_rows: bool) -> Vec<f32> {
    let mut out = vec![f32::NEG_INFINITY; n * n];
    for a in 0..n {
        for b in 0..n {
            let (lo, hi) = (b.saturating_sub(radius), (b + radius).min(n - 1));
            let at = |k: usize| if along_rows { v[a * n + k] } else { v[k * n + a] };
            let m = (lo..=hi).map(at).fold(f32::NEG_INFINITY, f32::max);
            out[if along_rows { a * n + b } else { b * n + a }] = m;
        }
    }
    out
}

/// Harris corners of a smoothed grid, strongest first, at least `margin` cells inside.
fn harris(g: &Grid, cfg: &KeypointConfig, margin: f32) -> Vec<[f32; 2]> {
    let n = g.n;
    let (mut xx, mut yy, mut xy) = (vec![0.0; n * n], vec![0.0; n * n], vec![0.0; n * n]);
    let d = &g.data;
    for r in 1..n - 1 {
        let (up, mid, down) = ((r - 1) * n, r * n, (r + 1) * n);
        for c in 1..n - 1 {
            let gr = (d[down + c - 1] + 2.0 * d[down + c] + d[down + c + 1])
                - (d[up + c - 1] + 2.0 * d[up + c] + d[up + c + 1]);
            let gc = (d[up + c + 1] + 2.0 * d[mid + c + 1] + d[down + c + 1])
                - (d[up + c - 1] + 2.0 * d[mid + c - 1] + d[down + c - 1]);
            xx[mid + c] = gr * gr;
            yy[mid + c] = gc * gc;
            xy[mid + c] = gr * gc;
        }
    }
    let blur = |d: Vec<f32>| Grid { n, data: d }.blurred(cfg.window_sigma).data;
    let (xx, yy, xy) = (blur(xx), blur(yy), blur(xy));
    let response: Vec<f32> = (0..n * n)
        .map(|i| {
            let tr = xx[i] + yy[i];
            xx[i] * yy[i] - xy[i] * xy[i] - cfg.harris_k * tr * tr
        })
        .collect();
    let strongest = response.iter().copied().fold(0.0f32, f32::max);
    if strongest <= 0.0 {
        return Vec::new();
    }
    let floor = strongest * cfg.min_relative_response;
    let dilated = max_filter(&max_filter(&response, n, cfg.nms_radius, true), n, cfg.nms_radius, false);
    let mut found: Vec<(f32, [f32; 2])> = Vec::new();
    for r in 0..n {
        for c in 0..n {
            let v = response[r * n + c];
            let xy = g.cell_xy(r, c);
            if v > floor && v >= dilated[r * n + c] && g.inside(xy[0], xy[1], margin) {
                found.push((v, xy));
            }
        }
    }
    found.sort_by(|a, b| b.0.total_cmp(&a.0));
    found.truncate(cfg.max_keypoints);
    found.into_iter().map(|(_, p)| p).collect()
}

/// Keypoints and descriptors of a DEM (heights in metres) already smoothed by
/// `cfg.smooth_sigma` ([`Grid::blurred`]). `yaw` (radians) is the rotation that turns this
/// DEM onto the reference orientation (0 for the query, the DYT yaw for a candidate): the
/// pattern is turned by `-yaw`, so it covers the same ground as the reference's upright
/// pattern.
pub fn describe(smooth: &Grid, yaw: f32, cfg: &KeypointConfig) -> Features {
    describe_points(smooth, detect(smooth, cfg), yaw, cfg)
}

/// Keypoints of a smoothed DEM (Harris corners far enough inside for a full pattern).
pub fn detect(smooth: &Grid, cfg: &KeypointConfig) -> Vec<[f32; 2]> {
    harris(smooth, cfg, cfg.patch_radius * 0.5)
}

/// Descriptors of given keypoints of a smoothed DEM, the pattern turned by `-yaw` (see
/// [`describe`]).
pub fn describe_points(smooth: &Grid, points: Vec<[f32; 2]>, yaw: f32, cfg: &KeypointConfig) -> Features {
    let pairs = turned_pattern(&pattern(cfg.patch_radius), -yaw);
    let descriptors = points.iter().map(|p| brief(smooth, *p, &pairs)).collect();
    Features { points, descriptors }
}

/// The pattern's offsets turned by `angle` (radians, counter-clockwise).
fn turned_pattern(pattern: &[([f32; 2], [f32; 2])], angle: f32) -> Vec<([f32; 2], [f32; 2])> {
    let (s, c) = angle.sin_cos();
    let turn = |d: [f32; 2]| [c * d[0] - s * d[1], s * d[0] + c * d[1]];
    pattern.iter().map(|(a, b)| (turn(*a), turn(*b))).collect()
}

/// The binary descriptor at `p`: bit k is set when the first point of pair k is lower.
fn brief(smooth: &Grid, p: [f32; 2], pairs: &[([f32; 2], [f32; 2])]) -> Descriptor {
    let mut d = [0u64; 4];
    for (bit, (a, b)) in pairs.iter().enumerate() {
        let va = smooth.sample(p[0] + a[0], p[1] + a[1]);
        let vb = smooth.sample(p[0] + b[0], p[1] + b[1]);
        if va < vb {
            d[bit / 64] |= 1 << (bit % 64);
        }
    }
    d
}

fn hamming(a: &Descriptor, b: &Descriptor) -> u32 {
    a.iter().zip(b).map(|(x, y)| (x ^ y).count_ones()).sum()
}

/// Mutual nearest neighbours under the Hamming distance that also pass the distance and
/// ratio tests: pairs `(index in a, index in b)`.
pub fn match_features(a: &Features, b: &Features, cfg: &KeypointConfig) -> Vec<(usize, usize)> {
    let dist = |i: usize, j: usize| hamming(&a.descriptors[i], &b.descriptors[j]) as f32;
    mutual_matches(a.descriptors.len(), b.descriptors.len(), dist, cfg.max_hamming as f32, cfg.ratio)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A DEM with a few box-shaped "buildings" and a wall.
    pub(crate) fn scene(n: usize, shift: [f32; 2], yaw: f32) -> Grid {
        let boxes = [
            ([10.0, 5.0], [3.0, 2.0], 6.0),
            ([-12.0, 8.0], [2.0, 4.0], 9.0),
            ([4.0, -14.0], [4.0, 2.5], 4.0),
            ([-6.0, -9.0], [2.5, 2.5], 7.0),
            ([18.0, -4.0], [2.0, 5.0], 3.0),
            ([-20.0, -20.0], [3.0, 3.0], 5.0),
            ([22.0, 18.0], [2.0, 3.0], 8.0),
            ([-3.0, 20.0], [4.0, 2.0], 2.5),
        ];
        let (s, c) = yaw.sin_cos();
        let mut g = Grid::new(n, vec![0.0; n * n]).unwrap();
        for r in 0..n {
            for col in 0..n {
                let [x, y] = g.cell_xy(r, col);
                // Scene point seen at (x, y) after the scene is turned by yaw and shifted.
                let (px, py) = (x - shift[0], y - shift[1]);
                let (wx, wy) = (c * px + s * py, -s * px + c * py);
                for (centre, half, h) in boxes {
                    if (wx - centre[0]).abs() <= half[0] && (wy - centre[1]).abs() <= half[1] {
                        g.data[r * n + col] = h;
                    }
                }
            }
        }
        g
    }

    /// Corners of a synthetic scene are found and, with the pattern steered by the true yaw,
    /// most matches of a turned and shifted copy are geometrically right.
    #[test]
    fn steered_descriptors_match_a_turned_scene() {
        let cfg = KeypointConfig::default();
        let yaw = 0.7f32;
        let a = scene(96, [0.0, 0.0], 0.0);
        let b = scene(96, [0.0, 0.0], -yaw);
        let fa = describe(&a.blurred(cfg.smooth_sigma), 0.0, &cfg);
        let fb = describe(&b.blurred(cfg.smooth_sigma), yaw, &cfg);
        assert!(fa.points.len() >= 16, "{} corners: {:?}", fa.points.len(), fa.points);
        let matches = match_features(&fa, &fb, &cfg);
        let (s, c) = yaw.sin_cos();
        let good = matches
            .iter()
            .filter(|&&(i, j)| {
                let [x, y] = fb.points[j];
                let p = [c * x - s * y, s * x + c * y];
                (p[0] - fa.points[i][0]).hypot(p[1] - fa.points[i][1]) < 2.0
            })
            .count();
        assert!(good >= 8 && good * 10 >= matches.len() * 7, "{good} good of {} matches", matches.len());
    }
}
