//! A seeded procedural town: uneven terrain, roads, buildings, trees, poles, walls and
//! parked cars, baked into one triangle mesh for ray casting (parry3d's BVH).

pub mod layout;
pub mod mesh;
pub mod objects;
pub mod terrain;

use parry3d::shape::TriMesh;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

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
    /// Objects standing on the terrain.
    pub objects: Vec<Object>,
    /// All surfaces as one mesh.
    pub mesh: TriMesh,
    /// Surface class of each mesh triangle.
    pub surfaces: Vec<Surface>,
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
        placer.line_roads(&roads, &mut rng);
        placer.infill(&mut rng);
        let objects = placer.objects;

        let mut mb = mesh::MeshBuilder::default();
        mb.terrain(&terrain, &field, config.town.road_half_width, bounds, config.terrain_step);
        for o in &objects {
            mb.object(o);
        }
        let vertices = mb.vertices.iter().map(|v| parry3d::math::Vector::new(v[0], v[1], v[2])).collect();
        let mesh = TriMesh::new(vertices, mb.triangles).map_err(|e| WorldError::Mesh(format!("{e:?}")))?;
        Ok(Self { config, bounds, terrain, roads, objects, mesh, surfaces: mb.surfaces })
    }

    /// Number of objects of a kind.
    pub fn count(&self, kind: ObjectKind) -> usize {
        self.objects.iter().filter(|o| o.kind == kind).count()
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
}
