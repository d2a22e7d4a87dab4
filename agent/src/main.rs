//! `findernet-agent`: one robot. Replays its scans at a given rate, makes a keyframe of
//! each selected scan (canonicalise, DEM, encode, quantise, compress), publishes it to the
//! broker, and collects the loop replies that concern it.

mod stats;

use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use burn::prelude::Device;
use clap::Parser;
use findernet::codec::EncodedKeyframe;
use findernet::codec::reply::LoopReply;
use findernet::dataset::Sequence;
use findernet::link::ipc::{IpcAgent, IpcSettings};
use findernet::link::{AgentLink, LinkError};
use findernet::pipeline::{DEFAULT_BITS, keyframe_of};

use stats::{AgentStats, ReplyRecord};

/// Publish one robot's keyframes to the broker over shared memory and receive its loops.
#[derive(Parser)]
#[command(version, about, long_about = None)]
struct Args {
    /// This agent's number (unique in the swarm).
    #[arg(long)]
    agent: u32,
    /// Replay this sequence folder (KITTI layout: velodyne/, times.txt).
    #[arg(long)]
    replay: PathBuf,
    /// Keyframes per second (wall clock).
    #[arg(long, default_value_t = 2.0)]
    rate: f64,
    /// Make a keyframe of every n-th scan.
    #[arg(long, default_value_t = 1)]
    keyframe_every: usize,
    /// Stop after this many keyframes.
    #[arg(long)]
    keyframes: Option<usize>,
    /// Shared-memory prefix of the run (the broker's).
    #[arg(long, default_value_t = IpcSettings::default().prefix)]
    prefix: String,
    /// Model folder; the shipped model by default.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Bits per latent code.
    #[arg(long, default_value_t = DEFAULT_BITS, value_parser = clap::value_parser!(u8).range(1..=8))]
    bits: u8,
    /// Seconds to keep listening for replies after the last keyframe.
    #[arg(long, default_value_t = 3.0)]
    linger: f64,
    /// Give up on a keyframe nobody receives after this many seconds.
    #[arg(long, default_value_t = 30.0)]
    send_timeout: f64,
    /// Write the agent's counters, replies and latencies as JSON here at exit.
    #[arg(long)]
    stats: Option<PathBuf>,
    /// Send these files' bytes as keyframe messages before the scans, as they are (to replay
    /// recorded messages, or to check how the broker treats damaged ones).
    #[arg(long)]
    inject: Vec<PathBuf>,
}

/// What waits to be delivered.
enum Message {
    /// One of this agent's keyframes (sequence number, compressed), written in place when sent.
    Keyframe(u64, EncodedKeyframe),
    /// Bytes given with `--inject`, sent as they are and not counted as published.
    Injected(Vec<u8>),
}

/// A message waiting to be delivered.
struct Pending {
    message: Message,
    first_try: Instant,
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse();
    let device = Device::flex();
    let model = findernet::model::weights::load_or_embedded(args.model.as_deref(), &device)?;
    let seq = Sequence::open(&args.replay).with_context(|| args.replay.display().to_string())?;
    let settings = IpcSettings { prefix: args.prefix.clone(), ..IpcSettings::default() };
    let mut link = IpcAgent::connect(args.agent, &settings)?;
    let mut st = AgentStats { agent: args.agent, ..AgentStats::default() };
    let period = Duration::from_secs_f64(1.0 / args.rate.max(1e-3));
    let frames: Vec<usize> =
        (0..seq.len()).step_by(args.keyframe_every.max(1)).take(args.keyframes.unwrap_or(usize::MAX)).collect();
    let mut pending: VecDeque<Pending> = VecDeque::new();
    for path in &args.inject {
        let bytes = std::fs::read(path).with_context(|| path.display().to_string())?;
        pending.push_back(Pending { message: Message::Injected(bytes), first_try: Instant::now() });
        st.injected += 1;
    }
    let mut scan_read: Vec<Option<Instant>> = Vec::new();
    let start = Instant::now();
    let mut stop = false;
    for (k, &frame) in frames.iter().enumerate() {
        let deadline = start + period * (k as u32 + 1);
        let read = Instant::now();
        match seq.read_scan(frame).map_err(anyhow::Error::from).and_then(|l| {
            let raw = std::fs::metadata(&seq.scans[frame]).map(|m| m.len()).unwrap_or(0);
            keyframe_of(&model, &l.cloud, args.bits, &device).map(|kf| (kf.0, raw)).map_err(anyhow::Error::from)
        }) {
            Ok((mut kf, raw_bytes)) => {
                kf.agent = args.agent;
                kf.seq = st.keyframe_frames.len() as u64;
                kf.stamp_ns = seq.times.as_ref().map_or(0, |t| (t[frame] * 1e9) as u64);
                let enc = kf.encoded();
                st.keyframe_frames.push(frame);
                st.raw_bytes_total += raw_bytes;
                scan_read.push(Some(read));
                pending.push_back(Pending { message: Message::Keyframe(kf.seq, enc), first_try: Instant::now() });
            }
            Err(e) => {
                tracing::warn!(frame, error = %e, "no keyframe for this scan");
                *st.skipped.entry(e.to_string().split(':').next().unwrap_or("error").to_owned()).or_default() += 1;
            }
        }
        stop |= flush(&mut link, &mut pending, &mut st, args.send_timeout);
        stop |= listen_until(&mut link, deadline, &scan_read, &mut st);
        if stop {
            tracing::info!("stop requested");
            break;
        }
    }
    let end = Instant::now() + Duration::from_secs_f64(args.linger);
    while !stop && (!pending.is_empty() || Instant::now() < end) {
        stop |= flush(&mut link, &mut pending, &mut st, args.send_timeout);
        stop |= listen_until(&mut link, (Instant::now() + Duration::from_millis(100)).min(end), &scan_read, &mut st);
        if pending.is_empty() && Instant::now() >= end {
            break;
        }
    }
    st.unsent = pending.len() as u64;
    st.usage = findernet::procstats::self_usage();
    tracing::info!(published = st.published, replies = st.replies.len(), unsent = st.unsent, "agent done");
    if let Some(p) = &args.stats {
        std::fs::write(p, serde_json::to_string_pretty(&st)?).with_context(|| p.display().to_string())?;
    }
    Ok(())
}

/// Send waiting keyframes in order; a keyframe nobody receives stays queued (and is given up
/// after `timeout` seconds, counted as unsent). True when a stop was requested.
fn flush(link: &mut IpcAgent, pending: &mut VecDeque<Pending>, st: &mut AgentStats, timeout: f64) -> bool {
    while let Some(p) = pending.front() {
        let sent = match &p.message {
            Message::Keyframe(_, enc) => link.send_keyframe(enc.len(), &mut |out| enc.write_to(out)),
            Message::Injected(bytes) => link.send_keyframe(bytes.len(), &mut |out| out.copy_from_slice(bytes)),
        };
        match sent {
            Ok(()) => {
                if let Message::Keyframe(_, enc) = &p.message {
                    st.published += 1;
                    st.bytes_total += enc.len() as u64;
                }
                pending.pop_front();
            }
            Err(LinkError::NoReceiver(_)) if p.first_try.elapsed().as_secs_f64() < timeout => return false,
            Err(LinkError::Stopped) => return true,
            Err(e) => {
                let seq = match &p.message {
                    Message::Keyframe(seq, _) => Some(*seq),
                    Message::Injected(_) => None,
                };
                tracing::error!(?seq, error = %e, "message given up");
                st.unsent += 1;
                pending.pop_front();
            }
        }
    }
    false
}

/// Receive replies until `deadline`; true when a stop was requested.
fn listen_until(link: &mut IpcAgent, deadline: Instant, scan_read: &[Option<Instant>], st: &mut AgentStats) -> bool {
    loop {
        let now = Instant::now();
        if now >= deadline {
            return false;
        }
        let mut got = Vec::new();
        match link.receive_replies(deadline - now, &mut |m| got.push(m.to_vec())) {
            Ok(_) => {}
            Err(LinkError::Stopped) => return true,
            Err(e) => {
                tracing::warn!(error = %e, "receiving replies failed");
                return false;
            }
        }
        for bytes in got {
            match LoopReply::decode(&bytes) {
                Ok(r) => {
                    let latency = (r.query.agent == st.agent)
                        .then(|| scan_read.get(r.query.seq as usize).copied().flatten())
                        .flatten()
                        .map(|t| t.elapsed().as_secs_f64() * 1e3);
                    tracing::info!(query = ?r.query, matched = ?r.matched, latency_ms = ?latency, "loop reply");
                    st.replies.push(ReplyRecord::of(&r, latency));
                }
                Err(e) => {
                    tracing::warn!(error = %e, "bad loop reply");
                    st.bad_replies += 1;
                }
            }
        }
    }
}
