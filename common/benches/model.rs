//! Model speed on this machine: encode one DEM, score one pair and five (DYT + distance) in burn
//! and on the CPU without burn, decode one latent both ways, write and read its keyframe
//! (the context coder against the zstd payloads, measured in the same run), and answer
//! one query against a database of 10,000 keyframes (ring-key pre-filter + re-rank of K).
//!
//! Run: `cargo bench -p findernet --bench model` (`FINDERNET_BENCH_MODEL=DIR` benches the
//! model folder DIR instead, for example `common/weights/luf_place`). Uses the shipped model
//! and real KITTI DEMs
//! (the database is made of the latents of a real scan under 10,000 different yaws and
//! shifts would be costly to build, so it holds latents encoded from the four KITTI samples
//! and their rotations by the DYT's rotation sampler: the index and re-ranking costs do not
//! depend on what the latents show).

mod support;

use std::hint::black_box;

use burn::prelude::*;
use criterion::{Criterion, criterion_group, criterion_main};
use findernet::canon::canonicalise;
use findernet::cloud::read_cloud;
use findernet::codec::keyframe::ZSTD_LEVEL;
use findernet::codec::{Keyframe, QuantisedLatent, context};
use findernet::dem::Dem;
use findernet::index::{KEY_DIM, KeyIndex, ring_key};
use findernet::infer::{DecoderCpu, PairScorer};
use findernet::model::dyt::rotate;
use findernet::model::{latent_tensor, latents_to_vecs, weights};

fn bench(c: &mut Criterion) {
    let device = Device::flex();
    let dir = std::env::var_os("FINDERNET_BENCH_MODEL").map(std::path::PathBuf::from);
    let model = weights::load_or_embedded(dir.as_deref(), &device).expect("the model loads");
    let cfg = model.config.clone();
    let dems: Vec<Vec<f32>> = ["000094.bin", "000095.bin", "000198.bin", "000199.bin"]
        .iter()
        .map(|f| {
            let scan = read_cloud(&support::kitti_sample(f)).expect("real scan").cloud;
            Dem::from_scan(&scan, &canonicalise(&scan).expect("ground"), cfg.dem).data
        })
        .collect();
    c.bench_function("encode_one_dem", |b| {
        b.iter(|| model.encode(model.dem_tensor(&[black_box(&dems[0])], &device)).into_data())
    });

    let base = latents_to_vecs(model.encode(model.dem_tensor(&[&dems[0], &dems[1], &dems[2], &dems[3]], &device)));
    let q = latent_tensor(&cfg, &[&base[0]], &device);
    let cand = latent_tensor(&cfg, &[&base[1]], &device);
    c.bench_function("score_one_pair", |b| {
        b.iter(|| model.pair(q.clone(), black_box(cand.clone())).distance.into_data())
    });
    let q5 = latent_tensor(&cfg, &[base[0].as_slice(); 5], &device);
    let c5 = latent_tensor(&cfg, &[base[1].as_slice(); 5], &device);
    c.bench_function("score_five_pairs", |b| {
        b.iter(|| model.pair(q5.clone(), black_box(c5.clone())).distance.into_data())
    });
    // The same on the CPU without burn (what the broker runs): the query's side once, then
    // one candidate, or five.
    let scorer = PairScorer::of(&model);
    c.bench_function("score_one_pair_cpu", |b| b.iter(|| scorer.score(&scorer.query(&base[0]), black_box(&base[1]))));
    c.bench_function("score_five_pairs_cpu", |b| {
        b.iter(|| {
            let query = scorer.query(&base[0]);
            (0..5).map(|_| scorer.score(&query, black_box(&base[1])).distance).sum::<f32>()
        })
    });
    c.bench_function("decode_one_latent", |b| {
        b.iter(|| model.decode(latent_tensor(&cfg, &[black_box(&base[0])], &device)).into_data())
    });
    let decoder = DecoderCpu::of(&model.decoder);
    c.bench_function("decode_one_latent_cpu", |b| {
        b.iter(|| decoder.forward(black_box(&base[0]), cfg.latent_channels, cfg.latent_side()))
    });
    keyframe_codec(c, &base[0], cfg.latent_channels, cfg.latent_side());

    // A database of 10,000 latents: the four samples turned by 2,500 yaws each.
    let mut db: Vec<Vec<f32>> = Vec::with_capacity(10_000);
    for chunk in 0..100 {
        let yaws: Vec<f32> = (0..25).map(|k| (chunk * 25 + k) as f32 * 0.0025).collect();
        for l in &base {
            let t = latent_tensor(&cfg, &vec![l.as_slice(); yaws.len()], &device);
            let cs = Tensor::<1>::from_data(
                TensorData::new(yaws.iter().map(|y| y.cos()).collect::<Vec<_>>(), [yaws.len()]),
                &device,
            );
            let sn = Tensor::<1>::from_data(
                TensorData::new(yaws.iter().map(|y| y.sin()).collect::<Vec<_>>(), [yaws.len()]),
                &device,
            );
            db.extend(latents_to_vecs(rotate(t, cs, sn)));
        }
    }
    let mut index = KeyIndex::<KEY_DIM>::new();
    for l in &db {
        index.add(ring_key(l, cfg.latent_channels, cfg.latent_side()));
    }
    let k = 10;
    let query = &base[2];
    c.bench_function("query_10k_keyframes_k10", |b| {
        b.iter(|| {
            let key = ring_key(black_box(query), cfg.latent_channels, cfg.latent_side());
            let cands = index.nearest(&key, index.len(), k);
            let qs = latent_tensor(&cfg, &vec![query.as_slice(); cands.len()], &device);
            let cs = latent_tensor(&cfg, &cands.iter().map(|&j| db[j].as_slice()).collect::<Vec<_>>(), &device);
            model.pair(qs, cs).distance.into_data()
        })
    });
}

/// The keyframe's wire encoding of a real latent at the default 6 bits, whole and by part:
/// the context coder alone, and the two zstd payloads it is chosen against (what version 3
/// wrote), as the baseline measured in the same run; and the decoding.
fn keyframe_codec(c: &mut Criterion, latent: &[f32], channels: usize, side: usize) {
    let shape = [channels, side, side].map(|v| v as u16);
    let kf = Keyframe::of_latent(QuantisedLatent::quantise_bits(latent, shape, 6));
    let codes = kf.latent.codes.clone();
    c.bench_function("keyframe_to_wire", |b| b.iter(|| black_box(&kf).encode()));
    c.bench_function("keyframe_context_coder_only", |b| b.iter(|| context::compress(black_box(&codes), shape, 6)));
    c.bench_function("keyframe_zstd_pair_only", |b| {
        b.iter(|| {
            let plain = zstd::bulk::compress(black_box(&codes), ZSTD_LEVEL).unwrap();
            let delta = zstd::bulk::compress(&QuantisedLatent::row_delta(&codes, side), ZSTD_LEVEL).unwrap();
            plain.len() + delta.len()
        })
    });
    let bytes = kf.encode();
    c.bench_function("keyframe_from_wire", |b| b.iter(|| Keyframe::decode(black_box(&bytes)).unwrap()));
}

criterion_group!(benches, bench);
criterion_main!(benches);
