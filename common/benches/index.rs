//! The retrieval pre-filter's exact scan at 10,000 and 100,000 keys: the sketched scan
//! (`KeyIndex::new`, bounds from 8-value sketches) against every full distance computed
//! (`KeyIndex::plain`, the baseline; both give the same neighbours), each also as the
//! portable build's code (`_portable`: `KeyIndex::nearest_portable`, SSE2) against the scan
//! compiled for the vector unit the CPU has (AVX2 on most x86-64). The keys are unit
//! vectors near a 6-dimensional subspace of the 48 dimensions, as ring keys are; the query
//! bench (`cargo bench --workspace --bench query`) measures the same on real places.
//!
//! Run: `cargo bench --workspace --bench index`.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use findernet::index::{KEY_DIM, KeyIndex};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// `n` unit keys near a random 6-dimensional subspace, and `queries` more like them.
fn structured_keys(n: usize, queries: usize) -> (Vec<[f32; KEY_DIM]>, Vec<[f32; KEY_DIM]>) {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let basis: Vec<[f32; KEY_DIM]> = (0..6).map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0))).collect();
    let mut make = || -> [f32; KEY_DIM] {
        let w: Vec<f32> = (0..6).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut key: [f32; KEY_DIM] =
            std::array::from_fn(|i| (0..6).map(|b| w[b] * basis[b][i]).sum::<f32>() + rng.random_range(-0.02..0.02));
        let norm = key.iter().map(|v| v * v).sum::<f32>().sqrt();
        key.iter_mut().for_each(|v| *v /= norm);
        key
    };
    let keys = (0..n).map(|_| make()).collect();
    (keys, (0..queries).map(|_| make()).collect())
}

fn bench(c: &mut Criterion) {
    let (keys, queries) = structured_keys(100_000, 64);
    let mut g = c.benchmark_group("key_index_nearest_5");
    for (name, mut index) in [("sketched", KeyIndex::<KEY_DIM>::new()), ("plain", KeyIndex::plain())] {
        for k in &keys {
            index.add(*k);
        }
        for end in [10_000, 100_000] {
            let mut q = queries.iter().cycle();
            g.bench_function(format!("{name}_{end}"), |b| {
                b.iter(|| black_box(index.nearest(q.next().expect("cycled"), end, 5)))
            });
            g.bench_function(format!("{name}_{end}_portable"), |b| {
                b.iter(|| black_box(index.nearest_portable(q.next().expect("cycled"), end, 5)))
            });
        }
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
