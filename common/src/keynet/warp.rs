//! Planar rigid warps of DEM grids, the supervision of the keypoint network: a DEM and its
//! warped copy show the same ground, and the warp says which cell is which.

use rand::Rng;

use crate::register::grid::Grid;

/// `p' = R(yaw) p + t` in metric-cell coordinates (see [`Grid`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Warp {
    /// Rotation (radians, counter-clockwise seen from above).
    pub yaw: f32,
    /// Translation (cells).
    pub t: [f32; 2],
}

impl Warp {
    /// No motion.
    pub const IDENTITY: Warp = Warp { yaw: 0.0, t: [0.0, 0.0] };

    /// A random warp: yaw uniform in `+-max_yaw`, each translation uniform in `+-max_shift`.
    pub fn random(rng: &mut impl Rng, max_yaw: f32, max_shift: f32) -> Self {
        Self {
            yaw: rng.random_range(-max_yaw..=max_yaw),
            t: [rng.random_range(-max_shift..=max_shift), rng.random_range(-max_shift..=max_shift)],
        }
    }

    /// Where point `p` goes.
    pub fn apply(&self, p: [f32; 2]) -> [f32; 2] {
        let (s, c) = self.yaw.sin_cos();
        [c * p[0] - s * p[1] + self.t[0], s * p[0] + c * p[1] + self.t[1]]
    }

    /// The warp that undoes this one.
    pub fn inverse(&self) -> Self {
        let (s, c) = self.yaw.sin_cos();
        let [x, y] = self.t;
        Self { yaw: -self.yaw, t: [-(c * x + s * y), -(-s * x + c * y)] }
    }

    /// The grid seen after the warp: `out(p') = grid(warp^-1 p')`, zero where the preimage
    /// falls outside.
    pub fn grid(&self, g: &Grid) -> Grid {
        let inv = self.inverse();
        let mut out = Grid { n: g.n, data: vec![0.0; g.n * g.n] };
        for row in 0..g.n {
            for col in 0..g.n {
                let [x, y] = inv.apply(g.cell_xy(row, col));
                out.data[row * g.n + col] = g.sample(x, y);
            }
        }
        out
    }
}

/// Row and column (fractional) of a metric-cell point on an `n x n` grid.
pub fn to_row_col(n: usize, p: [f32; 2]) -> [f32; 2] {
    let half = n as f32 * 0.5;
    [half - p[0] - 0.5, half - p[1] - 0.5]
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    proptest! {
        /// A warp followed by its inverse returns every point.
        #[test]
        fn inverse_undoes_the_warp(yaw in -3.1f32..3.1, tx in -20f32..20.0, ty in -20f32..20.0,
                                   x in -40f32..40.0, y in -40f32..40.0) {
            let w = Warp { yaw, t: [tx, ty] };
            let back = w.inverse().apply(w.apply([x, y]));
            prop_assert!((back[0] - x).abs() < 1e-3 && (back[1] - y).abs() < 1e-3);
        }
    }

    /// A warped grid has, at the image of a cell, the height that cell had.
    #[test]
    fn warped_grid_moves_heights_with_the_warp() {
        let n = 32;
        let g = Grid { n, data: (0..n * n).map(|i| ((i / n) as f32 * 0.3).sin() + (i % n) as f32 * 0.1).collect() };
        let w = Warp { yaw: 0.4, t: [2.0, -1.5] };
        let out = w.grid(&g);
        for (row, col) in [(10, 12), (16, 16), (20, 9)] {
            let p = w.apply(g.cell_xy(row, col));
            let moved = out.sample(p[0], p[1]);
            assert!((moved - g.at(row, col)).abs() < 0.05, "cell ({row}, {col}): {moved} vs {}", g.at(row, col));
        }
    }

    /// Cell centres and row/column coordinates agree.
    #[test]
    fn row_col_inverts_cell_centres() {
        let g = Grid { n: 8, data: vec![0.0; 64] };
        assert_eq!(to_row_col(8, g.cell_xy(2, 5)), [2.0, 5.0]);
    }
}
