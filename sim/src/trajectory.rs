//! Sensor trajectories: quadrotor flights over the road grid in full 6-DOF, with revisits in
//! both directions, and ground-vehicle paths that follow recorded poses.

use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::world::Terrain;

/// How a quadrotor flies.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FlightConfig {
    /// Altitude above the terrain: lowest and highest (metres).
    pub altitude: (f32, f32),
    /// Largest roll and pitch (degrees); attitude swings smoothly up to this.
    pub max_tilt_deg: f32,
    /// Largest yaw offset from the direction of travel (degrees): the quadrotor looks
    /// sideways and backwards as well as forwards.
    pub yaw_swing_deg: f32,
    /// Largest sideways offset from the road centreline (metres).
    pub lateral_swing: f32,
    /// Wavelengths of the sideways offset along the path (metres, shortest and longest): a
    /// long wavelength holds a lane for a street, so a later pass flies another lane.
    #[serde(default = "lateral_wavelengths")]
    pub lateral_wavelength: (f32, f32),
    /// Wavelengths of the altitude along the path (metres).
    #[serde(default = "altitude_wavelengths")]
    pub altitude_wavelength: (f32, f32),
    /// Ground speed (m/s); sets the timestamps.
    pub speed: f32,
    /// Distance flown between scans (metres).
    pub frame_spacing: f32,
}

fn lateral_wavelengths() -> (f32, f32) {
    (40.0, 90.0)
}

fn altitude_wavelengths() -> (f32, f32) {
    (60.0, 140.0)
}

impl Default for FlightConfig {
    /// The first round's flight: low (2.5-6.5 m) and near the centreline (0.8 m).
    fn default() -> Self {
        Self {
            altitude: (2.5, 6.5),
            max_tilt_deg: 32.0,
            yaw_swing_deg: 120.0,
            lateral_swing: 0.8,
            lateral_wavelength: lateral_wavelengths(),
            altitude_wavelength: altitude_wavelengths(),
            speed: 5.0,
            frame_spacing: 1.0,
        }
    }
}

impl FlightConfig {
    /// Revisits as real flights have them: from 3 to 40 m above the ground, the altitude
    /// changing over a few hundred metres (a later pass flies higher or lower), and anywhere
    /// across the street (+-6 m from the centreline, a lane held for a street or two).
    pub fn realistic() -> Self {
        Self {
            altitude: (3.0, 40.0),
            lateral_swing: 6.0,
            lateral_wavelength: (150.0, 300.0),
            altitude_wavelength: (150.0, 400.0),
            ..Self::default()
        }
    }
}

/// A timed LiDAR pose in the world frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimedPose {
    /// Seconds since the start.
    pub time: f64,
    /// LiDAR to world.
    pub pose: Isometry3<f64>,
}

/// A route over the intersections of a grid of `blocks` blocks of `block_size` metres:
/// `edges` road segments, alternating exploration (random walks that prefer new streets,
/// never turning back on the spot) with retracing the last streets in reverse, so that the
/// flight revisits places from the opposite heading and crosses its own path.
pub fn grid_route(blocks: [usize; 2], block_size: f32, edges: usize, rng: &mut impl Rng) -> Vec<[f32; 2]> {
    let mut node = [rng.random_range(0..=blocks[0]) as i64, rng.random_range(0..=blocks[1]) as i64];
    let mut nodes = vec![node];
    let mut visited = std::collections::BTreeSet::new();
    while nodes.len() <= edges {
        let explore = rng.random_range(4..8usize);
        for _ in 0..explore {
            let prev = nodes.len().checked_sub(2).map(|i| nodes[i]);
            let next: Vec<[i64; 2]> = [[1, 0], [-1, 0], [0, 1], [0, -1]]
                .iter()
                .map(|d| [node[0] + d[0], node[1] + d[1]])
                .filter(|n| n[0] >= 0 && n[1] >= 0 && n[0] <= blocks[0] as i64 && n[1] <= blocks[1] as i64)
                .filter(|n| Some(*n) != prev)
                .collect();
            let fresh: Vec<[i64; 2]> =
                next.iter().copied().filter(|n| !visited.contains(&edge_key(node, *n))).collect();
            let pool = if !fresh.is_empty() && rng.random::<f32>() < 0.8 { &fresh } else { &next };
            let n = pool[rng.random_range(0..pool.len())];
            visited.insert(edge_key(node, n));
            nodes.push(n);
            node = n;
        }
        let back = rng.random_range(3..6usize).min(nodes.len() - 1);
        let tail: Vec<[i64; 2]> = nodes[nodes.len() - 1 - back..nodes.len() - 1].iter().rev().copied().collect();
        nodes.extend(tail);
        node = *nodes.last().expect("route is not empty");
    }
    nodes.truncate(edges + 1);
    nodes.iter().map(|n| [n[0] as f32 * block_size, n[1] as f32 * block_size]).collect()
}

fn edge_key(a: [i64; 2], b: [i64; 2]) -> ([i64; 2], [i64; 2]) {
    if a < b { (a, b) } else { (b, a) }
}

/// Round the corners of a polyline within `CORNER` metres of each vertex (three rounds of
/// Chaikin's corner cutting on segments split near their ends), keeping the ends.
pub fn smooth(path: &[[f32; 2]]) -> Vec<[f32; 2]> {
    const CORNER: f32 = 5.0;
    let mut raw = path.to_vec();
    raw.dedup();
    let mut p = Vec::with_capacity(raw.len() * 3);
    for w in raw.windows(2) {
        let (a, b) = (w[0], w[1]);
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        let f = (CORNER / len).min(0.5);
        p.push(a);
        p.push([a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f]);
        p.push([b[0] - (b[0] - a[0]) * f, b[1] - (b[1] - a[1]) * f]);
    }
    p.extend(raw.last());
    p.dedup();
    for _ in 0..3 {
        if p.len() < 3 {
            break;
        }
        let mut q = vec![p[0]];
        for w in p.windows(2) {
            let (a, b) = (w[0], w[1]);
            q.push([0.75 * a[0] + 0.25 * b[0], 0.75 * a[1] + 0.25 * b[1]]);
            q.push([0.25 * a[0] + 0.75 * b[0], 0.25 * a[1] + 0.75 * b[1]]);
        }
        q.push(*p.last().expect("at least three points"));
        p = q;
    }
    p
}

/// Sample a polyline every `spacing` metres: positions and unit tangents.
pub fn resample(path: &[[f32; 2]], spacing: f32) -> Vec<([f32; 2], [f32; 2])> {
    let mut out = Vec::new();
    let mut carry = 0.0f32;
    for w in path.windows(2) {
        let (a, b) = (w[0], w[1]);
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        if len <= 1e-6 {
            continue;
        }
        let t = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
        let mut s = carry;
        while s < len {
            out.push(([a[0] + t[0] * s, a[1] + t[1] * s], t));
            s += spacing;
        }
        carry = s - len;
    }
    out
}

/// A smooth random signal in [-1, 1] along the path: two sines with random phases.
#[derive(Clone, Copy, Debug)]
struct Swing {
    w: [f32; 2],
    phase: [f32; 2],
    mix: f32,
}

impl Swing {
    fn new(rng: &mut impl Rng, wavelengths: (f32, f32)) -> Self {
        let tau = std::f32::consts::TAU;
        Self {
            w: [
                tau / rng.random_range(wavelengths.0..wavelengths.1),
                tau / rng.random_range(wavelengths.0 * 0.3..wavelengths.1 * 0.4),
            ],
            phase: [rng.random_range(0.0..tau), rng.random_range(0.0..tau)],
            mix: rng.random_range(0.55..0.7),
        }
    }

    fn at(&self, s: f32) -> f32 {
        self.mix * (self.w[0] * s + self.phase[0]).sin() + (1.0 - self.mix) * (self.w[1] * s + self.phase[1]).sin()
    }
}

/// Quadrotor poses along a route: altitude, sideways offset, yaw offset, roll and pitch
/// all swing smoothly and independently, within the flight configuration's limits.
pub fn fly(route: &[[f32; 2]], terrain: &Terrain, cfg: &FlightConfig, rng: &mut impl Rng) -> Vec<TimedPose> {
    let (alt, lat, yaw, roll, pitch) = (
        Swing::new(rng, cfg.altitude_wavelength),
        Swing::new(rng, cfg.lateral_wavelength),
        Swing::new(rng, (120.0, 260.0)),
        Swing::new(rng, (18.0, 40.0)),
        Swing::new(rng, (18.0, 40.0)),
    );
    let tilt = cfg.max_tilt_deg.to_radians();
    let (a_mid, a_amp) = ((cfg.altitude.0 + cfg.altitude.1) / 2.0, (cfg.altitude.1 - cfg.altitude.0) / 2.0);
    resample(&smooth(route), cfg.frame_spacing)
        .into_iter()
        .enumerate()
        .map(|(k, (p, t))| {
            let s = k as f32 * cfg.frame_spacing;
            let off = cfg.lateral_swing * lat.at(s);
            let (x, y) = (p[0] - t[1] * off, p[1] + t[0] * off);
            let z = terrain.height(x, y) + a_mid + a_amp * alt.at(s);
            let heading = t[1].atan2(t[0]) + cfg.yaw_swing_deg.to_radians() * yaw.at(s);
            let r =
                Rotation3::from_euler_angles((tilt * roll.at(s)) as f64, (tilt * pitch.at(s)) as f64, heading as f64);
            TimedPose {
                time: (s / cfg.speed) as f64,
                pose: Isometry3::from_parts(
                    Translation3::new(x as f64, y as f64, z as f64),
                    UnitQuaternion::from_rotation_matrix(&r),
                ),
            }
        })
        .collect()
}

/// The pose `dt` seconds after `poses[k]`, interpolated between its neighbours (position
/// linearly, rotation by slerp); beyond the first or last pose the motion of the nearest
/// pair is extrapolated. A single pose stands still.
pub fn pose_between(poses: &[TimedPose], k: usize, dt: f64) -> Isometry3<f64> {
    let here = poses[k];
    if dt == 0.0 || poses.len() < 2 {
        return here.pose;
    }
    let (a, b) = if dt > 0.0 { (k.min(poses.len() - 2), k.min(poses.len() - 2) + 1) } else { (k.max(1) - 1, k.max(1)) };
    let (pa, pb) = (poses[a], poses[b]);
    let span = pb.time - pa.time;
    if span <= 0.0 {
        return here.pose;
    }
    let f = (here.time + dt - pa.time) / span;
    let position = pa.pose.translation.vector + (pb.pose.translation.vector - pa.pose.translation.vector) * f;
    let rotation = pa.pose.rotation.try_slerp(&pb.pose.rotation, f.clamp(-1.0, 2.0), 1e-9).unwrap_or(pa.pose.rotation);
    Isometry3::from_parts(Translation3::from(position), rotation)
}

/// Ground-vehicle poses that follow recorded LiDAR poses (every `stride`-th one): x, y and
/// the full attitude are kept, and the height is put `sensor_height` above the terrain.
pub fn follow(
    poses: &[Isometry3<f64>],
    times: Option<&[f64]>,
    stride: usize,
    terrain: &Terrain,
    sensor_height: f32,
) -> Vec<TimedPose> {
    (0..poses.len())
        .step_by(stride.max(1))
        .map(|i| {
            let mut pose = poses[i];
            let t = pose.translation.vector;
            pose.translation.vector.z = (terrain.height(t.x as f32, t.y as f32) + sensor_height) as f64;
            TimedPose { time: times.map_or(i as f64 * 0.1, |ts| ts[i]), pose }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn route_moves_along_streets_and_retraces() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let r = grid_route([5, 5], 50.0, 30, &mut rng);
        assert_eq!(r.len(), 31);
        for w in r.windows(2) {
            let d = (w[1][0] - w[0][0]).abs() + (w[1][1] - w[0][1]).abs();
            assert_eq!(d, 50.0, "consecutive nodes are one block apart");
        }
        let reversed = r.windows(3).filter(|w| w[0] == w[2]).count();
        assert!(reversed > 0, "the route turns back along its streets");
    }

    #[test]
    fn resample_spacing_is_uniform_across_corners() {
        let pts = resample(&[[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]], 1.0);
        assert_eq!(pts.len(), 20);
        for w in pts.windows(2) {
            let d = (w[1].0[0] - w[0].0[0]).hypot(w[1].0[1] - w[0].0[1]);
            assert!(d <= 1.0 + 1e-5 && d > 0.7, "{d}");
        }
    }

    #[test]
    fn flight_stays_within_limits() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let terrain = Terrain { waves: vec![] };
        let cfg = FlightConfig::default();
        let route = grid_route([4, 4], 50.0, 20, &mut rng);
        let poses = fly(&route, &terrain, &cfg, &mut rng);
        assert!(poses.len() > 900);
        let mut max_tilt = 0.0f64;
        for p in &poses {
            let (r, pi, _) = p.pose.rotation.euler_angles();
            max_tilt = max_tilt.max(r.abs()).max(pi.abs());
            let z = p.pose.translation.vector.z as f32;
            assert!(z >= cfg.altitude.0 - 1e-3 && z <= cfg.altitude.1 + 1e-3, "{z}");
        }
        assert!(max_tilt.to_degrees() > 25.0 && max_tilt.to_degrees() <= 32.01, "{}", max_tilt.to_degrees());
    }
}
