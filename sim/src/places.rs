//! Distinct places for the broker's query benchmark, cached on disk.
//!
//! Each place is a keyframe as an agent makes it (the scan simulated, canonicalised, its DEM
//! encoded with the shipped model and quantised to the wire's default bits) of a quadrotor
//! flying its own route through a generated LUF-like world, with the world and position it
//! was taken at. Worlds differ by their seed (and cycle through the five LUF-like layouts),
//! so no two places are copies of each other. Per world, `stored_agents` quadrotors give
//! the places the database holds and `query_agents` more give queries: a query lies within
//! a few metres of some stored place of its world (a true loop) or not. One more world,
//! [`UNSEEN_WORLD`], is flown by query agents only, so its queries have no loop at all.
//!
//! A set is a folder: `set.json` (the spec and the model the keyframes were made with) and
//! one `world_NNN.places` file per world (and `unseen.places`), each written when its world
//! is done, so an interrupted generation goes on where it stopped and a set made for fewer
//! places is the beginning of a larger one.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use burn::prelude::*;
use findernet::codec::Keyframe;
use findernet::pipeline::{DEFAULT_BITS, keyframes_of};
use serde::{Deserialize, Serialize};

use crate::lidar::scan_moving;
use crate::sequence::{Realism, agent_poses, build_world, luf_with};
use crate::trajectory::pose_between;
use crate::writer::noise_seed;

const MAGIC: &[u8; 8] = b"FNPLACE1";
/// The world index of the world no stored place comes from.
pub const UNSEEN_WORLD: u32 = 999;
/// Scans simulated and encoded together (the encoder runs once per batch).
const BATCH: usize = 32;

/// What a place set holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlaceSetSpec {
    /// Stored places wanted: worlds are added until there are at least this many (the
    /// worlds do not depend on it, and `set.json` does not record it).
    #[serde(skip)]
    pub places: usize,
    /// Quadrotors per world whose keyframes are stored.
    pub stored_agents: usize,
    /// Quadrotors per world whose keyframes are queries (never stored).
    pub query_agents: usize,
    /// One keyframe every this many scans (0.2 s of flight apart).
    pub keyframe_every: usize,
    /// Seed of the first world (world `w` has seed `seed + w`).
    pub seed: u64,
}

impl Default for PlaceSetSpec {
    fn default() -> Self {
        Self { places: 100_000, stored_agents: 16, query_agents: 1, keyframe_every: 5, seed: 0xBE7C_0000 }
    }
}

/// One keyframe of a place set.
#[derive(Clone, Debug, PartialEq)]
pub struct Place {
    /// World index in the set.
    pub world: u32,
    /// Quadrotor of that world.
    pub agent: u32,
    /// Frame of its flight.
    pub frame: u32,
    /// Where it was taken (world frame, metres).
    pub position: [f32; 3],
    /// Whether the database stores it (else it is a query).
    pub stored: bool,
    /// The keyframe as it goes on the wire.
    pub keyframe: Vec<u8>,
}

/// A whole place set: the stored places in the order they are inserted, and the queries.
#[derive(Clone, Debug, Default)]
pub struct PlaceSet {
    /// Places the database holds, world by world.
    pub stored: Vec<Place>,
    /// Query keyframes, never stored.
    pub queries: Vec<Place>,
}

/// What `set.json` records: everything the worlds depend on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct SetFile {
    /// The spec (without the number of places).
    #[serde(flatten)]
    worlds: PlaceSetSpec,
    /// CRC-32 of the embedded model's weights the keyframes were encoded with.
    model_crc: u32,
}

fn model_crc() -> u32 {
    crc32fast::hash(findernet::model::weights::EMBEDDED_WEIGHTS)
}

fn world_path(dir: &Path, w: u32) -> PathBuf {
    if w == UNSEEN_WORLD { dir.join("unseen.places") } else { dir.join(format!("world_{w:03}.places")) }
}

/// Open the place set in `dir`, generating what is missing (or all of it, if it was made
/// with another spec or model). `progress(world, done, total)` is called after each batch.
pub fn open_or_generate(dir: &Path, spec: &PlaceSetSpec, progress: &dyn Fn(usize, usize, usize)) -> Result<PlaceSet> {
    ensure!(spec.stored_agents + spec.query_agents <= crate::sequence::MAX_AGENTS, "at most 64 quadrotors per world");
    ensure!(spec.stored_agents > 0 && spec.query_agents > 0, "a world needs stored and query quadrotors");
    let want = SetFile { worlds: PlaceSetSpec { places: 0, ..spec.clone() }, model_crc: model_crc() };
    let set_path = dir.join("set.json");
    let same = std::fs::read_to_string(&set_path)
        .ok()
        .and_then(|t| serde_json::from_str::<SetFile>(&t).ok())
        .is_some_and(|have| have == want);
    if !same {
        if dir.exists() {
            std::fs::remove_dir_all(dir).with_context(|| format!("removing the stale place set {}", dir.display()))?;
        }
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        std::fs::write(&set_path, serde_json::to_string_pretty(&want)? + "\n")
            .with_context(|| format!("writing {}", set_path.display()))?;
    }
    let device = Device::flex();
    let model = findernet::model::weights::embedded(&device).context("the shipped model")?;
    let mut set = PlaceSet::default();
    let world = |w: u32| -> Result<Vec<Place>> {
        let path = world_path(dir, w);
        match read_world(&path) {
            Ok(p) => return Ok(p),
            Err(e) if path.exists() => tracing::warn!(error = %format!("{e:#}"), "a damaged world file is made again"),
            Err(_) => {}
        }
        let p = generate_world(spec, w, &model, &device, &|k, n| progress(w as usize, k, n))?;
        write_world(&path, &p)?;
        Ok(p)
    };
    // Worlds with stored places until there are enough, then the world of queries alone.
    let mut w = 0;
    while set.stored.len() < spec.places {
        for p in world(w)? {
            if p.stored { set.stored.push(p) } else { set.queries.push(p) }
        }
        w += 1;
    }
    set.stored.truncate(spec.places);
    set.queries.extend(world(UNSEEN_WORLD)?);
    Ok(set)
}

/// The keyframes of world `w`'s quadrotors (queries only in [`UNSEEN_WORLD`]).
fn generate_world(
    spec: &PlaceSetSpec,
    w: u32,
    model: &findernet::model::FinderNet,
    device: &Device,
    progress: &dyn Fn(usize, usize),
) -> Result<Vec<Place>> {
    let queries_only = w == UNSEEN_WORLD;
    let mut seq_spec = luf_with(1 + w % 5, Realism::all()).expect("sequences 1-5 exist");
    seq_spec.world.seed = spec.seed + u64::from(w);
    let world = build_world(&seq_spec).with_context(|| format!("building world {w}"))?;
    let lidar = &seq_spec.lidar;
    let dirs = lidar.directions();
    let agents: Vec<(usize, bool)> = (0..spec.stored_agents)
        .map(|a| (a, true))
        .filter(|_| !queries_only)
        .chain((0..spec.query_agents).map(|q| (spec.stored_agents + q, false)))
        .collect();
    // (agent, stored, frame) of every keyframe to make.
    let mut jobs = Vec::new();
    let flights: Vec<_> = agents.iter().map(|&(a, _)| agent_poses(&seq_spec, &world, a, None)).collect();
    for (i, &(a, stored)) in agents.iter().enumerate() {
        jobs.extend((0..flights[i].len()).step_by(spec.keyframe_every.max(1)).map(|k| (i, a, stored, k)));
    }
    let mut out = Vec::new();
    for (b, batch) in jobs.chunks(BATCH).enumerate() {
        let clouds: Vec<_> = batch
            .iter()
            .map(|&(i, a, _, k)| {
                let poses = &flights[i];
                let pose_at = |dt: f64| pose_between(poses, k, dt);
                scan_moving(
                    &world.scene_at(poses[k].time),
                    lidar,
                    &dirs,
                    &pose_at,
                    noise_seed(seq_spec.world.seed, a, k),
                )
            })
            .collect();
        let refs: Vec<_> = clouds.iter().collect();
        for (&(i, a, stored, k), kf) in batch.iter().zip(keyframes_of(model, &refs, DEFAULT_BITS, device)) {
            // A scan without a ground plane gives no keyframe, as on an agent.
            let Ok((kf, _)) = kf else { continue };
            let t = flights[i][k].pose.translation.vector;
            let keyframe = Keyframe { agent: a as u32, seq: k as u64, ..kf }.encode();
            let position = [t.x as f32, t.y as f32, t.z as f32];
            out.push(Place { world: w, agent: a as u32, frame: k as u32, position, stored, keyframe });
        }
        progress(((b + 1) * BATCH).min(jobs.len()), jobs.len());
    }
    Ok(out)
}

fn write_world(path: &Path, places: &[Place]) -> Result<()> {
    let mut buf = Vec::with_capacity(places.len() * 1024);
    buf.extend_from_slice(MAGIC);
    buf.extend_from_slice(&(places.len() as u64).to_le_bytes());
    for p in places {
        for v in [p.world, p.agent, p.frame] {
            buf.extend_from_slice(&v.to_le_bytes());
        }
        for v in p.position {
            buf.extend_from_slice(&v.to_le_bytes());
        }
        buf.push(u8::from(p.stored));
        buf.extend_from_slice(&(p.keyframe.len() as u32).to_le_bytes());
        buf.extend_from_slice(&p.keyframe);
    }
    // Written aside and renamed: a world file is complete or absent.
    let tmp = path.with_extension("tmp");
    std::fs::File::create(&tmp)
        .and_then(|mut f| f.write_all(&buf).and_then(|()| f.sync_all()))
        .and_then(|()| std::fs::rename(&tmp, path))
        .with_context(|| format!("writing {}", path.display()))
}

/// Read one world file, refusing a damaged one by what is wrong.
fn read_world(path: &Path) -> Result<Vec<Place>> {
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .with_context(|| format!("reading {}", path.display()))?;
    let mut r = Cursor { bytes: &bytes, at: 0 };
    ensure!(r.take(8)? == MAGIC, "{}: not a place file", path.display());
    let n = u64::from_le_bytes(r.take(8)?.try_into()?) as usize;
    let mut places = Vec::with_capacity(n.min(1 << 20));
    for _ in 0..n {
        let world = r.u32()?;
        let agent = r.u32()?;
        let frame = r.u32()?;
        let position = [r.f32()?, r.f32()?, r.f32()?];
        let stored = match r.take(1)?[0] {
            0 => false,
            1 => true,
            b => bail!("{}: place flag {b}", path.display()),
        };
        let len = r.u32()? as usize;
        let keyframe = r.take(len)?.to_vec();
        Keyframe::decode(&keyframe)
            .with_context(|| format!("{}: keyframe of world {world} agent {agent} frame {frame}", path.display()))?;
        places.push(Place { world, agent, frame, position, stored, keyframe });
    }
    ensure!(r.at == bytes.len(), "{}: {} bytes after the last place", path.display(), bytes.len() - r.at);
    Ok(places)
}

struct Cursor<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.bytes.len()).context("truncated place file")?;
        let s = &self.bytes[self.at..end];
        self.at = end;
        Ok(s)
    }

    fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into()?))
    }

    fn f32(&mut self) -> Result<f32> {
        Ok(f32::from_le_bytes(self.take(4)?.try_into()?))
    }
}

/// Index of the stored place nearest to `q` in plan among `stored[..end]` of the same world,
/// with its planar distance (metres).
pub fn nearest_stored(stored: &[Place], end: usize, q: &Place) -> Option<(usize, f32)> {
    stored[..end.min(stored.len())]
        .iter()
        .enumerate()
        .filter(|(_, p)| p.world == q.world)
        .map(|(i, p)| (i, planar(p, q)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
}

/// Planar (x, y) distance between two places (metres).
pub fn planar(a: &Place, b: &Place) -> f32 {
    (a.position[0] - b.position[0]).hypot(a.position[1] - b.position[1])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn place(world: u32, x: f32, stored: bool) -> Place {
        Place { world, agent: 1, frame: 5, position: [x, 2.0, 3.0], stored, keyframe: Vec::new() }
    }

    /// A world file reads back as written; a truncated one and one with a bad flag are
    /// refused, naming the damage.
    #[test]
    fn world_files_round_trip_and_refuse_damage() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("world_000.places");
        let kf = Keyframe::of_latent(findernet::codec::QuantisedLatent::quantise_bits(&[0.5; 8], [2, 2, 2], 6));
        let places = vec![
            Place { keyframe: kf.encode(), ..place(0, 1.0, true) },
            Place { keyframe: kf.encode(), ..place(0, 7.0, false) },
        ];
        write_world(&path, &places).unwrap();
        assert_eq!(read_world(&path).unwrap(), places);
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 3]).unwrap();
        assert!(format!("{:#}", read_world(&path).unwrap_err()).contains("truncated"));
        let mut bad = bytes.clone();
        bad[16 + 24] = 7;
        std::fs::write(&path, &bad).unwrap();
        assert!(format!("{:#}", read_world(&path).unwrap_err()).contains("place flag 7"));
    }

    /// The nearest stored place is searched in the query's world and in the prefix asked.
    #[test]
    fn nearest_stored_keeps_to_the_world_and_the_prefix() {
        let stored = vec![place(0, 0.0, true), place(1, 10.0, true), place(0, 20.0, true)];
        let q = place(0, 9.0, false);
        assert_eq!(nearest_stored(&stored, 3, &q), Some((0, 9.0)));
        assert_eq!(nearest_stored(&stored, 1, &place(1, 9.0, false)), None);
        assert_eq!(nearest_stored(&stored, 3, &place(1, 9.0, false)), Some((1, 1.0)));
    }
}
