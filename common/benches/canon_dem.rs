//! Canonicalise + DEM of a real 120k-point KITTI scan on one thread (target: <= 10 ms).
//!
//! Run: `cargo bench -p findernet --bench canon_dem`. The scan comes from
//! `$FINDERNET_REAL_DATA` or `../shared/data/real` beside the repository.

mod support;

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use findernet::canon::canonicalise;
use findernet::cloud::read_cloud;
use findernet::dem::{Dem, DemConfig};

fn bench(c: &mut Criterion) {
    let path = support::kitti_sample("000094.bin");
    let cloud = read_cloud(&path).unwrap_or_else(|e| panic!("{e}")).cloud;
    let cfg = DemConfig::default();
    let canon = canonicalise(&cloud).expect("KITTI scan has ground");
    let mut g = c.benchmark_group("kitti_scan");
    g.throughput(Throughput::Elements(cloud.len() as u64));
    g.bench_function("canonicalise", |b| b.iter(|| canonicalise(black_box(&cloud)).unwrap()));
    g.bench_function("dem_128x0.4m", |b| b.iter(|| Dem::from_scan(black_box(&cloud), &canon, cfg)));
    g.bench_function("canonicalise_plus_dem", |b| {
        b.iter(|| {
            let c = canonicalise(black_box(&cloud)).unwrap();
            Dem::from_scan(&cloud, &c, cfg)
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
