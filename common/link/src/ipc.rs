//! The link over iceoryx2 shared memory (one machine).
//!
//! Services, all under a per-run prefix so parallel runs never see each other:
//! - `findernet/keyframes`: publish-subscribe of byte slices, one publisher per agent, the
//!   broker subscribes; `findernet/keyframes/ready`: the event agents raise after a send.
//! - `findernet/replies/<agent>` and `.../ready`: the broker's replies to one agent.
//!
//! Up to [`MAX_BROKERS`] brokers (the shards of one place database) may subscribe to the
//! keyframes and publish to each agent's replies: every shard sees every keyframe.
//!
//! Keyframe queues never overwrite (safe overflow off): a publisher whose subscriber's queue
//! is full waits until there is room. A send that reaches no subscriber is reported as
//! [`LinkError::NoReceiver`] so the agent can keep the keyframe and retry. Dead nodes of
//! earlier runs under the same prefix are cleaned up when a node starts.

use std::collections::HashMap;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use super::stop::StopFlag;
use super::{AgentLink, BrokerLink, DEFAULT_MAX_MESSAGE, LinkError, MAX_BATCH, Traffic};

/// Sizes and names of the shared-memory link.
#[derive(Clone, Debug, PartialEq)]
pub struct IpcSettings {
    /// Prefix of every shared-memory name: runs with different prefixes are isolated.
    pub prefix: String,
    /// Most agents that may publish keyframes at once.
    pub max_agents: usize,
    /// Messages a subscriber queue holds before its publisher waits.
    pub queue: usize,
    /// Largest message (bytes); [`DEFAULT_MAX_MESSAGE`] by default.
    pub max_message: usize,
}

impl Default for IpcSettings {
    fn default() -> Self {
        Self { prefix: "findernet_".into(), max_agents: 64, queue: 64, max_message: DEFAULT_MAX_MESSAGE }
    }
}

/// Most broker processes (shards) on one machine's keyframe service: each is a subscriber
/// of the keyframes and a publisher of every agent's replies. Every participant opens the
/// services with these limits.
pub const MAX_BROKERS: usize = 4;

const KEYFRAMES: &str = "findernet/keyframes";
const KEYFRAMES_READY: &str = "findernet/keyframes/ready";

fn replies(agent: u32) -> String {
    format!("findernet/replies/{agent}")
}

fn replies_ready(agent: u32) -> String {
    format!("findernet/replies/{agent}/ready")
}

/// Publishers and subscribers of the keyframe service: every agent, every shard.
fn keyframe_limits(s: &IpcSettings) -> (usize, usize) {
    (s.max_agents, MAX_BROKERS)
}

/// Publishers and subscribers of an agent's replies: every shard, the agent.
const REPLY_LIMITS: (usize, usize) = (MAX_BROKERS, 2);

fn setup(what: &str) -> impl Fn(&dyn std::fmt::Display) -> LinkError + '_ {
    move |e| LinkError::Setup(format!("{what}: {e}"))
}

fn service_name(name: &str) -> Result<ServiceName, LinkError> {
    ServiceName::new(name).map_err(|e| setup(name)(&e))
}

/// A node under the settings' prefix, after cleaning up the remains of dead nodes.
fn node(settings: &IpcSettings, name: &str) -> Result<Node<ipc::Service>, LinkError> {
    let mut cfg = Config::default();
    cfg.global.prefix = FileName::new(settings.prefix.as_bytes()).map_err(|e| setup("prefix")(&e))?;
    let node = NodeBuilder::new()
        .name(&NodeName::new(name).map_err(|e| setup("node name")(&e))?)
        .config(&cfg)
        .create::<ipc::Service>()
        .map_err(|e| setup("node")(&e))?;
    let cleaned = node.try_cleanup_dead_nodes();
    if cleaned.cleanups > 0 || cleaned.failed_cleanups > 0 {
        tracing::info!(cleaned = cleaned.cleanups, failed = cleaned.failed_cleanups, "dead iceoryx2 nodes cleaned up");
    }
    Ok(node)
}

type BytesPublisher = Publisher<ipc::Service, [u8], ()>;
type BytesSubscriber = Subscriber<ipc::Service, [u8], ()>;

/// One byte-message channel: its publish-subscribe service and ready event, opened or
/// created with the same limits by every participant.
struct Channel {
    data: iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [u8], ()>,
    ready: iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
}

impl Channel {
    fn open(
        node: &Node<ipc::Service>,
        (name, ready): (&str, &str),
        (publishers, subscribers): (usize, usize),
        s: &IpcSettings,
    ) -> Result<Self, LinkError> {
        let nodes = publishers + subscribers + 2;
        let data = node
            .service_builder(&service_name(name)?)
            .publish_subscribe::<[u8]>()
            .max_publishers(publishers)
            .max_subscribers(subscribers)
            .max_nodes(nodes)
            .subscriber_max_buffer_size(s.queue)
            .subscriber_max_borrowed_samples(2)
            .history_size(0)
            .enable_safe_overflow(false)
            .open_or_create()
            .map_err(|e| setup(name)(&e))?;
        let ready = node
            .service_builder(&service_name(ready)?)
            .event()
            .max_notifiers(publishers + 2)
            .max_listeners(subscribers)
            .max_nodes(nodes)
            .open_or_create()
            .map_err(|e| setup(ready)(&e))?;
        Ok(Self { data, ready })
    }

    fn publisher(&self, s: &IpcSettings, block: bool) -> Result<(BytesPublisher, Notifier<ipc::Service>), LinkError> {
        let strategy =
            if block { BackpressureStrategy::RetryUntilDelivered } else { BackpressureStrategy::DiscardData };
        let publisher = self
            .data
            .publisher_builder()
            .initial_max_slice_len(4096.min(s.max_message))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .backpressure_strategy(strategy)
            .create()
            .map_err(|e| setup("publisher")(&e))?;
        let notifier = self.ready.notifier_builder().create().map_err(|e| setup("notifier")(&e))?;
        Ok((publisher, notifier))
    }

    fn subscriber(&self, s: &IpcSettings) -> Result<(BytesSubscriber, Listener<ipc::Service>), LinkError> {
        let sub = self.data.subscriber_builder().buffer_size(s.queue).create().map_err(|e| setup("subscriber")(&e))?;
        let listener = self.ready.listener_builder().create().map_err(|e| setup("listener")(&e))?;
        Ok((sub, listener))
    }
}

/// Write a message of `len` bytes in place into a loaned sample and send it; the number of
/// subscribers it reached.
fn publish(
    publisher: &BytesPublisher,
    notifier: &Notifier<ipc::Service>,
    max: usize,
    len: usize,
    write: &mut dyn FnMut(&mut [u8]),
) -> Result<usize, LinkError> {
    if len > max {
        return Err(LinkError::TooLarge { len, max });
    }
    let mut sample = publisher.loan_slice(len).map_err(|e| LinkError::Send(format!("loan: {e}")))?;
    write(sample.payload_mut());
    let reached = sample.send().map_err(|e| LinkError::Send(e.to_string()))?;
    if reached > 0 {
        notifier.notify().map_err(|e| LinkError::Send(format!("notify: {e}")))?;
    }
    Ok(reached)
}

/// Hand every waiting sample to `on_message`; if none waits, block on the ready event up to
/// `timeout`, then drain again.
fn drain(
    stop: &mut StopFlag,
    sub: &BytesSubscriber,
    listener: &Listener<ipc::Service>,
    timeout: Duration,
    traffic: &mut Traffic,
    on_message: &mut dyn FnMut(&[u8]),
) -> Result<usize, LinkError> {
    if stop.requested() {
        return Err(LinkError::Stopped);
    }
    let mut n = take_all(sub, traffic, on_message)?;
    if n == 0 && timeout.is_zero() {
        // No wait at all (a timed wait of zero would block without end).
        waited(stop, listener.try_wait(|_| {}))?;
    } else if n == 0 {
        // A wait shorter than a millisecond would be rounded down to zero.
        let timeout = timeout.max(Duration::from_millis(1));
        waited(stop, listener.timed_wait(|_| {}, timeout))?;
        n = take_all(sub, traffic, on_message)?;
    } else {
        // Consume the events of the samples just taken, or the next wait returns at once.
        waited(stop, listener.try_wait(|_| {}))?;
    }
    Ok(n)
}

/// The end of a wait: a signal that ended it is a stop when a stop was requested, and
/// nothing otherwise (SIGCONT, SIGTSTP, ... also end waits); anything else failed.
fn waited(
    stop: &mut StopFlag,
    result: Result<u64, iceoryx2::port::listener::ListenerWaitError>,
) -> Result<(), LinkError> {
    use iceoryx2::port::listener::ListenerWaitError;
    match result {
        Ok(_) => Ok(()),
        Err(ListenerWaitError::InterruptSignal) if stop.interrupted() => Err(LinkError::Stopped),
        Err(ListenerWaitError::InterruptSignal) => Ok(()),
        Err(e) => Err(LinkError::Receive(format!("wait: {e}"))),
    }
}

fn take_all(
    sub: &BytesSubscriber,
    traffic: &mut Traffic,
    on_message: &mut dyn FnMut(&[u8]),
) -> Result<usize, LinkError> {
    let mut n = 0;
    while n < MAX_BATCH
        && let Some(sample) = sub.receive().map_err(|e| LinkError::Receive(e.to_string()))?
    {
        traffic.received(sample.payload().len());
        on_message(sample.payload());
        n += 1;
    }
    Ok(n)
}

/// What both ends hold: the node, the settings, the stop request and the traffic counters.
struct End {
    stop: StopFlag,
    traffic: Traffic,
    node: Node<ipc::Service>,
    settings: IpcSettings,
}

impl End {
    fn open(settings: &IpcSettings, name: &str) -> Result<Self, LinkError> {
        let node = node(settings, name)?;
        Ok(Self { stop: StopFlag::new(), traffic: Traffic::default(), node, settings: settings.clone() })
    }

    /// Publish `len` bytes written by `write` on `service`; no subscriber is an error.
    fn publish(
        &mut self,
        (publisher, notifier): (&BytesPublisher, &Notifier<ipc::Service>),
        service: &str,
        len: usize,
        write: &mut dyn FnMut(&mut [u8]),
    ) -> Result<(), LinkError> {
        match publish(publisher, notifier, self.settings.max_message, len, write)? {
            0 => Err(LinkError::NoReceiver(service.into())),
            _ => {
                self.traffic.sent(len);
                Ok(())
            }
        }
    }

    /// Hand over what `subscriber` holds, waiting up to `timeout` for the first message.
    fn drain(
        &mut self,
        subscriber: &BytesSubscriber,
        ready: &Listener<ipc::Service>,
        timeout: Duration,
        on_message: &mut dyn FnMut(&[u8]),
    ) -> Result<usize, LinkError> {
        drain(&mut self.stop, subscriber, ready, timeout, &mut self.traffic, on_message)
    }
}

/// An agent's end of the shared-memory link.
pub struct IpcAgent {
    end: End,
    keyframes: BytesPublisher,
    keyframes_ready: Notifier<ipc::Service>,
    replies: BytesSubscriber,
    replies_ready: Listener<ipc::Service>,
}

impl IpcAgent {
    /// Connect agent `agent`: its keyframe publisher and its reply subscriber.
    pub fn connect(agent: u32, settings: &IpcSettings) -> Result<Self, LinkError> {
        let end = End::open(settings, &format!("findernet-agent-{agent}"))?;
        let kf = Channel::open(&end.node, (KEYFRAMES, KEYFRAMES_READY), keyframe_limits(settings), settings)?;
        let (keyframes, keyframes_ready) = kf.publisher(settings, true)?;
        let rp = Channel::open(&end.node, (&replies(agent), &replies_ready(agent)), REPLY_LIMITS, settings)?;
        let (replies, replies_ready) = rp.subscriber(settings)?;
        Ok(Self { end, keyframes, keyframes_ready, replies, replies_ready })
    }
}

impl AgentLink for IpcAgent {
    fn send_keyframe(&mut self, len: usize, write: &mut dyn FnMut(&mut [u8])) -> Result<(), LinkError> {
        self.end.publish((&self.keyframes, &self.keyframes_ready), KEYFRAMES, len, write)
    }

    fn receive_replies(&mut self, timeout: Duration, on_reply: &mut dyn FnMut(&[u8])) -> Result<usize, LinkError> {
        self.end.drain(&self.replies, &self.replies_ready, timeout, on_reply)
    }

    fn traffic(&self) -> Traffic {
        self.end.traffic
    }
}

/// The broker's end of the shared-memory link.
pub struct IpcBroker {
    end: End,
    keyframes: BytesSubscriber,
    keyframes_ready: Listener<ipc::Service>,
    replies: HashMap<u32, (BytesPublisher, Notifier<ipc::Service>)>,
}

impl IpcBroker {
    /// Open the keyframe service as its subscriber (reply publishers open on first use).
    pub fn connect(settings: &IpcSettings) -> Result<Self, LinkError> {
        let end = End::open(settings, "findernet-broker")?;
        let kf = Channel::open(&end.node, (KEYFRAMES, KEYFRAMES_READY), keyframe_limits(settings), settings)?;
        let (keyframes, keyframes_ready) = kf.subscriber(settings)?;
        Ok(Self { end, keyframes, keyframes_ready, replies: HashMap::new() })
    }

    /// Remove what dead nodes of this prefix left in the services (a killed shard's
    /// subscriber queue, which would otherwise fill and hold the agents' sends); how many
    /// were cleaned up.
    pub fn cleanup_dead_nodes(&self) -> u64 {
        let cleaned = self.end.node.try_cleanup_dead_nodes();
        if cleaned.cleanups > 0 {
            tracing::info!(cleaned = cleaned.cleanups, "dead iceoryx2 nodes cleaned up");
        }
        cleaned.cleanups
    }
}

impl BrokerLink for IpcBroker {
    fn receive_keyframes(&mut self, timeout: Duration, on_keyframe: &mut dyn FnMut(&[u8])) -> Result<usize, LinkError> {
        self.end.drain(&self.keyframes, &self.keyframes_ready, timeout, on_keyframe)
    }

    fn send_reply(&mut self, agent: u32, bytes: &[u8]) -> Result<(), LinkError> {
        if !self.replies.contains_key(&agent) {
            let s = &self.end.settings;
            let ch = Channel::open(&self.end.node, (&replies(agent), &replies_ready(agent)), REPLY_LIMITS, s)?;
            // A reply never blocks the broker: an agent that stopped reading loses its own.
            self.replies.insert(agent, ch.publisher(s, false)?);
        }
        let (publisher, notifier) = &self.replies[&agent];
        self.end.publish((publisher, notifier), &replies(agent), bytes.len(), &mut |out| out.copy_from_slice(bytes))
    }

    fn traffic(&self) -> Vec<(&'static str, Traffic)> {
        vec![("iceoryx2", self.end.traffic)]
    }

    fn maintain(&mut self) {
        self.cleanup_dead_nodes();
    }
}

#[cfg(test)]
mod tests;
