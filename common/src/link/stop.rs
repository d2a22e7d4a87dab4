//! The stop request (SIGINT, SIGTERM) as every link sees it.
//!
//! One flag for the whole process, the one iceoryx2 itself sets: its signal handler is
//! installed when the first link is made, so a signal asks the process to stop (and write
//! its counters) instead of killing it. Once seen, a stop stays requested.

use std::time::{Duration, Instant};

use iceoryx2_bb_posix::signal::SignalHandler;

/// Looks for a stop request at most every 50 ms: asking takes a lock, too dear for every
/// receive of a busy link. (A signal also ends a blocking wait early, seen then.)
#[derive(Debug)]
pub(crate) struct StopFlag {
    seen: bool,
    last: Option<Instant>,
}

impl StopFlag {
    /// A flag, installing the process's signal handler if it is not yet.
    pub(crate) fn new() -> Self {
        let seen = SignalHandler::termination_requested();
        Self { seen, last: Some(Instant::now()) }
    }

    /// Whether a stop was requested.
    pub(crate) fn requested(&mut self) -> bool {
        if self.seen || self.last.is_some_and(|t| t.elapsed() < Duration::from_millis(50)) {
            return self.seen;
        }
        self.last = Some(Instant::now());
        self.seen = SignalHandler::termination_requested();
        self.seen
    }

    /// Record a stop seen another way (a wait ended by the signal).
    pub(crate) fn set(&mut self) {
        self.seen = true;
    }
}
