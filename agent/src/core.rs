//! The agent's state machine: make keyframes on a schedule, send what is due, resend what
//! the broker has not acknowledged in time, take acknowledgements and loop replies, and keep
//! the ledger (the journal) of every keyframe. What it touches outside is injected (where
//! keyframes come from, the link and the clock), so unit tests run it without processes.

use std::collections::{BTreeMap, BTreeSet, HashSet, VecDeque};
use std::time::{Duration, Instant};

use findernet::codec::reply::KeyframeId;
use findernet::codec::seal::{AgentKey, Direction, SEAL_BYTES};
use findernet::codec::{AckStatus, BrokerMessage, EncodedKeyframe};
use findernet_link::{AgentLink, LinkError};

use crate::journal::{Journal, JournalState};
use crate::outbox::Outbox;
use crate::stats::{AgentStats, ReplyRecord};

/// The time the agent runs on.
pub trait Clock {
    /// Now.
    fn now(&self) -> Instant;
}

/// The machine's monotonic clock.
#[derive(Clone, Copy, Debug, Default)]
pub struct SystemClock;

impl Clock for SystemClock {
    fn now(&self) -> Instant {
        Instant::now()
    }
}

/// Where an agent's keyframes come from, by sequence number.
pub trait KeyframeSource {
    /// Whether sequence number `seq` is on the schedule (false past its end).
    fn scheduled(&self, seq: u64) -> bool;

    /// Make keyframe `seq`: its message and the size of its raw scan in bytes, or the
    /// one-word reason there is none (`no_ground_plane`, `truncated`, ...).
    fn make(&mut self, seq: u64) -> Result<(EncodedKeyframe, u64), &'static str>;
}

/// The stop request (SIGINT, SIGTERM) seen by the link.
#[derive(Debug, PartialEq, Eq)]
pub struct Stopped;

/// How an agent behaves.
#[derive(Clone, Debug)]
pub struct AgentSettings {
    /// This agent's number.
    pub id: u32,
    /// Sign keyframes with this key and accept only replies the broker signed with it.
    pub key: Option<AgentKey>,
    /// Most keyframes waiting for acknowledgement; beyond it scans are skipped (`backlog`).
    pub max_outstanding: usize,
    /// Resend a keyframe not acknowledged within this time.
    pub ack_timeout: Duration,
}

/// How long a run goes on.
#[derive(Clone, Copy, Debug)]
pub struct RunPlan {
    /// Stop making keyframes at this time (or at the end of the schedule).
    pub end: Option<Instant>,
    /// One keyframe per period.
    pub period: Duration,
    /// Make the first keyframe at this time, listening until then (none: at once).
    pub first: Option<Instant>,
    /// After the last keyframe, wait up to this long for every acknowledgement.
    pub drain: Duration,
    /// Then keep listening for loop replies this long.
    pub linger: Duration,
}

/// One running agent.
pub struct Agent<S, C> {
    settings: AgentSettings,
    source: S,
    clock: C,
    link: Box<dyn AgentLink>,
    journal: Journal,
    outbox: Outbox,
    /// Every keyframe delivered at least once, by any incarnation.
    published: BTreeSet<u64>,
    /// Keyframes an earlier incarnation made and never saw acknowledged (no latency is
    /// measured for them).
    inherited: BTreeSet<u64>,
    /// When this incarnation made its recent keyframes (for the reply latency).
    made_at: BTreeMap<u64, Instant>,
    /// Loops already received, by query and match (a replayed reply adds nothing).
    loops_seen: HashSet<(KeyframeId, KeyframeId)>,
    injected: VecDeque<Vec<u8>>,
    next: u64,
    stats: AgentStats,
}

impl<S: KeyframeSource, C: Clock> Agent<S, C> {
    /// An agent that goes on from `earlier` (its journal so far): the keyframes made and not
    /// acknowledged are made again and sent first (the pipeline is deterministic, so they
    /// are the same bytes), and new ones start after every number the journal names.
    /// `injected` messages are sent as they are before anything else.
    pub fn new(
        settings: AgentSettings,
        source: S,
        link: Box<dyn AgentLink>,
        clock: C,
        journal: Journal,
        earlier: &JournalState,
        injected: Vec<Vec<u8>>,
    ) -> Self {
        let stats = AgentStats { agent: settings.id, injected: injected.len() as u64, ..AgentStats::default() };
        let mut agent = Self {
            outbox: Outbox::new(settings.ack_timeout),
            settings,
            source,
            clock,
            link,
            journal,
            published: earlier.published.keys().copied().collect(),
            inherited: earlier.unacknowledged(),
            made_at: BTreeMap::new(),
            loops_seen: HashSet::new(),
            injected: injected.into(),
            next: earlier.next_seq(),
            stats,
        };
        if !agent.inherited.is_empty() {
            tracing::info!(resend = agent.inherited.len(), bad_journal_lines = earlier.bad_lines, "resuming");
        }
        for seq in agent.inherited.clone() {
            agent.make(seq);
        }
        agent
    }

    /// The next sequence number to be made.
    pub fn next_seq(&self) -> u64 {
        self.next
    }

    /// Keyframes made and not yet acknowledged.
    pub fn unacknowledged(&self) -> usize {
        self.outbox.len()
    }

    /// The keyframe source.
    pub fn source(&self) -> &S {
        &self.source
    }

    /// Run the schedule: one keyframe per period until the plan's end or the schedule's,
    /// listening in between; then wait for the acknowledgements and linger for replies.
    pub fn run(&mut self, plan: &RunPlan) -> Result<(), Stopped> {
        let paced = match plan.first {
            Some(first) => {
                self.listen_until(first)?;
                first
            }
            None => self.clock.now(),
        };
        let mut k = 0u32;
        while plan.end.is_none_or(|e| self.clock.now() < e) && self.source.scheduled(self.next) {
            self.make_next();
            k += 1;
            self.listen_until(paced + plan.period * k)?;
        }
        // Everything made must be acknowledged before the agent goes.
        let drain = self.clock.now() + plan.drain;
        while !self.outbox.is_empty() && self.clock.now() < drain {
            self.listen_until((self.clock.now() + Duration::from_millis(100)).min(drain))?;
        }
        self.listen_until(self.clock.now() + plan.linger)
    }

    /// Make the next keyframe of the schedule, or skip it when too many wait (`backlog`).
    pub fn make_next(&mut self) {
        let seq = self.next;
        self.next += 1;
        if self.outbox.len() >= self.settings.max_outstanding.max(1) {
            self.skip(seq, "backlog");
        } else {
            self.make(seq);
        }
    }

    /// The exit counters: what the link carried and what is still waiting.
    pub fn finish(self) -> AgentStats {
        let mut st = self.stats;
        st.traffic = self.link.traffic();
        st.unacknowledged = self.outbox.len() as u64;
        st.never_sent = self.outbox.never_sent() as u64;
        st
    }

    /// Make keyframe `seq` and put it in the outbox, or skip it with the reason.
    fn make(&mut self, seq: u64) {
        let now = self.clock.now();
        match self.source.make(seq) {
            Ok((message, raw_bytes)) => {
                self.stats.made += 1;
                self.stats.raw_bytes_total += raw_bytes;
                self.outbox.push(seq, message, now);
                self.made_at.insert(seq, now);
                while self.made_at.len() > 1024 {
                    self.made_at.pop_first();
                }
                record(self.journal.made(seq));
            }
            Err(reason) => self.skip(seq, reason),
        }
    }

    fn skip(&mut self, seq: u64, reason: &str) {
        *self.stats.skipped.entry(reason.to_owned()).or_default() += 1;
        record(self.journal.skipped(seq, reason));
    }

    /// Send what is due: injected messages, then keyframes never sent or not acknowledged
    /// in time, oldest first. A keyframe nobody receives stays for the next try.
    pub fn flush(&mut self) -> Result<(), Stopped> {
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
        let now = self.clock.now();
        for seq in self.outbox.due(now) {
            let message = &self.outbox.get(seq).expect("due keyframes wait").message;
            let key = self.settings.key.as_ref();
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
                        record(self.journal.published(seq));
                    } else {
                        self.stats.resent += 1;
                    }
                }
                Err(LinkError::Stopped) => return Err(Stopped),
                Err(LinkError::NoReceiver(_)) => return Ok(()),
                Err(e) => {
                    // Kept in the outbox: tried again after the acknowledgement timeout.
                    tracing::warn!(seq, error = %e, "keyframe not sent");
                    self.outbox.attempted(seq, now);
                }
            }
        }
        Ok(())
    }

    /// Receive acknowledgements and replies until `deadline`, sending what falls due.
    pub fn listen_until(&mut self, deadline: Instant) -> Result<(), Stopped> {
        loop {
            self.flush()?;
            let now = self.clock.now();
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
        let bytes = match &self.settings.key {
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
            Ok(BrokerMessage::Ack(a)) if a.keyframe.agent == self.settings.id => self.on_ack(a.keyframe.seq, a.status),
            Ok(BrokerMessage::Ack(a)) => tracing::warn!(agent = a.keyframe.agent, "acknowledgement for another agent"),
            Ok(BrokerMessage::Loop(r)) if !self.loops_seen.insert((r.query, r.matched)) => {
                self.stats.duplicate_replies += 1;
                tracing::debug!(query = ?r.query, matched = ?r.matched, "loop reply already received");
            }
            Ok(BrokerMessage::Loop(r)) => {
                let now = self.clock.now();
                let latency = (r.query.agent == self.settings.id)
                    .then(|| self.made_at.get(&r.query.seq))
                    .flatten()
                    .filter(|_| !self.inherited.contains(&r.query.seq))
                    .map(|&t| now.duration_since(t).as_secs_f64() * 1e3);
                tracing::info!(query = ?r.query, matched = ?r.matched, latency_ms = ?latency, "loop reply");
                self.stats.replies.push(ReplyRecord::of(&r, latency));
            }
            Ok(BrokerMessage::Pose(u)) if u.keyframe.agent == self.settings.id => {
                self.stats.pose_updates += 1;
                if self.stats.latest_pose.as_ref().is_none_or(|p| p.optimisation <= u.optimisation) {
                    tracing::debug!(seq = u.keyframe.seq, reference = u.reference, "pose update");
                    self.stats.latest_pose = Some(crate::stats::PoseRecord::of(&u));
                }
            }
            Ok(BrokerMessage::Pose(u)) => tracing::warn!(agent = u.keyframe.agent, "pose update for another agent"),
            Err(e) => self.bad_reply(&format!("does not decode: {e}")),
        }
    }

    fn on_ack(&mut self, seq: u64, status: AckStatus) {
        let Some(out) = self.outbox.acknowledge(seq) else { return };
        let now = self.clock.now();
        let latency = (!self.inherited.contains(&seq)).then(|| now.duration_since(out.made).as_secs_f64() * 1e3);
        *self.stats.acknowledged.entry(status.name().to_owned()).or_default() += 1;
        if let Some(l) = latency {
            self.stats.ack_latency_ms.push(l);
        }
        if status == AckStatus::Refused {
            tracing::warn!(seq, "the broker refused a keyframe");
        }
        record(self.journal.acked(seq, status, latency));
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

/// Log a journal line that could not be written (the agent goes on: the keyframe itself is
/// still in the outbox and counted).
fn record(written: std::io::Result<()>) {
    if let Err(e) = written {
        tracing::error!(error = %e, "journal not written");
    }
}

#[cfg(test)]
mod tests;
