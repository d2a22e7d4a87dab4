//! Loop thinning: a loop that repeats what a loop already held says is left out of the
//! graph. A swarm flying the same streets again and again finds a loop at almost every
//! keyframe, one after another along each pass (68 % of the keyframes of a 32 keyframes/s
//! soak). Neighbouring loops of one pass are nearly the same constraint, yet each adds a
//! keyframe the solver must keep and a row and column to its pair's consistency check,
//! whose cost grows with the square of the loops: at 10,566 loops an optimisation took
//! 2.4 s, at 40,689 13.6 s, and the map's memory grew to 1.2 GiB.
//!
//! A new loop is redundant when a held loop between the same two agents (in the same
//! direction) has both its ends within `loop_spacing_m` of travel of the new loop's ends on
//! each agent's odometry, and the two agree: their cycle passes the consistency check
//! ([`super::pcm`]). A loop that disagrees with its held neighbour is held, so a wrong loop
//! is never hidden behind a right one, nor a right one behind a wrong one: the consistency
//! check sees both. Another pass over the same place is another loop: its matched end is
//! far along the other agent's path.

use std::collections::{BTreeMap, HashMap};

use super::pcm::{self, Oriented};
use super::{GraphConfig, Loop, Node, NodeId};

/// The held loops by where their ends are on their agents' paths.
#[derive(Clone, Debug, Default)]
pub(crate) struct Thinning {
    /// Distance travelled along each agent's odometry up to each keyframe (m).
    path: BTreeMap<NodeId, f64>,
    /// `path` must be computed again: a keyframe came in before its agent's last.
    stale: bool,
    /// Indices of held loops by (lower agent, higher agent, cell of the lower agent's end,
    /// cell of the higher agent's end), cells `loop_spacing_m` wide.
    cells: HashMap<(u32, u32, i64, i64), Vec<usize>>,
    /// Loops left out so far.
    pub(crate) thinned: usize,
}

fn cell(length: f64, spacing: f64) -> i64 {
    (length / spacing).floor() as i64
}

impl Thinning {
    /// A keyframe new to `nodes` (already inserted).
    pub(crate) fn node_added(&mut self, nodes: &BTreeMap<NodeId, Node>, id: NodeId) {
        let last = NodeId { agent: id.agent, seq: u64::MAX };
        if self.stale || nodes.range(id..=last).nth(1).is_some() {
            self.stale = true;
            return;
        }
        let before = nodes.range(NodeId { agent: id.agent, seq: 0 }..id).next_back();
        let length = before.map_or(0.0, |(p, pn)| {
            self.path.get(p).copied().unwrap_or(0.0)
                + (pn.odometry.translation.vector - nodes[&id].odometry.translation.vector).norm()
        });
        self.path.insert(id, length);
    }

    /// Whether `l` repeats a loop of `held` (see the module's doc). Off with a spacing of 0.
    pub(crate) fn redundant(
        &mut self,
        nodes: &BTreeMap<NodeId, Node>,
        held: &[Loop],
        l: &Loop,
        cfg: &GraphConfig,
    ) -> bool {
        let s = cfg.loop_spacing_m;
        if s.is_nan() || s <= 0.0 {
            return false;
        }
        if self.stale {
            self.rebuild(nodes, held, s);
        }
        let o = pcm::oriented(l);
        let (la, lb) = (self.path[&o.a], self.path[&o.b]);
        let (ca, cb) = (cell(la, s), cell(lb, s));
        let near = |h: &Oriented| {
            let (da, db) = ((self.path[&h.a] - la).abs(), (self.path[&h.b] - lb).abs());
            da < s && db < s && pcm::cycle_error(h, &o, nodes, da + db, cfg) <= cfg.consistency_chi2
        };
        (-1..=1).any(|i| {
            (-1..=1).any(|j| {
                self.cells
                    .get(&(o.a.agent, o.b.agent, ca + i, cb + j))
                    .is_some_and(|ks| ks.iter().any(|k| near(&pcm::oriented(&held[*k]))))
            })
        })
    }

    /// Loop number `k` of the graph, `l`, is held.
    pub(crate) fn hold(&mut self, k: usize, l: &Loop, spacing: f64) {
        if spacing.is_nan() || spacing <= 0.0 || self.stale {
            return;
        }
        let o = pcm::oriented(l);
        let key = (o.a.agent, o.b.agent, cell(self.path[&o.a], spacing), cell(self.path[&o.b], spacing));
        self.cells.entry(key).or_default().push(k);
    }

    fn rebuild(&mut self, nodes: &BTreeMap<NodeId, Node>, held: &[Loop], spacing: f64) {
        self.path = pcm::path_lengths(nodes);
        self.stale = false;
        self.cells.clear();
        for (k, l) in held.iter().enumerate() {
            self.hold(k, l, spacing);
        }
    }
}
