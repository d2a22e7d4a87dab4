//! A world that changes between visits: its state is a function of time.
//!
//! Time is cut into epochs (a minute by default). Within an epoch the changeable objects hold
//! still: each parked car is there or not, and parked a little forward or back along the
//! kerb; each tree's canopy is a little larger or smaller (foliage, season); some walls and
//! poles (road works, bins, fences) come and go. Moving cars drive along the road
//! centrelines and pedestrians walk along the pavements continuously. Every draw is a hash
//! of the world seed, the object and the epoch, so the state at a time is reproducible.

use serde::{Deserialize, Serialize};

use super::layout::point_segment_distance;
use super::objects::{Object, ObjectKind};

/// How the world changes (everything off by default).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Dynamics {
    /// Seconds the changeable objects hold still (0: the world never changes).
    pub epoch_s: f64,
    /// Chance a parked car is there in an epoch.
    pub parked_presence: f32,
    /// A parked car moves along its kerb by up to this (metres) from epoch to epoch.
    pub parked_shift_m: f32,
    /// A tree's canopy scales by up to this fraction from epoch to epoch.
    pub vegetation_scale: f32,
    /// Share of walls and poles that come and go.
    pub changing_fraction: f32,
    /// Chance such a wall or pole is there in an epoch.
    pub change_presence: f32,
    /// Moving cars per kilometre of road.
    pub movers_per_km: f32,
    /// Pedestrians per kilometre of road.
    pub pedestrians_per_km: f32,
}

impl Default for Dynamics {
    fn default() -> Self {
        Self {
            epoch_s: 0.0,
            parked_presence: 1.0,
            parked_shift_m: 0.0,
            vegetation_scale: 0.0,
            changing_fraction: 0.0,
            change_presence: 1.0,
            movers_per_km: 0.0,
            pedestrians_per_km: 0.0,
        }
    }
}

impl Dynamics {
    /// A town in use: 40 % of parked cars gone or arrived from minute to minute and the rest
    /// re-parked within 1.5 m, canopies within 20 %, a fifth of walls and poles there half
    /// of the time, 8 moving cars and 20 pedestrians per kilometre of road.
    pub fn realistic() -> Self {
        Self {
            epoch_s: 60.0,
            parked_presence: 0.6,
            parked_shift_m: 1.5,
            vegetation_scale: 0.2,
            changing_fraction: 0.2,
            change_presence: 0.5,
            movers_per_km: 8.0,
            pedestrians_per_km: 20.0,
        }
    }

    /// Whether anything ever changes.
    pub fn enabled(&self) -> bool {
        self.epoch_s > 0.0
    }

    /// The epoch of time `t` (seconds).
    pub fn epoch(&self, t: f64) -> i64 {
        if self.enabled() { (t / self.epoch_s).floor() as i64 } else { 0 }
    }

    /// Whether the object `index` of kind `kind` is a changeable one (cars and trees always;
    /// walls and poles for a share of them).
    pub fn changes(&self, seed: u64, index: usize, kind: ObjectKind) -> bool {
        self.enabled()
            && match kind {
                ObjectKind::Car | ObjectKind::Tree | ObjectKind::Bush => true,
                ObjectKind::Wall | ObjectKind::Pole => unit(seed, index as u64, u64::MAX) < self.changing_fraction,
                ObjectKind::Building | ObjectKind::Pedestrian | ObjectKind::Hedge => false,
            }
    }

    /// The changeable object `o` (the `index`-th of the world) in `epoch`, or None when it
    /// is not there.
    pub fn in_epoch(&self, seed: u64, index: usize, o: &Object, epoch: i64) -> Option<Object> {
        let u = |salt: u64| unit(seed, index as u64, (epoch as u64).wrapping_mul(4).wrapping_add(salt));
        let mut o = o.clone();
        match o.kind {
            ObjectKind::Car => {
                if u(0) >= self.parked_presence {
                    return None;
                }
                let d = (2.0 * u(1) - 1.0) * self.parked_shift_m;
                let (s, c) = o.yaw.sin_cos();
                o.center = [o.center[0] + c * d, o.center[1] + s * d];
            }
            ObjectKind::Tree | ObjectKind::Bush => {
                let k = 1.0 + (2.0 * u(1) - 1.0) * self.vegetation_scale;
                o.half = o.half.map(|h| h * k);
                o.height *= k;
            }
            _ if u(0) >= self.change_presence => return None,
            _ => {}
        }
        Some(o)
    }
}

/// A uniform number in [0, 1) from three integers (SplitMix64 of their mix).
pub fn unit(seed: u64, a: u64, b: u64) -> f32 {
    let mut z = seed ^ a.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ b.wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 40) as f32 / (1u64 << 24) as f32
}

/// A car or a pedestrian going along a road.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Mover {
    /// Which road polyline.
    pub road: usize,
    /// Arc length along it at time 0 (metres).
    pub start: f32,
    /// Speed along it (metres per second; negative: the other way).
    pub speed: f32,
    /// Offset to the left of the centreline (metres).
    pub lateral: f32,
    /// A moving car or a pedestrian.
    pub kind: ObjectKind,
}

impl Mover {
    /// The mover as an object at time `t` on `roads` (wrapping round at the road's ends).
    pub fn at(&self, roads: &[Vec<[f32; 2]>], t: f64) -> Option<Object> {
        let road = roads.get(self.road)?;
        let length: f32 = road.windows(2).map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])).sum();
        if length <= 0.0 {
            return None;
        }
        let mut s = (self.start as f64 + self.speed as f64 * t).rem_euclid(length as f64) as f32;
        for w in road.windows(2) {
            let (a, b) = (w[0], w[1]);
            let len = (b[0] - a[0]).hypot(b[1] - a[1]);
            if s > len {
                s -= len;
                continue;
            }
            let d = [(b[0] - a[0]) / len.max(1e-6), (b[1] - a[1]) / len.max(1e-6)];
            let centre = [a[0] + d[0] * s - d[1] * self.lateral, a[1] + d[1] * s + d[0] * self.lateral];
            let yaw = d[1].atan2(d[0]);
            return Some(match self.kind {
                ObjectKind::Pedestrian => Object {
                    kind: ObjectKind::Pedestrian,
                    center: centre,
                    half: [0.3, 0.3],
                    yaw,
                    height: 1.75,
                    base: 0.0,
                    annex: None,
                },
                _ => Object {
                    kind: ObjectKind::Car,
                    center: centre,
                    half: [2.2, 0.9],
                    yaw,
                    height: 1.0,
                    base: 0.0,
                    annex: Some(([-0.2, 0.0], [1.2, 0.8], 1.5)),
                },
            });
        }
        None
    }
}

/// Movers for `roads`: cars near the centreline in both directions, pedestrians on the
/// pavements, at the densities of `d`, placed by the world seed.
pub fn movers(roads: &[Vec<[f32; 2]>], d: &Dynamics, road_half_width: f32, seed: u64) -> Vec<Mover> {
    let mut out = Vec::new();
    for (r, road) in roads.iter().enumerate() {
        let length: f32 = road.windows(2).map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])).sum();
        let count = |per_km: f32, salt: u64| {
            let n = length / 1000.0 * per_km;
            n.floor() as usize + usize::from(unit(seed, r as u64, salt) < n.fract())
        };
        for k in 0..count(d.movers_per_km, 1) {
            let u = |salt: u64| unit(seed, (r * 1000 + k) as u64, salt);
            let dir = if u(2) < 0.5 { 1.0 } else { -1.0 };
            out.push(Mover {
                road: r,
                start: u(3) * length,
                speed: dir * (6.0 + 6.0 * u(4)),
                lateral: dir * 1.6,
                kind: ObjectKind::Car,
            });
        }
        for k in 0..count(d.pedestrians_per_km, 5) {
            let u = |salt: u64| unit(seed, (r * 1000 + 500 + k) as u64, salt);
            let side = if u(6) < 0.5 { 1.0 } else { -1.0 };
            let speed = if u(7) < 0.5 { 1.4 } else { -1.4 } * (0.7 + 0.6 * u(8));
            out.push(Mover {
                road: r,
                start: u(9) * length,
                speed,
                lateral: side * (road_half_width + 1.2),
                kind: ObjectKind::Pedestrian,
            });
        }
    }
    out
}

/// Whether `p` is within `r` of a road's centreline (for tests).
pub fn near_road(roads: &[Vec<[f32; 2]>], p: [f32; 2], r: f32) -> bool {
    roads.iter().any(|road| road.windows(2).any(|w| point_segment_distance(p, w[0], w[1]) <= r))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn car() -> Object {
        Object {
            kind: ObjectKind::Car,
            center: [10.0, 0.0],
            half: [2.25, 0.9],
            yaw: 0.0,
            height: 1.0,
            base: 0.0,
            annex: None,
        }
    }

    /// With the realistic settings a parked car is there in about 60 % of the epochs, at a
    /// place that differs between epochs; the same epoch always gives the same state.
    #[test]
    fn parked_cars_come_go_and_move_between_epochs() {
        let d = Dynamics::realistic();
        let states: Vec<Option<Object>> = (0..400).map(|e| d.in_epoch(7, 3, &car(), e)).collect();
        let present = states.iter().flatten().count();
        assert!((200..280).contains(&present), "{present} of 400");
        let xs: Vec<f32> = states.iter().flatten().map(|o| o.center[0]).collect();
        assert!(xs.iter().any(|x| (x - 10.0).abs() > 1.0) && xs.iter().all(|x| (x - 10.0).abs() <= 1.5));
        assert_eq!(d.in_epoch(7, 3, &car(), 5), states[5]);
        assert_eq!(Dynamics::default().epoch(1e6), 0, "a static world has one epoch");
    }

    /// Movers keep to their roads and move with time.
    #[test]
    fn movers_travel_along_their_roads() {
        let roads = vec![vec![[0.0, 0.0], [500.0, 0.0]], vec![[0.0, 0.0], [0.0, 500.0]]];
        let m = movers(&roads, &Dynamics::realistic(), 5.0, 11);
        assert!(m.iter().filter(|m| m.kind == ObjectKind::Car).count() >= 6);
        assert!(m.iter().filter(|m| m.kind == ObjectKind::Pedestrian).count() >= 16);
        for mv in &m {
            let (a, b) = (mv.at(&roads, 0.0).unwrap(), mv.at(&roads, 3.0).unwrap());
            assert!(near_road(&roads, a.center, 6.5) && near_road(&roads, b.center, 6.5));
            let moved = (a.center[0] - b.center[0]).hypot(a.center[1] - b.center[1]);
            assert!(moved > 2.0, "{mv:?} moved {moved}");
        }
    }
}
