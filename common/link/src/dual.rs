//! Two broker ends as one: the broker listens on shared memory and on zenoh at once.
//!
//! Keyframes are taken from both ends. A reply goes to the end(s) the agent's messages came
//! from; to an agent not heard from yet, it is tried on both. Which agent a message comes
//! from is the caller's [`SenderOf`]: the broker verifies each message's signature, so
//! nobody can draw another agent's replies to an end where they could listen (a message
//! it cannot attribute changes nothing). A message can only add an end to its agent's,
//! never remove one. At most [`MAX_ROUTED`] agents are remembered (messages naming ever new
//! agent numbers must not grow the broker's memory); agents beyond get their replies on
//! both ends.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use super::{BrokerLink, LinkError, Traffic};

/// Which agent a message comes from, if it can be told (for a broker with keys: the agent
/// whose key verifies the message, never just the number its header names).
pub type SenderOf = Box<dyn Fn(&[u8]) -> Option<u32> + Send>;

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
    sender_of: SenderOf,
}

/// Most agents whose ends are remembered.
pub const MAX_ROUTED: usize = 4096;

/// Remember that the agent `message` comes from is reached on an end (`first` or not).
fn note(seen: &mut HashMap<u32, Seen>, sender_of: &SenderOf, message: &[u8], first: bool) {
    let Some(agent) = sender_of(message) else { return };
    if seen.len() >= MAX_ROUTED && !seen.contains_key(&agent) {
        return;
    }
    let s = seen.entry(agent).or_default();
    if first {
        s.first = true;
    } else {
        s.second = true;
    }
}

/// How long both ends are waited on, one after the other, before either is looked at again.
const SLICE: Duration = Duration::from_millis(2);

impl<A: BrokerLink, B: BrokerLink> DualBroker<A, B> {
    /// Join two ends; `sender_of` tells which agent a message comes from.
    pub fn new(first: A, second: B, sender_of: impl Fn(&[u8]) -> Option<u32> + Send + 'static) -> Self {
        Self { first, second, seen: HashMap::new(), sender_of: Box::new(sender_of) }
    }

    /// The first end.
    pub fn first(&self) -> &A {
        &self.first
    }

    /// The second end.
    pub fn second(&self) -> &B {
        &self.second
    }

    /// Agents whose ends are remembered.
    pub fn routed_agents(&self) -> usize {
        self.seen.len()
    }

    fn take(&mut self, wait: Duration, on_keyframe: &mut dyn FnMut(&[u8])) -> Result<usize, LinkError> {
        let (seen, sender_of) = (&mut self.seen, &self.sender_of);
        let n = self.first.receive_keyframes(wait, &mut |m| {
            note(seen, sender_of, m, true);
            on_keyframe(m)
        })?;
        let m = self.second.receive_keyframes(wait, &mut |m| {
            note(seen, sender_of, m, false);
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

    fn maintain(&mut self) {
        self.first.maintain();
        self.second.maintain();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::AgentLink;
    use crate::ipc::{IpcAgent, IpcBroker, IpcSettings};

    /// The sender of this test's messages: `S` then the agent's number as 4 bytes (a message
    /// that "verifies"); anything else cannot be attributed.
    fn test_sender(m: &[u8]) -> Option<u32> {
        let (&tag, rest) = m.split_first()?;
        (tag == b'S' && rest.len() == 4).then(|| u32::from_le_bytes(rest.try_into().unwrap()))
    }

    fn from_agent(agent: u32) -> Vec<u8> {
        let mut m = vec![b'S'];
        m.extend(agent.to_le_bytes());
        m
    }

    /// Two shared-memory ends of this test's own (the broker's `a` and `b`), and their broker.
    fn two_ends(test: &str) -> (IpcSettings, IpcSettings, DualBroker<IpcBroker, IpcBroker>) {
        let settings = |tag: &str| IpcSettings {
            prefix: format!("fnt_{}_{test}_{tag}_", std::process::id()),
            ..IpcSettings::default()
        };
        let (a, b) = (settings("a"), settings("b"));
        let broker = DualBroker::new(IpcBroker::connect(&a).unwrap(), IpcBroker::connect(&b).unwrap(), test_sender);
        (a, b, broker)
    }

    /// Messages naming ever new agents do not grow the routing table beyond its limit, and
    /// an agent beyond it still gets its replies (on both ends).
    #[test]
    fn routing_table_is_bounded() {
        let (a, b, mut broker) = two_ends("route");
        let mut rogue = IpcAgent::connect(0, &a).unwrap();
        let mut got = 0;
        for agent in 0..(MAX_ROUTED as u32 + 500) {
            let m = from_agent(agent);
            rogue.send_keyframe(m.len(), &mut |out| out.copy_from_slice(&m)).unwrap();
            got += broker.receive_keyframes(Duration::from_millis(100), &mut |_| {}).unwrap();
        }
        assert_eq!(got, MAX_ROUTED + 500, "every message handed over");
        assert_eq!(broker.routed_agents(), MAX_ROUTED);
        // An agent the table has no room for, listening on the second end, is still reached.
        let late = MAX_ROUTED as u32 + 10;
        let mut far = IpcAgent::connect(late, &b).unwrap();
        broker.send_reply(late, b"still reached").unwrap();
        let mut replies = Vec::new();
        far.receive_replies(Duration::from_secs(1), &mut |m| replies.push(m.to_vec())).unwrap();
        assert_eq!(replies, vec![b"still reached".to_vec()]);
    }

    /// Only a message its sender can be told from says where the agent is: messages that
    /// cannot be attributed, sent on the other end, do not send agent 1's replies there.
    #[test]
    fn only_attributed_messages_route_replies() {
        let (a, b, mut broker) = two_ends("signed_route");
        let mut agent = IpcAgent::connect(1, &a).unwrap();
        let mut eavesdropper = IpcAgent::connect(1, &b).unwrap();
        let mut rogue = IpcAgent::connect(9, &b).unwrap();

        let genuine = from_agent(1);
        agent.send_keyframe(genuine.len(), &mut |out| out.copy_from_slice(&genuine)).unwrap();
        // Both name agent 1, neither can be attributed to it.
        let mut forged = genuine.clone();
        forged[0] = b'F';
        let truncated = genuine[..3].to_vec();
        for m in [&forged, &truncated] {
            rogue.send_keyframe(m.len(), &mut |out| out.copy_from_slice(m)).unwrap();
        }
        let mut got = 0;
        for _ in 0..50 {
            got += broker.receive_keyframes(Duration::from_millis(20), &mut |_| {}).unwrap();
            if got == 3 {
                break;
            }
        }
        assert_eq!(got, 3, "every message handed over (the broker judges them)");
        assert_eq!(broker.routed_agents(), 1);
        broker.send_reply(1, b"for agent 1").unwrap();
        let mut replies = Vec::new();
        agent.receive_replies(Duration::from_secs(1), &mut |m| replies.push(m.to_vec())).unwrap();
        assert_eq!(replies, vec![b"for agent 1".to_vec()]);
        let overheard = eavesdropper.receive_replies(Duration::from_millis(200), &mut |_| {}).unwrap();
        assert_eq!(overheard, 0, "an unattributed message drew agent 1's reply to the other end");
    }
}
