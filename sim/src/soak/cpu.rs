//! CPU time over a soak: every process's (`findernet_link::procstats`) and the whole
//! machine's, read from `/proc` with the memory samples and summed per minute of the run. It tells what the broker's cost
//! per keyframe does as the map fills, and whether a slow stretch was the broker's own
//! work, the agents', or the machine (a busy machine, or time the hypervisor took away:
//! steal).

use std::collections::BTreeMap;

use findernet_link::procstats::TICKS_PER_S;
use serde::{Deserialize, Serialize};

/// The machine's CPU time so far, summed over its cores (seconds), from `/proc/stat`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MachineTimes {
    /// Running something: user, nice, system, irq and softirq time.
    pub busy_s: f64,
    /// Idle, or waiting for IO.
    pub idle_s: f64,
    /// Taken by the hypervisor for other guests while this one wanted to run.
    pub steal_s: f64,
}

impl MachineTimes {
    /// Now, or `None` where `/proc/stat` cannot be read.
    pub fn now() -> Option<Self> {
        parse_machine(&std::fs::read_to_string("/proc/stat").ok()?)
    }

    fn total(&self) -> f64 {
        self.busy_s + self.idle_s + self.steal_s
    }
}

/// The share of the machine the hypervisor took from `a` to `b` (percent; 0 when no time
/// passed).
fn steal_pct(a: &MachineTimes, b: &MachineTimes) -> f64 {
    let total = b.total() - a.total();
    if total > 0.0 { 100.0 * (b.steal_s - a.steal_s) / total } else { 0.0 }
}

/// The `cpu` line of a `/proc/stat` text: user nice system idle iowait irq softirq steal.
fn parse_machine(stat: &str) -> Option<MachineTimes> {
    let line = stat.lines().find(|l| l.starts_with("cpu "))?;
    let ticks: Vec<f64> = line.split_whitespace().skip(1).map(str::parse).collect::<Result<_, _>>().ok()?;
    let sum = |columns: &[usize]| columns.iter().map(|&k| ticks.get(k)).sum::<Option<f64>>().map(|t| t / TICKS_PER_S);
    Some(MachineTimes { busy_s: sum(&[0, 1, 2, 5, 6])?, idle_s: sum(&[3, 4])?, steal_s: sum(&[7]).unwrap_or(0.0) })
}

/// CPU use in one minute of the run.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct MinuteCpu {
    /// Minute of the run (0-based).
    pub minute: usize,
    /// Cores the broker used on average (all shards).
    pub broker_cores: f64,
    /// Cores all agents used on average.
    pub agents_cores: f64,
    /// Share of the machine's cores running something (percent).
    pub machine_busy_pct: f64,
    /// Share of the machine's time the hypervisor took (steal, percent).
    pub steal_pct: f64,
    /// The broker's CPU per keyframe acknowledged in the minute (ms; NaN without any).
    pub broker_ms_per_keyframe: f64,
}

/// The increments of a series of cumulative `(seconds into the run, value)` samples, each
/// at the middle of its interval. A value that falls is a process started again: its
/// increment is what the new process used (a restart whose new process used more by its
/// first sample than the old one had goes unseen; samples are a second apart).
fn increments(series: &[(f64, f64)]) -> impl Iterator<Item = (f64, f64)> + '_ {
    series.windows(2).map(|w| (0.5 * (w[0].0 + w[1].0), if w[1].1 >= w[0].1 { w[1].1 - w[0].1 } else { w[1].1 }))
}

/// Whether a process of the CPU samples is a broker (`broker`, or shard `broker_<k>`).
fn is_broker(name: &str) -> bool {
    name.starts_with("broker")
}

/// The brokers' CPU per keyframe acknowledged in `[from, to)` s of the run (ms; NaN without
/// an acknowledgement): `processes` holds the CPU samples by process name, `acks` the
/// acknowledgements' times (s into the run).
pub fn broker_ms_per_keyframe(processes: &BTreeMap<String, Vec<(f64, f64)>>, acks: &[f64], from: f64, to: f64) -> f64 {
    let inside = |t: f64| t >= from && t < to;
    let cpu: f64 = processes
        .iter()
        .filter(|(name, _)| is_broker(name))
        .flat_map(|(_, series)| increments(series))
        .filter_map(|(t, d)| inside(t).then_some(d))
        .sum();
    let n = acks.iter().filter(|&&t| inside(t)).count();
    if n == 0 { f64::NAN } else { 1e3 * cpu / n as f64 }
}

/// Per minute of a run `duration` s long: the brokers' and the agents' cores (from
/// `processes`, CPU samples by process name: `broker`, `broker_<k>`, `agent_<k>`), the
/// machine's busy and steal shares (from `machine`), and the brokers' CPU per keyframe
/// acknowledged (`acks`: their times, s into the run).
pub fn by_minute(
    processes: &BTreeMap<String, Vec<(f64, f64)>>,
    machine: &[(f64, MachineTimes)],
    acks: &[f64],
    duration: f64,
) -> Vec<MinuteCpu> {
    let minutes = (duration / 60.0).ceil().max(1.0) as usize;
    // CPU used after the run (while the agents drain) belongs to no minute.
    let minute_of = |t: f64| (t < duration).then(|| ((t / 60.0) as usize).min(minutes - 1));
    let (mut broker, mut agents) = (vec![0.0; minutes], vec![0.0; minutes]);
    for (name, series) in processes {
        let sums = if is_broker(name) { &mut broker } else { &mut agents };
        for (t, d) in increments(series) {
            if let Some(m) = minute_of(t) {
                sums[m] += d;
            }
        }
    }
    let mut times = vec![MachineTimes::default(); minutes];
    for w in machine.windows(2) {
        let Some(m) = minute_of(0.5 * (w[0].0 + w[1].0)) else { continue };
        let m = &mut times[m];
        m.busy_s += w[1].1.busy_s - w[0].1.busy_s;
        m.idle_s += w[1].1.idle_s - w[0].1.idle_s;
        m.steal_s += w[1].1.steal_s - w[0].1.steal_s;
    }
    let mut acked = vec![0usize; minutes];
    for m in acks.iter().filter_map(|&t| minute_of(t)) {
        acked[m] += 1;
    }
    (0..minutes)
        .map(|m| {
            let span = (duration - 60.0 * m as f64).clamp(1e-9, 60.0);
            let share = |v: f64| 100.0 * v / times[m].total().max(1e-9);
            MinuteCpu {
                minute: m,
                broker_cores: broker[m] / span,
                agents_cores: agents[m] / span,
                machine_busy_pct: share(times[m].busy_s),
                steal_pct: share(times[m].steal_s),
                broker_ms_per_keyframe: if acked[m] == 0 { f64::NAN } else { 1e3 * broker[m] / acked[m] as f64 },
            }
        })
        .collect()
}

/// The machine's cores, from its CPU time over the samples (all of it, idle included, per
/// second of the run); `None` with fewer than two samples a second apart.
pub fn cores(machine: &[(f64, MachineTimes)]) -> Option<f64> {
    let (first, last) = (machine.first()?, machine.last()?);
    let seconds = last.0 - first.0;
    (seconds >= 1.0).then(|| ((last.1.total() - first.1.total()) / seconds).round().max(1.0))
}

/// The sample interval in which the hypervisor took the largest share of the machine:
/// (seconds into the run at its end, percent); `(0, 0)` with fewer than two samples.
pub fn worst_steal(machine: &[(f64, MachineTimes)]) -> (f64, f64) {
    machine.windows(2).fold((0.0, 0.0), |worst, w| {
        let pct = steal_pct(&w[0].1, &w[1].1);
        if pct > worst.1 { (w[1].0, pct) } else { worst }
    })
}

/// Steal this large (percent of the machine over a sample interval) is a pause of this
/// guest that no process here caused. In the 30-minute in-step soak of
/// `docs/results/soak_32kfs_30min_map_in_step_cpu.json` steal was under 1 % in 26 of 30
/// minutes, and its slowest minute was the one with most.
pub const HEAVY_STEAL_PCT: f64 = 10.0;

/// The sample intervals in which the hypervisor took at least `pct` percent of the
/// machine: (start, end), seconds into the run.
pub fn steal_intervals(machine: &[(f64, MachineTimes)], pct: f64) -> Vec<(f64, f64)> {
    machine.windows(2).filter(|w| steal_pct(&w[0].1, &w[1].1) >= pct).map(|w| (w[0].0, w[1].0)).collect()
}

/// Whether the span `[from, to]` (s into the run) overlaps one of `intervals` (disjoint and
/// in time order, as [`steal_intervals`] gives them).
pub fn overlaps(intervals: &[(f64, f64)], from: f64, to: f64) -> bool {
    let k = intervals.partition_point(|i| i.1 < from);
    intervals.get(k).is_some_and(|i| i.0 <= to)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The machine line sums user, nice, system, irq and softirq as busy, idle and iowait
    /// as idle, and steal on its own, in seconds; the per-core lines are not read.
    #[test]
    fn machine_times_from_proc_stat() {
        let stat = "cpu  100 20 30 400 50 6 7 80 0 0\ncpu0 1 1 1 1 1 1 1 1 0 0\n";
        let m = parse_machine(stat).unwrap();
        assert_eq!(m, MachineTimes { busy_s: 1.63, idle_s: 4.5, steal_s: 0.8 });
        assert_eq!(parse_machine("intr 5\n"), None);
    }

    /// Each minute gets the CPU used in it: a restarted process's counter starts again
    /// from zero, the broker's and the agents' are kept apart, the machine's shares and the
    /// broker's cost per keyframe are the minute's own.
    #[test]
    fn cpu_per_minute_with_a_restart() {
        let mut p = BTreeMap::new();
        p.insert("broker".to_string(), vec![(0.0, 0.0), (30.0, 6.0), (60.0, 12.0), (90.0, 3.0), (120.0, 9.0)]);
        p.insert("agent_0".to_string(), vec![(0.0, 1.0), (60.0, 4.0), (120.0, 10.0), (150.0, 90.0)]);
        // Each interval counts where its middle falls: 50-66 s in minute 0, 54-70 s in 1.
        p.insert("agent_1".to_string(), vec![(50.0, 0.0), (66.0, 0.6)]);
        p.insert("agent_2".to_string(), vec![(54.0, 0.0), (70.0, 0.6)]);
        let at = |t: f64, busy: f64, steal: f64| {
            (t, MachineTimes { busy_s: busy, idle_s: 2.0 * t - busy - steal, steal_s: steal })
        };
        let machine = [at(0.0, 0.0, 0.0), at(60.0, 60.0, 0.0), at(120.0, 150.0, 12.0)];
        let acks: Vec<f64> = (0..120).map(|k| k as f64 * 0.5).collect();
        let m = by_minute(&p, &machine, &acks, 120.0);
        assert_eq!(m.len(), 2);
        assert!((m[0].broker_cores - 0.2).abs() < 1e-12 && (m[1].broker_cores - 0.15).abs() < 1e-12);
        // agent_0's 80 s after the end (the drain) count in no minute.
        assert!((m[0].agents_cores - 0.06).abs() < 1e-12 && (m[1].agents_cores - 0.11).abs() < 1e-12);
        assert!((m[0].machine_busy_pct - 50.0).abs() < 1e-9 && (m[1].machine_busy_pct - 75.0).abs() < 1e-9);
        assert!((m[1].steal_pct - 10.0).abs() < 1e-9);
        assert!((m[0].broker_ms_per_keyframe - 100.0).abs() < 1e-9 && m[1].broker_ms_per_keyframe.is_nan());
        assert!((broker_ms_per_keyframe(&p, &acks, 0.0, 30.0) - 100.0).abs() < 1e-9);
        assert_eq!(worst_steal(&machine), (120.0, 10.0));
        assert_eq!(worst_steal(&machine[..1]), (0.0, 0.0));
        assert_eq!(steal_intervals(&machine, 10.0), vec![(60.0, 120.0)]);
        assert_eq!((cores(&machine), cores(&machine[..1])), (Some(2.0), None));
        assert!(steal_intervals(&machine, 10.1).is_empty());
    }

    /// A span overlaps an interval it touches or holds, not one it falls between.
    #[test]
    fn spans_against_intervals() {
        let i = [(10.0, 11.0), (20.0, 22.0)];
        assert!(
            overlaps(&i, 10.5, 10.6) && overlaps(&i, 9.0, 10.0) && overlaps(&i, 21.0, 30.0) && overlaps(&i, 0.0, 50.0)
        );
        assert!(overlaps(&i, 11.0, 12.0) && overlaps(&i, 22.0, 23.0));
        assert!(
            !overlaps(&i, 11.5, 19.9)
                && !overlaps(&i, 0.0, 9.9)
                && !overlaps(&i, 22.1, 23.0)
                && !overlaps(&[], 0.0, 1.0)
        );
    }
}
