//! The options every predictor command shares: the RLS filter and the decimation, the
//! change detection of rls-adaptive, and the records and how they are scored.

use anyhow::{bail, Context as _, Result};
use predictor::eval::{evaluate, EvalSpec, Evaluation, Mode};
use predictor::heart::{Columns, HeartData, Layout, TimeUnit};
use predictor::limits;
use predictor::multirate::MultirateSettings;
use predictor::predict::kinds::Extras;
use predictor::predict::{shape, Adaptation, Kind, Shape};
use predictor::rls::{Form, RlsSettings};
use std::path::PathBuf;

/// The RLS filter and the decimation: every predictor command takes these.
#[derive(clap::Args, Debug, Clone)]
pub struct FilterArgs {
    #[arg(long, default_value_t = shape::HISTORY_S, help = format!(
        "History the RLS regresses on at least, s, {}: --order taps spread over history x rate samples (0.5 s: 67 at 133 Hz), or dense where that is fewer (33 at 25 Hz); 0: the paper's dense lags 1..M",
        limits::HISTORY_S.text()))]
    pub history: f64,
    #[arg(long, default_value_t = shape::MAX_TAPS, help = format!(
        "Taps M of the RLS and NLMS predictors, {} (the order M with --history 0)",
        limits::ORDER.text()))]
    pub order: usize,
    #[arg(long, default_value_t = shape::MEMORY_S, help = format!(
        "RLS forgetting time constant, s, {}: lambda = exp(-1 / (memory x rate)) (20 s: 0.99962 at 133 Hz, 0.998 at 25 Hz)",
        limits::MEMORY_S.text()))]
    pub memory: f64,
    /// RLS forgetting factor per sample, (0, 1]; replaces --memory
    #[arg(long, conflicts_with = "memory")]
    pub lambda: Option<f64>,
    #[arg(long, default_value_t = predictor::rls::DEFAULT_DELTA, help = format!(
        "RLS initialization P(0) = I / delta, in {} (rls-varx: I / (100 delta))",
        limits::DELTA.text()))]
    pub delta: f64,
    #[arg(long, help = format!(
        "Decimation factor D in {} (default: the loop's 133 Hz where the record is faster, the record's own rate where it is slower: 15 for 2 kHz, 1 for 25 Hz)",
        limits::FACTOR.text()))]
    pub factor: Option<usize>,
    #[arg(long, default_value_t = predictor::multirate::DEFAULT_AA_TAPS, help = format!(
        "Anti-aliasing FIR length in multiples of D (taps = k D + 1), {}",
        limits::AA_TAPS.text()))]
    pub aa_taps: usize,
    /// RLS form: standard (covariance) or inverse-qr (square root, robust)
    #[arg(long, default_value = "standard", value_parser = ["standard", "inverse-qr"])]
    pub form: String,
}

impl FilterArgs {
    /// The RLS form of `--form`.
    pub fn form(&self) -> Form {
        if self.form == "inverse-qr" {
            Form::InverseQr
        } else {
            Form::Standard
        }
    }

    /// The RLS settings for a predictor at `rate` Hz (lambda 1 for the batch fit).
    pub fn settings(&self, mode: Mode, rate: f64) -> Result<RlsSettings> {
        if !limits::MEMORY_S.contains(self.memory) {
            bail!(
                "--memory {}: must be in {} (the controller's range)",
                fmi2_export::variable::format_real(self.memory),
                limits::MEMORY_S.text()
            );
        }
        if !limits::DELTA.contains(self.delta) {
            // P(0) = 1e12 I made the covariance form lose P's positive definiteness to
            // rounding (NaN figures from 1e-11 on); the controller takes the same range.
            bail!(
                "--delta {}: must be in {} (the controller's range)",
                fmi2_export::variable::format_real(self.delta),
                limits::DELTA.text()
            );
        }
        let lambda = match (mode, self.lambda) {
            (Mode::Batch, _) => 1.0,
            (_, Some(l)) => l,
            (_, None) => shape::lambda_for(self.memory, rate),
        };
        let s = RlsSettings {
            lambda,
            delta: self.delta,
            max_trace_factor: 1.0,
        };
        s.validate().map_err(anyhow::Error::msg)?;
        Ok(s)
    }

    /// The taps and span at `rate` Hz: `--history` seconds with at most `--order`
    /// taps, or with `--history 0` the paper's dense order `--order`.
    pub fn shape(&self, rate: f64) -> Result<Shape> {
        Shape::new(self.history, self.order, rate)
            .map_err(|e| anyhow::anyhow!("--history/--order: {e}"))
    }

    /// `--factor`, or the factor that brings a record at `rate` Hz nearest the loop's
    /// 133 Hz without going above its own rate.
    pub fn factor_for(&self, rate: f64) -> usize {
        self.factor.unwrap_or_else(|| auto_factor(rate))
    }

    pub fn multirate(&self, factor: usize) -> Result<MultirateSettings> {
        if !limits::FACTOR.contains(factor) {
            bail!("--factor {factor}: must be in {}", limits::FACTOR.text());
        }
        if !limits::AA_TAPS.contains(self.aa_taps) {
            bail!(
                "--aa-taps {}: must be in {}",
                self.aa_taps,
                limits::AA_TAPS.text()
            );
        }
        Ok(MultirateSettings {
            factor,
            taps_per_factor: self.aa_taps,
            ..MultirateSettings::default()
        })
    }
}

/// The predictors' rate where none is asked for: the loop's (2 kHz / 15) where the
/// record is faster, the record's own where it is slower.
pub const PREDICTOR_RATE: f64 = 2000.0 / 15.0;

/// The decimation factor that brings `rate` Hz nearest [`PREDICTOR_RATE`], at least 1.
pub fn auto_factor(rate: f64) -> usize {
    ((rate / PREDICTOR_RATE).round() as usize).max(1)
}

/// Change detection with variable forgetting: acts on rls-adaptive.
#[derive(clap::Args, Debug, Clone)]
pub struct DetectArgs {
    /// rls-adaptive: trigger when the short-term error power of its forecast exceeds
    /// this multiple of the long-term one
    #[arg(long, default_value_t = Adaptation::default().ratio)]
    pub detect_ratio: f64,
    /// rls-adaptive: time constant of the short error average, s
    #[arg(long, default_value_t = 1.0)]
    pub detect_short: f64,
    /// rls-adaptive: time constant of the long error average, s
    #[arg(long, default_value_t = 10.0)]
    pub detect_long: f64,
    /// rls-adaptive: forgetting factor while boosted
    #[arg(long, default_value_t = Adaptation::default().boost_lambda)]
    pub boost_lambda: f64,
    /// rls-adaptive: how long a boost lasts, s
    #[arg(long, default_value_t = 1.0)]
    pub boost_s: f64,
}

impl Default for DetectArgs {
    fn default() -> Self {
        let d = Adaptation::default();
        DetectArgs {
            detect_ratio: d.ratio,
            detect_short: 1.0,
            detect_long: 10.0,
            boost_lambda: d.boost_lambda,
            boost_s: 1.0,
        }
    }
}

impl DetectArgs {
    /// Every setting in its range (a forgetting factor of 1.5 blew the error up).
    pub fn validate(&self) -> Result<()> {
        let f = fmi2_export::variable::format_real;
        let within = |x: f64, lo: f64, hi: f64| x.is_finite() && x > lo && x <= hi;
        if !within(self.detect_ratio, 1.0, 1000.0) {
            bail!(
                "--detect-ratio {}: must be in (1, 1000]",
                f(self.detect_ratio)
            );
        }
        if !within(self.detect_short, 0.0, 60.0) {
            bail!(
                "--detect-short {}: must be in (0, 60] s",
                f(self.detect_short)
            );
        }
        if !within(self.detect_long, self.detect_short, 3600.0) {
            bail!(
                "--detect-long {}: must be in (--detect-short, 3600] s",
                f(self.detect_long)
            );
        }
        if !within(self.boost_lambda, 0.0, 1.0) {
            bail!("--boost-lambda {}: must be in (0, 1]", f(self.boost_lambda));
        }
        if !within(self.boost_s, 0.0, 60.0) {
            bail!("--boost-s {}: must be in (0, 60] s", f(self.boost_s));
        }
        Ok(())
    }

    /// The change-detection settings at predictor rate `rate` (Hz).
    pub fn adaptation(&self, rate: f64) -> Adaptation {
        Adaptation {
            ratio: self.detect_ratio,
            short: (self.detect_short * rate).max(1.0),
            long: (self.detect_long * rate).max(2.0),
            boost_lambda: self.boost_lambda,
            boost: (self.boost_s * rate).round() as usize,
            lead: Adaptation::at_rate(rate).lead,
        }
    }
}

/// The records a predictor is evaluated on, and how.
#[derive(clap::Args, Debug, Clone)]
pub struct RecordArgs {
    /// Heart-motion records: t, x, y, z (s, mm) at any rate, comma, tab, semicolon or space separated; the usual names of time (t, time, time_s, timestamp, t_ms, time_ms, t_us, ...) and of the POI (x,y,z; px,py,pz; the first NAME_x,NAME_y,NAME_z) are known
    #[arg(long, num_args = 1.., default_value = "models/heart_default.csv")]
    pub data: Vec<PathBuf>,
    /// The columns by header name, for a header of other names: time=NAME,x=NAME,y=NAME,z=NAME
    #[arg(long, value_name = "MAP")]
    pub columns: Option<String>,
    /// The time column's unit where its name does not say it: s, ms, us
    #[arg(long, value_name = "UNIT")]
    pub time_unit: Option<String>,
    /// Seconds at the start left out of the statistics
    #[arg(long, default_value_t = 5.0)]
    pub warmup: f64,
    /// Fit once over the whole record with lambda = 1, then predict it with frozen
    /// weights (the paper's Figures 5 to 7), instead of adapting on line
    #[arg(long)]
    pub batch: bool,
    /// Adapt on line over the first fraction F of the record, (0, 1), then freeze the weights and score the rest only (the learning literature's train/test protocol)
    #[arg(long, conflicts_with = "batch")]
    pub split: Option<f64>,
    /// Predict the point NAME of a multi-point record as the POI (its columns NAME_x, NAME_y, NAME_z; the POI becomes the channels poi_x, poi_y, poi_z); `all`: the POI and every point in turn
    #[arg(long, value_name = "NAME")]
    pub poi: Option<String>,
}

/// One record and point to score: the file, which point is the POI (None: the
/// record's own), the record with that point as its POI, and what reading it took.
#[derive(Debug, Clone)]
pub struct Case {
    pub file: PathBuf,
    pub point: Option<String>,
    pub data: HeartData,
    pub notes: Vec<String>,
}

impl Case {
    /// `file` or `file (point a1)`, for tables and messages.
    pub fn label(&self) -> String {
        match &self.point {
            Some(p) => format!("{} (point {p})", self.file.display()),
            None => self.file.display().to_string(),
        }
    }
}

impl RecordArgs {
    pub fn mode(&self) -> Mode {
        if self.batch {
            Mode::Batch
        } else if self.split.is_some() {
            Mode::Split
        } else {
            Mode::Online
        }
    }

    /// The reading options of `--columns` and `--time-unit`.
    pub fn layout(&self) -> Result<Layout> {
        Ok(Layout {
            columns: match &self.columns {
                Some(c) => Some(Columns::parse(c).map_err(|e| anyhow::anyhow!("--columns: {e}"))?),
                None => None,
            },
            time_unit: match &self.time_unit {
                Some(u) => {
                    Some(TimeUnit::parse(u).map_err(|e| anyhow::anyhow!("--time-unit: {e}"))?)
                }
                None => None,
            },
        })
    }

    fn check(&self) -> Result<()> {
        if let Some(f) = self.split {
            if !(f > 0.0 && f < 1.0) {
                bail!("--split {f}: must be in (0, 1)");
            }
        }
        if !(self.warmup.is_finite() && (0.0..=3600.0).contains(&self.warmup)) {
            bail!(
                "--warmup {}: must be in [0, 3600] s",
                fmi2_export::variable::format_real(self.warmup)
            );
        }
        Ok(())
    }

    /// Every record and point asked for (`--poi all`: the POI and each point of the
    /// record in turn), each checked to be longer than the warm-up.
    pub fn cases(&self) -> Result<Vec<Case>> {
        self.check()?;
        let layout = self.layout()?;
        let mut out = Vec::new();
        for file in &self.data {
            let r = predictor::heart::read::read_record(file, &layout)?;
            let points: Vec<Option<String>> = match self.poi.as_deref() {
                None => vec![None],
                Some("all") => std::iter::once(None)
                    .chain(r.data.point_names().into_iter().map(Some))
                    .collect(),
                Some(name) => vec![Some(name.to_string())],
            };
            for point in points {
                let data = match &point {
                    Some(name) => r
                        .data
                        .with_poi(name)
                        .map_err(|e| anyhow::anyhow!("--poi {name}: {}: {e}", file.display()))?,
                    None => r.data.clone(),
                };
                if data.duration() <= self.warmup {
                    bail!(
                        "{}: {} s of data, not more than the {} s warm-up",
                        file.display(),
                        data.duration(),
                        self.warmup
                    );
                }
                out.push(Case {
                    file: file.clone(),
                    point,
                    data,
                    notes: r.notes.clone(),
                });
            }
        }
        Ok(out)
    }

    /// The one record of a command that takes one (`figure`): refused with several,
    /// or with `--poi all`; what reading it took goes to stderr.
    pub fn load(&self) -> Result<HeartData> {
        if self.data.len() != 1 || self.poi.as_deref() == Some("all") {
            bail!("--data: this command takes one record and one point (predict takes several)");
        }
        let mut cases = self.cases()?;
        let c = cases.remove(0);
        for n in &c.notes {
            eprintln!("{}: {n}", c.file.display());
        }
        Ok(c.data)
    }
}

/// One predictor evaluation: `kind` of `shape` (None: the filter options' at the
/// decimated rate) at decimation `factor` on `data`, scored at `leads` (s) after the
/// record's warm-up; with `watch`, through the controller's skill watch (a predictor
/// worse than holding the last sample holds it instead).
#[allow(clippy::too_many_arguments)]
pub fn evaluate_kind(
    filter: &FilterArgs,
    detect: &DetectArgs,
    record: &RecordArgs,
    beats: Option<&[f64]>,
    data: &HeartData,
    kind: Kind,
    shape: Option<Shape>,
    factor: usize,
    leads: &[f64],
    mode: Mode,
    watch: bool,
) -> Result<Evaluation> {
    let rate = data.sample_rate / factor.max(1) as f64;
    let settings = filter.settings(mode, rate)?;
    let shape = match shape {
        Some(s) => s,
        None => filter.shape(rate)?,
    };
    let spec = EvalSpec {
        leads: leads.to_vec(),
        warmup: record.warmup,
        multirate: filter.multirate(factor)?,
        mode,
        split: record.split.unwrap_or(0.8),
        watch: if watch {
            EvalSpec::online(Vec::new(), 0.0, MultirateSettings::default()).watch
        } else {
            None
        },
    };
    let form = filter.form();
    let t0 = data.t[0];
    Ok(evaluate(
        data,
        &|rate| {
            let b = beats.map(|b| (b, t0));
            Box::new(kind.build_with_channels(
                shape,
                settings,
                form,
                detect.adaptation(rate),
                b,
                rate,
                extras_of(data),
            ))
        },
        &spec,
    ))
}

/// The record's further channels as the predictors take them: how many, and whether
/// their names make them points.
pub fn extras_of(data: &HeartData) -> Extras {
    Extras {
        channels: data.channel_count(),
        points: Some(data.channels_are_points()),
        ..Extras::default()
    }
}

/// Whether option `id` (a field name) was given on the command line.
pub fn given(m: &clap::ArgMatches, id: &str) -> bool {
    m.value_source(id) == Some(clap::parser::ValueSource::CommandLine)
}

/// Refuse the options of `ids` that were given: they would not act here (`why`).
/// Every option either acts or is refused.
pub fn refuse_given(m: &clap::ArgMatches, ids: &[&str], why: &str) -> Result<()> {
    for id in ids {
        if given(m, id) {
            bail!("--{}: {why}", id.replace('_', "-"));
        }
    }
    Ok(())
}

/// The options of change detection (they act on rls-adaptive only).
pub const DETECT_OPTIONS: [&str; 5] = [
    "detect_ratio",
    "detect_short",
    "detect_long",
    "boost_lambda",
    "boost_s",
];

/// The beat onsets of `--beats`, if given.
pub fn load_beats(beats: Option<&std::path::Path>) -> Result<Option<Vec<f64>>> {
    let Some(path) = beats else {
        return Ok(None);
    };
    // A regular file of at most a record's size (a device was read without end).
    let meta = fmi2_export::files::regular_file(path).map_err(anyhow::Error::msg)?;
    let file = std::fs::File::open(path).with_context(|| format!("reading {}", path.display()))?;
    let bytes = fmi2_export::files::read_at_most(
        file,
        meta.len(),
        predictor::heart::MAX_RECORD_BYTES,
        &path.display().to_string(),
    )
    .map_err(anyhow::Error::msg)?;
    let text = String::from_utf8(bytes)
        .map_err(|_| anyhow::anyhow!("{}: not UTF-8 text", path.display()))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let field = line.split(',').next().unwrap_or("").trim();
        if i == 0 && field == "t" {
            continue;
        }
        if field.is_empty() {
            continue;
        }
        let t: f64 = field.parse().map_err(|_| {
            anyhow::anyhow!(
                "{}:{}: field t: cannot read {field:?} as a number",
                path.display(),
                i + 1
            )
        })?;
        if out.last().is_some_and(|&l| t <= l) {
            bail!(
                "{}:{}: field t: beat times must increase",
                path.display(),
                i + 1
            );
        }
        out.push(t);
    }
    Ok(Some(out))
}
