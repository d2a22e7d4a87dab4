//! Brokers sharing one place database over zenoh, as real processes on real KITTI scans:
//! three shards answer the loops one broker answers, and a shard killed mid-run loses no
//! keyframe (a restarted one takes back the keyframes it owns).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use burn::prelude::Device;
use findernet::codec::reply::KeyframeId;
use findernet::codec::{AckStatus, BrokerMessage, Keyframe};
use findernet_broker::db::PlaceDb;
use findernet_broker::shard::home;
use findernet_link::ipc::{IpcAgent, IpcSettings};
use findernet_link::{AgentLink, LinkError};
use findernet_sim::procs::Proc;

use crate::service::{dataset, finish_agent, path, start_agent};
use crate::util::{bin, real_data};

/// Endpoints on free loopback ports.
fn endpoints(n: usize) -> Vec<String> {
    let held: Vec<std::net::TcpListener> =
        (0..n).map(|_| std::net::TcpListener::bind("127.0.0.1:0").unwrap()).collect();
    held.iter().map(|l| format!("tcp/127.0.0.1:{}", l.local_addr().unwrap().port())).collect()
}

/// A set of broker processes, each in `dir/shard_<i>` (its database, stats and log).
struct ShardSet {
    dir: PathBuf,
    prefix: String,
    endpoints: Vec<String>,
    procs: Vec<Option<Proc>>,
}

impl ShardSet {
    /// Start `n` shards (one broker without sharding for `n` = 1), then wait for each one's
    /// ready line (a shard waits for the others before it is ready).
    fn start(dir: &Path, prefix: &str, n: usize) -> Self {
        let mut set =
            Self { dir: dir.to_path_buf(), prefix: prefix.into(), endpoints: endpoints(n), procs: Vec::new() };
        let procs: Vec<Proc> = (0..n).map(|i| set.spawn(i)).collect();
        for (i, mut p) in procs.into_iter().enumerate() {
            set.ready(i, &mut p);
            set.procs.push(Some(p));
        }
        set
    }

    fn shard_dir(&self, i: usize) -> PathBuf {
        self.dir.join(format!("shard_{i}"))
    }

    fn spawn(&self, i: usize) -> Proc {
        let d = self.shard_dir(i);
        std::fs::create_dir_all(&d).unwrap();
        let n = self.endpoints.len();
        let mut args: Vec<String> =
            ["--prefix", &self.prefix, "--zenoh-prefix", &format!("fnsh/{}", self.prefix)].map(String::from).into();
        for a in ["--db", path(&d.join("places.redb")), "--stats", path(&d.join("broker.json")), "--tick", "0.2"] {
            args.push(a.into());
        }
        if n > 1 {
            args.extend(["--shards".into(), n.to_string(), "--shard-index".into(), i.to_string()]);
            args.extend(["--shard-endpoints".into(), self.endpoints.join(",")]);
        }
        Proc::spawn_in(None, &format!("shard {i}"), &bin("findernet-broker"), &args, &d.join("broker.log"), true)
            .unwrap()
    }

    fn ready(&self, i: usize, p: &mut Proc) {
        let log = self.shard_dir(i).join("broker.log");
        if let Err(e) = p.ready_line(&log) {
            panic!("shard {i}: {e}: {}", std::fs::read_to_string(&log).unwrap_or_default());
        }
    }

    /// Start shard `i` again (after a kill).
    fn restart(&mut self, i: usize) {
        let mut p = self.spawn(i);
        self.ready(i, &mut p);
        self.procs[i] = Some(p);
    }

    /// Shard `i`'s latest counters.
    fn stats(&self, i: usize) -> serde_json::Value {
        let text = std::fs::read_to_string(self.shard_dir(i).join("broker.json")).unwrap_or_default();
        serde_json::from_str(&text).unwrap_or(serde_json::Value::Null)
    }

    /// Stop every running shard (SIGTERM) and return each one's final counters.
    fn stop(self) -> Vec<serde_json::Value> {
        self.stop_keep().0
    }

    /// The keyframes shard `i`'s database holds (the shard must be stopped).
    fn stored(&self, i: usize) -> BTreeSet<KeyframeId> {
        let db = PlaceDb::open(&self.shard_dir(i).join("places.redb")).unwrap();
        db.keyframes().unwrap().into_iter().map(|(agent, seq, _)| KeyframeId { agent, seq }).collect()
    }
}

/// The real scans of the test, as agents 0 and 1 make them, in the order they are sent:
/// KITTI 00 frames 94 / 95 and 198 / 199 (a metre apart) and the consecutive frames 0-5,
/// alternating between the agents.
fn keyframes() -> Vec<Keyframe> {
    let device = Device::flex();
    let model = findernet::model::weights::embedded(&device).unwrap();
    let root = real_data();
    let scans: Vec<PathBuf> =
        ["kitti00_samples/000094.bin", "kitti00_samples/000095.bin", "kitti00_samples/000198.bin"]
            .into_iter()
            .map(|f| root.join(f))
            .chain([root.join("kitti00_samples/000199.bin")])
            .chain((0..6).map(|k| root.join(format!("kitti_consecutive_patchwork/{k:06}.bin"))))
            .collect();
    scans
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let cloud = findernet::cloud::read_cloud(p).unwrap().cloud;
            let kf = findernet::pipeline::keyframe_of(&model, &cloud, findernet::pipeline::DEFAULT_BITS, &device);
            Keyframe { agent: (k % 2) as u32, seq: (k / 2) as u64, ..kf.unwrap().0 }
        })
        .collect()
}

/// A loop as its querying agent receives it: query, matched, inliers, transform.
type Answer = (KeyframeId, KeyframeId, u32, Vec<f64>);

/// Send each keyframe and wait for its acknowledgement before the next (so every search
/// sees the same places, whoever runs it); the loops each querying agent was told.
fn feed(prefix: &str, kfs: &[Keyframe]) -> Vec<Answer> {
    let settings = IpcSettings { prefix: prefix.into(), ..IpcSettings::default() };
    let mut agents: Vec<IpcAgent> = (0..2).map(|a| IpcAgent::connect(a, &settings).unwrap()).collect();
    let mut loops = Vec::new();
    for kf in kfs {
        let id = KeyframeId { agent: kf.agent, seq: kf.seq };
        let bytes = kf.encode();
        let link = &mut agents[kf.agent as usize];
        link.send_keyframe(bytes.len(), &mut |out| out.copy_from_slice(&bytes)).unwrap();
        let start = Instant::now();
        let mut acked = false;
        while !acked {
            assert!(start.elapsed() < Duration::from_secs(60), "keyframe {id:?} not acknowledged");
            let got = link.receive_replies(Duration::from_millis(200), &mut |m| match BrokerMessage::decode(m) {
                Ok(BrokerMessage::Ack(a)) if a.keyframe == id => {
                    assert_eq!(a.status, AckStatus::Stored, "{id:?}");
                    acked = true;
                }
                Ok(BrokerMessage::Loop(r)) if r.query == id => {
                    let m = r.transform.to_homogeneous();
                    loops.push((r.query, r.matched, r.inliers, (0..16).map(|k| m[(k / 4, k % 4)]).collect()));
                }
                _ => {}
            });
            assert!(!matches!(got, Err(LinkError::Stopped)));
        }
    }
    loops
}

/// The same ten real keyframes, sent one at a time to one broker and then to three shards:
/// the shards answer exactly the loops of the one broker (the same matched place, inliers
/// and transform), although the places are spread over all three and some loops match a
/// place another shard holds. Each shard stores what it owns plus replicas; shard 0 holds
/// every keyframe.
#[test]
fn three_shards_answer_the_loops_of_one_broker() {
    let dir = tempfile::tempdir().unwrap();
    let kfs = keyframes();
    let one = ShardSet::start(&dir.path().join("one"), &format!("fnsh1_{}_", std::process::id()), 1);
    let alone = feed(&one.prefix, &kfs);
    one.stop();
    let three = ShardSet::start(&dir.path().join("three"), &format!("fnsh3_{}_", std::process::id()), 3);
    let sharded = feed(&three.prefix, &kfs);
    let stats = three.stop_keep();
    assert!(alone.len() >= 4, "the scans hold loops: {alone:?}");
    assert_eq!(alone.len(), sharded.len(), "one broker {alone:?}\nthree shards {sharded:?}");
    for (a, s) in alone.iter().zip(&sharded) {
        assert_eq!((a.0, a.1, a.2), (s.0, s.1, s.2));
        assert!(a.3.iter().zip(&s.3).all(|(x, y)| (x - y).abs() < 1e-9), "{a:?} against {s:?}");
    }
    let remote = sharded.iter().filter(|s| home(s.0, 3) != home(s.1, 3)).count();
    assert!(remote > 0, "no loop matched a place of another shard: {sharded:?}");
    let ids: BTreeSet<KeyframeId> = kfs.iter().map(|k| KeyframeId { agent: k.agent, seq: k.seq }).collect();
    let mut stored = 0;
    for i in 0..3 {
        stored += stats.0[i]["stored"].as_u64().unwrap();
        let held = stats.1.stored(i);
        let homed: BTreeSet<KeyframeId> = ids.iter().filter(|id| home(**id, 3) == i as u32).copied().collect();
        assert!(held.is_superset(&homed), "shard {i} holds {held:?}");
        assert!(stats.0[i]["places"].as_u64().unwrap() > 0, "shard {i} indexes none: {}", stats.0[i]);
    }
    assert_eq!(stored, ids.len() as u64, "each keyframe accepted by its owner only: {:?}", stats.0);
    assert_eq!(stats.1.stored(0), ids, "shard 0 keeps every keyframe");
}

impl ShardSet {
    /// [`Self::stop`], keeping the set to read the databases.
    fn stop_keep(mut self) -> (Vec<serde_json::Value>, Self) {
        for (i, p) in self.procs.iter_mut().enumerate() {
            if let Some(mut p) = p.take() {
                let status = p.stop(Duration::from_secs(20)).unwrap();
                assert!(status.success(), "shard {i} exit status {status}");
            }
        }
        ((0..self.procs.len()).map(|i| self.stats(i)).collect(), self)
    }
}

/// Two agents replay the ten real scans into three shards; shard 1 is killed (SIGKILL)
/// after the first keyframes are stored. Every keyframe both agents published is
/// acknowledged and held by a live shard, the shard after it took over the places it
/// owned, and shard 1 restarted takes back every keyframe it owns from the others.
#[test]
fn a_killed_shard_loses_no_keyframe() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let prefix = format!("fnshk_{}_", std::process::id());
    let scans: Vec<usize> = vec![94, 95, 198, 199];
    let data = dataset(&d.join("data"), &scans);
    let root = real_data();
    for k in 0..6 {
        let src = root.join(format!("kitti_consecutive_patchwork/{k:06}.bin"));
        std::fs::copy(src, data.join(format!("velodyne/{:06}.bin", k + 4))).unwrap();
    }
    let mut set = ShardSet::start(&d.join("set"), &prefix, 3);
    let agents: Vec<Proc> = (0..2).map(|a| start_agent(d, a, &data, &prefix, "6", &[])).collect();
    let start = Instant::now();
    while set.stats(0)["shard"]["kept"].as_u64().unwrap_or(0) + set.stats(0)["stored"].as_u64().unwrap_or(0) < 4 {
        assert!(start.elapsed() < Duration::from_secs(60), "nothing stored: {}", set.stats(0));
        std::thread::sleep(Duration::from_millis(50));
    }
    set.procs[1].take().unwrap().kill().unwrap();
    let stats: Vec<serde_json::Value> =
        agents.into_iter().enumerate().map(|(a, p)| finish_agent(d, a as u32, p)).collect();
    let mut published = BTreeSet::new();
    for s in &stats {
        assert_eq!(s["unacknowledged"], 0, "{s}");
        let agent = s["agent"].as_u64().unwrap() as u32;
        published.extend((0..s["published"].as_u64().unwrap()).map(|seq| KeyframeId { agent, seq }));
    }
    assert_eq!(published.len(), 20, "{stats:?}");
    let after_kill = set.stats(2);
    // The kill is a change of the live set (the start is not counted).
    assert!(after_kill["shard"]["membership_changes"].as_u64().unwrap() >= 1, "{after_kill}");
    assert!(!after_kill["shard"]["alive"].as_array().unwrap().contains(&1.into()), "{after_kill}");
    // Shard 1 comes back and takes what it owns from the others.
    set.restart(1);
    let (final_stats, set) = set.stop_keep();
    let held: Vec<BTreeSet<KeyframeId>> = (0..3).map(|i| set.stored(i)).collect();
    let all: BTreeSet<KeyframeId> = held.iter().flatten().copied().collect();
    assert!(all.is_superset(&published), "missing {:?}", published.difference(&all).collect::<Vec<_>>());
    let homed: BTreeSet<KeyframeId> = published.iter().filter(|id| home(**id, 3) == 1).copied().collect();
    assert!(held[1].is_superset(&homed), "shard 1 holds {:?} of {homed:?}", held[1]);
    assert!(final_stats[1]["shard"]["synced"].as_u64().is_some(), "{}", final_stats[1]);
}

/// `findernet-sim swarm --brokers 3`, shard 2 killed 1.5 s after the agents start: the
/// report has the keys of one broker's, every published keyframe is stored and none is
/// lost or left unacknowledged, each shard wrote its own database and counters, and the
/// broker's CPU in the report is the sum over the shards.
#[test]
fn a_sharded_swarm_with_a_killed_shard_reports_like_one_broker() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("swarm");
    let bin_dir = bin("findernet-agent").parent().unwrap().to_path_buf();
    let s = crate::util::run_ok(
        "findernet-sim",
        &[
            "swarm",
            "--agents",
            "2",
            "--duration",
            "4",
            "--brokers",
            "3",
            "--kill-shard",
            "2@1.5",
            "--out",
            path(&out),
            "--bin-dir",
            path(&bin_dir),
            "--json",
        ],
    );
    let r: serde_json::Value = serde_json::from_str(&s).unwrap();
    for key in ["loops_found", "latency_p99_ms", "keyframes_stored", "keyframes_lost", "processes"] {
        assert!(r.get(key).is_some(), "report without {key}: {r}");
    }
    let published = r["keyframes_published"].as_u64().unwrap();
    assert!(published >= 8, "{r}");
    assert_eq!(r["keyframes_stored"], published, "{r}");
    assert_eq!((r["keyframes_lost"].as_u64(), r["keyframes_unacknowledged"].as_u64()), (Some(0), Some(0)), "{r}");
    let mut cpu = 0.0;
    let mut received = Vec::new();
    for (i, name) in ["broker_stats.json", "broker_stats_1.json", "broker_stats_2.json"].iter().enumerate() {
        let stats: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join(name)).unwrap()).unwrap();
        assert_eq!(stats["shard"]["index"], i, "{stats}");
        cpu += stats["usage"]["cpu_s"].as_f64().unwrap();
        received.push(stats["received"].as_u64().unwrap());
    }
    assert!(received[2] < received[0], "shard 2 was killed before the end: received {received:?}");
    assert!(out.join("places_1.redb").is_file() && out.join("places_2.redb").is_file());
    let broker = r["processes"]["broker"]["cpu_s"].as_f64().unwrap();
    assert!((broker - cpu).abs() < 1e-6 && broker > 0.0, "broker {broker} s, shards {cpu} s");
}
