//! Tables (terminal, CSV, JSON) and line plots (SVG) for the evaluation commands.

use anyhow::{Context as _, Result};
use plotters::prelude::*;
use std::io::Write;
use std::path::Path;

/// A table of numbers with named columns.
#[derive(Debug, Clone)]
pub struct Table {
    pub title: String,
    pub columns: Vec<String>,
    pub rows: Vec<Vec<f64>>,
}

impl Table {
    pub fn new(title: &str, columns: &[&str]) -> Self {
        Table {
            title: title.into(),
            columns: columns.iter().map(|c| c.to_string()).collect(),
            rows: Vec::new(),
        }
    }

    pub fn column(&self, name: &str) -> Vec<f64> {
        let i = self
            .columns
            .iter()
            .position(|c| c == name)
            .expect("known column");
        self.rows.iter().map(|r| r[i]).collect()
    }

    /// Aligned text for the terminal (and the README).
    pub fn to_text(&self) -> String {
        let w: Vec<usize> = self.columns.iter().map(|c| c.len().max(9)).collect();
        let mut s = format!("{}\n", self.title);
        for (c, w) in self.columns.iter().zip(&w) {
            s.push_str(&format!("{c:>w$} ", w = w));
        }
        s.push('\n');
        for r in &self.rows {
            for (v, w) in r.iter().zip(&w) {
                let t = if v.fract() == 0.0 && v.abs() < 1e6 {
                    format!("{v}")
                } else if *v != 0.0 && v.abs() < 1e-3 {
                    format!("{v:.2e}")
                } else {
                    format!("{v:.4}")
                };
                s.push_str(&format!("{t:>w$} ", w = w));
            }
            s.push('\n');
        }
        s
    }

    pub fn write_csv(&self, path: &Path) -> Result<()> {
        replace_file(path, |tmp| {
            let mut f = std::io::BufWriter::new(std::fs::File::create(tmp)?);
            writeln!(f, "{}", self.columns.join(","))?;
            for r in &self.rows {
                let v: Vec<String> = r.iter().map(|x| format!("{x}")).collect();
                writeln!(f, "{}", v.join(","))?;
            }
            f.flush()?;
            Ok(())
        })
    }

    pub fn to_json(&self) -> serde_json::Value {
        let rows: Vec<serde_json::Value> = self
            .rows
            .iter()
            .map(|r| {
                let m: serde_json::Map<String, serde_json::Value> = self
                    .columns
                    .iter()
                    .cloned()
                    .zip(r.iter().map(|&v| serde_json::json!(v)))
                    .collect();
                serde_json::Value::Object(m)
            })
            .collect();
        serde_json::json!({ "title": self.title, "columns": self.columns, "rows": rows })
    }

    pub fn write_json(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(&self.to_json())? + "\n";
        replace_file(path, |tmp| Ok(std::fs::write(tmp, &text)?))
    }
}

/// Write `dest` whole or not at all: `write` makes a scratch file beside it, which
/// then replaces it (an interrupted or failed run left a figure's CSV cut to its
/// header). The result gets the permissions of the file it replaces, or 0644.
pub fn replace_file(dest: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    // A link is followed (its target is what gets replaced); a device or FIFO is never
    // replaced by a file.
    let resolved;
    let dest = match std::fs::symlink_metadata(dest) {
        Ok(m) if m.file_type().is_symlink() => {
            resolved = std::fs::canonicalize(dest)
                .with_context(|| format!("{}: a link to nothing", dest.display()))?;
            resolved.as_path()
        }
        _ => dest,
    };
    if let Ok(m) = std::fs::metadata(dest) {
        if !m.is_file() {
            anyhow::bail!(
                "{}: not a regular file (a folder, device or FIFO is not replaced)",
                dest.display()
            );
        }
    }
    let dir = match dest.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    let tmp = tempfile::Builder::new()
        .prefix(".armc-")
        .tempfile_in(&dir)
        .with_context(|| format!("a scratch file in {} for {}", dir.display(), dest.display()))?;
    write(tmp.path()).with_context(|| format!("writing {}", dest.display()))?;
    let perms = std::fs::metadata(dest).ok().map(|m| m.permissions());
    tmp.persist(dest)
        .map_err(|e| anyhow::anyhow!("writing {}: {}", dest.display(), e.error))?;
    if let Some(p) = perms.or_else(new_file_permissions) {
        std::fs::set_permissions(dest, p).with_context(|| format!("writing {}", dest.display()))?;
    }
    Ok(())
}

/// A new output file's permissions: rw-r--r-- on Unix (elsewhere a scratch file's are
/// a plain file's already).
pub fn new_file_permissions() -> Option<std::fs::Permissions> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt as _;
        Some(std::fs::Permissions::from_mode(0o644))
    }
    #[cfg(not(unix))]
    {
        None
    }
}

/// One line of a plot.
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    /// Dashed (drawn as points) rather than solid.
    pub dotted: bool,
}

/// A line plot as SVG (written whole or not at all).
pub fn line_plot(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> Result<()> {
    replace_file(path, |tmp| {
        draw_line_plot(tmp, title, x_label, y_label, series)
    })
}

fn draw_line_plot(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> Result<()> {
    let pts = series
        .iter()
        .flat_map(|s| s.points.iter())
        .filter(|p| p.0.is_finite() && p.1.is_finite());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    // No finite point: an empty unit frame (an empty or degenerate range made the
    // axis' tick search spin without end).
    if x0 > x1 {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    if !((x1 - x0).is_finite() && (y1 - y0).is_finite()) {
        anyhow::bail!(
            "plot {}: values too far apart to draw (x {x0:e} to {x1:e}, y {y0:e} to {y1:e})",
            path.display()
        );
    }
    if x0 >= x1 {
        let w = x0.abs().max(1.0) * 1e-6;
        (x0, x1) = (x0 - w, x1 + w);
    }
    let pad = 0.05 * (y1 - y0).max(y0.abs().max(1.0) * 1e-9);
    let (y0, y1) = (
        if y0 >= 0.0 {
            0.0f64.max(y0 - pad)
        } else {
            y0 - pad
        },
        y1 + pad,
    );
    let root = SVGBackend::new(path, (800, 480)).into_drawing_area();
    let e = |e: DrawingAreaErrorKind<_>| anyhow::anyhow!("plot {}: {e:?}", path.display());
    root.fill(&WHITE).map_err(e)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .draw()
        .map_err(e)?;
    for (i, s) in series.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        let data: Vec<(f64, f64)> = s
            .points
            .iter()
            .copied()
            .filter(|p| p.1.is_finite())
            .collect();
        if s.dotted {
            chart
                .draw_series(data.iter().map(|&p| Circle::new(p, 2, color.filled())))
                .map_err(e)?
                .label(s.name.clone())
                .legend(move |(x, y)| Circle::new((x + 10, y), 3, color.filled()));
        } else {
            chart
                .draw_series(LineSeries::new(data, color.stroke_width(2)))
                .map_err(e)?
                .label(s.name.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;
    root.present().map_err(e)?;
    Ok(())
}

/// One bar of a bar chart: a label, a value and an optional error bar (low, high).
pub struct Bar {
    pub label: String,
    pub value: f64,
    pub interval: Option<(f64, f64)>,
}

/// A bar chart as SVG, with dashed horizontal marks (e.g. a paper's figure or a
/// clinical target) so a table's rows can be compared at a glance.
pub fn bar_plot(
    path: &Path,
    title: &str,
    y_label: &str,
    bars: &[Bar],
    marks: &[(String, f64)],
) -> Result<()> {
    replace_file(path, |tmp| draw_bar_plot(tmp, title, y_label, bars, marks))
}

fn draw_bar_plot(
    path: &Path,
    title: &str,
    y_label: &str,
    bars: &[Bar],
    marks: &[(String, f64)],
) -> Result<()> {
    let top = bars
        .iter()
        .map(|b| b.interval.map_or(b.value, |i| i.1.max(b.value)))
        .chain(marks.iter().map(|m| m.1))
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max)
        * 1.12;
    let top = if top > 0.0 { top } else { 1.0 };
    let n = bars.len().max(1);
    let root = SVGBackend::new(path, (800, 480)).into_drawing_area();
    let e = |e: DrawingAreaErrorKind<_>| anyhow::anyhow!("plot {}: {e:?}", path.display());
    root.fill(&WHITE).map_err(e)?;
    let labels: Vec<String> = bars.iter().map(|b| b.label.clone()).collect();
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(-0.5f64..(n as f64 - 0.5), 0.0f64..top)
        .map_err(e)?;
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
        .y_desc(y_label)
        .draw()
        .map_err(e)?;
    let fill = Palette99::pick(0).to_rgba();
    chart
        .draw_series(bars.iter().enumerate().map(|(i, b)| {
            let x = i as f64;
            Rectangle::new([(x - 0.35, 0.0), (x + 0.35, b.value)], fill.filled())
        }))
        .map_err(e)?;
    for (i, b) in bars.iter().enumerate() {
        if let Some((lo, hi)) = b.interval {
            let x = i as f64;
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(x, lo), (x, hi)],
                    BLACK.stroke_width(2),
                )))
                .map_err(e)?;
        }
        chart
            .draw_series(std::iter::once(Text::new(
                format!("{:.3}", b.value),
                (i as f64 - 0.2, b.value + 0.045 * top),
                ("sans-serif", 14),
            )))
            .map_err(e)?;
    }
    for (j, (name, y)) in marks.iter().enumerate() {
        let color = Palette99::pick(j + 1).to_rgba();
        let y = *y;
        chart
            .draw_series(DashedLineSeries::new(
                vec![(-0.5, y), (n as f64 - 0.5, y)],
                8,
                6,
                color.stroke_width(2),
            ))
            .map_err(e)?
            .label(name.clone())
            .legend(move |(x, yy)| {
                PathElement::new(vec![(x, yy), (x + 20, yy)], color.stroke_width(2))
            });
    }
    if !marks.is_empty() {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(e)?;
    }
    root.present().map_err(e)?;
    Ok(())
}

/// Two-sided 95% quantile of Student's t with `df` degrees of freedom (for the
/// confidence interval of a mean over a few seeds, as the paper's Table I gives).
pub fn t95(df: usize) -> f64 {
    const T: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::NAN,
        1..=30 => T[df - 1],
        _ => 1.96,
    }
}

/// Mean and 95% confidence half-width of a sample.
pub fn mean_ci(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let m = x.iter().sum::<f64>() / n;
    if x.len() < 2 {
        return (m, f64::NAN);
    }
    let var = x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1.0);
    (m, t95(x.len() - 1) * (var / n).sqrt())
}

#[cfg(test)]
mod replace_tests {
    use super::*;

    #[test]
    fn a_failed_write_leaves_the_old_file_whole() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("fig.csv");
        std::fs::write(&dest, "KEEP\n").unwrap();
        let r = replace_file(&dest, |tmp| {
            std::fs::write(tmp, "t,y\n")?;
            anyhow::bail!("interrupted")
        });
        assert!(r.is_err());
        assert_eq!(std::fs::read_to_string(&dest).unwrap(), "KEEP\n");
        replace_file(&dest, |tmp| Ok(std::fs::write(tmp, "t,y\n1,2\n")?)).unwrap();
        assert_eq!(std::fs::read_to_string(&dest).unwrap(), "t,y\n1,2\n");
        // No scratch file is left beside it.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
