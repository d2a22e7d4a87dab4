//! Baselines on the same BEV images and queries: a Scan-Context-style polar descriptor of
//! the density image (20 rings x 60 sectors over the 25 m disc, the largest density level
//! per bin; ring key in a kd-tree, 10 candidates, column-shift search), its ring-key
//! pre-filter alone, and our learned key alone (no verification).

use std::collections::BTreeMap;

use serde::Serialize;

use super::frames::{PreparedFrame, Variant, variant_image};
use super::place::nearest_keys;
use crate::baseline::scancontext::{CANDIDATES, ScanContext, ScanContextDb, pair_distance};
use crate::bev::sequence::{BevProtocol, BevQuery, BevSequence};
use crate::bev::{BevError, BevImage, LEVEL_GREY};

/// Recalls of one baseline.
#[derive(Clone, Debug, Default, Serialize)]
pub struct BaselineResult {
    /// Recall@1 on plain images.
    pub recall_at_1: f64,
    /// Recall@5 on plain images.
    pub recall_at_5: f64,
    /// Recall@10 on plain images.
    pub recall_at_10: f64,
    /// Recall@1 on rotated images, when evaluated.
    pub rotated_recall_at_1: Option<f64>,
}

/// The polar descriptor of a BEV image: each occupied pixel a point at its centre with its
/// density level as the "height".
pub fn polar_descriptor(img: &BevImage, resolution: f32, radius: f32) -> ScanContext {
    let c = (img.side / 2) as f32 + 0.5;
    let points = (0..img.pixels.len()).filter(|&i| img.pixels[i] > 0).map(|i| {
        let (row, col) = ((i / img.side) as f32, (i % img.side) as f32);
        [(c - row) * resolution, (c - col) * resolution, img.pixels[i] as f32 / LEVEL_GREY]
    });
    ScanContext::from_ground_points(points, radius)
}

/// Recall@1/5/10 of rankings (database frames, best first) against the queries' positives.
fn recalls(rankings: &[Vec<usize>], queries: &[BevQuery]) -> [f64; 3] {
    let n = queries.len().max(1) as f64;
    [1, 5, 10].map(|k| {
        rankings.iter().zip(queries).filter(|(r, q)| r.iter().take(k).any(|j| q.positives.contains(j))).count() as f64
            / n
    })
}

/// Run every baseline on one variant and record it in `out` (plain: the recalls; rotated:
/// `rotated_recall_at_1` of the same entry).
pub fn run_all(
    seq: &BevSequence,
    variant: &Variant,
    frames: &[PreparedFrame],
    queries: &[BevQuery],
    protocol: &BevProtocol,
    disc_px: f32,
    out: &mut BTreeMap<String, BaselineResult>,
) -> Result<(), BevError> {
    let split = protocol.split.min(seq.len());
    let resolution = 0.4;
    let radius = disc_px * resolution;
    let mut db = ScanContextDb::default();
    for i in 0..split {
        db.add(polar_descriptor(&variant_image(seq, i, variant.turns[i], disc_px)?, resolution, radius));
    }
    let (mut full, mut ring) = (Vec::new(), Vec::new());
    for q in queries {
        let d = polar_descriptor(&variant_image(seq, q.frame, variant.turns[q.frame], disc_px)?, resolution, radius);
        let cands = db.candidates(d.ring_key(), split, CANDIDATES);
        let mut scored: Vec<(f64, usize)> =
            cands.iter().map(|&j| (pair_distance(&d, db.get(j).expect("stored")).0, j)).collect();
        scored.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        full.push(scored.into_iter().map(|(_, j)| j).collect());
        ring.push(cands);
    }
    let key: Vec<Vec<usize>> = queries
        .iter()
        .map(|q| nearest_keys(&frames[q.frame].key, frames, split, 10).into_iter().map(|(j, _)| j).collect())
        .collect();
    for (name, rankings) in
        [("scan_context_density", full), ("scan_context_ring_key", ring), ("findernet_key_only", key)]
    {
        let [r1, r5, r10] = recalls(&rankings, queries);
        let e = out.entry(name.to_owned()).or_default();
        if variant.name == "rotated" {
            e.rotated_recall_at_1 = Some(r1);
        } else {
            (e.recall_at_1, e.recall_at_5, e.recall_at_10) = (r1, r5, r10);
        }
    }
    Ok(())
}
