//! `findernet canon`, `dem` and `inspect` on real scans and on bad input.

use crate::util::{real_data, run_err, run_ok};

/// `canon --json` on real KITTI gives the documented keys: a level car at 1.5-2.0 m.
#[test]
fn canon_json_on_real_kitti() {
    let scan = real_data().join("kitti00_samples/000198.bin");
    let out = run_ok("findernet", &["canon", scan.to_str().unwrap(), "--json"]);
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    let h = v["ground_height_m"].as_f64().unwrap();
    assert!((1.5..=2.0).contains(&h), "{h}");
    assert!(v["roll_deg"].as_f64().unwrap().abs() < 3.0);
    assert!(v["pitch_deg"].as_f64().unwrap().abs() < 3.0);
    assert!(v["inliers"].as_u64().unwrap() > 1000);
}

/// The PCD and PLY copies of the small_gicp pair canonicalise to the same result.
#[test]
fn canon_same_on_ply_and_pcd_copies() {
    let d = real_data().join("registration_pairs");
    let a = run_ok("findernet", &["canon", d.join("small_gicp/source.ply").to_str().unwrap(), "--json"]);
    let b = run_ok("findernet", &["canon", d.join("fast_gicp/251371071.pcd").to_str().unwrap(), "--json"]);
    assert_eq!(a, b);
}

/// `dem` writes a PNG of the requested size and a raw f32 file of cells^2 values.
#[test]
fn dem_writes_png_and_raw() {
    let dir = tempfile::tempdir().unwrap();
    let (png, raw) = (dir.path().join("d.png"), dir.path().join("d.f32"));
    let scan = real_data().join("kitti00_samples/000094.bin");
    let out = run_ok(
        "findernet",
        &[
            "dem",
            scan.to_str().unwrap(),
            "-o",
            png.to_str().unwrap(),
            "--raw",
            raw.to_str().unwrap(),
            "--cells",
            "96",
            "--resolution",
            "0.5",
            "--json",
        ],
    );
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["cells"], 96);
    assert!(v["occupied_cells"].as_u64().unwrap() > 500);
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    assert_eq!(u32::from_be_bytes(bytes[16..20].try_into().unwrap()), 96, "PNG width");
    assert_eq!(std::fs::metadata(&raw).unwrap().len(), 96 * 96 * 4);
}

/// `inspect` reports the point count of the NCLT scan, whose format it detects.
#[test]
fn inspect_nclt() {
    let scan = real_data().join("other/nclt_1326652795280148.bin");
    let v: serde_json::Value =
        serde_json::from_str(&run_ok("findernet", &["inspect", scan.to_str().unwrap(), "--json"])).unwrap();
    assert_eq!(v["format"], "NcltBin");
    assert_eq!(v["points"], 188368 / 8);
}

/// Bad input gives a clear error naming the file and the problem, never a panic.
#[test]
fn bad_scans_fail_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let truncated = dir.path().join("truncated.bin");
    std::fs::write(&truncated, [0u8; 17]).unwrap();
    let err = run_err("findernet", &["canon", truncated.to_str().unwrap()]);
    assert!(err.contains("truncated.bin") && err.contains("multiple of 16"), "{err}");

    let empty = dir.path().join("empty.bin");
    std::fs::write(&empty, []).unwrap();
    let err = run_err("findernet", &["canon", empty.to_str().unwrap()]);
    assert!(err.contains("empty.bin") && err.contains("no finite points"), "{err}");

    let nan = dir.path().join("nan.bin");
    let bytes: Vec<u8> = (0..4000).flat_map(|_| [f32::NAN, 1.0, 2.0, 0.5]).flat_map(f32::to_le_bytes).collect();
    std::fs::write(&nan, bytes).unwrap();
    let err = run_err("findernet", &["dem", nan.to_str().unwrap(), "-o", dir.path().join("x.png").to_str().unwrap()]);
    assert!(err.contains("4000 dropped"), "{err}");

    // A scan of a wall only: no ground.
    let wall = dir.path().join("wall.bin");
    let bytes: Vec<u8> = (0..5000)
        .flat_map(|i| [6.0, (i % 100) as f32 * 0.1 - 5.0, (i / 100) as f32 * 0.1 - 2.0, 0.5])
        .flat_map(f32::to_le_bytes)
        .collect();
    std::fs::write(&wall, bytes).unwrap();
    let err = run_err("findernet", &["canon", wall.to_str().unwrap()]);
    assert!(err.contains("wall.bin") && err.contains("no ground plane"), "{err}");

    let err = run_err("findernet", &["inspect", dir.path().join("missing.pcd").to_str().unwrap()]);
    assert!(err.contains("missing.pcd"), "{err}");
}
