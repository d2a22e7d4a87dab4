//! Odometry with drift, as a robot's own motion estimate would have it: each relative motion
//! of the true trajectory with its translation scaled by a per-agent error, its heading
//! turned by a per-agent yaw drift per metre, and a little noise, chained from the true
//! start pose. Roll and pitch stay true (an IMU observes gravity).
//!
//! Levels: 1-3 % of the distance travelled and 0.5-2 degrees of yaw per 100 m. KISS-ICP
//! reaches 0.5 % and 0.2 deg / 100 m on KITTI with a car's LiDAR; visual-inertial odometry
//! on flying robots (VINS-Mono and its peers in the EuRoC and UZH-FPV benchmarks) drifts by
//! 1-3 %, which is what a quadrotor swarm without LiDAR odometry would report.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

/// Ranges the per-agent drift is drawn from.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OdometryConfig {
    /// Scale error of the translation, as a fraction (lowest, highest); the sign is random.
    pub scale_error: (f64, f64),
    /// Yaw drift (degrees per 100 m travelled; lowest, highest); the sign is random.
    pub yaw_drift_deg_per_100m: (f64, f64),
    /// Standard deviation of the translation noise per step (metres).
    pub noise_m: f64,
    /// Standard deviation of the yaw noise per step (degrees).
    pub noise_deg: f64,
}

impl Default for OdometryConfig {
    fn default() -> Self {
        Self { scale_error: (0.01, 0.03), yaw_drift_deg_per_100m: (0.5, 2.0), noise_m: 0.01, noise_deg: 0.02 }
    }
}

/// The drift an agent was given.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Drift {
    /// Signed scale error (fraction).
    pub scale_error: f64,
    /// Signed yaw drift (degrees per 100 m).
    pub yaw_drift_deg_per_100m: f64,
}

/// Draw an agent's drift.
pub fn draw_drift(cfg: &OdometryConfig, rng: &mut impl Rng) -> Drift {
    let signed = |(lo, hi): (f64, f64), rng: &mut dyn rand::RngCore| {
        let v = if hi > lo { rng.random_range(lo..hi) } else { lo };
        if rng.random_bool(0.5) { v } else { -v }
    };
    Drift { scale_error: signed(cfg.scale_error, rng), yaw_drift_deg_per_100m: signed(cfg.yaw_drift_deg_per_100m, rng) }
}

/// The odometry of a trajectory `truth` (LiDAR to world, in order) with `drift`, starting at
/// the true first pose.
pub fn drifting(
    truth: &[Isometry3<f64>],
    drift: &Drift,
    cfg: &OdometryConfig,
    rng: &mut impl Rng,
) -> Vec<Isometry3<f64>> {
    let Some(first) = truth.first() else { return Vec::new() };
    let noise_t = Normal::new(0.0, cfg.noise_m.max(0.0)).expect("finite noise");
    let noise_r = Normal::new(0.0, cfg.noise_deg.max(0.0).to_radians()).expect("finite noise");
    let mut out = vec![*first];
    // The estimate's heading error so far, applied about the world vertical.
    let mut heading = 0.0f64;
    for w in truth.windows(2) {
        let (a, b) = (w[0], w[1]);
        // The true step in the world frame, scaled, with noise.
        let step = b.translation.vector - a.translation.vector;
        let dist = step.norm();
        heading += drift.yaw_drift_deg_per_100m.to_radians() * dist / 100.0 + noise_r.sample(rng);
        let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), heading);
        let noisy = step * (1.0 + drift.scale_error)
            + Vector3::new(noise_t.sample(rng), noise_t.sample(rng), noise_t.sample(rng)) * (dist > 0.0) as u8 as f64;
        let prev = *out.last().expect("not empty");
        let position = prev.translation.vector + turn * noisy;
        out.push(Isometry3::from_parts(Translation3::from(position), turn * b.rotation));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// A straight 500 m drive: the end error grows with the scale error and the yaw drift,
    /// the heading drifts by the rate times the distance, and roll and pitch stay true.
    #[test]
    fn drift_grows_with_distance_at_the_drawn_rates() {
        let tilt = UnitQuaternion::from_euler_angles(0.1, -0.05, 0.0);
        let truth: Vec<Isometry3<f64>> =
            (0..=500).map(|k| Isometry3::from_parts(Translation3::new(k as f64, 0.0, 2.0), tilt)).collect();
        let cfg = OdometryConfig { noise_m: 0.0, noise_deg: 0.0, ..OdometryConfig::default() };
        let drift = Drift { scale_error: 0.02, yaw_drift_deg_per_100m: 1.0 };
        let odo = drifting(&truth, &drift, &cfg, &mut rand_chacha::ChaCha8Rng::seed_from_u64(1));
        assert_eq!(odo.len(), truth.len());
        assert_eq!(odo[0], truth[0]);
        let yaw_end = odo[500].rotation.euler_angles().2.to_degrees();
        assert!((yaw_end - 5.0).abs() < 0.05, "yaw drift {yaw_end} deg over 500 m");
        let (r, p, _) = odo[500].rotation.euler_angles();
        assert!((r - 0.1).abs() < 1e-9 && (p + 0.05).abs() < 1e-9, "roll {r} pitch {p}");
        let err = (odo[500].translation.vector - truth[500].translation.vector).norm();
        // 2 % of 500 m along the way plus the sideways drift of a 5 degree turn.
        assert!((15.0..40.0).contains(&err), "end error {err} m");
        let drawn = draw_drift(&OdometryConfig::default(), &mut rand_chacha::ChaCha8Rng::seed_from_u64(9));
        assert!(
            (0.01..=0.03).contains(&drawn.scale_error.abs())
                && (0.5..=2.0).contains(&drawn.yaw_drift_deg_per_100m.abs())
        );
    }
}
