//! Digital elevation map (DEM): a square grid centred on the sensor, in the canonical frame,
//! each cell holding the maximum height of its points above the ground plane.
//!
//! Layout: row-major, `cells x cells`; row 0 is the far forward edge (+x), column 0 the far
//! left edge (+y), so an image of the DEM shows the scene from above with the sensor's
//! heading up. The centre of cell `(row, col)` is
//! `x = (cells/2 - row - 0.5) * resolution`, `y = (cells/2 - col - 0.5) * resolution`.
//!
//! Values: heights in metres, clamped to `[0, max_height]`. **Empty cells are 0**, the same
//! value as bare ground (as in the official FinderNet code): a DEM says how high the world
//! stands above the ground, and unseen space is treated as flat ground. Points below the
//! ground plane also count as 0.

use std::io::Write;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::canon::Canonical;
use crate::cloud::PointCloud;

/// Grid geometry of a DEM.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DemConfig {
    /// Cells along each side.
    pub cells: usize,
    /// Metres per cell.
    pub resolution: f32,
    /// Heights above this (metres) are clamped to it.
    pub max_height: f32,
}

impl Default for DemConfig {
    /// 128 x 128 cells of 0.4 m (51.2 m square), heights up to 25.5 m.
    fn default() -> Self {
        Self { cells: 128, resolution: 0.4, max_height: 25.5 }
    }
}

impl DemConfig {
    /// Side length of the grid in metres.
    pub fn extent(&self) -> f32 {
        self.cells as f32 * self.resolution
    }
}

/// A digital elevation map (see the module documentation for layout and values).
#[derive(Clone, Debug, PartialEq)]
pub struct Dem {
    /// Grid geometry.
    pub config: DemConfig,
    /// `cells * cells` heights in metres, row-major.
    pub data: Vec<f32>,
}

/// Errors writing a DEM.
#[derive(Debug, thiserror::Error)]
pub enum DemError {
    /// Writing the file failed.
    #[error("{path}: cannot write DEM: {source}")]
    Io {
        /// File being written.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// Encoding the PNG failed.
    #[error("{path}: cannot encode DEM as PNG: {message}")]
    Png {
        /// File being written.
        path: String,
        /// Cause.
        message: String,
    },
}

impl Dem {
    /// An all-empty DEM.
    pub fn empty(config: DemConfig) -> Self {
        Self { config, data: vec![0.0; config.cells * config.cells] }
    }

    /// Build the DEM of a scan given its canonical frame. Non-finite points are skipped.
    pub fn from_scan(cloud: &PointCloud, canon: &Canonical, config: DemConfig) -> Self {
        let m = canon.rotation_f32();
        let h = canon.ground.height as f32;
        let pts = cloud.points.iter().filter(|p| p.is_finite()).map(|p| {
            let x = m[0][0] * p.x + m[0][1] * p.y + m[0][2] * p.z;
            let y = m[1][0] * p.x + m[1][1] * p.y + m[1][2] * p.z;
            let z = m[2][0] * p.x + m[2][1] * p.y + m[2][2] * p.z + h;
            [x, y, z]
        });
        Self::from_ground_points(pts, config)
    }

    /// Build a DEM from points already in the ground frame (z = height above the ground).
    pub fn from_ground_points(points: impl IntoIterator<Item = [f32; 3]>, config: DemConfig) -> Self {
        let mut dem = Self::empty(config);
        let n = config.cells as f32;
        let inv = 1.0 / config.resolution;
        let half = n * 0.5;
        for [x, y, z] in points {
            let row = half - x * inv;
            let col = half - y * inv;
            // The range test also rejects NaN.
            if !(row >= 0.0 && row < n && col >= 0.0 && col < n) {
                continue;
            }
            let idx = row as usize * config.cells + col as usize;
            let v = z.clamp(0.0, config.max_height);
            if v > dem.data[idx] {
                dem.data[idx] = v;
            }
        }
        dem
    }

    /// Height at `(row, col)`.
    pub fn get(&self, row: usize, col: usize) -> f32 {
        self.data[row * self.config.cells + col]
    }

    /// This DEM turned by `yaw` radians about its centre (counter-clockwise seen from above,
    /// the rotation a scan undergoes when its points are rotated by `Rz(yaw)`), resampled
    /// with nearest neighbours; cells that come from outside the grid are empty.
    pub fn rotated(&self, yaw: f32) -> Dem {
        Dem { config: self.config, data: rotate_cells(&self.data, self.config.cells, yaw) }
    }

    /// Save as an 8-bit grayscale PNG with one grey level per decimetre (255 = 25.5 m and
    /// above), the encoding of the official FinderNet DEM images.
    pub fn write_png(&self, path: &Path) -> Result<(), DemError> {
        self.write_png_scaled(path, 25.5)
    }

    /// Save as an 8-bit grayscale PNG where white is `full_scale` metres (and above) and
    /// black is the ground; a small `full_scale` brings out low objects for viewing.
    pub fn write_png_scaled(&self, path: &Path, full_scale: f32) -> Result<(), DemError> {
        let n = self.config.cells as u32;
        let k = 255.0 / full_scale.max(1e-3);
        let pixels: Vec<u8> = self.data.iter().map(|v| (v * k).round().clamp(0.0, 255.0) as u8).collect();
        let img = image::GrayImage::from_raw(n, n, pixels).expect("buffer has cells * cells pixels");
        img.save_with_format(path, image::ImageFormat::Png)
            .map_err(|e| DemError::Png { path: path.display().to_string(), message: e.to_string() })
    }

    /// Save the heights as raw little-endian f32, row-major, `cells * cells` values.
    pub fn write_raw_f32(&self, path: &Path) -> Result<(), DemError> {
        let io = |source| DemError::Io { path: path.display().to_string(), source };
        let mut f = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
        let bytes: Vec<u8> = self.data.iter().flat_map(|v| v.to_le_bytes()).collect();
        f.write_all(&bytes).map_err(io)?;
        f.flush().map_err(io)
    }

    /// Number of non-empty cells.
    pub fn occupied(&self) -> usize {
        self.data.iter().filter(|v| **v > 0.0).count()
    }
}

/// A row-major `n x n` raster in the DEM layout turned by `yaw` radians about its centre
/// (counter-clockwise seen from above), resampled with nearest neighbours; cells that come
/// from outside are 0.
pub fn rotate_cells(data: &[f32], n: usize, yaw: f32) -> Vec<f32> {
    let half = n as f32 * 0.5;
    let (s, c) = yaw.sin_cos();
    let mut out = vec![0.0; n * n];
    for row in 0..n {
        for col in 0..n {
            // Cell centre in metric units of cells: x up, y left.
            let x = half - row as f32 - 0.5;
            let y = half - col as f32 - 0.5;
            // Source point: rotate back by -yaw.
            let (rs, cs) = (half - (c * x + s * y), half - (-s * x + c * y));
            if rs >= 0.0 && rs < n as f32 && cs >= 0.0 && cs < n as f32 {
                out[row * n + col] = data[rs as usize * n + cs as usize];
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::canon::canonicalise;
    use crate::cloud::Point;
    use proptest::prelude::*;

    /// A dense 2.5-D scene around a sensor 1.8 m above flat ground: ground everywhere and
    /// flat-topped boxes of different heights, sampled every 5 cm.
    fn scene() -> Vec<Point> {
        let boxes = [
            (6.0f32, 3.0f32, 4.0f32, 2.0f32, 3.0f32),
            (-7.0, -5.0, 3.0, 5.0, 1.5),
            (2.0, -9.0, 6.0, 2.0, 8.0),
            (-3.0, 8.0, 2.0, 2.0, 5.0),
        ];
        let mut pts = Vec::new();
        let step = 0.05;
        let n = (13.0 / step) as i32;
        for i in -n..=n {
            for j in -n..=n {
                let (x, y) = (i as f32 * step, j as f32 * step);
                if x * x + y * y > 12.5 * 12.5 || x * x + y * y < 1.0 {
                    continue;
                }
                let z = boxes
                    .iter()
                    .filter(|(bx, by, w, d, _)| (x - bx).abs() < w / 2.0 && (y - by).abs() < d / 2.0)
                    .map(|b| b.4)
                    .fold(0.0f32, f32::max);
                pts.push(Point::new(x, y, z - 1.8, 0.0));
            }
        }
        pts
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(12))]
        /// Rotating a scan by a yaw about the sensor's vertical axis rotates its DEM by the
        /// same yaw: each cell of the rotated DEM matches the DEM of the rotated scan within
        /// the range of its 3x3 neighbourhood (nearest-neighbour interpolation), inside the
        /// disc that stays in the grid.
        #[test]
        fn dem_commutes_with_yaw(yaw in -std::f32::consts::PI..std::f32::consts::PI) {
            let cfg = DemConfig { cells: 64, resolution: 0.4, max_height: 25.5 };
            let pts = scene();
            let (s, c) = yaw.sin_cos();
            let turned: Vec<Point> = pts.iter().map(|p| Point::new(c * p.x - s * p.y, s * p.x + c * p.y, p.z, 0.0)).collect();
            let a = PointCloud::from_points(pts);
            let b = PointCloud::from_points(turned);
            let dem_a = Dem::from_scan(&a, &canonicalise(&a).unwrap(), cfg).rotated(yaw);
            let dem_b = Dem::from_scan(&b, &canonicalise(&b).unwrap(), cfg);
            let (mut checked, mut bad) = (0, 0);
            let n = cfg.cells as i32;
            for row in 1..n - 1 {
                for col in 1..n - 1 {
                    let (dx, dy) = (row as f32 + 0.5 - n as f32 / 2.0, col as f32 + 0.5 - n as f32 / 2.0);
                    if (dx * dx + dy * dy).sqrt() > 28.0 {
                        continue;
                    }
                    let near: Vec<f32> = (-1..=1).flat_map(|i| (-1..=1).map(move |j| (i, j)))
                        .map(|(i, j)| dem_b.get((row + i) as usize, (col + j) as usize)).collect();
                    let lo = near.iter().cloned().fold(f32::INFINITY, f32::min);
                    let hi = near.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
                    let v = dem_a.get(row as usize, col as usize);
                    checked += 1;
                    if v < lo - 0.05 || v > hi + 0.05 {
                        bad += 1;
                    }
                }
            }
            prop_assert!(checked > 2000);
            prop_assert!(bad * 200 <= checked, "{bad} of {checked} cells differ");
            prop_assert!(dem_a.occupied() > 100);
        }
    }

    #[test]
    fn cell_layout_puts_forward_up_and_left_left() {
        let cfg = DemConfig { cells: 10, resolution: 1.0, max_height: 25.5 };
        let dem =
            Dem::from_ground_points([[4.5, 0.5, 2.0], [0.5, 4.5, 3.0], [-4.5, -4.5, 30.0], [50.0, 0.0, 1.0]], cfg);
        assert_eq!(dem.get(0, 4), 2.0, "forward point lands in the top row");
        assert_eq!(dem.get(4, 0), 3.0, "left point lands in the left column");
        assert_eq!(dem.get(9, 9), 25.5, "heights clamp to max_height");
        assert_eq!(dem.occupied(), 3, "points outside the grid are dropped");
    }

    #[test]
    fn keeps_maximum_height_and_clamps_below_ground() {
        let cfg = DemConfig { cells: 4, resolution: 1.0, max_height: 25.5 };
        let dem = Dem::from_ground_points([[0.5, 0.5, 1.0], [0.6, 0.6, 2.5], [0.7, 0.7, 0.2], [-1.5, 1.5, -3.0]], cfg);
        assert_eq!(dem.get(1, 1), 2.5);
        assert_eq!(dem.get(3, 1), 0.0);
    }

    #[test]
    fn png_and_raw_exports_hold_the_heights() {
        let cfg = DemConfig { cells: 8, resolution: 0.5, max_height: 25.5 };
        let dem = Dem::from_ground_points([[0.1, 0.1, 1.24], [1.9, -1.9, 30.0]], cfg);
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("d.png");
        dem.write_png(&png).unwrap();
        let img = image::open(&png).unwrap().to_luma8();
        assert_eq!(img.dimensions(), (8, 8));
        assert_eq!(img.get_pixel(3, 3).0[0], 12, "1.24 m is 12 decimetres");
        assert_eq!(img.get_pixel(7, 0).0[0], 255);
        let raw = dir.path().join("d.f32");
        dem.write_raw_f32(&raw).unwrap();
        let bytes = std::fs::read(&raw).unwrap();
        let back: Vec<f32> = bytes.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
        assert_eq!(back, dem.data);
    }
}
