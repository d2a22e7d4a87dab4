//! `findernet-agent`: one robot. Replays its scans at a given rate, makes a keyframe of
//! each selected scan (canonicalise, DEM, encode, quantise, compress), publishes it to the
//! broker, resends it until the broker acknowledges it, and collects the loop replies that
//! concern it.

use std::collections::{BTreeMap, BTreeSet, HashSet, VecDeque};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use burn::prelude::Device;
use clap::Parser;
use findernet::cloud::CloudError;
use findernet::codec::reply::KeyframeId;
use findernet::codec::seal::{AgentKey, Direction, SEAL_BYTES};
use findernet::codec::{AckStatus, BrokerMessage};
use findernet::dataset::Sequence;
use findernet::link::ipc::{IpcAgent, IpcSettings};
use findernet::link::zenoh::{ZenohAgent, ZenohSettings};
use findernet::link::{AgentLink, LinkError};
use findernet::model::FinderNet;
use findernet::pipeline::{DEFAULT_BITS, keyframe_of};
use findernet_agent::journal::{Journal, JournalState, unix_ms};
use findernet_agent::outbox::Outbox;
use findernet_agent::stats::{AgentStats, ReplyRecord};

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
    /// Journal file of what was published and acknowledged. A restarted agent reads it,
    /// resends what was never acknowledged and goes on after the last keyframe published.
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

/// The stop request (SIGINT, SIGTERM) seen by the link.
struct Stopped;

/// One running agent.
struct Agent {
    id: u32,
    model: FinderNet,
    device: Device,
    seq: Sequence,
    schedule: Schedule,
    bits: u8,
    max_outstanding: usize,
    link: Box<dyn AgentLink>,
    key: Option<AgentKey>,
    journal: Journal,
    outbox: Outbox,
    /// Every keyframe delivered at least once, by any incarnation.
    published: BTreeSet<u64>,
    /// Keyframes an earlier incarnation made (no latency is measured for them).
    inherited: BTreeSet<u64>,
    /// Scan read times of this incarnation's recent keyframes (for reply latency).
    made: BTreeMap<u64, Instant>,
    /// Loops already received, by query and match (a replayed reply adds nothing).
    loops_seen: HashSet<(KeyframeId, KeyframeId)>,
    injected: VecDeque<Vec<u8>>,
    stats: AgentStats,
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

impl Agent {
    /// Make keyframe `seq` from its scan and put it in the outbox (a scan that gives none
    /// is counted by reason and skipped).
    fn make(&mut self, seq: u64) {
        let Some(frame) = self.schedule.frame(seq) else { return };
        let read = Instant::now();
        let made = self.seq.read_scan(frame).map_err(anyhow::Error::from).and_then(|l| {
            let raw = std::fs::metadata(&self.seq.scans[frame]).map(|m| m.len()).unwrap_or(0);
            keyframe_of(&self.model, &l.cloud, self.bits, &self.device).map(|kf| (kf.0, raw)).map_err(Into::into)
        });
        match made {
            Ok((mut kf, raw_bytes)) => {
                kf.agent = self.id;
                kf.seq = seq;
                kf.stamp_ns = self.seq.times.as_ref().map_or(0, |t| (t[frame] * 1e9) as u64);
                self.stats.raw_bytes_total += raw_bytes;
                self.outbox.push(seq, kf.encoded(), read);
                self.made.insert(seq, read);
                while self.made.len() > 1024 {
                    self.made.pop_first();
                }
            }
            Err(e) => {
                tracing::warn!(frame, seq, error = %e, "no keyframe for this scan");
                *self.stats.skipped.entry(skip_reason(&e).to_owned()).or_default() += 1;
            }
        }
    }

    /// Send what is due: injected messages, then keyframes never sent or not acknowledged
    /// in time, oldest first. A keyframe nobody receives stays for the next try.
    fn flush(&mut self) -> Result<(), Stopped> {
        while let Some(bytes) = self.injected.front() {
            // Injected messages go as they are: unsigned, even with a key.
            match self.link.send_keyframe(bytes.len(), &mut |out| out.copy_from_slice(bytes)) {
                Ok(()) => {
                    self.injected.pop_front();
                }
                Err(LinkError::Stopped) => return Err(Stopped),
                Err(LinkError::NoReceiver(_)) => return Ok(()),
                Err(e) => {
                    tracing::warn!(error = %e, "injected message not sent");
                    self.injected.pop_front();
                }
            }
        }
        let now = Instant::now();
        for seq in self.outbox.due(now) {
            let message = &self.outbox.get(seq).expect("due keyframes wait").message;
            let key = self.key.as_ref();
            let len = message.len() + key.map_or(0, |_| SEAL_BYTES);
            // Written in place, then sealed in place: the envelope goes in front.
            let mut write = |out: &mut [u8]| match key {
                Some(k) => {
                    message.write_to(&mut out[SEAL_BYTES..]);
                    k.seal_in_place(Direction::ToBroker, out);
                }
                None => message.write_to(out),
            };
            match self.link.send_keyframe(len, &mut write) {
                Ok(()) => {
                    self.outbox.sent(seq, now);
                    if self.published.insert(seq) {
                        self.stats.published += 1;
                        self.stats.bytes_total += len as u64;
                        if let Err(e) = self.journal.published(seq) {
                            tracing::error!(error = %e, "journal not written");
                        }
                    } else {
                        self.stats.resent += 1;
                    }
                }
                Err(LinkError::Stopped) => return Err(Stopped),
                Err(LinkError::NoReceiver(_)) => return Ok(()),
                Err(e) => {
                    // Kept in the outbox: tried again after the acknowledgement timeout.
                    tracing::warn!(seq, error = %e, "keyframe not sent");
                    self.outbox.sent(seq, now);
                }
            }
        }
        Ok(())
    }

    /// Receive acknowledgements and replies until `deadline`, sending what falls due.
    fn listen_until(&mut self, deadline: Instant) -> Result<(), Stopped> {
        loop {
            self.flush()?;
            let now = Instant::now();
            if now >= deadline {
                return Ok(());
            }
            let mut got = Vec::new();
            let wait = (deadline - now).min(Duration::from_millis(100));
            match self.link.receive_replies(wait, &mut |m| got.push(m.to_vec())) {
                Ok(_) => {}
                Err(LinkError::Stopped) => return Err(Stopped),
                Err(e) => tracing::warn!(error = %e, "receiving replies failed"),
            }
            for bytes in got {
                self.on_message(&bytes);
            }
        }
    }

    fn on_message(&mut self, bytes: &[u8]) {
        let bytes = match &self.key {
            None => bytes,
            Some(key) => match key.open(Direction::ToAgent, bytes) {
                Ok(inner) => inner,
                Err(e) => {
                    self.bad_reply(&format!("not signed by the broker ({}): {e}", e.reason()));
                    return;
                }
            },
        };
        match BrokerMessage::decode(bytes) {
            Ok(BrokerMessage::Ack(a)) if a.keyframe.agent == self.id => {
                let seq = a.keyframe.seq;
                let Some(out) = self.outbox.acknowledge(seq) else { return };
                let latency = (!self.inherited.contains(&seq)).then(|| out.made.elapsed().as_secs_f64() * 1e3);
                *self.stats.acknowledged.entry(a.status.name().to_owned()).or_default() += 1;
                if let Some(l) = latency {
                    self.stats.ack_latency_ms.push(l);
                }
                if a.status == AckStatus::Refused {
                    tracing::warn!(seq, "the broker refused a keyframe");
                }
                if let Err(e) = self.journal.acked(seq, a.status, latency) {
                    tracing::error!(error = %e, "journal not written");
                }
            }
            Ok(BrokerMessage::Ack(a)) => tracing::warn!(agent = a.keyframe.agent, "acknowledgement for another agent"),
            Ok(BrokerMessage::Loop(r)) if !self.loops_seen.insert((r.query, r.matched)) => {
                self.stats.duplicate_replies += 1;
                tracing::debug!(query = ?r.query, matched = ?r.matched, "loop reply already received");
            }
            Ok(BrokerMessage::Loop(r)) => {
                let latency = (r.query.agent == self.id)
                    .then(|| self.made.get(&r.query.seq))
                    .flatten()
                    .filter(|_| !self.inherited.contains(&r.query.seq))
                    .map(|t| t.elapsed().as_secs_f64() * 1e3);
                tracing::info!(query = ?r.query, matched = ?r.matched, latency_ms = ?latency, "loop reply");
                self.stats.replies.push(ReplyRecord::of(&r, latency));
            }
            Err(e) => self.bad_reply(&format!("does not decode: {e}")),
        }
    }

    /// Count a reply that is refused; log the first few, then every thousandth (anyone who
    /// reaches the agent's link can send them, and must not flood its log).
    fn bad_reply(&mut self, why: &str) {
        self.stats.bad_replies += 1;
        let n = self.stats.bad_replies;
        if n <= 10 || n.is_multiple_of(1000) {
            tracing::warn!(count = n, "reply refused: {why}");
        }
    }
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse();
    let started = Instant::now();
    let device = Device::flex();
    let model = findernet::model::weights::load_or_embedded(args.model.as_deref(), &device)?;
    let seq = Sequence::open(&args.replay).with_context(|| args.replay.display().to_string())?;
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
    let link: Box<dyn AgentLink> = match args.link {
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
    };
    let frames: Vec<usize> = (0..seq.len()).step_by(args.keyframe_every.max(1)).collect();
    let offset = (args.phase.clamp(0.0, 1.0) * frames.len() as f64) as u64;
    let schedule = Schedule { frames, looped: args.looped, offset, limit: args.keyframes.unwrap_or(u64::MAX) };
    let mut injected = VecDeque::new();
    for path in &args.inject {
        injected.push_back(std::fs::read(path).with_context(|| path.display().to_string())?);
    }
    let mut agent = Agent {
        id: args.agent,
        model,
        device,
        seq,
        schedule,
        bits: args.bits,
        max_outstanding: args.max_outstanding.max(1),
        link,
        key,
        journal,
        outbox: Outbox::new(Duration::from_secs_f64(args.ack_timeout.max(0.05))),
        published: earlier.published.keys().copied().collect(),
        inherited: earlier.unacknowledged(),
        made: BTreeMap::new(),
        loops_seen: HashSet::new(),
        stats: AgentStats { agent: args.agent, injected: args.inject.len() as u64, ..AgentStats::default() },
        injected,
    };
    // Keyframes an earlier incarnation published and never saw acknowledged: made again
    // (the same bytes: the pipeline is deterministic) and resent first.
    if !agent.inherited.is_empty() {
        tracing::info!(resend = agent.inherited.len(), bad_journal_lines = earlier.bad_lines, "resuming");
    }
    for s in agent.inherited.clone() {
        agent.make(s);
    }
    let mut next = earlier.next_seq();
    let now_ms = unix_ms();
    let mut end = args.duration.map(|d| started + Duration::from_secs_f64(d));
    if let Some(u) = args.until_unix_ms {
        let at = Instant::now() + Duration::from_millis(u.saturating_sub(now_ms));
        end = Some(end.map_or(at, |e| e.min(at)));
    }
    let period = Duration::from_secs_f64(1.0 / args.rate.max(1e-3));
    let run = (|| -> Result<(), Stopped> {
        let paced = Instant::now();
        let mut k = 0u32;
        while end.is_none_or(|e| Instant::now() < e) && agent.schedule.frame(next).is_some() {
            if agent.outbox.len() >= agent.max_outstanding {
                *agent.stats.skipped.entry("backlog".into()).or_default() += 1;
            } else {
                agent.make(next);
            }
            next += 1;
            k += 1;
            agent.listen_until(paced + period * k)?;
        }
        // Everything made must be acknowledged before the agent goes.
        let drain = Instant::now() + Duration::from_secs_f64(args.drain_timeout);
        while !agent.outbox.is_empty() && Instant::now() < drain {
            agent.listen_until((Instant::now() + Duration::from_millis(100)).min(drain))?;
        }
        agent.listen_until(Instant::now() + Duration::from_secs_f64(args.linger))
    })();
    if run.is_err() {
        tracing::info!("stop requested");
    }
    let mut st = agent.stats;
    st.link = match args.link {
        LinkKind::Ipc => "iceoryx2".into(),
        LinkKind::Zenoh => "zenoh".into(),
    };
    st.traffic = agent.link.traffic();
    st.unsent = agent.outbox.len() as u64;
    st.keyframe_frames = (0..next).map_while(|s| agent.schedule.frame(s)).collect();
    st.usage = findernet::procstats::self_usage();
    tracing::info!(
        published = st.published,
        resent = st.resent,
        replies = st.replies.len(),
        unacknowledged = st.unsent,
        "agent done"
    );
    if let Some(p) = &args.stats {
        std::fs::write(p, serde_json::to_string_pretty(&st)?).with_context(|| p.display().to_string())?;
    }
    Ok(())
}
