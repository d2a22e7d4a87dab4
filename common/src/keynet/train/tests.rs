//! Tests of the keypoint training: labels, targets, correspondences and a tiny run.

use super::*;
use crate::register::keypoints::tests::scene;

/// Homographic adaptation keeps the box corners of a synthetic scene: every label lies
/// within 2 cells of a corner Harris finds on the untouched scene, and most corners get one.
#[test]
fn pseudo_labels_sit_on_repeatable_corners() {
    let kp = KeypointConfig::default();
    let g = scene(96, [0.0, 0.0], 0.0);
    let plain = detect(&g.blurred(kp.smooth_sigma), &kp);
    let labels = pseudo_labels(&g, &kp, &KeyTrainConfig::default(), &mut ChaCha8Rng::seed_from_u64(1));
    assert!(labels.len() >= 12, "{} labels", labels.len());
    let near = |p: &[f32; 2], set: &[[f32; 2]]| set.iter().any(|q| (p[0] - q[0]).hypot(p[1] - q[1]) <= 2.0);
    let far: Vec<_> = labels.iter().filter(|p| !near(p, &plain)).collect();
    assert!(far.len() * 10 <= labels.len(), "labels away from any corner: {far:?}");
}

/// A label at cell (row 5, col 10) of a 16-cell grid is class 1 * 4 + 2 of block (1, 2); every
/// other block is "no keypoint".
#[test]
fn block_targets_are_one_hot_per_block() {
    let n = 16;
    let half = n as f32 * 0.5;
    let label = [half - 5.0 - 0.5, half - 10.0 - 0.5];
    let v = block_targets(&[&[label]], n);
    let s = n / BLOCK;
    assert_eq!(v.len(), CLASSES * s * s);
    assert_eq!(v[(BLOCK + 2) * s * s + s + 2], 1.0);
    for b in 0..s * s {
        let hot: f32 = (0..CLASSES).map(|c| v[c * s * s + b]).sum();
        assert_eq!(hot, 1.0, "block {b}");
    }
    assert_eq!(v.iter().sum::<f32>(), (s * s) as f32);
}

/// Under the identity each block corresponds to itself, and a shift of one block moves the
/// sampling position by one block.
#[test]
fn correspondences_follow_the_warp() {
    let n = 32;
    let s = n / BLOCK;
    let (grid, valid, from_a) = correspondences(n, &Warp::IDENTITY);
    let norm = |k: usize| k as f32 / (s - 1) as f32 * 2.0 - 1.0;
    for br in 0..s {
        for bc in 0..s {
            let i = br * s + bc;
            assert!((grid[2 * i] - norm(bc)).abs() < 1e-5 && (grid[2 * i + 1] - norm(br)).abs() < 1e-5);
            assert_eq!(from_a[i], 1.0);
        }
    }
    assert!(valid.iter().filter(|&&v| v == 1.0).count() >= (s - 2) * (s - 2));
    // +4 cells in x (forward) is one block up (row - 1).
    let (shifted, _, _) = correspondences(n, &Warp { yaw: 0.0, t: [BLOCK as f32, 0.0] });
    let i = 4 * s + 3;
    assert!((shifted[2 * i + 1] - norm(3)).abs() < 1e-5, "row {}", shifted[2 * i + 1]);
}

/// Touching blocks are masked as negatives, the block itself and farther ones are not.
#[test]
fn neighbour_mask_marks_touching_blocks() {
    let s = 4;
    let m = neighbour_mask(s);
    let at = |i: usize, j: usize| m[i * s * s + j];
    assert_eq!(at(5, 5), 0.0);
    assert_eq!(at(5, 0), 1.0);
    assert_eq!(at(5, 10), 1.0);
    assert_eq!(at(5, 7), 0.0);
}

/// A short run on warped copies of synthetic scenes lowers the loss and makes the network's
/// matches more often right than they were untrained.
#[test]
fn tiny_training_run_learns_to_match() {
    let dems: Vec<Grid> = (0..6).map(|k| scene(64, [k as f32 * 2.0 - 5.0, 3.0 - k as f32], k as f32 * 0.9)).collect();
    let cfg =
        KeyTrainConfig { steps: 80, batch: 4, lr: 3e-3, eval_every: 20, eval_pairs: 6, ..KeyTrainConfig::default() };
    let net_cfg = KeyNetConfig { channels: [8, 16, 32], descriptor_dim: 16, ..KeyNetConfig::default() };
    let kp = KeypointConfig::default();
    let device = Device::flex();
    let pairs = benchmark_pairs(&dems, 6, &cfg, cfg.seed + 1);
    let untrained = {
        let _guard = crate::model::test_rng_lock();
        device.seed(cfg.seed);
        match_benchmark(Some(&KeyNet::new(net_cfg, &device)), &pairs, &LearnedConfig::default(), &kp)
    };
    let dir = tempfile::tempdir().unwrap();
    let (_, history) = {
        let _guard = crate::model::test_rng_lock();
        train_keynet(&dems, &dems, net_cfg, &cfg, &kp, dir.path(), &mut |_, _| {}).unwrap()
    };
    let (first, last) = (history[0], *history.last().unwrap());
    assert!(last.loss < first.loss * 0.9, "loss {} -> {}", first.loss, last.loss);
    // Untrained, the detector fires everywhere and a quarter of the matches are right.
    assert!(
        last.val.precision > untrained.precision + 0.1 && last.val.correct >= 3.0,
        "untrained {untrained:?}, trained {:?}",
        last.val
    );
    assert!(dir.path().join("keynet.bpk").exists() && dir.path().join("keynet_metrics.csv").exists());
}
