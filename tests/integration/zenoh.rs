//! The broker and agents on separate hosts over zenoh: network namespaces joined by veth
//! when `.ci/run` made them (`$FINDERNET_HOSTS`, the file `scripts/netns.sh up` writes),
//! else loopback, which each test says on its output.

use std::path::{Path, PathBuf};
use std::process::Command;

use findernet::register::se3::errors;

use findernet_sim::procs::Proc;

use crate::service::{Broker, dataset, finish_agent, path, spawn_agent, truth, wait_stored};
use crate::util::{bin, run_ok};

/// The test hosts, if made: (broker namespace, broker address, agent namespaces).
fn hosts() -> Option<(String, String, Vec<String>)> {
    let Some(path) = std::env::var_os("FINDERNET_HOSTS") else {
        eprintln!("FINDERNET_HOSTS is not set: no network namespaces, zenoh runs over loopback");
        return None;
    };
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let agents = v["agents"].as_array().unwrap().iter().map(|a| a["ns"].as_str().unwrap().to_owned()).collect();
    eprintln!("zenoh between network namespaces ({})", PathBuf::from(path).display());
    Some((v["broker"]["ns"].as_str().unwrap().into(), v["broker"]["addr"].as_str().unwrap().into(), agents))
}

/// Where a test's broker listens and its agents connect: the test hosts when made, else
/// loopback, on a port of this test process.
struct Net {
    hosts: Option<(String, String, Vec<String>)>,
    listen: String,
    connect: String,
}

impl Net {
    fn new(port_offset: u32) -> Self {
        let hosts = hosts();
        let port = 30_000 + (std::process::id() + port_offset) % 20_000;
        let addr = hosts.as_ref().map_or("127.0.0.1".to_owned(), |(_, addr, _)| addr.clone());
        Self { hosts, listen: format!("tcp/0.0.0.0:{port}"), connect: format!("tcp/{addr}:{port}") }
    }

    /// The broker's namespace.
    fn broker_ns(&self) -> Option<&str> {
        self.hosts.as_ref().map(|(ns, _, _)| ns.as_str())
    }

    /// Agent `k`'s namespace (the hosts taken in turn).
    fn agent_ns(&self, k: usize) -> Option<&str> {
        self.hosts.as_ref().map(|(_, _, a)| a[k % a.len()].as_str())
    }
}

/// A broker listening on zenoh (and shared memory) with the keyring `keys`.
fn zenoh_broker(dir: &Path, ns: Option<&str>, listen: &str, keys: &Path) -> Broker {
    let (prefix, zenoh_prefix) = (format!("fnz_{}_", std::process::id()), format!("fnz/{}", std::process::id()));
    let args = ["--prefix", &prefix, "--zenoh-listen", listen, "--zenoh-prefix", &zenoh_prefix, "--keys", path(keys)];
    Broker::start_with(dir, ns, &args)
}

/// Start agent `id` on zenoh towards `connect`, signing with `key` if given; it listens
/// `linger` seconds for replies after its last keyframe.
fn zenoh_agent(
    dir: &Path,
    ns: Option<&str>,
    id: u32,
    data: &Path,
    connect: &str,
    key: Option<&Path>,
    linger: &str,
) -> Proc {
    let zenoh_prefix = format!("fnz/{}", std::process::id());
    let mut args = vec!["--rate", "5", "--link", "zenoh", "--connect", connect, "--zenoh-prefix", &zenoh_prefix];
    args.extend(["--ack-timeout", "0.5", "--drain-timeout", "3", "--linger", linger]);
    if let Some(k) = key {
        args.extend(["--key", path(k)]);
    }
    spawn_agent(dir, ns, id, data, &args)
}

/// Only agents holding a credential of the broker's keyring are heard: an unsigned agent,
/// one whose key the broker does not know, and one claiming a known agent's number with
/// another key are each rejected with its reason, get no acknowledgement, and nothing of
/// theirs is in the database (a restarted broker finds only the good agent's keyframes).
#[test]
fn agents_without_the_credential_never_reach_the_database() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let net = Net::new(0);
    let (broker_ns, listen, connect) = (net.broker_ns(), &net.listen, &net.connect);
    let agent_ns = |k: usize| net.agent_ns(k);
    // The swarm's keys: agents 1 and 2. A stranger's key for agent 7, a forgery for agent 2.
    run_ok("findernet", &["keygen", "1-2", "--out", d.join("keys").to_str().unwrap()]);
    run_ok("findernet", &["keygen", "7", "--out", d.join("stranger").to_str().unwrap()]);
    run_ok("findernet", &["keygen", "2", "--out", d.join("forged").to_str().unwrap()]);
    let data = dataset(&d.join("seq"), &[94, 95]);
    let broker = zenoh_broker(d, broker_ns, listen, &d.join("keys/swarm.keys"));
    let good = zenoh_agent(d, agent_ns(0), 1, &data, connect, Some(&d.join("keys/agent-1.key")), "0.5");
    let good = finish_agent(d, 1, good);
    let unsigned = zenoh_agent(d, agent_ns(1), 5, &data, connect, None, "0.5");
    let stranger = zenoh_agent(d, agent_ns(2), 7, &data, connect, Some(&d.join("stranger/agent-7.key")), "0.5");
    let forged = zenoh_agent(d, agent_ns(1), 2, &data, connect, Some(&d.join("forged/agent-2.key")), "0.5");
    let bad = [finish_agent(d, 5, unsigned), finish_agent(d, 7, stranger), finish_agent(d, 2, forged)];
    let b = broker.stop(d);

    assert_eq!(good["link"], "zenoh", "{good}");
    assert_eq!(good["acknowledged"]["stored"], 2, "{good}");
    assert_eq!(b["stored"], 2, "only the good agent's keyframes are stored: {b}");
    assert_eq!(b["authenticated"], true, "{b}");
    for reason in ["unsigned", "unknown_agent", "bad_signature"] {
        assert!(b["rejected"][reason].as_u64().unwrap_or(0) >= 2, "no {reason} rejections: {b}");
    }
    for s in &bad {
        assert!(s["acknowledged"].as_object().unwrap().is_empty(), "a rejected agent was acknowledged: {s}");
        assert_eq!(s["unacknowledged"], 2, "{s}");
        assert!(s["published"].as_u64().unwrap() >= 1, "the rejected agent did send: {s}");
    }
    assert!(b["traffic"]["zenoh"]["bytes_received"].as_u64().unwrap() > 0, "{b}");
    let log = std::fs::read_to_string(d.join("broker.log")).unwrap();
    assert!(log.contains("message rejected") && log.contains("bad_signature"), "rejections are logged: {log}");
    // What is in the database: a restarted broker checks it at start.
    let again = zenoh_broker(d, broker_ns, listen, &d.join("keys/swarm.keys"));
    let b2 = again.stop(d);
    assert_eq!(b2["db_check"]["keyframes"], 2, "{b2}");
}

/// The broker's host and the agent hosts' byte counters now (sent, received), summed.
fn agent_wire_bytes(ns: &[String]) -> (u64, u64) {
    ns.iter().fold((0, 0), |(tx, rx), ns| {
        let out = Command::new("ip").args(["-n", ns, "-s", "-j", "link", "show", "dev", "eth0"]).output().unwrap();
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let get = |dir: &str| v[0]["stats64"][dir]["bytes"].as_u64().unwrap();
        (tx + get("tx"), rx + get("rx"))
    })
}

/// Two agents on two hosts revisit each other's places (real KITTI 00 scans: agent 1 sees
/// frames 94 and 198, agent 2 then 95 and 199): over zenoh, through the broker's host,
/// both loops between them are found, both agents get both replies, signed by the broker,
/// with poses within 0.3 m and 1 degree of the ground truth. Between namespaces the agent
/// hosts' interfaces carried at least what zenoh did.
#[test]
fn agents_on_two_hosts_find_the_loops_between_them() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let net = Net::new(7);
    let (broker_ns, listen, connect) = (net.broker_ns(), &net.listen, &net.connect);
    let agent_ns = |k: usize| net.agent_ns(k);
    run_ok("findernet", &["keygen", "1-2", "--out", d.join("keys").to_str().unwrap()]);
    let (a1, a2) = (dataset(&d.join("a1"), &[94, 198]), dataset(&d.join("a2"), &[95, 199]));
    let used: Vec<String> = (0..2).filter_map(|k| agent_ns(k).map(str::to_owned)).collect();
    let before = agent_wire_bytes(&used);
    let broker = zenoh_broker(d, broker_ns, listen, &d.join("keys/swarm.keys"));
    // Agent 1 keeps listening while agent 2 revisits its places.
    let first = zenoh_agent(d, agent_ns(0), 1, &a1, connect, Some(&d.join("keys/agent-1.key")), "8");
    wait_stored(d, 2);
    let second = zenoh_agent(d, agent_ns(1), 2, &a2, connect, Some(&d.join("keys/agent-2.key")), "3");
    let s2 = finish_agent(d, 2, second);
    let s1 = finish_agent(d, 1, first);
    let b = broker.stop(d);
    let after = agent_wire_bytes(&used);
    assert_eq!(b["stored"], 4, "{b}");
    assert_eq!(b["loops"], 2, "{b}");
    assert!(b["rejected"].as_object().unwrap().is_empty(), "{b}");
    for s in [&s1, &s2] {
        assert_eq!(s["bad_replies"], 0, "every reply was signed by the broker: {s}");
        assert_eq!(s["replies"].as_array().unwrap().len(), 2, "{s}");
    }
    for r in s2["replies"].as_array().unwrap() {
        assert_eq!((r["query"][0].as_u64(), r["matched"][0].as_u64()), (Some(2), Some(1)), "{r}");
        let (q, m) = (r["query"][1].as_u64().unwrap() as usize, r["matched"][1].as_u64().unwrap() as usize);
        let (fq, fm) = ([95, 199][q], [94, 198][m]);
        assert_eq!(fm + 1, fq, "matched the other place: {r}");
        let t: Vec<f64> = r["transform"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        let est = findernet::cloud::poses::isometry_from_row_major(&t[..12]).unwrap();
        let (te, _, re) = errors(&est, &truth(fq, fm));
        assert!(te <= 0.3 && re <= 1.0, "{fq} -> {fm}: TE {te:.3} m, RE {re:.3} deg");
    }
    let carried = b["traffic"]["zenoh"]["bytes_received"].as_u64().unwrap();
    let keyframes: u64 = [&s1, &s2].iter().map(|s| s["bytes_total"].as_u64().unwrap()).sum();
    assert!(carried >= keyframes, "zenoh carried {carried} bytes, the keyframes are {keyframes}: {b}");
    if net.hosts.is_some() {
        let sent = after.0 - before.0;
        assert!(sent >= carried, "the agent hosts sent {sent} bytes, less than the {carried} zenoh carried");
        eprintln!(
            "agent hosts sent {sent} bytes and received {} for {keyframes} bytes of keyframes",
            after.1 - before.1
        );
    }
}

/// `findernet-sim swarm --link zenoh --tls` on the test hosts: every keyframe of every
/// quadrotor is stored and none lost over mutual TLS (fresh certificates for the broker's
/// address), every message signed, and the report counts what zenoh and the
/// network carried, with raw scans over keyframe bytes at least 830x (KITTI's sensor).
#[test]
fn swarm_over_zenoh_reports_what_crossed_the_network() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("swarm");
    let bin_dir = bin("findernet-agent").parent().unwrap().to_path_buf();
    let hosts_file = std::env::var("FINDERNET_HOSTS").ok();
    let netns = hosts().is_some();
    let mut args = vec!["swarm", "--link", "zenoh", "--tls", "--agents", "2", "--duration", "6", "--rate", "2"];
    args.extend(["--sensor", "hdl64", "--out", out.to_str().unwrap(), "--bin-dir", bin_dir.to_str().unwrap()]);
    args.push("--json");
    if let Some(h) = &hosts_file {
        args.extend(["--hosts", h.as_str()]);
    }
    let r: serde_json::Value = serde_json::from_str(&run_ok("findernet-sim", &args)).unwrap();
    assert_eq!(r["link"], "zenoh", "{r}");
    assert_eq!((r["authenticated"].as_bool(), r["tls"].as_bool()), (Some(true), Some(true)), "{r}");
    assert_eq!(r["hosts"], if netns { "namespaces" } else { "loopback" }, "{r}");
    // 12 keyframes offered per agent; scans without ground in view are skipped, not lost.
    let published = r["keyframes_published"].as_u64().unwrap();
    assert!((12..=24).contains(&published), "{r}");
    assert_eq!(r["keyframes_stored"], published, "{r}");
    assert_eq!(r["keyframes_lost"], 0, "{r}");
    let zenoh = r["link_payload_bytes"]["zenoh"].as_u64().unwrap();
    let keyframes = r["bytes_per_keyframe"].as_f64().unwrap() * published as f64;
    assert!(zenoh as f64 >= keyframes, "zenoh carried {zenoh} bytes: {r}");
    assert_eq!(r["link_payload_bytes"]["iceoryx2"], 0, "{r}");
    assert!(r["ratio"].as_f64().unwrap() >= 830.0, "{r}");
    if netns {
        let sent = r["wire_bytes_sent"].as_u64().unwrap();
        assert!(sent as f64 >= keyframes && r["wire_ratio"].as_f64().unwrap() > 0.0, "{r}");
    } else {
        assert!(r["wire_bytes_sent"].is_null(), "no interface counters on loopback: {r}");
    }
}

/// Mutual TLS on the zenoh link (`findernet keygen --tls`, endpoints `tls/host:port`): an
/// agent with a certificate of the swarm's CA is stored as over TCP; an agent whose
/// certificate another CA signed never connects (the broker refuses its certificate), though
/// it holds a valid signing key, and nothing of it reaches the broker; nor does an agent of
/// another swarm's CA, nor one speaking plain TCP to the TLS port.
#[test]
fn tls_admits_only_agents_with_the_swarms_certificate() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let net = Net::new(7);
    let (broker_ns, agent_ns) = (net.broker_ns(), net.agent_ns(0));
    let tls = |e: &str| e.replacen("tcp/", "tls/", 1);
    let (listen, connect) = (tls(&net.listen), tls(&net.connect));
    let host = connect.trim_start_matches("tls/").rsplit_once(':').unwrap().0.to_string();
    let keys = d.join("keys");
    run_ok("findernet", &["keygen", "1-2", "--out", path(&keys), "--tls", "--tls-name", &host]);
    // Another swarm's CA issues a certificate for agent 2, who keeps the real signing key.
    run_ok("findernet", &["keygen", "2", "--out", path(&d.join("other")), "--tls", "--tls-name", &host]);
    let data = dataset(&d.join("seq"), &[94, 95]);
    let (prefix, zenoh_prefix) = (format!("fnt_{}_", std::process::id()), format!("fnt/{}", std::process::id()));
    let (ring, tls_dir) = (keys.join("swarm.keys"), keys.join("tls"));
    let broker_args = [
        "--prefix",
        &prefix,
        "--zenoh-listen",
        &listen,
        "--zenoh-prefix",
        &zenoh_prefix,
        "--keys",
        path(&ring),
        "--tls",
        path(&tls_dir),
    ];
    let broker = Broker::start_with(d, broker_ns, &broker_args);
    let config = d.join("agent.toml");
    std::fs::write(&config, "[link]\nconnect_timeout_s = 3.0\n").unwrap();
    let agent = |id: u32, tls_dir: Option<&Path>, connect: &str| {
        let key = keys.join(format!("agent-{id}.key"));
        let mut args = vec!["--rate", "5", "--link", "zenoh", "--connect", connect, "--zenoh-prefix", &zenoh_prefix];
        args.extend(["--key", path(&key), "--config", path(&config), "--linger", "0.5", "--drain-timeout", "3"]);
        if let Some(t) = tls_dir {
            args.extend(["--tls", path(t)]);
        }
        spawn_agent(d, agent_ns, id, &data, &args)
    };
    let good = finish_agent(d, 1, agent(1, Some(&tls_dir), &connect));
    // Agent 2 trusts the swarm's CA but shows the other CA's certificate: the broker refuses it.
    let forged = d.join("forged");
    std::fs::create_dir_all(&forged).unwrap();
    std::fs::copy(tls_dir.join("ca.pem"), forged.join("ca.pem")).unwrap();
    for f in ["agent-2.pem", "agent-2-key.pem"] {
        std::fs::copy(d.join("other/tls").join(f), forged.join(f)).unwrap();
    }
    // Then all of the other swarm's files, and plain TCP to the TLS port: no session either.
    let cases =
        [(Some(forged), connect.clone()), (Some(d.join("other/tls")), connect.clone()), (None, net.connect.clone())];
    for (tls_dir, to) in cases {
        let id = 2;
        let mut p = agent(id, tls_dir.as_deref(), &to);
        let status = p.child.wait().unwrap();
        let log = std::fs::read_to_string(d.join(format!("agent{id}.log"))).unwrap();
        assert!(!status.success(), "an agent without the swarm's certificate connected: {log}");
        assert!(log.contains("zenoh") || log.contains("TLS"), "{log}");
    }
    let b = broker.stop(d);
    let log = std::fs::read_to_string(d.join("broker.log")).unwrap();
    assert!(log.contains("invalid peer certificate"), "the broker did not refuse the forged certificate: {log}");
    assert_eq!(good["acknowledged"]["stored"], 2, "{good}");
    assert_eq!(
        (b["stored"].as_u64(), b["received"].as_u64()),
        (Some(2), Some(2)),
        "only agent 1 reached the broker: {b}"
    );
}
