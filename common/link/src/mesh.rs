//! A mesh of numbered peers over zenoh: the shards of one broker talk through it.
//!
//! Each member listens on its own endpoint and connects to every other member's (no
//! scouting: the members are configured). Key expressions, under the mesh's prefix:
//! - `<prefix>/alive/<n>`: member `n`'s liveliness token, held while its session lives
//!   (a killed member's token goes when its TCP link drops);
//! - `<prefix>/ask/<n>`: member `n`'s queryable. Its requests are answered on a thread of
//!   their own by the `serve` function the member joined with, so a member busy in its
//!   main loop still answers;
//! - `<prefix>/notes`: notes any member puts and the members that take notes take. They are
//!   queued by a callback that never blocks zenoh's receiving threads (a full queue drops
//!   the newest and counts it): a queue that blocked would stall the link to that member,
//!   requests included.
//!
//! Messages are opaque bytes here; the broker gives them meaning.

use std::collections::BTreeSet;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::query::{ConsolidationMode, QueryTarget};
use zenoh::sample::{Locality, Sample, SampleKind};
use zenoh::{Config, Session, Wait};

use super::LinkError;

/// Where the members are and how long a request may take.
#[derive(Clone, Debug, PartialEq)]
pub struct MeshSettings {
    /// This member's number (an index into `endpoints`).
    pub me: u32,
    /// Every member's endpoint, in member order (`tcp/127.0.0.1:7600`, ...).
    pub endpoints: Vec<String>,
    /// First part of every key expression.
    pub prefix: String,
    /// Longest wait for the answers to one request.
    pub timeout: Duration,
}

/// The answers to one request, by member: `serve(request, answer)` calls `answer` once per
/// answer it gives.
pub type Serve = dyn Fn(&[u8], &mut dyn FnMut(Vec<u8>)) + Send + Sync;

/// Live members and how often the set changed.
#[derive(Default)]
struct Members {
    alive: Mutex<BTreeSet<u32>>,
    changes: AtomicU64,
}

/// Most notes queued before the newest are dropped.
pub const NOTES_QUEUE: usize = 1 << 16;

/// Notes received and not yet taken, and how many a full queue dropped.
#[derive(Default)]
struct Notes {
    queue: Mutex<std::collections::VecDeque<Vec<u8>>>,
    dropped: AtomicU64,
}

/// One member's end of the mesh.
pub struct Mesh {
    settings: MeshSettings,
    members: Arc<Members>,
    notes_out: Publisher<'static>,
    notes: Arc<Notes>,
    _notes_in: Option<Subscriber<()>>,
    _watch: Subscriber<()>,
    _token: LivelinessToken,
    // Dropped last: closing the session ends the server thread's queryable.
    session: Session,
}

fn setup(what: &str) -> impl Fn(&dyn std::fmt::Display) -> LinkError + '_ {
    move |e| LinkError::Setup(format!("mesh {what}: {e}"))
}

/// The member number at the end of a key expression (`.../alive/3` is 3).
fn member_of(key: &str) -> Option<u32> {
    key.rsplit('/').next()?.parse().ok()
}

fn config(s: &MeshSettings) -> Result<Config, LinkError> {
    let me = s.me as usize;
    let Some(own) = s.endpoints.get(me) else {
        return Err(LinkError::Setup(format!("mesh: member {me} of {} endpoints", s.endpoints.len())));
    };
    let others: Vec<&String> = s.endpoints.iter().enumerate().filter(|(k, _)| *k != me).map(|e| e.1).collect();
    let json = |v: &[&String]| serde_json::to_string(v).expect("strings serialise");
    let mut cfg = Config::default();
    let mut set = |key: &str, value: String| cfg.insert_json5(key, &value).map_err(|e| setup(key)(&e));
    set("mode", "\"peer\"".into())?;
    set("scouting/multicast/enabled", "false".into())?;
    set("listen/endpoints", json(&[own]))?;
    set("connect/endpoints", json(&others))?;
    // Members start in any order and may restart: keep trying the others, quickly.
    set("connect/exit_on_failure", "false".into())?;
    set("connect/retry", "{period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2}".into())?;
    Ok(cfg)
}

impl Mesh {
    /// Join the mesh: open the session, answer requests with `serve` on a thread of their
    /// own, take the others' notes if `take_notes`, watch the other members and announce
    /// this one.
    pub fn join(settings: &MeshSettings, serve: Box<Serve>, take_notes: bool) -> Result<Self, LinkError> {
        let session = zenoh::open(config(settings)?).wait().map_err(|e| setup("session")(&e))?;
        let p = &settings.prefix;
        let members = Arc::new(Members::default());
        let seen = members.clone();
        let watch = session
            .liveliness()
            .declare_subscriber(format!("{p}/alive/*"))
            .history(true)
            .callback(move |s: Sample| {
                let Some(n) = member_of(s.key_expr().as_str()) else { return };
                let mut alive = seen.alive.lock().unwrap_or_else(PoisonError::into_inner);
                let changed = match s.kind() {
                    SampleKind::Put => alive.insert(n),
                    SampleKind::Delete => alive.remove(&n),
                };
                if changed {
                    seen.changes.fetch_add(1, Ordering::SeqCst);
                }
            })
            .wait()
            .map_err(|e| setup("liveliness subscriber")(&e))?;
        let own_key = format!("{p}/ask/{}", settings.me);
        let queryable = session.declare_queryable(&own_key).wait().map_err(|e| setup("queryable")(&e))?;
        std::thread::Builder::new()
            .name("mesh-server".into())
            .spawn(move || {
                while let Ok(query) = queryable.recv() {
                    let request = query.payload().map(|b| b.to_bytes().into_owned()).unwrap_or_default();
                    serve(&request, &mut |answer| {
                        if let Err(e) = query.reply(&own_key, answer).wait() {
                            tracing::warn!(error = %e, "mesh answer not sent");
                        }
                    });
                }
            })
            .map_err(|e| setup("server thread")(&e))?;
        let notes_out = session
            .declare_publisher(format!("{p}/notes"))
            .congestion_control(CongestionControl::Block)
            .allowed_destination(Locality::Remote)
            .wait()
            .map_err(|e| setup("notes publisher")(&e))?;
        let notes = Arc::new(Notes::default());
        let queue = notes.clone();
        let notes_in = take_notes
            .then(|| {
                session
                    .declare_subscriber(format!("{p}/notes"))
                    .allowed_origin(Locality::Remote)
                    .callback(move |s: Sample| {
                        let mut q = queue.queue.lock().unwrap_or_else(PoisonError::into_inner);
                        if q.len() < NOTES_QUEUE {
                            q.push_back(s.payload().to_bytes().into_owned());
                        } else {
                            queue.dropped.fetch_add(1, Ordering::SeqCst);
                        }
                    })
                    .wait()
                    .map_err(|e| setup("notes subscriber")(&e))
            })
            .transpose()?;
        let token = session
            .liveliness()
            .declare_token(format!("{p}/alive/{}", settings.me))
            .wait()
            .map_err(|e| setup("liveliness token")(&e))?;
        Ok(Self {
            settings: settings.clone(),
            members,
            notes_out,
            notes,
            _notes_in: notes_in,
            _watch: watch,
            _token: token,
            session,
        })
    }

    /// This member's number.
    pub fn me(&self) -> u32 {
        self.settings.me
    }

    /// The live members, this one included.
    pub fn alive(&self) -> BTreeSet<u32> {
        let mut alive = self.members.alive.lock().unwrap_or_else(PoisonError::into_inner).clone();
        alive.insert(self.settings.me);
        alive
    }

    /// A number that grows whenever a member comes or goes.
    pub fn changes(&self) -> u64 {
        self.members.changes.load(Ordering::SeqCst)
    }

    /// Wait up to `timeout` until `n` members are alive; whether they are.
    pub fn wait_for(&self, n: usize, timeout: Duration) -> bool {
        let start = Instant::now();
        while self.alive().len() < n {
            if start.elapsed() >= timeout {
                return false;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        true
    }

    /// Send `request` to every other member and hand each answer to `on_answer` with the
    /// member that gave it; returns how many answers came. Waits until every member that
    /// took the request has answered, at most the settings' timeout.
    pub fn ask(&self, request: &[u8], on_answer: &mut dyn FnMut(u32, &[u8])) -> Result<usize, LinkError> {
        let replies = self
            .session
            .get(format!("{}/ask/*", self.settings.prefix))
            .payload(request.to_vec())
            .target(QueryTarget::All)
            .consolidation(ConsolidationMode::None)
            .allowed_destination(Locality::Remote)
            .timeout(self.settings.timeout)
            .wait()
            .map_err(|e| LinkError::Send(format!("mesh request: {e}")))?;
        // zenoh ends the request at its timeout; the deadline keeps this wait bounded anyway.
        let deadline = Instant::now() + self.settings.timeout + Duration::from_millis(500);
        let mut n = 0;
        loop {
            let reply = match replies.recv_deadline(deadline) {
                Ok(Some(reply)) => reply,
                Ok(None) => {
                    tracing::warn!("mesh request unanswered at its deadline");
                    break;
                }
                Err(_) => break,
            };
            match reply.result() {
                Ok(sample) => {
                    let Some(from) = member_of(sample.key_expr().as_str()) else { continue };
                    on_answer(from, &sample.payload().to_bytes());
                    n += 1;
                }
                Err(e) => tracing::warn!(error = ?e.payload().to_bytes(), "mesh request failed at a member"),
            }
        }
        Ok(n)
    }

    /// Put a note for every other member.
    pub fn note(&self, bytes: &[u8]) -> Result<(), LinkError> {
        self.notes_out.put(bytes.to_vec()).wait().map_err(|e| LinkError::Send(format!("mesh note: {e}")))
    }

    /// Hand every note that arrived to `on_note`; how many.
    pub fn take_notes(&self, on_note: &mut dyn FnMut(&[u8])) -> usize {
        let taken = std::mem::take(&mut *self.notes.queue.lock().unwrap_or_else(PoisonError::into_inner));
        taken.iter().for_each(|n| on_note(n));
        taken.len()
    }

    /// Notes a full queue dropped so far.
    pub fn notes_dropped(&self) -> u64 {
        self.notes.dropped.load(Ordering::SeqCst)
    }
}

#[cfg(test)]
mod tests;
