//! Message authentication: a message sealed with its agent's key.
//!
//! Only robots of the swarm may talk to the broker. Each agent holds its own 256-bit key;
//! the broker holds the keyring of all of them. An agent seals every keyframe it sends: an
//! envelope in front of the message, carrying the agent's number and a tag, HMAC-SHA256
//! over the envelope's head and the message, truncated to 128 bits (RFC 2104 section 5).
//! The broker seals its replies to an agent with that agent's key, so an agent knows they
//! come from the broker. The tag also covers the message's [`Direction`] (not sent: both
//! ends know it), so an agent's own keyframe sent back to it is no reply, and a reply is no
//! keyframe. Tags are compared in constant time.
//!
//! Envelope (25 bytes, then the message): `FNSG`, version [`SEAL_VERSION`], agent (u32
//! little-endian), tag (16 bytes). The tag covers magic, version, agent and the whole
//! message, so neither the sender's number nor a byte of the message can change unnoticed.
//! A replayed message verifies: to the broker it is a duplicate (keyframes are unique by
//! agent and number), to an agent a reply it already has (replies are unique by query and
//! match).
//!
//! Key files are text, one credential per line: the agent's number and its key as 64 hex
//! digits; `#` starts a comment. An agent's file has its one line, the broker's has one per
//! agent ([`Keyring`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use hmac::{Hmac, Mac};
use rand::RngCore;
use sha2::Sha256;

/// First bytes of a sealed message.
pub const MAGIC: &[u8; 4] = b"FNSG";
/// Version of the envelope this build writes and reads (2: the tag covers the direction).
pub const SEAL_VERSION: u8 = 2;
/// Bytes of the (truncated) tag.
pub const TAG_BYTES: usize = 16;
/// Bytes of the envelope in front of the message.
pub const SEAL_BYTES: usize = 4 + 1 + 4 + TAG_BYTES;
/// Bytes of a key.
pub const KEY_BYTES: usize = 32;

/// The envelope's head (magic, version, agent): covered by the tag.
const HEAD: usize = 4 + 1 + 4;

type HmacSha256 = Hmac<Sha256>;

/// Which way a sealed message travels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Direction {
    /// A keyframe, agent to broker.
    ToBroker,
    /// A reply, broker to agent.
    ToAgent,
}

impl Direction {
    /// The byte the tag covers first.
    fn label(self) -> u8 {
        match self {
            Direction::ToBroker => b'B',
            Direction::ToAgent => b'A',
        }
    }
}

/// Why a sealed message was not accepted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SealError {
    /// The message has no envelope.
    #[error("message is not signed (no FNSG envelope)")]
    Unsigned,
    /// Shorter than its envelope.
    #[error("signed message of {0} bytes is shorter than its {SEAL_BYTES}-byte envelope")]
    TooShort(usize),
    /// Envelope of another version.
    #[error("signature envelope version {found}; this build reads version {SEAL_VERSION}")]
    Version {
        /// Version found.
        found: u8,
    },
    /// The agent named in the envelope holds no credential here.
    #[error("agent {0} holds no credential here")]
    UnknownAgent(u32),
    /// The tag does not verify with the agent's key.
    #[error("the signature of agent {0}'s message does not verify")]
    BadSignature(u32),
}

impl SealError {
    /// A short name of the reason (counters, logs).
    pub fn reason(&self) -> &'static str {
        match self {
            SealError::Unsigned => "unsigned",
            SealError::TooShort(_) => "signature_too_short",
            SealError::Version { .. } => "signature_version",
            SealError::UnknownAgent(_) => "unknown_agent",
            SealError::BadSignature(_) => "bad_signature",
        }
    }
}

/// Why a key file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum KeyFileError {
    /// Reading or writing the file failed.
    #[error("key file {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        source: std::io::Error,
    },
    /// A line is not `<agent> <64 hex digits>`.
    #[error("key file line {line}: {what}")]
    Line {
        /// Line number, from 1.
        line: usize,
        /// What is wrong with it.
        what: String,
    },
    /// The file holds no credential.
    #[error("key file holds no credential")]
    Empty,
}

/// Whether `bytes` start with a signature envelope.
pub fn is_sealed(bytes: &[u8]) -> bool {
    bytes.starts_with(MAGIC)
}

/// The agent named in a signature envelope (not verified).
pub fn envelope_agent(bytes: &[u8]) -> Option<u32> {
    (is_sealed(bytes) && bytes.len() >= HEAD).then(|| u32::from_le_bytes(bytes[5..HEAD].try_into().expect("4 bytes")))
}

/// One agent's credential.
#[derive(Clone, PartialEq, Eq)]
pub struct AgentKey {
    agent: u32,
    key: [u8; KEY_BYTES],
}

impl std::fmt::Debug for AgentKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AgentKey").field("agent", &self.agent).field("key", &"<secret>").finish()
    }
}

impl AgentKey {
    /// A key of `agent` from the given bytes.
    pub fn new(agent: u32, key: [u8; KEY_BYTES]) -> Self {
        Self { agent, key }
    }

    /// A fresh random key for `agent` (the thread's cryptographically secure generator,
    /// seeded by the operating system).
    pub fn generate(agent: u32) -> Self {
        let mut key = [0u8; KEY_BYTES];
        rand::rng().fill_bytes(&mut key);
        Self { agent, key }
    }

    /// The agent this key belongs to.
    pub fn agent(&self) -> u32 {
        self.agent
    }

    fn mac(&self, direction: Direction, head: &[u8], message: &[u8]) -> HmacSha256 {
        let mut mac = HmacSha256::new_from_slice(&self.key).expect("HMAC takes keys of any length");
        mac.update(&[direction.label()]);
        mac.update(head);
        mac.update(message);
        mac
    }

    /// Seal in place for `direction`: `out` is the envelope's [`SEAL_BYTES`] followed by the
    /// message, which is already written; the envelope is filled in.
    pub fn seal_in_place(&self, direction: Direction, out: &mut [u8]) {
        assert!(out.len() >= SEAL_BYTES, "room for the envelope");
        let (envelope, message) = out.split_at_mut(SEAL_BYTES);
        envelope[..4].copy_from_slice(MAGIC);
        envelope[4] = SEAL_VERSION;
        envelope[5..HEAD].copy_from_slice(&self.agent.to_le_bytes());
        let tag = self.mac(direction, &envelope[..HEAD], message).finalize().into_bytes();
        envelope[HEAD..].copy_from_slice(&tag[..TAG_BYTES]);
    }

    /// `message` sealed for `direction`, as a new vector.
    pub fn seal(&self, direction: Direction, message: &[u8]) -> Vec<u8> {
        let mut out = vec![0; SEAL_BYTES + message.len()];
        out[SEAL_BYTES..].copy_from_slice(message);
        self.seal_in_place(direction, &mut out);
        out
    }

    /// The message inside `bytes`, if they are sealed by this key for `direction`.
    pub fn open<'a>(&self, direction: Direction, bytes: &'a [u8]) -> Result<&'a [u8], SealError> {
        let agent = check_envelope(bytes)?;
        if agent != self.agent {
            return Err(SealError::UnknownAgent(agent));
        }
        self.mac(direction, &bytes[..HEAD], &bytes[SEAL_BYTES..])
            .verify_truncated_left(&bytes[HEAD..SEAL_BYTES])
            .map_err(|_| SealError::BadSignature(agent))?;
        Ok(&bytes[SEAL_BYTES..])
    }

    /// The key file line of this credential.
    pub fn to_line(&self) -> String {
        format!("{} {}", self.agent, hex::encode(self.key))
    }

    /// Read an agent's key file: exactly one credential.
    pub fn load(path: &Path) -> Result<Self, KeyFileError> {
        let ring = Keyring::load(path)?;
        if ring.keys.len() != 1 {
            return Err(KeyFileError::Line {
                line: 0,
                what: format!("an agent's key file holds one credential, this one {}", ring.keys.len()),
            });
        }
        Ok(ring.keys.into_values().next().expect("one key"))
    }
}

/// The envelope's agent after the magic, length and version checks.
fn check_envelope(bytes: &[u8]) -> Result<u32, SealError> {
    if !is_sealed(bytes) {
        return Err(SealError::Unsigned);
    }
    if bytes.len() < SEAL_BYTES {
        return Err(SealError::TooShort(bytes.len()));
    }
    if bytes[4] != SEAL_VERSION {
        return Err(SealError::Version { found: bytes[4] });
    }
    Ok(envelope_agent(bytes).expect("sealed and long enough"))
}

/// The credentials of every agent of a swarm (the broker's).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Keyring {
    keys: BTreeMap<u32, AgentKey>,
}

impl Keyring {
    /// A keyring of these credentials (a later key of the same agent replaces an earlier).
    pub fn new(keys: impl IntoIterator<Item = AgentKey>) -> Self {
        Self { keys: keys.into_iter().map(|k| (k.agent, k)).collect() }
    }

    /// Fresh random keys for these agents.
    pub fn generate(agents: impl IntoIterator<Item = u32>) -> Self {
        Self::new(agents.into_iter().map(AgentKey::generate))
    }

    /// Agents holding a credential.
    pub fn len(&self) -> usize {
        self.keys.len()
    }

    /// Whether no agent holds one.
    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    /// The credential of `agent`.
    pub fn get(&self, agent: u32) -> Option<&AgentKey> {
        self.keys.get(&agent)
    }

    /// Every credential, by agent.
    pub fn keys(&self) -> impl Iterator<Item = &AgentKey> {
        self.keys.values()
    }

    /// The sending agent and the keyframe message inside `bytes`, if an agent of the ring
    /// sealed it for the broker.
    pub fn open<'a>(&self, bytes: &'a [u8]) -> Result<(u32, &'a [u8]), SealError> {
        let agent = check_envelope(bytes)?;
        let key = self.keys.get(&agent).ok_or(SealError::UnknownAgent(agent))?;
        Ok((agent, key.open(Direction::ToBroker, bytes)?))
    }

    /// Parse key file text.
    pub fn parse(text: &str) -> Result<Self, KeyFileError> {
        let mut keys = BTreeMap::new();
        for (n, raw) in text.lines().enumerate() {
            let line = raw.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let bad = |what: String| KeyFileError::Line { line: n + 1, what };
            let mut fields = line.split_whitespace();
            let (Some(agent), Some(key), None) = (fields.next(), fields.next(), fields.next()) else {
                return Err(bad("expected `<agent> <64 hex digits>`".into()));
            };
            let agent: u32 = agent.parse().map_err(|e| bad(format!("agent number {agent:?}: {e}")))?;
            let mut bytes = [0u8; KEY_BYTES];
            hex::decode_to_slice(key, &mut bytes).map_err(|e| bad(format!("key of agent {agent}: {e}")))?;
            if keys.insert(agent, AgentKey::new(agent, bytes)).is_some() {
                return Err(bad(format!("agent {agent} has a second credential")));
            }
        }
        if keys.is_empty() {
            return Err(KeyFileError::Empty);
        }
        Ok(Self { keys })
    }

    /// Read a key file.
    pub fn load(path: &Path) -> Result<Self, KeyFileError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| KeyFileError::Io { path: path.to_owned(), source })?;
        Self::parse(&text)
    }

    /// The key file text of these credentials.
    pub fn to_text(&self) -> String {
        let mut s = String::from("# findernet credentials: <agent> <key, 64 hex digits>. Keep secret.\n");
        for k in self.keys.values() {
            s.push_str(&k.to_line());
            s.push('\n');
        }
        s
    }

    /// Write a key file readable by its owner only: written to a new file beside it, then
    /// renamed over it, so a failure midway leaves the old file whole, and an old file's
    /// looser permissions are not kept.
    pub fn save(&self, path: &Path) -> Result<(), KeyFileError> {
        use std::io::Write;
        use std::os::unix::fs::OpenOptionsExt;
        let io = |source| KeyFileError::Io { path: path.to_owned(), source };
        let name = path.file_name().ok_or_else(|| io(std::io::Error::other("not a file name")))?;
        let mut temp_name = std::ffi::OsString::from(".");
        temp_name.push(name);
        temp_name.push(format!(".{}.tmp", std::process::id()));
        let temp = path.with_file_name(temp_name);
        let written = (|| {
            let mut f = std::fs::OpenOptions::new().write(true).create_new(true).mode(0o600).open(&temp)?;
            f.write_all(self.to_text().as_bytes())?;
            f.sync_all()?;
            std::fs::rename(&temp, path)
        })();
        if written.is_err() {
            let _ = std::fs::remove_file(&temp);
        }
        written.map_err(io)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sealed_message_opens_with_the_agents_key_only() {
        let ring = Keyring::generate([1, 2]);
        let msg = b"a keyframe".to_vec();
        let sealed = ring.get(1).unwrap().seal(Direction::ToBroker, &msg);
        assert_eq!(sealed.len(), msg.len() + SEAL_BYTES);
        assert_eq!(ring.open(&sealed), Ok((1, &msg[..])));
        // Another agent's key does not open it, nor does a stranger's.
        assert_eq!(ring.get(2).unwrap().open(Direction::ToBroker, &sealed), Err(SealError::UnknownAgent(1)));
        let stranger = AgentKey::generate(1);
        assert_eq!(stranger.open(Direction::ToBroker, &sealed), Err(SealError::BadSignature(1)));
        assert_eq!(Keyring::new([stranger]).open(&sealed), Err(SealError::BadSignature(1)));
        assert_eq!(Keyring::generate([3]).open(&sealed), Err(SealError::UnknownAgent(1)));
    }

    /// A keyframe does not open as a reply, nor a reply as a keyframe: an agent's own
    /// message echoed back to it, or a reply sent to the broker, is refused.
    #[test]
    fn the_direction_is_part_of_the_seal() {
        let key = AgentKey::generate(4);
        let ring = Keyring::new([key.clone()]);
        let keyframe = key.seal(Direction::ToBroker, b"keyframe");
        let reply = key.seal(Direction::ToAgent, b"reply");
        assert_eq!(key.open(Direction::ToAgent, &keyframe), Err(SealError::BadSignature(4)));
        assert_eq!(ring.open(&reply), Err(SealError::BadSignature(4)));
        assert_eq!(key.open(Direction::ToAgent, &reply), Ok(&b"reply"[..]));
        assert_eq!(ring.open(&keyframe), Ok((4, &b"keyframe"[..])));
    }

    #[test]
    fn every_changed_byte_breaks_the_seal() {
        let key = AgentKey::generate(7);
        let ring = Keyring::new([key.clone(), AgentKey::generate(8)]);
        let sealed = key.seal(Direction::ToBroker, b"0123456789");
        for i in 0..sealed.len() {
            let mut bad = sealed.clone();
            bad[i] ^= 0x01;
            assert!(ring.open(&bad).is_err(), "byte {i} changed and the message still opened");
        }
        // Changing the agent number to another agent of the ring is caught by the tag.
        let mut other = sealed.clone();
        other[5..9].copy_from_slice(&8u32.to_le_bytes());
        assert_eq!(ring.open(&other), Err(SealError::BadSignature(8)));
    }

    #[test]
    fn unsigned_short_and_other_version_are_named() {
        let ring = Keyring::generate([1]);
        assert_eq!(ring.open(b"FNKF...."), Err(SealError::Unsigned));
        assert_eq!(ring.open(b"FNSG\x01\x01\x00"), Err(SealError::TooShort(7)));
        let mut sealed = ring.get(1).unwrap().seal(Direction::ToBroker, b"x");
        sealed[4] = 9;
        assert_eq!(ring.open(&sealed), Err(SealError::Version { found: 9 }));
        assert_eq!(SealError::Unsigned.reason(), "unsigned");
    }

    #[test]
    fn key_files_round_trip_and_bad_lines_are_named() {
        let ring = Keyring::generate([3, 1, 2]);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("swarm.keys");
        ring.save(&path).unwrap();
        assert_eq!(Keyring::load(&path).unwrap(), ring);
        use std::os::unix::fs::PermissionsExt;
        assert_eq!(std::fs::metadata(&path).unwrap().permissions().mode() & 0o777, 0o600);
        // Saved over a world-readable file: the new one is the owner's only, and no
        // temporary file is left beside it.
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        let again = Keyring::generate([5, 6]);
        again.save(&path).unwrap();
        assert_eq!(Keyring::load(&path).unwrap(), again);
        assert_eq!(std::fs::metadata(&path).unwrap().permissions().mode() & 0o777, 0o600);
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
        let one = dir.path().join("agent1.key");
        Keyring::new([ring.get(1).unwrap().clone()]).save(&one).unwrap();
        assert_eq!(&AgentKey::load(&one).unwrap(), ring.get(1).unwrap());
        assert!(AgentKey::load(&path).is_err(), "an agent's file holds one key");

        let err = Keyring::parse("# c\n1 00ff\n").unwrap_err().to_string();
        assert!(err.contains("line 2") && err.contains("agent 1"), "{err}");
        let err = Keyring::parse(&format!("x {}\n", "0".repeat(64))).unwrap_err().to_string();
        assert!(err.contains("agent number"), "{err}");
        let line = format!("1 {}\n", "a".repeat(64));
        assert!(Keyring::parse(&format!("{line}{line}")).unwrap_err().to_string().contains("second credential"));
        assert!(matches!(Keyring::parse("# nothing\n"), Err(KeyFileError::Empty)));
    }

    #[test]
    fn the_key_never_shows_in_debug_output() {
        let key = AgentKey::new(5, [0xab; KEY_BYTES]);
        assert!(!format!("{key:?}").contains("abab"));
    }
}
