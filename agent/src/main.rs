//! `findernet-agent`: one robot. Replays its scans at a given rate, makes a keyframe of
//! each selected scan (canonicalise, DEM, encode, quantise, compress), publishes it to the
//! broker, resends it until the broker acknowledges it, and collects the loop replies that
//! concern it.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use burn::prelude::Device;
use clap::Parser;
use findernet::bag::BagTopics;
use findernet::cloud::CloudError;
use findernet::codec::seal::AgentKey;
use findernet::codec::{EncodedKeyframe, Odometry};
use findernet::dataset::{Recording, ScanError};
use findernet::graph::OdometryNoise;
use findernet::model::FinderNet;
use findernet::pipeline::keyframe_of;
use findernet_agent::config::{AgentConfig, AgentFlags, LinkKind};
use findernet_agent::core::{Agent, AgentSettings, KeyframeSource, SystemClock};
use findernet_agent::journal::{Journal, JournalState};
use findernet_link::AgentLink;
use findernet_link::ipc::{IpcAgent, IpcSettings};
use findernet_link::zenoh::{TlsFiles, ZenohAgent, ZenohSettings};
use nalgebra::Isometry3;

/// Publish one robot's keyframes to the broker, over shared memory on the broker's machine
/// or over zenoh from another, and receive its loops. Settings come from `--config FILE`
/// (TOML) with the flags given over it; `--print-config` prints every setting in force.
#[derive(Parser)]
#[command(version, about, long_about = None)]
struct Args {
    #[command(flatten)]
    flags: AgentFlags,
    /// Send these files' bytes as keyframe messages before the scans, as they are (to replay
    /// recorded messages, or to check how the broker treats damaged ones).
    #[arg(long)]
    inject: Vec<PathBuf>,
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
    seq: Recording,
    schedule: Schedule,
    bits: u8,
    odometry_noise: OdometryNoise,
    /// Odometry pose of the last keyframe made.
    last_odometry: Option<Isometry3<f64>>,
}

/// Short name of why a scan gave no keyframe.
fn skip_reason(e: &anyhow::Error) -> &'static str {
    if let Some(ScanError::Bag(_)) = e.downcast_ref::<ScanError>() {
        return "malformed";
    }
    if let Some(ScanError::Cloud(c)) = e.downcast_ref::<ScanError>() {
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

impl Scans {
    /// The wire odometry of a keyframe at `pose`: the pose, and the deviation of the step
    /// from the previous keyframe made (the smallest deviation for the first).
    fn odometry_at(&mut self, pose: &Isometry3<f64>) -> Odometry {
        let step = self.last_odometry.map_or_else(Isometry3::identity, |p| p.inverse() * pose);
        self.last_odometry = Some(*pose);
        let s = self.odometry_noise.step_sigma(&step);
        Odometry::new(pose, [s.rot[0], s.rot[1], s.rot[2], s.trans[0], s.trans[1], s.trans[2]])
    }
}

impl KeyframeSource for Scans {
    fn scheduled(&self, seq: u64) -> bool {
        self.schedule.frame(seq).is_some()
    }

    fn make(&mut self, seq: u64) -> Result<(EncodedKeyframe, u64), &'static str> {
        let frame = self.schedule.frame(seq).ok_or("unscheduled")?;
        let made = self.seq.read_scan(frame).map_err(anyhow::Error::from).and_then(|l| {
            let raw = self.seq.raw_bytes(frame);
            keyframe_of(&self.model, &l.cloud, self.bits, &self.device).map(|kf| (kf.0, raw)).map_err(Into::into)
        });
        match made {
            Ok((mut kf, raw_bytes)) => {
                kf.agent = self.id;
                kf.seq = seq;
                kf.stamp_ns = self.seq.times().map_or(0, |t| (t[frame] * 1e9) as u64);
                let pose = self.seq.odometry().map(|o| o[frame]);
                kf.odometry = pose.map(|p| self.odometry_at(&p));
                Ok((kf.encoded(), raw_bytes))
            }
            Err(e) => {
                tracing::warn!(frame, seq, error = %e, "no keyframe for this scan");
                Err(skip_reason(&e))
            }
        }
    }
}

/// The link the settings ask for.
fn connect(cfg: &AgentConfig, agent: u32, key: Option<&AgentKey>) -> Result<Box<dyn AgentLink>> {
    let l = &cfg.link;
    Ok(match l.kind {
        LinkKind::Ipc => {
            Box::new(IpcAgent::connect(agent, &IpcSettings { prefix: l.prefix.clone(), ..IpcSettings::default() })?)
        }
        LinkKind::Zenoh => {
            if key.is_none() {
                tracing::warn!(
                    "zenoh without a key: keyframes go unsigned (a broker with a keyring refuses them) and replies are not checked"
                );
            }
            Box::new(ZenohAgent::connect(
                agent,
                &ZenohSettings {
                    endpoints: vec![l.connect.clone()],
                    prefix: l.zenoh_prefix.clone(),
                    connect_timeout: Duration::from_secs_f64(l.connect_timeout_s),
                    tls: l.tls.as_deref().map(|d| TlsFiles::in_dir(d, &format!("agent-{agent}"))),
                    ..ZenohSettings::default()
                },
            )?)
        }
    })
}

/// The keyframe source the settings describe.
fn scans(cfg: &AgentConfig, agent: u32, replay: &Path, device: Device) -> Result<Scans> {
    let model = findernet::model::weights::load_whole_or_embedded(cfg.model.as_deref(), &device)?;
    let topics = BagTopics { points: cfg.topic.clone(), odometry: cfg.odometry_topic.clone() };
    let seq = Recording::open(replay, &topics).with_context(|| replay.display().to_string())?;
    let s = &cfg.schedule;
    let frames: Vec<usize> = (0..seq.len()).step_by(s.keyframe_every.max(1)).collect();
    let offset = (s.phase * frames.len() as f64) as u64;
    let schedule = Schedule { frames, looped: s.looped, offset, limit: s.keyframes.unwrap_or(u64::MAX) };
    Ok(Scans {
        id: agent,
        model,
        device,
        seq,
        schedule,
        bits: cfg.bits,
        odometry_noise: cfg.odometry,
        last_odometry: None,
    })
}

fn main() -> Result<()> {
    findernet::logging::init("info");
    if !findernet_link::memory::keep_freed_memory() {
        tracing::debug!("the C allocator keeps its own settings: freed memory goes back to the kernel");
    }
    let args = Args::parse();
    let cfg = AgentConfig::resolve(&args.flags)?;
    if args.flags.print_config {
        print!("{}", findernet_link::config::printed("findernet-agent", &cfg, &cfg.unset()));
        return Ok(());
    }
    let (id, replay) = cfg.check()?;
    let started = Instant::now();
    let source = scans(&cfg, id, replay, Device::flex())?;
    let earlier = match &cfg.journal {
        Some(p) => JournalState::read(p).with_context(|| p.display().to_string())?,
        None => JournalState::default(),
    };
    let journal = Journal::open(cfg.journal.as_deref(), earlier.torn)
        .with_context(|| cfg.journal.as_ref().map(|p| p.display().to_string()).unwrap_or_default())?;
    let key = cfg.key.as_deref().map(AgentKey::load).transpose()?;
    if let Some(k) = &key
        && k.agent() != id
    {
        anyhow::bail!("the key file holds agent {}'s key, and this is agent {id}", k.agent());
    }
    let link = connect(&cfg, id, key.as_ref())?;
    let injected =
        args.inject.iter().map(|p| std::fs::read(p).with_context(|| p.display().to_string())).collect::<Result<_>>()?;
    let settings = AgentSettings {
        id,
        key,
        max_outstanding: cfg.delivery.max_outstanding,
        ack_timeout: Duration::from_secs_f64(cfg.delivery.ack_timeout_s.max(0.05)),
    };
    let mut agent = Agent::new(settings, source, link, SystemClock, journal, &earlier, injected);
    if agent.run(&cfg.run_plan(started)).is_err() {
        tracing::info!("stop requested");
    }
    let next = agent.next_seq();
    let frames: Vec<usize> = (0..next).map_while(|s| agent.source().schedule.frame(s)).collect();
    let mut st = agent.finish();
    st.link = match cfg.link.kind {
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
    if let Some(p) = &cfg.stats {
        std::fs::write(p, serde_json::to_string_pretty(&st)?).with_context(|| p.display().to_string())?;
    }
    Ok(())
}
