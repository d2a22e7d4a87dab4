use super::sequence::{BevProtocol, BevSequence, SequenceError};
use super::*;
use crate::canon::canonicalise;
use crate::cloud::{read_cloud, real_data_dir};
use crate::dem::{Dem, DemConfig};

fn level(p: u8) -> u8 {
    (p as f32 / LEVEL_GREY).round() as u8
}

/// The recipe: one count per occupied 0.4 m voxel, capped at 10, scaled so the fullest
/// cell is 255; BEVPlace's layout (forward up, left left); points outside the crop and
/// non-finite points are dropped.
#[test]
fn density_recipe_counts_voxels_in_bevplace_layout() {
    let mut pts: Vec<[f32; 3]> = (0..12).map(|k| [10.2, 0.2, -1.0 + 0.4 * k as f32]).collect();
    // Two points in one voxel count once.
    pts.extend([[-3.0, 5.0, 0.1], [-3.05, 5.05, 0.15], [30.0, 0.0, 0.0], [0.0, 0.0, 26.0], [f32::NAN, 1.0, 1.0]]);
    let img = density_image(pts, &DensityConfig::default());
    assert_eq!(img.side, 151);
    // row = 75 - floor(10.2 / 0.4) = 50, col = 75 - floor(0.2 / 0.4) = 75.
    assert_eq!(img.at(50, 75), 255, "ten or more voxels are the full level");
    // row = 75 - floor(-7.5) = 83, col = 75 - floor(12.5) = 63.
    assert_eq!(level(img.at(83, 63)), 1, "one voxel is level 1 (grey {})", img.at(83, 63));
    assert_eq!(img.occupied(), 2, "the crop and NaN points add nothing");
    assert_eq!(density_image(std::iter::empty(), &DensityConfig::default()).occupied(), 0);
}

/// A scan's density image in its canonical frame without the ground: the real KITTI 00
/// scans 0-5 each look most like BEVPlace's image of the same frame, among those frames and
/// three far away ones, and overlap it substantially.
#[test]
fn real_scans_meet_the_bevplace_images_of_their_frames() {
    let real = real_data_dir();
    let image = |k: usize| BevImage::read_png(&real.join(format!("kitti_bev/00/imgs/{k:06}.png"))).unwrap();
    let others: Vec<usize> = vec![0, 1, 2, 3, 4, 5, 400, 1200, 2000];
    let refs: Vec<BevImage> = others.iter().map(|&k| image(k)).collect();
    for frame in 0..6 {
        let cloud = read_cloud(&real.join(format!("kitti_consecutive_patchwork/{frame:06}.bin"))).unwrap().cloud;
        let ours = density_from_scan(&cloud, &canonicalise(&cloud).unwrap(), &DensityConfig::default());
        let iou = |b: &BevImage| {
            let both = ours.pixels.iter().zip(&b.pixels).filter(|(a, b)| **a > 0 && **b > 0).count();
            let any = ours.pixels.iter().zip(&b.pixels).filter(|(a, b)| **a > 0 || **b > 0).count();
            both as f64 / any as f64
        };
        let scores: Vec<f64> = refs.iter().map(iou).collect();
        let best = scores.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).unwrap().0;
        assert_eq!(others[best], frame, "frame {frame}: IoU {scores:?}");
        assert!(scores[frame] > 0.35, "frame {frame}: IoU {:.3} with its own image", scores[frame]);
    }
}

/// A quarter turn counter-clockwise moves what is ahead of the sensor to its left, and a
/// turn and its inverse give back the image inside the 25 m disc.
#[test]
fn rotation_turns_about_the_sensor() {
    let mut img = BevImage::empty(151);
    img.pixels[50 * 151 + 75] = 255; // 10 m ahead
    let turned = img.rotated(std::f32::consts::FRAC_PI_2);
    // The pixel centred at (10.2, 0.2) m goes to (-0.2, 10.2) m: row 76, col 50.
    assert_eq!(turned.at(76, 50), 255, "occupied: {:?}", occupied_at(&turned));
    assert_eq!(turned.occupied(), 1);
    let real = BevImage::read_png(&real_data_dir().join("kitti_bev/05/imgs/000540.png")).unwrap().masked_to_disc(62.5);
    let back = real.rotated(0.7).rotated(-0.7);
    let kept = real.pixels.iter().zip(&back.pixels).filter(|(a, b)| **a > 0 && a == b).count();
    // Two nearest-neighbour resamplings move some pixels by one.
    assert!(kept as f64 > 0.8 * real.occupied() as f64, "{kept} of {}", real.occupied());
}

fn occupied_at(img: &BevImage) -> Vec<(usize, usize)> {
    (0..img.pixels.len()).filter(|&i| img.pixels[i] > 0).map(|i| (i / img.side, i % img.side)).collect()
}

/// The DEM slot puts each point in the cell where the DEM of the same points puts it, and
/// holds density levels.
#[test]
fn slot_aligns_with_the_dem_grid() {
    let pts = [[10.2f32, 0.2, 1.0], [-3.0, 5.0, 1.0], [7.9, -11.3, 1.0], [-20.1, -20.1, 1.0]];
    let img = density_image(pts, &DensityConfig::default());
    let slot = img.slot(128);
    let dem = Dem::from_ground_points(pts, DemConfig::default());
    let occupied = |v: &[f32]| (0..v.len()).filter(|&i| v[i] > 0.0).collect::<Vec<_>>();
    assert_eq!(occupied(&slot), occupied(&dem.data));
    assert!(slot.iter().all(|v| *v == 0.0 || (*v - MAX_LEVEL).abs() < 1e-6), "one voxel each, all full scale");
}

/// BEVPlace's protocol keeps the queries its authors report on KITTI 05 and 06 (446 and
/// 270), read from the real sequences' poses.
#[test]
fn protocol_keeps_bevplaces_query_counts() {
    let real = real_data_dir();
    for (seq, expected) in [(5u32, 446usize), (6, 270)] {
        let dir = real.join(format!("kitti_bev/{seq:02}"));
        let s = BevSequence::open(&dir.join("imgs"), &dir.join("pose.txt"), None).unwrap();
        let q = BevProtocol::kitti(seq).unwrap().queries(&s.positions());
        assert_eq!(q.len(), expected, "sequence {seq:02}");
        let p = s.positions();
        assert!(q.iter().all(|q| q.positives.iter().all(|&j| j < 1000 && sequence::planar(&p[q.frame], &p[j]) < 5.0)));
    }
}

/// With a positive gap, the frames just before a mid-sequence split stop answering the
/// first queries: only the earlier pass of a loop is a positive.
#[test]
fn positive_gap_keeps_the_query_s_own_pass_out() {
    use nalgebra::Vector3;
    // Frames 0-99 drive east 1 m a frame; 100-149 come back west along the same road.
    let positions: Vec<Vector3<f64>> = (0..100)
        .map(|i| Vector3::new(i as f64, 0.0, 0.0))
        .chain((100..150).map(|i| Vector3::new((199 - i) as f64, 2.0, 0.0)))
        .collect();
    let mut protocol = BevProtocol::with_split(100);
    protocol.gap = 0;
    let all = protocol.queries(&positions);
    assert_eq!(all[0].frame, 100);
    assert!(all[0].positives.contains(&99), "without the gap the last frame before the split is a positive");
    protocol.positive_gap = 60;
    let revisits = protocol.queries(&positions);
    assert!(revisits.iter().all(|q| q.positives.iter().all(|&j| j + 60 <= q.frame)), "{revisits:?}");
    // Query 120 sits at x = 79 (2 m aside), frame 79 of the earlier pass is 41 frames back:
    // too recent; query 140 at x = 59 has frame 59, 81 frames back.
    assert!(!revisits.iter().any(|q| q.frame == 120));
    let q140 = revisits.iter().find(|q| q.frame == 140).expect("query 140 is a revisit");
    assert_eq!(q140.positives[0], 59);
}

/// Bad input names what is wrong.
#[test]
fn bad_images_and_folders_are_refused_with_reasons() {
    let dir = tempfile::tempdir().unwrap();
    let wide = dir.path().join("000000.png");
    image::GrayImage::new(20, 10).save(&wide).unwrap();
    assert!(matches!(BevImage::read_png(&wide), Err(BevError::NotSquare { width: 20, height: 10, .. })));
    let junk = dir.path().join("000001.png");
    std::fs::write(&junk, b"not a png").unwrap();
    let e = BevImage::read_png(&junk).unwrap_err();
    assert!(matches!(e, BevError::Read { .. }) && e.to_string().contains("000001.png"), "{e}");
    std::fs::write(dir.path().join("000003.png"), b"x").unwrap();
    let poses = dir.path().join("poses.txt");
    std::fs::write(&poses, "1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap();
    let e = BevSequence::open(dir.path(), &poses, None).unwrap_err();
    assert!(matches!(e, SequenceError::Gap { missing: 2, .. }), "{e}");
}
