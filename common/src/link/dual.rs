//! Two broker ends as one: the broker listens on shared memory and on zenoh at once.
//!
//! Keyframes are taken from both ends. A reply goes to the end(s) the agent's messages came
//! from; to an agent not heard from yet, it is tried on both. With a keyring
//! ([`DualBroker::routing_by`]), only a message signed by its agent's key tells where that
//! agent is, so nobody can draw another agent's replies to an end where they could listen;
//! without one, the agent named in a message's header does. A message can only add an end
//! to its agent's, never remove one. At most [`MAX_ROUTED`] agents are remembered (messages
//! naming ever new agent numbers must not grow the broker's memory); agents beyond get
//! their replies on both ends.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use super::{BrokerLink, LinkError, Traffic};
use crate::codec::message_agent;
use crate::codec::seal::Keyring;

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
    keyring: Option<Keyring>,
}

/// Most agents whose ends are remembered.
pub const MAX_ROUTED: usize = 4096;

/// Remember that the agent of `message` is reached on an end (`first` or not): the agent
/// that signed it with a keyring, else the one its header names.
fn note(seen: &mut HashMap<u32, Seen>, keyring: Option<&Keyring>, message: &[u8], first: bool) {
    let agent = match keyring {
        Some(ring) => ring.open(message).ok().map(|(agent, _)| agent),
        None => message_agent(message),
    };
    let Some(agent) = agent else { return };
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
    /// Join two ends.
    pub fn new(first: A, second: B) -> Self {
        Self { first, second, seen: HashMap::new(), keyring: None }
    }

    /// Learn where agents are only from messages signed by them (the broker's keyring).
    pub fn routing_by(mut self, keyring: Keyring) -> Self {
        self.keyring = Some(keyring);
        self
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
        let (seen, keyring) = (&mut self.seen, self.keyring.as_ref());
        let n = self.first.receive_keyframes(wait, &mut |m| {
            note(seen, keyring, m, true);
            on_keyframe(m)
        })?;
        let m = self.second.receive_keyframes(wait, &mut |m| {
            note(seen, keyring, m, false);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::AgentLink;
    use crate::link::ipc::{IpcAgent, IpcBroker, IpcSettings};

    /// Two shared-memory ends of this test's own (the broker's `a` and `b`), and their broker.
    fn two_ends(test: &str) -> (IpcSettings, IpcSettings, DualBroker<IpcBroker, IpcBroker>) {
        let settings = |tag: &str| IpcSettings {
            prefix: format!("fnt_{}_{test}_{tag}_", std::process::id()),
            ..IpcSettings::default()
        };
        let (a, b) = (settings("a"), settings("b"));
        let broker = DualBroker::new(IpcBroker::connect(&a).unwrap(), IpcBroker::connect(&b).unwrap());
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
            // A keyframe header naming `agent` (FNKF, version, agent as a varint).
            let mut header = vec![b'F', b'N', b'K', b'F', crate::codec::WIRE_VERSION];
            header.extend(postcard::to_allocvec(&agent).unwrap());
            rogue.send_keyframe(header.len(), &mut |out| out.copy_from_slice(&header)).unwrap();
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

    /// With a keyring, only a message its agent signed says where the agent is: a forged
    /// message naming agent 1 on the other end does not send agent 1's replies there.
    #[test]
    fn only_signed_messages_route_replies() {
        use crate::codec::seal::{AgentKey, Direction, SEAL_BYTES};
        let key = AgentKey::generate(1);
        let (a, b, broker) = two_ends("signed_route");
        let mut broker = broker.routing_by(Keyring::new([key.clone()]));
        let mut agent = IpcAgent::connect(1, &a).unwrap();
        let mut eavesdropper = IpcAgent::connect(1, &b).unwrap();
        let mut rogue = IpcAgent::connect(9, &b).unwrap();

        let mut header = vec![b'F', b'N', b'K', b'F', crate::codec::WIRE_VERSION];
        header.extend(postcard::to_allocvec(&1u32).unwrap());
        let signed = key.seal(Direction::ToBroker, &header);
        agent.send_keyframe(signed.len(), &mut |out| out.copy_from_slice(&signed)).unwrap();
        // Unsigned, and signed with another key: both name agent 1.
        let forged = AgentKey::generate(1).seal(Direction::ToBroker, &header);
        assert_eq!(forged.len(), header.len() + SEAL_BYTES);
        for m in [&header, &forged] {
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
        broker.send_reply(1, b"for agent 1").unwrap();
        let mut replies = Vec::new();
        agent.receive_replies(Duration::from_secs(1), &mut |m| replies.push(m.to_vec())).unwrap();
        assert_eq!(replies, vec![b"for agent 1".to_vec()]);
        let overheard = eavesdropper.receive_replies(Duration::from_millis(200), &mut |_| {}).unwrap();
        assert_eq!(overheard, 0, "a forged message drew agent 1's reply to the other end");
    }
}
