//! Figures: each written as SVG and PNG (pure-Rust backends, the DejaVu Sans font embedded) and as
//! the CSV of the numbers behind it. Binary-side only: the library never plots.

use std::path::Path;

use anyhow::Context;
use plotters::prelude::*;

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Style {
    Line,
    Dashed,
    Points,
}

/// One named series of (x, y) points.
#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub style: Style,
}

impl Series {
    pub fn new(name: impl Into<String>, points: Vec<(f64, f64)>, style: Style) -> Series {
        Series {
            name: name.into(),
            points,
            style,
        }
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

const COLORS: [RGBColor; 6] = [
    RGBColor(0, 0, 0),
    RGBColor(200, 30, 30),
    RGBColor(230, 130, 0),
    RGBColor(30, 90, 200),
    RGBColor(20, 150, 60),
    RGBColor(140, 40, 160),
];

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
        (lo / 1.3, hi * 1.3)
    } else {
        let pad = 0.05 * (hi - lo).max(1e-12 * hi.abs().max(1.0));
        (lo - pad, hi + pad)
    }
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, plotters::coord::Shift>, f: &Figure) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let (x0, x1) = range(f.series.iter().flat_map(|s| s.points.iter().map(|p| p.0)), f.x_log);
    let (y0, y1) = range(f.series.iter().flat_map(|s| s.points.iter().map(|p| p.1)), f.y_log);
    let mut b = ChartBuilder::on(&root);
    b.caption(&f.caption, ("sans-serif", 15))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(70);
    macro_rules! body {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_desc(&f.x_label)
                .y_desc(&f.y_label)
                .x_label_formatter(&|v| short_number(*v))
                .y_label_formatter(&|v| short_number(*v))
                .label_style(("sans-serif", 13))
                .draw()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            for (i, s) in f.series.iter().enumerate() {
                let c = COLORS[i % COLORS.len()];
                let pts: Vec<(f64, f64)> = s
                    .points
                    .iter()
                    .copied()
                    .filter(|p| {
                        p.0.is_finite() && p.1.is_finite() && (!f.x_log || p.0 > 0.0) && (!f.y_log || p.1 > 0.0)
                    })
                    .collect();
                let anno = match s.style {
                    Style::Line => chart.draw_series(LineSeries::new(pts, c.stroke_width(2))),
                    Style::Dashed => chart.draw_series(DashedLineSeries::new(pts, 6, 4, c.stroke_width(2))),
                    Style::Points => chart.draw_series(pts.into_iter().map(|p| Circle::new(p, 3, c.filled()))),
                }
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
                anno.label(s.name.clone())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font(("sans-serif", 13))
                .draw()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        }};
    }
    match (f.x_log, f.y_log) {
        (false, false) => body!(
            b.build_cartesian_2d(x0..x1, y0..y1)
                .map_err(|e| anyhow::anyhow!("{e:?}"))?
        ),
        (true, false) => body!(
            b.build_cartesian_2d((x0..x1).log_scale(), y0..y1)
                .map_err(|e| anyhow::anyhow!("{e:?}"))?
        ),
        (false, true) => body!(
            b.build_cartesian_2d(x0..x1, (y0..y1).log_scale())
                .map_err(|e| anyhow::anyhow!("{e:?}"))?
        ),
        (true, true) => body!(
            b.build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale())
                .map_err(|e| anyhow::anyhow!("{e:?}"))?
        ),
    }
    root.present().map_err(|e| anyhow::anyhow!("{e:?}"))?;
    Ok(())
}

/// A short number (tick labels, `gbar estimate`'s nuisance lines): 4 significant digits, no
/// float noise; in exponent form outside 0.001 … 100 000.
pub(super) fn short_number(v: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if (1e-3..1e5).contains(&a) {
        let s = format!("{:.*}", (3 - a.log10().floor() as i32).max(0) as usize, v);
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        }
    } else {
        format!("{v:.2e}")
    }
}

/// Write `stem.svg`, `stem.png` and `stem.csv` (columns `series,<x label>,<y label>`) in `dir`.
pub fn save(f: &Figure, dir: &Path, stem: &str) -> anyhow::Result<()> {
    register_font();
    let svg = dir.join(format!("{stem}.svg"));
    draw(SVGBackend::new(&svg, (900, 600)).into_drawing_area(), f)
        .with_context(|| format!("drawing {}", svg.display()))?;
    let png = dir.join(format!("{stem}.png"));
    draw(BitMapBackend::new(&png, (900, 600)).into_drawing_area(), f)
        .with_context(|| format!("drawing {}", png.display()))?;
    let mut csv = format!("series,{},{}\n", csv_name(&f.x_label), csv_name(&f.y_label));
    for s in &f.series {
        for (x, y) in &s.points {
            csv += &format!("{},{x},{y}\n", s.name.replace(',', ";"));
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
    pub value_label: String,
    pub xs: Vec<f64>,
    pub ys: Vec<f64>,
    /// values[iy][ix]
    pub values: Vec<Vec<f64>>,
}

fn heat_color(v: f64) -> RGBColor {
    // White → blue → red, v in [0, 1].
    let v = v.clamp(0.0, 1.0);
    if v < 0.5 {
        let u = v / 0.5;
        RGBColor((255.0 * (1.0 - u)) as u8, (255.0 * (1.0 - 0.6 * u)) as u8, 255)
    } else {
        let u = (v - 0.5) / 0.5;
        RGBColor((255.0 * u) as u8, (102.0 * (1.0 - u)) as u8, (255.0 * (1.0 - u)) as u8)
    }
}

fn draw_heat<DB: DrawingBackend>(root: DrawingArea<DB, plotters::coord::Shift>, h: &HeatMap) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let max = h.values.iter().flatten().copied().fold(0.0, f64::max).max(1e-300);
    let dx = (h.xs[h.xs.len() - 1] - h.xs[0]) / (h.xs.len() - 1) as f64;
    let dy = (h.ys[h.ys.len() - 1] - h.ys[0]) / (h.ys.len() - 1) as f64;
    let mut chart = ChartBuilder::on(&root)
        .caption(&h.caption, ("sans-serif", 15))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(
            h.xs[0] - dx / 2.0..h.xs[h.xs.len() - 1] + dx / 2.0,
            h.ys[0] - dy / 2.0..h.ys[h.ys.len() - 1] + dy / 2.0,
        )
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc(&h.x_label)
        .y_desc(&h.y_label)
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let mut cells = Vec::new();
    for (iy, row) in h.values.iter().enumerate() {
        for (ix, &v) in row.iter().enumerate() {
            let (x, y) = (h.xs[ix], h.ys[iy]);
            cells.push(Rectangle::new(
                [(x - dx / 2.0, y - dy / 2.0), (x + dx / 2.0, y + dy / 2.0)],
                heat_color(v / max).filled(),
            ));
        }
    }
    chart.draw_series(cells).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    root.draw(&Text::new(
        format!("colour: {} (max {max:.3e})", h.value_label),
        (80, 580),
        ("sans-serif", 13),
    ))
    .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    root.present().map_err(|e| anyhow::anyhow!("{e:?}"))?;
    Ok(())
}

/// Write `stem.svg`, `stem.png` and `stem.csv` (columns x, y, value) of a heat map.
pub fn save_heat(h: &HeatMap, dir: &Path, stem: &str) -> anyhow::Result<()> {
    register_font();
    let svg = dir.join(format!("{stem}.svg"));
    draw_heat(SVGBackend::new(&svg, (900, 600)).into_drawing_area(), h)?;
    let png = dir.join(format!("{stem}.png"));
    draw_heat(BitMapBackend::new(&png, (900, 600)).into_drawing_area(), h)?;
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
    Ok(())
}
