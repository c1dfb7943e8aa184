//! Figures: each written as SVG and PNG (pure-Rust backends, the DejaVu Sans font embedded) and as
//! the CSV of the numbers behind it. Binary-side only: the library never plots.
//!
//! The conventions a reader of the seed expects: Monte Carlo points with their error bars, the
//! legend beside the plot (never over the data), tick labels at every decade of a log axis and
//! between, numbers in plain form (2.86, 1e-4, never "−0.0"), heat maps with a colour bar and its
//! units.

use std::path::Path;

use anyhow::Context;
use plotters::coord::Shift;
use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint, Ranged};
use plotters::prelude::*;

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Style {
    /// A solid line.
    Line,
    /// A dashed line (models, bounds).
    Dashed,
    /// A dotted line (limits drawn over a heat map, reference levels).
    Dotted,
    /// Markers, with the series' error bars when it has them (Monte Carlo points).
    Points,
    /// A thin grey guide for the eye (e.g. 1/√N); only guides with a name get a legend entry.
    Guide,
}

/// One named series of (x, y) points.
#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub style: Style,
    /// One standard error of each point's y (drawn as ± bars), empty for exact values.
    pub y_err: Vec<f64>,
}

impl Series {
    pub fn new(name: impl Into<String>, points: Vec<(f64, f64)>, style: Style) -> Series {
        Series {
            name: name.into(),
            points,
            style,
            y_err: Vec::new(),
        }
    }

    /// The series with ± `errors` on its points (one per point).
    pub fn with_errors(mut self, errors: Vec<f64>) -> Series {
        assert_eq!(
            errors.len(),
            self.points.len(),
            "one error per point of `{}`",
            self.name
        );
        self.y_err = errors;
        self
    }
}

/// An x–y figure.
#[derive(Debug, Clone)]
pub struct Figure {
    /// The caption line: what is shown and the run's parameters.
    pub caption: String,
    /// Axis labels with units; also the CSV column names.
    pub x_label: String,
    pub y_label: String,
    pub x_log: bool,
    pub y_log: bool,
    pub series: Vec<Series>,
}

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular());
    });
}

/// Canvas and legend sizes, pixels.
const WIDTH: u32 = 1100;
const HEIGHT: u32 = 620;
const LEGEND_WIDTH: u32 = 270;

/// Colours of the series (Okabe–Ito, distinguishable with the common colour-vision deficiencies),
/// combined with [`MARKERS`] marker shapes so that no two series of a figure look alike.
const PALETTE: [RGBColor; 8] = [
    RGBColor(0, 0, 0),
    RGBColor(213, 94, 0),
    RGBColor(0, 114, 178),
    RGBColor(230, 159, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(86, 180, 233),
    RGBColor(120, 120, 120),
];
const GUIDE: RGBColor = RGBColor(185, 185, 185);
const MARKERS: usize = 5;

fn err(e: impl std::fmt::Debug) -> anyhow::Error {
    anyhow::anyhow!("{e:?}")
}

/// A tick label: "0" for a value within 1e-9 of the axis' `span` of zero (no "−0.0" from
/// rounding), plain decimals with up to 4 significant digits in 1e-4 … 1e5, otherwise a short
/// mantissa and exponent ("1e-5", "2.5e6").
pub(super) fn tick_label(v: f64, span: f64) -> String {
    if v == 0.0 || v.abs() < 1e-9 * span.abs() {
        return "0".into();
    }
    let a = v.abs();
    if (1e-4..1e5).contains(&a) {
        let decimals = (3 - a.log10().floor() as i32).max(0) as usize;
        trim_zeros(format!("{v:.decimals$}"))
    } else {
        let s = format!("{v:.2e}");
        let (m, e) = s.split_once('e').expect("exponent form");
        format!("{}e{e}", trim_zeros(m.to_string()))
    }
}

fn trim_zeros(s: String) -> String {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// A short number (`gbar estimate`'s nuisance lines): 4 significant digits, no float noise; in
/// exponent form outside 0.001 … 100 000.
pub(super) fn short_number(v: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if (1e-3..1e5).contains(&a) {
        let s = format!("{:.*}", (3 - a.log10().floor() as i32).max(0) as usize, v);
        trim_zeros(s)
    } else {
        format!("{v:.2e}")
    }
}

/// The range of `values` on an axis, padded; a log axis keeps the positive values.
fn range(values: impl Iterator<Item = f64>, log: bool) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite() && (!log || *v > 0.0)) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (if log { 0.1 } else { 0.0 }, 1.0);
    }
    if log {
        let pad = (hi / lo).powf(0.04).max(1.05);
        (lo / pad, hi * pad)
    } else {
        let pad = 0.05 * (hi - lo).max(1e-12 * hi.abs().max(1.0));
        (lo - pad, hi + pad)
    }
}

/// Labelled (bold) and unlabelled (light) ticks of a linear axis: steps of 1, 2, 2.5 or 5 × 10^k,
/// about 8 labels.
fn linear_ticks(lo: f64, hi: f64) -> (Vec<f64>, Vec<f64>) {
    let raw = (hi - lo) / 8.0;
    let p = 10f64.powf(raw.log10().floor());
    let (step, sub) = [(1.0, 5.0), (2.0, 4.0), (2.5, 5.0), (5.0, 5.0), (10.0, 5.0)]
        .into_iter()
        .find(|(m, _)| m * p >= raw)
        .map(|(m, s)| (m * p, s))
        .unwrap_or((10.0 * p, 5.0));
    let ticks = |h: f64| -> Vec<f64> {
        let k0 = (lo / h).ceil() as i64;
        let k1 = (hi / h).floor() as i64;
        (k0..=k1).map(|k| k as f64 * h).collect()
    };
    (ticks(step), ticks(step / sub))
}

/// Ticks of a log axis: every decade and between (1, 2, 5 × 10^k; also 3 within a decade or
/// two; only the decades beyond 5 decades), light ticks at every integer mantissa.
fn log_ticks(lo: f64, hi: f64) -> (Vec<f64>, Vec<f64>) {
    let decades = (hi / lo).log10();
    let mantissas: &[f64] = if decades <= 1.3 {
        &[1.0, 1.5, 2.0, 3.0, 5.0, 7.0]
    } else if decades <= 2.3 {
        &[1.0, 2.0, 3.0, 5.0]
    } else if decades <= 5.0 {
        &[1.0, 2.0, 5.0]
    } else {
        &[1.0]
    };
    let (k0, k1) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
    let pick = |ms: &[f64]| -> Vec<f64> {
        (k0..=k1)
            .flat_map(|k| ms.iter().map(move |m| m * 10f64.powi(k)))
            .filter(|v| *v >= lo && *v <= hi)
            .collect()
    };
    let light = pick(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]);
    (pick(mantissas), light)
}

/// An axis of a figure, linear or logarithmic, with its own labelled (bold) and light ticks
/// (plotters' own log axis labels too few decades).
#[derive(Debug, Clone)]
struct Axis {
    lo: f64,
    hi: f64,
    log: bool,
    bold: Vec<f64>,
    light: Vec<f64>,
}

impl Axis {
    fn new(lo: f64, hi: f64, log: bool) -> Axis {
        let (bold, light) = if log { log_ticks(lo, hi) } else { linear_ticks(lo, hi) };
        Axis {
            lo,
            hi,
            log,
            bold,
            light,
        }
    }
}

impl Ranged for Axis {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, v: &f64, limit: (i32, i32)) -> i32 {
        let f = if !self.log {
            (v - self.lo) / (self.hi - self.lo)
        } else if *v > 0.0 {
            (v.ln() - self.lo.ln()) / (self.hi.ln() - self.lo.ln())
        } else {
            -10.0
        };
        (limit.0 as f64 + f * (limit.1 - limit.0) as f64)
            .clamp(-1e6, 1e6)
            .round() as i32
    }

    fn key_points<H: KeyPointHint>(&self, hint: H) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            self.light.clone()
        } else {
            self.bold.clone()
        }
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.lo..self.hi
    }
}

/// Break `text` into lines of at most `width` characters at spaces.
fn wrap(text: &str, width: usize) -> Vec<String> {
    let mut lines = Vec::new();
    let mut line = String::new();
    for word in text.split(' ') {
        if !line.is_empty() && line.chars().count() + 1 + word.chars().count() > width {
            lines.push(std::mem::take(&mut line));
        }
        if !line.is_empty() {
            line.push(' ');
        }
        line.push_str(word);
    }
    if !line.is_empty() {
        lines.push(line);
    }
    lines
}

/// A marker of shape `shape` (0 circle, 1 triangle, 2 square, 3 diamond, 4 cross) at a pixel
/// position of `area`.
fn draw_marker<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    at: (i32, i32),
    shape: usize,
    c: RGBColor,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let (x, y) = at;
    match shape % MARKERS {
        0 => area.draw(&Circle::new(at, 4, c.filled())),
        1 => area.draw(&TriangleMarker::new(at, 5, c.filled())),
        2 => area.draw(&Rectangle::new([(x - 4, y - 4), (x + 4, y + 4)], c.filled())),
        3 => area.draw(&Polygon::new(
            vec![(x, y - 5), (x + 5, y), (x, y + 5), (x - 5, y)],
            c.filled(),
        )),
        _ => area.draw(&Cross::new(at, 4, c.stroke_width(2))),
    }
    .map_err(err)
}

/// How each series of a figure is drawn: its colour and, for points, its marker. A series
/// without a name continues the one before it (same colour and marker, no legend entry): the
/// pieces of one curve, the second wall of a chamber.
fn looks(series: &[Series]) -> Vec<(RGBColor, usize)> {
    let (mut colour, mut marker) = (0, 0);
    let mut out: Vec<(RGBColor, usize)> = Vec::with_capacity(series.len());
    for s in series {
        if s.name.is_empty()
            && let Some(&last) = out.last()
        {
            out.push(if s.style == Style::Guide { (GUIDE, last.1) } else { last });
            continue;
        }
        let c = if s.style == Style::Guide {
            GUIDE
        } else {
            colour += 1;
            PALETTE[(colour - 1) % PALETTE.len()]
        };
        out.push((c, marker));
        if s.style == Style::Points {
            marker += 1;
        }
    }
    out
}

/// The legend, in its own panel beside the plot: a sample of each named series and its name.
fn draw_legend<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, series: &[Series], top: i32) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let looks = looks(series);
    let font = ("sans-serif", 13).into_font();
    let mut y = top;
    for (s, &(c, m)) in series.iter().zip(&looks) {
        if s.name.is_empty() {
            continue;
        }
        let (x0, x1, ym) = (8, 38, y + 7);
        match s.style {
            Style::Line => area.draw(&PathElement::new(vec![(x0, ym), (x1, ym)], c.stroke_width(2))),
            Style::Guide => area.draw(&PathElement::new(vec![(x0, ym), (x1, ym)], c.stroke_width(1))),
            Style::Dashed => {
                area.draw(&PathElement::new(vec![(x0, ym), (x0 + 11, ym)], c.stroke_width(2)))
                    .map_err(err)?;
                area.draw(&PathElement::new(vec![(x0 + 19, ym), (x1, ym)], c.stroke_width(2)))
            }
            Style::Dotted => {
                for k in 0..5 {
                    area.draw(&Circle::new((x0 + 2 + 7 * k, ym), 1, c.filled()))
                        .map_err(err)?;
                }
                Ok(())
            }
            Style::Points => {
                if !s.y_err.is_empty() {
                    area.draw(&PathElement::new(vec![(23, ym - 8), (23, ym + 8)], c.stroke_width(1)))
                        .map_err(err)?;
                }
                draw_marker(area, (23, ym), m, c)?;
                Ok(())
            }
        }
        .map_err(err)?;
        for line in wrap(&s.name, 30) {
            area.draw(&Text::new(line, (46, y), font.clone())).map_err(err)?;
            y += 17;
        }
        y += 6;
    }
    Ok(())
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, f: &Figure) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(err)?;
    let root = root.titled(&f.caption, ("sans-serif", 15)).map_err(err)?;
    let (plot, legend) = root.split_horizontally(WIDTH - LEGEND_WIDTH);
    let xs = f.series.iter().flat_map(|s| s.points.iter().map(|p| p.0));
    let ys = f.series.iter().flat_map(|s| {
        s.points.iter().enumerate().flat_map(move |(k, p)| {
            let e = s.y_err.get(k).copied().unwrap_or(0.0);
            [p.1 - e, p.1, p.1 + e]
        })
    });
    let (x0, x1) = range(xs, f.x_log);
    let (y0, y1) = range(ys, f.y_log);
    let (x_span, y_span) = (x1 - x0, y1 - y0);
    let mut b = ChartBuilder::on(&plot);
    b.margin(12).x_label_area_size(45).y_label_area_size(70);
    let looks = looks(&f.series);
    {
        {
            let mut chart = b
                .build_cartesian_2d(Axis::new(x0, x1, f.x_log), Axis::new(y0, y1, f.y_log))
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc(&f.x_label)
                .y_desc(&f.y_label)
                .x_label_formatter(&|v| tick_label(*v, x_span))
                .y_label_formatter(&|v| tick_label(*v, y_span))
                .label_style(("sans-serif", 13))
                .draw()
                .map_err(err)?;
            for (s, &(c, m)) in f.series.iter().zip(&looks) {
                let keep = |p: &(f64, f64)| {
                    p.0.is_finite() && p.1.is_finite() && (!f.x_log || p.0 > 0.0) && (!f.y_log || p.1 > 0.0)
                };
                let pts: Vec<(f64, f64)> = s.points.iter().copied().filter(keep).collect();
                let bars: Vec<_> = s
                    .points
                    .iter()
                    .zip(&s.y_err)
                    .filter(|(p, e)| keep(p) && e.is_finite() && **e > 0.0)
                    .map(|(&(x, y), &e)| {
                        // On a log axis a bar reaching 0 or below runs off the bottom.
                        let lo = if f.y_log { (y - e).max(y * 1e-3) } else { y - e };
                        ErrorBar::new_vertical(x, lo, y, y + e, c.stroke_width(1), 8)
                    })
                    .collect();
                chart.draw_series(bars).map_err(err)?;
                match s.style {
                    Style::Line => chart.draw_series(LineSeries::new(pts, c.stroke_width(2))).map(|_| ()),
                    Style::Guide => chart.draw_series(LineSeries::new(pts, c.stroke_width(1))).map(|_| ()),
                    Style::Dashed => chart
                        .draw_series(DashedLineSeries::new(pts, 7, 5, c.stroke_width(2)))
                        .map(|_| ()),
                    Style::Dotted => chart
                        .draw_series(DashedLineSeries::new(pts, 2, 4, c.stroke_width(2)))
                        .map(|_| ()),
                    Style::Points => match m % MARKERS {
                        0 => chart
                            .draw_series(pts.into_iter().map(|p| Circle::new(p, 4, c.filled())))
                            .map(|_| ()),
                        1 => chart
                            .draw_series(pts.into_iter().map(|p| TriangleMarker::new(p, 5, c.filled())))
                            .map(|_| ()),
                        2 => chart
                            .draw_series(
                                pts.into_iter()
                                    .map(|p| EmptyElement::at(p) + Rectangle::new([(-4, -4), (4, 4)], c.filled())),
                            )
                            .map(|_| ()),
                        3 => chart
                            .draw_series(pts.into_iter().map(|p| {
                                EmptyElement::at(p) + Polygon::new(vec![(0, -5), (5, 0), (0, 5), (-5, 0)], c.filled())
                            }))
                            .map(|_| ()),
                        _ => chart
                            .draw_series(pts.into_iter().map(|p| Cross::new(p, 4, c.stroke_width(2))))
                            .map(|_| ()),
                    },
                }
                .map_err(err)?;
            }
        }
    }
    draw_legend(&legend, &f.series, 20)?;
    root.present().map_err(err)?;
    Ok(())
}

/// Write `stem.svg`, `stem.png` and `stem.csv` (columns `series,<x label>,<y label>`, and
/// `<y label>_err` when a series has errors) in `dir`.
pub fn save(f: &Figure, dir: &Path, stem: &str) -> anyhow::Result<()> {
    register_font();
    let svg = dir.join(format!("{stem}.svg"));
    draw(SVGBackend::new(&svg, (WIDTH, HEIGHT)).into_drawing_area(), f)
        .with_context(|| format!("drawing {}", svg.display()))?;
    let png = dir.join(format!("{stem}.png"));
    draw(BitMapBackend::new(&png, (WIDTH, HEIGHT)).into_drawing_area(), f)
        .with_context(|| format!("drawing {}", png.display()))?;
    let with_errors = f.series.iter().any(|s| !s.y_err.is_empty());
    let (xn, yn) = (csv_name(&f.x_label), csv_name(&f.y_label));
    let mut csv = if with_errors {
        format!("series,{xn},{yn},{yn}_err\n")
    } else {
        format!("series,{xn},{yn}\n")
    };
    // A series without a name continues the one before it (see `looks`): its rows carry that name.
    let mut name = String::new();
    for s in &f.series {
        if !s.name.is_empty() {
            name = s.name.replace(',', ";");
        }
        for (k, (x, y)) in s.points.iter().enumerate() {
            if with_errors {
                let e = s.y_err.get(k).map_or(String::new(), |e| e.to_string());
                csv += &format!("{name},{x},{y},{e}\n");
            } else {
                csv += &format!("{name},{x},{y}\n");
            }
        }
    }
    std::fs::write(dir.join(format!("{stem}.csv")), csv)?;
    Ok(())
}

/// A column name from an axis label: `time of flight t (s)` → `time_of_flight_t_s`.
fn csv_name(label: &str) -> String {
    let mut s: String = label
        .chars()
        .map(|c| {
            if c.is_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                '_'
            }
        })
        .collect();
    while s.contains("__") {
        s = s.replace("__", "_");
    }
    s.trim_matches('_').to_string()
}

/// A heat map of z over a regular (x, y) grid, values ≥ 0, with a caption.
pub struct HeatMap {
    pub caption: String,
    pub x_label: String,
    pub y_label: String,
    /// What the colour is, with units (the colour bar's title).
    pub value_label: String,
    pub xs: Vec<f64>,
    pub ys: Vec<f64>,
    /// values[iy][ix]
    pub values: Vec<Vec<f64>>,
    /// Names of the values 0, 1, 2, … when they are categories: a legend of coloured boxes
    /// instead of a colour bar.
    pub categories: Vec<String>,
    /// Lines drawn over the map in black (e.g. the shadow zone's limits, dotted), named in the
    /// legend.
    pub overlays: Vec<Series>,
}

/// The viridis colour map at v ∈ [0, 1] (piecewise linear between 9 of its colours).
fn viridis(v: f64) -> RGBColor {
    const STOPS: [(u8, u8, u8); 9] = [
        (68, 1, 84),
        (71, 45, 123),
        (59, 82, 139),
        (44, 114, 142),
        (33, 145, 140),
        (40, 174, 128),
        (94, 201, 98),
        (170, 220, 50),
        (253, 231, 37),
    ];
    let x = v.clamp(0.0, 1.0) * (STOPS.len() - 1) as f64;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f64;
    let mix = |a: u8, b: u8| (a as f64 + f * (b as f64 - a as f64)).round() as u8;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// Colours of categories.
const CATEGORY_COLOURS: [RGBColor; 6] = [
    RGBColor(90, 90, 90),
    RGBColor(245, 245, 245),
    RGBColor(213, 94, 0),
    RGBColor(0, 114, 178),
    RGBColor(0, 158, 115),
    RGBColor(230, 159, 0),
];

/// The colour of a cell: its category's, or white for exactly 0 (no current, as the shadow) and
/// viridis of value / max otherwise.
fn cell_colour(h: &HeatMap, v: f64, max: f64) -> RGBColor {
    if !h.categories.is_empty() {
        CATEGORY_COLOURS[(v.max(0.0) as usize).min(CATEGORY_COLOURS.len() - 1)]
    } else if v <= 0.0 {
        WHITE
    } else {
        viridis(v / max)
    }
}

const BAR_PANEL: u32 = 250;

fn draw_heat<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, h: &HeatMap) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(err)?;
    let root = root.titled(&h.caption, ("sans-serif", 15)).map_err(err)?;
    let (plot, side) = root.split_horizontally(WIDTH - BAR_PANEL);
    let max = h.values.iter().flatten().copied().fold(0.0, f64::max).max(1e-300);
    let dx = (h.xs[h.xs.len() - 1] - h.xs[0]) / (h.xs.len() - 1) as f64;
    let dy = (h.ys[h.ys.len() - 1] - h.ys[0]) / (h.ys.len() - 1) as f64;
    let (x0, x1) = (h.xs[0] - dx / 2.0, h.xs[h.xs.len() - 1] + dx / 2.0);
    let (y0, y1) = (h.ys[0] - dy / 2.0, h.ys[h.ys.len() - 1] + dy / 2.0);
    let mut chart = ChartBuilder::on(&plot)
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(Axis::new(x0, x1, false), Axis::new(y0, y1, false))
        .map_err(err)?;
    let mut cells = Vec::new();
    for (iy, row) in h.values.iter().enumerate() {
        for (ix, &v) in row.iter().enumerate() {
            let (x, y) = (h.xs[ix], h.ys[iy]);
            cells.push(Rectangle::new(
                [(x - dx / 2.0, y - dy / 2.0), (x + dx / 2.0, y + dy / 2.0)],
                cell_colour(h, v, max).filled(),
            ));
        }
    }
    chart.draw_series(cells).map_err(err)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc(&h.x_label)
        .y_desc(&h.y_label)
        .x_label_formatter(&|v| tick_label(*v, x1 - x0))
        .y_label_formatter(&|v| tick_label(*v, y1 - y0))
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(err)?;
    for s in &h.overlays {
        let pts: Vec<(f64, f64)> = s
            .points
            .iter()
            .copied()
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .collect();
        let style = BLACK.stroke_width(2);
        match s.style {
            Style::Dotted => chart.draw_series(DashedLineSeries::new(pts, 2, 4, style)).map(|_| ()),
            Style::Dashed => chart.draw_series(DashedLineSeries::new(pts, 7, 5, style)).map(|_| ()),
            _ => chart.draw_series(LineSeries::new(pts, style)).map(|_| ()),
        }
        .map_err(err)?;
    }
    let font = ("sans-serif", 13).into_font();
    let mut y = 20;
    for line in wrap(&h.value_label, 32) {
        side.draw(&Text::new(line, (10, y), font.clone())).map_err(err)?;
        y += 17;
    }
    y += 8;
    if h.categories.is_empty() {
        // The colour bar: 0 (white) to max, with ticks.
        // Room below the bar for the overlays' legend.
        let named = h.overlays.iter().filter(|s| !s.name.is_empty()).count() as i32;
        let (top, bottom) = (y + 4, HEIGHT as i32 - 60 - 45 * named);
        let steps = 200;
        for k in 0..steps {
            let v0 = k as f64 / steps as f64;
            let ya = bottom - ((bottom - top) as f64 * (k + 1) as f64 / steps as f64) as i32;
            let yb = bottom - ((bottom - top) as f64 * k as f64 / steps as f64) as i32;
            side.draw(&Rectangle::new(
                [(12, ya), (36, yb)],
                viridis(v0 + 0.5 / steps as f64).filled(),
            ))
            .map_err(err)?;
        }
        side.draw(&Rectangle::new([(12, top), (36, bottom)], BLACK.stroke_width(1)))
            .map_err(err)?;
        let (ticks, _) = linear_ticks(0.0, max);
        for t in ticks {
            let ty = bottom - ((bottom - top) as f64 * t / max) as i32;
            side.draw(&PathElement::new(vec![(36, ty), (42, ty)], BLACK.stroke_width(1)))
                .map_err(err)?;
            side.draw(&Text::new(tick_label(t, max), (46, ty - 7), font.clone()))
                .map_err(err)?;
        }
        side.draw(&Text::new("white: exactly 0", (10, bottom + 12), font.clone()))
            .map_err(err)?;
        y = bottom + 36;
    } else {
        for (k, name) in h.categories.iter().enumerate() {
            let c = CATEGORY_COLOURS[k.min(CATEGORY_COLOURS.len() - 1)];
            side.draw(&Rectangle::new([(12, y), (30, y + 14)], c.filled()))
                .map_err(err)?;
            side.draw(&Rectangle::new([(12, y), (30, y + 14)], BLACK.stroke_width(1)))
                .map_err(err)?;
            for line in wrap(&format!("{k}: {name}"), 28) {
                side.draw(&Text::new(line, (38, y), font.clone())).map_err(err)?;
                y += 17;
            }
            y += 8;
        }
    }
    for s in h.overlays.iter().filter(|s| !s.name.is_empty()) {
        let ym = y + 7;
        match s.style {
            Style::Dotted => {
                for k in 0..5 {
                    side.draw(&Circle::new((14 + 7 * k, ym), 1, BLACK.filled()))
                        .map_err(err)?;
                }
            }
            Style::Dashed => {
                side.draw(&PathElement::new(vec![(12, ym), (23, ym)], BLACK.stroke_width(2)))
                    .map_err(err)?;
                side.draw(&PathElement::new(vec![(31, ym), (42, ym)], BLACK.stroke_width(2)))
                    .map_err(err)?;
            }
            _ => {
                side.draw(&PathElement::new(vec![(12, ym), (42, ym)], BLACK.stroke_width(2)))
                    .map_err(err)?;
            }
        }
        for line in wrap(&s.name, 28) {
            side.draw(&Text::new(line, (50, y), font.clone())).map_err(err)?;
            y += 17;
        }
        y += 6;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// Write `stem.svg`, `stem.png` and `stem.csv` (columns x, y, value) of a heat map; the overlays'
/// points, when there are any, in `stem_overlays.csv`.
pub fn save_heat(h: &HeatMap, dir: &Path, stem: &str) -> anyhow::Result<()> {
    register_font();
    let svg = dir.join(format!("{stem}.svg"));
    draw_heat(SVGBackend::new(&svg, (WIDTH, HEIGHT)).into_drawing_area(), h)?;
    let png = dir.join(format!("{stem}.png"));
    draw_heat(BitMapBackend::new(&png, (WIDTH, HEIGHT)).into_drawing_area(), h)?;
    let mut csv = format!(
        "{},{},{}\n",
        csv_name(&h.x_label),
        csv_name(&h.y_label),
        csv_name(&h.value_label)
    );
    for (iy, row) in h.values.iter().enumerate() {
        for (ix, v) in row.iter().enumerate() {
            csv += &format!("{},{},{v}\n", h.xs[ix], h.ys[iy]);
        }
    }
    std::fs::write(dir.join(format!("{stem}.csv")), csv)?;
    if !h.overlays.is_empty() {
        let mut o = format!("series,{},{}\n", csv_name(&h.x_label), csv_name(&h.y_label));
        let mut name = String::new();
        for s in &h.overlays {
            if !s.name.is_empty() {
                name = s.name.replace(',', ";");
            }
            for (x, y) in &s.points {
                o += &format!("{name},{x},{y}\n");
            }
        }
        std::fs::write(dir.join(format!("{stem}_overlays.csv")), o)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_labels_are_plain_numbers_without_a_negative_zero() {
        assert_eq!(tick_label(-1.3877787807814457e-17, 0.6), "0");
        assert_eq!(tick_label(2.864, 1.0), "2.864");
        assert_eq!(tick_label(0.30000000000000004, 1.0), "0.3");
        assert_eq!(tick_label(-0.1, 1.0), "-0.1");
        assert_eq!(tick_label(1e-5, 1e-3), "1e-5");
        assert_eq!(tick_label(2.5e-5, 1e-3), "2.5e-5");
        assert_eq!(tick_label(1e-4, 1e-3), "0.0001");
        assert_eq!(tick_label(20000.0, 1e4), "20000");
        assert_eq!(tick_label(3e6, 1e6), "3e6");
    }

    #[test]
    fn a_log_axis_has_a_label_at_every_decade_and_between() {
        let (bold, light) = log_ticks(0.02, 30.0);
        for v in [0.1, 1.0, 10.0, 0.05, 0.2, 0.5, 2.0, 5.0, 20.0] {
            assert!(
                bold.iter().any(|b| (b / v - 1.0).abs() < 1e-12),
                "{v} missing from {bold:?}"
            );
        }
        assert!(light.len() > bold.len());
        // Within a decade, still several labels.
        let (bold, _) = log_ticks(2e-5, 1.5e-4);
        assert!(bold.len() >= 4, "{bold:?}");
        // Over many decades, the decades.
        let (bold, _) = log_ticks(1e-3, 1e6);
        assert_eq!(bold.len(), 10, "{bold:?}");
    }

    #[test]
    fn linear_ticks_are_round_and_cover_the_range() {
        let (bold, _) = linear_ticks(-0.31, 0.31);
        assert!(bold.contains(&0.0), "{bold:?}");
        assert!(bold.len() >= 5 && bold.len() <= 13, "{bold:?}");
        let (bold, _) = linear_ticks(8.81, 10.81);
        assert!(
            bold.iter().all(|v| ((v * 4.0).round() - v * 4.0).abs() < 1e-9),
            "{bold:?}"
        );
    }
}
