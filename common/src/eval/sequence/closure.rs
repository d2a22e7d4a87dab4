//! The loop-closure part of the sequence evaluation: every n-th true loop registered from
//! keyframes (ours: learned keypoints with the classical fallback), with the learned
//! keypoints alone, with the classical keypoints alone, without the dense refinement, by
//! keypoints on the uncompressed DEMs (what compression costs), and by point-to-plane ICP
//! on the raw clouds: from the identity (the naive row) and from Scan Context's yaw.

use std::time::Instant;

use burn::prelude::*;
use indicatif::ProgressBar;
use nalgebra::Isometry3;
use rayon::prelude::*;

use super::{Inputs, SequenceEvalConfig};
use crate::baseline::icp::{IcpConfig, icp};
use crate::baseline::scancontext::{MAX_RADIUS, ScanContext, pair_distance, shift_to_yaw};
use crate::canon::Canonical;
use crate::eval::closure::{ClosureResult, PairError, is_reverse, summarise_closure, true_loop_pairs};
use crate::model::latent_tensor;
use crate::register::grid::Grid;
use crate::register::se2::Se2Config;
use crate::register::se3::lift;
use crate::register::{Keypoints, PreparedDem, RegisterConfig, register_hypotheses, register_keyframes};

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
    let reverse: Vec<bool> = truth.iter().map(is_reverse).collect();
    summarise_closure(name, &errs, &reverse, started.elapsed().as_secs_f64())
}

/// Register every `closure_step`-th true loop of the sequence with each method (only ours
/// when `only_ours`) and the registration settings of `config`; ours comes first.
pub fn evaluate(inputs: &Inputs<'_>, config: &SequenceEvalConfig, bar: &ProgressBar) -> Vec<ClosureResult> {
    let (protocol, step, only_ours) = (&config.place.protocol, config.closure_step, config.only_ours);
    let Inputs { model, keynet, seq, dems, float_latents, .. } = *inputs;
    let poses = &inputs.poses;
    let positions = super::plan_positions(poses);
    let pairs: Vec<(usize, usize)> = true_loop_pairs(&positions, protocol)
        .into_iter()
        .filter(|&(i, j)| dems.ground[i].is_some() && dems.ground[j].is_some())
        .step_by(step.max(1))
        .collect();
    let truth: Vec<Isometry3<f64>> = pairs.iter().map(|&(i, j)| poses[i].inverse() * poses[j]).collect();
    bar.set_length(pairs.len() as u64);
    let device = Device::flex();
    let cfg = config.register;
    let learned = Keypoints::Learned(keynet);
    // Keyframes are quantised from the float latents, as an agent does.
    let reg = |c: &RegisterConfig, k: Keypoints, i: usize, j: usize| {
        let (a, b) = (inputs.keyframe(i), inputs.keyframe(j));
        register_keyframes(model, &a, &b, c, k, &device).ok().map(|r| r.transform)
    };
    let ours = run("findernet (from keyframes)", &pairs, &truth, bar, |i, j| reg(&cfg, learned, i, j));
    if only_ours {
        return vec![ours];
    }
    let no_fallback = RegisterConfig { fallback: false, ..cfg };
    let no_refine = RegisterConfig { se2: Se2Config { refine_iterations: 0, ..cfg.se2 }, ..cfg };
    let learned_only =
        run("learned keypoints, no fallback", &pairs, &truth, bar, |i, j| reg(&no_fallback, learned, i, j));
    let classical =
        run("classical keypoints (from keyframes)", &pairs, &truth, bar, |i, j| reg(&cfg, Keypoints::Classical, i, j));
    let keypoints_only =
        run("findernet without dense refinement", &pairs, &truth, bar, |i, j| reg(&no_refine, learned, i, j));
    let n = model.config.dem.cells;
    let uncompressed = run("keypoints on uncompressed DEMs", &pairs, &truth, bar, |i, j| {
        let (li, lj) = (&float_latents[i], &float_latents[j]);
        // The same yaw search as from keyframes: the DYT's hypotheses with the fan.
        let estimate =
            model.yaw(latent_tensor(&model.config, &[li], &device), latent_tensor(&model.config, &[lj], &device));
        let yaws = cfg.yaw_hypotheses_of(&estimate).swap_remove(0);
        let a = Grid::new(n, dems.dem(i).to_vec())?;
        let b = Grid::new(n, dems.dem(j).to_vec())?;
        let p = PreparedDem::prepare_first(vec![a, b], &cfg, learned, 0);
        let (_, m) = register_hypotheses(&p[0], &p[1], &yaws, model.config.dem.resolution, &cfg, learned).ok()?;
        let m = m.motion;
        let (ga, gb) = (dems.ground[i]?, dems.ground[j]?);
        Some(lift(&ga, &gb, m.yaw as f64, [m.t[0] as f64, m.t[1] as f64]))
    });
    let icp_cfg = IcpConfig::default();
    let icp_result = run("point-to-plane ICP from identity (raw clouds)", &pairs, &truth, bar, |i, j| {
        let (a, b) = (seq.read_scan(i).ok()?.cloud, seq.read_scan(j).ok()?.cloud);
        icp(&b, &a, Isometry3::identity(), &icp_cfg).map(|r| r.transform)
    });
    // The strong classical peer: Scan Context's yaw on both canonical frames, lifted with
    // them to a 6-DOF start (no translation), then ICP.
    let sc_icp = run("point-to-plane ICP from Scan Context's yaw (raw clouds)", &pairs, &truth, bar, |i, j| {
        let (a, b) = (seq.read_scan(i).ok()?.cloud, seq.read_scan(j).ok()?.cloud);
        let (ga, gb) = (dems.ground[i]?, dems.ground[j]?);
        let sc = |cloud, g| ScanContext::from_canonical(cloud, &Canonical::of(g), MAX_RADIUS);
        let yaw = shift_to_yaw(pair_distance(&sc(&a, ga), &sc(&b, gb)).1);
        icp(&b, &a, lift(&ga, &gb, yaw, [0.0, 0.0]), &icp_cfg).map(|r| r.transform)
    });
    vec![ours, learned_only, classical, keypoints_only, uncompressed, icp_result, sc_icp]
}
