//! Top-down picture of a world with trajectories drawn over it (PNG).

use std::path::Path;

use image::{Rgb, RgbImage};

use crate::world::layout::RoadField;
use crate::world::{ObjectKind, World};

/// Colours of the trajectories, one per agent (cycled).
pub const AGENT_COLOURS: [[u8; 3]; 6] =
    [[230, 30, 30], [30, 90, 230], [240, 160, 0], [150, 0, 200], [0, 170, 170], [240, 0, 150]];

/// Draw `world` from above at `metres_per_pixel`, with each trajectory (world x, y) as a
/// coloured line and a white dot at its start, and save it as PNG.
pub fn render_world(
    world: &World,
    trajectories: &[Vec<[f32; 2]>],
    metres_per_pixel: f32,
    path: &Path,
) -> Result<(), image::ImageError> {
    let b = world.bounds;
    let w = ((b[2] - b[0]) / metres_per_pixel).ceil() as u32;
    let h = ((b[3] - b[1]) / metres_per_pixel).ceil() as u32;
    // Pixel (u, v): x grows to the right, y grows upwards.
    let to_world =
        |u: u32, v: u32| (b[0] + (u as f32 + 0.5) * metres_per_pixel, b[3] - (v as f32 + 0.5) * metres_per_pixel);
    let to_pixel = |x: f32, y: f32| ((x - b[0]) / metres_per_pixel, (b[3] - y) / metres_per_pixel);
    let field = RoadField::new(&world.roads, b);
    let road = world.config.town.road_half_width;
    let mut img = RgbImage::from_fn(w, h, |u, v| {
        let (x, y) = to_world(u, v);
        if field.distance(x, y) <= road {
            Rgb([72, 72, 78])
        } else {
            let t = (world.terrain.height(x, y) * 25.0) as i32;
            Rgb([(150 + t).clamp(0, 255) as u8, (170 + t).clamp(0, 255) as u8, (130 + t).clamp(0, 255) as u8])
        }
    });
    for o in &world.objects {
        let colour = match o.kind {
            ObjectKind::Building => {
                let t = ((o.top() - o.base) / 35.0).clamp(0.0, 1.0);
                Rgb([(230.0 - 90.0 * t) as u8, (200.0 - 150.0 * t) as u8, (170.0 - 130.0 * t) as u8])
            }
            ObjectKind::Tree | ObjectKind::Bush | ObjectKind::Hedge => Rgb([30, 120, 40]),
            ObjectKind::Pole | ObjectKind::Pedestrian => Rgb([0, 0, 0]),
            ObjectKind::Wall => Rgb([120, 80, 40]),
            ObjectKind::Car => Rgb([40, 110, 200]),
        };
        let r = o.bounding_radius().max(metres_per_pixel);
        let (u0, v0) = to_pixel(o.center[0] - r, o.center[1] + r);
        let (u1, v1) = to_pixel(o.center[0] + r, o.center[1] - r);
        for v in v0.max(0.0) as u32..(v1.ceil() as u32).min(h) {
            for u in u0.max(0.0) as u32..(u1.ceil() as u32).min(w) {
                let (x, y) = to_world(u, v);
                let inside = match o.kind {
                    ObjectKind::Tree => (x - o.center[0]).hypot(y - o.center[1]) <= o.half[0],
                    ObjectKind::Pole => (x - o.center[0]).hypot(y - o.center[1]) <= metres_per_pixel,
                    _ => o.footprint_contains(x, y, 0.0),
                };
                if inside {
                    img.put_pixel(u, v, colour);
                }
            }
        }
    }
    for (k, traj) in trajectories.iter().enumerate() {
        let c = Rgb(AGENT_COLOURS[k % AGENT_COLOURS.len()]);
        for seg in traj.windows(2) {
            let (a, b) = (to_pixel(seg[0][0], seg[0][1]), to_pixel(seg[1][0], seg[1][1]));
            let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
            for s in 0..=steps {
                let t = s as f32 / steps as f32;
                let (u, v) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
                disc(&mut img, u, v, 1.2, c);
            }
        }
        if let Some(p) = traj.first() {
            let (u, v) = to_pixel(p[0], p[1]);
            disc(&mut img, u, v, 4.0, Rgb([255, 255, 255]));
            disc(&mut img, u, v, 2.5, c);
        }
    }
    img.save_with_format(path, image::ImageFormat::Png)
}

fn disc(img: &mut RgbImage, u: f32, v: f32, r: f32, c: Rgb<u8>) {
    let (w, h) = img.dimensions();
    for dv in -(r.ceil() as i32)..=r.ceil() as i32 {
        for du in -(r.ceil() as i32)..=r.ceil() as i32 {
            if ((du * du + dv * dv) as f32) <= r * r {
                let (x, y) = (u as i32 + du, v as i32 + dv);
                if x >= 0 && y >= 0 && (x as u32) < w && (y as u32) < h {
                    img.put_pixel(x as u32, y as u32, c);
                }
            }
        }
    }
}
