//! Ground-plane canonicalisation: remove a scan's roll and pitch so that the dominant ground
//! plane becomes `z = -ground_height` in a frame that keeps the sensor's yaw.
//!
//! Three stages, as in the paper plus the fine alignment MapClosures uses:
//! 1. **RANSAC plane** on a deterministic subsample of the points within `max_range`.
//!    A hypothesis must have the sensor above it and a normal within `max_tilt_deg` of the
//!    sensor's z axis; it is scored by its inliers minus the points lying well below it, so
//!    walls, car roofs and building tops lose to the lowest large surface: the ground.
//! 2. **Closed form**: roll and pitch from the plane normal (see [`crate::geom`]).
//! 3. **Gauss-Newton** on (roll, pitch, height) over the ground candidates near the coarse
//!    plane, with a Geman-McClure kernel so that kerbs, grass and small bumps do not pull it.
//!
//! Non-finite points are skipped. When no plane has enough support the result is
//! [`CanonError::NoGroundPlane`], never a guess.

use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::cloud::{Point, PointCloud};
use crate::geom::{GroundFrame, level_rotation, roll_pitch_from_up};

/// Parameters of the canonicaliser. The defaults suit spinning LiDARs on cars and quadrotors.
#[derive(Clone, Debug, PartialEq)]
pub struct CanonConfig {
    /// Points closer than this (metres) are ignored (vehicle body, propellers).
    pub min_range: f32,
    /// Points farther than this (metres) are ignored for the plane search.
    pub max_range: f32,
    /// Largest accepted angle between the ground normal and the sensor z axis (degrees).
    pub max_tilt_deg: f32,
    /// RANSAC hypotheses drawn.
    pub ransac_iterations: usize,
    /// While no hypothesis has `min_inliers`, RANSAC goes on drawing up to this many in all
    /// (a scan from high above sees a small share of ground: 5-15 % of its points at 20-30 m,
    /// where 300 triples often hold no all-ground one).
    pub ransac_max_iterations: usize,
    /// RANSAC inlier distance to the plane (metres).
    pub ransac_threshold: f32,
    /// Points used to score hypotheses (a deterministic subsample).
    pub ransac_points: usize,
    /// Points lower than this below a hypothesis (metres) count against it.
    pub below_margin: f32,
    /// Points used by the Gauss-Newton refinement (a deterministic subsample).
    pub refine_points: usize,
    /// Gauss-Newton iterations.
    pub refine_iterations: usize,
    /// Scale of the Geman-McClure kernel (metres).
    pub refine_kernel: f32,
    /// Fewest RANSAC inliers (on the scoring subsample) that count as a ground plane.
    pub min_inliers: usize,
    /// Lowest sensor height above the plane that is accepted (metres).
    pub min_height: f32,
    /// Seed of the hypothesis sampler; the result is a pure function of scan and config.
    pub seed: u64,
}

impl Default for CanonConfig {
    fn default() -> Self {
        Self {
            min_range: 1.0,
            max_range: 60.0,
            max_tilt_deg: 65.0,
            ransac_iterations: 300,
            ransac_max_iterations: 4000,
            ransac_threshold: 0.15,
            ransac_points: 3000,
            below_margin: 1.0,
            refine_points: 20_000,
            refine_iterations: 8,
            refine_kernel: 0.1,
            min_inliers: 100,
            min_height: 0.2,
            seed: 0x6a09_e667,
        }
    }
}

/// The canonical frame of one scan.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Canonical {
    /// Rotation from the sensor frame to the canonical frame (`Ry(pitch) * Rx(roll)`).
    #[serde(skip)]
    pub rotation: Rotation3<f64>,
    /// Roll, pitch and height of the sensor relative to the ground plane.
    #[serde(flatten)]
    pub ground: GroundFrame,
    /// Ground inliers of the refined plane among the refinement points.
    pub inliers: usize,
    /// Roll from the closed form on the RANSAC plane, before refinement (radians).
    pub coarse_roll: f64,
    /// Pitch from the closed form on the RANSAC plane, before refinement (radians).
    pub coarse_pitch: f64,
}

impl Canonical {
    /// The canonical frame of `ground` (no inlier counts; the closed form is the frame itself).
    pub fn of(ground: GroundFrame) -> Self {
        let GroundFrame { roll, pitch, .. } = ground;
        Self { rotation: ground.rotation(), ground, inliers: 0, coarse_roll: roll, coarse_pitch: pitch }
    }

    /// The "no roll/pitch canonicalisation" ablation: the sensor frame as it is, shifted by
    /// the ground height of `ground`.
    pub fn unlevelled(ground: GroundFrame) -> Self {
        Self::of(GroundFrame { roll: 0.0, pitch: 0.0, ..ground })
    }

    /// Map a sensor-frame point into the canonical frame with the ground at `z = 0`
    /// (so `z` is the height above the ground plane).
    pub fn to_ground_frame(&self, p: &Point) -> [f32; 3] {
        let v = self.rotation * Vector3::new(p.x as f64, p.y as f64, p.z as f64);
        [v.x as f32, v.y as f32, (v.z + self.ground.height) as f32]
    }

    /// The rotation as an f32 row-major 3x3 matrix (for tight loops).
    pub fn rotation_f32(&self) -> [[f32; 3]; 3] {
        let m = self.rotation.matrix();
        std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)] as f32))
    }
}

/// Why a scan could not be canonicalised.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CanonError {
    /// Too few finite points within range to look for a plane.
    #[error(
        "scan has {usable} finite points between {min_range} m and {max_range} m; at least {needed} are needed to look for a ground plane"
    )]
    TooFewPoints {
        /// Finite points within range.
        usable: usize,
        /// Points needed.
        needed: usize,
        /// Range window used (metres).
        min_range: f32,
        /// Range window used (metres).
        max_range: f32,
    },
    /// No plane below the sensor with enough support and an acceptable tilt.
    #[error(
        "no ground plane found: best candidate had {best_inliers} inliers (need {needed}) among {candidates} points; {hint}"
    )]
    NoGroundPlane {
        /// Inliers of the best admissible hypothesis.
        best_inliers: usize,
        /// Inliers needed.
        needed: usize,
        /// Points the hypotheses were scored on.
        candidates: usize,
        /// What to check.
        hint: &'static str,
    },
}

/// Canonicalise a scan with the default configuration.
pub fn canonicalise(cloud: &PointCloud) -> Result<Canonical, CanonError> {
    canonicalise_with(cloud, &CanonConfig::default())
}

/// Canonicalise a scan (see the module documentation for the method).
pub fn canonicalise_with(cloud: &PointCloud, cfg: &CanonConfig) -> Result<Canonical, CanonError> {
    let (r2min, r2max) = (cfg.min_range.powi(2), cfg.max_range.powi(2));
    let usable = |p: &&Point| {
        let r2 = p.x * p.x + p.y * p.y + p.z * p.z;
        p.is_finite() && r2 >= r2min && r2 <= r2max
    };
    let count = cloud.points.iter().filter(usable).count();
    let needed = cfg.min_inliers.max(3);
    if count < needed {
        return Err(CanonError::TooFewPoints {
            usable: count,
            needed,
            min_range: cfg.min_range,
            max_range: cfg.max_range,
        });
    }
    let score_pts = subsample(cloud.points.iter().filter(usable), count, cfg.ransac_points);
    let plane = ransac_plane(&score_pts, cfg)?;
    let (coarse_roll, coarse_pitch) = roll_pitch_from_up(&plane.normal);

    // Ground candidates for the refinement: near the coarse plane.
    let gate = (4.0 * cfg.ransac_threshold) as f64;
    let refine_src = subsample(cloud.points.iter().filter(usable), count, cfg.refine_points);
    let ground: Vec<Vector3<f64>> =
        refine_src.into_iter().filter(|p| (plane.normal.dot(p) + plane.offset).abs() < gate).collect();
    let (roll, pitch, h) = refine_gauss_newton(&ground, coarse_roll, coarse_pitch, plane.offset, cfg);
    let rotation = level_rotation(roll, pitch);
    let row = rotation.matrix().row(2).transpose();
    let thr = cfg.ransac_threshold as f64;
    let inliers = ground.iter().filter(|p| (row.dot(p) + h).abs() < thr).count();
    Ok(Canonical { rotation, ground: GroundFrame { roll, pitch, height: h }, inliers, coarse_roll, coarse_pitch })
}

/// A plane `normal . p + offset = 0` with a unit normal pointing towards the sensor side.
struct Plane {
    normal: Vector3<f64>,
    offset: f64,
}

/// Every k-th point so that at most `want` of `total` remain, as f64 vectors.
fn subsample<'a>(pts: impl Iterator<Item = &'a Point>, total: usize, want: usize) -> Vec<Vector3<f64>> {
    let step = total.div_ceil(want.max(1)).max(1);
    pts.step_by(step).map(|p| Vector3::new(p.x as f64, p.y as f64, p.z as f64)).collect()
}

fn ransac_plane(pts: &[Vector3<f64>], cfg: &CanonConfig) -> Result<Plane, CanonError> {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let cos_tilt = (cfg.max_tilt_deg as f64).to_radians().cos();
    let (thr, below) = (cfg.ransac_threshold as f64, cfg.below_margin as f64);
    let mut best: Option<(i64, usize, Plane)> = None;
    for it in 0..cfg.ransac_iterations.max(cfg.ransac_max_iterations) {
        if it >= cfg.ransac_iterations && best.as_ref().is_some_and(|(_, inl, _)| *inl >= cfg.min_inliers) {
            break;
        }
        let [a, b, c] = [0; 3].map(|_| pts[rng.random_range(0..pts.len())]);
        let n = (b - a).cross(&(c - a));
        let norm = n.norm();
        if norm < 1e-6 {
            continue;
        }
        let mut n = n / norm;
        let mut d = -n.dot(&a);
        if d < 0.0 {
            // Orient the normal towards the sensor (origin on the positive side).
            n = -n;
            d = -d;
        }
        if n.z < cos_tilt || d < cfg.min_height as f64 {
            continue;
        }
        let (mut inl, mut low) = (0usize, 0usize);
        for p in pts {
            let s = n.dot(p) + d;
            if s.abs() < thr {
                inl += 1;
            } else if s < -below {
                low += 1;
            }
        }
        let score = inl as i64 - 2 * low as i64;
        if best.as_ref().is_none_or(|(s, _, _)| score > *s) {
            best = Some((score, inl, Plane { normal: n, offset: d }));
        }
    }
    if let Some((score, inl, p)) = &best {
        tracing::debug!(score, inliers = inl, normal = ?p.normal.as_slice(), height = p.offset, points = pts.len(), "best ground hypothesis");
    }
    match best {
        Some((_, inl, plane)) if inl >= cfg.min_inliers => Ok(plane),
        other => Err(CanonError::NoGroundPlane {
            best_inliers: other.map_or(0, |(_, inl, _)| inl),
            needed: cfg.min_inliers,
            candidates: pts.len(),
            hint: "the scan may see no ground within range, or be tilted beyond max_tilt_deg",
        }),
    }
}

/// Gauss-Newton on (roll, pitch, height) minimising the robust height of ground points:
/// residual `r = n(roll, pitch) . p + h` with `n = (-sin p, sin r cos p, cos r cos p)`.
fn refine_gauss_newton(
    ground: &[Vector3<f64>],
    roll0: f64,
    pitch0: f64,
    h0: f64,
    cfg: &CanonConfig,
) -> (f64, f64, f64) {
    let (mut roll, mut pitch, mut h) = (roll0, pitch0, h0);
    if ground.len() < 3 {
        return (roll, pitch, h);
    }
    let k2 = (cfg.refine_kernel as f64).powi(2);
    for _ in 0..cfg.refine_iterations {
        let (sr, cr, sp, cp) = (roll.sin(), roll.cos(), pitch.sin(), pitch.cos());
        let mut jtj = Matrix3::<f64>::zeros();
        let mut jtr = Vector3::<f64>::zeros();
        for p in ground {
            let q = sr * p.y + cr * p.z;
            let r = -sp * p.x + cp * q + h;
            let j = Vector3::new(cp * (cr * p.y - sr * p.z), -cp * p.x - sp * q, 1.0);
            let w = (k2 / (k2 + r * r)).powi(2);
            jtj += w * j * j.transpose();
            jtr += w * r * j;
        }
        let Some(dx) = jtj.lu().solve(&(-jtr)) else {
            break;
        };
        roll += dx.x;
        pitch += dx.y;
        h += dx.z;
        if dx.norm() < 1e-9 {
            break;
        }
    }
    (roll, pitch, h)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A synthetic level scene around a sensor at `height`: a ground disc, a wall and a box,
    /// sampled on a regular pattern (rings, as a spinning LiDAR would).
    pub(crate) fn level_scene(height: f32) -> Vec<Point> {
        let mut pts = Vec::new();
        for ring in 1..60 {
            let r = ring as f32 * 0.5;
            let n = (r * 20.0) as usize;
            for k in 0..n {
                let a = k as f32 / n as f32 * std::f32::consts::TAU;
                pts.push(Point::new(r * a.cos(), r * a.sin(), -height, 0.5));
            }
        }
        // A wall 8 m away, 6 m high, and a 2 m box (a car).
        for i in 0..200 {
            for j in 0..30 {
                pts.push(Point::new(8.0, -10.0 + i as f32 * 0.1, -height + j as f32 * 0.2, 0.3));
            }
        }
        for i in 0..40 {
            for j in 0..20 {
                pts.push(Point::new(-5.0 + i as f32 * 0.1, 4.0 + j as f32 * 0.1, -height + 1.6, 0.3));
            }
        }
        pts
    }

    /// Rotate sensor-frame points as seen by a sensor with this roll and pitch.
    fn tilt(pts: &[Point], roll: f64, pitch: f64) -> PointCloud {
        let r_ws = Rotation3::from_euler_angles(roll, pitch, 0.3);
        let inv = r_ws.inverse() * Rotation3::from_euler_angles(0.0, 0.0, 0.3);
        PointCloud::from_points(
            pts.iter()
                .map(|p| {
                    let v = inv * Vector3::new(p.x as f64, p.y as f64, p.z as f64);
                    Point::new(v.x as f32, v.y as f32, v.z as f32, p.intensity)
                })
                .collect(),
        )
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        /// Roll, pitch and height of a tilted sensor over a scene with a wall and a box are
        /// recovered, for tilts up to 45 degrees and heights from a car to a quadrotor.
        #[test]
        fn recovers_tilt_and_height(roll in -0.78f64..0.78, pitch in -0.78f64..0.78, h in 1.0f32..12.0) {
            let cloud = tilt(&level_scene(h), roll, pitch);
            let c = canonicalise(&cloud).unwrap();
            prop_assert!((c.ground.roll - roll).abs() < 0.2f64.to_radians(), "roll {} vs {}", c.ground.roll, roll);
            prop_assert!((c.ground.pitch - pitch).abs() < 0.2f64.to_radians(), "pitch {} vs {}", c.ground.pitch, pitch);
            prop_assert!((c.ground.height - h as f64).abs() < 0.02, "height {} vs {}", c.ground.height, h);
        }
    }

    /// Every real KITTI scan in the shared data has its ground found, a tilt under 3 degrees
    /// and the HDL-64E mounting height (1.73 m nominal) within 1.5 to 2.0 m.
    #[test]
    fn real_kitti_scans_are_level_at_car_height() {
        let root = crate::cloud::real_data_dir();
        let mut checked = 0;
        for dir in ["kitti00_samples", "kitti_consecutive_patchwork"] {
            let mut files: Vec<_> = std::fs::read_dir(root.join(dir)).unwrap().map(|e| e.unwrap().path()).collect();
            files.sort();
            for f in files.iter().filter(|f| f.extension().is_some_and(|e| e == "bin")) {
                let scan = crate::cloud::read_cloud(f).unwrap();
                let c = canonicalise(&scan.cloud).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
                let tilt = (c.ground.roll.to_degrees().abs()).max(c.ground.pitch.to_degrees().abs());
                assert!(tilt < 3.0, "{}: tilt {tilt} deg", f.display());
                assert!((1.5..=2.0).contains(&c.ground.height), "{}: height {}", f.display(), c.ground.height);
                assert!(c.inliers > 1000, "{}: {} inliers", f.display(), c.inliers);
                checked += 1;
            }
        }
        assert_eq!(checked, 10, "4 samples of KITTI 00 and 6 consecutive scans");
    }

    /// From 25 m up, a tenth of the points on the ground and the rest scattered over roofs,
    /// trees and facades below the sensor: 300 triples rarely hold an all-ground one, so the
    /// RANSAC goes on until it has the ground (and a config stopping at 300 does not find it).
    #[test]
    fn finds_a_small_share_of_ground_from_high_above() {
        use rand::Rng;
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut pts: Vec<Point> = (0..300)
            .map(|_| Point::new(rng.random_range(-30.0..30.0), rng.random_range(-30.0..30.0), -25.0, 0.0))
            .collect();
        pts.extend((0..2700).map(|_| {
            Point::new(rng.random_range(-30.0..30.0), rng.random_range(-30.0..30.0), rng.random_range(-22.0..-2.0), 0.0)
        }));
        let cloud = tilt(&pts, 0.3, -0.2);
        let c = canonicalise(&cloud).unwrap();
        assert!(
            (c.ground.roll - 0.3).abs() < 0.2f64.to_radians() && (c.ground.pitch + 0.2).abs() < 0.2f64.to_radians()
        );
        assert!((c.ground.height - 25.0).abs() < 0.05, "height {}", c.ground.height);
        let short = CanonConfig { ransac_max_iterations: 300, ..CanonConfig::default() };
        assert!(matches!(canonicalise_with(&cloud, &short), Err(CanonError::NoGroundPlane { .. })));
    }

    #[test]
    fn ground_frame_puts_ground_at_zero() {
        let cloud = tilt(&level_scene(1.8), 0.2, -0.1);
        let c = canonicalise(&cloud).unwrap();
        let z: Vec<f32> = cloud.points[..100].iter().map(|p| c.to_ground_frame(p)[2]).collect();
        assert!(z.iter().all(|z| z.abs() < 0.01), "{z:?}");
    }

    #[test]
    fn empty_scan_is_an_error() {
        let err = canonicalise(&PointCloud::default()).unwrap_err();
        assert!(matches!(err, CanonError::TooFewPoints { usable: 0, .. }), "{err}");
    }

    #[test]
    fn nan_points_are_skipped() {
        let mut pts = level_scene(1.7);
        for p in pts.iter_mut().step_by(3) {
            p.z = f32::NAN;
        }
        let c = canonicalise(&PointCloud::from_points(pts)).unwrap();
        assert!((c.ground.height - 1.7).abs() < 0.02);
    }

    #[test]
    fn scan_without_ground_is_an_error() {
        // Only a vertical wall: every plane hypothesis is too steep.
        let pts: Vec<Point> = (0..5000)
            .map(|i| Point::new(6.0, (i % 100) as f32 * 0.1 - 5.0, (i / 100) as f32 * 0.1 - 2.0, 0.0))
            .collect();
        let err = canonicalise(&PointCloud::from_points(pts)).unwrap_err();
        assert!(matches!(err, CanonError::NoGroundPlane { .. }), "{err}");
        assert!(err.to_string().contains("no ground plane"));
    }
}
