use std::io::Cursor;

use nalgebra::{Isometry3, Vector3};

use super::*;
use crate::cloud::{Point, read_kitti_bin};

/// Scans of `n` points each: distinct values, so any reordering or loss shows.
fn scans(count: usize, n: usize) -> Vec<Vec<Point>> {
    (0..count)
        .map(|s| {
            (0..n)
                .map(|i| Point { x: i as f32 * 0.01, y: s as f32, z: -(i as f32) * 0.001, intensity: (i % 256) as f32 })
                .collect()
        })
        .collect()
}

fn pose(k: usize) -> Isometry3<f64> {
    Isometry3::new(Vector3::new(k as f64, 0.5 * k as f64, 10.0), Vector3::new(0.0, 0.0, 0.1 * k as f64))
}

/// A flight of these scans at 10 Hz (stamps from 1 s) with truth and odometry at 20 Hz.
fn flight(clouds: &[Vec<Point>]) -> Vec<u8> {
    let mut w = FlightWriter::new(Cursor::new(Vec::new()), FlightTopics::default()).unwrap();
    for (k, c) in clouds.iter().enumerate() {
        let t = 1_000_000_000 + k as u64 * 100_000_000;
        w.odometry(t, &pose(2 * k), [0.01; 6]).unwrap();
        w.cloud(t, c).unwrap();
        w.truth(t, &pose(k)).unwrap();
        w.odometry(t + 50_000_000, &pose(2 * k + 1), [0.01; 6]).unwrap();
    }
    w.finish().unwrap().into_inner()
}

fn saved(bytes: &[u8]) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("flight.mcap");
    std::fs::write(&path, bytes).unwrap();
    (dir, path)
}

/// A real KITTI scan written into a bag and replayed comes back point for point, with its
/// stamp and the odometry at its stamp; the topics are listed with their counts.
#[test]
fn real_kitti_scan_round_trips_through_a_bag() {
    let dir = crate::cloud::real_data_dir().join("kitti00_samples");
    let scan = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|e| e == "bin"))
        .expect("a KITTI scan");
    let real = read_kitti_bin(&scan).unwrap().cloud.points;
    let clouds = vec![real.clone(), real[..1000].to_vec()];
    let (_dir, path) = saved(&flight(&clouds));
    let seq = BagSequence::open(&path, &BagTopics::default()).unwrap();
    assert_eq!((seq.len(), seq.topic.as_str(), seq.damage.as_deref()), (2, "/lidar/points", None));
    assert_eq!(seq.read_scan(0).unwrap().cloud.points, real);
    assert_eq!(seq.read_scan(1).unwrap().cloud.points.len(), 1000);
    // Back to the start after the end: the reader starts the bag again.
    assert_eq!(seq.read_scan(0).unwrap().cloud.points, real);
    assert!((seq.times[1] - 1.1).abs() < 1e-9, "{:?}", seq.times);
    let odo = seq.odometry.as_ref().expect("the only Odometry topic");
    assert!((odo[1].translation.vector - pose(2).translation.vector).norm() < 1e-9);
    let (topics, damage) = summarise(open(&path).unwrap());
    assert!(damage.is_none());
    let count = |t: &str| topics.iter().find(|s| s.channel.topic == t).map(|s| (s.messages, s.channel.schema.clone()));
    assert_eq!(count("/lidar/points"), Some((2, POINT_CLOUD2.to_string())));
    assert_eq!(count("/odometry"), Some((4, ODOMETRY.to_string())));
    assert_eq!(count("/ground_truth/pose"), Some((2, POSE_STAMPED.to_string())));
}

/// Odometry between two messages is interpolated; a scan beyond the odometry's last
/// message by more than 0.1 s leaves the sequence without odometry.
#[test]
fn odometry_is_interpolated_and_must_cover_every_scan() {
    let track = vec![(0.0, pose(0)), (1.0, pose(2))];
    let mid = pose_at(&track, 0.5).unwrap();
    assert!((mid.translation.vector - Vector3::new(1.0, 0.5, 10.0)).norm() < 1e-9);
    assert!(pose_at(&track, 1.05).is_some() && pose_at(&track, 1.2).is_none());
}

/// A bag cut short gives up the scans of its whole chunks before the cut and names the
/// damage; a chunk whose bytes were changed fails its CRC and ends the bag there.
#[test]
fn damaged_bags_keep_the_scans_before_the_damage() {
    let clouds = scans(5, 60_000);
    let bytes = flight(&clouds);
    let (_d, cut) = saved(&bytes[..bytes.len() * 3 / 5]);
    let seq = BagSequence::open(&cut, &BagTopics::default()).unwrap();
    assert!((1..5).contains(&seq.len()), "{} scans", seq.len());
    assert!(seq.damage.as_deref().is_some_and(|d| d.contains("damaged MCAP")), "{:?}", seq.damage);
    for (k, cloud) in clouds.iter().enumerate().take(seq.len()) {
        assert_eq!(&seq.read_scan(k).unwrap().cloud.points, cloud);
    }
    let mut flipped = bytes.clone();
    let at = bytes.len() * 3 / 5;
    flipped[at] ^= 0x40;
    let (_d2, bad) = saved(&flipped);
    let seq = BagSequence::open(&bad, &BagTopics::default()).unwrap();
    assert!(
        seq.len() < 5 && seq.damage.as_deref().is_some_and(|d| d.to_lowercase().contains("crc")),
        "{:?}",
        seq.damage
    );
}

/// Topic choice: several point-cloud topics need --topic, an unknown one is named with the
/// alternatives, and a cloud topic in another message encoding is refused by its encoding.
#[test]
fn topics_are_chosen_or_refused_by_name() {
    let mut w = mcap::Writer::new(Cursor::new(Vec::new())).unwrap();
    let text = ros::schema_text(POINT_CLOUD2).unwrap();
    let schema = w.add_schema(POINT_CLOUD2, "ros2msg", text.as_bytes()).unwrap();
    let header = ros::Header { stamp_ns: 5, frame_id: "l".into() };
    let msg = PointCloud2::encode(&header, &scans(1, 10)[0]);
    for (k, (topic, enc)) in [("/a", "cdr"), ("/b", "cdr"), ("/j", "json")].into_iter().enumerate() {
        let ch = w.add_channel(schema, topic, enc, &Default::default()).unwrap();
        let h = mcap::records::MessageHeader { channel_id: ch, sequence: k as u32, log_time: 5, publish_time: 5 };
        w.write_to_known_channel(&h, &msg).unwrap();
    }
    w.finish().unwrap();
    let (_d, path) = saved(&w.into_inner().into_inner());
    let open_with =
        |t: Option<&str>| BagSequence::open(&path, &BagTopics { points: t.map(String::from), odometry: None });
    let e = open_with(None).unwrap_err().to_string();
    assert!(e.contains("2 point-cloud topics") && e.contains("/a") && e.contains("/b"), "{e}");
    assert_eq!(open_with(Some("/b")).unwrap().read_scan(0).unwrap().cloud.points, scans(1, 10)[0]);
    let e = open_with(Some("/c")).unwrap_err().to_string();
    assert!(e.contains("no topic /c") && e.contains("/a"), "{e}");
    let e = open_with(Some("/j")).unwrap_err().to_string();
    assert!(e.contains("json encoding"), "{e}");
}
