//! The agent's outbox: every keyframe made and not yet acknowledged by the broker, with when
//! it was made and last sent. A keyframe leaves the outbox only with its acknowledgement;
//! one sent and not acknowledged within the acknowledgement timeout is sent again (the
//! broker may have died before committing it; a resend it already has is acknowledged as a
//! duplicate).

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use findernet::codec::EncodedKeyframe;

/// A keyframe waiting for its acknowledgement.
#[derive(Debug)]
pub struct Outgoing {
    /// The message, written in place when sent.
    pub message: EncodedKeyframe,
    /// When its scan was read (this incarnation's clock).
    pub made: Instant,
    /// When it was last tried on the link (delivered or not).
    pub last_try: Option<Instant>,
    /// Whether the link took it at least once.
    pub delivered: bool,
}

/// Keyframes by sequence number.
#[derive(Debug)]
pub struct Outbox {
    items: BTreeMap<u64, Outgoing>,
    ack_timeout: Duration,
}

impl Outbox {
    /// An empty outbox resending after `ack_timeout`.
    pub fn new(ack_timeout: Duration) -> Self {
        Self { items: BTreeMap::new(), ack_timeout }
    }

    /// Keyframes waiting.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// Whether nothing waits.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Add keyframe `seq`, made at `made`.
    pub fn push(&mut self, seq: u64, message: EncodedKeyframe, made: Instant) {
        self.items.insert(seq, Outgoing { message, made, last_try: None, delivered: false });
    }

    /// The keyframes to send now, oldest first: never tried, or tried longer ago than the
    /// acknowledgement timeout.
    pub fn due(&self, now: Instant) -> Vec<u64> {
        let timeout = self.ack_timeout;
        self.items
            .iter()
            .filter(|(_, o)| o.last_try.is_none_or(|t| now.duration_since(t) >= timeout))
            .map(|(&s, _)| s)
            .collect()
    }

    /// The keyframe `seq`, if waiting.
    pub fn get(&self, seq: u64) -> Option<&Outgoing> {
        self.items.get(&seq)
    }

    /// Record a delivery of `seq` at `now`; true if it was its first.
    pub fn sent(&mut self, seq: u64, now: Instant) -> bool {
        self.items.get_mut(&seq).is_some_and(|o| {
            o.last_try = Some(now);
            !std::mem::replace(&mut o.delivered, true)
        })
    }

    /// Record a try of `seq` at `now` that the link did not take (a send error): it is
    /// tried again after the acknowledgement timeout.
    pub fn attempted(&mut self, seq: u64, now: Instant) {
        if let Some(o) = self.items.get_mut(&seq) {
            o.last_try = Some(now);
        }
    }

    /// Keyframes waiting that the link never took.
    pub fn never_sent(&self) -> usize {
        self.items.values().filter(|o| !o.delivered).count()
    }

    /// Remove `seq` on its acknowledgement; the keyframe if it was waiting.
    pub fn acknowledge(&mut self, seq: u64) -> Option<Outgoing> {
        self.items.remove(&seq)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn message() -> EncodedKeyframe {
        let latent = findernet::codec::QuantisedLatent::quantise(&[0.0; 4], [1, 2, 2]);
        findernet::codec::Keyframe { agent: 1, ..findernet::codec::Keyframe::of_latent(latent) }.encoded()
    }

    /// New keyframes are due at once, sent ones again only after the timeout, and an
    /// acknowledged one never again.
    #[test]
    fn resends_after_the_timeout_until_acknowledged() {
        let t0 = Instant::now();
        let mut o = Outbox::new(Duration::from_secs(2));
        o.push(5, message(), t0);
        o.push(3, message(), t0);
        assert_eq!(o.due(t0), vec![3, 5]);
        assert!(o.sent(3, t0));
        assert!(o.sent(5, t0));
        assert!(o.due(t0 + Duration::from_millis(1999)).is_empty());
        assert_eq!(o.due(t0 + Duration::from_secs(2)), vec![3, 5]);
        assert!(!o.sent(5, t0 + Duration::from_secs(2)), "a resend is not a first delivery");
        assert!(o.acknowledge(3).is_some());
        assert!(o.acknowledge(3).is_none());
        assert_eq!(o.due(t0 + Duration::from_secs(9)), vec![5]);
        assert_eq!(o.len(), 1);
        // A try the link did not take waits for the timeout too, and counts as never sent.
        o.push(7, message(), t0);
        assert_eq!(o.never_sent(), 1);
        o.attempted(7, t0 + Duration::from_secs(9));
        assert_eq!(o.due(t0 + Duration::from_secs(10)), vec![5]);
        assert_eq!(o.never_sent(), 1);
        assert!(o.sent(7, t0 + Duration::from_secs(11)), "the first delivery after a failed try");
        assert_eq!(o.never_sent(), 0);
    }
}
