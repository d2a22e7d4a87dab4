//! Absolute trajectory error (Sturm et al., IROS 2012, as `evo_ape --align` computes it):
//! the root-mean-square distance between estimated and true positions after the rigid
//! motion that best aligns the estimate to the truth (Horn / Umeyama without scale).

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// The rigid motion `T` minimising `sum |T est_i - truth_i|^2` over positions (None for
/// fewer than one pair or mismatched lengths).
pub fn align(est: &[Vector3<f64>], truth: &[Vector3<f64>]) -> Option<Isometry3<f64>> {
    if est.is_empty() || est.len() != truth.len() {
        return None;
    }
    let n = est.len() as f64;
    let (ce, ct) = (est.iter().sum::<Vector3<f64>>() / n, truth.iter().sum::<Vector3<f64>>() / n);
    let h: Matrix3<f64> = est.iter().zip(truth).map(|(e, t)| (e - ce) * (t - ct).transpose()).sum();
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut d = Matrix3::identity();
    if (v_t.transpose() * u.transpose()).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = Rotation3::from_matrix_unchecked(v_t.transpose() * d * u.transpose());
    let t = ct - r * ce;
    Some(Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_rotation_matrix(&r)))
}

/// RMSE of the positions of `est` against `truth` (pose by pose), after [`align`] when
/// `aligned`. None for empty or mismatched trajectories.
pub fn ate_rmse(est: &[Isometry3<f64>], truth: &[Isometry3<f64>], aligned: bool) -> Option<f64> {
    let pe: Vec<Vector3<f64>> = est.iter().map(|p| p.translation.vector).collect();
    let pt: Vec<Vector3<f64>> = truth.iter().map(|p| p.translation.vector).collect();
    let t = if aligned {
        align(&pe, &pt)?
    } else if pe.len() == pt.len() && !pe.is_empty() {
        Isometry3::identity()
    } else {
        return None;
    };
    let sq: f64 = pe
        .iter()
        .zip(&pt)
        .map(|(e, g)| (t * nalgebra::Point3::from(*e) - nalgebra::Point3::from(*g)).norm_squared())
        .sum();
    Some((sq / pe.len() as f64).sqrt())
}

/// How far an agent's frame is from where it should be in its reference agent's frame: each
/// trajectory's [`align`] to its truth is the error of the frame it is expressed in, and
/// the error of the common frame is the agent's correction left once the group is put in
/// the truth's frame by the reference's, `align(agent) align(reference)^-1` (identity when
/// the two share the truth's frame up to one rigid motion). Whole trajectories, not one pose: a single pose carries its own
/// error, with its rotation error amplified by the distance to the other agent.
pub fn frame_error(
    reference: (&[Isometry3<f64>], &[Isometry3<f64>]),
    agent: (&[Isometry3<f64>], &[Isometry3<f64>]),
) -> Option<Isometry3<f64>> {
    let positions = |ps: &[Isometry3<f64>]| ps.iter().map(|p| p.translation.vector).collect::<Vec<_>>();
    let a_ref = align(&positions(reference.0), &positions(reference.1))?;
    let a_agent = align(&positions(agent.0), &positions(agent.1))?;
    Some(a_agent * a_ref.inverse())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn helix(n: usize) -> Vec<Isometry3<f64>> {
        (0..n)
            .map(|k| {
                let a = k as f64 * 0.3;
                Isometry3::translation(10.0 * a.cos(), 10.0 * a.sin(), 0.2 * k as f64)
            })
            .collect()
    }

    proptest! {
        /// A trajectory moved rigidly has zero aligned ATE, and its unaligned ATE is the
        /// size of the move when the move is a pure translation.
        #[test]
        fn alignment_removes_a_rigid_motion(
            yaw in -3.1f64..3.1, roll in -0.5f64..0.5, tx in -50f64..50.0, ty in -50f64..50.0, tz in -5f64..5.0,
        ) {
            let truth = helix(40);
            let m = Isometry3::from_parts(
                Translation3::new(tx, ty, tz),
                UnitQuaternion::from_euler_angles(roll, 0.0, yaw),
            );
            let moved: Vec<_> = truth.iter().map(|p| m * p).collect();
            prop_assert!(ate_rmse(&moved, &truth, true).unwrap() < 1e-6);
            let shifted: Vec<_> = truth.iter().map(|p| Isometry3::translation(tx, ty, tz) * p).collect();
            let unaligned = ate_rmse(&shifted, &truth, false).unwrap();
            prop_assert!((unaligned - Vector3::new(tx, ty, tz).norm()).abs() < 1e-9);
        }
    }

    proptest! {
        /// An agent placed in its reference's frame with a rigid error `m` has frame error
        /// `m` (its inverse, as a correction), whatever rigid motion both share.
        #[test]
        fn frame_error_is_the_relative_misplacement(
            yaw in -3.1f64..3.1, tx in -20f64..20.0, ty in -20f64..20.0, shared_yaw in -3.1f64..3.1,
        ) {
            let truth_ref = helix(30);
            let truth_agent: Vec<_> = helix(30).iter().map(|p| Isometry3::translation(40.0, -5.0, 1.0) * p).collect();
            let m = Isometry3::new(Vector3::new(tx, ty, 0.0), Vector3::z() * yaw);
            let shared = Isometry3::new(Vector3::new(3.0, 7.0, 0.5), Vector3::z() * shared_yaw);
            let est_ref: Vec<_> = truth_ref.iter().map(|p| shared * p).collect();
            let est_agent: Vec<_> = truth_agent.iter().map(|p| shared * m * p).collect();
            let e = frame_error((&est_ref, &truth_ref), (&est_agent, &truth_agent)).unwrap();
            let want = m.inverse();
            prop_assert!((e.translation.vector - want.translation.vector).norm() < 1e-6);
            prop_assert!(e.rotation.angle_to(&want.rotation) < 1e-6);
        }
    }

    /// Noise that alignment cannot remove stays in the ATE: each position off by 1 m along
    /// alternating directions gives 1 m.
    #[test]
    fn non_rigid_error_remains() {
        let truth = helix(40);
        let est: Vec<_> = truth
            .iter()
            .enumerate()
            .map(|(k, p)| Isometry3::translation(0.0, 0.0, if k % 2 == 0 { 1.0 } else { -1.0 }) * p)
            .collect();
        let ate = ate_rmse(&est, &truth, true).unwrap();
        assert!((ate - 1.0).abs() < 0.05, "ATE {ate}");
        assert!(ate_rmse(&est[..3], &truth, true).is_none());
    }
}
