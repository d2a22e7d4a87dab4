//! Uneven terrain: a sum of seeded plane waves at three scales (gentle slopes, bumps,
//! small ripples). Heights are smooth, so a quadrotor's local ground is close to, but not
//! exactly, a plane, as in a real town.

use rand::Rng;
use serde::{Deserialize, Serialize};

/// One plane wave `amplitude * sin(k . p + phase)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Wave {
    /// Height amplitude (metres).
    pub amplitude: f32,
    /// Wave vector (radians per metre).
    pub k: [f32; 2],
    /// Phase (radians).
    pub phase: f32,
}

/// Terrain height field.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Terrain {
    /// The waves summed into the height.
    pub waves: Vec<Wave>,
}

/// Amplitude (m) and wavelength range (m) of each scale of the terrain.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TerrainConfig {
    /// Long slopes: amplitude and wavelength range.
    pub slope: (f32, f32, f32),
    /// Bumps: amplitude and wavelength range.
    pub bumps: (f32, f32, f32),
    /// Ripples: amplitude and wavelength range.
    pub ripples: (f32, f32, f32),
}

impl Default for TerrainConfig {
    fn default() -> Self {
        Self { slope: (0.5, 400.0, 800.0), bumps: (0.06, 15.0, 30.0), ripples: (0.02, 2.0, 5.0) }
    }
}

impl Terrain {
    /// Draw a terrain: two waves per scale in random directions.
    pub fn generate(cfg: &TerrainConfig, rng: &mut impl Rng) -> Self {
        let mut waves = Vec::new();
        for (amp, lo, hi) in [cfg.slope, cfg.bumps, cfg.ripples] {
            for _ in 0..2 {
                let dir = rng.random_range(0.0..std::f32::consts::TAU);
                let lambda = rng.random_range(lo..hi);
                let kk = std::f32::consts::TAU / lambda;
                waves.push(Wave {
                    amplitude: amp * rng.random_range(0.6..1.0),
                    k: [kk * dir.cos(), kk * dir.sin()],
                    phase: rng.random_range(0.0..std::f32::consts::TAU),
                });
            }
        }
        Self { waves }
    }

    /// Height (metres) at `(x, y)`.
    pub fn height(&self, x: f32, y: f32) -> f32 {
        self.waves.iter().map(|w| w.amplitude * (w.k[0] * x + w.k[1] * y + w.phase).sin()).sum()
    }

    /// Steepest possible slope of the terrain (radians): an upper bound, from the sum of
    /// the waves' largest gradients.
    pub fn max_slope(&self) -> f32 {
        self.waves.iter().map(|w| w.amplitude * w.k[0].hypot(w.k[1])).sum::<f32>().atan()
    }
}
