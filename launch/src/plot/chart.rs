//! A small declarative layer over plotters: a [`Figure`] is a grid of [`Panel`]s holding
//! lines, horizontal and vertical reference lines and markers; [`render`] draws it twice, to
//! `STEM.png` (bitmap, text from the embedded font) and `STEM.svg`.
//!
//! Invariants: a non-finite point in a line is a break (the line stops and restarts after it);
//! axis ranges cover every finite thing in the panel (so nothing needs clipping); drawing is a
//! pure function of the figure, so equal figures give byte-identical files.
//!
//! Deliberately not here: reading data, choosing colours per agent, statistics.

use std::ffi::OsString;
use std::path::{Path, PathBuf};

use anyhow::Result;
use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;

/// The font family every text uses; [`super::register_font`] registers it.
pub(crate) const FONT: &str = "sans-serif";

/// Longest polyline drawn for one segment; longer ones are decimated (min/max per bucket, which
/// keeps oscillation envelopes such as Fig. 7's turn rate).
const MAX_POINTS: usize = 4000;

/// How a line is stroked.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Stroke {
    Solid,
    Dashed,
    Dotted,
}

/// A polyline; non-finite points break it.
#[derive(Clone, Debug)]
pub(crate) struct Line {
    pub label: Option<String>,
    pub color: RGBAColor,
    pub stroke: Stroke,
    pub width: u32,
    pub points: Vec<(f64, f64)>,
}

impl Line {
    pub fn new(label: Option<String>, color: RGBAColor, stroke: Stroke, width: u32, points: Vec<(f64, f64)>) -> Self {
        Self {
            label,
            color,
            stroke,
            width,
            points,
        }
    }
}

/// A horizontal (`vertical = false`, at `y = value`) or vertical reference line across the
/// whole panel.
#[derive(Clone, Debug)]
pub(crate) struct RefLine {
    pub label: Option<String>,
    pub value: f64,
    pub vertical: bool,
    pub color: RGBAColor,
    pub stroke: Stroke,
    /// Text at the top of a vertical line (an event's name).
    pub note: Option<String>,
}

/// Marker shapes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Shape {
    Circle,
    Cross,
    Square,
    Triangle,
}

/// A marker with an optional text beside it.
#[derive(Clone, Debug)]
pub(crate) struct Marker {
    pub at: (f64, f64),
    pub color: RGBAColor,
    pub shape: Shape,
    pub text: Option<String>,
}

/// Where a panel's legend goes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum LegendAt {
    None,
    /// The corner with the fewest data points under it.
    Auto,
}

/// One chart.
#[derive(Clone, Debug)]
pub(crate) struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub lines: Vec<Line>,
    pub refs: Vec<RefLine>,
    pub markers: Vec<Marker>,
    /// Fixed y range instead of the data's.
    pub y_range: Option<(f64, f64)>,
    /// One metre on x is as long as one metre on y.
    pub equal_aspect: bool,
    pub legend: LegendAt,
}

impl Panel {
    pub fn new(title: &str, x_label: &str, y_label: &str) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            lines: Vec::new(),
            refs: Vec::new(),
            markers: Vec::new(),
            y_range: None,
            equal_aspect: false,
            legend: LegendAt::Auto,
        }
    }

    /// Adds a horizontal reference line.
    pub fn hline(&mut self, label: Option<String>, y: f64, color: RGBAColor, stroke: Stroke) {
        self.refs.push(RefLine {
            label,
            value: y,
            vertical: false,
            color,
            stroke,
            note: None,
        });
    }

    /// Adds a vertical, dotted reference line with `note` written at its top.
    pub fn vline(&mut self, x: f64, color: RGBAColor, note: Option<String>) {
        self.refs.push(RefLine {
            label: None,
            value: x,
            vertical: true,
            color,
            stroke: Stroke::Dotted,
            note,
        });
    }
}

/// A grid of panels under a title.
#[derive(Clone, Debug)]
pub(crate) struct Figure {
    pub title: String,
    pub size: (u32, u32),
    /// (rows, columns); panels fill it row by row.
    pub grid: (usize, usize),
    pub panels: Vec<Panel>,
}

/// `stem` with `ext` appended (not replacing an extension: stems may contain dots).
fn with_ext(stem: &Path, ext: &str) -> PathBuf {
    let mut s: OsString = stem.as_os_str().to_owned();
    s.push(".");
    s.push(ext);
    PathBuf::from(s)
}

/// Draws `fig` to `stem.png` and `stem.svg`; returns both paths.
///
/// # Errors
/// Font, drawing and file errors.
pub(crate) fn render(stem: &Path, fig: &Figure) -> Result<Vec<PathBuf>> {
    super::ensure_font()?;
    let png = with_ext(stem, "png");
    let svg = with_ext(stem, "svg");
    {
        let root = BitMapBackend::new(&png, fig.size).into_drawing_area();
        draw_figure(&root, fig)?;
        root.present()?;
    }
    {
        let root = SVGBackend::new(&svg, fig.size).into_drawing_area();
        draw_figure(&root, fig)?;
        root.present()?;
    }
    Ok(vec![png, svg])
}

fn draw_figure<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, fig: &Figure) -> Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let area = if fig.title.is_empty() {
        root.clone()
    } else {
        root.titled(&fig.title, (FONT, 22.0))?
    };
    let cells = area.split_evenly(fig.grid);
    for (cell, panel) in cells.iter().zip(&fig.panels) {
        draw_panel(cell, panel)?;
    }
    Ok(())
}

/// Splits a polyline at its non-finite points; drops empty pieces.
pub(crate) fn segments(points: &[(f64, f64)]) -> Vec<Vec<(f64, f64)>> {
    let mut out = Vec::new();
    let mut cur = Vec::new();
    for &(x, y) in points {
        if x.is_finite() && y.is_finite() {
            cur.push((x, y));
        } else if !cur.is_empty() {
            out.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// Keeps at most about `max` points: the first and last, and per bucket the lowest and highest
/// point in their original order.
pub(crate) fn decimate(seg: Vec<(f64, f64)>, max: usize) -> Vec<(f64, f64)> {
    if seg.len() <= max || max < 4 {
        return seg;
    }
    let buckets = (max - 2) / 2;
    let inner = &seg[1..seg.len() - 1];
    let per = inner.len().div_ceil(buckets);
    let mut out = Vec::with_capacity(max);
    out.push(seg[0]);
    for chunk in inner.chunks(per) {
        let (mut lo, mut hi) = (0, 0);
        for (i, p) in chunk.iter().enumerate() {
            if p.1 < chunk[lo].1 {
                lo = i;
            }
            if p.1 > chunk[hi].1 {
                hi = i;
            }
        }
        let (a, b) = if lo <= hi { (lo, hi) } else { (hi, lo) };
        out.push(chunk[a]);
        if b != a {
            out.push(chunk[b]);
        }
    }
    out.push(seg[seg.len() - 1]);
    out
}

#[derive(Clone, Copy, Debug)]
struct Bounds {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
}

impl Bounds {
    fn empty() -> Self {
        Self {
            x0: f64::INFINITY,
            x1: f64::NEG_INFINITY,
            y0: f64::INFINITY,
            y1: f64::NEG_INFINITY,
        }
    }
    fn add_x(&mut self, x: f64) {
        if x.is_finite() {
            self.x0 = self.x0.min(x);
            self.x1 = self.x1.max(x);
        }
    }
    fn add_y(&mut self, y: f64) {
        if y.is_finite() {
            self.y0 = self.y0.min(y);
            self.y1 = self.y1.max(y);
        }
    }
    fn add(&mut self, (x, y): (f64, f64)) {
        if x.is_finite() && y.is_finite() {
            self.add_x(x);
            self.add_y(y);
        }
    }
}

/// `[lo, hi]` made non-empty and padded by `pad` of its width.
fn padded(lo: f64, hi: f64, pad: f64) -> (f64, f64) {
    if !(lo.is_finite() && hi.is_finite()) {
        return (0.0, 1.0);
    }
    let w = hi - lo;
    if !w.is_finite() {
        return (0.0, 1.0);
    }
    if w <= f64::EPSILON * hi.abs().max(lo.abs()).max(1.0) {
        let d = (lo.abs() * 0.05).max(1e-3);
        return (lo - d, hi + d);
    }
    (lo - pad * w, hi + pad * w)
}

fn panel_bounds(p: &Panel) -> Bounds {
    let mut b = Bounds::empty();
    for l in &p.lines {
        for &pt in &l.points {
            b.add(pt);
        }
    }
    for m in &p.markers {
        b.add(m.at);
    }
    for r in &p.refs {
        if r.vertical {
            b.add_x(r.value);
        } else {
            b.add_y(r.value);
        }
    }
    let (mut x0, mut x1) = padded(b.x0, b.x1, if p.equal_aspect { 0.04 } else { 0.0 });
    let (mut y0, mut y1) = match p.y_range {
        Some(r) => r,
        None => padded(b.y0, b.y1, 0.05),
    };
    if x1 <= x0 {
        (x0, x1) = (0.0, 1.0);
    }
    if y1 <= y0 {
        (y0, y1) = (0.0, 1.0);
    }
    Bounds { x0, x1, y0, y1 }
}

/// Tick label text with the fewest decimals (at most 6) that show `v` to a millionth of the
/// axis span: ticks are round numbers, and plotters' default would print `1000.0` or, for
/// binary-rounded ticks, noise.
fn tick_label(v: f64, span: f64) -> String {
    let tol = if span > 0.0 && span.is_finite() {
        span * 1e-6
    } else {
        1e-9
    };
    let mut decimals = 6;
    for d in 0..=6 {
        let k = 10f64.powi(d);
        if ((v * k).round() / k - v).abs() <= tol {
            decimals = d as usize;
            break;
        }
    }
    let s = format!("{v:.decimals$}");
    // "-0" and "-0.00" are zero.
    if s.trim_start_matches('-').chars().all(|c| c == '0' || c == '.') {
        s.trim_start_matches('-').to_string()
    } else {
        s
    }
}

const MARGIN: u32 = 12;
const X_LABEL_AREA: u32 = 48;
const Y_LABEL_AREA: u32 = 72;

fn draw_panel<DB: DrawingBackend>(cell: &DrawingArea<DB, Shift>, p: &Panel) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let area = if p.title.is_empty() {
        cell.clone()
    } else {
        cell.titled(&p.title, (FONT, 17.0))?
    };
    let mut b = panel_bounds(p);
    if p.equal_aspect {
        // Probe the plotting area's size with throw-away ranges (building draws nothing without
        // a caption), then widen the shorter range so both axes have the same metres per pixel.
        let probe = ChartBuilder::on(&area)
            .margin(MARGIN)
            .x_label_area_size(X_LABEL_AREA)
            .y_label_area_size(Y_LABEL_AREA)
            .build_cartesian_2d(0.0..1.0, 0.0..1.0)?;
        let (pw, ph) = probe.plotting_area().dim_in_pixel();
        drop(probe);
        let (pw, ph) = (f64::from(pw.max(1)), f64::from(ph.max(1)));
        let s = ((b.x1 - b.x0) / pw).max((b.y1 - b.y0) / ph);
        let (cx, cy) = (0.5 * (b.x0 + b.x1), 0.5 * (b.y0 + b.y1));
        b = Bounds {
            x0: cx - 0.5 * s * pw,
            x1: cx + 0.5 * s * pw,
            y0: cy - 0.5 * s * ph,
            y1: cy + 0.5 * s * ph,
        };
    }
    let mut chart = ChartBuilder::on(&area)
        .margin(MARGIN)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(b.x0..b.x1, b.y0..b.y1)?;
    let (xs, ys) = (b.x1 - b.x0, b.y1 - b.y0);
    let xfmt = move |v: &f64| tick_label(*v, xs);
    let yfmt = move |v: &f64| tick_label(*v, ys);
    chart
        .configure_mesh()
        .x_desc(p.x_label.as_str())
        .y_desc(p.y_label.as_str())
        .x_labels(10)
        .y_labels(8)
        .x_label_formatter(&xfmt)
        .y_label_formatter(&yfmt)
        .label_style((FONT, 14.0))
        .axis_desc_style((FONT, 15.0))
        .bold_line_style(RGBColor(215, 215, 215))
        .light_line_style(RGBColor(242, 242, 242))
        .draw()?;

    let mut labelled = false;
    for r in &p.refs {
        let pts = if r.vertical {
            vec![(r.value, b.y0), (r.value, b.y1)]
        } else {
            vec![(b.x0, r.value), (b.x1, r.value)]
        };
        let line = Line::new(r.label.clone(), r.color, r.stroke, 1, pts);
        labelled |= draw_line(&mut chart, &line, p.legend != LegendAt::None)?;
    }
    let notes = p
        .refs
        .iter()
        .filter(|r| r.vertical)
        .filter_map(|r| r.note.as_ref().map(|n| (r, n)));
    for (k, (r, note)) in notes.enumerate() {
        // Stagger neighbouring notes so events close in time stay readable.
        let dy = 4 + 15 * (k % 3) as i32;
        let font = TextStyle::from((FONT, 12.0)).color(&r.color);
        chart.draw_series(std::iter::once(
            EmptyElement::at((r.value, b.y1)) + Text::new(note.clone(), (4, dy), font),
        ))?;
    }
    for l in &p.lines {
        labelled |= draw_line(&mut chart, l, p.legend != LegendAt::None)?;
    }
    for m in &p.markers {
        draw_marker(&mut chart, m)?;
    }
    let pos = match p.legend {
        LegendAt::None => None,
        LegendAt::Auto => Some(legend_corner(p, b, chart.plotting_area().dim_in_pixel())),
    };
    if let (true, Some(pos)) = (labelled, pos) {
        chart
            .configure_series_labels()
            .position(pos)
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(160, 160, 160))
            .label_font((FONT, 13.0))
            .draw()?;
    }
    Ok(())
}

/// The legend corner covering the fewest points (ties: upper right, upper left, lower right,
/// lower left), from the legend's size estimated from its entries at 13 px text.
fn legend_corner(p: &Panel, b: Bounds, (pw, ph): (u32, u32)) -> SeriesLabelPosition {
    let labels = p
        .refs
        .iter()
        .filter_map(|r| r.label.as_ref())
        .chain(p.lines.iter().filter_map(|l| l.label.as_ref()));
    let (n, chars) = labels.fold((0usize, 0usize), |(n, c), l| (n + 1, c.max(l.chars().count())));
    let w = ((chars as f64 * 7.0 + 50.0) / f64::from(pw.max(1))).min(1.0) * (b.x1 - b.x0);
    let h = ((n as f64 * 17.0 + 14.0) / f64::from(ph.max(1))).min(1.0) * (b.y1 - b.y0);
    let corners = [
        (SeriesLabelPosition::UpperRight, b.x1 - w, b.x1, b.y1 - h, b.y1),
        (SeriesLabelPosition::UpperLeft, b.x0, b.x0 + w, b.y1 - h, b.y1),
        (SeriesLabelPosition::LowerRight, b.x1 - w, b.x1, b.y0, b.y0 + h),
        (SeriesLabelPosition::LowerLeft, b.x0, b.x0 + w, b.y0, b.y0 + h),
    ];
    let points = p
        .lines
        .iter()
        .flat_map(|l| l.points.iter())
        .chain(p.markers.iter().map(|m| &m.at));
    let mut counts = [0usize; 4];
    for &(x, y) in points {
        for (k, &(_, x0, x1, y0, y1)) in corners.iter().enumerate() {
            if x >= x0 && x <= x1 && y >= y0 && y <= y1 {
                counts[k] += 1;
            }
        }
    }
    let mut best = 0;
    for k in 1..4 {
        if counts[k] < counts[best] {
            best = k;
        }
    }
    match best {
        0 => SeriesLabelPosition::UpperRight,
        1 => SeriesLabelPosition::UpperLeft,
        2 => SeriesLabelPosition::LowerRight,
        _ => SeriesLabelPosition::LowerLeft,
    }
}

type Chart<'a, DB> =
    ChartContext<'a, DB, Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>>;

/// Draws one line; returns whether it put an entry in the legend.
fn draw_line<DB: DrawingBackend>(chart: &mut Chart<'_, DB>, l: &Line, legend: bool) -> Result<bool>
where
    DB::ErrorType: 'static,
{
    let style = ShapeStyle {
        color: l.color,
        filled: false,
        stroke_width: l.width,
    };
    let mut label = if legend { l.label.clone() } else { None };
    let mut any = false;
    for seg in segments(&l.points) {
        let seg = decimate(seg, MAX_POINTS);
        let anno = match l.stroke {
            Stroke::Solid => chart.draw_series(LineSeries::new(seg, style))?,
            Stroke::Dashed => chart.draw_series(DashedLineSeries::new(seg, 9, 6, style))?,
            Stroke::Dotted => chart.draw_series(DashedLineSeries::new(seg, 2, 4, style))?,
        };
        if let Some(text) = label.take() {
            any = true;
            let legend_style = ShapeStyle {
                stroke_width: l.width.max(2),
                ..style
            };
            match l.stroke {
                Stroke::Solid => {
                    anno.label(text)
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], legend_style));
                }
                Stroke::Dashed => {
                    anno.label(text)
                        .legend(move |(x, y)| DashedPathElement::new(vec![(x, y), (x + 24, y)], 7, 4, legend_style));
                }
                Stroke::Dotted => {
                    anno.label(text)
                        .legend(move |(x, y)| DashedPathElement::new(vec![(x, y), (x + 24, y)], 2, 3, legend_style));
                }
            }
        }
    }
    Ok(any)
}

fn draw_marker<DB: DrawingBackend>(chart: &mut Chart<'_, DB>, m: &Marker) -> Result<()>
where
    DB::ErrorType: 'static,
{
    if !(m.at.0.is_finite() && m.at.1.is_finite()) {
        return Ok(());
    }
    let filled = ShapeStyle {
        color: m.color,
        filled: true,
        stroke_width: 1,
    };
    let stroke = ShapeStyle {
        color: m.color,
        filled: false,
        stroke_width: 2,
    };
    let text = m.text.clone().unwrap_or_default();
    let font = TextStyle::from((FONT, 13.0)).color(&m.color);
    let base = EmptyElement::at(m.at) + Text::new(text, (8, -16), font);
    match m.shape {
        Shape::Circle => chart.draw_series(std::iter::once(base + Circle::new((0, 0), 4, filled)))?,
        Shape::Cross => chart.draw_series(std::iter::once(base + Cross::new((0, 0), 5, stroke)))?,
        Shape::Square => chart.draw_series(std::iter::once(base + Rectangle::new([(-4, -4), (4, 4)], filled)))?,
        Shape::Triangle => chart.draw_series(std::iter::once(base + TriangleMarker::new((0, 0), 7, filled)))?,
    };
    Ok(())
}

/// Line colours, in order (the "tableau10" palette: distinct, readable on white, in print).
pub const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// The colour of series (or agent) `i`: [`PALETTE`] cycled. Every figure of a run uses
/// `series_color(agent id)` for an agent, so an agent has one colour throughout.
pub fn series_color(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// Draws a single-panel line chart to `path_stem.png` and `path_stem.svg` (1200 x 700 px; the
/// extensions are appended, so `runs/mc/fig_rms` gives `runs/mc/fig_rms.png` and `.svg`).
///
/// - `series`: `(label, points)`; series `i` is drawn solid in [`series_color`]`(i)`. A
///   non-finite coordinate breaks the line there (use `f64::NAN` to leave a gap). An empty label
///   keeps the series out of the legend.
/// - `hlines`: `(label, y)` horizontal reference lines (limits, targets), dashed, in black then
///   greys. They are included in the y range.
///
/// Axis ranges fit all finite data; very long series are decimated (min/max per bucket). The
/// font is registered on first use ([`super::register_font`]); output is deterministic (same
/// arguments, same bytes). Returns the two paths written.
///
/// # Errors
/// Font, drawing and file errors (the directory must exist).
pub fn line_chart(
    path_stem: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[(String, Vec<(f64, f64)>)],
    hlines: &[(String, f64)],
) -> Result<Vec<PathBuf>> {
    let mut panel = Panel::new("", x_label, y_label);
    for (i, (label, pts)) in series.iter().enumerate() {
        let label = (!label.is_empty()).then(|| label.clone());
        panel.lines.push(Line::new(
            label,
            series_color(i).to_rgba(),
            Stroke::Solid,
            2,
            pts.clone(),
        ));
    }
    for (i, (label, y)) in hlines.iter().enumerate() {
        let label = (!label.is_empty()).then(|| label.clone());
        let grey = [0u8, 90, 150][i % 3];
        panel.hline(label, *y, RGBColor(grey, grey, grey).to_rgba(), Stroke::Dashed);
    }
    let fig = Figure {
        title: title.into(),
        size: (1200, 700),
        grid: (1, 1),
        panels: vec![panel],
    };
    render(path_stem, &fig)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segments_break_at_nan() {
        let pts = [(0.0, 1.0), (1.0, f64::NAN), (2.0, 2.0), (3.0, 3.0), (f64::NAN, 0.0)];
        assert_eq!(segments(&pts), vec![vec![(0.0, 1.0)], vec![(2.0, 2.0), (3.0, 3.0)]]);
    }

    #[test]
    fn decimation_keeps_extremes_and_ends() {
        let seg: Vec<(f64, f64)> = (0..10_000).map(|i| (i as f64, ((i * 7919) % 1000) as f64)).collect();
        let d = decimate(seg.clone(), 400);
        assert!(d.len() <= 400);
        assert_eq!(d[0], seg[0]);
        assert_eq!(d[d.len() - 1], seg[seg.len() - 1]);
        let max = d.iter().map(|p| p.1).fold(f64::MIN, f64::max);
        assert_eq!(max, 999.0);
        assert!(d.windows(2).all(|w| w[0].0 < w[1].0));
    }

    #[test]
    fn tick_labels_have_no_rounding_noise() {
        assert_eq!(tick_label(0.30000000000000004, 1.0), "0.3");
        assert_eq!(tick_label(-1e-12, 1.0), "0");
        assert_eq!(tick_label(1500.0, 3000.0), "1500");
        assert_eq!(tick_label(0.05, 0.4), "0.05");
        assert_eq!(tick_label(2.5, 10.0), "2.5");
    }
}
