//! The broker's query time against place databases of 1k, 10k and 100k keyframes: retrieval
//! pre-filter, DYT + learned distance on the candidates, then (when one passes) decoding the
//! query and the best candidates and registering them. Prints p50 / p99 per size and the
//! mean time per stage.
//!
//! Not yet the benchmark the broker issue asks for: the places are copies of one keyframe.
//!
//! The places are the real KITTI 00 frame 95 keyframe under many yaws (each turned latent
//! quantised as an agent does), stored in a real place database (redb, in a temporary
//! folder) from which a query reads its candidates back, as the broker does. Queries alternate frame 94 (a true loop with every place)
//! and frame 198 (another place: no loop, so every verification runs and fails).
//!
//! Run: `cargo bench --workspace --bench query`.

use std::time::Instant;

use burn::prelude::*;
use findernet::cloud::read_cloud;
use findernet::codec::reply::KeyframeId;
use findernet::codec::{Keyframe, QuantisedLatent};
use findernet::eval::stats::quantile;
use findernet::model::dyt::rotate;
use findernet::model::{latent_tensor, latents_to_vecs};
use findernet::pipeline::{DEFAULT_BITS, keyframe_of};
use findernet_broker::db::PlaceDb;
use findernet_broker::places::{PlaceConfig, Places, SearchCost};

const QUERIES: usize = 200;

fn sample(name: &str) -> std::path::PathBuf {
    let root = std::env::var_os("FINDERNET_REAL_DATA")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/real").into());
    root.join("kitti00_samples").join(name)
}

fn main() {
    let device = Device::flex();
    let model = findernet::model::weights::embedded(&device).expect("shipped model");
    let keynet = findernet::keynet::embedded(&device).expect("shipped keypoint network");
    let c = model.config.clone();
    let shape = [c.latent_channels as u16, c.latent_side() as u16, c.latent_side() as u16];
    let real: Vec<Keyframe> = ["000094.bin", "000095.bin", "000198.bin"]
        .iter()
        .map(|f| {
            keyframe_of(&model, &read_cloud(&sample(f)).expect("real scan").cloud, DEFAULT_BITS, &device)
                .expect("ground")
                .0
        })
        .collect();
    let mut places = Places::new(model.clone(), keynet, PlaceConfig::default());
    let dir = tempfile::tempdir().expect("temporary folder");
    let db = PlaceDb::open(&dir.path().join("places.redb")).expect("place database");
    let fetch = |id: KeyframeId| db.keyframe(id.agent, id.seq).ok().flatten().and_then(|b| Keyframe::decode(&b).ok());
    let mut stored = 0usize;
    for size in [1_000usize, 10_000, 100_000] {
        // Grow the database to `size` places: keyframe 95 turned by many yaws.
        while stored < size {
            let n = (size - stored).min(256);
            let base = &real[1];
            let yaws: Vec<f32> =
                (0..n).map(|k| ((stored + k) as f32 * 0.618_034).fract() * std::f32::consts::TAU).collect();
            let t = latent_tensor(&c, &vec![base.latent.dequantise().as_slice(); n], &device);
            let cs =
                Tensor::<1>::from_data(TensorData::new(yaws.iter().map(|y| y.cos()).collect::<Vec<_>>(), [n]), &device);
            let sn =
                Tensor::<1>::from_data(TensorData::new(yaws.iter().map(|y| y.sin()).collect::<Vec<_>>(), [n]), &device);
            let kfs: Vec<Keyframe> = latents_to_vecs(rotate(t, cs, sn))
                .iter()
                .enumerate()
                .map(|(k, l)| Keyframe {
                    agent: 9,
                    seq: (stored + k) as u64,
                    latent: QuantisedLatent::quantise_bits(l, shape, DEFAULT_BITS),
                    ..base.clone()
                })
                .collect();
            let bytes: Vec<Vec<u8>> = kfs.iter().map(Keyframe::encode).collect();
            let rows: Vec<(u32, u64, &[u8])> =
                kfs.iter().zip(&bytes).map(|(k, b)| (k.agent, k.seq, b.as_slice())).collect();
            db.insert_keyframes(&rows).expect("stored");
            for kf in &kfs {
                places.insert(KeyframeId { agent: 9, seq: kf.seq }, kf, None);
            }
            stored += n;
        }
        let mut times = Vec::with_capacity(QUERIES);
        let mut found = 0;
        let mut cost = SearchCost::default();
        for q in 0..QUERIES {
            let kf = Keyframe { agent: 1, seq: q as u64, ..real[2 * (q % 2)].clone() };
            let t = Instant::now();
            let answer = places.search(KeyframeId { agent: 1, seq: kf.seq }, &kf, &fetch);
            found += usize::from(answer.reply.is_some());
            cost.add(&answer.cost);
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let (p50, p99) = (quantile(&mut times, 0.5), quantile(&mut times, 0.99));
        println!("{size:>7} places: query p50 {p50:.1} ms, p99 {p99:.1} ms ({found}/{QUERIES} found their loop)");
        let per = |v: f64| v / QUERIES as f64;
        println!(
            "         mean ms per query: pre-filter {:.2}, fetch {:.2}, head {:.2}, decode {:.2}, query keypoints {:.2}, \
             verify {:.2}; {} decoded ({} cache hits)",
            per(cost.prefilter_ms),
            per(cost.fetch_ms),
            per(cost.head_ms),
            per(cost.decode_ms),
            per(cost.keypoints_ms),
            per(cost.verify_ms),
            cost.decoded,
            cost.cache_hits
        );
    }
}
