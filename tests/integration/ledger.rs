//! The keyframe ledger with real processes: an agent killed while it holds keyframes it
//! could never send has them counted as lost, and its next incarnation sends them.

use std::path::Path;
use std::time::{Duration, Instant};

use findernet_agent::journal::JournalState;
use findernet_sim::accounting::{Accounting, account, stored_ids};

use crate::service::{Broker, dataset, finish_agent, start_agent};

fn accounting(d: &Path, journal: &Path) -> Accounting {
    let ledger = JournalState::read(journal).unwrap();
    account(&[(0, ledger)], &stored_ids(&d.join("places.redb")).unwrap())
}

/// With no broker there, the agent makes its four keyframes and can send none; killed
/// (SIGKILL) while holding them, the accounting counts all four as lost in the state
/// `made`. Restarted with the same journal once a broker is up, the agent makes them
/// again and sends them first: all four are stored, none lost, and no number is reused.
#[test]
fn keyframes_held_by_a_killed_agent_are_lost_until_resent() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let prefix = format!("fnld_{}_", std::process::id());
    let data = dataset(&d.join("a0"), &[94, 95, 198, 199]);
    let journal = d.join("agent0.journal");
    let j = journal.to_str().unwrap();
    let mut agent = start_agent(d, 0, &data, &prefix, "0.5", &["--journal", j]);
    let start = Instant::now();
    while JournalState::read(&journal).unwrap().made.len() < 4 {
        assert!(agent.running(), "the agent ended without a broker");
        assert!(start.elapsed() < Duration::from_secs(60), "the agent made no four keyframes");
        std::thread::sleep(Duration::from_millis(50));
    }
    // SIGKILL, and reaped.
    agent.kill().unwrap();
    // Against the (new, empty) database of a broker that never saw them.
    let lost = accounting(d, &journal);
    assert_eq!((lost.made, lost.published, lost.stored, lost.lost), (4, 0, 0, 4), "{lost:?}");
    assert_eq!(lost.lost_by_state.get("made"), Some(&4), "{lost:?}");

    let broker = Broker::start(d, &prefix);
    let s = finish_agent(d, 0, start_agent(d, 0, &data, &prefix, "0.5", &["--journal", j]));
    let b = broker.stop(d);
    assert_eq!(s["made"], 4, "the restarted agent made the four again: {s}");
    assert_eq!(b["stored"], 4, "{b}");
    let after = accounting(d, &journal);
    assert_eq!((after.made, after.published, after.stored, after.lost), (4, 4, 4, 0), "{after:?}");
    assert_eq!(JournalState::read(&journal).unwrap().next_seq(), 4, "no number used twice");
}
