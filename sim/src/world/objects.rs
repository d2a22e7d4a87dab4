//! The things that stand on the terrain, as simple solids with a footprint on the ground.

use serde::{Deserialize, Serialize};

/// What an object is (sets its shape and reflectivity).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum ObjectKind {
    /// A building: a box, possibly with a second box forming an L or a tower.
    Building,
    /// A tree: trunk and an ellipsoidal canopy.
    Tree,
    /// A lamp or signal pole.
    Pole,
    /// A garden or boundary wall.
    Wall,
    /// A car (parked or moving): body and cabin.
    Car,
    /// A person walking.
    Pedestrian,
    /// A bush or low shrub (an ellipsoid on the ground).
    Bush,
    /// A hedge (a long low box of foliage).
    Hedge,
}

impl ObjectKind {
    /// Diffuse reflectivity in [0, 1], used for simulated intensity.
    pub fn reflectivity(self) -> f32 {
        match self {
            ObjectKind::Building => 0.45,
            ObjectKind::Tree => 0.25,
            ObjectKind::Pole => 0.7,
            ObjectKind::Wall => 0.35,
            ObjectKind::Car => 0.6,
            ObjectKind::Pedestrian => 0.4,
            ObjectKind::Bush | ObjectKind::Hedge => 0.3,
        }
    }
}

/// An object: a footprint rectangle (centre, half sizes, yaw) and a height above its base.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Object {
    /// Kind of object.
    pub kind: ObjectKind,
    /// Footprint centre (metres, world x, y).
    pub center: [f32; 2],
    /// Footprint half sizes along the object's own axes (metres).
    pub half: [f32; 2],
    /// Footprint orientation (radians).
    pub yaw: f32,
    /// Height of the top above the base (metres).
    pub height: f32,
    /// Height of the base (metres, world z; below the terrain so nothing floats).
    pub base: f32,
    /// For buildings: an optional second box (offset along own axes, half sizes, height).
    pub annex: Option<([f32; 2], [f32; 2], f32)>,
}

impl Object {
    /// An object on the ground (base 0) without an annex.
    pub fn plain(kind: ObjectKind, center: [f32; 2], half: [f32; 2], yaw: f32, height: f32) -> Self {
        Self { kind, center, half, yaw, height, base: 0.0, annex: None }
    }

    /// Whether the world point `(x, y)` lies inside the footprint grown by `margin`.
    pub fn footprint_contains(&self, x: f32, y: f32, margin: f32) -> bool {
        let (s, c) = self.yaw.sin_cos();
        let (dx, dy) = (x - self.center[0], y - self.center[1]);
        let (u, v) = (c * dx + s * dy, -s * dx + c * dy);
        let inside = |o: [f32; 2], h: [f32; 2]| (u - o[0]).abs() <= h[0] + margin && (v - o[1]).abs() <= h[1] + margin;
        inside([0.0, 0.0], self.half) || self.annex.is_some_and(|(o, h, _)| inside(o, h))
    }

    /// Radius of a circle around the centre that holds the whole footprint.
    pub fn bounding_radius(&self) -> f32 {
        let main = self.half[0].hypot(self.half[1]);
        match self.annex {
            Some((o, h, _)) => main.max(o[0].hypot(o[1]) + h[0].hypot(h[1])),
            None => main,
        }
    }

    /// Highest point (world z).
    pub fn top(&self) -> f32 {
        self.base + self.height.max(self.annex.map_or(0.0, |a| a.2))
    }
}
