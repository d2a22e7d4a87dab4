//! Pairwise consistency maximisation (Mangelson et al., ICRA 2018; used for multi-robot
//! loops by DOOR-SLAM and Swarm-SLAM).
//!
//! Two loops between the same two agents, `Z1 = X_i^-1 X_j` and `Z2 = X_k^-1 X_l` (i, k on
//! one agent, j, l on the other, or all on one agent), close a cycle through the odometry
//! of both agents: `Z1 O_jl = O_ik Z2`. They are consistent when the cycle's error is small
//! against the loop noise plus the drift the odometry may have gathered along `i..k` and
//! `j..l` (a scale error growing with the distance L travelled, and a heading error whose
//! effect on positions grows with L^2). Loops close in time are checked tightly, loops far
//! apart loosely: odometry cannot check them better. The loops used are the largest set
//! that are all consistent with each other (a maximum clique of the consistency graph), and
//! only if it holds at least [`MIN_CONSISTENT`] loops from two separate revisits: one loop
//! alone cannot be checked, and neither can a run of loops between consecutive keyframes
//! of one pass. A look-alike place (a repeated building) gives such a run, each loop
//! consistent with its neighbours by construction, so its agreement is no evidence; two
//! revisits at least `min_loop_separation_m` of travel apart on both agents are.

use std::collections::BTreeMap;

use nalgebra::Isometry3;

use super::{GraphConfig, Loop, Node, NodeId};

/// Fewest mutually consistent loops between two agents that are used.
pub const MIN_CONSISTENT: usize = 2;

/// Recursion steps the clique search may take per agent pair before it keeps the best
/// clique found so far.
const CLIQUE_BUDGET: usize = 200_000;

/// Distance travelled along each agent's odometry up to each keyframe (m).
pub(crate) fn path_lengths(nodes: &BTreeMap<NodeId, Node>) -> BTreeMap<NodeId, f64> {
    let mut out: BTreeMap<NodeId, f64> = nodes.keys().map(|id| (*id, 0.0)).collect();
    for ((p, pn), (id, n)) in super::odometry_steps(nodes) {
        let step = (pn.odometry.translation.vector - n.odometry.translation.vector).norm();
        out.insert(id, out[&p] + step);
    }
    out
}

/// A loop oriented from the lower agent's keyframe to the higher's.
#[derive(Clone, Copy)]
pub(crate) struct Oriented {
    pub(crate) a: NodeId,
    pub(crate) b: NodeId,
    z: Isometry3<f64>,
}

pub(crate) fn oriented(l: &Loop) -> Oriented {
    if l.query.agent <= l.matched.agent {
        Oriented { a: l.query, b: l.matched, z: l.transform }
    } else {
        Oriented { a: l.matched, b: l.query, z: l.transform.inverse() }
    }
}

/// Metres travelled between the ends of two loops, summed over both agents.
fn travelled(p: &Oriented, q: &Oriented, lengths: &BTreeMap<NodeId, f64>) -> f64 {
    (lengths[&p.a] - lengths[&q.a]).abs() + (lengths[&p.b] - lengths[&q.b]).abs()
}

/// Squared Mahalanobis error of the cycle of two loops whose ends are `travelled` metres
/// apart (summed over both agents).
pub(crate) fn cycle_error(
    p: &Oriented,
    q: &Oriented,
    nodes: &BTreeMap<NodeId, Node>,
    travelled: f64,
    cfg: &GraphConfig,
) -> f64 {
    let odo = |from: NodeId, to: NodeId| nodes[&from].odometry.inverse() * nodes[&to].odometry;
    let e = (p.z * odo(p.b, q.b)).inverse() * (odo(p.a, q.a) * q.z);
    let mean = |v: &[f64; 3]| v.iter().sum::<f64>() / 3.0;
    // A heading error growing along the path moves positions by its integral: r L^2 / 2.
    let drift_t = cfg.drift_fraction * travelled + cfg.drift_rad_per_m * travelled * travelled / 2.0;
    let var_t = 2.0 * mean(&cfg.loop_sigma.trans).powi(2) + drift_t.powi(2);
    let var_r = 2.0 * mean(&cfg.loop_sigma.rot).powi(2) + (cfg.drift_rad_per_m * travelled).powi(2);
    e.translation.vector.norm_squared() / var_t + e.rotation.angle().powi(2) / var_r
}

/// The loops of one pair of agents and which of them agree.
#[derive(Clone, Debug, Default)]
struct PairChecks {
    /// Indices into the graph's loops.
    members: Vec<usize>,
    /// `adjacent[i][j]`: members i and j are consistent.
    adjacent: Vec<Vec<bool>>,
    /// The members used, as the last update chose them (None: members came in since). A
    /// pair without new loops keeps its choice: the clique search is the costly part of
    /// an update, and most pairs have no new loop in a round.
    used: Option<Vec<usize>>,
}

/// The pairwise checks of every loop so far, kept between optimisations: a check depends
/// only on the two loops, the odometry between their keyframes and the settings, none of
/// which change, so each optimisation checks only the loops new since the last one
/// (a keyframe inserted before an agent's last one changes the distances travelled and
/// starts the checks over).
#[derive(Clone, Debug, Default)]
pub struct Consistency {
    /// Loops checked: a prefix of the graph's loop list.
    checked: usize,
    /// Each agent's last keyframe when last checked, and how many it had up to it.
    last: BTreeMap<u32, (NodeId, usize)>,
    pairs: BTreeMap<(u32, u32), PairChecks>,
}

impl Consistency {
    /// Which loops to use: per pair of agents, the largest mutually consistent set (if it
    /// has at least [`MIN_CONSISTENT`] loops from two revisits).
    pub fn update(&mut self, nodes: &BTreeMap<NodeId, Node>, loops: &[Loop], cfg: &GraphConfig) -> Vec<bool> {
        // Keyframes appended after each agent's last keep the distances travelled; a
        // keyframe inserted before it, or loops taken away, do not.
        let appended = self.last.iter().all(|(a, (id, count))| keyframes_up_to(nodes, *a, *id) == *count);
        if loops.len() < self.checked || !appended {
            *self = Self::default();
        }
        let lengths = path_lengths(nodes);
        for (k, l) in loops.iter().enumerate().skip(self.checked) {
            let o = oriented(l);
            let pair = self.pairs.entry((o.a.agent, o.b.agent)).or_default();
            let row: Vec<bool> = pair
                .members
                .iter()
                .map(|m| {
                    let p = oriented(&loops[*m]);
                    cycle_error(&p, &o, nodes, travelled(&p, &o, &lengths), cfg) <= cfg.consistency_chi2
                })
                .collect();
            for (r, ok) in pair.adjacent.iter_mut().zip(&row) {
                r.push(*ok);
            }
            pair.adjacent.push(row.into_iter().chain([false]).collect());
            pair.members.push(k);
            pair.used = None;
        }
        self.checked = loops.len();
        self.last = nodes.keys().map(|id| (id.agent, (*id, 0))).collect();
        for (a, (id, count)) in self.last.iter_mut() {
            *count = keyframes_up_to(nodes, *a, *id);
        }
        let mut accepted = vec![false; loops.len()];
        for pair in self.pairs.values_mut() {
            let used = pair.used.get_or_insert_with(|| {
                let ls: Vec<Oriented> = pair.members.iter().map(|k| oriented(&loops[*k])).collect();
                let clique = maximum_clique(&pair.adjacent, CLIQUE_BUDGET);
                let agreed =
                    clique.len() >= MIN_CONSISTENT && two_revisits(&clique, &ls, &lengths, cfg.min_loop_separation_m);
                if agreed { clique } else { Vec::new() }
            });
            for i in used.iter() {
                accepted[pair.members[*i]] = true;
            }
        }
        accepted
    }
}

/// Keyframes of `agent` up to and including `id`.
fn keyframes_up_to(nodes: &BTreeMap<NodeId, Node>, agent: u32, id: NodeId) -> usize {
    nodes.range(NodeId { agent, seq: 0 }..=id).count()
}

/// Which loops to use, checked from scratch (see [`Consistency::update`]).
pub fn consistent_loops(nodes: &BTreeMap<NodeId, Node>, loops: &[Loop], cfg: &GraphConfig) -> Vec<bool> {
    Consistency::default().update(nodes, loops, cfg)
}

/// Whether two loops of `clique` are at least `separation` metres of travel apart on both
/// of their agents.
fn two_revisits(clique: &[usize], ls: &[Oriented], lengths: &BTreeMap<NodeId, f64>, separation: f64) -> bool {
    let apart = |p: &Oriented, q: &Oriented| {
        (lengths[&p.a] - lengths[&q.a]).abs() >= separation && (lengths[&p.b] - lengths[&q.b]).abs() >= separation
    };
    clique.iter().enumerate().any(|(k, &i)| clique[k + 1..].iter().any(|&j| apart(&ls[i], &ls[j])))
}

/// A set of vertices as bits.
#[derive(Clone, PartialEq)]
struct Bits(Vec<u64>);

impl Bits {
    fn empty(n: usize) -> Self {
        Self(vec![0; n.div_ceil(64)])
    }
    fn full(n: usize) -> Self {
        let mut b = Self::empty(n);
        (0..n).for_each(|v| b.insert(v));
        b
    }
    fn insert(&mut self, v: usize) {
        self.0[v / 64] |= 1 << (v % 64);
    }
    fn remove(&mut self, v: usize) {
        self.0[v / 64] &= !(1 << (v % 64));
    }
    fn and(&self, o: &Self) -> Self {
        Self(self.0.iter().zip(&o.0).map(|(a, b)| a & b).collect())
    }
    fn and_not(&self, o: &Self) -> Self {
        Self(self.0.iter().zip(&o.0).map(|(a, b)| a & !b).collect())
    }
    fn common(&self, o: &Self) -> usize {
        self.0.iter().zip(&o.0).map(|(a, b)| (a & b).count_ones() as usize).sum()
    }
    fn count(&self) -> usize {
        self.0.iter().map(|w| w.count_ones() as usize).sum()
    }
    fn is_empty(&self) -> bool {
        self.0.iter().all(|w| *w == 0)
    }
    fn ones(&self) -> impl Iterator<Item = usize> + '_ {
        self.0.iter().enumerate().flat_map(|(k, w)| (0..64).filter(move |b| w >> b & 1 == 1).map(move |b| k * 64 + b))
    }
}

/// A largest clique of the graph (Bron-Kerbosch with pivoting, on bit sets), or the largest
/// found within `budget` recursion steps. Ties go to the clique found first (lowest
/// vertices).
pub fn maximum_clique(adjacent: &[Vec<bool>], budget: usize) -> Vec<usize> {
    struct Search {
        neighbours: Vec<Bits>,
        best: Vec<usize>,
        steps: usize,
        budget: usize,
    }
    impl Search {
        fn expand(&mut self, r: &mut Vec<usize>, mut p: Bits, mut x: Bits) {
            self.steps += 1;
            let candidates = p.count();
            if candidates == 0 && x.is_empty() {
                if r.len() > self.best.len() {
                    self.best = r.clone();
                }
                return;
            }
            // A branch that cannot beat the best, or a spent budget, ends here.
            if r.len() + candidates <= self.best.len() || self.steps > self.budget {
                return;
            }
            let pivot = p.ones().chain(x.ones()).max_by_key(|u| p.common(&self.neighbours[*u]));
            let Some(pivot) = pivot else { return };
            let branch: Vec<usize> = p.and_not(&self.neighbours[pivot]).ones().collect();
            for v in branch {
                r.push(v);
                let (np, nx) = (p.and(&self.neighbours[v]), x.and(&self.neighbours[v]));
                self.expand(r, np, nx);
                r.pop();
                p.remove(v);
                x.insert(v);
            }
        }
    }
    let n = adjacent.len();
    let neighbours = adjacent
        .iter()
        .map(|row| {
            let mut b = Bits::empty(n);
            row.iter().enumerate().filter(|(_, a)| **a).for_each(|(v, _)| b.insert(v));
            b
        })
        .collect();
    let mut s = Search { neighbours, best: Vec::new(), steps: 0, budget };
    s.expand(&mut Vec::new(), Bits::full(n), Bits::empty(n));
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

    /// The checks kept between optimisations give what checking from scratch gives: after
    /// new loops, after keyframes appended, and after a keyframe inserted before an agent's
    /// last one (which changes the distances travelled).
    #[test]
    fn kept_checks_match_checks_from_scratch() {
        use crate::graph::synthetic::{square, true_loop};
        let truth = vec![square(120, 0.0), square(120, 80.0)];
        let full =
            crate::graph::synthetic::graph_of(&truth, &[(0.03, 0.0004), (-0.02, -0.0003)], GraphConfig::default());
        let all: BTreeMap<NodeId, Node> = full.nodes().map(|(id, n)| (id, *n)).collect();
        let id = |agent, seq| NodeId { agent, seq };
        let mut loops: Vec<Loop> = Vec::new();
        let mut nodes: BTreeMap<NodeId, Node> =
            all.iter().filter(|(i, _)| i.seq < 60 && i.seq != 30).map(|(i, n)| (*i, *n)).collect();
        let cfg = GraphConfig::default();
        let mut kept = Consistency::default();
        let mut check = |nodes: &BTreeMap<NodeId, Node>, loops: &[Loop]| {
            assert_eq!(kept.update(nodes, loops, &cfg), consistent_loops(nodes, loops, &cfg));
        };
        for k in (0..20).step_by(4) {
            loops.push(true_loop(&truth, id(1, k), id(0, k + 40)));
            // A wrong one now and then.
            loops.push(Loop {
                transform: Isometry3::translation(9.0, 0.0, 0.0),
                ..true_loop(&truth, id(1, k + 1), id(0, k + 41))
            });
            check(&nodes, &loops);
        }
        nodes.extend(all.iter().filter(|(i, _)| i.seq >= 60).map(|(i, n)| (*i, *n)));
        loops.push(true_loop(&truth, id(1, 70), id(0, 110)));
        check(&nodes, &loops);
        nodes.insert(id(0, 30), all[&id(0, 30)]);
        loops.push(true_loop(&truth, id(1, 75), id(0, 115)));
        check(&nodes, &loops);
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
