//! Fuzzing of every decoder of untrusted bytes: the keyframe message, the broker's messages
//! (loop reply, acknowledgement), every point-cloud and text reader, the CDR messages of a
//! ROS 2 bag and the MCAP bag reader.
//!
//! Structure-aware: each case takes a valid input (a seed) and damages it with a few random
//! edits (bit flips, byte writes, cuts, insertions, deletions, duplications); for framed
//! messages the checksum is then fixed half of the time, so the damage reaches the body
//! parser instead of stopping at the CRC. A decoder passes when it returns (`Ok` or a typed
//! error) without a panic, an abort or a hang.
//!
//! Cases per target: `FINDERNET_FUZZ_CASES` (default 2000, what CI runs); for a long run:
//! `FINDERNET_FUZZ_CASES=1500000 cargo test --release -p findernet --test fuzz`. Inputs that
//! once failed are kept in `tests/fuzz-corpus/<target>/` and replayed on every run.

use std::path::Path;

use findernet::cloud::poses::{parse_kitti_calib_tr, parse_kitti_poses};
use findernet::cloud::{
    PlyEncoding, Point, PointCloud, kitti_bin_bytes, parse_kitti_bin, parse_nclt_bin, parse_pcd, parse_ply, ply_bytes,
};
use findernet::codec::reply::KeyframeId;
use findernet::codec::{Ack, AckStatus, BrokerMessage, Keyframe, LoopReply, QuantisedLatent};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};

/// One edit of a byte string.
#[derive(Clone, Debug)]
enum Edit {
    Flip(usize, u8),
    Set(usize, u8),
    Cut(usize),
    Insert(usize, Vec<u8>),
    Delete(usize, usize),
    Duplicate(usize, usize),
}

fn edit() -> impl Strategy<Value = Edit> {
    let at = any::<usize>();
    prop_oneof![
        (at, 0u8..8).prop_map(|(i, b)| Edit::Flip(i, b)),
        (at, any::<u8>()).prop_map(|(i, v)| Edit::Set(i, v)),
        at.prop_map(Edit::Cut),
        (at, proptest::collection::vec(any::<u8>(), 1..32)).prop_map(|(i, v)| Edit::Insert(i, v)),
        (at, 1usize..64).prop_map(|(i, n)| Edit::Delete(i, n)),
        (at, 1usize..64).prop_map(|(i, n)| Edit::Duplicate(i, n)),
    ]
}

fn apply(mut b: Vec<u8>, edits: &[Edit]) -> Vec<u8> {
    for e in edits {
        let n = b.len().max(1);
        match e {
            Edit::Flip(i, bit) if !b.is_empty() => b[i % n] ^= 1 << bit,
            Edit::Set(i, v) if !b.is_empty() => b[i % n] = *v,
            Edit::Cut(i) => b.truncate(i % (n + 1)),
            Edit::Insert(i, v) => {
                let at = i % (b.len() + 1);
                b.splice(at..at, v.iter().copied());
            }
            Edit::Delete(i, k) if !b.is_empty() => {
                let at = i % n;
                b.drain(at..(at + k).min(b.len()));
            }
            Edit::Duplicate(i, k) if !b.is_empty() => {
                let at = i % n;
                let part: Vec<u8> = b[at..(at + k).min(b.len())].to_vec();
                b.splice(at..at, part);
            }
            _ => {}
        }
    }
    b
}

/// Recompute a framed message's trailing CRC-32.
fn fix_crc(b: &mut [u8]) {
    if b.len() >= 9 {
        let n = b.len() - 4;
        let crc = crc32fast::hash(&b[..n]);
        b[n..].copy_from_slice(&crc.to_le_bytes());
    }
}

fn cases() -> u32 {
    std::env::var("FINDERNET_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(2000)
}

/// Replay the kept corpus of `target`, then fuzz `decode` from `seeds`.
fn fuzz(target: &str, seeds: Vec<Vec<u8>>, framed: bool, decode: impl Fn(&[u8])) {
    let corpus = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz-corpus").join(target);
    if let Ok(entries) = std::fs::read_dir(&corpus) {
        for e in entries.flatten() {
            decode(&std::fs::read(e.path()).expect("corpus file"));
        }
    }
    for s in &seeds {
        decode(s);
    }
    let strategy = (0..seeds.len(), proptest::collection::vec(edit(), 1..6), any::<bool>());
    let mut runner = TestRunner::new(Config { cases: cases(), failure_persistence: None, ..Config::default() });
    let result = runner.run(&strategy, |(k, edits, fix)| {
        let mut b = apply(seeds[k].clone(), &edits);
        if framed && fix {
            fix_crc(&mut b);
        }
        decode(&b);
        Ok(())
    });
    if let Err(e) = result {
        panic!("{target}: a decoder failed: {e} (add the minimal input to {})", corpus.display());
    }
}

fn keyframe(shape: [u16; 3], bits: u8, odometry: bool) -> Keyframe {
    let n = shape.iter().map(|&s| s as usize).product::<usize>();
    let latent: Vec<f32> = (0..n).map(|i| ((i * 7919) % 113) as f32 / 17.0 - 3.0).collect();
    Keyframe {
        agent: 3,
        seq: 77,
        stamp_ns: 1_234_567_890,
        odometry: odometry.then_some(findernet::codec::Odometry {
            pose: [1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0],
            step_sigma: [0.01, 0.01, 0.01, 0.05, 0.05, 0.05],
        }),
        ground: findernet::geom::GroundFrame { roll: 0.01, pitch: -0.02, height: 1.7 }.f32_rounded(),
        latent: QuantisedLatent::quantise_bits(&latent, shape, bits),
    }
}

/// A keyframe whose latent is like the encoder's (smooth bumps with noise over a constant
/// background), which the context coder compresses best.
fn latent_like_keyframe() -> Keyframe {
    let latent: Vec<f32> = (0..3 * 16 * 16)
        .map(|i| {
            let (c, y, x) = (i / 256, (i / 16) % 16, i % 16);
            let bump = ((x as f32 / 4.0 + c as f32).sin() * (y as f32 / 5.0).cos()).max(0.0);
            0.3 + bump * (1.0 + ((i * 7919) % 13) as f32 / 13.0)
        })
        .collect();
    Keyframe { latent: QuantisedLatent::quantise_bits(&latent, [3, 16, 16], 6), ..keyframe([1, 1, 1], 6, false) }
}

#[test]
fn fuzz_keyframe_decoder() {
    let modelled = latent_like_keyframe();
    assert_eq!(modelled.encoded().coder(), "context", "one seed reaches the context coder's decoder");
    let seeds = vec![
        keyframe([4, 32, 32], 6, false).encode(),
        keyframe([4, 32, 32], 8, true).encode(),
        keyframe([1, 2, 2], 3, false).encode(),
        modelled.encode(),
        // A version 3 message of the build before the context coder (zstd payload).
        include_bytes!("fixtures/keyframe_v3_world5.kf").to_vec(),
    ];
    fuzz("keyframe", seeds, true, |b| {
        let _ = Keyframe::decode(b);
    });
}

#[test]
fn fuzz_broker_message_decoder() {
    let reply = LoopReply {
        query: KeyframeId { agent: 1, seq: 2 },
        matched: KeyframeId { agent: 0, seq: 9 },
        transform: nalgebra::Isometry3::identity(),
        distance: 0.5,
        inliers: 12,
    };
    let ack = Ack { keyframe: KeyframeId { agent: 5, seq: 1 << 33 }, status: AckStatus::Duplicate };
    fuzz("broker_message", vec![reply.encode(), ack.encode()], true, |b| {
        let _ = BrokerMessage::decode(b);
    });
}

fn cloud() -> PointCloud {
    PointCloud::from_points(
        (0..40).map(|i| Point::new(i as f32 * 0.5, -(i as f32), 0.25 * i as f32, (i % 7) as f32 / 7.0)).collect(),
    )
}

#[test]
fn fuzz_kitti_and_nclt_readers() {
    let path = Path::new("fuzz.bin");
    let seeds = vec![kitti_bin_bytes(&cloud()), vec![0u8; 8 * 20]];
    fuzz("bin", seeds, false, |b| {
        let _ = parse_kitti_bin(b, path);
        let _ = parse_nclt_bin(b, path);
    });
}

#[test]
fn fuzz_pcd_reader() {
    let header = |data: &str, n: usize| {
        format!(
            "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n"
        )
    };
    let mut ascii = header("ascii", 3).into_bytes();
    ascii.extend(b"1 2 3 0.5\n4 5 6 0.25\n-1 -2 -3 1\n");
    let mut binary = header("binary", 3).into_bytes();
    for v in [1.0f32, 2.0, 3.0, 0.5, 4.0, 5.0, 6.0, 0.25, -1.0, -2.0, -3.0, 1.0] {
        binary.extend(v.to_le_bytes());
    }
    fuzz("pcd", vec![ascii, binary], false, |b| {
        let _ = parse_pcd(b, Path::new("fuzz.pcd"));
    });
}

#[test]
fn fuzz_ply_reader() {
    let c = cloud();
    let seeds = [PlyEncoding::Ascii, PlyEncoding::BinaryLittleEndian, PlyEncoding::BinaryBigEndian]
        .into_iter()
        .map(|e| ply_bytes(&c, e))
        .collect();
    fuzz("ply", seeds, false, |b| {
        let _ = parse_ply(b, Path::new("fuzz.ply"));
    });
}

#[test]
fn fuzz_pose_and_calibration_readers() {
    let poses = b"1 0 0 0 0 1 0 0 0 0 1 0\n0.99 -0.01 0 1.5 0.01 0.99 0 -2 0 0 1 0.1\n".to_vec();
    let calib = b"00-02: Tr: 1 0 0 0.1 0 1 0 0.2 0 0 1 0.3\n03: Tr: 1 0 0 0 0 1 0 0 0 0 1 0\n".to_vec();
    fuzz("text", vec![poses, calib], false, |b| {
        let text = String::from_utf8_lossy(b);
        let _ = parse_kitti_poses(&text, Path::new("fuzz.txt"));
        let _ = parse_kitti_calib_tr(&text, Path::new("fuzz.txt"), Some(1));
    });
}

#[test]
fn fuzz_cdr_message_decoders() {
    use findernet::bag::ros::{Header, ODOMETRY, POSE_STAMPED};
    use findernet::bag::{PointCloud2, StampedPose};
    let header = Header { stamp_ns: 1_700_000_000_000_000_123, frame_id: "lidar".into() };
    let pose = StampedPose { header: header.clone(), pose: nalgebra::Isometry3::identity() };
    let seeds = vec![
        PointCloud2::encode(&header, &cloud().points),
        pose.encode_pose_stamped(),
        pose.encode_odometry("base", [0.1; 6]),
    ];
    fuzz("cdr", seeds, false, |b| {
        let _ = PointCloud2::decode(b);
        let _ = StampedPose::decode(ODOMETRY, b);
        let _ = StampedPose::decode(POSE_STAMPED, b);
    });
}

#[test]
fn fuzz_mcap_bag_reader() {
    use findernet::bag::{BagReader, FlightTopics, FlightWriter};
    let bag = |whole: bool| {
        let mut w = FlightWriter::new(std::io::Cursor::new(Vec::new()), FlightTopics::default()).expect("writer");
        for k in 0..3u64 {
            w.cloud(k * 100_000_000, &cloud().points).expect("cloud");
            w.truth(k * 100_000_000, &nalgebra::Isometry3::identity()).expect("truth");
        }
        let bytes = w.finish().expect("finish").into_inner();
        if whole { bytes } else { bytes[..bytes.len() / 2].to_vec() }
    };
    fuzz("mcap", vec![bag(true), bag(false)], false, |b| {
        let reader = BagReader::new(std::io::Cursor::new(b), "fuzz.mcap");
        for m in reader.take(64) {
            if let Ok(m) = m
                && m.channel.topic == "/lidar/points"
            {
                let _ = findernet::bag::PointCloud2::decode(&m.data);
            }
        }
    });
}
