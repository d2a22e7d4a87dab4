//! Town layout: roads as polylines, a distance-to-road field, and placement of objects
//! beside the roads and inside the blocks, never on the driving corridor.

use rand::{Rng, SeedableRng};

use super::objects::{Object, ObjectKind};
use super::terrain::Terrain;

/// Density and size parameters of the town.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TownConfig {
    /// Half width of a road, kerb to kerb (metres).
    pub road_half_width: f32,
    /// Half width of the corridor kept free of everything, parked cars included (metres).
    pub corridor_half_width: f32,
    /// Pavement width between kerb and building line (metres).
    pub sidewalk: f32,
    /// Building heights (metres), lower and upper bound.
    pub building_height: (f32, f32),
    /// Probability of a building slot being used.
    pub building_prob: f32,
    /// Trees per 100 m of road side.
    pub trees_per_100m: f32,
    /// Poles per 100 m of road side.
    pub poles_per_100m: f32,
    /// Parked cars per 100 m of road side.
    pub cars_per_100m: f32,
    /// Walls per 100 m of road side.
    pub walls_per_100m: f32,
    /// Extra buildings tried inside each 100 x 100 m of area.
    pub infill_per_hectare: f32,
    /// Share of road sides whose buildings repeat one of `templates` facades (the same
    /// footprints and heights in the same order): perceptual aliasing.
    #[serde(default)]
    pub template_fraction: f32,
    /// Distinct repeated facades.
    #[serde(default = "three")]
    pub templates: usize,
    /// Bushes per 100 m of road side (in the pavement's verge and the front gardens).
    #[serde(default)]
    pub bushes_per_100m: f32,
    /// Hedges per 100 m of road side.
    #[serde(default)]
    pub hedges_per_100m: f32,
    /// Height of the kerb: the road surface lies this far below the pavement (metres).
    #[serde(default)]
    pub curb_height: f32,
    /// Share of grid blocks left open: parks (trees only), parking lots (rows of cars) and
    /// squares (nothing), the feature-poor places. On a recorded path, which has no blocks,
    /// the share of road-side runs left without buildings.
    #[serde(default)]
    pub open_block_fraction: f32,
}

fn three() -> usize {
    3
}

/// What an open block holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OpenBlock {
    /// Scattered trees.
    Park,
    /// Rows of parked cars.
    ParkingLot,
    /// Nothing.
    Square,
}

impl TownConfig {
    /// This town with the clutter of real streets (the sim-to-real check in
    /// `docs/SIMULATOR.md`: half of a real KITTI DEM's occupied cells stand 0.5-4 m high,
    /// against a seventh in the first round's town): bushes, hedges, twice the trees, three
    /// times the parked cars, and 12 cm kerbs.
    pub fn cluttered(self) -> Self {
        Self {
            bushes_per_100m: 40.0,
            hedges_per_100m: 12.0,
            trees_per_100m: self.trees_per_100m * 2.0,
            cars_per_100m: self.cars_per_100m * 3.0,
            curb_height: 0.12,
            ..self
        }
    }
}

impl Default for TownConfig {
    fn default() -> Self {
        Self {
            road_half_width: 5.0,
            corridor_half_width: 2.6,
            sidewalk: 3.0,
            building_height: (4.0, 28.0),
            building_prob: 0.75,
            trees_per_100m: 6.0,
            poles_per_100m: 3.0,
            cars_per_100m: 4.0,
            walls_per_100m: 2.0,
            infill_per_hectare: 6.0,
            template_fraction: 0.0,
            templates: 3,
            bushes_per_100m: 0.0,
            hedges_per_100m: 0.0,
            curb_height: 0.0,
            open_block_fraction: 0.0,
        }
    }
}

/// Distance from each cell of a 1 m grid to the nearest road centreline, capped.
pub struct RoadField {
    origin: [f32; 2],
    size: [usize; 2],
    dist: Vec<f32>,
}

const CELL: f32 = 1.0;
const CAP: f32 = 40.0;

impl RoadField {
    /// Rasterise the distance to `roads` over `bounds = [xmin, ymin, xmax, ymax]`.
    pub fn new(roads: &[Vec<[f32; 2]>], bounds: [f32; 4]) -> Self {
        let size = [((bounds[2] - bounds[0]) / CELL) as usize + 1, ((bounds[3] - bounds[1]) / CELL) as usize + 1];
        let mut f = Self { origin: [bounds[0], bounds[1]], size, dist: vec![CAP; size[0] * size[1]] };
        for road in roads {
            for seg in road.windows(2) {
                f.add_segment(seg[0], seg[1]);
            }
        }
        f
    }

    fn add_segment(&mut self, a: [f32; 2], b: [f32; 2]) {
        let lo = |i: usize| ((a[i].min(b[i]) - CAP - self.origin[i]) / CELL).floor().max(0.0) as usize;
        let hi = |i: usize| (((a[i].max(b[i]) + CAP - self.origin[i]) / CELL).ceil() as usize).min(self.size[i] - 1);
        for ix in lo(0)..=hi(0) {
            for iy in lo(1)..=hi(1) {
                let p = [self.origin[0] + ix as f32 * CELL, self.origin[1] + iy as f32 * CELL];
                let d = point_segment_distance(p, a, b);
                let cell = &mut self.dist[ix * self.size[1] + iy];
                if d < *cell {
                    *cell = d;
                }
            }
        }
    }

    /// Distance (metres, capped at 40) from `(x, y)` to the nearest road centreline;
    /// outside the field the cap.
    pub fn distance(&self, x: f32, y: f32) -> f32 {
        let ix = ((x - self.origin[0]) / CELL).round();
        let iy = ((y - self.origin[1]) / CELL).round();
        if ix < 0.0 || iy < 0.0 || ix as usize >= self.size[0] || iy as usize >= self.size[1] {
            return CAP;
        }
        self.dist[ix as usize * self.size[1] + iy as usize]
    }
}

/// Euclidean distance from `p` to segment `ab`.
pub fn point_segment_distance(p: [f32; 2], a: [f32; 2], b: [f32; 2]) -> f32 {
    let (abx, aby) = (b[0] - a[0], b[1] - a[1]);
    let len2 = abx * abx + aby * aby;
    let t = if len2 > 0.0 { (((p[0] - a[0]) * abx + (p[1] - a[1]) * aby) / len2).clamp(0.0, 1.0) } else { 0.0 };
    (p[0] - a[0] - t * abx).hypot(p[1] - a[1] - t * aby)
}

/// Places objects one by one, rejecting any that overlaps the roads or an earlier object.
pub struct Placer<'a> {
    field: &'a RoadField,
    terrain: &'a Terrain,
    cfg: TownConfig,
    bounds: [f32; 4],
    /// Objects placed so far.
    pub objects: Vec<Object>,
    buckets: std::collections::BTreeMap<(i32, i32), Vec<usize>>,
}

const BUCKET: f32 = 20.0;

impl<'a> Placer<'a> {
    /// A placer over a road field and terrain.
    pub fn new(field: &'a RoadField, terrain: &'a Terrain, cfg: TownConfig, bounds: [f32; 4]) -> Self {
        Self { field, terrain, cfg, bounds, objects: Vec::new(), buckets: Default::default() }
    }

    /// Try to place `obj`: it must lie in bounds, keep `min_road` metres from every road
    /// centreline and not touch any earlier object. Its base is set below the lowest
    /// terrain under it. Returns whether it was placed.
    pub fn try_place(&mut self, mut obj: Object, min_road: f32) -> bool {
        let samples = footprint_samples(&obj);
        let b = self.bounds;
        if samples
            .iter()
            .any(|&[x, y]| x < b[0] || y < b[1] || x > b[2] || y > b[3] || self.field.distance(x, y) < min_road)
        {
            return false;
        }
        let r = obj.bounding_radius();
        let (bx0, by0) = (
            ((obj.center[0] - r - BUCKET) / BUCKET).floor() as i32,
            ((obj.center[1] - r - BUCKET) / BUCKET).floor() as i32,
        );
        let (bx1, by1) = (
            ((obj.center[0] + r + BUCKET) / BUCKET).floor() as i32,
            ((obj.center[1] + r + BUCKET) / BUCKET).floor() as i32,
        );
        for bx in bx0..=bx1 {
            for by in by0..=by1 {
                for &i in self.buckets.get(&(bx, by)).into_iter().flatten() {
                    let o = &self.objects[i];
                    if (o.center[0] - obj.center[0]).hypot(o.center[1] - obj.center[1]) > o.bounding_radius() + r + 0.5
                    {
                        continue;
                    }
                    if samples.iter().any(|&[x, y]| o.footprint_contains(x, y, 0.5))
                        || footprint_samples(o).iter().any(|&[x, y]| obj.footprint_contains(x, y, 0.5))
                    {
                        return false;
                    }
                }
            }
        }
        let low = samples.iter().map(|&[x, y]| self.terrain.height(x, y)).fold(f32::INFINITY, f32::min);
        obj.base = low - 0.3;
        let key = ((obj.center[0] / BUCKET).floor() as i32, (obj.center[1] / BUCKET).floor() as i32);
        self.buckets.entry(key).or_default().push(self.objects.len());
        self.objects.push(obj);
        true
    }

    /// Line both sides of every road segment with buildings, trees, poles, walls and cars.
    ///
    /// Consecutive segments are joined into runs of at least [`RUN_M`] (a grid's block
    /// edges are each a run; a recorded path's 5 m segments are joined). A run side takes
    /// one facade, a repeated template or fresh buildings, and on `open_runs` roads (a
    /// recorded path, which has no blocks to leave open) it is left without buildings with
    /// probability `open_block_fraction`.
    pub fn line_roads(&mut self, roads: &[Vec<[f32; 2]>], open_runs: bool, world_rng: &mut impl Rng) {
        // This world's repeated facades (each a seed of the building draws).
        let facades: u64 = if self.cfg.template_fraction > 0.0 { world_rng.random() } else { 0 };
        let open_fraction = if open_runs { self.cfg.open_block_fraction } else { 0.0 };
        for road in roads {
            let mut run: [Option<RunSide>; 2] = [None, None];
            let mut run_len = 0.0;
            for seg in road.windows(2) {
                let (a, b) = (seg[0], seg[1]);
                let len = (b[0] - a[0]).hypot(b[1] - a[1]);
                if len < 1.0 {
                    continue;
                }
                let dir = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
                for (k, side) in [-1.0f32, 1.0].into_iter().enumerate() {
                    let kerb = Kerb { a, dir, normal: [-dir[1] * side, dir[0] * side], side, len };
                    // Drawn on every segment, so that a town without templates draws as before.
                    let template = self.draw_template(world_rng);
                    let state =
                        run[k].get_or_insert_with(|| RunSide::start(template, facades, open_fraction, world_rng));
                    self.line_buildings(&kerb, state, world_rng);
                    self.line_furniture(&kerb, world_rng);
                }
                run_len += len;
                if run_len >= RUN_M {
                    (run, run_len) = ([None, None], 0.0);
                }
            }
        }
    }

    /// Whether a road side repeats a facade, and which.
    fn draw_template(&self, world_rng: &mut impl Rng) -> Option<u64> {
        let c = self.cfg;
        (world_rng.random::<f32>() < c.template_fraction).then(|| world_rng.random_range(0..c.templates.max(1)) as u64)
    }

    /// The building line of one side of a segment, continuing its run's facade.
    fn line_buildings(&mut self, k: &Kerb, run: &mut RunSide, world_rng: &mut impl Rng) {
        if run.open {
            return;
        }
        let c = self.cfg;
        let rng: &mut dyn rand::RngCore = match &mut run.facade {
            Some(facade) => facade,
            None => world_rng,
        };
        let mut s = run.next.take().unwrap_or_else(|| rng.random_range(0.0..6.0));
        while s < k.len {
            let w = rng.random_range(3.0..8.0f32);
            let d = rng.random_range(3.0..7.5f32);
            if rng.random::<f32>() < c.building_prob {
                let off = c.road_half_width + c.sidewalk + rng.random_range(0.0..5.0) + d;
                let h = rng.random_range(c.building_height.0..c.building_height.1);
                let annex = (rng.random::<f32>() < 0.35).then(|| {
                    let ah = [rng.random_range(2.0..w), rng.random_range(2.0..d)];
                    let off = [rng.random_range(-w..w), k.side * rng.random_range(0.0..d)];
                    (off, ah, rng.random_range(3.0..h.max(3.5) * 1.6))
                });
                let yaw = k.yaw() + rng.random_range(-0.08..0.08);
                let obj = Object { annex, ..Object::plain(ObjectKind::Building, k.at(s + w, off), [w, d], yaw, h) };
                self.try_place(obj, c.road_half_width + c.sidewalk);
            }
            s += 2.0 * w + rng.random_range(1.0..4.0);
        }
        // A repeated facade goes on along the run; fresh buildings start anew each segment.
        if run.facade.is_some() {
            run.next = Some(s - k.len);
        }
    }

    /// Trees, poles, walls, bushes, hedges and parked cars along one side of a segment.
    fn line_furniture(&mut self, k: &Kerb, rng: &mut impl Rng) {
        let c = self.cfg;
        let (len, yaw) = (k.len, k.yaw());
        for _ in 0..count_along(len, c.trees_per_100m, rng) {
            let r = rng.random_range(1.2..2.8f32);
            let at = k.at(rng.random_range(0.0..len), c.road_half_width + rng.random_range(1.0..c.sidewalk + 2.0));
            let obj = Object::plain(ObjectKind::Tree, at, [r, r], 0.0, rng.random_range(4.0..10.0));
            self.try_place(obj, c.road_half_width + 0.5);
        }
        for _ in 0..count_along(len, c.poles_per_100m, rng) {
            let at = k.at(rng.random_range(0.0..len), c.road_half_width + 0.4);
            let obj = Object::plain(ObjectKind::Pole, at, [0.12, 0.12], 0.0, rng.random_range(5.0..9.0));
            self.try_place(obj, c.road_half_width);
        }
        for _ in 0..count_along(len, c.walls_per_100m, rng) {
            let at = k.at(rng.random_range(0.0..len), c.road_half_width + c.sidewalk - 0.3);
            let half = [rng.random_range(2.5..9.0), 0.15];
            let obj = Object::plain(ObjectKind::Wall, at, half, yaw, rng.random_range(1.0..2.8));
            self.try_place(obj, c.road_half_width + 1.0);
        }
        for _ in 0..count_along(len, c.bushes_per_100m, rng) {
            let r = rng.random_range(0.4..1.4f32);
            let at = k.at(rng.random_range(0.0..len), c.road_half_width + rng.random_range(0.8..c.sidewalk + 5.0));
            let half = [r, r * rng.random_range(0.7..1.3)];
            let obj = Object::plain(ObjectKind::Bush, at, half, 0.0, rng.random_range(0.5..1.8));
            self.try_place(obj, c.road_half_width + 0.5);
        }
        for _ in 0..count_along(len, c.hedges_per_100m, rng) {
            let at = k.at(rng.random_range(0.0..len), c.road_half_width + c.sidewalk + rng.random_range(0.2..1.5));
            let half = [rng.random_range(2.0..8.0), rng.random_range(0.4..0.7)];
            let obj = Object::plain(ObjectKind::Hedge, at, half, yaw, rng.random_range(0.8..2.0));
            self.try_place(obj, c.road_half_width + 1.0);
        }
        for _ in 0..count_along(len, c.cars_per_100m, rng) {
            let at = k.at(rng.random_range(0.0..len), c.road_half_width - 1.1);
            let car_yaw = yaw + rng.random_range(-0.05..0.05);
            let annex = Some(([rng.random_range(-0.6..0.3), 0.0], [1.2, 0.8], rng.random_range(1.4..1.7)));
            let obj = Object { annex, ..Object::plain(ObjectKind::Car, at, [2.25, 0.9], car_yaw, 1.0) };
            self.try_place(obj, c.corridor_half_width);
        }
    }

    /// Turn a share of the grid's blocks into open places: everything inside such a block
    /// goes (the street furniture on its kerbs stays), and a park gets scattered trees, a
    /// parking lot rows of cars. Returns the open blocks.
    pub fn open_blocks(&mut self, blocks: [usize; 2], size: f32, rng: &mut impl Rng) -> Vec<([usize; 2], OpenBlock)> {
        let c = self.cfg;
        let inset = c.road_half_width + 1.0;
        let mut open = Vec::new();
        for i in 0..blocks[0] {
            for j in 0..blocks[1] {
                if rng.random::<f32>() >= c.open_block_fraction {
                    continue;
                }
                let kind = [OpenBlock::Park, OpenBlock::ParkingLot, OpenBlock::Square][rng.random_range(0..3usize)];
                let (x0, y0) = (i as f32 * size + inset, j as f32 * size + inset);
                let (x1, y1) = ((i + 1) as f32 * size - inset, (j + 1) as f32 * size - inset);
                let inside = |o: &Object| o.center[0] > x0 && o.center[0] < x1 && o.center[1] > y0 && o.center[1] < y1;
                self.objects.retain(|o| !inside(o));
                self.rebuild_buckets();
                match kind {
                    OpenBlock::Park => {
                        for _ in 0..((x1 - x0) * (y1 - y0) / 150.0) as usize {
                            let r = rng.random_range(1.5..3.5f32);
                            let centre = [rng.random_range(x0..x1), rng.random_range(y0..y1)];
                            let tree = Object {
                                kind: ObjectKind::Tree,
                                center: centre,
                                half: [r, r],
                                yaw: 0.0,
                                height: rng.random_range(5.0..12.0),
                                base: 0.0,
                                annex: None,
                            };
                            self.try_place(tree, c.road_half_width + 1.0);
                        }
                    }
                    OpenBlock::ParkingLot => {
                        let mut x = x0 + 4.0;
                        while x < x1 - 4.0 {
                            let mut y = y0 + 3.0;
                            while y < y1 - 3.0 {
                                if rng.random::<f32>() < 0.7 {
                                    let car = Object {
                                        kind: ObjectKind::Car,
                                        center: [x, y],
                                        half: [0.9, 2.25],
                                        yaw: 0.0,
                                        height: 1.0,
                                        base: 0.0,
                                        annex: Some((
                                            [0.0, rng.random_range(-0.6..0.3)],
                                            [0.8, 1.2],
                                            rng.random_range(1.4..1.7),
                                        )),
                                    };
                                    self.try_place(car, c.corridor_half_width);
                                }
                                y += 5.5;
                            }
                            x += 2.6;
                        }
                    }
                    OpenBlock::Square => {}
                }
                open.push(([i, j], kind));
            }
        }
        open
    }

    fn rebuild_buckets(&mut self) {
        self.buckets.clear();
        for (i, o) in self.objects.iter().enumerate() {
            let key = ((o.center[0] / BUCKET).floor() as i32, (o.center[1] / BUCKET).floor() as i32);
            self.buckets.entry(key).or_default().push(i);
        }
    }

    /// Scatter extra buildings inside the blocks.
    pub fn infill(&mut self, rng: &mut impl Rng) {
        let b = self.bounds;
        let c = self.cfg;
        let tries = ((b[2] - b[0]) * (b[3] - b[1]) / 10_000.0 * c.infill_per_hectare) as usize;
        for _ in 0..tries {
            let (w, d) = (rng.random_range(4.0..12.0), rng.random_range(4.0..12.0));
            let obj = Object {
                kind: ObjectKind::Building,
                center: [rng.random_range(b[0]..b[2]), rng.random_range(b[1]..b[3])],
                half: [w, d],
                yaw: rng.random_range(0.0..std::f32::consts::PI),
                height: rng.random_range(c.building_height.0..c.building_height.1),
                base: 0.0,
                annex: None,
            };
            self.try_place(obj, c.road_half_width + c.sidewalk);
        }
    }
}

/// How many objects at `per_100m` fit along `len` metres: the whole part, plus one more
/// with the probability of the fractional part.
fn count_along(len: f32, per_100m: f32, rng: &mut impl Rng) -> usize {
    let n = len / 100.0 * per_100m;
    n.floor() as usize + usize::from(rng.random::<f32>() < n.fract())
}

/// Points on and inside a footprint's outline, about 1.5 m apart (for overlap tests).
fn footprint_samples(o: &Object) -> Vec<[f32; 2]> {
    let (s, c) = o.yaw.sin_cos();
    let mut out = Vec::new();
    let mut rect = |off: [f32; 2], h: [f32; 2]| {
        let (nu, nv) = ((2.0 * h[0] / 1.5).ceil().max(1.0) as i32, (2.0 * h[1] / 1.5).ceil().max(1.0) as i32);
        for i in 0..=nu {
            for j in 0..=nv {
                let u = off[0] - h[0] + 2.0 * h[0] * i as f32 / nu as f32;
                let v = off[1] - h[1] + 2.0 * h[1] * j as f32 / nv as f32;
                out.push([o.center[0] + c * u - s * v, o.center[1] + s * u + c * v]);
            }
        }
    };
    rect([0.0, 0.0], o.half);
    if let Some((off, h, _)) = o.annex {
        rect(off, h);
    }
    out
}

/// Road sides are joined into runs of at least this length (metres), each with one facade.
pub const RUN_M: f32 = 40.0;

/// The facade of one side of a run of segments.
struct RunSide {
    /// The repeated facade's draws, when the run repeats a template.
    facade: Option<rand_chacha::ChaCha8Rng>,
    /// Where the next building starts on the next segment (a repeated facade only).
    next: Option<f32>,
    /// Left without buildings.
    open: bool,
}

impl RunSide {
    /// A run side with the facade `template` (of the world's `facades`), open with
    /// probability `open_fraction`.
    fn start(template: Option<u64>, facades: u64, open_fraction: f32, world_rng: &mut impl Rng) -> Self {
        let facade =
            template.map(|t| rand_chacha::ChaCha8Rng::seed_from_u64(facades ^ t.wrapping_mul(0x9E37_79B9_7F4A_7C15)));
        let open = open_fraction > 0.0 && world_rng.random::<f32>() < open_fraction;
        Self { facade, next: None, open }
    }
}

/// One side of a road segment: its start, direction, outward normal and length.
struct Kerb {
    a: [f32; 2],
    dir: [f32; 2],
    normal: [f32; 2],
    side: f32,
    len: f32,
}

impl Kerb {
    /// The point `s` metres along the segment and `off` metres out from its centre line.
    fn at(&self, s: f32, off: f32) -> [f32; 2] {
        [self.a[0] + self.dir[0] * s + self.normal[0] * off, self.a[1] + self.dir[1] * s + self.normal[1] * off]
    }

    /// The segment's heading.
    fn yaw(&self) -> f32 {
        self.dir[1].atan2(self.dir[0])
    }
}
