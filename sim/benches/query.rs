//! The broker's query time against place databases of 1k, 10k and 100k DISTINCT places.
//!
//! The places are keyframes as agents make them, of quadrotors flying their own routes over
//! generated LUF-like worlds that differ by seed (`findernet_sim::places`, cached on disk in
//! `target/bench-places` the first time: about an hour on 2 cores; `findernet-sim places`
//! makes the same set). They are stored world by world in a real place database (redb, in a
//! temporary folder) and indexed as the broker indexes them; a query reads its candidates
//! back from the database, as the broker does.
//!
//! At each size, half the queries have a true loop (a keyframe of another quadrotor of a
//! stored world, within 4 m in plan of a stored place) and half have none (keyframes of a
//! world that is not stored). The search is the broker's `Places::search` with its default
//! settings. Printed per size: p50 / p99 over all queries and per kind, the mean time of
//! each stage (pre-filter, fetch, head, decode, query keypoints, verification), and how the
//! answers compare with the truth.
//!
//! Run: `cargo bench --workspace --bench query`. `FINDERNET_BENCH_PLACES=DIR` puts the cache
//! elsewhere, `FINDERNET_BENCH_PLACE_COUNT=N` makes a smaller set (the sizes above N are
//! skipped), and `FINDERNET_BENCH_JSON=FILE` writes the figures as a report.

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use burn::prelude::*;
use findernet::codec::Keyframe;
use findernet::codec::reply::KeyframeId;
use findernet::eval::provenance::Provenance;
use findernet::eval::stats::quantile;
use findernet_broker::db::PlaceDb;
use findernet_broker::places::{PlaceConfig, Places, SearchCost};
use findernet_sim::places::{Place, PlaceSetSpec, UNSEEN_WORLD, nearest_stored, open_or_generate, planar};
use serde::Serialize;

const SIZES: [usize; 3] = [1_000, 10_000, 100_000];
/// Queries of each kind (with a loop, without) per size.
const PER_KIND: usize = 150;
/// A query has a true loop when a stored place is this close in plan (the benchmark label).
const LOOP_RADIUS: f32 = 4.0;

/// The figures of one database size.
#[derive(Serialize)]
struct SizeReport {
    places: usize,
    queries_with_loop: usize,
    queries_without_loop: usize,
    p50_ms: f64,
    p99_ms: f64,
    with_loop_p50_ms: f64,
    with_loop_p99_ms: f64,
    without_loop_p50_ms: f64,
    without_loop_p99_ms: f64,
    /// Queries with a loop answered by a place within 4 m.
    answered_within_4m: usize,
    /// Answers farther than 4 m from the query (both kinds).
    answered_farther: usize,
    /// Mean milliseconds per query in each stage.
    stage_ms: SearchCost,
}

#[derive(Serialize)]
struct Report {
    provenance: Provenance,
    worlds: u32,
    stored_places: usize,
    mean_keyframe_bytes: f64,
    sizes: Vec<SizeReport>,
}

fn stored_id(p: &Place) -> KeyframeId {
    KeyframeId { agent: p.world * 100 + p.agent, seq: u64::from(p.frame) }
}

/// Evenly spaced picks of at most `n` of `items`.
fn spread<T: Copy>(items: &[T], n: usize) -> Vec<T> {
    let step = (items.len() as f64 / n as f64).max(1.0);
    (0..n.min(items.len())).map(|k| items[(k as f64 * step) as usize]).collect()
}

fn main() -> Result<()> {
    let dir = std::env::var_os("FINDERNET_BENCH_PLACES")
        .map(PathBuf::from)
        .unwrap_or_else(|| concat!(env!("CARGO_MANIFEST_DIR"), "/../target/bench-places").into());
    let count = std::env::var("FINDERNET_BENCH_PLACE_COUNT").ok().map(|v| v.parse()).transpose()?;
    let spec = PlaceSetSpec { places: count.unwrap_or(100_000), ..Default::default() };
    let set = open_or_generate(&dir, &spec, &|w, done, total| {
        if done == total || done % 1024 == 0 {
            eprintln!("places: world {w}, {done} of {total} scans");
        }
    })?;
    let device = Device::flex();
    let model = findernet::model::weights::embedded(&device).context("shipped model")?;
    let keynet = findernet::keynet::embedded(&device).context("shipped keypoint network")?;
    let mut places = Places::new(model, keynet, PlaceConfig::default());
    let tmp = tempfile::tempdir()?;
    let db = PlaceDb::open(&tmp.path().join("places.redb"))?;
    let fetch = |id: KeyframeId| db.keyframe(id.agent, id.seq).ok().flatten().and_then(|b| Keyframe::decode(&b).ok());
    let index: HashMap<KeyframeId, usize> = set.stored.iter().enumerate().map(|(i, p)| (stored_id(p), i)).collect();
    let mut report = Report {
        provenance: Provenance { command: "cargo bench --workspace --bench query".into(), ..Provenance::now() },
        worlds: set.stored.last().map_or(0, |p| p.world + 1) + 1,
        stored_places: set.stored.len(),
        mean_keyframe_bytes: set.stored.iter().map(|p| p.keyframe.len()).sum::<usize>() as f64
            / set.stored.len().max(1) as f64,
        sizes: Vec::new(),
    };
    let mut stored = 0usize;
    for size in SIZES.into_iter().filter(|&s| s <= set.stored.len()) {
        for chunk in set.stored[stored..size].chunks(512) {
            let rows: Vec<(u32, u64, &[u8])> = chunk
                .iter()
                .map(|p| {
                    let id = stored_id(p);
                    (id.agent, id.seq, p.keyframe.as_slice())
                })
                .collect();
            db.insert_keyframes(&rows)?;
            for p in chunk {
                places.insert(stored_id(p), &Keyframe::decode(&p.keyframe)?, None);
            }
        }
        stored = size;
        let last_world = set.stored[size - 1].world;
        let with: Vec<&Place> = set
            .queries
            .iter()
            .filter(|q| q.world <= last_world && q.world != UNSEEN_WORLD)
            .filter(|q| nearest_stored(&set.stored, size, q).is_some_and(|(_, d)| d <= LOOP_RADIUS))
            .collect();
        let without: Vec<&Place> = set.queries.iter().filter(|q| q.world == UNSEEN_WORLD).collect();
        let (with, without) = (spread(&with, PER_KIND), spread(&without, PER_KIND));
        let r = run_queries(&mut places, &fetch, &set.stored, &index, (&with, &without));
        println!(
            "{size:>7} places: query p50 {:.1} ms, p99 {:.1} ms; with a loop ({}) p50 {:.1} / p99 {:.1} ms, \
             without ({}) p50 {:.1} / p99 {:.1} ms",
            r.p50_ms,
            r.p99_ms,
            r.queries_with_loop,
            r.with_loop_p50_ms,
            r.with_loop_p99_ms,
            r.queries_without_loop,
            r.without_loop_p50_ms,
            r.without_loop_p99_ms
        );
        let s = &r.stage_ms;
        println!(
            "         mean ms per query: pre-filter {:.2}, fetch {:.2}, head {:.2}, decode {:.2}, query keypoints {:.2}, \
             verify {:.2}; {} decoded ({} cache hits); {} of {} loops answered within 4 m, {} answers farther",
            s.prefilter_ms,
            s.fetch_ms,
            s.head_ms,
            s.decode_ms,
            s.keypoints_ms,
            s.verify_ms,
            s.decoded,
            s.cache_hits,
            r.answered_within_4m,
            r.queries_with_loop,
            r.answered_farther
        );
        report.sizes.push(r);
    }
    if let Some(path) = std::env::var_os("FINDERNET_BENCH_JSON") {
        std::fs::write(&path, serde_json::to_string_pretty(&report)? + "\n")?;
    }
    Ok(())
}

/// Time every query (with and without a loop, alternating) against the places held.
fn run_queries(
    places: &mut Places,
    fetch: &dyn Fn(KeyframeId) -> Option<Keyframe>,
    stored: &[Place],
    index: &HashMap<KeyframeId, usize>,
    (with, without): (&[&Place], &[&Place]),
) -> SizeReport {
    let mut order: Vec<(bool, &Place)> = Vec::new();
    for k in 0..with.len().max(without.len()) {
        order.extend(with.get(k).map(|q| (true, *q)));
        order.extend(without.get(k).map(|q| (false, *q)));
    }
    let (mut t_with, mut t_without) = (Vec::new(), Vec::new());
    let (mut within, mut farther) = (0, 0);
    let mut cost = SearchCost::default();
    for (has_loop, q) in order {
        let kf = Keyframe::decode(&q.keyframe).expect("the set's keyframes were checked when read");
        let id = KeyframeId { agent: 1_000_000 + q.world * 100 + q.agent, seq: u64::from(q.frame) };
        let t = Instant::now();
        let found = places.search(id, &kf, fetch);
        let ms = t.elapsed().as_secs_f64() * 1e3;
        cost.add(&found.cost);
        if has_loop {
            t_with.push(ms)
        } else {
            t_without.push(ms)
        }
        if let Some(reply) = found.reply {
            let near = index.get(&reply.matched).is_some_and(|&i| {
                let p = &stored[i];
                p.world == q.world && planar(p, q) <= LOOP_RADIUS
            });
            if near && has_loop { within += 1 } else { farther += 1 }
        }
    }
    let n = (t_with.len() + t_without.len()).max(1) as f64;
    let mut all: Vec<f64> = t_with.iter().chain(&t_without).copied().collect();
    let per = |v: f64| v / n;
    let stage_ms = SearchCost {
        prefilter_ms: per(cost.prefilter_ms),
        fetch_ms: per(cost.fetch_ms),
        head_ms: per(cost.head_ms),
        decode_ms: per(cost.decode_ms),
        keypoints_ms: per(cost.keypoints_ms),
        verify_ms: per(cost.verify_ms),
        ..cost
    };
    let q = |v: &mut Vec<f64>, p: f64| if v.is_empty() { f64::NAN } else { quantile(v, p) };
    SizeReport {
        places: places.len(),
        queries_with_loop: t_with.len(),
        queries_without_loop: t_without.len(),
        p50_ms: q(&mut all, 0.5),
        p99_ms: q(&mut all, 0.99),
        with_loop_p50_ms: q(&mut t_with, 0.5),
        with_loop_p99_ms: q(&mut t_with, 0.99),
        without_loop_p50_ms: q(&mut t_without, 0.5),
        without_loop_p99_ms: q(&mut t_without, 0.99),
        answered_within_4m: within,
        answered_farther: farther,
        stage_ms,
    }
}
