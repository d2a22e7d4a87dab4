//! The swarm report: what the agents sent and received and what the broker stored, against
//! the ground-truth poses of the generated datasets.

use std::collections::{BTreeMap, HashSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use findernet::chart::{Chart, Panel, Segment, Series};
use findernet::cloud::read_kitti_poses;
use findernet::eval::closure::{SUCCESS_RE_DEG, SUCCESS_TE_M};
use findernet::register::se3::errors;
use findernet_agent::journal::JournalState;
use findernet_link::procstats::ProcessUsage;
use nalgebra::{Isometry3, Vector3};
use serde::{Deserialize, Serialize};

use crate::accounting::{Accounting, account, stored_ids};
use crate::latency::{MinuteLatency, by_minute};
use crate::swarm::WireRecord;
use crate::swarm::trajectories::{TrajectoryScore, WrongLoopScore};
use findernet_link::Traffic;

/// The files of one run.
#[derive(Clone, Debug)]
pub struct RunFiles {
    /// Place database.
    pub db: PathBuf,
    /// Loop log of the broker (JSON lines).
    pub loops: PathBuf,
    /// Broker counters.
    pub broker_stats: PathBuf,
    /// Each agent's counters.
    pub agent_stats: Vec<PathBuf>,
    /// Each agent's journal.
    pub journals: Vec<PathBuf>,
    /// Each agent's dataset.
    pub datasets: Vec<PathBuf>,
    /// What crossed the network (zenoh runs).
    pub wire: PathBuf,
    /// The broker's map folder (trajectories and pose graph).
    pub map: PathBuf,
}

/// The part of an agent's stats file the report reads.
#[derive(Clone, Debug, Default, Deserialize)]
pub struct AgentFile {
    /// Agent number.
    pub agent: u32,
    /// Keyframes delivered.
    pub published: u64,
    /// Keyframes made and unacknowledged at exit.
    #[serde(default)]
    pub unacknowledged: u64,
    /// Wire bytes delivered.
    pub bytes_total: u64,
    /// Raw scan bytes of the keyframes.
    pub raw_bytes_total: u64,
    /// Frame of each keyframe.
    pub keyframe_frames: Vec<usize>,
    /// Replies received.
    pub replies: Vec<ReplyFile>,
    /// The link the agent used.
    #[serde(default)]
    pub link: String,
    /// What its link carried.
    #[serde(default)]
    pub traffic: Traffic,
    /// CPU and memory.
    pub usage: Option<ProcessUsage>,
}

/// One reply in an agent's stats file.
#[derive(Clone, Debug, Default, Deserialize)]
pub struct ReplyFile {
    /// Querying agent and keyframe.
    pub query: (u32, u64),
    /// Matched agent and keyframe.
    pub matched: (u32, u64),
    /// `T_query_matched`, row-major.
    pub transform: Vec<f64>,
    /// Scan-to-reply latency (ms), on the querying agent.
    pub latency_ms: Option<f64>,
}

/// The part of the broker's stats file the report reads.
#[derive(Clone, Debug, Default, Deserialize)]
pub struct BrokerFile {
    /// Messages received.
    pub received: u64,
    /// Keyframes stored.
    pub stored: u64,
    /// Refused, by reason.
    pub rejected: BTreeMap<String, u64>,
    /// Retries of stored keyframes.
    pub duplicates: u64,
    /// Loops found.
    pub loops: u64,
    /// Whether messages had to be signed.
    #[serde(default)]
    pub authenticated: bool,
    /// What each transport carried.
    #[serde(default)]
    pub traffic: BTreeMap<String, Traffic>,
    /// CPU and memory.
    pub usage: Option<ProcessUsage>,
}

impl RunFiles {
    /// The files of a run in `out` with these datasets.
    pub fn new(out: &Path, datasets: &[PathBuf]) -> Self {
        Self {
            db: out.join("places.redb"),
            loops: out.join("loops.jsonl"),
            broker_stats: out.join("broker_stats.json"),
            agent_stats: (0..datasets.len()).map(|a| out.join(format!("agent_{a}_stats.json"))).collect(),
            journals: (0..datasets.len()).map(|a| out.join(format!("agent_{a}.journal"))).collect(),
            datasets: datasets.to_vec(),
            wire: out.join("wire.json"),
            map: out.join("map"),
        }
    }

    /// Every agent's stats.
    pub fn read_agents(&self) -> Result<Vec<AgentFile>> {
        self.agent_stats.iter().map(|p| read_json(p)).collect()
    }

    /// The broker's stats; with shards, their CPU and memory summed (each sees every
    /// message, so the refusals and the links' traffic are shard 0's).
    pub fn read_broker(&self) -> Result<BrokerFile> {
        let mut broker: BrokerFile = read_json(&self.broker_stats)?;
        for (_, stats) in self.shards() {
            let other: BrokerFile = read_json(&stats)?;
            broker.stored += other.stored;
            broker.loops += other.loops;
            broker.duplicates += other.duplicates;
            if let (Some(u), Some(o)) = (&mut broker.usage, other.usage) {
                u.cpu_s += o.cpu_s;
                u.peak_rss_mib += o.peak_rss_mib;
            }
        }
        Ok(broker)
    }

    /// The other shards' files of a sharded run (none for one broker).
    pub fn shards(&self) -> Vec<(PathBuf, PathBuf)> {
        crate::shards::others(&self.db, &self.broker_stats)
    }

    /// Every keyframe any shard's database holds.
    pub fn stored_ids(&self) -> Result<HashSet<(u32, u64)>> {
        let mut ids = stored_ids(&self.db)?;
        for (db, _) in self.shards() {
            ids.extend(stored_ids(&db)?);
        }
        Ok(ids)
    }
}

fn read_json<T: serde::de::DeserializeOwned>(p: &Path) -> Result<T> {
    let text = std::fs::read_to_string(p).with_context(|| p.display().to_string())?;
    serde_json::from_str(&text).with_context(|| format!("{}: bad stats file", p.display()))
}

/// The swarm report (also its JSON).
#[derive(Clone, Debug, Default, Serialize)]
pub struct SwarmReport {
    /// Agents.
    pub agents: usize,
    /// Mean wire bytes per keyframe (headers and checksum included).
    pub bytes_per_keyframe: f64,
    /// Mean raw scan bytes per keyframe.
    pub raw_bytes_per_scan: f64,
    /// Raw over wire.
    pub ratio: f64,
    /// The agents' link (`iceoryx2` or `zenoh`).
    pub link: String,
    /// Where the processes ran: `one machine` (shared memory), `namespaces` (separate
    /// network hosts) or `loopback` (zenoh on this machine's loopback).
    pub hosts: String,
    /// Whether every message was signed and checked.
    pub authenticated: bool,
    /// Whether the zenoh link was mutual TLS.
    pub tls: bool,
    /// Payload bytes each transport carried, both directions (resends, replies and
    /// signature envelopes included).
    pub link_payload_bytes: BTreeMap<String, u64>,
    /// Bytes the agent hosts' network interfaces sent (zenoh between namespaces: every
    /// header, handshake, keep-alive and resend included).
    pub wire_bytes_sent: Option<u64>,
    /// Bytes they received (acknowledgements and loop replies).
    pub wire_bytes_received: Option<u64>,
    /// Raw scan bytes of the keyframes over `wire_bytes_sent`.
    pub wire_ratio: Option<f64>,
    /// Loops the broker found.
    pub loops_found: usize,
    /// Found loops whose two keyframes come from different agents.
    pub loops_between_agents: usize,
    /// Found loops whose keyframes are within `positive_radius_m` of each other.
    pub loop_precision: f64,
    /// Loop opportunities (a keyframe with an earlier one within `positive_radius_m`) that
    /// got a correct loop.
    pub loop_recall: f64,
    /// Radius of a correct loop and of a loop opportunity, the same for both (m).
    pub positive_radius_m: f64,
    /// Loop opportunities.
    pub loop_opportunities: usize,
    /// Median translation error of the poses of correct loops (m).
    pub te_median_m: f64,
    /// Median 3-D rotation error of the poses of correct loops (degrees).
    pub re_median_deg: f64,
    /// Correct loops with TE <= 2 m and RE <= 5 degrees.
    pub pose_success_rate: f64,
    /// Scan read to loop reply on the querying agent (ms).
    pub latency_p50_ms: f64,
    /// See `latency_p50_ms`.
    pub latency_p99_ms: f64,
    /// Scan-to-acknowledgement latency over every keyframe (ms): the broker acknowledges a
    /// keyframe once it is stored and its loop search is done.
    pub ack_latency_p50_ms: f64,
    /// See `ack_latency_p50_ms`.
    pub ack_latency_p99_ms: f64,
    /// The same per minute of the run, from its first keyframe made.
    pub ack_latency_by_minute: Vec<MinuteLatency>,
    /// Keyframes the agents made (their ledgers).
    pub keyframes_made: u64,
    /// Of those, delivered to the link.
    pub keyframes_published: u64,
    /// Of those, in the database.
    pub keyframes_stored: u64,
    /// Of those, refused by the broker.
    pub keyframes_refused: u64,
    /// Of those, neither in the database nor refused, in whatever state the agent's ledger
    /// left them (never sent, never acknowledged).
    pub keyframes_lost: u64,
    /// Of those, whose acknowledgement never reached the agent (stored or not).
    pub keyframes_unacknowledged: u64,
    /// Every ledger state of the keyframes, and where they went.
    pub accounting: Accounting,
    /// Messages the broker refused, keyframes or not (with reasons in its stats).
    pub messages_rejected: u64,
    /// CPU seconds and peak memory of each process.
    pub processes: BTreeMap<String, ProcessUsage>,
    /// Each agent's trajectory error before and after the broker's pose graph.
    pub trajectories: Vec<TrajectoryScore>,
    /// The stored graph with one loop in ten made wrong: what the consistency check rejects.
    pub wrong_loops: Option<WrongLoopScore>,
}

pub(crate) use findernet::eval::stats::quantile;

fn isometry(m: &[f64]) -> Option<Isometry3<f64>> {
    findernet::cloud::poses::isometry_from_row_major(m.get(..12)?).ok()
}

/// A keyframe: (agent, sequence number).
type KeyframeId = (u32, u64);

/// How the swarm's loops score against the ground truth.
#[derive(Debug, PartialEq)]
struct LoopScores {
    /// Indices of the correct replies.
    correct: Vec<usize>,
    /// Keyframes that had a loop to find.
    opportunities: usize,
    /// Of them, those a correct reply answered.
    hits: usize,
}

/// Score replies `(query, matched)` with one radius for both sides: a reply is correct when
/// its two keyframes lie within `radius` in plan (the loop label of the evaluation: a
/// quadrotor's DEM is relative to the ground, so a revisit flown higher is the same place); a keyframe is an opportunity when an earlier
/// keyframe (another agent's of a lower sequence number, or its own at least `own_recent`
/// older) lies within `radius`, and a hit when a correct reply answered it. `counts` holds
/// each agent's number of keyframes; `position` gives a keyframe's true position.
fn score_loops(
    replies: &[(KeyframeId, KeyframeId)],
    counts: &[(u32, u64)],
    position: &dyn Fn(KeyframeId) -> Option<Vector3<f64>>,
    radius: f64,
    own_recent: u64,
) -> LoopScores {
    let near = |a: KeyframeId, b: KeyframeId| match (position(a), position(b)) {
        (Some(p), Some(q)) => (p - q).xy().norm() <= radius,
        _ => false,
    };
    let correct: Vec<usize> = (0..replies.len()).filter(|&k| near(replies[k].0, replies[k].1)).collect();
    let answered: HashSet<KeyframeId> = correct.iter().map(|&k| replies[k].0).collect();
    let (mut opportunities, mut hits) = (0, 0);
    for &(a, n) in counts {
        for s in 0..n {
            let had_loop = counts.iter().any(|&(b, m)| {
                (0..m).any(|t| {
                    let earlier = if b == a { t + own_recent <= s } else { t < s };
                    earlier && near((a, s), (b, t))
                })
            });
            if had_loop {
                opportunities += 1;
                hits += usize::from(answered.contains(&(a, s)));
            }
        }
    }
    LoopScores { correct, opportunities, hits }
}

/// Sizes, compression and what the links and the network carried.
fn traffic_figures(
    r: &mut SwarmReport,
    files: &RunFiles,
    agents: &[AgentFile],
    broker: &BrokerFile,
    accounting: &Accounting,
) -> Result<()> {
    let keyframes: usize = agents.iter().map(|a| a.keyframe_frames.len()).sum();
    r.bytes_per_keyframe =
        agents.iter().map(|a| a.bytes_total).sum::<u64>() as f64 / accounting.published.max(1) as f64;
    r.raw_bytes_per_scan = agents.iter().map(|a| a.raw_bytes_total).sum::<u64>() as f64 / keyframes.max(1) as f64;
    r.ratio = r.raw_bytes_per_scan / r.bytes_per_keyframe.max(1.0);
    r.link = agents.first().map(|a| a.link.clone()).unwrap_or_default();
    r.authenticated = broker.authenticated;
    r.link_payload_bytes = broker.traffic.iter().map(|(k, t)| (k.clone(), t.bytes_sent + t.bytes_received)).collect();
    let wire: Option<WireRecord> = files.wire.is_file().then(|| read_json(&files.wire)).transpose()?;
    r.hosts = wire.as_ref().map_or_else(|| "one machine".into(), |w| w.hosts.clone());
    r.tls = wire.as_ref().is_some_and(|w| w.tls);
    if let Some(w) = &wire {
        r.wire_bytes_sent = w.tx_bytes;
        r.wire_bytes_received = w.rx_bytes;
        let raw: u64 = agents.iter().map(|a| a.raw_bytes_total).sum();
        r.wire_ratio = w.tx_bytes.map(|tx| raw as f64 / tx.max(1) as f64);
    }
    Ok(())
}

/// Build the report of a finished run.
pub fn build(files: &RunFiles, own_recent: u64, radius: f64) -> Result<SwarmReport> {
    let agents = files.read_agents()?;
    let broker = files.read_broker()?;
    let poses: Vec<Vec<Isometry3<f64>>> = files
        .datasets
        .iter()
        .map(|d| read_kitti_poses(&d.join("poses.txt")).map(|f| f.poses))
        .collect::<Result<_, _>>()?;
    let pose_of = |agent: u32, seq: u64| -> Option<Isometry3<f64>> {
        let a = agents.iter().find(|s| s.agent == agent)?;
        poses.get(agent as usize)?.get(*a.keyframe_frames.get(seq as usize)?).copied()
    };
    let mut r = SwarmReport { agents: agents.len(), positive_radius_m: radius, ..Default::default() };
    // Every keyframe made must be in the database or refused by the broker.
    let journals: Vec<(u32, JournalState)> = agents
        .iter()
        .zip(&files.journals)
        .map(|(a, p)| Ok((a.agent, JournalState::read(p).with_context(|| p.display().to_string())?)))
        .collect::<Result<_>>()?;
    let accounting = account(&journals, &files.stored_ids()?);
    traffic_figures(&mut r, files, &agents, &broker, &accounting)?;
    r.keyframes_made = accounting.made;
    r.keyframes_published = accounting.published;
    r.keyframes_stored = accounting.stored;
    r.keyframes_refused = accounting.refused;
    r.keyframes_lost = accounting.lost;
    r.keyframes_unacknowledged = accounting.unacknowledged;
    r.accounting = accounting;
    r.messages_rejected = broker.rejected.values().sum();
    // Loops, each once (both agents of a loop get the reply).
    let mut seen = HashSet::new();
    let replies: Vec<&ReplyFile> =
        agents.iter().flat_map(|a| &a.replies).filter(|x| seen.insert((x.query, x.matched))).collect();
    r.loops_found = replies.len();
    r.loops_between_agents = replies.iter().filter(|x| x.query.0 != x.matched.0).count();
    let pairs: Vec<(KeyframeId, KeyframeId)> = replies.iter().map(|x| (x.query, x.matched)).collect();
    let counts: Vec<(u32, u64)> = agents.iter().map(|a| (a.agent, a.keyframe_frames.len() as u64)).collect();
    let position = |(agent, seq): KeyframeId| pose_of(agent, seq).map(|p| p.translation.vector);
    let scores = score_loops(&pairs, &counts, &position, radius, own_recent);
    let (mut te, mut re, mut ok) = (Vec::new(), Vec::new(), 0usize);
    for x in scores.correct.iter().map(|&k| replies[k]) {
        let (Some(pq), Some(pm), Some(est)) =
            (pose_of(x.query.0, x.query.1), pose_of(x.matched.0, x.matched.1), isometry(&x.transform))
        else {
            continue;
        };
        let (t, _, rot) = errors(&est, &(pq.inverse() * pm));
        ok += usize::from(t <= SUCCESS_TE_M && rot <= SUCCESS_RE_DEG);
        te.push(t);
        re.push(rot);
    }
    r.loop_precision = scores.correct.len() as f64 / r.loops_found.max(1) as f64;
    r.te_median_m = quantile(&mut te, 0.5);
    r.re_median_deg = quantile(&mut re, 0.5);
    r.pose_success_rate = ok as f64 / scores.correct.len().max(1) as f64;
    r.loop_opportunities = scores.opportunities;
    r.loop_recall = scores.hits as f64 / scores.opportunities.max(1) as f64;
    let mut lat: Vec<f64> = agents.iter().flat_map(|a| a.replies.iter().filter_map(|x| x.latency_ms)).collect();
    r.latency_p50_ms = quantile(&mut lat, 0.5);
    r.latency_p99_ms = quantile(&mut lat, 0.99);
    ack_latency(&mut r, &journals);
    for a in &agents {
        if let Some(u) = a.usage {
            r.processes.insert(format!("agent_{}", a.agent), u);
        }
    }
    if let Some(u) = broker.usage {
        r.processes.insert("broker".into(), u);
    }
    if files.map.join("frames.json").is_file() {
        let stored = super::trajectories::StoredGraph::read(&files.db)?;
        r.trajectories = super::trajectories::score(&files.map, &stored, &files.datasets, &agents)?;
        let truth = |id: findernet::graph::NodeId| pose_of(id.agent, id.seq);
        r.wrong_loops = Some(super::trajectories::wrong_loop_check(&stored, 10, &truth)?);
    }
    Ok(r)
}

/// Every keyframe's scan-to-acknowledgement latency, overall and per minute of the run.
fn ack_latency(r: &mut SwarmReport, journals: &[(u32, JournalState)]) {
    let acks: Vec<(u64, f64)> =
        journals.iter().flat_map(|(_, j)| j.acks.iter().filter_map(|e| e.latency_ms.map(|l| (e.at_ms, l)))).collect();
    let start = acks.iter().map(|&(at, l)| at as f64 - l).fold(f64::INFINITY, f64::min);
    let timed: Vec<(f64, f64)> = acks.iter().map(|&(at, l)| ((at as f64 - start) / 1e3, l)).collect();
    let mut all: Vec<f64> = timed.iter().map(|t| t.1).collect();
    r.ack_latency_p50_ms = quantile(&mut all, 0.5);
    r.ack_latency_p99_ms = quantile(&mut all, 0.99);
    let duration = timed.iter().map(|t| t.0).fold(0.0, f64::max);
    r.ack_latency_by_minute = if timed.is_empty() { Vec::new() } else { by_minute(&timed, duration) };
}

/// The report as terminal text.
pub fn text(r: &SwarmReport) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "swarm of {} agents over {} ({}{}{})",
        r.agents,
        r.link,
        r.hosts,
        if r.authenticated { ", signed messages" } else { "" },
        if r.tls { ", mutual TLS" } else { "" }
    );
    let _ = writeln!(
        s,
        "  wire: {:.0} bytes per keyframe, raw scan {:.0} bytes, ratio {:.0}x",
        r.bytes_per_keyframe, r.raw_bytes_per_scan, r.ratio
    );
    for (link, bytes) in &r.link_payload_bytes {
        let _ = writeln!(s, "  {link} carried {bytes} payload bytes (both directions)");
    }
    if let (Some(tx), Some(rx), Some(ratio)) = (r.wire_bytes_sent, r.wire_bytes_received, r.wire_ratio) {
        let _ =
            writeln!(s, "  network: agent hosts sent {tx} bytes and received {rx}; raw scans over sent {ratio:.0}x");
    }
    let _ = writeln!(s, "  {}; the broker rejected {} messages", r.accounting.text(), r.messages_rejected);
    let _ = writeln!(
        s,
        "  loops: {} found ({} between agents), precision {:.3}, recall {:.3} of {} opportunities (both within {} m)",
        r.loops_found,
        r.loops_between_agents,
        r.loop_precision,
        r.loop_recall,
        r.loop_opportunities,
        r.positive_radius_m
    );
    let _ = writeln!(
        s,
        "  loop poses: TE median {:.3} m, RE median {:.3} deg, {:.1} % within 2 m / 5 deg",
        r.te_median_m,
        r.re_median_deg,
        100.0 * r.pose_success_rate
    );
    let _ = writeln!(s, "  latency scan to reply: p50 {:.1} ms, p99 {:.1} ms", r.latency_p50_ms, r.latency_p99_ms);
    let minutes = &r.ack_latency_by_minute;
    if let (Some(first), Some(last)) = (minutes.first(), minutes.last()) {
        let _ = writeln!(
            s,
            "  latency scan to acknowledgement: p50 {:.1} ms, p99 {:.1} ms; p99 in the first minute {:.1} ms, in the last ({}) {:.1} ms",
            r.ack_latency_p50_ms,
            r.ack_latency_p99_ms,
            first.p99_ms,
            last.minute + 1,
            last.p99_ms
        );
    }
    for (name, u) in &r.processes {
        let _ = writeln!(s, "  {name}: {:.1} s CPU, peak {:.0} MiB", u.cpu_s, u.peak_rss_mib);
    }
    if let Some(w) = &r.wrong_loops {
        let _ = writeln!(
            s,
            "  wrong loops: {} of {} made wrong; {} rejected, {} of them injected (precision {:.2}, recall {:.2}); mean ATE {:.2} m clean, {:.2} m with them",
            w.injected,
            w.loops,
            w.rejected,
            w.rejected_injected,
            w.precision,
            w.recall,
            w.ate_clean_m,
            w.ate_with_wrong_m
        );
    }
    for t in &r.trajectories {
        let _ = writeln!(s, "  {}", super::trajectories::line(t));
    }
    s
}

/// Trajectory colours: none is the green or red of a loop edge (the chart's colours 1 and 2
/// are, so the agents take the others, then the generated hues).
fn track_colour(k: usize) -> String {
    const TRACKS: [&str; 8] = ["#1f77b4", "#ff7f0e", "#9467bd", "#8c564b", "#17becf", "#7f7f7f", "#bcbd22", "#e377c2"];
    TRACKS.get(k).map_or_else(|| findernet::chart::colour(k), |c| (*c).to_string())
}

/// An SVG map of the trajectories (keyframe positions) and the loops found (green: within
/// the positive radius, red: wrong), one metre as long on both axes.
pub fn svg(files: &RunFiles, r: &SwarmReport) -> Result<String> {
    let agents = files.read_agents()?;
    let mut tracks = Vec::new();
    for a in &agents {
        let poses = read_kitti_poses(&files.datasets[a.agent as usize].join("poses.txt"))?.poses;
        tracks.push(
            a.keyframe_frames.iter().map(|&f| (poses[f].translation.x, poses[f].translation.y)).collect::<Vec<_>>(),
        );
    }
    let mut seen = HashSet::new();
    let mut segments = Vec::new();
    for x in agents.iter().flat_map(|a| &a.replies).filter(|x| seen.insert((x.query, x.matched))) {
        let at = |(a, q): (u32, u64)| tracks.get(a as usize)?.get(q as usize).copied();
        let (Some(p), Some(q)) = (at(x.query), at(x.matched)) else { continue };
        let good = (p.0 - q.0).hypot(p.1 - q.1) <= r.positive_radius_m;
        segments.push(Segment { from: p, to: q, colour: if good { "#2ca02c" } else { "#d62728" }.into() });
    }
    let panel = Panel {
        title: format!(
            "{} loops (green: within {} m, red: wrong), precision {:.3}, recall {:.3}, ratio {:.0}x",
            r.loops_found, r.positive_radius_m, r.loop_precision, r.loop_recall, r.ratio
        ),
        x_label: "x (m)".into(),
        y_label: "y (m)".into(),
        equal_aspect: true,
        series: tracks
            .into_iter()
            .enumerate()
            .map(|(k, t)| {
                let name =
                    if agents.len() <= findernet::chart::LEGEND_MAX { format!("agent {k}") } else { String::new() };
                Series::new(name, t).coloured(&track_colour(k))
            })
            .collect(),
        segments,
        ..Panel::default()
    };
    Ok(Chart::new(800.0, 800.0, vec![panel]).svg())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A wrong reply to a keyframe that had a loop is neither precise nor a hit, and one
    /// radius decides both: agent 0's keyframes 0 and 1 lie at x = 0 and 10 m; agent 1 starts
    /// 1 km away and then passes them 3 m beside (its keyframes 2 and 3); it is answered
    /// correctly at its keyframe 2 and wrongly (matched 10 m away) at its keyframe 3.
    #[test]
    fn recall_counts_only_correct_replies_with_the_precision_radius() {
        let position = |(agent, seq): KeyframeId| {
            Some(match (agent, seq) {
                (0, s) => Vector3::new(s as f64 * 10.0, 0.0, 0.0),
                (_, s) if s < 2 => Vector3::new(1000.0 + s as f64 * 10.0, 3.0, 0.0),
                (_, s) => Vector3::new((s - 2) as f64 * 10.0, 3.0, 0.0),
            })
        };
        let counts = [(0, 2), (1, 4)];
        let replies = [((1, 2), (0, 0)), ((1, 3), (0, 0))];
        let s = score_loops(&replies, &counts, &position, 4.0, 10);
        assert_eq!(s, LoopScores { correct: vec![0], opportunities: 2, hits: 1 });
        // A wider radius makes the second reply correct and both keyframes hits.
        let s = score_loops(&replies, &counts, &position, 12.0, 10);
        assert_eq!(s, LoopScores { correct: vec![0, 1], opportunities: 2, hits: 2 });
    }

    /// Places are compared in plan: a revisit flown 20 m higher, 3 m beside, is a loop.
    #[test]
    fn a_revisit_at_another_altitude_is_a_loop() {
        let position = |id: KeyframeId| {
            Some(match id {
                (0, _) => Vector3::new(0.0, 0.0, 5.0),
                (_, 0) => Vector3::new(1000.0, 0.0, 5.0),
                _ => Vector3::new(0.0, 3.0, 25.0),
            })
        };
        let s = score_loops(&[((1, 1), (0, 0))], &[(0, 1), (1, 2)], &position, 4.0, 10);
        assert_eq!(s, LoopScores { correct: vec![0], opportunities: 1, hits: 1 });
    }
}
