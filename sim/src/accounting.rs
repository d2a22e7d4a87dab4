//! Where every keyframe went: the agents' ledgers (their journals) against the broker's
//! database, after a run. Every keyframe an agent made counts, whatever state it was left
//! in: one still in an outbox, never sent, or sent and never acknowledged, is lost unless the
//! database holds it. A keyframe is lost when it was made and is neither stored nor refused
//! by the broker.

use std::collections::{BTreeMap, HashSet};
use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;
use findernet::codec::AckStatus;
use findernet_agent::journal::JournalState;
use findernet_broker::db::PlaceDb;
use serde::Serialize;

/// Every state of the agents' keyframes, and where they went.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Accounting {
    /// Keyframes the agents made (each once, however often made again after a restart).
    pub made: u64,
    /// Sequence numbers that gave no keyframe, by reason (`backlog`, `no_ground_plane`, ...).
    pub skipped: BTreeMap<String, u64>,
    /// Of the keyframes made, delivered to the link at least once.
    pub published: u64,
    /// Of the keyframes made, acknowledged by the broker.
    pub acknowledged: u64,
    /// Of the keyframes made, not acknowledged (stored or not).
    pub unacknowledged: u64,
    /// Of the keyframes made, in the database.
    pub stored: u64,
    /// Of the keyframes made, refused by the broker (acknowledged as such).
    pub refused: u64,
    /// Of the keyframes made, neither stored nor refused.
    pub lost: u64,
    /// The lost keyframes by the last state their ledger holds: `made` (never sent), `sent`
    /// (never acknowledged) or `acked` (acknowledged, and not in the database).
    pub lost_by_state: BTreeMap<String, u64>,
    /// The first lost keyframes (agent, sequence number).
    pub lost_examples: Vec<(u32, u64)>,
}

/// Count each agent's keyframes, in every ledger state, against the stored ones.
pub fn account(journals: &[(u32, JournalState)], stored: &HashSet<(u32, u64)>) -> Accounting {
    let mut a = Accounting::default();
    for (agent, j) in journals {
        for reason in j.skipped.values() {
            *a.skipped.entry(reason.clone()).or_default() += 1;
        }
        for &seq in j.made.keys() {
            a.made += 1;
            a.published += u64::from(j.published.contains_key(&seq));
            let ack = j.acked.get(&seq);
            a.acknowledged += u64::from(ack.is_some());
            a.unacknowledged += u64::from(ack.is_none());
            if stored.contains(&(*agent, seq)) {
                a.stored += 1;
            } else if ack.is_some_and(|e| e.status == AckStatus::Refused) {
                a.refused += 1;
            } else {
                a.lost += 1;
                let state = j.state(seq).unwrap_or("made");
                *a.lost_by_state.entry(state.to_owned()).or_default() += 1;
                if a.lost_examples.len() < 20 {
                    a.lost_examples.push((*agent, seq));
                }
            }
        }
    }
    a
}

impl Accounting {
    /// Every state on one line for the terminal reports.
    pub fn text(&self) -> String {
        let mut s = format!(
            "keyframes: {} made, {} sent, {} acknowledged ({} not), {} stored, {} refused, {} lost",
            self.made, self.published, self.acknowledged, self.unacknowledged, self.stored, self.refused, self.lost
        );
        if !self.lost_by_state.is_empty() {
            let _ = write!(s, " (last state {:?})", self.lost_by_state);
        }
        if !self.skipped.is_empty() {
            let _ = write!(s, "; skipped {:?}", self.skipped);
        }
        s
    }
}

/// The ids of every keyframe in a place database (opened after its broker has stopped).
pub fn stored_ids(db: &Path) -> Result<HashSet<(u32, u64)>> {
    let db = PlaceDb::open(db)?;
    Ok(db.keyframes()?.into_iter().map(|(agent, seq, _)| (agent, seq)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every keyframe made is stored, refused or lost, whatever state its ledger left it in:
    /// one never sent and one sent and never acknowledged are lost unless stored; skipped
    /// numbers are counted by reason and are not keyframes.
    #[test]
    fn made_keyframes_are_stored_refused_or_lost() {
        let j = JournalState::parse(
            "start 1\nmade 0 1\npub 0 1\nmade 1 1\npub 1 1\nmade 2 1\npub 2 1\nmade 3 1\npub 3 1\n\
             ack 0 stored 2 5.0\nack 2 refused 2 -\nack 3 duplicate 2 -\nmade 4 3\nskip 5 backlog 3\n\
             made 6 3\nmade 7 3\nskip 8 no_ground_plane 4\n",
        );
        let stored: HashSet<(u32, u64)> = [(7, 0), (7, 3), (7, 7), (7, 9)].into();
        let a = account(&[(7, j)], &stored);
        assert_eq!((a.made, a.published, a.acknowledged, a.unacknowledged), (7, 4, 3, 4));
        assert_eq!((a.stored, a.refused, a.lost), (3, 1, 3));
        assert_eq!(a.lost_by_state, [("made".to_owned(), 2), ("sent".to_owned(), 1)].into());
        assert_eq!(a.lost_examples, vec![(7, 1), (7, 4), (7, 6)]);
        assert_eq!(a.skipped, [("backlog".to_owned(), 1), ("no_ground_plane".to_owned(), 1)].into());
        assert!(
            a.text().contains("7 made, 4 sent, 3 acknowledged (4 not), 3 stored, 1 refused, 3 lost"),
            "{}",
            a.text()
        );
    }
}
