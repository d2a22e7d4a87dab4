//! A spinning multi-beam LiDAR: beams at fixed elevations swept through `columns` azimuths,
//! cast against the world mesh, with an intensity from surface reflectivity and incidence.
//!
//! Its imperfections, each a field of [`LidarConfig`] (zero or empty turns it off):
//! - range noise, Gaussian, growing with range (`range_noise_std + range_noise_per_m * r`);
//! - random dropout, and a range limit that depends on the surface's effective
//!   reflectivity (reflectivity times |cos incidence|), interpolated between the datasheet's
//!   ranges at 10 % and 80 % reflectivity, returns fading out over its last 30 %;
//! - mixed pixels: where a beam's neighbour in the next column lies more than 1 m nearer
//!   or farther, the return lands between the two surfaces with probability
//!   `mixed_pixel_prob`;
//! - the airframe's self-occlusion (beams below an elevation, and around the arms);
//! - motion distortion: with `spin_hz`, each column fires at its own time during the sweep
//!   from the pose of that moment ([`scan_moving`]), and the points are given in the frame
//!   of the sweep's middle, the pose written for the scan.

use nalgebra::{Isometry3, Vector3};
use parry3d::query::Ray;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use findernet::cloud::{Point, PointCloud};

use crate::world::{Scene, World};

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
    /// Range noise growth (metres of standard deviation per metre of range).
    #[serde(default)]
    pub range_noise_per_m: f32,
    /// Longest return from a surface of 10 % effective reflectivity (metres; 0: no limit).
    #[serde(default)]
    pub range_at_10pct: f32,
    /// Longest return from a surface of 80 % effective reflectivity (metres).
    #[serde(default)]
    pub range_at_80pct: f32,
    /// Probability of a mixed pixel at a depth edge.
    #[serde(default)]
    pub mixed_pixel_prob: f32,
    /// Beams the airframe blocks.
    #[serde(default)]
    pub airframe: Option<Airframe>,
    /// Spin rate (revolutions per second; 0: instantaneous scans).
    #[serde(default)]
    pub spin_hz: f32,
}

/// The part of the field of view a quadrotor's body and arms block, for a LiDAR on top.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Airframe {
    /// Every beam below this elevation hits the body (degrees).
    pub body_below_deg: f32,
    /// Beams below this elevation hit an arm when within `arm_half_width_deg` of one of the
    /// four arms (at 45, 135, 225 and 315 degrees of azimuth).
    pub arms_below_deg: f32,
    /// Half width of an arm's shadow in azimuth (degrees).
    pub arm_half_width_deg: f32,
}

impl Airframe {
    /// Whether a beam at this azimuth and elevation (degrees) is blocked.
    pub fn blocks(&self, azimuth_deg: f32, elevation_deg: f32) -> bool {
        if elevation_deg < self.body_below_deg {
            return true;
        }
        let to_arm = ((azimuth_deg - 45.0).rem_euclid(90.0) - 45.0).abs();
        elevation_deg < self.arms_below_deg && to_arm < self.arm_half_width_deg
    }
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
            ..Self::ideal_extras()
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
            ..Self::ideal_extras()
        }
    }

    /// The fields of the imperfections, all off.
    fn ideal_extras() -> Self {
        Self {
            name: String::new(),
            elevations_deg: Vec::new(),
            columns: 0,
            min_range: 0.0,
            max_range: 0.0,
            range_noise_std: 0.0,
            dropout: 0.0,
            range_noise_per_m: 0.0,
            range_at_10pct: 0.0,
            range_at_80pct: 0.0,
            mixed_pixel_prob: 0.0,
            airframe: None,
            spin_hz: 0.0,
        }
    }

    /// This sensor with the imperfections of its datasheet switched on: for the OS0-64
    /// (Ouster OS0 rev. 7: precision 1.5-5 cm, 35 m at 10 % and 75 m at 80 % reflectivity,
    /// 10 Hz) on a quadrotor (its body and arms below the sensor); for the HDL-64E
    /// (Velodyne: accuracy under 2 cm, 50 m on pavement at 10 % and 120 m at 80 %, 10 Hz).
    /// Mixed pixels at 30 % of depth edges for both.
    pub fn realistic(mut self) -> Self {
        self.spin_hz = 10.0;
        self.mixed_pixel_prob = 0.3;
        match self.name.as_str() {
            "hdl64" => {
                (self.range_noise_std, self.range_noise_per_m) = (0.015, 0.0001);
                (self.range_at_10pct, self.range_at_80pct) = (50.0, 120.0);
                // The car's roof hides the lowest beams towards its corners (the sim-to-real
                // check: the three lowest rings of real KITTI scans hold 55, 30 and 12 % of a
                // middle ring's returns).
                self.airframe =
                    Some(Airframe { body_below_deg: -24.2, arms_below_deg: -23.3, arm_half_width_deg: 30.0 });
            }
            _ => {
                (self.range_noise_std, self.range_noise_per_m) = (0.015, 0.0005);
                (self.range_at_10pct, self.range_at_80pct) = (35.0, 75.0);
                self.airframe =
                    Some(Airframe { body_below_deg: -40.0, arms_below_deg: -15.0, arm_half_width_deg: 6.0 });
            }
        }
        self
    }

    /// Longest return from a surface of effective reflectivity `rho` (metres).
    pub fn range_limit(&self, rho: f32) -> f32 {
        if self.range_at_10pct <= 0.0 {
            return self.max_range;
        }
        let f = ((rho - 0.1) / 0.7).clamp(-0.14, 1.0);
        (self.range_at_10pct + f * (self.range_at_80pct - self.range_at_10pct)).clamp(1.0, self.max_range)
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

/// Scan the world as it is at time 0 from `pose` (LiDAR to world), all beams at once.
/// `noise_seed` seeds noise and dropout, so the scan is a pure function of its inputs
/// whatever the thread count.
pub fn scan(
    world: &World,
    lidar: &LidarConfig,
    dirs: &[Vector3<f32>],
    pose: &Isometry3<f64>,
    noise_seed: u64,
) -> PointCloud {
    scan_moving(&world.scene_at(0.0), lidar, dirs, &|_| *pose, noise_seed)
}

/// Scan `scene` (the world at one moment) while the sensor moves: `pose_at(dt)` is its pose (LiDAR to world) `dt`
/// seconds after the middle of the sweep. With `spin_hz` set, column `c` of `columns` fires
/// at `dt = (c / columns - 0.5) / spin_hz` from that moment's pose; every point is given in
/// the frame of `pose_at(0)`. Without it the scan is instantaneous at `pose_at(0)`.
pub fn scan_moving(
    scene: &Scene<'_>,
    lidar: &LidarConfig,
    dirs: &[Vector3<f32>],
    pose_at: &(dyn Fn(f64) -> Isometry3<f64> + Sync),
    noise_seed: u64,
) -> PointCloud {
    let channels = lidar.elevations_deg.len().max(1);
    let reference = pose_at(0.0);
    let inv_ref = reference.inverse();
    // Each column's pose in the world, and relative to the reference frame.
    let column_poses: Vec<(Isometry3<f32>, Isometry3<f32>)> = (0..lidar.columns)
        .map(|c| {
            let p = if lidar.spin_hz > 0.0 {
                pose_at((c as f64 / lidar.columns as f64 - 0.5) / lidar.spin_hz as f64)
            } else {
                reference
            };
            (p.cast::<f32>(), (inv_ref * p).cast::<f32>())
        })
        .collect();
    let hits: Vec<Option<Hit>> = dirs
        .par_iter()
        .enumerate()
        .map(|(k, d)| {
            let (column, channel) = (k / channels, k % channels);
            if let Some(frame) = &lidar.airframe {
                let az = (std::f32::consts::TAU * column as f32 / lidar.columns as f32).to_degrees();
                if frame.blocks(az, lidar.elevations_deg[channel]) {
                    return None;
                }
            }
            let pose = &column_poses[column.min(column_poses.len() - 1)].0;
            let w = pose.rotation * d;
            let o = pose.translation.vector;
            let ray = Ray::new(parry3d::math::Vector::new(o.x, o.y, o.z), parry3d::math::Vector::new(w.x, w.y, w.z));
            let hit = scene.cast(&ray, lidar.max_range)?;
            if hit.toi < lidar.min_range {
                return None;
            }
            let n = hit.normal;
            let cos = (n[0] * w.x + n[1] * w.y + n[2] * w.z).abs();
            Some(Hit { range: hit.toi, reflectivity: hit.reflectivity, cos_incidence: cos })
        })
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(noise_seed);
    let unit = Normal::new(0.0f32, 1.0).expect("unit normal");
    let mut points = Vec::with_capacity(hits.len());
    for (k, (d, h)) in dirs.iter().zip(&hits).enumerate() {
        let Some(h) = *h else { continue };
        if rng.random::<f32>() < lidar.dropout {
            continue;
        }
        let std = lidar.range_noise_std.max(0.0) + lidar.range_noise_per_m.max(0.0) * h.range;
        let mut r = h.range + std * unit.sample(&mut rng);
        let i = (h.reflectivity * (0.3 + 0.7 * h.cos_incidence) + rng.random_range(-0.03..0.03)).clamp(0.0, 1.0);
        if lidar.range_at_10pct > 0.0 {
            let limit = lidar.range_limit(h.reflectivity * h.cos_incidence);
            if h.range > limit || rng.random::<f32>() < ((h.range - 0.7 * limit) / (0.3 * limit)).clamp(0.0, 1.0) {
                continue;
            }
        }
        if lidar.mixed_pixel_prob > 0.0
            && k >= channels
            && let Some(prev) = hits[k - channels]
            && (prev.range - h.range).abs() > 1.0
            && rng.random::<f32>() < lidar.mixed_pixel_prob
        {
            r = h.range + rng.random::<f32>() * (prev.range - h.range);
        }
        let rel = &column_poses[(k / channels).min(column_poses.len() - 1)].1;
        let p = rel * nalgebra::Point3::from(d * r);
        points.push(Point::new(p.x, p.y, p.z, i));
    }
    PointCloud::from_points(points)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::{RoadPlan, TerrainConfig, World};
    use nalgebra::{Translation3, UnitQuaternion};

    fn flat_world() -> World {
        let mut cfg = crate::sequence::luf_with(1, crate::sequence::Realism::none()).unwrap().world;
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
        let spec = crate::sequence::luf_with(4, crate::sequence::Realism::none()).unwrap();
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
