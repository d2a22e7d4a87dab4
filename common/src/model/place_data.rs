//! Place-training frames from simulated sequences: the DEMs of every frame with a ground
//! plane, with planar positions and headings from the sequence's poses, several sequences
//! in one [`PlaceFrames`], and a validation of revisit queries as `findernet eval` labels
//! them (an earlier frame at least `gap` frames back within the radius, in plan).

use std::ops::Range;

use nalgebra::Isometry3;

use super::train_place::{PlaceFrames, ValQuery, Validation};
use crate::demcache::DemSet;

/// Planar offset between the positions of consecutive sequences (metres): frames of two
/// different worlds are then always farther apart than any negative radius.
pub const SEQUENCE_SPACING: f64 = 1.0e6;

/// Frames of several sequences, and where each came from.
#[derive(Clone, Debug, Default)]
pub struct SequenceFrames {
    /// The frames, sequence after sequence.
    pub frames: PlaceFrames,
    /// The frames of each sequence (indices into `frames`).
    pub ranges: Vec<Range<usize>>,
    /// The frame number in its own sequence of every frame.
    pub frame_in_sequence: Vec<usize>,
    /// Frames left out per sequence because their scan had no ground plane (empty DEMs).
    pub without_ground: Vec<usize>,
}

impl SequenceFrames {
    /// Collect the frames with a ground plane of each `(DEMs, poses)` sequence; positions
    /// of sequence `s` are shifted by `s * SEQUENCE_SPACING` along x.
    pub fn collect(sequences: &[(&DemSet, &[Isometry3<f64>])]) -> Self {
        let cells = sequences.first().map_or(0, |(d, _)| d.config.cells);
        let mut out = Self { frames: PlaceFrames { cells, ..PlaceFrames::default() }, ..Self::default() };
        for (s, (dems, poses)) in sequences.iter().enumerate() {
            assert_eq!(dems.config.cells, cells, "every sequence's DEMs on one grid");
            assert_eq!(dems.len(), poses.len(), "one pose per DEM");
            let start = out.frames.len();
            let mut skipped = 0;
            for (i, pose) in poses.iter().enumerate() {
                if dems.ground[i].is_none() {
                    skipped += 1;
                    continue;
                }
                out.frames.rasters.extend_from_slice(dems.dem(i));
                let t = pose.translation.vector;
                out.frames.xy.push([t.x + s as f64 * SEQUENCE_SPACING, t.y]);
                out.frames.yaw.push(pose.rotation.euler_angles().2);
                out.frame_in_sequence.push(i);
            }
            out.ranges.push(start..out.frames.len());
            out.without_ground.push(skipped);
        }
        out
    }

    /// Revisit queries of sequence `s`: every `step`-th frame with a frame at least `gap`
    /// frames earlier (in its own sequence) within `radius` in plan, searched against the
    /// sequence's frames at least `gap` frames before it.
    pub fn revisit_validation(&self, s: usize, gap: usize, radius: f64, step: usize) -> Validation {
        let range = self.ranges[s].clone();
        let database: Vec<usize> = range.clone().collect();
        let queries = range
            .clone()
            .step_by(step.max(1))
            .filter_map(|q| {
                let last = self.frame_in_sequence[q].checked_sub(gap)?;
                // First index of the range whose frame is more recent than `last`.
                let before = range.start + self.frame_in_sequence[range.clone()].partition_point(|&f| f <= last);
                let positives: Vec<usize> =
                    (range.start..before).filter(|&j| self.frames.distance(q, j) < radius).collect();
                (!positives.is_empty()).then_some(ValQuery { frame: q, positives, before })
            })
            .collect();
        Validation { database, queries }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::DemConfig;
    use crate::geom::GroundFrame;
    use nalgebra::{Translation3, UnitQuaternion};

    /// A sequence of `n` frames along x, 1 m apart, back along the same line after frame
    /// `n / 2`; frame 3 has no ground plane.
    fn out_and_back(n: usize) -> (DemSet, Vec<Isometry3<f64>>) {
        let config = DemConfig { cells: 4, ..DemConfig::default() };
        let mut ground = vec![Some(GroundFrame::default()); n];
        ground[3] = None;
        let heights = (0..n * 16).map(|v| v as f32).collect();
        let half = n / 2;
        let poses = (0..n)
            .map(|i| {
                let x = if i < half { i } else { n - 1 - i } as f64;
                Isometry3::from_parts(Translation3::new(x, 0.0, 5.0), UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3))
            })
            .collect();
        (DemSet { config, ground, heights }, poses)
    }

    /// Frames without ground are left out and counted; positions of the second sequence are
    /// shifted so that no frame of it is near one of the first; headings come from the poses.
    #[test]
    fn collects_frames_with_ground_and_separates_sequences() {
        let (d, p) = out_and_back(10);
        let f = SequenceFrames::collect(&[(&d, &p), (&d, &p)]);
        assert_eq!(f.ranges, vec![0..9, 9..18]);
        assert_eq!(f.without_ground, vec![1, 1]);
        assert_eq!(&f.frame_in_sequence[2..4], &[2, 4]);
        assert_eq!(f.frames.raster(3), d.dem(4));
        assert!((f.frames.yaw[0] - 0.3).abs() < 1e-12);
        assert!(f.frames.distance(0, 9) > 1e5);
        assert_eq!(f.frames.distance(0, 2), 2.0);
    }

    /// A query is a frame with an earlier one at least `gap` frames back within the radius;
    /// its candidates are exactly the frames at least `gap` before it.
    #[test]
    fn revisit_queries_search_only_frames_far_enough_back() {
        let (d, p) = out_and_back(20);
        let f = SequenceFrames::collect(&[(&d, &p), (&d, &p)]);
        let val = f.revisit_validation(1, 5, 1.5, 1);
        assert!(!val.queries.is_empty());
        for q in &val.queries {
            let qf = f.frame_in_sequence[q.frame];
            assert!(f.ranges[1].contains(&q.frame));
            for j in f.ranges[1].clone() {
                assert_eq!(j < q.before, f.frame_in_sequence[j] + 5 <= qf, "query {qf}, frame {j}");
            }
            assert!(q.positives.iter().all(|&j| j < q.before && f.frames.distance(q.frame, j) < 1.5));
        }
        // The way back passes every earlier frame: frame 15 is at x = 4, near frames 3-5
        // (3 has no ground).
        let q15 = val.queries.iter().find(|q| f.frame_in_sequence[q.frame] == 15).expect("frame 15 is a query");
        let near: Vec<usize> = q15.positives.iter().map(|&j| f.frame_in_sequence[j]).collect();
        assert_eq!(near, vec![4, 5]);
    }
}
