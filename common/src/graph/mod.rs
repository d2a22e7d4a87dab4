//! The swarm's pose graph: every agent's keyframes are nodes, each agent's odometry links
//! its keyframes in order, and the loops the broker found (within one robot or between
//! two) link keyframes across time and across robots. Optimising it turns drifting
//! odometry into corrected trajectories, and places every robot that has a loop to another
//! in one common frame.
//!
//! - Frames. A connected group of agents (linked by accepted loops) shares the frame of
//!   its lowest-numbered agent's odometry: that agent's first keyframe is held at its
//!   odometry pose. An agent with no loop to another stays in its own odometry frame.
//! - Wrong loops. Before each optimisation, the loops between each pair of agents (and of
//!   one agent with itself) go through pairwise consistency maximisation ([`pcm`], as in
//!   DOOR-SLAM and Swarm-SLAM): only the largest set of loops that agree with each other
//!   and the odometry is used, and those go in with a Cauchy kernel as a second guard.
//! - Solving. Levenberg-Marquardt on SE(3) with `factrs` ([`solve`]), warm-started from the
//!   previous solution, new keyframes placed by their odometry. Each agent's odometry
//!   scale is estimated with the poses (loops alone cannot see a constant scale error).
//!
//! Conventions: poses are sensor (LiDAR) to frame; a loop's `transform` is
//! `T_query_matched = X_query^-1 X_matched` (maps points of the matched scan into the query
//! scan's frame), as the broker's loop replies carry it.

pub mod ate;
mod condense;
pub mod io;
pub mod pcm;
mod solve;
pub mod synthetic;
mod thin;

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

/// A keyframe: agent and that agent's keyframe sequence number.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct NodeId {
    /// Agent.
    pub agent: u32,
    /// Keyframe sequence number of that agent.
    pub seq: u64,
}

/// Standard deviations of a relative pose: rotation (radians, about x, y, z) and
/// translation (metres, along x, y, z).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sigma {
    /// Rotation (rad).
    pub rot: [f64; 3],
    /// Translation (m).
    pub trans: [f64; 3],
}

impl Sigma {
    /// The same deviation on every axis.
    pub fn isotropic(rot: f64, trans: f64) -> Self {
        Self { rot: [rot; 3], trans: [trans; 3] }
    }

    fn is_valid(&self) -> bool {
        self.rot.iter().chain(&self.trans).all(|s| s.is_finite() && *s > 0.0)
    }
}

/// How uncertain a robot's odometry is: what an agent states about its odometry source,
/// turned into the deviation of each step it sends.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OdometryNoise {
    /// Translation error as a fraction of the distance travelled.
    pub drift_fraction: f64,
    /// Rotation error (degrees per 100 m travelled).
    pub drift_deg_per_100m: f64,
    /// Smallest translation deviation of a step (m).
    pub min_m: f64,
    /// Smallest rotation deviation of a step (degrees).
    pub min_deg: f64,
}

impl Default for OdometryNoise {
    /// The upper end of the drift `findernet-sim` gives its robots (1-3 %, 0.5-2 degrees per
    /// 100 m; see `sim/src/odometry.rs`).
    fn default() -> Self {
        Self { drift_fraction: 0.03, drift_deg_per_100m: 2.0, min_m: 0.02, min_deg: 0.1 }
    }
}

impl OdometryNoise {
    /// The deviation of an odometry step.
    pub fn step_sigma(&self, step: &Isometry3<f64>) -> Sigma {
        let d = step.translation.vector.norm();
        let trans = (self.drift_fraction * d).max(self.min_m);
        let rot = (self.drift_deg_per_100m / 100.0 * d).max(self.min_deg).to_radians();
        Sigma::isotropic(rot, trans)
    }
}

/// What the graph does with its loops and how hard it solves.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GraphConfig {
    /// Deviation of a loop's transform.
    pub loop_sigma: Sigma,
    /// Odometry drift the consistency check allows: translation, as a fraction of the
    /// distance travelled between the two loops' keyframes.
    pub drift_fraction: f64,
    /// Rotation drift the consistency check allows (radians per metre travelled).
    pub drift_rad_per_m: f64,
    /// Two loops agree when their cycle's squared Mahalanobis error is under this
    /// (chi-square, 6 degrees of freedom: 16.8 is the 99 % quantile).
    pub consistency_chi2: f64,
    /// The loops between two agents (or of one agent with itself) are used once their
    /// consistent set holds two loops at least this far apart (m of travel on both agents):
    /// two separate revisits, not one pass past a look-alike place.
    pub min_loop_separation_m: f64,
    /// Scale of the Cauchy kernel on loop factors (in standard deviations).
    pub cauchy_scale: f64,
    /// Levenberg-Marquardt iterations per optimisation at most.
    pub max_iterations: usize,
    /// Deviation of the prior that holds each agent's odometry scale near 1 (a fraction);
    /// 0 trusts every odometry's scale and estimates none.
    pub odometry_scale_sigma: f64,
    /// Solve only the keyframes loops touch (and each agent's first and last), with each
    /// odometry chain between them as one measurement, and put the others back along the
    /// chain ([`condense`]); false solves every keyframe (slower, the reference the
    /// condensed solve is checked against).
    pub condense_chains: bool,
    /// A loop whose two ends are both within this many metres of travel of a held loop's
    /// between the same agents, and that agrees with it, is left out of the graph: it says
    /// what that loop says ([`thin`]). 0 holds every loop. The default, 3 m, was chosen on
    /// the development world 5 (`findernet-sim swarm-map` with 0 to 8 m on one 5-minute
    /// swarm): 41 % of its loops left out and the mean ATE 0.208 m against 0.219 m with
    /// every loop; at 5 m it rose to 0.243 m.
    pub loop_spacing_m: f64,
}

impl Default for GraphConfig {
    fn default() -> Self {
        Self {
            loop_sigma: Sigma::isotropic(1.0f64.to_radians(), 0.2),
            drift_fraction: 0.05,
            drift_rad_per_m: 3.0f64.to_radians() / 100.0,
            consistency_chi2: 16.8,
            min_loop_separation_m: 20.0,
            cauchy_scale: 3.0,
            max_iterations: 30,
            odometry_scale_sigma: 0.05,
            condense_chains: true,
            loop_spacing_m: 3.0,
        }
    }
}

/// Why a node or loop was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GraphError {
    /// A pose or deviation has a NaN or infinite value, or a deviation is not positive.
    #[error("{0}: not finite, or a deviation that is not positive")]
    Invalid(&'static str),
    /// A loop names a keyframe the graph does not hold.
    #[error("loop from {from:?} to {to:?}: keyframe {missing:?} is not in the graph")]
    UnknownNode {
        /// Query keyframe.
        from: NodeId,
        /// Matched keyframe.
        to: NodeId,
        /// The one missing.
        missing: NodeId,
    },
    /// The linear system could not be solved.
    #[error("pose graph optimisation failed: {0}")]
    Solve(String),
}

/// A keyframe's odometry: its pose in its agent's odometry frame, and the deviation of the
/// step from the agent's previous keyframe.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Node {
    /// Pose in the agent's odometry frame.
    pub odometry: Isometry3<f64>,
    /// Deviation of the step from the previous keyframe of the agent.
    pub step_sigma: Sigma,
    /// Scan time (seconds, the agent's clock).
    pub stamp: f64,
}

/// A loop between two keyframes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Loop {
    /// Query keyframe.
    pub query: NodeId,
    /// Matched keyframe.
    pub matched: NodeId,
    /// `T_query_matched = X_query^-1 X_matched`.
    pub transform: Isometry3<f64>,
}

/// What one optimisation did.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Nodes.
    pub nodes: usize,
    /// Loops held.
    pub loops: usize,
    /// Loops used (the consistent sets).
    pub accepted: usize,
    /// LM iterations run.
    pub iterations: usize,
    /// Whether Levenberg-Marquardt's damping was needed: a cold start, or an update whose
    /// Gauss-Newton step did not lower the error.
    pub damped: bool,
    /// Groups of agents sharing a frame.
    pub groups: usize,
}

/// An agent's frame: which agent's odometry frame it is expressed in, and the transform
/// from its own odometry frame to that frame, at its latest keyframe.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AgentFrame {
    /// The agent whose odometry frame is the group's frame.
    pub reference: u32,
    /// `T_reference_agent`: maps the agent's odometry frame into the reference frame.
    pub transform: Isometry3<f64>,
}

/// The pose graph of a swarm.
#[derive(Clone, Debug, Default)]
pub struct PoseGraph {
    cfg: GraphConfig,
    nodes: BTreeMap<NodeId, Node>,
    loops: Vec<Loop>,
    accepted: Vec<bool>,
    estimate: BTreeMap<NodeId, Isometry3<f64>>,
    /// The reference agent of each agent at the last optimisation.
    reference: BTreeMap<u32, u32>,
    /// Each agent's odometry scale at the last optimisation (1 when not estimated).
    scale: BTreeMap<u32, f64>,
    /// The loop checks so far.
    consistency: pcm::Consistency,
    /// The held loops by where they are, to leave out the ones that repeat them.
    thinning: thin::Thinning,
}

/// Each agent's odometry steps: consecutive keyframes of one agent, in (agent, seq) order.
pub(crate) fn odometry_steps(
    nodes: &BTreeMap<NodeId, Node>,
) -> impl Iterator<Item = ((NodeId, &Node), (NodeId, &Node))> {
    nodes
        .iter()
        .zip(nodes.iter().skip(1))
        .filter(|((a, _), (b, _))| a.agent == b.agent)
        .map(|((a, an), (b, bn))| ((*a, an), (*b, bn)))
}

fn finite(p: &Isometry3<f64>) -> bool {
    p.translation.vector.iter().chain(p.rotation.coords.iter()).all(|v| v.is_finite())
}

impl PoseGraph {
    /// An empty graph.
    pub fn new(cfg: GraphConfig) -> Self {
        Self { cfg, ..Self::default() }
    }

    /// The settings.
    pub fn config(&self) -> &GraphConfig {
        &self.cfg
    }

    /// Add a keyframe with its odometry. A keyframe already held is left as it was.
    pub fn add_node(&mut self, id: NodeId, node: Node) -> Result<(), GraphError> {
        if !finite(&node.odometry) {
            return Err(GraphError::Invalid("odometry pose"));
        }
        if !node.step_sigma.is_valid() {
            return Err(GraphError::Invalid("odometry deviation"));
        }
        if let std::collections::btree_map::Entry::Vacant(e) = self.nodes.entry(id) {
            e.insert(node);
            self.thinning.node_added(&self.nodes, id);
        }
        Ok(())
    }

    /// Add a loop between two keyframes the graph holds; returns whether the graph holds it
    /// (false: it repeats a loop held, see [`GraphConfig::loop_spacing_m`]).
    pub fn add_loop(&mut self, l: Loop) -> Result<bool, GraphError> {
        if !finite(&l.transform) {
            return Err(GraphError::Invalid("loop transform"));
        }
        for id in [l.query, l.matched] {
            if !self.nodes.contains_key(&id) {
                return Err(GraphError::UnknownNode { from: l.query, to: l.matched, missing: id });
            }
        }
        if self.thinning.redundant(&self.nodes, &self.loops, &l, &self.cfg) {
            self.thinning.thinned += 1;
            return Ok(false);
        }
        self.thinning.hold(self.loops.len(), &l, self.cfg.loop_spacing_m);
        self.loops.push(l);
        self.accepted.push(false);
        Ok(true)
    }

    /// Keyframes held.
    pub fn len(&self) -> usize {
        self.nodes.len()
    }

    /// Whether the graph holds no keyframe.
    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    /// Loops left out because they repeat a loop held.
    pub fn thinned(&self) -> usize {
        self.thinning.thinned
    }

    /// The keyframes, in (agent, seq) order.
    pub fn nodes(&self) -> impl Iterator<Item = (NodeId, &Node)> {
        self.nodes.iter().map(|(id, n)| (*id, n))
    }

    /// Each agent's odometry steps (consecutive keyframes of one agent).
    pub fn steps(&self) -> impl Iterator<Item = ((NodeId, &Node), (NodeId, &Node))> {
        odometry_steps(&self.nodes)
    }

    /// The loops held, each with whether the last optimisation used it.
    pub fn loops(&self) -> impl Iterator<Item = (&Loop, bool)> {
        self.loops.iter().zip(self.accepted.iter().copied())
    }

    /// The agents, in order (one lookup per agent, not a walk over every keyframe).
    pub fn agents(&self) -> Vec<u32> {
        let mut out = Vec::new();
        let mut from = NodeId { agent: 0, seq: 0 };
        while let Some((id, _)) = self.nodes.range(from..).next() {
            out.push(id.agent);
            let Some(next) = id.agent.checked_add(1) else { break };
            from = NodeId { agent: next, seq: 0 };
        }
        out
    }

    /// An agent's latest keyframe and its pose (as [`PoseGraph::pose`] gives it).
    pub fn latest(&self, agent: u32) -> Option<(NodeId, Isometry3<f64>)> {
        let (id, _) = self.nodes.range(NodeId { agent, seq: 0 }..=NodeId { agent, seq: u64::MAX }).next_back()?;
        Some((*id, self.pose(*id)?))
    }

    /// The optimised pose of a keyframe in its group's frame. A keyframe added since the
    /// last optimisation follows its odometry from the agent's latest optimised keyframe
    /// before it (its odometry pose when there is none).
    pub fn pose(&self, id: NodeId) -> Option<Isometry3<f64>> {
        if let Some(p) = self.estimate.get(&id) {
            return Some(*p);
        }
        let node = self.nodes.get(&id)?;
        let before = self.estimate.range(NodeId { agent: id.agent, seq: 0 }..id).next_back();
        Some(match before {
            Some((prev, p)) => p * self.step(&self.nodes[prev], node, id.agent),
            None => node.odometry,
        })
    }

    /// An agent's odometry scale as the last optimisation estimated it (1 when it was not
    /// estimated): the true distance is this times the odometry's.
    pub fn scale(&self, agent: u32) -> f64 {
        self.scale.get(&agent).copied().unwrap_or(1.0)
    }

    /// The odometry step between two keyframes of `agent`, with its scale.
    fn step(&self, from: &Node, to: &Node, agent: u32) -> Isometry3<f64> {
        condense::scaled(&(from.odometry.inverse() * to.odometry), self.scale(agent))
    }

    /// An agent's keyframes in order, with their optimised poses.
    pub fn trajectory(&self, agent: u32) -> Vec<(NodeId, Isometry3<f64>)> {
        self.ids_of(agent).into_iter().filter_map(|id| self.pose(id).map(|p| (id, p))).collect()
    }

    /// An agent's frame in its group, at its latest keyframe (None for an agent with no
    /// keyframe).
    pub fn frame(&self, agent: u32) -> Option<AgentFrame> {
        let (last, pose) = self.latest(agent)?;
        let reference = self.reference.get(&agent).copied().unwrap_or(agent);
        Some(AgentFrame { reference, transform: pose * self.nodes[&last].odometry.inverse() })
    }

    /// Select the consistent loops, place new keyframes, and optimise to convergence.
    pub fn optimise(&mut self) -> Result<Summary, GraphError> {
        self.solve(false)
    }

    /// The incremental update after new keyframes and loops: as [`PoseGraph::optimise`], but
    /// from the last solution one Gauss-Newton step only (as iSAM2 updates; the next update
    /// goes on from there). When the step does not lower the error, one damped
    /// Levenberg-Marquardt step is tried instead, with at most five dampings, so an update
    /// never costs more than six linear solves. Without a last solution (the first update,
    /// or an agent that joined another's frame) it optimises to convergence.
    pub fn update(&mut self) -> Result<Summary, GraphError> {
        self.solve(true)
    }

    fn solve(&mut self, one_step: bool) -> Result<Summary, GraphError> {
        if self.nodes.is_empty() {
            return Ok(Summary::default());
        }
        self.accepted = self.consistency.update(&self.nodes, &self.loops, &self.cfg);
        let reference = self.groups();
        let warm = self.initialise(&reference);
        let budget = if one_step { 1 } else { self.cfg.max_iterations.max(1) };
        let solved = solve::optimise(self, &reference, warm.then_some(budget))?;
        self.estimate = solved.poses;
        self.scale = solved.scales;
        self.reference = reference;
        let groups = self.reference.iter().filter(|(a, r)| a == r).count();
        Ok(Summary {
            nodes: self.nodes.len(),
            loops: self.loops.len(),
            accepted: self.accepted.iter().filter(|a| **a).count(),
            iterations: solved.iterations,
            damped: solved.damped,
            groups,
        })
    }

    /// The accepted loops.
    pub(crate) fn accepted_loops(&self) -> impl Iterator<Item = &Loop> {
        self.loops.iter().zip(&self.accepted).filter(|(_, a)| **a).map(|(l, _)| l)
    }

    /// Each agent's reference agent: the lowest agent of its group (agents joined by an
    /// accepted loop).
    fn groups(&self) -> BTreeMap<u32, u32> {
        let agents = self.agents();
        let mut parent: BTreeMap<u32, u32> = agents.iter().map(|a| (*a, *a)).collect();
        fn root(parent: &BTreeMap<u32, u32>, mut a: u32) -> u32 {
            while parent[&a] != a {
                a = parent[&a];
            }
            a
        }
        for l in self.accepted_loops() {
            let (ra, rb) = (root(&parent, l.query.agent), root(&parent, l.matched.agent));
            let (lo, hi) = (ra.min(rb), ra.max(rb));
            parent.insert(hi, lo);
        }
        agents.iter().map(|a| (*a, root(&parent, *a))).collect()
    }

    /// An agent's keyframe ids, in order.
    pub(crate) fn ids_of(&self, agent: u32) -> Vec<NodeId> {
        self.nodes.range(NodeId { agent, seq: 0 }..=NodeId { agent, seq: u64::MAX }).map(|(id, _)| *id).collect()
    }

    /// Initial poses. A keyframe keeps its last estimate while its agent's reference stays
    /// the same. A reference agent starts at its odometry. An agent new to a group is
    /// placed through an accepted loop to an agent already placed. A new keyframe follows
    /// its odometry from its agent's previous keyframe.
    /// Returns whether the start is warm: every agent kept its frame since the last solve.
    fn initialise(&mut self, reference: &BTreeMap<u32, u32>) -> bool {
        let moved: BTreeSet<u32> =
            reference.iter().filter(|(a, r)| self.reference.get(a) != Some(r)).map(|(a, _)| *a).collect();
        self.estimate.retain(|id, _| !moved.contains(&id.agent));
        // T_frame_odometry of each agent placed so far.
        let mut frames: BTreeMap<u32, Isometry3<f64>> = BTreeMap::new();
        for (&agent, &r) in reference {
            let first = self.ids_of(agent).into_iter().find(|id| self.estimate.contains_key(id));
            if let Some(id) = first {
                frames.insert(agent, self.estimate[&id] * self.nodes[&id].odometry.inverse());
            } else if agent == r {
                frames.insert(agent, Isometry3::identity());
            }
        }
        let mut changed = true;
        while changed {
            changed = false;
            for l in self.accepted_loops() {
                for (known, new, t) in [(l.query, l.matched, l.transform), (l.matched, l.query, l.transform.inverse())]
                {
                    if frames.contains_key(&new.agent) {
                        continue;
                    }
                    if let Some(frame) = frames.get(&known.agent) {
                        let known_pose =
                            self.estimate.get(&known).copied().unwrap_or(frame * self.nodes[&known].odometry);
                        frames.insert(new.agent, known_pose * t * self.nodes[&new].odometry.inverse());
                        changed = true;
                    }
                }
            }
        }
        for (agent, frame) in frames {
            let mut previous: Option<(NodeId, Isometry3<f64>)> = None;
            for id in self.ids_of(agent) {
                let pose = match (self.estimate.get(&id), previous) {
                    (Some(p), _) => *p,
                    (None, Some((prev, prev_pose))) => {
                        prev_pose * self.step(&self.nodes[&prev], &self.nodes[&id], agent)
                    }
                    (None, None) => frame * self.nodes[&id].odometry,
                };
                self.estimate.insert(id, pose);
                previous = Some((id, pose));
            }
        }
        moved.is_empty()
    }
}

#[cfg(test)]
mod tests;
