//! Rotation conventions shared by the canonicaliser, the simulator and the evaluation.
//!
//! A sensor's orientation in a gravity-aligned world is `R = Rz(yaw) * Ry(pitch) * Rx(roll)`
//! (nalgebra's `Rotation3::from_euler_angles(roll, pitch, yaw)`). The canonical frame of a
//! scan removes roll and pitch but keeps the yaw: `R_c = Ry(pitch) * Rx(roll)` maps sensor
//! coordinates into a frame whose +z is the ground normal.

use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Where a scan's canonical ("ground") frame sits relative to its sensor: the levelling
/// roll and pitch and the sensor's height above the ground plane. The one description of a
/// ground frame: the canonicaliser finds it, the DEM cache and the keyframe carry it (on the
/// wire as f32), and registration lifts planar motions with it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GroundFrame {
    /// Roll of the levelling (radians).
    pub roll: f64,
    /// Pitch of the levelling (radians).
    pub pitch: f64,
    /// Sensor height above the ground plane (metres).
    pub height: f64,
}

impl GroundFrame {
    /// The levelling rotation `Ry(pitch) * Rx(roll)`.
    pub fn rotation(&self) -> Rotation3<f64> {
        level_rotation(self.roll, self.pitch)
    }

    /// The same frame at the f32 precision the DEM cache and the keyframe carry it in (a
    /// frame read back from either equals the one written).
    pub fn f32_rounded(&self) -> Self {
        let r = |v: f64| v as f32 as f64;
        Self { roll: r(self.roll), pitch: r(self.pitch), height: r(self.height) }
    }

    /// `G`: sensor frame to canonical frame with the ground at `z = 0`.
    pub fn sensor_to_ground(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.0, 0.0, self.height),
            UnitQuaternion::from_rotation_matrix(&self.rotation()),
        )
    }
}

/// Roll and pitch (radians) of a sensor whose world "up" direction, expressed in the sensor
/// frame, is `up` (need not be unit length).
///
/// With `R = Rz * Ry(pitch) * Rx(roll)`, `up = R^T e_z = (-sin p, sin r cos p, cos r cos p)`.
pub fn roll_pitch_from_up(up: &Vector3<f64>) -> (f64, f64) {
    let n = up.normalize();
    let roll = n.y.atan2(n.z);
    let pitch = (-n.x).atan2((n.y * n.y + n.z * n.z).sqrt());
    (roll, pitch)
}

/// The levelling rotation `Ry(pitch) * Rx(roll)`: sensor frame to canonical frame.
pub fn level_rotation(roll: f64, pitch: f64) -> Rotation3<f64> {
    Rotation3::from_euler_angles(roll, pitch, 0.0)
}

/// Roll and pitch (radians) of a sensor with orientation `r` in a gravity-aligned world.
pub fn roll_pitch_of(r: &Rotation3<f64>) -> (f64, f64) {
    roll_pitch_from_up(&(r.inverse() * Vector3::z()))
}

/// Smallest absolute difference between two angles (radians), in `[0, pi]`.
pub fn angle_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(std::f64::consts::TAU);
    d.min(std::f64::consts::TAU - d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// The roll/pitch read back from a sensor orientation are the ones it was built with,
        /// whatever the yaw, and levelling maps the world up vector onto +z.
        #[test]
        fn roll_pitch_round_trip(roll in -1.2f64..1.2, pitch in -1.2f64..1.2, yaw in -3.1f64..3.1) {
            let r = Rotation3::from_euler_angles(roll, pitch, yaw);
            let (r2, p2) = roll_pitch_of(&r);
            prop_assert!((r2 - roll).abs() < 1e-9, "roll {roll} read as {r2}");
            prop_assert!((p2 - pitch).abs() < 1e-9, "pitch {pitch} read as {p2}");
            let up_sensor = r.inverse() * Vector3::z();
            let levelled = level_rotation(r2, p2) * up_sensor;
            prop_assert!((levelled - Vector3::z()).norm() < 1e-9);
        }

        /// Levelling a tilted sensor leaves only a rotation about the vertical axis.
        #[test]
        fn levelled_sensor_differs_from_world_by_yaw_only(
            roll in -0.8f64..0.8, pitch in -0.8f64..0.8, yaw in -3.1f64..3.1
        ) {
            let r = Rotation3::from_euler_angles(roll, pitch, yaw);
            let rest = r * level_rotation(roll, pitch).inverse();
            prop_assert!((rest * Vector3::z() - Vector3::z()).norm() < 1e-9);
            prop_assert!(angle_diff(rest.euler_angles().2, yaw) < 1e-9);
        }
    }

    #[test]
    fn angle_diff_wraps() {
        assert!((angle_diff(3.1, -3.1) - (std::f64::consts::TAU - 6.2)).abs() < 1e-12);
        assert!(angle_diff(0.5, 0.5) < 1e-15);
    }
}
