//! Precision-recall curves and average precision, computed the way LCDNet's evaluation does
//! (robot-learning-freiburg/LCDNet, `evaluation/plot_PR_curve.py`), plus a plain SVG plot.
//!
//! Scores are distances: smaller means more similar, and an item is *detected* at a threshold
//! `t` when `score <= t`. The sweep visits every distinct score once, in ascending order (as
//! `np.unique(detected_loop)` does), so tied scores enter together at one threshold.
//!
//! What an item counts as (true positive, false positive, false negative or nothing) may
//! depend on whether it is detected; [`Scored`] states both, which covers plain binary
//! classification ([`Scored::labelled`]) and LCDNet's two top-1 protocols (see
//! [`crate::eval::loops`]).
//!
//! Conventions (the same as LCDNet's code where it defines them):
//! - precision = TP / (TP + FP), and 1 when nothing is detected (`plot_PR_curve.py` l. 59-62);
//! - recall = TP / (TP + FN), and 0 when TP + FN = 0 (numpy would give NaN there);
//! - items with a NaN score are never detected;
//! - with no positive item at all (nothing that could be a TP or FN) the curve is empty and
//!   its average precision is NaN: "no loops to find" is not a score of 0 or 1.

use std::path::Path;

use serde::Serialize;

use crate::chart::{Chart, Panel, Series};

/// What one item counts as at a given threshold.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Count {
    /// True positive.
    Tp,
    /// False positive.
    Fp,
    /// False negative.
    Fn,
    /// Counted nowhere (a true negative).
    Tn,
}

impl Count {
    fn index(self) -> usize {
        match self {
            Count::Tp => 0,
            Count::Fp => 1,
            Count::Fn => 2,
            Count::Tn => 3,
        }
    }
}

/// One item of a threshold sweep: its score and what it counts as when detected
/// (`score <= threshold`) or rejected.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scored {
    /// Distance-like score (smaller = more similar); NaN = never detected.
    pub score: f64,
    /// What the item counts as when detected.
    pub detected: Count,
    /// What the item counts as when rejected.
    pub rejected: Count,
}

impl Scored {
    /// A binary-classification item: a positive is TP when detected and FN otherwise, a
    /// negative is FP when detected and nothing otherwise.
    pub fn labelled(score: f64, positive: bool) -> Self {
        if positive {
            Self { score, detected: Count::Tp, rejected: Count::Fn }
        } else {
            Self { score, detected: Count::Fp, rejected: Count::Tn }
        }
    }

    fn is_positive(&self) -> bool {
        matches!(self.detected, Count::Tp | Count::Fn) || matches!(self.rejected, Count::Tp | Count::Fn)
    }
}

/// One point of a precision-recall curve.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PrPoint {
    /// Distance threshold: items with `score <= threshold` are detected.
    pub threshold: f64,
    /// Precision at this threshold.
    pub precision: f64,
    /// Recall at this threshold.
    pub recall: f64,
}

/// A precision-recall curve, one point per distinct score in ascending threshold order.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct PrCurve {
    /// The points, by ascending threshold.
    pub points: Vec<PrPoint>,
}

impl PrCurve {
    /// Sweep the threshold over every distinct finite-or-infinite score of `items`.
    /// Empty when no item is a positive (see the module notes); one point at recall 0 when
    /// there are positives but no item has a score (a method that detects nothing).
    pub fn sweep(items: &[Scored]) -> Self {
        if !items.iter().any(Scored::is_positive) {
            return Self::default();
        }
        // [tp, fp, fn, tn] with everything rejected.
        let mut counts = [0usize; 4];
        for s in items {
            counts[s.rejected.index()] += 1;
        }
        let mut order: Vec<&Scored> = items.iter().filter(|s| !s.score.is_nan()).collect();
        order.sort_by(|a, b| a.score.partial_cmp(&b.score).expect("NaN filtered out"));
        if order.is_empty() {
            // Positives, and nothing ever detected: recall 0 at every threshold (AP 0).
            return Self { points: vec![PrPoint { threshold: f64::NEG_INFINITY, precision: 1.0, recall: 0.0 }] };
        }
        let mut points = Vec::new();
        let mut k = 0;
        while k < order.len() {
            let threshold = order[k].score;
            while k < order.len() && order[k].score == threshold {
                counts[order[k].rejected.index()] -= 1;
                counts[order[k].detected.index()] += 1;
                k += 1;
            }
            let [tp, fp, fneg, _] = counts.map(|c| c as f64);
            let precision = if tp + fp > 0.0 { tp / (tp + fp) } else { 1.0 };
            let recall = if tp + fneg > 0.0 { tp / (tp + fneg) } else { 0.0 };
            points.push(PrPoint { threshold, precision, recall });
        }
        Self { points }
    }

    /// Binary classification of `(score, is_positive)` items: the same curve as
    /// scikit-learn's `precision_recall_curve(labels, -score)`, in ascending threshold order.
    pub fn from_labelled(items: &[(f64, bool)]) -> Self {
        let scored: Vec<Scored> = items.iter().map(|&(s, p)| Scored::labelled(s, p)).collect();
        Self::sweep(&scored)
    }

    /// Average precision `sum_k (r_k - r_{k-1}) * p_k` over the points in threshold order,
    /// with `r_0 = 0` (rectangle sum, no interpolation); NaN for an empty curve.
    ///
    /// This is `compute_AP` of `plot_PR_curve.py` (l. 110-114) with the first rectangle
    /// `r_1 * p_1` kept, and equals scikit-learn's `average_precision_score` for binary
    /// labels. LCDNet's `compute_AP` starts its loop at index 1 and so drops `r_1 * p_1`;
    /// [`PrCurve::average_precision_lcdnet_literal`] reproduces that.
    pub fn average_precision(&self) -> f64 {
        if self.points.is_empty() {
            return f64::NAN;
        }
        let mut prev = 0.0;
        let mut ap = 0.0;
        for p in &self.points {
            ap += (p.recall - prev) * p.precision;
            prev = p.recall;
        }
        ap
    }

    /// LCDNet's `compute_AP` verbatim: `sum_{k >= 2} (r_k - r_{k-1}) * p_k`, i.e. the first
    /// point is the baseline (a perfect detector whose positives all share one score gets 0).
    /// NaN for an empty curve. Kept only to reproduce published numbers.
    pub fn average_precision_lcdnet_literal(&self) -> f64 {
        if self.points.is_empty() {
            return f64::NAN;
        }
        self.points.windows(2).map(|w| (w[1].recall - w[0].recall) * w[1].precision).sum()
    }

    /// Largest F1 score over the points (NaN for an empty curve).
    pub fn max_f1(&self) -> f64 {
        self.points
            .iter()
            .map(|p| {
                let s = p.precision + p.recall;
                if s > 0.0 { 2.0 * p.precision * p.recall / s } else { 0.0 }
            })
            .fold(f64::NAN, f64::max)
    }

    /// At most `max_points` points (at least 2) taken at evenly spaced indices, keeping the
    /// first and last: for storing or drawing curves of millions of pairs. Compute the
    /// average precision on the full curve.
    pub fn decimated(&self, max_points: usize) -> Self {
        let n = self.points.len();
        let m = max_points.max(2);
        if n <= m {
            return self.clone();
        }
        let points = (0..m).map(|k| self.points[k * (n - 1) / (m - 1)]).collect();
        Self { points }
    }
}

/// Average precision of a curve (see [`PrCurve::average_precision`]).
pub fn average_precision(curve: &PrCurve) -> f64 {
    curve.average_precision()
}

/// An SVG document plotting precision (y) against recall (x), both on `0..1`, with a grid,
/// a legend and one coloured polyline per `(label, curve)`. Curves are drawn decimated to
/// 2000 points; points with a non-finite coordinate are skipped.
pub fn pr_svg(curves: &[(&str, &PrCurve)], title: &str) -> String {
    let series = curves
        .iter()
        .map(|(label, c)| {
            Series::new(*label, c.decimated(2000).points.iter().map(|p| (p.recall, p.precision)).collect())
        })
        .collect();
    let panel = Panel {
        title: title.into(),
        x_label: "Recall".into(),
        y_label: "Precision".into(),
        x_range: Some((0.0, 1.0)),
        y_range: Some((0.0, 1.0)),
        series,
        ..Panel::default()
    };
    Chart::new(600.0, 560.0, vec![panel]).svg()
}

/// Write [`pr_svg`] to `path`.
pub fn write_pr_svg(path: &Path, curves: &[(&str, &PrCurve)], title: &str) -> std::io::Result<()> {
    std::fs::write(path, pr_svg(curves, title))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn labelled_ap_matches_hand_value() {
        // Ascending distance: neg .05, pos .1, neg .2, pos .3.
        // Points (p, r): (0, 0), (1/2, 1/2), (1/3, 1/2), (1/2, 1). AP = .5*.5 + .5*.5 = .5,
        // which is also sklearn's average_precision_score([0,1,0,1], -score).
        let c = PrCurve::from_labelled(&[(0.1, true), (0.2, false), (0.3, true), (0.05, false)]);
        assert_eq!(c.points.len(), 4);
        assert!(close(c.points[0].precision, 0.0) && close(c.points[0].recall, 0.0));
        assert!(close(c.average_precision(), 0.5));
        // LCDNet's literal compute_AP drops the first rectangle (zero here).
        assert!(close(c.average_precision_lcdnet_literal(), 0.5));
        assert!(close(c.max_f1(), 2.0 / 3.0));
    }

    #[test]
    fn perfect_and_tied() {
        let perfect = PrCurve::from_labelled(&[(0.1, true), (0.2, true), (0.9, false)]);
        assert!(close(perfect.average_precision(), 1.0));
        assert!(close(perfect.average_precision_lcdnet_literal(), 0.5));
        // Ties enter together: one threshold, p = 1/2, r = 1.
        let tied = PrCurve::from_labelled(&[(0.5, true), (0.5, false)]);
        assert_eq!(tied.points.len(), 1);
        assert!(close(tied.average_precision(), 0.5));
        assert!(close(tied.average_precision_lcdnet_literal(), 0.0));
    }

    #[test]
    fn no_positive_is_nan_and_nan_scores_never_detected() {
        let none = PrCurve::from_labelled(&[(0.1, false), (0.2, false)]);
        assert!(none.points.is_empty());
        assert!(average_precision(&none).is_nan());
        let c = PrCurve::from_labelled(&[(0.1, true), (f64::NAN, true)]);
        assert_eq!(c.points.len(), 1);
        assert!(close(c.average_precision(), 0.5));
        let silent = PrCurve::from_labelled(&[(f64::NAN, true), (f64::NAN, false)]);
        assert_eq!(silent.average_precision(), 0.0, "positives never detected: AP 0, not NaN");
        assert_eq!(silent.max_f1(), 0.0);
    }

    #[test]
    fn decimation_keeps_ends() {
        let items: Vec<(f64, bool)> = (0..1000).map(|k| (k as f64, k % 3 == 0)).collect();
        let c = PrCurve::from_labelled(&items);
        let d = c.decimated(10);
        assert_eq!(d.points.len(), 10);
        assert_eq!(d.points[0], c.points[0]);
        assert_eq!(d.points[9], c.points[999]);
    }

    #[test]
    fn svg_is_well_formed() {
        let c = PrCurve::from_labelled(&[(0.1, true), (0.2, false), (0.3, true)]);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("pr.svg");
        write_pr_svg(&path, &[("a <b>", &c), ("empty", &PrCurve::default())], "PR & co").unwrap();
        let s = std::fs::read_to_string(&path).unwrap();
        assert!(s.starts_with("<svg") && s.trim_end().ends_with("</svg>"));
        assert_eq!(s.matches("<polyline").count(), 2);
        assert!(s.contains("a &lt;b&gt;") && s.contains("PR &amp; co"));
    }
}
