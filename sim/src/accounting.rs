//! Where every published keyframe went: the agents' journals against the broker's
//! database, after a run. A keyframe is lost when an agent delivered it and it is neither
//! stored nor refused by the broker.

use std::collections::HashSet;
use std::path::Path;

use anyhow::Result;
use findernet::codec::AckStatus;
use findernet_agent::journal::JournalState;
use findernet_broker::db::PlaceDb;
use serde::Serialize;

/// Keyframes published, stored, refused and lost.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Accounting {
    /// Keyframes delivered by the agents (each once).
    pub published: u64,
    /// Of those, stored in the database.
    pub stored: u64,
    /// Of those, refused by the broker (acknowledged as such).
    pub refused: u64,
    /// Of those, neither stored nor refused.
    pub lost: u64,
    /// The first lost keyframes (agent, sequence number).
    pub lost_examples: Vec<(u32, u64)>,
    /// Keyframes published and still unacknowledged (stored or not).
    pub unacknowledged: u64,
}

/// Count each agent's published keyframes against the stored ones.
pub fn account(journals: &[(u32, JournalState)], stored: &HashSet<(u32, u64)>) -> Accounting {
    let mut a = Accounting::default();
    for (agent, j) in journals {
        for &seq in j.published.keys() {
            a.published += 1;
            let refused = j.acked.get(&seq).is_some_and(|e| e.status == AckStatus::Refused);
            a.unacknowledged += u64::from(!j.acked.contains_key(&seq));
            if stored.contains(&(*agent, seq)) {
                a.stored += 1;
            } else if refused {
                a.refused += 1;
            } else {
                a.lost += 1;
                if a.lost_examples.len() < 20 {
                    a.lost_examples.push((*agent, seq));
                }
            }
        }
    }
    a
}

/// The ids of every keyframe in a place database (opened after its broker has stopped).
pub fn stored_ids(db: &Path) -> Result<HashSet<(u32, u64)>> {
    let db = PlaceDb::open(db)?;
    Ok(db.keyframes()?.into_iter().map(|(agent, seq, _)| (agent, seq)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A published keyframe is stored, refused or lost; unpublished ones do not count.
    #[test]
    fn published_keyframes_are_stored_refused_or_lost() {
        let j = JournalState::parse(
            "start 1\npub 0 1\npub 1 1\npub 2 1\npub 3 1\nack 0 stored 2 5.0\nack 2 refused 2 -\nack 3 duplicate 2 -\n",
        );
        let stored: HashSet<(u32, u64)> = [(7, 0), (7, 3), (7, 9)].into();
        let a = account(&[(7, j)], &stored);
        assert_eq!((a.published, a.stored, a.refused, a.lost, a.unacknowledged), (4, 2, 1, 1, 1));
        assert_eq!(a.lost_examples, vec![(7, 1)]);
    }
}
