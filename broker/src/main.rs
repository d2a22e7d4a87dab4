//! `findernet-broker`: the swarm's place database and loop closer.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use burn::prelude::Device;
use clap::Parser;
use findernet::codec::seal::Keyring;
use findernet_broker::db::PlaceDb;
use findernet_broker::places::{PlaceConfig, Places};
use findernet_broker::service::{Broker, verified_sender};
use findernet_link::BrokerLink;
use findernet_link::dual::DualBroker;
use findernet_link::ipc::{IpcBroker, IpcSettings};
use findernet_link::zenoh::{ZenohBroker, ZenohSettings};

/// Receive keyframes from all agents over shared memory (and over zenoh from other
/// machines), store them durably, find loops within and between agents, and send each
/// loop's 6-DOF pose to both agents.
#[derive(Parser)]
#[command(version, about, long_about = None)]
struct Args {
    /// Place database file (redb); created if missing, reloaded if present.
    #[arg(long)]
    db: PathBuf,
    /// Shared-memory prefix of this run (agents must use the same).
    #[arg(long, default_value_t = IpcSettings::default().prefix)]
    prefix: String,
    /// Also listen on zenoh at this endpoint (for example `tcp/0.0.0.0:7447`), for agents on
    /// other machines; repeat for several. Needs `--keys`.
    #[arg(long = "zenoh-listen", value_name = "ENDPOINT")]
    zenoh_listen: Vec<String>,
    /// First part of the zenoh key expressions of this run (agents must use the same).
    #[arg(long, default_value_t = ZenohSettings::default().prefix)]
    zenoh_prefix: String,
    /// Keyring file (`findernet keygen`): accept only messages signed by these agents, on
    /// every link, and sign the replies. Without it, messages are not authenticated (and
    /// zenoh cannot be used).
    #[arg(long)]
    keys: Option<PathBuf>,
    /// Most agents publishing at once.
    #[arg(long, default_value_t = IpcSettings::default().max_agents)]
    max_agents: usize,
    /// Model folder; the shipped model by default.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Keypoint network folder; the shipped network by default.
    #[arg(long)]
    keynet: Option<PathBuf>,
    /// Write the counters as JSON here at every tick and at exit.
    #[arg(long)]
    stats: Option<PathBuf>,
    /// Append every loop found as a JSON line here.
    #[arg(long)]
    loops: Option<PathBuf>,
    /// Largest learned distance of a loop candidate.
    #[arg(long, default_value_t = PlaceConfig::default().max_distance)]
    max_distance: f32,
    /// Candidates from the retrieval pre-filter, re-ranked by the learned distance.
    #[arg(long, default_value_t = PlaceConfig::default().candidates)]
    candidates: usize,
    /// Candidates (best first) verified by registration per query.
    #[arg(long, default_value_t = PlaceConfig::default().verify)]
    verify: usize,
    /// Fewest registration inliers of an accepted loop.
    #[arg(long, default_value_t = PlaceConfig::default().min_inliers)]
    min_inliers: usize,
    /// An agent's own most recent keyframes that are not loop candidates for it.
    #[arg(long, default_value_t = PlaceConfig::default().own_recent)]
    own_recent: u64,
    /// A keyframe whose loop is at most this far from its matched place (m) is stored but
    /// not indexed again (the index grows with the area seen); 0 indexes every keyframe.
    #[arg(long, default_value_t = PlaceConfig::default().merge_radius)]
    merge_radius: f64,
    /// Seconds between counter reports in the log.
    #[arg(long, default_value_t = 5.0)]
    tick: f64,
}

fn main() -> Result<()> {
    findernet::logging::init("info");
    let args = Args::parse();
    let device = Device::flex();
    let model = findernet::model::weights::load_or_embedded(args.model.as_deref(), &device)?;
    let keynet = findernet::keynet::load_or_embedded(args.keynet.as_deref(), &device)?;
    let cfg = PlaceConfig {
        max_distance: args.max_distance,
        min_inliers: args.min_inliers,
        verify: args.verify,
        candidates: args.candidates,
        own_recent: args.own_recent,
        merge_radius: args.merge_radius,
        ..PlaceConfig::default()
    };
    let db = PlaceDb::open(&args.db)?;
    let keyring = args.keys.as_deref().map(Keyring::load).transpose()?;
    if !args.zenoh_listen.is_empty() && keyring.is_none() {
        anyhow::bail!("--zenoh-listen needs --keys: only agents of the swarm may talk to the broker over a network");
    }
    let settings = IpcSettings { prefix: args.prefix.clone(), max_agents: args.max_agents, ..IpcSettings::default() };
    let ipc = IpcBroker::connect(&settings)?;
    let loop_log = args
        .loops
        .as_ref()
        .map(|p| std::fs::OpenOptions::new().create(true).append(true).open(p).with_context(|| p.display().to_string()))
        .transpose()?;
    let places = Places::new(model, keynet, cfg, device);
    if args.zenoh_listen.is_empty() {
        serve(Broker::new(ipc, db, places, loop_log)?, keyring, &args)
    } else {
        let zs = ZenohSettings {
            endpoints: args.zenoh_listen.clone(),
            prefix: args.zenoh_prefix.clone(),
            ..ZenohSettings::default()
        };
        let zenoh = ZenohBroker::listen(&zs)?;
        tracing::info!(endpoints = ?args.zenoh_listen, prefix = %args.zenoh_prefix, "listening on zenoh");
        let ring = keyring.clone().context("--zenoh-listen needs --keys")?;
        let link = DualBroker::new(ipc, zenoh, verified_sender(ring));
        serve(Broker::new(link, db, places, loop_log)?, keyring, &args)
    }
}

/// Announce readiness, then serve until a stop is requested.
fn serve<L: BrokerLink>(broker: Broker<L>, keyring: Option<Keyring>, args: &Args) -> Result<()> {
    let mut broker = match keyring {
        Some(k) => broker.with_keyring(k),
        None => broker,
    };
    // The orchestrator waits for this line before it starts agents (and reads the check).
    let check = broker.stats().db_check;
    println!(
        "findernet-broker ready (prefix {}) keyframes={} loops={} damaged={}",
        args.prefix,
        check.keyframes,
        check.loops,
        check.damaged_keyframes + check.damaged_loops
    );
    let stats_path = args.stats.clone();
    let mut on_tick = |s: &findernet_broker::service::BrokerStats| {
        tracing::info!(received = s.received, stored = s.stored, rejected = ?s.rejected, loops = s.loops, places = s.places, handle_ms_p99 = s.handle_ms_p99, "broker");
        if let Some(p) = &stats_path {
            let json = serde_json::to_string_pretty(s).expect("stats serialise");
            if let Err(e) = std::fs::write(p, json) {
                tracing::warn!(path = %p.display(), error = %e, "cannot write the stats file");
            }
        }
    };
    broker.run(Duration::from_secs_f64(args.tick.max(0.1)), &mut on_tick)?;
    tracing::info!("stop requested: broker exits");
    Ok(())
}
