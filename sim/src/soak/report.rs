//! The soak report: keyframes published, stored, refused and lost (journals against the
//! database), throughput, scan-to-acknowledgement latency per minute, memory of every
//! process over time, CPU per minute (the broker's, the agents', the machine's and its
//! steal), kills and reconnection times, the broker's database checks, and what
//! the rogue sent against what the broker refused.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use anyhow::{Context, Result};
use findernet::codec::reply::KeyframeId;
use findernet_agent::journal::JournalState;
use serde::Serialize;

use super::cpu::{self, MinuteCpu};
use super::rogue::RogueStats;
use super::{RunRecord, SoakFiles};
use crate::accounting::{Accounting, account, stored_ids};
use crate::latency::{MinuteLatency, by_minute};
use crate::swarm::report::quantile;

/// The soak report (also its JSON).
#[derive(Clone, Debug, Default, Serialize)]
pub struct SoakReport {
    /// Agents.
    pub agents: usize,
    /// Seconds of keyframes.
    pub duration_s: f64,
    /// The agents' keyframe clocks were spread over the period (`--stagger`), not in step.
    pub stagger: bool,
    /// Keyframes the agents made (their ledgers; each once).
    pub keyframes_made: u64,
    /// Of those, delivered to the link.
    pub keyframes_published: u64,
    /// Of those, in the database at the end.
    pub keyframes_stored: u64,
    /// Of those, refused by the broker.
    pub keyframes_refused: u64,
    /// Of those, neither stored nor refused, in whatever state the agent's ledger left them.
    pub keyframes_lost: u64,
    /// Every ledger state of the keyframes, and where they went.
    pub accounting: Accounting,
    /// Messages the last broker process refused, keyframes or not (rogue and damaged ones).
    pub messages_rejected: u64,
    /// Keyframes stored per second.
    pub throughput_kf_per_s: f64,
    /// Scan-to-acknowledgement latency over the run (ms).
    pub latency_p50_ms: f64,
    /// See `latency_p50_ms`.
    pub latency_p99_ms: f64,
    /// p99 over the first window of the run (five minutes, or a third of a shorter run).
    pub latency_p99_first_ms: f64,
    /// p99 over the last window.
    pub latency_p99_last_ms: f64,
    /// Length of those windows (s).
    pub latency_window_s: f64,
    /// Per minute.
    pub latency_by_minute: Vec<MinuteLatency>,
    /// Per minute of the run, the share of the keyframes made in it whose search found a
    /// loop: a keyframe with a loop is decoded and registered, one without stops at the
    /// learned distance, so this is how the broker's work per keyframe changes over the run.
    pub loop_share_by_minute: Vec<f64>,
    /// Each agent's keyframe phase: the circular mean of its keyframes' making times within
    /// the period, from the run's start (ms).
    pub agent_phase_ms: BTreeMap<String, f64>,
    /// The smallest circular gap between two agents' phases (ms): near 0 when agents make
    /// their keyframes in step, a period over the agents when their clocks are spread.
    pub phase_min_gap_ms: f64,
    /// Broker resident memory after warm-up (the first window) and at the end of the
    /// longest-lived broker process (MiB), and the growth between them.
    pub broker_rss_warm_mib: f64,
    /// See `broker_rss_warm_mib`.
    pub broker_rss_end_mib: f64,
    /// See `broker_rss_warm_mib` (percent).
    pub rss_growth_pct: f64,
    /// Peak resident memory per process name (MiB).
    pub peak_rss_mib: BTreeMap<String, f64>,
    /// Agent processes killed.
    pub kills_agent: usize,
    /// Broker processes killed.
    pub kills_broker: usize,
    /// Longest time from a restart (an agent's start, or the broker's ready line) to the
    /// next acknowledgement an agent received (ms).
    pub max_reconnect_ms: f64,
    /// Each broker process's ready line, with its database check.
    pub broker_starts: Vec<String>,
    /// Whether every database check found nothing damaged.
    pub db_consistent: bool,
    /// Damaged messages the rogue delivered, by kind.
    pub rogue_sent: BTreeMap<String, u64>,
    /// Messages the last broker process refused, by reason.
    pub rejected_by_reason: BTreeMap<String, u64>,
    /// Loops found (all broker processes).
    pub loops_found: usize,
    /// Per minute: the broker's and the agents' CPU, the machine's busy and steal shares,
    /// and the broker's CPU per keyframe acknowledged ([`cpu::by_minute`]).
    pub cpu_by_minute: Vec<MinuteCpu>,
    /// The broker's CPU per keyframe acknowledged in the first window (ms).
    pub broker_ms_per_keyframe_first: f64,
    /// The same in the last window (ms).
    pub broker_ms_per_keyframe_last: f64,
    /// The largest share of the machine the hypervisor took in one sample interval
    /// (steal, percent), and when that interval ended (s into the run).
    pub steal_max_pct: f64,
    /// See `steal_max_pct`.
    pub steal_max_at_s: f64,
    /// Cores of the machine the run had (from its CPU time over the run).
    pub machine_cores: f64,
    /// Seconds of the run in sample intervals where the hypervisor took at least
    /// [`cpu::HEAVY_STEAL_PCT`] of the machine.
    pub heavy_steal_s: f64,
    /// Acknowledgements whose span from scan to acknowledgement overlapped such an interval.
    pub acks_during_heavy_steal: usize,
    /// p99 over the first window without those acknowledgements (ms): the latency with the
    /// hypervisor's pauses set apart. The latency lines are judged on every acknowledgement.
    pub latency_p99_first_no_steal_ms: f64,
    /// The same over the last window (ms).
    pub latency_p99_last_no_steal_ms: f64,
    /// The agents' own part of the latency, p99 over the first window (ms): from the scan
    /// read to the keyframe made and published (canonicalise, DEM, encode), for the first
    /// acknowledgement of each keyframe made by the incarnation that journalled it.
    pub agent_part_p99_first_ms: f64,
    /// The same over the last window (ms).
    pub agent_part_p99_last_ms: f64,
    /// The broker's part, p99 over the first window (ms): from the keyframe published to
    /// its acknowledgement (the link both ways, the store, the search, the loop's commit).
    pub broker_part_p99_first_ms: f64,
    /// The same over the last window (ms).
    pub broker_part_p99_last_ms: f64,
}

/// The two latency windows of a run `duration` s long: its first and its last `window`
/// seconds (times in seconds into the run).
#[derive(Clone, Copy)]
struct Windows {
    window: f64,
    duration: f64,
}

impl Windows {
    fn first(self, t: f64) -> bool {
        t < self.window
    }

    fn last(self, t: f64) -> bool {
        t >= self.duration - self.window && t <= self.duration
    }
}

/// Whether a broker ready line reports an undamaged database (`damaged=0`).
pub fn ready_line_consistent(line: &str) -> bool {
    line.split_whitespace().any(|w| w == "damaged=0")
}

/// Build the report from the run's files and record.
pub fn build(files: &SoakFiles, rec: &RunRecord, duration: f64) -> Result<SoakReport> {
    let journals: Vec<(u32, JournalState)> = files
        .journals
        .iter()
        .enumerate()
        .map(|(a, p)| Ok((a as u32, JournalState::read(p).with_context(|| p.display().to_string())?)))
        .collect::<Result<_>>()?;
    // With shards, every database counts (shard 0's holds every keyframe while it lives).
    let mut stored = stored_ids(&files.db)?;
    for (db, _) in crate::shards::others(&files.db, &files.broker_stats) {
        stored.extend(stored_ids(&db)?);
    }
    let accounting = account(&journals, &stored);
    let mut r = SoakReport {
        agents: journals.len(),
        duration_s: duration,
        keyframes_made: accounting.made,
        keyframes_published: accounting.published,
        keyframes_stored: accounting.stored,
        keyframes_refused: accounting.refused,
        keyframes_lost: accounting.lost,
        throughput_kf_per_s: accounting.stored as f64 / duration.max(1e-9),
        ..SoakReport::default()
    };
    r.accounting = accounting;
    // Latency by arrival time of the acknowledgement.
    let window = 300f64.min(duration / 3.0);
    r.latency_window_s = window;
    let at = |ms: u64| ms.saturating_sub(rec.start_ms) as f64 / 1e3;
    let timed: Vec<(f64, f64)> = journals
        .iter()
        .flat_map(|(_, j)| j.acks.iter().filter_map(|e| e.latency_ms.map(|l| (at(e.at_ms), l))))
        .collect();
    let mut all: Vec<f64> = timed.iter().map(|t| t.1).collect();
    r.latency_p50_ms = quantile(&mut all, 0.5);
    r.latency_p99_ms = quantile(&mut all, 0.99);
    let w = Windows { window, duration };
    let mut first: Vec<f64> = timed.iter().filter(|t| w.first(t.0)).map(|t| t.1).collect();
    let mut last: Vec<f64> = timed.iter().filter(|t| w.last(t.0)).map(|t| t.1).collect();
    r.latency_p99_first_ms = quantile(&mut first, 0.99);
    r.latency_p99_last_ms = quantile(&mut last, 0.99);
    r.latency_by_minute = by_minute(&timed, duration);
    let acks: Vec<f64> = timed.iter().map(|t| t.0).collect();
    r.cpu_by_minute = cpu::by_minute(&rec.cpu, &rec.machine, &acks, duration);
    r.broker_ms_per_keyframe_first = cpu::broker_ms_per_keyframe(&rec.cpu, &acks, 0.0, window);
    r.broker_ms_per_keyframe_last = cpu::broker_ms_per_keyframe(&rec.cpu, &acks, duration - window, duration);
    (r.steal_max_at_s, r.steal_max_pct) = cpu::worst_steal(&rec.machine);
    r.machine_cores = cpu::cores(&rec.machine)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1.0, |n| n.get() as f64));
    latency_without_heavy_steal(&mut r, rec, &timed, w);
    latency_parts(&mut r, &journals, rec.start_ms, w);
    if rec.period_ms > 0.0 {
        for (a, j) in &journals {
            let made: Vec<u64> = j.made.values().copied().collect();
            r.agent_phase_ms.insert(format!("agent_{a}"), circular_phase(&made, rec.start_ms, rec.period_ms));
        }
        let phases: Vec<f64> = r.agent_phase_ms.values().copied().collect();
        r.phase_min_gap_ms = min_circular_gap(&phases, rec.period_ms);
    }
    memory(&mut r, rec, window);
    r.kills_agent = rec.kills.iter().filter(|k| k.process != "broker").count();
    r.kills_broker = rec.kills.iter().filter(|k| k.process == "broker").count();
    r.max_reconnect_ms = max_reconnect_ms(&journals, rec);
    r.broker_starts = rec.brokers.iter().map(|b| b.ready_line.clone()).collect();
    r.db_consistent = rec.brokers.iter().all(|b| ready_line_consistent(&b.ready_line));
    if let Ok(text) = std::fs::read_to_string(&files.rogue_stats) {
        r.rogue_sent = serde_json::from_str::<RogueStats>(&text).map(|s| s.sent).unwrap_or_default();
    }
    if let Ok(text) = std::fs::read_to_string(&files.broker_stats) {
        r.rejected_by_reason =
            serde_json::from_str::<crate::swarm::report::BrokerFile>(&text).map(|b| b.rejected).unwrap_or_default();
    }
    r.messages_rejected = r.rejected_by_reason.values().sum();
    let loops = std::fs::read_to_string(&files.loops).unwrap_or_default();
    r.loops_found = loops.lines().count();
    r.loop_share_by_minute = loop_share_by_minute(&journals, &loops, rec.start_ms, duration);
    Ok(r)
}

/// The latency windows again without the acknowledgements whose span overlapped heavy
/// steal, and how much there was ([`cpu::HEAVY_STEAL_PCT`]); `timed` holds (s into the run,
/// latency ms) of every acknowledgement.
fn latency_without_heavy_steal(r: &mut SoakReport, rec: &RunRecord, timed: &[(f64, f64)], w: Windows) {
    let heavy = cpu::steal_intervals(&rec.machine, cpu::HEAVY_STEAL_PCT);
    r.heavy_steal_s = heavy.iter().map(|i| i.1 - i.0).sum();
    let (clear, stolen): (Vec<_>, Vec<_>) =
        timed.iter().copied().partition(|(at, ms)| !cpu::overlaps(&heavy, at - ms / 1e3, *at));
    r.acks_during_heavy_steal = stolen.len();
    let p99_in = |inside: &dyn Fn(f64) -> bool| {
        let mut v: Vec<f64> = clear.iter().filter(|t: &&(f64, f64)| inside(t.0)).map(|t| t.1).collect();
        quantile(&mut v, 0.99)
    };
    r.latency_p99_first_no_steal_ms = p99_in(&|t| w.first(t));
    r.latency_p99_last_no_steal_ms = p99_in(&|t| w.last(t));
}

/// The latency windows split into the agents' part (scan to published) and the broker's
/// (published to acknowledged), from the journals' publishing and first acknowledgement
/// times (whole milliseconds). A keyframe published by an earlier incarnation than the one
/// that measured its latency is left out: its broker part would not be this span's.
fn latency_parts(r: &mut SoakReport, journals: &[(u32, JournalState)], start_ms: u64, w: Windows) {
    let parts = |inside: &dyn Fn(f64) -> bool| {
        let (mut agent, mut broker) = (Vec::new(), Vec::new());
        for (_, j) in journals {
            for (seq, ack) in &j.acked {
                let (Some(latency), Some(&sent)) = (ack.latency_ms, j.published.get(seq)) else { continue };
                let at = ack.at_ms.saturating_sub(start_ms) as f64 / 1e3;
                let link = ack.at_ms as f64 - sent as f64;
                if !inside(at) || link < 0.0 || link > latency + 1.0 {
                    continue;
                }
                broker.push(link);
                agent.push((latency - link).max(0.0));
            }
        }
        (quantile(&mut agent, 0.99), quantile(&mut broker, 0.99))
    };
    (r.agent_part_p99_first_ms, r.broker_part_p99_first_ms) = parts(&|t| w.first(t));
    (r.agent_part_p99_last_ms, r.broker_part_p99_last_ms) = parts(&|t| w.last(t));
}

/// Per minute of a run of `duration` s from `start_ms`, the share of the keyframes made in
/// it (the journals' first making times) that are the query of a loop in `loops` (the
/// broker's JSON lines; lines that do not parse are not counted).
fn loop_share_by_minute(journals: &[(u32, JournalState)], loops: &str, start_ms: u64, duration: f64) -> Vec<f64> {
    #[derive(serde::Deserialize)]
    struct LoopLine {
        query: KeyframeId,
    }
    let queries: std::collections::HashSet<KeyframeId> =
        loops.lines().filter_map(|l| serde_json::from_str::<LoopLine>(l).ok()).map(|l| l.query).collect();
    let minutes = (duration / 60.0).ceil().max(1.0) as usize;
    let (mut made, mut with_loop) = (vec![0u64; minutes], vec![0u64; minutes]);
    for (agent, j) in journals {
        for (&seq, &at) in &j.made {
            let m = (at.saturating_sub(start_ms) / 60_000) as usize;
            if m < minutes {
                made[m] += 1;
                with_loop[m] += u64::from(queries.contains(&KeyframeId { agent: *agent, seq }));
            }
        }
    }
    made.iter().zip(&with_loop).map(|(&n, &l)| if n == 0 { f64::NAN } else { l as f64 / n as f64 }).collect()
}

/// The circular mean of `times` (Unix ms) modulo `period` from `origin` (ms, in [0, period)).
fn circular_phase(times: &[u64], origin: u64, period: f64) -> f64 {
    let turn = |t: u64| (t as f64 - origin as f64) / period * std::f64::consts::TAU;
    let (s, c) = times.iter().fold((0.0, 0.0), |(s, c), &t| (s + turn(t).sin(), c + turn(t).cos()));
    (s.atan2(c) / std::f64::consts::TAU * period).rem_euclid(period)
}

/// The smallest distance between two of `phases` on a circle of `period` (the period itself
/// for fewer than two).
fn min_circular_gap(phases: &[f64], period: f64) -> f64 {
    let mut sorted = phases.to_vec();
    sorted.sort_by(f64::total_cmp);
    let wrap = sorted.first().zip(sorted.last()).map_or(period, |(f, l)| f + period - l);
    sorted.windows(2).map(|w| w[1] - w[0]).fold(if sorted.len() < 2 { period } else { wrap }, f64::min)
}

/// Memory figures: the broker's growth within its longest-lived process, every peak.
fn memory(r: &mut SoakReport, rec: &RunRecord, window: f64) {
    for (name, series) in &rec.memory {
        let peak = series.iter().map(|s| s.1).fold(0.0, f64::max);
        r.peak_rss_mib.insert(name.clone(), peak);
    }
    // Broker processes split the broker's samples at each broker start.
    let starts: Vec<f64> = rec.brokers.iter().map(|b| b.ready_ms.saturating_sub(rec.start_ms) as f64 / 1e3).collect();
    let samples = rec.memory.get("broker").cloned().unwrap_or_default();
    let mut best: Option<(f64, Vec<(f64, f64)>)> = None;
    for (k, &s) in starts.iter().enumerate() {
        let e = starts.get(k + 1).copied().unwrap_or(f64::INFINITY);
        let life: Vec<(f64, f64)> = samples.iter().copied().filter(|t| t.0 >= s && t.0 < e).collect();
        let span = life.last().map_or(0.0, |l| l.0) - life.first().map_or(0.0, |f| f.0);
        if best.as_ref().is_none_or(|b| span > b.0) {
            best = Some((span, life));
        }
    }
    let Some((_, life)) = best else { return };
    let (Some(f), Some(l)) = (life.first(), life.last()) else { return };
    let warm_at = f.0 + window.min((l.0 - f.0) / 3.0);
    let warm = life.iter().find(|t| t.0 >= warm_at).map_or(f.1, |t| t.1);
    r.broker_rss_warm_mib = warm;
    r.broker_rss_end_mib = l.1;
    r.rss_growth_pct = 100.0 * (l.1 - warm) / warm.max(1e-9);
}

/// The longest wait from a restart to the next acknowledgement an agent received: from each
/// agent process start (after the first) to that agent's next acknowledgement, and from
/// each broker ready line (after the first) to every agent's next one.
fn max_reconnect_ms(journals: &[(u32, JournalState)], rec: &RunRecord) -> f64 {
    let next_ack = |j: &JournalState, from: u64| j.acks.iter().map(|e| e.at_ms).filter(|&t| t >= from).min();
    let mut worst = 0u64;
    for (a, j) in journals {
        let starts = rec.agent_starts.get(a).map_or(&[][..], Vec::as_slice);
        for &s in starts.iter().skip(1) {
            if let Some(t) = next_ack(j, s) {
                worst = worst.max(t - s);
            }
        }
        for b in rec.brokers.iter().skip(1) {
            if let Some(t) = next_ack(j, b.ready_ms) {
                worst = worst.max(t - b.ready_ms);
            }
        }
    }
    worst as f64
}

/// The report as terminal text.
pub fn text(r: &SoakReport) -> String {
    let mut s = String::new();
    let clocks = if r.stagger { "clocks spread" } else { "in step" };
    let _ = writeln!(s, "soak: {} agents ({clocks}), {:.0} s", r.agents, r.duration_s);
    let _ = writeln!(s, "  smallest gap between two agents' keyframe phases: {:.0} ms", r.phase_min_gap_ms);
    let _ = writeln!(s, "  {} ({:.2} stored/s)", r.accounting.text(), r.throughput_kf_per_s);
    let (p50, p99, window) = (r.latency_p50_ms, r.latency_p99_ms, r.latency_window_s);
    let (first, last) = (r.latency_p99_first_ms, r.latency_p99_last_ms);
    let _ = writeln!(s, "  latency scan to acknowledgement: p50 {p50:.1} ms, p99 {p99:.1} ms;");
    let _ = writeln!(s, "  p99 in the first {window:.0} s {first:.1} ms, in the last {window:.0} s {last:.1} ms");
    let _ = writeln!(
        s,
        "  broker CPU per keyframe: {:.1} ms in the first {window:.0} s, {:.1} ms in the last; most steal {:.1} % (at {:.0} s)",
        r.broker_ms_per_keyframe_first, r.broker_ms_per_keyframe_last, r.steal_max_pct, r.steal_max_at_s
    );
    let _ = writeln!(
        s,
        "  {} acknowledgements during heavy steal ({:.0} s of it); without them p99 first {:.1} ms, last {:.1} ms",
        r.acks_during_heavy_steal, r.heavy_steal_s, r.latency_p99_first_no_steal_ms, r.latency_p99_last_no_steal_ms
    );
    let _ = writeln!(
        s,
        "  p99 of the agents' part (scan to published) first {:.1} ms, last {:.1} ms; of the broker's (published to acknowledged) first {:.1} ms, last {:.1} ms",
        r.agent_part_p99_first_ms, r.agent_part_p99_last_ms, r.broker_part_p99_first_ms, r.broker_part_p99_last_ms
    );
    let _ = writeln!(
        s,
        "  broker memory: {:.1} MiB after warm-up, {:.1} MiB at the end ({:+.1} %)",
        r.broker_rss_warm_mib, r.broker_rss_end_mib, r.rss_growth_pct
    );
    let _ = writeln!(
        s,
        "  kills: {} agent, {} broker; longest reconnection {:.0} ms; database consistent: {}",
        r.kills_agent, r.kills_broker, r.max_reconnect_ms, r.db_consistent
    );
    if !r.rogue_sent.is_empty() {
        let _ = writeln!(s, "  rogue sent {:?}; broker refused {:?}", r.rogue_sent, r.rejected_by_reason);
    }
    let _ = writeln!(s, "  loops found: {}", r.loops_found);
    if let (Some(first), Some(last)) = (r.loop_share_by_minute.first(), r.loop_share_by_minute.last()) {
        let _ = writeln!(s, "  keyframes with a loop: {first:.2} in the first minute, {last:.2} in the last");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::soak::BrokerLife;

    /// Reconnection: from an agent's restart to its next acknowledgement, and from a
    /// broker's ready line to each agent's next one; the first processes do not count.
    #[test]
    fn reconnection_times_from_restarts() {
        let j0 = JournalState::parse("pub 0 1000\nack 0 stored 1100 5\nack 1 stored 5300 5\nack 2 stored 9900 5\n");
        let j1 = JournalState::parse("pub 0 1000\nack 0 stored 1200 5\nack 1 stored 9500 5\n");
        let life = |ready_ms| BrokerLife { started_ms: 0, ready_ms, ready_line: String::new() };
        let rec = RunRecord {
            agent_starts: [(0, vec![900, 5000])].into(),
            brokers: vec![life(950), life(9000)],
            ..RunRecord::default()
        };
        // Agent 0 restarted at 5000, acknowledged at 5300: 300 ms. Broker ready at 9000:
        // agent 0 at 9900 (900 ms), agent 1 at 9500 (500 ms).
        assert_eq!(max_reconnect_ms(&[(0, j0), (1, j1)], &rec), 900.0);
    }

    /// Each acknowledged keyframe's latency splits at its publishing time into the agent's
    /// part and the broker's, per window; a keyframe published before the span its latency
    /// measures (an earlier incarnation's) is left out.
    #[test]
    fn latency_splits_into_the_agents_and_the_brokers_part() {
        // Start at 1000 ms. Keyframe 0: scan at 1000, published 1030, acknowledged 1100
        // (latency 100: agent 30, broker 70). Keyframe 1, in the last window: scan 9000,
        // published 9050, acknowledged 9060 (agent 50, broker 10). Keyframe 2 was published
        // at 2000 by an earlier incarnation and re-made: its latency (10 ms) is shorter than
        // the span since that publishing, so it is left out.
        let j = JournalState::parse(
            "pub 0 1030\nack 0 stored 1100 100\npub 1 9050\nack 1 stored 9060 60\npub 2 2000\nack 2 stored 9500 10\n",
        );
        let mut r = SoakReport::default();
        latency_parts(&mut r, &[(0, j)], 1000, Windows { window: 3.0, duration: 9.0 });
        assert_eq!((r.agent_part_p99_first_ms, r.broker_part_p99_first_ms), (30.0, 70.0));
        assert_eq!((r.agent_part_p99_last_ms, r.broker_part_p99_last_ms), (50.0, 10.0));
    }

    /// Phases are circular: times either side of the period's start average to it, not to
    /// the middle, and gaps wrap around.
    #[test]
    fn agent_phases_and_their_smallest_gap() {
        let off = |phase: f64, want: f64| (phase - want).rem_euclid(500.0).min((want - phase).rem_euclid(500.0));
        assert!(off(circular_phase(&[1490, 2010, 2490, 3010], 1000, 500.0), 0.0) < 1e-6);
        assert!(off(circular_phase(&[1100, 1600, 2100], 1000, 500.0), 100.0) < 1e-6);
        assert!(off(circular_phase(&[1100, 1600, 2100], 1000, 500.0), 400.0) > 199.0);
        assert!((min_circular_gap(&[10.0, 480.0, 250.0], 500.0) - 30.0).abs() < 1e-9);
        assert!((min_circular_gap(&[0.0, 166.0, 333.0], 500.0) - 166.0).abs() < 1e-9);
        assert_eq!(min_circular_gap(&[42.0], 500.0), 500.0);
    }

    /// The loop share of a minute counts the keyframes made in it that were a loop's query,
    /// by agent and number; a minute without keyframes has none (NaN).
    #[test]
    fn loop_share_per_minute_of_making() {
        let j0 = JournalState::parse("made 0 1000\nmade 1 2000\nmade 2 61000\nmade 3 62000\n");
        let j1 = JournalState::parse("made 0 1500\n");
        let loops = concat!(
            r#"{"query":{"agent":0,"seq":1},"matched":{"agent":1,"seq":0}}"#,
            "\n",
            r#"{"query":{"agent":1,"seq":0},"matched":{"agent":0,"seq":0}}"#,
            "\n",
            r#"{"query":{"agent":0,"seq":3},"matched":{"agent":0,"seq":2}}"#,
            "\nnot json\n",
        );
        let share = loop_share_by_minute(&[(0, j0), (1, j1)], loops, 1000, 180.0);
        assert_eq!(share[..2], [2.0 / 3.0, 0.5]);
        assert!(share[2].is_nan());
    }

    /// Acknowledgements whose span from scan to acknowledgement overlaps a second of heavy
    /// steal are set apart, even one made before it and acknowledged after; the others
    /// give the windows' p99.
    #[test]
    fn acknowledgements_during_heavy_steal_set_apart() {
        let at = |t: f64, steal: f64| (t, super::cpu::MachineTimes { busy_s: t, idle_s: t - steal, steal_s: steal });
        let rec = RunRecord {
            machine: vec![at(0.0, 0.0), at(10.0, 0.0), at(11.0, 0.5), at(30.0, 0.5)],
            ..RunRecord::default()
        };
        let mut r = SoakReport::default();
        // Inside the second of steal, from inside it, over all of it (made at 9.5 s), before
        // it; then in the last window.
        let timed = [(10.5, 100.0), (12.0, 1500.0), (12.0, 2500.0), (5.0, 40.0), (20.0, 50.0), (25.0, 60.0)];
        latency_without_heavy_steal(&mut r, &rec, &timed, Windows { window: 15.0, duration: 30.0 });
        assert_eq!((r.heavy_steal_s, r.acks_during_heavy_steal), (1.0, 3));
        assert_eq!(r.latency_p99_first_no_steal_ms, 40.0);
        assert!((50.0..=60.0).contains(&r.latency_p99_last_no_steal_ms));
    }

    /// The database check of a ready line is read from its `damaged=` field.
    #[test]
    fn ready_line_check() {
        assert!(ready_line_consistent("findernet-broker ready (prefix x) keyframes=10 loops=2 damaged=0"));
        assert!(!ready_line_consistent("findernet-broker ready (prefix x) keyframes=10 loops=2 damaged=3"));
    }
}
