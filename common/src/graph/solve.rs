//! The optimisation, with `factrs`: one SE(3) variable per keyframe, a tight prior on each
//! reference agent's first keyframe, a between factor per odometry step and per accepted
//! loop (loops with a Cauchy kernel), Levenberg-Marquardt from the initial poses.
//!
//! Each agent's odometry scale is a variable too (when `odometry_scale_sigma` is positive):
//! its steps' translations are multiplied by it, and a prior holds it near 1. A constant
//! scale error is what wheel and visual-inertial odometry have, and loops cannot see it on
//! their own: a uniformly scaled trajectory still closes every loop, up to the scale error
//! times the loop's few metres of offset. That residue, summed over many loops, and the
//! loops between agents with different scale errors are what pin it.
//!
//! factrs has its own nalgebra; poses cross over as plain numbers.

use std::cell::{Cell, RefCell};
use std::collections::BTreeMap;
use std::rc::Rc;

use factrs::containers::{FactorBuilder, Graph, Values};
use factrs::core::GaussNewton;
use factrs::core::assign_symbols;
use factrs::core::{BetweenResidual, GaussianNoise, LevenMarquardt, PriorResidual, SE3, SO3, VectorVar1};
use factrs::linalg::{Const, ForwardProp, Numeric, Vector3 as FVector3, VectorX};
use factrs::optimizers::{BaseOptParams, LevenParams, OptError, OptObserver};
use factrs::residuals::Residual3;
use factrs::robust::Cauchy;
use factrs::traits::Optimizer;
use factrs::traits::Variable;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use super::{GraphError, NodeId, PoseGraph, Sigma, condense};

assign_symbols!(X: SE3; S: VectorVar1);

/// An odometry step with its agent's scale: `r = (X_i * (R, s t)) ominus X_j`, for the
/// measured step `(R, t)`.
#[derive(Clone, Debug)]
struct ScaledStep {
    step: SE3,
}

#[factrs::mark]
impl Residual3 for ScaledStep {
    type Differ = ForwardProp<Const<13>>;
    type V1 = SE3;
    type V2 = SE3;
    type V3 = VectorVar1;
    type DimIn = Const<13>;
    type DimOut = Const<6>;

    fn residual3<T: Numeric>(&self, from: SE3<T>, to: SE3<T>, scale: VectorVar1<T>) -> VectorX<T> {
        let step = self.step.cast::<T>();
        let scaled = SE3::from_rot_trans(step.rot().clone(), step.xyz() * scale[0]);
        from.compose(&scaled).ominus(&to)
    }
}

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

/// What the optimiser has reached so far: its steps and the values after the last one.
#[derive(Default)]
struct Progress {
    steps: Cell<usize>,
    last: RefCell<Option<Values>>,
}

/// Watches an optimiser's steps ([`Progress`]).
struct Steps(Rc<Progress>);

impl OptObserver for Steps {
    fn on_step(&self, values: &Values, step: i64) {
        self.0.steps.set(step.max(0) as usize);
        *self.0.last.borrow_mut() = Some(values.clone());
    }
}

/// What one solve reached.
pub(super) struct Solution {
    /// Each keyframe's pose.
    pub poses: BTreeMap<NodeId, Isometry3<f64>>,
    /// Each agent's odometry scale (only with the scale estimated).
    pub scales: BTreeMap<u32, f64>,
    /// LM iterations run.
    pub iterations: usize,
    /// Whether Levenberg-Marquardt ran (a cold start, or a Gauss-Newton step that did not
    /// lower the error).
    pub damped: bool,
}

/// What one run of the optimiser reached.
struct Run {
    values: Values,
    /// Steps taken.
    steps: usize,
    /// Whether Levenberg-Marquardt ran.
    damped: bool,
}

/// The damping an incremental update's fallback may try in one Levenberg-Marquardt step:
/// 1e-10 (where factrs starts), 1e-7, 1e-4, 0.1 and 100 times the diagonal, five linear
/// solves at most. With factrs' defaults (a factor of 10 up to 1e5) a step that fails
/// tries 16, each a factorisation of the whole graph (session 38's 6.9 s update at about
/// 52,000 keyframes fits that).
const UPDATE_DAMPING: (f64, f64) = (1e3, 1e2);

/// Solve from `values`. A warm start (the last solution, new keyframes placed by odometry;
/// `warm` is its budget of steps) is near the answer, and Gauss-Newton steps converge from
/// there at the least cost per step. A Gauss-Newton run that ends worse than it began gets
/// Levenberg-Marquardt's damping within the same budget of steps, each trying at most five
/// dampings ([`UPDATE_DAMPING`]); a step none of them makes lower keeps the start, so an
/// update costs a bounded number of solves whatever the graph. A cold start gets
/// Levenberg-Marquardt up to `max_iterations`.
fn run(mut graph: Graph, values: Values, warm: Option<usize>, max_iterations: usize) -> Result<Run, GraphError> {
    let start = graph.error(&values);
    let progress = Rc::new(Progress::default());
    // The iteration cap is a time budget, and a step that no damping makes lower is a
    // minimum (an odometry-only graph starts at one): either way the values reached are
    // the answer.
    let reached = |r: Result<Values, OptError>, from: &Values| match r {
        Ok(v) | Err(OptError::MaxIterations(v)) => Ok(v),
        Err(OptError::FailedToStep) => Ok(progress.last.borrow_mut().take().unwrap_or_else(|| from.clone())),
        Err(e) => Err(GraphError::Solve(format!("{e:?}"))),
    };
    if let Some(steps) = warm {
        let params = BaseOptParams { max_iterations: steps.max(1), ..BaseOptParams::default() };
        // The graph goes to Gauss-Newton and comes back (no copy of its factors).
        let mut gn = GaussNewton::new(params, graph);
        gn.observers_mut().add(Steps(progress.clone()));
        let stepped = reached(gn.optimize(values.clone()), &values);
        graph = std::mem::take(gn.graph_mut());
        if let Ok(v) = stepped
            && graph.error(&v) <= start
        {
            return Ok(Run { values: v, steps: progress.steps.get(), damped: false });
        }
        progress.last.borrow_mut().take();
        progress.steps.set(0);
    }
    let mut params = LevenParams::default();
    params.base.max_iterations = max_iterations;
    if let Some(steps) = warm {
        params.base.max_iterations = steps.max(1);
        (params.lambda_factor, params.lambda_max) = UPDATE_DAMPING;
    }
    let mut lm = LevenMarquardt::new(params, graph);
    lm.observers_mut().add(Steps(progress.clone()));
    let solved = reached(lm.optimize(values.clone()), &values)?;
    Ok(Run { values: solved, steps: progress.steps.get(), damped: true })
}

/// The factrs form of a covariance (rotation then translation).
fn covariance_noise(c: &nalgebra::Matrix6<f64>) -> Result<GaussianNoise<6>, GraphError> {
    let m = factrs::linalg::Matrix6::from_fn(|r, k| c[(r, k)]);
    GaussianNoise::<6>::from_matrix_cov(m.as_view())
        .ok_or_else(|| GraphError::Solve("an odometry chain's covariance is not positive definite".into()))
}

/// Optimise `g` from its current estimate (`warm`: from its last solution, with this budget
/// of Gauss-Newton steps): the kept keyframes with the condensed chains between them
/// ([`condense`]), then the keyframes inside the chains put back.
pub(super) fn optimise(
    g: &PoseGraph,
    reference: &BTreeMap<u32, u32>,
    warm: Option<usize>,
) -> Result<Solution, GraphError> {
    let keep = if g.cfg.condense_chains { condense::kept(g) } else { g.nodes.keys().copied().collect() };
    let chains = condense::chains(g, &keep);
    let index: BTreeMap<NodeId, u32> = keep.iter().enumerate().map(|(k, id)| (*id, k as u32)).collect();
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
    let scale_sigma = g.cfg.odometry_scale_sigma;
    if scale_sigma > 0.0 {
        for agent in g.agents() {
            values.insert(S(agent), VectorVar1::new(g.scale(agent)));
            let prior = GaussianNoise::<1>::from_scalar_sigma(scale_sigma);
            let f = FactorBuilder::<1>::new1(PriorResidual::new(VectorVar1::new(1.0)), S(agent)).noise(prior).build();
            graph.add_factor(f);
        }
    }
    for c in &chains {
        let step = to_factrs(&c.step);
        let (from, to) = (X(index[&c.from]), X(index[&c.to]));
        let f = if scale_sigma > 0.0 {
            FactorBuilder::<6>::new3(ScaledStep { step }, from, to, S(c.from.agent))
        } else {
            FactorBuilder::<6>::new2(BetweenResidual::new(step), from, to)
        };
        graph.add_factor(f.noise(covariance_noise(&c.covariance)?).build());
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
    let Run { values: solved, steps: iterations, damped } = run(graph, values, warm, g.cfg.max_iterations.max(1))?;
    let mut poses = index
        .iter()
        .map(|(id, k)| {
            let p: &SE3 = solved.get(X(*k)).ok_or_else(|| GraphError::Solve(format!("no value for {id:?}")))?;
            Ok((*id, from_factrs(p)))
        })
        .collect::<Result<BTreeMap<_, _>, GraphError>>()?;
    let scales = if scale_sigma > 0.0 {
        g.agents()
            .into_iter()
            .map(|a| {
                let s: &VectorVar1 =
                    solved.get(S(a)).ok_or_else(|| GraphError::Solve(format!("no scale for agent {a}")))?;
                Ok((a, s[0]))
            })
            .collect::<Result<BTreeMap<_, _>, GraphError>>()?
    } else {
        BTreeMap::new()
    };
    for c in &chains {
        let scale = scales.get(&c.from.agent).copied().unwrap_or(1.0);
        let (from, to) = (poses[&c.from], poses[&c.to]);
        condense::fill(c, &from, &to, scale, &mut poses);
    }
    Ok(Solution { poses, scales, iterations, damped })
}

#[cfg(test)]
mod tests {
    use factrs::residuals::Residual1;

    use super::*;

    assign_symbols!(Y: VectorVar1);

    /// r(y) = atan(y): from |y| above 1.39, the Gauss-Newton step overshoots to a larger
    /// error on the other side (Newton's method on atan diverges there).
    #[derive(Clone, Debug)]
    struct Atan;

    #[factrs::mark]
    impl Residual1 for Atan {
        type Differ = ForwardProp<Const<1>>;
        type V1 = VectorVar1;
        type DimIn = Const<1>;
        type DimOut = Const<1>;

        fn residual1<T: Numeric>(&self, y: VectorVar1<T>) -> VectorX<T> {
            VectorX::from_element(1, y[0].atan())
        }
    }

    fn atan_problem(start: f64) -> (Graph, Values) {
        let mut graph = Graph::new();
        let unit = GaussianNoise::<1>::from_scalar_sigma(1.0);
        graph.add_factor(FactorBuilder::<1>::new1(Atan, Y(0)).noise(unit).build());
        let mut values = Values::new();
        values.insert(Y(0), VectorVar1::new(start));
        (graph, values)
    }

    fn y_of(values: &Values) -> f64 {
        let y: &VectorVar1 = values.get(Y(0)).expect("the variable");
        y[0]
    }

    /// An update whose Gauss-Newton step ends worse than it began takes one damped step
    /// within its budget, lower than the start, instead of running Levenberg-Marquardt to
    /// convergence; a cold start still converges.
    #[test]
    fn an_update_whose_step_overshoots_takes_one_damped_step() {
        let (graph, values) = atan_problem(2.0);
        let stepped = run(graph, values, Some(1), 30).unwrap();
        let y = y_of(&stepped.values);
        assert!(stepped.damped);
        assert_eq!(stepped.steps, 1, "one damped step, not a run to convergence");
        assert!(y.abs() < 2.0 && y > 0.0, "the damped step goes down the slope it started on: y = {y}");
        let (graph, values) = atan_problem(2.0);
        let cold = run(graph, values, None, 30).unwrap();
        let y = y_of(&cold.values);
        assert!(cold.steps > 1 && y.abs() < 1e-3, "cold: {} steps to y = {y}", cold.steps);
        let (graph, values) = atan_problem(0.5);
        let near = run(graph, values, Some(1), 30).unwrap();
        assert!(!near.damped && near.steps == 1, "a Gauss-Newton step that lowers the error is kept");
    }
}
