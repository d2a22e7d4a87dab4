//! The multi-agent service with real processes: a broker and agents over iceoryx2, on real
//! KITTI scans (two places, each seen by two agents).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use findernet::cloud::poses::{read_kitti_calib_tr, read_kitti_poses, relative_velo};
use findernet::register::se3::errors;
use findernet_sim::procs::Proc;

use crate::util::{bin, real_data};

/// A KITTI-layout folder holding the given KITTI 00 sample scans, in order.
pub(crate) fn dataset(dir: &Path, frames: &[usize]) -> PathBuf {
    let velo = dir.join("velodyne");
    std::fs::create_dir_all(&velo).unwrap();
    for (k, f) in frames.iter().enumerate() {
        let src = real_data().join(format!("kitti00_samples/{f:06}.bin"));
        std::fs::copy(src, velo.join(format!("{k:06}.bin"))).unwrap();
    }
    dir.to_path_buf()
}

/// A broker process (the orchestrator's harness), stopped when dropped.
pub(crate) struct Broker {
    pub(crate) proc: Proc,
}

impl Broker {
    /// Start a broker on `dir/places.redb` and wait for its ready line.
    pub(crate) fn start(dir: &Path, prefix: &str) -> Self {
        Self::start_with(dir, None, &["--prefix", prefix])
    }

    /// Start a broker on `dir/places.redb` with `args` (in network namespace `ns` if
    /// given), its counters in `dir/broker.json` every 0.2 s, and wait for its ready line.
    pub(crate) fn start_with(dir: &Path, ns: Option<&str>, args: &[&str]) -> Self {
        let mut all: Vec<String> = args.iter().map(|a| a.to_string()).collect();
        for a in ["--db", path(&dir.join("places.redb")), "--stats", path(&dir.join("broker.json")), "--tick", "0.2"] {
            all.push(a.to_owned());
        }
        let log = dir.join("broker.log");
        let mut proc = Proc::spawn_in(ns, "broker", &bin("findernet-broker"), &all, &log, true).unwrap();
        if let Err(e) = proc.ready_line(&log) {
            panic!("{e}: {}", std::fs::read_to_string(&log).unwrap_or_default());
        }
        Self { proc }
    }

    /// Stop it (SIGTERM) and return its final counters.
    pub(crate) fn stop(mut self, dir: &Path) -> serde_json::Value {
        let status = self.proc.stop(Duration::from_secs(20)).unwrap();
        assert!(status.success(), "broker exit status {status} (killed: it ignored SIGTERM for 20 s)");
        serde_json::from_str(&std::fs::read_to_string(dir.join("broker.json")).unwrap()).unwrap()
    }
}

/// A path as a flag value.
pub(crate) fn path(p: &Path) -> &str {
    p.to_str().expect("test paths are UTF-8")
}

/// Start agent `id` replaying `data` with `args` (in network namespace `ns` if given), its
/// log in `dir/agent<id>.log` and its stats in `dir/agent<id>.json`.
pub(crate) fn spawn_agent(dir: &Path, ns: Option<&str>, id: u32, data: &Path, args: &[&str]) -> Proc {
    let stats = dir.join(format!("agent{id}.json"));
    let mut all: Vec<String> = ["--agent", &id.to_string(), "--replay", path(data), "--stats", path(&stats)]
        .iter()
        .map(|a| a.to_string())
        .collect();
    all.extend(args.iter().map(|a| a.to_string()));
    let log = dir.join(format!("agent{id}.log"));
    Proc::spawn_in(ns, &format!("agent {id}"), &bin("findernet-agent"), &all, &log, false).unwrap()
}

/// Start an agent on shared memory; it listens `linger` seconds for replies after its last
/// keyframe.
pub(crate) fn start_agent(dir: &Path, id: u32, data: &Path, prefix: &str, linger: &str, extra: &[&str]) -> Proc {
    let mut args = vec!["--prefix", prefix, "--rate", "5", "--linger", linger];
    args.extend(extra);
    spawn_agent(dir, None, id, data, &args)
}

/// Wait for an agent to end and return its stats.
pub(crate) fn finish_agent(dir: &Path, id: u32, mut agent: Proc) -> serde_json::Value {
    let status = agent.child.wait().unwrap();
    let log = std::fs::read_to_string(dir.join(format!("agent{id}.log"))).unwrap_or_default();
    assert!(status.success(), "agent {id}: {log}");
    serde_json::from_str(&std::fs::read_to_string(dir.join(format!("agent{id}.json"))).unwrap()).unwrap()
}

/// Run an agent to its end.
fn agent(dir: &Path, id: u32, data: &Path, prefix: &str, linger: &str, extra: &[&str]) -> serde_json::Value {
    finish_agent(dir, id, start_agent(dir, id, data, prefix, linger, extra))
}

/// Wait until the broker's stats file reports `n` stored keyframes.
pub(crate) fn wait_stored(dir: &Path, n: u64) {
    let start = Instant::now();
    loop {
        let stored = std::fs::read_to_string(dir.join("broker.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|v| v["stored"].as_u64());
        if stored >= Some(n) {
            return;
        }
        assert!(start.elapsed() < Duration::from_secs(60), "the broker stored {stored:?} of {n} keyframes");
        std::thread::sleep(Duration::from_millis(100));
    }
}

pub(crate) fn truth(i: usize, j: usize) -> nalgebra::Isometry3<f64> {
    let root = real_data();
    let poses = read_kitti_poses(&root.join("kitti_poses/00.txt")).unwrap().poses;
    let tr = read_kitti_calib_tr(&root.join("kitti_calib/Tr_velo_to_cam.txt"), Some(0)).unwrap();
    relative_velo(&poses[i], &poses[j], &tr)
}

/// Agent 0 sees KITTI 00 frames 94 and 198, agent 1 then sees 95 and 199: the broker
/// stores all four, finds both loops between the agents, and both agents receive replies
/// whose poses are within 0.3 m and 1 degree of the ground truth. Damaged messages injected
/// first are rejected with a counted reason while the broker keeps serving.
#[test]
fn two_agents_find_their_loops_and_bad_messages_are_counted() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let prefix = format!("fnit_{}_", std::process::id());
    let (a0, a1) = (dataset(&d.join("a0"), &[94, 198]), dataset(&d.join("a1"), &[95, 199]));
    std::fs::write(d.join("garbage.bin"), b"this is not a keyframe at all").unwrap();
    let broker = Broker::start(d, &prefix);
    // Agent 0 keeps listening while agent 1 revisits its places.
    let first = start_agent(d, 0, &a0, &prefix, "8", &["--inject", d.join("garbage.bin").to_str().unwrap()]);
    wait_stored(d, 2);
    let s1 = agent(d, 1, &a1, &prefix, "3", &[]);
    let s0 = finish_agent(d, 0, first);
    let b = broker.stop(d);
    assert_eq!(s0["published"], 2);
    assert_eq!(s1["published"], 2);
    assert_eq!(b["stored"], 4, "broker stats {b}");
    assert_eq!(b["rejected"]["bad_magic"], 1, "broker stats {b}");
    assert_eq!(b["loops"], 2, "broker stats {b}");
    // Agent 1 queried: each reply maps the matched scan (agent 0's) into its own frame.
    let replies = s1["replies"].as_array().unwrap();
    assert_eq!(replies.len(), 2, "{s1}");
    for r in replies {
        let (q, m) = (r["query"][1].as_u64().unwrap() as usize, r["matched"][1].as_u64().unwrap() as usize);
        assert_eq!((r["query"][0].as_u64(), r["matched"][0].as_u64()), (Some(1), Some(0)));
        let frames = |k: usize, list: [usize; 2]| list[k];
        let (fq, fm) = (frames(q, [95, 199]), frames(m, [94, 198]));
        assert_eq!(fm + 1, fq, "matched the other place: {r}");
        let t: Vec<f64> = r["transform"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        let est = findernet::cloud::poses::isometry_from_row_major(&t[..12]).unwrap();
        let (te, _, re) = errors(&est, &truth(fq, fm));
        assert!(te <= 0.3 && re <= 1.0, "{fq} -> {fm}: TE {te:.3} m, RE {re:.3} deg");
        assert!(r["latency_ms"].as_f64().is_some_and(|l| l > 0.0), "{r}");
    }
    // Agent 0 is the other side of both loops and is told too.
    assert_eq!(s0["replies"].as_array().unwrap().len(), 2, "{s0}");
}

/// The database outlives the broker: a restarted broker reloads every stored keyframe and
/// finds a loop with a keyframe stored before the restart.
#[test]
fn restarted_broker_reloads_its_places() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let prefix = format!("fnrs_{}_", std::process::id());
    let (a0, a1) = (dataset(&d.join("a0"), &[94]), dataset(&d.join("a1"), &[95]));
    let broker = Broker::start(d, &prefix);
    agent(d, 0, &a0, &prefix, "0.5", &[]);
    assert_eq!(broker.stop(d)["stored"], 1);
    let broker = Broker::start(d, &prefix);
    let s1 = agent(d, 1, &a1, &prefix, "3", &[]);
    let b = broker.stop(d);
    // The restarted broker checked and re-indexed the keyframe stored before the restart,
    // then indexed the new one or merged it into that place (they are a metre apart).
    assert_eq!(b["db_check"]["keyframes"], 1, "{b}");
    assert_eq!(b["db_check"]["damaged_keyframes"], 0, "{b}");
    assert_eq!(b["places"].as_u64().unwrap() + b["merged"].as_u64().unwrap(), 2, "{b}");
    assert_eq!(s1["replies"].as_array().unwrap().len(), 1, "{s1}");
}

/// A KITTI-layout folder of KITTI 00 sample scans with their true LiDAR poses as the
/// agent's odometry (`odometry.txt`).
fn dataset_with_odometry(dir: &Path, frames: &[usize]) -> PathBuf {
    let root = real_data();
    let cam = read_kitti_poses(&root.join("kitti_poses/00.txt")).unwrap().poses;
    let tr = read_kitti_calib_tr(&root.join("kitti_calib/Tr_velo_to_cam.txt"), Some(0)).unwrap();
    let velo = findernet::cloud::velo_poses_from_cam(&frames.iter().map(|f| cam[*f]).collect::<Vec<_>>(), &tr);
    let data = dataset(dir, frames);
    findernet::cloud::write_kitti_poses(&data.join("odometry.txt"), &velo, None).unwrap();
    data
}

/// The pose graph is durable: agent 0 (KITTI 00 frames 94 and 198, with odometry) is
/// stored, the broker is killed (SIGKILL) and restarted, and agent 1 (frames 95 and 199) finds its
/// loops to them, and a pose update in agent 0's frame. The map the restarted broker writes
/// holds all four keyframes, odometry edges of both agents, the two loops and one anchor:
/// agent 1 is placed in agent 0's frame where the truth has it.
#[test]
fn the_pose_graph_survives_a_broker_restart() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let prefix = format!("fnpg_{}_", std::process::id());
    let (a0, a1) = (dataset_with_odometry(&d.join("a0"), &[94, 198]), dataset_with_odometry(&d.join("a1"), &[95, 199]));
    let map = d.join("map");
    let mut broker = Broker::start_with(d, None, &["--prefix", &prefix, "--map-out", path(&map)]);
    agent(d, 0, &a0, &prefix, "0.5", &[]);
    // Killed without warning: no map file is written, only the database holds the graph.
    broker.proc.kill().unwrap();
    assert!(!map.join("graph.g2o").exists());
    let broker = Broker::start_with(d, None, &["--prefix", &prefix, "--map-out", path(&map)]);
    let s1 = agent(d, 1, &a1, &prefix, "4", &[]);
    let b = broker.stop(d);
    assert_eq!(s1["replies"].as_array().unwrap().len(), 2, "{s1}");
    // The map optimised while agent 1 listened and told it its pose in agent 0's frame.
    assert!(s1["pose_updates"].as_u64().unwrap() >= 1, "{s1}");
    assert_eq!(s1["latest_pose"]["reference"], 0, "{s1}");
    assert_eq!((b["map"]["nodes"].as_u64(), b["map"]["loops"].as_u64()), (Some(4), Some(2)), "{b}");
    assert_eq!(b["map"]["accepted_loops"], 2, "{b}");
    let g2o = std::fs::read_to_string(map.join("graph.g2o")).unwrap();
    let g = findernet::graph::io::parse_g2o("graph.g2o", &g2o).unwrap();
    assert_eq!((g.vertices.len(), g.edges.len(), g.fixed.len()), (4, 4, 1), "{g2o}");
    // Agent 1's first keyframe (frame 95) relative to agent 0's (frame 94), as optimised.
    let tum = |a: u32| {
        let p = map.join(format!("agent_{a}.tum"));
        findernet::graph::io::parse_tum("tum", &std::fs::read_to_string(p).unwrap()).unwrap()
    };
    let (t0, t1) = (tum(0), tum(1));
    assert_eq!((t0.len(), t1.len()), (2, 2));
    let (te, _, re) = errors(&(t0[0].1.inverse() * t1[0].1), &truth(94, 95));
    assert!(te < 0.3 && re < 1.0, "agent 1 placed {te} m / {re} deg off");
    // The same map for Foxglove: both agents' poses in agent 0's group, the two loops as lines.
    let mcap = std::fs::File::open(map.join("map.mcap")).unwrap();
    let msgs: Vec<_> = findernet::bag::BagReader::new(mcap, "map.mcap").map(|m| m.unwrap()).collect();
    let on = |t: &str| msgs.iter().filter(|m| m.channel.topic == t).collect::<Vec<_>>();
    assert_eq!((on("/map/agent_0/pose").len(), on("/map/agent_1/pose").len()), (2, 2));
    let loops: serde_json::Value = serde_json::from_slice(&on("/map/loops")[0].data).unwrap();
    assert_eq!(on("/map/loops")[0].channel.schema, "foxglove.SceneUpdate");
    assert_eq!(loops["entities"][0]["frame_id"], "group_0");
    assert_eq!(loops["entities"][0]["lines"][0]["points"].as_array().unwrap().len(), 4, "{loops}");
}

/// Signals that ask for no stop (SIGCONT, SIGTSTP, SIGUSR1: a shell's job control, a
/// profiler, a user) end the broker's waits early but do not stop it: it keeps serving, and
/// SIGTERM still stops it cleanly.
#[test]
fn harmless_signals_do_not_stop_the_broker() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let prefix = format!("fnsg_{}_", std::process::id());
    let data = dataset(&d.join("a0"), &[94]);
    let mut broker = Broker::start(d, &prefix);
    let pid = broker.proc.child.id().to_string();
    for _ in 0..3 {
        for signal in ["-CONT", "-TSTP", "-USR1"] {
            Command::new("kill").args([signal, &pid]).status().unwrap();
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    assert!(broker.proc.running(), "a harmless signal stopped the broker");
    let s = agent(d, 0, &data, &prefix, "0.5", &[]);
    assert_eq!(s["acknowledged"]["stored"], 1, "{s}");
    assert_eq!(broker.stop(d)["stored"], 1);
}

/// `findernet-sim swarm` end to end on a short flight of five quadrotors (more than the four
/// routes a world once had): every published keyframe is stored, none is lost, and the
/// report has every key the issue asks for, with one trajectory per agent.
#[test]
fn short_swarm_reports_every_figure() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("swarm");
    let bin_dir = bin("findernet-agent").parent().unwrap().to_path_buf();
    let s = crate::util::run_ok(
        "findernet-sim",
        &[
            "swarm",
            "--agents",
            "5",
            "--duration",
            "3",
            "--rate",
            "2",
            "--out",
            out.to_str().unwrap(),
            "--bin-dir",
            bin_dir.to_str().unwrap(),
            "--json",
        ],
    );
    let r: serde_json::Value = serde_json::from_str(&s).unwrap();
    for key in [
        "bytes_per_keyframe",
        "raw_bytes_per_scan",
        "ratio",
        "loops_found",
        "loop_precision",
        "loop_recall",
        "te_median_m",
        "re_median_deg",
        "latency_p50_ms",
        "latency_p99_ms",
        "keyframes_published",
        "keyframes_stored",
        "keyframes_made",
        "keyframes_refused",
        "messages_rejected",
        "keyframes_lost",
    ] {
        assert!(r.get(key).is_some(), "report without {key}: {r}");
    }
    // 6 keyframes offered per agent; a scan without ground in view (the benchmark world's
    // high flights) is skipped by its agent, never lost: every published one is stored.
    let published = r["keyframes_published"].as_u64().unwrap();
    assert!((10..=30).contains(&published), "{r}");
    assert_eq!(r["keyframes_stored"], published, "{r}");
    assert_eq!(r["keyframes_lost"], 0, "{r}");
    assert!(r["ratio"].as_f64().unwrap() > 100.0, "{r}");
    // Every acknowledged keyframe's latency, overall and per minute (a 3 s run has one
    // minute, holding every acknowledgement; a resend's counts too).
    let minutes = r["ack_latency_by_minute"].as_array().unwrap();
    assert_eq!(minutes.len(), 1, "{r}");
    let acknowledged = published - r["keyframes_unacknowledged"].as_u64().unwrap();
    assert!(minutes[0]["count"].as_u64().unwrap() >= acknowledged, "{r}");
    let (p50, p99) = (r["ack_latency_p50_ms"].as_f64().unwrap(), r["ack_latency_p99_ms"].as_f64().unwrap());
    assert!(p50 > 0.0 && p50 <= p99 && p99 < 10_000.0, "{r}");
    assert!(out.join("report.svg").is_file() && out.join("report.json").is_file());
    assert_eq!(r["processes"].as_object().unwrap().len(), 6, "five agents and the broker: {r}");
    // Each agent's trajectory is scored from the broker's map files (TUM for evo, g2o).
    let t = r["trajectories"].as_array().unwrap();
    assert_eq!(t.len(), 5, "{r}");
    for a in t {
        assert!(
            a["ate_odometry_m"].as_f64().unwrap().is_finite() && a["ate_optimised_m"].as_f64().unwrap().is_finite(),
            "{a}"
        );
    }
    for f in [
        "map/agent_0.tum",
        "map/agent_1_odometry.tum",
        "map/agent_1_truth.tum",
        "map/agent_0_kitti.txt",
        "map/agent_1_truth_kitti.txt",
        "map/graph.g2o",
        "trajectories.svg",
    ] {
        assert!(out.join(f).is_file(), "no {f}");
    }
    // `swarm-map` optimises the stored graph again with other settings, writes the map, and
    // scores the same keyframes against the same truth (the odometry's ATE is the run's).
    let remapped = dir.path().join("remapped");
    let s = crate::util::run_ok(
        "findernet-sim",
        &[
            "swarm-map",
            out.to_str().unwrap(),
            "--set",
            "odometry_scale_sigma = 0",
            "--out",
            remapped.to_str().unwrap(),
            "--json",
        ],
    );
    let again: Vec<serde_json::Value> = serde_json::from_str(&s).unwrap();
    assert_eq!(again.len(), 5, "{s}");
    for (a, b) in t.iter().zip(&again) {
        assert_eq!(a["keyframes"], b["keyframes"], "{s}");
        let (x, y) = (a["ate_odometry_m"].as_f64().unwrap(), b["ate_odometry_m"].as_f64().unwrap());
        assert!((x - y).abs() < 1e-9, "odometry ATE {x} in the run, {y} re-scored");
    }
    assert!(remapped.join("graph.g2o").is_file() && remapped.join("agent_1_truth.tum").is_file());
    let bad =
        crate::util::run_err("findernet-sim", &["swarm-map", out.to_str().unwrap(), "--set", "no_such_setting = 1"]);
    assert!(bad.contains("graph settings"), "{bad}");
}

/// Write `points` (x, y, z) as a KITTI .bin scan.
fn kitti_bin(path: &Path, points: impl Iterator<Item = [f32; 3]>) {
    let bytes: Vec<u8> = points.flat_map(|p| [p[0], p[1], p[2], 0.5]).flat_map(f32::to_le_bytes).collect();
    std::fs::write(path, bytes).unwrap();
}

/// An agent fed damaged scans (all NaN, all infinite, empty, truncated, far too large, no
/// ground below the sensor) skips each with a counted reason, keeps going, and publishes
/// the one good scan, which the broker stores.
#[test]
fn agent_skips_bad_scans_with_reasons() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let prefix = format!("fnbad_{}_", std::process::id());
    let velo = d.join("bad/velodyne");
    std::fs::create_dir_all(&velo).unwrap();
    let grid = |z: f32| (0..4000).map(move |k| [(k % 80) as f32 * 0.5 - 20.0, (k / 80) as f32 * 0.5 - 12.0, z]);
    kitti_bin(&velo.join("000000.bin"), grid(f32::NAN));
    kitti_bin(&velo.join("000001.bin"), grid(f32::INFINITY));
    kitti_bin(&velo.join("000002.bin"), std::iter::empty());
    std::fs::write(velo.join("000003.bin"), [0u8; 17]).unwrap();
    std::fs::File::create(velo.join("000004.bin")).unwrap().set_len(findernet::cloud::MAX_SCAN_BYTES + 16).unwrap();
    // A ceiling 4 m above the sensor and nothing below it.
    kitti_bin(&velo.join("000005.bin"), grid(4.0));
    std::fs::copy(real_data().join("kitti00_samples/000094.bin"), velo.join("000006.bin")).unwrap();
    let broker = Broker::start(d, &prefix);
    let s = agent(d, 0, &d.join("bad"), &prefix, "0.5", &[]);
    let b = broker.stop(d);
    let skipped = &s["skipped"];
    assert_eq!(skipped["too_few_points"], 3, "{s}");
    assert_eq!(skipped["truncated"], 1, "{s}");
    assert_eq!(skipped["too_large"], 1, "{s}");
    assert_eq!(skipped["no_ground_plane"], 1, "{s}");
    assert_eq!(s["published"], 1, "{s}");
    assert_eq!(b["stored"], 1, "{b}");
}

/// A ROS 2 bag of the KITTI 00 sample scans, with their true LiDAR poses as its odometry
/// topic (`nav_msgs/msg/Odometry`), on the topic `/ouster/points` beside a second cloud topic.
fn bag_of(path: &Path, frames: &[usize]) -> PathBuf {
    use findernet::bag::{FlightTopics, FlightWriter};
    let root = real_data();
    let cam = read_kitti_poses(&root.join("kitti_poses/00.txt")).unwrap().poses;
    let tr = read_kitti_calib_tr(&root.join("kitti_calib/Tr_velo_to_cam.txt"), Some(0)).unwrap();
    let velo = findernet::cloud::velo_poses_from_cam(&frames.iter().map(|f| cam[*f]).collect::<Vec<_>>(), &tr);
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let topics = FlightTopics { points: "/ouster/points".into(), truth: None, ..FlightTopics::default() };
    let mut w = FlightWriter::new(file, topics).unwrap();
    for (k, f) in frames.iter().enumerate() {
        let scan = findernet::cloud::read_kitti_bin(&root.join(format!("kitti00_samples/{f:06}.bin"))).unwrap();
        let t = 1_000_000_000 * (k as u64 + 1);
        w.cloud(t, &scan.cloud.points).unwrap();
        w.odometry(t, &velo[k], [0.0; 6]).unwrap();
    }
    w.finish().unwrap();
    path.to_path_buf()
}

/// Agents replay ROS 2 bags as they replay folders: agent 0's bag holds KITTI 00 frames 94
/// and 198, agent 1's frames 95 and 199 (`--topic /ouster/points`); the broker stores all
/// four and finds both loops, and the keyframes carry the bags' odometry and stamps (the
/// map has both agents' odometry edges, and agent 0's trajectory the bag's times); with
/// `dem_images_every = 2` the map's DEM images are each agent's first keyframe.
#[test]
fn agents_replay_ros2_bags() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let prefix = format!("fnbag_{}_", std::process::id());
    let (b0, b1) = (bag_of(&d.join("a0/flight.mcap"), &[94, 198]), bag_of(&d.join("a1/flight.mcap"), &[95, 199]));
    let map = d.join("map");
    let config = d.join("broker.toml");
    std::fs::write(&config, "[map]\ndem_images_every = 2\n").unwrap();
    let broker =
        Broker::start_with(d, None, &["--prefix", &prefix, "--map-out", path(&map), "--config", path(&config)]);
    let topic = ["--topic", "/ouster/points"];
    let first = start_agent(d, 0, &b0, &prefix, "8", &topic);
    wait_stored(d, 2);
    let s1 = agent(d, 1, &b1, &prefix, "3", &topic);
    let s0 = finish_agent(d, 0, first);
    let b = broker.stop(d);
    assert_eq!((s0["published"].as_u64(), s1["published"].as_u64()), (Some(2), Some(2)), "{s0} {s1}");
    assert_eq!(b["stored"], 4, "broker stats {b}");
    assert_eq!(b["loops"], 2, "broker stats {b}");
    assert_eq!(s1["replies"].as_array().unwrap().len(), 2, "{s1}");
    let g2o = std::fs::read_to_string(map.join("graph.g2o")).unwrap();
    let g = findernet::graph::io::parse_g2o("graph.g2o", &g2o).unwrap();
    assert_eq!((g.vertices.len(), g.edges.len()), (4, 4), "two odometry edges and two loops: {g2o}");
    let tum = std::fs::read_to_string(map.join("agent_0.tum")).unwrap();
    let t0 = findernet::graph::io::parse_tum("tum", &tum).unwrap();
    let stamps: Vec<f64> = t0.iter().map(|(t, _)| *t).collect();
    assert_eq!(stamps, [1.0, 2.0], "{tum}");
    // Every 2nd keyframe of each agent (sequence numbers 0 and 1 each) as a Foxglove image,
    // at the bag's stamp, and not blank.
    let dems = std::fs::File::open(map.join("dems.mcap")).unwrap();
    let (topics, images): (Vec<String>, Vec<serde_json::Value>) = findernet::bag::BagReader::new(dems, "dems.mcap")
        .map(|m| m.unwrap())
        .inspect(|m| assert_eq!(m.channel.schema, "foxglove.RawImage"))
        .map(|m| (m.channel.topic.clone(), serde_json::from_slice::<serde_json::Value>(&m.data).unwrap()))
        .unzip();
    assert_eq!(topics, ["/map/agent_0/dem", "/map/agent_1/dem"]);
    assert_eq!((images[0]["width"].as_u64(), images[0]["encoding"].as_str()), (Some(128), Some("mono8")));
    assert_eq!(images[0]["timestamp"]["sec"], 1);
    let b64 = images[0]["data"].as_str().unwrap();
    assert_eq!(b64.len(), 128 * 128 / 3 * 4 + 4, "128 x 128 bytes in base64");
    let symbols: std::collections::HashSet<u8> = b64.bytes().collect();
    assert!(symbols.len() > 20, "a blank image: {} base64 symbols", symbols.len());
}
