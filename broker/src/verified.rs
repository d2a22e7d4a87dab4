//! Signatures checked once: the dual link's reply routing verifies every message it takes
//! (to know which agent it comes from), and the service authenticates every message it
//! handles. [`VerifiedMessages`] carries the first check's result to the second.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, PoisonError};

use findernet::codec::seal::Keyring;

/// Messages whose signature was verified, kept with their agent and where their inner
/// message starts until the service takes them. The same bytes under the same keyring
/// verify the same way, and comparing bytes costs far less than an HMAC. At most
/// [`VerifiedMessages::KEEP`] are held (the oldest go first, to be verified again).
#[derive(Clone, Debug, Default)]
pub struct VerifiedMessages(Arc<Mutex<VecDeque<Verified>>>);

/// A verified message: its bytes, its agent and where its inner message starts.
type Verified = (Vec<u8>, u32, usize);

impl VerifiedMessages {
    /// Most messages held.
    pub const KEEP: usize = 256;

    /// Remember that `bytes` verified as agent `agent`'s, its message starting at `inner`.
    pub fn remember(&self, bytes: &[u8], agent: u32, inner: usize) {
        let mut q = self.0.lock().unwrap_or_else(PoisonError::into_inner);
        if q.len() >= Self::KEEP {
            q.pop_front();
        }
        q.push_back((bytes.to_vec(), agent, inner));
    }

    /// The agent and inner start of `bytes` if they were verified (forgotten once taken).
    pub fn take(&self, bytes: &[u8]) -> Option<(u32, usize)> {
        let mut q = self.0.lock().unwrap_or_else(PoisonError::into_inner);
        let k = q.iter().position(|(b, _, _)| b.as_slice() == bytes)?;
        q.remove(k).map(|(_, agent, inner)| (agent, inner))
    }

    /// Messages held.
    pub fn len(&self) -> usize {
        self.0.lock().unwrap_or_else(PoisonError::into_inner).len()
    }

    /// Whether none is held.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Which agent a message comes from, for the dual link's reply routing: the agent whose key
/// in `ring` verifies it. An unsigned or forged message names no one, whatever its header
/// says, so nobody can draw another agent's replies to the end they listen on. Each message
/// that verifies is remembered in `verified`, for the service not to check it again.
pub fn verified_sender(ring: Keyring, verified: VerifiedMessages) -> impl Fn(&[u8]) -> Option<u32> + Send + 'static {
    move |message| {
        let (agent, inner) = ring.open(message).ok()?;
        verified.remember(message, agent, message.len() - inner.len());
        Some(agent)
    }
}

#[cfg(test)]
mod tests {
    use findernet::codec::seal::{AgentKey, Direction, SEAL_BYTES};

    use super::*;

    /// Only a message signed with the agent's own key is attributed to it: the same bytes
    /// unsigned, or signed with another key for the same agent number, are not, and are
    /// not remembered as verified.
    #[test]
    fn only_signed_messages_have_a_sender() {
        let key = AgentKey::generate(1);
        let verified = VerifiedMessages::default();
        let sender = verified_sender(Keyring::new([key.clone()]), verified.clone());
        let message = b"a keyframe from agent 1".to_vec();
        let sealed = key.seal(Direction::ToBroker, &message);
        assert_eq!(sender(&sealed), Some(1));
        assert_eq!(sender(&message), None);
        assert_eq!(sender(&AgentKey::generate(1).seal(Direction::ToBroker, &message)), None);
        assert_eq!(sender(&key.seal(Direction::ToAgent, &message)), None, "a reply is not an agent's message");
        assert_eq!(verified.len(), 1, "only the message that verified is remembered");
        assert_eq!(verified.take(&sealed), Some((1, SEAL_BYTES)));
        assert_eq!(&sealed[SEAL_BYTES..], message.as_slice());
        assert_eq!(verified.take(&sealed), None, "taken once");
    }

    /// A message differing in one byte from a verified one is not taken for it, and the
    /// memory holds at most `KEEP` messages, dropping the oldest.
    #[test]
    fn only_the_same_bytes_count_and_memory_is_bounded() {
        let verified = VerifiedMessages::default();
        verified.remember(b"abc", 3, 1);
        assert_eq!(verified.take(b"abd"), None);
        for k in 0..VerifiedMessages::KEEP as u32 {
            verified.remember(&k.to_le_bytes(), k, 0);
        }
        assert_eq!(verified.len(), VerifiedMessages::KEEP);
        assert_eq!(verified.take(b"abc"), None, "the oldest went first");
        assert_eq!(verified.take(&7u32.to_le_bytes()), Some((7, 0)));
    }
}
