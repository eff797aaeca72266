//! Offline evaluation of a predictor on a record: the error of the predicted position
//! against the recorded one, per lead time.
//!
//! The metric is the paper's: the Euclidean norm of the 3-D error, in mm, as RMS and
//! mean over every decimated instant after a warm-up. The predictor runs on the
//! decimated signal; its horizon is read back at each lead time (s) by interpolation
//! and compared with the recorded sample at that time (dropouts are skipped).

use crate::heart::HeartData;
use crate::multirate::{Multirate, MultirateSettings};
use crate::predict::Predictor;

/// How weights are obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// One pass, adapting as it goes (what runs in the controller).
    Online,
    /// The paper's Figures 5 to 7: fit once over the whole record (give the predictor
    /// lambda = 1 for least squares), then predict the record again with frozen weights.
    Batch,
    /// The learning literature's protocol: adapt on line over the first fraction
    /// [`EvalSpec::split`] of the record, then freeze the weights and score the rest
    /// only (the window keeps moving; nothing adapts on the scored part).
    Split,
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Mode::Online => "online",
            Mode::Batch => "batch",
            Mode::Split => "split",
        }
    }
}

/// What to evaluate.
#[derive(Debug, Clone)]
pub struct EvalSpec {
    /// Lead times, s (> 0).
    pub leads: Vec<f64>,
    /// Initial stretch excluded from the statistics, s. Default 5.
    pub warmup: f64,
    pub multirate: MultirateSettings,
    pub mode: Mode,
    /// [`Mode::Split`]: the fraction of the record adapted on, (0, 1). Default 0.8.
    pub split: f64,
    /// The controller's skill watch (see [`crate::skill`]) over this many seconds:
    /// while the predictor does worse than holding the last sample over the leads
    /// scored, the prediction is the held sample, as the controller's reference is.
    /// None: the predictor as it is. Default Some(2 s), the controller's `fallback_s`.
    pub watch: Option<f64>,
}

impl EvalSpec {
    /// On line at `leads` after a `warmup`, with `multirate`.
    pub fn online(leads: Vec<f64>, warmup: f64, multirate: MultirateSettings) -> Self {
        EvalSpec {
            leads,
            warmup,
            multirate,
            mode: Mode::Online,
            split: 0.8,
            watch: Some(crate::controller::ControllerSettings::default().fallback_s),
        }
    }
}

/// Error at one lead time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeadError {
    /// s
    pub lead: f64,
    /// RMS of |e|, mm.
    pub rms: f64,
    /// Mean of |e|, mm.
    pub mean: f64,
    /// RMS of each axis' error, mm.
    pub axes: [f64; 3],
    /// Number of predictions compared.
    pub count: usize,
}

/// The result for one predictor.
#[derive(Debug, Clone)]
pub struct Evaluation {
    pub name: String,
    pub mode: Mode,
    pub errors: Vec<LeadError>,
    /// The fraction of the scored instants the skill watch held the last sample
    /// instead ([`EvalSpec::watch`]); 0 without a watch.
    pub fallback: f64,
}

impl Evaluation {
    pub fn at(&self, lead: f64) -> Option<&LeadError> {
        self.errors.iter().find(|e| (e.lead - lead).abs() < 1e-9)
    }
}

/// One pass over the record; statistics when `score`, from sample `from` on (where
/// the weights freeze when `freeze_at_start`).
fn pass(
    data: &HeartData,
    m: &mut Multirate,
    spec: &EvalSpec,
    score: bool,
    from: usize,
    freeze_at_start: bool,
) -> (Vec<LeadError>, f64) {
    let fs = data.sample_rate;
    let n = data.len();
    let offsets: Vec<usize> = spec
        .leads
        .iter()
        .map(|l| (l * fs).round() as usize)
        .collect();
    let mut sq = vec![0.0; spec.leads.len()];
    let mut sq_axes = vec![[0.0; 3]; spec.leads.len()];
    let mut abs = vec![0.0; spec.leads.len()];
    let mut count = vec![0usize; spec.leads.len()];
    let mut out = vec![[0.0; 3]; spec.leads.len()];
    let warm = ((spec.warmup * fs) as usize).max(from);
    if let Some(s) = spec.watch {
        let horizon = spec.leads.iter().copied().fold(0.0, f64::max);
        m.watch_skill(s, horizon);
    }
    let mut held: Option<[f64; 3]> = None;
    let (mut scored, mut fell_back) = (0usize, 0usize);
    for i in 0..n {
        if freeze_at_start && i == from {
            m.inner.freeze(true);
        }
        if data.p[i][0].is_finite() {
            held = Some(data.p[i]);
        }
        if !m.observe_with(data.t[i], data.p[i], data.channels_of(i)) || !score || i < warm {
            continue;
        }
        if !m.horizon_at(&spec.leads, &mut out) {
            continue;
        }
        scored += 1;
        if let (Some(h), true) = (held, m.skill().is_some_and(|s| s.fallback)) {
            fell_back += 1;
            out.iter_mut().for_each(|o| *o = h);
        }
        for (k, o) in out.iter().enumerate() {
            let j = i + offsets[k];
            if j >= n {
                continue;
            }
            let y = data.p[j];
            if y[0].is_nan() {
                continue;
            }
            let e2: f64 = (0..3).map(|a| (o[a] - y[a]).powi(2)).sum();
            for a in 0..3 {
                sq_axes[k][a] += (o[a] - y[a]).powi(2);
            }
            sq[k] += e2;
            abs[k] += e2.sqrt();
            count[k] += 1;
        }
    }
    let errors = spec
        .leads
        .iter()
        .enumerate()
        .map(|(k, &lead)| LeadError {
            lead,
            rms: (sq[k] / count[k].max(1) as f64).sqrt(),
            mean: abs[k] / count[k].max(1) as f64,
            axes: sq_axes[k].map(|v| (v / count[k].max(1) as f64).sqrt()),
            count: count[k],
        })
        .collect();
    (errors, fell_back as f64 / scored.max(1) as f64)
}

/// Evaluate the predictor `make(low_rate)` on `data`.
pub fn evaluate(
    data: &HeartData,
    make: &dyn Fn(f64) -> Box<dyn Predictor>,
    spec: &EvalSpec,
) -> Evaluation {
    let low_rate = data.sample_rate / spec.multirate.factor as f64;
    let mut m = Multirate::new(make(low_rate), data.sample_rate, &spec.multirate);
    let name = m.inner.name();
    let (errors, fallback) = match spec.mode {
        Mode::Online => pass(data, &mut m, spec, true, 0, false),
        Mode::Split => {
            let from = ((spec.split.clamp(0.0, 1.0) * data.len() as f64) as usize).min(data.len());
            pass(data, &mut m, spec, true, from, true)
        }
        Mode::Batch => {
            pass(data, &mut m, spec, false, 0, false);
            m.inner.freeze(true);
            let mut again = Multirate::new(make(low_rate), data.sample_rate, &spec.multirate);
            // Same fitted weights, a fresh window: move the fitted predictor over.
            std::mem::swap(&mut again.inner, &mut m.inner);
            pass(data, &mut again, spec, true, 0, false)
        }
    };
    Evaluation {
        name,
        mode: spec.mode,
        errors,
        fallback,
    }
}

/// The error norm (mm) at one lead time at every decimated instant (t in s), on line:
/// for studying how predictors recover after a change.
pub fn error_trace(
    data: &HeartData,
    make: &dyn Fn(f64) -> Box<dyn Predictor>,
    multirate: &MultirateSettings,
    lead: f64,
) -> Vec<(f64, f64)> {
    let fs = data.sample_rate;
    let mut m = Multirate::new(make(fs / multirate.factor as f64), fs, multirate);
    let off = (lead * fs).round() as usize;
    let mut out = [[0.0; 3]];
    let mut trace = Vec::new();
    for i in 0..data.len() {
        if !m.observe(data.t[i], data.p[i]) || i + off >= data.len() {
            continue;
        }
        let y = data.p[i + off];
        if y[0].is_nan() {
            continue;
        }
        if !m.horizon_at(&[lead], &mut out) {
            continue;
        }
        let e: f64 = (0..3)
            .map(|a| (out[0][a] - y[a]).powi(2))
            .sum::<f64>()
            .sqrt();
        trace.push((data.t[i], e));
    }
    trace
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::heart::generate::{generate, HeartParams};
    use crate::predict::{LastValue, RlsPredictor, Structure};
    use crate::rls::RlsSettings;

    #[test]
    fn rls_beats_holding_the_last_value_and_error_grows_with_lead() {
        let g = generate(&HeartParams {
            duration: 20.0,
            ..Default::default()
        })
        .unwrap();
        let spec = EvalSpec {
            watch: None,
            ..EvalSpec::online(
                vec![0.0075, 0.0225, 0.0525],
                5.0,
                MultirateSettings::default(),
            )
        };
        let rls = evaluate(
            &g.data,
            &|_| {
                Box::new(RlsPredictor::new(
                    Structure::Correlated,
                    25,
                    RlsSettings::default(),
                ))
            },
            &spec,
        );
        let hold = evaluate(&g.data, &|_| Box::new(LastValue::default()), &spec);
        for (r, h) in rls.errors.iter().zip(&hold.errors) {
            assert!(
                r.rms < 0.5 * h.rms,
                "lead {}: rls {} vs hold {}",
                r.lead,
                r.rms,
                h.rms
            );
            assert!(r.count > 1900);
        }
        assert!(rls.errors[0].rms < rls.errors[1].rms && rls.errors[1].rms < rls.errors[2].rms);
    }

    #[test]
    fn change_detection_shortens_recovery_after_a_rate_step() {
        use crate::heart::generate::RateChange;
        use crate::predict::Kind;
        let g = generate(&HeartParams {
            duration: 40.0,
            rate_changes: vec![RateChange::Step {
                at: 20.0,
                bpm: 90.0,
            }],
            ..Default::default()
        })
        .unwrap();
        let ms = MultirateSettings::default();
        // The defaults in physical units: 33 taps over 1 s, a memory of 20 s.
        let rms = |k: Kind, a: f64, b: f64| {
            let tr = error_trace(
                &g.data,
                &|r| {
                    let shape = crate::predict::Shape::new(1.0, 33, r).unwrap();
                    let s = RlsSettings {
                        lambda: crate::predict::shape::lambda_for(20.0, r),
                        ..RlsSettings::default()
                    };
                    k.make(shape, s, r)
                },
                &ms,
                0.0525,
            );
            let v: Vec<f64> = tr
                .iter()
                .filter(|p| p.0 >= a && p.0 < b)
                .map(|p| p.1)
                .collect();
            (v.iter().map(|e| e * e).sum::<f64>() / v.len() as f64).sqrt()
        };
        let (plain, adaptive) = (
            rms(Kind::RlsCorrelated, 20.5, 26.0),
            rms(Kind::RlsAdaptive, 20.5, 26.0),
        );
        assert!(
            adaptive < 0.95 * plain,
            "after the step: adaptive {adaptive} vs plain {plain}"
        );
        // And it costs nothing before the step.
        let (p0, a0) = (
            rms(Kind::RlsCorrelated, 10.0, 20.0),
            rms(Kind::RlsAdaptive, 10.0, 20.0),
        );
        assert!(a0 < 1.05 * p0, "before: {a0} vs {p0}");
    }
}
