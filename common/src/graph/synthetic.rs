//! Synthetic swarms with a known answer, for the tests and the benchmark: robots flying
//! laps of a square street with drifting odometry, and the true loops where two of them
//! pass the same spot.

use nalgebra::{Isometry3, Translation3, UnitQuaternion};

use super::{GraphConfig, Loop, Node, NodeId, PoseGraph, Sigma};

/// Side of the square street (m) and the distance between keyframes along it (m).
const SIDE_M: f64 = 40.0;
const STEP_M: f64 = 2.0;

/// `n` keyframe poses along laps of the square street, starting `start` metres along it.
pub fn square(n: usize, start: f64) -> Vec<Isometry3<f64>> {
    (0..n)
        .map(|k| {
            let s = (start + k as f64 * STEP_M) % (4.0 * SIDE_M);
            let (side, along) = ((s / SIDE_M) as usize, s % SIDE_M);
            let (x, y) = [(along, 0.0), (SIDE_M, along), (SIDE_M - along, SIDE_M), (0.0, SIDE_M - along)][side];
            let yaw = side as f64 * std::f64::consts::FRAC_PI_2;
            Isometry3::from_parts(Translation3::new(x, y, 5.0), UnitQuaternion::from_euler_angles(0.0, 0.0, yaw))
        })
        .collect()
}

/// Odometry of `truth` with a scale error and a yaw drift per metre, from the true start.
pub fn drifting(truth: &[Isometry3<f64>], scale: f64, yaw_per_m: f64) -> Vec<Isometry3<f64>> {
    let mut out = vec![truth[0]];
    for w in truth.windows(2) {
        let step = w[0].inverse() * w[1];
        let d = step.translation.vector.norm();
        let drifted = Isometry3::from_parts(
            Translation3::from(step.translation.vector * (1.0 + scale)),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_per_m * d) * step.rotation,
        );
        out.push(out[out.len() - 1] * drifted);
    }
    out
}

/// The step deviation the synthetic robots send.
pub fn step_sigma() -> Sigma {
    Sigma::isotropic(0.5f64.to_radians(), 0.05)
}

/// A graph of robots flying `truth[a]` with odometry drift `drift[a]` (scale, yaw rad/m).
pub fn graph_of(truth: &[Vec<Isometry3<f64>>], drift: &[(f64, f64)], cfg: GraphConfig) -> PoseGraph {
    let mut g = PoseGraph::new(cfg);
    for (a, (t, (scale, yaw))) in truth.iter().zip(drift).enumerate() {
        for (k, o) in drifting(t, *scale, *yaw).into_iter().enumerate() {
            let node = Node { odometry: o, step_sigma: step_sigma(), stamp: k as f64 };
            g.add_node(NodeId { agent: a as u32, seq: k as u64 }, node).expect("synthetic nodes are valid");
        }
    }
    g
}

/// The true loop between two keyframes of `truth`.
pub fn true_loop(truth: &[Vec<Isometry3<f64>>], query: NodeId, matched: NodeId) -> Loop {
    let pose = |id: NodeId| truth[id.agent as usize][id.seq as usize];
    Loop { query, matched, transform: pose(query).inverse() * pose(matched) }
}

/// `agents` robots of `nodes` keyframes each, robot `a` starting `a` quarter-laps along
/// the street, with drift growing with `a`, and a true loop to robot 0 every `every`
/// keyframes. Returns the graph and the truth.
pub fn square_swarm(agents: usize, nodes: usize, every: usize) -> (PoseGraph, Vec<Vec<Isometry3<f64>>>) {
    let truth: Vec<_> = (0..agents).map(|a| square(nodes, a as f64 * SIDE_M)).collect();
    let drift: Vec<_> = (0..agents).map(|a| (0.01 + 0.005 * a as f64, if a % 2 == 0 { 3e-4 } else { -3e-4 })).collect();
    let mut g = graph_of(&truth, &drift, GraphConfig::default());
    let lap = (4.0 * SIDE_M / STEP_M) as usize;
    for a in 1..agents {
        // Robot a's keyframe k is where robot 0's keyframe k + a * lap / 4 is.
        let offset = a * lap / 4;
        for k in (0..nodes.saturating_sub(offset)).step_by(every.max(1)) {
            let l = true_loop(
                &truth,
                NodeId { agent: a as u32, seq: k as u64 },
                NodeId { agent: 0, seq: (k + offset) as u64 },
            );
            g.add_loop(l).expect("synthetic loops name held keyframes");
        }
    }
    (g, truth)
}
