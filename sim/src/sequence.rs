//! Sequence presets (the four LUF-like sequences, and a ground vehicle following recorded
//! poses), and the statistics of their revisits.

use nalgebra::Isometry3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use findernet::geom::angle_diff;

use crate::lidar::LidarConfig;
use crate::odometry::OdometryConfig;
use crate::trajectory::{FlightConfig, TimedPose, fly, follow, grid_route};
use crate::world::{Dynamics, RoadPlan, TerrainConfig, TownConfig, World, WorldConfig, WorldError};

/// Quadrotors drawn on a LUF-like world's picture and checked to cross in tests. Every
/// agent's route is drawn from the world seed and its own number, so any number can fly.
pub const LUF_AGENTS: usize = 4;

/// Most quadrotors of one world in a swarm or a written sequence: the shared-memory link's
/// default number of publishers (`IpcSettings::max_agents`).
pub const MAX_AGENTS: usize = 64;

/// The realism factors of the benchmark worlds, each on or off (all on in the presets;
/// `findernet-sim generate --without FACTOR` turns one off to measure what it does).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Realism {
    /// Revisits at other altitudes (3-40 m) and across the whole street.
    pub geometry: bool,
    /// A world that changes between visits: parked cars, vegetation, objects, movers.
    pub dynamics: bool,
    /// Repeated facades and feature-poor open blocks.
    pub aliasing: bool,
    /// Range-dependent noise, reflectivity-dependent range, mixed pixels, self-occlusion.
    pub sensor: bool,
    /// The sweep's motion distortion (10 Hz spin while the platform moves).
    pub motion: bool,
}

/// The names of the realism factors, as `--without` takes them.
pub const FACTORS: [&str; 5] = ["geometry", "dynamics", "aliasing", "sensor", "motion"];

impl Realism {
    /// Every factor on.
    pub fn all() -> Self {
        Self { geometry: true, dynamics: true, aliasing: true, sensor: true, motion: true }
    }

    /// Every factor off (the first round's worlds).
    pub fn none() -> Self {
        Self { geometry: false, dynamics: false, aliasing: false, sensor: false, motion: false }
    }

    /// This set with factor `name` off; `None` for an unknown name.
    pub fn without(mut self, name: &str) -> Option<Self> {
        let f = match name {
            "geometry" => &mut self.geometry,
            "dynamics" => &mut self.dynamics,
            "aliasing" => &mut self.aliasing,
            "sensor" => &mut self.sensor,
            "motion" => &mut self.motion,
            _ => return None,
        };
        *f = false;
        Some(self)
    }
}

impl Default for Realism {
    fn default() -> Self {
        Self::none()
    }
}

/// A sequence to generate: its world, sensor and motion.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SequenceSpec {
    /// Preset name (`luf` or `kitti`).
    pub preset: String,
    /// Sequence number.
    pub seq: u32,
    /// World description.
    pub world: WorldConfig,
    /// Sensor.
    pub lidar: LidarConfig,
    /// How the sensor moves.
    pub motion: Motion,
    /// Which realism factors are on.
    #[serde(default)]
    pub realism: Realism,
    /// The drift of the odometry written beside the poses (`odometry.txt`).
    #[serde(default)]
    pub odometry: OdometryConfig,
}

/// How the sensor moves through the world.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Motion {
    /// Quadrotors over the road grid.
    Quadrotor {
        /// Flight limits.
        flight: FlightConfig,
        /// Road segments in each route.
        route_edges: usize,
    },
    /// A ground vehicle following recorded LiDAR poses.
    Ground {
        /// Where the poses came from (for the metadata).
        source: String,
        /// Use every `stride`-th recorded pose.
        stride: usize,
        /// LiDAR height above the terrain (metres).
        sensor_height: f32,
    },
}

/// The aliasing factor's levels: the share of road sides (a block edge, or a run of a
/// recorded path) built from repeated facades, and the share of blocks (or runs) left open.
const ALIASING: (f32, f32) = (0.3, 0.15);

/// The LUF-like sequence `seq` with every realism factor on: 1-3 train, 5 is the
/// development world (every default and threshold is chosen there), 4 the test world.
/// Returns `None` for other numbers.
pub fn luf(seq: u32) -> Option<SequenceSpec> {
    luf_with(seq, Realism::all())
}

/// The LUF-like sequence `seq` (1..=5) with the realism factors `realism`.
pub fn luf_with(seq: u32, realism: Realism) -> Option<SequenceSpec> {
    let (blocks, block_size, heights, edges) = match seq {
        1 => ([6, 5], 55.0, (4.0, 26.0), 52),
        2 => ([5, 5], 60.0, (5.0, 30.0), 52),
        3 => ([7, 4], 50.0, (4.0, 22.0), 52),
        4 => ([6, 6], 52.0, (4.0, 28.0), 60),
        5 => ([6, 5], 54.0, (4.0, 27.0), 52),
        _ => return None,
    };
    let town = realistic_town(TownConfig { building_height: heights, ..TownConfig::default() }, realism);
    let lidar = LidarConfig::os0_64();
    let lidar = LidarConfig { spin_hz: if realism.motion { 10.0 } else { 0.0 }, ..sensor(lidar, realism.sensor) };
    let flight = if realism.geometry { FlightConfig::realistic() } else { FlightConfig::default() };
    Some(SequenceSpec {
        preset: "luf".into(),
        seq,
        world: WorldConfig {
            seed: 0x5EED_0000 + seq as u64 + if realism == Realism::none() { 0 } else { 0x0100 },
            roads: RoadPlan::Grid { blocks, block_size },
            town,
            terrain: TerrainConfig::default(),
            margin: 60.0,
            terrain_step: 2.0,
            dynamics: if realism.dynamics { Dynamics::realistic() } else { Dynamics::default() },
        },
        lidar,
        motion: Motion::Quadrotor { flight, route_edges: edges },
        realism,
        odometry: OdometryConfig::default(),
    })
}

/// `spec` with the sensor preset `name` instead of its own, with the spec's realism
/// (imperfections and spin) applied to it; `None` for an unknown preset.
pub fn with_sensor(mut spec: SequenceSpec, name: &str) -> Option<SequenceSpec> {
    let lidar = LidarConfig::preset(name)?;
    let spin = if spec.realism.motion { 10.0 } else { 0.0 };
    spec.lidar = LidarConfig { spin_hz: spin, ..sensor(lidar, spec.realism.sensor) };
    Some(spec)
}

/// The sensor with its imperfections (without the spin, set apart as motion distortion).
fn sensor(lidar: LidarConfig, realistic: bool) -> LidarConfig {
    if realistic { LidarConfig { spin_hz: 0.0, ..lidar.realistic() } } else { lidar }
}

/// A ground vehicle with the KITTI sensor following LiDAR poses `poses` (world x, y kept),
/// through a town built around its path.
pub fn ground_vehicle(
    poses: &[Isometry3<f64>],
    source: &str,
    stride: usize,
    seed: u64,
    realism: Realism,
) -> SequenceSpec {
    let path: Vec<[f32; 2]> = crate::trajectory::resample(
        &poses.iter().map(|p| [p.translation.x as f32, p.translation.y as f32]).collect::<Vec<_>>(),
        5.0,
    )
    .into_iter()
    .map(|(p, _)| p)
    .collect();
    SequenceSpec {
        preset: "kitti".into(),
        seq: 0,
        world: WorldConfig {
            seed,
            roads: RoadPlan::Path(path),
            town: realistic_town(TownConfig { infill_per_hectare: 0.0, ..TownConfig::default() }, realism),
            terrain: TerrainConfig { slope: (0.3, 400.0, 800.0), ..TerrainConfig::default() },
            margin: 60.0,
            terrain_step: 2.0,
            dynamics: if realism.dynamics { Dynamics::realistic() } else { Dynamics::default() },
        },
        lidar: LidarConfig {
            spin_hz: if realism.motion { 10.0 } else { 0.0 },
            ..sensor(LidarConfig::hdl64(), realism.sensor)
        },
        motion: Motion::Ground { source: source.into(), stride, sensor_height: 1.73 },
        realism,
        odometry: OdometryConfig {
            scale_error: (0.005, 0.015),
            yaw_drift_deg_per_100m: (0.2, 0.6),
            ..OdometryConfig::default()
        },
    }
}

/// `town` with the realism factors' share of it: cluttered with any factor on, and with the
/// aliasing factor's levels (on a grid, 30 % of the block edges from 3 repeated facades and
/// 15 % of the blocks open; on a recorded path the same shares of its road-side runs).
fn realistic_town(mut town: TownConfig, realism: Realism) -> TownConfig {
    if realism != Realism::none() {
        town = town.cluttered();
    }
    if realism.aliasing {
        (town.template_fraction, town.open_block_fraction) = ALIASING;
    }
    town
}

/// Build the world of a spec.
pub fn build_world(spec: &SequenceSpec) -> Result<World, WorldError> {
    World::generate(spec.world.clone())
}

/// Recorded poses for a ground vehicle to follow, with their timestamps when known.
#[derive(Clone, Copy, Debug)]
pub struct Recorded<'a> {
    /// LiDAR poses in the world frame.
    pub poses: &'a [Isometry3<f64>],
    /// Seconds, one per pose.
    pub times: Option<&'a [f64]>,
}

/// The poses of agent `agent` (quadrotor index; ignored for ground vehicles, which take the
/// recorded `poses`).
pub fn agent_poses(spec: &SequenceSpec, world: &World, agent: usize, recorded: Option<Recorded<'_>>) -> Vec<TimedPose> {
    match &spec.motion {
        Motion::Quadrotor { flight, route_edges } => {
            let RoadPlan::Grid { blocks, block_size } = spec.world.roads else {
                return Vec::new();
            };
            let mut rng = ChaCha8Rng::seed_from_u64(spec.world.seed ^ (0xA6E7_0000 + agent as u64));
            let route = grid_route(blocks, block_size, *route_edges, &mut rng);
            fly(&route, &world.terrain, flight, &mut rng)
        }
        Motion::Ground { stride, sensor_height, .. } => {
            let rec = recorded.unwrap_or(Recorded { poses: &[], times: None });
            follow(rec.poses, rec.times, *stride, &world.terrain, *sensor_height)
        }
    }
}

/// How often a trajectory comes back to where it was, under the benchmark's label: a query
/// frame has a revisit when some frame at least `min_gap` frames earlier lies within
/// `radius` metres in plan (x, y), as the DEM is taken relative to the ground.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RevisitStats {
    /// Frames.
    pub frames: usize,
    /// Query frames with a revisit.
    pub revisit_frames: usize,
    /// Of those, frames whose yaw differs by more than 90 degrees from the nearest earlier one.
    pub opposite_heading: usize,
    /// Of those, frames more than 2 m in plan from their nearest earlier frame.
    #[serde(default)]
    pub offset_over_2m: usize,
    /// Of those, frames flying more than 5 m higher or lower than their nearest earlier frame.
    #[serde(default)]
    pub altitude_over_5m: usize,
    /// Query frames whose nearest earlier frame (at least `min_gap` back) lies 4-10 m away
    /// in plan: the partial-overlap closure pairs.
    #[serde(default)]
    pub pairs_4_to_10m: usize,
    /// Frame gap used.
    pub min_gap: usize,
    /// Radius used (metres).
    pub radius: f64,
}

/// Count revisits by planar distance between LiDAR positions.
pub fn revisit_stats(poses: &[Isometry3<f64>], min_gap: usize, radius: f64) -> RevisitStats {
    let mut st = RevisitStats { frames: poses.len(), min_gap, radius, ..Default::default() };
    let planar = |a: usize, b: usize| {
        let (p, q) = (poses[a].translation.vector, poses[b].translation.vector);
        (p.x - q.x).hypot(p.y - q.y)
    };
    for i in min_gap..poses.len() {
        let Some((j, d)) = (0..=i - min_gap).map(|j| (j, planar(i, j))).min_by(|a, b| a.1.total_cmp(&b.1)) else {
            continue;
        };
        if (4.0..=10.0).contains(&d) {
            st.pairs_4_to_10m += 1;
        }
        if d >= radius {
            continue;
        }
        st.revisit_frames += 1;
        let yaw = |k: usize| poses[k].rotation.euler_angles().2;
        st.opposite_heading += usize::from(angle_diff(yaw(i), yaw(j)).to_degrees() > 90.0);
        st.offset_over_2m += usize::from(d > 2.0);
        let dz = (poses[i].translation.z - poses[j].translation.z).abs();
        st.altitude_over_5m += usize::from(dz > 5.0);
    }
    st
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The test world's revisits are hard (the benchmark's acceptance): at least 800 query
    /// frames with a revisit (50 frames back, 4 m in plan), 30 % of them more than 2 m
    /// sideways and 30 % more than 5 m higher or lower, 30 % from a heading more than 90
    /// degrees away, at least 300 closure pairs 4-10 m apart, and attitudes up to 30 degrees.
    #[test]
    fn test_world_has_hard_revisits() {
        let spec = luf(4).unwrap();
        let world = build_world(&spec).unwrap();
        let poses: Vec<Isometry3<f64>> = agent_poses(&spec, &world, 0, None).iter().map(|p| p.pose).collect();
        let st = revisit_stats(&poses, 50, 4.0);
        eprintln!("{st:?}");
        assert!(st.revisit_frames >= 800, "{st:?}");
        assert!(st.offset_over_2m * 10 >= st.revisit_frames * 3, "{st:?}");
        assert!(st.altitude_over_5m * 10 >= st.revisit_frames * 3, "{st:?}");
        assert!(st.opposite_heading * 10 >= st.revisit_frames * 3, "{st:?}");
        assert!(st.pairs_4_to_10m >= 300, "{st:?}");
        let tilt = poses.iter().map(|p| {
            let (r, pi, _) = p.rotation.euler_angles();
            r.abs().max(pi.abs()).to_degrees()
        });
        assert!(tilt.fold(0.0, f64::max) >= 30.0);
    }

    /// Every LUF-like sequence (1-5) exists and lives in its own world; other numbers do not.
    #[test]
    fn five_distinct_luf_sequences() {
        let seeds: std::collections::BTreeSet<u64> = (1..=5).map(|s| luf(s).unwrap().world.seed).collect();
        assert_eq!(seeds.len(), 5);
        assert!(luf(0).is_none() && luf(6).is_none());
    }

    /// The quadrotors of one world fly different routes that cross.
    #[test]
    fn agents_paths_cross() {
        let spec = luf(4).unwrap();
        let world = build_world(&spec).unwrap();
        let paths: Vec<Vec<Isometry3<f64>>> =
            (0..LUF_AGENTS).map(|a| agent_poses(&spec, &world, a, None).iter().map(|p| p.pose).collect()).collect();
        let mut crossing_pairs = 0;
        for a in 0..LUF_AGENTS {
            for b in a + 1..LUF_AGENTS {
                assert_ne!(paths[a][0], paths[b][0]);
                let near = paths[a]
                    .iter()
                    .step_by(5)
                    .any(|p| paths[b].iter().any(|q| (p.translation.vector - q.translation.vector).norm() < 4.0));
                crossing_pairs += usize::from(near);
            }
        }
        assert!(crossing_pairs >= 3, "{crossing_pairs} of 6 agent pairs meet");
    }
}
