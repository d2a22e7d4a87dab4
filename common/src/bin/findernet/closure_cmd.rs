//! The loop-closure part of `findernet eval`: every true loop of the sequence registered
//! from keyframes (ours: learned keypoints with the classical fallback), with the learned
//! keypoints alone, with the classical keypoints alone, without the dense refinement, by
//! keypoints on the uncompressed DEMs (what compression costs), and by point-to-plane ICP
//! from the identity on the raw clouds.

use std::time::Instant;

use anyhow::Result;
use burn::prelude::*;
use indicatif::ProgressBar;
use nalgebra::Isometry3;
use rayon::prelude::*;
use serde_json::{Value, json};

use findernet::baseline::icp::{IcpConfig, icp};
use findernet::codec::{Keyframe, QuantisedLatent};
use findernet::demcache::DemSet;
use findernet::eval::closure::{ClosureResult, PairError, summarise_closure, true_loop_pairs};
use findernet::eval::loops::LoopProtocol;
use findernet::model::{FinderNet, latent_tensor};
use findernet::register::grid::Grid;
use findernet::register::se3::{GroundFrame, lift};
use findernet::register::{Keypoints, RegisterConfig, register_dems, register_keyframes};

use crate::eval_cmd::{EvalData, EvalTasks};

/// The keyframe of frame `i` as an agent would send it.
pub fn keyframe(model: &FinderNet, dems: &DemSet, latents: &[Vec<f32>], bits: u8, i: usize) -> Keyframe {
    let c = &model.config;
    let f = dems.canon[i];
    Keyframe {
        agent: 0,
        seq: i as u64,
        stamp_ns: 0,
        odometry: None,
        roll: f.roll,
        pitch: f.pitch,
        ground_height: f.ground_height,
        latent: QuantisedLatent::quantise_bits(
            &latents[i],
            [c.latent_channels as u16, c.latent_side() as u16, c.latent_side() as u16],
            bits,
        ),
    }
}

fn ground(dems: &DemSet, i: usize) -> GroundFrame {
    let f = dems.canon[i];
    GroundFrame { roll: f.roll as f64, pitch: f.pitch as f64, height: f.ground_height as f64 }
}

fn run<F>(name: &str, pairs: &[(usize, usize)], truth: &[Isometry3<f64>], bar: &ProgressBar, f: F) -> ClosureResult
where
    F: Fn(usize, usize) -> Option<Isometry3<f64>> + Sync,
{
    bar.set_message(name.to_owned());
    bar.set_position(0);
    let started = Instant::now();
    let errs: Vec<Option<PairError>> = pairs
        .par_iter()
        .zip(truth)
        .map(|(&(i, j), t)| {
            let r = f(i, j).map(|est| PairError::of(&est, t));
            bar.inc(1);
            r
        })
        .collect();
    summarise_closure(name, &errs, started.elapsed().as_secs_f64())
}

/// JSON of one method.
pub fn closure_json(r: &ClosureResult) -> Value {
    json!({
        "te_median_m": r.te.median,
        "te_mean_successful_m": r.te_mean_successful,
        "re_median_deg": r.re_3d.median,
        "re_yaw_median_deg": r.re_yaw.median,
        "re_mean_successful_deg": r.re_mean_successful,
        "success_rate": r.success_rate,
        "pairs": r.pairs,
        "registered": r.registered,
        "ms_per_pair": r.ms_per_pair,
    })
}

/// Register every `step`-th true loop of the sequence with each method.
pub fn evaluate_closure(
    data: &EvalData<'_>,
    protocol: &LoopProtocol,
    tasks: EvalTasks,
    bar: &ProgressBar,
) -> Result<Vec<ClosureResult>> {
    // Keyframes are quantised from the float latents, as an agent does.
    let EvalData { model, keynet, seq, dems, float_latents: latents, .. } = *data;
    let (step, bits, only_ours) = (tasks.closure_step, tasks.bits, tasks.only_ours);
    let poses = seq.poses.as_ref().expect("checked by the caller");
    let positions: Vec<_> = poses.iter().map(|p| p.translation.vector).collect();
    let pairs: Vec<(usize, usize)> = true_loop_pairs(&positions, protocol)
        .into_iter()
        .filter(|&(i, j)| dems.canon[i].ok && dems.canon[j].ok)
        .step_by(step.max(1))
        .collect();
    let truth: Vec<Isometry3<f64>> = pairs.iter().map(|&(i, j)| poses[i].inverse() * poses[j]).collect();
    bar.set_length(pairs.len() as u64);
    let device = Device::flex();
    let cfg = RegisterConfig::default();
    let no_refine =
        RegisterConfig { se2: findernet::register::se2::Se2Config { refine_iterations: 0, ..cfg.se2 }, ..cfg };
    let learned = Keypoints::Learned(keynet);
    let reg = |c: &RegisterConfig, k: Keypoints, i: usize, j: usize| {
        let (a, b) = (keyframe(model, dems, latents, bits, i), keyframe(model, dems, latents, bits, j));
        register_keyframes(model, &a, &b, c, k, &device).ok().map(|r| r.transform)
    };
    let ours = run("findernet (from keyframes)", &pairs, &truth, bar, |i, j| reg(&cfg, learned, i, j));
    if only_ours {
        return Ok(vec![ours]);
    }
    let no_fallback = RegisterConfig { fallback: false, ..cfg };
    let learned_only =
        run("learned keypoints, no fallback", &pairs, &truth, bar, |i, j| reg(&no_fallback, learned, i, j));
    let classical =
        run("classical keypoints (from keyframes)", &pairs, &truth, bar, |i, j| reg(&cfg, Keypoints::Classical, i, j));
    let keypoints_only =
        run("findernet without dense refinement", &pairs, &truth, bar, |i, j| reg(&no_refine, learned, i, j));
    let n = model.config.dem.cells;
    let uncompressed = run("keypoints on uncompressed DEMs", &pairs, &truth, bar, |i, j| {
        let yaw = model
            .yaw(
                latent_tensor(&model.config, &[&latents[i]], &device),
                latent_tensor(&model.config, &[&latents[j]], &device),
            )
            .radians()[0];
        let a = Grid::new(n, dems.dem(i).to_vec())?;
        let b = Grid::new(n, dems.dem(j).to_vec())?;
        let m = register_dems(&a, &b, yaw, model.config.dem.resolution, &cfg, learned, &device).ok()?.motion;
        Some(lift(&ground(dems, i), &ground(dems, j), m.yaw as f64, [m.t[0] as f64, m.t[1] as f64]))
    });
    let icp_cfg = IcpConfig::default();
    let icp_result = run("point-to-plane ICP from identity (raw clouds)", &pairs, &truth, bar, |i, j| {
        let (a, b) = (seq.read_scan(i).ok()?.cloud, seq.read_scan(j).ok()?.cloud);
        icp(&b, &a, Isometry3::identity(), &icp_cfg).map(|r| r.transform)
    });
    Ok(vec![ours, learned_only, classical, keypoints_only, uncompressed, icp_result])
}
