//! Triplet mining from ground-truth poses (training only): an anchor, a positive within
//! `positive_radius` (true revisits from other headings preferred over neighbouring frames)
//! and a negative, either hard (between `negative_min` and `negative_max`) or far.

use nalgebra::Isometry3;
use rand::Rng;
use serde::Serialize;

/// Mining parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TripletConfig {
    /// Positives lie closer than this (metres).
    pub positive_radius: f64,
    /// Hard negatives lie at least this far (metres).
    pub negative_min: f64,
    /// Hard negatives lie at most this far (metres).
    pub negative_max: f64,
    /// Far negatives lie at least this far (metres).
    pub far_min: f64,
    /// Share of far negatives.
    pub far_fraction: f64,
    /// A positive at least this many frames away counts as a revisit.
    pub revisit_gap: usize,
    /// Share of positives taken among revisits when the anchor has any.
    pub revisit_fraction: f64,
}

impl Default for TripletConfig {
    fn default() -> Self {
        Self {
            positive_radius: 4.0,
            negative_min: 4.0,
            negative_max: 10.0,
            far_min: 20.0,
            far_fraction: 0.3,
            revisit_gap: 50,
            revisit_fraction: 0.7,
        }
    }
}

/// One training triplet within one sequence, with the true yaw of the positive relative to
/// the anchor (the rotation that turns the positive's canonical scan onto the anchor's).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Triplet {
    /// Which training sequence.
    pub seq: usize,
    /// Anchor frame.
    pub anchor: usize,
    /// Positive frame.
    pub positive: usize,
    /// Negative frame.
    pub negative: usize,
    /// True yaw of the positive relative to the anchor (radians).
    pub yaw: f32,
}

/// Mine one triplet per usable anchor (in random order of candidates); `usable[i]` is false
/// for frames without a DEM.
pub fn mine(
    seq: usize,
    poses: &[Isometry3<f64>],
    usable: &[bool],
    cfg: &TripletConfig,
    rng: &mut impl Rng,
) -> Vec<Triplet> {
    let n = poses.len();
    let pos: Vec<_> = poses.iter().map(|p| p.translation.vector).collect();
    let yaw: Vec<f64> = poses.iter().map(|p| p.rotation.euler_angles().2).collect();
    let mut out = Vec::new();
    for a in (0..n).filter(|&a| usable[a]) {
        let (mut revisit, mut near, mut hard, mut far) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for j in (0..n).filter(|&j| j != a && usable[j]) {
            let d = (pos[j] - pos[a]).norm();
            if d < cfg.positive_radius {
                if a.abs_diff(j) >= cfg.revisit_gap { revisit.push(j) } else { near.push(j) }
            } else if d >= cfg.negative_min && d <= cfg.negative_max {
                hard.push(j);
            } else if d >= cfg.far_min {
                far.push(j);
            }
        }
        let pick = |v: &Vec<usize>, rng: &mut dyn rand::RngCore| v[rng.random_range(0..v.len())];
        let positive = if !revisit.is_empty() && (near.is_empty() || rng.random_bool(cfg.revisit_fraction)) {
            pick(&revisit, rng)
        } else if !near.is_empty() {
            pick(&near, rng)
        } else {
            continue;
        };
        let negative = if !hard.is_empty() && (far.is_empty() || !rng.random_bool(cfg.far_fraction)) {
            pick(&hard, rng)
        } else if !far.is_empty() {
            pick(&far, rng)
        } else {
            continue;
        };
        let dy =
            (yaw[positive] - yaw[a] + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
        out.push(Triplet { seq, anchor: a, positive, negative, yaw: dy as f32 });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};
    use rand::SeedableRng;

    /// On an out-and-back path, positives are revisits from the opposite heading when
    /// available, negatives are 4-10 m or > 20 m away, and the yaw label is the heading change.
    #[test]
    fn mines_revisits_and_valid_negatives() {
        let mut poses = Vec::new();
        for k in 0..100 {
            poses.push(Isometry3::from_parts(Translation3::new(k as f64, 0.0, 0.0), UnitQuaternion::identity()));
        }
        for k in 0..100 {
            let x = 99.0 - k as f64;
            poses.push(Isometry3::from_parts(
                Translation3::new(x, 0.5, 0.0),
                UnitQuaternion::from_euler_angles(0.0, 0.0, 3.0),
            ));
        }
        let usable = vec![true; poses.len()];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let cfg = TripletConfig { revisit_fraction: 1.0, ..Default::default() };
        let t = mine(0, &poses, &usable, &cfg, &mut rng);
        assert!(t.len() > 150);
        for tr in &t {
            let d = |i: usize, j: usize| (poses[i].translation.vector - poses[j].translation.vector).norm();
            assert!(d(tr.anchor, tr.positive) < 4.0);
            let dn = d(tr.anchor, tr.negative);
            assert!((4.0..=10.0).contains(&dn) || dn >= 20.0, "{dn}");
            // Away from the turn (frames 99/100), every anchor has a revisit 50+ frames away.
            if (tr.anchor as f64 - 99.5).abs() > 26.0 {
                assert!(tr.anchor.abs_diff(tr.positive) >= 50, "anchor {} got {}", tr.anchor, tr.positive);
            }
            let turned = if (tr.anchor < 100) != (tr.positive < 100) { 3.0 } else { 0.0 };
            assert!((tr.yaw.abs() - turned).abs() < 1e-5, "yaw label {}", tr.yaw);
        }
    }
}
