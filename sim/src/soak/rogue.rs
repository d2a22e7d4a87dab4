//! The rogue publisher: a process on the keyframe channel that sends only damaged
//! messages (random bytes, truncated or bit-flipped keyframes, a wrong wire version, an
//! oversized message, non-finite numbers, a latent of the wrong shape), to check that the
//! broker refuses each with a counted reason and keeps serving everybody else.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use findernet::codec::{Keyframe, MAX_MESSAGE_BYTES, OLDEST_WIRE_VERSION, QuantisedLatent, WIRE_VERSION};
use findernet::geom::GroundFrame;
use findernet_link::ipc::{IpcAgent, IpcSettings};
use findernet_link::{AgentLink, LinkError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// The agent number the rogue sends as (its replies, if any, go nowhere).
pub const ROGUE_AGENT: u32 = 4242;

/// The kinds of damage, and the broker's reason each should be refused with.
pub const DAMAGE: [(&str, &[&str]); 7] = [
    ("garbage", &["bad_magic", "too_short"]),
    ("truncated", &["checksum", "too_short"]),
    ("bit_flip", &["checksum", "bad_magic", "wrong_version"]),
    ("wrong_version", &["wrong_version"]),
    ("oversized", &["too_large"]),
    ("non_finite", &["non_finite"]),
    ("wrong_shape", &["does_not_fit_model"]),
];

/// What the rogue sent.
#[derive(Clone, Debug, Default, Serialize, serde::Deserialize)]
pub struct RogueStats {
    /// Messages delivered, by kind of damage.
    pub sent: BTreeMap<String, u64>,
}

fn keyframe(rng: &mut ChaCha8Rng, seq: u64, shape: [u16; 3]) -> Keyframe {
    let n = shape.iter().map(|&s| s as usize).product::<usize>();
    let latent: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
    Keyframe {
        agent: ROGUE_AGENT,
        seq,
        stamp_ns: 0,
        odometry: None,
        ground: GroundFrame { height: 1.5, ..GroundFrame::default() },
        latent: QuantisedLatent::quantise(&latent, shape),
    }
}

/// Recompute the trailing CRC-32 after an edit, so only the intended damage remains.
fn fix_checksum(bytes: &mut [u8]) {
    let n = bytes.len() - 4;
    let crc = crc32fast::hash(&bytes[..n]);
    bytes[n..].copy_from_slice(&crc.to_le_bytes());
}

/// One damaged message of kind `kind` (an index into [`DAMAGE`]); `shape` is the model's
/// latent shape (a message of another shape is the "wrong_shape" damage).
pub fn damaged(kind: usize, rng: &mut ChaCha8Rng, seq: u64, shape: [u16; 3]) -> Vec<u8> {
    match DAMAGE[kind].0 {
        "garbage" => (0..rng.random_range(0..2000)).map(|_| rng.random()).collect(),
        "truncated" => {
            let b = keyframe(rng, seq, shape).encode();
            b[..rng.random_range(0..b.len())].to_vec()
        }
        "bit_flip" => {
            let mut b = keyframe(rng, seq, shape).encode();
            let i = rng.random_range(0..b.len() * 8);
            b[i / 8] ^= 1 << (i % 8);
            b
        }
        "wrong_version" => {
            let mut b = keyframe(rng, seq, shape).encode();
            // A version outside the ones this build reads (OLDEST_WIRE_VERSION..=WIRE_VERSION).
            let unread = 256 - usize::from(WIRE_VERSION - OLDEST_WIRE_VERSION + 1);
            b[4] = WIRE_VERSION.wrapping_add(rng.random_range(1..=unread) as u8);
            fix_checksum(&mut b);
            b
        }
        "oversized" => {
            let mut b = b"FNKF".to_vec();
            b.push(WIRE_VERSION);
            b.extend((0..MAX_MESSAGE_BYTES + 1000).map(|_| rng.random::<u8>()));
            b
        }
        "non_finite" => {
            let k = keyframe(rng, seq, shape);
            Keyframe { ground: GroundFrame { roll: f64::NAN, ..k.ground }, ..k }.encode()
        }
        _ => keyframe(rng, seq, [shape[0], shape[1] / 2, shape[2] / 2]).encode(),
    }
}

/// Send damaged messages over the link with prefix `prefix`, `rate` per second, until
/// `until_ms` (Unix ms) or a stop request; counters to `stats` at the end.
pub fn run(prefix: &str, rate: f64, until_ms: u64, shape: [u16; 3], stats: Option<&Path>) -> Result<()> {
    // A larger message limit than the agents' on this end, so "oversized" reaches the broker.
    let settings = IpcSettings { prefix: prefix.into(), max_message: 4 * MAX_MESSAGE_BYTES, ..IpcSettings::default() };
    let mut link = IpcAgent::connect(ROGUE_AGENT, &settings)?;
    let mut rng = ChaCha8Rng::seed_from_u64(until_ms);
    let mut st = RogueStats::default();
    let period = Duration::from_secs_f64(1.0 / rate.max(1e-3));
    let start = Instant::now();
    let mut k = 0u64;
    while findernet_agent::journal::unix_ms() < until_ms {
        let kind = (k as usize) % DAMAGE.len();
        let bytes = damaged(kind, &mut rng, k, shape);
        match link.send_keyframe(bytes.len(), &mut |out| out.copy_from_slice(&bytes)) {
            Ok(()) => *st.sent.entry(DAMAGE[kind].0.into()).or_default() += 1,
            Err(LinkError::Stopped) => break,
            Err(e) => tracing::debug!(error = %e, "rogue message not delivered"),
        }
        k += 1;
        let mut stop = false;
        let _ = link
            .receive_replies((start + period * k as u32).saturating_duration_since(Instant::now()), &mut |_| {})
            .map_err(|e| stop = matches!(e, LinkError::Stopped));
        if stop {
            break;
        }
    }
    if let Some(p) = stats {
        std::fs::write(p, serde_json::to_string_pretty(&st)?).with_context(|| p.display().to_string())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use findernet::codec::CodecError;

    /// Every kind of damage is refused by the keyframe decoder with one of its expected
    /// reasons, except the wrong shape, which decodes and is refused by the broker's model
    /// check instead.
    #[test]
    fn each_damage_is_refused_for_its_reason() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let shape = [4, 32, 32];
        for _ in 0..20 {
            for (kind, (name, reasons)) in DAMAGE.iter().enumerate() {
                let b = damaged(kind, &mut rng, 1, shape);
                match Keyframe::decode(&b) {
                    Ok(kf) => assert!(*name == "wrong_shape" && kf.latent.shape != shape, "{name} decoded"),
                    Err(e) => {
                        let r = findernet_broker::service::reason(&e);
                        assert!(reasons.contains(&r), "{name}: refused as {r} ({e})");
                        assert!(!matches!(e, CodecError::Shape { .. }) || *name == "wrong_shape");
                    }
                }
            }
        }
    }
}
