//! Trajectories and graphs in the files other tools read: TUM trajectories (`evo_ape`,
//! `evo_traj`), the g2o pose-graph format (g2o, GTSAM's `readG2o`), and their readers.
//!
//! - TUM: one line per pose, `stamp x y z qx qy qz qw` (seconds, metres, unit quaternion).
//! - g2o: `VERTEX_SE3:QUAT id x y z qx qy qz qw` per keyframe (ids in (agent, seq) order),
//!   `EDGE_SE3:QUAT from to x y z qx qy qz qw` and the 21 upper-triangle entries of the
//!   information matrix (translation first, then rotation), and `FIX id` per frame anchor.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use super::{NodeId, PoseGraph, Sigma};

/// Why a trajectory or graph file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum GraphFileError {
    /// Reading or writing failed.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// A line is not what the format says.
    #[error("{path}:{line}: {what}")]
    Malformed {
        /// File.
        path: String,
        /// Line number (from 1).
        line: usize,
        /// What is wrong.
        what: String,
    },
}

fn pose_fields(p: &Isometry3<f64>) -> [f64; 7] {
    let (t, q) = (p.translation.vector, p.rotation.coords);
    [t[0], t[1], t[2], q[0], q[1], q[2], q[3]]
}

fn pose_of(v: &[f64]) -> Option<Isometry3<f64>> {
    let q = Quaternion::new(v[6], v[3], v[4], v[5]);
    (v.iter().all(|x| x.is_finite()) && q.norm() > 1e-9)
        .then(|| Isometry3::from_parts(Translation3::new(v[0], v[1], v[2]), UnitQuaternion::from_quaternion(q)))
}

/// A trajectory as KITTI text: the top 3 x 4 of each pose's matrix, row-major, one line per
/// pose and no stamps (`evo_ape kitti` pairs lines by their order).
pub fn kitti_text(poses: &[(f64, Isometry3<f64>)]) -> String {
    let mut s = String::new();
    for (_, p) in poses {
        let m = crate::cloud::poses::row_major(p).map(|v| format!("{v:.9}"));
        let _ = writeln!(s, "{}", m.join(" "));
    }
    s
}

/// Write a trajectory as KITTI text.
pub fn write_kitti(path: &Path, poses: &[(f64, Isometry3<f64>)]) -> Result<(), GraphFileError> {
    std::fs::write(path, kitti_text(poses))
        .map_err(|source| GraphFileError::Io { path: path.display().to_string(), source })
}

/// A trajectory as TUM text.
pub fn tum_text(poses: &[(f64, Isometry3<f64>)]) -> String {
    let mut s = String::new();
    for (stamp, p) in poses {
        let f = pose_fields(p);
        let _ = writeln!(
            s,
            "{stamp:.6} {:.6} {:.6} {:.6} {:.9} {:.9} {:.9} {:.9}",
            f[0], f[1], f[2], f[3], f[4], f[5], f[6]
        );
    }
    s
}

/// Write a TUM trajectory file.
pub fn write_tum(path: &Path, poses: &[(f64, Isometry3<f64>)]) -> Result<(), GraphFileError> {
    std::fs::write(path, tum_text(poses))
        .map_err(|e| GraphFileError::Io { path: path.display().to_string(), source: e })
}

fn numbers(path: &str, line: usize, fields: &[&str], want: usize) -> Result<Vec<f64>, GraphFileError> {
    let bad = |what: String| GraphFileError::Malformed { path: path.into(), line, what };
    if fields.len() != want {
        return Err(bad(format!("{} numbers, expected {want}", fields.len())));
    }
    fields.iter().map(|f| f.parse::<f64>().map_err(|_| bad(format!("not a number: {f:?}")))).collect()
}

/// Parse TUM text (`#` comments and blank lines skipped).
pub fn parse_tum(path: &str, text: &str) -> Result<Vec<(f64, Isometry3<f64>)>, GraphFileError> {
    let mut out = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let v = numbers(path, k + 1, &line.split_whitespace().collect::<Vec<_>>(), 8)?;
        let pose = pose_of(&v[1..]).ok_or_else(|| GraphFileError::Malformed {
            path: path.into(),
            line: k + 1,
            what: "not finite, or a zero quaternion".into(),
        })?;
        out.push((v[0], pose));
    }
    Ok(out)
}

/// The upper triangle of the diagonal information matrix of `s`, g2o's order (translation,
/// then rotation).
fn information(s: &Sigma) -> [f64; 21] {
    let diag = [s.trans[0], s.trans[1], s.trans[2], s.rot[0], s.rot[1], s.rot[2]].map(|d| 1.0 / (d * d));
    // Row-major upper triangle: row i holds columns i..6, the diagonal first.
    let mut out = [0.0; 21];
    let mut k = 0;
    for (i, d) in diag.iter().enumerate() {
        out[k] = *d;
        k += 6 - i;
    }
    out
}

/// The graph in g2o format: its current poses, odometry edges, the loops the last
/// optimisation used, and each group's anchor fixed.
pub fn g2o_text(g: &PoseGraph) -> String {
    let index: BTreeMap<NodeId, usize> = g.nodes().enumerate().map(|(k, (id, _))| (id, k)).collect();
    let mut s = String::new();
    let mut line = |tag: &str, ids: &[usize], p: &Isometry3<f64>, info: Option<[f64; 21]>| {
        let _ = write!(s, "{tag}");
        for id in ids {
            let _ = write!(s, " {id}");
        }
        for v in pose_fields(p) {
            let _ = write!(s, " {v:.9}");
        }
        for v in info.iter().flatten() {
            let _ = write!(s, " {v:.6}");
        }
        s.push('\n');
    };
    for (id, _) in g.nodes() {
        line("VERTEX_SE3:QUAT", &[index[&id]], &g.pose(id).unwrap_or_else(Isometry3::identity), None);
    }
    for ((p, pn), (id, n)) in g.steps() {
        let step = pn.odometry.inverse() * n.odometry;
        line("EDGE_SE3:QUAT", &[index[&p], index[&id]], &step, Some(information(&n.step_sigma)));
    }
    for (l, used) in g.loops() {
        if used {
            let ids = [index[&l.query], index[&l.matched]];
            line("EDGE_SE3:QUAT", &ids, &l.transform, Some(information(&g.config().loop_sigma)));
        }
    }
    for agent in g.agents() {
        let reference = g.frame(agent).map_or(agent, |f| f.reference);
        if reference == agent
            && let Some((first, _)) = g.trajectory(agent).first()
        {
            let _ = writeln!(s, "FIX {}", index[first]);
        }
    }
    s
}

/// A g2o file read back.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct G2o {
    /// Vertices by id.
    pub vertices: BTreeMap<usize, Isometry3<f64>>,
    /// Edges: from, to, measurement, information (upper triangle).
    pub edges: Vec<(usize, usize, Isometry3<f64>, [f64; 21])>,
    /// Fixed vertices.
    pub fixed: Vec<usize>,
}

/// Parse g2o text with SE(3) vertices and edges; an edge to an unknown vertex is an error.
pub fn parse_g2o(path: &str, text: &str) -> Result<G2o, GraphFileError> {
    let mut g = G2o::default();
    for (k, line) in text.lines().enumerate() {
        let f: Vec<&str> = line.split_whitespace().collect();
        let bad = |what: String| GraphFileError::Malformed { path: path.into(), line: k + 1, what };
        let id = |s: &str| s.parse::<usize>().map_err(|_| bad(format!("not a vertex id: {s:?}")));
        match f.first().copied() {
            None => {}
            Some("VERTEX_SE3:QUAT") if f.len() == 9 => {
                let p = pose_of(&numbers(path, k + 1, &f[2..], 7)?).ok_or_else(|| bad("bad pose".into()))?;
                g.vertices.insert(id(f[1])?, p);
            }
            Some("EDGE_SE3:QUAT") if f.len() == 31 => {
                let (a, b) = (id(f[1])?, id(f[2])?);
                if !g.vertices.contains_key(&a) || !g.vertices.contains_key(&b) {
                    return Err(bad(format!("edge {a}-{b} names a vertex not defined before it")));
                }
                let v = numbers(path, k + 1, &f[3..], 28)?;
                let p = pose_of(&v[..7]).ok_or_else(|| bad("bad pose".into()))?;
                g.edges.push((a, b, p, std::array::from_fn(|i| v[7 + i])));
            }
            Some("FIX") if f.len() == 2 => g.fixed.push(id(f[1])?),
            Some(tag) => return Err(bad(format!("{tag} with {} fields is not an SE(3) vertex, edge or FIX", f.len()))),
        }
    }
    Ok(g)
}
