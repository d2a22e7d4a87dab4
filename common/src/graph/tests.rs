use super::ate::ate_rmse;
use super::synthetic::{square, true_loop};
use super::*;
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn sigma() -> Sigma {
    synthetic::step_sigma()
}

fn graph_of(truth: &[Vec<Isometry3<f64>>], drift: &[(f64, f64)]) -> PoseGraph {
    synthetic::graph_of(truth, drift, GraphConfig::default())
}

fn id(agent: u32, seq: u64) -> NodeId {
    NodeId { agent, seq }
}

fn ate(g: &PoseGraph, agent: u32, truth: &[Isometry3<f64>]) -> f64 {
    let est: Vec<_> = g.trajectory(agent).into_iter().map(|(_, p)| p).collect();
    ate_rmse(&est, truth, true).unwrap()
}

/// Two robots fly two laps of the same street from different corners, with a small scale
/// error and a heading drift; loops are the true relative poses wherever the two pass the
/// same spot, and where each passes a spot of its first lap again. Optimised, the heading
/// drift is gone: each ATE falls to under a quarter of its odometry's. Robot 1 is placed in
/// robot 0's frame as the truth has it.
#[test]
fn loops_between_robots_correct_both_trajectories() {
    let truth = vec![square(160, 0.0), square(160, 80.0)];
    let mut g = graph_of(&truth, &[(0.005, 0.0008), (-0.004, -0.0006)]);
    let before: Vec<f64> = (0..2).map(|a| ate(&g, a, &truth[a as usize])).collect();
    // Robot 1 starts where robot 0 is 40 keyframes later (80 m of path); a lap is 80.
    for k in (0..120).step_by(7) {
        g.add_loop(true_loop(&truth, id(1, k), id(0, k + 40))).unwrap();
    }
    for a in 0..2 {
        for k in (80..160).step_by(9) {
            g.add_loop(true_loop(&truth, id(a, k), id(a, k - 80))).unwrap();
        }
    }
    let s = g.optimise().unwrap();
    assert_eq!((s.accepted, s.groups), (s.loops, 1), "{s:?}");
    for a in 0..2u32 {
        let after = ate(&g, a, &truth[a as usize]);
        assert!(after < 0.25 * before[a as usize], "agent {a}: ATE {before:?} -> {after}");
    }
    let f = g.frame(1).unwrap();
    assert_eq!(f.reference, 0);
    // The common frame: robot 1's first pose relative to robot 0's, against the truth.
    let rel = g.pose(id(0, 0)).unwrap().inverse() * g.pose(id(1, 0)).unwrap();
    let truth_rel = truth[0][0].inverse() * truth[1][0];
    let (te, _, re) = crate::register::se3::errors(&rel, &truth_rel);
    assert!(te < 0.5 && re < 1.0, "common frame off by {te} m, {re} deg");
}

/// Robots whose odometry has a constant scale error (+2 % and -1.5 %), robot 1 flying the
/// street's other lane (3 m to the side), with true loops between them and within each.
/// A scaled trajectory still closes its loops (up to the error times the loop's offset),
/// so with the scale trusted a metre-level error stays; with each agent's scale estimated
/// (the default) it is found to 0.3 % and the ATE is under half of that without, and under
/// a tenth of the odometry's.
#[test]
fn the_odometry_scale_is_estimated() {
    let lane = Isometry3::translation(0.0, 3.0, 0.0);
    let truth = vec![square(240, 0.0), square(240, 80.0).into_iter().map(|p| p * lane).collect()];
    let drift = [(0.02, 0.0004), (-0.015, -0.0003)];
    let loops = |g: &mut PoseGraph| {
        for k in (0..200).step_by(5) {
            g.add_loop(true_loop(&truth, id(1, k), id(0, k + 40))).unwrap();
        }
        for a in 0..2 {
            for k in (80..240).step_by(9) {
                g.add_loop(true_loop(&truth, id(a, k), id(a, k - 80))).unwrap();
            }
        }
    };
    let mut estimated = graph_of(&truth, &drift);
    let trusted_cfg = GraphConfig { odometry_scale_sigma: 0.0, ..GraphConfig::default() };
    let mut trusted = synthetic::graph_of(&truth, &drift, trusted_cfg);
    loops(&mut estimated);
    loops(&mut trusted);
    estimated.optimise().unwrap();
    trusted.optimise().unwrap();
    for (a, (e, _)) in drift.iter().enumerate() {
        let a32 = a as u32;
        let s = estimated.scale(a32);
        assert!((s * (1.0 + e) - 1.0).abs() < 0.003, "agent {a}: scale {s} for an error of {e}");
        assert_eq!(trusted.scale(a32), 1.0);
        let odometry: Vec<_> = estimated.nodes().filter(|(i, _)| i.agent == a32).map(|(_, n)| n.odometry).collect();
        let before = ate_rmse(&odometry, &truth[a], true).unwrap();
        let (with, without) = (ate(&estimated, a32, &truth[a]), ate(&trusted, a32, &truth[a]));
        assert!(
            with < 0.5 * without && with < 0.1 * before,
            "agent {a}: ATE {before} -> {without} trusted, {with} estimated"
        );
    }
}

/// The condensed solve (only the keyframes loops touch, odometry chains between them as
/// one measurement each) lands where solving every keyframe does: within 5 cm and 0.2
/// degrees at every keyframe (a fifth of a loop's deviation), with the same scales.
#[test]
fn the_condensed_solve_matches_the_full_one() {
    let lane = Isometry3::translation(0.0, 3.0, 0.0);
    let truth = vec![square(200, 0.0), square(200, 80.0).into_iter().map(|p| p * lane).collect()];
    let drift = [(0.02, 0.0004), (-0.015, -0.0003)];
    let solve = |condense_chains: bool| {
        let mut g = synthetic::graph_of(&truth, &drift, GraphConfig { condense_chains, ..GraphConfig::default() });
        for k in (0..150).step_by(11) {
            g.add_loop(true_loop(&truth, id(1, k), id(0, k + 40))).unwrap();
        }
        for k in (80..200).step_by(13) {
            g.add_loop(true_loop(&truth, id(0, k), id(0, k - 80))).unwrap();
        }
        g.optimise().unwrap();
        g
    };
    let (condensed, full) = (solve(true), solve(false));
    for a in 0..2u32 {
        assert!((condensed.scale(a) - full.scale(a)).abs() < 1e-4, "agent {a} scale");
        for ((id, c), (_, f)) in condensed.trajectory(a).into_iter().zip(full.trajectory(a)) {
            let (te, _, re) = crate::register::se3::errors(&c, &f);
            assert!(te < 0.05 && re < 0.2, "{id:?}: condensed {te} m, {re} deg from the full solve");
        }
    }
}

/// A run of loops from one pass past a look-alike place (four consecutive keyframes of
/// robot 1 matched to four of robot 0 with the same wrong offset) agrees with itself and
/// would join the two robots' frames; the two-revisit rule leaves it out, and a second
/// revisit of the true place 30 m of travel after a first one lets the true loops in (the
/// look-alike run, 40 m off, disagrees with them).
#[test]
fn one_pass_of_look_alike_loops_is_not_enough() {
    let truth = vec![square(120, 0.0), square(120, 80.0)];
    let mut g = graph_of(&truth, &[(0.01, 0.0002), (-0.01, -0.0002)]);
    let shift = Isometry3::translation(40.0, 4.0, 0.0);
    for k in 10..14 {
        let l = true_loop(&truth, id(1, k), id(0, k + 40));
        g.add_loop(Loop { transform: l.transform * shift, ..l }).unwrap();
    }
    let mut any_pass = g.clone();
    any_pass.cfg.min_loop_separation_m = 0.0;
    // Thinning holds every other loop of the run (keyframes are 2 m apart); those agree.
    let run = any_pass.loops().count();
    assert!(run >= 2, "{run} loops of the run held");
    assert_eq!(any_pass.optimise().unwrap().accepted, run, "the run agrees with itself");
    let s = g.optimise().unwrap();
    assert_eq!((s.accepted, s.groups), (0, 2));
    for k in (20..24).chain(35..38) {
        g.add_loop(true_loop(&truth, id(1, k), id(0, k + 40))).unwrap();
    }
    let s = g.optimise().unwrap();
    let true_held = g.loops().filter(|(l, _)| l.query.seq >= 20).count();
    assert!(true_held >= 4, "{true_held} true loops held");
    assert_eq!((s.accepted, s.groups), (true_held, 1));
    assert!(g.loops().all(|(l, used)| used == (l.query.seq >= 20)));
}

/// A robot with no loop to another keeps its own odometry frame, untouched.
#[test]
fn a_robot_without_loops_stays_in_its_frame() {
    let truth = vec![square(60, 0.0), square(60, 80.0)];
    let mut g = graph_of(&truth, &[(0.03, 0.0004), (-0.02, -0.0003)]);
    g.add_loop(true_loop(&truth, id(0, 50), id(0, 2))).unwrap();
    let s = g.optimise().unwrap();
    assert_eq!(s.groups, 2);
    assert_eq!(g.frame(1).unwrap().reference, 1);
    for (k, (_, p)) in g.trajectory(1).into_iter().enumerate() {
        let o = g.nodes.get(&id(1, k as u64)).unwrap().odometry;
        assert!((p.translation.vector - o.translation.vector).norm() < 1e-6);
    }
}

/// A graph of odometry alone is already at its optimum: it optimises (warm or cold, and
/// with the odometry in single precision, as the wire carries it, so the composed steps
/// leave a few ulps of error no step can lower) to the odometry itself, each agent in its
/// own frame with its scale left at 1.
#[test]
fn an_odometry_only_graph_keeps_its_odometry() {
    let truth = vec![square(9, 0.0), square(9, 80.0)];
    let exact = graph_of(&truth, &[(0.02, 0.0004), (-0.02, -0.0003)]);
    let mut g = PoseGraph::new(GraphConfig::default());
    for (nid, n) in exact.nodes() {
        let odometry = n.odometry.cast::<f32>().cast::<f64>();
        g.add_node(nid, Node { odometry, ..*n }).unwrap();
    }
    for _ in 0..2 {
        let s = g.optimise().unwrap();
        assert_eq!((s.groups, s.accepted), (2, 0));
        for a in 0..2u32 {
            assert!((g.scale(a) - 1.0).abs() < 1e-9, "agent {a}: scale {}", g.scale(a));
            for (k, (_, p)) in g.trajectory(a).into_iter().enumerate() {
                let o = g.nodes.get(&id(a, k as u64)).unwrap().odometry;
                assert!((p.to_homogeneous() - o.to_homogeneous()).abs().max() < 1e-6, "agent {a} keyframe {k}");
            }
        }
        g.add_node(id(0, 9), *g.nodes.get(&id(0, 8)).unwrap()).unwrap();
    }
}

/// One loop in ten replaced by a wrong one, as perceptual aliasing makes them: the matched
/// keyframe is 5 to 15 keyframes (10 to 30 m) along the street from the true one, with the
/// small transform a registration of two look-alike places reports. The loops used are
/// exactly the true ones, and the trajectories are as good as with no wrong loop.
#[test]
fn wrong_loops_are_rejected() {
    let truth = vec![square(160, 0.0), square(160, 80.0)];
    let mut clean = graph_of(&truth, &[(0.03, 0.0004), (-0.02, -0.0003)]);
    let mut dirty = clean.clone();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut wrong = Vec::new();
    for (n, k) in (0..100).step_by(2).enumerate() {
        let l = true_loop(&truth, id(1, k), id(0, k + 40));
        clean.add_loop(l).unwrap();
        if n % 10 == 5 {
            let off = rng.random_range(5..=15) * if rng.random_bool(0.5) { 1 } else { -1 };
            let t = Isometry3::from_parts(
                Translation3::from(Vector3::new(rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0), 0.0)),
                UnitQuaternion::from_euler_angles(0.0, 0.0, rng.random_range(-0.2..0.2)),
            );
            wrong.push(dirty.loops.len());
            dirty
                .add_loop(Loop { query: id(1, k), matched: id(0, (k as i64 + 40 + off) as u64), transform: t })
                .unwrap();
        } else {
            dirty.add_loop(l).unwrap();
        }
    }
    clean.optimise().unwrap();
    dirty.optimise().unwrap();
    let used: Vec<bool> = dirty.loops().map(|(_, used)| used).collect();
    for (k, u) in used.iter().enumerate() {
        assert_eq!(*u, !wrong.contains(&k), "loop {k} (wrong: {})", wrong.contains(&k));
    }
    for a in 0..2u32 {
        let (c, d) = (ate(&clean, a, &truth[a as usize]), ate(&dirty, a, &truth[a as usize]));
        assert!(d <= c * 1.1 + 0.01, "agent {a}: ATE clean {c}, with wrong loops {d}");
    }
}

/// A chain whose measurements agree exactly is solved to the exact poses: three keyframes,
/// odometry without drift and a loop from the last to the first.
#[test]
fn a_consistent_chain_is_solved_exactly() {
    let truth = vec![square(3, 38.0), square(3, 38.0)];
    let mut g = graph_of(&truth[..1], &[(0.0, 0.0)]);
    g.add_loop(true_loop(&truth, id(0, 2), id(0, 0))).unwrap();
    g.add_loop(true_loop(&truth, id(0, 1), id(0, 0))).unwrap();
    g.optimise().unwrap();
    for k in 0..3 {
        let (te, _, re) = crate::register::se3::errors(&g.pose(id(0, k)).unwrap(), &truth[0][k as usize]);
        assert!(te < 1e-6 && re < 1e-6, "keyframe {k}: {te} m {re} deg");
    }
}

/// A keyframe added after an optimisation follows its odometry from its predecessor's
/// corrected pose (not from its raw odometry), and the next optimisation goes on from there
/// without a jump.
#[test]
fn new_keyframes_continue_from_the_corrected_pose() {
    let truth = vec![square(160, 0.0), square(160, 80.0)];
    let full = graph_of(&truth, &[(0.005, 0.0008), (-0.004, -0.0006)]);
    let mut g = PoseGraph::new(GraphConfig::default());
    for (nid, n) in full.nodes().filter(|(i, _)| i.seq < 100) {
        g.add_node(nid, *n).unwrap();
    }
    for k in (0..60).step_by(7) {
        g.add_loop(true_loop(&truth, id(1, k), id(0, k + 40))).unwrap();
    }
    g.optimise().unwrap();
    let corrected = g.pose(id(0, 99)).unwrap();
    let (n99, n100) = (*full.nodes.get(&id(0, 99)).unwrap(), *full.nodes.get(&id(0, 100)).unwrap());
    g.add_node(id(0, 100), n100).unwrap();
    let placed = g.pose(id(0, 100)).unwrap();
    assert_eq!(g.latest(0), Some((id(0, 100), placed)), "the latest keyframe is the one just added");
    let mut step = n99.odometry.inverse() * n100.odometry;
    step.translation.vector *= g.scale(0);
    let expected = corrected * step;
    assert!((placed.to_homogeneous() - expected.to_homogeneous()).abs().max() < 1e-9);
    assert!((placed.translation.vector - n100.odometry.translation.vector).norm() > 0.1, "placed at raw odometry");
    g.optimise().unwrap();
    let (te, _, _) = crate::register::se3::errors(&g.pose(id(0, 100)).unwrap(), &truth[0][100]);
    let (te_prev, _, _) = crate::register::se3::errors(&corrected, &truth[0][99]);
    assert!(te < te_prev + 0.2, "new keyframe off by {te} m, its predecessor by {te_prev} m");
}

/// The agents are listed once each, in order, whatever their numbers (the highest
/// possible too), and each one's latest keyframe is its highest sequence number, with the
/// pose its trajectory ends at.
#[test]
fn agents_and_their_latest_keyframes() {
    let truth = vec![square(12, 0.0)];
    let one = graph_of(&truth, &[(0.0, 0.0)]);
    let mut g = PoseGraph::new(GraphConfig::default());
    for agent in [u32::MAX, 7, 0] {
        for (nid, n) in one.nodes() {
            g.add_node(id(agent, nid.seq * 3), *n).unwrap();
        }
    }
    assert_eq!(g.agents(), vec![0, 7, u32::MAX]);
    for agent in g.agents() {
        let last = *g.trajectory(agent).last().unwrap();
        assert_eq!(g.latest(agent), Some(last));
        assert_eq!(last.0, id(agent, 33));
    }
    assert_eq!(g.latest(3), None);
    assert!(PoseGraph::new(GraphConfig::default()).agents().is_empty());
}

/// Bad input is refused with the reason: a NaN pose, a zero deviation, a loop to a
/// keyframe the graph does not hold.
#[test]
fn bad_input_is_refused() {
    let mut g = PoseGraph::new(GraphConfig::default());
    let nan = Isometry3::translation(f64::NAN, 0.0, 0.0);
    let ok = Node { odometry: Isometry3::identity(), step_sigma: sigma(), stamp: 0.0 };
    assert_eq!(g.add_node(id(0, 0), Node { odometry: nan, ..ok }), Err(GraphError::Invalid("odometry pose")));
    let zero = Node { step_sigma: Sigma::isotropic(0.0, 0.1), ..ok };
    assert_eq!(g.add_node(id(0, 0), zero), Err(GraphError::Invalid("odometry deviation")));
    g.add_node(id(0, 0), ok).unwrap();
    let l = Loop { query: id(0, 0), matched: id(3, 9), transform: Isometry3::identity() };
    assert!(matches!(g.add_loop(l), Err(GraphError::UnknownNode { missing, .. }) if missing == id(3, 9)));
    assert!(!g.is_empty() && g.loops().count() == 0);
}

/// The files parse back to what was written: TUM poses and stamps, KITTI poses, and the g2o graph's
/// vertices, edges (odometry and used loops) and anchors.
#[test]
fn tum_and_g2o_round_trip() {
    let truth = vec![square(30, 0.0), square(30, 80.0)];
    let mut g = graph_of(&truth, &[(0.03, 0.0004), (-0.02, -0.0003)]);
    for k in (0..20).step_by(5) {
        g.add_loop(true_loop(&truth, id(1, k), id(0, k + 40 - 30))).unwrap();
    }
    g.optimise().unwrap();
    let traj: Vec<(f64, Isometry3<f64>)> = g.trajectory(0).into_iter().map(|(i, p)| (i.seq as f64 * 0.5, p)).collect();
    let back = io::parse_tum("t.tum", &io::tum_text(&traj)).unwrap();
    assert_eq!(back.len(), traj.len());
    for ((s0, p0), (s1, p1)) in traj.iter().zip(&back) {
        assert!((s0 - s1).abs() < 1e-6 && (p0.translation.vector - p1.translation.vector).norm() < 1e-5);
        assert!(p0.rotation.angle_to(&p1.rotation) < 1e-6);
    }
    let kitti = crate::cloud::poses::parse_kitti_poses(&io::kitti_text(&traj), std::path::Path::new("t.txt")).unwrap();
    assert_eq!(kitti.poses.len(), traj.len());
    for ((_, p0), p1) in traj.iter().zip(&kitti.poses) {
        assert!(
            (p0.translation.vector - p1.translation.vector).norm() < 1e-6 && p0.rotation.angle_to(&p1.rotation) < 1e-6
        );
    }
    let parsed = io::parse_g2o("g.g2o", &io::g2o_text(&g)).unwrap();
    assert_eq!(parsed.vertices.len(), 60);
    let used = g.loops().filter(|(_, u)| *u).count();
    assert_eq!(parsed.edges.len(), 58 + used);
    assert_eq!(parsed.fixed, vec![0]);
    assert!(io::parse_tum("t.tum", "0 1 2 3 0 0 0").is_err());
    assert!(io::parse_g2o("g.g2o", "EDGE_SE3:QUAT 0 1 0 0 0 0 0 0 1").is_err());
}

/// Loops arriving one batch at a time, each followed by one incremental step
/// ([`PoseGraph::update`]), end where optimising the whole graph at once ends: every
/// agent's ATE within 5 % (and 2 cm) of the converged answer, and under half its odometry's.
#[test]
fn incremental_updates_track_the_converged_graph() {
    let (whole, truth) = synthetic::square_swarm(3, 240, 6);
    let mut converged = whole.clone();
    converged.optimise().unwrap();
    let mut g = PoseGraph::new(GraphConfig::default());
    for (id, n) in whole.nodes() {
        g.add_node(id, *n).unwrap();
    }
    let loops: Vec<Loop> = whole.loops().map(|(l, _)| *l).collect();
    for batch in loops.chunks(5) {
        for l in batch {
            g.add_loop(*l).unwrap();
        }
        let s = g.update().unwrap();
        assert_eq!(s.accepted, s.loops, "{s:?}");
    }
    for a in 0..3u32 {
        let (odometry, stepped, best) = (
            ate(&whole, a, &truth[a as usize]),
            ate(&g, a, &truth[a as usize]),
            ate(&converged, a, &truth[a as usize]),
        );
        assert!(stepped <= best * 1.05 + 0.02, "agent {a}: {stepped} m stepped, {best} m converged");
        assert!(stepped < 0.5 * odometry, "agent {a}: {odometry} m odometry, {stepped} m stepped");
    }
}

/// Loops at every keyframe of a pass say nearly the same thing. With a loop spacing of 5 m
/// (keyframes 2 m apart) the graph holds one loop in three of a pass, and the trajectories
/// come out as they do with every loop. A loop of another pass over the same place is
/// held, a repeat of a held loop is not, and a wrong loop beside held ones is held (it
/// disagrees with them) and rejected by the consistency check.
#[test]
fn thinning_leaves_out_only_loops_that_repeat_a_held_one() {
    let truth = vec![square(160, 0.0), square(160, 80.0)];
    let drift = [(0.005, 0.0008), (-0.004, -0.0006)];
    // Robot 1's keyframe k is where robot 0's k + 40 is (and k + 120, a lap later).
    let loops: Vec<Loop> = (0..120).map(|k| true_loop(&truth, id(1, k), id(0, k + 40))).collect();
    let build = |loop_spacing_m| {
        let mut g = synthetic::graph_of(&truth, &drift, GraphConfig { loop_spacing_m, ..GraphConfig::default() });
        let held = loops.iter().filter(|l| g.add_loop(**l).unwrap()).count();
        (g, held)
    };
    let (mut all, held_all) = build(0.0);
    let (mut thin, held) = build(5.0);
    assert_eq!((held_all, all.thinned()), (120, 0));
    assert!((35..=45).contains(&held), "{held} of 120 loops held");
    assert_eq!((thin.loops().count(), thin.thinned()), (held, 120 - held));
    all.optimise().unwrap();
    thin.optimise().unwrap();
    for a in 0..2u32 {
        let (every, thinned) = (ate(&all, a, &truth[a as usize]), ate(&thin, a, &truth[a as usize]));
        assert!(thinned <= 1.1 * every + 0.02, "agent {a}: ATE {every} with every loop, {thinned} thinned");
    }
    assert!(thin.add_loop(true_loop(&truth, id(1, 10), id(0, 130))).unwrap(), "another pass is held");
    assert!(!thin.add_loop(true_loop(&truth, id(1, 11), id(0, 51))).unwrap(), "a repeat is left out");
    let wrong = Loop { transform: Isometry3::translation(8.0, 0.0, 0.0), ..true_loop(&truth, id(1, 12), id(0, 52)) };
    assert!(thin.add_loop(wrong).unwrap(), "a loop that disagrees with its neighbours is held");
    thin.optimise().unwrap();
    let used = |m: &Loop| thin.loops().find(|(l, _)| *l == m).map(|(_, used)| used);
    assert_eq!(used(&wrong), Some(false), "the wrong loop is rejected");
    assert_eq!(used(&true_loop(&truth, id(1, 10), id(0, 130))), Some(true));
}
