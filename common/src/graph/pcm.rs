//! Pairwise consistency maximisation (Mangelson et al., ICRA 2018; used for multi-robot
//! loops by DOOR-SLAM and Swarm-SLAM).
//!
//! Two loops between the same two agents, `Z1 = X_i^-1 X_j` and `Z2 = X_k^-1 X_l` (i, k on
//! one agent, j, l on the other, or all on one agent), close a cycle through the odometry
//! of both agents: `Z1 O_jl = O_ik Z2`. They are consistent when the cycle's error is small
//! against the loop noise plus the drift the odometry may have gathered along `i..k` and
//! `j..l` (a scale error growing with the distance L travelled, and a heading error whose
//! effect on positions grows with L^2). Loops close in time are checked tightly, loops far
//! apart loosely: odometry cannot check them better. The loops used are the largest set that are all consistent with each other (a
//! maximum clique of the consistency graph), and only if it holds at least
//! [`MIN_CONSISTENT`] loops: one loop alone cannot be checked.

use std::collections::BTreeMap;

use nalgebra::Isometry3;

use super::{GraphConfig, Loop, Node, NodeId};

/// Fewest mutually consistent loops between two agents that are used.
pub const MIN_CONSISTENT: usize = 2;

/// Recursion steps the clique search may take per agent pair before it keeps the best
/// clique found so far.
const CLIQUE_BUDGET: usize = 200_000;

/// Distance travelled along each agent's odometry up to each keyframe (m).
fn path_lengths(nodes: &BTreeMap<NodeId, Node>) -> BTreeMap<NodeId, f64> {
    let mut out: BTreeMap<NodeId, f64> = nodes.keys().map(|id| (*id, 0.0)).collect();
    for ((p, pn), (id, n)) in super::odometry_steps(nodes) {
        let step = (pn.odometry.translation.vector - n.odometry.translation.vector).norm();
        out.insert(id, out[&p] + step);
    }
    out
}

/// A loop oriented from the lower agent's keyframe to the higher's.
#[derive(Clone, Copy)]
struct Oriented {
    a: NodeId,
    b: NodeId,
    z: Isometry3<f64>,
}

fn oriented(l: &Loop) -> Oriented {
    if l.query.agent <= l.matched.agent {
        Oriented { a: l.query, b: l.matched, z: l.transform }
    } else {
        Oriented { a: l.matched, b: l.query, z: l.transform.inverse() }
    }
}

/// Squared Mahalanobis error of the cycle of two loops.
fn cycle_error(
    p: &Oriented,
    q: &Oriented,
    nodes: &BTreeMap<NodeId, Node>,
    lengths: &BTreeMap<NodeId, f64>,
    cfg: &GraphConfig,
) -> f64 {
    let odo = |from: NodeId, to: NodeId| nodes[&from].odometry.inverse() * nodes[&to].odometry;
    let e = (p.z * odo(p.b, q.b)).inverse() * (odo(p.a, q.a) * q.z);
    let travelled = (lengths[&p.a] - lengths[&q.a]).abs() + (lengths[&p.b] - lengths[&q.b]).abs();
    let mean = |v: &[f64; 3]| v.iter().sum::<f64>() / 3.0;
    // A heading error growing along the path moves positions by its integral: r L^2 / 2.
    let drift_t = cfg.drift_fraction * travelled + cfg.drift_rad_per_m * travelled * travelled / 2.0;
    let var_t = 2.0 * mean(&cfg.loop_sigma.trans).powi(2) + drift_t.powi(2);
    let var_r = 2.0 * mean(&cfg.loop_sigma.rot).powi(2) + (cfg.drift_rad_per_m * travelled).powi(2);
    e.translation.vector.norm_squared() / var_t + e.rotation.angle().powi(2) / var_r
}

/// Which loops to use: per pair of agents, the largest mutually consistent set (if it has
/// at least [`MIN_CONSISTENT`] loops).
pub fn consistent_loops(nodes: &BTreeMap<NodeId, Node>, loops: &[Loop], cfg: &GraphConfig) -> Vec<bool> {
    let lengths = path_lengths(nodes);
    let mut pairs: BTreeMap<(u32, u32), Vec<usize>> = BTreeMap::new();
    for (k, l) in loops.iter().enumerate() {
        let o = oriented(l);
        pairs.entry((o.a.agent, o.b.agent)).or_default().push(k);
    }
    let mut accepted = vec![false; loops.len()];
    for members in pairs.values() {
        let ls: Vec<Oriented> = members.iter().map(|k| oriented(&loops[*k])).collect();
        let n = ls.len();
        let mut adjacent = vec![vec![false; n]; n];
        for i in 0..n {
            for j in i + 1..n {
                let ok = cycle_error(&ls[i], &ls[j], nodes, &lengths, cfg) <= cfg.consistency_chi2;
                adjacent[i][j] = ok;
                adjacent[j][i] = ok;
            }
        }
        let clique = maximum_clique(&adjacent, CLIQUE_BUDGET);
        if clique.len() >= MIN_CONSISTENT {
            for i in clique {
                accepted[members[i]] = true;
            }
        }
    }
    accepted
}

/// A largest clique of the graph (Bron-Kerbosch with pivoting), or the largest found within
/// `budget` recursion steps. Ties go to the clique found first (lowest vertices).
pub fn maximum_clique(adjacent: &[Vec<bool>], budget: usize) -> Vec<usize> {
    struct Search<'a> {
        adjacent: &'a [Vec<bool>],
        best: Vec<usize>,
        steps: usize,
        budget: usize,
    }
    impl Search<'_> {
        fn expand(&mut self, r: &mut Vec<usize>, p: Vec<usize>, x: Vec<usize>) {
            self.steps += 1;
            if p.is_empty() && x.is_empty() {
                if r.len() > self.best.len() {
                    self.best = r.clone();
                }
                return;
            }
            // A branch that cannot beat the best, or a spent budget, ends here.
            if r.len() + p.len() <= self.best.len() || self.steps > self.budget {
                return;
            }
            let adj = self.adjacent;
            let pivot = *p.iter().chain(&x).max_by_key(|u| p.iter().filter(|v| adj[**u][**v]).count()).unwrap_or(&p[0]);
            let mut p = p;
            let mut x = x;
            for v in p.clone().into_iter().filter(|v| !adj[pivot][*v]) {
                r.push(v);
                let np = p.iter().copied().filter(|u| adj[v][*u]).collect();
                let nx = x.iter().copied().filter(|u| adj[v][*u]).collect();
                self.expand(r, np, nx);
                r.pop();
                p.retain(|u| *u != v);
                x.push(v);
            }
        }
    }
    let mut s = Search { adjacent, best: Vec::new(), steps: 0, budget };
    s.expand(&mut Vec::new(), (0..adjacent.len()).collect(), Vec::new());
    s.best.sort_unstable();
    s.best
}

#[cfg(test)]
mod tests {
    use super::*;

    fn graph(n: usize, edges: &[(usize, usize)]) -> Vec<Vec<bool>> {
        let mut a = vec![vec![false; n]; n];
        for &(i, j) in edges {
            a[i][j] = true;
            a[j][i] = true;
        }
        a
    }

    /// The largest clique is found, not the first maximal one.
    #[test]
    fn finds_the_largest_clique() {
        // {0, 1} is maximal; {2, 3, 4, 5} is the largest.
        let a = graph(6, &[(0, 1), (1, 2), (2, 3), (2, 4), (2, 5), (3, 4), (3, 5), (4, 5)]);
        assert_eq!(maximum_clique(&a, usize::MAX), vec![2, 3, 4, 5]);
    }

    /// Without edges the answer is one vertex, and without vertices it is empty.
    #[test]
    fn degenerate_graphs() {
        assert_eq!(maximum_clique(&graph(3, &[]), usize::MAX).len(), 1);
        assert!(maximum_clique(&[], usize::MAX).is_empty());
    }
}
