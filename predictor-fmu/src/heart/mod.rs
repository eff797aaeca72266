//! Heart-motion records: `t,x,y,z` CSV files (s and mm) at any constant sample rate,
//! with any further named channels (auxiliary points, ECG, respiration), the
//! band-limited resampling that brings them to the loop's rate ([`resample`]), what
//! happens past a record's end ([`end`]), and the generator of the default data set.

mod cache;
pub mod end;
pub mod generate;
pub mod read;
pub mod resample;
pub mod stats;

pub use read::{Columns, Layout, Record, TimeUnit, MAX_LINE_BYTES};

use std::fmt;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The largest record file read, bytes (512 MiB: about 5 hours of `t,x,y,z` at 2 kHz).
/// Anything larger, and anything that is not a regular file (a device, a FIFO), is
/// refused before it is read.
pub const MAX_RECORD_BYTES: u64 = 512 << 20;
/// The most further channels a record may have after `t,x,y,z` (the tools that use
/// them take at most 16: the controller's `aux[1..16]`).
pub const MAX_CHANNELS: usize = 256;
/// The largest magnitude a record's value may have (1e12, in the record's units: no
/// position in mm or physiological channel comes near it, and resampling a record of
/// 1e308 overflowed to infinity steps later).
pub const MAX_VALUE: f64 = 1e12;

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
    /// `<name>_y`, `<name>_z` in that order (what `rls-bank` takes the centroid of).
    pub fn channels_are_points(&self) -> bool {
        let n = &self.channel_names;
        !n.is_empty()
            && n.len() % 3 == 0
            && n.chunks_exact(3).all(|t| {
                let p = t[0].strip_suffix("_x");
                p.is_some() && t[1].strip_suffix("_y") == p && t[2].strip_suffix("_z") == p
            })
    }

    /// The names of the tracked points among the further channels: each `NAME` of a
    /// `NAME_x`, `NAME_y`, `NAME_z` run (what `--poi` takes).
    pub fn point_names(&self) -> Vec<String> {
        let n = &self.channel_names;
        (0..n.len().saturating_sub(2))
            .filter_map(|i| {
                let p = n[i].strip_suffix("_x")?;
                (n[i + 1].strip_suffix("_y") == Some(p) && n[i + 2].strip_suffix("_z") == Some(p))
                    .then(|| p.to_string())
            })
            .collect()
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

    /// Read a record as [`read::read_record`] does with the header's own layout; what
    /// reading it took (interpolated stamps, a delimiter) is not reported.
    pub fn read_csv(path: &Path) -> Result<Self, DataError> {
        read::read_record(path, &Layout::default()).map(|r| r.data)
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

    #[test]
    fn write_then_read_round_trips() {
        let d = HeartData::new(
            vec![0.0, 0.5, 1.0],
            vec![[1.0, 2.0, 3.0], [f64::NAN; 3], [0.25, -1.0, 2.5]],
        )
        .unwrap();
        let mut buf = Vec::new();
        d.write_csv(&mut buf).unwrap();
        let p = std::env::temp_dir().join(format!("armc-rt-{}.csv", std::process::id()));
        std::fs::write(&p, &buf).unwrap();
        let r = HeartData::read_csv(&p).unwrap();
        assert_eq!(r.t, d.t);
        assert_eq!(r.p[2], d.p[2]);
        assert!(r.p[1][2].is_nan());
    }
}
