//! Sequence presets (the four LUF-like sequences, and a ground vehicle following recorded
//! poses), and the statistics of their revisits.

use nalgebra::Isometry3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use findernet::geom::angle_diff;

use crate::lidar::LidarConfig;
use crate::trajectory::{FlightConfig, TimedPose, fly, follow, grid_route};
use crate::world::{RoadPlan, TerrainConfig, TownConfig, World, WorldConfig, WorldError};

/// Quadrotors flying in each LUF-like world (their routes cross; each can be written).
pub const LUF_AGENTS: usize = 4;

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

/// The LUF-like sequence `seq` (1..=4): distinct worlds of the same kind; 1-3 for training,
/// 4 for testing. Returns `None` for other numbers.
pub fn luf(seq: u32) -> Option<SequenceSpec> {
    let (blocks, block_size, heights, edges) = match seq {
        1 => ([6, 5], 55.0, (4.0, 26.0), 26),
        2 => ([5, 5], 60.0, (5.0, 30.0), 26),
        3 => ([7, 4], 50.0, (4.0, 22.0), 26),
        4 => ([6, 6], 52.0, (4.0, 28.0), 30),
        _ => return None,
    };
    Some(SequenceSpec {
        preset: "luf".into(),
        seq,
        world: WorldConfig {
            seed: 0x5EED_0000 + seq as u64,
            roads: RoadPlan::Grid { blocks, block_size },
            town: TownConfig { building_height: heights, ..TownConfig::default() },
            terrain: TerrainConfig::default(),
            margin: 60.0,
            terrain_step: 2.0,
        },
        lidar: LidarConfig::os0_64(),
        motion: Motion::Quadrotor { flight: FlightConfig::default(), route_edges: edges },
    })
}

/// A ground vehicle with the KITTI sensor following LiDAR poses `poses` (world x, y kept),
/// through a town built around its path.
pub fn ground_vehicle(poses: &[Isometry3<f64>], source: &str, stride: usize, seed: u64) -> SequenceSpec {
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
            town: TownConfig { infill_per_hectare: 0.0, ..TownConfig::default() },
            terrain: TerrainConfig { slope: (0.3, 400.0, 800.0), ..TerrainConfig::default() },
            margin: 60.0,
            terrain_step: 2.0,
        },
        lidar: LidarConfig::hdl64(),
        motion: Motion::Ground { source: source.into(), stride, sensor_height: 1.73 },
    }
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

/// How often a trajectory comes back to where it was.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RevisitStats {
    /// Frames.
    pub frames: usize,
    /// Frames with a true revisit: some frame at least `min_gap` earlier within `radius` metres.
    pub revisit_frames: usize,
    /// Of those, frames whose yaw differs by more than 90 degrees from the nearest earlier one.
    pub opposite_heading: usize,
    /// Frame gap used.
    pub min_gap: usize,
    /// Radius used (metres).
    pub radius: f64,
}

/// Count revisits (3-D distance between LiDAR positions).
pub fn revisit_stats(poses: &[Isometry3<f64>], min_gap: usize, radius: f64) -> RevisitStats {
    let mut st = RevisitStats { frames: poses.len(), min_gap, radius, ..Default::default() };
    for i in min_gap..poses.len() {
        let p = poses[i].translation.vector;
        let best = (0..=i - min_gap)
            .map(|j| (j, (poses[j].translation.vector - p).norm()))
            .filter(|(_, d)| *d < radius)
            .min_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((j, _)) = best {
            st.revisit_frames += 1;
            let yaw = |k: usize| poses[k].rotation.euler_angles().2;
            if angle_diff(yaw(i), yaw(j)).to_degrees() > 90.0 {
                st.opposite_heading += 1;
            }
        }
    }
    st
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Sequence 4, the test sequence, has at least 300 query frames with a true revisit
    /// (>= 50 frames earlier, < 4 m), at least 30 % of them from a heading > 90 degrees away,
    /// and attitudes up to 30 degrees.
    #[test]
    fn test_sequence_has_enough_revisits_from_other_headings() {
        let spec = luf(4).unwrap();
        let world = build_world(&spec).unwrap();
        let poses: Vec<Isometry3<f64>> = agent_poses(&spec, &world, 0, None).iter().map(|p| p.pose).collect();
        let st = revisit_stats(&poses, 50, 4.0);
        assert!(st.revisit_frames >= 300, "{st:?}");
        assert!(st.opposite_heading * 10 >= st.revisit_frames * 3, "{st:?}");
        let tilt = poses.iter().map(|p| {
            let (r, pi, _) = p.rotation.euler_angles();
            r.abs().max(pi.abs()).to_degrees()
        });
        assert!(tilt.fold(0.0, f64::max) >= 30.0);
    }

    /// Every LUF-like sequence exists and lives in its own world; other numbers do not.
    #[test]
    fn four_distinct_luf_sequences() {
        let seeds: std::collections::BTreeSet<u64> = (1..=4).map(|s| luf(s).unwrap().world.seed).collect();
        assert_eq!(seeds.len(), 4);
        assert!(luf(0).is_none() && luf(5).is_none());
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
