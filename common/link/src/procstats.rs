//! CPU time and peak memory of a process, from `/proc` (Linux): this process's for the
//! per-process figures of a swarm report, another's for the soak's CPU samples.

use serde::{Deserialize, Serialize};

/// Clock ticks per second of the times in `/proc`: the kernel's USER_HZ, assumed to be 100
/// (what x86-64 and aarch64 Linux report, whatever the kernel's own tick rate).
pub const TICKS_PER_S: f64 = 100.0;

/// Resource use of this process so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ProcessUsage {
    /// User + system CPU time (seconds).
    pub cpu_s: f64,
    /// Peak resident memory (MiB).
    pub peak_rss_mib: f64,
}

/// This process's usage, or `None` where `/proc` is unavailable or unreadable.
pub fn self_usage() -> Option<ProcessUsage> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    parse(&stat, &status, TICKS_PER_S)
}

/// CPU time (user + system, seconds) process `pid` has used, or `None` once it ended.
pub fn process_cpu_s(pid: u32) -> Option<f64> {
    cpu_s(&std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?, TICKS_PER_S)
}

/// utime + stime of a `/proc/<pid>/stat` text, with `ticks` clock ticks per second.
fn cpu_s(stat: &str, ticks: f64) -> Option<f64> {
    // Fields after the command name (which may hold spaces) start at the state, field 3;
    // utime and stime are fields 14 and 15.
    let rest = &stat[stat.rfind(')')? + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let (utime, stime): (f64, f64) = (fields.get(11)?.parse().ok()?, fields.get(12)?.parse().ok()?);
    Some((utime + stime) / ticks)
}

/// Usage from the text of `/proc/<pid>/stat` and `/proc/<pid>/status`, with `ticks` clock
/// ticks per second.
fn parse(stat: &str, status: &str, ticks: f64) -> Option<ProcessUsage> {
    let cpu_s = cpu_s(stat, ticks)?;
    let hwm_kb: f64 = status.lines().find(|l| l.starts_with("VmHWM:"))?.split_whitespace().nth(1)?.parse().ok()?;
    Some(ProcessUsage { cpu_s, peak_rss_mib: hwm_kb / 1024.0 })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Fields are read after the command name even when it holds spaces and parentheses.
    #[test]
    fn parses_stat_and_status() {
        let stat = "4242 (my (odd) prog) S 1 2 3 4 5 6 7 8 9 10 250 50 0 0 20 0 1 0 100 2000 300";
        let status = "Name:\tx\nVmPeak:\t 9000 kB\nVmHWM:\t    2048 kB\nVmRSS:\t 1000 kB\n";
        let u = parse(stat, status, 100.0).unwrap();
        assert_eq!(u, ProcessUsage { cpu_s: 3.0, peak_rss_mib: 2.0 });
    }

    /// This process has a usage to report, and the same CPU time read by its pid; a stat
    /// text cut short has none.
    #[test]
    fn this_process_reports_usage() {
        let u = self_usage().expect("Linux /proc");
        assert!(u.peak_rss_mib > 1.0 && u.cpu_s >= 0.0, "{u:?}");
        assert!(process_cpu_s(std::process::id()).is_some_and(|c| c >= u.cpu_s), "{u:?}");
        assert_eq!(cpu_s("42 (x) S 1", 100.0), None);
    }
}
