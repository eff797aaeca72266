//! Every predictor by name, and as one serializable value.

use super::bank::BankPredictor;
use super::baselines::{LastValue, Nlms, PreviousCycle};
use super::fourier::{FourierEkf, FourierSettings};
use super::krls::{KrlsPredictor, KrlsSettings};
use super::shape::Shape;
use super::var::{Adaptation, RlsPredictor, Structure};
use super::varx::VarxPredictor;
use super::Predictor;
use crate::rls::{Form, RlsSettings};

/// The NLMS step (normalized, so independent of the signal's scale): 0.05, chosen on
/// both records (default record at 52.5 ms 1.90 mm against holding's 2.11; phantom at
/// 40 ms 0.59 against 1.19); 0.5 lost to holding on both.
pub const NLMS_STEP: f64 = 0.05;

/// Sectors of `rls-gated`'s cycle gate: 8, chosen on both records. RMS mm for 1 (=
/// `rls-varx`) / 4 / 8 / 12 sectors: phantom on line at 40 ms over its four points
/// 0.211 / 0.196 / 0.193 / 0.191; default record at 52.5 ms 0.340 / 0.271 / 0.274 /
/// 0.264; default record in the loop 0.344 / 0.322 / 0.319 (12: not run). Each sector
/// adds a filter's memory and 4 or more cost a second filter update a sample.
pub const GATED_BINS: usize = 8;

/// The choices only some kinds take.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Extras {
    /// Further channels of the record (rls-bank, rls-varx, rls-gated, krls). Default 0.
    pub channels: usize,
    /// Whether the further channels are points (x, y, z each, in order), where the
    /// caller knows their names (`predict`); None (the controller FMU, which gets a
    /// count): points when there are three or more and their count is a multiple of
    /// three. What rls-bank takes the centroid of. Default None.
    pub points: Option<bool>,
    /// NLMS's normalized step, (0, 2). Default [`NLMS_STEP`].
    pub nlms_step: f64,
}

impl Default for Extras {
    fn default() -> Self {
        Extras {
            channels: 0,
            nlms_step: NLMS_STEP,
            points: None,
        }
    }
}

/// Any predictor of this module as one serializable value: what an FMU keeps in its
/// state (a boxed trait object could not be saved and restored).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub enum AnyPredictor {
    Rls(RlsPredictor),
    LastValue(LastValue),
    Nlms(Nlms),
    PreviousCycle(PreviousCycle),
    Fourier(FourierEkf),
    Varx(VarxPredictor),
    Krls(KrlsPredictor),
    Bank(BankPredictor),
}

impl AnyPredictor {
    fn inner(&mut self) -> &mut dyn Predictor {
        match self {
            AnyPredictor::Rls(p) => p,
            AnyPredictor::LastValue(p) => p,
            AnyPredictor::Nlms(p) => p,
            AnyPredictor::PreviousCycle(p) => p,
            AnyPredictor::Fourier(p) => p,
            AnyPredictor::Varx(p) => p,
            AnyPredictor::Krls(p) => p,
            AnyPredictor::Bank(p) => p,
        }
    }
}

impl Predictor for AnyPredictor {
    fn name(&self) -> String {
        match self {
            AnyPredictor::Rls(p) => p.name(),
            AnyPredictor::LastValue(p) => p.name(),
            AnyPredictor::Nlms(p) => p.name(),
            AnyPredictor::PreviousCycle(p) => p.name(),
            AnyPredictor::Fourier(p) => p.name(),
            AnyPredictor::Varx(p) => p.name(),
            AnyPredictor::Krls(p) => p.name(),
            AnyPredictor::Bank(p) => p.name(),
        }
    }
    fn observe(&mut self, y: Option<[f64; 3]>) {
        self.inner().observe(y)
    }
    fn observe_aux(&mut self, y: Option<[f64; 3]>, aux: &[f64]) {
        self.inner().observe_aux(y, aux)
    }
    fn aux_channels(&self) -> usize {
        match self {
            AnyPredictor::Varx(p) => p.aux_channels(),
            AnyPredictor::Krls(p) => p.aux_channels(),
            AnyPredictor::Bank(p) => p.aux_channels(),
            _ => 0,
        }
    }
    fn predict(&mut self, out: &mut [[f64; 3]]) {
        self.inner().predict(out)
    }
    fn freeze(&mut self, frozen: bool) {
        self.inner().freeze(frozen)
    }
    fn check_restored(&self) -> Result<(), String> {
        match self {
            AnyPredictor::Rls(p) => p.check_restored(),
            AnyPredictor::LastValue(p) => p.check_restored(),
            AnyPredictor::Nlms(p) => p.check_restored(),
            AnyPredictor::PreviousCycle(p) => p.check_restored(),
            AnyPredictor::Fourier(p) => p.check_restored(),
            AnyPredictor::Varx(p) => p.check_restored(),
            AnyPredictor::Krls(p) => p.check_restored(),
            AnyPredictor::Bank(p) => p.check_restored(),
        }
    }
}

impl Predictor for Box<dyn Predictor> {
    fn name(&self) -> String {
        (**self).name()
    }
    fn observe(&mut self, y: Option<[f64; 3]>) {
        (**self).observe(y)
    }
    fn observe_aux(&mut self, y: Option<[f64; 3]>, aux: &[f64]) {
        (**self).observe_aux(y, aux)
    }
    fn aux_channels(&self) -> usize {
        (**self).aux_channels()
    }
    fn predict(&mut self, out: &mut [[f64; 3]]) {
        (**self).predict(out)
    }
    fn freeze(&mut self, frozen: bool) {
        (**self).freeze(frozen)
    }
}

/// The predictors by name, for the command line and the controller's parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Kind {
    RlsCorrelated,
    /// The correlated RLS with change detection and variable forgetting.
    RlsAdaptive,
    RlsIndependent,
    LastValue,
    Nlms,
    PreviousCycle,
    /// Adaptive Fourier series, phases and frequencies tracked by an EKF.
    FourierEkf,
    /// The correlated RLS over the POI and the record's further channels (a VARX).
    RlsVarx,
    /// Kernel RLS (nonlinear) over the POI and the record's further channels.
    Krls,
    /// The VARX split by where in the cycle a sample is: one filter per sector.
    RlsGated,
    /// The default: a bank of RLS models blended by their recent error at each lead.
    RlsBank,
}

impl Kind {
    /// The default predictor of every tool and FMU (`predict`'s first row, the
    /// controller FMU's `reference`, `simulate` and `latency`): one name everywhere.
    pub const DEFAULT: Kind = Kind::RlsBank;

    /// What `predict` compares when not told: the default, the paper's two VARs, the
    /// VAR over the record's further channels, and the baselines.
    pub const COMPARED: [Kind; 8] = [
        Kind::DEFAULT,
        Kind::RlsCorrelated,
        Kind::RlsIndependent,
        Kind::RlsVarx,
        Kind::FourierEkf,
        Kind::PreviousCycle,
        Kind::Nlms,
        Kind::LastValue,
    ];

    pub const ALL: [Kind; 11] = [
        Kind::RlsBank,
        Kind::RlsGated,
        Kind::RlsCorrelated,
        Kind::RlsVarx,
        Kind::Krls,
        Kind::RlsAdaptive,
        Kind::RlsIndependent,
        Kind::FourierEkf,
        Kind::Nlms,
        Kind::PreviousCycle,
        Kind::LastValue,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Kind::RlsCorrelated => "rls-correlated",
            Kind::RlsAdaptive => "rls-adaptive",
            Kind::RlsIndependent => "rls-independent",
            Kind::LastValue => "last-value",
            Kind::Nlms => "nlms",
            Kind::PreviousCycle => "previous-cycle",
            Kind::FourierEkf => "fourier-ekf",
            Kind::RlsVarx => "rls-varx",
            Kind::Krls => "krls",
            Kind::RlsGated => "rls-gated",
            Kind::RlsBank => "rls-bank",
        }
    }

    pub fn parse(s: &str) -> Result<Kind, String> {
        Kind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                let names: Vec<_> = Kind::ALL.iter().map(|k| k.name()).collect();
                format!("unknown predictor {s:?}; known: {}", names.join(", "))
            })
    }

    /// A predictor of this kind. `order` is M (the RLS and NLMS memory), `rate` the
    /// sample rate it runs at (Hz).
    pub fn make(
        self,
        order: impl Into<Shape>,
        settings: RlsSettings,
        rate: f64,
    ) -> Box<dyn Predictor> {
        Box::new(self.build(
            order,
            settings,
            Form::Standard,
            Adaptation::at_rate(rate),
            None,
            rate,
        ))
    }

    /// A predictor of this kind with every choice: the RLS form, the change detection of
    /// `rls-adaptive`, and `beats` = (beat onsets in s, time of the first sample) to
    /// synchronize `previous-cycle` by beat marks instead of estimating the period.
    pub fn build(
        self,
        order: impl Into<Shape>,
        settings: RlsSettings,
        form: Form,
        adaptation: Adaptation,
        beats: Option<(&[f64], f64)>,
        rate: f64,
    ) -> AnyPredictor {
        self.build_with_channels(
            order.into(),
            settings,
            form,
            adaptation,
            beats,
            rate,
            Extras::default(),
        )
    }

    /// As [`Kind::build`], with the [`Extras`]: a record's further channels (what
    /// `rls-varx` regresses on; the others ignore them) and the NLMS step. `shape` is
    /// the RLS kinds' taps and span; NLMS takes its taps as a dense order.
    #[allow(clippy::too_many_arguments)]
    pub fn build_with_channels(
        self,
        shape: Shape,
        settings: RlsSettings,
        form: Form,
        adaptation: Adaptation,
        beats: Option<(&[f64], f64)>,
        rate: f64,
        extras: Extras,
    ) -> AnyPredictor {
        let channels = extras.channels;
        let order = shape.taps;
        let rls = |s| AnyPredictor::Rls(RlsPredictor::with_lags(s, shape.lags(), settings, form));
        match self {
            Kind::RlsCorrelated => rls(Structure::Correlated),
            Kind::RlsAdaptive => AnyPredictor::Rls(
                RlsPredictor::with_lags(Structure::Correlated, shape.lags(), settings, form)
                    .with_adaptation(adaptation, settings),
            ),
            Kind::RlsIndependent => rls(Structure::Independent),
            Kind::LastValue => AnyPredictor::LastValue(LastValue::default()),
            Kind::Nlms => AnyPredictor::Nlms(Nlms::new(order, extras.nlms_step)),
            Kind::PreviousCycle => AnyPredictor::PreviousCycle(match beats {
                Some((b, t0)) => PreviousCycle::with_beats(rate, b.to_vec(), t0),
                None => PreviousCycle::new(rate),
            }),
            Kind::FourierEkf => {
                AnyPredictor::Fourier(FourierEkf::new(rate, FourierSettings::default()))
            }
            Kind::RlsVarx => {
                let s = RlsSettings {
                    delta: settings.delta * super::varx::VARX_DELTA_FACTOR,
                    ..settings
                };
                AnyPredictor::Varx(VarxPredictor::with_lags(channels, shape.lags(), s, form))
            }
            Kind::Krls => {
                AnyPredictor::Krls(KrlsPredictor::new(channels, rate, KrlsSettings::default()))
            }
            Kind::RlsGated => {
                // With further channels the VARX's stronger prior (its 4x as many
                // weights, now split over the sectors, want it: phantom 0.193 against
                // 0.234 mm with delta alone); on the POI alone delta as given (default
                // record in the loop 0.319 against 0.328).
                let factor = if channels > 0 {
                    super::varx::VARX_DELTA_FACTOR
                } else {
                    1.0
                };
                let s = RlsSettings {
                    delta: settings.delta * factor,
                    ..settings
                };
                AnyPredictor::Varx(
                    VarxPredictor::with_lags(channels, shape.lags(), s, form)
                        .gated(GATED_BINS, rate, s, form),
                )
            }
            Kind::RlsBank => {
                let c = extras.channels;
                let points = if c >= 3 && c % 3 == 0 && extras.points.unwrap_or(true) {
                    c / 3
                } else {
                    0
                };
                AnyPredictor::Bank(BankPredictor::new(rate, points))
            }
        }
    }

    /// Whether the kind's order matters.
    pub fn has_order(self) -> bool {
        matches!(
            self,
            Kind::RlsCorrelated
                | Kind::RlsAdaptive
                | Kind::RlsIndependent
                | Kind::Nlms
                | Kind::RlsVarx
                | Kind::RlsGated
        )
    }

    /// Whether `history` (the span the taps are spread over) acts on it: the RLS
    /// predictors with an order; NLMS regresses on its M latest samples, dense.
    pub fn has_history(self) -> bool {
        self.has_order() && self != Kind::Nlms
    }

    /// Whether the forgetting and the prior (memory or lambda, delta, the RLS form)
    /// act on it: the RLS predictors that take the settings; not NLMS (no covariance),
    /// nor rls-bank and krls (their own, fixed).
    pub fn has_forgetting(self) -> bool {
        self.has_order() && self != Kind::Nlms
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_saved_predictor_continues_bit_for_bit() {
        let f = |k: usize| [(0.1 * k as f64).sin(), (0.03 * k as f64).cos(), 0.2];
        for kind in Kind::ALL {
            let mut p = kind.build(
                6,
                RlsSettings::default(),
                Form::Standard,
                Adaptation::default(),
                None,
                133.0,
            );
            for k in 0..500 {
                p.observe(Some(f(k)));
            }
            let bytes = postcard::to_stdvec(&p).unwrap();
            let mut q: AnyPredictor = postcard::from_bytes(&bytes).unwrap();
            for k in 500..600 {
                p.observe(Some(f(k)));
                q.observe(Some(f(k)));
            }
            let (mut a, mut b) = (vec![[0.0; 3]; 7], vec![[0.0; 3]; 7]);
            p.predict(&mut a);
            q.predict(&mut b);
            assert_eq!(a, b, "{}", kind.name());
        }
    }
}
