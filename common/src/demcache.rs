//! The DEMs of a whole sequence, computed once (in parallel) and cached on disk, so that
//! training epochs and evaluations do not redo the geometry.
//!
//! Cache file: `<sequence>/cache/dem_<cells>x<resolution mm>_v2.bin` (v2: since the
//! canonicaliser's RANSAC goes on while it has no ground plane), magic `FNDEM1\0\0`, then u32 cells, u32 resolution in mm, u32 max height in cm, u32 frames, and per frame:
//! u8 ok, f32 roll, f32 pitch, f32 ground height, then `cells^2` u16 heights in centimetres.
//! A frame whose scan could not be canonicalised has no ground frame (`ok = 0` in the file)
//! and an empty DEM.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use rayon::prelude::*;

use crate::canon::{CanonConfig, Canonical, canonicalise_with};
use crate::dataset::Sequence;
use crate::dem::{Dem, DemConfig};
use crate::geom::GroundFrame;

const MAGIC: &[u8; 8] = b"FNDEM1\0\0";

/// One computed frame: its ground frame (none without one) and its DEM.
type Frame = (Option<GroundFrame>, Vec<f32>);

/// All DEMs of a sequence.
#[derive(Clone, Debug)]
pub struct DemSet {
    /// Grid geometry.
    pub config: DemConfig,
    /// The ground frame of each scan; none where canonicalisation failed.
    pub ground: Vec<Option<GroundFrame>>,
    /// Heights, `frames * cells * cells`, row-major per frame (metres).
    pub heights: Vec<f32>,
}

/// Why a cache could not be built or read.
#[derive(Debug, thiserror::Error)]
pub enum CacheError {
    /// Reading or writing the cache failed.
    #[error("{path}: {source}")]
    Io {
        /// Cache file.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// The cache does not match the sequence or is damaged.
    #[error("{path}: {message}")]
    Invalid {
        /// Cache file.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// A scan could not be read.
    #[error(transparent)]
    Cloud(#[from] crate::cloud::CloudError),
}

impl DemSet {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.ground.len()
    }

    /// True when there are no frames.
    pub fn is_empty(&self) -> bool {
        self.ground.is_empty()
    }

    /// The heights of frame `i`.
    pub fn dem(&self, i: usize) -> &[f32] {
        let n = self.config.cells * self.config.cells;
        &self.heights[i * n..(i + 1) * n]
    }

    /// Compute every DEM of `seq` (no cache). `progress` is called once per frame.
    pub fn compute(
        seq: &Sequence,
        config: DemConfig,
        canon_cfg: &CanonConfig,
        progress: &(dyn Fn() + Sync),
    ) -> Result<Self, CacheError> {
        let frames: Vec<Result<Frame, CacheError>> = (0..seq.len())
            .into_par_iter()
            .map(|i| {
                let scan = seq.read_scan(i)?;
                let out = match canonicalise_with(&scan.cloud, canon_cfg) {
                    Ok(c) => {
                        // As precise as the cache keeps it, so a computed set equals a read one.
                        (Some(c.ground.f32_rounded()), Dem::from_scan(&scan.cloud, &c, config).data)
                    }
                    Err(e) => {
                        tracing::warn!(frame = i, error = %e, "frame left out: no canonical frame");
                        (None, Dem::empty(config).data)
                    }
                };
                progress();
                Ok(out)
            })
            .collect();
        let mut set = DemSet {
            config,
            ground: Vec::with_capacity(seq.len()),
            heights: Vec::with_capacity(seq.len() * config.cells * config.cells),
        };
        for f in frames {
            let (c, h) = f?;
            set.ground.push(c);
            set.heights.extend(h);
        }
        Ok(set)
    }

    /// The DEMs of the same scans without canonicalisation: each taken in the sensor frame
    /// shifted to its ground height, not levelled on the ground plane (the ablation without
    /// canonicalisation). Frames without a ground plane stay empty. Not cached.
    pub fn unlevelled(&self, seq: &Sequence, progress: &(dyn Fn() + Sync)) -> Result<Self, CacheError> {
        let dems: Vec<Result<Vec<f32>, CacheError>> = (0..self.len())
            .into_par_iter()
            .map(|i| {
                let dem = match self.ground[i] {
                    Some(g) => Dem::from_scan(&seq.read_scan(i)?.cloud, &Canonical::unlevelled(g), self.config).data,
                    None => Dem::empty(self.config).data,
                };
                progress();
                Ok(dem)
            })
            .collect();
        let mut heights = Vec::with_capacity(self.heights.len());
        for d in dems {
            heights.extend(d?);
        }
        Ok(DemSet { config: self.config, ground: self.ground.clone(), heights })
    }

    /// Where the cache of `seq` for `config` lives.
    pub fn cache_path(seq: &Sequence, config: DemConfig) -> PathBuf {
        let mm = (config.resolution * 1000.0).round() as u32;
        seq.root.join("cache").join(format!("dem_{}x{mm}_v2.bin", config.cells))
    }

    /// Load the cache of `seq` if it matches, else compute and write it.
    pub fn load_or_compute(
        seq: &Sequence,
        config: DemConfig,
        progress: &(dyn Fn() + Sync),
    ) -> Result<Self, CacheError> {
        let path = Self::cache_path(seq, config);
        if path.exists() {
            match Self::read(&path, config, seq.len()) {
                Ok(set) => return Ok(set),
                Err(e) => tracing::warn!(error = %e, "cache ignored, recomputing"),
            }
        }
        let set = Self::compute(seq, config, &CanonConfig::default(), progress)?;
        set.write(&path)?;
        Ok(set)
    }

    /// Write the cache file.
    pub fn write(&self, path: &Path) -> Result<(), CacheError> {
        let io = |source| CacheError::Io { path: path.display().to_string(), source };
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let n = self.config.cells * self.config.cells;
        let mut buf = Vec::with_capacity(24 + self.len() * (13 + 2 * n));
        buf.extend_from_slice(MAGIC);
        for v in [
            self.config.cells as u32,
            (self.config.resolution * 1000.0).round() as u32,
            (self.config.max_height * 100.0).round() as u32,
            self.len() as u32,
        ] {
            buf.extend_from_slice(&v.to_le_bytes());
        }
        for (i, g) in self.ground.iter().enumerate() {
            buf.push(u8::from(g.is_some()));
            let g = g.unwrap_or_default();
            for v in [g.roll, g.pitch, g.height] {
                buf.extend_from_slice(&(v as f32).to_le_bytes());
            }
            for h in self.dem(i) {
                buf.extend_from_slice(&((h * 100.0).round().clamp(0.0, 65535.0) as u16).to_le_bytes());
            }
        }
        let tmp = path.with_extension("tmp");
        let mut f = std::fs::File::create(&tmp).map_err(io)?;
        f.write_all(&buf).map_err(io)?;
        f.sync_all().map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// Read a cache file, checking it matches `config` and has `frames` frames.
    pub fn read(path: &Path, config: DemConfig, frames: usize) -> Result<Self, CacheError> {
        let p = path.display().to_string();
        let mut bytes = Vec::new();
        std::fs::File::open(path)
            .and_then(|mut f| f.read_to_end(&mut bytes))
            .map_err(|source| CacheError::Io { path: p.clone(), source })?;
        let bad = |message: String| CacheError::Invalid { path: p.clone(), message };
        if bytes.len() < 24 || &bytes[..8] != MAGIC {
            return Err(bad("not a findernet DEM cache (bad magic)".into()));
        }
        let u = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().expect("4 bytes"));
        let (cells, mm, cm, count) = (u(8) as usize, u(12), u(16), u(20) as usize);
        let want_mm = (config.resolution * 1000.0).round() as u32;
        if cells != config.cells || mm != want_mm || cm != (config.max_height * 100.0).round() as u32 || count != frames
        {
            return Err(bad(format!(
                "cache is {cells} cells of {mm} mm for {count} frames; wanted {} cells of {want_mm} mm for {frames}",
                config.cells
            )));
        }
        let n = cells * cells;
        let rec = 13 + 2 * n;
        if bytes.len() != 24 + count * rec {
            return Err(bad(format!("{} bytes, expected {}", bytes.len(), 24 + count * rec)));
        }
        let mut set = DemSet { config, ground: Vec::with_capacity(count), heights: Vec::with_capacity(count * n) };
        for r in bytes[24..].chunks_exact(rec) {
            let f = |o: usize| f32::from_le_bytes(r[o..o + 4].try_into().expect("4 bytes")) as f64;
            set.ground.push((r[0] == 1).then(|| GroundFrame { roll: f(1), pitch: f(5), height: f(9) }));
            set.heights.extend(r[13..].chunks_exact(2).map(|h| u16::from_le_bytes([h[0], h[1]]) as f32 / 100.0));
        }
        Ok(set)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A written cache reads back to the same canonical frames and centimetre heights, and a
    /// cache for another grid is refused.
    #[test]
    fn cache_round_trip_and_mismatch() {
        let config = DemConfig { cells: 4, resolution: 0.5, max_height: 25.5 };
        let set = DemSet {
            config,
            ground: vec![Some(GroundFrame { roll: 0.1, pitch: -0.2, height: 1.7 }.f32_rounded()), None],
            heights: (0..32).map(|i| i as f32 * 0.37).collect(),
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.bin");
        set.write(&path).unwrap();
        let back = DemSet::read(&path, config, 2).unwrap();
        assert_eq!(back.ground, set.ground);
        for (a, b) in back.heights.iter().zip(&set.heights) {
            assert!((a - b).abs() <= 0.005 + 1e-6, "{a} vs {b}");
        }
        let other = DemConfig { cells: 8, ..config };
        assert!(matches!(DemSet::read(&path, other, 2), Err(CacheError::Invalid { .. })));
        assert!(matches!(DemSet::read(&path, config, 3), Err(CacheError::Invalid { .. })));
        std::fs::write(&path, b"garbage").unwrap();
        assert!(DemSet::read(&path, config, 2).is_err());
    }

    /// The unlevelled DEMs of two real KITTI scans keep each scan's ground frame, are the
    /// scan taken with roll and pitch left out (not the levelled DEM), and a frame without a
    /// ground plane stays empty.
    #[test]
    fn unlevelled_dems_leave_out_roll_and_pitch() {
        let dir = tempfile::tempdir().unwrap();
        let velo = dir.path().join("velodyne");
        std::fs::create_dir(&velo).unwrap();
        let real = crate::cloud::real_data_dir().join("kitti_consecutive_patchwork");
        for f in ["000000.bin", "000001.bin"] {
            std::fs::copy(real.join(f), velo.join(f)).unwrap();
        }
        let seq = Sequence::open(dir.path()).unwrap();
        let config = DemConfig::default();
        let mut levelled = DemSet::compute(&seq, config, &CanonConfig::default(), &|| {}).unwrap();
        let g = levelled.ground[0].expect("KITTI 00 frame 0 has a ground plane");
        assert!(g.roll != 0.0 || g.pitch != 0.0);
        levelled.ground[1] = None;
        let flat = levelled.unlevelled(&seq, &|| {}).unwrap();
        assert_eq!(flat.ground, levelled.ground);
        let want = Dem::from_scan(&seq.read_scan(0).unwrap().cloud, &Canonical::unlevelled(g), config).data;
        assert_eq!(flat.dem(0), want.as_slice());
        assert_ne!(flat.dem(0), levelled.dem(0));
        assert!(flat.dem(1).iter().all(|&h| h == 0.0));
    }
}
