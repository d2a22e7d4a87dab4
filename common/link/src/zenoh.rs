//! The link over zenoh (TCP between machines).
//!
//! The broker opens a zenoh router session listening on its endpoints (for example
//! `tcp/0.0.0.0:7447`); an agent opens a client session connected to the broker's endpoint.
//! Key expressions, under a per-run prefix:
//! - `<prefix>/keyframes`: every agent puts its keyframes here, the broker subscribes;
//! - `<prefix>/replies/<agent>`: the broker's replies to one agent.
//!
//! Keyframes travel reliably (TCP) with congestion control `Block`: a sender whose messages
//! the network cannot take waits instead of dropping them. A send while no broker subscribes
//! is [`LinkError::NoReceiver`]. Replies use `Drop`: the broker never waits for a slow
//! agent (which resends what is not acknowledged). zenoh authenticates nobody here: the
//! messages carry their own signatures (`findernet::codec::seal`), checked by the broker.
//! Received messages are bounded by the settings' largest message at zenoh's own receiver
//! (zenoh drops a larger one).

use std::collections::HashMap;
use std::time::{Duration, Instant};

use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::{Config, Session, Wait};

use super::stop::StopFlag;
use super::{AgentLink, BrokerLink, DEFAULT_MAX_MESSAGE, LinkError, MAX_BATCH, Traffic};

/// Where the zenoh link listens or connects, and its limits.
#[derive(Clone, Debug, PartialEq)]
pub struct ZenohSettings {
    /// The broker's endpoints to listen on, or the agent's to connect to (`tcp/host:port`).
    pub endpoints: Vec<String>,
    /// First part of every key expression: runs with different prefixes are isolated.
    pub prefix: String,
    /// Messages received and not yet handed over before zenoh's receiver waits.
    pub queue: usize,
    /// Largest message (bytes); [`DEFAULT_MAX_MESSAGE`] by default.
    pub max_message: usize,
    /// How long an agent tries to reach the broker at start (then the link fails).
    pub connect_timeout: Duration,
    /// Mutual TLS (endpoints `tls/host:port`): the swarm's CA and this side's certificate.
    pub tls: Option<TlsFiles>,
}

/// The PEM files of one side of a mutual-TLS link (`findernet keygen --tls`).
#[derive(Clone, Debug, PartialEq)]
pub struct TlsFiles {
    /// The swarm's CA certificate: the other side must hold a certificate it signed.
    pub ca: std::path::PathBuf,
    /// This side's certificate.
    pub certificate: std::path::PathBuf,
    /// This side's private key.
    pub key: std::path::PathBuf,
}

impl TlsFiles {
    /// The files of `name` (`broker`, `agent-3`) in a folder `findernet keygen --tls` wrote.
    pub fn in_dir(dir: &std::path::Path, name: &str) -> Self {
        Self {
            ca: dir.join("ca.pem"),
            certificate: dir.join(format!("{name}.pem")),
            key: dir.join(format!("{name}-key.pem")),
        }
    }

    fn check(&self) -> Result<(), LinkError> {
        for p in [&self.ca, &self.certificate, &self.key] {
            if !p.is_file() {
                return Err(LinkError::Setup(format!(
                    "TLS: {} not found (make it with findernet keygen --tls)",
                    p.display()
                )));
            }
        }
        Ok(())
    }
}

impl Default for ZenohSettings {
    fn default() -> Self {
        Self {
            endpoints: vec!["tcp/127.0.0.1:7447".into()],
            prefix: "findernet".into(),
            queue: 1024,
            max_message: DEFAULT_MAX_MESSAGE,
            connect_timeout: Duration::from_secs(30),
            tls: None,
        }
    }
}

fn setup(what: &str) -> impl Fn(&dyn std::fmt::Display) -> LinkError + '_ {
    move |e| LinkError::Setup(format!("{what}: {e}"))
}

/// A zenoh configuration: `mode` with these endpoints, no multicast scouting (the peers
/// are configured, not discovered), received messages bounded.
fn config(mode: &str, settings: &ZenohSettings) -> Result<Config, LinkError> {
    let endpoints = serde_json::to_string(&settings.endpoints).expect("strings serialise");
    let mut cfg = Config::default();
    let mut set = |key: &str, value: String| cfg.insert_json5(key, &value).map_err(|e| setup(key)(&e));
    set("mode", format!("{mode:?}"))?;
    set("scouting/multicast/enabled", "false".into())?;
    set("scouting/gossip/enabled", "false".into())?;
    // One fragmented message may take a few more bytes than its payload.
    set("transport/link/rx/max_message_size", (settings.max_message + 4096).to_string())?;
    if let Some(tls) = &settings.tls {
        tls.check()?;
        if let Some(e) = settings.endpoints.iter().find(|e| !e.starts_with("tls/")) {
            return Err(LinkError::Setup(format!("TLS: endpoint {e} is not a tls/host:port one")));
        }
        let file = |p: &std::path::Path| serde_json::to_string(&p.display().to_string()).expect("a string serialises");
        let side = if mode == "client" { "connect" } else { "listen" };
        set("transport/link/tls/root_ca_certificate", file(&tls.ca))?;
        set(&format!("transport/link/tls/{side}_certificate"), file(&tls.certificate))?;
        set(&format!("transport/link/tls/{side}_private_key"), file(&tls.key))?;
        set("transport/link/tls/enable_mtls", "true".into())?;
        set("transport/link/tls/verify_name_on_connect", "true".into())?;
    } else if let Some(e) = settings.endpoints.iter().find(|e| e.starts_with("tls/")) {
        return Err(LinkError::Setup(format!("endpoint {e} needs TLS files (--tls DIR)")));
    }
    if mode == "client" {
        set("connect/endpoints", endpoints)?;
        set("connect/timeout_ms", settings.connect_timeout.as_millis().to_string())?;
        // Reconnect quickly after the broker restarts (zenoh's default waits up to 4 s).
        set("connect/retry", "{period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2}".into())?;
    } else {
        set("listen/endpoints", endpoints)?;
    }
    Ok(cfg)
}

fn open(mode: &str, settings: &ZenohSettings) -> Result<Session, LinkError> {
    if settings.endpoints.is_empty() {
        return Err(LinkError::Setup("zenoh: no endpoint given".into()));
    }
    zenoh::open(config(mode, settings)?).wait().map_err(|e| setup("zenoh session")(&e))
}

fn keyframes_key(prefix: &str) -> String {
    format!("{prefix}/keyframes")
}

fn replies_key(prefix: &str, agent: u32) -> String {
    format!("{prefix}/replies/{agent}")
}

type Inbox = Subscriber<FifoChannelHandler<Sample>>;

/// Hand every sample waiting in `inbox` to `on_message`; if none waits, wait up to
/// `timeout` (in slices, so a stop request is seen) for the first.
fn drain(
    stop: &mut StopFlag,
    inbox: &Inbox,
    timeout: Duration,
    traffic: &mut Traffic,
    on_message: &mut dyn FnMut(&[u8]),
) -> Result<usize, LinkError> {
    let deadline = Instant::now() + timeout;
    let mut n = 0;
    loop {
        if stop.requested() {
            return Err(LinkError::Stopped);
        }
        let wait = deadline.saturating_duration_since(Instant::now()).min(Duration::from_millis(50));
        let first = if n == 0 && !wait.is_zero() { inbox.recv_timeout(wait) } else { inbox.try_recv() };
        match first.map_err(|e| LinkError::Receive(e.to_string()))? {
            Some(sample) => {
                let bytes = sample.payload().to_bytes();
                traffic.received(bytes.len());
                on_message(&bytes);
                n += 1;
            }
            None if n > 0 || Instant::now() >= deadline => return Ok(n),
            None => {}
        }
        if n >= MAX_BATCH {
            return Ok(n);
        }
    }
}

/// An agent's end of the zenoh link.
pub struct ZenohAgent {
    stop: StopFlag,
    max_message: usize,
    keyframes: Publisher<'static>,
    replies: Inbox,
    traffic: Traffic,
    // Dropped last: closing the session undeclares the publisher and subscriber.
    _session: Session,
}

impl ZenohAgent {
    /// Connect agent `agent` to the broker's endpoint: its keyframe publisher and its reply
    /// subscriber. Fails when the broker cannot be reached within the connect timeout.
    pub fn connect(agent: u32, settings: &ZenohSettings) -> Result<Self, LinkError> {
        let stop = StopFlag::new();
        let session = open("client", settings)?;
        let keyframes = session
            .declare_publisher(keyframes_key(&settings.prefix))
            .congestion_control(CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(|e| setup("keyframe publisher")(&e))?;
        let replies = session
            .declare_subscriber(replies_key(&settings.prefix, agent))
            .with(FifoChannel::new(settings.queue))
            .wait()
            .map_err(|e| setup("reply subscriber")(&e))?;
        Ok(Self {
            stop,
            max_message: settings.max_message,
            keyframes,
            replies,
            traffic: Traffic::default(),
            _session: session,
        })
    }
}

impl AgentLink for ZenohAgent {
    fn send_keyframe(&mut self, len: usize, write: &mut dyn FnMut(&mut [u8])) -> Result<(), LinkError> {
        if len > self.max_message {
            return Err(LinkError::TooLarge { len, max: self.max_message });
        }
        let matching = self.keyframes.matching_status().wait().map_err(|e| LinkError::Send(e.to_string()))?;
        if !matching.matching() {
            return Err(LinkError::NoReceiver(self.keyframes.key_expr().to_string()));
        }
        let mut bytes = vec![0u8; len];
        write(&mut bytes);
        self.keyframes.put(bytes).wait().map_err(|e| LinkError::Send(e.to_string()))?;
        self.traffic.sent(len);
        Ok(())
    }

    fn receive_replies(&mut self, timeout: Duration, on_reply: &mut dyn FnMut(&[u8])) -> Result<usize, LinkError> {
        drain(&mut self.stop, &self.replies, timeout, &mut self.traffic, on_reply)
    }

    fn traffic(&self) -> Traffic {
        self.traffic
    }
}

/// The broker's end of the zenoh link.
pub struct ZenohBroker {
    stop: StopFlag,
    prefix: String,
    max_message: usize,
    keyframes: Inbox,
    replies: HashMap<u32, Publisher<'static>>,
    traffic: Traffic,
    session: Session,
}

impl ZenohBroker {
    /// Listen on the settings' endpoints and subscribe to keyframes.
    pub fn listen(settings: &ZenohSettings) -> Result<Self, LinkError> {
        let stop = StopFlag::new();
        let session = open("router", settings)?;
        let keyframes = session
            .declare_subscriber(keyframes_key(&settings.prefix))
            .with(FifoChannel::new(settings.queue))
            .wait()
            .map_err(|e| setup("keyframe subscriber")(&e))?;
        Ok(Self {
            stop,
            prefix: settings.prefix.clone(),
            max_message: settings.max_message,
            keyframes,
            replies: HashMap::new(),
            traffic: Traffic::default(),
            session,
        })
    }
}

impl BrokerLink for ZenohBroker {
    fn receive_keyframes(&mut self, timeout: Duration, on_keyframe: &mut dyn FnMut(&[u8])) -> Result<usize, LinkError> {
        drain(&mut self.stop, &self.keyframes, timeout, &mut self.traffic, on_keyframe)
    }

    fn send_reply(&mut self, agent: u32, bytes: &[u8]) -> Result<(), LinkError> {
        if bytes.len() > self.max_message {
            return Err(LinkError::TooLarge { len: bytes.len(), max: self.max_message });
        }
        if !self.replies.contains_key(&agent) {
            let publisher = self
                .session
                .declare_publisher(replies_key(&self.prefix, agent))
                .congestion_control(CongestionControl::Drop)
                .express(true)
                .wait()
                .map_err(|e| setup("reply publisher")(&e))?;
            self.replies.insert(agent, publisher);
        }
        let publisher = &self.replies[&agent];
        let matching = publisher.matching_status().wait().map_err(|e| LinkError::Send(e.to_string()))?;
        if !matching.matching() {
            return Err(LinkError::NoReceiver(publisher.key_expr().to_string()));
        }
        publisher.put(bytes.to_vec()).wait().map_err(|e| LinkError::Send(e.to_string()))?;
        self.traffic.sent(bytes.len());
        Ok(())
    }

    fn traffic(&self) -> Vec<(&'static str, Traffic)> {
        vec![("zenoh", self.traffic)]
    }
}

#[cfg(test)]
mod tests;
