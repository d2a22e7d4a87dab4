//! Small summary statistics.

use serde::Serialize;

/// Median, 95th percentile, mean and maximum of a sample.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Summary {
    /// Number of values.
    pub count: usize,
    /// Arithmetic mean.
    pub mean: f64,
    /// 50th percentile.
    pub median: f64,
    /// 95th percentile.
    pub p95: f64,
    /// Largest value.
    pub max: f64,
}

/// The `q`-quantile (0..=1) of sorted values, linearly interpolated; NaN when empty.
pub fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    if sorted[lo] == sorted[hi] {
        // Also keeps infinite values (failures) from turning into NaN.
        return sorted[lo];
    }
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// The `q`-quantile (0..=1) of `values`, linearly interpolated; sorts them. NaN when
/// empty. The one quantile every report and benchmark uses.
pub fn quantile(values: &mut [f64], q: f64) -> f64 {
    values.sort_by(f64::total_cmp);
    quantile_sorted(values, q)
}

/// Summarise a sample (NaN fields when empty).
pub fn summarise(values: &[f64]) -> Summary {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let mean = if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 };
    Summary {
        count: v.len(),
        mean,
        median: quantile_sorted(&v, 0.5),
        p95: quantile_sorted(&v, 0.95),
        max: v.last().copied().unwrap_or(f64::NAN),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate() {
        let s = summarise(&[4.0, 1.0, 3.0, 2.0, 5.0]);
        assert_eq!((s.median, s.max, s.mean), (3.0, 5.0, 3.0));
        assert!((s.p95 - 4.8).abs() < 1e-12);
        assert!(summarise(&[]).median.is_nan());
    }
}
