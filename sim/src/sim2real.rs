//! The sim-to-real check: statistics of simulated scans next to those of real scans of the
//! same sensor, to see where the simulator differs from the world.
//!
//! Per scan: returns per beam ring (each point given to the beam whose elevation is
//! nearest its own), the occupied cells of its DEM, the histogram of DEM heights, the range
//! distribution, and the ground-plane residual (RMS height of the points within 0.3 m of
//! the plane the canonicaliser finds).

use serde::Serialize;

use findernet::canon::canonicalise;
use findernet::cloud::PointCloud;
use findernet::dem::{Dem, DemConfig};

/// Upper bounds of the DEM height bins (metres; the last bin is everything above).
pub const HEIGHT_BINS: [f32; 6] = [0.5, 1.0, 2.0, 4.0, 8.0, f32::INFINITY];

/// Statistics of one scan.
#[derive(Clone, Debug, Serialize)]
pub struct ScanStats {
    /// Returns.
    pub points: usize,
    /// Returns per ring, in the order of the elevations given.
    pub per_ring: Vec<usize>,
    /// Occupied DEM cells (128 x 128 of 0.4 m).
    pub dem_occupied: usize,
    /// Occupied DEM cells per height bin ([`HEIGHT_BINS`]).
    pub dem_heights: Vec<usize>,
    /// Median range (m).
    pub range_median_m: f32,
    /// Share of returns beyond 40 m.
    pub beyond_40m: f64,
    /// RMS height above the ground plane of the points within 0.3 m of it (m); None without
    /// a ground plane.
    pub ground_residual_m: Option<f64>,
}

/// The statistics of a scan for a sensor with these beam elevations (degrees).
pub fn scan_stats(cloud: &PointCloud, elevations_deg: &[f32]) -> ScanStats {
    let mut per_ring = vec![0usize; elevations_deg.len()];
    let mut ranges: Vec<f32> = Vec::with_capacity(cloud.len());
    for p in cloud.iter() {
        let el = p.z.atan2(p.x.hypot(p.y)).to_degrees();
        if let Some((k, _)) =
            elevations_deg.iter().enumerate().min_by(|a, b| (a.1 - el).abs().total_cmp(&(b.1 - el).abs()))
        {
            per_ring[k] += 1;
        }
        ranges.push(p.range());
    }
    ranges.sort_by(f32::total_cmp);
    let beyond = ranges.iter().filter(|r| **r > 40.0).count() as f64 / ranges.len().max(1) as f64;
    let (dem_occupied, dem_heights, ground_residual_m) = match canonicalise(cloud) {
        Ok(c) => {
            let dem = Dem::from_scan(cloud, &c, DemConfig::default());
            let mut bins = vec![0usize; HEIGHT_BINS.len()];
            for h in dem.data.iter().filter(|h| **h > 0.0) {
                bins[HEIGHT_BINS.iter().position(|b| h <= b).unwrap_or(HEIGHT_BINS.len() - 1)] += 1;
            }
            let near: Vec<f64> =
                cloud.iter().map(|p| c.to_ground_frame(p)[2] as f64).filter(|z| z.abs() <= 0.3).collect();
            let rms = (near.iter().map(|z| z * z).sum::<f64>() / near.len().max(1) as f64).sqrt();
            (dem.occupied(), bins, Some(rms))
        }
        Err(_) => (0, vec![0; HEIGHT_BINS.len()], None),
    };
    ScanStats {
        points: cloud.len(),
        per_ring,
        dem_occupied,
        dem_heights,
        range_median_m: ranges.get(ranges.len() / 2).copied().unwrap_or(f32::NAN),
        beyond_40m: beyond,
        ground_residual_m,
    }
}

/// The mean of a set of scans' statistics.
#[derive(Clone, Debug, Default, Serialize)]
pub struct MeanStats {
    /// Scans.
    pub scans: usize,
    /// Mean returns.
    pub points: f64,
    /// Mean returns per ring.
    pub per_ring: Vec<f64>,
    /// Mean occupied DEM cells.
    pub dem_occupied: f64,
    /// Share of occupied DEM cells per height bin.
    pub dem_height_share: Vec<f64>,
    /// Mean of the median ranges (m).
    pub range_median_m: f64,
    /// Mean share of returns beyond 40 m.
    pub beyond_40m: f64,
    /// Mean ground residual (m) over the scans with a ground plane.
    pub ground_residual_m: f64,
}

/// Average the statistics of several scans.
pub fn mean(stats: &[ScanStats]) -> MeanStats {
    let n = stats.len().max(1) as f64;
    let rings = stats.first().map_or(0, |s| s.per_ring.len());
    let bins: Vec<f64> = (0..HEIGHT_BINS.len()).map(|b| stats.iter().map(|s| s.dem_heights[b] as f64).sum()).collect();
    let total: f64 = bins.iter().sum::<f64>().max(1.0);
    let grounds: Vec<f64> = stats.iter().filter_map(|s| s.ground_residual_m).collect();
    MeanStats {
        scans: stats.len(),
        points: stats.iter().map(|s| s.points as f64).sum::<f64>() / n,
        per_ring: (0..rings).map(|r| stats.iter().map(|s| s.per_ring[r] as f64).sum::<f64>() / n).collect(),
        dem_occupied: stats.iter().map(|s| s.dem_occupied as f64).sum::<f64>() / n,
        dem_height_share: bins.iter().map(|b| b / total).collect(),
        range_median_m: stats.iter().map(|s| s.range_median_m as f64).sum::<f64>() / n,
        beyond_40m: stats.iter().map(|s| s.beyond_40m).sum::<f64>() / n,
        ground_residual_m: grounds.iter().sum::<f64>() / grounds.len().max(1) as f64,
    }
}

/// A markdown table of several sets of scans side by side (one column each).
pub fn markdown(sets: &[(&str, &MeanStats)]) -> String {
    let mut out = String::from("| statistic |");
    for (name, _) in sets {
        out += &format!(" {name} |");
    }
    out += "\n|---|";
    out += &"---|".repeat(sets.len());
    out.push('\n');
    let mut row = |label: &str, f: &dyn Fn(&MeanStats) -> String| {
        out += &format!("| {label} |");
        for (_, s) in sets {
            out += &format!(" {} |", f(s));
        }
        out.push('\n');
    };
    row("scans", &|s| s.scans.to_string());
    row("returns per scan", &|s| format!("{:.0}", s.points));
    for (k, label) in [
        (0usize, "returns, ring 1 (top)"),
        (16, "returns, ring 17"),
        (32, "returns, ring 33"),
        (48, "returns, ring 49"),
        (63, "returns, ring 64 (bottom)"),
    ] {
        row(label, &|s| s.per_ring.get(k).map_or("-".into(), |v| format!("{v:.0}")));
    }
    row("median range (m)", &|s| format!("{:.1}", s.range_median_m));
    row("returns beyond 40 m", &|s| format!("{:.1} %", 100.0 * s.beyond_40m));
    row("occupied DEM cells (of 16384)", &|s| format!("{:.0}", s.dem_occupied));
    let labels = ["0-0.5 m", "0.5-1 m", "1-2 m", "2-4 m", "4-8 m", "> 8 m"];
    for (b, l) in labels.iter().enumerate() {
        row(&format!("DEM cells {l}"), &|s| format!("{:.1} %", 100.0 * s.dem_height_share[b]));
    }
    row("ground-plane residual (m)", &|s| format!("{:.3}", s.ground_residual_m));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use findernet::cloud::Point;

    /// Points go to the nearest ring, and a flat floor with a wall gives a small ground
    /// residual and DEM cells in the wall's height bin.
    #[test]
    fn rings_dem_and_ground() {
        let mut pts = Vec::new();
        for i in -100..100 {
            for j in -100..100 {
                pts.push(Point::new(i as f32 * 0.1, j as f32 * 0.1, -1.7 + 0.01 * ((i + j) % 3) as f32, 0.5));
            }
        }
        for k in 0..300 {
            pts.push(Point::new(6.0, -3.0 + k as f32 * 0.02, -1.7 + (k % 30) as f32 * 0.1, 0.5));
        }
        let s = scan_stats(&PointCloud::from_points(pts), &[0.0, -10.0, -90.0]);
        assert_eq!(s.per_ring.iter().sum::<usize>(), s.points);
        assert!(s.per_ring[2] > s.per_ring[0], "{:?}", s.per_ring);
        assert!(s.ground_residual_m.unwrap() < 0.02, "{:?}", s.ground_residual_m);
        assert!(s.dem_heights[3] > 0, "the 3 m wall is in the 2-4 m bin: {:?}", s.dem_heights);
        let m = mean(&[s.clone(), s]);
        assert_eq!(m.scans, 2);
        assert!(markdown(&[("a", &m)]).contains("| returns per scan |"));
    }
}
