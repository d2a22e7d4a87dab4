//! The broker's in-memory place index: per indexed place only its id and its retrieval key
//! (about 200 bytes), so memory stays flat as the database grows; the keyframes themselves
//! stay in the database and are read back for the few candidates of a query, and a keyframe
//! found at a place already indexed is not indexed again (see `PlaceConfig::merge_radius`).
//!
//! A query runs the retrieval pre-filter, then scores the candidates with the DYT and the
//! learned distance (on the CPU, [`findernet::infer::PairScorer`]), and verifies the best
//! ones geometrically with the DYT's yaw. The query is decoded and its keypoints found only
//! when a candidate passes the distance, on one thread while the best candidate is decoded
//! and its keypoints found on its turned DEM on another (it usually verifies); each further
//! candidate is decoded when its turn comes. Decoded DEMs of recent places are kept in a
//! least-recently-used cache (`PlaceConfig::dem_cache`, about 150 KB each): a place matched
//! again, or a query that becomes a place, is not decoded twice. Keeping decoded DEMs of
//! every place instead would cost 13 GB at 100k keyframes, keeping the keyframes 4 KB each.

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
        let mut ranked: Vec<(usize, f32, Vec<f32>)> = cands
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
        // unless cached, keypoints on its DEM turned by the DYT yaw) on two threads: the
        // first candidate usually verifies, so its side is rarely computed for nothing.
        let (_, m0, kf0) = &cands[*k0];
        let cached = self.dems.get(m0).cloned();
        let (query, mut first) = std::thread::scope(|s| {
            let candidate = s.spawn(|| self.candidate_side(cached, kf0, yaws0));
            let query = self.prepare_query(kf);
            (query, candidate.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic)))
        });
        let Some((q, query_cost)) = query else { return Found { reply: None, cost, prepared: None } };
        cost.add(&query_cost);
        let resolution = c.dem.resolution;
        let mut reply = None;
        for (rank, (k, distance, yaws)) in ranked.into_iter().enumerate() {
            let (_, matched, kf) = &cands[k];
            let side = if rank == 0 {
                first.take()
            } else {
                let cached = self.dems.get(matched).cloned();
                self.candidate_side(cached, kf, &yaws)
            };
            let Some(side) = side else { continue };
            cost.add(&side.cost);
            if side.cost.decoded > 0 {
                self.dems.put(*matched, side.prepared.clone());
            }
            cost.verified += 1;
            let t = Instant::now();
            let r = register_turned(resolution, &q, &side.prepared, &side.turned, &self.cfg.register, &self.keynet);
            cost.verify_ms += ms(t);
            if let Some(r) = r.ok().filter(|r| r.planar.inliers >= self.cfg.min_inliers) {
                let inliers = r.planar.inliers as u32;
                reply = Some(LoopReply { query: id, matched: *matched, transform: r.transform, distance, inliers });
                break;
            }
        }
        Found { reply, cost, prepared: Some(q) }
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

#[cfg(test)]
mod tests {
    use burn::prelude::*;
    use findernet::cloud::read_cloud;
    use findernet::pipeline::{DEFAULT_BITS, keyframe_of};

    use super::*;

    /// Keyframes of KITTI 00 frames 94 and 95 (one place, 1 m apart) as agents make them.
    fn real_pair() -> (Places, Keyframe, Keyframe) {
        let device = Device::flex();
        let model = findernet::model::weights::embedded(&device).unwrap();
        let keynet = findernet::keynet::embedded(&device).unwrap();
        let root = std::env::var_os("FINDERNET_REAL_DATA")
            .map(std::path::PathBuf::from)
            .unwrap_or_else(|| concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/real").into())
            .join("kitti00_samples");
        let kf = |f: &str, agent, seq| Keyframe {
            agent,
            seq,
            ..keyframe_of(&model, &read_cloud(&root.join(f)).unwrap().cloud, DEFAULT_BITS, &device).unwrap().0
        };
        let (a, b) = (kf("000095.bin", 2, 0), kf("000094.bin", 1, 0));
        (Places::new(model, keynet, PlaceConfig::default()), a, b)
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
}
