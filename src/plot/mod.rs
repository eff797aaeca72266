//! Plots for the evaluation commands: one style, each written as SVG (for the docs) and
//! PNG (for slides and papers' drafts), at the size `--size` asks.
//!
//! Text is laid out and drawn with DejaVu Sans, compiled in, so a PNG looks the same on
//! a machine without fonts; the SVG names the family and the viewer draws it.

use anyhow::{bail, Result};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// DejaVu Sans (its licence: `DejaVuSans.LICENSE` beside this file).
const FONT: &[u8] = include_bytes!("DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

/// Okabe and Ito's colour-blind-safe palette, black first after the blue.
const PALETTE: [RGBColor; 8] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(86, 180, 233),
    RGBColor(230, 159, 0),
    RGBColor(0, 0, 0),
    RGBColor(240, 228, 66),
];

fn colour(i: usize) -> RGBAColor {
    PALETTE[i % PALETTE.len()].to_rgba()
}

/// Register the compiled-in font once: plotters needs it to measure text even in SVG.
fn register_font() -> Result<()> {
    static REGISTERED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    if !ok {
        bail!("the plots' compiled-in font could not be read");
    }
    Ok(())
}

/// A figure's size in pixels; fonts and lines scale with its height.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Size {
    pub width: u32,
    pub height: u32,
}

impl Default for Size {
    fn default() -> Self {
        Size {
            width: 960,
            height: 600,
        }
    }
}

impl Size {
    /// `WIDTHxHEIGHT` in pixels, each in [320, 4000] (for `--size`).
    pub fn parse(s: &str) -> std::result::Result<Size, String> {
        let (w, h) = s
            .split_once(['x', 'X'])
            .ok_or_else(|| format!("{s:?}: expected WIDTHxHEIGHT in pixels, e.g. 1600x1000"))?;
        let px = |v: &str, what: &str| -> std::result::Result<u32, String> {
            let n: u32 = v
                .trim()
                .parse()
                .map_err(|_| format!("{s:?}: the {what} {v:?} is not a whole number"))?;
            if !(320..=4000).contains(&n) {
                return Err(format!("{s:?}: the {what} must be in [320, 4000] pixels"));
            }
            Ok(n)
        };
        Ok(Size {
            width: px(w, "width")?,
            height: px(h, "height")?,
        })
    }

    /// A font or line size given for the default height, scaled to this one.
    fn px(&self, at_600: f64) -> u32 {
        (at_600 * self.height as f64 / 600.0).round().max(1.0) as u32
    }
}

/// `--size` for every command that writes figures.
#[derive(clap::Args, Debug, Clone)]
pub struct FigureArgs {
    /// Size of the figures (each written as SVG and PNG), WIDTHxHEIGHT pixels, each in [320, 4000]
    #[arg(long, value_name = "WxH", default_value = "960x600", value_parser = Size::parse)]
    pub size: Size,
}

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mark {
    /// A line through the points.
    Line,
    /// A line with a marker at each point (measured at those x only).
    LineMarkers,
    /// Points only.
    Points,
    /// Crosses only, in red: runs flagged (e.g. unstable).
    Flagged,
}

/// One series of a line plot.
#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub mark: Mark,
    /// A colour of its own (None: the palette's next), e.g. grey for measured data.
    pub colour: Option<RGBColor>,
    /// Whether the legend lists it (one entry for a family of lines drawn alike).
    pub in_legend: bool,
}

impl Series {
    pub fn line(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Series {
            name: name.into(),
            points,
            mark: Mark::Line,
            colour: None,
            in_legend: true,
        }
    }
    pub fn markers(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Series {
            mark: Mark::LineMarkers,
            ..Series::line(name, points)
        }
    }
    pub fn points(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Series {
            mark: Mark::Points,
            ..Series::line(name, points)
        }
    }
    /// Drawn in `colour`.
    pub fn coloured(self, colour: RGBColor) -> Self {
        Series {
            colour: Some(colour),
            ..self
        }
    }
    /// Left out of the legend.
    pub fn unlisted(self) -> Self {
        Series {
            in_legend: false,
            ..self
        }
    }
    pub fn flagged(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Series {
            mark: Mark::Flagged,
            ..Series::line(name, points)
        }
    }
}

/// A line plot: title, a subtitle (what it ran on: record, rate, predictor; the
/// legend's terms), axes and series.
#[derive(Debug, Clone, Default)]
pub struct LinePlot {
    pub title: String,
    pub subtitle: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// A logarithmic y axis (values at or below 0 are left out).
    pub log_y: bool,
}

/// One bar of a bar chart: a label, a value, an optional error bar (low, high), the
/// single values behind it (drawn as dots), a figure written above it, and whether it
/// is the highlighted one (the default).
#[derive(Debug, Clone, Default)]
pub struct Bar {
    pub label: String,
    pub value: f64,
    pub interval: Option<(f64, f64)>,
    pub spread: Vec<f64>,
    pub note: String,
    pub highlight: bool,
}

/// A bar chart with dashed horizontal marks (a paper's figure, a clinical target).
#[derive(Debug, Clone, Default)]
pub struct BarPlot {
    pub title: String,
    pub subtitle: String,
    pub y_label: String,
    pub bars: Vec<Bar>,
    pub marks: Vec<(String, f64)>,
}

/// The files a plot at `svg` is written as: it and its PNG twin.
pub fn outputs(svg: &Path) -> [PathBuf; 2] {
    [svg.to_path_buf(), svg.with_extension("png")]
}

/// Write `p` to `svg` and to the same name with `.png`, each whole or not at all.
pub fn line_plot(svg: &Path, size: Size, p: &LinePlot) -> Result<()> {
    register_font()?;
    let [svg, png] = outputs(svg);
    crate::report::replace_file(&svg, |tmp| {
        draw_line(
            SVGBackend::new(tmp, (size.width, size.height)),
            size,
            p,
            tmp,
        )
    })?;
    crate::report::replace_file(&png, |tmp| {
        let tmp = tmp.with_extension("png");
        let r = draw_line(
            BitMapBackend::new(&tmp, (size.width, size.height)),
            size,
            p,
            &tmp,
        );
        finish_png(&tmp, &png, r)
    })
}

/// Write `p` to `svg` and its PNG twin.
pub fn bar_plot(svg: &Path, size: Size, p: &BarPlot) -> Result<()> {
    register_font()?;
    let [svg, png] = outputs(svg);
    crate::report::replace_file(&svg, |tmp| {
        draw_bars(
            SVGBackend::new(tmp, (size.width, size.height)),
            size,
            p,
            tmp,
        )
    })?;
    crate::report::replace_file(&png, |tmp| {
        let tmp = tmp.with_extension("png");
        let r = draw_bars(
            BitMapBackend::new(&tmp, (size.width, size.height)),
            size,
            p,
            &tmp,
        );
        finish_png(&tmp, &png, r)
    })
}

/// The bitmap backend picks its encoder by the file's extension, so it draws to a
/// `.png` scratch name; that file then becomes the replacement's scratch file.
fn finish_png(drawn: &Path, dest: &Path, r: Result<()>) -> Result<()> {
    let scratch = drawn.with_extension("");
    let moved = r.and_then(|_| {
        std::fs::rename(drawn, &scratch)
            .map_err(|e| anyhow::anyhow!("plot {}: {e}", dest.display()))
    });
    if moved.is_err() {
        let _ = std::fs::remove_file(drawn);
    }
    moved
}

/// A tick's label: at most six decimals, no trailing zeros (0.1, 1, 2.5, 1000).
fn tick(v: &f64) -> String {
    let r = (v * 1e6).round() / 1e6;
    if r == 0.0 {
        "0".into()
    } else {
        format!("{r}")
    }
}

fn err<E: std::fmt::Debug>(path: &Path) -> impl Fn(E) -> anyhow::Error + '_ {
    move |e| anyhow::anyhow!("plot {}: {e:?}", path.display())
}

/// Title and subtitle at the top; the area left for the chart.
fn header<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    size: Size,
    title: &str,
    subtitle: &str,
    path: &Path,
) -> Result<DrawingArea<DB, Shift>> {
    root.fill(&WHITE).map_err(err(path))?;
    let title_px = size.px(26.0);
    let sub_px = size.px(17.0);
    let lines = subtitle.lines().count() as u32;
    let top = size.px(10.0) + title_px + size.px(6.0) + lines * (sub_px + size.px(4.0));
    let (head, body) = root.split_vertically(top);
    let centre = |s: u32| {
        TextStyle::from((FAMILY, s).into_font()).pos(plotters::style::text_anchor::Pos::new(
            plotters::style::text_anchor::HPos::Center,
            plotters::style::text_anchor::VPos::Top,
        ))
    };
    let x = size.width as i32 / 2;
    head.draw(&Text::new(
        title.to_string(),
        (x, size.px(8.0) as i32),
        centre(title_px),
    ))
    .map_err(err(path))?;
    for (i, line) in subtitle.lines().enumerate() {
        let y = size.px(10.0) + title_px + size.px(4.0) + i as u32 * (sub_px + size.px(4.0));
        head.draw(&Text::new(
            line.to_string(),
            (x, y as i32),
            centre(sub_px).color(&RGBColor(70, 70, 70)),
        ))
        .map_err(err(path))?;
    }
    Ok(body)
}

/// The x and y ranges of every finite point (y > 0 only on a log axis), padded.
fn ranges(p: &LinePlot, path: &Path) -> Result<((f64, f64), (f64, f64))> {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in p.series.iter().flat_map(|s| s.points.iter()) {
        if x.is_finite() && y.is_finite() && (!p.log_y || y > 0.0) {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    // No finite point: an empty unit frame (an empty or degenerate range made the
    // axis' tick search spin without end).
    if x0 > x1 {
        (x0, x1, y0, y1) = if p.log_y {
            (0.0, 1.0, 0.1, 1.0)
        } else {
            (0.0, 1.0, 0.0, 1.0)
        };
    }
    if !((x1 - x0).is_finite() && (y1 - y0).is_finite()) {
        bail!(
            "plot {}: values too far apart to draw (x {x0:e} to {x1:e}, y {y0:e} to {y1:e})",
            path.display()
        );
    }
    if x0 >= x1 {
        let w = x0.abs().max(1.0) * 1e-6;
        (x0, x1) = (x0 - w, x1 + w);
    }
    if p.log_y {
        // Whole decades around the data, so the ticks fall on 1, 10, 100.
        let lo = 10f64.powf(y0.log10().floor());
        let mut hi = 10f64.powf(y1.log10().ceil());
        if hi <= lo {
            hi = lo * 10.0;
        }
        return Ok(((x0, x1), (lo, hi)));
    }
    let pad = 0.05 * (y1 - y0).max(y0.abs().max(1.0) * 1e-9);
    let y0 = if y0 >= 0.0 {
        0.0f64.max(y0 - pad)
    } else {
        y0 - pad
    };
    Ok(((x0, x1), (y0, y1 + pad)))
}

/// The legend's box as a share of the plot's frame (width, height), from its labels.
fn legend_box(p: &LinePlot, size: Size) -> (f64, f64) {
    let font = size.px(18.0) as f64;
    let listed = || p.series.iter().filter(|s| s.in_legend);
    let chars = listed().map(|s| s.name.chars().count()).max().unwrap_or(0);
    let w = chars as f64 * 0.56 * font + 3.0 * font;
    let h = listed().count() as f64 * 1.35 * font + font;
    let frame_w = size.width as f64 - size.px(84.0 + 42.0) as f64;
    let frame_h = size.height as f64 - size.px(56.0 + 110.0) as f64;
    ((w / frame_w).min(1.0), (h / frame_h).min(0.9))
}

/// Where the legend goes: a corner of the frame it covers no line in (lines sampled
/// densely between their points), else the upper left with the y axis raised so the
/// data sit below it. Returns the corner and the share of the frame to keep free on top.
fn legend_place(
    p: &LinePlot,
    size: Size,
    x: (f64, f64),
    y: (f64, f64),
) -> (SeriesLabelPosition, f64) {
    let ty = |v: f64| {
        if p.log_y {
            v.max(f64::MIN_POSITIVE).log10()
        } else {
            v
        }
    };
    let (ylo, yhi) = (ty(y.0), ty(y.1));
    let (bw, bh) = legend_box(p, size);
    let mut hits = [0usize; 4]; // upper left, upper right, lower left, lower right
    let mut count = |u: f64, v: f64| {
        let (left, right) = (u < bw + 0.02, u > 0.98 - bw);
        let (top, bottom) = (v > 0.98 - bh, v < bh + 0.02);
        for (i, inside) in [left && top, right && top, left && bottom, right && bottom]
            .into_iter()
            .enumerate()
        {
            if inside {
                hits[i] += 1;
            }
        }
    };
    for s in &p.series {
        let pts: Vec<(f64, f64)> = s
            .points
            .iter()
            .filter(|q| q.0.is_finite() && q.1.is_finite() && (!p.log_y || q.1 > 0.0))
            .map(|q| ((q.0 - x.0) / (x.1 - x.0), (ty(q.1) - ylo) / (yhi - ylo)))
            .collect();
        let joined = matches!(s.mark, Mark::Line | Mark::LineMarkers);
        for (i, &(u, v)) in pts.iter().enumerate() {
            count(u, v);
            if let (true, Some(&(u2, v2))) = (joined, pts.get(i + 1)) {
                for k in 1..20 {
                    let f = k as f64 / 20.0;
                    count(u + f * (u2 - u), v + f * (v2 - v));
                }
            }
        }
    }
    let corners = [
        SeriesLabelPosition::UpperLeft,
        SeriesLabelPosition::UpperRight,
        SeriesLabelPosition::LowerLeft,
        SeriesLabelPosition::LowerRight,
    ];
    match (0..4).find(|&i| hits[i] == 0) {
        Some(i) => (corners[i].clone(), 0.0),
        None => (SeriesLabelPosition::UpperLeft, bh + 0.03),
    }
}

fn draw_line<DB: DrawingBackend>(backend: DB, size: Size, p: &LinePlot, path: &Path) -> Result<()> {
    let root = backend.into_drawing_area();
    let body = header(&root, size, &p.title, &p.subtitle, path)?;
    let ((x0, x1), (y0, mut y1)) = ranges(p, path)?;
    let (legend, free) = legend_place(p, size, (x0, x1), (y0, y1));
    if free > 0.0 {
        // The data in the lower (1 - free) of the frame: y1 raised to match.
        y1 = if p.log_y {
            10f64.powf(y0.log10() + (y1.log10() - y0.log10()) / (1.0 - free))
        } else {
            y0 + (y1 - y0) / (1.0 - free)
        };
    }
    let mut builder = ChartBuilder::on(&body);
    builder
        .margin(size.px(12.0))
        .margin_top(size.px(4.0))
        .margin_right(size.px(30.0))
        .x_label_area_size(size.px(56.0))
        .y_label_area_size(size.px(84.0));
    if p.log_y {
        let chart = builder
            .build_cartesian_2d(x0..x1, (y0..y1).log_scale())
            .map_err(err(path))?;
        finish_line(chart, size, p, legend.clone(), path)?;
    } else {
        let chart = builder
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(err(path))?;
        finish_line(chart, size, p, legend.clone(), path)?;
    }
    root.present().map_err(err(path))?;
    Ok(())
}

fn finish_line<'a, DB, Y>(
    mut chart: ChartContext<'a, DB, Cartesian2d<RangedCoordf64, Y>>,
    size: Size,
    p: &LinePlot,
    legend: SeriesLabelPosition,
    path: &Path,
) -> Result<()>
where
    DB: DrawingBackend + 'a,
    Y: Ranged<ValueType = f64> + plotters::coord::ranged1d::ValueFormatter<f64>,
{
    let label = (FAMILY, size.px(18.0)).into_font();
    let axis = (FAMILY, size.px(19.0)).into_font();
    chart
        .configure_mesh()
        .x_desc(p.x_label.as_str())
        .y_desc(p.y_label.as_str())
        .x_label_formatter(&tick)
        .y_label_formatter(&tick)
        .label_style(label.clone())
        .axis_desc_style(axis)
        .light_line_style(TRANSPARENT)
        .draw()
        .map_err(err(path))?;
    let stroke = size.px(2.0);
    let dot = size.px(3.0);
    let mut next = 0;
    for s in &p.series {
        let color = match s.colour {
            Some(c) => c.to_rgba(),
            None => {
                next += 1;
                colour(next - 1)
            }
        };
        let name = if s.in_legend {
            s.name.clone()
        } else {
            String::new()
        };
        let data: Vec<(f64, f64)> = s
            .points
            .iter()
            .copied()
            .filter(|q| q.0.is_finite() && q.1.is_finite() && (!p.log_y || q.1 > 0.0))
            .collect();
        match s.mark {
            Mark::Points => {
                let a = chart
                    .draw_series(data.iter().map(|&q| Circle::new(q, dot, color.filled())))
                    .map_err(err(path))?;
                if s.in_legend {
                    a.label(name)
                        .legend(move |(x, y)| Circle::new((x + 10, y), dot, color.filled()));
                }
            }
            Mark::Flagged => {
                let red = RGBColor(200, 0, 0).stroke_width(stroke);
                let r = size.px(7.0) as i32;
                let a = chart
                    .draw_series(data.iter().map(|&q| Cross::new(q, r, red)))
                    .map_err(err(path))?;
                if s.in_legend {
                    a.label(name)
                        .legend(move |(x, y)| Cross::new((x + 10, y), r, red));
                }
            }
            Mark::Line | Mark::LineMarkers => {
                let a = chart
                    .draw_series(LineSeries::new(data.clone(), color.stroke_width(stroke)))
                    .map_err(err(path))?;
                if s.in_legend {
                    a.label(name).legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(stroke))
                    });
                }
                if s.mark == Mark::LineMarkers {
                    let m = size.px(4.0);
                    chart
                        .draw_series(data.iter().map(|&q| Circle::new(q, m, color.filled())))
                        .map_err(err(path))?;
                }
            }
        }
    }
    chart
        .configure_series_labels()
        .position(legend)
        .label_font(label)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(err(path))?;
    Ok(())
}

fn draw_bars<DB: DrawingBackend>(backend: DB, size: Size, p: &BarPlot, path: &Path) -> Result<()> {
    let root = backend.into_drawing_area();
    let body = header(&root, size, &p.title, &p.subtitle, path)?;
    let top = p
        .bars
        .iter()
        .flat_map(|b| {
            let hi = b.interval.map_or(b.value, |i| i.1.max(b.value));
            std::iter::once(hi).chain(b.spread.iter().copied())
        })
        .chain(p.marks.iter().map(|m| m.1))
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max)
        * 1.18;
    let top = if top > 0.0 { top } else { 1.0 };
    let n = p.bars.len().max(1);
    let labels: Vec<String> = p.bars.iter().map(|b| b.label.clone()).collect();
    let label_font = (FAMILY, size.px(18.0)).into_font();
    let mut chart = ChartBuilder::on(&body)
        .margin(size.px(12.0))
        .margin_top(size.px(4.0))
        .x_label_area_size(size.px(50.0))
        .y_label_area_size(size.px(84.0))
        .build_cartesian_2d(-0.5f64..(n as f64 - 0.5), 0.0f64..top)
        .map_err(err(path))?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(n)
        .x_label_formatter(&|x| {
            let i = x.round();
            if (x - i).abs() < 1e-6 && i >= 0.0 {
                labels.get(i as usize).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        })
        .y_desc(p.y_label.as_str())
        .y_label_formatter(&tick)
        .label_style(label_font.clone())
        .axis_desc_style((FAMILY, size.px(19.0)).into_font())
        .light_line_style(TRANSPARENT)
        .draw()
        .map_err(err(path))?;
    let plain = RGBColor(110, 150, 190).to_rgba();
    let highlight = colour(1);
    chart
        .draw_series(p.bars.iter().enumerate().map(|(i, b)| {
            let x = i as f64;
            let fill = if b.highlight { highlight } else { plain };
            Rectangle::new([(x - 0.35, 0.0), (x + 0.35, b.value)], fill.filled())
        }))
        .map_err(err(path))?;
    let value_font = (FAMILY, size.px(17.0)).into_font();
    let note_font = (FAMILY, size.px(11.0))
        .into_font()
        .color(&RGBColor(70, 70, 70));
    let centred = |f: TextStyle<'static>| {
        f.pos(plotters::style::text_anchor::Pos::new(
            plotters::style::text_anchor::HPos::Center,
            plotters::style::text_anchor::VPos::Bottom,
        ))
    };
    for (i, b) in p.bars.iter().enumerate() {
        let x = i as f64;
        if let Some((lo, hi)) = b.interval {
            let w = 0.08;
            for seg in [
                vec![(x, lo), (x, hi)],
                vec![(x - w, lo), (x + w, lo)],
                vec![(x - w, hi), (x + w, hi)],
            ] {
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        seg,
                        BLACK.stroke_width(size.px(2.0)),
                    )))
                    .map_err(err(path))?;
            }
        }
        let n_spread = b.spread.len().max(1) as f64;
        chart
            .draw_series(b.spread.iter().enumerate().map(|(k, &v)| {
                // Spread the dots over the bar's width so equal values stay visible.
                let dx = -0.25 + 0.5 * (k as f64 + 0.5) / n_spread;
                Circle::new((x + dx, v), size.px(2.5), BLACK.mix(0.6).filled())
            }))
            .map_err(err(path))?;
        let above = b
            .interval
            .map_or(b.value, |iv| iv.1.max(b.value))
            .max(b.spread.iter().copied().fold(f64::MIN, f64::max));
        let y_value = above + 0.012 * top;
        chart
            .draw_series(std::iter::once(Text::new(
                format!("{:.3}", b.value),
                (x, y_value),
                centred(value_font.clone().into()),
            )))
            .map_err(err(path))?;
        if !b.note.is_empty() {
            chart
                .draw_series(std::iter::once(Text::new(
                    b.note.clone(),
                    (x, y_value + 0.055 * top),
                    centred(note_font.clone()),
                )))
                .map_err(err(path))?;
        }
    }
    for (j, (name, y)) in p.marks.iter().enumerate() {
        let color = colour(j + 2);
        let y = *y;
        let stroke = size.px(2.0);
        chart
            .draw_series(DashedLineSeries::new(
                vec![(-0.5, y), (n as f64 - 0.5, y)],
                size.px(8.0),
                size.px(6.0),
                color.stroke_width(stroke),
            ))
            .map_err(err(path))?
            .label(name.clone())
            .legend(move |(x, yy)| {
                PathElement::new(vec![(x, yy), (x + 20, yy)], color.stroke_width(stroke))
            });
    }
    if !p.marks.is_empty() {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .label_font(label_font)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(err(path))?;
    }
    root.present().map_err(err(path))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_are_parsed_and_held_to_their_range() {
        assert_eq!(
            Size::parse("1600x1000"),
            Ok(Size {
                width: 1600,
                height: 1000
            })
        );
        for bad in ["1600", "100x600", "960x5000", "ax600", "960x-1"] {
            assert!(Size::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_plot_is_written_as_svg_and_png_at_its_size() {
        let dir = tempfile::tempdir().unwrap();
        let svg = dir.path().join("p.svg");
        let p = LinePlot {
            title: "t".into(),
            subtitle: "record, 133 Hz, rls-bank".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            series: vec![
                Series::markers("a", vec![(0.0, 1.0), (1.0, 100.0)]),
                Series::flagged("b", vec![(1.0, 100.0)]),
            ],
            log_y: true,
        };
        let size = Size {
            width: 640,
            height: 400,
        };
        line_plot(&svg, size, &p).unwrap();
        let png = std::fs::read(dir.path().join("p.png")).unwrap();
        assert_eq!(&png[1..4], b"PNG");
        // IHDR: width and height, big-endian, at bytes 16..24.
        assert_eq!(u32::from_be_bytes(png[16..20].try_into().unwrap()), 640);
        assert_eq!(u32::from_be_bytes(png[20..24].try_into().unwrap()), 400);
        let text = std::fs::read_to_string(&svg).unwrap();
        assert!(text.contains("width=\"640\"") && text.contains("rls-bank"));
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        assert_eq!(names.len(), 2, "no scratch file left: {names:?}");
    }
}
