//! The optimisation, with `factrs`: one SE(3) variable per keyframe, a tight prior on each
//! reference agent's first keyframe, a between factor per odometry step and per accepted
//! loop (loops with a Cauchy kernel), Levenberg-Marquardt from the initial poses.
//!
//! factrs has its own nalgebra; poses cross over as plain numbers.

use std::cell::Cell;
use std::collections::BTreeMap;
use std::rc::Rc;

use factrs::containers::{FactorBuilder, Graph, Values};
use factrs::core::assign_symbols;
use factrs::core::{BetweenResidual, GaussianNoise, LevenMarquardt, PriorResidual, SE3, SO3};
use factrs::linalg::Vector3 as FVector3;
use factrs::optimizers::{LevenParams, OptError, OptObserver};
use factrs::robust::Cauchy;
use factrs::traits::Optimizer;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use super::{GraphError, NodeId, PoseGraph, Sigma};

assign_symbols!(X: SE3);

/// Deviation of the prior that holds a group's frame (rad, m).
const ANCHOR_SIGMA: (f64, f64) = (1e-6, 1e-6);

fn to_factrs(p: &Isometry3<f64>) -> SE3 {
    let (q, t) = (p.rotation.coords, p.translation.vector);
    SE3::from_rot_trans(SO3::from_xyzw(q[0], q[1], q[2], q[3]), FVector3::new(t[0], t[1], t[2]))
}

fn from_factrs(p: &SE3) -> Isometry3<f64> {
    let (r, t) = (p.rot(), p.xyz());
    Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(r.w(), r.x(), r.y(), r.z())),
    )
}

/// factrs orders a pose's tangent rotation first, then translation.
fn noise(s: &Sigma) -> GaussianNoise<6> {
    GaussianNoise::<6>::from_diag_sigmas(s.rot[0], s.rot[1], s.rot[2], s.trans[0], s.trans[1], s.trans[2])
}

/// Counts the optimiser's steps.
struct Steps(Rc<Cell<usize>>);

impl OptObserver for Steps {
    fn on_step(&self, _values: &Values, step: i64) {
        self.0.set(step.max(0) as usize);
    }
}

/// Optimise `g` from its current estimate; returns the new estimate and the iterations run.
pub(super) fn optimise(
    g: &PoseGraph,
    reference: &BTreeMap<u32, u32>,
) -> Result<(BTreeMap<NodeId, Isometry3<f64>>, usize), GraphError> {
    let index: BTreeMap<NodeId, u32> = g.nodes.keys().enumerate().map(|(k, id)| (*id, k as u32)).collect();
    let mut values = Values::new();
    for (id, k) in &index {
        values.insert(X(*k), to_factrs(&g.estimate[id]));
    }
    let mut graph = Graph::new();
    for (&agent, &r) in reference {
        if agent != r {
            continue;
        }
        let Some((first, _)) = g.nodes.range(NodeId { agent, seq: 0 }..).next() else { continue };
        let anchor = to_factrs(&g.estimate[first]);
        let prior = GaussianNoise::<6>::from_split_sigma(ANCHOR_SIGMA.0, ANCHOR_SIGMA.1);
        graph.add_factor(FactorBuilder::<6>::new1(PriorResidual::new(anchor), X(index[first])).noise(prior).build());
    }
    for ((prev, prev_node), (id, node)) in g.steps() {
        let step = prev_node.odometry.inverse() * node.odometry;
        let f = FactorBuilder::<6>::new2(BetweenResidual::new(to_factrs(&step)), X(index[&prev]), X(index[&id]))
            .noise(noise(&node.step_sigma))
            .build();
        graph.add_factor(f);
    }
    for l in g.accepted_loops() {
        let f = FactorBuilder::<6>::new2(
            BetweenResidual::new(to_factrs(&l.transform)),
            X(index[&l.query]),
            X(index[&l.matched]),
        )
        .noise(noise(&g.cfg.loop_sigma))
        .robust(Cauchy::new(g.cfg.cauchy_scale))
        .build();
        graph.add_factor(f);
    }
    let mut params = LevenParams::default();
    params.base.max_iterations = g.cfg.max_iterations.max(1);
    let mut lm = LevenMarquardt::new(params, graph);
    let iterations = Rc::new(Cell::new(0usize));
    lm.observers_mut().add(Steps(iterations.clone()));
    let solved = match lm.optimize(values) {
        Ok(v) => v,
        // The iteration cap is a time budget: the values reached are the answer.
        Err(OptError::MaxIterations(v)) => v,
        Err(e) => return Err(GraphError::Solve(format!("{e:?}"))),
    };
    let estimate = index
        .iter()
        .map(|(id, k)| {
            let p: &SE3 = solved.get(X(*k)).ok_or_else(|| GraphError::Solve(format!("no value for {id:?}")))?;
            Ok((*id, from_factrs(p)))
        })
        .collect::<Result<BTreeMap<_, _>, GraphError>>()?;
    Ok((estimate, iterations.get()))
}
