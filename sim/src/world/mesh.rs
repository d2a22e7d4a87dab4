//! Triangle soup of the world, with a surface class per triangle for intensity.

use super::layout::RoadField;
use super::objects::{Object, ObjectKind};
use super::terrain::Terrain;

/// Surface class of a triangle.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Surface {
    /// Asphalt.
    Road,
    /// Grass and soil.
    Ground,
    /// Part of an object.
    Object(ObjectKind),
}

impl Surface {
    /// Diffuse reflectivity in [0, 1].
    pub fn reflectivity(self) -> f32 {
        match self {
            Surface::Road => 0.12,
            Surface::Ground => 0.3,
            Surface::Object(k) => k.reflectivity(),
        }
    }
}

/// Vertices, triangles and the surface class of each triangle.
#[derive(Default)]
pub struct MeshBuilder {
    /// Vertex positions.
    pub vertices: Vec<[f32; 3]>,
    /// Triangles as vertex indices.
    pub triangles: Vec<[u32; 3]>,
    /// Surface class per triangle.
    pub surfaces: Vec<Surface>,
}

impl MeshBuilder {
    fn vertex(&mut self, v: [f32; 3]) -> u32 {
        self.vertices.push(v);
        (self.vertices.len() - 1) as u32
    }

    fn tri(&mut self, t: [u32; 3], s: Surface) {
        self.triangles.push(t);
        self.surfaces.push(s);
    }

    /// Terrain over `bounds` as a grid of `step`-metre cells; cells near roads are asphalt,
    /// and the road surface lies `curb` metres below the ground beside it.
    #[allow(clippy::too_many_arguments)]
    pub fn terrain(
        &mut self,
        terrain: &Terrain,
        field: &RoadField,
        road_half: f32,
        curb: f32,
        bounds: [f32; 4],
        step: f32,
    ) {
        let nx = ((bounds[2] - bounds[0]) / step).ceil() as usize;
        let ny = ((bounds[3] - bounds[1]) / step).ceil() as usize;
        let first = self.vertices.len() as u32;
        for i in 0..=nx {
            for j in 0..=ny {
                let (x, y) = (bounds[0] + i as f32 * step, bounds[1] + j as f32 * step);
                let sunk = if field.distance(x, y) < road_half { curb } else { 0.0 };
                self.vertex([x, y, terrain.height(x, y) - sunk]);
            }
        }
        let id = |i: usize, j: usize| first + (i * (ny + 1) + j) as u32;
        for i in 0..nx {
            for j in 0..ny {
                let (cx, cy) = (bounds[0] + (i as f32 + 0.5) * step, bounds[1] + (j as f32 + 0.5) * step);
                let s = if field.distance(cx, cy) <= road_half { Surface::Road } else { Surface::Ground };
                self.tri([id(i, j), id(i + 1, j), id(i + 1, j + 1)], s);
                self.tri([id(i, j), id(i + 1, j + 1), id(i, j + 1)], s);
            }
        }
    }

    /// A box on footprint rectangle (centre, half sizes, yaw) from `z0` to `z1`, no bottom.
    fn cuboid(&mut self, c: [f32; 2], half: [f32; 2], yaw: f32, z0: f32, z1: f32, s: Surface) {
        let (sn, cs) = yaw.sin_cos();
        let corners = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]].map(|[u, v]: [f32; 2]| {
            let (u, v) = (u * half[0], v * half[1]);
            [c[0] + cs * u - sn * v, c[1] + sn * u + cs * v]
        });
        let lo: Vec<u32> = corners.iter().map(|p| self.vertex([p[0], p[1], z0])).collect();
        let hi: Vec<u32> = corners.iter().map(|p| self.vertex([p[0], p[1], z1])).collect();
        for k in 0..4 {
            let n = (k + 1) % 4;
            self.tri([lo[k], lo[n], hi[n]], s);
            self.tri([lo[k], hi[n], hi[k]], s);
        }
        self.tri([hi[0], hi[1], hi[2]], s);
        self.tri([hi[0], hi[2], hi[3]], s);
    }

    /// A vertical prism of `sides` sides (a cylinder) from `z0` to `z1`.
    fn prism(&mut self, c: [f32; 2], r: f32, sides: usize, z0: f32, z1: f32, s: Surface) {
        let ring = |b: &mut Self, z: f32| -> Vec<u32> {
            (0..sides)
                .map(|k| {
                    let a = k as f32 / sides as f32 * std::f32::consts::TAU;
                    b.vertex([c[0] + r * a.cos(), c[1] + r * a.sin(), z])
                })
                .collect()
        };
        let (lo, hi) = (ring(self, z0), ring(self, z1));
        let top = self.vertex([c[0], c[1], z1]);
        for k in 0..sides {
            let n = (k + 1) % sides;
            self.tri([lo[k], lo[n], hi[n]], s);
            self.tri([lo[k], hi[n], hi[k]], s);
            self.tri([hi[k], hi[n], top], s);
        }
    }

    /// An ellipsoid (UV sphere, 10 sectors x 6 stacks) centred at `c` with radii `r`.
    fn ellipsoid(&mut self, c: [f32; 3], r: [f32; 3], s: Surface) {
        let (sectors, stacks) = (10usize, 6usize);
        let first = self.vertices.len() as u32;
        for i in 0..=stacks {
            let phi = std::f32::consts::PI * i as f32 / stacks as f32;
            for j in 0..sectors {
                let th = std::f32::consts::TAU * j as f32 / sectors as f32;
                self.vertex([
                    c[0] + r[0] * phi.sin() * th.cos(),
                    c[1] + r[1] * phi.sin() * th.sin(),
                    c[2] + r[2] * phi.cos(),
                ]);
            }
        }
        let id = |i: usize, j: usize| first + (i * sectors + j % sectors) as u32;
        for i in 0..stacks {
            for j in 0..sectors {
                self.tri([id(i, j), id(i + 1, j), id(i + 1, j + 1)], s);
                self.tri([id(i, j), id(i + 1, j + 1), id(i, j + 1)], s);
            }
        }
    }

    /// Add the solids of one object.
    pub fn object(&mut self, o: &Object) {
        let s = Surface::Object(o.kind);
        match o.kind {
            ObjectKind::Building | ObjectKind::Wall | ObjectKind::Car | ObjectKind::Hedge => {
                self.cuboid(o.center, o.half, o.yaw, o.base, o.base + o.height + 0.3, s);
                if let Some((off, h, top)) = o.annex {
                    let (sn, cs) = o.yaw.sin_cos();
                    let c = [o.center[0] + cs * off[0] - sn * off[1], o.center[1] + sn * off[0] + cs * off[1]];
                    self.cuboid(c, h, o.yaw, o.base, o.base + top + 0.3, s);
                }
            }
            ObjectKind::Pole | ObjectKind::Pedestrian => {
                self.prism(o.center, o.half[0], 6, o.base, o.base + o.height, s)
            }
            ObjectKind::Bush => {
                let rz = o.height * 0.5;
                self.ellipsoid([o.center[0], o.center[1], o.base + 0.3 + rz], [o.half[0], o.half[1], rz + 0.3], s);
            }
            ObjectKind::Tree => {
                let trunk = o.height * 0.4;
                self.prism(o.center, 0.2, 6, o.base, o.base + trunk + 0.3, s);
                let rz = (o.height - trunk) * 0.5;
                self.ellipsoid([o.center[0], o.center[1], o.base + 0.3 + trunk + rz], [o.half[0], o.half[1], rz], s);
            }
        }
    }
}
