//! Accuracy of the canonicaliser on a sequence with ground-truth LiDAR poses in a
//! gravity-aligned world (as `findernet-sim` writes): roll and pitch errors per frame.

use rayon::prelude::*;
use serde::Serialize;

use crate::canon::{CanonConfig, canonicalise_with};
use crate::dataset::Sequence;
use crate::eval::stats::{Summary, summarise};
use crate::geom::{angle_diff, roll_pitch_of};

/// Errors of one frame, in degrees.
#[derive(Clone, Debug, Serialize)]
pub struct FrameCanonError {
    /// Frame index.
    pub frame: usize,
    /// True roll (degrees).
    pub roll_true_deg: f64,
    /// True pitch (degrees).
    pub pitch_true_deg: f64,
    /// |estimated - true| roll after refinement (degrees).
    pub roll_err_deg: f64,
    /// |estimated - true| pitch after refinement (degrees).
    pub pitch_err_deg: f64,
    /// |estimated - true| roll of the closed form before refinement (degrees).
    pub coarse_roll_err_deg: f64,
    /// |estimated - true| pitch of the closed form before refinement (degrees).
    pub coarse_pitch_err_deg: f64,
}

/// Canonicaliser accuracy over a sequence.
#[derive(Clone, Debug, Serialize)]
pub struct CanonReport {
    /// Frames evaluated.
    pub frames: usize,
    /// Frames where no ground plane was found (or the scan was unreadable).
    pub failures: Vec<(usize, String)>,
    /// Largest true tilt among the frames (degrees, max of |roll| and |pitch|).
    pub max_true_tilt_deg: f64,
    /// Roll error after refinement (degrees).
    pub roll_err_deg: Summary,
    /// Pitch error after refinement (degrees).
    pub pitch_err_deg: Summary,
    /// Roll error of the closed form alone (degrees).
    pub coarse_roll_err_deg: Summary,
    /// Pitch error of the closed form alone (degrees).
    pub coarse_pitch_err_deg: Summary,
    /// Per-frame errors.
    #[serde(skip)]
    pub per_frame: Vec<FrameCanonError>,
}

/// Why the evaluation could not run.
#[derive(Debug, thiserror::Error)]
pub enum CanonEvalError {
    /// The sequence has no `poses.txt`.
    #[error("{0}: no poses.txt, so there is no ground truth to compare with")]
    NoPoses(String),
}

/// Canonicalise every `stride`-th frame (at most `limit` frames) and compare roll and pitch
/// with the ground-truth poses. `progress` is called once per finished frame.
pub fn evaluate_canon(
    seq: &Sequence,
    cfg: &CanonConfig,
    stride: usize,
    limit: usize,
    progress: &(dyn Fn() + Sync),
) -> Result<CanonReport, CanonEvalError> {
    let poses = seq.poses.as_ref().ok_or_else(|| CanonEvalError::NoPoses(seq.root.display().to_string()))?;
    let frames: Vec<usize> = (0..seq.len()).step_by(stride.max(1)).take(limit).collect();
    let results: Vec<Result<FrameCanonError, (usize, String)>> = frames
        .par_iter()
        .map(|&i| {
            let scan = seq.read_scan(i).map_err(|e| (i, e.to_string()))?;
            let c = canonicalise_with(&scan.cloud, cfg).map_err(|e| (i, e.to_string()));
            progress();
            let c = c?;
            let (roll, pitch) = roll_pitch_of(&poses[i].rotation.to_rotation_matrix());
            let deg = |a: f64, b: f64| angle_diff(a, b).to_degrees();
            Ok(FrameCanonError {
                frame: i,
                roll_true_deg: roll.to_degrees(),
                pitch_true_deg: pitch.to_degrees(),
                roll_err_deg: deg(c.ground.roll, roll),
                pitch_err_deg: deg(c.ground.pitch, pitch),
                coarse_roll_err_deg: deg(c.coarse_roll, roll),
                coarse_pitch_err_deg: deg(c.coarse_pitch, pitch),
            })
        })
        .collect();
    let (mut per_frame, mut failures) = (Vec::new(), Vec::new());
    for r in results {
        match r {
            Ok(f) => per_frame.push(f),
            Err(e) => failures.push(e),
        }
    }
    let col = |f: fn(&FrameCanonError) -> f64| summarise(&per_frame.iter().map(f).collect::<Vec<_>>());
    Ok(CanonReport {
        frames: frames.len(),
        max_true_tilt_deg: per_frame
            .iter()
            .map(|f| f.roll_true_deg.abs().max(f.pitch_true_deg.abs()))
            .fold(0.0, f64::max),
        roll_err_deg: col(|f| f.roll_err_deg),
        pitch_err_deg: col(|f| f.pitch_err_deg),
        coarse_roll_err_deg: col(|f| f.coarse_roll_err_deg),
        coarse_pitch_err_deg: col(|f| f.coarse_pitch_err_deg),
        failures,
        per_frame,
    })
}
