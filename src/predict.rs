//! `armc predict`: evaluate predictors on a `t,x,y,z` record, error per lead time.

use anyhow::{bail, Context as _, Result};
use predictor::eval::{evaluate, EvalSpec, Evaluation, Mode};
use predictor::heart::HeartData;
use predictor::multirate::MultirateSettings;
use predictor::predict::concurrent::{evaluate_concurrent, ConcurrentEstimator};
use predictor::predict::kinds::Extras;
use predictor::predict::{shape, Adaptation, Kind, Shape};
use predictor::rls::{Form, RlsSettings};
use std::path::PathBuf;

/// The RLS filter and the decimation: every predictor command takes these.
#[derive(clap::Args, Debug, Clone)]
pub struct FilterArgs {
    /// History the RLS regresses on at least, s, [0, 10]: --order taps spread over history x rate samples (0.5 s: 67 at 133 Hz), or dense where that is fewer (33 at 25 Hz); 0: the paper's dense lags 1..M
    #[arg(long, default_value_t = shape::HISTORY_S)]
    pub history: f64,
    /// Taps M of the RLS and NLMS predictors, 1 to 200 (the order M with --history 0)
    #[arg(long, default_value_t = shape::MAX_TAPS)]
    pub order: usize,
    /// RLS forgetting time constant, s, > 0: lambda = exp(-1 / (memory x rate)) (20 s: 0.99962 at 133 Hz, 0.998 at 25 Hz)
    #[arg(long, default_value_t = shape::MEMORY_S)]
    pub memory: f64,
    /// RLS forgetting factor per sample, (0, 1]; replaces --memory
    #[arg(long, conflicts_with = "memory")]
    pub lambda: Option<f64>,
    /// RLS initialization P(0) = I / delta, in [1e-6, 1e6] (rls-varx: I / (100 delta))
    #[arg(long, default_value_t = predictor::rls::DEFAULT_DELTA)]
    pub delta: f64,
    /// Decimation factor D >= 1 (15: 2 kHz to 133 Hz)
    #[arg(long, default_value_t = 15)]
    pub factor: usize,
    /// Anti-aliasing FIR length in multiples of D (taps = k D + 1), 1 to 16
    #[arg(long, default_value_t = predictor::multirate::DEFAULT_AA_TAPS)]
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
        if !(self.memory.is_finite() && (0.1..=1000.0).contains(&self.memory)) {
            bail!(
                "--memory {}: must be in [0.1, 1000] s (the controller's range)",
                fmi2_export::variable::format_real(self.memory)
            );
        }
        if !(1e-6..=1e6).contains(&self.delta) {
            // P(0) = 1e12 I made the covariance form lose P's positive definiteness to
            // rounding (NaN figures from 1e-11 on); the controller takes the same range.
            bail!(
                "--delta {}: must be in [1e-6, 1e6] (the controller's range)",
                fmi2_export::variable::format_real(self.delta)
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

    pub fn multirate(&self, factor: usize) -> Result<MultirateSettings> {
        if factor == 0 || factor > 1000 {
            bail!("--factor {factor}: must be in [1, 1000]");
        }
        if !(1..=16).contains(&self.aa_taps) {
            bail!("--aa-taps {}: must be in [1, 16]", self.aa_taps);
        }
        Ok(MultirateSettings {
            factor,
            taps_per_factor: self.aa_taps,
            ..MultirateSettings::default()
        })
    }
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

/// The record a predictor is evaluated on, and how.
#[derive(clap::Args, Debug, Clone)]
pub struct RecordArgs {
    /// Heart-motion record, CSV t,x,y,z (s, mm), any constant rate
    #[arg(long, default_value = "models/heart_default.csv")]
    pub data: PathBuf,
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
    /// Predict the point NAME of a multi-point record as the POI (its columns NAME_x, NAME_y, NAME_z; the POI becomes the channels poi_x, poi_y, poi_z)
    #[arg(long, value_name = "NAME")]
    pub poi: Option<String>,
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

    pub fn load(&self) -> Result<HeartData> {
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
        let mut d = HeartData::read_csv(&self.data)?;
        if let Some(name) = &self.poi {
            d = d
                .with_poi(name)
                .map_err(|e| anyhow::anyhow!("--poi {name}: {}: {e}", self.data.display()))?;
        }
        if d.duration() <= self.warmup {
            bail!(
                "{}: {} s of data, not more than the {} s warm-up",
                self.data.display(),
                d.duration(),
                self.warmup
            );
        }
        Ok(d)
    }
}

/// One predictor evaluation: `kind` of `shape` (None: the filter options' at the
/// decimated rate) at decimation `factor` on `data`, scored
/// at `leads` (s) after the record's warm-up.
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
fn extras_of(data: &HeartData) -> Extras {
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

#[derive(clap::Args, Debug)]
pub struct PredictArgs {
    #[command(flatten)]
    pub filter: FilterArgs,
    #[command(flatten)]
    pub detect: DetectArgs,
    #[command(flatten)]
    pub record: RecordArgs,
    /// Beat onsets (CSV whose first column is t in s, as `generate` writes beside its
    /// record): synchronizes previous-cycle by beat marks instead of period estimation
    #[arg(long)]
    pub beats: Option<PathBuf>,
    /// Predictors, comma separated: rls-surface (the default), rls-correlated, rls-gated, rls-auto, rls-varx,
    /// rls-adaptive, rls-independent, fourier-ekf, nlms, previous-cycle, last-value, and
    /// krls (not in the default list: 0.5 ms an update)
    #[arg(
        long,
        default_value = "rls-surface,rls-correlated,rls-gated,rls-auto,rls-varx,rls-adaptive,rls-independent,fourier-ekf,nlms,previous-cycle,last-value"
    )]
    pub predictor: String,
    /// Horizon in samples of the decimated rate (1 to 500); lead times k D / rate
    #[arg(long, default_value_t = 7)]
    pub horizon: usize,
    /// Also score the published spatio-temporal protocol: the POI one sample ahead from the record's further channels measured at that instant and every channel's past (an estimate from neighbours, not a forecast; needs further channels and --factor 1)
    #[arg(long)]
    pub given_channels: bool,
    /// Print JSON instead of a table
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: &PredictArgs, m: &clap::ArgMatches) -> Result<()> {
    let (f, r) = (&a.filter, &a.record);
    if !(1..=500).contains(&a.horizon) {
        bail!("--horizon {}: must be in [1, 500]", a.horizon);
    }
    // The ranges before anything derived from them (--factor 0 read as "inf Hz").
    f.multirate(f.factor)?;
    a.detect.validate()?;
    let kinds: Vec<Kind> = a
        .predictor
        .split(',')
        .map(|s| Kind::parse(s.trim()))
        .collect::<Result<_, _>>()
        .map_err(anyhow::Error::msg)
        .context("--predictor")?;
    if !kinds.contains(&Kind::PreviousCycle) {
        refuse_given(
            m,
            &["beats"],
            "beat marks act on previous-cycle only, not in --predictor",
        )?;
    }
    if !kinds.contains(&Kind::RlsAdaptive) {
        refuse_given(
            m,
            &DETECT_OPTIONS,
            "change detection acts on rls-adaptive only, not in --predictor",
        )?;
    }
    if !kinds.iter().any(|k| k.has_order()) {
        refuse_given(
            m,
            &["order", "history", "memory", "lambda", "delta", "form"],
            "acts on the RLS and NLMS predictors only, none in --predictor",
        )?;
    }
    let data = r.load()?;
    // The predictors that regress on further channels hold (3 + N) x taps regressors
    // per filter: as many channels as the controller FMU takes, no more (5000 columns
    // asked for 109 GB and aborted).
    let max = predictor::controller::MAX_AUX_CHANNELS;
    if data.channel_count() > max {
        bail!(
            "{}: {} further channels; the predictors take at most {max} (the controller \
             FMU's aux inputs): cut the columns to those to regress on",
            r.data.display(),
            data.channel_count()
        );
    }
    let beats = load_beats(a.beats.as_deref())?;
    let low = data.sample_rate / f.factor as f64;
    // rls-surface over points takes its own shape (the POI's and the centroid's).
    let own_shape = predictor::predict::kinds::surface_points(&extras_of(&data), low) > 0;
    let shaped = |k: &Kind| k.has_order() && !(*k == Kind::RlsSurface && own_shape);
    if !kinds.iter().any(shaped) {
        refuse_given(
            m,
            &["order", "history"],
            "rls-surface takes its own shape over the record's points (the POI's 0.16 s, \
             the centroid's 1 s), and no other predictor in --predictor has one",
        )?;
    }
    let leads: Vec<f64> = (1..=a.horizon).map(|k| k as f64 / low).collect();
    let mode = r.mode();
    let shape = f.shape(low)?;
    let settings = f.settings(mode, low)?;
    let given = if a.given_channels {
        if f.factor != 1 || data.channel_count() == 0 {
            bail!(
                "--given-channels: needs a record with further channels at --factor 1 ({} has {} at D = {})",
                r.data.display(),
                data.channel_count(),
                f.factor
            );
        }
        let s = RlsSettings {
            delta: settings.delta * predictor::predict::auto::VARX_DELTA_FACTOR,
            ..settings
        };
        let mut est = ConcurrentEstimator::new(data.channel_count(), shape.lags(), s);
        let warm = (r.warmup * data.sample_rate) as usize;
        let (from, freeze) = match r.split {
            Some(sp) => {
                let at = (sp * data.len() as f64) as usize;
                (at.max(warm), Some(at))
            }
            None => (warm, None),
        };
        if mode == Mode::Batch {
            bail!("--given-channels: on line or with --split, not --batch");
        }
        Some(evaluate_concurrent(&data, &mut est, from, freeze))
    } else {
        None
    };
    let mut results = Vec::new();
    for k in &kinds {
        results.push((
            k,
            evaluate_kind(
                f,
                &a.detect,
                r,
                beats.as_deref(),
                &data,
                *k,
                Some(shape),
                f.factor,
                &leads,
                mode,
            )?,
        ));
    }
    // A score of nothing is not a score of 0 mm: every lead must have samples.
    if let Some((k, e)) = results
        .iter()
        .find(|(_, e)| e.errors.iter().any(|x| x.count == 0))
    {
        let lead = e
            .errors
            .iter()
            .find(|x| x.count == 0)
            .map_or(0.0, |x| x.lead);
        bail!(
            "{}: nothing to score for {} at {:.1} ms (after the warm-up and --split no \
             sample of the POI is there to compare: dropouts, a record too short for \
             --factor {}, or a split at its end)",
            r.data.display(),
            k.name(),
            lead * 1e3,
            f.factor
        );
    }
    if a.json {
        let preds: Vec<serde_json::Value> = results
            .iter()
            .map(|(k, e)| {
                serde_json::json!({
                    "predictor": k.name(),
                    "taps": if shaped(k) { serde_json::json!(shape.taps) } else { serde_json::Value::Null },
                    "span": if shaped(k) { serde_json::json!(shape.span) } else { serde_json::Value::Null },
                    "lead_ms": e.errors.iter().map(|x| x.lead * 1e3).collect::<Vec<_>>(),
                    "rms_mm": e.errors.iter().map(|x| x.rms).collect::<Vec<_>>(),
                    "mean_mm": e.errors.iter().map(|x| x.mean).collect::<Vec<_>>(),
                    "rms_axes_mm": e.errors.iter().map(|x| x.axes).collect::<Vec<_>>(),
                    "count": e.errors.iter().map(|x| x.count).collect::<Vec<_>>(),
                })
            })
            .collect();
        let out = serde_json::json!({
            "data": r.data.display().to_string(),
            "sample_rate_hz": data.sample_rate,
            "factor": f.factor,
            "predictor_rate_hz": low,
            "mode": mode.name(),
            "lambda": settings.lambda,
            "memory_s": shape::memory_of(settings.lambda, low),
            "history_s": shape.span as f64 / low,
            "warmup_s": r.warmup,
            "split": r.split,
            "predictors": preds,
            "given_channels": given.map(|(rms, axes, count)| serde_json::json!({
                "lead_ms": 1e3 / data.sample_rate,
                "rms_mm": rms,
                "rms_axes_mm": axes,
                "count": count,
            })),
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!(
        "{}: {:.0} Hz, predictors at {:.1} Hz (D = {}), {} weights{}, {} taps over {} samples ({:.3} s), lambda {:.6} ({:.1} s); error norm, mm (RMS / mean)",
        r.data.display(),
        data.sample_rate,
        low,
        f.factor,
        mode.name(),
        r.split
            .map(|s| format!(" (adapted on the first {:.0}%, scored on the rest)", s * 100.0))
            .unwrap_or_default(),
        shape.taps,
        shape.span,
        shape.span as f64 / low,
        settings.lambda,
        shape::memory_of(settings.lambda, low),
    );
    print!("{:>9}", "lead ms");
    for (k, _) in &results {
        print!(" {:>21}", k.name());
    }
    println!();
    for (i, lead) in leads.iter().enumerate() {
        print!("{:>9.2}", lead * 1e3);
        for (_, e) in &results {
            print!(" {:>10.4} / {:<8.4}", e.errors[i].rms, e.errors[i].mean);
        }
        println!();
    }
    if let Some((rms, axes, count)) = given {
        println!(
            "given channels (the further channels measured at the instant predicted, {:.2} ms ahead): {rms:.4} mm RMS (x/y/z {:.3}/{:.3}/{:.3}), {count} samples",
            1e3 / data.sample_rate,
            axes[0],
            axes[1],
            axes[2]
        );
    }
    println!("RMS per axis, mm (x / y / z)");
    for (i, lead) in leads.iter().enumerate() {
        print!("{:>9.2}", lead * 1e3);
        for (_, e) in &results {
            let a = e.errors[i].axes;
            print!(" {:>21}", format!("{:.3}/{:.3}/{:.3}", a[0], a[1], a[2]));
        }
        println!();
    }
    Ok(())
}
