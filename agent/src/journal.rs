//! The agent's journal, its keyframe ledger: an append-only text file with every state each
//! sequence number went through. A keyframe is `made` (in the outbox), `pub` (delivered to
//! the link at least once) and `ack` (acknowledged by the broker); a sequence number whose
//! scan gave no keyframe is `skip`ped with a reason (`backlog`, `no_ground_plane`, ...). A
//! restarted agent reads it to make again and resend exactly the keyframes that were made
//! and never acknowledged; the swarm and soak reports read it (and the database) to say
//! where every keyframe went, and to time reconnections.
//!
//! One event per line, times in Unix milliseconds:
//!
//! ```text
//! start <unix_ms>
//! made <seq> <unix_ms>
//! skip <seq> <reason> <unix_ms>
//! pub <seq> <unix_ms>
//! ack <seq> <stored|duplicate|refused> <unix_ms> <scan-to-ack ms, or ->
//! ```
//!
//! Journals written before `made` lines existed read the same: a `pub` implies `made`.
//!
//! Each line is written with one `write` call, so a killed agent leaves at most one torn
//! last line, which readers skip (and count).

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::Write;
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

use findernet::codec::AckStatus;

/// Milliseconds since the Unix epoch.
pub fn unix_ms() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64)
}

/// One acknowledgement as journalled.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AckEntry {
    /// What became of the keyframe.
    pub status: AckStatus,
    /// When it arrived (Unix ms).
    pub at_ms: u64,
    /// Scan read to acknowledgement (ms), when this incarnation made the keyframe.
    pub latency_ms: Option<f64>,
}

/// Everything a journal says.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct JournalState {
    /// Start time of each incarnation of the agent (Unix ms).
    pub starts: Vec<u64>,
    /// Keyframes made (put in the outbox), with the first time; every published one too.
    pub made: BTreeMap<u64, u64>,
    /// Sequence numbers whose scan gave no keyframe, with the reason.
    pub skipped: BTreeMap<u64, String>,
    /// Keyframes delivered to the broker at least once, with the first delivery time.
    pub published: BTreeMap<u64, u64>,
    /// The first acknowledgement of each keyframe.
    pub acked: BTreeMap<u64, AckEntry>,
    /// Every acknowledgement line, in order (resends included).
    pub acks: Vec<AckEntry>,
    /// Lines that did not parse (a torn last line after a kill).
    pub bad_lines: usize,
    /// The text does not end with a line break (an incarnation was killed mid-line).
    pub torn: bool,
}

impl JournalState {
    /// Keyframes made and not acknowledged (sent or not): what a restarted agent makes
    /// again and resends.
    pub fn unacknowledged(&self) -> BTreeSet<u64> {
        self.made.keys().filter(|s| !self.acked.contains_key(s)).copied().collect()
    }

    /// The sequence number after every one the journal names.
    pub fn next_seq(&self) -> u64 {
        let last = self.made.keys().chain(self.skipped.keys()).chain(self.acked.keys()).max();
        last.map_or(0, |s| s + 1)
    }

    /// The last state the ledger holds for keyframe `seq`: `acked`, `sent`, `made`, or
    /// `skipped`; `None` for a number it never used.
    pub fn state(&self, seq: u64) -> Option<&'static str> {
        if self.acked.contains_key(&seq) {
            Some("acked")
        } else if self.published.contains_key(&seq) {
            Some("sent")
        } else if self.made.contains_key(&seq) {
            Some("made")
        } else if self.skipped.contains_key(&seq) {
            Some("skipped")
        } else {
            None
        }
    }

    /// Parse journal text.
    pub fn parse(text: &str) -> Self {
        let mut st = Self { torn: !text.is_empty() && !text.ends_with('\n'), ..Self::default() };
        for line in text.lines().filter(|l| !l.trim().is_empty()) {
            if st.apply(line).is_none() {
                st.bad_lines += 1;
            }
        }
        st
    }

    fn apply(&mut self, line: &str) -> Option<()> {
        let f: Vec<&str> = line.split_whitespace().collect();
        match f.as_slice() {
            ["start", t] => self.starts.push(t.parse().ok()?),
            ["made", seq, t] => {
                let t = t.parse().ok()?;
                self.made.entry(seq.parse().ok()?).or_insert(t);
            }
            ["skip", seq, reason, t] => {
                let _: u64 = t.parse().ok()?;
                self.skipped.entry(seq.parse().ok()?).or_insert_with(|| (*reason).to_owned());
            }
            ["pub", seq, t] => {
                let (seq, t) = (seq.parse().ok()?, t.parse().ok()?);
                self.published.entry(seq).or_insert(t);
                self.made.entry(seq).or_insert(t);
            }
            ["ack", seq, status, t, latency] => {
                let status = match *status {
                    "stored" => AckStatus::Stored,
                    "duplicate" => AckStatus::Duplicate,
                    "refused" => AckStatus::Refused,
                    _ => return None,
                };
                let latency_ms = if *latency == "-" { None } else { Some(latency.parse().ok()?) };
                let entry = AckEntry { status, at_ms: t.parse().ok()?, latency_ms };
                self.acked.entry(seq.parse().ok()?).or_insert(entry);
                self.acks.push(entry);
            }
            _ => return None,
        }
        Some(())
    }

    /// Read a journal file; a missing file is an empty journal.
    pub fn read(path: &Path) -> std::io::Result<Self> {
        match std::fs::read_to_string(path) {
            Ok(text) => Ok(Self::parse(&text)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Self::default()),
            Err(e) => Err(e),
        }
    }
}

/// The journal being written (or none: then nothing is recorded).
pub struct Journal {
    file: Option<File>,
}

impl Journal {
    /// Append to the journal at `path` (created if missing), recording a start. `torn`
    /// (from [`JournalState::torn`]) ends a killed incarnation's last line first, so it
    /// stays one bad line.
    pub fn open(path: Option<&Path>, torn: bool) -> std::io::Result<Self> {
        let file = path.map(|p| std::fs::OpenOptions::new().create(true).append(true).open(p)).transpose()?;
        let mut j = Self { file };
        if torn {
            j.line("")?;
        }
        j.line(&format!("start {}", unix_ms()))?;
        Ok(j)
    }

    fn line(&mut self, text: &str) -> std::io::Result<()> {
        match &mut self.file {
            // One write per line: a kill tears at most the last one.
            Some(f) => f.write_all(format!("{text}\n").as_bytes()),
            None => Ok(()),
        }
    }

    /// A keyframe was made and put in the outbox.
    pub fn made(&mut self, seq: u64) -> std::io::Result<()> {
        self.line(&format!("made {seq} {}", unix_ms()))
    }

    /// Sequence number `seq` gives no keyframe, for `reason` (one word).
    pub fn skipped(&mut self, seq: u64, reason: &str) -> std::io::Result<()> {
        self.line(&format!("skip {seq} {reason} {}", unix_ms()))
    }

    /// A keyframe was delivered for the first time.
    pub fn published(&mut self, seq: u64) -> std::io::Result<()> {
        self.line(&format!("pub {seq} {}", unix_ms()))
    }

    /// A keyframe was acknowledged.
    pub fn acked(&mut self, seq: u64, status: AckStatus, latency_ms: Option<f64>) -> std::io::Result<()> {
        let latency = latency_ms.map_or_else(|| "-".to_owned(), |l| format!("{l:.1}"));
        self.line(&format!("ack {seq} {} {} {latency}", status.name(), unix_ms()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What is written reads back; a torn last line is skipped and counted; the keyframes
    /// to resend are those published and not acknowledged; the first acknowledgement wins.
    #[test]
    fn journal_round_trip_with_a_torn_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("agent.journal");
        {
            let mut j = Journal::open(Some(&path), false).unwrap();
            for seq in 0..4 {
                j.made(seq).unwrap();
                j.published(seq).unwrap();
            }
            j.made(4).unwrap();
            j.skipped(5, "backlog").unwrap();
            j.acked(0, AckStatus::Stored, Some(120.5)).unwrap();
            j.acked(2, AckStatus::Refused, None).unwrap();
            j.acked(0, AckStatus::Duplicate, None).unwrap();
        }
        let mut text = std::fs::read_to_string(&path).unwrap();
        text.push_str("ack 3 sto");
        std::fs::write(&path, text).unwrap();
        // The next incarnation starts on a line of its own.
        assert!(JournalState::read(&path).unwrap().torn);
        drop(Journal::open(Some(&path), true).unwrap());
        let st = JournalState::read(&path).unwrap();
        assert_eq!(st.starts.len(), 2);
        assert_eq!(st.published.len(), 4);
        assert_eq!(st.acked[&0].status, AckStatus::Stored);
        assert_eq!(st.acked[&0].latency_ms, Some(120.5));
        assert_eq!(st.acked[&2].status, AckStatus::Refused);
        assert_eq!(st.acks.len(), 3);
        // 4 was made and never sent: it is made again and sent too; 5 gave no keyframe.
        assert_eq!(st.unacknowledged().into_iter().collect::<Vec<_>>(), vec![1, 3, 4]);
        assert_eq!(st.next_seq(), 6);
        assert_eq!(st.skipped[&5], "backlog");
        let states: Vec<_> = (0..7).map(|s| st.state(s)).collect();
        assert_eq!(
            states,
            [Some("acked"), Some("sent"), Some("acked"), Some("sent"), Some("made"), Some("skipped"), None]
        );
        assert_eq!(st.bad_lines, 1);
        assert_eq!(JournalState::read(&dir.path().join("missing")).unwrap(), JournalState::default());
    }

    /// A journal written before `made` lines existed: every published keyframe was made.
    #[test]
    fn old_journals_read_published_as_made() {
        let st = JournalState::parse("start 1\npub 0 5\npub 1 6\nack 0 stored 7 -\n");
        assert_eq!(st.made.keys().copied().collect::<Vec<_>>(), vec![0, 1]);
        assert_eq!(st.unacknowledged().into_iter().collect::<Vec<_>>(), vec![1]);
        assert_eq!(st.next_seq(), 2);
    }
}
