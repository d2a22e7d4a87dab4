//! Latency over the time of a run: percentiles per minute of `(seconds into the run,
//! milliseconds)` samples, for the swarm and soak reports.

use serde::Serialize;

use findernet::eval::stats::quantile;

/// Latency of the samples that fell in one minute of the run.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct MinuteLatency {
    /// Minute of the run (0-based).
    pub minute: usize,
    /// Samples in that minute.
    pub count: usize,
    /// Median (ms).
    pub p50_ms: f64,
    /// 99th percentile (ms).
    pub p99_ms: f64,
}

/// Per minute of a run `duration` seconds long, the percentiles of the samples `(at_s,
/// latency_ms)` that fell in it (NaN for a minute without any).
pub fn by_minute(timed: &[(f64, f64)], duration: f64) -> Vec<MinuteLatency> {
    let minutes = (duration / 60.0).ceil().max(1.0) as usize;
    (0..minutes)
        .map(|m| {
            let mut v: Vec<f64> = timed.iter().filter(|t| (t.0 / 60.0) as usize == m).map(|t| t.1).collect();
            let (p50_ms, p99_ms) = (quantile(&mut v, 0.5), quantile(&mut v, 0.99));
            MinuteLatency { minute: m, count: v.len(), p50_ms, p99_ms }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Samples land in the minute of their time, and each minute's percentiles are its own.
    #[test]
    fn samples_fall_in_their_minute() {
        let timed = [(1.0, 10.0), (59.9, 30.0), (60.0, 100.0), (150.0, 7.0)];
        let m = by_minute(&timed, 150.0);
        assert_eq!(m.len(), 3);
        assert_eq!((m[0].count, m[1].count, m[2].count), (2, 1, 1));
        assert_eq!((m[1].p50_ms, m[2].p99_ms), (100.0, 7.0));
        assert!(m[0].p99_ms > 29.0 && m[0].p50_ms >= 10.0);
    }
}
