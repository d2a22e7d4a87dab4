//! The one chart writer of the project: SVG pages of one or more panels, each with linear
//! axes (fitted to the data or fixed), a grid with tick labels, named polylines with a
//! legend, line segments with an optional dot at one end (loop edges), and short marks under
//! the x axis (events). Precision-recall curves, training curves, the soak's latency and
//! memory, and the swarm's trajectories are all drawn with it.

use std::fmt::Write;

/// The colours given to series in order.
pub const COLOURS: [&str; 8] = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf"];

/// The colour of series `k` of many (agents): [`COLOURS`] first, then hues a golden angle
/// apart, away from the pure red and green of loop edges.
pub fn colour(k: usize) -> String {
    if let Some(c) = COLOURS.get(k) {
        return (*c).to_string();
    }
    let mut hue = (k as f64 * 137.508) % 360.0;
    for edge in [0.0, 120.0, 360.0] {
        if (hue - edge).abs() < 15.0 {
            hue = (hue + 30.0) % 360.0;
        }
    }
    format!("hsl({hue:.0},60%,42%)")
}

/// Legends list at most this many series of a kind (agents): beyond it the panel would be
/// all legend, and the series stay unnamed.
pub const LEGEND_MAX: usize = 12;

/// Escape text for SVG.
pub fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// One named polyline.
#[derive(Clone, Debug, Default)]
pub struct Series {
    /// Legend entry (none: not in the legend).
    pub name: String,
    /// Colour; by position in [`COLOURS`] when not given.
    pub colour: Option<String>,
    /// Points in data coordinates; non-finite ones are skipped.
    pub points: Vec<(f64, f64)>,
}

impl Series {
    /// A series of `points` named `name`, coloured by its position.
    pub fn new(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self { name: name.into(), colour: None, points }
    }

    /// The same series in `colour`.
    pub fn coloured(mut self, colour: &str) -> Self {
        self.colour = Some(colour.into());
        self
    }
}

/// A straight line between two data points, with a dot at the first.
#[derive(Clone, Debug)]
pub struct Segment {
    /// Start (with the dot).
    pub from: (f64, f64),
    /// End.
    pub to: (f64, f64),
    /// Colour.
    pub colour: String,
}

/// One plot area.
#[derive(Clone, Debug, Default)]
pub struct Panel {
    /// Title above the panel.
    pub title: String,
    /// Label under the x axis.
    pub x_label: String,
    /// Label beside the y axis.
    pub y_label: String,
    /// Fixed x range; fitted to the data when not given.
    pub x_range: Option<(f64, f64)>,
    /// Fixed y range; fitted to the data (from 0 when all values are positive) otherwise.
    pub y_range: Option<(f64, f64)>,
    /// One metre is as long on both axes (maps).
    pub equal_aspect: bool,
    /// Polylines.
    pub series: Vec<Series>,
    /// Line segments.
    pub segments: Vec<Segment>,
    /// Short vertical marks under the x axis at these x values, with their colours.
    pub marks: Vec<(f64, String)>,
}

/// A page of panels stacked top to bottom.
#[derive(Clone, Debug)]
pub struct Chart {
    /// Page width (px).
    pub width: f64,
    /// Height of each panel's box, axes and labels included (px).
    pub panel_height: f64,
    /// The panels.
    pub panels: Vec<Panel>,
}

const LEFT: f64 = 70.0;
const RIGHT: f64 = 20.0;
const TOP: f64 = 40.0;
const BOTTOM: f64 = 50.0;

/// Linear maps of a panel's data into page coordinates.
struct Frame {
    x: (f64, f64),
    y: (f64, f64),
    left: f64,
    top: f64,
    w: f64,
    h: f64,
}

impl Frame {
    fn px(&self, v: f64) -> f64 {
        self.left + (v - self.x.0) / (self.x.1 - self.x.0) * self.w
    }

    fn py(&self, v: f64) -> f64 {
        self.top + (1.0 - (v - self.y.0) / (self.y.1 - self.y.0)) * self.h
    }
}

/// The smallest and largest finite value, widened to a non-empty range.
fn fitted(values: impl Iterator<Item = f64>, from_zero: bool) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        (lo, hi) = (lo.min(v), hi.max(v));
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if from_zero && lo > 0.0 {
        lo = 0.0;
    }
    if hi - lo < 1e-12 { (lo - 0.5, hi + 0.5) } else { (lo, hi + 0.05 * (hi - lo)) }
}

impl Panel {
    fn frame(&self, left: f64, top: f64, w: f64, h: f64) -> Frame {
        let xs = self.series.iter().flat_map(|s| s.points.iter().map(|p| p.0));
        let ys = self.series.iter().flat_map(|s| s.points.iter().map(|p| p.1));
        let seg = |f: fn(&Segment) -> [f64; 2]| self.segments.iter().flat_map(f).collect::<Vec<_>>();
        let x = self.x_range.unwrap_or_else(|| fitted(xs.chain(seg(|s| [s.from.0, s.to.0])), false));
        let y = self.y_range.unwrap_or_else(|| fitted(ys.chain(seg(|s| [s.from.1, s.to.1])), !self.equal_aspect));
        let mut f = Frame { x, y, left, top, w, h };
        if self.equal_aspect {
            // The longer side of the data fills its axis; the other is centred.
            let scale = (w / (x.1 - x.0)).min(h / (y.1 - y.0));
            let (dw, dh) = (w / scale - (x.1 - x.0), h / scale - (y.1 - y.0));
            (f.x, f.y) = ((x.0 - dw / 2.0, x.1 + dw / 2.0), (y.0 - dh / 2.0, y.1 + dh / 2.0));
        }
        f
    }

    fn render(&self, s: &mut String, top: f64, width: f64, height: f64) {
        let (w, h) = (width - LEFT - RIGHT, height - TOP - BOTTOM);
        let f = self.frame(LEFT, top + TOP, w, h);
        let title = xml_escape(&self.title);
        let _ = writeln!(
            s,
            r#"<text x="{}" y="{}" text-anchor="middle" font-size="15">{title}</text>"#,
            LEFT + w / 2.0,
            top + 24.0
        );
        for k in 0..=5 {
            let (vx, vy) = (f.x.0 + (f.x.1 - f.x.0) * k as f64 / 5.0, f.y.0 + (f.y.1 - f.y.0) * k as f64 / 5.0);
            let (x, y) = (f.px(vx), f.py(vy));
            let _ = writeln!(
                s,
                r##"<line x1="{x:.1}" y1="{t}" x2="{x:.1}" y2="{b}" stroke="#eee"/><line x1="{LEFT}" y1="{y:.1}" x2="{r}" y2="{y:.1}" stroke="#eee"/><text x="{x:.1}" y="{tb}" text-anchor="middle">{}</text><text x="{tl}" y="{ty:.1}" text-anchor="end">{}</text>"##,
                tick(vx, f.x),
                tick(vy, f.y),
                t = f.top,
                b = f.top + h,
                r = LEFT + w,
                tb = f.top + h + 16.0,
                tl = LEFT - 6.0,
                ty = y + 4.0,
            );
        }
        let (xl, yl, cy) = (xml_escape(&self.x_label), xml_escape(&self.y_label), f.top + h / 2.0);
        let _ = writeln!(
            s,
            r#"<rect x="{LEFT}" y="{}" width="{w}" height="{h}" fill="none" stroke="black"/><text x="{}" y="{}" text-anchor="middle">{xl}</text><text x="16" y="{cy}" transform="rotate(-90 16 {cy})" text-anchor="middle">{yl}</text>"#,
            f.top,
            LEFT + w / 2.0,
            f.top + h + 36.0,
        );
        self.render_data(s, &f);
    }

    fn render_data(&self, s: &mut String, f: &Frame) {
        for seg in &self.segments {
            let ((x1, y1), (x2, y2)) = ((f.px(seg.from.0), f.py(seg.from.1)), (f.px(seg.to.0), f.py(seg.to.1)));
            let c = &seg.colour;
            let _ = writeln!(
                s,
                r#"<line x1="{x1:.1}" y1="{y1:.1}" x2="{x2:.1}" y2="{y2:.1}" stroke="{c}" stroke-width="3" opacity="0.7"/><circle cx="{x1:.1}" cy="{y1:.1}" r="4" fill="{c}"/>"#
            );
        }
        let mut legend = 0;
        for (k, series) in self.series.iter().enumerate() {
            let c = series.colour.clone().unwrap_or_else(|| COLOURS[k % COLOURS.len()].to_owned());
            let pts: Vec<String> = series
                .points
                .iter()
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .map(|&(x, y)| format!("{:.1},{:.1}", f.px(x), f.py(y)))
                .collect();
            let _ = writeln!(s, r#"<polyline fill="none" stroke="{c}" stroke-width="2" points="{}"/>"#, pts.join(" "));
            if !series.name.is_empty() {
                let (x, y) = (f.left + 10.0, f.top + 18.0 + 16.0 * legend as f64);
                let name = xml_escape(&series.name);
                let _ = writeln!(
                    s,
                    r#"<line x1="{x}" y1="{}" x2="{}" y2="{}" stroke="{c}" stroke-width="3"/><text x="{}" y="{y}">{name}</text>"#,
                    y - 4.0,
                    x + 20.0,
                    y - 4.0,
                    x + 26.0
                );
                legend += 1;
            }
        }
        for (x, c) in &self.marks {
            let (x, b) = (f.px(*x), f.top + f.h);
            let _ = writeln!(s, r#"<line x1="{x:.1}" x2="{x:.1}" y1="{b:.1}" y2="{:.1}" stroke="{c}"/>"#, b - 8.0);
        }
    }
}

/// A tick label with as many decimals as the axis span needs.
fn tick(v: f64, range: (f64, f64)) -> String {
    let span = (range.1 - range.0).abs();
    let decimals = if span >= 50.0 {
        0
    } else if span >= 5.0 {
        1
    } else if span >= 0.5 {
        2
    } else {
        3
    };
    format!("{v:.decimals$}")
}

impl Chart {
    /// A page `width` wide of `panels`, each `panel_height` tall.
    pub fn new(width: f64, panel_height: f64, panels: Vec<Panel>) -> Self {
        Self { width, panel_height, panels }
    }

    /// The page as an SVG document.
    pub fn svg(&self) -> String {
        let height = self.panel_height * self.panels.len().max(1) as f64;
        let mut s = format!(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{height}\" viewBox=\"0 0 {w} {height}\" font-family=\"sans-serif\" font-size=\"12\">\n<rect width=\"{w}\" height=\"{height}\" fill=\"white\"/>\n",
            w = self.width
        );
        for (k, p) in self.panels.iter().enumerate() {
            p.render(&mut s, k as f64 * self.panel_height, self.width, self.panel_height);
        }
        s.push_str("</svg>\n");
        s
    }
}

/// Render named series of (x, y) points as a one-panel SVG line chart.
pub fn line_chart_svg(title: &str, x_label: &str, y_label: &str, series: &[(&str, Vec<(f64, f64)>)]) -> String {
    let panel = Panel {
        title: title.into(),
        x_label: x_label.into(),
        y_label: y_label.into(),
        series: series.iter().map(|(n, p)| Series::new(*n, p.clone())).collect(),
        ..Panel::default()
    };
    Chart::new(720.0, 420.0, vec![panel]).svg()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 64 agents get 64 different colours: the palette first, then hues away from the red
    /// and green of loop edges.
    #[test]
    fn many_series_get_distinct_colours_that_are_not_loop_colours() {
        let colours: Vec<String> = (0..64).map(colour).collect();
        assert_eq!(colours[..COLOURS.len()], COLOURS.map(String::from));
        let unique: std::collections::HashSet<&String> = colours.iter().collect();
        assert_eq!(unique.len(), 64);
        for c in &colours[COLOURS.len()..] {
            let hue: f64 = c.trim_start_matches("hsl(").split(',').next().unwrap().parse().unwrap();
            assert!([0.0, 120.0, 360.0].iter().all(|e| (hue - e).abs() >= 15.0), "{c}");
        }
    }

    /// Every series becomes one polyline with its points in the plot box, names are escaped
    /// into the legend, and a non-finite point is skipped rather than written as NaN.
    #[test]
    fn series_are_drawn_inside_the_box_and_escaped() {
        let svg = line_chart_svg(
            "loss & co",
            "epoch",
            "loss",
            &[("a <b>", vec![(1.0, 2.0), (2.0, 1.0), (3.0, f64::NAN)]), ("c", vec![(1.0, 0.5), (3.0, 0.25)])],
        );
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert_eq!(svg.matches("<polyline").count(), 2);
        assert!(svg.contains("a &lt;b&gt;") && svg.contains("loss &amp; co") && !svg.contains("NaN"));
        let first = svg.split("points=\"").nth(1).unwrap().split('"').next().unwrap();
        for p in first.split(' ') {
            let (x, y) = p.split_once(',').unwrap();
            let (x, y): (f64, f64) = (x.parse().unwrap(), y.parse().unwrap());
            assert!((LEFT..=720.0 - RIGHT).contains(&x) && (TOP..=420.0 - BOTTOM).contains(&y), "{p}");
        }
        assert_eq!(first.split(' ').count(), 2, "the NaN point is skipped");
    }

    /// A map keeps one scale on both axes: a square of data is drawn square.
    #[test]
    fn equal_aspect_draws_squares_square() {
        let panel = Panel {
            equal_aspect: true,
            series: vec![Series::new("", vec![(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)])],
            ..Panel::default()
        };
        let f = panel.frame(0.0, 0.0, 800.0, 400.0);
        let (dx, dy) = (f.px(10.0) - f.px(0.0), f.py(0.0) - f.py(10.0));
        assert!((dx - dy).abs() < 1e-9 && dx > 0.0, "{dx} {dy}");
    }
}
