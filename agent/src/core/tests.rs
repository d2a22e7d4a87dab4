use std::cell::{Cell, RefCell};
use std::collections::HashSet;
use std::rc::Rc;

use findernet::codec::{Ack, Keyframe, QuantisedLatent};
use findernet_link::Traffic;

use super::*;

/// A clock that moves only when the link waits.
#[derive(Clone)]
struct FakeClock(Rc<Cell<Instant>>);

impl Clock for FakeClock {
    fn now(&self) -> Instant {
        self.0.get()
    }
}

/// What the fake broker does with the keyframes it is sent.
#[derive(Default)]
struct FakeBroker {
    /// No broker is there: every send fails with "no receiver".
    offline: bool,
    /// Deliveries of these keyframes are lost once each (the broker dies before its commit).
    lose_once: HashSet<u64>,
    /// After this many deliveries the link reports a stop request.
    stop_after: Option<usize>,
    /// Every delivered keyframe, in order.
    delivered: Vec<u64>,
    /// The clock's time at each delivery.
    delivered_at: Vec<Instant>,
    /// Acknowledgements on their way to the agent.
    pending: Vec<Vec<u8>>,
}

/// An agent link to the fake broker; waiting for replies advances the clock.
struct FakeLink {
    clock: FakeClock,
    broker: Rc<RefCell<FakeBroker>>,
}

impl AgentLink for FakeLink {
    fn send_keyframe(&mut self, len: usize, write: &mut dyn FnMut(&mut [u8])) -> Result<(), LinkError> {
        let mut b = self.broker.borrow_mut();
        if b.stop_after.is_some_and(|n| b.delivered.len() >= n) {
            return Err(LinkError::Stopped);
        }
        if b.offline {
            return Err(LinkError::NoReceiver("the fake broker".into()));
        }
        let mut bytes = vec![0; len];
        write(&mut bytes);
        let kf = Keyframe::decode(&bytes).expect("the agent sends keyframes");
        b.delivered.push(kf.seq);
        b.delivered_at.push(self.clock.now());
        if !b.lose_once.remove(&kf.seq) {
            let id = KeyframeId { agent: kf.agent, seq: kf.seq };
            b.pending.push(Ack { keyframe: id, status: AckStatus::Stored }.encode());
        }
        Ok(())
    }

    fn receive_replies(&mut self, timeout: Duration, on_reply: &mut dyn FnMut(&[u8])) -> Result<usize, LinkError> {
        let pending = std::mem::take(&mut self.broker.borrow_mut().pending);
        if pending.is_empty() {
            self.clock.0.set(self.clock.0.get() + timeout);
        }
        pending.iter().for_each(|m| on_reply(m));
        Ok(pending.len())
    }

    fn traffic(&self) -> Traffic {
        Traffic::default()
    }
}

/// Keyframes `0..limit`; the scans of `bad` give none.
struct TestScans {
    limit: u64,
    bad: HashSet<u64>,
}

impl KeyframeSource for TestScans {
    fn scheduled(&self, seq: u64) -> bool {
        seq < self.limit
    }

    fn make(&mut self, seq: u64) -> Result<(EncodedKeyframe, u64), &'static str> {
        if self.bad.contains(&seq) {
            return Err("no_ground_plane");
        }
        let latent = QuantisedLatent::quantise(&[0.5; 4], [1, 2, 2]);
        let kf = Keyframe { agent: 1, seq, ..Keyframe::of_latent(latent) };
        Ok((kf.encoded(), 100))
    }
}

struct Rig {
    broker: Rc<RefCell<FakeBroker>>,
    clock: FakeClock,
    dir: tempfile::TempDir,
}

impl Rig {
    fn new(broker: FakeBroker) -> Self {
        Self {
            broker: Rc::new(RefCell::new(broker)),
            clock: FakeClock(Rc::new(Cell::new(Instant::now()))),
            dir: tempfile::tempdir().unwrap(),
        }
    }

    fn journal_path(&self) -> std::path::PathBuf {
        self.dir.path().join("agent.journal")
    }

    /// An agent of `limit` keyframes going on from the journal, as a started process does.
    fn agent(&self, limit: u64, max_outstanding: usize) -> Agent<TestScans, FakeClock> {
        let earlier = JournalState::read(&self.journal_path()).unwrap();
        let journal = Journal::open(Some(&self.journal_path()), earlier.torn).unwrap();
        let settings = AgentSettings { id: 1, key: None, max_outstanding, ack_timeout: Duration::from_secs(2) };
        let link = FakeLink { clock: self.clock.clone(), broker: self.broker.clone() };
        let source = TestScans { limit, bad: HashSet::new() };
        Agent::new(settings, source, Box::new(link), self.clock.clone(), journal, &earlier, Vec::new())
    }

    fn ledger(&self) -> JournalState {
        JournalState::read(&self.journal_path()).unwrap()
    }
}

fn plan(drain_s: u64) -> RunPlan {
    RunPlan {
        end: None,
        period: Duration::from_millis(500),
        first: None,
        drain: Duration::from_secs(drain_s),
        linger: Duration::ZERO,
    }
}

/// A delivery the broker loses is resent after the acknowledgement timeout, so every
/// keyframe ends acknowledged, and the ledger says so.
#[test]
fn a_lost_delivery_is_resent_until_acknowledged() {
    let rig = Rig::new(FakeBroker { lose_once: [2].into(), ..FakeBroker::default() });
    let mut agent = rig.agent(5, 64);
    agent.run(&plan(30)).unwrap();
    let st = agent.finish();
    assert_eq!(rig.broker.borrow().delivered, vec![0, 1, 2, 3, 4, 2], "keyframe 2 resent once, after the others");
    assert_eq!((st.made, st.published, st.resent, st.unacknowledged), (5, 5, 1, 0));
    assert_eq!(st.acknowledged["stored"], 5);
    let ledger = rig.ledger();
    assert!((0..5).all(|s| ledger.state(s) == Some("acked")), "{ledger:?}");
    assert!(ledger.unacknowledged().is_empty());
}

/// A plan with a first keyframe time waits for it, listening, and paces the rest from it,
/// not from when the run began (what spreads agents' clocks over the period).
#[test]
fn the_first_keyframe_waits_for_the_plans_time() {
    let rig = Rig::new(FakeBroker::default());
    let mut agent = rig.agent(3, 64);
    let t0 = rig.clock.now();
    agent.run(&RunPlan { first: Some(t0 + Duration::from_millis(300)), ..plan(30) }).unwrap();
    let after: Vec<u128> = rig.broker.borrow().delivered_at.iter().map(|t| (*t - t0).as_millis()).collect();
    assert_eq!(after, [300, 800, 1300]);
}

/// With nobody receiving, keyframes stay in the outbox as made and never sent, and the
/// numbers beyond the outbox's limit are skipped for backlog, in the ledger as well.
#[test]
fn backlog_and_unsent_keyframes_are_in_the_ledger() {
    let rig = Rig::new(FakeBroker { offline: true, ..FakeBroker::default() });
    let mut agent = rig.agent(5, 2);
    agent.run(&plan(1)).unwrap();
    let st = agent.finish();
    assert_eq!((st.made, st.published, st.unacknowledged, st.never_sent), (2, 0, 2, 2));
    assert_eq!(st.skipped["backlog"], 3);
    let ledger = rig.ledger();
    let states: Vec<_> = (0..5).map(|s| ledger.state(s)).collect();
    assert_eq!(states, [Some("made"), Some("made"), Some("skipped"), Some("skipped"), Some("skipped")]);
    assert_eq!(ledger.skipped[&3], "backlog");
}

/// An agent killed holding keyframes it never sent: the next incarnation makes them again
/// and sends them first, then goes on after them; no number is used twice.
#[test]
fn a_restarted_agent_resends_what_it_made_and_never_sent() {
    let rig = Rig::new(FakeBroker { offline: true, ..FakeBroker::default() });
    let mut first = rig.agent(3, 64);
    first.run(&plan(1)).unwrap();
    assert_eq!(first.unacknowledged(), 3);
    drop(first); // killed: no exit statistics
    rig.broker.borrow_mut().offline = false;
    let mut second = rig.agent(5, 64);
    assert_eq!(second.next_seq(), 3);
    second.run(&plan(30)).unwrap();
    let st = second.finish();
    assert_eq!(rig.broker.borrow().delivered, vec![0, 1, 2, 3, 4]);
    assert_eq!((st.made, st.published, st.resent, st.unacknowledged), (5, 5, 0, 0));
    // No latency for the keyframes the first incarnation made.
    assert_eq!(st.ack_latency_ms.len(), 2);
    assert!(rig.ledger().unacknowledged().is_empty());
}

/// A stop request ends the run at once and keeps what was not acknowledged (for the next
/// incarnation); a scan without a keyframe is skipped with its reason.
#[test]
fn a_stop_keeps_the_unacknowledged_keyframes() {
    let rig = Rig::new(FakeBroker { stop_after: Some(2), ..FakeBroker::default() });
    let mut agent = rig.agent(10, 64);
    agent.source.bad.insert(1);
    assert_eq!(agent.run(&plan(30)), Err(Stopped));
    let next = agent.next_seq();
    let st = agent.finish();
    assert_eq!(st.skipped["no_ground_plane"], 1);
    assert_eq!(st.published, 2, "keyframes 0 and 2 delivered");
    assert_eq!(st.made, next - 1);
    assert_eq!(st.unacknowledged, st.made - st.acknowledged.values().sum::<u64>());
    let ledger = rig.ledger();
    assert_eq!(ledger.skipped[&1], "no_ground_plane");
    assert_eq!(ledger.unacknowledged().len() as u64, st.unacknowledged);
}
