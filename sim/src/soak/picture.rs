//! The soak picture: latency per minute, every process's memory over time, and CPU per
//! minute, with the kills marked under the time axis.

use findernet::chart::{Chart, Panel, Series};

use super::RunRecord;
use super::cpu::MinuteCpu;
use super::report::SoakReport;
use crate::latency::MinuteLatency;

/// Latency per minute, every process's memory over time and CPU per minute, as an SVG page
/// of three panels; kills are marked under the time axis (the broker's black, agents' grey).
pub fn svg(r: &SoakReport, rec: &RunRecord) -> String {
    let minutes = r.latency_by_minute.iter().filter(|m| m.count > 0);
    let at = |m: &MinuteLatency| m.minute as f64 * 60.0 + 30.0;
    let p50 = minutes.clone().map(|m| (at(m), m.p50_ms)).collect();
    let p99 = minutes.map(|m| (at(m), m.p99_ms)).collect();
    let marks = rec
        .kills
        .iter()
        .map(|k| (k.at_s, if k.process == "broker" { "black" } else { "grey" }.to_owned()))
        .collect::<Vec<_>>();
    let time = Some((0.0, r.duration_s.max(1.0)));
    let latency = Panel {
        title: "scan-to-acknowledgement latency per minute".into(),
        x_label: "time (s); kills marked below the axis".into(),
        y_label: "latency (ms)".into(),
        x_range: time,
        series: vec![Series::new("p50", p50), Series::new("p99", p99)],
        marks: marks.clone(),
        ..Panel::default()
    };
    let mut agents_named = false;
    let memory = rec.memory.iter().map(|(name, series)| {
        let step = (series.len() / 300).max(1);
        let points = series.iter().step_by(step).copied().collect();
        if name == "broker" {
            return Series::new("broker", points).coloured("black");
        }
        // One legend entry for all the agents.
        let label = if std::mem::replace(&mut agents_named, true) { "" } else { "agents" };
        Series::new(label, points).coloured("#aaa")
    });
    let memory = Panel {
        title: "resident memory of every process (agents grey)".into(),
        x_label: "time (s)".into(),
        y_label: "MiB".into(),
        x_range: time,
        series: memory.collect(),
        marks: marks.clone(),
        ..Panel::default()
    };
    Chart::new(900.0, 300.0, vec![latency, memory, cpu_panel(r, time, marks)]).svg()
}

/// The CPU panel of the soak picture: cores per minute of the broker, the agents, the
/// whole machine, and steal.
fn cpu_panel(r: &SoakReport, time: Option<(f64, f64)>, marks: Vec<(f64, String)>) -> Panel {
    let cores = r.machine_cores;
    let per_minute = |f: &dyn Fn(&MinuteCpu) -> f64| {
        r.cpu_by_minute.iter().map(|m| (m.minute as f64 * 60.0 + 30.0, f(m))).collect::<Vec<_>>()
    };
    Panel {
        title: format!("CPU per minute ({cores:.0} cores)"),
        x_label: "time (s)".into(),
        y_label: "cores".into(),
        x_range: time,
        series: vec![
            Series::new("broker", per_minute(&|m| m.broker_cores)).coloured("black"),
            Series::new("agents", per_minute(&|m| m.agents_cores)).coloured("#888"),
            Series::new("machine busy", per_minute(&|m| m.machine_busy_pct / 100.0 * cores)),
            Series::new("steal", per_minute(&|m| m.steal_pct / 100.0 * cores)),
        ],
        marks,
        ..Panel::default()
    }
}
