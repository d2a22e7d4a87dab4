//! The broker's in-memory place index: per indexed place only its id and its retrieval key
//! (about 200 bytes), so memory stays flat as the database grows; the keyframes themselves
//! stay in the database and are read back for the few candidates of a query, and a keyframe
//! found at a place already indexed is not indexed again (see `PlaceConfig::merge_radius`).
//!
//! A query runs the retrieval pre-filter, then scores the candidates with the DYT and the
//! learned distance (on the CPU, [`findernet::infer::PairScorer`]), and verifies the best
//! ones geometrically with the DYT's yaw. The query is decoded and its keypoints found only
//! when a candidate passes the distance, on one thread while the best candidate is decoded
//! and its keypoints found on its turned DEM on another (it usually verifies); when it fails,
//! the next two candidates are made ready the same way, two at once, and registered in
//! order (`PlaceConfig::verify_threads` = 1 does it all on one thread). Decoded DEMs of
//! recent places are kept in a least-recently-used cache (`PlaceConfig::dem_cache`, about
//! 150 KB each): a place matched again, or a query that becomes a place, is not decoded
//! twice. Keeping decoded DEMs of every place instead would cost 13 GB at 100k keyframes,
//! keeping the keyframes 4 KB each.

use std::num::NonZeroUsize;
use std::sync::Arc;
use std::time::Instant;

use findernet::codec::Keyframe;
use findernet::codec::reply::{KeyframeId, LoopReply};
use findernet::index::ring_key;
use findernet::infer::PairScorer;
use findernet::keynet::features::LearnedFeatures;
use findernet::keynet::net::KeyNet;
use findernet::model::FinderNet;
use findernet::register::{PreparedKeyframe, RegisterConfig, prepare_candidates, register_turned, turned_features};
use lru::LruCache;
use serde::{Deserialize, Serialize};

use crate::keys::{Key, SharedKeys};

/// How loops are searched and accepted.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlaceConfig {
    /// Candidates from the retrieval pre-filter, re-ranked by the learned distance.
    pub candidates: usize,
    /// Largest learned distance of a loop candidate.
    pub max_distance: f32,
    /// Candidates (best first) verified by registration per query.
    pub verify: usize,
    /// Threads a search prepares its registrations on, 1 or 2. With 2 the query's side
    /// (decode, keypoints) and the best candidate's are computed at once, and when the best
    /// fails, the next two candidates' sides at once (the second of them for nothing when
    /// the first verifies; its decoded DEM is cached). The loop found is the same either way.
    pub verify_threads: usize,
    /// Fewest registration inliers of an accepted loop.
    pub min_inliers: usize,
    /// Keyframes of an agent's own recent past that are not loop candidates for it.
    pub own_recent: u64,
    /// A keyframe whose loop is at most this far from its matched place (metres) is at a
    /// place already indexed: it is stored but not indexed again, so the index grows with
    /// the area seen, not with time spent (0 indexes every keyframe).
    pub merge_radius: f64,
    /// Decoded DEMs of recent places kept in memory (about 150 KB each; at least 1).
    pub dem_cache: usize,
    /// Registration settings.
    pub register: RegisterConfig,
}

impl Default for PlaceConfig {
    fn default() -> Self {
        Self {
            candidates: 5,
            max_distance: 10.0,
            verify: 3,
            verify_threads: 2,
            min_inliers: 8,
            own_recent: 50,
            merge_radius: 1.0,
            dem_cache: 256,
            register: RegisterConfig::default(),
        }
    }
}

/// What one search did and where its time went (milliseconds per stage).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct SearchCost {
    /// Retrieval key and nearest neighbours in the index.
    pub prefilter_ms: f64,
    /// Reading the candidates' keyframes back from the database.
    pub fetch_ms: f64,
    /// DYT yaw and learned distance of every candidate.
    pub head_ms: f64,
    /// Decoding latents to DEMs (the query's and the verified candidates').
    pub decode_ms: f64,
    /// Keypoints: the network on the query's upright DEM and on each verified candidate's
    /// DEM turned by the DYT yaw. The query's side and the first candidate's run on two
    /// threads, so the stages' times add up to more than the search's.
    pub keypoints_ms: f64,
    /// Registering the candidates: matching the keypoints, RANSAC, the dense refinement and
    /// the lift to SE(3).
    pub verify_ms: f64,
    /// Candidates scored by the head.
    pub candidates: u64,
    /// Candidates registered.
    pub verified: u64,
    /// Latents decoded (the query's included).
    pub decoded: u64,
    /// Verified candidates whose decoded DEM came from the cache.
    pub cache_hits: u64,
    /// Searches whose query had to be decoded (a candidate passed the distance).
    pub queries_decoded: u64,
    /// Asking the other shards for their nearest places (ms; 0 for one broker).
    pub shards_ms: f64,
    /// Candidates the other shards offered.
    pub shard_candidates: u64,
    /// Candidates whose side was prepared ahead, on the second thread, and not registered
    /// because one before them verified (their time is in the stages above).
    pub prepared_unused: u64,
}

impl SearchCost {
    /// Add another search's cost to this one.
    pub fn add(&mut self, o: &SearchCost) {
        self.prefilter_ms += o.prefilter_ms;
        self.fetch_ms += o.fetch_ms;
        self.head_ms += o.head_ms;
        self.decode_ms += o.decode_ms;
        self.keypoints_ms += o.keypoints_ms;
        self.verify_ms += o.verify_ms;
        self.candidates += o.candidates;
        self.verified += o.verified;
        self.decoded += o.decoded;
        self.cache_hits += o.cache_hits;
        self.queries_decoded += o.queries_decoded;
        self.shards_ms += o.shards_ms;
        self.shard_candidates += o.shard_candidates;
        self.prepared_unused += o.prepared_unused;
    }
}

/// The answer of a search: the loop, if any, what it cost, and the query's decoded DEM if it
/// was needed (to be cached when the query becomes a place).
pub struct Found {
    /// The loop.
    pub reply: Option<LoopReply>,
    /// Where the time went.
    pub cost: SearchCost,
    /// The query made ready for registration, when a candidate passed the distance.
    pub prepared: Option<Arc<PreparedKeyframe>>,
}

/// A candidate made ready for its registration: its decoded DEM and its keypoints on the DEM
/// turned by each yaw hypothesis, with what they cost.
struct CandidateSide {
    prepared: Arc<PreparedKeyframe>,
    turned: Vec<(f32, LearnedFeatures)>,
    cost: SearchCost,
}

/// A candidate that passed the learned distance: its index among the candidates, its
/// distance and the yaws its registration tries.
type Ranked = (usize, f32, Vec<f32>);

/// A place another shard offers for a query: its squared key distance, id and keyframe.
pub type Candidate = (f32, KeyframeId, Keyframe);

/// The other shards' nearest places for a query (its id and key); none for one broker.
pub type Remote<'a> = &'a dyn Fn(KeyframeId, &Key) -> Vec<Candidate>;

/// The place index.
pub struct Places {
    model: FinderNet,
    keynet: KeyNet,
    scorer: PairScorer,
    cfg: PlaceConfig,
    keys: SharedKeys,
    dems: LruCache<KeyframeId, Arc<PreparedKeyframe>>,
}

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}

impl Places {
    /// An empty index using `model` and `keynet` (the search runs them on the CPU).
    pub fn new(model: FinderNet, keynet: KeyNet, cfg: PlaceConfig) -> Self {
        let scorer = PairScorer::of(&model);
        let cache = NonZeroUsize::new(cfg.dem_cache).unwrap_or(NonZeroUsize::MIN);
        Self { model, keynet, scorer, cfg, keys: SharedKeys::default(), dems: LruCache::new(cache) }
    }

    /// Places held.
    pub fn len(&self) -> usize {
        self.keys.read().len()
    }

    /// Whether no place is held.
    pub fn is_empty(&self) -> bool {
        self.keys.read().is_empty()
    }

    /// Whether keyframe `id` is held.
    pub fn contains(&self, id: KeyframeId) -> bool {
        self.keys.read().contains(id)
    }

    /// The place keys, shared (a shard's server answers other shards' queries from them).
    pub fn keys(&self) -> SharedKeys {
        self.keys.clone()
    }

    /// Keep only the places `keep` accepts; how many were dropped.
    pub fn retain(&mut self, keep: impl Fn(KeyframeId) -> bool) -> usize {
        self.keys.write().retain(keep)
    }

    /// A keyframe's retrieval key.
    fn key_of(&self, kf: &Keyframe) -> Key {
        let c = &self.model.config;
        ring_key(&kf.latent.dequantise(), c.latent_channels, c.latent_side())
    }

    /// The search and acceptance settings.
    pub fn config(&self) -> &PlaceConfig {
        &self.cfg
    }

    /// The model the index searches with (the DEM images of the map decode with it).
    pub fn model(&self) -> &FinderNet {
        &self.model
    }

    /// Whether a keyframe's latent has the model's shape.
    pub fn fits(&self, kf: &Keyframe) -> bool {
        let c = &self.model.config;
        kf.latent.shape == [c.latent_channels as u16, c.latent_side() as u16, c.latent_side() as u16]
    }

    /// The loop of keyframe `id` (which fits the model) among the places held (it is not
    /// added): the best candidate by learned distance that registers with enough inliers.
    /// `fetch` reads a held keyframe back from where it is stored (a candidate it cannot
    /// give is skipped).
    pub fn search(&mut self, id: KeyframeId, kf: &Keyframe, fetch: &dyn Fn(KeyframeId) -> Option<Keyframe>) -> Found {
        self.search_with(id, kf, fetch, &|_, _| Vec::new())
    }

    /// [`Self::search`] over these places and the ones `remote` offers (other shards' nearest
    /// places for the query): the candidates are the nearest of both by key distance (ties
    /// by id), so the loop is the one a single broker holding every place finds.
    pub fn search_with(
        &mut self,
        id: KeyframeId,
        kf: &Keyframe,
        fetch: &dyn Fn(KeyframeId) -> Option<Keyframe>,
        remote: Remote,
    ) -> Found {
        let mut cost = SearchCost::default();
        let c = &self.model.config;
        let latent = kf.latent.dequantise();
        let t = Instant::now();
        let key = ring_key(&latent, c.latent_channels, c.latent_side());
        let near = self.keys.read().nearest(id, &key, self.cfg.candidates, self.cfg.own_recent);
        cost.prefilter_ms = ms(t);
        let t = Instant::now();
        let mut cands: Vec<Candidate> = near.into_iter().filter_map(|(d, p)| fetch(p).map(|kf| (d, p, kf))).collect();
        cost.fetch_ms = ms(t);
        let t = Instant::now();
        let offered = remote(id, &key);
        cost.shards_ms = ms(t);
        cost.shard_candidates = offered.len() as u64;
        cands.extend(offered);
        cands.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        cands.dedup_by_key(|c| c.1);
        cands.truncate(self.cfg.candidates);
        let t = Instant::now();
        let query = self.scorer.query(&latent);
        let mut ranked: Vec<Ranked> = cands
            .iter()
            .enumerate()
            .map(|(k, (_, _, kf))| (k, self.scorer.score(&query, &kf.latent.dequantise())))
            .filter(|(_, s)| s.distance <= self.cfg.max_distance)
            .map(|(k, s)| {
                (k, s.distance, self.cfg.register.with_fan(s.yaw.hypotheses(self.cfg.register.yaw_hypotheses)))
            })
            .collect();
        ranked.sort_by(|a, b| a.1.total_cmp(&b.1));
        ranked.truncate(self.cfg.verify);
        cost.candidates = cands.len() as u64;
        cost.head_ms = ms(t);
        let Some((k0, _, yaws0)) = ranked.first() else { return Found { reply: None, cost, prepared: None } };
        // The query's side (decode, upright keypoints) and the best candidate's (decode
        // unless cached, keypoints on its DEM turned by the DYT yaw) at once when the search
        // has two threads: the first candidate usually verifies, so its side is rarely
        // computed for nothing.
        let (_, m0, kf0) = &cands[*k0];
        let cached = self.dems.get(m0).cloned();
        let threads = self.cfg.verify_threads;
        let (query, first) = two_ways(threads, || self.prepare_query(kf), || self.candidate_side(cached, kf0, yaws0));
        let Some((q, query_cost)) = query else { return Found { reply: None, cost, prepared: None } };
        cost.add(&query_cost);
        let reply = self.verify(id, &q, &cands, &ranked, first, &mut cost);
        Found { reply, cost, prepared: Some(q) }
    }

    /// Register the ranked candidates in order, the first one's side given, until one has
    /// enough inliers: that loop, with what it cost added to `cost`.
    fn verify(
        &mut self,
        id: KeyframeId,
        q: &PreparedKeyframe,
        cands: &[Candidate],
        ranked: &[Ranked],
        first: Option<CandidateSide>,
        cost: &mut SearchCost,
    ) -> Option<LoopReply> {
        let resolution = self.model.config.dem.resolution;
        let mut reply = None;
        let mut verify_ms = 0.0;
        let mut registered = Vec::new();
        let unused = first_accepted(
            ranked.len(),
            first,
            self.cfg.verify_threads,
            |rank| self.side_of(cands, &ranked[rank]),
            |rank, side: CandidateSide| {
                let (k, distance, _) = &ranked[rank];
                let matched = cands[*k].1;
                let t = Instant::now();
                let r = register_turned(resolution, q, &side.prepared, &side.turned, &self.cfg.register, &self.keynet);
                verify_ms += ms(t);
                registered.push((matched, side));
                let r = r.ok().filter(|r| r.planar.inliers >= self.cfg.min_inliers);
                reply = r.map(|r| LoopReply {
                    query: id,
                    matched,
                    transform: r.transform,
                    distance: *distance,
                    inliers: r.planar.inliers as u32,
                });
                reply.is_some()
            },
        );
        cost.verify_ms += verify_ms;
        cost.verified += registered.len() as u64;
        for (matched, side) in &registered {
            self.account(cost, *matched, side);
        }
        // A side prepared ahead and never registered: its cost was spent, and its decoded
        // DEM is kept for the next search that meets the place.
        for (rank, side) in &unused {
            self.account(cost, cands[ranked[*rank].0].1, side);
        }
        cost.prepared_unused += unused.len() as u64;
        reply
    }

    /// The side of a ranked candidate (its DEM from the cache when there).
    fn side_of(&self, cands: &[Candidate], (k, _, yaws): &Ranked) -> Option<CandidateSide> {
        let (_, matched, kf) = &cands[*k];
        self.candidate_side(self.dems.peek(matched).cloned(), kf, yaws)
    }

    /// Add a prepared side's cost to the search's, and cache the DEM it decoded (or mark
    /// the cached one as used now).
    fn account(&mut self, cost: &mut SearchCost, matched: KeyframeId, side: &CandidateSide) {
        cost.add(&side.cost);
        if side.cost.decoded > 0 {
            self.dems.put(matched, side.prepared.clone());
        } else {
            self.dems.promote(&matched);
        }
    }

    /// The query decoded, with its upright keypoints, and what that cost (None if it does
    /// not fit the model).
    fn prepare_query(&self, kf: &Keyframe) -> Option<(Arc<PreparedKeyframe>, SearchCost)> {
        let mut cost = SearchCost::default();
        let t = Instant::now();
        let mut q = prepare_candidates(&self.model, &self.keynet, &[kf], &self.cfg.register).ok()?.pop()?;
        cost.decode_ms += ms(t);
        let t = Instant::now();
        let upright = [(&q.dem.raw, 0.0)];
        q.dem.learned = findernet::keynet::features_turned(&self.keynet, &upright, &self.cfg.register.learned).pop();
        cost.keypoints_ms += ms(t);
        cost.decoded += 1;
        cost.queries_decoded += 1;
        Some((Arc::new(q), cost))
    }

    /// A candidate's side of its registration: its decoded DEM (`cached`, or decoded now)
    /// and its keypoints on that DEM turned by each of `yaws`, with what they cost.
    fn candidate_side(
        &self,
        cached: Option<Arc<PreparedKeyframe>>,
        kf: &Keyframe,
        yaws: &[f32],
    ) -> Option<CandidateSide> {
        let mut cost = SearchCost::default();
        let prepared = match cached {
            Some(p) => {
                cost.cache_hits += 1;
                p
            }
            None => {
                let t = Instant::now();
                let p = prepare_candidates(&self.model, &self.keynet, &[kf], &self.cfg.register).ok()?.pop()?;
                cost.decode_ms += ms(t);
                cost.decoded += 1;
                Arc::new(p)
            }
        };
        let t = Instant::now();
        let turned = turned_features(&self.keynet, &prepared.dem, yaws, &self.cfg.register);
        cost.keypoints_ms += ms(t);
        Some(CandidateSide { prepared, turned, cost })
    }

    /// Add a keyframe (already checked to fit the model): its id and retrieval key, and its
    /// decoded DEM to the cache when its search decoded it.
    pub fn insert(&mut self, id: KeyframeId, keyframe: &Keyframe, prepared: Option<Arc<PreparedKeyframe>>) {
        let key = self.key_of(keyframe);
        self.keys.write().add(id, key);
        if let Some(p) = prepared {
            self.dems.put(id, p);
        }
    }
}

/// `a` and `b`, on two threads when there are two ([`PlaceConfig::verify_threads`]), one
/// after the other on this thread otherwise.
fn two_ways<A: Send, B: Send>(threads: usize, a: impl FnOnce() -> A + Send, b: impl FnOnce() -> B + Send) -> (A, B) {
    if threads < 2 {
        return (a(), b());
    }
    std::thread::scope(|s| {
        let second = s.spawn(b);
        let first = a();
        (first, second.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic)))
    })
}

/// Try `n` ranked candidates in rank order until `accept` takes one: each is given its side
/// from `prepare` (the best's is `first`; a candidate without a side is skipped). When one
/// fails and there are two threads, the next two sides are prepared at once, so a search
/// that tries three candidates waits for two preparations, not three. Returns the sides
/// prepared ahead and never tried (with their ranks), after an accepted candidate.
fn first_accepted<S: Send>(
    n: usize,
    first: Option<S>,
    threads: usize,
    prepare: impl Fn(usize) -> Option<S> + Sync,
    mut accept: impl FnMut(usize, S) -> bool,
) -> Vec<(usize, S)> {
    let mut sides: Vec<Option<Option<S>>> = (0..n).map(|_| None).collect();
    if let Some(slot) = sides.first_mut() {
        *slot = Some(first);
    }
    for rank in 0..n {
        if sides[rank].is_none() {
            let ahead = threads > 1 && rank + 1 < n;
            let (now, next) = two_ways(threads, || prepare(rank), || ahead.then(|| prepare(rank + 1)));
            sides[rank] = Some(now);
            if let Some(next) = next {
                sides[rank + 1] = Some(next);
            }
        }
        let Some(side) = sides[rank].take().flatten() else { continue };
        if accept(rank, side) {
            break;
        }
    }
    sides.into_iter().enumerate().filter_map(|(rank, s)| Some((rank, s.flatten()?))).collect()
}

#[cfg(test)]
mod tests {
    use burn::prelude::*;
    use findernet::cloud::read_cloud;
    use findernet::pipeline::{DEFAULT_BITS, keyframe_of};

    use super::*;

    fn real_root() -> std::path::PathBuf {
        std::env::var_os("FINDERNET_REAL_DATA")
            .map(std::path::PathBuf::from)
            .unwrap_or_else(|| concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/real").into())
    }

    /// The keyframes agents make of real scans (files under the real data folder), the
    /// i-th as agent i's keyframe 0.
    fn real_keyframes(files: &[&str]) -> Vec<Keyframe> {
        let device = Device::flex();
        let model = findernet::model::weights::embedded(&device).unwrap();
        let keyframe = |(agent, file): (usize, &&str)| {
            let cloud = read_cloud(&real_root().join(file)).unwrap().cloud;
            Keyframe { agent: agent as u32, seq: 0, ..keyframe_of(&model, &cloud, DEFAULT_BITS, &device).unwrap().0 }
        };
        files.iter().enumerate().map(keyframe).collect()
    }

    /// An empty index with the shipped networks and the given settings.
    fn places_with(cfg: PlaceConfig) -> Places {
        let device = Device::flex();
        let model = findernet::model::weights::embedded(&device).unwrap();
        let keynet = findernet::keynet::embedded(&device).unwrap();
        Places::new(model, keynet, cfg)
    }

    /// Keyframes of KITTI 00 frames 94 and 95 (one place, 1 m apart) as agents make them.
    fn real_pair() -> (Places, Keyframe, Keyframe) {
        let [b, a] = real_keyframes(&["kitti00_samples/000094.bin", "kitti00_samples/000095.bin"]).try_into().unwrap();
        (places_with(PlaceConfig::default()), a, b)
    }

    fn id(k: &Keyframe) -> KeyframeId {
        KeyframeId { agent: k.agent, seq: k.seq }
    }

    /// A search whose candidates all fail the learned distance decodes nothing and finds no
    /// loop; the same search with the default distance decodes the query and the candidate,
    /// and finds the loop.
    #[test]
    fn nothing_is_decoded_unless_a_candidate_passes_the_distance() {
        let (mut places, place, query) = real_pair();
        places.insert(id(&place), &place, None);
        let fetch = |_: KeyframeId| Some(place.clone());
        places.cfg.max_distance = -1.0;
        let none = places.search(id(&query), &query, &fetch);
        assert!(none.reply.is_none() && none.prepared.is_none());
        assert_eq!((none.cost.candidates, none.cost.decoded, none.cost.verified), (1, 0, 0));
        places.cfg.max_distance = PlaceConfig::default().max_distance;
        let found = places.search(id(&query), &query, &fetch);
        assert_eq!(found.reply.map(|r| r.matched), Some(id(&place)), "frames 94 and 95 are a loop");
        assert_eq!((found.cost.decoded, found.cost.verified, found.cost.queries_decoded), (2, 1, 1));
    }

    /// A place verified again comes from the cache, and gives the same loop as when it was
    /// decoded; a query decoded by its search and then indexed is cached as well.
    #[test]
    fn a_place_verified_twice_is_decoded_once() {
        let (mut places, place, query) = real_pair();
        places.insert(id(&place), &place, None);
        let fetch = |_: KeyframeId| Some(place.clone());
        let first = places.search(id(&query), &query, &fetch);
        let again = places.search(id(&query), &query, &fetch);
        assert_eq!((first.cost.cache_hits, again.cost.cache_hits), (0, 1));
        assert_eq!(again.cost.decoded, 1, "only the query is decoded again");
        let (a, b) = (first.reply.unwrap(), again.reply.unwrap());
        assert_eq!((a.transform, a.inliers), (b.transform, b.inliers));
        // The query becomes a place with the DEM its search decoded.
        places.insert(id(&query), &query, first.prepared);
        assert!(places.dems.contains(&id(&query)));
    }

    /// A search on one thread and on two finds the same loop and verifies the same
    /// candidates: with four places passing the distance (KITTI 00 frames 94, 198, 199 and an
    /// NCLT scan) and the query frame 95, and again when no registration is accepted, where
    /// all three candidates are verified in turn and none was prepared for nothing.
    #[test]
    fn one_thread_and_two_verify_alike() {
        let mut stored = real_keyframes(&[
            "kitti00_samples/000094.bin",
            "kitti00_samples/000198.bin",
            "kitti00_samples/000199.bin",
            "other/nclt_1326652795280148.bin",
            "kitti00_samples/000095.bin",
        ]);
        // The last is the query, of an agent of its own.
        let query = stored.pop().unwrap();
        let fetch = |p: KeyframeId| stored.get(p.agent as usize).cloned();
        for min_inliers in [PlaceConfig::default().min_inliers, usize::MAX] {
            let [one, two] = &[1, 2].map(|verify_threads| {
                let cfg = PlaceConfig { max_distance: f32::MAX, verify_threads, min_inliers, ..PlaceConfig::default() };
                let mut places = places_with(cfg);
                for kf in &stored {
                    places.insert(id(kf), kf, None);
                }
                places.search(id(&query), &query, &fetch)
            });
            let answer = |f: &Found| f.reply.as_ref().map(|r| (r.matched, r.inliers, r.transform));
            assert_eq!(answer(one), answer(two), "min_inliers {min_inliers}");
            let counts = |f: &Found| (f.cost.candidates, f.cost.verified, f.cost.decoded, f.cost.prepared_unused);
            assert_eq!(counts(one), counts(two), "min_inliers {min_inliers}");
            if min_inliers == usize::MAX {
                assert!(one.reply.is_none());
                assert_eq!(counts(two), (4, 3, 4, 0), "three verified, the query and three candidates decoded");
            } else {
                assert_eq!(answer(two).map(|a| a.0), Some(id(&stored[0])), "frames 94 and 95 are a loop");
            }
        }
    }

    /// Candidates are tried in rank order until one is accepted; with two threads the two
    /// after a failed one are prepared together (so the second may be prepared for
    /// nothing, and is given back), with one thread none is prepared ahead; a candidate
    /// without a side is skipped.
    #[test]
    fn candidates_are_tried_in_rank_order_and_prepared_two_at_a_time() {
        use std::sync::Mutex;
        // (threads, the rank accepted, candidates without a side) ->
        // (ranks tried, ranks prepared, unused ranks)
        type Case = (usize, Option<usize>, &'static [usize]);
        let cases: [(Case, [&[usize]; 3]); 6] = [
            ((2, Some(0), &[]), [&[0], &[], &[]]),
            ((2, Some(1), &[]), [&[0, 1], &[1, 2], &[2]]),
            ((2, Some(2), &[]), [&[0, 1, 2], &[1, 2], &[]]),
            ((2, None, &[1]), [&[0, 2, 3], &[1, 2, 3], &[]]),
            ((1, Some(1), &[]), [&[0, 1], &[1], &[]]),
            ((1, None, &[2]), [&[0, 1, 3], &[1, 2, 3], &[]]),
        ];
        for ((threads, accepted, missing), [tried, prepared, unused]) in cases {
            let n = if accepted.is_some() { 3 } else { 4 };
            let made = Mutex::new(Vec::new());
            let mut seen = Vec::new();
            let prepare = |rank: usize| {
                made.lock().unwrap().push(rank);
                (!missing.contains(&rank)).then_some(rank)
            };
            let left = first_accepted(n, Some(0), threads, prepare, |rank, side| {
                assert_eq!(rank, side, "each candidate gets its own side");
                seen.push(rank);
                Some(rank) == accepted
            });
            let mut made = made.into_inner().unwrap();
            made.sort();
            let case = (threads, accepted, missing);
            assert_eq!(seen, tried, "tried, {case:?}");
            assert_eq!(made, prepared, "prepared, {case:?}");
            assert_eq!(left.iter().map(|l| l.0).collect::<Vec<_>>(), unused, "unused, {case:?}");
        }
    }
}
