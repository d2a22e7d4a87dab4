//! A seeded procedural town: uneven terrain, roads, buildings, trees, poles, walls and
//! parked cars, baked into triangle meshes for ray casting (parry3d's BVH). With
//! [`Dynamics`] the world changes with time ([`World::scene_at`]): the permanent part is one
//! mesh, the changeable objects of each epoch another (built once per epoch), the movers of
//! the moment a third.

pub mod dynamics;
pub mod layout;
pub mod mesh;
pub mod objects;
pub mod terrain;

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use parry3d::query::{Ray, RayCast};
use parry3d::shape::TriMesh;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

pub use dynamics::{Dynamics, Mover};
pub use layout::TownConfig;
pub use mesh::Surface;
pub use objects::{Object, ObjectKind};
pub use terrain::{Terrain, TerrainConfig};

/// Where the roads run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum RoadPlan {
    /// A Manhattan grid of `blocks[0] x blocks[1]` square blocks of `block_size` metres,
    /// with its corner at the origin.
    Grid {
        /// Blocks along x and y.
        blocks: [usize; 2],
        /// Side of a block, centreline to centreline (metres).
        block_size: f32,
    },
    /// One road along a given path (for example a KITTI trajectory), in world x, y.
    Path(Vec<[f32; 2]>),
}

/// Everything that determines a world.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorldConfig {
    /// Seed of every random choice.
    pub seed: u64,
    /// Road network.
    pub roads: RoadPlan,
    /// Object densities and sizes.
    pub town: TownConfig,
    /// Terrain roughness.
    pub terrain: TerrainConfig,
    /// Open land around the roads (metres).
    pub margin: f32,
    /// Terrain mesh cell (metres).
    pub terrain_step: f32,
    /// How the world changes with time (static by default).
    #[serde(default)]
    pub dynamics: Dynamics,
}

/// Why a world could not be built.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// The road plan has no road.
    #[error("the road plan has no road segment")]
    NoRoads,
    /// parry3d rejected the mesh.
    #[error("cannot build the world mesh: {0}")]
    Mesh(String),
}

/// Triangles with a surface class each, as parry3d's mesh.
pub struct SubMesh {
    /// The triangles.
    pub mesh: TriMesh,
    /// Surface class of each triangle.
    pub surfaces: Vec<Surface>,
}

impl SubMesh {
    fn build(mb: mesh::MeshBuilder) -> Result<Option<Self>, WorldError> {
        if mb.triangles.is_empty() {
            return Ok(None);
        }
        let vertices = mb.vertices.iter().map(|v| parry3d::math::Vector::new(v[0], v[1], v[2])).collect();
        let mesh = TriMesh::new(vertices, mb.triangles).map_err(|e| WorldError::Mesh(format!("{e:?}")))?;
        Ok(Some(Self { mesh, surfaces: mb.surfaces }))
    }

    fn of_objects<'a>(objects: impl IntoIterator<Item = &'a Object>) -> Option<Self> {
        let mut mb = mesh::MeshBuilder::default();
        objects.into_iter().for_each(|o| mb.object(o));
        // A mesh of boxes and prisms from finite numbers is always valid.
        Self::build(mb).ok().flatten()
    }

    fn cast(&self, ray: &Ray, max: f32) -> Option<Hit> {
        let h = self.mesh.cast_local_ray_and_get_normal(ray, max, false)?;
        let tri = (h.subshape as usize).min(self.surfaces.len().saturating_sub(1));
        Some(Hit {
            toi: h.time_of_impact,
            normal: [h.normal.x, h.normal.y, h.normal.z],
            reflectivity: self.surfaces[tri].reflectivity(),
        })
    }
}

/// The first surface a ray meets.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    /// Distance along the (unit) ray.
    pub toi: f32,
    /// Surface normal.
    pub normal: [f32; 3],
    /// Diffuse reflectivity of the surface.
    pub reflectivity: f32,
}

/// A built world.
pub struct World {
    /// What it was built from.
    pub config: WorldConfig,
    /// `[xmin, ymin, xmax, ymax]` of the terrain (metres).
    pub bounds: [f32; 4],
    /// Terrain height field.
    pub terrain: Terrain,
    /// Road centrelines.
    pub roads: Vec<Vec<[f32; 2]>>,
    /// Objects standing on the terrain (as generated; the changeable ones in their base state).
    pub objects: Vec<Object>,
    /// The permanent surfaces: terrain and every object that never changes.
    pub mesh: TriMesh,
    /// Surface class of each triangle of `mesh`.
    pub surfaces: Vec<Surface>,
    /// Indices into `objects` of the changeable ones.
    pub changing: Vec<usize>,
    /// The cars and pedestrians going along the roads.
    pub movers: Vec<Mover>,
    epochs: Mutex<HashMap<i64, Arc<Option<SubMesh>>>>,
}

/// The world at one moment: its permanent mesh, its changeable objects of that epoch and its
/// movers where they are then.
pub struct Scene<'a> {
    world: &'a World,
    epoch: Arc<Option<SubMesh>>,
    movers: Option<SubMesh>,
}

impl Scene<'_> {
    /// The nearest surface along `ray` within `max`.
    pub fn cast(&self, ray: &Ray, max: f32) -> Option<Hit> {
        let w = self.world;
        let fixed = w.mesh.cast_local_ray_and_get_normal(ray, max, false).map(|h| {
            let tri = (h.subshape as usize).min(w.surfaces.len() - 1);
            Hit {
                toi: h.time_of_impact,
                normal: [h.normal.x, h.normal.y, h.normal.z],
                reflectivity: w.surfaces[tri].reflectivity(),
            }
        });
        [
            fixed,
            self.epoch.as_ref().as_ref().and_then(|m| m.cast(ray, max)),
            self.movers.as_ref().and_then(|m| m.cast(ray, max)),
        ]
        .into_iter()
        .flatten()
        .min_by(|a, b| a.toi.total_cmp(&b.toi))
    }
}

impl World {
    /// Build the world a configuration describes (deterministic in the configuration).
    pub fn generate(config: WorldConfig) -> Result<Self, WorldError> {
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let roads = road_polylines(&config.roads);
        let pts = roads.iter().flatten();
        let (mut b, mut any) = ([f32::INFINITY, f32::INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY], false);
        for p in pts {
            any = true;
            b = [b[0].min(p[0]), b[1].min(p[1]), b[2].max(p[0]), b[3].max(p[1])];
        }
        if !any || roads.iter().all(|r| r.len() < 2) {
            return Err(WorldError::NoRoads);
        }
        let m = config.margin;
        let bounds = [b[0] - m, b[1] - m, b[2] + m, b[3] + m];
        let terrain = Terrain::generate(&config.terrain, &mut rng);
        let field = layout::RoadField::new(&roads, bounds);
        let mut placer = layout::Placer::new(&field, &terrain, config.town, bounds);
        placer.line_roads(&roads, matches!(config.roads, RoadPlan::Path(_)), &mut rng);
        placer.infill(&mut rng);
        if let RoadPlan::Grid { blocks, block_size } = config.roads
            && config.town.open_block_fraction > 0.0
        {
            placer.open_blocks(blocks, block_size, &mut rng);
        }
        let objects = placer.objects;
        let d = config.dynamics;
        let changing: Vec<usize> = (0..objects.len()).filter(|&i| d.changes(config.seed, i, objects[i].kind)).collect();
        let mut mb = mesh::MeshBuilder::default();
        mb.terrain(&terrain, &field, config.town.road_half_width, config.town.curb_height, bounds, config.terrain_step);
        for (i, o) in objects.iter().enumerate() {
            if changing.binary_search(&i).is_err() {
                mb.object(o);
            }
        }
        let fixed = SubMesh::build(mb)?.ok_or(WorldError::NoRoads)?;
        let movers = if d.enabled() {
            dynamics::movers(&roads, &d, config.town.road_half_width, config.seed)
        } else {
            Vec::new()
        };
        Ok(Self {
            config,
            bounds,
            terrain,
            roads,
            objects,
            mesh: fixed.mesh,
            surfaces: fixed.surfaces,
            changing,
            movers,
            epochs: Mutex::new(HashMap::new()),
        })
    }

    /// Number of objects of a kind.
    pub fn count(&self, kind: ObjectKind) -> usize {
        self.objects.iter().filter(|o| o.kind == kind).count()
    }

    /// The changeable objects as they are in the epoch of time `t`, and the movers where
    /// they are at `t` (seconds).
    pub fn state_at(&self, t: f64) -> (Vec<Object>, Vec<Object>) {
        let d = &self.config.dynamics;
        let e = d.epoch(t);
        let changing =
            self.changing.iter().filter_map(|&i| d.in_epoch(self.config.seed, i, &self.objects[i], e)).collect();
        let movers: Vec<Object> = self
            .movers
            .iter()
            .filter_map(|m| m.at(&self.roads, t))
            .map(|mut o| {
                o.base = self.terrain.height(o.center[0], o.center[1]) - 0.3;
                o
            })
            .collect();
        (changing, movers)
    }

    /// The world at time `t` (seconds) for ray casting. The changeable objects' mesh of an
    /// epoch is built once and kept.
    pub fn scene_at(&self, t: f64) -> Scene<'_> {
        let d = &self.config.dynamics;
        let e = d.epoch(t);
        let epoch = {
            let mut cache = self.epochs.lock().unwrap_or_else(|p| p.into_inner());
            cache
                .entry(e)
                .or_insert_with(|| {
                    let objs: Vec<Object> = self
                        .changing
                        .iter()
                        .filter_map(|&i| d.in_epoch(self.config.seed, i, &self.objects[i], e))
                        .collect();
                    Arc::new(SubMesh::of_objects(&objs))
                })
                .clone()
        };
        let movers = if self.movers.is_empty() {
            None
        } else {
            let (_, objs) = self.state_at(t);
            SubMesh::of_objects(&objs)
        };
        Scene { world: self, epoch, movers }
    }
}

/// Centrelines of a road plan.
pub fn road_polylines(plan: &RoadPlan) -> Vec<Vec<[f32; 2]>> {
    match plan {
        RoadPlan::Grid { blocks, block_size } => {
            let (nx, ny, s) = (blocks[0], blocks[1], *block_size);
            let mut roads = Vec::new();
            for j in 0..=ny {
                roads.push((0..=nx).map(|i| [i as f32 * s, j as f32 * s]).collect());
            }
            for i in 0..=nx {
                roads.push((0..=ny).map(|j| [i as f32 * s, j as f32 * s]).collect());
            }
            roads
        }
        RoadPlan::Path(p) => vec![p.clone()],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sequence::luf;

    /// The same configuration builds the same world; another seed builds another.
    #[test]
    fn generation_is_deterministic() {
        let spec = luf(2).unwrap();
        let a = World::generate(spec.world.clone()).unwrap();
        let b = World::generate(spec.world.clone()).unwrap();
        assert_eq!(a.objects, b.objects);
        assert_eq!(a.surfaces.len(), b.surfaces.len());
        let c = World::generate(luf(3).unwrap().world).unwrap();
        assert_ne!(a.objects, c.objects);
    }

    /// A town has every kind of object, and nothing stands in the driving corridor.
    #[test]
    fn town_is_populated_and_corridors_are_free() {
        let w = World::generate(luf(4).unwrap().world).unwrap();
        for kind in [ObjectKind::Building, ObjectKind::Tree, ObjectKind::Pole, ObjectKind::Wall, ObjectKind::Car] {
            assert!(w.count(kind) >= 20, "{kind:?}: {}", w.count(kind));
        }
        let field = layout::RoadField::new(&w.roads, w.bounds);
        let corridor = w.config.town.corridor_half_width;
        for o in &w.objects {
            for (dx, dy) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)] {
                let (x, y) = (o.center[0] + dx * o.half[0], o.center[1] + dy * o.half[1]);
                if o.footprint_contains(x, y, 0.0) {
                    assert!(field.distance(x, y) >= corridor - 1.0, "{o:?} reaches into the corridor");
                }
            }
        }
    }

    /// A straight recorded path in 5 m steps (as `sequence::ground_vehicle` resamples one),
    /// with the town `town`.
    fn path_world(town: layout::TownConfig) -> World {
        let mut cfg = luf(1).unwrap().world;
        cfg.roads = RoadPlan::Path((0..=80).map(|i| [i as f32 * 5.0, 0.0]).collect());
        cfg.town = layout::TownConfig { infill_per_hectare: 0.0, ..town };
        World::generate(cfg).unwrap()
    }

    /// The distinct heights of a world's buildings (to the millimetre).
    fn building_heights(w: &World) -> (usize, std::collections::BTreeSet<i64>) {
        let heights: Vec<i64> =
            w.objects.iter().filter(|o| o.kind == ObjectKind::Building).map(|o| (o.height * 1e3) as i64).collect();
        (heights.len(), heights.into_iter().collect())
    }

    /// On a recorded path, a repeated facade runs over a whole run of 5 m segments: with one
    /// template on every road side, the same few buildings come back run after run (more
    /// than one per run, so the template does not restart on every segment), where fresh
    /// buildings all differ.
    #[test]
    fn a_path_repeats_whole_facades_run_by_run() {
        let town = layout::TownConfig { template_fraction: 1.0, templates: 1, ..Default::default() };
        let (buildings, heights) = building_heights(&path_world(town));
        assert!(buildings >= 20, "{buildings} buildings");
        assert!((2..=6).contains(&heights.len()), "{} distinct heights of {buildings} buildings", heights.len());
        let (fresh, fresh_heights) = building_heights(&path_world(layout::TownConfig::default()));
        assert_eq!(fresh_heights.len(), fresh, "fresh buildings repeat a height");
    }

    /// On a recorded path, `open_block_fraction` leaves road-side runs without buildings
    /// (the street furniture stays): all of them at 1, about half at 0.5.
    #[test]
    fn a_path_leaves_runs_open() {
        let open = |fraction| {
            let w = path_world(layout::TownConfig { open_block_fraction: fraction, ..Default::default() });
            (w.count(ObjectKind::Building), w.count(ObjectKind::Tree))
        };
        let (built, _) = open(0.0);
        let (half, _) = open(0.5);
        let (none, trees) = open(1.0);
        assert!(built >= 40, "{built} buildings with no open runs");
        assert_eq!(none, 0, "buildings on open runs");
        assert!(trees >= 20, "{trees} trees: the furniture went with the buildings");
        assert!(half > built / 5 && half < built * 4 / 5, "{half} of {built} buildings with half the runs open");
    }
}
