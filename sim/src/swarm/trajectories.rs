//! The swarm's trajectories against the ground truth: each agent's drifting odometry, the
//! broker's optimised trajectory (the TUM files of its map), and the same stored graph
//! optimised without the loops between agents (what each robot reaches alone).
//!
//! ATE is the aligned RMSE ([`findernet::graph::ate`], as `evo_ape --align`). The common
//! frame is scored by [`frame_error`]: the rigid motion that best aligns an agent's
//! optimised trajectory to its truth, relative to the one of its reference agent.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use findernet::chart::{Chart, Panel, Series};
use findernet::dataset::Sequence;
use findernet::graph::ate::{ate_rmse, frame_error};
use findernet::graph::io::{parse_tum, write_kitti, write_tum};
use findernet::graph::{GraphConfig, Loop, NodeId, PoseGraph};
use findernet::register::se3::errors;
use findernet_broker::db::PlaceDb;
use findernet_broker::map::{loop_of, node_of};
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use super::report::AgentFile;

/// One agent's trajectory before and after the pose graph.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryScore {
    /// Agent.
    pub agent: u32,
    /// Keyframes in its trajectory.
    pub keyframes: usize,
    /// The agent whose frame it was optimised in.
    pub reference: u32,
    /// ATE of its odometry (m).
    pub ate_odometry_m: f64,
    /// ATE of the broker's optimised trajectory (m).
    pub ate_optimised_m: f64,
    /// ATE of the graph optimised with its own loops only (m).
    pub ate_own_loops_m: f64,
    /// `1 - ate_optimised / ate_odometry`.
    pub ate_reduction: f64,
    /// Error of its frame in its reference agent's frame ([`frame_error`]), as the RMS
    /// distance it moves the agent's keyframes (m; None for a reference agent).
    pub frame_te_m: Option<f64>,
    /// The same, rotation (degrees).
    pub frame_re_deg: Option<f64>,
}

/// One agent's trajectory scores as a line of text.
pub fn line(t: &TrajectoryScore) -> String {
    let frame = match (t.frame_te_m, t.frame_re_deg) {
        (Some(te), Some(re)) => format!(", in agent {}'s frame within {te:.2} m / {re:.2} deg", t.reference),
        _ => format!(", frame of reference {}", t.reference),
    };
    format!(
        "agent {} trajectory ({} keyframes): ATE odometry {:.2} m, optimised {:.2} m ({:.0} % lower), own loops only {:.2} m{frame}",
        t.agent,
        t.keyframes,
        t.ate_odometry_m,
        t.ate_optimised_m,
        100.0 * t.ate_reduction,
        t.ate_own_loops_m
    )
}

/// The frame of a stamp in a sequence's `times.txt` (within a millisecond).
fn frame_at(times: &[f64], stamp: f64) -> Option<usize> {
    let k = times.partition_point(|t| *t < stamp - 1e-3);
    (k < times.len() && (times[k] - stamp).abs() <= 1e-3).then_some(k)
}

/// An agent's poses in a TUM file, each with its true pose.
fn tum_with_truth(path: &Path, seq: &Sequence) -> Result<Vec<(Isometry3<f64>, Isometry3<f64>)>> {
    let text = std::fs::read_to_string(path).with_context(|| path.display().to_string())?;
    let (times, truth) = (seq.times.as_deref().unwrap_or_default(), seq.poses.as_deref().unwrap_or_default());
    let poses = parse_tum(&path.display().to_string(), &text)?;
    poses
        .into_iter()
        .map(|(stamp, p)| {
            let f =
                frame_at(times, stamp).with_context(|| format!("{}: stamp {stamp} is no scan's", path.display()))?;
            Ok((p, *truth.get(f).context("no true pose")?))
        })
        .collect()
}

/// Write `agent_<a>_truth.tum` and `agent_<a>_truth_kitti.txt` beside each agent's map
/// trajectory: the true poses at its keyframes' stamps, for
/// `evo_ape tum agent_0_truth.tum agent_0.tum --align` (or `evo_ape kitti`).
pub fn write_truth(map: &Path, datasets: &[std::path::PathBuf], agents: &[AgentFile]) -> Result<()> {
    for a in agents {
        let seq = Sequence::open(&datasets[a.agent as usize])?;
        let path = map.join(format!("agent_{}.tum", a.agent));
        let text = std::fs::read_to_string(&path).with_context(|| path.display().to_string())?;
        let stamps: Vec<f64> = parse_tum(&path.display().to_string(), &text)?.into_iter().map(|(t, _)| t).collect();
        let pairs = tum_with_truth(&path, &seq)?;
        let truth: Vec<(f64, Isometry3<f64>)> = stamps.into_iter().zip(pairs.into_iter().map(|(_, t)| t)).collect();
        write_tum(&map.join(format!("agent_{}_truth.tum", a.agent)), &truth)?;
        write_kitti(&map.join(format!("agent_{}_truth_kitti.txt", a.agent)), &truth)?;
    }
    Ok(())
}

/// The stored graph, each stored loop passed through `edit` (None: left out), optimised.
fn offline_graph(
    stored: &StoredGraph,
    cfg: &GraphConfig,
    edit: &mut dyn FnMut(Loop) -> Option<Loop>,
) -> Result<PoseGraph> {
    let mut g = PoseGraph::new(cfg.clone());
    for (id, node) in &stored.nodes {
        g.add_node(*id, *node)?;
    }
    for l in stored.loops.iter().filter_map(|l| edit(*l)) {
        // A loop to a keyframe without odometry has no place in the graph.
        let _ = g.add_loop(l);
    }
    tracing::info!(held = g.loops().count(), thinned = g.thinned(), "loops in the graph");
    g.optimise()?;
    Ok(g)
}

/// What the place database holds of the graph: keyframes with odometry, and loops.
pub struct StoredGraph {
    nodes: Vec<(NodeId, findernet::graph::Node)>,
    loops: Vec<Loop>,
}

impl StoredGraph {
    /// Read the database at `db` once.
    pub fn read(db: &Path) -> Result<Self> {
        let db = PlaceDb::open(db)?;
        let decoded = db.keyframes()?.into_iter().filter_map(|(_, _, b)| findernet::codec::Keyframe::decode(&b).ok());
        let nodes = decoded.filter_map(|kf| node_of(&kf)).collect();
        let replies = db.loops()?.into_iter().filter_map(|b| findernet::codec::LoopReply::decode(&b).ok());
        Ok(Self { nodes, loops: replies.map(|r| loop_of(&r)).collect() })
    }

    /// The odometry of `agent`'s keyframes as stored (full precision, unlike the TUM files).
    fn odometry(&self, agent: u32) -> Vec<(NodeId, Isometry3<f64>)> {
        self.nodes.iter().filter(|(id, _)| id.agent == agent).map(|(id, n)| (*id, n.odometry)).collect()
    }
}

fn aligned(pairs: &[(Isometry3<f64>, Isometry3<f64>)]) -> f64 {
    let (est, truth): (Vec<_>, Vec<_>) = pairs.iter().copied().unzip();
    ate_rmse(&est, &truth, true).unwrap_or(f64::NAN)
}

/// How far a frame error `e` moves the keyframes at `poses` (RMS, m): its translation where
/// the agent flies, not at the world's origin, which may be hundreds of metres away.
fn displacement(e: &Isometry3<f64>, poses: &[Isometry3<f64>]) -> f64 {
    let moved = |p: &Isometry3<f64>| e.transform_point(&p.translation.vector.into()).coords - p.translation.vector;
    let sq: f64 = poses.iter().map(|p| moved(p).norm_squared()).sum();
    (sq / poses.len().max(1) as f64).sqrt()
}

/// Score every agent's trajectories. `map` is the broker's map folder.
pub fn score(
    map: &Path,
    stored: &StoredGraph,
    datasets: &[std::path::PathBuf],
    agents: &[AgentFile],
) -> Result<Vec<TrajectoryScore>> {
    let frames: BTreeMap<String, serde_json::Value> = {
        let p = map.join("frames.json");
        serde_json::from_str(&std::fs::read_to_string(&p).with_context(|| p.display().to_string())?)?
    };
    let own = offline_graph(stored, &GraphConfig::default(), &mut |l| (l.query.agent == l.matched.agent).then_some(l))?;
    let seqs = open_all(datasets)?;
    let mut runs = Vec::new();
    for a in agents {
        let seq = &seqs[a.agent as usize];
        let reference =
            frames.get(&a.agent.to_string()).and_then(|f| f["reference"].as_u64()).unwrap_or(a.agent.into());
        runs.push(AgentRun {
            agent: a.agent,
            reference: reference as u32,
            odometry: with_truth(&stored.odometry(a.agent), seq, a),
            optimised: tum_with_truth(&map.join(format!("agent_{}.tum", a.agent)), seq)?,
            own_loops: with_truth(&own.trajectory(a.agent), seq, a),
        });
    }
    Ok(scores_of(runs))
}

/// Optimise the graph a run stored (its place database) with the settings `cfg`, and score
/// it as [`score`] scores the broker's map: for choosing the graph's settings on the
/// development world without flying the swarm again. With `out`, the map files go there
/// (as the broker writes them, with the truth beside them).
pub fn rescore(
    stored: &StoredGraph,
    cfg: &GraphConfig,
    datasets: &[std::path::PathBuf],
    agents: &[AgentFile],
    out: Option<&Path>,
) -> Result<Vec<TrajectoryScore>> {
    let all = offline_graph(stored, cfg, &mut Some)?;
    if let Some(dir) = out {
        findernet_broker::map::write_map(dir, &all)?;
        write_truth(dir, datasets, agents)?;
    }
    let own = offline_graph(stored, cfg, &mut |l| (l.query.agent == l.matched.agent).then_some(l))?;
    let seqs = open_all(datasets)?;
    let mut runs = Vec::new();
    for a in agents {
        let seq = &seqs[a.agent as usize];
        runs.push(AgentRun {
            agent: a.agent,
            reference: all.frame(a.agent).map_or(a.agent, |f| f.reference),
            odometry: with_truth(&stored.odometry(a.agent), seq, a),
            optimised: with_truth(&all.trajectory(a.agent), seq, a),
            own_loops: with_truth(&own.trajectory(a.agent), seq, a),
        });
    }
    Ok(scores_of(runs))
}

fn open_all(datasets: &[std::path::PathBuf]) -> Result<Vec<Sequence>> {
    datasets.iter().map(|d| Sequence::open(d).with_context(|| d.display().to_string())).collect()
}

/// Keyframe poses of an agent, each with its true pose.
fn with_truth(
    poses: &[(NodeId, Isometry3<f64>)],
    seq: &Sequence,
    a: &AgentFile,
) -> Vec<(Isometry3<f64>, Isometry3<f64>)> {
    let truth = seq.poses.as_deref().unwrap_or_default();
    poses
        .iter()
        .filter_map(|(NodeId { seq: s, .. }, p)| Some((*p, *truth.get(*a.keyframe_frames.get(*s as usize)?)?)))
        .collect()
}

/// One agent's trajectories, each pose with its true pose.
struct AgentRun {
    agent: u32,
    reference: u32,
    odometry: Vec<(Isometry3<f64>, Isometry3<f64>)>,
    optimised: Vec<(Isometry3<f64>, Isometry3<f64>)>,
    own_loops: Vec<(Isometry3<f64>, Isometry3<f64>)>,
}

/// ATE of each agent's trajectories, and each agent's frame against its reference agent's.
fn scores_of(runs: Vec<AgentRun>) -> Vec<TrajectoryScore> {
    let mut optimised = BTreeMap::new();
    let mut out = Vec::new();
    for r in runs {
        let (ate_odometry_m, ate_optimised_m) = (aligned(&r.odometry), aligned(&r.optimised));
        optimised.insert(r.agent, r.optimised);
        out.push(TrajectoryScore {
            agent: r.agent,
            keyframes: r.odometry.len(),
            reference: r.reference,
            ate_odometry_m,
            ate_optimised_m,
            ate_own_loops_m: aligned(&r.own_loops),
            ate_reduction: 1.0 - ate_optimised_m / ate_odometry_m,
            frame_te_m: None,
            frame_re_deg: None,
        });
    }
    for s in &mut out {
        if s.reference == s.agent {
            continue;
        }
        let (Some(me), Some(r)) = (optimised.get(&s.agent), optimised.get(&s.reference)) else { continue };
        let split = |t: &[(Isometry3<f64>, Isometry3<f64>)]| -> (Vec<_>, Vec<_>) { t.iter().copied().unzip() };
        let ((me_est, me_truth), (r_est, r_truth)) = (split(me), split(r));
        if let Some(e) = frame_error((&r_est, &r_truth), (&me_est, &me_truth)) {
            let (_, _, re) = errors(&e, &Isometry3::identity());
            (s.frame_te_m, s.frame_re_deg) = (Some(displacement(&e, &me_truth)), Some(re));
        }
    }
    out
}

/// The stored graph with one loop in `every` made wrong, against the same graph as stored.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct WrongLoopScore {
    /// Loops in the graph.
    pub loops: usize,
    /// Of them, made wrong: the transform moved 10-30 m in plan and turned up to 20 degrees,
    /// as a registration of two look-alike places would report it.
    pub injected: usize,
    /// Loops the consistency check left out.
    pub rejected: usize,
    /// Of those, injected ones.
    pub rejected_injected: usize,
    /// `rejected_injected / rejected`.
    pub precision: f64,
    /// `rejected_injected / injected`.
    pub recall: f64,
    /// Mean ATE over the agents, the graph as stored (m).
    pub ate_clean_m: f64,
    /// The same with the wrong loops (m).
    pub ate_with_wrong_m: f64,
}

/// Optimise the stored graph as it is and with one loop in `every` made wrong (seeded), and
/// score the rejection and the trajectories. `truth(id)` is a keyframe's true pose.
pub fn wrong_loop_check(
    stored: &StoredGraph,
    every: usize,
    truth: &dyn Fn(NodeId) -> Option<Isometry3<f64>>,
) -> Result<WrongLoopScore> {
    use rand::{Rng, SeedableRng};
    let cfg = GraphConfig::default();
    let clean = offline_graph(stored, &cfg, &mut Some)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(16);
    let (mut n, mut wrong) = (0usize, Vec::new());
    let dirty = offline_graph(stored, &cfg, &mut |mut l| {
        if n % every.max(1) == every.max(1) / 2 {
            let (dist, dir) =
                (rng.random_range(10.0..30.0), rng.random_range(-std::f64::consts::PI..std::f64::consts::PI));
            let off = Isometry3::new(
                nalgebra::Vector3::new(dist * dir.cos(), dist * dir.sin(), 0.0),
                nalgebra::Vector3::z() * rng.random_range(-0.35..0.35),
            );
            l.transform *= off;
            wrong.push((l.query, l.matched));
        }
        n += 1;
        Some(l)
    })?;
    // Loops by their keyframes: the graph leaves out loops that repeat one it holds, so its
    // list is not the stored one.
    let rejected: Vec<_> = dirty.loops().filter(|(_, used)| !used).map(|(l, _)| (l.query, l.matched)).collect();
    let hit = rejected.iter().filter(|k| wrong.contains(k)).count();
    let mean_ate = |g: &PoseGraph| {
        let ates: Vec<f64> = g
            .agents()
            .into_iter()
            .map(|a| {
                let pairs: Vec<_> = g.trajectory(a).into_iter().filter_map(|(id, p)| Some((p, truth(id)?))).collect();
                aligned(&pairs)
            })
            .collect();
        ates.iter().sum::<f64>() / ates.len().max(1) as f64
    };
    Ok(WrongLoopScore {
        loops: n,
        injected: wrong.len(),
        rejected: rejected.len(),
        rejected_injected: hit,
        precision: hit as f64 / rejected.len().max(1) as f64,
        recall: hit as f64 / wrong.len().max(1) as f64,
        ate_clean_m: mean_ate(&clean),
        ate_with_wrong_m: mean_ate(&dirty),
    })
}

/// Trajectories before (odometry) and after (the broker's map), over the truth in grey,
/// from the map's TUM files: one panel each, one metre as long on both axes.
pub fn svg(
    map: &Path,
    datasets: &[std::path::PathBuf],
    agents: &[AgentFile],
    scores: &[TrajectoryScore],
) -> Result<String> {
    let mut panels = Vec::new();
    for (title, suffix) in [("odometry", "_odometry"), ("optimised (the broker's pose graph)", "")] {
        let mut series = Vec::new();
        for a in agents {
            let seq = Sequence::open(&datasets[a.agent as usize])?;
            let pairs = tum_with_truth(&map.join(format!("agent_{}{suffix}.tum", a.agent)), &seq)?;
            let xy = |p: &Isometry3<f64>| (p.translation.x, p.translation.y);
            let named = agents.len() <= findernet::chart::LEGEND_MAX;
            let name = |what: &str| if named { format!("{what} {}", a.agent) } else { String::new() };
            series.push(Series::new(name("truth"), pairs.iter().map(|(_, t)| xy(t)).collect()).coloured("#bbbbbb"));
            let colour = findernet::chart::colour(a.agent as usize);
            series.push(Series::new(name("agent"), pairs.iter().map(|(p, _)| xy(p)).collect()).coloured(&colour));
        }
        let ates: Vec<String> = scores
            .iter()
            .map(|s| format!("{:.2}", if suffix.is_empty() { s.ate_optimised_m } else { s.ate_odometry_m }))
            .collect();
        panels.push(Panel {
            title: format!("{title}: ATE per agent {} m", ates.join(" / ")),
            x_label: "x (m)".into(),
            y_label: "y (m)".into(),
            equal_aspect: true,
            series,
            ..Panel::default()
        });
    }
    Ok(Chart::new(800.0, 700.0, panels).svg())
}
