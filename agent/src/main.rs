//! `findernet-agent`: one robot. Replays its scans at a given rate, makes a keyframe of
//! each selected scan (canonicalise, DEM, encode, quantise, compress), publishes it to the
//! broker, resends it until the broker acknowledges it, and collects the loop replies that
//! concern it.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use burn::prelude::Device;
use clap::Parser;
use findernet::cloud::CloudError;
use findernet::codec::EncodedKeyframe;
use findernet::codec::seal::AgentKey;
use findernet::dataset::Sequence;
use findernet::model::FinderNet;
use findernet::pipeline::{DEFAULT_BITS, keyframe_of};
use findernet_agent::core::{Agent, AgentSettings, KeyframeSource, RunPlan, SystemClock};
use findernet_agent::journal::{Journal, JournalState, unix_ms};
use findernet_link::AgentLink;
use findernet_link::ipc::{IpcAgent, IpcSettings};
use findernet_link::zenoh::{ZenohAgent, ZenohSettings};

/// Publish one robot's keyframes to the broker, over shared memory on the broker's machine
/// or over zenoh from another, and receive its loops.
#[derive(Parser)]
#[command(version, about, long_about = None)]
struct Args {
    /// This agent's number (unique in the swarm).
    #[arg(long)]
    agent: u32,
    /// Replay this sequence folder (KITTI layout: velodyne/, times.txt).
    #[arg(long)]
    replay: PathBuf,
    /// Replay the sequence again and again (keyframe numbers keep growing).
    #[arg(long = "loop")]
    looped: bool,
    /// With --loop: start this fraction of the way through the sequence (0 to 1), so that
    /// agents replaying one sequence are at different places.
    #[arg(long, default_value_t = 0.0)]
    phase: f64,
    /// Keyframes per second (wall clock).
    #[arg(long, default_value_t = 2.0)]
    rate: f64,
    /// Make a keyframe of every n-th scan.
    #[arg(long, default_value_t = 1)]
    keyframe_every: usize,
    /// Stop after this many keyframes (counted from the first, across restarts).
    #[arg(long)]
    keyframes: Option<u64>,
    /// Stop making keyframes after this many seconds.
    #[arg(long)]
    duration: Option<f64>,
    /// Stop making keyframes at this Unix time (milliseconds): one end for every restart.
    #[arg(long)]
    until_unix_ms: Option<u64>,
    /// How to reach the broker: shared memory on its machine, or zenoh over the network.
    #[arg(long, value_enum, default_value_t = LinkKind::Ipc)]
    link: LinkKind,
    /// With `--link zenoh`: the broker's endpoint (for example `tcp/10.0.0.1:7447`).
    #[arg(long, value_name = "ENDPOINT", default_value_t = ZenohSettings::default().endpoints[0].clone())]
    connect: String,
    /// With `--link zenoh`: first part of the key expressions (the broker's).
    #[arg(long, default_value_t = ZenohSettings::default().prefix)]
    zenoh_prefix: String,
    /// With `--link zenoh`: seconds to keep trying to reach the broker at start.
    #[arg(long, default_value_t = 30.0)]
    connect_timeout: f64,
    /// This agent's key file (`findernet keygen`): sign every keyframe, and accept only
    /// replies the broker signed with it.
    #[arg(long)]
    key: Option<PathBuf>,
    /// Shared-memory prefix of the run (the broker's).
    #[arg(long, default_value_t = IpcSettings::default().prefix)]
    prefix: String,
    /// Model folder; the shipped model by default.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Bits per latent code.
    #[arg(long, default_value_t = DEFAULT_BITS, value_parser = clap::value_parser!(u8).range(1..=8))]
    bits: u8,
    /// Journal file, the ledger of every keyframe (made, sent, acknowledged, skipped). A
    /// restarted agent reads it, makes again and resends what was never acknowledged, and
    /// goes on after the last keyframe it names.
    #[arg(long)]
    journal: Option<PathBuf>,
    /// Resend a keyframe not acknowledged within this many seconds.
    #[arg(long, default_value_t = 2.0)]
    ack_timeout: f64,
    /// Most keyframes waiting for acknowledgement; beyond it scans are skipped ("backlog").
    #[arg(long, default_value_t = 4096)]
    max_outstanding: usize,
    /// After the last keyframe, wait up to this many seconds for every acknowledgement.
    #[arg(long, default_value_t = 60.0)]
    drain_timeout: f64,
    /// Seconds to keep listening for loop replies once everything is acknowledged.
    #[arg(long, default_value_t = 3.0)]
    linger: f64,
    /// Write the agent's counters, replies and latencies as JSON here at exit.
    #[arg(long)]
    stats: Option<PathBuf>,
    /// Send these files' bytes as keyframe messages before the scans, as they are (to replay
    /// recorded messages, or to check how the broker treats damaged ones).
    #[arg(long)]
    inject: Vec<PathBuf>,
}

/// The transports an agent can use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum LinkKind {
    /// iceoryx2 shared memory (the broker's machine).
    Ipc,
    /// zenoh over TCP (any machine that reaches the broker).
    Zenoh,
}

/// The keyframe schedule: which scan keyframe `seq` is made of.
struct Schedule {
    frames: Vec<usize>,
    looped: bool,
    /// With `looped`: keyframe 0 is made of scan `frames[offset]`.
    offset: u64,
    limit: u64,
}

impl Schedule {
    fn frame(&self, seq: u64) -> Option<usize> {
        if seq >= self.limit || self.frames.is_empty() {
            return None;
        }
        let n = self.frames.len() as u64;
        if self.looped {
            Some(self.frames[((seq + self.offset) % n) as usize])
        } else {
            self.frames.get(seq as usize).copied()
        }
    }
}

/// Keyframes from the scans of a replayed sequence.
struct Scans {
    id: u32,
    model: FinderNet,
    device: Device,
    seq: Sequence,
    schedule: Schedule,
    bits: u8,
}

/// Short name of why a scan gave no keyframe.
fn skip_reason(e: &anyhow::Error) -> &'static str {
    if let Some(c) = e.downcast_ref::<CloudError>() {
        return match c {
            CloudError::Io { .. } => "unreadable",
            CloudError::TooLarge { .. } => "too_large",
            CloudError::Truncated { .. } => "truncated",
            _ => "malformed",
        };
    }
    match e.downcast_ref::<findernet::canon::CanonError>() {
        Some(findernet::canon::CanonError::TooFewPoints { .. }) => "too_few_points",
        Some(findernet::canon::CanonError::NoGroundPlane { .. }) => "no_ground_plane",
        None => "error",
    }
}

impl KeyframeSource for Scans {
    fn scheduled(&self, seq: u64) -> bool {
        self.schedule.frame(seq).is_some()
    }

    fn make(&mut self, seq: u64) -> Result<(EncodedKeyframe, u64), &'static str> {
        let frame = self.schedule.frame(seq).ok_or("unscheduled")?;
        let made = self.seq.read_scan(frame).map_err(anyhow::Error::from).and_then(|l| {
            let raw = std::fs::metadata(&self.seq.scans[frame]).map(|m| m.len()).unwrap_or(0);
            keyframe_of(&self.model, &l.cloud, self.bits, &self.device).map(|kf| (kf.0, raw)).map_err(Into::into)
        });
        match made {
            Ok((mut kf, raw_bytes)) => {
                kf.agent = self.id;
                kf.seq = seq;
                kf.stamp_ns = self.seq.times.as_ref().map_or(0, |t| (t[frame] * 1e9) as u64);
                Ok((kf.encoded(), raw_bytes))
            }
            Err(e) => {
                tracing::warn!(frame, seq, error = %e, "no keyframe for this scan");
                Err(skip_reason(&e))
            }
        }
    }
}

/// The link the arguments ask for.
fn connect(args: &Args, key: Option<&AgentKey>) -> Result<Box<dyn AgentLink>> {
    Ok(match args.link {
        LinkKind::Ipc => Box::new(IpcAgent::connect(
            args.agent,
            &IpcSettings { prefix: args.prefix.clone(), ..IpcSettings::default() },
        )?),
        LinkKind::Zenoh => {
            if key.is_none() {
                tracing::warn!(
                    "zenoh without --key: keyframes go unsigned (a broker with a keyring refuses them) and replies are not checked"
                );
            }
            Box::new(ZenohAgent::connect(
                args.agent,
                &ZenohSettings {
                    endpoints: vec![args.connect.clone()],
                    prefix: args.zenoh_prefix.clone(),
                    connect_timeout: Duration::from_secs_f64(args.connect_timeout.max(0.0)),
                    ..ZenohSettings::default()
                },
            )?)
        }
    })
}

/// The keyframe source the arguments describe.
fn scans(args: &Args, device: Device) -> Result<Scans> {
    let model = findernet::model::weights::load_or_embedded(args.model.as_deref(), &device)?;
    let seq = Sequence::open(&args.replay).with_context(|| args.replay.display().to_string())?;
    let frames: Vec<usize> = (0..seq.len()).step_by(args.keyframe_every.max(1)).collect();
    let offset = (args.phase.clamp(0.0, 1.0) * frames.len() as f64) as u64;
    let schedule = Schedule { frames, looped: args.looped, offset, limit: args.keyframes.unwrap_or(u64::MAX) };
    Ok(Scans { id: args.agent, model, device, seq, schedule, bits: args.bits })
}

/// When making keyframes stops: after `--duration`, at `--until-unix-ms`, whichever is first.
fn run_plan(args: &Args, started: Instant) -> RunPlan {
    let mut end = args.duration.map(|d| started + Duration::from_secs_f64(d));
    if let Some(u) = args.until_unix_ms {
        let at = Instant::now() + Duration::from_millis(u.saturating_sub(unix_ms()));
        end = Some(end.map_or(at, |e| e.min(at)));
    }
    RunPlan {
        end,
        period: Duration::from_secs_f64(1.0 / args.rate.max(1e-3)),
        drain: Duration::from_secs_f64(args.drain_timeout.max(0.0)),
        linger: Duration::from_secs_f64(args.linger.max(0.0)),
    }
}

fn main() -> Result<()> {
    findernet::logging::init("info");
    let args = Args::parse();
    let started = Instant::now();
    let source = scans(&args, Device::flex())?;
    let earlier = match &args.journal {
        Some(p) => JournalState::read(p).with_context(|| p.display().to_string())?,
        None => JournalState::default(),
    };
    let journal = Journal::open(args.journal.as_deref(), earlier.torn)
        .with_context(|| args.journal.as_ref().map(|p| p.display().to_string()).unwrap_or_default())?;
    let key = args.key.as_deref().map(AgentKey::load).transpose()?;
    if let Some(k) = &key
        && k.agent() != args.agent
    {
        anyhow::bail!("the key file holds agent {}'s key, and this is agent {}", k.agent(), args.agent);
    }
    let link = connect(&args, key.as_ref())?;
    let injected =
        args.inject.iter().map(|p| std::fs::read(p).with_context(|| p.display().to_string())).collect::<Result<_>>()?;
    let settings = AgentSettings {
        id: args.agent,
        key,
        max_outstanding: args.max_outstanding,
        ack_timeout: Duration::from_secs_f64(args.ack_timeout.max(0.05)),
    };
    let mut agent = Agent::new(settings, source, link, SystemClock, journal, &earlier, injected);
    if agent.run(&run_plan(&args, started)).is_err() {
        tracing::info!("stop requested");
    }
    let next = agent.next_seq();
    let frames: Vec<usize> = (0..next).map_while(|s| agent.source().schedule.frame(s)).collect();
    let mut st = agent.finish();
    st.link = match args.link {
        LinkKind::Ipc => "iceoryx2".into(),
        LinkKind::Zenoh => "zenoh".into(),
    };
    st.keyframe_frames = frames;
    st.usage = findernet_link::procstats::self_usage();
    tracing::info!(
        made = st.made,
        published = st.published,
        resent = st.resent,
        replies = st.replies.len(),
        unacknowledged = st.unacknowledged,
        never_sent = st.never_sent,
        "agent done"
    );
    if let Some(p) = &args.stats {
        std::fs::write(p, serde_json::to_string_pretty(&st)?).with_context(|| p.display().to_string())?;
    }
    Ok(())
}
