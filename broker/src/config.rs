//! The broker's settings: a TOML file (`--config`), then the flags given on the command
//! line over it, then the defaults for what neither names. `--print-config` prints the
//! settings in force as TOML, a complete file to start from.

use std::path::{Path, PathBuf};

use findernet_link::config::{ConfigError, over, over_opt, read_toml};
use findernet_link::ipc::IpcSettings;
use findernet_link::zenoh::ZenohSettings;
use serde::{Deserialize, Serialize};

use crate::map::MapConfig;
use crate::places::PlaceConfig;
use crate::shard::ShardConfig;

/// Everything the broker is configured by.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BrokerConfig {
    /// Place database file (redb); created if missing, reloaded if present.
    pub db: Option<PathBuf>,
    /// Model folder; the shipped model when not given.
    pub model: Option<PathBuf>,
    /// Keypoint network folder; the shipped network when not given.
    pub keynet: Option<PathBuf>,
    /// Keyring file (`findernet keygen`): accept only messages these agents signed, and
    /// sign the replies. Without it, messages are not authenticated (and zenoh is refused).
    pub keys: Option<PathBuf>,
    /// Write the counters as JSON here at every tick and at exit.
    pub stats: Option<PathBuf>,
    /// Append every loop found as a JSON line here.
    pub loops: Option<PathBuf>,
    /// Seconds between counter reports.
    pub tick_s: f64,
    /// The shared-memory link.
    pub ipc: IpcConfig,
    /// The zenoh link, for agents on other machines.
    pub zenoh: ZenohConfig,
    /// Loop search and acceptance.
    pub places: PlaceConfig,
    /// The swarm map: the pose graph of odometry and loops.
    pub map: MapConfig,
    /// Several brokers sharing one place database (off by default).
    pub shard: ShardConfig,
}

impl Default for BrokerConfig {
    fn default() -> Self {
        Self {
            db: None,
            model: None,
            keynet: None,
            keys: None,
            stats: None,
            loops: None,
            tick_s: 5.0,
            ipc: IpcConfig::default(),
            zenoh: ZenohConfig::default(),
            places: PlaceConfig::default(),
            map: MapConfig::default(),
            shard: ShardConfig::default(),
        }
    }
}

/// The shared-memory link's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IpcConfig {
    /// Prefix of every shared-memory name of this run (agents use the same).
    pub prefix: String,
    /// Most agents publishing at once.
    pub max_agents: usize,
}

impl Default for IpcConfig {
    fn default() -> Self {
        let d = IpcSettings::default();
        Self { prefix: d.prefix, max_agents: d.max_agents }
    }
}

impl IpcConfig {
    /// The link settings these give.
    pub fn settings(&self) -> IpcSettings {
        IpcSettings { prefix: self.prefix.clone(), max_agents: self.max_agents, ..IpcSettings::default() }
    }
}

/// The zenoh link's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ZenohConfig {
    /// Endpoints to listen on (for example `tcp/0.0.0.0:7447`); none: shared memory only.
    pub listen: Vec<String>,
    /// First part of the key expressions of this run (agents use the same).
    pub prefix: String,
    /// Mutual TLS on the zenoh endpoints (`tls/host:port`): the folder `findernet keygen
    /// --tls` wrote (`ca.pem`, `broker.pem`, `broker-key.pem`); agents must hold a
    /// certificate of the same CA.
    pub tls: Option<PathBuf>,
}

impl Default for ZenohConfig {
    fn default() -> Self {
        Self { listen: Vec::new(), prefix: ZenohSettings::default().prefix, tls: None }
    }
}

/// The flags that override the file (each `None` when not given).
#[derive(Clone, Debug, Default, clap::Args)]
pub struct BrokerFlags {
    /// Settings file (TOML); the flags given override it. `--print-config` shows every key.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Print the settings in force as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Place database file (redb); created if missing, reloaded if present. [config: db]
    #[arg(long)]
    pub db: Option<PathBuf>,
    /// Shared-memory prefix of this run (agents must use the same). [config: ipc.prefix,
    /// default findernet_]
    #[arg(long)]
    pub prefix: Option<String>,
    /// Also listen on zenoh at this endpoint (for example `tcp/0.0.0.0:7447`), for agents
    /// on other machines; repeat for several. Needs a keyring. [config: zenoh.listen]
    #[arg(long = "zenoh-listen", value_name = "ENDPOINT")]
    pub zenoh_listen: Vec<String>,
    /// First part of the zenoh key expressions (agents must use the same). [config:
    /// zenoh.prefix, default findernet]
    #[arg(long)]
    pub zenoh_prefix: Option<String>,
    /// Mutual TLS on the zenoh endpoints (give them as `tls/host:port`): the folder of
    /// `findernet keygen --tls`. [config: zenoh.tls]
    #[arg(long, value_name = "DIR")]
    pub tls: Option<PathBuf>,
    /// Keyring file (`findernet keygen`). [config: keys]
    #[arg(long)]
    pub keys: Option<PathBuf>,
    /// Model folder; the shipped model by default. [config: model]
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Keypoint network folder; the shipped network by default. [config: keynet]
    #[arg(long)]
    pub keynet: Option<PathBuf>,
    /// Write the counters as JSON here at every tick and at exit. [config: stats]
    #[arg(long)]
    pub stats: Option<PathBuf>,
    /// Append every loop found as a JSON line here. [config: loops]
    #[arg(long)]
    pub loops: Option<PathBuf>,
    /// Seconds between counter reports in the log. [config: tick_s, default 5]
    #[arg(long)]
    pub tick: Option<f64>,
    /// Write the swarm map here when the broker stops: each agent's optimised and odometry
    /// trajectory (TUM, for evo), the pose graph (g2o) and each agent's frame. [config:
    /// map.out]
    #[arg(long)]
    pub map_out: Option<PathBuf>,
    /// Brokers sharing the place database (each started with its own --shard-index and
    /// database file, all with the same --shard-endpoints). [config: shard.count, default 1]
    #[arg(long)]
    pub shards: Option<u32>,
    /// This broker's number among the shards, from 0 (shard 0 keeps the swarm map).
    /// [config: shard.index]
    #[arg(long)]
    pub shard_index: Option<u32>,
    /// Every shard's zenoh endpoint in shard order, comma-separated (for example
    /// `tcp/127.0.0.1:7600,tcp/127.0.0.1:7601`). [config: shard.endpoints]
    #[arg(long, value_delimiter = ',', value_name = "ENDPOINT")]
    pub shard_endpoints: Vec<String>,
}

/// Why the settings cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum BrokerConfigError {
    /// The file.
    #[error(transparent)]
    File(#[from] ConfigError),
    /// A setting is missing or contradicts another.
    #[error("{0}")]
    Invalid(String),
}

impl BrokerConfig {
    /// The file named by `flags.config` (defaults without one), with the flags given over it.
    pub fn resolve(flags: &BrokerFlags) -> Result<Self, BrokerConfigError> {
        let mut c: Self = flags.config.as_deref().map(read_toml).transpose()?.unwrap_or_default();
        for (setting, flag) in [
            (&mut c.db, &flags.db),
            (&mut c.keys, &flags.keys),
            (&mut c.model, &flags.model),
            (&mut c.keynet, &flags.keynet),
            (&mut c.stats, &flags.stats),
            (&mut c.loops, &flags.loops),
            (&mut c.map.out, &flags.map_out),
            (&mut c.zenoh.tls, &flags.tls),
        ] {
            over_opt(setting, flag);
        }
        over(&mut c.ipc.prefix, &flags.prefix);
        over(&mut c.zenoh.prefix, &flags.zenoh_prefix);
        if !flags.zenoh_listen.is_empty() {
            c.zenoh.listen.clone_from(&flags.zenoh_listen);
        }
        over(&mut c.tick_s, &flags.tick);
        over(&mut c.shard.count, &flags.shards);
        over(&mut c.shard.index, &flags.shard_index);
        if !flags.shard_endpoints.is_empty() {
            c.shard.endpoints.clone_from(&flags.shard_endpoints);
        }
        Ok(c)
    }

    /// The optional settings that are not set, by their keys.
    pub fn unset(&self) -> Vec<&'static str> {
        let keys = [
            ("db", self.db.is_none()),
            ("model", self.model.is_none()),
            ("keynet", self.keynet.is_none()),
            ("keys", self.keys.is_none()),
            ("stats", self.stats.is_none()),
            ("loops", self.loops.is_none()),
            ("map.out", self.map.out.is_none()),
            ("zenoh.tls", self.zenoh.tls.is_none()),
        ];
        keys.into_iter().filter(|k| k.1).map(|k| k.0).collect()
    }

    /// The settings a running broker needs: a database, and a keyring when zenoh listens.
    pub fn check(&self) -> Result<&Path, BrokerConfigError> {
        let db = self.db.as_deref().ok_or_else(|| {
            BrokerConfigError::Invalid("no place database: give --db FILE or `db = \"FILE\"` in the config".into())
        })?;
        if !self.zenoh.listen.is_empty() && self.keys.is_none() {
            return Err(BrokerConfigError::Invalid(
                "listening on zenoh needs a keyring (--keys): only agents of the swarm may talk to the broker over a network"
                    .into(),
            ));
        }
        if !(self.tick_s.is_finite() && self.tick_s > 0.0) {
            return Err(BrokerConfigError::Invalid(format!(
                "tick_s must be a positive number of seconds, not {}",
                self.tick_s
            )));
        }
        let g = &self.map.graph;
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let sigmas = g.loop_sigma.rot.iter().chain(&g.loop_sigma.trans).all(|v| positive(*v));
        let not_negative = |v: f64| v.is_finite() && v >= 0.0;
        let scale_sigma = not_negative(g.odometry_scale_sigma)
            && not_negative(g.min_loop_separation_m)
            && not_negative(g.loop_spacing_m);
        if !(sigmas
            && positive(g.consistency_chi2)
            && positive(g.cauchy_scale)
            && scale_sigma
            && self.map.interval_s >= 0.0)
        {
            return Err(BrokerConfigError::Invalid(
                "[map]: loop_sigma, consistency_chi2 and cauchy_scale must be positive; odometry_scale_sigma, min_loop_separation_m, loop_spacing_m and interval_s not negative".into(),
            ));
        }
        if !(0.01..=1.0).contains(&self.map.max_share) {
            return Err(BrokerConfigError::Invalid(format!(
                "[map] max_share must be 0.01 to 1 (the share of the time the map's updates take), not {}",
                self.map.max_share
            )));
        }
        if !(1..=2).contains(&self.places.verify_threads) {
            return Err(BrokerConfigError::Invalid(format!(
                "[places] verify_threads must be 1 or 2 (threads a search prepares its registrations on), not {}",
                self.places.verify_threads
            )));
        }
        if let Some(p) = self.shard.problem() {
            return Err(BrokerConfigError::Invalid(p));
        }
        if !(0..=19).contains(&self.map.nice) {
            return Err(BrokerConfigError::Invalid(format!(
                "[map] nice must be 0 (the broker's priority) to 19 (the lowest), not {}",
                self.map.nice
            )));
        }
        Ok(db)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use findernet_link::config::{parse_toml, to_toml};

    /// Flags win over the file, the file over the defaults, and what neither names keeps
    /// its default; the printed settings read back the same.
    #[test]
    fn flags_override_the_file_which_overrides_defaults() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("broker.toml");
        std::fs::write(&file, "db = \"file.redb\"\ntick_s = 2.0\n[ipc]\nprefix = \"run7_\"\n[places]\nverify = 9\n")
            .unwrap();
        let flags =
            BrokerFlags { config: Some(file), db: Some("flag.redb".into()), tick: None, ..BrokerFlags::default() };
        let c = BrokerConfig::resolve(&flags).unwrap();
        assert_eq!(c.db.as_deref(), Some(Path::new("flag.redb")));
        assert_eq!((c.tick_s, c.ipc.prefix.as_str(), c.places.verify), (2.0, "run7_", 9));
        assert_eq!(c.places.candidates, PlaceConfig::default().candidates);
        assert_eq!(c.ipc.max_agents, IpcSettings::default().max_agents);
        assert_eq!(parse_toml::<BrokerConfig>(&to_toml(&c)).unwrap(), c);
    }

    /// A broker without a database, or listening on zenoh without a keyring, is refused
    /// with the setting named.
    #[test]
    fn missing_database_and_keyless_zenoh_are_refused() {
        let c = BrokerConfig::default();
        assert!(c.check().unwrap_err().to_string().contains("--db"));
        let c = BrokerConfig {
            db: Some("p.redb".into()),
            zenoh: ZenohConfig { listen: vec!["tcp/0.0.0.0:7447".into()], ..ZenohConfig::default() },
            ..BrokerConfig::default()
        };
        assert!(c.check().unwrap_err().to_string().contains("--keys"));
    }

    /// Shard settings that cannot work (an index past the count, an endpoint missing) are
    /// refused with the setting named.
    #[test]
    fn inconsistent_shard_settings_are_refused() {
        let mut c = BrokerConfig { db: Some("p.redb".into()), ..BrokerConfig::default() };
        c.shard = ShardConfig { count: 3, index: 3, endpoints: vec!["a".into(); 3], ..ShardConfig::default() };
        assert!(c.check().unwrap_err().to_string().contains("index 3 is not below count 3"));
        c.shard.index = 1;
        c.shard.endpoints.pop();
        assert!(c.check().unwrap_err().to_string().contains("needs 3 endpoints"));
        c.shard.endpoints.push("c".into());
        assert!(c.check().is_ok());
    }

    /// A share of the map's updates outside [0.01, 1] is refused with the setting named.
    #[test]
    fn a_map_share_outside_0_to_1_is_refused() {
        for share in [0.0, 0.001, -0.5, 1.5, f64::NAN] {
            let mut c = BrokerConfig { db: Some("p.redb".into()), ..BrokerConfig::default() };
            c.map.max_share = share;
            assert!(c.check().unwrap_err().to_string().contains("[map] max_share"), "{share}");
        }
        let mut c = BrokerConfig { db: Some("p.redb".into()), ..BrokerConfig::default() };
        c.map.max_share = 1.0;
        assert!(c.check().is_ok());
    }

    /// A map thread priority outside the nice range, and a search on other than one or two
    /// threads, are refused with the setting named; the ends of the ranges are taken.
    #[test]
    fn a_map_nice_or_verify_threads_out_of_range_is_refused() {
        let with = |set: &dyn Fn(&mut BrokerConfig)| {
            let mut c = BrokerConfig { db: Some("p.redb".into()), ..BrokerConfig::default() };
            set(&mut c);
            c.check().map(|_| ()).map_err(|e| e.to_string())
        };
        for nice in [-1, 20] {
            assert!(with(&|c| c.map.nice = nice).unwrap_err().contains("[map] nice"), "{nice}");
        }
        for threads in [0, 3] {
            let refused = with(&|c| c.places.verify_threads = threads).unwrap_err();
            assert!(refused.contains("[places] verify_threads"), "{threads}");
        }
        assert!(with(&|c| c.map.nice = 19).is_ok());
        assert!(with(&|c| c.places.verify_threads = 1).is_ok());
    }
}
