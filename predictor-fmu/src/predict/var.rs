//! The RLS VAR predictor of the paper (eq. 1 to 7): correlated (one VAR model with
//! 3x3 weight matrices) or independent (three scalar AR models), on either RLS form,
//! with change detection and variable forgetting for `rls-adaptive`.

use super::Predictor;
use crate::horizon::{iterate, Lags, VarModel, Window};
use crate::rls::{Filter, Form, RlsSettings};

/// How the three axes are modelled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Structure {
    /// One VAR model with 3x3 weight matrices: one 3M x 3M inverse correlation matrix.
    Correlated,
    /// Three scalar AR models of order M.
    Independent,
}

impl Structure {
    /// Multiplications per update, relative: the paper's "complexity" is 3M for a
    /// correlated and M for an independent predictor of order M.
    pub fn complexity(self, order: usize) -> usize {
        match self {
            Structure::Correlated => 3 * order,
            Structure::Independent => order,
        }
    }
}

/// Change detection on the innovation, for adapting faster after the heart changes
/// (the paper's open question): when the short-term mean of the error power of the
/// `lead`-step forecast exceeds `ratio` times its long-term mean, the forgetting factor drops to
/// `boost_lambda` for `boost` samples, so the covariance re-inflates and old data is
/// forgotten quickly; then it returns to the nominal lambda.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Adaptation {
    /// Trigger ratio short / long error power. Default 1.5.
    pub ratio: f64,
    /// Time constants of the two error-power averages, in samples. Defaults: 1 s and
    /// 10 s at the predictor's rate (long enough that one premature beat does not fire).
    pub short: f64,
    pub long: f64,
    /// Forgetting factor while boosted. Default 0.99.
    pub boost_lambda: f64,
    /// Boost length, samples. Default 1 s.
    pub boost: usize,
    /// The error watched is that of the forecast this many samples ahead (the MPC's
    /// horizon, where a change shows first). Default 7.
    pub lead: usize,
}

impl Default for Adaptation {
    fn default() -> Self {
        Adaptation::at_rate(2000.0 / 15.0)
    }
}

impl Adaptation {
    /// The defaults for a predictor running at `rate` Hz: averages over 1 s and 10 s,
    /// trigger at 1.5x, lambda 0.99 for 1 s (chosen with `armc adapt`; see the README).
    pub fn at_rate(rate: f64) -> Self {
        Adaptation {
            ratio: 1.5,
            short: rate,
            long: 10.0 * rate,
            boost_lambda: 0.99,
            boost: rate.round() as usize,
            lead: 7,
        }
    }
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Detector {
    a: Adaptation,
    lambda: f64,
    #[serde(with = "fmu_state::live")]
    short: f64,
    #[serde(with = "fmu_state::live")]
    long: f64,
    #[serde(with = "fmu_state::count")]
    seen: usize,
    #[serde(with = "fmu_state::count")]
    left: usize,
    #[serde(with = "fmu_state::count")]
    triggers: usize,
    /// Forecasts for `lead` samples ahead, oldest first.
    #[serde(with = "fmu_state::grows")]
    pending: std::collections::VecDeque<[f64; 3]>,
}

impl Detector {
    /// Feed the error power; the forgetting factor to use next.
    fn step(&mut self, e2: f64) -> f64 {
        self.seen += 1;
        self.short += (e2 - self.short) / self.a.short;
        let warm = self.seen as f64 > self.a.long;
        if self.left == 0 && warm && self.short > self.a.ratio * self.long {
            self.left = self.a.boost;
            self.triggers += 1;
        }
        // The long average ignores what the detector flagged, so it keeps the norm.
        if self.left == 0 {
            self.long += (e2 - self.long) / self.a.long.min(self.seen as f64);
        }
        if self.left > 0 {
            self.left -= 1;
            self.a.boost_lambda
        } else {
            self.lambda
        }
    }
}

/// The RLS VAR predictor of the paper (eq. 1 to 7).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct RlsPredictor {
    structure: Structure,
    /// The past samples regressed on (dense 1..=M: the paper's).
    lags: Lags,
    window: Window,
    rls: Vec<Filter>,
    #[serde(with = "fmu_state::live")]
    phi: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    err: [f64; 3],
    #[serde(with = "fmu_state::grows")]
    scratch: Vec<[f64; 3]>,
    #[serde(with = "fmu_state::live")]
    frozen: bool,
    detector: Option<Detector>,
    #[serde(with = "fmu_state::grows")]
    lead_buf: Vec<[f64; 3]>,
    /// Coasted (imputed) samples still in the window: the weights adapt only on a
    /// window of real samples, so a dropout's guesses never enter the regression.
    #[serde(default, with = "fmu_state::count")]
    imputed: usize,
    /// Consecutive coasted samples at the newest end of the window (the current gap).
    #[serde(default, with = "fmu_state::count")]
    gap: usize,
}

impl RlsPredictor {
    pub fn new(structure: Structure, order: usize, settings: RlsSettings) -> Self {
        Self::with_form(structure, order, settings, Form::Standard)
    }

    /// The same predictor on the square-root (inverse QR) form of RLS, or the standard.
    pub fn with_form(
        structure: Structure,
        order: usize,
        settings: RlsSettings,
        form: Form,
    ) -> Self {
        Self::with_lags(structure, Lags::dense(order), settings, form)
    }

    /// The predictor over `lags` (its taps; the window keeps their span).
    pub fn with_lags(structure: Structure, lags: Lags, settings: RlsSettings, form: Form) -> Self {
        let taps = lags.taps();
        let span = lags.span();
        let rls = match structure {
            Structure::Correlated => vec![Filter::new(form, 3 * taps, 3, settings)],
            Structure::Independent => (0..3)
                .map(|_| Filter::new(form, taps, 1, settings))
                .collect(),
        };
        RlsPredictor {
            structure,
            lags,
            window: Window::new(span),
            rls,
            phi: vec![0.0; 3 * taps],
            err: [0.0; 3],
            scratch: Vec::with_capacity(span + 4 * taps + 64),
            frozen: false,
            detector: None,
            lead_buf: Vec::new(),
            imputed: 0,
            gap: 0,
        }
    }

    /// Switch on change detection with variable forgetting (see [`Adaptation`]).
    pub fn with_adaptation(mut self, a: Adaptation, settings: RlsSettings) -> Self {
        self.detector = Some(Detector {
            a,
            lambda: settings.lambda,
            short: 0.0,
            long: 0.0,
            seen: 0,
            left: 0,
            triggers: 0,
            pending: std::collections::VecDeque::with_capacity(a.lead + 1),
        });
        self
    }

    /// How often the change detector fired.
    pub fn triggers(&self) -> usize {
        self.detector.as_ref().map_or(0, |d| d.triggers)
    }

    /// The number of taps (the order M when the lags are dense).
    pub fn order(&self) -> usize {
        self.lags.taps()
    }

    /// The oldest sample regressed on, in samples (the history).
    pub fn span(&self) -> usize {
        self.lags.span()
    }

    pub fn lags(&self) -> &Lags {
        &self.lags
    }

    fn model(&self) -> VarModel<'_> {
        match self.structure {
            Structure::Correlated => VarModel::Correlated(self.rls[0].weights()),
            Structure::Independent => VarModel::Independent([
                self.rls[0].weights(),
                self.rls[1].weights(),
                self.rls[2].weights(),
            ]),
        }
    }

    /// The weights as the paper's A_i (3x3, row j output, column c input), one per tap
    /// (tap i at lag `lags()[i]`; i = 1..=M for dense lags).
    pub fn coefficient_matrices(&self) -> Vec<[[f64; 3]; 3]> {
        let m = self.order();
        (0..m)
            .map(|i| {
                let mut a = [[0.0; 3]; 3];
                for (j, row) in a.iter_mut().enumerate() {
                    for (c, v) in row.iter_mut().enumerate() {
                        *v = match self.structure {
                            Structure::Correlated => self.rls[0].weights()[9 * i + 3 * c + j],
                            Structure::Independent if j == c => self.rls[j].weights()[i],
                            Structure::Independent => 0.0,
                        };
                    }
                }
                a
            })
            .collect()
    }

    /// The one-step prediction from the current window.
    fn one_step(&self) -> [f64; 3] {
        let w = self.window.newest_first();
        self.model().one_step(self.lags.as_slice(), |i| w[i - 1])
    }

    /// Adapt the weights to `y` observed after the current window.
    fn adapt(&mut self, y: [f64; 3]) {
        let w = self.window.newest_first();
        let lags = self.lags.as_slice();
        let m = lags.len();
        match self.structure {
            Structure::Correlated => {
                for (i, &l) in lags.iter().enumerate() {
                    self.phi[3 * i..3 * i + 3].copy_from_slice(&w[l - 1]);
                }
                self.rls[0].update(&self.phi, &y, &mut self.err);
            }
            Structure::Independent => {
                for a in 0..3 {
                    for (i, &l) in lags.iter().enumerate() {
                        self.phi[i] = w[l - 1][a];
                    }
                    let (phi, rls) = (&self.phi[..m], &mut self.rls[a]);
                    rls.update(phi, &[y[a]], &mut self.err[a..a + 1]);
                }
            }
        }
    }

    /// Change detection: score `y` against the forecast made `lead` samples ago and set
    /// the forgetting factor for this update.
    fn detect(&mut self, y: &[f64; 3]) {
        let Some(d) = &mut self.detector else { return };
        if d.pending.len() < d.a.lead {
            return;
        }
        let f = d.pending.pop_front().expect("checked non-empty");
        let e2 = (0..3).map(|a| (f[a] - y[a]).powi(2)).sum();
        let lambda = d.step(e2);
        self.rls.iter_mut().for_each(|r| r.set_lambda(lambda));
    }

    /// The first sample after a dropout: the coasted guesses in the window drifted by
    /// r = y - (their forecast of y); spread that correction linearly over the gap (the
    /// guess i of g gets i / (g + 1) of it), so the window the next predictions start
    /// from follows the signal through the gap instead of the model's drift.
    fn close_gap(&mut self, y: &[f64; 3]) {
        let f = self.one_step();
        let r = [0, 1, 2].map(|a| y[a] - f[a]);
        let g = self.gap;
        for idx in 0..g.min(self.span()) {
            let w = (g - idx) as f64 / (g + 1) as f64;
            self.window.correct(idx, r.map(|v| v * w));
        }
        self.gap = 0;
    }

    /// Drop the forecast this sample would have been scored against (a dropout, or a
    /// window that still holds imputed samples), so the queue stays `lead` long.
    fn skip_forecast(&mut self) {
        if let Some(d) = &mut self.detector {
            if d.pending.len() >= d.a.lead {
                d.pending.pop_front();
            }
        }
    }

    /// Remember the forecast for `lead` samples ahead of the newest observation.
    fn forecast(&mut self) {
        let Some(lead) = self.detector.as_ref().map(|d| d.a.lead) else {
            return;
        };
        if !self.window.is_full() {
            return;
        }
        let mut h = std::mem::take(&mut self.lead_buf);
        h.resize(lead, [0.0; 3]);
        let mut scratch = std::mem::take(&mut self.scratch);
        iterate(
            self.model(),
            self.lags.as_slice(),
            self.window.newest_first(),
            &mut h,
            &mut scratch,
        );
        self.scratch = scratch;
        if let Some(d) = &mut self.detector {
            d.pending.push_back(h[lead - 1]);
        }
        self.lead_buf = h;
    }
}

impl Predictor for RlsPredictor {
    fn name(&self) -> String {
        let taps = if self.lags.is_dense() {
            self.order().to_string()
        } else {
            format!("{}of{}", self.order(), self.span())
        };
        let base = match self.structure {
            Structure::Correlated => format!("rls-correlated-{taps}"),
            Structure::Independent => format!("rls-independent-{taps}"),
        };
        if self.detector.is_some() {
            base + "-adaptive"
        } else {
            base
        }
    }

    fn observe(&mut self, y: Option<[f64; 3]>) {
        let y = match y {
            Some(y) => {
                if self.gap > 0 && self.window.is_full() {
                    self.close_gap(&y);
                }
                if self.window.is_full() && !self.frozen {
                    if self.imputed == 0 {
                        self.detect(&y);
                        self.adapt(y);
                    } else {
                        self.skip_forecast();
                    }
                }
                self.imputed = self.imputed.saturating_sub(1);
                y
            }
            // Dropout: coast on the model, do not adapt to our own guess; the forecast
            // this sample would have been scored against is dropped with it, so the
            // detector's queue stays `lead` long.
            None if self.window.is_full() => {
                self.skip_forecast();
                self.imputed = self.span();
                self.gap += 1;
                self.one_step()
            }
            None => match self.window.newest() {
                Some(last) => last,
                None => return,
            },
        };
        self.window.push(y);
        if !self.frozen {
            self.forecast();
        }
    }

    fn predict(&mut self, out: &mut [[f64; 3]]) {
        if !self.window.is_full() {
            let last = self.window.newest().unwrap_or([0.0; 3]);
            out.iter_mut().for_each(|o| *o = last);
            return;
        }
        let mut scratch = std::mem::take(&mut self.scratch);
        iterate(
            self.model(),
            self.lags.as_slice(),
            self.window.newest_first(),
            out,
            &mut scratch,
        );
        self.scratch = scratch;
    }

    fn freeze(&mut self, frozen: bool) {
        self.frozen = frozen;
    }

    fn check_restored(&self) -> Result<(), String> {
        self.window.check_restored()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    /// A stable VAR(2) with cross-coupling, driven by seeded white noise.
    fn var2(n: usize, cross: bool) -> (Vec<[f64; 3]>, [[[f64; 3]; 3]; 2]) {
        let c = if cross { 0.2 } else { 0.0 };
        let a1 = [[1.2, c, 0.0], [0.0, 1.1, c], [c, 0.0, 0.9]];
        let a2 = [[-0.5, 0.0, 0.0], [0.0, -0.4, 0.0], [0.0, 0.0, -0.3]];
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let nd = Normal::new(0.0, 1.0).unwrap();
        let mut y = vec![[0.0; 3]; 2];
        for k in 2..n {
            let mut v = [0.0; 3];
            for j in 0..3 {
                for c in 0..3 {
                    v[j] += a1[j][c] * y[k - 1][c] + a2[j][c] * y[k - 2][c];
                }
                v[j] += nd.sample(&mut rng);
            }
            y.push(v);
        }
        (y, [a1, a2])
    }

    fn settings() -> RlsSettings {
        RlsSettings {
            lambda: 1.0,
            delta: 1e-3,
            max_trace_factor: 1.0,
        }
    }

    #[test]
    fn recovers_the_coefficients_of_a_known_var_process() {
        let (y, a) = var2(20_000, true);
        let mut p = RlsPredictor::new(Structure::Correlated, 2, settings());
        for s in &y {
            p.observe(Some(*s));
        }
        let est = p.coefficient_matrices();
        for i in 0..2 {
            for j in 0..3 {
                for c in 0..3 {
                    assert!(
                        (est[i][j][c] - a[i][j][c]).abs() < 0.03,
                        "A{}[{j}][{c}] = {}",
                        i + 1,
                        est[i][j][c]
                    );
                }
            }
        }
    }

    #[test]
    fn correlated_equals_independent_without_cross_terms() {
        // With uncorrelated axes and no cross-coupling the correlated filter's cross
        // weights go to zero and both predict alike.
        let (y, _) = var2(20_000, false);
        let mut c = RlsPredictor::new(Structure::Correlated, 2, settings());
        let mut i = RlsPredictor::new(Structure::Independent, 2, settings());
        for s in &y {
            c.observe(Some(*s));
            i.observe(Some(*s));
        }
        let (ac, ai) = (c.coefficient_matrices(), i.coefficient_matrices());
        for k in 0..2 {
            for j in 0..3 {
                for m in 0..3 {
                    assert!((ac[k][j][m] - ai[k][j][m]).abs() < 0.02);
                }
            }
        }
        let (mut hc, mut hi) = (vec![[0.0; 3]; 5], vec![[0.0; 3]; 5]);
        c.predict(&mut hc);
        i.predict(&mut hi);
        for (a, b) in hc.iter().zip(&hi) {
            for j in 0..3 {
                assert!((a[j] - b[j]).abs() < 0.1, "{a:?} {b:?}");
            }
        }
    }

    #[test]
    fn independent_is_exactly_three_scalar_filters() {
        // Same arithmetic as a correlated filter on one axis with the others zero.
        let (y, _) = var2(500, true);
        let mut ind = RlsPredictor::new(Structure::Independent, 3, RlsSettings::default());
        let mut single = RlsPredictor::new(Structure::Independent, 3, RlsSettings::default());
        for s in &y {
            ind.observe(Some(*s));
            single.observe(Some([s[0], 0.0, 0.0]));
        }
        assert_eq!(
            ind.coefficient_matrices()[1][0][0],
            single.coefficient_matrices()[1][0][0]
        );
    }

    #[test]
    fn dropouts_coast_on_the_model() {
        let f = |k: usize| [(0.1 * k as f64).sin(), (0.07 * k as f64).cos(), 0.0];
        let mut p = RlsPredictor::new(Structure::Correlated, 4, settings());
        for k in 0..2000 {
            p.observe(Some(f(k)));
        }
        for k in 2000..2010 {
            p.observe(None);
            let _ = k;
        }
        // A pure sinusoid is predicted exactly by an AR(2): coasting follows it.
        let mut h = vec![[0.0; 3]; 1];
        p.predict(&mut h);
        assert!(
            (h[0][0] - f(2010)[0]).abs() < 1e-3,
            "{:?} vs {:?}",
            h[0],
            f(2010)
        );
        p.observe(Some(f(2010)));
    }

    #[test]
    fn a_dropouts_guesses_never_enter_the_regression_and_the_gap_is_closed() {
        let f = |k: usize| [(0.1 * k as f64).sin(), (0.07 * k as f64).cos(), 0.0];
        let order = 4;
        let mut p = RlsPredictor::new(Structure::Correlated, order, settings());
        for k in 0..2000 {
            p.observe(Some(f(k)));
        }
        let before = p.coefficient_matrices();
        for _ in 0..10 {
            p.observe(None);
        }
        // The signal comes back shifted by 1 (the gap hid a step): the guesses are
        // corrected towards it, the last by 10/11 of the step.
        let back = |k: usize| {
            let v = f(k);
            [v[0] + 1.0, v[1], v[2]]
        };
        p.observe(Some(back(2010)));
        let w = p.window.newest_first();
        let guess_last = w[1][0];
        assert!(
            (guess_last - (f(2009)[0] + 10.0 / 11.0)).abs() < 1e-3,
            "{guess_last}"
        );
        // No update until the window holds real samples only (order of them).
        for k in 2011..2010 + order {
            assert_eq!(
                p.coefficient_matrices(),
                before,
                "adapted at {k} on guesses"
            );
            p.observe(Some(back(k)));
        }
        p.observe(Some(back(2010 + order)));
        assert_ne!(p.coefficient_matrices(), before);
    }

    #[test]
    fn the_change_detector_queue_stays_bounded_through_dropouts() {
        let f = |k: usize| [(0.1 * k as f64).sin(), (0.07 * k as f64).cos(), 0.1];
        let a = Adaptation::at_rate(100.0);
        let mut p =
            RlsPredictor::new(Structure::Correlated, 4, settings()).with_adaptation(a, settings());
        for k in 0..3000 {
            // One sample in three missing.
            p.observe((k % 3 != 0).then(|| f(k)));
            let d = p.detector.as_ref().unwrap();
            assert!(d.pending.len() <= a.lead, "{} at {k}", d.pending.len());
        }
        for _ in 0..500 {
            p.observe(None);
        }
        assert!(p.detector.as_ref().unwrap().pending.len() <= a.lead);
        // After the gap, y_t is scored against the forecast made `lead` samples before.
        for k in 3500..3600 {
            p.observe(Some(f(k)));
        }
        assert_eq!(p.detector.as_ref().unwrap().pending.len(), a.lead);
    }
}
