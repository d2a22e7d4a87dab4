//! The broker's query time against place databases of 1k, 10k and 100k DISTINCT places.
//!
//! The places are keyframes as agents make them, of quadrotors flying their own routes over
//! generated LUF-like worlds that differ by seed (`findernet_sim::places`, cached on disk in
//! `target/bench-places` the first time: about an hour on 2 cores; `findernet-sim places`
//! makes the same set). They are stored world by world in a real place database (redb, in a
//! temporary folder) and indexed as the broker indexes them; a query reads its candidates
//! back from the database, as the broker does.
//!
//! Each size has its own database and index, and the sizes take turns query by query, so
//! that the machine's slower spells fall on every size alike. At each size, half the
//! queries have a true loop (a keyframe of another quadrotor of a
//! stored world, within 4 m in plan of a stored place) and half have none (keyframes of a
//! world that is not stored). The search is the broker's `Places::search` with its default
//! settings. Printed per size: p50 / p99 over all queries and per kind, the mean time of
//! each stage (pre-filter, fetch, head, decode, query keypoints, verification), and how the
//! answers compare with the truth. Beside it, in the same run and on the same ring keys, the
//! key index alone: its sketched scan against the plain scan that computes every distance
//! (the baseline; they take turns query by query, and the neighbours must agree).
//!
//! Run: `cargo bench --workspace --bench query`. `FINDERNET_BENCH_PLACES=DIR` puts the cache
//! elsewhere, `FINDERNET_BENCH_PLACE_COUNT=N` makes a smaller set (the sizes above N are
//! skipped), and `FINDERNET_BENCH_JSON=FILE` writes the figures as a report.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use burn::prelude::*;
use findernet::codec::Keyframe;
use findernet::codec::reply::KeyframeId;
use findernet::eval::provenance::Provenance;
use findernet::eval::stats::quantile;
use findernet::index::{KEY_DIM, KeyIndex, RingKey, ring_key};
use findernet_broker::db::PlaceDb;
use findernet_broker::places::{PlaceConfig, Places, SearchCost};
use findernet_sim::places::{Place, PlaceSet, PlaceSetSpec, UNSEEN_WORLD, nearest_stored, open_or_generate, planar};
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
    /// The key index alone, 5 nearest of the same queries' ring keys: mean microseconds of
    /// the sketched scan and of the plain scan (every distance computed).
    scan_sketched_us: f64,
    scan_plain_us: f64,
}

#[derive(Serialize)]
struct Report {
    provenance: Provenance,
    worlds: u32,
    stored_places: usize,
    mean_keyframe_bytes: f64,
    sizes: Vec<SizeReport>,
}

/// The ring key of a keyframe.
fn key_of(kf: &Keyframe) -> RingKey {
    let [c, side, _] = kf.latent.shape.map(usize::from);
    ring_key(&kf.latent.dequantise(), c, side)
}

/// A set's keyframe (checked when the set was read).
fn decoded(p: &Place) -> Keyframe {
    Keyframe::decode(&p.keyframe).expect("the set's keyframes were checked when read")
}

/// Mean microseconds per query of the 5 nearest among all keys, in the sketched and the
/// plain index, which take turns query by query (each going first every other query).
/// Fails when their neighbours differ.
fn time_scans(sketched: &KeyIndex<KEY_DIM>, plain: &KeyIndex<KEY_DIM>, queries: &[RingKey]) -> Result<(f64, f64)> {
    let (mut us_sketched, mut us_plain) = (0.0, 0.0);
    let timed = |index: &KeyIndex<KEY_DIM>, q: &RingKey, us: &mut f64| {
        let t = Instant::now();
        let found = index.nearest(q, index.len(), 5);
        *us += t.elapsed().as_secs_f64() * 1e6;
        found
    };
    for (k, q) in queries.iter().enumerate() {
        let (got, want) = if k % 2 == 0 {
            let got = timed(sketched, q, &mut us_sketched);
            (got, timed(plain, q, &mut us_plain))
        } else {
            let want = timed(plain, q, &mut us_plain);
            (timed(sketched, q, &mut us_sketched), want)
        };
        anyhow::ensure!(
            got == want,
            "the sketched scan's neighbours differ from the plain scan's at {} keys",
            plain.len()
        );
    }
    let n = queries.len().max(1) as f64;
    Ok((us_sketched / n, us_plain / n))
}

fn stored_id(p: &Place) -> KeyframeId {
    KeyframeId { agent: p.world * 100 + p.agent, seq: u64::from(p.frame) }
}

/// Evenly spaced picks of at most `n` of `items`.
fn spread<T: Copy>(items: &[T], n: usize) -> Vec<T> {
    let step = (items.len() as f64 / n as f64).max(1.0);
    (0..n.min(items.len())).map(|k| items[(k as f64 * step) as usize]).collect()
}

/// One database size: its own place database and index, the queries asked of it, and
/// what they took.
struct Database<'a> {
    size: usize,
    places: Places,
    db: PlaceDb,
    sketched: KeyIndex<KEY_DIM>,
    plain: KeyIndex<KEY_DIM>,
    /// Queries in the order asked: whether each has a true loop.
    order: Vec<(bool, &'a Place)>,
    timed: Timed,
}

/// What one size's queries took and answered.
#[derive(Default)]
struct Timed {
    with: Vec<f64>,
    without: Vec<f64>,
    within: usize,
    farther: usize,
    cost: SearchCost,
}

/// The first `size` stored places in a fresh database and index, and the queries for that
/// size: those with a stored place within 4 m, and those of the unseen world, alternating.
fn database<'a>(set: &'a PlaceSet, size: usize, dir: &Path, device: &Device) -> Result<Database<'a>> {
    let model = findernet::model::weights::embedded(device).context("shipped model")?;
    let keynet = findernet::keynet::embedded(device).context("shipped keypoint network")?;
    let mut d = Database {
        size,
        places: Places::new(model, keynet, PlaceConfig::default()),
        db: PlaceDb::open(&dir.join(format!("places_{size}.redb")))?,
        sketched: KeyIndex::new(),
        plain: KeyIndex::plain(),
        order: Vec::new(),
        timed: Timed::default(),
    };
    for chunk in set.stored[..size].chunks(512) {
        let rows: Vec<(u32, u64, &[u8])> = chunk
            .iter()
            .map(|p| {
                let id = stored_id(p);
                (id.agent, id.seq, p.keyframe.as_slice())
            })
            .collect();
        d.db.insert_keyframes(&rows)?;
        for p in chunk {
            let kf = decoded(p);
            d.places.insert(stored_id(p), &kf, None);
            let key = key_of(&kf);
            d.sketched.add(key);
            d.plain.add(key);
        }
    }
    let last_world = set.stored[size - 1].world;
    let with: Vec<&Place> = set
        .queries
        .iter()
        .filter(|q| q.world <= last_world && q.world != UNSEEN_WORLD)
        .filter(|q| nearest_stored(&set.stored, size, q).is_some_and(|(_, d)| d <= LOOP_RADIUS))
        .collect();
    let without: Vec<&Place> = set.queries.iter().filter(|q| q.world == UNSEEN_WORLD).collect();
    let (with, without) = (spread(&with, PER_KIND), spread(&without, PER_KIND));
    for k in 0..with.len().max(without.len()) {
        d.order.extend(with.get(k).map(|q| (true, *q)));
        d.order.extend(without.get(k).map(|q| (false, *q)));
    }
    Ok(d)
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
    let tmp = tempfile::tempdir()?;
    let index: HashMap<KeyframeId, usize> = set.stored.iter().enumerate().map(|(i, p)| (stored_id(p), i)).collect();
    let mut dbs: Vec<Database> = SIZES
        .into_iter()
        .filter(|&s| s <= set.stored.len())
        .map(|size| database(&set, size, tmp.path(), &device))
        .collect::<Result<_>>()?;
    // The sizes take turns, query by query, each going first in turn: a slower spell of the
    // machine, or what one query leaves in the caches, falls on all.
    let turns = dbs.iter().map(|d| d.order.len()).max().unwrap_or(0);
    for k in 0..turns {
        if k > 0 {
            dbs.rotate_left(1);
        }
        for d in &mut dbs {
            if let Some(&(has_loop, q)) = d.order.get(k) {
                let fetch = |id: KeyframeId| {
                    d.db.keyframe(id.agent, id.seq).ok().flatten().and_then(|b| Keyframe::decode(&b).ok())
                };
                run_query(&mut d.places, &fetch, (&set.stored, &index), (has_loop, q), &mut d.timed);
            }
        }
    }
    let mut report = Report {
        provenance: Provenance { command: "cargo bench --workspace --bench query".into(), ..Provenance::now() },
        worlds: set.stored.last().map_or(0, |p| p.world + 1) + 1,
        stored_places: set.stored.len(),
        mean_keyframe_bytes: set.stored.iter().map(|p| p.keyframe.len()).sum::<usize>() as f64
            / set.stored.len().max(1) as f64,
        sizes: Vec::new(),
    };
    dbs.sort_by_key(|d| d.size);
    for d in dbs {
        let keys: Vec<RingKey> = d.order.iter().map(|(_, q)| key_of(&decoded(q))).collect();
        let scans = time_scans(&d.sketched, &d.plain, &keys)?;
        let r = summarise(d.size, d.timed, scans);
        print_size(&r);
        report.sizes.push(r);
    }
    if let Some(path) = std::env::var_os("FINDERNET_BENCH_JSON") {
        std::fs::write(&path, serde_json::to_string_pretty(&report)? + "\n")?;
    }
    Ok(())
}

fn print_size(r: &SizeReport) {
    println!(
        "{:>7} places: query p50 {:.1} ms, p99 {:.1} ms; with a loop ({}) p50 {:.1} / p99 {:.1} ms, \
         without ({}) p50 {:.1} / p99 {:.1} ms",
        r.places,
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
         verify {:.2}; {} decoded ({} cache hits); {} of {} loops answered within 4 m, {} answers farther; \
         key index alone: sketched {:.0} us, plain {:.0} us",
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
        r.answered_farther,
        r.scan_sketched_us,
        r.scan_plain_us
    );
}

/// Time one query against the places held, and check its answer against the truth.
fn run_query(
    places: &mut Places,
    fetch: &dyn Fn(KeyframeId) -> Option<Keyframe>,
    (stored, index): (&[Place], &HashMap<KeyframeId, usize>),
    (has_loop, q): (bool, &Place),
    timed: &mut Timed,
) {
    let kf = decoded(q);
    let id = KeyframeId { agent: 1_000_000 + q.world * 100 + q.agent, seq: u64::from(q.frame) };
    let t = Instant::now();
    let found = places.search(id, &kf, fetch);
    let ms = t.elapsed().as_secs_f64() * 1e3;
    timed.cost.add(&found.cost);
    if has_loop {
        timed.with.push(ms)
    } else {
        timed.without.push(ms)
    }
    if let Some(reply) = found.reply {
        let near = index.get(&reply.matched).is_some_and(|&i| {
            let p = &stored[i];
            p.world == q.world && planar(p, q) <= LOOP_RADIUS
        });
        if near && has_loop { timed.within += 1 } else { timed.farther += 1 }
    }
}

/// One size's figures: latency quantiles, mean stage times, answers, and the key index alone.
fn summarise(size: usize, mut t: Timed, (scan_sketched_us, scan_plain_us): (f64, f64)) -> SizeReport {
    let n = (t.with.len() + t.without.len()).max(1) as f64;
    let mut all: Vec<f64> = t.with.iter().chain(&t.without).copied().collect();
    let per = |v: f64| v / n;
    let c = t.cost;
    let stage_ms = SearchCost {
        prefilter_ms: per(c.prefilter_ms),
        fetch_ms: per(c.fetch_ms),
        head_ms: per(c.head_ms),
        decode_ms: per(c.decode_ms),
        keypoints_ms: per(c.keypoints_ms),
        verify_ms: per(c.verify_ms),
        ..c
    };
    let q = |v: &mut Vec<f64>, p: f64| if v.is_empty() { f64::NAN } else { quantile(v, p) };
    SizeReport {
        places: size,
        queries_with_loop: t.with.len(),
        queries_without_loop: t.without.len(),
        p50_ms: q(&mut all, 0.5),
        p99_ms: q(&mut all, 0.99),
        with_loop_p50_ms: q(&mut t.with, 0.5),
        with_loop_p99_ms: q(&mut t.with, 0.99),
        without_loop_p50_ms: q(&mut t.without, 0.5),
        without_loop_p99_ms: q(&mut t.without, 0.99),
        answered_within_4m: t.within,
        answered_farther: t.farther,
        stage_ms,
        scan_sketched_us,
        scan_plain_us,
    }
}
