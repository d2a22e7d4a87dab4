//! The swarm pose graph at 10,000 keyframes (4 robots x 2,500, a loop to robot 0 every 10
//! keyframes): one new loop and the incremental update after it (`PoseGraph::update`: one
//! Gauss-Newton step from the last solution; target: <= 50 ms), against the same with every
//! keyframe solved (no condensed chains: the baseline it replaces) and against optimising
//! the graph to convergence from its odometry (the cold start it avoids).
//!
//! Run: `cargo bench --workspace --bench graph`.

use std::hint::black_box;

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use findernet::graph::synthetic::{square_swarm, true_loop};
use findernet::graph::{GraphConfig, NodeId, PoseGraph};

/// The same keyframes and loops under other settings.
fn with_config(g: &PoseGraph, cfg: GraphConfig) -> PoseGraph {
    let mut out = PoseGraph::new(cfg);
    for (id, n) in g.nodes() {
        out.add_node(id, *n).expect("valid keyframes");
    }
    for (l, _) in g.loops() {
        out.add_loop(*l).expect("held keyframes");
    }
    out
}

fn bench(c: &mut Criterion) {
    let (cold, truth) = square_swarm(4, 2500, 10);
    // A loop the graph does not hold yet: robot 1 at keyframe 2403 to robot 0 there.
    let new_loop = true_loop(&truth, NodeId { agent: 1, seq: 2403 }, NodeId { agent: 0, seq: 2423 });
    let mut g = c.benchmark_group("pose_graph_10k");
    g.sample_size(10);
    for (name, condense_chains) in [("new_loop_incremental", true), ("new_loop_every_keyframe_solved", false)] {
        let mut warm = with_config(&cold, GraphConfig { condense_chains, ..GraphConfig::default() });
        warm.optimise().expect("the synthetic swarm optimises");
        g.bench_function(name, |b| {
            b.iter_batched(
                || {
                    let mut w = warm.clone();
                    w.add_loop(new_loop).expect("held keyframes");
                    w
                },
                |mut w| black_box(w.update().expect("optimises")),
                BatchSize::LargeInput,
            )
        });
    }
    g.bench_function("from_odometry", |b| {
        b.iter_batched(|| cold.clone(), |mut w| black_box(w.optimise().expect("optimises")), BatchSize::LargeInput)
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
