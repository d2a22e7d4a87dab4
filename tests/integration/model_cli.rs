//! `findernet encode`, `train` and `eval` through the executable.

use crate::util::{real_data, run_ok};

/// `encode --json` on a real KITTI scan reports the whole message size against the raw scan
/// (float32 x, y, z, intensity) and writes exactly that many bytes.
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
    assert!(bytes < 8000, "a keyframe is a few kilobytes, got {bytes}");
}

/// A short training run on a generated sequence, then the evaluation with that model on a
/// different generated sequence: every protocol and baseline is reported.
#[test]
fn train_then_eval_on_generated_sequences() {
    let dir = tempfile::tempdir().unwrap();
    let (train_seq, test_seq, model) = (dir.path().join("s1"), dir.path().join("s4"), dir.path().join("m"));
    run_ok("findernet-sim", &["generate", "--seq", "1", "--out", train_seq.to_str().unwrap(), "--frames", "60"]);
    run_ok("findernet-sim", &["generate", "--seq", "4", "--out", test_seq.to_str().unwrap(), "--frames", "170"]);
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
        ],
    ))
    .unwrap();
    for key in ["ap_fp", "ap_fn", "ap_pairs", "yaw_err_median_deg", "recall_at_k", "gated_ap_uses_ground_truth"] {
        assert!(v.get(key).is_some(), "missing {key} in {v}");
    }
    for b in ["scancontext", "no_canonicalisation", "no_dyt"] {
        assert!(v["baselines"][b].get("ap_fn").is_some(), "baseline {b} missing");
    }
    assert_eq!(v["frames"], 170);
}
