//! The agent's settings: a TOML file (`--config`), then the flags given on the command line
//! over it, then the defaults for what neither names. `--print-config` prints the settings
//! in force as TOML, a complete file to start from.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use findernet::graph::OdometryNoise;
use findernet::pipeline::DEFAULT_BITS;
use findernet_link::config::{ConfigError, over, over_opt, read_toml};
use findernet_link::ipc::IpcSettings;
use findernet_link::zenoh::ZenohSettings;
use serde::{Deserialize, Serialize};

use crate::core::RunPlan;
use crate::journal::unix_ms;

/// Everything the agent is configured by.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AgentConfig {
    /// This agent's number (unique in the swarm).
    pub agent: Option<u32>,
    /// What is replayed: a sequence folder (KITTI layout: velodyne/, times.txt,
    /// odometry.txt) or a ROS 2 bag (`.mcap`).
    pub replay: Option<PathBuf>,
    /// The bag's point-cloud topic (`sensor_msgs/msg/PointCloud2`); its only one when not given.
    pub topic: Option<String>,
    /// The bag's odometry topic (`nav_msgs/msg/Odometry` or `geometry_msgs/msg/PoseStamped`);
    /// its only `Odometry` topic when not given.
    pub odometry_topic: Option<String>,
    /// Model folder; the shipped model when not given.
    pub model: Option<PathBuf>,
    /// Bits per latent code (1 to 8).
    pub bits: u8,
    /// This agent's key file (`findernet keygen`): sign every keyframe and accept only
    /// replies the broker signed with it.
    pub key: Option<PathBuf>,
    /// Journal file, the ledger of every keyframe; a restarted agent goes on from it.
    pub journal: Option<PathBuf>,
    /// Write the counters, replies and latencies as JSON here at exit.
    pub stats: Option<PathBuf>,
    /// Which scans become keyframes, and when.
    pub schedule: ScheduleConfig,
    /// How the broker is reached.
    pub link: LinkConfig,
    /// Acknowledgement, resend and the end of a run.
    pub delivery: DeliveryConfig,
    /// How uncertain the replayed odometry (`odometry.txt`) is: the deviation sent with each
    /// keyframe's odometry step.
    pub odometry: OdometryNoise,
}

impl Default for AgentConfig {
    fn default() -> Self {
        Self {
            agent: None,
            replay: None,
            topic: None,
            odometry_topic: None,
            model: None,
            bits: DEFAULT_BITS,
            key: None,
            journal: None,
            stats: None,
            schedule: ScheduleConfig::default(),
            link: LinkConfig::default(),
            delivery: DeliveryConfig::default(),
            odometry: OdometryNoise::default(),
        }
    }
}

/// Which scans become keyframes, and when.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScheduleConfig {
    /// Keyframes per second (wall clock).
    pub rate: f64,
    /// Make a keyframe of every n-th scan.
    pub keyframe_every: usize,
    /// Replay the sequence again and again (keyframe numbers keep growing).
    pub looped: bool,
    /// With `looped`: start this fraction of the way through the sequence (0 to 1).
    pub phase: f64,
    /// Stop after this many keyframes (counted from the first, across restarts).
    pub keyframes: Option<u64>,
    /// Stop making keyframes after this many seconds.
    pub duration_s: Option<f64>,
    /// Stop making keyframes at this Unix time (milliseconds): one end for every restart.
    pub until_unix_ms: Option<u64>,
    /// Make keyframes on the grid of this Unix time (milliseconds) plus whole periods, the
    /// first on the next grid time: a restarted agent keeps its phase, and agents given
    /// origins spread over the period make their keyframes out of step (none: from the start).
    pub pace_origin_unix_ms: Option<u64>,
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        Self {
            rate: 2.0,
            keyframe_every: 1,
            looped: false,
            phase: 0.0,
            keyframes: None,
            duration_s: None,
            until_unix_ms: None,
            pace_origin_unix_ms: None,
        }
    }
}

/// The transports an agent can use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum LinkKind {
    /// iceoryx2 shared memory (the broker's machine).
    Ipc,
    /// zenoh over TCP (any machine that reaches the broker).
    Zenoh,
}

/// How the broker is reached.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LinkConfig {
    /// Shared memory on the broker's machine, or zenoh over the network.
    pub kind: LinkKind,
    /// Shared-memory prefix of the run (the broker's).
    pub prefix: String,
    /// With zenoh: the broker's endpoint (for example `tcp/10.0.0.1:7447`).
    pub connect: String,
    /// With zenoh: first part of the key expressions (the broker's).
    pub zenoh_prefix: String,
    /// With zenoh: seconds to keep trying to reach the broker at start.
    pub connect_timeout_s: f64,
    /// With zenoh: mutual TLS (a `tls/host:port` endpoint), the folder `findernet keygen
    /// --tls` wrote (`ca.pem`, `agent-<N>.pem`, `agent-<N>-key.pem`).
    pub tls: Option<PathBuf>,
}

impl Default for LinkConfig {
    fn default() -> Self {
        let z = ZenohSettings::default();
        Self {
            kind: LinkKind::Ipc,
            prefix: IpcSettings::default().prefix,
            connect: z.endpoints[0].clone(),
            zenoh_prefix: z.prefix,
            connect_timeout_s: z.connect_timeout.as_secs_f64(),
            tls: None,
        }
    }
}

/// Acknowledgement, resend and the end of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DeliveryConfig {
    /// Resend a keyframe not acknowledged within this many seconds.
    pub ack_timeout_s: f64,
    /// Most keyframes waiting for acknowledgement; beyond it scans are skipped ("backlog").
    pub max_outstanding: usize,
    /// After the last keyframe, wait up to this many seconds for every acknowledgement.
    pub drain_timeout_s: f64,
    /// Seconds to keep listening for loop replies once everything is acknowledged.
    pub linger_s: f64,
}

impl Default for DeliveryConfig {
    fn default() -> Self {
        Self { ack_timeout_s: 2.0, max_outstanding: 4096, drain_timeout_s: 60.0, linger_s: 3.0 }
    }
}

/// The flags that override the file (each `None` when not given).
#[derive(Clone, Debug, Default, clap::Args)]
pub struct AgentFlags {
    /// Settings file (TOML); the flags given override it. `--print-config` shows every key.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Print the settings in force as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
    /// This agent's number (unique in the swarm). [config: agent]
    #[arg(long)]
    pub agent: Option<u32>,
    /// Replay this sequence folder (KITTI layout: velodyne/, times.txt, odometry.txt) or
    /// ROS 2 bag (`.mcap`). [config: replay]
    #[arg(long)]
    pub replay: Option<PathBuf>,
    /// The bag's point-cloud topic (sensor_msgs/msg/PointCloud2), e.g. /ouster/points; its
    /// only one by default. [config: topic]
    #[arg(long)]
    pub topic: Option<String>,
    /// The bag's odometry topic (nav_msgs/msg/Odometry or geometry_msgs/msg/PoseStamped);
    /// its only Odometry topic by default. [config: odometry_topic]
    #[arg(long)]
    pub odometry_topic: Option<String>,
    /// Replay the sequence again and again. [config: schedule.looped]
    #[arg(long = "loop")]
    pub looped: bool,
    /// With --loop: start this fraction of the way through the sequence (0 to 1), so that
    /// agents replaying one sequence are at different places. [config: schedule.phase]
    #[arg(long)]
    pub phase: Option<f64>,
    /// Keyframes per second (wall clock). [config: schedule.rate, default 2]
    #[arg(long)]
    pub rate: Option<f64>,
    /// Make a keyframe of every n-th scan. [config: schedule.keyframe_every, default 1]
    #[arg(long)]
    pub keyframe_every: Option<usize>,
    /// Stop after this many keyframes (counted from the first, across restarts).
    /// [config: schedule.keyframes]
    #[arg(long)]
    pub keyframes: Option<u64>,
    /// Stop making keyframes after this many seconds. [config: schedule.duration_s]
    #[arg(long)]
    pub duration: Option<f64>,
    /// Stop making keyframes at this Unix time (milliseconds): one end for every restart.
    /// [config: schedule.until_unix_ms]
    #[arg(long)]
    pub until_unix_ms: Option<u64>,
    /// Make keyframes at this Unix time (milliseconds) plus whole periods, the first at the
    /// next such time: a restarted agent keeps its phase, and agents given origins spread
    /// over the period are out of step. [config: schedule.pace_origin_unix_ms]
    #[arg(long, value_name = "UNIX_MS")]
    pub pace_origin_unix_ms: Option<u64>,
    /// How to reach the broker: shared memory on its machine, or zenoh over the network.
    /// [config: link.kind, default ipc]
    #[arg(long, value_enum)]
    pub link: Option<LinkKind>,
    /// With `--link zenoh`: the broker's endpoint (for example `tcp/10.0.0.1:7447`).
    /// [config: link.connect]
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Option<String>,
    /// With `--link zenoh`: first part of the key expressions (the broker's). [config:
    /// link.zenoh_prefix]
    #[arg(long)]
    pub zenoh_prefix: Option<String>,
    /// With `--link zenoh`: mutual TLS (connect to a `tls/host:port` endpoint) with this
    /// agent's certificate from the folder of `findernet keygen --tls`. [config: link.tls]
    #[arg(long, value_name = "DIR")]
    pub tls: Option<PathBuf>,
    /// Shared-memory prefix of the run (the broker's). [config: link.prefix]
    #[arg(long)]
    pub prefix: Option<String>,
    /// This agent's key file (`findernet keygen`). [config: key]
    #[arg(long)]
    pub key: Option<PathBuf>,
    /// Model folder; the shipped model by default. [config: model]
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Bits per latent code. [config: bits]
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=8))]
    pub bits: Option<u8>,
    /// Journal file, the ledger of every keyframe (made, sent, acknowledged, skipped). A
    /// restarted agent reads it, makes again and resends what was never acknowledged, and
    /// goes on after the last keyframe it names. [config: journal]
    #[arg(long)]
    pub journal: Option<PathBuf>,
    /// Resend a keyframe not acknowledged within this many seconds. [config:
    /// delivery.ack_timeout_s, default 2]
    #[arg(long)]
    pub ack_timeout: Option<f64>,
    /// After the last keyframe, wait up to this many seconds for every acknowledgement.
    /// [config: delivery.drain_timeout_s, default 60]
    #[arg(long)]
    pub drain_timeout: Option<f64>,
    /// Seconds to keep listening for loop replies once everything is acknowledged.
    /// [config: delivery.linger_s, default 3]
    #[arg(long)]
    pub linger: Option<f64>,
    /// Write the agent's counters, replies and latencies as JSON here at exit. [config:
    /// stats]
    #[arg(long)]
    pub stats: Option<PathBuf>,
}

/// Why the settings cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum AgentConfigError {
    /// The file.
    #[error(transparent)]
    File(#[from] ConfigError),
    /// A setting is missing or out of range.
    #[error("{0}")]
    Invalid(String),
}

impl AgentConfig {
    /// The file named by `flags.config` (defaults without one), with the flags given over it.
    pub fn resolve(flags: &AgentFlags) -> Result<Self, AgentConfigError> {
        let mut c: Self = flags.config.as_deref().map(read_toml).transpose()?.unwrap_or_default();
        for (dst, flag) in [
            (&mut c.replay, &flags.replay),
            (&mut c.model, &flags.model),
            (&mut c.key, &flags.key),
            (&mut c.journal, &flags.journal),
            (&mut c.stats, &flags.stats),
        ] {
            over_opt(dst, flag);
        }
        over_opt(&mut c.topic, &flags.topic);
        over_opt(&mut c.odometry_topic, &flags.odometry_topic);
        over_opt(&mut c.agent, &flags.agent);
        over(&mut c.bits, &flags.bits);
        let s = &mut c.schedule;
        s.looped |= flags.looped;
        over(&mut s.phase, &flags.phase);
        over(&mut s.rate, &flags.rate);
        over(&mut s.keyframe_every, &flags.keyframe_every);
        over_opt(&mut s.keyframes, &flags.keyframes);
        over_opt(&mut s.duration_s, &flags.duration);
        over_opt(&mut s.until_unix_ms, &flags.until_unix_ms);
        over_opt(&mut s.pace_origin_unix_ms, &flags.pace_origin_unix_ms);
        let l = &mut c.link;
        over(&mut l.kind, &flags.link);
        over(&mut l.connect, &flags.connect);
        over(&mut l.zenoh_prefix, &flags.zenoh_prefix);
        over_opt(&mut l.tls, &flags.tls);
        over(&mut l.prefix, &flags.prefix);
        let d = &mut c.delivery;
        over(&mut d.ack_timeout_s, &flags.ack_timeout);
        over(&mut d.drain_timeout_s, &flags.drain_timeout);
        over(&mut d.linger_s, &flags.linger);
        Ok(c)
    }

    /// The optional settings that are not set, by their keys.
    pub fn unset(&self) -> Vec<&'static str> {
        let s = &self.schedule;
        let keys = [
            ("agent", self.agent.is_none()),
            ("replay", self.replay.is_none()),
            ("topic", self.topic.is_none()),
            ("odometry_topic", self.odometry_topic.is_none()),
            ("model", self.model.is_none()),
            ("key", self.key.is_none()),
            ("journal", self.journal.is_none()),
            ("stats", self.stats.is_none()),
            ("link.tls", self.link.tls.is_none()),
            ("schedule.keyframes", s.keyframes.is_none()),
            ("schedule.duration_s", s.duration_s.is_none()),
            ("schedule.until_unix_ms", s.until_unix_ms.is_none()),
            ("schedule.pace_origin_unix_ms", s.pace_origin_unix_ms.is_none()),
        ];
        keys.into_iter().filter(|k| k.1).map(|k| k.0).collect()
    }

    /// The agent number and the replayed folder, which a running agent needs, and every
    /// number in its range.
    pub fn check(&self) -> Result<(u32, &std::path::Path), AgentConfigError> {
        let bad = |m: String| Err(AgentConfigError::Invalid(m));
        let Some(agent) = self.agent else { return bad("no agent number: give --agent N or `agent = N`".into()) };
        let Some(replay) = self.replay.as_deref() else {
            return bad("nothing to replay: give --replay DIR|BAG or `replay = \"DIR\"`".into());
        };
        if !(1..=8).contains(&self.bits) {
            return bad(format!("bits must be 1 to 8, not {}", self.bits));
        }
        let s = &self.schedule;
        if !(s.rate.is_finite() && s.rate > 0.0) {
            return bad(format!("schedule.rate must be a positive number of keyframes per second, not {}", s.rate));
        }
        if !(0.0..=1.0).contains(&s.phase) {
            return bad(format!("schedule.phase must be within 0 to 1, not {}", s.phase));
        }
        let d = &self.delivery;
        for (name, v) in [
            ("delivery.ack_timeout_s", d.ack_timeout_s),
            ("delivery.drain_timeout_s", d.drain_timeout_s),
            ("delivery.linger_s", d.linger_s),
            ("link.connect_timeout_s", self.link.connect_timeout_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("{name} must be a number of seconds (0 or more), not {v}"));
            }
        }
        Ok((agent, replay))
    }

    /// When making keyframes stops (after `duration_s`, at `until_unix_ms`, whichever is
    /// first) and the pace of the run, for a run started at `started`.
    pub fn run_plan(&self, started: Instant) -> RunPlan {
        let s = &self.schedule;
        let mut end = s.duration_s.map(|d| started + Duration::from_secs_f64(d.max(0.0)));
        if let Some(u) = s.until_unix_ms {
            let at = Instant::now() + Duration::from_millis(u.saturating_sub(unix_ms()));
            end = Some(end.map_or(at, |e| e.min(at)));
        }
        let period = Duration::from_secs_f64(1.0 / s.rate.max(1e-3));
        let first = s.pace_origin_unix_ms.map(|origin| Instant::now() + wait_for_grid(origin, period, unix_ms()));
        let d = &self.delivery;
        RunPlan {
            end,
            period,
            first,
            drain: Duration::from_secs_f64(d.drain_timeout_s.max(0.0)),
            linger: Duration::from_secs_f64(d.linger_s.max(0.0)),
        }
    }
}

/// How long from `now_ms` to the next time on the grid `origin_ms` + k x `period`; on the grid
/// in nanoseconds, so that a period of a non-whole number of ms (rate 3) keeps its phase for
/// days, where a grid in ms would slip by a third of a ms a period.
fn wait_for_grid(origin_ms: u64, period: Duration, now_ms: u64) -> Duration {
    const NS_PER_MS: u64 = 1_000_000;
    let next = next_on_grid(origin_ms * NS_PER_MS, (period.as_nanos() as u64).max(1), now_ms * NS_PER_MS);
    Duration::from_nanos(next - now_ms * NS_PER_MS)
}

/// The first time at or after `now` on the grid `origin + k * period` (whole periods, k >= 0).
fn next_on_grid(origin: u64, period: u64, now: u64) -> u64 {
    if now <= origin { origin } else { origin + (now - origin).div_ceil(period) * period }
}

#[cfg(test)]
mod tests {
    use super::*;
    use findernet_link::config::{parse_toml, to_toml};

    /// Flags win over the file, the file over the defaults; what neither names keeps its
    /// default, and the printed settings read back the same.
    #[test]
    fn flags_override_the_file_which_overrides_defaults() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("agent.toml");
        let text =
            "agent = 3\nreplay = \"seq\"\n[schedule]\nrate = 5.0\nkeyframe_every = 4\n[link]\nkind = \"zenoh\"\n";
        std::fs::write(&file, text).unwrap();
        let flags = AgentFlags { config: Some(file), rate: Some(1.5), agent: Some(7), ..AgentFlags::default() };
        let c = AgentConfig::resolve(&flags).unwrap();
        assert_eq!((c.agent, c.schedule.rate, c.schedule.keyframe_every), (Some(7), 1.5, 4));
        assert_eq!(c.link.kind, LinkKind::Zenoh);
        assert_eq!(c.delivery, DeliveryConfig::default());
        assert_eq!(c.check().unwrap().0, 7);
        assert_eq!(parse_toml::<AgentConfig>(&to_toml(&c)).unwrap(), c);
    }

    /// Missing essentials and numbers out of range are refused with the setting named.
    #[test]
    fn missing_and_out_of_range_settings_are_named() {
        let mut c = AgentConfig::default();
        assert!(c.check().unwrap_err().to_string().contains("--agent"));
        c.agent = Some(1);
        assert!(c.check().unwrap_err().to_string().contains("--replay"));
        c.replay = Some("seq".into());
        c.schedule.rate = 0.0;
        assert!(c.check().unwrap_err().to_string().contains("schedule.rate"));
        c.schedule.rate = 2.0;
        c.delivery.linger_s = f64::NAN;
        assert!(c.check().unwrap_err().to_string().contains("delivery.linger_s"));
    }

    /// The pace grid: the origin itself while it is ahead, else the next whole period after
    /// `now` (and `now` itself when it falls on the grid).
    #[test]
    fn the_first_keyframe_is_the_next_grid_time() {
        assert_eq!(next_on_grid(10_000, 500, 9_000), 10_000);
        assert_eq!(next_on_grid(10_000, 500, 10_000), 10_000);
        assert_eq!(next_on_grid(10_000, 500, 10_001), 10_500);
        assert_eq!(next_on_grid(10_000, 500, 11_250), 11_500);
        assert_eq!(next_on_grid(10_000, 500, 11_500), 11_500);
        // At 3 keyframes a second an hour after the origin, the next keyframe is on the
        // third-of-a-second grid within a microsecond or so (a grid in ms would be 63 ms off it).
        let wait = wait_for_grid(1_000, Duration::from_secs_f64(1.0 / 3.0), 1_000 + 3_600_000).as_secs_f64();
        let periods = (3_600.0 + wait) * 3.0;
        assert!(wait > 0.0 && wait <= 1.0 / 3.0 + 1e-9, "waits {wait} s");
        assert!((periods - periods.round()).abs() / 3.0 < 1e-5, "{periods} periods from the origin");
        let flags = AgentFlags { pace_origin_unix_ms: Some(10_000), ..AgentFlags::default() };
        assert_eq!(AgentConfig::resolve(&flags).unwrap().schedule.pace_origin_unix_ms, Some(10_000));
    }
}
