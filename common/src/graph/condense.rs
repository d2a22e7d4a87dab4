//! Condensing odometry chains: the keyframes that no loop touches only link their two
//! neighbours, so a run of them between two kept keyframes (a loop's end, an agent's first
//! and last) is one relative-pose measurement, the composed steps with the composed
//! covariance (first-order propagation through the adjoints). The optimiser solves the
//! kept keyframes only, and the keyframes in between are put back along their odometry,
//! each taking its share of the mismatch at the chain's end, in proportion to the
//! uncertainty gathered up to it. Marginalising a chain this way is exact for a linear
//! Gaussian chain; for SE(3) it is a first-order approximation, checked against the full
//! solve in the tests.

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::{Isometry3, Matrix3, Matrix6, Vector6};

use super::{NodeId, PoseGraph, Sigma};

/// One condensed chain of an agent: from kept keyframe `from` to kept keyframe `to`.
pub(super) struct Chain {
    /// First keyframe (kept).
    pub from: NodeId,
    /// Last keyframe (kept).
    pub to: NodeId,
    /// The odometry from `from` to `to` (unscaled).
    pub step: Isometry3<f64>,
    /// Its covariance, tangent order rotation then translation (factrs's).
    pub covariance: Matrix6<f64>,
    /// The keyframes strictly inside, each with its odometry from `from` and the share
    /// of the chain's uncertainty gathered up to it (0 to 1).
    pub inside: Vec<(NodeId, Isometry3<f64>, f64)>,
}

fn skew(v: &nalgebra::Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// The adjoint of `t`, tangent order rotation then translation: `Exp(Ad_t x) = t Exp(x) t^-1`.
pub(super) fn adjoint(t: &Isometry3<f64>) -> Matrix6<f64> {
    let r = t.rotation.to_rotation_matrix().into_inner();
    let mut ad = Matrix6::zeros();
    ad.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    ad.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
    ad.fixed_view_mut::<3, 3>(3, 0).copy_from(&(skew(&t.translation.vector) * r));
    ad
}

fn diagonal(s: &Sigma) -> Matrix6<f64> {
    let v = [s.rot[0], s.rot[1], s.rot[2], s.trans[0], s.trans[1], s.trans[2]].map(|x| x * x);
    Matrix6::from_diagonal(&Vector6::from_row_slice(&v))
}

/// The keyframes the optimiser keeps: each agent's first and last, and both ends of every
/// loop used.
pub(super) fn kept(g: &PoseGraph) -> BTreeSet<NodeId> {
    let mut keep: BTreeSet<NodeId> = g.accepted_loops().flat_map(|l| [l.query, l.matched]).collect();
    for agent in g.agents() {
        let ids = g.ids_of(agent);
        keep.extend(ids.first().into_iter().chain(ids.last()).copied());
    }
    keep
}

/// Every agent's chains between consecutive kept keyframes.
pub(super) fn chains(g: &PoseGraph, keep: &BTreeSet<NodeId>) -> Vec<Chain> {
    let mut out = Vec::new();
    let mut current: Option<(Chain, Vec<Matrix6<f64>>)> = None;
    for ((prev, prev_node), (id, node)) in g.steps() {
        let (mut chain, mut parts) = match current.take() {
            Some(c) if c.0.from.agent == id.agent => c,
            _ => (start(prev), Vec::new()),
        };
        let step = prev_node.odometry.inverse() * node.odometry;
        // Covariance of the composition so far, moved to the new end: the old part seen
        // from the new end, plus the new step's own.
        let back = adjoint(&step.inverse());
        chain.covariance = back * chain.covariance * back.transpose() + diagonal(&node.step_sigma);
        chain.step *= step;
        parts.push(chain.covariance);
        if keep.contains(&id) {
            chain.to = id;
            finish(&mut chain, &parts);
            out.push(chain);
        } else {
            chain.inside.push((id, chain.step, 0.0));
            current = Some((chain, parts));
        }
    }
    out
}

fn start(from: NodeId) -> Chain {
    Chain { from, to: from, step: Isometry3::identity(), covariance: Matrix6::zeros(), inside: Vec::new() }
}

/// Each inside keyframe's share of the uncertainty: the trace of the covariance gathered
/// up to it over the chain's.
fn finish(chain: &mut Chain, parts: &[Matrix6<f64>]) {
    let total = chain.covariance.trace().max(f64::MIN_POSITIVE);
    for ((_, _, share), c) in chain.inside.iter_mut().zip(parts) {
        *share = (c.trace() / total).clamp(0.0, 1.0);
    }
}

/// Scale the translation of an odometry step.
pub(super) fn scaled(step: &Isometry3<f64>, scale: f64) -> Isometry3<f64> {
    let mut s = *step;
    s.translation.vector *= scale;
    s
}

/// Put a chain's inside keyframes back between its solved ends: along the (scaled)
/// odometry from `from`, each corrected by its share of the mismatch at `to`.
pub(super) fn fill(
    chain: &Chain,
    from: &Isometry3<f64>,
    to: &Isometry3<f64>,
    scale: f64,
    out: &mut BTreeMap<NodeId, Isometry3<f64>>,
) {
    let predicted = from * scaled(&chain.step, scale);
    // The mismatch at the end, in the end's frame: to = predicted Exp(mismatch).
    let mismatch = log(&(predicted.inverse() * to));
    for (id, step, share) in &chain.inside {
        let along = scaled(step, scale);
        // Seen from this keyframe, the end's mismatch moves by the rest of the chain.
        let rest = along.inverse() * scaled(&chain.step, scale);
        let correction = adjoint(&rest) * mismatch * *share;
        out.insert(*id, from * along * exp(&correction));
    }
}

/// SE(3) logarithm, rotation then translation.
pub(super) fn log(t: &Isometry3<f64>) -> Vector6<f64> {
    let w = t.rotation.scaled_axis();
    let rho = left_jacobian_inverse(&w) * t.translation.vector;
    Vector6::new(w.x, w.y, w.z, rho.x, rho.y, rho.z)
}

/// SE(3) exponential of a tangent vector, rotation then translation.
pub(super) fn exp(x: &Vector6<f64>) -> Isometry3<f64> {
    let w = nalgebra::Vector3::new(x[0], x[1], x[2]);
    let rho = nalgebra::Vector3::new(x[3], x[4], x[5]);
    let t = left_jacobian(&w) * rho;
    Isometry3::from_parts(t.into(), nalgebra::UnitQuaternion::from_scaled_axis(w))
}

fn left_jacobian(w: &nalgebra::Vector3<f64>) -> Matrix3<f64> {
    let theta = w.norm();
    let k = skew(w);
    if theta < 1e-8 {
        return Matrix3::identity() + k * 0.5;
    }
    let t2 = theta * theta;
    Matrix3::identity() + k * ((1.0 - theta.cos()) / t2) + k * k * ((theta - theta.sin()) / (t2 * theta))
}

fn left_jacobian_inverse(w: &nalgebra::Vector3<f64>) -> Matrix3<f64> {
    let theta = w.norm();
    let k = skew(w);
    if theta < 1e-8 {
        return Matrix3::identity() - k * 0.5;
    }
    let half = theta / 2.0;
    Matrix3::identity() - k * 0.5 + k * k * ((1.0 - half * half.cos() / half.sin()) / (theta * theta))
}
