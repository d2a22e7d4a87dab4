//! Two broker ends as one: the broker listens on shared memory and on zenoh at once.
//!
//! Keyframes are taken from both ends. A reply goes to the end(s) the agent's messages came
//! from (the agent named in a message's envelope or header); to an agent not heard from
//! yet, it is tried on both. A message can only add an end to its agent's, never remove
//! one, so a message naming another agent cannot take that agent's replies away from it.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use super::{BrokerLink, LinkError, Traffic};
use crate::codec::message_agent;

/// The ends an agent's messages came from.
#[derive(Clone, Copy, Debug, Default)]
struct Seen {
    first: bool,
    second: bool,
}

/// Two broker ends as one.
pub struct DualBroker<A, B> {
    first: A,
    second: B,
    seen: HashMap<u32, Seen>,
}

/// How long both ends are waited on, one after the other, before either is looked at again.
const SLICE: Duration = Duration::from_millis(2);

impl<A: BrokerLink, B: BrokerLink> DualBroker<A, B> {
    /// Join two ends.
    pub fn new(first: A, second: B) -> Self {
        Self { first, second, seen: HashMap::new() }
    }

    /// The first end.
    pub fn first(&self) -> &A {
        &self.first
    }

    /// The second end.
    pub fn second(&self) -> &B {
        &self.second
    }

    fn take(&mut self, wait: Duration, on_keyframe: &mut dyn FnMut(&[u8])) -> Result<usize, LinkError> {
        let seen = &mut self.seen;
        let n = self.first.receive_keyframes(wait, &mut |m| {
            if let Some(agent) = message_agent(m) {
                seen.entry(agent).or_default().first = true;
            }
            on_keyframe(m)
        })?;
        let m = self.second.receive_keyframes(wait, &mut |m| {
            if let Some(agent) = message_agent(m) {
                seen.entry(agent).or_default().second = true;
            }
            on_keyframe(m)
        })?;
        Ok(n + m)
    }
}

impl<A: BrokerLink, B: BrokerLink> BrokerLink for DualBroker<A, B> {
    fn receive_keyframes(&mut self, timeout: Duration, on_keyframe: &mut dyn FnMut(&[u8])) -> Result<usize, LinkError> {
        let deadline = Instant::now() + timeout;
        let mut n = self.take(Duration::ZERO, on_keyframe)?;
        while n == 0 {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            n = self.take(left.min(SLICE) / 2, on_keyframe)?;
        }
        Ok(n)
    }

    fn send_reply(&mut self, agent: u32, bytes: &[u8]) -> Result<(), LinkError> {
        let seen = self.seen.get(&agent).copied().unwrap_or(Seen { first: true, second: true });
        let mut delivered = false;
        let mut error: Option<LinkError> = None;
        for (on, first) in [(seen.first, true), (seen.second, false)] {
            if !on {
                continue;
            }
            let sent = if first { self.first.send_reply(agent, bytes) } else { self.second.send_reply(agent, bytes) };
            match sent {
                Ok(()) => delivered = true,
                // Keep the most telling error: any over "no receiver there".
                Err(e) if error.as_ref().is_none_or(|old| matches!(old, LinkError::NoReceiver(_))) => error = Some(e),
                Err(_) => {}
            }
        }
        match (delivered, error) {
            (true, _) => Ok(()),
            (false, Some(e)) => Err(e),
            (false, None) => Err(LinkError::NoReceiver(format!("agent {agent}"))),
        }
    }

    fn traffic(&self) -> Vec<(&'static str, Traffic)> {
        let mut ends = self.first.traffic();
        ends.extend(self.second.traffic());
        ends
    }
}
