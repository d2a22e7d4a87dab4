//! A spinning multi-beam LiDAR: beams at fixed elevations swept through `columns` azimuths,
//! cast against the world mesh, with Gaussian range noise, random dropout and an intensity
//! from surface reflectivity and incidence angle. Scans are instantaneous (no motion skew).

use nalgebra::{Isometry3, Vector3};
use parry3d::query::{Ray, RayCast};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use findernet::cloud::{Point, PointCloud};

use crate::world::World;

/// Sensor model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LidarConfig {
    /// Preset name.
    pub name: String,
    /// Beam elevations (degrees, positive up), one per channel.
    pub elevations_deg: Vec<f32>,
    /// Azimuth steps per revolution.
    pub columns: usize,
    /// Shortest return (metres).
    pub min_range: f32,
    /// Longest return (metres).
    pub max_range: f32,
    /// Standard deviation of the range noise (metres).
    pub range_noise_std: f32,
    /// Probability that a return is lost.
    pub dropout: f32,
}

/// The named sensor presets.
pub const PRESETS: [&str; 3] = ["os0-64", "os1-64", "hdl64"];

impl LidarConfig {
    /// A 64-channel spinning LiDAR with a 90 degree vertical field of view (+-45 degrees, as
    /// an Ouster OS0-64): the quadrotor sensor of the LUF-like sequences. A wide field of
    /// view keeps the ground in sight under a drone at altitude, tilted by 30 degrees, in a
    /// street canyon.
    pub fn os0_64() -> Self {
        Self::uniform("os0-64", 64, 45.0, -45.0, 1024, 100.0)
    }

    /// A 64-channel spinning LiDAR with a 45 degree vertical field of view (+-22.5 degrees,
    /// as an Ouster OS1-64).
    pub fn os1_64() -> Self {
        Self::uniform("os1-64", 64, 22.5, -22.5, 1024, 120.0)
    }

    fn uniform(name: &str, channels: usize, top_deg: f32, bottom_deg: f32, columns: usize, max_range: f32) -> Self {
        Self {
            name: name.into(),
            elevations_deg: (0..channels)
                .map(|i| top_deg - (top_deg - bottom_deg) * i as f32 / (channels - 1) as f32)
                .collect(),
            columns,
            min_range: 0.5,
            max_range,
            range_noise_std: 0.02,
            dropout: 0.02,
        }
    }

    /// The KITTI Velodyne HDL-64E geometry: 32 upper beams from +2 to -8.33 degrees and 32
    /// lower beams from -8.83 to -24.33 degrees, 1920 azimuth steps (about 120k returns a scan).
    pub fn hdl64() -> Self {
        let upper = (0..32).map(|i| 2.0 - i as f32 * (10.33 / 31.0));
        let lower = (0..32).map(|i| -8.83 - i as f32 * (15.5 / 31.0));
        Self {
            name: "hdl64".into(),
            elevations_deg: upper.chain(lower).collect(),
            columns: 1920,
            min_range: 1.0,
            max_range: 120.0,
            range_noise_std: 0.02,
            dropout: 0.01,
        }
    }

    /// A preset by name (see [`PRESETS`]).
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "os0-64" => Some(Self::os0_64()),
            "os1-64" => Some(Self::os1_64()),
            "hdl64" | "kitti" => Some(Self::hdl64()),
            _ => None,
        }
    }

    /// Rays per revolution.
    pub fn rays(&self) -> usize {
        self.columns * self.elevations_deg.len()
    }

    /// Unit beam directions in the sensor frame, column-major (all channels of column 0 first).
    pub fn directions(&self) -> Vec<Vector3<f32>> {
        let mut dirs = Vec::with_capacity(self.rays());
        for c in 0..self.columns {
            let az = std::f32::consts::TAU * c as f32 / self.columns as f32;
            for el in &self.elevations_deg {
                let el = el.to_radians();
                dirs.push(Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin()));
            }
        }
        dirs
    }
}

/// One noiseless return: range (metres), the surface reflectivity and |cos| of incidence.
#[derive(Clone, Copy, Debug)]
struct Hit {
    range: f32,
    reflectivity: f32,
    cos_incidence: f32,
}

/// Scan the world from `pose` (LiDAR to world). `noise_seed` seeds noise and dropout, so the
/// scan is a pure function of its inputs whatever the thread count.
pub fn scan(
    world: &World,
    lidar: &LidarConfig,
    dirs: &[Vector3<f32>],
    pose: &Isometry3<f64>,
    noise_seed: u64,
) -> PointCloud {
    let rot = pose.rotation.to_rotation_matrix().cast::<f32>();
    let o = pose.translation.vector.cast::<f32>();
    let origin = parry3d::math::Vector::new(o.x, o.y, o.z);
    let hits: Vec<Option<Hit>> = dirs
        .par_iter()
        .map(|d| {
            let w = rot * d;
            let ray = Ray::new(origin, parry3d::math::Vector::new(w.x, w.y, w.z));
            let hit = world.mesh.cast_local_ray_and_get_normal(&ray, lidar.max_range, false)?;
            if hit.time_of_impact < lidar.min_range {
                return None;
            }
            let tri = (hit.subshape as usize).min(world.surfaces.len() - 1);
            let n = hit.normal;
            let cos = (n.x * w.x + n.y * w.y + n.z * w.z).abs();
            Some(Hit {
                range: hit.time_of_impact,
                reflectivity: world.surfaces[tri].reflectivity(),
                cos_incidence: cos,
            })
        })
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(noise_seed);
    let noise = Normal::new(0.0f32, lidar.range_noise_std.max(0.0)).expect("finite std");
    let mut points = Vec::with_capacity(hits.len());
    for (d, h) in dirs.iter().zip(hits) {
        let Some(h) = h else { continue };
        if rng.random::<f32>() < lidar.dropout {
            continue;
        }
        let r = h.range + noise.sample(&mut rng);
        let i = (h.reflectivity * (0.3 + 0.7 * h.cos_incidence) + rng.random_range(-0.03..0.03)).clamp(0.0, 1.0);
        points.push(Point::new(d.x * r, d.y * r, d.z * r, i));
    }
    PointCloud::from_points(points)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sequence::luf;
    use crate::world::{RoadPlan, TerrainConfig, World};
    use nalgebra::{Translation3, UnitQuaternion};

    fn flat_world() -> World {
        let mut cfg = luf(1).unwrap().world;
        cfg.roads = RoadPlan::Path(vec![[0.0, 0.0], [400.0, 0.0]]);
        cfg.terrain = TerrainConfig { slope: (0.0, 1.0, 2.0), bumps: (0.0, 1.0, 2.0), ripples: (0.0, 1.0, 2.0) };
        cfg.town.building_prob = 0.0;
        cfg.town.infill_per_hectare = 0.0;
        World::generate(cfg).unwrap()
    }

    /// On flat ground with nothing near, the downward returns of a level sensor lie on the
    /// plane `z = -height` (within the range noise), and beams hit at the right ranges.
    #[test]
    fn level_sensor_sees_flat_ground_at_its_height() {
        let world = flat_world();
        let lidar = LidarConfig { dropout: 0.0, ..LidarConfig::os1_64() };
        let pose = Isometry3::from_parts(Translation3::new(200.0, 0.0, 3.0), UnitQuaternion::identity());
        let cloud = scan(&world, &lidar, &lidar.directions(), &pose, 1);
        let ground: Vec<f32> =
            cloud.points.iter().filter(|p| p.range() < 20.0 && p.y.abs() < 2.0 && p.z < -2.0).map(|p| p.z).collect();
        assert!(ground.len() > 200, "{} road points", ground.len());
        let worst = ground.iter().map(|z| (z + 3.0).abs()).fold(0.0, f32::max);
        assert!(worst < 0.12, "ground within noise of z = -3, worst {worst}");
    }

    /// The KITTI preset gives about 120k returns in a town; the noise seed makes scans
    /// repeatable and distinct.
    #[test]
    fn hdl64_point_count_and_repeatability() {
        let spec = luf(4).unwrap();
        let world = World::generate(spec.world).unwrap();
        let lidar = LidarConfig::hdl64();
        let dirs = lidar.directions();
        let pose = Isometry3::from_parts(
            Translation3::new(52.0, 26.0, 1.73),
            UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2),
        );
        let a = scan(&world, &lidar, &dirs, &pose, 7);
        let b = scan(&world, &lidar, &dirs, &pose, 7);
        let c = scan(&world, &lidar, &dirs, &pose, 8);
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert!((100_000..=125_000).contains(&a.len()), "{} points", a.len());
        assert!(a.points.iter().all(|p| p.is_finite() && (0.0..=1.0).contains(&p.intensity)));
    }
}
