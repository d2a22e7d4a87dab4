//! `findernet-sim swarm`: one generated world, N quadrotors, and real processes: a broker and
//! one agent per quadrotor, talking over iceoryx2 on this machine or over zenoh, with the
//! broker and the agents on separate hosts (network namespaces) when a hosts file is given.
//! When the agents are done, the broker is stopped and the report compares what the swarm
//! found with the ground truth.

pub mod report;
pub mod trajectories;

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, bail};

use findernet::codec::seal::Keyring;

use crate::hosts::{Counters, Hosts};
use crate::procs::Proc;
use crate::sequence::{MAX_AGENTS, Realism, agent_poses, build_world, luf_with};
use crate::writer::{ScanLayout, write_odometry, write_sequence};

/// What a swarm run does.
#[derive(Clone, Debug)]
pub struct SwarmConfig {
    /// Quadrotors (agent processes).
    pub agents: usize,
    /// LUF-like world (sequence number).
    pub seq: u32,
    /// Seconds of keyframes each agent publishes.
    pub duration: f64,
    /// Keyframes per second per agent.
    pub rate: f64,
    /// A keyframe every n-th scan (scans are 0.2 s of flight apart).
    pub keyframe_every: usize,
    /// Sensor preset (None: the world's own).
    pub sensor: Option<String>,
    /// The world's realism factors.
    pub realism: Realism,
    /// Odometry scale error of every agent (None: drawn from the world's range).
    pub drift: Option<f64>,
    /// Output folder (datasets, database, logs, report).
    pub out: PathBuf,
    /// Folder of the `findernet-agent` and `findernet-broker` binaries.
    pub bin_dir: PathBuf,
    /// Extra arguments for the broker.
    pub broker_args: Vec<String>,
    /// How the agents reach the broker.
    pub link: SwarmLink,
    /// With zenoh: mutual TLS on the link (fresh certificates per run), over the signing.
    pub tls: bool,
    /// Broker shards sharing the place database (1: one broker).
    pub brokers: usize,
    /// Kill this shard (SIGKILL) this many seconds after the agents start, and go on
    /// without it.
    pub kill_shard: Option<(usize, f64)>,
}

/// How a swarm's agents reach the broker.
#[derive(Clone, Debug, Default)]
pub enum SwarmLink {
    /// iceoryx2 shared memory, everything on this machine.
    #[default]
    Ipc,
    /// zenoh over TCP, every message signed with the agent's key: between network
    /// namespaces when hosts are given, else on loopback.
    Zenoh(Option<Hosts>),
}

/// What crossed the network in a zenoh run (the agent hosts' interface counters).
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct WireRecord {
    /// Where the processes ran: `namespaces` or `loopback`.
    pub hosts: String,
    /// Whether the link was mutual TLS.
    #[serde(default)]
    pub tls: bool,
    /// Bytes the agent hosts' interfaces sent during the run (None on loopback).
    pub tx_bytes: Option<u64>,
    /// Bytes they received.
    pub rx_bytes: Option<u64>,
}

/// Zenoh port of this run: different runs on one broker host keep apart.
fn zenoh_port() -> u16 {
    20_000 + (std::process::id() % 20_000) as u16
}

/// Write each agent's scans (KITTI layout) under `out/agent_<k>`; skips a dataset that is
/// already complete.
pub fn generate_datasets(cfg: &SwarmConfig, progress: &dyn Fn(usize, usize, usize)) -> Result<Vec<PathBuf>> {
    let mut spec =
        luf_with(cfg.seq, cfg.realism).with_context(|| format!("--seq {}: LUF-like sequences are 1 to 5", cfg.seq))?;
    if let Some(name) = &cfg.sensor {
        spec = crate::sequence::with_sensor(spec, name)
            .with_context(|| format!("--sensor {name}: presets are {:?}", crate::lidar::PRESETS))?;
    }
    if let Some(d) = cfg.drift {
        if !(0.0..1.0).contains(&d) {
            bail!("--drift {d}: a fraction of the distance, from 0 to 1");
        }
        spec.odometry.scale_error = (d, d);
    }
    if cfg.agents == 0 || cfg.agents > MAX_AGENTS {
        bail!("--agents {}: a swarm has 1 to {MAX_AGENTS} quadrotors", cfg.agents);
    }
    let world = build_world(&spec)?;
    let frames = ((cfg.duration * cfg.rate).ceil() as usize).max(1) * cfg.keyframe_every.max(1);
    let mut dirs = Vec::new();
    for a in 0..cfg.agents {
        let dir = cfg.out.join(format!("agent_{a}"));
        let mut poses = agent_poses(&spec, &world, a, None);
        poses.truncate(frames);
        let done = std::fs::read_to_string(dir.join("poses.txt")).is_ok_and(|p| p.lines().count() == poses.len())
            && same_world(&dir, &spec);
        if done {
            // The odometry follows this run's drift (the scans stay as they were).
            let truth: Vec<_> = poses.iter().map(|p| p.pose).collect();
            write_odometry(&dir, &spec, a, &truth)?;
        } else {
            write_sequence(&dir, ScanLayout::Kitti, &spec, &world, a, &poses, &|k| progress(a, k, poses.len()))?;
        }
        dirs.push(dir);
    }
    Ok(dirs)
}

/// Whether the dataset in `dir` was written from `spec` (its `meta.json`); the odometry
/// drift may differ, it is rewritten for every run. The spec is compared as the file holds
/// it, through JSON text: its f32 fields read back as the shortest decimal that gives them
/// (0.1, not 0.10000000149011612 as `serde_json::to_value` widens them).
fn same_world(dir: &std::path::Path, spec: &crate::sequence::SequenceSpec) -> bool {
    let Ok(text) = std::fs::read_to_string(dir.join("meta.json")) else { return false };
    let Ok(meta) = serde_json::from_str::<serde_json::Value>(&text) else { return false };
    let want = serde_json::to_string(spec).ok().and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
    let (Some(mut want), mut have) = (want, meta["spec"].clone()) else { return false };
    for v in [&mut want, &mut have] {
        if let Some(o) = v.as_object_mut() {
            o.remove("odometry");
        }
    }
    want == have
}

/// How a zenoh swarm is wired: the hosts (none: loopback), the broker's port and the key
/// expressions' prefix.
struct ZenohWiring<'a> {
    hosts: Option<&'a Hosts>,
    port: u16,
    prefix: String,
    tls: bool,
}

impl ZenohWiring<'_> {
    /// The link's scheme: `tls` or `tcp`.
    fn scheme(&self) -> &'static str {
        if self.tls { "tls" } else { "tcp" }
    }
}

/// The broker's arguments; with zenoh, fresh credentials for the run are written first
/// (only agents of the swarm may talk to the broker).
fn broker_args(
    cfg: &SwarmConfig,
    files: &report::RunFiles,
    prefix: &str,
    agents: usize,
    zenoh: Option<&ZenohWiring>,
) -> Result<Vec<String>> {
    let mut args: Vec<String> = [
        "--db",
        &files.db.display().to_string(),
        "--prefix",
        prefix,
        "--stats",
        &files.broker_stats.display().to_string(),
        "--loops",
        &files.loops.display().to_string(),
        "--tick",
        "1",
        "--map-out",
        &files.map.display().to_string(),
    ]
    .map(String::from)
    .into();
    args.extend(cfg.broker_args.iter().cloned());
    if let Some(z) = zenoh {
        let keys = cfg.out.join("keys");
        std::fs::create_dir_all(&keys)?;
        let ring = Keyring::generate(0..agents as u32);
        ring.save(&keys.join("swarm.keys"))?;
        for k in ring.keys() {
            Keyring::new([k.clone()]).save(&keys.join(format!("agent-{}.key", k.agent())))?;
        }
        let listen = if z.hosts.is_some() { "0.0.0.0" } else { "127.0.0.1" };
        if z.tls {
            // Fresh certificates for every run, as the keys.
            let dir = keys.join("tls");
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir)?;
            let ca = findernet::codec::tls::SwarmCa::generate()?;
            ca.save(&dir)?;
            let addr = z.hosts.map_or("127.0.0.1", |h| h.broker.addr.as_str());
            ca.issue_broker(&dir, &[addr.to_string()])?;
            for a in 0..agents as u32 {
                ca.issue_agent(&dir, a)?;
            }
            args.extend(["--tls".into(), dir.display().to_string()]);
        }
        args.extend([
            "--zenoh-listen".into(),
            format!("{}/{listen}:{}", z.scheme(), z.port),
            "--zenoh-prefix".into(),
            z.prefix.clone(),
            "--keys".into(),
            keys.join("swarm.keys").display().to_string(),
        ]);
    }
    Ok(args)
}

/// Agent `a`'s arguments, and the network namespace it runs in (with hosts).
fn agent_args<'a>(
    cfg: &SwarmConfig,
    files: &report::RunFiles,
    (a, dir): (usize, &std::path::Path),
    prefix: &str,
    zenoh: Option<&ZenohWiring<'a>>,
) -> (Vec<String>, Option<&'a str>) {
    let mut args: Vec<String> = vec![
        "--agent".into(),
        a.to_string(),
        "--replay".into(),
        dir.display().to_string(),
        "--rate".into(),
        cfg.rate.to_string(),
        "--keyframe-every".into(),
        cfg.keyframe_every.to_string(),
        "--prefix".into(),
        prefix.into(),
        "--stats".into(),
        files.agent_stats[a].display().to_string(),
        "--journal".into(),
        files.journals[a].display().to_string(),
    ];
    let Some(z) = zenoh else { return (args, None) };
    let addr = z.hosts.map_or("127.0.0.1", |h| h.broker.addr.as_str());
    args.extend([
        "--link".into(),
        "zenoh".into(),
        "--connect".into(),
        format!("{}/{addr}:{}", z.scheme(), z.port),
        "--zenoh-prefix".into(),
        z.prefix.clone(),
        "--key".into(),
        cfg.out.join(format!("keys/agent-{a}.key")).display().to_string(),
    ]);
    if z.tls {
        args.extend(["--tls".into(), cfg.out.join("keys/tls").display().to_string()]);
    }
    (args, z.hosts.map(|h| h.agent(a).ns.as_str()))
}

/// Re-optimise the graph a finished run in `run` (a `swarm --out` folder) stored, with the
/// settings `cfg`, and score every agent's trajectories against the truth; with `out`, write
/// the map files there.
pub fn remap(
    run: &Path,
    cfg: &findernet::graph::GraphConfig,
    out: Option<&Path>,
) -> Result<Vec<trajectories::TrajectoryScore>> {
    let agents = (0..).take_while(|a| run.join(format!("agent_{a}_stats.json")).is_file()).count();
    if agents == 0 {
        bail!("{}: no agent_0_stats.json: not the folder of a finished swarm run", run.display());
    }
    let datasets: Vec<PathBuf> = (0..agents).map(|a| run.join(format!("agent_{a}"))).collect();
    let files = report::RunFiles::new(run, &datasets);
    let stored = trajectories::StoredGraph::read(&files.db)?;
    trajectories::rescore(&stored, cfg, &datasets, &files.read_agents()?, out)
}

/// Start the broker and the agents, wait for the agents, let the broker drain, stop it.
/// Returns the run's files for the report.
pub fn run_processes(cfg: &SwarmConfig, datasets: &[PathBuf]) -> Result<report::RunFiles> {
    let out = &cfg.out;
    let prefix = format!("fnsw_{}_", std::process::id());
    let files = report::RunFiles::new(out, datasets);
    for f in [&files.db, &files.loops, &files.broker_stats].into_iter().chain(&files.journals) {
        let _ = std::fs::remove_file(f);
    }
    let _ = std::fs::remove_dir_all(&files.map);
    crate::shards::remove_others(&files.db, &files.broker_stats);
    let zenoh = match &cfg.link {
        SwarmLink::Ipc => None,
        SwarmLink::Zenoh(hosts) => Some(ZenohWiring {
            hosts: hosts.as_ref(),
            port: zenoh_port(),
            prefix: format!("fnsw/{}", std::process::id()),
            tls: cfg.tls,
        }),
    };
    let hosts = zenoh.as_ref().and_then(|z| z.hosts);
    let broker_args = broker_args(cfg, &files, &prefix, datasets.len(), zenoh.as_ref())?;
    let mut brokers = start_brokers(cfg, broker_args, hosts.map(|h| h.broker.ns.as_str()))?;
    let before = wire_counters(hosts)?;
    let mut agents = Vec::new();
    for (a, dir) in datasets.iter().enumerate() {
        let (args, ns) = agent_args(cfg, &files, (a, dir), &prefix, zenoh.as_ref());
        let log = out.join(format!("agent_{a}.log"));
        let _ = std::fs::remove_file(&log);
        let program = cfg.bin_dir.join("findernet-agent");
        agents.push(Proc::spawn_in(ns, &format!("agent {a}"), &program, &args, &log, false)?);
    }
    let killed = kill_shard_at(cfg, &mut brokers, &mut agents)?;
    for p in &mut agents {
        let status = p.child.wait()?;
        if !status.success() {
            bail!("{} failed ({status}); see its log in {}", p.name, out.display());
        }
    }
    let after = wire_counters(hosts)?;
    for (i, b) in brokers.iter_mut().enumerate().filter(|(i, _)| killed != Some(*i)) {
        let status = b.stop(Duration::from_secs(20))?;
        if !status.success() {
            bail!("{} failed ({status}); see {}", b.name, out.join(crate::shards::log_name(i)).display());
        }
    }
    let _ = std::fs::remove_file(&files.wire);
    if zenoh.is_some() {
        let sum = |f: fn(&Counters) -> u64| -> Option<u64> {
            Some(after.iter().zip(&before).map(|(a, b)| f(a).saturating_sub(f(b))).sum())
        };
        let wire = WireRecord {
            hosts: if hosts.is_some() { "namespaces" } else { "loopback" }.into(),
            tls: cfg.tls,
            tx_bytes: hosts.and(sum(|c| c.tx_bytes)),
            rx_bytes: hosts.and(sum(|c| c.rx_bytes)),
        };
        std::fs::write(&files.wire, serde_json::to_string_pretty(&wire)?)?;
    }
    Ok(files)
}

/// Start the broker, or `cfg.brokers` shards sharing the place database (each with its
/// database and stats file; shard 0 keeps the loop log and the map).
fn start_brokers(cfg: &SwarmConfig, args: Vec<String>, ns: Option<&str>) -> Result<Vec<Proc>> {
    if cfg.brokers > 1 && !matches!(cfg.link, SwarmLink::Ipc) {
        bail!("--brokers {}: shards take the agents' keyframes over shared memory (--link ipc)", cfg.brokers);
    }
    let program = cfg.bin_dir.join("findernet-broker");
    Ok(crate::shards::start(&program, &args, cfg.brokers, &cfg.out, ns)?.into_iter().map(|(p, _)| p).collect())
}

/// With `cfg.kill_shard`: wait until its time (or until the agents are done), then kill
/// that shard; which one was killed.
fn kill_shard_at(cfg: &SwarmConfig, brokers: &mut [Proc], agents: &mut [Proc]) -> Result<Option<usize>> {
    let Some((i, at)) = cfg.kill_shard else { return Ok(None) };
    if i >= brokers.len() || !(at.is_finite() && at >= 0.0) {
        bail!("--kill-shard {i}@{at}: a shard of 0 to {} and a time in seconds", brokers.len() - 1);
    }
    let start = std::time::Instant::now();
    while start.elapsed().as_secs_f64() < at {
        if agents.iter_mut().all(|a| !a.running()) {
            return Ok(None);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    brokers[i].kill()?;
    tracing::info!(shard = i, at_s = at, "shard killed");
    Ok(Some(i))
}

/// The agent hosts' interface counters (none without hosts).
fn wire_counters(hosts: Option<&Hosts>) -> Result<Vec<Counters>> {
    hosts.map_or(Ok(Vec::new()), Hosts::agent_counters)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A dataset the writer made is known again as the same world (so a swarm does not scan
    /// it again), whatever its odometry; one of another world is not.
    #[test]
    fn a_written_dataset_is_the_same_world() {
        let dir = tempfile::tempdir().unwrap();
        let spec = luf_with(4, Realism::none()).unwrap();
        let world = build_world(&spec).unwrap();
        let mut poses = agent_poses(&spec, &world, 1, None);
        poses.truncate(2);
        write_sequence(dir.path(), ScanLayout::Kitti, &spec, &world, 1, &poses, &|_| {}).unwrap();
        assert!(same_world(dir.path(), &spec), "the f32 settings read back as written");
        let mut drifting = spec.clone();
        drifting.odometry.scale_error = (0.03, 0.03);
        assert!(same_world(dir.path(), &drifting), "the odometry is rewritten for every run");
        let mut other = spec.clone();
        other.world.seed += 1;
        assert!(!same_world(dir.path(), &other));
        assert!(!same_world(&dir.path().join("nothing"), &spec));
    }
}
