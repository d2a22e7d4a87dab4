//! A square height grid in the DEM layout with metric-cell coordinates, bilinear sampling
//! and Gaussian smoothing: what the keypoint detector and the dense refinement read.
//!
//! Coordinates are in cells, in the DEM's canonical frame: `x` forward, `y` left, origin at
//! the grid centre, so cell `(row, col)` has its centre at
//! `x = n/2 - row - 0.5`, `y = n/2 - col - 0.5` (see [`crate::dem`]).

/// A row-major `n x n` grid of heights.
#[derive(Clone, Debug, PartialEq)]
pub struct Grid {
    /// Cells along each side.
    pub n: usize,
    /// Heights, row-major.
    pub data: Vec<f32>,
}

impl Grid {
    /// Wrap `n x n` heights; `None` if the length is not `n * n` or the grid has fewer than
    /// two cells a side (bilinear sampling needs a pair of rows and columns).
    pub fn new(n: usize, data: Vec<f32>) -> Option<Self> {
        (n >= 2 && data.len() == n * n).then_some(Self { n, data })
    }

    /// Height of a cell.
    pub fn at(&self, row: usize, col: usize) -> f32 {
        self.data[row * self.n + col]
    }

    /// Metric-cell coordinates of a cell centre.
    pub fn cell_xy(&self, row: usize, col: usize) -> [f32; 2] {
        let half = self.n as f32 * 0.5;
        [half - row as f32 - 0.5, half - col as f32 - 0.5]
    }

    /// Whether `(x, y)` lies at least `margin` cells inside the outermost cell centres.
    pub fn inside(&self, x: f32, y: f32, margin: f32) -> bool {
        let lim = self.n as f32 * 0.5 - 0.5 - margin;
        x.abs() <= lim && y.abs() <= lim
    }

    /// Bilinear height at `(x, y)`, with the value and its gradient `(d/dx, d/dy)`;
    /// `None` outside the cell centres.
    pub fn sample_with_gradient(&self, x: f32, y: f32) -> Option<(f32, [f32; 2])> {
        let half = self.n as f32 * 0.5;
        let (r, c) = (half - x - 0.5, half - y - 0.5);
        let last = (self.n - 1) as f32;
        if !(r >= 0.0 && c >= 0.0 && r <= last && c <= last) {
            return None;
        }
        // r and c are not negative here, so truncation is the floor (and needs no libm call).
        let (r0, c0) = ((r as usize).min(self.n - 2), (c as usize).min(self.n - 2));
        let (fr, fc) = (r - r0 as f32, c - c0 as f32);
        let (v00, v01) = (self.at(r0, c0), self.at(r0, c0 + 1));
        let (v10, v11) = (self.at(r0 + 1, c0), self.at(r0 + 1, c0 + 1));
        let top = v00 + (v01 - v00) * fc;
        let bottom = v10 + (v11 - v10) * fc;
        let value = top + (bottom - top) * fr;
        let d_row = bottom - top;
        let d_col = (v01 - v00) * (1.0 - fr) + (v11 - v10) * fr;
        // x grows as the row falls, y as the column falls.
        Some((value, [-d_row, -d_col]))
    }

    /// Bilinear height at `(x, y)`, 0 (bare ground) outside the grid: the value of
    /// [`Grid::sample_with_gradient`] without the gradient (the descriptors' hot loop).
    pub fn sample(&self, x: f32, y: f32) -> f32 {
        let n = self.n;
        let half = n as f32 * 0.5;
        let (r, c) = (half - x - 0.5, half - y - 0.5);
        let last = (n - 1) as f32;
        if !(r >= 0.0 && c >= 0.0 && r <= last && c <= last) {
            return 0.0;
        }
        let (r0, c0) = ((r as usize).min(n - 2), (c as usize).min(n - 2));
        let (fr, fc) = (r - r0 as f32, c - c0 as f32);
        let i = r0 * n + c0;
        let (v00, v01, v10, v11) = (self.data[i], self.data[i + 1], self.data[i + n], self.data[i + n + 1]);
        let top = v00 + (v01 - v00) * fc;
        let bottom = v10 + (v11 - v10) * fc;
        top + (bottom - top) * fr
    }

    /// This grid blurred by a separable Gaussian of standard deviation `sigma` cells
    /// (edges clamped).
    pub fn blurred(&self, sigma: f32) -> Grid {
        if sigma <= 0.0 {
            return self.clone();
        }
        let radius = (3.0 * sigma).ceil() as isize;
        let kernel: Vec<f32> = (-radius..=radius).map(|k| (-(k * k) as f32 / (2.0 * sigma * sigma)).exp()).collect();
        let total: f32 = kernel.iter().sum();
        let kernel: Vec<f32> = kernel.iter().map(|k| k / total).collect();
        let (n, r) = (self.n, radius as usize);
        let clamp = |i: isize| i.clamp(0, n as isize - 1) as usize;
        // Horizontal pass over each row, padded by edge clamping.
        let mut horizontal = vec![0.0; n * n];
        let mut padded = vec![0.0; n + 2 * r];
        for row in 0..n {
            let src = &self.data[row * n..(row + 1) * n];
            for (i, p) in padded.iter_mut().enumerate() {
                *p = src[clamp(i as isize - radius)];
            }
            for (c, out) in horizontal[row * n..(row + 1) * n].iter_mut().enumerate() {
                *out = kernel.iter().zip(&padded[c..c + 2 * r + 1]).map(|(w, v)| w * v).sum();
            }
        }
        // Vertical pass: whole rows at a time.
        let mut data = vec![0.0; n * n];
        for row in 0..n {
            let out = &mut data[row * n..(row + 1) * n];
            for (k, w) in kernel.iter().enumerate() {
                let src_row = clamp(row as isize + k as isize - radius);
                for (o, v) in out.iter_mut().zip(&horizontal[src_row * n..(src_row + 1) * n]) {
                    *o += w * v;
                }
            }
        }
        Grid { n, data }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(n: usize) -> Grid {
        // Height = x + 2 y in metric-cell coordinates.
        let mut g = Grid::new(n, vec![0.0; n * n]).unwrap();
        for r in 0..n {
            for c in 0..n {
                let [x, y] = g.cell_xy(r, c);
                g.data[r * n + c] = x + 2.0 * y;
            }
        }
        g
    }

    /// The plain sample is bit for bit the value of the sample with its gradient, between
    /// cells, at every cell centre (the last row and column included) and outside the grid
    /// (0 there).
    #[test]
    fn plain_sample_is_the_value_of_the_sample_with_gradient() {
        let n = 12;
        let data: Vec<f32> = (0..n * n).map(|i| ((i * 7919) % 97) as f32 * 0.13 - 3.0).collect();
        let g = Grid::new(n, data).unwrap();
        let mut checked_outside = 0;
        for i in -80..=80 {
            for j in -80..=80 {
                let (x, y) = (i as f32 * 0.091, j as f32 * 0.087);
                let full = g.sample_with_gradient(x, y);
                checked_outside += full.is_none() as usize;
                assert_eq!(g.sample(x, y).to_bits(), full.map_or(0.0f32, |(v, _)| v).to_bits(), "at ({x}, {y})");
            }
        }
        assert!(checked_outside > 0, "some points lie outside the grid");
        // Cell centres fall on whole rows and columns, the last ones included (the clamp).
        for (row, col) in (0..n).flat_map(|r| (0..n).map(move |c| (r, c))) {
            let [x, y] = g.cell_xy(row, col);
            let full = g.sample_with_gradient(x, y).map(|(v, _)| v.to_bits());
            assert_eq!(Some(g.sample(x, y).to_bits()), full, "at cell ({row}, {col})");
        }
    }

    /// Bilinear sampling reproduces a plane exactly, with its gradient, between cells.
    #[test]
    fn samples_a_plane_exactly() {
        let g = ramp(16);
        let (v, grad) = g.sample_with_gradient(1.3, -2.7).unwrap();
        assert!((v - (1.3 - 5.4)).abs() < 1e-4, "{v}");
        assert!((grad[0] - 1.0).abs() < 1e-4 && (grad[1] - 2.0).abs() < 1e-4, "{grad:?}");
        assert!(g.sample_with_gradient(8.0, 0.0).is_none(), "outside the cell centres");
    }

    /// Blurring keeps a plane (away from the clamped edges) and the total of a spike.
    #[test]
    fn blur_keeps_planes_and_mass() {
        let g = ramp(32);
        let b = g.blurred(1.0);
        assert!((b.at(16, 16) - g.at(16, 16)).abs() < 1e-3);
        let mut spike = Grid::new(32, vec![0.0; 1024]).unwrap();
        spike.data[16 * 32 + 16] = 1.0;
        let s = spike.blurred(1.5);
        assert!((s.data.iter().sum::<f32>() - 1.0).abs() < 1e-4);
        assert!(s.at(16, 16) < 0.2 && s.at(16, 17) > 0.0);
        // Separable: a spike spreads the same along rows and columns.
        assert!((s.at(16, 18) - s.at(18, 16)).abs() < 1e-6);
    }
}
