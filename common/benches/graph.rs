//! The swarm pose graph at 10,000 keyframes (4 robots x 2,500, a loop to robot 0 every 10
//! keyframes): one new loop and the incremental optimisation after it (target: <= 50 ms),
//! against optimising the same graph from its odometry (the cold start it avoids).
//!
//! Run: `cargo bench -p findernet --bench graph`.

use std::hint::black_box;

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use findernet::graph::NodeId;
use findernet::graph::synthetic::{square_swarm, true_loop};

fn bench(c: &mut Criterion) {
    let (cold, truth) = square_swarm(4, 2500, 10);
    let mut warm = cold.clone();
    warm.optimise().expect("the synthetic swarm optimises");
    // A loop the graph does not hold yet: robot 1 at keyframe 2403 to robot 0 there.
    let new_loop = true_loop(&truth, NodeId { agent: 1, seq: 2403 }, NodeId { agent: 0, seq: 2423 });
    let mut g = c.benchmark_group("pose_graph_10k");
    g.sample_size(10);
    g.bench_function("new_loop_incremental", |b| {
        b.iter_batched(
            || {
                let mut w = warm.clone();
                w.add_loop(new_loop).expect("held keyframes");
                w
            },
            |mut w| black_box(w.optimise().expect("optimises")),
            BatchSize::LargeInput,
        )
    });
    g.bench_function("from_odometry", |b| {
        b.iter_batched(|| cold.clone(), |mut w| black_box(w.optimise().expect("optimises")), BatchSize::LargeInput)
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
