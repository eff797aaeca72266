//! `armc predict`: evaluate predictors on a `t,x,y,z` record, error per lead time.

use anyhow::{bail, Context as _, Result};
use predictor::eval::{evaluate, EvalSpec, Evaluation, Mode};
use predictor::heart::HeartData;
use predictor::multirate::MultirateSettings;
use predictor::predict::{Adaptation, Kind};
use predictor::rls::{Form, RlsSettings};
use std::path::PathBuf;

/// The RLS filter and the decimation: every predictor command takes these.
#[derive(clap::Args, Debug, Clone)]
pub struct FilterArgs {
    /// RLS forgetting factor lambda, (0, 1]
    #[arg(long, default_value_t = 0.999)]
    pub lambda: f64,
    /// RLS initialization P(0) = I / delta, > 0
    #[arg(long, default_value_t = 0.01)]
    pub delta: f64,
    /// Decimation factor D >= 1 (15: 2 kHz to 133 Hz)
    #[arg(long, default_value_t = 15)]
    pub factor: usize,
    /// Anti-aliasing FIR length in multiples of D (taps = k D + 1), 1 to 16
    #[arg(long, default_value_t = 4)]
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

    pub fn settings(&self, mode: Mode) -> Result<RlsSettings> {
        let s = RlsSettings {
            lambda: if mode == Mode::Batch {
                1.0
            } else {
                self.lambda
            },
            delta: self.delta,
            max_trace_factor: 1.0,
        };
        s.validate().map_err(anyhow::Error::msg)?;
        Ok(s)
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
}

impl RecordArgs {
    pub fn mode(&self) -> Mode {
        if self.batch {
            Mode::Batch
        } else {
            Mode::Online
        }
    }

    pub fn load(&self) -> Result<HeartData> {
        let d = HeartData::read_csv(&self.data)?;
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

/// One predictor evaluation: `kind` of `order` at decimation `factor` on `data`, scored
/// at `leads` (s) after the record's warm-up.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_kind(
    filter: &FilterArgs,
    detect: &DetectArgs,
    record: &RecordArgs,
    beats: Option<&[f64]>,
    data: &HeartData,
    kind: Kind,
    order: usize,
    factor: usize,
    leads: &[f64],
    mode: Mode,
) -> Result<Evaluation> {
    let settings = filter.settings(mode)?;
    let spec = EvalSpec {
        leads: leads.to_vec(),
        warmup: record.warmup,
        multirate: filter.multirate(factor)?,
        mode,
    };
    let form = filter.form();
    let t0 = data.t[0];
    Ok(evaluate(
        data,
        &|rate| {
            let b = beats.map(|b| (b, t0));
            Box::new(kind.build_with_channels(
                order,
                settings,
                form,
                detect.adaptation(rate),
                b,
                rate,
                data.channel_count(),
            ))
        },
        &spec,
    ))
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
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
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
    /// Predictors, comma separated: rls-correlated, rls-adaptive, rls-independent, fourier-ekf, nlms,
    /// previous-cycle, last-value
    #[arg(
        long,
        default_value = "rls-correlated,rls-adaptive,rls-independent,fourier-ekf,nlms,previous-cycle,last-value"
    )]
    pub predictor: String,
    /// Order M of the RLS and NLMS predictors (1 to 200)
    #[arg(long, default_value_t = 25)]
    pub order: usize,
    /// Horizon in samples of the decimated rate (1 to 500); lead times k D / rate
    #[arg(long, default_value_t = 7)]
    pub horizon: usize,
    /// Print JSON instead of a table
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: &PredictArgs, m: &clap::ArgMatches) -> Result<()> {
    let (f, r) = (&a.filter, &a.record);
    if !(1..=200).contains(&a.order) {
        bail!("--order {}: must be in [1, 200]", a.order);
    }
    if !(1..=500).contains(&a.horizon) {
        bail!("--horizon {}: must be in [1, 500]", a.horizon);
    }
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
    let data = r.load()?;
    let beats = load_beats(a.beats.as_deref())?;
    let low = data.sample_rate / f.factor as f64;
    let leads: Vec<f64> = (1..=a.horizon).map(|k| k as f64 / low).collect();
    let mode = r.mode();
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
                a.order,
                f.factor,
                &leads,
                mode,
            )?,
        ));
    }
    if a.json {
        let preds: Vec<serde_json::Value> = results
            .iter()
            .map(|(k, e)| {
                serde_json::json!({
                    "predictor": k.name(),
                    "order": if k.has_order() { serde_json::json!(a.order) } else { serde_json::Value::Null },
                    "lead_ms": e.errors.iter().map(|x| x.lead * 1e3).collect::<Vec<_>>(),
                    "rms_mm": e.errors.iter().map(|x| x.rms).collect::<Vec<_>>(),
                    "mean_mm": e.errors.iter().map(|x| x.mean).collect::<Vec<_>>(),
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
            "lambda": f.settings(mode)?.lambda,
            "warmup_s": r.warmup,
            "predictors": preds,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!(
        "{}: {:.0} Hz, predictors at {:.1} Hz (D = {}), {} weights, order {}; error norm, mm (RMS / mean)",
        r.data.display(),
        data.sample_rate,
        low,
        f.factor,
        mode.name(),
        a.order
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
    Ok(())
}
