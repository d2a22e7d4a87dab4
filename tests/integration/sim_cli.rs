//! `findernet-sim generate` and `world`, and `findernet canon-eval` on their output.

use std::path::Path;

use crate::util::{run_err, run_ok};

fn tree_bytes(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    for sub in [dir.to_path_buf(), dir.join("velodyne")] {
        let mut names: Vec<_> =
            std::fs::read_dir(&sub).unwrap().map(|e| e.unwrap().path()).filter(|p| p.is_file()).collect();
        names.sort();
        for p in names {
            out.push((p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read(&p).unwrap()));
        }
    }
    out
}

/// Two runs with the same sequence write byte-identical datasets in KITTI layout.
#[test]
fn generate_is_byte_identical() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    for out in [&a, &b] {
        let s = run_ok(
            "findernet-sim",
            &["generate", "--preset", "luf", "--seq", "4", "--out", out.to_str().unwrap(), "--frames", "4", "--json"],
        );
        let v: serde_json::Value = serde_json::from_str(&s).unwrap();
        assert_eq!(v["frames"], 4);
    }
    let (ta, tb) = (tree_bytes(&a), tree_bytes(&b));
    assert_eq!(ta.len(), 8, "meta.json, odometry.txt, poses.txt, times.txt and 4 scans");
    assert!(ta == tb, "same seed, different bytes");
    let meta: serde_json::Value = serde_json::from_slice(&ta[0].1).unwrap();
    assert_eq!(meta["spec"]["world"]["seed"], 0x5EED_0104u64, "the benchmark world 4 has its own seed");
    assert_eq!(meta["spec"]["lidar"]["name"], "os0-64");
    for factor in ["geometry", "dynamics", "aliasing", "sensor", "motion"] {
        assert_eq!(meta["spec"]["realism"][factor], true, "{factor} is on in the preset");
    }
    let town = &meta["spec"]["world"]["town"];
    assert_eq!((town["template_fraction"].as_f64(), town["open_block_fraction"].as_f64()), (Some(0.3), Some(0.15)));
    // `--without all` gives the first round's world 4; an unknown factor is refused.
    let old = dir.path().join("old");
    run_ok(
        "findernet-sim",
        &["generate", "--seq", "4", "--without", "all", "--out", old.to_str().unwrap(), "--frames", "1"],
    );
    let meta: serde_json::Value = serde_json::from_slice(&tree_bytes(&old)[0].1).unwrap();
    assert_eq!(meta["spec"]["world"]["seed"], 0x5EED_0004u64);
    let err =
        run_err("findernet-sim", &["generate", "--without", "rain", "--out", dir.path().join("x").to_str().unwrap()]);
    assert!(err.contains("rain") && err.contains("geometry"), "{err}");
}

/// The canonicaliser evaluation runs on a generated sequence (realistic sensor, clutter and
/// motion, flown low: without the geometry factor, whose flights at 30-40 m leave a 35 m
/// range sensor without ground in view) and meets the accuracy target.
#[test]
fn canon_eval_on_generated_sequence() {
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("s1");
    let out = seq.to_str().unwrap();
    run_ok(
        "findernet-sim",
        &["generate", "--seq", "1", "--without", "geometry", "--out", out, "--frames", "40", "--agent", "2"],
    );
    let v: serde_json::Value =
        serde_json::from_str(&run_ok("findernet", &["canon-eval", "--seq", seq.to_str().unwrap(), "--json"])).unwrap();
    assert_eq!(v["frames"], 40);
    assert_eq!(v["failures"].as_array().unwrap().len(), 0);
    assert!(v["roll_err_deg"]["median"].as_f64().unwrap() < 0.5, "{v}");
    assert!(v["pitch_err_deg"]["p95"].as_f64().unwrap() < 1.5, "{v}");
}

/// A ground vehicle follows the real KITTI 00 trajectory with the HDL-64E geometry, through a
/// town with the aliasing factor (`--aliasing-scale` scales its shares, and needs it on).
#[test]
fn generate_kitti_ground_vehicle() {
    let real = crate::util::real_data();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("k");
    run_ok(
        "findernet-sim",
        &[
            "generate",
            "--preset",
            "kitti",
            "--poses",
            real.join("kitti_poses/00.txt").to_str().unwrap(),
            "--calib",
            real.join("kitti_calib/Tr_velo_to_cam.txt").to_str().unwrap(),
            "--kitti-seq",
            "0",
            "--out",
            out.to_str().unwrap(),
            "--frames",
            "2",
            "--aliasing-scale",
            "2",
        ],
    );
    // The aliasing factor is on along a recorded path too, here at twice its shares.
    let meta: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("meta.json")).unwrap()).unwrap();
    let town = &meta["spec"]["world"]["town"];
    let shares = [town["template_fraction"].as_f64().unwrap(), town["open_block_fraction"].as_f64().unwrap()];
    assert!((shares[0] - 0.6).abs() < 1e-6 && (shares[1] - 0.3).abs() < 1e-6, "{shares:?}");
    let x = dir.path().join("x");
    let err = run_err(
        "findernet-sim",
        &["generate", "--without", "aliasing", "--aliasing-scale", "2", "--out", x.to_str().unwrap()],
    );
    assert!(err.contains("--aliasing-scale needs the aliasing factor"), "{err}");
    let scan = out.join("velodyne/000001.bin");
    let n = std::fs::metadata(&scan).unwrap().len() / 16;
    assert!((100_000..=130_000).contains(&n), "{n} points");
    let v: serde_json::Value =
        serde_json::from_str(&run_ok("findernet", &["canon", scan.to_str().unwrap(), "--json"])).unwrap();
    assert!((v["ground_height_m"].as_f64().unwrap() - 1.73).abs() < 0.15, "{v}");
}

/// `world` draws a PNG; bad arguments are refused with a reason.
#[test]
fn world_png_and_argument_errors() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("w.png");
    run_ok("findernet-sim", &["world", "--seq", "2", "-o", png.to_str().unwrap(), "--mpp", "2"]);
    assert_eq!(&std::fs::read(&png).unwrap()[1..4], b"PNG");
    let err = run_err("findernet-sim", &["generate", "--seq", "9", "--out", dir.path().join("x").to_str().unwrap()]);
    assert!(err.contains("1 to 5"), "{err}");
    let err =
        run_err("findernet-sim", &["generate", "--preset", "kitti", "--out", dir.path().join("y").to_str().unwrap()]);
    assert!(err.contains("--poses"), "{err}");
}

/// `generate --format mcap` writes the flight as one ROS 2 bag beside the text files, and
/// the same scans as the KITTI layout: `findernet inspect` names its PointCloud2, truth and
/// odometry topics with their counts, and the bag's second scan is the folder's second;
/// the other layout written into the same folder replaces the bag.
#[test]
fn generate_writes_a_ros2_bag() {
    let dir = tempfile::tempdir().unwrap();
    let (bag_dir, folder) = (dir.path().join("bag"), dir.path().join("kitti"));
    for (out, format) in [(&bag_dir, "mcap"), (&folder, "kitti")] {
        run_ok(
            "findernet-sim",
            &["generate", "--seq", "4", "--frames", "3", "--format", format, "--out", out.to_str().unwrap()],
        );
    }
    assert!(!bag_dir.join("velodyne").exists() && bag_dir.join("poses.txt").exists());
    let bag = bag_dir.join("flight.mcap");
    let v: serde_json::Value =
        serde_json::from_str(&run_ok("findernet", &["inspect", bag.to_str().unwrap(), "--json"])).unwrap();
    let topics = v["topics"].as_array().unwrap();
    let find = |t: &str| topics.iter().find(|x| x["topic"] == t).unwrap_or_else(|| panic!("no {t} in {v}"));
    assert_eq!(find("/lidar/points")["schema"], "sensor_msgs/msg/PointCloud2");
    assert_eq!(find("/lidar/points")["messages"], 3);
    assert!((find("/lidar/points")["rate_hz"].as_f64().unwrap() - 5.0).abs() < 0.5, "{v}");
    assert_eq!(find("/ground_truth/pose")["schema"], "geometry_msgs/msg/PoseStamped");
    assert_eq!(find("/odometry")["schema"], "nav_msgs/msg/Odometry");
    assert!(v["damage"].is_null(), "{v}");
    let scan = |args: &[&str]| -> serde_json::Value { serde_json::from_str(&run_ok("findernet", args)).unwrap() };
    let from_bag = scan(&["inspect", bag.to_str().unwrap(), "--frame", "1", "--json"]);
    let from_file = scan(&["inspect", folder.join("velodyne/000001.bin").to_str().unwrap(), "--json"]);
    assert_eq!(from_bag["points"], from_file["points"]);
    assert_eq!(from_bag["range_m"], from_file["range_m"]);
    let err = run_err("findernet", &["inspect", bag.to_str().unwrap(), "--frame", "1", "--topic", "/ouster/points"]);
    assert!(err.contains("no topic /ouster/points") && err.contains("/lidar/points"), "{err}");
    // Written again in the other layout, the folder holds one flight, not two.
    run_ok("findernet-sim", &["generate", "--seq", "4", "--frames", "1", "--out", bag_dir.to_str().unwrap()]);
    assert!(!bag.exists() && bag_dir.join("velodyne/000000.bin").exists());
}
