//! Scan Context (G. Kim and A. Kim, IROS 2018), written from the reference implementation
//! irapkaist/scancontext at 856cdc7 (`cpp/module/Scancontext/Scancontext.{h,cpp}`).
//!
//! - Descriptor: 20 rings x 60 sectors over 80 m; a cell holds the largest height of its
//!   points, an empty cell 0 (`makeScancontext`). Ring `ceil(r / 80 * 20)` and sector
//!   `ceil(azimuth / 360 * 60)`, both clamped to `1..=n` and made 0-based, as the reference;
//!   points beyond 80 m are dropped.
//! - Heights. The reference adds `LIDAR_HEIGHT = 2.0` m to the raw sensor-frame z "so that all
//!   points are > 0". [`ScanContext::from_canonical`] instead uses the height above the
//!   ground plane of our canonical frame ([`Canonical::to_ground_frame`]), which also removes
//!   roll and pitch; [`ScanContext::from_sensor`] is the reference's raw frame plus a fixed
//!   lidar height, i.e. the "no canonicalisation" variant. As in the reference a cell may be
//!   negative if all its points are below zero height.
//! - Retrieval: ring key = row means (`makeRingkeyFromScancontext`) in an exact index
//!   ([`KeyIndex`]; the reference uses a nanoflann kd-tree), 10 candidates, the recent frames excluded.
//! - Distance (`distDirectSC`): `1 - mean cosine similarity` over the column pairs where
//!   both columns are non-zero; the best of the column shifts (`distanceBtnScanContext`).
//!   The reference (its "improved version", not in the paper) first aligns the sector keys
//!   (column means) and then tries only +-`round(0.5 * SEARCH_RATIO * 60)` = +-3 shifts
//!   around that (`SEARCH_RATIO = 0.1`): [`ShiftSearch::Reference`]. Our default
//!   [`ShiftSearch::Full`] tries all 60 shifts, as the paper does. With no non-empty column
//!   pair the reference divides by zero (NaN); we return 1.
//! - Yaw: the best shift times 6 degrees.
//! - The reference accepts a loop below `SC_DIST_THRES = 0.13` ("0.1-0.2 is fine");
//!   [`REFERENCE_THRESHOLD`] is only that default: our evaluation sweeps the threshold.
//!
//! - The authors' Python port (`python/make_sc_example.py` of the same repository), which
//!   differs from their C++: [`ScanContext::from_sensor_python`].
//!
//! Differences from the reference, on purpose: the database of query `i` is exactly
//! `j < i - exclude_recent`, the same split as [`crate::eval::loops::LoopProtocol`] (the
//! reference searches a tree rebuilt every 50 frames over all but the last 50 descriptors,
//! query included, i.e. `j <= i - 50` at best).

use std::f64::consts::{PI, TAU};

use crate::baseline::icp::voxel_downsample;
use crate::canon::Canonical;
use crate::cloud::PointCloud;
use crate::index::KeyIndex;

/// Rings (radial bins).
pub const RINGS: usize = 20;
/// Sectors (azimuthal bins).
pub const SECTORS: usize = 60;
/// Paper's maximum radius (metres).
pub const MAX_RADIUS: f32 = 80.0;
/// Height the reference adds to sensor-frame z (metres).
pub const REFERENCE_LIDAR_HEIGHT: f32 = 2.0;
/// The reference's loop threshold on the distance (a default only, see the module notes).
pub const REFERENCE_THRESHOLD: f64 = 0.13;
/// Candidates taken from the ring-key tree (reference and paper: 10).
pub const CANDIDATES: usize = 10;
/// Recent frames excluded from a query's database (reference: 50).
pub const EXCLUDE_RECENT: usize = 50;
/// Voxel of the authors' Python port's downsampling (`downcell_size`, metres).
pub const PYTHON_VOXEL: f32 = 0.5;
/// Angle of one sector (radians).
pub const SECTOR_ANGLE: f64 = TAU / SECTORS as f64;

/// Which column shifts the distance tries.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ShiftSearch {
    /// All 60 shifts (the paper).
    Full,
    /// Sector-key alignment, then +-`round(0.5 * search_ratio * 60)` shifts around it (the
    /// reference C++, `search_ratio = 0.1`).
    Reference {
        /// Fraction of the shifts searched.
        search_ratio: f64,
    },
}

/// One Scan Context descriptor, with its keys and normalised columns.
#[derive(Clone, Debug, PartialEq)]
pub struct ScanContext {
    /// Cell values, ring-major: `cells[ring * SECTORS + sector]`.
    cells: Vec<f32>,
    ring_key: [f32; RINGS],
    sector_key: [f32; SECTORS],
    /// Unit columns, column-major: `unit[sector * RINGS + ring]` (zero for empty columns).
    unit: Vec<f32>,
    nonempty: [bool; SECTORS],
}

/// The points of `cloud` with finite coordinates.
fn finite_points(cloud: &PointCloud) -> PointCloud {
    PointCloud::from_points(
        cloud.points.iter().filter(|p| p.x.is_finite() && p.y.is_finite() && p.z.is_finite()).copied().collect(),
    )
}

/// The three ways the authors' Python port makes cells differently from their C++, each
/// one on its own switch, so that what each one does to the figures can be measured.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PortDifferences {
    /// One point per 0.5 m voxel first (the centroid; [`PYTHON_VOXEL`]).
    pub voxels: bool,
    /// A point beyond the radius goes into the last ring instead of being dropped.
    pub far_in_last_ring: bool,
    /// Cells start at 0, so a cell whose points all lie below zero height reads as empty.
    pub heights_from_zero: bool,
}

impl PortDifferences {
    /// The reference C++.
    pub const NONE: Self = Self { voxels: false, far_in_last_ring: false, heights_from_zero: false };
    /// The Python port.
    pub const ALL: Self = Self { voxels: true, far_in_last_ring: true, heights_from_zero: true };
}

impl ScanContext {
    /// The descriptor of points `[x, y, height]` around the sensor (x, y horizontal metres;
    /// the height is what the cell keeps), cut at `max_radius`. Non-finite points are skipped.
    pub fn from_ground_points(points: impl IntoIterator<Item = [f32; 3]>, max_radius: f32) -> Self {
        Self::from_points_with(points, max_radius, PortDifferences::NONE)
    }

    /// [`Self::from_ground_points`] with the port's cell rules where `port` says so (its
    /// voxels are not applied here: see [`Self::from_sensor_with`]).
    fn from_points_with(points: impl IntoIterator<Item = [f32; 3]>, max_radius: f32, port: PortDifferences) -> Self {
        let empty = if port.heights_from_zero { 0.0 } else { f32::NEG_INFINITY };
        let mut cells = vec![empty; RINGS * SECTORS];
        for [x, y, z] in points {
            let r = (x * x + y * y).sqrt();
            if r.is_nan() || (r > max_radius && !port.far_in_last_ring) || !z.is_finite() {
                continue;
            }
            let azimuth = (y as f64).atan2(x as f64).rem_euclid(TAU);
            let ring = ((r / max_radius * RINGS as f32).ceil() as usize).clamp(1, RINGS) - 1;
            let sector = ((azimuth / TAU * SECTORS as f64).ceil() as usize).clamp(1, SECTORS) - 1;
            let c = &mut cells[ring * SECTORS + sector];
            *c = c.max(z);
        }
        for c in &mut cells {
            if *c == f32::NEG_INFINITY {
                *c = 0.0;
            }
        }
        Self::from_cell_vec(cells)
    }

    /// From cell values `cells[ring][sector]` (0 = empty).
    pub fn from_cells(cells: &[[f32; SECTORS]; RINGS]) -> Self {
        Self::from_cell_vec(cells.iter().flatten().copied().collect())
    }

    /// Our variant: heights above the ground plane of the canonical frame (roll and pitch
    /// removed, `z` from [`Canonical::to_ground_frame`]).
    pub fn from_canonical(cloud: &PointCloud, canon: &Canonical, max_radius: f32) -> Self {
        Self::from_ground_points(cloud.iter().map(|p| canon.to_ground_frame(p)), max_radius)
    }

    /// The reference's variant ("no canonicalisation"): raw sensor frame, `z + lidar_height`
    /// (the reference uses [`REFERENCE_LIDAR_HEIGHT`]).
    pub fn from_sensor(cloud: &PointCloud, lidar_height: f32, max_radius: f32) -> Self {
        Self::from_ground_points(cloud.iter().map(|p| [p.x, p.y, p.z + lidar_height]), max_radius)
    }

    /// The reference's sensor frame with the Python port's differences `port` switched on
    /// one by one ([`PortDifferences::NONE`] is [`Self::from_sensor`], `ALL` is
    /// [`Self::from_sensor_python`]).
    pub fn from_sensor_with(cloud: &PointCloud, lidar_height: f32, max_radius: f32, port: PortDifferences) -> Self {
        let lifted = |p: [f32; 3]| [p[0], p[1], p[2] + lidar_height];
        if port.voxels {
            let voxels = voxel_downsample(&finite_points(cloud), PYTHON_VOXEL);
            Self::from_points_with(voxels.into_iter().map(lifted), max_radius, port)
        } else {
            Self::from_points_with(cloud.iter().map(|p| lifted([p.x, p.y, p.z])), max_radius, port)
        }
    }

    /// The authors' Python port (`ptcloud2sc` and `genSCs` in `python/make_sc_example.py`),
    /// which differs from their C++ in three ways ([`PortDifferences::ALL`]): the scan is
    /// first downsampled to one point per 0.5 m voxel (the centroid, as Open3D's
    /// `voxel_down_sample`; our voxel grid starts at the origin, Open3D's at the cloud's
    /// corner); a point beyond `max_radius` goes into the last ring instead of being dropped;
    /// and a cell keeps the largest of its heights `z + lidar_height` and 0 (its storage
    /// starts as zeros), so a cell whose points all lie below zero height reads as empty.
    /// Non-finite points are skipped. Two details are left out: the port's rings and sectors
    /// are `floor` of the radius and the azimuth over their widths (`divmod`) where the C++
    /// takes `ceil - 1`, which differ only for a point exactly on a boundary; and the port
    /// stops reading a cell after 1,000 points, which no cell holds after the downsampling.
    pub fn from_sensor_python(cloud: &PointCloud, lidar_height: f32, max_radius: f32) -> Self {
        Self::from_sensor_with(cloud, lidar_height, max_radius, PortDifferences::ALL)
    }

    fn from_cell_vec(cells: Vec<f32>) -> Self {
        let ring_key =
            std::array::from_fn(|r| cells[r * SECTORS..(r + 1) * SECTORS].iter().sum::<f32>() / SECTORS as f32);
        let sector_key =
            std::array::from_fn(|s| (0..RINGS).map(|r| cells[r * SECTORS + s]).sum::<f32>() / RINGS as f32);
        let mut unit = vec![0.0; SECTORS * RINGS];
        let mut nonempty = [false; SECTORS];
        for s in 0..SECTORS {
            let norm = (0..RINGS).map(|r| (cells[r * SECTORS + s] as f64).powi(2)).sum::<f64>().sqrt();
            if norm > 0.0 {
                nonempty[s] = true;
                for r in 0..RINGS {
                    unit[s * RINGS + r] = (cells[r * SECTORS + s] as f64 / norm) as f32;
                }
            }
        }
        Self { cells, ring_key, sector_key, unit, nonempty }
    }

    /// Value of one cell.
    pub fn cell(&self, ring: usize, sector: usize) -> f32 {
        self.cells[ring * SECTORS + sector]
    }

    /// The rotation-invariant ring key (row means).
    pub fn ring_key(&self) -> &[f32; RINGS] {
        &self.ring_key
    }

    /// The sector key (column means), used by [`ShiftSearch::Reference`].
    pub fn sector_key(&self) -> &[f32; SECTORS] {
        &self.sector_key
    }

    /// `distDirectSC` with `other` shifted right by `shift` columns: column `c` of `self`
    /// against column `c - shift` of `other`.
    fn distance_at(&self, other: &ScanContext, shift: usize) -> f64 {
        let (mut sum, mut n) = (0.0f64, 0usize);
        for c in 0..SECTORS {
            let d = (c + SECTORS - shift) % SECTORS;
            if self.nonempty[c] && other.nonempty[d] {
                let (a, b) = (&self.unit[c * RINGS..(c + 1) * RINGS], &other.unit[d * RINGS..(d + 1) * RINGS]);
                sum += a.iter().zip(b).map(|(x, y)| x * y).sum::<f32>() as f64;
                n += 1;
            }
        }
        if n == 0 { 1.0 } else { 1.0 - sum / n as f64 }
    }
}

/// Yaw (radians, in `(-pi, pi]`) of a column shift: with `query` matching `candidate` at
/// `shift`, `Rz(yaw)` maps candidate-frame points to query-frame points (to one sector).
pub fn shift_to_yaw(shift: usize) -> f64 {
    let y = (shift % SECTORS) as f64 * SECTOR_ANGLE;
    if y > PI { y - TAU } else { y }
}

/// Scan Context distance of `query` to `candidate` over all 60 shifts: `(distance, shift)`.
pub fn pair_distance(query: &ScanContext, candidate: &ScanContext) -> (f64, usize) {
    pair_distance_with(query, candidate, ShiftSearch::Full)
}

/// [`pair_distance`] with a choice of shift search. The first of equal minima wins, shifts
/// being tried in ascending order (as the reference).
pub fn pair_distance_with(query: &ScanContext, candidate: &ScanContext, search: ShiftSearch) -> (f64, usize) {
    let shifts: Vec<usize> = match search {
        ShiftSearch::Full => (0..SECTORS).collect(),
        ShiftSearch::Reference { search_ratio } => {
            // fastAlignUsingVkey: argmin_s |vkey1 - circshift(vkey2, s)|.
            let (a, b) = (query.sector_key(), candidate.sector_key());
            let mut best = (f32::INFINITY, 0);
            for s in 0..SECTORS {
                let d: f32 = (0..SECTORS).map(|c| (a[c] - b[(c + SECTORS - s) % SECTORS]).powi(2)).sum();
                if d < best.0 {
                    best = (d, s);
                }
            }
            let radius = ((0.5 * search_ratio * SECTORS as f64).round() as usize).min(SECTORS / 2);
            let mut v: Vec<usize> = (0..=2 * radius).map(|k| (best.1 + SECTORS + k - radius) % SECTORS).collect();
            v.sort_unstable();
            v.dedup();
            v
        }
    };
    let mut best = (f64::INFINITY, 0);
    for s in shifts {
        let d = query.distance_at(candidate, s);
        if d < best.0 {
            best = (d, s);
        }
    }
    best
}

/// Settings of a [`ScanContextDb`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScanContextConfig {
    /// Shift search of the distance.
    pub search: ShiftSearch,
}

impl Default for ScanContextConfig {
    fn default() -> Self {
        Self { search: ShiftSearch::Full }
    }
}

/// The descriptors of a sequence with a ring-key index ([`KeyIndex`]: exact queries over any
/// prefix `0..end`, from `&self`, in parallel).
pub struct ScanContextDb {
    /// Settings.
    pub config: ScanContextConfig,
    descriptors: Vec<ScanContext>,
    index: KeyIndex<RINGS>,
}

impl Default for ScanContextDb {
    fn default() -> Self {
        Self::new(ScanContextConfig::default())
    }
}

impl ScanContextDb {
    /// An empty database.
    pub fn new(config: ScanContextConfig) -> Self {
        Self { config, descriptors: Vec::new(), index: KeyIndex::new() }
    }

    /// Append a descriptor; returns its index.
    pub fn add(&mut self, descriptor: ScanContext) -> usize {
        self.index.add(descriptor.ring_key);
        self.descriptors.push(descriptor);
        self.descriptors.len() - 1
    }

    /// Number of descriptors.
    pub fn len(&self) -> usize {
        self.descriptors.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.descriptors.is_empty()
    }

    /// Descriptor `i`.
    pub fn get(&self, i: usize) -> Option<&ScanContext> {
        self.descriptors.get(i)
    }

    /// The `k` descriptors among `0..end` nearest to `key` in ring-key space (exact, nearest
    /// first, ties by index).
    pub fn candidates(&self, key: &[f32; RINGS], end: usize, k: usize) -> Vec<usize> {
        self.index.nearest(key, end, k)
    }

    /// Best match of `descriptor` among `0..end`: `k` ring-key candidates, then the shift
    /// search; `(index, distance, yaw)` (see [`shift_to_yaw`]), None for an empty database.
    pub fn query_descriptor(&self, descriptor: &ScanContext, end: usize, k: usize) -> Option<(usize, f64, f64)> {
        let mut best: Option<(usize, f64, usize)> = None;
        for j in self.candidates(descriptor.ring_key(), end, k) {
            let (d, s) = pair_distance_with(descriptor, &self.descriptors[j], self.config.search);
            if best.is_none_or(|b| d < b.1) {
                best = Some((j, d, s));
            }
        }
        best.map(|(j, d, s)| (j, d, shift_to_yaw(s)))
    }

    /// Loop query of stored frame `i` against `j < i - exclude_recent` (reference: 50
    /// excluded, [`CANDIDATES`] candidates): `(j, distance, yaw)`, or None when that
    /// database is empty or `i` is not stored.
    pub fn query(&self, i: usize, exclude_recent: usize, k: usize) -> Option<(usize, f64, f64)> {
        let descriptor = self.descriptors.get(i)?;
        let end = i.checked_sub(exclude_recent).filter(|&e| e > 0)?;
        self.query_descriptor(descriptor, end, k)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::Point;
    use rand::{Rng, SeedableRng, rngs::StdRng};

    /// Points at sector centres (several per occupied cell), rotated by `rot` sectors.
    fn scene(seed: u64, rot: usize) -> Vec<[f32; 3]> {
        let mut rng = StdRng::seed_from_u64(seed);
        let mut pts = Vec::new();
        for r in 0..RINGS {
            for s in 0..SECTORS {
                if rng.random::<f32>() < 0.4 {
                    continue;
                }
                let radius = (r as f64 + 0.5) * (MAX_RADIUS as f64 / RINGS as f64);
                let a = (s + rot) as f64 * SECTOR_ANGLE + 0.5 * SECTOR_ANGLE;
                for _ in 0..3 {
                    let z = rng.random_range(0.2f32..6.0);
                    pts.push([(radius * a.cos()) as f32, (radius * a.sin()) as f32, z]);
                }
            }
        }
        pts
    }

    #[test]
    fn binning_matches_reference() {
        // 1 m at 3 degrees: ring 0, sector 0; 79 m at 359 degrees: ring 19, sector 59;
        // 81 m is dropped. The cell keeps the largest height; empty cells are 0.
        let a =
            |deg: f64, r: f64, z: f32| [(r * deg.to_radians().cos()) as f32, (r * deg.to_radians().sin()) as f32, z];
        let sc = ScanContext::from_ground_points(
            [a(3.0, 1.0, 1.0), a(3.0, 1.0, 2.5), a(359.0, 79.0, 4.0), a(90.0, 81.0, 9.0)],
            MAX_RADIUS,
        );
        assert_eq!(sc.cell(0, 0), 2.5);
        assert_eq!(sc.cell(19, 59), 4.0);
        assert_eq!(sc.cells.iter().filter(|&&c| c != 0.0).count(), 2);
        assert!((sc.ring_key()[0] - 2.5 / 60.0).abs() < 1e-6);
    }

    #[test]
    fn rotation_by_sectors_is_found() {
        let base = ScanContext::from_ground_points(scene(1, 0), MAX_RADIUS);
        for m in [0, 1, 7, 30, 59] {
            let rotated = ScanContext::from_ground_points(scene(1, m), MAX_RADIUS);
            let (d, s) = pair_distance(&rotated, &base);
            assert!(d < 1e-6, "shift {m}: distance {d}");
            assert_eq!(s, m);
            assert!((shift_to_yaw(s) - shift_to_yaw(m)).abs() < 1e-12);
            let (d2, s2) = pair_distance_with(&rotated, &base, ShiftSearch::Reference { search_ratio: 0.1 });
            assert!(d2 < 1e-6 && s2 == m);
            let keys = rotated.ring_key().iter().zip(base.ring_key());
            assert!(keys.into_iter().all(|(a, b)| (a - b).abs() < 1e-5));
        }
        assert!((shift_to_yaw(45) + PI / 2.0).abs() < 1e-12);
        let other = ScanContext::from_ground_points(scene(2, 0), MAX_RADIUS);
        let (d, _) = pair_distance(&other, &base);
        assert!(d > 0.1, "different scenes: {d}");
        let empty = ScanContext::from_ground_points([], MAX_RADIUS);
        assert_eq!(pair_distance(&empty, &base).0, 1.0);
    }

    #[test]
    fn canonical_and_sensor_frames() {
        let cloud =
            PointCloud::from_points(scene(3, 0).into_iter().map(|[x, y, z]| Point::new(x, y, z - 1.73, 0.0)).collect());
        let canon = Canonical::of(crate::geom::GroundFrame { height: 1.73, ..Default::default() });
        let a = ScanContext::from_canonical(&cloud, &canon, MAX_RADIUS);
        let b = ScanContext::from_sensor(&cloud, 1.73, MAX_RADIUS);
        assert!(pair_distance(&a, &b).0 < 1e-6);
        let c = ScanContext::from_sensor(&cloud, REFERENCE_LIDAR_HEIGHT, MAX_RADIUS);
        assert!((c.cell(5, 5) - a.cell(5, 5)).abs() < 0.3);
    }

    /// The Python port keeps far points in the last ring, reads cells below zero height as
    /// empty, and takes a voxel's centroid, where the C++ reference drops far points, keeps
    /// negative heights and takes the highest point.
    #[test]
    fn python_port_differs_from_the_reference_as_its_code_does() {
        let pts = [
            Point::new(100.0, 0.1, 1.0, 0.0), // beyond 80 m, ahead
            Point::new(10.1, 0.1, -3.0, 0.0), // ring 2, 1 m below zero height
            Point::new(30.1, 0.1, 1.05, 0.0), // ring 7: one voxel, heights 3.05 and 3.45
            Point::new(30.1, 0.1, 1.45, 0.0),
            Point::new(f32::NAN, 1.0, 1.0, 0.0), // skipped
        ];
        let cloud = PointCloud::from_points(pts.to_vec());
        let py = ScanContext::from_sensor_python(&cloud, REFERENCE_LIDAR_HEIGHT, MAX_RADIUS);
        let cpp = ScanContext::from_sensor(&cloud, REFERENCE_LIDAR_HEIGHT, MAX_RADIUS);
        assert!((py.cell(RINGS - 1, 0) - 3.0).abs() < 1e-5, "{}", py.cell(RINGS - 1, 0));
        assert_eq!(cpp.cell(RINGS - 1, 0), 0.0);
        assert_eq!(py.cell(2, 0), 0.0);
        assert!((cpp.cell(2, 0) + 1.0).abs() < 1e-5, "{}", cpp.cell(2, 0));
        assert!((py.cell(7, 0) - 3.25).abs() < 1e-4, "{}", py.cell(7, 0));
        assert!((cpp.cell(7, 0) - 3.45).abs() < 1e-5, "{}", cpp.cell(7, 0));
        let filled = (0..RINGS).flat_map(|r| (0..SECTORS).map(move |c| (r, c))).filter(|&(r, c)| py.cell(r, c) != 0.0);
        assert_eq!(filled.count(), 2, "only the far and the voxel cells");
    }

    /// Each of the port's differences switched on alone does only what it names.
    #[test]
    fn port_differences_switch_on_one_by_one() {
        let pts = [
            Point::new(100.0, 0.1, 1.0, 0.0), // beyond 80 m
            Point::new(10.1, 0.1, -3.0, 0.0), // below zero height
            Point::new(30.1, 0.1, 1.05, 0.0), // one voxel: 3.05 and 3.45 m
            Point::new(30.1, 0.1, 1.45, 0.0),
        ];
        let cloud = PointCloud::from_points(pts.to_vec());
        let with = |port| ScanContext::from_sensor_with(&cloud, REFERENCE_LIDAR_HEIGHT, MAX_RADIUS, port);
        let none = PortDifferences::NONE;
        let far = with(PortDifferences { far_in_last_ring: true, ..none });
        let zero = with(PortDifferences { heights_from_zero: true, ..none });
        let voxels = with(PortDifferences { voxels: true, ..none });
        assert!((far.cell(RINGS - 1, 0) - 3.0).abs() < 1e-5 && (far.cell(2, 0) + 1.0).abs() < 1e-5);
        assert!(zero.cell(RINGS - 1, 0) == 0.0 && zero.cell(2, 0) == 0.0 && (zero.cell(7, 0) - 3.45).abs() < 1e-5);
        assert!((voxels.cell(7, 0) - 3.25).abs() < 1e-4 && voxels.cell(RINGS - 1, 0) == 0.0);
    }

    #[test]
    fn database_excludes_recent_and_finds_the_revisit() {
        let mut db = ScanContextDb::default();
        for k in 0..60u64 {
            let pts = match k {
                // Frame 3 is scene 55 again (unrotated); 59 is scene 55 rotated by 5 sectors.
                3 => scene(55, 0),
                59 => scene(55, 5),
                _ => scene(100 + k, 0),
            };
            assert_eq!(db.add(ScanContext::from_ground_points(pts, MAX_RADIUS)), k as usize);
        }
        let (j, d, yaw) = db.query(59, EXCLUDE_RECENT, CANDIDATES).unwrap();
        assert_eq!(j, 3);
        assert!(d < 1e-6);
        assert!((yaw - 5.0 * SECTOR_ANGLE).abs() < 1e-12);
        // Frame 3 is outside the database of frame 52 (j < 2).
        assert!(db.query(52, EXCLUDE_RECENT, CANDIDATES).unwrap().0 < 2);
        assert_eq!(db.query(50, EXCLUDE_RECENT, CANDIDATES), None);
        assert_eq!(db.query(60, 0, CANDIDATES), None);
    }

    #[test]
    fn block_index_matches_brute_force() {
        let mut rng = StdRng::seed_from_u64(9);
        let mut db = ScanContextDb::default();
        for k in 0..1100 {
            let mut cells = [[0.0f32; SECTORS]; RINGS];
            if k % 3 != 0 {
                // Every third descriptor is empty: many identical (all-zero) ring keys.
                for row in &mut cells {
                    for c in row.iter_mut() {
                        *c = if rng.random::<f32>() < 0.5 { 0.0 } else { rng.random_range(0.0..5.0) };
                    }
                }
            }
            db.add(ScanContext::from_cells(&cells));
        }
        let query = ScanContext::from_cells(&[[1.0; SECTORS]; RINGS]);
        for end in [0, 5, 511, 512, 700, 1024, 1100] {
            let got = db.candidates(query.ring_key(), end, 10);
            let mut brute: Vec<(f32, usize)> = (0..end)
                .map(|j| {
                    (
                        query
                            .ring_key()
                            .iter()
                            .zip(db.get(j).unwrap().ring_key())
                            .map(|(a, b)| (a - b) * (a - b))
                            .sum(),
                        j,
                    )
                })
                .collect();
            brute.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            let want: Vec<usize> = brute.into_iter().take(10).map(|(_, j)| j).collect();
            assert_eq!(got, want, "end {end}");
        }
    }
}
