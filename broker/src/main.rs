//! `findernet-broker`: the swarm's place database and loop closer.

use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result};
use burn::prelude::Device;
use clap::Parser;
use findernet::codec::seal::Keyring;
use findernet_broker::config::{BrokerConfig, BrokerFlags};
use findernet_broker::db::PlaceDb;
use findernet_broker::places::Places;
use findernet_broker::service::Broker;
use findernet_broker::shard::Shards;
use findernet_broker::verified::{VerifiedMessages, verified_sender};
use findernet_link::BrokerLink;
use findernet_link::dual::DualBroker;
use findernet_link::ipc::IpcBroker;
use findernet_link::zenoh::{TlsFiles, ZenohBroker, ZenohSettings};

/// Receive keyframes from all agents over shared memory (and over zenoh from other
/// machines), store them durably, find loops within and between agents, and send each
/// loop's 6-DOF pose to both agents. Settings come from `--config FILE` (TOML) with the
/// flags given over it; `--print-config` prints every setting in force.
#[derive(Parser)]
#[command(version, about, long_about = None)]
struct Args {
    #[command(flatten)]
    flags: BrokerFlags,
}

fn main() -> Result<()> {
    findernet::logging::init("info");
    if !findernet_link::memory::keep_freed_memory() {
        tracing::debug!("the C allocator keeps its own settings: freed memory goes back to the kernel");
    }
    let flags = Args::parse().flags;
    let cfg = BrokerConfig::resolve(&flags)?;
    if flags.print_config {
        print!("{}", findernet_link::config::printed("findernet-broker", &cfg, &cfg.unset()));
        return Ok(());
    }
    let mut cfg = cfg;
    if cfg.shard.sharded() && cfg.shard.index != 0 {
        // Shard 0 keeps the swarm map (the others send it their loops).
        cfg.map.enabled = false;
    }
    let db_path = cfg.check()?;
    let device = Device::flex();
    let model = findernet::model::weights::load_whole_or_embedded(cfg.model.as_deref(), &device)?;
    let keynet = findernet::keynet::load_or_embedded(cfg.keynet.as_deref(), &device)?;
    let db = Arc::new(PlaceDb::open(db_path)?);
    let keyring = cfg.keys.as_deref().map(Keyring::load).transpose()?;
    let ipc = IpcBroker::connect(&cfg.ipc.settings())?;
    let loop_log = cfg
        .loops
        .as_ref()
        .map(|p| std::fs::OpenOptions::new().create(true).append(true).open(p).with_context(|| p.display().to_string()))
        .transpose()?;
    let places = Places::new(model, keynet, cfg.places);
    let shards = cfg
        .shard
        .sharded()
        .then(|| Shards::join(&cfg.shard, &cfg.zenoh.prefix, places.keys(), db.clone(), &cfg.places))
        .transpose()?;
    match keyring.clone().filter(|_| !cfg.zenoh.listen.is_empty()) {
        None => serve(joined(Broker::new(ipc, db, places, loop_log, &cfg.map)?, shards)?, keyring, &cfg),
        Some(ring) => {
            let zs = ZenohSettings {
                endpoints: cfg.zenoh.listen.clone(),
                prefix: cfg.zenoh.prefix.clone(),
                tls: cfg.zenoh.tls.as_deref().map(|d| TlsFiles::in_dir(d, "broker")),
                ..ZenohSettings::default()
            };
            let zenoh = ZenohBroker::listen(&zs)?;
            tracing::info!(endpoints = ?cfg.zenoh.listen, prefix = %cfg.zenoh.prefix, "listening on zenoh");
            // The routing's signature checks are the service's: no message is verified twice.
            let verified = VerifiedMessages::default();
            let link = DualBroker::new(ipc, zenoh, verified_sender(ring, verified.clone()));
            let broker = Broker::new(link, db, places, loop_log, &cfg.map)?.with_verified(verified);
            serve(joined(broker, shards)?, keyring, &cfg)
        }
    }
}

/// The broker in its set of shards, if it has one.
fn joined<L: BrokerLink>(broker: Broker<L>, shards: Option<Shards>) -> Result<Broker<L>> {
    Ok(match shards {
        Some(s) => broker.with_shards(s)?,
        None => broker,
    })
}

/// Announce readiness, then serve until a stop is requested.
fn serve<L: BrokerLink>(broker: Broker<L>, keyring: Option<Keyring>, cfg: &BrokerConfig) -> Result<()> {
    let mut broker = match keyring {
        Some(k) => broker.with_keyring(k),
        None => broker,
    };
    // The orchestrator waits for this line before it starts agents (and reads the check).
    let check = broker.stats().db_check;
    println!(
        "findernet-broker ready (prefix {}) keyframes={} loops={} damaged={}",
        cfg.ipc.prefix,
        check.keyframes,
        check.loops,
        check.damaged_keyframes + check.damaged_loops
    );
    let stats_path = cfg.stats.clone();
    let mut on_tick = |s: &findernet_broker::service::BrokerStats| {
        tracing::info!(received = s.received, stored = s.stored, rejected = ?s.rejected, loops = s.loops, places = s.places, handle_ms_p99 = s.handle_ms_p99, "broker");
        if let Some(p) = &stats_path {
            let json = serde_json::to_string_pretty(s).expect("stats serialise");
            if let Err(e) = std::fs::write(p, json) {
                tracing::warn!(path = %p.display(), error = %e, "cannot write the stats file");
            }
        }
    };
    broker.run(Duration::from_secs_f64(cfg.tick_s.max(0.1)), &mut on_tick)?;
    tracing::info!("stop requested: broker exits");
    Ok(())
}
