//! Planar rigid motion between two DEMs: 1-point RANSAC given the DYT yaw, robust least
//! squares on the inliers, and a dense Gauss-Newton refinement on the heights.

use super::grid::Grid;

/// `p_a = R(yaw) p_b + t`, in metric-cell coordinates of the grids.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Se2 {
    /// Rotation (radians, counter-clockwise seen from above).
    pub yaw: f32,
    /// Translation (cells).
    pub t: [f32; 2],
}

impl Se2 {
    /// Map a point of grid b into grid a.
    pub fn apply(&self, p: [f32; 2]) -> [f32; 2] {
        let (s, c) = self.yaw.sin_cos();
        [c * p[0] - s * p[1] + self.t[0], s * p[0] + c * p[1] + self.t[1]]
    }
}

/// RANSAC and refinement settings.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Se2Config {
    /// Inlier distance (cells).
    pub inlier_cells: f32,
    /// The fitted yaw may leave the DYT yaw by at most this (degrees); beyond it the yaw
    /// stays the DYT's and only the translation is fitted.
    pub yaw_gate_deg: f32,
    /// Gauss-Newton iterations of the dense refinement (0 turns it off).
    pub refine_iterations: usize,
    /// The dense refinement may move the keypoint solution by at most this (cells).
    pub refine_max_shift_cells: f32,
    /// Radius (cells, about the grid centre, where the sensor is) of the disc each DEM saw
    /// when its scan was cropped to one, as BEV images are to 25 m; 0: no disc.
    pub window_radius_cells: f32,
    /// Whether each DEM's own square counts as the edge of what it saw (a scan reaches
    /// farther than the DEM's extent, so the DEM's border cuts its walls).
    pub window_square: bool,
    /// Keypoints this close to the window's edge (cells) are not matched.
    pub window_margin_cells: f32,
}

impl Default for Se2Config {
    fn default() -> Self {
        Self {
            inlier_cells: 2.0,
            yaw_gate_deg: 6.0,
            refine_iterations: 15,
            refine_max_shift_cells: 3.0,
            window_radius_cells: 0.0,
            window_square: false,
            window_margin_cells: 4.0,
        }
    }
}

/// The window: what each DEM saw, its disc ([`Se2Config::window_radius_cells`]) and its
/// square ([`Se2Config::window_square`]). With a window, the dense refinement and the dense
/// search's score compare only the cells that lie inside both DEMs' windows, and a keypoint
/// match is dropped before RANSAC when either point lies within
/// [`Se2Config::window_margin_cells`] of its window's edge. A wall that runs through both
/// views is cut at the same place in both, around the sensor: without the window those cut
/// ends look like corners and the wall's overlap looks largest at no shift, which pulls a
/// drive-by's translation towards zero.
impl Se2Config {
    /// Whether `(x, y)` (metric cells about the centre of an `n x n` grid) lies at least
    /// `margin` cells inside the window; always with no window (a radius that is not a
    /// positive number is no disc, a margin that is not a number none).
    pub fn in_window(&self, [x, y]: [f32; 2], n: usize, margin: f32) -> bool {
        let (r, margin) = (self.window_radius_cells, if margin.is_finite() { margin } else { 0.0 });
        let lim = n as f32 * 0.5 - 0.5 - margin;
        (r.is_nan() || r <= 0.0 || x * x + y * y <= (r - margin).max(0.0).powi(2))
            && (!self.window_square || (x.abs() <= lim && y.abs() <= lim))
    }

    /// Whether a cell of grid a at `xy_a`, and the point `xy_b` of grid b it is compared
    /// with, both lie in their DEMs' windows (grids of `n x n`).
    pub fn both_in_window(&self, xy_a: [f32; 2], xy_b: [f32; 2], n: usize) -> bool {
        self.in_window(xy_a, n, 0.0) && self.in_window(xy_b, n, 0.0)
    }
}

/// Least-squares rigid motion (2-D Kabsch) mapping `b[k]` onto `a[k]`.
pub fn fit_rigid(a: &[[f32; 2]], b: &[[f32; 2]]) -> Option<Se2> {
    if a.len() < 2 || a.len() != b.len() {
        return None;
    }
    let n = a.len() as f64;
    let mean = |p: &[[f32; 2]]| {
        let (sx, sy) = p.iter().fold((0.0f64, 0.0f64), |(x, y), q| (x + q[0] as f64, y + q[1] as f64));
        [sx / n, sy / n]
    };
    let (ma, mb) = (mean(a), mean(b));
    let (mut sxx, mut sxy) = (0.0f64, 0.0f64);
    for (pa, pb) in a.iter().zip(b) {
        let (ax, ay) = (pa[0] as f64 - ma[0], pa[1] as f64 - ma[1]);
        let (bx, by) = (pb[0] as f64 - mb[0], pb[1] as f64 - mb[1]);
        sxx += bx * ax + by * ay;
        sxy += bx * ay - by * ax;
    }
    let yaw = sxy.atan2(sxx);
    let (s, c) = yaw.sin_cos();
    let t = [ma[0] - (c * mb[0] - s * mb[1]), ma[1] - (s * mb[0] + c * mb[1])];
    Some(Se2 { yaw: yaw as f32, t: [t[0] as f32, t[1] as f32] })
}

/// Translation-only least squares with a fixed yaw.
fn fit_translation(a: &[[f32; 2]], b: &[[f32; 2]], yaw: f32) -> Se2 {
    let rot = Se2 { yaw, t: [0.0, 0.0] };
    let n = a.len().max(1) as f32;
    let mut t = [0.0f32; 2];
    for (pa, pb) in a.iter().zip(b) {
        let q = rot.apply(*pb);
        t[0] += (pa[0] - q[0]) / n;
        t[1] += (pa[1] - q[1]) / n;
    }
    Se2 { yaw, t }
}

fn inliers(a: &[[f32; 2]], b: &[[f32; 2]], m: &Se2, tol: f32) -> Vec<usize> {
    (0..a.len())
        .filter(|&k| {
            let q = m.apply(b[k]);
            (q[0] - a[k][0]).hypot(q[1] - a[k][1]) <= tol
        })
        .collect()
}

/// 1-point RANSAC with the yaw fixed to `yaw` (every match is one hypothesis), then least
/// squares on the inliers, repeated until the inlier set stops growing. Returns the motion
/// and the inlier indices, or `None` with fewer than `min_inliers`.
pub fn ransac_given_yaw(
    a: &[[f32; 2]],
    b: &[[f32; 2]],
    yaw: f32,
    cfg: &Se2Config,
    min_inliers: usize,
) -> Option<(Se2, Vec<usize>)> {
    let rot = Se2 { yaw, t: [0.0, 0.0] };
    let mut best: Option<(Se2, Vec<usize>)> = None;
    for k in 0..a.len() {
        let q = rot.apply(b[k]);
        let m = Se2 { yaw, t: [a[k][0] - q[0], a[k][1] - q[1]] };
        let inl = inliers(a, b, &m, cfg.inlier_cells);
        if best.as_ref().is_none_or(|(_, bi)| inl.len() > bi.len()) {
            best = Some((m, inl));
        }
    }
    let (mut model, mut inl) = best?;
    if inl.len() < min_inliers.max(2) {
        return None;
    }
    let gate = cfg.yaw_gate_deg.to_radians();
    for _ in 0..5 {
        let (pa, pb): (Vec<_>, Vec<_>) = inl.iter().map(|&k| (a[k], b[k])).unzip();
        let free = fit_rigid(&pa, &pb).filter(|m| crate::geom::angle_diff(m.yaw as f64, yaw as f64) <= gate as f64);
        let next = free.unwrap_or_else(|| fit_translation(&pa, &pb, yaw));
        let next_inl = inliers(a, b, &next, cfg.inlier_cells);
        if next_inl.len() < inl.len() {
            break;
        }
        let done = next_inl == inl;
        (model, inl) = (next, next_inl);
        if done {
            break;
        }
    }
    Some((model, inl))
}

/// Dense Gauss-Newton refinement of `m` minimising the squared height difference between
/// grid `a` and grid `b` mapped into it (both already smoothed), over the cells of `a` where
/// either grid has structure under `m` and both grids saw the place
/// ([`Se2Config::both_in_window`]). Returns `m` unchanged if the problem is degenerate
/// or the solution leaves the allowed neighbourhood.
pub fn refine_dense(a: &Grid, b: &Grid, m: Se2, cfg: &Se2Config) -> Se2 {
    if cfg.refine_iterations == 0 {
        return m;
    }
    // The cells that take part are fixed once, so every iteration minimises the same sum.
    let (s, c) = m.yaw.sin_cos();
    let cells: Vec<(f32, [f32; 2])> = (0..a.n * a.n)
        .filter_map(|i| {
            let (va, xy) = (a.data[i], a.cell_xy(i / a.n, i % a.n));
            let (dx, dy) = (xy[0] - m.t[0], xy[1] - m.t[1]);
            let xy_b = [c * dx + s * dy, -s * dx + c * dy];
            let vb = b.sample(xy_b[0], xy_b[1]);
            ((va > 0.05 || vb > 0.05) && cfg.both_in_window(xy, xy_b, a.n)).then_some((va, xy))
        })
        .collect();
    let mut cur = m;
    for _ in 0..cfg.refine_iterations {
        let (s, c) = cur.yaw.sin_cos();
        let mut h = nalgebra::Matrix3::<f64>::zeros();
        let mut g = nalgebra::Vector3::<f64>::zeros();
        for &(va, [x, y]) in &cells {
            // p_b = R^T (x_a - t)
            let (dx, dy) = (x - cur.t[0], y - cur.t[1]);
            let (bx, by) = (c * dx + s * dy, -s * dx + c * dy);
            let Some((vb, grad)) = b.sample_with_gradient(bx, by) else { continue };
            // d p_b / d yaw = dR^T/dyaw (x_a - t); d p_b / d t = -R^T.
            let dyaw = [-s * dx + c * dy, -c * dx - s * dy];
            let j = nalgebra::Vector3::new(
                (grad[0] * dyaw[0] + grad[1] * dyaw[1]) as f64,
                (-(grad[0] * c) + grad[1] * s) as f64,
                (-(grad[0] * s) - grad[1] * c) as f64,
            );
            let r = (vb - va) as f64;
            // Huber weight (1 m): walls seen by one scan only must not dominate.
            let w = if r.abs() <= 1.0 { 1.0 } else { 1.0 / r.abs() };
            h += w * j * j.transpose();
            g += w * j * r;
        }
        let Some(step) = h.lu().solve(&(-g)) else { return m };
        cur = Se2 { yaw: cur.yaw + step[0] as f32, t: [cur.t[0] + step[1] as f32, cur.t[1] + step[2] as f32] };
        if !cur.yaw.is_finite() || !cur.t.iter().all(|v| v.is_finite()) {
            return m;
        }
        if step.norm() < 1e-4 {
            break;
        }
    }
    let moved = (cur.t[0] - m.t[0]).hypot(cur.t[1] - m.t[1]);
    let turned = crate::geom::angle_diff(cur.yaw as f64, m.yaw as f64).to_degrees() as f32;
    if moved > cfg.refine_max_shift_cells || turned > cfg.yaw_gate_deg { m } else { cur }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Without a window every point is inside; with a disc, a point is inside when it lies
    /// the margin within the disc's edge, and a pair when both of its points lie in the
    /// disc; with the square, when it lies the margin within the outermost cell centres.
    #[test]
    fn the_window_is_a_disc_or_the_square_less_its_margin() {
        let none = Se2Config::default();
        assert!(none.in_window([1e6, -1e6], 32, 4.0));
        let disc = Se2Config { window_radius_cells: 10.0, ..none };
        assert!(disc.in_window([5.0, -1.0], 32, 4.0) && disc.in_window([0.0, 0.0], 32, 4.0));
        assert!(!disc.in_window([5.0, 4.0], 32, 4.0) && disc.in_window([5.0, 4.0], 32, 0.0));
        assert!(!disc.in_window([0.0, -10.5], 32, 0.0));
        assert!(disc.both_in_window([9.0, 0.0], [0.0, 9.9], 32) && !disc.both_in_window([9.0, 0.0], [8.0, 8.0], 32));
        let nan = Se2Config { window_radius_cells: f32::NAN, ..none };
        assert!(nan.in_window([30.0, 0.0], 32, f32::NAN));
        let square = Se2Config { window_square: true, ..none };
        assert!(square.in_window([15.5, -15.5], 32, 0.0) && !square.in_window([15.6, 0.0], 32, 0.0));
        assert!(square.in_window([11.5, 11.5], 32, 4.0) && !square.in_window([0.0, 12.0], 32, 4.0));
    }

    proptest! {
        /// Least squares recovers an exact rigid motion of random points.
        #[test]
        fn fit_rigid_recovers_motion(yaw in -3.1f32..3.1, tx in -20f32..20.0, ty in -20f32..20.0, seed in 0u64..1000) {
            let m = Se2 { yaw, t: [tx, ty] };
            let b: Vec<[f32; 2]> = (0..12).map(|k| {
                let v = (seed as f32 * 0.37 + k as f32 * 1.91).sin() * 30.0;
                [v, (k as f32 * 2.3 + seed as f32).cos() * 25.0]
            }).collect();
            let a: Vec<[f32; 2]> = b.iter().map(|p| m.apply(*p)).collect();
            let f = fit_rigid(&a, &b).unwrap();
            prop_assert!(crate::geom::angle_diff(f.yaw as f64, yaw as f64) < 1e-3);
            prop_assert!((f.t[0] - tx).abs() < 1e-2 && (f.t[1] - ty).abs() < 1e-2, "{f:?}");
        }
    }

    /// RANSAC given a slightly wrong yaw finds the motion despite 60 % outliers.
    #[test]
    fn ransac_rejects_outliers() {
        let truth = Se2 { yaw: 0.5, t: [3.0, -7.0] };
        let mut a = Vec::new();
        let mut b = Vec::new();
        for k in 0..50 {
            let p = [((k * 37) % 61) as f32 - 30.0, ((k * 53) % 47) as f32 - 23.0];
            b.push(p);
            a.push(if k % 5 < 2 { truth.apply(p) } else { [p[1] * 0.7 + 11.0, -p[0] * 1.3 + 5.0] });
        }
        let (m, inl) = ransac_given_yaw(&a, &b, 0.5 + 2f32.to_radians(), &Se2Config::default(), 5).unwrap();
        assert_eq!(inl.len(), 20, "{inl:?}");
        assert!((m.yaw - 0.5).abs() < 1e-3 && (m.t[0] - 3.0).abs() < 1e-2 && (m.t[1] + 7.0).abs() < 1e-2, "{m:?}");
    }

    /// The dense refinement pulls a one-cell-off solution onto a shifted scene.
    #[test]
    fn dense_refinement_converges() {
        let a = crate::register::keypoints::tests::scene(96, [0.0, 0.0], 0.0);
        // Whole-cell shift, so both rasterisations of the boxes agree: p_a = p_b + (3, -2).
        let b = crate::register::keypoints::tests::scene(96, [-3.0, 2.0], 0.0);
        let start = Se2 { yaw: 0.02, t: [2.1, -1.2] };
        let m = refine_dense(&a.blurred(1.0), &b.blurred(1.0), start, &Se2Config::default());
        assert!((m.t[0] - 3.0).abs() < 0.1 && (m.t[1] + 2.0).abs() < 0.1 && m.yaw.abs() < 0.005, "{m:?}");
    }
}
