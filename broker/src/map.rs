//! The swarm map: the pose graph of every stored keyframe that carries odometry and of
//! every loop found ([`findernet::graph`]). It lives on a thread of its own, so storing and
//! answering keyframes never waits for an optimisation: the broker sends it what it stored
//! and found, and it optimises when loops came in, at most once per `interval_s`, leaving
//! each agent's corrected pose for the broker to send ([`SwarmMap::take_updates`]). At the
//! end it optimises once more and writes the trajectories (TUM) and the graph (g2o).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use findernet::codec::reply::KeyframeId;
use findernet::codec::{Keyframe, LoopReply, PoseUpdate};
use findernet::graph::io::{GraphFileError, g2o_text, write_kitti, write_tum};
use findernet::graph::{GraphConfig, Loop, Node, NodeId, PoseGraph, Sigma};
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

/// The map's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MapConfig {
    /// Build and optimise the pose graph.
    pub enabled: bool,
    /// Folder for the trajectories and the graph, written when the broker stops.
    pub out: Option<PathBuf>,
    /// Fewest seconds between two optimisations.
    pub interval_s: f64,
    /// Largest share of the time the incremental updates may take (0.01-1): after an update
    /// that took t, the next waits at least t * (1 / share - 1), so that a large graph (an
    /// update took 0.6-0.9 s at 19,200 keyframes) is updated less often instead of keeping
    /// the map's thread, and a core, busy. 1: only `interval_s` applies.
    pub max_share: f64,
    /// Nice value of the map's thread (0-19; 0: the priority of the loop search). The map
    /// only refines poses, so on a busy machine it yields the cores to the loop search and
    /// the agents, but at 10 it still gets about a tenth of a contended core.
    pub nice: i32,
    /// The graph's loop noise, consistency check and solver.
    pub graph: GraphConfig,
    /// With `out`: also write every n-th keyframe of each agent (by sequence number) as its
    /// DEM decoded from the latent, an image for Foxglove (`dems.mcap`; 0: none). Decoding
    /// costs about 2 ms a keyframe at stop.
    pub dem_images_every: usize,
}

impl Default for MapConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            out: None,
            interval_s: 1.0,
            max_share: 0.2,
            nice: 10,
            graph: GraphConfig::default(),
            dem_images_every: 0,
        }
    }
}

/// What the map holds and did, as the broker's stats report it.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MapStats {
    /// Keyframes in the graph.
    pub nodes: u64,
    /// Loops in the graph.
    pub loops: u64,
    /// Loops left out of the graph because they repeat one it holds
    /// (`[map.graph] loop_spacing_m`).
    pub thinned: u64,
    /// Loops the last optimisation used (the consistent ones).
    pub accepted_loops: u64,
    /// Groups of agents sharing a frame.
    pub groups: u64,
    /// Optimisations run.
    pub optimisations: u64,
    /// Time of the last optimisation (ms).
    pub last_optimise_ms: f64,
    /// Longest optimisation (ms).
    pub max_optimise_ms: f64,
    /// Optimisations that needed Levenberg-Marquardt's damping (cold starts: the first, and
    /// those after an agent joined another's frame; and updates whose Gauss-Newton step did
    /// not lower the error).
    pub damped: u64,
    /// Stored keyframes without odometry (not in the graph).
    pub without_odometry: u64,
    /// Keyframes or loops the graph refused (a reason is logged).
    pub refused: u64,
    /// The nice value the map's thread runs at, as read back from the kernel.
    pub nice: i32,
}

enum Event {
    Keyframe(NodeId, Node),
    Loop(Loop),
}

/// What the map thread shares with the broker.
#[derive(Default)]
struct Shared {
    stats: MapStats,
    /// The latest pose update of each agent, not yet sent.
    updates: BTreeMap<u32, PoseUpdate>,
}

/// The running map.
pub struct SwarmMap {
    tx: Option<mpsc::Sender<Event>>,
    shared: Arc<Mutex<Shared>>,
    worker: Option<JoinHandle<()>>,
}

/// The graph node of a keyframe (None without odometry).
pub fn node_of(kf: &Keyframe) -> Option<(NodeId, Node)> {
    let o = kf.odometry?;
    let s = o.step_sigma.map(f64::from);
    let node = Node {
        odometry: o.isometry(),
        step_sigma: Sigma { rot: [s[0], s[1], s[2]], trans: [s[3], s[4], s[5]] },
        stamp: kf.stamp_ns as f64 * 1e-9,
    };
    Some((NodeId { agent: kf.agent, seq: kf.seq }, node))
}

/// The graph loop of a loop reply.
pub fn loop_of(r: &LoopReply) -> Loop {
    Loop {
        query: NodeId { agent: r.query.agent, seq: r.query.seq },
        matched: NodeId { agent: r.matched.agent, seq: r.matched.seq },
        transform: r.transform,
    }
}

impl SwarmMap {
    /// Start the map's thread.
    pub fn start(cfg: MapConfig) -> Self {
        let (tx, rx) = mpsc::channel();
        let shared = Arc::new(Mutex::new(Shared::default()));
        let theirs = shared.clone();
        // Threads inherit their creator's nice value: the global thread pool the model's
        // tensors and the solver share is made here, at the broker's priority, never by the
        // map's thread after it lowered its own.
        let _ = rayon::current_num_threads();
        let worker = std::thread::Builder::new()
            .name("swarm-map".into())
            .spawn(move || serve(&cfg, &rx, &theirs))
            .expect("the map thread starts");
        Self { tx: Some(tx), shared, worker: Some(worker) }
    }

    fn send(&self, e: Event) {
        if let Some(tx) = &self.tx {
            // A map thread that ended has logged why; the keyframe path goes on without it.
            let _ = tx.send(e);
        }
    }

    /// Add a stored keyframe (one without odometry is counted and left out).
    pub fn add_keyframe(&self, kf: &Keyframe) {
        match node_of(kf) {
            Some((id, node)) => self.send(Event::Keyframe(id, node)),
            None => self.lock().stats.without_odometry += 1,
        }
    }

    /// Add a loop found.
    pub fn add_loop(&self, reply: &LoopReply) {
        self.send(Event::Loop(loop_of(reply)));
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Shared> {
        self.shared.lock().expect("map lock")
    }

    /// The counters so far.
    pub fn stats(&self) -> MapStats {
        self.lock().stats.clone()
    }

    /// The pose updates of the optimisations since the last call, the latest per agent.
    pub fn take_updates(&self) -> Vec<PoseUpdate> {
        std::mem::take(&mut self.lock().updates).into_values().collect()
    }

    /// Stop: the thread takes what is queued, optimises a last time and writes its files.
    pub fn finish(&mut self) -> MapStats {
        self.tx = None;
        if let Some(w) = self.worker.take()
            && w.join().is_err()
        {
            tracing::error!("the map thread panicked");
        }
        self.stats()
    }
}

impl Drop for SwarmMap {
    fn drop(&mut self) {
        self.finish();
    }
}

/// Apply one event to the graph; true for a loop the graph holds.
fn apply(g: &mut PoseGraph, e: Event, shared: &Mutex<Shared>) -> bool {
    // A loop that repeats one held (thinned) changes nothing to optimise.
    let added = match e {
        Event::Keyframe(id, node) => g.add_node(id, node).map(|()| false),
        Event::Loop(l) => g.add_loop(l),
    };
    added.unwrap_or_else(|e| {
        tracing::warn!(error = %e, "pose graph refused an input");
        shared.lock().expect("map lock").stats.refused += 1;
        false
    })
}

/// Each agent's pose update after optimisation number `n`: its latest keyframe's pose and
/// its frame (a few lookups per agent, whatever the graph's size).
fn updates(g: &PoseGraph, n: u64) -> BTreeMap<u32, PoseUpdate> {
    let mut out = BTreeMap::new();
    for agent in g.agents() {
        let (Some((last, pose)), Some(f)) = (g.latest(agent), g.frame(agent)) else { continue };
        let keyframe = KeyframeId { agent, seq: last.seq };
        out.insert(agent, PoseUpdate { keyframe, pose, reference: f.reference, frame: f.transform, optimisation: n });
    }
    out
}

/// Optimise `g` (to convergence with `fully`, else one incremental step) and leave the
/// agents' pose updates and the counters for the broker. Everything is computed before the
/// lock is taken: the broker's loop takes the same lock after every batch, and this thread
/// runs at a lower priority, so work done under the lock would hold the broker up.
fn optimise(g: &mut PoseGraph, shared: &Mutex<Shared>, fully: bool) {
    let t = Instant::now();
    let result = if fully { g.optimise() } else { g.update() };
    let ms = t.elapsed().as_secs_f64() * 1e3;
    let number = shared.lock().expect("map lock").stats.optimisations + 1;
    let fresh = result.is_ok().then(|| updates(g, number));
    let (nodes, loops, thinned) = (g.len() as u64, g.loops().count() as u64, g.thinned() as u64);
    let mut sh = shared.lock().expect("map lock");
    if let Some(u) = fresh {
        sh.updates = u;
    }
    let s = &mut sh.stats;
    match result {
        Ok(summary) => {
            s.optimisations += 1;
            s.last_optimise_ms = ms;
            s.max_optimise_ms = s.max_optimise_ms.max(ms);
            s.damped += u64::from(summary.damped);
            s.accepted_loops = summary.accepted as u64;
            s.groups = summary.groups as u64;
            tracing::debug!(?summary, ms, "pose graph optimised");
        }
        Err(e) => tracing::warn!(error = %e, "pose graph optimisation failed; the last estimate is kept"),
    }
    (s.nodes, s.loops, s.thinned) = (nodes, loops, thinned);
}

/// Set the calling thread's nice value (on Linux each thread has its own) and return the
/// one it then has. A refusal is logged: the map then runs at the loop search's priority.
fn lower_priority(nice: i32) -> i32 {
    let me = Some(rustix::thread::gettid());
    if nice != 0
        && let Err(e) = rustix::process::setpriority_process(me, nice)
    {
        tracing::warn!(nice, error = %e, "the map thread keeps the broker's priority");
    }
    rustix::process::getpriority_process(me).unwrap_or_default()
}

/// The pause after an update that took `took`: at least `interval`, and long enough that
/// updates take at most `share` of the time (`share` outside (0, 1]: `interval` alone).
fn pause_after(interval: Duration, took: Duration, share: f64) -> Duration {
    if !(share > 0.0 && share < 1.0) {
        return interval;
    }
    interval.max(took.mul_f64(1.0 / share - 1.0))
}

/// The map thread: take events, update the graph when loops came in (one incremental step),
/// optimise it to convergence when the broker hangs up, and write the map.
fn serve(cfg: &MapConfig, rx: &mpsc::Receiver<Event>, stats: &Mutex<Shared>) {
    stats.lock().expect("map lock").stats.nice = lower_priority(cfg.nice);
    let mut g = PoseGraph::new(cfg.graph.clone());
    let interval = Duration::from_secs_f64(cfg.interval_s.max(0.0));
    let mut wait = interval;
    let mut pending = false;
    let mut last = Instant::now();
    loop {
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(e) => pending |= apply(&mut g, e, stats),
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        while let Ok(e) = rx.try_recv() {
            pending |= apply(&mut g, e, stats);
        }
        if pending && last.elapsed() >= wait {
            let t = Instant::now();
            optimise(&mut g, stats, false);
            pending = false;
            last = Instant::now();
            wait = pause_after(interval, t.elapsed(), cfg.max_share);
        }
    }
    if g.is_empty() {
        return;
    }
    optimise(&mut g, stats, true);
    if let Some(dir) = &cfg.out {
        match write_map(dir, &g) {
            Ok(()) => tracing::info!(dir = %dir.display(), "trajectories and pose graph written"),
            Err(e) => tracing::error!(error = %e, "the map files were not written"),
        }
        if let Err(e) = write_map_mcap(&dir.join(MAP_MCAP), &g) {
            tracing::error!(error = %e, "the map's MCAP file was not written");
        }
    }
}

/// Write, per agent, `agent_<a>.tum` (optimised, in its group's frame) and
/// `agent_<a>_odometry.tum`, the same in KITTI format (`agent_<a>_kitti.txt`,
/// `agent_<a>_odometry_kitti.txt`), and `graph.g2o` and `frames.json` (each agent's
/// reference agent and transform).
pub fn write_map(dir: &Path, g: &PoseGraph) -> Result<(), GraphFileError> {
    let io = |source| GraphFileError::Io { path: dir.display().to_string(), source };
    std::fs::create_dir_all(dir).map_err(io)?;
    let stamps: BTreeMap<NodeId, (f64, Isometry3<f64>)> =
        g.nodes().map(|(id, n)| (id, (n.stamp, n.odometry))).collect();
    let mut frames = serde_json::Map::new();
    for agent in g.agents() {
        let traj = g.trajectory(agent);
        let optimised: Vec<_> = traj.iter().map(|(id, p)| (stamps[id].0, *p)).collect();
        let odometry: Vec<_> = traj.iter().map(|(id, _)| stamps[id]).collect();
        write_tum(&dir.join(format!("agent_{agent}.tum")), &optimised)?;
        write_tum(&dir.join(format!("agent_{agent}_odometry.tum")), &odometry)?;
        write_kitti(&dir.join(format!("agent_{agent}_kitti.txt")), &optimised)?;
        write_kitti(&dir.join(format!("agent_{agent}_odometry_kitti.txt")), &odometry)?;
        if let Some(f) = g.frame(agent) {
            let transform = findernet::cloud::poses::row_major(&f.transform);
            frames.insert(agent.to_string(), serde_json::json!({"reference": f.reference, "transform": transform}));
        }
    }
    std::fs::write(dir.join("graph.g2o"), g2o_text(g)).map_err(io)?;
    let json = serde_json::to_string_pretty(&serde_json::Value::Object(frames)).expect("frames serialise");
    std::fs::write(dir.join("frames.json"), json).map_err(io)
}

/// The map for Foxglove, beside the other map files.
pub const MAP_MCAP: &str = "map.mcap";
/// The keyframes' DEMs for Foxglove, beside the map.
pub const DEMS_MCAP: &str = "dems.mcap";

/// Write each agent's keyframes whose sequence number is a multiple of `every` as their DEM
/// decoded from the latent, a grey image (`/map/agent_<a>/dem`, `foxglove.RawImage`, heights
/// 0 to the model's maximum as 0-255, forward up) at the keyframe's stamp; returns the images
/// written. Keyframes that no longer decode or fit the model are skipped (the database check
/// counted them at start).
pub fn write_dem_images(
    path: &Path,
    stored: &[(u32, u64, Vec<u8>)],
    places: &crate::places::Places,
    every: usize,
) -> Result<usize, findernet::bag::BagError> {
    use findernet::bag::foxglove::FoxgloveWriter;
    let io = |source| findernet::bag::BagError::Io { path: path.display().to_string(), source };
    let mut w = FoxgloveWriter::new(std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?))?;
    let model = places.model();
    let max = model.config.dem.max_height.max(1e-3);
    let mut written = 0;
    for (agent, _, bytes) in stored.iter().filter(|(_, seq, _)| seq % every.max(1) as u64 == 0) {
        let Some(kf) = Keyframe::decode(bytes).ok().filter(|kf| places.fits(kf)) else { continue };
        let latent = kf.latent.dequantise();
        let dem = findernet::register::decode_dems(model, &[&latent]).remove(0);
        // Row 0 of the grid is the sensor's +x edge: forward is up in the image.
        let pixels: Vec<u8> = dem.data.iter().map(|h| (h / max * 255.0).clamp(0.0, 255.0) as u8).collect();
        w.mono8(
            &format!("/map/agent_{agent}/dem"),
            kf.stamp_ns,
            &format!("agent_{agent}_lidar"),
            dem.n as u32,
            &pixels,
        )?;
        written += 1;
    }
    w.finish()?;
    Ok(written)
}

/// Write the map as an MCAP file Foxglove opens (`findernet::bag::foxglove`): per agent its
/// pose at each keyframe over time (`/map/agent_<a>/pose`), its optimised trajectory
/// (`/map/agent_<a>/optimised`) in its group's frame (`group_<reference agent>`) and its
/// odometry (`/map/agent_<a>/odometry`, frame `agent_<a>_odometry`); the loops the last
/// optimisation used (`/map/loops`, green) and those it rejected (`/map/rejected_loops`,
/// red) as lines between the optimised keyframes, for loops within one group.
pub fn write_map_mcap(path: &Path, g: &PoseGraph) -> Result<(), findernet::bag::BagError> {
    use findernet::bag::foxglove::FoxgloveWriter;
    let io = |source| findernet::bag::BagError::Io { path: path.display().to_string(), source };
    let file = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
    let mut w = FoxgloveWriter::new(file)?;
    let ns = |stamp: f64| (stamp.max(0.0) * 1e9).round() as u64;
    let group = |agent: u32| g.frame(agent).map_or(agent, |f| f.reference);
    let nodes: BTreeMap<NodeId, &Node> = g.nodes().collect();
    let mut last = 0;
    for agent in g.agents() {
        let frame = format!("group_{}", group(agent));
        let traj = g.trajectory(agent);
        let mut odometry = Vec::with_capacity(traj.len());
        for (id, pose) in &traj {
            let node = nodes[id];
            w.pose(&format!("/map/agent_{agent}/pose"), ns(node.stamp), &frame, pose)?;
            odometry.push(node.odometry);
            last = last.max(ns(node.stamp));
        }
        let poses: Vec<Isometry3<f64>> = traj.iter().map(|(_, p)| *p).collect();
        w.path(&format!("/map/agent_{agent}/optimised"), last, &frame, &poses)?;
        w.path(&format!("/map/agent_{agent}/odometry"), last, &format!("agent_{agent}_odometry"), &odometry)?;
    }
    for (accepted, topic, rgba) in
        [(true, "/map/loops", [0.1, 0.9, 0.2, 1.0]), (false, "/map/rejected_loops", [0.9, 0.1, 0.1, 1.0])]
    {
        let mut by_group: BTreeMap<u32, Vec<_>> = BTreeMap::new();
        for (l, _) in g.loops().filter(|(_, used)| *used == accepted) {
            if group(l.query.agent) != group(l.matched.agent) {
                continue;
            }
            if let (Some(a), Some(b)) = (g.pose(l.query), g.pose(l.matched)) {
                by_group
                    .entry(group(l.query.agent))
                    .or_default()
                    .push((a.translation.vector.into(), b.translation.vector.into()));
            }
        }
        for (reference, segments) in by_group {
            w.segments(topic, last, &format!("group_{reference}"), &segments, rgba)?;
        }
    }
    w.finish().map(drop)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Updates take at most their share of the time: a slow update is followed by a pause
    /// four times as long at a share of 0.2, a fast one by the interval, and a share of 1
    /// leaves the interval alone.
    #[test]
    fn a_slow_update_waits_in_proportion() {
        let (interval, ms) = (Duration::from_secs(1), Duration::from_millis);
        assert_eq!(pause_after(interval, ms(800), 0.2), ms(3200));
        assert_eq!(pause_after(interval, ms(100), 0.2), interval);
        assert_eq!(pause_after(interval, ms(800), 1.0), interval);
        assert_eq!(pause_after(interval, ms(800), 0.5), interval);
        assert_eq!(pause_after(interval, ms(1500), 0.5), ms(1500));
    }

    /// The map's thread runs at the nice value of its settings, and only it: the thread
    /// that started it keeps its own. (That the shared thread pool is made at the broker's
    /// priority is not checked here: another test may have made it first.)
    #[test]
    fn the_map_thread_runs_at_its_nice_value() {
        let me = Some(rustix::thread::gettid());
        let before = rustix::process::getpriority_process(me).unwrap();
        let mut map = SwarmMap::start(MapConfig { nice: 7, ..MapConfig::default() });
        let got = map.finish().nice;
        // Without privilege a thread cannot take a nice value below the one it has.
        assert!(got == 7 || (before > 7 && got == before), "map thread at nice {got}, the test at {before}");
        assert_eq!(rustix::process::getpriority_process(me).unwrap(), before);
    }
}
