//! Ray-casting throughput of the simulator, in rays per second on one core, for both
//! sensor presets in the LUF-like world of sequence 4.
//!
//! Run: `cargo bench -p findernet-sim --bench raycast`.

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use findernet_sim::lidar::{LidarConfig, scan};
use findernet_sim::sequence::{agent_poses, build_world, luf};

fn bench(c: &mut Criterion) {
    let spec = luf(4).expect("sequence 4 exists");
    let world = build_world(&spec).expect("world builds");
    let pose = agent_poses(&spec, &world, 0, None)[200].pose;
    let one_core = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("thread pool");
    let mut g = c.benchmark_group("raycast_one_core");
    g.sample_size(20);
    for lidar in [LidarConfig::os0_64(), LidarConfig::hdl64()] {
        let dirs = lidar.directions();
        g.throughput(Throughput::Elements(dirs.len() as u64));
        g.bench_function(lidar.name.clone(), |b| {
            b.iter(|| one_core.install(|| scan(&world, &lidar, black_box(&dirs), &pose, 1)))
        });
    }
    g.finish();
    c.bench_function("world_build_seq4", |b| b.iter(|| build_world(black_box(&spec)).expect("world builds")));
}

criterion_group!(benches, bench);
criterion_main!(benches);
