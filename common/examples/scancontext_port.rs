//! Which of the Python port's differences from the C++ moves Scan Context's figures?
//!
//! Scan Context in the sensor frame (+2 m) on the frames of one sequence, as the reference
//! C++ computes it, with each of the authors' Python port's three differences switched on
//! alone (0.5 m voxels; points beyond 80 m in the last ring; heights below zero read as
//! empty), and with all three (the port). Every variant runs the same search and is scored
//! by `findernet eval`'s protocol and labels (a loop: an earlier frame at least 50 frames back
//! within 4 m in plan). Prints one JSON report with its provenance.
//!
//!     cargo run --release -p findernet --example scancontext_port -- data/luf4 > report.json

use anyhow::{Context, Result};
use clap::Parser;
use findernet::baseline::scancontext::{MAX_RADIUS, PortDifferences, REFERENCE_LIDAR_HEIGHT, ScanContext};
use findernet::dataset::Sequence;
use findernet::eval::place::{PlaceEvalConfig, Truth, evaluate_scancontext};
use findernet::eval::provenance::Provenance;
use findernet::eval::sequence::{PlaceFigures, plan_positions};
use rayon::prelude::*;

/// Scan Context with the Python port's differences one at a time, on one sequence.
#[derive(Parser)]
struct Args {
    /// Sequence folder (KITTI layout with poses.txt).
    seq: std::path::PathBuf,
}

/// The variants: the reference, each difference alone, all three.
fn variants() -> Vec<(&'static str, PortDifferences)> {
    let none = PortDifferences::NONE;
    vec![
        ("reference", none),
        ("voxels", PortDifferences { voxels: true, ..none }),
        ("far_in_last_ring", PortDifferences { far_in_last_ring: true, ..none }),
        ("heights_from_zero", PortDifferences { heights_from_zero: true, ..none }),
        ("python_port", PortDifferences::ALL),
    ]
}

fn main() -> Result<()> {
    let args = Args::parse();
    let seq = Sequence::open(&args.seq)?;
    let poses = seq.poses.clone().context("the sequence needs poses.txt")?;
    let positions = plan_positions(&poses);
    let yaws: Vec<f64> = poses.iter().map(|p| p.rotation.euler_angles().2).collect();
    let truth = Truth { positions: &positions, yaws: &yaws };
    let cfg = PlaceEvalConfig::default();
    let bar = findernet::progress::bar(seq.len() as u64, "scans", "scans");
    let per_scan: Vec<Vec<ScanContext>> = (0..seq.len())
        .into_par_iter()
        .map(|i| {
            let scan = seq.read_scan(i)?.cloud;
            bar.inc(1);
            Ok(variants()
                .into_iter()
                .map(|(_, port)| ScanContext::from_sensor_with(&scan, REFERENCE_LIDAR_HEIGHT, MAX_RADIUS, port))
                .collect())
        })
        .collect::<Result<_>>()?;
    bar.finish_and_clear();
    let mut report = serde_json::Map::new();
    for (k, (name, _)) in variants().into_iter().enumerate() {
        let descriptors = per_scan.iter().map(|v| v[k].clone()).collect();
        let result = evaluate_scancontext(name, descriptors, &truth, &cfg);
        let figures: PlaceFigures = (&result).into();
        eprintln!("{}", result.report.summary());
        report.insert(name.into(), serde_json::to_value(figures)?);
    }
    let out = serde_json::json!({
        "provenance": Provenance::now(),
        "sequence": args.seq.display().to_string(),
        "frames": seq.len(),
        "variants": report,
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}
