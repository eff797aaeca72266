//! Heart-motion records: `t,x,y,z` CSV files (s and mm) at any constant sample rate,
//! with any further named channels (auxiliary points, ECG, respiration), the
//! band-limited resampling that brings them to the loop's rate ([`resample`]), what
//! happens past a record's end ([`end`]), and the generator of the default data set.

pub mod end;
pub mod generate;
pub mod resample;

use std::collections::HashMap;
use std::fmt;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, Weak};

/// The largest record file read, bytes (512 MiB: about 5 hours of `t,x,y,z` at 2 kHz).
/// Anything larger, and anything that is not a regular file (a device, a FIFO), is
/// refused before it is read.
pub const MAX_RECORD_BYTES: u64 = 512 << 20;
/// The longest line of a record, bytes (64 KiB; a row of `t,x,y,z` and 16 channels at
/// full precision is under 600). Checked as the file is read, before the CSV parser
/// holds a line: a 100 MB line of commas asked it for 6.4 GB.
pub const MAX_LINE_BYTES: usize = 64 << 10;
/// The most further channels a record may have after `t,x,y,z` (the tools that use
/// them take at most 16: the controller's `aux[1..16]`).
pub const MAX_CHANNELS: usize = 256;
/// The largest magnitude a record's value may have (1e12, in the record's units: no
/// position in mm or physiological channel comes near it, and resampling a record of
/// 1e308 overflowed to infinity steps later).
pub const MAX_VALUE: f64 = 1e12;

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

/// A record of POI positions at a constant sample rate. NaN marks a sensor dropout.
#[derive(Debug, Clone, PartialEq)]
pub struct HeartData {
    pub t: Vec<f64>,
    /// Positions, mm.
    pub p: Vec<[f64; 3]>,
    /// Sample rate, Hz, from `t`.
    pub sample_rate: f64,
    /// The names of the further channels after `t,x,y,z`, in file order (auxiliary
    /// points such as `a1_x`, `ecg`, `resp`, ...), in their own units.
    pub channel_names: Vec<String>,
    /// Their values, row-major: sample i is `channels[i * n .. (i + 1) * n]` for n
    /// channels; NaN where one is missing.
    pub channels: Vec<f64>,
}

/// Why a record could not be read: file, line and field where that applies.
#[derive(Debug, Clone, PartialEq)]
pub struct DataError {
    pub file: PathBuf,
    pub line: Option<u64>,
    pub field: Option<&'static str>,
    pub message: String,
}

impl fmt::Display for DataError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some(l) = self.line {
            write!(f, ":{l}")?;
        }
        if let Some(field) = self.field {
            write!(f, ": field {field}")?;
        }
        write!(f, ": {}", self.message)
    }
}

impl std::error::Error for DataError {}

const FIELDS: [&str; 4] = ["t", "x", "y", "z"];

/// What else tells a rewritten file from the one cached: on Unix its inode and its
/// status-change time, which no one can set back (a file rewritten at the same size
/// with its modification time restored played the old copy).
type FileId = (u64, i64, i64);

fn file_id(meta: &std::fs::Metadata) -> FileId {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt as _;
        (meta.ino(), meta.ctime(), meta.ctime_nsec())
    }
    #[cfg(not(unix))]
    {
        let _ = meta;
        (0, 0, 0)
    }
}

/// A field as a message quotes it: at most 40 characters (a 5 MB field was echoed whole).
fn shown(s: &str) -> String {
    if s.chars().count() <= 40 {
        format!("{s:?}")
    } else {
        let head: String = s.chars().take(40).collect();
        format!("{head:?}... ({} bytes)", s.len())
    }
}

/// Further channel names: non-empty, unique, and none of t, x, y, z again.
fn check_channel_names(names: &[String]) -> Result<(), String> {
    if names.len() > MAX_CHANNELS {
        return Err(format!(
            "{} channels after t,x,y,z: at most {MAX_CHANNELS}",
            names.len()
        ));
    }
    let mut seen = std::collections::HashSet::new();
    for (i, n) in names.iter().enumerate() {
        if n.is_empty() {
            return Err(format!("channel {} after t,x,y,z has no name", i + 1));
        }
        // The heart FMU lists the names joined by commas (aux_names).
        if n.contains([',', '"']) || n.chars().any(char::is_control) {
            return Err(format!(
                "channel name {n:?}: a comma, quote or control character"
            ));
        }
        if FIELDS.contains(&n.as_str()) || !seen.insert(n.as_str()) {
            return Err(format!("channel name {n:?} appears twice"));
        }
    }
    Ok(())
}

/// File name of the default record (`models/heart_default.csv`), as the FMUs ship it
/// in their `resources/`.
pub const DEFAULT_RECORD: &str = "heart_default.csv";

/// The default record as a resource (name, bytes) for an FMU's `resources/`, read from
/// `models/` of this source tree at bundling time; empty if it is not there.
pub fn default_record_resource() -> Vec<(String, Vec<u8>)> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../models")
        .join(DEFAULT_RECORD);
    match std::fs::read(&path) {
        Ok(bytes) => vec![(DEFAULT_RECORD.to_string(), bytes)],
        Err(_) => Vec::new(),
    }
}

impl HeartData {
    /// A record from times and positions; the sample rate must be constant.
    pub fn new(t: Vec<f64>, mut p: Vec<[f64; 3]>) -> Result<Self, String> {
        // A dropout is the whole sample: one missing coordinate drops the other two (a
        // record with only z missing scored NaN everywhere; the predictors, the FMUs
        // and the scores all test the sample as one).
        for y in p.iter_mut() {
            if y.iter().any(|v| v.is_nan()) {
                *y = [f64::NAN; 3];
            }
        }
        if t.len() != p.len() {
            return Err("times and positions differ in length".into());
        }
        if t.len() < 2 {
            return Err("a record needs at least two samples".into());
        }
        let dt = (t[t.len() - 1] - t[0]) / (t.len() - 1) as f64;
        if dt.is_nan() || dt <= 0.0 {
            return Err("time must increase".into());
        }
        for (i, &ti) in t.iter().enumerate() {
            let expected = t[0] + i as f64 * dt;
            if (ti - expected).abs() > 1e-3 * dt {
                return Err(format!(
                    "sample {} at t = {ti} s: the sample rate is not constant (expected t = {expected} s)",
                    i + 1
                ));
            }
        }
        Ok(HeartData {
            t,
            p,
            sample_rate: 1.0 / dt,
            channel_names: Vec::new(),
            channels: Vec::new(),
        })
    }

    /// The same record with further named channels (`values` row-major, one row per
    /// sample).
    pub fn with_channels(mut self, names: Vec<String>, values: Vec<f64>) -> Result<Self, String> {
        if values.len() != names.len() * self.len() {
            return Err(format!(
                "{} channel values for {} channels of {} samples",
                values.len(),
                names.len(),
                self.len()
            ));
        }
        check_channel_names(&names)?;
        self.channel_names = names;
        self.channels = values;
        Ok(self)
    }

    /// How many further channels the record has.
    /// The same record with the point `prefix` (its channels `prefix_x`, `prefix_y`,
    /// `prefix_z`) as the POI and the POI as the channels `poi_x`, `poi_y`, `poi_z` in
    /// its place: to predict another tracked point of a multi-point record.
    pub fn with_poi(&self, prefix: &str) -> Result<Self, String> {
        let find = |a: &str| {
            let name = format!("{prefix}_{a}");
            self.channel_names
                .iter()
                .position(|n| *n == name)
                .ok_or_else(|| {
                    format!(
                        "no channel {name} (the record's further channels: {})",
                        self.channel_names.join(", ")
                    )
                })
        };
        let idx = [find("x")?, find("y")?, find("z")?];
        let n = self.channel_count();
        let mut out = self.clone();
        for (k, &c) in idx.iter().enumerate() {
            out.channel_names[c] = format!("poi_{}", ["x", "y", "z"][k]);
        }
        for i in 0..self.len() {
            for (k, &c) in idx.iter().enumerate() {
                out.p[i][k] = self.channels[i * n + c];
                out.channels[i * n + c] = self.p[i][k];
            }
        }
        Ok(out)
    }

    pub fn channel_count(&self) -> usize {
        self.channel_names.len()
    }

    /// Whether the further channels are all tracked points, each as `<name>_x`,
    /// `<name>_y`, `<name>_z` in that order (what `rls-surface` takes the centroid of).
    pub fn channels_are_points(&self) -> bool {
        let n = &self.channel_names;
        !n.is_empty()
            && n.len() % 3 == 0
            && n.chunks_exact(3).all(|t| {
                let p = t[0].strip_suffix("_x");
                p.is_some() && t[1].strip_suffix("_y") == p && t[2].strip_suffix("_z") == p
            })
    }

    /// The further channels of sample `i`.
    pub fn channels_of(&self, i: usize) -> &[f64] {
        let n = self.channel_count();
        &self.channels[i * n..(i + 1) * n]
    }

    pub fn len(&self) -> usize {
        self.t.len()
    }

    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// The record at time `t`: a sample when `t` falls on one, linear between samples,
    /// held past the ends; NaN where a neighbouring sample is a dropout.
    pub fn at(&self, t: f64) -> [f64; 3] {
        let x = (t - self.t[0]) * self.sample_rate;
        // On a sample instant (to rounding: k h * rate may land a hair below k), that
        // sample exactly.
        let nearest = x.round();
        if (x - nearest).abs() < 1e-9 && nearest >= 0.0 {
            return self.p[(nearest as usize).min(self.len() - 1)];
        }
        let i = (x.floor().max(0.0) as usize).min(self.len() - 1);
        let j = (i + 1).min(self.len() - 1);
        let u = (x - i as f64).clamp(0.0, 1.0);
        let (a, b) = (self.p[i], self.p[j]);
        if u < 1e-9 {
            return a;
        }
        [0, 1, 2].map(|k| a[k] + u * (b[k] - a[k]))
    }

    /// The further channels at time `t`, linear between samples as [`HeartData::at`],
    /// into `out` (one value per channel).
    pub fn channels_at(&self, t: f64, out: &mut [f64]) {
        for (c, o) in out.iter_mut().enumerate().take(self.channel_count()) {
            *o = self.channel_at(t, c);
        }
    }

    /// Channel `c` at time `t`.
    pub fn channel_at(&self, t: f64, c: usize) -> f64 {
        let n = self.channel_count();
        let x = (t - self.t[0]) * self.sample_rate;
        let nearest = x.round();
        if (x - nearest).abs() < 1e-9 && nearest >= 0.0 {
            return self.channels[(nearest as usize).min(self.len() - 1) * n + c];
        }
        let i = (x.floor().max(0.0) as usize).min(self.len() - 1);
        let j = (i + 1).min(self.len() - 1);
        let u = (x - i as f64).clamp(0.0, 1.0);
        let (a, b) = (self.channels[i * n + c], self.channels[j * n + c]);
        a + u * (b - a)
    }

    /// Duration covered, s.
    pub fn duration(&self) -> f64 {
        self.t[self.t.len() - 1] - self.t[0]
    }

    /// The record at `path`, shared: every caller that reads the same unchanged file
    /// (same path, size and modification time) while another still holds it gets the
    /// same immutable copy, so 200 FMU instances of one record hold it once.
    pub fn shared(path: &Path) -> Result<Arc<Self>, DataError> {
        Self::shared_at(path, None)
    }

    /// As [`HeartData::shared`], brought to `rate` Hz by [`HeartData::resampled`] (a
    /// record already at that rate is the same shared copy): what a 2 kHz loop plays
    /// of a record at any rate.
    pub fn shared_at_rate(path: &Path, rate: f64) -> Result<Arc<Self>, DataError> {
        Self::shared_at(path, Some(rate))
    }

    fn shared_at(path: &Path, rate: Option<f64>) -> Result<Arc<Self>, DataError> {
        /// The record used last stays in memory while no instance holds it, so a reset
        /// and a new start (or a restored state) do not read and resample it again.
        fn keep_recent(d: Arc<HeartData>) -> Arc<HeartData> {
            static RECENT: Mutex<Option<Arc<HeartData>>> = Mutex::new(None);
            *RECENT.lock().unwrap_or_else(|p| p.into_inner()) = Some(d.clone());
            d
        }
        type Key = (
            PathBuf,
            u64,
            Option<std::time::SystemTime>,
            FileId,
            Option<u64>,
        );
        static CACHE: Mutex<Option<HashMap<Key, Weak<HeartData>>>> = Mutex::new(None);
        let meta = Self::check_file(path)?;
        let canonical = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
        let key = |r: Option<f64>| {
            (
                canonical.clone(),
                meta.len(),
                meta.modified().ok(),
                file_id(&meta),
                r.map(f64::to_bits),
            )
        };
        let lookup = |k: &Key| -> Option<Arc<HeartData>> {
            let mut cache = CACHE.lock().unwrap_or_else(|p| p.into_inner());
            let map = cache.get_or_insert_with(HashMap::new);
            map.retain(|_, w| w.strong_count() > 0);
            map.get(k).and_then(Weak::upgrade)
        };
        let store = |k: Key, d: &Arc<HeartData>| {
            let mut cache = CACHE.lock().unwrap_or_else(|p| p.into_inner());
            cache
                .get_or_insert_with(HashMap::new)
                .insert(k, Arc::downgrade(d));
        };
        if let Some(d) = lookup(&key(rate)) {
            return Ok(keep_recent(d));
        }
        let original = match lookup(&key(None)) {
            Some(d) => d,
            None => {
                let d = Arc::new(Self::read_csv(path)?);
                store(key(None), &d);
                d
            }
        };
        let Some(r) = rate else {
            return Ok(keep_recent(original));
        };
        if (original.sample_rate - r).abs() <= 1e-9 * r {
            return Ok(keep_recent(original));
        }
        let d = Arc::new(original.resampled(r).map_err(|m| DataError {
            file: path.to_path_buf(),
            line: None,
            field: None,
            message: format!("resampling to {r} Hz: {m}"),
        })?);
        store(key(rate), &d);
        Ok(keep_recent(d))
    }

    /// Refuse what must not be read: a missing path, anything but a regular file, or a
    /// file over [`MAX_RECORD_BYTES`].
    fn check_file(path: &Path) -> Result<std::fs::Metadata, DataError> {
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

    /// Read a `t,x,y,z` CSV. Empty or `nan` positions are dropouts; times must be
    /// numbers at a constant rate. Only regular files up to [`MAX_RECORD_BYTES`].
    pub fn read_csv(path: &Path) -> Result<Self, DataError> {
        let err = |line: Option<u64>, field: Option<&'static str>, message: String| DataError {
            file: path.to_path_buf(),
            line,
            field,
            message,
        };
        Self::check_file(path)?;
        let file =
            std::fs::File::open(path).map_err(|e| err(None, None, format!("cannot open: {e}")))?;
        // Bounded even if the file grows while it is read.
        let mut rdr = csv::ReaderBuilder::new()
            .has_headers(true)
            .trim(csv::Trim::All)
            .flexible(true)
            .from_reader(LineBounded {
                inner: file.take(MAX_RECORD_BYTES + 1),
                run: 0,
                line: 0,
            });
        let header = rdr
            .headers()
            .map_err(|e| err(Some(1), None, format!("cannot read the header: {e}")))?
            .clone();
        let names: Vec<&str> = header.iter().collect();
        if names.len() < 4 || names[..4] != FIELDS {
            return Err(err(
                Some(1),
                None,
                format!(
                    "the header must start t,x,y,z (further named channels may follow), found {}",
                    names.join(",")
                ),
            ));
        }
        let extra: Vec<String> = names[4..].iter().map(|s| s.to_string()).collect();
        check_channel_names(&extra).map_err(|m| err(Some(1), None, m))?;
        let width = names.len();
        let mut t = Vec::new();
        let mut p = Vec::new();
        let mut channels = Vec::new();
        for rec in rdr.records() {
            let rec = rec.map_err(|e| {
                let line = e.position().map(|p| p.line());
                err(line, None, format!("{e}"))
            })?;
            let line = rec.position().map(|p| p.line());
            if rec.len() != width {
                return Err(err(
                    line,
                    None,
                    format!(
                        "expected {width} fields ({}), found {}",
                        names.join(","),
                        rec.len()
                    ),
                ));
            }
            for (k, name) in extra.iter().enumerate() {
                let s = &rec[4 + k];
                channels.push(if s.is_empty() || s.eq_ignore_ascii_case("nan") {
                    f64::NAN
                } else {
                    let x: f64 = s.parse().map_err(|_| DataError {
                        file: path.to_path_buf(),
                        line,
                        field: None,
                        message: format!("field {name}: cannot read {} as a number", shown(s)),
                    })?;
                    if !x.is_finite() {
                        return Err(DataError {
                            file: path.to_path_buf(),
                            line,
                            field: None,
                            message: format!("field {name}: {} is not finite", shown(s)),
                        });
                    }
                    if x.abs() > MAX_VALUE {
                        return Err(DataError {
                            file: path.to_path_buf(),
                            line,
                            field: None,
                            message: format!(
                                "field {name}: {} is beyond +-{MAX_VALUE:e}",
                                shown(s)
                            ),
                        });
                    }
                    x
                });
            }
            let mut v = [0.0; 4];
            for (i, field) in FIELDS.iter().enumerate() {
                let s = &rec[i];
                v[i] = if i > 0 && (s.is_empty() || s.eq_ignore_ascii_case("nan")) {
                    f64::NAN
                } else {
                    let x: f64 = s.parse().map_err(|_| {
                        err(
                            line,
                            Some(field),
                            format!("cannot read {} as a number", shown(s)),
                        )
                    })?;
                    if !x.is_finite() {
                        return Err(err(
                            line,
                            Some(field),
                            format!("{} is not finite", shown(s)),
                        ));
                    }
                    if x.abs() > MAX_VALUE {
                        return Err(err(
                            line,
                            Some(field),
                            format!("{} is beyond +-{MAX_VALUE:e}", shown(s)),
                        ));
                    }
                    x
                };
            }
            if let Some(&last) = t.last() {
                if v[0] <= last {
                    return Err(err(
                        line,
                        Some("t"),
                        format!("time {} does not increase (previous {last})", v[0]),
                    ));
                }
                // Each interval as the first, so a gap is named where it is (the
                // overall check below would name the second sample).
                if t.len() >= 2 {
                    let dt0 = t[1] - t[0];
                    let dt = v[0] - last;
                    if (dt - dt0).abs() > 2e-3 * dt0 {
                        return Err(err(
                            line,
                            Some("t"),
                            format!(
                                "time {} is {dt} s after the previous sample, the first \
                                 interval is {dt0} s: the sample rate must be constant (a gap \
                                 or a missing row?)",
                                v[0]
                            ),
                        ));
                    }
                }
            }
            t.push(v[0]);
            p.push([v[1], v[2], v[3]]);
        }
        if rdr.position().byte() > MAX_RECORD_BYTES {
            return Err(err(
                None,
                None,
                "grew past the size limit while read".into(),
            ));
        }
        let d = HeartData::new(t, p)
            .and_then(|d| d.with_channels(extra, channels))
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
        Ok(d)
    }

    /// Write as `t,x,y,z[,channels]` CSV (dropouts as `nan`).
    pub fn write_csv(&self, w: &mut dyn Write) -> std::io::Result<()> {
        let mut header = String::from("t,x,y,z");
        for n in &self.channel_names {
            header.push(',');
            header.push_str(n);
        }
        writeln!(w, "{header}")?;
        let f = |v: f64| {
            if v.is_nan() {
                "nan".to_string()
            } else {
                format!("{v:.5}")
            }
        };
        for (i, (t, p)) in self.t.iter().zip(&self.p).enumerate() {
            write!(w, "{t:.6},{},{},{}", f(p[0]), f(p[1]), f(p[2]))?;
            for v in self.channels_of(i) {
                write!(w, ",{}", f(*v))?;
            }
            writeln!(w)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(name: &str, text: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("armc-heart-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn reads_any_constant_rate_and_dropouts() {
        let p = write("ok.csv", "t,x,y,z\n0,1,2,3\n0.01,nan,,3\n0.02, 1.5 ,2,3\n");
        let d = HeartData::read_csv(&p).unwrap();
        assert_eq!(d.len(), 3);
        assert!((d.sample_rate - 100.0).abs() < 1e-9);
        assert!(d.p[1][0].is_nan() && d.p[1][1].is_nan());
        assert_eq!(d.p[2][0], 1.5);
    }

    #[test]
    fn errors_name_file_line_and_field() {
        let cases = [
            ("h.csv", "a,b,c,d\n0,1,2,3\n", ":1:", "header"),
            (
                "f.csv",
                "t,x,y,z\n0,1,2,3\n0.1,1,abc,3\n",
                ":3: field y",
                "\"abc\"",
            ),
            ("n.csv", "t,x,y,z\n0,1,2,3\n0.1,1,2\n", ":3:", "4 fields"),
            (
                "t.csv",
                "t,x,y,z\n0,1,2,3\n0,1,2,3\n",
                ":3: field t",
                "does not increase",
            ),
            (
                "r.csv",
                "t,x,y,z\n0,1,2,3\n0.1,1,2,3\n0.3,1,2,3\n",
                ":4: field t",
                "must be constant (a gap",
            ),
            ("e.csv", "t,x,y,z\n", "field t", "two samples"),
            (
                "b.csv",
                "t,x,y,z\n0,1,2,3\n0.1,1,2,1e300\n",
                ":3: field z",
                "beyond",
            ),
            (
                "c.csv",
                "t,x,y,z,a\n0,1,2,3,4\n0.1,1,2,3,-2e12\n",
                ":3:",
                "field a",
            ),
            ("d.csv", "t,x,y,z,a,b,a\n", ":1:", "\"a\" appears twice"),
            ("q.csv", "t,x,y,z,\"a,b\"\n", ":1:", "a comma"),
        ];
        for (name, text, at, what) in cases {
            let p = write(name, text);
            let e = HeartData::read_csv(&p).unwrap_err().to_string();
            assert!(
                e.contains(name) && e.contains(at) && e.contains(what),
                "{e}"
            );
        }
        let e = HeartData::read_csv(Path::new("/no/such/file.csv")).unwrap_err();
        assert!(e.to_string().contains("cannot open"));
        // A line longer than any record's (a 100 MB line of commas took 6.4 GB to parse)
        // is refused as it is read, by its number; so is a header of too many names.
        let commas = format!("t,x,y,z{}\n", ",".repeat(MAX_LINE_BYTES));
        let e = HeartData::read_csv(&write("w.csv", &commas)).unwrap_err();
        assert!(
            e.to_string().contains("line 1 is longer than 65536 bytes"),
            "{e}"
        );
        // One missing coordinate is a dropout of the whole sample.
        let p = write(
            "z.csv",
            "t,x,y,z\n0,1,2,3\n0.1,1,2,\n0.2,1,nan,3\n0.3,1,2,3\n",
        );
        let d = HeartData::read_csv(&p).unwrap();
        assert!(
            d.p[1].iter().chain(&d.p[2]).all(|v| v.is_nan()),
            "{:?}",
            d.p
        );
        assert_eq!(d.p[3], [1.0, 2.0, 3.0]);
        let row = format!(
            "t,x,y,z\n0,1,2,3\n0.1,1,2,3{}\n",
            " ".repeat(MAX_LINE_BYTES)
        );
        let e = HeartData::read_csv(&write("l.csv", &row)).unwrap_err();
        assert!(e.to_string().contains("line 3 is longer"), "{e}");
        let names: Vec<String> = (0..=MAX_CHANNELS).map(|i| format!("c{i}")).collect();
        let wide = format!("t,x,y,z,{}\n", names.join(","));
        let e = HeartData::read_csv(&write("m.csv", &wide)).unwrap_err();
        assert!(
            e.to_string()
                .contains("257 channels after t,x,y,z: at most 256"),
            "{e}"
        );
    }

    #[test]
    fn further_named_channels_are_read_and_written() {
        let p = write(
            "ch.csv",
            "t,x,y,z,a1_x,ecg\n0,1,2,3,4,0.5\n0.04,1,2,3,,0.7\n0.08,1,2,3,4.5,nan\n",
        );
        let d = HeartData::read_csv(&p).unwrap();
        assert_eq!(d.channel_names, vec!["a1_x", "ecg"]);
        assert_eq!(d.channels_of(0), &[4.0, 0.5]);
        assert!(d.channels_of(1)[0].is_nan() && d.channels_of(2)[1].is_nan());
        let mut buf = Vec::new();
        d.write_csv(&mut buf).unwrap();
        let again =
            HeartData::read_csv(&write("ch2.csv", std::str::from_utf8(&buf).unwrap())).unwrap();
        assert_eq!(again.channel_names, d.channel_names);
        assert_eq!(again.channels_of(2)[0], 4.5);
        for (text, what) in [
            ("t,x,y,z,x\n0,1,2,3,4\n0.1,1,2,3,4\n", "appears twice"),
            ("t,x,y,z,ecg\n0,1,2,3,4\n0.1,1,2,3\n", "expected 5 fields"),
            (
                "t,x,y,z,ecg\n0,1,2,3,4\n0.1,1,2,3,oops\n",
                "field ecg: cannot read",
            ),
        ] {
            let e = HeartData::read_csv(&write("bad.csv", text))
                .unwrap_err()
                .to_string();
            assert!(e.contains(what), "{e}");
        }
    }

    #[test]
    fn the_phantom_record_reads_with_its_auxiliary_points() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/phantom_25hz.csv");
        let d = HeartData::read_csv(&path).unwrap();
        assert_eq!(d.len(), 750);
        assert!((d.sample_rate - 25.0).abs() < 1e-9);
        assert_eq!(d.channel_count(), 9);
        assert_eq!(d.channel_names[0], "a1_x");
    }

    #[test]
    fn write_then_read_round_trips() {
        let d = HeartData::new(
            vec![0.0, 0.5, 1.0],
            vec![[1.0, 2.0, 3.0], [f64::NAN; 3], [0.25, -1.0, 2.5]],
        )
        .unwrap();
        let mut buf = Vec::new();
        d.write_csv(&mut buf).unwrap();
        let p = write("rt.csv", std::str::from_utf8(&buf).unwrap());
        let r = HeartData::read_csv(&p).unwrap();
        assert_eq!(r.t, d.t);
        assert_eq!(r.p[2], d.p[2]);
        assert!(r.p[1][2].is_nan());
    }
}
