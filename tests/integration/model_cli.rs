//! `findernet encode`, `train`, `eval` and `register` through the executable.

use crate::util::{real_data, run_err, run_ok};

/// `encode --json` on a real KITTI scan reports the whole message size against the raw scan
/// (float32 x, y, z, intensity) and writes exactly that many bytes, at most the 1.2 KB of
/// issue 15's line (965 bytes with the context coder, 1205 with zstd alone).
#[test]
fn encode_real_kitti_scan() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("kf.bin");
    let scan = real_data().join("kitti00_samples/000094.bin");
    let v: serde_json::Value = serde_json::from_str(&run_ok(
        "findernet",
        &["encode", scan.to_str().unwrap(), "-o", out.to_str().unwrap(), "--json"],
    ))
    .unwrap();
    let bytes = v["bytes"].as_u64().unwrap();
    assert_eq!(std::fs::metadata(&out).unwrap().len(), bytes);
    assert_eq!(v["raw_bytes"].as_u64().unwrap(), std::fs::metadata(&scan).unwrap().len());
    let ratio = v["ratio"].as_f64().unwrap();
    assert!((ratio - v["raw_bytes"].as_f64().unwrap() / bytes as f64).abs() < 1e-9);
    assert!(bytes <= 1200, "a real KITTI scan's keyframe is at most 1.2 KB, got {bytes}");
}

/// A retrained ablation given to a command that runs the whole method (here `encode`) is
/// refused by name instead of being canonicalised and turned by the DYT it was trained
/// without.
#[test]
fn an_ablation_model_is_refused_where_the_whole_method_runs() {
    let scan = real_data().join("kitti00_samples/000094.bin");
    let ablation = concat!(env!("CARGO_MANIFEST_DIR"), "/../common/weights/ablations/no_dyt");
    let err = run_err("findernet", &["encode", scan.to_str().unwrap(), "--model", ablation]);
    assert!(err.contains("trained as the ablation NoDyt"), "{err}");
}

/// A short training run on a generated sequence, then the evaluation with that model on a
/// different generated sequence (the ground vehicle along KITTI 00): every protocol and
/// baseline is reported, and the evaluation's own check holds (oracle 1, shuffled far less).
#[test]
fn train_then_eval_on_generated_sequences() {
    let dir = tempfile::tempdir().unwrap();
    let (train_seq, test_seq, model) = (dir.path().join("s1"), dir.path().join("s4"), dir.path().join("m"));
    run_ok("findernet-sim", &["generate", "--seq", "1", "--out", train_seq.to_str().unwrap(), "--frames", "60"]);
    kitti_test_sequence(&test_seq);
    let log = run_ok(
        "findernet",
        &[
            "train",
            "--seq",
            train_seq.to_str().unwrap(),
            "-o",
            model.to_str().unwrap(),
            "--epochs",
            "1",
            "--triplets-per-epoch",
            "16",
            "--cells",
            "64",
            "--resolution",
            "0.8",
        ],
    );
    assert!(log.contains("model written"), "{log}");
    // A peer run from outside (the file scripts/peers/map_closures.sh writes) that names each
    // query's nearest earlier frame, when it lies within the loop radius: scored with the same
    // protocol and labels, it must score like the oracle.
    let peer = dir.path().join("peer.json");
    std::fs::write(&peer, oracle_peer_run(&test_seq.join("poses.txt")).to_string()).unwrap();
    let v: serde_json::Value = serde_json::from_str(&run_ok(
        "findernet",
        &[
            "eval",
            "--seq",
            test_seq.to_str().unwrap(),
            "--model",
            model.to_str().unwrap(),
            "--json",
            "--pairs-query-step",
            "20",
            "--closure-step",
            "4",
            "--map-closures",
            peer.to_str().unwrap(),
        ],
    ))
    .unwrap();
    let mc = &v["baselines"]["map_closures"];
    assert_eq!(mc["recall_at_1"], 1.0, "{mc}");
    assert_eq!(mc["ap_fn"], 1.0, "{mc}");
    assert_eq!(mc["queries_with_loop"], v["queries_with_loop"], "{mc}");
    // A run made on another sequence is refused by name, before the evaluation starts.
    let mut other = oracle_peer_run(&test_seq.join("poses.txt"));
    other["frames"] = 169.into();
    std::fs::write(&peer, other.to_string()).unwrap();
    let err = crate::util::run_err(
        "findernet",
        &[
            "eval",
            "--seq",
            test_seq.to_str().unwrap(),
            "--model",
            model.to_str().unwrap(),
            "--map-closures",
            peer.to_str().unwrap(),
        ],
    );
    assert!(err.contains("ran on 169 frames, the sequence has 170"), "{err}");
    for key in ["ap_fp", "ap_fn", "ap_pairs", "yaw_err_median_deg", "recall_at_k", "gated_ap_uses_ground_truth"] {
        assert!(v.get(key).is_some(), "missing {key} in {v}");
    }
    for b in ["scancontext", "no_canonicalisation", "no_dyt"] {
        assert!(v["baselines"][b].get("ap_fn").is_some(), "baseline {b} missing");
    }
    for key in ["te_median_m", "re_median_deg", "success_rate"] {
        assert!(v.get(key).is_some(), "missing {key} in {v}");
        assert!(v["baselines"]["icp"].get(key).is_some(), "ICP baseline misses {key}");
        assert!(v["baselines"]["icp_from_scancontext_yaw"].get(key).is_some(), "ICP from SC's yaw misses {key}");
    }
    for b in ["scancontext", "scancontext_python", "scancontext_canonical"] {
        assert!(
            v["baselines"][b]["recall_at_1"].as_f64().is_some() && v["baselines"][b]["ms_per_query"].as_f64().is_some(),
            "{b}"
        );
    }
    assert_eq!(v["frames"], 170);
    // The retrieval's recalls: all K candidates hold at least what their first ten hold, in
    // the key's order and after re-ranking; the closure says which yaws it searched.
    let recall = |key: &str| v[key].as_f64().unwrap_or_else(|| panic!("missing {key} in {v}"));
    assert!(recall("recall_at_k") >= recall("key_recall_at_10").max(recall("reranked_recall_at_10")), "{v}");
    assert_eq!(v["protocol"]["k"], findernet::eval::place::PlaceEvalConfig::default().k as u64);
    let searched = &v["closure_protocol"]["yaw_search"];
    assert_eq!(searched["yaw_fan_steps"], findernet::eval::sequence::closure_register_config().yaw_fan_steps as u64);
    // The evaluation's own check on the same frames and labels: ranking by the true distance
    // scores 1 under every protocol, a random ranking far less.
    let (oracle, shuffled) = (&v["sanity"]["oracle"], &v["sanity"]["shuffled"]);
    assert!(oracle["queries_with_loop"].as_u64().unwrap() > 0, "{oracle}");
    for key in ["ap_fp", "ap_fn", "recall_at_1", "ap_pairs", "gated_ap_uses_ground_truth"] {
        assert!((oracle[key].as_f64().unwrap() - 1.0).abs() < 1e-9, "oracle {key}: {oracle}");
        assert!(shuffled[key].as_f64().unwrap() < 0.5, "shuffled {key}: {shuffled}");
    }
}

/// The test family with real revisits early on, into `out`: the ground vehicle along KITTI
/// 00 (every 10th pose; its 170 frames hold 7 loop queries under LCDNet's protocol).
fn kitti_test_sequence(out: &std::path::Path) {
    let real = crate::util::real_data();
    let (poses, calib) = (real.join("kitti_poses/00.txt"), real.join("kitti_calib/Tr_velo_to_cam.txt"));
    let (poses, calib, out) = (poses.to_str().unwrap(), calib.to_str().unwrap(), out.to_str().unwrap());
    let args = ["generate", "--preset", "kitti", "--poses", poses, "--calib", calib, "--kitti-seq", "0"];
    run_ok("findernet-sim", &[&args[..], &["--stride", "10", "--out", out, "--frames", "170"]].concat());
}

/// A retrained ablation (`train-place --ablate no-dyt`) is scored by `eval --ablation-model`
/// beside the whole model under its own key; given as the model itself, it is refused by
/// name, and so is a whole model given as an ablation.
#[test]
fn eval_scores_a_retrained_ablation_beside_the_model() {
    let dir = tempfile::tempdir().unwrap();
    let (train_seq, test_seq) = (dir.path().join("s1"), dir.path().join("k00"));
    let seq = train_seq.to_str().unwrap();
    run_ok("findernet-sim", &["generate", "--seq", "1", "--out", seq, "--frames", "60"]);
    kitti_test_sequence(&test_seq);
    let train = |out: &str, ablate: Option<&str>| {
        let path = dir.path().join(out).to_str().unwrap().to_owned();
        let mut args = vec!["train-place", "--seq", seq, "--val", seq, "-o", &path, "--steps", "1", "--batch", "2"];
        args.extend(["--mine-every", "1"]);
        if let Some(a) = ablate {
            args.extend(["--ablate", a]);
        }
        run_ok("findernet", &args);
        path
    };
    let (whole, no_dyt) = (train("whole", None), train("no_dyt", Some("no-dyt")));
    let test = test_seq.to_str().unwrap();
    let eval = |model: &str, ablation: &str| {
        let args = ["eval", "--seq", test, "--model", model, "--no-closure", "--json", "--ablation-model", ablation];
        args.into_iter().map(str::to_owned).collect::<Vec<_>>()
    };
    let run = |args: Vec<String>| run_ok("findernet", &args.iter().map(String::as_str).collect::<Vec<_>>());
    let v: serde_json::Value = serde_json::from_str(&run(eval(&whole, &no_dyt))).unwrap();
    assert!(v["queries_with_loop"].as_u64().unwrap() > 0, "{v}");
    let r = &v["baselines"]["retrained_no_dyt"];
    assert!(r["ap_fn"].as_f64().is_some() && r["recall_at_k"].as_f64().is_some(), "{r}");
    assert_eq!(r["queries_with_loop"], v["queries_with_loop"], "{r}");
    assert!(v["baselines"].get("retrained_no_canonicalisation").is_none());
    let refused =
        |args: Vec<String>| crate::util::run_err("findernet", &args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(refused(eval(&no_dyt, &no_dyt)).contains("trained as the ablation NoDyt"));
    assert!(refused(eval(&whole, &whole)).contains("not an ablation"));
}

/// `register --json` on the consecutive KITTI 00 pair 94/95: the transform maps 95 into 94
/// within 0.3 m and 1 degree of the ground truth given with `--truth`, and every key is there;
/// `--refine` adds an ICP result on the raw clouds, reported separately.
#[test]
fn register_real_kitti_pair() {
    let dir = tempfile::tempdir().unwrap();
    let truth = dir.path().join("t.txt");
    // KITTI 00 ground truth T_94_95 = inv(Tr) inv(P_94) P_95 Tr, computed from
    // kitti_poses/00.txt and Tr_velo_to_cam (00-02).
    std::fs::write(
        &truth,
        "0.999766908 0.021564696 0.000834698 0.474435615\n\
         -0.021563602 0.999766799 -0.001295124 -0.015081705\n\
         -0.000862430 0.001276825 0.999998724 0.009165135\n\
         0 0 0 1\n",
    )
    .unwrap();
    let k = real_data().join("kitti00_samples");
    let (a, b) = (k.join("000094.bin"), k.join("000095.bin"));
    let v: serde_json::Value = serde_json::from_str(&run_ok(
        "findernet",
        &[
            "register",
            a.to_str().unwrap(),
            b.to_str().unwrap(),
            "--truth",
            truth.to_str().unwrap(),
            "--refine",
            "--json",
        ],
    ))
    .unwrap();
    assert_eq!(v["transform"].as_array().unwrap().len(), 16);
    for key in ["yaw_deg", "dyt_yaw_deg", "seed_yaw_deg", "inliers", "distance", "timings_ms"] {
        assert!(v.get(key).is_some(), "missing {key} in {v}");
    }
    // The yaw search chosen for the closure on the development world is the default here too.
    let chosen = findernet::eval::sequence::closure_register_config();
    assert_eq!(v["yaw_search"]["fan_steps"], chosen.yaw_fan_steps as u64, "{v}");
    assert_eq!(v["yaw_search"]["hypotheses"], chosen.yaw_hypotheses as u64, "{v}");
    let (te, re) = (v["te_m"].as_f64().unwrap(), v["re_deg"].as_f64().unwrap());
    assert!(te <= 0.3 && re <= 1.0, "TE {te} m, RE {re} deg: {v}");
    // ICP on the raw clouds, started there, is reported apart and lands closer still.
    let refined = &v["refined"];
    assert_eq!(refined["transform"].as_array().unwrap().len(), 16);
    assert!(refined["te_m"].as_f64().unwrap() <= 0.1, "refined: {refined}");
}

/// `register` on a scan with no ground plane fails cleanly, naming the scan.
#[test]
fn register_rejects_a_scan_without_ground() {
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("wall.bin");
    // A vertical wall only: no ground plane under the sensor.
    let mut bytes = Vec::new();
    for i in 0..2000 {
        for v in [10.0f32, (i % 50) as f32 * 0.2 - 5.0, (i / 50) as f32 * 0.2 - 2.0, 0.5] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    std::fs::write(&empty, bytes).unwrap();
    let a = real_data().join("kitti00_samples/000094.bin");
    let err = crate::util::run_err("findernet", &["register", a.to_str().unwrap(), empty.to_str().unwrap()]);
    assert!(err.contains("wall.bin"), "{err}");
}

/// `register` on two scans that cannot be registered (flat ground, nothing on it: no
/// keypoints) still reports the learned distance and the DYT yaw, with `registered: false`
/// and the reason, writes its pictures, and exits non-zero; a yaw search that cannot run
/// is refused by name.
#[test]
fn register_reports_a_failed_registration() {
    let dir = tempfile::tempdir().unwrap();
    let flat = dir.path().join("flat.bin");
    let mut bytes = Vec::new();
    for i in 0..120 {
        for j in 0..120 {
            let (x, y) = (i as f32 * 0.3 - 18.0, j as f32 * 0.3 - 18.0);
            for v in [x, y, -1.73, 0.5] {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
        }
    }
    std::fs::write(&flat, bytes).unwrap();
    let dump = dir.path().join("dump");
    let f = flat.to_str().unwrap();
    let out = crate::util::run("findernet", &["register", f, f, "--json", "--dump", dump.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    assert_eq!(v["registered"], false, "{v}");
    assert!(v["reason"].as_str().unwrap().contains("no consensus"), "{v}");
    assert!(v["distance"].as_f64().is_some() && v["dyt_yaw_deg"].as_f64().is_some(), "{v}");
    assert!(std::fs::read_dir(&dump).unwrap().count() >= 2, "the pictures are written");
    // A yaw search that cannot run is refused by name before anything is encoded.
    let err = crate::util::run_err("findernet", &["register", f, f, "--yaw-hypotheses", "0"]);
    assert!(err.contains("--yaw-hypotheses"), "{err}");
}

/// A peer run whose candidate for each query (frame >= 100, database j < i - 50) is its
/// nearest database frame in plan, when that lies within 4 m: the labels' own answer.
fn oracle_peer_run(poses: &std::path::Path) -> serde_json::Value {
    let xy: Vec<(f64, f64)> = std::fs::read_to_string(poses)
        .unwrap()
        .lines()
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|t| t.parse().unwrap()).collect();
            (v[3], v[7])
        })
        .collect();
    let dist = |i: usize, j: usize| (xy[i].0 - xy[j].0).hypot(xy[i].1 - xy[j].1);
    let records: Vec<serde_json::Value> = (100..xy.len())
        .filter_map(|i| {
            let j = (0..i - 50).min_by(|&a, &b| dist(i, a).total_cmp(&dist(i, b)))?;
            (dist(i, j) <= 4.0).then(|| serde_json::json!({"query": i, "candidate": j, "score": 1.0}))
        })
        .collect();
    assert!(!records.is_empty(), "the test sequence has loops");
    serde_json::json!({"method": "MapClosures", "frames": xy.len(), "seconds": 1.0, "records": records})
}
