//! Lifting the planar motion between two canonical frames to the 6-DOF transform between
//! the two sensors (paper, section Loop Closure).
//!
//! A scan's canonical ("ground") frame is `g = G p` with `G = (R_c, (0, 0, h))`: the levelling
//! rotation `R_c = Ry(pitch) Rx(roll)` and the sensor height `h` above the ground plane
//! ([`crate::canon::Canonical::to_ground_frame`]). Two scans of the same place share the
//! ground, so their canonical frames differ by a planar motion `S = (Rz(yaw), (tx, ty, 0))`,
//! and the transform mapping points of scan b into scan a is `T_ab = G_a^-1 S G_b`: rotation
//! `R_a^-1 Rz(yaw) R_b`, translation `R_a^-1 ((tx, ty, h_b - h_a))`.

use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};

pub use crate::geom::GroundFrame;

/// `T_ab`, mapping points of scan b into scan a, from the planar motion between their
/// canonical frames (`yaw` radians, `t` metres).
pub fn lift(a: &GroundFrame, b: &GroundFrame, yaw: f64, t: [f64; 2]) -> Isometry3<f64> {
    let s = Isometry3::from_parts(
        Translation3::new(t[0], t[1], 0.0),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_axis_angle(&Vector3::z_axis(), yaw)),
    );
    a.sensor_to_ground().inverse() * s * b.sensor_to_ground()
}

/// Translation error (metres) and rotation errors (degrees: yaw only, as LCDNet, and the
/// full 3-D geodesic angle) of an estimate against the truth.
pub fn errors(estimate: &Isometry3<f64>, truth: &Isometry3<f64>) -> (f64, f64, f64) {
    let te = (estimate.translation.vector - truth.translation.vector).norm();
    let delta = truth.rotation.inverse() * estimate.rotation;
    let re_3d = delta.angle().to_degrees();
    let yaw_err =
        crate::geom::angle_diff(estimate.rotation.euler_angles().2, truth.rotation.euler_angles().2).to_degrees();
    (te, yaw_err, re_3d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::level_rotation;
    use proptest::prelude::*;

    /// A sensor pose in a world whose ground is the plane z = 0.
    fn pose(x: f64, y: f64, h: f64, yaw: f64, roll: f64, pitch: f64) -> Isometry3<f64> {
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw) * level_rotation(roll, pitch);
        Isometry3::from_parts(Translation3::new(x, y, h), UnitQuaternion::from_rotation_matrix(&r))
    }

    proptest! {
        /// With both sensors tilted at random over a shared flat ground, lifting the planar
        /// motion between their canonical frames gives exactly `P_a^-1 P_b`.
        #[test]
        fn lift_matches_world_poses(
            xa in -50f64..50.0, ya in -50f64..50.0, ha in 0.5f64..12.0, yawa in -3.1f64..3.1,
            ra in -0.6f64..0.6, pa in -0.6f64..0.6,
            xb in -50f64..50.0, yb in -50f64..50.0, hb in 0.5f64..12.0, yawb in -3.1f64..3.1,
            rb in -0.6f64..0.6, pb in -0.6f64..0.6,
        ) {
            let (wa, wb) = (pose(xa, ya, ha, yawa, ra, pa), pose(xb, yb, hb, yawb, rb, pb));
            let truth = wa.inverse() * wb;
            // The planar motion between the canonical frames: yaw difference, and b's position
            // seen from a in a's heading.
            let yaw = yawb - yawa;
            let (s, c) = yawa.sin_cos();
            let (dx, dy) = (xb - xa, yb - ya);
            let t = [c * dx + s * dy, -s * dx + c * dy];
            let ga = GroundFrame { roll: ra, pitch: pa, height: ha };
            let gb = GroundFrame { roll: rb, pitch: pb, height: hb };
            let est = lift(&ga, &gb, yaw, t);
            let (te, yaw_err, re) = errors(&est, &truth);
            prop_assert!(te < 1e-9 && re < 1e-6 && yaw_err < 1e-6, "te {te} re {re} yaw {yaw_err}");
        }
    }

    /// The error measures: a pure yaw error shows in both angles, a tilt only in the 3-D one.
    #[test]
    fn errors_separate_yaw_and_tilt() {
        let id = Isometry3::identity();
        let yawed = pose(1.0, 0.0, 0.0, 0.1, 0.0, 0.0);
        let (te, y, r) = errors(&yawed, &id);
        assert!((te - 1.0).abs() < 1e-12 && (y - 0.1f64.to_degrees()).abs() < 1e-9 && (r - y).abs() < 1e-9);
        let tilted = pose(0.0, 0.0, 0.0, 0.0, 0.05, 0.0);
        let (_, y, r) = errors(&tilted, &id);
        assert!(y < 1e-9 && (r - 0.05f64.to_degrees()).abs() < 1e-9);
    }
}
