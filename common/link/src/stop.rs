//! The stop request (SIGINT, SIGTERM) as every link sees it.
//!
//! iceoryx2 installs its signal handler when the first link is made, so a signal asks the
//! process to stop (and write its counters) instead of killing it. Its handler keeps only
//! the last signal and forgets it once asked, and it catches harmless signals too (SIGCONT,
//! SIGTSTP, SIGUSR1, ...), which end a blocking wait early. So a stop request, once seen by
//! any link, is kept in one flag for the whole process, and a wait ended by another signal
//! is no stop.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2_bb_posix::signal::SignalHandler;

/// Set once a stop request was seen; never cleared.
static STOP_REQUESTED: AtomicBool = AtomicBool::new(false);

/// Whether a stop was requested, asking iceoryx2's handler (which forgets what it told).
fn ask() -> bool {
    if STOP_REQUESTED.load(Ordering::Relaxed) {
        return true;
    }
    let requested = SignalHandler::termination_requested();
    if requested {
        STOP_REQUESTED.store(true, Ordering::Relaxed);
    }
    requested
}

/// Looks for a stop request at most every 50 ms: asking takes a lock, too dear for every
/// receive of a busy link. (A signal also ends a blocking wait early: see [`Self::interrupted`].)
#[derive(Debug)]
pub(crate) struct StopFlag {
    last: Instant,
}

impl StopFlag {
    /// A flag, installing the process's signal handler if it is not yet.
    pub(crate) fn new() -> Self {
        ask();
        Self { last: Instant::now() }
    }

    /// Whether a stop was requested.
    pub(crate) fn requested(&mut self) -> bool {
        if STOP_REQUESTED.load(Ordering::Relaxed) {
            return true;
        }
        if self.last.elapsed() < Duration::from_millis(50) {
            return false;
        }
        self.last = Instant::now();
        ask()
    }

    /// A wait was ended by a signal: whether it was a stop request (else it was another
    /// signal, and the caller goes on).
    pub(crate) fn interrupted(&mut self) -> bool {
        self.last = Instant::now();
        ask()
    }
}
