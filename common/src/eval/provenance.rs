//! Where a report came from: the commit, the date, the machine and the command, so every
//! figure in the docs can be traced to a run (`docs/results/*.json`).

use serde::{Deserialize, Serialize};

/// The provenance of one report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// `git describe --always --dirty` of the working tree the command ran in ("unknown"
    /// outside a checkout).
    pub commit: String,
    /// UTC time of the run, RFC 3339.
    pub date: String,
    /// CPU model, logical cores and memory.
    pub machine: String,
    /// The command line.
    pub command: String,
}

impl Provenance {
    /// The provenance of the running process.
    pub fn now() -> Self {
        let commit = std::process::Command::new("git")
            .args(["describe", "--always", "--dirty", "--abbrev=12"])
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
            .unwrap_or_else(|| "unknown".into());
        let args: Vec<String> = std::env::args().collect();
        let program =
            args.first().and_then(|a| std::path::Path::new(a).file_name()).map(|f| f.to_string_lossy().into_owned());
        let command = program.into_iter().chain(args.into_iter().skip(1)).collect::<Vec<_>>().join(" ");
        Self { commit, date: utc_now(), machine: machine(), command }
    }
}

fn machine() -> String {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let model = cpuinfo
        .lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split(':').nth(1))
        .map_or("unknown CPU".to_owned(), |m| m.trim().to_owned());
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let mem_kb = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|m| m.lines().find(|l| l.starts_with("MemTotal")).map(str::to_owned))
        .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse::<u64>().ok()))
        .unwrap_or(0);
    format!("{model}, {cores} cores, {:.0} GiB", mem_kb as f64 / (1024.0 * 1024.0))
}

/// The current UTC time as `YYYY-MM-DDTHH:MM:SSZ` (from the system clock, no time zone
/// database needed).
fn utc_now() -> String {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let (days, rem) = (secs / 86_400, secs % 86_400);
    let (y, m, d) = civil_from_days(days as i64);
    format!("{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z", rem / 3600, rem % 3600 / 60, rem % 60)
}

/// Year, month, day of a count of days since 1970-01-01 (Howard Hinnant's algorithm).
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Known dates, and a provenance that names a machine and this test's command.
    #[test]
    fn dates_and_fields() {
        assert_eq!(civil_from_days(0), (1970, 1, 1));
        assert_eq!(civil_from_days(20_438), (2025, 12, 16));
        assert_eq!(civil_from_days(11_016), (2000, 2, 29));
        let p = Provenance::now();
        assert!(p.date.ends_with('Z') && p.date.len() == 20, "{}", p.date);
        assert!(p.machine.contains("cores") && !p.command.is_empty());
    }
}
