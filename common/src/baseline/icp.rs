//! Point-to-plane ICP on raw point clouds (kiddo + nalgebra): the registration baseline that
//! needs the full scans, started from the identity as in the paper's comparison.
//!
//! Both clouds are voxel-downsampled; the target's normals come from the principal axes of
//! its nearest neighbours. Each iteration pairs every source point with its nearest target
//! point within the correspondence distance and solves the linearised point-to-plane
//! problem (small-angle rotation) for a 6-DOF update.

use std::collections::HashMap;
use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Isometry3, Matrix6, Point3, Rotation3, Translation3, UnitQuaternion, Vector3, Vector6};

use crate::cloud::PointCloud;

/// ICP settings.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct IcpConfig {
    /// Voxel edge of the downsampling (metres).
    pub voxel: f32,
    /// Largest correspondence distance (metres).
    pub max_correspondence: f32,
    /// Neighbours for a normal.
    pub normal_neighbours: usize,
    /// Most iterations.
    pub iterations: usize,
    /// Stop when an update moves less than this (metres or radians).
    pub tolerance: f64,
}

impl Default for IcpConfig {
    fn default() -> Self {
        Self { voxel: 0.75, max_correspondence: 2.0, normal_neighbours: 10, iterations: 50, tolerance: 1e-5 }
    }
}

/// The result of an ICP run.
#[derive(Clone, Copy, Debug)]
pub struct IcpResult {
    /// `T_target_source`.
    pub transform: Isometry3<f64>,
    /// Iterations run.
    pub iterations: usize,
    /// Correspondences of the last iteration.
    pub correspondences: usize,
}

/// One point per occupied voxel (the centroid of its points).
pub fn voxel_downsample(cloud: &PointCloud, voxel: f32) -> Vec<[f32; 3]> {
    let mut cells: HashMap<[i32; 3], ([f32; 3], u32)> = HashMap::new();
    for p in &cloud.points {
        let key = [(p.x / voxel).floor() as i32, (p.y / voxel).floor() as i32, (p.z / voxel).floor() as i32];
        let e = cells.entry(key).or_insert(([0.0; 3], 0));
        e.0[0] += p.x;
        e.0[1] += p.y;
        e.0[2] += p.z;
        e.1 += 1;
    }
    let mut out: Vec<([i32; 3], [f32; 3])> =
        cells.into_iter().map(|(k, (s, n))| (k, [s[0] / n as f32, s[1] / n as f32, s[2] / n as f32])).collect();
    // Deterministic order, whatever the hash map did.
    out.sort_by_key(|(k, _)| *k);
    out.into_iter().map(|(_, p)| p).collect()
}

/// Unit normals of `points` from the smallest principal axis of their neighbourhoods.
fn normals(points: &[[f32; 3]], tree: &ImmutableKdTree<f32, 3>, k: usize) -> Vec<Vector3<f64>> {
    let k = NonZeroUsize::new(k.max(3)).expect("k >= 3");
    points
        .iter()
        .map(|p| {
            let nn = tree.query(p).nearest_n::<SquaredEuclidean<f32>>(k).execute();
            let pts: Vec<Vector3<f64>> = nn
                .iter()
                .map(|r| {
                    let q = points[r.item as usize];
                    Vector3::new(q[0] as f64, q[1] as f64, q[2] as f64)
                })
                .collect();
            let mean = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
            let cov = pts.iter().map(|q| (q - mean) * (q - mean).transpose()).sum::<nalgebra::Matrix3<f64>>();
            let eig = cov.symmetric_eigen();
            let (i, _) = eig.eigenvalues.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1)).expect("3 eigenvalues");
            eig.eigenvectors.column(i).normalize()
        })
        .collect()
}

/// Point-to-plane ICP of `source` onto `target` starting from `initial`; `None` if a cloud
/// has too few points or the problem is degenerate from the start.
pub fn icp(source: &PointCloud, target: &PointCloud, initial: Isometry3<f64>, cfg: &IcpConfig) -> Option<IcpResult> {
    let src = voxel_downsample(source, cfg.voxel);
    let tgt = voxel_downsample(target, cfg.voxel);
    if src.len() < 10 || tgt.len() < cfg.normal_neighbours.max(3) {
        return None;
    }
    let tree = ImmutableKdTree::<f32, 3>::new_from_slice(&tgt).ok()?;
    let tn = normals(&tgt, &tree, cfg.normal_neighbours);
    let max_sq = cfg.max_correspondence * cfg.max_correspondence;
    let mut t = initial;
    let mut result = IcpResult { transform: t, iterations: 0, correspondences: 0 };
    for it in 1..=cfg.iterations {
        let mut h = Matrix6::<f64>::zeros();
        let mut g = Vector6::<f64>::zeros();
        let mut n = 0;
        for p in &src {
            let q = t * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            let nn = tree.query(&[q.x as f32, q.y as f32, q.z as f32]).nearest_one::<SquaredEuclidean<f32>>().execute();
            if nn.distance > max_sq {
                continue;
            }
            let m = tgt[nn.item as usize];
            let normal = tn[nn.item as usize];
            let r = (q.coords - Vector3::new(m[0] as f64, m[1] as f64, m[2] as f64)).dot(&normal);
            let c = q.coords.cross(&normal);
            let j = Vector6::new(c.x, c.y, c.z, normal.x, normal.y, normal.z);
            h += j * j.transpose();
            g += j * r;
            n += 1;
        }
        if n < 6 {
            return (it > 1).then_some(result);
        }
        let step = h.lu().solve(&(-g))?;
        let rot = Rotation3::new(Vector3::new(step[0], step[1], step[2]));
        let update = Isometry3::from_parts(
            Translation3::new(step[3], step[4], step[5]),
            UnitQuaternion::from_rotation_matrix(&rot),
        );
        t = update * t;
        result = IcpResult { transform: t, iterations: it, correspondences: n };
        if step.norm() < cfg.tolerance {
            break;
        }
    }
    Some(result)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::Point;

    /// A box room with a floor, walls and a pillar (planes in every direction).
    fn room() -> PointCloud {
        let mut pts = Vec::new();
        for a in 0..60 {
            for b in 0..30 {
                let (u, v) = (a as f32 * 0.5 - 15.0, b as f32 * 0.3);
                pts.push([u, -10.0, v]);
                pts.push([u, 12.0, v]);
                pts.push([-15.0, u * 0.7, v]);
                pts.push([15.0, u * 0.7, v]);
                pts.push([u, v * 2.0 - 9.0, 0.0]);
                pts.push([3.0 + 0.05 * v, 2.0 + u * 0.05, v]);
            }
        }
        PointCloud { points: pts.into_iter().map(|[x, y, z]| Point { x, y, z, intensity: 0.0 }).collect() }
    }

    /// ICP from the identity recovers a small rigid motion of a structured scene.
    #[test]
    fn recovers_small_motion() {
        let target = room();
        let truth = Isometry3::from_parts(
            Translation3::new(0.6, -0.4, 0.1),
            UnitQuaternion::from_euler_angles(0.01, -0.02, 0.08),
        );
        // source = truth^-1 * target, so truth maps source onto target.
        let inv = truth.inverse();
        let source = PointCloud {
            points: target
                .points
                .iter()
                .map(|p| {
                    let q = inv * Point3::new(p.x as f64, p.y as f64, p.z as f64);
                    Point { x: q.x as f32, y: q.y as f32, z: q.z as f32, intensity: 0.0 }
                })
                .collect(),
        };
        let r = icp(&source, &target, Isometry3::identity(), &IcpConfig::default()).unwrap();
        let (te, _, re) = crate::register::se3::errors(&r.transform, &truth);
        assert!(te < 0.05 && re < 0.2, "TE {te} RE {re} after {} iterations", r.iterations);
    }
}
