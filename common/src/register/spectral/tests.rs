use super::*;

/// The angle between two yaws (radians, in [0, pi]).
fn angle_between(a: f32, b: f32) -> f32 {
    crate::geom::angle_diff(a as f64, b as f64) as f32
}

/// A town seen from above: rectangles at random places, sizes, headings and heights
/// (seeded), in cell units of the world frame.
fn town(seed: u64) -> Vec<([f32; 2], [f32; 2], f32, f32)> {
    let mut state = seed;
    let mut next = move || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (state >> 33) as f32 / (1u64 << 31) as f32
    };
    (0..70)
        .map(|_| {
            let centre = [next() * 180.0 - 90.0, next() * 180.0 - 90.0];
            let half = [1.0 + next() * 6.0, 1.0 + next() * 3.0];
            (centre, half, next() * PI, 1.0 + next() * 9.0)
        })
        .collect()
}

fn height(town: &[([f32; 2], [f32; 2], f32, f32)], p: [f32; 2]) -> f32 {
    town.iter()
        .filter(|(c, h, heading, _)| {
            let (s, co) = heading.sin_cos();
            let (dx, dy) = (p[0] - c[0], p[1] - c[1]);
            (co * dx + s * dy).abs() <= h[0] && (-s * dx + co * dy).abs() <= h[1]
        })
        .map(|b| b.3)
        .fold(0.0, f32::max)
}

/// The DEM of a sensor whose frame maps into the town's by `p_town = R(yaw) p + t` (cells).
fn dem(town: &[([f32; 2], [f32; 2], f32, f32)], yaw: f32, t: [f32; 2]) -> Grid {
    let mut g = Grid { n: 128, data: vec![0.0; 128 * 128] };
    let (s, c) = yaw.sin_cos();
    for row in 0..128 {
        for col in 0..128 {
            let [x, y] = g.cell_xy(row, col);
            g.data[row * 128 + col] = height(town, [c * x - s * y + t[0], s * x + c * y + t[1]]);
        }
    }
    g
}

/// The yaw that turns DEM b onto DEM a is among the first peak's two hypotheses, within a
/// degree, whatever the yaw and with the two sensors up to 8.8 m (22 cells) apart sideways:
/// the case the DYT's centred correlation misses.
#[test]
fn the_first_peak_holds_the_yaw_under_a_sideways_offset() {
    let town = town(5);
    let a = PolarSpectrum::of(&dem(&town, 0.0, [0.0, 0.0]));
    for (yaw_deg, t) in [(28.0f32, [4.9, -7.3]), (-149.0, [1.0, 2.0]), (100.0, [0.0, 22.0]), (-3.0, [-15.0, 16.0])] {
        let yaw = yaw_deg.to_radians();
        let b = PolarSpectrum::of(&dem(&town, yaw, t));
        let hyps = spectral_yaws(&a, &b, 1);
        assert_eq!(hyps.len(), 2, "one peak, two yaws");
        assert!((angle_between(hyps[0], hyps[1]) - PI).abs() < 1e-4, "twins half a turn apart: {hyps:?}");
        let best = hyps.iter().map(|&h| angle_between(h, yaw)).fold(f32::INFINITY, f32::min);
        assert!(best.to_degrees() < 1.0, "yaw {yaw_deg} deg, offset {t:?}: hypotheses {hyps:?}");
    }
}

/// Moving the sensor alone does not move the peak: the same yaw from any offset.
#[test]
fn an_offset_alone_leaves_the_yaw_at_zero() {
    let town = town(9);
    let a = PolarSpectrum::of(&dem(&town, 0.0, [0.0, 0.0]));
    let b = PolarSpectrum::of(&dem(&town, 0.0, [-12.0, 9.0]));
    let hyps = spectral_yaws(&a, &b, 1);
    assert!(hyps.iter().any(|&h| angle_between(h, 0.0).to_degrees() < 1.0), "{hyps:?}");
}

/// More peaks give more hypotheses, best first, each with its twin; a flat DEM (no
/// structure) gives no hypothesis (and no NaN).
#[test]
fn peaks_come_in_twins_and_flat_ground_is_harmless() {
    let town = town(3);
    let (a, b) = (PolarSpectrum::of(&dem(&town, 0.0, [0.0, 0.0])), PolarSpectrum::of(&dem(&town, 0.7, [3.0, 0.0])));
    let three = spectral_yaws(&a, &b, 3);
    assert_eq!(three.len(), 6);
    assert_eq!(&three[..2], &spectral_yaws(&a, &b, 1)[..]);
    let flat = PolarSpectrum::of(&Grid { n: 128, data: vec![0.0; 128 * 128] });
    assert!(spectral_yaws(&flat, &flat, 2).is_empty());
    assert!(spectral_yaws(&a, &b, 0).is_empty());
}

/// Angles wrap into (-pi, pi].
#[test]
fn angles_wrap_into_one_turn() {
    for (a, w) in
        [(0.0f32, 0.0f32), (PI, PI), (-PI, PI), (1.5 * PI, -0.5 * PI), (-2.5 * PI, -0.5 * PI), (7.0, 7.0 - 2.0 * PI)]
    {
        assert!((wrap(a) - w).abs() < 1e-5, "wrap({a}) = {}, want {w}", wrap(a));
    }
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(12))]
    /// Any yaw, any offset up to 16 cells (6.4 m) each way: the first peak's two yaws hold
    /// the true one within a degree.
    #[test]
    fn any_yaw_and_offset_is_found(yaw in -PI..PI, tx in -16.0f32..16.0, ty in -16.0f32..16.0) {
        let town = town(11);
        let a = PolarSpectrum::of(&dem(&town, 0.0, [0.0, 0.0]));
        let hyps = spectral_yaws(&a, &PolarSpectrum::of(&dem(&town, yaw, [tx, ty])), 1);
        let best = hyps.iter().map(|&h| angle_between(h, yaw)).fold(f32::INFINITY, f32::min);
        proptest::prop_assert!(best.to_degrees() < 1.0, "yaw {} deg, offset ({tx}, {ty}): {hyps:?}", yaw.to_degrees());
    }
}

/// The correlation through the angle's Fourier transform is the direct circular sum
/// `sum_i sum_r a[i][r] b[i - s][r]` of the two polar spectra, at every shift.
#[test]
fn fourier_correlation_is_the_direct_circular_sum() {
    let town = town(5);
    let (ga, gb) = (dem(&town, 0.3, [0.0, 0.0]), dem(&town, -0.8, [6.0, -4.0]));
    let (va, vb) = (polar_values(&ga), polar_values(&gb));
    let radii = va.len() / ANGLE_BINS;
    let fast = PolarSpectrum::of(&ga).correlation(&PolarSpectrum::of(&gb));
    assert_eq!(fast.len(), ANGLE_BINS);
    for (s, got) in fast.iter().enumerate() {
        let direct: f32 = (0..ANGLE_BINS)
            .map(|i| {
                let j = (i + ANGLE_BINS - s) % ANGLE_BINS;
                (0..radii).map(|r| va[i * radii + r] * vb[j * radii + r]).sum::<f32>()
            })
            .sum();
        assert!((got - direct).abs() < 1e-4, "shift {s}: {got} against {direct}");
    }
}
