//! `armc predict`: evaluate predictors on records as users have them, every tracked
//! point in turn if asked: the error per lead time beside holding the last sample and
//! the floor the record's own noise sets, one table per record and point and a pooled
//! one, the best and the default marked.

mod args;
mod table;

pub use args::*;

use anyhow::{bail, Context as _, Result};
use predictor::eval::{Evaluation, Mode};
use predictor::heart::stats;
use predictor::predict::concurrent::{evaluate_concurrent, ConcurrentEstimator};
use predictor::predict::{shape, Kind};
use predictor::rls::RlsSettings;
use std::path::PathBuf;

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
    /// Predictors, comma separated (default: the default predictor first, the paper's VARs, the VAR over the record's further points, the baselines); known: rls-bank, rls-correlated, rls-independent, rls-varx, rls-gated, rls-adaptive, krls, fourier-ekf, nlms, previous-cycle, last-value
    #[arg(long)]
    pub predictor: Option<String>,
    /// Lead times in samples of the predictors' rate, 1 to K (1 to 500; default: every sample up to 120 ms, at least one)
    #[arg(long, conflicts_with = "lead_ms")]
    pub horizon: Option<usize>,
    /// Lead times, ms, comma separated (each scored at the record's sample nearest it)
    #[arg(long, value_delimiter = ',', value_name = "MS")]
    pub lead_ms: Vec<f64>,
    /// Compare with holding the last sample as the controller does (its skill watch):
    /// a predictor worse than holding holds the last sample instead; `--no-watch` scores the predictors as they are
    #[arg(long)]
    pub no_watch: bool,
    /// Also score the published spatio-temporal protocol: the POI one sample ahead from the record's further channels measured at that instant and every channel's past (an estimate from neighbours, not a forecast; needs further channels and --factor 1)
    #[arg(long)]
    pub given_channels: bool,
    /// Every column: RMS and mean per lead, the error per axis, every lead
    #[arg(long)]
    pub wide: bool,
    /// Print JSON instead of tables
    #[arg(long)]
    pub json: bool,
}

/// Lead times of the default: every predictor sample up to this, s (at least one).
pub const DEFAULT_LEADS_UP_TO: f64 = 0.120;

/// One record and point, scored.
pub struct Scored {
    pub case: Case,
    pub factor: usize,
    pub predictor_rate: f64,
    pub noise_sd: Option<[f64; 3]>,
    pub heart_bpm: Option<f64>,
    pub results: Vec<(Kind, Evaluation)>,
    /// The published protocol's figure (RMS, per axis, count), with `--given-channels`.
    pub given: Option<(f64, [f64; 3], usize)>,
}

impl Scored {
    /// The RMS errors of `kind` per lead, if it was run.
    pub fn rms(&self, kind: Kind) -> Option<Vec<f64>> {
        self.results
            .iter()
            .find(|(k, _)| *k == kind)
            .map(|(_, e)| e.errors.iter().map(|x| x.rms).collect())
    }
}

/// The kinds of `--predictor`, or the default list.
fn kinds_of(a: &PredictArgs) -> Result<Vec<Kind>> {
    match &a.predictor {
        None => Ok(Kind::COMPARED.to_vec()),
        Some(list) => list
            .split(',')
            .map(|s| Kind::parse(s.trim()))
            .collect::<Result<_, _>>()
            .map_err(anyhow::Error::msg)
            .context("--predictor"),
    }
}

/// The lead times (s) scored on a record at `fs` Hz with predictors at `low` Hz: each
/// on the record's sample grid, where the recorded future is.
fn leads_for(a: &PredictArgs, fs: f64, low: f64) -> Vec<f64> {
    let raw: Vec<f64> = if !a.lead_ms.is_empty() {
        a.lead_ms.iter().map(|ms| ms * 1e-3).collect()
    } else {
        let k = a
            .horizon
            .unwrap_or(((DEFAULT_LEADS_UP_TO * low + 1e-9).floor() as usize).max(1));
        (1..=k).map(|i| i as f64 / low).collect()
    };
    raw.iter()
        .map(|l| ((l * fs).round().max(1.0)) / fs)
        .collect()
}

pub fn run(a: &PredictArgs, m: &clap::ArgMatches) -> Result<()> {
    let f = &a.filter;
    if let Some(h) = a.horizon {
        if !(1..=500).contains(&h) {
            bail!("--horizon {h}: must be in [1, 500]");
        }
    }
    for &ms in &a.lead_ms {
        crate::figures::check_lead_ms(ms)?;
    }
    if let Some(d) = f.factor {
        f.multirate(d)?;
    }
    a.detect.validate()?;
    let kinds = kinds_of(a)?;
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
            &["order", "history"],
            "acts on the RLS and NLMS predictors only, none in --predictor",
        )?;
    }
    if !kinds.iter().any(|k| k.has_history()) {
        refuse_given(
            m,
            &["history"],
            "acts on the RLS predictors with an order only (nlms takes its --order latest samples), none in --predictor",
        )?;
    }
    if !kinds.iter().any(|k| k.has_forgetting()) {
        refuse_given(
            m,
            &["memory", "lambda", "delta", "form"],
            "acts on the RLS predictors that take it only (not nlms, rls-bank, krls), none in --predictor",
        )?;
    }
    let beats = load_beats(a.beats.as_deref())?;
    if beats.is_some() && a.record.data.len() > 1 {
        bail!("--beats: the beat marks of one record; --data names several");
    }
    let cases = a.record.cases()?;
    if args::given(m, "aa_taps")
        && cases
            .iter()
            .all(|c| a.filter.factor_for(c.data.sample_rate) == 1)
    {
        bail!(
            "--aa-taps: every record is predicted at its own rate (D = 1), so there is no \
             anti-aliasing filter to size (--factor D > 1 decimates)"
        );
    }
    let mut scored = Vec::new();
    for case in cases {
        scored.push(score(a, &kinds, beats.as_deref(), case)?);
    }
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&table::json(a, &scored))?
        );
        return Ok(());
    }
    print!("{}", table::text(a, &scored));
    Ok(())
}

/// Every predictor on one record and point.
fn score(a: &PredictArgs, kinds: &[Kind], beats: Option<&[f64]>, case: Case) -> Result<Scored> {
    let (f, r) = (&a.filter, &a.record);
    let data = &case.data;
    for n in &case.notes {
        eprintln!("{}: {n}", case.file.display());
    }
    // The predictors that regress on further channels hold (3 + N) x taps regressors
    // per filter: as many channels as the controller FMU takes, no more (5000 columns
    // asked for 109 GB and aborted).
    let max = predictor::controller::MAX_AUX_CHANNELS;
    if data.channel_count() > max {
        bail!(
            "{}: {} further channels; the predictors take at most {max} (the controller \
             FMU's aux inputs): cut the columns to those to regress on",
            case.file.display(),
            data.channel_count()
        );
    }
    let factor = f.factor_for(data.sample_rate);
    f.multirate(factor)?;
    let low = data.sample_rate / factor as f64;
    let heart_bpm = stats::heart_rate_bpm(data);
    if let Some(bpm) = heart_bpm {
        if low < 4.0 * bpm / 60.0 {
            eprintln!(
                "warning: {}: the predictors run at {low:.3} Hz (D = {factor}), under four \
                 times the heart rate ({bpm:.0} bpm, {:.2} Hz): a beat is too few samples \
                 to predict from (a smaller --factor)",
                case.label(),
                bpm / 60.0
            );
        }
    }
    let leads = leads_for(a, data.sample_rate, low);
    let mode = r.mode();
    let shape = f.shape(low)?;
    let given = if a.given_channels {
        if factor != 1 || data.channel_count() == 0 {
            bail!(
                "--given-channels: needs a record with further channels at --factor 1 ({} has {} at D = {factor})",
                case.label(),
                data.channel_count(),
            );
        }
        if mode == Mode::Batch {
            bail!("--given-channels: on line or with --split, not --batch");
        }
        let settings = f.settings(mode, low)?;
        let s = RlsSettings {
            delta: settings.delta * predictor::predict::varx::VARX_DELTA_FACTOR,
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
        Some(evaluate_concurrent(data, &mut est, from, freeze))
    } else {
        None
    };
    let mut results = Vec::new();
    for k in kinds {
        let e = evaluate_kind(
            f,
            &a.detect,
            r,
            beats,
            data,
            *k,
            Some(shape),
            factor,
            &leads,
            mode,
            // Holding is what the watch compares with: nothing to watch.
            !a.no_watch && *k != Kind::LastValue,
        )?;
        // A score of nothing is not a score of 0 mm: every lead must have samples.
        if let Some(x) = e.errors.iter().find(|x| x.count == 0) {
            bail!(
                "{}: nothing to score for {} at {:.1} ms (after the warm-up and --split no \
                 sample of the POI is there to compare: dropouts, a record too short for \
                 --factor {factor}, or a split at its end)",
                case.label(),
                k.name(),
                x.lead * 1e3,
            );
        }
        results.push((*k, e));
    }
    let _ = shape::memory_of;
    Ok(Scored {
        noise_sd: stats::noise_sd(data),
        heart_bpm,
        case,
        factor,
        predictor_rate: low,
        results,
        given,
    })
}
