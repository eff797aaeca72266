//! The predictors behind one trait: the RLS VAR predictor (correlated or independent)
//! and the baselines it is measured against.
//!
//! Every predictor works at its own sample rate (the decimated one, see
//! [`crate::multirate`]): it observes one sample at a time (None for a sensor dropout,
//! when it coasts on its own one-step prediction) and predicts the next K samples.

use crate::horizon::{iterate, VarModel, Window};
use crate::rls::{Filter, Form, RlsSettings};

/// A one-sample-at-a-time predictor of the 3-D POI position (mm).
pub trait Predictor: Send {
    /// A short name for tables.
    fn name(&self) -> String;
    /// Take the newest sample; None is a dropout.
    fn observe(&mut self, y: Option<[f64; 3]>);
    /// Predict the next `out.len()` samples.
    fn predict(&mut self, out: &mut [[f64; 3]]);
    /// Stop adapting (for the batch evaluation: fit once, then predict).
    fn freeze(&mut self, _frozen: bool) {}
}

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
    short: f64,
    long: f64,
    seen: usize,
    left: usize,
    triggers: usize,
    /// Forecasts for `lead` samples ahead, oldest first.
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
    window: Window,
    rls: Vec<Filter>,
    phi: Vec<f64>,
    err: [f64; 3],
    scratch: Vec<[f64; 3]>,
    frozen: bool,
    detector: Option<Detector>,
    lead_buf: Vec<[f64; 3]>,
    /// Coasted (imputed) samples still in the window: the weights adapt only on a
    /// window of real samples, so a dropout's guesses never enter the regression.
    #[serde(default)]
    imputed: usize,
    /// Consecutive coasted samples at the newest end of the window (the current gap).
    #[serde(default)]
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
        let rls = match structure {
            Structure::Correlated => vec![Filter::new(form, 3 * order, 3, settings)],
            Structure::Independent => (0..3)
                .map(|_| Filter::new(form, order, 1, settings))
                .collect(),
        };
        RlsPredictor {
            structure,
            window: Window::new(order),
            rls,
            phi: vec![0.0; 3 * order],
            err: [0.0; 3],
            scratch: Vec::with_capacity(4 * order + 64),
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

    pub fn order(&self) -> usize {
        self.window.order()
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

    /// The weights as the paper's A_i (3x3, row j output, column c input), i = 1..=M.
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
        self.model().one_step(self.order(), |i| w[i - 1])
    }

    /// Adapt the weights to `y` observed after the current window.
    fn adapt(&mut self, y: [f64; 3]) {
        let w = self.window.newest_first();
        let m = w.len();
        match self.structure {
            Structure::Correlated => {
                for (i, x) in w.iter().enumerate() {
                    self.phi[3 * i..3 * i + 3].copy_from_slice(x);
                }
                self.rls[0].update(&self.phi, &y, &mut self.err);
            }
            Structure::Independent => {
                for a in 0..3 {
                    for (i, x) in w.iter().enumerate() {
                        self.phi[i] = x[a];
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
        for idx in 0..g.min(self.order()) {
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
        let base = match self.structure {
            Structure::Correlated => format!("rls-correlated-{}", self.order()),
            Structure::Independent => format!("rls-independent-{}", self.order()),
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
                self.imputed = self.order();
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
        iterate(self.model(), self.window.newest_first(), out, &mut scratch);
        self.scratch = scratch;
    }

    fn freeze(&mut self, frozen: bool) {
        self.frozen = frozen;
    }
}

/// The last observation, held over the horizon: what a controller without prediction
/// tracks.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct LastValue {
    last: Option<[f64; 3]>,
}

impl Predictor for LastValue {
    fn name(&self) -> String {
        "last-value".into()
    }
    fn observe(&mut self, y: Option<[f64; 3]>) {
        if let Some(y) = y {
            self.last = Some(y);
        }
    }
    fn predict(&mut self, out: &mut [[f64; 3]]) {
        let v = self.last.unwrap_or([0.0; 3]);
        out.iter_mut().for_each(|o| *o = v);
    }
}

/// Normalized LMS on the same per-axis AR structure: the cheap adaptive baseline.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Nlms {
    window: Window,
    w: [Vec<f64>; 3],
    mu: f64,
    scratch: Vec<[f64; 3]>,
    frozen: bool,
}

impl Nlms {
    /// Order M, step size mu in (0, 2). The weights start as "hold the last value".
    pub fn new(order: usize, mu: f64) -> Self {
        let mut w0 = vec![0.0; order];
        w0[0] = 1.0;
        Nlms {
            window: Window::new(order),
            w: [w0.clone(), w0.clone(), w0],
            mu,
            scratch: Vec::new(),
            frozen: false,
        }
    }
}

impl Predictor for Nlms {
    fn name(&self) -> String {
        format!("nlms-{}", self.window.order())
    }
    fn observe(&mut self, y: Option<[f64; 3]>) {
        let model_step = |s: &Self| {
            let w = s.window.newest_first();
            VarModel::Independent([&s.w[0], &s.w[1], &s.w[2]]).one_step(w.len(), |i| w[i - 1])
        };
        let y = match y {
            Some(y) => {
                if self.window.is_full() && !self.frozen {
                    let pred = model_step(self);
                    let win = self.window.newest_first();
                    for a in 0..3 {
                        let norm: f64 = 1e-9 + win.iter().map(|x| x[a] * x[a]).sum::<f64>();
                        let g = self.mu * (y[a] - pred[a]) / norm;
                        for (wi, x) in self.w[a].iter_mut().zip(win) {
                            *wi += g * x[a];
                        }
                    }
                }
                y
            }
            None if self.window.is_full() => model_step(self),
            None => match self.window.newest() {
                Some(l) => l,
                None => return,
            },
        };
        self.window.push(y);
    }
    fn predict(&mut self, out: &mut [[f64; 3]]) {
        if !self.window.is_full() {
            let last = self.window.newest().unwrap_or([0.0; 3]);
            out.iter_mut().for_each(|o| *o = last);
            return;
        }
        let model = VarModel::Independent([&self.w[0], &self.w[1], &self.w[2]]);
        iterate(model, self.window.newest_first(), out, &mut self.scratch);
    }
    fn freeze(&mut self, frozen: bool) {
        self.frozen = frozen;
    }
}

/// The previous heart cycle as the prediction (Rotella 2004; Bebek and Cavusoglu 2007
/// synchronize it by ECG R-waves). Here the period is estimated from the signal's
/// autocorrelation over the last few seconds, and the previous cycle's shape is added
/// to the current position: y_{n+k} = y_n + (y_{n+k-T} - y_{n-T}).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct PreviousCycle {
    rate: f64,
    hist: Vec<[f64; 3]>,
    period: usize,
    since_estimate: usize,
    /// Beat onsets (s), when known (ECG R-waves; the generator's beat marks).
    beats: Vec<f64>,
    /// Time of the newest sample, s.
    t: f64,
    /// The sliding autocorrelation of the differenced signal (see [`Autocorrelation`]).
    acf: Autocorrelation,
}

/// Normalized autocorrelation of the differenced signal (summed over the axes) over a
/// sliding window of `k` differences, for every lag in [lo, hi], kept up to date one
/// sample at a time: O(hi - lo) per sample and no allocation, where recomputing it
/// every 0.5 s cost window x lags work in one step (20 M multiply-adds at 2 kHz).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Autocorrelation {
    lo: usize,
    hi: usize,
    /// Window length in differences.
    k: usize,
    /// The last k + hi + 1 differences, a ring; `n` counts differences pushed.
    ring: Vec<f64>,
    n: usize,
    /// Per lag l (index l - lo): sum d[j] d[j-l], sum d[j]^2, sum d[j-l]^2 over the
    /// pairs (j - l, j) inside the window.
    s: Vec<f64>,
    e1: Vec<f64>,
    e2: Vec<f64>,
}

impl Autocorrelation {
    fn new(lo: usize, hi: usize, k: usize) -> Self {
        let lags = hi + 1 - lo;
        Autocorrelation {
            lo,
            hi,
            k,
            ring: vec![0.0; k + hi + 1],
            n: 0,
            s: vec![0.0; lags],
            e1: vec![0.0; lags],
            e2: vec![0.0; lags],
        }
    }

    /// Difference number `j` (j < n, not older than the ring).
    fn d(&self, j: usize) -> f64 {
        self.ring[j % self.ring.len()]
    }

    /// Add the newest difference; the window drops its oldest.
    fn push(&mut self, v: f64) {
        let len = self.ring.len();
        self.ring[self.n % len] = v;
        let j = self.n;
        self.n += 1;
        for (i, l) in (self.lo..=self.hi).enumerate() {
            // The pair (j - l, j) enters the window ...
            if j >= l {
                let w = self.d(j - l);
                self.s[i] += v * w;
                self.e1[i] += v * v;
                self.e2[i] += w * w;
            }
            // ... and the pair whose older element just left it goes: the window holds
            // differences j - k + 1 ..= j.
            if j >= self.k {
                let (a, b) = (self.d(j - self.k + l), self.d(j - self.k));
                self.s[i] -= a * b;
                self.e1[i] -= a * a;
                self.e2[i] -= b * b;
            }
        }
    }

    /// Whether the window is full.
    fn ready(&self) -> bool {
        self.n >= self.k
    }

    /// The normalized autocorrelation at lag index i.
    fn r(&self, i: usize) -> f64 {
        self.s[i] / (self.e1[i] * self.e2[i]).sqrt().max(1e-12)
    }

    /// The period: the first local maximum within 90% of the best lag (multiples of the
    /// period correlate as well).
    fn period(&self) -> Option<usize> {
        let lags = self.s.len();
        let best = (0..lags).map(|i| self.r(i)).fold(f64::MIN, f64::max);
        (0..lags)
            .find(|&i| {
                let r = self.r(i);
                r >= 0.9 * best
                    && (i == 0 || r >= self.r(i - 1))
                    && (i + 1 == lags || r >= self.r(i + 1))
            })
            .map(|i| self.lo + i)
    }
}

impl PreviousCycle {
    /// For samples at `rate` Hz; periods between 0.25 s and 2 s are considered, from the
    /// autocorrelation over the last 4 s.
    pub fn new(rate: f64) -> Self {
        let (lo, hi) = (
            ((0.25 * rate) as usize).max(1),
            ((2.0 * rate) as usize).max(2),
        );
        let win = ((4.0 * rate) as usize).max(2 * hi);
        PreviousCycle {
            rate,
            hist: Vec::new(),
            period: (0.5 * rate).round().max(1.0) as usize,
            since_estimate: 0,
            beats: Vec::new(),
            t: f64::NAN,
            acf: Autocorrelation::new(lo, hi.max(lo), win - 1),
        }
    }

    /// Synchronized by beat onsets (Bebek and Cavusoglu use ECG R-waves): the lag is the
    /// last complete beat-to-beat interval before the current time. `t0` is the time
    /// of the first sample.
    pub fn with_beats(rate: f64, beats: Vec<f64>, t0: f64) -> Self {
        PreviousCycle {
            beats,
            t: t0 - 1.0 / rate,
            ..PreviousCycle::new(rate)
        }
    }

    /// The lag from the beat marks: the last interval that ended by now.
    fn period_from_beats(&mut self) {
        let n = self.beats.partition_point(|&b| b <= self.t);
        if n >= 2 {
            let rr = self.beats[n - 1] - self.beats[n - 2];
            self.period = (rr * self.rate).round().max(1.0) as usize;
        }
    }

    fn capacity(&self) -> usize {
        (6.0 * self.rate) as usize
    }
}

impl Predictor for PreviousCycle {
    fn name(&self) -> String {
        if self.beats.is_empty() {
            "previous-cycle".into()
        } else {
            "previous-cycle-beats".into()
        }
    }
    fn observe(&mut self, y: Option<[f64; 3]>) {
        let y = match (y, self.hist.last()) {
            (Some(y), _) => y,
            (None, Some(&l)) => l,
            (None, None) => return,
        };
        if let Some(last) = self.hist.last() {
            if self.beats.is_empty() {
                // Differences remove most of the slow respiratory drift.
                self.acf.push((0..3).map(|a| y[a] - last[a]).sum());
            }
        }
        self.hist.push(y);
        let cap = self.capacity();
        if self.hist.len() > 2 * cap {
            // Amortized: the capacity stays, nothing is allocated.
            self.hist.drain(..self.hist.len() - cap);
        }
        self.t += 1.0 / self.rate;
        if !self.beats.is_empty() {
            self.period_from_beats();
            return;
        }
        self.since_estimate += 1;
        if self.since_estimate as f64 >= 0.5 * self.rate {
            self.since_estimate = 0;
            if self.acf.ready() {
                if let Some(p) = self.acf.period() {
                    self.period = p;
                }
            }
        }
    }
    fn predict(&mut self, out: &mut [[f64; 3]]) {
        let n = self.hist.len();
        let t = self.period;
        let Some(&now) = self.hist.last() else {
            out.iter_mut().for_each(|o| *o = [0.0; 3]);
            return;
        };
        if n <= t {
            out.iter_mut().for_each(|o| *o = now);
            return;
        }
        let base = self.hist[n - 1 - t];
        for (k, o) in out.iter_mut().enumerate() {
            // y_{n+k+1-T}, wrapping into the cycle before when the horizon exceeds it.
            let mut idx = n as isize + k as isize - t as isize;
            while idx >= n as isize {
                idx -= t as isize;
            }
            let past = self.hist[idx.max(0) as usize];
            *o = [0, 1, 2].map(|a| now[a] + past[a] - base[a]);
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
    Fourier(crate::fourier::FourierEkf),
}

impl AnyPredictor {
    fn inner(&mut self) -> &mut dyn Predictor {
        match self {
            AnyPredictor::Rls(p) => p,
            AnyPredictor::LastValue(p) => p,
            AnyPredictor::Nlms(p) => p,
            AnyPredictor::PreviousCycle(p) => p,
            AnyPredictor::Fourier(p) => p,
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
        }
    }
    fn observe(&mut self, y: Option<[f64; 3]>) {
        self.inner().observe(y)
    }
    fn predict(&mut self, out: &mut [[f64; 3]]) {
        self.inner().predict(out)
    }
    fn freeze(&mut self, frozen: bool) {
        self.inner().freeze(frozen)
    }
}

impl Predictor for Box<dyn Predictor> {
    fn name(&self) -> String {
        (**self).name()
    }
    fn observe(&mut self, y: Option<[f64; 3]>) {
        (**self).observe(y)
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
}

impl Kind {
    pub const ALL: [Kind; 7] = [
        Kind::RlsCorrelated,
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
    pub fn make(self, order: usize, settings: RlsSettings, rate: f64) -> Box<dyn Predictor> {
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
        order: usize,
        settings: RlsSettings,
        form: Form,
        adaptation: Adaptation,
        beats: Option<(&[f64], f64)>,
        rate: f64,
    ) -> AnyPredictor {
        let rls = |s| AnyPredictor::Rls(RlsPredictor::with_form(s, order, settings, form));
        match self {
            Kind::RlsCorrelated => rls(Structure::Correlated),
            Kind::RlsAdaptive => AnyPredictor::Rls(
                RlsPredictor::with_form(Structure::Correlated, order, settings, form)
                    .with_adaptation(adaptation, settings),
            ),
            Kind::RlsIndependent => rls(Structure::Independent),
            Kind::LastValue => AnyPredictor::LastValue(LastValue::default()),
            Kind::Nlms => AnyPredictor::Nlms(Nlms::new(order, 0.5)),
            Kind::PreviousCycle => AnyPredictor::PreviousCycle(match beats {
                Some((b, t0)) => PreviousCycle::with_beats(rate, b.to_vec(), t0),
                None => PreviousCycle::new(rate),
            }),
            Kind::FourierEkf => AnyPredictor::Fourier(crate::fourier::FourierEkf::new(
                rate,
                crate::fourier::FourierSettings::default(),
            )),
        }
    }

    /// Whether the kind's order matters.
    pub fn has_order(self) -> bool {
        matches!(
            self,
            Kind::RlsCorrelated | Kind::RlsAdaptive | Kind::RlsIndependent | Kind::Nlms
        )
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

    #[test]
    fn previous_cycle_finds_the_period() {
        let rate = 100.0;
        let f = |k: usize| {
            let t = k as f64 / rate;
            let s = (2.0 * std::f64::consts::PI * 1.6 * t).sin()
                + 0.4 * (2.0 * std::f64::consts::PI * 3.2 * t).cos();
            [s, 0.5 * s, 0.0]
        };
        let mut p = PreviousCycle::new(rate);
        for k in 0..1000 {
            p.observe(Some(f(k)));
        }
        let period = (rate / 1.6).round() as usize;
        assert!(
            (p.period as isize - period as isize).abs() <= 1,
            "{}",
            p.period
        );
        let mut h = vec![[0.0; 3]; 10];
        p.predict(&mut h);
        assert!((h[9][0] - f(1009)[0]).abs() < 0.1);
    }

    /// The batch computation the sliding autocorrelation replaced, as the reference.
    fn batch_period(hist: &[[f64; 3]], rate: f64) -> Option<usize> {
        let n = hist.len();
        let (lo, hi) = (((0.25 * rate) as usize).max(1), (2.0 * rate) as usize);
        let win = (4.0 * rate) as usize;
        if n < win {
            return None;
        }
        let x = &hist[n - win..];
        let d: Vec<f64> = x
            .windows(2)
            .map(|p| (0..3).map(|a| p[1][a] - p[0][a]).sum())
            .collect();
        let r: Vec<f64> = (lo..=hi)
            .map(|lag| {
                let m = d.len() - lag;
                let (mut s, mut e1, mut e2) = (0.0, 0.0, 0.0);
                for i in 0..m {
                    s += d[i] * d[i + lag];
                    e1 += d[i + lag] * d[i + lag];
                    e2 += d[i] * d[i];
                }
                s / (e1 * e2).sqrt().max(1e-12)
            })
            .collect();
        let best = r.iter().cloned().fold(f64::MIN, f64::max);
        (0..r.len())
            .find(|&i| {
                r[i] >= 0.9 * best
                    && (i == 0 || r[i] >= r[i - 1])
                    && (i + 1 == r.len() || r[i] >= r[i + 1])
            })
            .map(|i| lo + i)
    }

    #[test]
    fn the_sliding_autocorrelation_equals_the_batch_one() {
        // A beat whose rate drifts from 1.4 to 2.2 Hz, a breathing drift and noise.
        let rate = 133.3;
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let nd = Normal::new(0.0, 0.02).unwrap();
        let mut p = PreviousCycle::new(rate);
        let mut phase: f64 = 0.0;
        for k in 0..(40.0 * rate) as usize {
            let t = k as f64 / rate;
            phase += 2.0 * std::f64::consts::PI * (1.4 + 0.02 * t) / rate;
            let v = phase.sin() + 0.3 * (2.0 * phase).cos() + 0.5 * (0.6 * t).sin();
            p.observe(Some([v + nd.sample(&mut rng), 0.5 * v, 0.1 * v]));
            if p.acf.ready() && k % 67 == 0 {
                let inc = p.acf.period();
                assert_eq!(inc, batch_period(&p.hist, rate), "at sample {k}");
            }
        }
    }

    #[test]
    fn previous_cycle_follows_the_beat_marks() {
        let rate = 100.0;
        // Beats every 0.6 s, then every 0.5 s from t = 6 s.
        let mut beats = vec![0.0];
        while *beats.last().unwrap() < 12.0 {
            let b = *beats.last().unwrap();
            beats.push(b + if b < 6.0 { 0.6 } else { 0.5 });
        }
        let mut p = PreviousCycle::with_beats(rate, beats, 0.0);
        for k in 0..500 {
            p.observe(Some([k as f64, 0.0, 0.0]));
        }
        assert_eq!(p.period, 60);
        for k in 500..1000 {
            p.observe(Some([k as f64, 0.0, 0.0]));
        }
        assert_eq!(p.period, 50);
        assert_eq!(p.name(), "previous-cycle-beats");
    }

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
