//! Loop-detection evaluation: LCDNet's three protocols (AP-FP, AP-FN, AP-Pairs) and the
//! ground-truth-gated protocol of the official FinderNet code, for any method.
//!
//! Every method is evaluated from the same generic inputs: ground-truth `positions` (used here
//! ONLY to label outcomes, never to choose candidates) and what the method itself returned:
//! one best candidate per query, scored pairs, or a pair-distance function. Scores are
//! distances (smaller = more similar); see [`crate::eval::pr`] for the sweep and the AP.
//!
//! Reference: robot-learning-freiburg/LCDNet at 1fccda2, `evaluation/plot_PR_curve.py`
//! (`compute_PR` l. 17-81, `compute_PR_pairs` l. 84-107, `compute_AP` l. 110-114), and
//! gsc2001/FinderNet at cea0662, `Inference/Inference2.py` (l. 92-199).

use nalgebra::Vector3;
use serde::Serialize;

use crate::eval::pr::{Count, PrCurve, Scored, write_pr_svg};

/// Points kept per curve stored in a [`LoopReport`] (APs use the full curves).
pub const REPORT_CURVE_POINTS: usize = 1000;

/// LCDNet's query/database split and loop radius.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct LoopProtocol {
    /// First query frame (LCDNet: `range(100, last)`).
    pub min_query: usize,
    /// Frames just before a query that are not in its database: query `i` searches
    /// `j < i - exclude_recent` (LCDNet: `pair_dist[i, :i-50]`).
    pub exclude_recent: usize,
    /// A pair is a true loop when its positions are at most this far apart (metres, `<=`).
    pub positive_radius: f64,
}

impl Default for LoopProtocol {
    fn default() -> Self {
        Self { min_query: 100, exclude_recent: 50, positive_radius: 4.0 }
    }
}

/// A method's best candidate for one query: `(database frame, distance)`.
pub type TopOne = Option<(usize, f64)>;

impl LoopProtocol {
    /// End (exclusive) of query `i`'s database, or None when `i` is not a query.
    pub fn database_end(&self, i: usize) -> Option<usize> {
        (i >= self.min_query && i > self.exclude_recent).then(|| i - self.exclude_recent)
    }

    /// The query frames of a sequence of `n` frames.
    pub fn queries(&self, n: usize) -> impl Iterator<Item = usize> + '_ {
        (0..n).filter(|&i| self.database_end(i).is_some())
    }

    /// For each frame: whether it is a query with a real loop (some database frame within
    /// the radius). False for non-query frames.
    pub fn real_loops(&self, positions: &[Vector3<f64>]) -> Vec<bool> {
        let r2 = self.positive_radius * self.positive_radius;
        (0..positions.len())
            .map(|i| match self.database_end(i) {
                Some(end) => positions[..end].iter().any(|p| (p - positions[i]).norm_squared() <= r2),
                None => false,
            })
            .collect()
    }

    /// The `(i, j)` pairs of AP-Pairs for every `query_step`-th query (1 = all pairs).
    pub fn pairs(&self, n: usize, query_step: usize) -> Vec<(usize, usize)> {
        self.queries(n)
            .step_by(query_step.max(1))
            .flat_map(|i| (0..self.database_end(i).unwrap_or(0)).map(move |j| (i, j)))
            .collect()
    }

    /// Best candidate per frame from a pair-distance function, by brute force over each
    /// query's database (for methods that only score pairs). None for non-query frames.
    pub fn top1_from_pairs(&self, n: usize, mut distance: impl FnMut(usize, usize) -> f64) -> Vec<TopOne> {
        (0..n)
            .map(|i| {
                let end = self.database_end(i)?;
                (0..end).map(|j| (j, distance(i, j))).filter(|(_, d)| !d.is_nan()).min_by(|a, b| a.1.total_cmp(&b.1))
            })
            .collect()
    }

    /// LCDNet's top-1 protocols from each frame's best candidate (`top1[i]`, only read for
    /// query frames; `top1.len()` must equal `positions.len()`).
    ///
    /// Per query with candidate `j` at distance `d`, detected when `d <= threshold`
    /// (`plot_PR_curve.py` l. 49-79; `real` = a database frame within the radius, l. 28-33;
    /// `correct` = `|p_j - p_i| <= radius`, l. 41-42):
    ///
    /// | query             | protocol 1 (AP-FP) detected / rejected | protocol 2 (AP-FN) |
    /// |-------------------|-----------------------------------------|--------------------|
    /// | real, correct     | TP / FN                                 | TP / FN            |
    /// | real, wrong       | FP / FN                                 | FN / FN            |
    /// | no real loop      | FP / -                                  | FP / -             |
    ///
    /// Protocol 2 is l. 50-58: `tp = det & real & dist<=4`,
    /// `fn = (det & dist>4 & real) + (!det & real)`, `fp = det & dist>4 & !real`; its recall
    /// denominator is the number of queries with a real loop. Protocol 1 is l. 67-74:
    /// `fp = det & dist>4`, `fn = !det & real`; a detected wrong candidate of a real-loop query
    /// is an FP and not an FN, so its recall denominator is `tp + fn` at each threshold (not
    /// the number of real loops) and reaches 1 at the largest threshold whenever some query is
    /// correct. A query without a candidate (None or NaN distance) is never detected.
    ///
    /// # Panics
    /// If a candidate is not in its query's database or `top1` has the wrong length.
    pub fn top1_curves(&self, positions: &[Vector3<f64>], top1: &[TopOne]) -> TopOneCurves {
        assert_eq!(top1.len(), positions.len(), "one top-1 entry per frame");
        let real = self.real_loops(positions);
        let (mut p1, mut p2) = (Vec::new(), Vec::new());
        let (mut queries, mut with_loop, mut found) = (0, 0, 0);
        for i in self.queries(positions.len()) {
            queries += 1;
            let (score, correct) = match top1[i] {
                Some((j, d)) if !d.is_nan() => {
                    let end = self.database_end(i).unwrap_or(0);
                    assert!(j < end, "candidate {j} of query {i} is not in its database (< {end})");
                    (d, (positions[j] - positions[i]).norm() <= self.positive_radius)
                }
                _ => (f64::NAN, false),
            };
            with_loop += usize::from(real[i]);
            found += usize::from(real[i] && correct);
            let (c1, c2) = match (real[i], correct) {
                (true, true) => ((Count::Tp, Count::Fn), (Count::Tp, Count::Fn)),
                (true, false) => ((Count::Fp, Count::Fn), (Count::Fn, Count::Fn)),
                (false, _) => ((Count::Fp, Count::Tn), (Count::Fp, Count::Tn)),
            };
            p1.push(Scored { score, detected: c1.0, rejected: c1.1 });
            p2.push(Scored { score, detected: c2.0, rejected: c2.1 });
        }
        let fp = PrCurve::sweep(&p1);
        let fn_ = PrCurve::sweep(&p2);
        TopOneCurves {
            ap_fp: fp.average_precision(),
            ap_fn: fn_.average_precision(),
            fp,
            fn_,
            queries,
            queries_with_loop: real.iter().filter(|&&r| r).count(),
            recall_at_1: found as f64 / with_loop.max(1) as f64,
        }
    }

    /// AP-Pairs curve over caller-scored pairs `(i, j, distance)` (all pairs or a subsample):
    /// a pair is positive when `|p_i - p_j| <= radius` (`compute_PR_pairs`, l. 90-105, with
    /// its default `ignore_below = -1`, i.e. nothing ignored).
    ///
    /// # Panics
    /// If some `j` is not in query `i`'s database.
    pub fn pairs_curve(&self, positions: &[Vector3<f64>], pairs: &[(usize, usize, f64)]) -> PrCurve {
        let items: Vec<(f64, bool)> = pairs
            .iter()
            .map(|&(i, j, d)| {
                let end = self.database_end(i).unwrap_or(0);
                assert!(j < end, "pair ({i}, {j}) is not a query/database pair (j < {end})");
                (d, (positions[i] - positions[j]).norm() <= self.positive_radius)
            })
            .collect();
        PrCurve::from_labelled(&items)
    }
}

/// Results of the two top-1 protocols.
#[derive(Clone, Debug, Serialize)]
pub struct TopOneCurves {
    /// Protocol 1 (AP-FP) average precision.
    pub ap_fp: f64,
    /// Protocol 2 (AP-FN) average precision.
    pub ap_fn: f64,
    /// Protocol 1 curve.
    pub fp: PrCurve,
    /// Protocol 2 curve.
    pub fn_: PrCurve,
    /// Number of query frames.
    pub queries: usize,
    /// Queries with a real loop in their database.
    pub queries_with_loop: usize,
    /// Share of the queries with a real loop whose top-1 candidate is one (no threshold).
    pub recall_at_1: f64,
}

/// The evaluation of the official FinderNet code (`Inference/Inference2.py`).
///
/// **It uses ground truth at inference time**: each query only sees the database frames
/// within `gate_radius` of its TRUE position, so most wrong places are removed before the
/// method is asked anything. Its AP is optimistic and not comparable with LCDNet's protocols;
/// report it only next to them, under this name.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct GatedProtocol {
    /// First query (`range(dont_consider_past + 1, ...)` = 52).
    pub first_query: usize,
    /// Query stride (every 10th frame).
    pub query_step: usize,
    /// Database of query `i` is `j < i - exclude_recent` (`Dist[0 : index - 51]`).
    pub exclude_recent: usize,
    /// Candidates are database frames strictly closer than this to the true pose (30 m).
    pub gate_radius: f64,
    /// A candidate is a true loop when strictly closer than this (3 m).
    pub positive_radius: f64,
}

impl Default for GatedProtocol {
    fn default() -> Self {
        Self { first_query: 52, query_step: 10, exclude_recent: 51, gate_radius: 30.0, positive_radius: 3.0 }
    }
}

/// Result of [`gated_ap`].
#[derive(Clone, Debug, Serialize)]
pub struct GatedResult {
    /// The official number: AP over all (query, gated candidate) pairs, as
    /// `precision_recall_curve(GT, -distance)` in `Inference2.py` l. 188-199.
    pub ap: f64,
    /// Top-1 among the gated candidates, counted as LCDNet's protocol 2 (a wrong best
    /// candidate while a gated candidate is a true loop is a false negative).
    pub ap_top1: f64,
    /// Queries with at least one gated candidate (the official code skips the others).
    pub queries: usize,
    /// Of these, queries with a gated candidate within the positive radius.
    pub queries_with_loop: usize,
    /// Number of scored (query, candidate) pairs.
    pub pairs: usize,
    /// Curve of `ap`.
    pub curve: PrCurve,
    /// Curve of `ap_top1`.
    pub curve_top1: PrCurve,
}

/// The (query, candidate) pairs that [`gated_ap`] scores, in its order (so a caller can
/// score them in batches first).
pub fn gated_pairs(positions: &[Vector3<f64>], cfg: &GatedProtocol) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for i in (cfg.first_query..positions.len()).step_by(cfg.query_step.max(1)) {
        let Some(end) = i.checked_sub(cfg.exclude_recent) else { continue };
        out.extend((0..end).filter(|&j| (positions[j] - positions[i]).norm() < cfg.gate_radius).map(|j| (i, j)));
    }
    out
}

/// FinderNet's ground-truth-gated evaluation (see [`GatedProtocol`]: optimistic, it uses the
/// TRUE poses to choose the candidates). `distance(i, j)` is the method's pair distance;
/// it is called only for gated pairs. The official script keeps only the all-pairs AP
/// (`ap`); its commented-out top-1 variant (l. 218-221) labels a query by whether any gated
/// candidate is a loop regardless of which candidate won, which `ap_top1` does not copy.
pub fn gated_ap(
    positions: &[Vector3<f64>],
    cfg: &GatedProtocol,
    mut distance: impl FnMut(usize, usize) -> f64,
) -> GatedResult {
    let mut pair_items = Vec::new();
    let mut top1_items = Vec::new();
    let (mut queries, mut with_loop) = (0, 0);
    for i in (cfg.first_query..positions.len()).step_by(cfg.query_step.max(1)) {
        let Some(end) = i.checked_sub(cfg.exclude_recent) else { continue };
        let mut best: Option<(f64, bool)> = None;
        let mut any_loop = false;
        let mut any = false;
        for j in 0..end {
            let gap = (positions[j] - positions[i]).norm();
            if gap >= cfg.gate_radius {
                continue;
            }
            any = true;
            let positive = gap < cfg.positive_radius;
            any_loop |= positive;
            let d = distance(i, j);
            pair_items.push((d, positive));
            if !d.is_nan() && best.is_none_or(|(bd, _)| d < bd) {
                best = Some((d, positive));
            }
        }
        if !any {
            continue;
        }
        queries += 1;
        with_loop += usize::from(any_loop);
        let (score, correct) = best.unwrap_or((f64::NAN, false));
        top1_items.push(match (any_loop, correct) {
            (true, true) => Scored { score, detected: Count::Tp, rejected: Count::Fn },
            (true, false) => Scored { score, detected: Count::Fn, rejected: Count::Fn },
            (false, _) => Scored { score, detected: Count::Fp, rejected: Count::Tn },
        });
    }
    let curve = PrCurve::from_labelled(&pair_items);
    let curve_top1 = PrCurve::sweep(&top1_items);
    GatedResult {
        ap: curve.average_precision(),
        ap_top1: curve_top1.average_precision(),
        queries,
        queries_with_loop: with_loop,
        pairs: pair_items.len(),
        curve,
        curve_top1,
    }
}

/// Everything one method scored on one sequence, under every protocol.
#[derive(Clone, Debug, Serialize)]
pub struct LoopReport {
    /// Method name.
    pub method: String,
    /// The LCDNet split used.
    pub protocol: LoopProtocol,
    /// Number of query frames.
    pub queries: usize,
    /// Queries with a real loop.
    pub queries_with_loop: usize,
    /// Protocol 1 (LCDNet AP-FP).
    pub ap_fp: f64,
    /// Protocol 2 (LCDNet AP-FN).
    pub ap_fn: f64,
    /// Share of the queries with a real loop whose top-1 candidate is a true loop.
    pub recall_at_1: f64,
    /// AP-Pairs over the scored pairs, when given.
    pub ap_pairs: Option<f64>,
    /// Number of scored pairs behind `ap_pairs`.
    pub pairs: usize,
    /// FinderNet's ground-truth-gated AP (optimistic, see [`GatedProtocol`]), when run.
    pub gated_ap: Option<f64>,
    /// Top-1 variant of the gated AP, when run.
    pub gated_top1_ap: Option<f64>,
    /// Protocol 1 curve (at most [`REPORT_CURVE_POINTS`] points).
    pub curve_fp: PrCurve,
    /// Protocol 2 curve (decimated likewise).
    pub curve_fn: PrCurve,
    /// AP-Pairs curve (decimated likewise).
    pub curve_pairs: Option<PrCurve>,
    /// Gated all-pairs curve (decimated likewise).
    pub curve_gated: Option<PrCurve>,
}

impl LoopReport {
    /// Evaluate one method: its best candidate per frame (`top1`, see
    /// [`LoopProtocol::top1_curves`]), optionally scored pairs and a gated result.
    pub fn new(
        method: &str,
        protocol: &LoopProtocol,
        positions: &[Vector3<f64>],
        top1: &[TopOne],
        pairs: Option<&[(usize, usize, f64)]>,
        gated: Option<&GatedResult>,
    ) -> Self {
        let t = protocol.top1_curves(positions, top1);
        let pair_curve = pairs.map(|p| protocol.pairs_curve(positions, p));
        Self {
            method: method.to_owned(),
            protocol: *protocol,
            queries: t.queries,
            queries_with_loop: t.queries_with_loop,
            ap_fp: t.ap_fp,
            ap_fn: t.ap_fn,
            recall_at_1: t.recall_at_1,
            ap_pairs: pair_curve.as_ref().map(PrCurve::average_precision),
            pairs: pairs.map_or(0, <[_]>::len),
            gated_ap: gated.map(|g| g.ap),
            gated_top1_ap: gated.map(|g| g.ap_top1),
            curve_fp: t.fp.decimated(REPORT_CURVE_POINTS),
            curve_fn: t.fn_.decimated(REPORT_CURVE_POINTS),
            curve_pairs: pair_curve.map(|c| c.decimated(REPORT_CURVE_POINTS)),
            curve_gated: gated.map(|g| g.curve.decimated(REPORT_CURVE_POINTS)),
        }
    }

    /// One line naming every protocol and its AP.
    pub fn summary(&self) -> String {
        let opt = |v: Option<f64>| v.map_or_else(|| "-".to_owned(), |v| format!("{v:.4}"));
        format!(
            "{}: AP-FP {:.4}  AP-FN {:.4}  R@1 {:.4}  AP-Pairs {}  gated(GT, optimistic) {} / top-1 {}  \
             [{} queries, {} with a real loop]",
            self.method,
            self.ap_fp,
            self.ap_fn,
            self.recall_at_1,
            opt(self.ap_pairs),
            opt(self.gated_ap),
            opt(self.gated_top1_ap),
            self.queries,
            self.queries_with_loop
        )
    }

    /// Plot this report's curves as an SVG.
    pub fn write_svg(&self, path: &std::path::Path) -> std::io::Result<()> {
        let mut curves = vec![("AP-FP (protocol 1)", &self.curve_fp), ("AP-FN (protocol 2)", &self.curve_fn)];
        if let Some(c) = &self.curve_pairs {
            curves.push(("AP-Pairs", c));
        }
        if let Some(c) = &self.curve_gated {
            curves.push(("gated (uses GT poses)", c));
        }
        write_pr_svg(path, &curves, &self.method)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    /// 8 frames on the x axis; queries 4..=7 (min_query 4, exclude_recent 2).
    /// Query 4 (db 0..2) loops with 0, 5 (db 0..3) with 1, 6 (db 0..4) has none,
    /// 7 (db 0..5) loops with 2.
    fn scene() -> (LoopProtocol, Vec<Vector3<f64>>) {
        let xs = [0.0, 10.0, 20.0, 30.0, 0.5, 10.5, 100.0, 20.5];
        let p = LoopProtocol { min_query: 4, exclude_recent: 2, positive_radius: 1.0 };
        (p, xs.iter().map(|&x| Vector3::new(x, 0.0, 0.0)).collect())
    }

    #[test]
    fn split_and_real_loops() {
        let (p, pos) = scene();
        assert_eq!(p.queries(8).collect::<Vec<_>>(), vec![4, 5, 6, 7]);
        assert_eq!(p.database_end(5), Some(3));
        assert_eq!(p.real_loops(&pos), vec![false, false, false, false, true, true, false, true]);
        assert_eq!(p.pairs(8, 1).len(), 2 + 3 + 4 + 5);
        assert_eq!(p.pairs(8, 2), vec![(4, 0), (4, 1), (6, 0), (6, 1), (6, 2), (6, 3)]);
        let d = LoopProtocol::default();
        assert_eq!((d.database_end(99), d.database_end(100)), (None, Some(50)));
    }

    #[test]
    fn protocols_differ_by_hand() {
        let (p, pos) = scene();
        // q4 correct .1, q5 wrong .3 (loop exists), q6 wrong .2 (no loop), q7 correct .4.
        let mut top1 = vec![None; 8];
        top1[4] = Some((0, 0.1));
        top1[5] = Some((0, 0.3));
        top1[6] = Some((1, 0.2));
        top1[7] = Some((2, 0.4));
        let t = p.top1_curves(&pos, &top1);
        assert_eq!((t.queries, t.queries_with_loop), (4, 3));
        // Protocol 1: (p, r) = (1, 1/3), (1/2, 1/3), (1/3, 1/2), (1/2, 1):
        // AP = 1/3 + 0 + (1/6)(1/3) + (1/2)(1/2) = 23/36.
        let r1: Vec<(f64, f64)> = t.fp.points.iter().map(|q| (q.precision, q.recall)).collect();
        let want1 = [(1.0, 1.0 / 3.0), (0.5, 1.0 / 3.0), (1.0 / 3.0, 0.5), (0.5, 1.0)];
        assert!(r1.iter().zip(want1).all(|(a, b)| close(a.0, b.0) && close(a.1, b.1)), "{r1:?}");
        assert!(close(t.ap_fp, 23.0 / 36.0));
        assert!(close(t.fp.average_precision_lcdnet_literal(), 11.0 / 36.0));
        // Protocol 2: q5 is an FN at every threshold: (1, 1/3), (1/2, 1/3) x2, (2/3, 2/3):
        // AP = 1/3 + (1/3)(2/3) = 5/9.
        assert!(close(t.ap_fn, 5.0 / 9.0));
    }

    #[test]
    fn perfect_method_and_ties() {
        let (p, pos) = scene();
        let mut top1 = vec![None; 8];
        top1[4] = Some((0, 0.1));
        top1[5] = Some((1, 0.2));
        top1[6] = Some((1, 0.9));
        top1[7] = Some((2, 0.3));
        let t = p.top1_curves(&pos, &top1);
        assert!(close(t.ap_fp, 1.0) && close(t.ap_fn, 1.0));
        // All tied at one score, q5 now wrong: one threshold, P1 = (tp 2, fp 2) -> p 1/2, r 1.
        for (q, cand) in [(4, 0), (5, 0), (6, 1), (7, 2)] {
            top1[q] = Some((cand, 0.5));
        }
        let t = p.top1_curves(&pos, &top1);
        assert_eq!(t.fp.points.len(), 1);
        assert!(close(t.ap_fp, 0.5));
        // P2: tp 2, fp 1, fn 1 -> p 2/3, r 2/3.
        assert!(close(t.ap_fn, 4.0 / 9.0));
    }

    #[test]
    fn no_loop_and_no_candidate() {
        let (p, mut pos) = scene();
        for (k, q) in pos.iter_mut().enumerate() {
            q.y = 50.0 * k as f64;
        }
        let top1 = vec![None, None, None, None, Some((0, 0.1)), None, Some((1, 0.2)), None];
        let t = p.top1_curves(&pos, &top1);
        assert_eq!(t.queries_with_loop, 0);
        assert!(t.ap_fp.is_nan() && t.ap_fn.is_nan());
        // With loops, a query without a candidate is never detected (an FN).
        let (p, pos) = scene();
        let top1 = vec![None, None, None, None, Some((0, 0.1)), None, None, None];
        let t = p.top1_curves(&pos, &top1);
        assert!(close(t.ap_fn, 1.0 / 3.0));
        assert!(close(t.ap_fp, 1.0 / 3.0));
    }

    #[test]
    fn pairs_and_brute_force_top1() {
        let (p, pos) = scene();
        // Positives: (4,0), (5,1), (7,2). Sorted: (6,0) .05 neg, (4,0) .1 pos, (4,1) .2 neg,
        // (5,1) .3 pos, (7,2) .4 pos: (p, r) = (0,0), (1/2,1/3), (1/3,1/3), (1/2,2/3), (3/5,1).
        // AP = (1/3)(1/2) + (1/3)(1/2) + (1/3)(3/5) = 1/6 + 1/6 + 1/5 = 8/15.
        let pairs = [(6, 0, 0.05), (4, 0, 0.1), (4, 1, 0.2), (5, 1, 0.3), (7, 2, 0.4)];
        assert!(close(p.pairs_curve(&pos, &pairs).average_precision(), 8.0 / 15.0));
        // Distance = position gap: the brute-force top-1 is always the nearest frame.
        let top1 = p.top1_from_pairs(8, |i, j| (pos[i] - pos[j]).norm());
        assert_eq!(top1[4], Some((0, 0.5)));
        assert_eq!(top1[6].map(|t| t.0), Some(3));
        assert_eq!(top1[3], None);
        let all: Vec<_> = p.pairs(8, 1).into_iter().map(|(i, j)| (i, j, (pos[i] - pos[j]).norm())).collect();
        let report = LoopReport::new("oracle", &p, &pos, &top1, Some(&all), None);
        assert!(close(report.ap_pairs.unwrap(), 1.0) && close(report.ap_fn, 1.0));
        let json = serde_json::to_string(&report).unwrap();
        assert!(json.contains("\"ap_fp\"") && json.contains("\"curve_fn\""));
        assert!(report.summary().contains("AP-FN 1.0000"));
    }

    #[test]
    #[should_panic(expected = "not in its database")]
    fn candidate_outside_database_panics() {
        let (p, pos) = scene();
        let mut top1 = vec![None; 8];
        top1[4] = Some((2, 0.1));
        p.top1_curves(&pos, &top1);
    }

    #[test]
    fn gated_by_hand() {
        // Queries 3 and 5 (first 3, step 2, exclude 2): db of 3 = {0}, of 5 = {0, 1, 2}.
        let xs = [0.0, 20.0, 100.0, 1.0, 0.0, 19.0];
        let pos: Vec<Vector3<f64>> = xs.iter().map(|&x| Vector3::new(x, 0.0, 0.0)).collect();
        let cfg =
            GatedProtocol { first_query: 3, query_step: 2, exclude_recent: 2, gate_radius: 30.0, positive_radius: 3.0 };
        // q3: candidate 0 (loop, gap 1). q5: candidates 0 (gap 19, neg) and 1 (gap 1, loop);
        // frame 2 is outside the gate and never scored.
        let dist = |i: usize, j: usize| match (i, j) {
            (3, 0) => 0.4,
            (5, 0) => 0.1,
            (5, 1) => 0.3,
            _ => panic!("scored an ungated pair ({i}, {j})"),
        };
        let g = gated_ap(&pos, &cfg, dist);
        assert_eq!((g.queries, g.queries_with_loop, g.pairs), (2, 2, 3));
        // Pairs: .1 neg, .3 pos, .4 pos: (0,0), (1/2,1/2), (2/3,1): AP = 1/4 + 1/3 = 7/12.
        assert!(close(g.ap, 7.0 / 12.0));
        // Top-1: q5 picks 0 (wrong, loop exists): FN always; q3 TP at .4: (1, 1/2): AP 1/2.
        assert!(close(g.ap_top1, 0.5));
    }
}
