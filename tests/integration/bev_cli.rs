//! `findernet eval-bev` and `train-bev` on a few real KITTI 00 BEV images (training frames
//! of the BEVPlace protocol: 00 frames 0-2999), renumbered into a small sequence.

use std::path::Path;

use crate::util::{real_data, run_err, run_ok};

/// The 00 frames of the small sequence: every 10th of 0-990 (the database: the first
/// 100 places of the route, 4-10 m apart) then the route's return over its first streets at
/// the end of the sequence (each within 2.5 m of a database frame). LCDNet's protocol
/// queries from frame 100 on, so it scores exactly these 14 loops.
fn frames() -> Vec<usize> {
    let revisits = [4444, 4448, 4456, 4460, 4468, 4480, 4488, 4496, 4504, 4512, 4520, 4524, 4528, 4532];
    (0..1000).step_by(10).chain(revisits).collect()
}

/// A small BEV sequence in `dir` (`frames()` renumbered), with their camera poses (13
/// columns) for `--calib`.
fn small_sequence(dir: &Path) {
    let real = real_data();
    let frames = frames();
    std::fs::create_dir_all(dir.join("imgs")).unwrap();
    let poses = std::fs::read_to_string(real.join("kitti_poses/00.txt")).unwrap();
    let lines: Vec<&str> = poses.lines().collect();
    let mut out = String::new();
    for (k, &f) in frames.iter().enumerate() {
        std::fs::copy(real.join(format!("kitti_bev/00/imgs/{f:06}.png")), dir.join(format!("imgs/{k:06}.png")))
            .unwrap();
        out += lines[f];
        out.push('\n');
    }
    std::fs::write(dir.join("poses.txt"), out).unwrap();
}

fn input_args(dir: &Path) -> Vec<String> {
    let real = real_data();
    [
        "--images",
        dir.join("imgs").to_str().unwrap(),
        "--poses",
        dir.join("poses.txt").to_str().unwrap(),
        "--calib",
        real.join("kitti_calib/Tr_velo_to_cam.txt").to_str().unwrap(),
        "--kitti-seq",
        "0",
    ]
    .map(String::from)
    .to_vec()
}

/// The shipped BEV model reads the images, encodes them into keyframes, finds each revisit
/// query's place among the database frames and registers the positive pairs and the
/// own-pass control pairs, with the report's keys; the baselines run on the same queries.
#[test]
fn eval_bev_finds_and_registers_real_revisits() {
    let dir = tempfile::tempdir().unwrap();
    small_sequence(dir.path());
    let mut args: Vec<String> = vec!["eval-bev".into()];
    args.extend(input_args(dir.path()));
    args.extend(["--split", "100", "--gap", "0", "--pair-step", "3", "--json"].map(String::from));
    let argv: Vec<&str> = args.iter().map(String::as_str).collect();
    let v: serde_json::Value = serde_json::from_str(&run_ok("findernet", &argv)).unwrap();
    let queries = v["queries"].as_u64().unwrap();
    assert_eq!(queries, 14, "every revisit frame has a database frame within 5 m");
    assert_eq!(v["recall_at_1"].as_f64().unwrap(), 1.0, "{}", v["misses"]);
    assert!(v["rotated"]["recall_at_1"].as_f64().unwrap() >= 0.9, "{}", v["rotated"]["misses"]);
    let reg = &v["registration"];
    assert!(reg["success_rate"].as_f64().unwrap() >= 0.8, "{reg}");
    assert!(reg["te_median_m"].as_f64().unwrap() < 0.5, "{reg}");
    assert!(v["rotated"]["registration"]["success_rate"].as_f64().unwrap() >= 0.7);
    let own_pass = &v["same_pass_registration"];
    assert!(own_pass["pairs"].as_u64().unwrap() > 0, "{own_pass}");
    assert!(own_pass["success_rate"].as_f64().unwrap() >= 0.7, "{own_pass}");
    for ap in ["ap_fn", "ap_fp"] {
        let ap = v[ap].as_f64().unwrap();
        assert!(ap > 0.5 && ap <= 1.0, "{v}");
    }
    assert!(v["query_ms_median"].as_f64().unwrap() > 0.0);
    let search_ms = v["search_ms_median"].as_f64().unwrap();
    assert!(search_ms > 0.0 && search_ms <= v["query_ms_median"].as_f64().unwrap(), "{v}");
    assert_eq!(v["config"]["search"]["verify_yaw_hypotheses"], 1, "the validation split's choice");
    assert_eq!(v["config"]["search"]["key_turns"], 1);
    let dense = &v["config"]["register"]["correlation"];
    // The dense translation search is on, as chosen on the validation split (f32 values).
    assert_eq!(dense["max_shift_m"].as_f64(), Some(10.0), "{dense}");
    assert!((dense["min_score"].as_f64().unwrap() - 0.4).abs() < 1e-6, "{dense}");
    assert!(reg["by_correlation"].as_u64().unwrap() <= reg["registered"].as_u64().unwrap(), "{reg}");
    for name in ["scan_context_density", "scan_context_ring_key", "findernet_key_only"] {
        let r = v["baselines"][name]["recall_at_1"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&r), "{name}: {r}");
    }
}

/// The place search's options reach the search: with three keys per database frame, three
/// DYT yaws per verification and the most inliers deciding, the report records them and
/// still finds every revisit; a key count of 0 and a fraction over 1 are refused as usage
/// errors that name the flag.
#[test]
fn eval_bev_takes_the_search_options() {
    let dir = tempfile::tempdir().unwrap();
    small_sequence(dir.path());
    let mut args: Vec<String> = vec!["eval-bev".into()];
    args.extend(input_args(dir.path()));
    let search = ["--split", "100", "--gap", "0", "--pair-step", "0", "--no-rotated", "--no-ap", "--no-baselines"];
    args.extend(search.map(String::from));
    let bad = args.clone();
    let options = [
        "--key-turns",
        "3",
        "--verify-yaw-hypotheses",
        "3",
        "--verify-fraction",
        "1",
        "--min-inliers",
        "6",
        "--choose",
        "overlap",
    ];
    args.extend(options.map(String::from));
    args.push("--json".into());
    let argv: Vec<&str> = args.iter().map(String::as_str).collect();
    let v: serde_json::Value = serde_json::from_str(&run_ok("findernet", &argv)).unwrap();
    let search = &v["config"]["search"];
    assert_eq!(search["key_turns"], 3);
    assert_eq!(search["verify_yaw_hypotheses"], 3);
    assert_eq!(search["verify_fraction"], 1.0);
    assert_eq!(search["min_inliers"], 6);
    assert_eq!(search["choose"], "overlap");
    assert_eq!(v["recall_at_1"].as_f64().unwrap(), 1.0, "{}", v["misses"]);
    for (flag, value) in [("--key-turns", "0"), ("--verify-fraction", "1.5"), ("--choose", "nearest")] {
        let mut bad = bad.clone();
        bad.extend([flag, value].map(String::from));
        let argv: Vec<&str> = bad.iter().map(String::as_str).collect();
        let out = crate::util::run("findernet", &argv);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{flag} {value}: a usage error: {err}");
        assert!(err.contains(flag), "{err}");
    }
}

/// A few training steps write a model that `eval-bev` then reads; a model without a key
/// and a missing split are refused with a reason.
#[test]
fn train_bev_writes_a_model_eval_bev_reads() {
    let dir = tempfile::tempdir().unwrap();
    small_sequence(dir.path());
    let model = dir.path().join("model");
    let mut args: Vec<String> = vec!["train-bev".into()];
    args.extend(input_args(dir.path()));
    args.extend(
        [
            "--frames",
            "0..114",
            "--holdout",
            "100..114",
            "--val-gap",
            "0",
            "--steps",
            "2",
            "--mine-every",
            "1",
            "--batch",
            "4",
            "-o",
            model.to_str().unwrap(),
        ]
        .map(String::from),
    );
    let argv: Vec<&str> = args.iter().map(String::as_str).collect();
    run_ok("findernet", &argv);
    assert!(model.join("model.bpk").is_file() && model.join("place_metrics.csv").is_file());
    let mut eval: Vec<String> = vec!["eval-bev".into()];
    eval.extend(input_args(dir.path()));
    eval.extend(
        [
            "--split",
            "100",
            "--gap",
            "0",
            "--pair-step",
            "0",
            "--no-rotated",
            "--no-ap",
            "--no-baselines",
            "--json",
            "--model",
            model.to_str().unwrap(),
        ]
        .map(String::from),
    );
    let argv: Vec<&str> = eval.iter().map(String::as_str).collect();
    let v: serde_json::Value = serde_json::from_str(&run_ok("findernet", &argv)).unwrap();
    assert!(v["recall_at_1"].as_f64().is_some());
    let mut nosplit: Vec<String> =
        vec!["eval-bev".into(), "--images".into(), dir.path().join("imgs").to_str().unwrap().into()];
    nosplit.extend(["--poses".into(), dir.path().join("poses.txt").to_str().unwrap().into()]);
    let argv: Vec<&str> = nosplit.iter().map(String::as_str).collect();
    assert!(run_err("findernet", &argv).contains("--split"));
}
