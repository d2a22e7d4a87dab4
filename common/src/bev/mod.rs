//! Bird's-eye-view (BEV) density images: the representation of the BEVPlace authors'
//! KITTI images (`../shared/data/real/kitti_bev`), read from PNG or made from a point cloud
//! with the same recipe, and placed in the model's DEM slot so the whole FinderNet stack
//! (encoder, DYT, head, key, decoder, keypoints) runs on them.
//!
//! Geometry (BEVPlace's): a square image of `side` pixels (151) of `resolution` metres (0.4),
//! centred on the LiDAR, not rotated: pixel `(row, col)` holds the points with
//! `row = origin - floor(x / res)` and `col = origin - floor(y / res)`, `origin = side / 2`,
//! so forward (+x) is up and +y is left, the DEM's layout ([`crate::dem`]). The centre of
//! pixel `(row, col)` is `x = (origin + 0.5 - row) res`, `y = (origin + 0.5 - col) res`.
//!
//! Values: point DENSITY. The recipe ([`density_image`]; [`density_from_scan`] levels the scan
//! and drops its ground first): points with `|x|, |y|, |z|` below
//! the crop (25 m), voxel-downsampled at the resolution (one point per occupied voxel, at the
//! voxel's centroid), counted per cell, capped at 10, times 10, clipped at 255, then scaled
//! by `255 / max` over the image and rounded: 11 grey levels, `level = round(pixel / 25.5)`.
//! In the DEM slot ([`BevImage::slot`]) a cell holds its level, 0 to 10 ("points per cell").

pub mod sequence;

use std::collections::HashMap;
use std::path::Path;

use crate::canon::Canonical;
use crate::cloud::PointCloud;

/// Grey value of one density level in a BEVPlace image (`255 / 10`).
pub const LEVEL_GREY: f32 = 25.5;
/// Density levels: a cell holds 0 to this many (capped) voxels.
pub const MAX_LEVEL: f32 = 10.0;

/// Settings of the density recipe.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DensityConfig {
    /// Pixels along each side.
    pub side: usize,
    /// Metres per pixel (and voxel size).
    pub resolution: f32,
    /// Points with `|x|`, `|y|` or `|z|` at or above this (metres) are dropped.
    pub crop: f32,
    /// Voxels counted per cell at most.
    pub cap: u32,
    /// With a canonical frame ([`density_from_scan`]): points lower than this above the
    /// ground plane are dropped (metres).
    pub ground_clearance: f32,
}

impl Default for DensityConfig {
    /// BEVPlace's KITTI images: 151 pixels of 0.4 m, 25 m crop, cap 10; ground below 0.3 m
    /// dropped.
    fn default() -> Self {
        Self { side: 151, resolution: 0.4, crop: 25.0, cap: 10, ground_clearance: 0.3 }
    }
}

/// An 8-bit square BEV image (row-major; see the module documentation for the layout).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BevImage {
    /// Pixels along each side.
    pub side: usize,
    /// `side * side` grey values.
    pub pixels: Vec<u8>,
}

/// Why a BEV image could not be read or used.
#[derive(Debug, thiserror::Error)]
pub enum BevError {
    /// The file could not be read or decoded as an image.
    #[error("{path}: cannot read BEV image: {message}")]
    Read {
        /// File.
        path: String,
        /// Cause.
        message: String,
    },
    /// The image is not square, or empty.
    #[error("{path}: BEV image of {width} x {height} pixels is not square")]
    NotSquare {
        /// File.
        path: String,
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
    /// The image is larger than [`MAX_SIDE`].
    #[error("{path}: BEV image of {side} x {side} pixels is larger than {max} x {max}")]
    TooLarge {
        /// File.
        path: String,
        /// Side in pixels.
        side: u32,
        /// Limit.
        max: usize,
    },
    /// Writing a PNG failed.
    #[error("{path}: cannot write BEV image: {message}")]
    Write {
        /// File.
        path: String,
        /// Cause.
        message: String,
    },
}

/// Largest BEV image side accepted (pixels).
pub const MAX_SIDE: usize = 4096;

impl BevImage {
    /// An all-empty image.
    pub fn empty(side: usize) -> Self {
        Self { side, pixels: vec![0; side * side] }
    }

    /// Read an 8-bit image (grey, or colour converted to grey) from a file.
    pub fn read_png(path: &Path) -> Result<Self, BevError> {
        let name = || path.display().to_string();
        let img = image::open(path).map_err(|e| BevError::Read { path: name(), message: e.to_string() })?.to_luma8();
        let (width, height) = img.dimensions();
        if width != height || width == 0 {
            return Err(BevError::NotSquare { path: name(), width, height });
        }
        if width as usize > MAX_SIDE {
            return Err(BevError::TooLarge { path: name(), side: width, max: MAX_SIDE });
        }
        Ok(Self { side: width as usize, pixels: img.into_raw() })
    }

    /// Save as an 8-bit grey PNG.
    pub fn write_png(&self, path: &Path) -> Result<(), BevError> {
        let img = image::GrayImage::from_raw(self.side as u32, self.side as u32, self.pixels.clone())
            .expect("side * side pixels");
        img.save_with_format(path, image::ImageFormat::Png)
            .map_err(|e| BevError::Write { path: path.display().to_string(), message: e.to_string() })
    }

    /// Pixel at `(row, col)`.
    pub fn at(&self, row: usize, col: usize) -> u8 {
        self.pixels[row * self.side + col]
    }

    /// Pixels that are not empty.
    pub fn occupied(&self) -> usize {
        self.pixels.iter().filter(|p| **p > 0).count()
    }

    /// The sensor's position in continuous pixel coordinates (pixel `i` spans `[i, i + 1)`):
    /// `side / 2` (integer division) plus one, on both axes.
    fn centre(&self) -> f32 {
        (self.side / 2) as f32 + 1.0
    }

    /// This image with every pixel whose centre lies farther than `radius_px` pixels from
    /// the sensor set to 0.
    pub fn masked_to_disc(&self, radius_px: f32) -> Self {
        let c = self.centre();
        let mut out = self.clone();
        for row in 0..self.side {
            for col in 0..self.side {
                let (dr, dc) = (row as f32 + 0.5 - c, col as f32 + 0.5 - c);
                if dr * dr + dc * dc > radius_px * radius_px {
                    out.pixels[row * self.side + col] = 0;
                }
            }
        }
        out
    }

    /// This image turned by `yaw` radians about the sensor (counter-clockwise seen from
    /// above: what a scan whose points were rotated by `Rz(yaw)` would show), resampled with
    /// nearest neighbours so the density levels stay as they are; pixels from outside are 0.
    pub fn rotated(&self, yaw: f32) -> Self {
        let c = self.centre();
        let (s, co) = yaw.sin_cos();
        let n = self.side;
        let mut out = Self::empty(n);
        for row in 0..n {
            for col in 0..n {
                // Up is +x, left is +y: x = c - (row + 0.5), y = c - (col + 0.5).
                let (x, y) = (c - row as f32 - 0.5, c - col as f32 - 0.5);
                let (xs, ys) = (co * x + s * y, -s * x + co * y);
                let (rs, cs) = (c - xs, c - ys);
                if rs >= 0.0 && cs >= 0.0 && rs < n as f32 && cs < n as f32 {
                    out.pixels[row * n + col] = self.at(rs as usize, cs as usize);
                }
            }
        }
        out
    }

    /// The DEM-slot raster of `cells x cells` (row-major) centred on the sensor, each cell
    /// holding its density level (`pixel / 25.5`, 0 to 10). The sensor sits at the centre of
    /// the slot exactly as it does in a DEM of an even number of cells; cells outside the
    /// image are 0.
    pub fn slot(&self, cells: usize) -> Vec<f32> {
        // Image pixel `row` lands in slot row `row - offset`, the two sensor positions aligned.
        let offset = self.centre() as isize - (cells / 2) as isize;
        let mut out = vec![0.0f32; cells * cells];
        for r in 0..cells {
            let ir = r as isize + offset;
            if ir < 0 || ir >= self.side as isize {
                continue;
            }
            for c in 0..cells {
                let ic = c as isize + offset;
                if ic >= 0 && ic < self.side as isize {
                    out[r * cells + c] = self.at(ir as usize, ic as usize) as f32 / LEVEL_GREY;
                }
            }
        }
        out
    }
}

/// The density image of a scan in its canonical frame (levelled, `z` = height above the
/// ground plane), without the ground: points less than `ground_clearance` metres above the
/// plane are dropped first, as in BEVPlace's KITTI images, which show no ground (measured on
/// KITTI 00 frames 0-5 against their images: the occupied pixels overlap with IoU 0.46
/// without the ground, 0.18 with it; see `docs/EVALUATION.md`).
pub fn density_from_scan(cloud: &PointCloud, canon: &Canonical, cfg: &DensityConfig) -> BevImage {
    let points = cloud.iter().filter(|p| p.is_finite()).map(|p| canon.to_ground_frame(p));
    let h = canon.ground.height as f32;
    // The crop in z is the sensor's (|z| < crop around the sensor height).
    density_image(points.filter(|q| q[2] >= cfg.ground_clearance).map(|q| [q[0], q[1], q[2] - h]), cfg)
}

/// The BEVPlace density image of points `[x, y, z]` in the sensor frame (see the module
/// documentation for the recipe). Non-finite points are skipped; no point inside the crop
/// gives an empty image.
pub fn density_image(points: impl IntoIterator<Item = [f32; 3]>, cfg: &DensityConfig) -> BevImage {
    let inv = 1.0 / cfg.resolution;
    // Voxel downsampling: the centroid of the points of each occupied voxel.
    let mut voxels: HashMap<[i32; 3], ([f64; 3], u32)> = HashMap::new();
    for p in points {
        // The comparisons also reject NaN.
        if !(p[0].abs() < cfg.crop && p[1].abs() < cfg.crop && p[2].abs() < cfg.crop) {
            continue;
        }
        let key = p.map(|v| (v * inv).floor() as i32);
        let e = voxels.entry(key).or_insert(([0.0; 3], 0));
        (0..3).for_each(|k| e.0[k] += p[k] as f64);
        e.1 += 1;
    }
    let n = cfg.side;
    let origin = (n / 2) as i64;
    let mut counts = vec![0u32; n * n];
    for (sum, k) in voxels.values() {
        let (x, y) = (sum[0] / *k as f64, sum[1] / *k as f64);
        let row = origin - (x / cfg.resolution as f64).floor() as i64;
        let col = origin - (y / cfg.resolution as f64).floor() as i64;
        if row >= 0 && col >= 0 && (row as usize) < n && (col as usize) < n {
            let c = &mut counts[row as usize * n + col as usize];
            *c = (*c + 1).min(cfg.cap);
        }
    }
    let grey: Vec<f32> = counts.iter().map(|&c| (c as f32 * 10.0).min(255.0)).collect();
    let max = grey.iter().copied().fold(0.0f32, f32::max);
    let scale = if max > 0.0 { 255.0 / max } else { 0.0 };
    BevImage { side: n, pixels: grey.iter().map(|g| (g * scale).round_ties_even().clamp(0.0, 255.0) as u8).collect() }
}

#[cfg(test)]
mod tests;
