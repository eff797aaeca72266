//! Reading a record as users have them: comma, tab, semicolon or whitespace between
//! the fields; the time and the POI known by their usual names (or named with
//! [`Columns`]); time in s, ms or us; stamps with jitter taken at their rate by
//! interpolation, a real gap kept as dropouts. What was done to the file is said in
//! [`Record::notes`], for the tools to print.

use super::{check_channel_names, shown, DataError, HeartData, MAX_RECORD_BYTES, MAX_VALUE};
use std::io::Read;
use std::path::Path;

/// The longest line of a record, bytes (64 KiB; a row of `t,x,y,z` and 16 channels at
/// full precision is under 600). Checked as the file is read: a 100 MB line of commas
/// once asked the parser for 6.4 GB.
pub const MAX_LINE_BYTES: usize = 64 << 10;

/// An interval over this many times the median one is a gap: the samples it lacks are
/// dropouts. Under it, stamps are jitter around one rate.
pub const GAP: f64 = 1.5;

/// Intervals within this fraction of the first are one exact rate, read as they are.
const EXACT: f64 = 2e-3;

/// The unit of a record's time column.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeUnit {
    Seconds,
    Milliseconds,
    Microseconds,
}

impl TimeUnit {
    pub fn parse(s: &str) -> Result<TimeUnit, String> {
        match s {
            "s" => Ok(TimeUnit::Seconds),
            "ms" => Ok(TimeUnit::Milliseconds),
            "us" | "µs" => Ok(TimeUnit::Microseconds),
            _ => Err(format!("time unit {s:?}: one of s, ms, us")),
        }
    }

    fn seconds(self) -> f64 {
        match self {
            TimeUnit::Seconds => 1.0,
            TimeUnit::Milliseconds => 1e-3,
            TimeUnit::Microseconds => 1e-6,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            TimeUnit::Seconds => "s",
            TimeUnit::Milliseconds => "ms",
            TimeUnit::Microseconds => "us",
        }
    }
}

/// Which columns hold the time and the POI, by header name (`--columns
/// time=stamp,x=px,y=py,z=pz`), for a header the reader does not know.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Columns {
    pub time: String,
    pub x: String,
    pub y: String,
    pub z: String,
}

impl Columns {
    /// `time=NAME,x=NAME,y=NAME,z=NAME` in any order, all four.
    pub fn parse(s: &str) -> Result<Columns, String> {
        let mut c = [None, None, None, None];
        for part in s.split(',') {
            let (k, v) = part
                .split_once('=')
                .ok_or_else(|| format!("{part:?}: expected KEY=NAME (time, x, y, z)"))?;
            let i = ["time", "x", "y", "z"]
                .iter()
                .position(|n| *n == k.trim())
                .ok_or_else(|| format!("{k:?}: the keys are time, x, y, z"))?;
            if v.trim().is_empty() {
                return Err(format!("{k}: no column name"));
            }
            c[i] = Some(v.trim().to_string());
        }
        match c {
            [Some(time), Some(x), Some(y), Some(z)] => Ok(Columns { time, x, y, z }),
            _ => Err("name all four: time=..,x=..,y=..,z=..".into()),
        }
    }
}

/// How to read a record beyond what its header says.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Layout {
    pub columns: Option<Columns>,
    pub time_unit: Option<TimeUnit>,
}

/// A record read, and what reading it took (a delimiter other than a comma, a time
/// unit, interpolated stamps, gaps made dropouts): one line each, for stderr.
#[derive(Debug, Clone)]
pub struct Record {
    pub data: HeartData,
    pub notes: Vec<String>,
}

/// A reader that refuses a line longer than [`MAX_LINE_BYTES`] (CR or LF ends one)
/// and says which line it is.
struct LineBounded<R> {
    inner: R,
    run: usize,
    line: u64,
}

impl<R: Read> Read for LineBounded<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        for &b in &buf[..n] {
            if b == b'\n' || b == b'\r' {
                if b == b'\n' {
                    self.line += 1;
                }
                self.run = 0;
            } else {
                self.run += 1;
                if self.run > MAX_LINE_BYTES {
                    return Err(std::io::Error::new(
                        std::io::ErrorKind::InvalidData,
                        format!(
                            "line {} is longer than {MAX_LINE_BYTES} bytes (a record's lines \
                             are a few hundred)",
                            self.line + 1
                        ),
                    ));
                }
            }
        }
        Ok(n)
    }
}

/// Refuse what must not be read: a missing path, anything but a regular file, or a
/// file over [`MAX_RECORD_BYTES`].
pub(super) fn check_file(path: &Path) -> Result<std::fs::Metadata, DataError> {
    let err = |message: String| DataError {
        file: path.to_path_buf(),
        line: None,
        field: None,
        message,
    };
    let meta = std::fs::metadata(path).map_err(|e| err(format!("cannot open: {e}")))?;
    if !meta.is_file() {
        return Err(err(
            "not a regular file (a device, FIFO or folder is not a record)".into(),
        ));
    }
    if meta.len() > MAX_RECORD_BYTES {
        return Err(err(format!(
            "{} bytes: over the {} MiB a record may have",
            meta.len(),
            MAX_RECORD_BYTES >> 20
        )));
    }
    Ok(meta)
}

/// How the fields of a line are separated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Delimiter {
    Comma,
    Tab,
    Semicolon,
    Whitespace,
}

impl Delimiter {
    /// From the header (or first) line: a tab, else a semicolon, else a comma, else runs
    /// of spaces.
    fn of(line: &str) -> Delimiter {
        if line.contains('\t') {
            Delimiter::Tab
        } else if line.contains(';') {
            Delimiter::Semicolon
        } else if line.contains(',') {
            Delimiter::Comma
        } else {
            Delimiter::Whitespace
        }
    }

    fn split(self, line: &str) -> Vec<&str> {
        fn unquote(f: &str) -> &str {
            let f = f.trim();
            f.strip_prefix('"')
                .and_then(|f| f.strip_suffix('"'))
                .unwrap_or(f)
        }
        match self {
            Delimiter::Comma => line.split(',').map(unquote).collect(),
            Delimiter::Tab => line.split('\t').map(unquote).collect(),
            Delimiter::Semicolon => line.split(';').map(unquote).collect(),
            Delimiter::Whitespace => line.split_whitespace().map(unquote).collect(),
        }
    }

    fn name(self) -> &'static str {
        match self {
            Delimiter::Comma => "comma",
            Delimiter::Tab => "tab",
            Delimiter::Semicolon => "semicolon",
            Delimiter::Whitespace => "whitespace",
        }
    }
}

/// A header name without its unit: `Time (ms)`, `time[ms]`, `t_ms`, `x_mm` give
/// (`time`, Some("ms")), (`time`, Some("ms")), (`t`, Some("ms")), (`x`, Some("mm")).
fn name_and_unit(name: &str) -> (String, Option<String>) {
    let n = name.trim().to_lowercase();
    for (open, close) in [("(", ")"), ("[", "]")] {
        if let Some(i) = n.find(open) {
            if let Some(rest) = n[i + 1..].strip_suffix(close) {
                return (n[..i].trim().to_string(), Some(rest.trim().to_string()));
            }
        }
    }
    for unit in ["ms", "us", "s", "mm"] {
        if let Some(base) = n.strip_suffix(&format!("_{unit}")) {
            if ["t", "time", "timestamp", "x", "y", "z", "px", "py", "pz"].contains(&base) {
                return (base.to_string(), Some(unit.to_string()));
            }
        }
    }
    (n, None)
}

/// The time column's names a header may use (with a unit suffix or not).
const TIME_NAMES: [&str; 5] = ["t", "time", "timestamp", "seconds", "sec"];

/// The columns of a header: time, the POI's x, y, z, and the further channels (index,
/// name) in file order, with the time unit the header gives.
struct Found {
    time: usize,
    poi: [usize; 3],
    unit: Option<TimeUnit>,
    extra: Vec<(usize, String)>,
    notes: Vec<String>,
}

fn find_columns(names: &[&str], layout: &Layout) -> Result<Found, String> {
    let lower: Vec<(String, Option<String>)> = names.iter().map(|n| name_and_unit(n)).collect();
    let by_name = |want: &str| -> Result<usize, String> {
        names
            .iter()
            .position(|n| *n == want)
            .or_else(|| names.iter().position(|n| n.eq_ignore_ascii_case(want)))
            .ok_or_else(|| format!("no column {want:?} (the header: {})", names.join(", ")))
    };
    let mut notes = Vec::new();
    let (time, poi) = match &layout.columns {
        Some(c) => (
            by_name(&c.time)?,
            [by_name(&c.x)?, by_name(&c.y)?, by_name(&c.z)?],
        ),
        None => {
            let time = lower
                .iter()
                .position(|(n, _)| TIME_NAMES.contains(&n.as_str()))
                .ok_or_else(|| {
                    format!(
                        "no time column (t, time, time_s, timestamp, t_ms, time_ms, t_us, ...; \
                         or name it with --columns time=NAME,x=..,y=..,z=..) in the header: {}",
                        names.join(", ")
                    )
                })?;
            let triple = |a: &str, b: &str, c: &str| -> Option<[usize; 3]> {
                let at = |w: &str| lower.iter().position(|(n, _)| n == w);
                Some([at(a)?, at(b)?, at(c)?])
            };
            let poi = triple("x", "y", "z")
                .or_else(|| triple("px", "py", "pz"))
                .or_else(|| triple("poi_x", "poi_y", "poi_z"))
                .or_else(|| {
                    // The first point `<name>_x, <name>_y, <name>_z`.
                    lower.iter().enumerate().find_map(|(i, (n, _))| {
                        let base = n.strip_suffix("_x")?;
                        let p = triple(n, &format!("{base}_y"), &format!("{base}_z"))?;
                        (p[0] == i).then_some(p)
                    })
                })
                .ok_or_else(|| {
                    format!(
                        "no POI columns (x,y,z; px,py,pz; or <name>_x,<name>_y,<name>_z; or \
                         name them with --columns) in the header: {}",
                        names.join(", ")
                    )
                })?;
            if lower[poi[0]].0 != "x" {
                notes.push(format!(
                    "the POI is {}, {}, {}",
                    names[poi[0]], names[poi[1]], names[poi[2]]
                ));
            }
            (time, poi)
        }
    };
    let mut used = [time, poi[0], poi[1], poi[2]];
    used.sort_unstable();
    if used.windows(2).any(|w| w[0] == w[1]) {
        return Err("the time and the POI's x, y, z must be four different columns".into());
    }
    let unit = match lower[time].1.as_deref() {
        None => None,
        Some("s") | Some("sec") => Some(TimeUnit::Seconds),
        Some(u) => Some(TimeUnit::parse(u).map_err(|e| format!("column {}: {e}", names[time]))?),
    };
    let extra = names
        .iter()
        .enumerate()
        .filter(|(i, _)| !used.contains(i))
        .map(|(i, n)| (i, n.to_string()))
        .collect();
    Ok(Found {
        time,
        poi,
        unit,
        extra,
        notes,
    })
}

/// One number of a record: empty or `nan` is missing (where `missing` allows it); a
/// decimal comma is read where the fields are separated by semicolons.
fn number(s: &str, decimal_comma: bool, missing: bool) -> Result<f64, String> {
    if missing && (s.is_empty() || s.eq_ignore_ascii_case("nan")) {
        return Ok(f64::NAN);
    }
    let parsed = if decimal_comma && s.contains(',') {
        s.replace(',', ".").parse::<f64>()
    } else {
        s.parse::<f64>()
    };
    let x = parsed.map_err(|_| format!("cannot read {} as a number", shown(s)))?;
    if !x.is_finite() {
        return Err(format!("{} is not finite", shown(s)));
    }
    if x.abs() > MAX_VALUE {
        return Err(format!("{} is beyond +-{MAX_VALUE:e}", shown(s)));
    }
    Ok(x)
}

/// Read the record at `path` (see the module's header for what it takes).
pub fn read_record(path: &Path, layout: &Layout) -> Result<Record, DataError> {
    let err = |line: Option<u64>, field: Option<&'static str>, message: String| DataError {
        file: path.to_path_buf(),
        line,
        field,
        message,
    };
    check_file(path)?;
    let file =
        std::fs::File::open(path).map_err(|e| err(None, None, format!("cannot open: {e}")))?;
    let mut bytes = Vec::new();
    // Bounded even if the file grows while it is read.
    LineBounded {
        inner: file.take(MAX_RECORD_BYTES + 1),
        run: 0,
        line: 0,
    }
    .read_to_end(&mut bytes)
    .map_err(|e| err(None, None, e.to_string()))?;
    if bytes.len() as u64 > MAX_RECORD_BYTES {
        return Err(err(
            None,
            None,
            "grew past the size limit while read".into(),
        ));
    }
    let text = String::from_utf8(bytes).map_err(|e| {
        let line = 1 + e.as_bytes()[..e.utf8_error().valid_up_to()]
            .iter()
            .filter(|&&b| b == b'\n')
            .count() as u64;
        err(Some(line), None, "not UTF-8 text".into())
    })?;
    let text = text.strip_prefix('\u{feff}').unwrap_or(&text);
    // Lines with their numbers; blank lines and `#` comments are not part of the table.
    let mut lines = text
        .split('\n')
        .enumerate()
        .map(|(i, l)| (i as u64 + 1, l.strip_suffix('\r').unwrap_or(l)))
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
    let Some((header_line, first)) = lines.next() else {
        return Err(err(
            None,
            Some("t"),
            "no samples: a record needs at least two".into(),
        ));
    };
    let delim = Delimiter::of(first);
    let decimal_comma = delim == Delimiter::Semicolon;
    let first_fields = delim.split(first);
    let mut notes = Vec::new();
    if delim != Delimiter::Comma {
        notes.push(format!("fields separated by {}", delim.name()));
    }
    // A first line of numbers is no header: the columns are t, x, y, z in that order.
    let headerless = first_fields
        .iter()
        .all(|f| number(f, decimal_comma, false).is_ok());
    let names: Vec<String> = if headerless {
        let n = first_fields.len();
        notes.push("no header: the columns read as t, x, y, z (and c5, c6, ... after)".into());
        ["t", "x", "y", "z"]
            .iter()
            .map(|s| s.to_string())
            .chain((5..=n).map(|i| format!("c{i}")))
            .take(n.max(4))
            .collect()
    } else {
        first_fields.iter().map(|s| s.to_string()).collect()
    };
    let name_refs: Vec<&str> = names.iter().map(String::as_str).collect();
    let found = find_columns(&name_refs, layout).map_err(|m| err(Some(header_line), None, m))?;
    notes.extend(found.notes.iter().cloned());
    let unit = match (layout.time_unit, found.unit) {
        (Some(u), _) => u,
        (None, Some(u)) => u,
        (None, None) => TimeUnit::Seconds,
    };
    if unit != TimeUnit::Seconds {
        notes.push(format!("time in {}", unit.name()));
    }
    let extra_names: Vec<String> = found.extra.iter().map(|(_, n)| n.clone()).collect();
    check_channel_names(&extra_names).map_err(|m| err(Some(header_line), None, m))?;
    let width = names.len();
    let mut t = Vec::new();
    let mut line_of = Vec::new();
    let mut p = Vec::new();
    let mut channels = Vec::new();
    let rows = std::iter::once((header_line, first))
        .filter(|_| headerless)
        .chain(lines);
    for (line, l) in rows {
        let f = delim.split(l);
        if f.len() != width {
            return Err(err(
                Some(line),
                None,
                format!(
                    "expected {width} fields ({}), found {}",
                    names.join(","),
                    f.len()
                ),
            ));
        }
        let time = number(f[found.time], decimal_comma, false)
            .map_err(|m| err(Some(line), Some("t"), m))?
            * unit.seconds();
        if let Some(&last) = t.last() {
            if time <= last {
                return Err(err(
                    Some(line),
                    Some("t"),
                    format!("time {time} s does not increase (previous {last} s)"),
                ));
            }
        }
        let mut y = [0.0; 3];
        for (k, field) in ["x", "y", "z"].iter().enumerate() {
            y[k] = number(f[found.poi[k]], decimal_comma, true)
                .map_err(|m| err(Some(line), Some(field), m))?;
        }
        for (i, name) in &found.extra {
            channels.push(number(f[*i], decimal_comma, true).map_err(|m| DataError {
                file: path.to_path_buf(),
                line: Some(line),
                field: None,
                message: format!("field {name}: {m}"),
            })?);
        }
        t.push(time);
        line_of.push(line);
        p.push(y);
    }
    if t.len() < 2 {
        return Err(err(
            None,
            Some("t"),
            "a record needs at least two samples".into(),
        ));
    }
    let (t, p, channels) = regular(&t, &p, &channels, extra_names.len(), &line_of, &mut notes)
        .map_err(|(line, m)| err(line, Some("t"), m))?;
    let d = HeartData::new(t, p)
        .and_then(|d| d.with_channels(extra_names, channels))
        .map_err(|m| err(None, Some("t"), m))?;
    // A record of dropouts only has nothing to predict or follow: scored, it would
    // read as a perfect 0 mm.
    if !d.p.iter().any(|y| y.iter().all(|v| v.is_finite())) {
        return Err(err(
            None,
            Some("x"),
            "no sample of the POI is there (every row is a dropout): nothing to \
             predict or follow"
                .into(),
        ));
    }
    Ok(Record { data: d, notes })
}

/// The samples at one rate: as they are where the intervals are one to [`EXACT`];
/// otherwise at the mean of the regular intervals (those under [`GAP`] times the
/// median), linear between the stamps, with the samples a gap lacks as dropouts.
#[allow(clippy::type_complexity)]
fn regular(
    t: &[f64],
    p: &[[f64; 3]],
    ch: &[f64],
    n: usize,
    line_of: &[u64],
    notes: &mut Vec<String>,
) -> Result<(Vec<f64>, Vec<[f64; 3]>, Vec<f64>), (Option<u64>, String)> {
    let dts: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    let dt0 = dts[0];
    if dts.iter().all(|d| (d - dt0).abs() <= EXACT * dt0) {
        return Ok((t.to_vec(), p.to_vec(), ch.to_vec()));
    }
    let mut sorted = dts.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let regular: Vec<f64> = dts.iter().copied().filter(|&d| d <= GAP * median).collect();
    let dt = regular.iter().sum::<f64>() / regular.len() as f64;
    // Stamps much closer than the rate are not jitter: two rows of one instant.
    if let Some(i) = dts.iter().position(|&d| d < median / GAP.powi(2)) {
        return Err((
            Some(line_of[i + 1]),
            format!(
                "time {} s is {} s after the previous sample, the median interval is {median} \
                 s: a repeated row?",
                t[i + 1],
                dts[i]
            ),
        ));
    }
    let count = ((t[t.len() - 1] - t[0]) / dt + 1e-9).floor() as usize + 1;
    let limit = super::resample::MAX_RESAMPLED_VALUES;
    if count.saturating_mul(3 + n) > limit {
        return Err((
            None,
            format!(
                "{count} samples of {} values at {:.4} Hz: over the {limit} values a record \
                 may hold",
                3 + n,
                1.0 / dt
            ),
        ));
    }
    let mut out_t = Vec::with_capacity(count);
    let mut out_p = Vec::with_capacity(count);
    let mut out_c = Vec::with_capacity(count * n);
    let mut gaps = 0;
    let mut missing = 0;
    let mut j = 0;
    for k in 0..count {
        let tk = t[0] + k as f64 * dt;
        while j + 2 < t.len() && t[j + 1] <= tk {
            j += 1;
        }
        let (a, b) = (j, (j + 1).min(t.len() - 1));
        let span = t[b] - t[a];
        out_t.push(tk);
        // On a stamp (to rounding), that sample as it is; inside a gap, a dropout.
        let u = if (tk - t[a]).abs() <= 1e-6 * dt || span <= 0.0 {
            0.0
        } else if (t[b] - tk).abs() <= 1e-6 * dt {
            1.0
        } else if span > GAP * median {
            missing += 1;
            out_p.push([f64::NAN; 3]);
            out_c.extend(std::iter::repeat_n(f64::NAN, n));
            continue;
        } else {
            ((tk - t[a]) / span).clamp(0.0, 1.0)
        };
        let lerp = |x: f64, y: f64| match u {
            0.0 => x,
            1.0 => y,
            _ => x + u * (y - x),
        };
        out_p.push([0, 1, 2].map(|c| lerp(p[a][c], p[b][c])));
        for c in 0..n {
            out_c.push(lerp(ch[a * n + c], ch[b * n + c]));
        }
    }
    for d in &dts {
        if *d > GAP * median {
            gaps += 1;
        }
    }
    let (lo, hi) = (
        regular.iter().copied().fold(f64::INFINITY, f64::min),
        regular.iter().copied().fold(0.0, f64::max),
    );
    notes.push(format!(
        "time stamps {:.4} to {:.4} ms apart (median {:.4} ms): taken at {:.4} Hz by linear \
         interpolation{}",
        lo * 1e3,
        hi * 1e3,
        median * 1e3,
        1.0 / dt,
        if gaps > 0 {
            format!(
                "; {gaps} gap{} over {GAP} samples kept as {missing} dropout samples",
                if gaps == 1 { "" } else { "s" }
            )
        } else {
            String::new()
        }
    ));
    Ok((out_t, out_p, out_c))
}

#[cfg(test)]
mod tests;
