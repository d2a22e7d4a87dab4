//! `findernet-sim soak` with chaos, as CI runs it: three agents replay real KITTI scans in
//! a loop for about a minute while the orchestrator kills agents and the broker (SIGKILL)
//! and restarts them, and a rogue publisher sends damaged messages all along; their clocks
//! are spread over the period (`--stagger`).

use crate::util::{bin, real_data, run_err, run_ok};

/// A KITTI-layout folder of the four KITTI 00 sample scans in `dir/kitti`.
fn replay(dir: &std::path::Path) -> std::path::PathBuf {
    let replay = dir.join("kitti");
    let velo = replay.join("velodyne");
    std::fs::create_dir_all(&velo).unwrap();
    for (k, f) in [94, 198, 95, 199].iter().enumerate() {
        std::fs::copy(real_data().join(format!("kitti00_samples/{f:06}.bin")), velo.join(format!("{k:06}.bin")))
            .unwrap();
    }
    replay
}

/// Nothing an agent published is lost across the kills (every keyframe is in the database
/// or refused), every broker restart finds its database intact, agents reconnect, and the
/// rogue's messages are refused with the expected reasons while the agents are served.
/// `--report-only` builds the same report again from the run's folder.
#[test]
fn short_soak_with_chaos_loses_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let replay = replay(dir.path());
    let out = dir.path().join("soak");
    let bin_dir = bin("findernet-agent").parent().unwrap().to_path_buf();
    let s = run_ok(
        "findernet-sim",
        &[
            "soak",
            "--agents",
            "3",
            "--duration",
            "60",
            "--replay",
            replay.to_str().unwrap(),
            "--keyframe-every",
            "1",
            "--chaos",
            "--agent-kill-every",
            "20",
            // The first broker kill falls between 15 and 45 s, before the quiet end.
            "--broker-kill-every",
            "30",
            "--quiet-end",
            "15",
            "--rogue",
            "--stagger",
            "--out",
            out.to_str().unwrap(),
            "--bin-dir",
            bin_dir.to_str().unwrap(),
            "--json",
        ],
    );
    let r: serde_json::Value = serde_json::from_str(&s).unwrap();
    for key in ["kills_agent", "kills_broker", "keyframes_lost", "max_reconnect_ms", "rss_growth_pct"] {
        assert!(r.get(key).is_some(), "report without {key}: {r}");
    }
    assert!(r["kills_broker"].as_u64() >= Some(1), "{r}");
    assert!(r["kills_agent"].as_u64() >= Some(1), "{r}");
    assert!(r["keyframes_published"].as_u64() >= Some(100), "{r}");
    assert_eq!(r["keyframes_lost"], 0, "{r}");
    assert_eq!(r["db_consistent"], true, "{r}");
    // One start plus one per broker kill, each checked.
    assert_eq!(r["broker_starts"].as_array().unwrap().len() as u64, 1 + r["kills_broker"].as_u64().unwrap());
    assert!(r["max_reconnect_ms"].as_f64().unwrap() < 5000.0, "{r}");
    assert!(r["loops_found"].as_u64() >= Some(10), "{r}");
    // The rogue was heard and every refusal has one of the damaged messages' reasons.
    let sent: u64 = r["rogue_sent"].as_object().unwrap().values().map(|v| v.as_u64().unwrap()).sum();
    assert!(sent >= 20, "{r}");
    let reasons = r["rejected_by_reason"].as_object().unwrap();
    assert!(!reasons.is_empty(), "{r}");
    let known =
        ["bad_magic", "too_short", "checksum", "wrong_version", "too_large", "non_finite", "does_not_fit_model"];
    assert!(reasons.keys().all(|k| known.contains(&k.as_str())), "{r}");
    assert!(out.join("report.svg").is_file());
    // --stagger: the three agents' keyframes fall a third of the 500 ms period apart (167 ms
    // between phases), restarted incarnations included; in step they would be ~0 ms apart.
    assert_eq!(r["stagger"], true, "{r}");
    assert!(r["phase_min_gap_ms"].as_f64().unwrap() > 100.0, "{r}");
    assert_cpu_sampled(&r);
    // The latency splits into the agents' part and the broker's, both measured.
    for key in ["agent_part_p99_first_ms", "broker_part_p99_first_ms"] {
        assert!(r[key].as_f64().is_some_and(|v| v > 0.0 && v.is_finite()), "{key}: {r}");
    }
    // The finished run's report built again from its folder is the same report.
    let again = run_ok("findernet-sim", &["soak", "--report-only", "--out", out.to_str().unwrap(), "--json"]);
    assert_eq!(serde_json::from_str::<serde_json::Value>(&again).unwrap(), r);
    let err = run_err("findernet-sim", &["soak", "--report-only", "--out", dir.path().to_str().unwrap()]);
    assert!(err.contains("record.json"), "{err}");
}

/// The report's CPU per minute: the broker (all its processes, every shard) and the agents
/// used CPU in every minute, the machine was busy then, and the broker's CPU per keyframe
/// is a positive figure.
fn assert_cpu_sampled(r: &serde_json::Value) {
    let minutes = r["cpu_by_minute"].as_array().unwrap();
    assert!(!minutes.is_empty(), "{r}");
    for m in minutes {
        let f = |k: &str| m[k].as_f64().unwrap_or(f64::NAN);
        assert!(f("broker_cores") > 0.0 && f("agents_cores") > 0.0, "{m}");
        assert!(f("machine_busy_pct") > 0.0 && f("machine_busy_pct") <= 100.0, "{m}");
    }
    assert!(r["broker_ms_per_keyframe_first"].as_f64().is_some_and(|v| v > 0.0), "{r}");
    assert!(r["machine_cores"].as_f64().is_some_and(|v| v >= 1.0), "{r}");
}

/// A soak into two broker shards: nothing published is lost (the accounting reads both
/// databases), loops are found across the shards, and the shards' ready line is checked.
/// Chaos, which kills the one broker, is refused with shards by name.
#[test]
fn short_soak_into_two_shards_loses_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let replay = replay(dir.path());
    let out = dir.path().join("soak");
    let bin_dir = bin("findernet-agent").parent().unwrap().to_path_buf();
    let args = |extra: &[&str]| -> Vec<String> {
        let mut a: Vec<String> =
            ["soak", "--agents", "2", "--duration", "15", "--keyframe-every", "1", "--brokers", "2"]
                .map(String::from)
                .into();
        for s in [
            ["--replay", replay.to_str().unwrap()],
            ["--out", out.to_str().unwrap()],
            ["--bin-dir", bin_dir.to_str().unwrap()],
        ] {
            a.extend(s.map(String::from));
        }
        a.extend(extra.iter().map(|s| s.to_string()));
        a
    };
    let s = run_ok("findernet-sim", &args(&["--json"]).iter().map(String::as_str).collect::<Vec<_>>());
    let r: serde_json::Value = serde_json::from_str(&s).unwrap();
    assert!(r["keyframes_published"].as_u64() >= Some(20), "{r}");
    assert_eq!(r["keyframes_lost"], 0, "{r}");
    assert_eq!(r["db_consistent"], true, "{r}");
    assert!(r["loops_found"].as_u64() >= Some(5), "{r}");
    assert!(out.join("places_1.redb").is_file() && out.join("broker_stats_1.json").is_file());
    assert_cpu_sampled(&r);
    let err = run_err("findernet-sim", &args(&["--chaos"]).iter().map(String::as_str).collect::<Vec<_>>());
    assert!(err.contains("--chaos kills and restarts the one broker"), "{err}");
}
