//! Loop detection of a peer that runs outside findernet (MapClosures, through
//! `scripts/peers/map_closures.sh`): its best candidate per frame, read from a JSON file and
//! scored under exactly the protocol and labels of the other methods.

use std::path::Path;

use serde::Deserialize;

use crate::eval::loops::{LoopReport, TopOne};
use crate::eval::place::{MethodResult, PlaceEvalConfig, Truth};

/// One frame's candidate as the peer chose it.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
pub struct PeerRecord {
    /// The query frame.
    pub query: usize,
    /// The earlier frame the peer matched it to.
    pub candidate: usize,
    /// The peer's confidence, higher is better (MapClosures: RANSAC inliers).
    pub score: f64,
}

/// A peer's run over one sequence (the file the peer script writes).
#[derive(Clone, Debug, Deserialize)]
pub struct PeerRun {
    /// The method's name.
    pub method: String,
    /// Frames of the sequence it ran on.
    pub frames: usize,
    /// Its whole run's wall time (seconds), odometry included.
    pub seconds: Option<f64>,
    /// At most one record per frame; frames without one have no candidate.
    pub records: Vec<PeerRecord>,
}

/// Why a peer's run cannot be scored.
#[derive(Debug, thiserror::Error)]
pub enum PeerRunError {
    /// Reading the file.
    #[error("reading {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// Its JSON.
    #[error("{path}: not a peer run: {source}")]
    Json {
        /// The file.
        path: String,
        /// The cause.
        source: serde_json::Error,
    },
    /// It ran on another sequence.
    #[error("{method} ran on {got} frames, the sequence has {expected}")]
    Frames {
        /// The method.
        method: String,
        /// Frames of the sequence.
        expected: usize,
        /// Frames of the run.
        got: usize,
    },
    /// A record names a frame that does not exist or scores NaN.
    #[error("{method}: record {index} ({query} -> {candidate}, score {score}) is out of range or NaN")]
    Record {
        /// The method.
        method: String,
        /// Position of the record in the file.
        index: usize,
        /// Its query.
        query: usize,
        /// Its candidate.
        candidate: usize,
        /// Its score.
        score: f64,
    },
}

impl PeerRun {
    /// Read a peer's run from its JSON file.
    pub fn load(path: &Path) -> Result<Self, PeerRunError> {
        let name = || path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| PeerRunError::Read { path: name(), source })?;
        serde_json::from_str(&text).map_err(|source| PeerRunError::Json { path: name(), source })
    }

    /// Refuse a run made on a sequence of another length.
    pub fn check_frames(&self, n: usize) -> Result<(), PeerRunError> {
        if self.frames == n {
            Ok(())
        } else {
            Err(PeerRunError::Frames { method: self.method.clone(), expected: n, got: self.frames })
        }
    }

    /// Each frame's candidate as a top-1 entry (distance = -score), keeping only candidates
    /// the protocol allows (in the query's database); also how many records it dropped.
    pub fn top1(&self, cfg: &PlaceEvalConfig, n: usize) -> Result<(Vec<TopOne>, usize), PeerRunError> {
        self.check_frames(n)?;
        let mut top1: Vec<TopOne> = vec![None; n];
        let mut dropped = 0;
        for (index, r) in self.records.iter().enumerate() {
            if r.query >= n || r.candidate >= n || r.score.is_nan() {
                let (query, candidate, score) = (r.query, r.candidate, r.score);
                return Err(PeerRunError::Record { method: self.method.clone(), index, query, candidate, score });
            }
            let allowed = cfg.protocol.database_end(r.query).is_some_and(|end| r.candidate < end);
            let better = top1[r.query].is_none_or(|(_, d)| -r.score < d);
            match (allowed, better) {
                (true, true) => top1[r.query] = Some((r.candidate, -r.score)),
                (true, false) => {}
                (false, _) => dropped += 1,
            }
        }
        Ok((top1, dropped))
    }

    /// Score the run like every other method: top-1 protocols and recall@1; no AP-Pairs
    /// (the peer scores only the pairs it proposes); time per scan as its time per query.
    pub fn evaluate(&self, truth: &Truth<'_>, cfg: &PlaceEvalConfig) -> Result<MethodResult, PeerRunError> {
        let n = truth.positions.len();
        let (top1, dropped) = self.top1(cfg, n)?;
        if dropped > 0 {
            tracing::warn!(method = %self.method, dropped, "candidates outside their query's database left out");
        }
        Ok(MethodResult {
            report: LoopReport::new(&self.method, &cfg.protocol, truth.positions, &top1, None, None),
            yaw_err_deg: None,
            recall_at_k: None,
            key_recall_at_10: None,
            reranked_recall_at_10: None,
            ms_per_query: self.seconds.map(|s| s * 1e3 / n.max(1) as f64),
        })
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;

    /// A straight line out and back: frame i at x = i for i < 60, then x = 119 - i.
    fn line() -> Vec<Vector3<f64>> {
        (0..120).map(|i| Vector3::new(if i < 60 { i } else { 119 - i } as f64, 0.0, 0.0)).collect()
    }

    fn run(records: Vec<PeerRecord>) -> PeerRun {
        PeerRun { method: "peer".into(), frames: 120, seconds: Some(12.0), records }
    }

    #[test]
    fn a_peer_that_names_every_true_match_scores_like_the_oracle() {
        let positions = line();
        let yaws = vec![0.0; positions.len()];
        let truth = Truth { positions: &positions, yaws: &yaws };
        let cfg = PlaceEvalConfig::default();
        let records = (0..120)
            .filter(|&i| cfg.protocol.database_end(i).is_some_and(|e| 119 - i < e))
            .map(|i| PeerRecord { query: i, candidate: 119 - i, score: 10.0 })
            .collect();
        let r = run(records).evaluate(&truth, &cfg).unwrap();
        assert!(r.report.queries_with_loop > 0);
        assert_eq!(r.report.recall_at_1, 1.0);
        assert_eq!(r.report.ap_fn, 1.0);
        assert_eq!(r.report.ap_pairs, None);
        assert_eq!(r.ms_per_query, Some(100.0));
    }

    #[test]
    fn wrong_candidates_and_silence_score_nothing() {
        let positions = line();
        let yaws = vec![0.0; positions.len()];
        let truth = Truth { positions: &positions, yaws: &yaws };
        let cfg = PlaceEvalConfig::default();
        let wrong = run(vec![PeerRecord { query: 100, candidate: 0, score: 5.0 }]).evaluate(&truth, &cfg).unwrap();
        assert_eq!(wrong.report.recall_at_1, 0.0);
        assert_eq!(wrong.report.ap_fn, 0.0);
        let silent = run(Vec::new()).evaluate(&truth, &cfg).unwrap();
        assert_eq!(silent.report.recall_at_1, 0.0);
        assert_eq!((silent.report.ap_fn, silent.report.ap_fp), (0.0, 0.0), "detecting nothing is AP 0, not NaN");
    }

    #[test]
    fn the_best_scored_record_of_a_frame_wins_and_recent_candidates_are_dropped() {
        let cfg = PlaceEvalConfig::default();
        let records = vec![
            PeerRecord { query: 100, candidate: 10, score: 3.0 },
            PeerRecord { query: 100, candidate: 19, score: 9.0 },
            PeerRecord { query: 100, candidate: 99, score: 50.0 },
        ];
        let (top1, dropped) = run(records).top1(&cfg, 120).unwrap();
        assert_eq!(top1[100], Some((19, -9.0)));
        assert_eq!(dropped, 1, "frame 99 is one frame back, not in frame 100's database");
    }

    #[test]
    fn a_run_on_another_sequence_or_a_bad_record_is_refused_by_name() {
        let cfg = PlaceEvalConfig::default();
        let err = run(Vec::new()).top1(&cfg, 50).unwrap_err();
        assert!(err.to_string().contains("120 frames") && err.to_string().contains("50"), "{err}");
        let bad = run(vec![PeerRecord { query: 500, candidate: 1, score: 1.0 }]).top1(&cfg, 120).unwrap_err();
        assert!(bad.to_string().contains("record 0 (500 -> 1"), "{bad}");
        let nan = run(vec![PeerRecord { query: 100, candidate: 1, score: f64::NAN }]).top1(&cfg, 120).unwrap_err();
        assert!(nan.to_string().contains("NaN"), "{nan}");
    }

    #[test]
    fn a_damaged_file_names_itself() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("mc.json");
        std::fs::write(&path, r#"{"method": "MapClosures", "frames": 3, "records": [{"query": 1}]}"#).unwrap();
        let err = PeerRun::load(&path).unwrap_err();
        assert!(err.to_string().contains("mc.json") && err.to_string().contains("not a peer run"), "{err}");
        assert!(PeerRun::load(&dir.path().join("absent.json")).unwrap_err().to_string().contains("absent.json"));
    }
}
