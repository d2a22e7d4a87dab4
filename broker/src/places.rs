//! The broker's in-memory place index: per indexed place only its id and its retrieval key
//! (about 100 bytes), so memory stays flat as the database grows; the keyframes themselves
//! stay in the database and are read back for the few candidates of a query, and a keyframe
//! found at a place already indexed is not indexed again (see `PlaceConfig::merge_radius`).
//! A query is prepared once (decoded, keypoints found); it runs the retrieval pre-filter,
//! re-ranks the candidates with the DYT and the learned distance, and verifies the best ones
//! geometrically: each is decoded when its turn comes and registered, and the first with
//! enough inliers is the loop. Keeping decoded DEMs of every place instead would cost 130 KB
//! each (13 GB at 100k keyframes), keeping the keyframes 4 KB each.

use std::collections::HashMap;

use burn::prelude::*;
use findernet::codec::Keyframe;
use findernet::codec::reply::{KeyframeId, LoopReply};
use findernet::index::{KEY_DIM, KeyIndex, ring_key};
use findernet::keynet::net::KeyNet;
use findernet::model::{FinderNet, latent_tensor};
use findernet::register::{
    Keypoints, PreparedKeyframe, RegisterConfig, RegisterError, prepare_candidates, prepare_keyframes,
    register_prepared,
};
use serde::{Deserialize, Serialize};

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
            register: RegisterConfig::default(),
        }
    }
}

/// The place index.
pub struct Places {
    model: FinderNet,
    keynet: KeyNet,
    device: Device,
    cfg: PlaceConfig,
    places: Vec<KeyframeId>,
    index: KeyIndex<KEY_DIM>,
    by_id: HashMap<KeyframeId, usize>,
}

impl Places {
    /// An empty index using `model` and `keynet`.
    pub fn new(model: FinderNet, keynet: KeyNet, cfg: PlaceConfig, device: Device) -> Self {
        Self { model, keynet, device, cfg, places: Vec::new(), index: KeyIndex::new(), by_id: HashMap::new() }
    }

    /// Places held.
    pub fn len(&self) -> usize {
        self.places.len()
    }

    /// Whether no place is held.
    pub fn is_empty(&self) -> bool {
        self.places.is_empty()
    }

    /// Whether keyframe `id` is held.
    pub fn contains(&self, id: KeyframeId) -> bool {
        self.by_id.contains_key(&id)
    }

    /// The search and acceptance settings.
    pub fn config(&self) -> &PlaceConfig {
        &self.cfg
    }

    /// Whether a keyframe's latent has the model's shape.
    pub fn fits(&self, kf: &Keyframe) -> bool {
        let c = &self.model.config;
        kf.latent.shape == [c.latent_channels as u16, c.latent_side() as u16, c.latent_side() as u16]
    }

    /// Decode a query keyframe and find its keypoints (fails if its latent does not fit
    /// the model).
    pub fn prepare(&self, kf: &Keyframe) -> Result<PreparedKeyframe, RegisterError> {
        let keypoints = Keypoints::Learned(&self.keynet);
        Ok(prepare_keyframes(&self.model, &[kf], &self.cfg.register, keypoints, &self.device)?.remove(0))
    }

    /// The loop of a prepared keyframe among the places held (it is not added): the best
    /// candidate by learned distance that registers with enough inliers. `fetch` reads a
    /// held keyframe back from where it is stored (a candidate it cannot give is skipped).
    pub fn search(
        &self,
        id: KeyframeId,
        q: &PreparedKeyframe,
        fetch: &dyn Fn(KeyframeId) -> Option<Keyframe>,
    ) -> Option<LoopReply> {
        let c = &self.model.config;
        let key = ring_key(&q.latent, c.latent_channels, c.latent_side());
        let eligible = |p: &KeyframeId| p.agent != id.agent || p.seq + self.cfg.own_recent <= id.seq;
        // Ask for more neighbours than needed: an agent's own recent keyframes are dropped.
        let wanted = self.cfg.candidates + self.cfg.own_recent as usize;
        let (cands, keyframes): (Vec<KeyframeId>, Vec<Keyframe>) = self
            .index
            .nearest(&key, self.index.len(), wanted)
            .into_iter()
            .map(|j| self.places[j])
            .filter(eligible)
            .filter_map(|p| fetch(p).map(|kf| (p, kf)))
            .take(self.cfg.candidates)
            .unzip();
        if cands.is_empty() {
            return None;
        }
        let latents: Vec<Vec<f32>> = keyframes.iter().map(|k| k.latent.dequantise()).collect();
        let qs = latent_tensor(c, &vec![q.latent.as_slice(); cands.len()], &self.device);
        let cs = latent_tensor(c, &latents.iter().map(Vec::as_slice).collect::<Vec<_>>(), &self.device);
        let d = self.model.pair(qs, cs).distance.into_data().try_into_vec::<f32>().expect("f32 distances");
        let mut ranked: Vec<(usize, f32)> =
            d.into_iter().enumerate().filter(|&(_, d)| d <= self.cfg.max_distance).collect();
        ranked.sort_by(|a, b| a.1.total_cmp(&b.1));
        ranked.truncate(self.cfg.verify);
        // The candidates' side of a registration needs only their decoded DEMs (the learned
        // features of a candidate come from its DEM turned by the yaw, per pair). Each is
        // decoded only when its turn comes: the first usually verifies.
        let keypoints = Keypoints::Learned(&self.keynet);
        ranked.iter().find_map(|&(k, distance)| {
            let p = prepare_candidates(&self.model, &self.keynet, &[&keyframes[k]], &self.cfg.register, &self.device)
                .ok()?
                .pop()?;
            let r = register_prepared(&self.model, q, &p, &self.cfg.register, keypoints, &self.device).ok()?;
            (r.planar.inliers >= self.cfg.min_inliers).then(|| LoopReply {
                query: id,
                matched: cands[k],
                transform: r.transform,
                distance,
                inliers: r.planar.inliers as u32,
            })
        })
    }

    /// Add a keyframe (already checked to fit the model): its id and retrieval key.
    pub fn insert(&mut self, id: KeyframeId, keyframe: &Keyframe) {
        let c = &self.model.config;
        self.index.add(ring_key(&keyframe.latent.dequantise(), c.latent_channels, c.latent_side()));
        self.by_id.insert(id, self.places.len());
        self.places.push(id);
    }
}
