//! The correlated VAR predictor over the POI and the record's further channels
//! (auxiliary points, ECG, respiration): one VAR of all c = 3 + N channels, so the
//! POI's prediction regresses on every channel's past (a VARX model for the POI) and
//! the iterated horizon stays consistent (the further channels are predicted too).
//! Mansouri et al. 2019 report 82 to 162 um RMS with an AR model fed ECG and
//! respiration; on the phantom record the three auxiliary surface points are such
//! channels.
//!
//! Without further channels it is the paper's correlated predictor. Dropouts: a
//! missing POI coasts as in [`super::var`], a missing further channel is imputed by its
//! own one-step prediction, and the weights adapt only on windows of real samples.

use super::gate::CycleGate;
use super::Predictor;
use crate::horizon::Lags;
use crate::rls::{Filter, Form, RlsSettings};

/// The VARX's P(0) = I / (delta x this): with a record's further channels there are 4
/// times the weights of the POI's VAR (the phantom's four points), which want a
/// stronger prior.
pub const VARX_DELTA_FACTOR: f64 = 100.0;

/// The VAR over the POI and `aux` further channels.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct VarxPredictor {
    /// Channels (3 + aux) and the span of the lags (samples kept).
    c: usize,
    m: usize,
    /// The lags regressed on (1 = the newest sample).
    lags: Lags,
    /// The regressor's entries in order (the weights' rows): (lag, channel) each: every
    /// channel at every lag.
    cols: Vec<(usize, usize)>,
    /// The last m samples of c channels, newest first, as a doubled ring so the
    /// window is always one contiguous slice of m * c values.
    #[serde(with = "fmu_state::live")]
    ring: Vec<f64>,
    /// The regressor: the samples `cols` names.
    #[serde(with = "fmu_state::live")]
    phi: Vec<f64>,
    #[serde(with = "fmu_state::count")]
    head: usize,
    #[serde(with = "fmu_state::count")]
    filled: usize,
    /// One filter, or with a [`CycleGate`] one per sector of the cycle.
    rls: Vec<Filter>,
    #[serde(default)]
    gate: Option<CycleGate>,
    /// The regressor and sample scaled by the square root of a sector's weight (a
    /// weighted least-squares update).
    #[serde(default, with = "fmu_state::live")]
    phi_w: Vec<f64>,
    #[serde(default, with = "fmu_state::live")]
    sample_w: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    sample: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    err: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    pred: Vec<f64>,
    /// Work space of the iterated horizon: (m + K) samples of c channels.
    #[serde(skip)]
    scratch: Vec<f64>,
    /// Guessed samples still in the window (no adaptation until they are gone).
    #[serde(with = "fmu_state::count")]
    imputed: usize,
    #[serde(with = "fmu_state::live")]
    frozen: bool,
    /// Whether any filter has been updated: until then the horizon holds the last
    /// sample (zero weights would predict the origin: a further channel missing from
    /// every sample kept the VARX there, 53 mm off on the phantom).
    #[serde(with = "fmu_state::live")]
    adapted: bool,
}

impl VarxPredictor {
    /// Order `m` (dense lags) over the POI and `aux` further channels.
    pub fn new(aux: usize, m: usize, settings: RlsSettings, form: Form) -> Self {
        Self::with_lags(aux, Lags::dense(m), settings, form)
    }

    /// Over `lags` (their span kept) of the POI and `aux` further channels.
    pub fn with_lags(aux: usize, lags: Lags, settings: RlsSettings, form: Form) -> Self {
        let c = 3 + aux;
        let cols = lags
            .as_slice()
            .iter()
            .flat_map(|&l| (0..c).map(move |ch| (l, ch)))
            .collect();
        Self::with_cols(c, lags, cols, settings, form)
    }

    fn with_cols(
        c: usize,
        lags: Lags,
        cols: Vec<(usize, usize)>,
        settings: RlsSettings,
        form: Form,
    ) -> Self {
        let m = cols.iter().map(|&(l, _)| l).max().unwrap_or(1).max(1);
        let n = cols.len();
        VarxPredictor {
            c,
            m,
            lags,
            cols,
            ring: vec![0.0; 2 * m * c],
            phi: vec![0.0; n],
            head: 0,
            filled: 0,
            rls: vec![Filter::new(form, n, c, settings)],
            gate: None,
            phi_w: vec![0.0; n],
            sample_w: vec![0.0; c],
            sample: vec![0.0; c],
            err: vec![0.0; c],
            pred: vec![0.0; c],
            scratch: Vec::new(),
            imputed: 0,
            frozen: false,
            adapted: false,
        }
    }

    pub fn channels(&self) -> usize {
        self.c
    }

    /// The same model split by where in the cycle the newest sample is (`rls-gated`):
    /// one filter per sector of a [`CycleGate`] with `bins` sectors at `rate` Hz, each
    /// sample updating the two sectors around its angle with weights (1 - f, f) and
    /// predicted by their blend. Each filter forgets per update with lambda^(bins / 2),
    /// so its memory in seconds stays that of `settings` (a sector sees about 2 /
    /// bins of the samples).
    pub fn gated(mut self, bins: usize, rate: f64, settings: RlsSettings, form: Form) -> Self {
        let bins = bins.max(1);
        let n = self.cols.len();
        let s = RlsSettings {
            lambda: settings.lambda.powf(0.5 * bins as f64).min(settings.lambda),
            ..settings
        };
        self.rls = (0..bins).map(|_| Filter::new(form, n, self.c, s)).collect();
        self.gate = Some(CycleGate::new(bins, rate));
        self
    }

    /// The sectors (and weights) of the sample after the window `w` (newest first).
    fn sectors(gate: &Option<CycleGate>, w: &[f64], c: usize) -> [(usize, f64); 2] {
        match gate {
            Some(g) if w.len() >= 2 * c => {
                g.sectors([w[0], w[1], w[2]], [w[c], w[c + 1], w[c + 2]])
            }
            _ => [(0, 1.0), (0, 0.0)],
        }
    }

    /// The blended one-step prediction of every channel from `phi`.
    fn blended(
        phi: &[f64],
        rls: &[Filter],
        sectors: [(usize, f64); 2],
        c: usize,
        tmp: &mut [f64],
        out: &mut [f64],
    ) {
        let [(i, wi), (j, wj)] = sectors;
        Self::one_step(phi, rls[i].weights(), c, out);
        if wj > 0.0 && j != i {
            Self::one_step(phi, rls[j].weights(), c, tmp);
            for (o, t) in out.iter_mut().zip(tmp.iter()) {
                *o = wi * *o + wj * t;
            }
        }
    }

    fn window(&self) -> &[f64] {
        &self.ring[self.head * self.c..(self.head + self.m) * self.c]
    }

    fn push(&mut self) {
        let (c, m) = (self.c, self.m);
        self.head = (self.head + m - 1) % m;
        let (a, b) = (self.head * c, (self.head + m) * c);
        self.ring[a..a + c].copy_from_slice(&self.sample);
        self.ring[b..b + c].copy_from_slice(&self.sample);
        self.filled = (self.filled + 1).min(m);
    }

    /// Gather the samples `cols` names from the window (newest first, m * c) into
    /// `phi`.
    fn gather(cols: &[(usize, usize)], w: &[f64], c: usize, phi: &mut [f64]) {
        for (p, &(l, ch)) in phi.iter_mut().zip(cols) {
            *p = w[(l - 1) * c + ch];
        }
    }

    /// The one-step prediction of every channel from the regressor `phi`.
    fn one_step(phi: &[f64], weights: &[f64], c: usize, out: &mut [f64]) {
        out.iter_mut().for_each(|o| *o = 0.0);
        for (r, x) in phi.iter().enumerate() {
            let row = &weights[r * c..(r + 1) * c];
            for (o, wj) in out.iter_mut().zip(row) {
                *o += wj * x;
            }
        }
    }
}

impl Predictor for VarxPredictor {
    fn check_restored(&self) -> Result<(), String> {
        fmu_state::below("head", self.head, self.m)?;
        fmu_state::at_most("filled", self.filled, self.m)
    }

    fn name(&self) -> String {
        let base = if self.lags.is_dense() {
            format!("rls-varx-{}x{}", self.c, self.m)
        } else {
            format!("rls-varx-{}x{}of{}", self.c, self.lags.taps(), self.m)
        };
        match &self.gate {
            Some(g) => format!("{}-gated-{}", base, g.bins()),
            None => base,
        }
    }

    fn observe(&mut self, y: Option<[f64; 3]>) {
        self.observe_aux(y, &[]);
    }

    fn aux_channels(&self) -> usize {
        self.c - 3
    }

    fn observe_aux(&mut self, y: Option<[f64; 3]>, aux: &[f64]) {
        self.observe_channels(y, aux)
    }

    fn predict(&mut self, out: &mut [[f64; 3]]) {
        self.predict_horizon(out)
    }

    fn freeze(&mut self, frozen: bool) {
        self.frozen = frozen;
    }
}

impl VarxPredictor {
    /// One sample of the POI and the channels the model keeps (3..c).
    fn observe_channels(&mut self, y: Option<[f64; 3]>, aux: &[f64]) {
        let c = self.c;
        let full = self.filled == self.m;
        let mut sectors = [(0, 1.0), (0, 0.0)];
        if full {
            let w = &self.ring[self.head * c..(self.head + self.m) * c];
            Self::gather(&self.cols, w, c, &mut self.phi);
            sectors = Self::sectors(&self.gate, w, c);
            Self::blended(
                &self.phi,
                &self.rls,
                sectors,
                c,
                &mut self.sample_w,
                &mut self.pred,
            );
        }
        let mut guessed = false;
        match y {
            Some(y) => self.sample[..3].copy_from_slice(&y),
            None if full => {
                self.sample[..3].copy_from_slice(&self.pred[..3]);
                guessed = true;
            }
            None if self.filled > 0 => {
                let w = self.window();
                let last = [w[0], w[1], w[2]];
                self.sample[..3].copy_from_slice(&last);
                guessed = true;
            }
            None => return,
        }
        for k in 0..c - 3 {
            let v = aux.get(k).copied().unwrap_or(f64::NAN);
            self.sample[3 + k] = if v.is_finite() {
                v
            } else {
                guessed = true;
                if full {
                    self.pred[3 + k]
                } else if self.filled > 0 {
                    self.window()[3 + k]
                } else {
                    0.0
                }
            };
        }
        if full && !self.frozen && !guessed && self.imputed == 0 {
            self.adapted = true;
            // phi holds this window's lags (gathered for the prediction above).
            if self.gate.is_none() {
                self.rls[0].update(&self.phi, &self.sample, &mut self.err);
            } else {
                for (b, wb) in sectors {
                    if wb <= 1e-9 {
                        continue;
                    }
                    let r = wb.sqrt();
                    for (pw, p) in self.phi_w.iter_mut().zip(&self.phi) {
                        *pw = r * p;
                    }
                    for (sw, v) in self.sample_w.iter_mut().zip(&self.sample) {
                        *sw = r * v;
                    }
                    self.rls[b].update(&self.phi_w, &self.sample_w, &mut self.err);
                }
            }
        }
        if guessed {
            self.imputed = self.m + 1;
        }
        self.imputed = self.imputed.saturating_sub(1);
        let before = self.window().get(..3).map(|w| [w[0], w[1], w[2]]);
        self.push();
        if let (Some(g), Some(b), true) = (&mut self.gate, before, self.filled > 1) {
            let s = &self.sample;
            g.observe([s[0], s[1], s[2]], b);
        }
    }

    fn predict_horizon(&mut self, out: &mut [[f64; 3]]) {
        let (c, m) = (self.c, self.m);
        if self.filled < m || !self.adapted {
            let last = if self.filled > 0 {
                let w = self.window();
                [w[0], w[1], w[2]]
            } else {
                [0.0; 3]
            };
            out.iter_mut().for_each(|o| *o = last);
            return;
        }
        // The work space holds the window oldest first, each prediction appended.
        let k = out.len();
        let mut s = std::mem::take(&mut self.scratch);
        s.resize((m + k) * c, 0.0);
        for i in 0..m {
            let src = (m - 1 - i) * c;
            s[i * c..(i + 1) * c]
                .copy_from_slice(&self.ring[self.head * c + src..self.head * c + src + c]);
        }
        for (step, o) in out.iter_mut().enumerate() {
            let (hist, rest) = s.split_at_mut((step + m) * c);
            let next = &mut rest[..c];
            next.iter_mut().for_each(|v| *v = 0.0);
            // The gate of the sample being predicted, from the two before it (the
            // predicted ones once the horizon is past the window).
            let sectors = match &self.gate {
                Some(g) if step + m >= 2 => {
                    let (a, b) = ((step + m - 1) * c, (step + m - 2) * c);
                    g.sectors(
                        [hist[a], hist[a + 1], hist[a + 2]],
                        [hist[b], hist[b + 1], hist[b + 2]],
                    )
                }
                _ => [(0, 1.0), (0, 0.0)],
            };
            for (b, wb) in sectors {
                if wb <= 0.0 {
                    continue;
                }
                let weights = self.rls[b].weights();
                for (r, &(l, ch)) in self.cols.iter().enumerate() {
                    // Lag l of channel ch of the sample being predicted.
                    let xv = hist[(step + m - l) * c + ch];
                    let row = &weights[r * c..(r + 1) * c];
                    for (nv, wj) in next.iter_mut().zip(row) {
                        *nv += wb * wj * xv;
                    }
                }
            }
            *o = [next[0], next[1], next[2]];
        }
        self.scratch = s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::predict::var::{RlsPredictor, Structure};

    fn settings() -> RlsSettings {
        RlsSettings {
            lambda: 1.0,
            delta: 1e-3,
            max_trace_factor: 1.0,
        }
    }

    #[test]
    fn a_channel_missing_from_every_sample_holds_rather_than_predicting_the_origin() {
        let mut p = VarxPredictor::new(3, 4, settings(), Form::Standard);
        let y = |k: usize| [50.0 + (0.1 * k as f64).sin(), -9.0, 54.0];
        for k in 0..200 {
            p.observe_aux(Some(y(k)), &[1.0, f64::NAN, 2.0]);
        }
        let mut h = vec![[0.0; 3]; 3];
        p.predict(&mut h);
        assert!(h.iter().all(|v| *v == y(199)), "{h:?}");
    }

    #[test]
    fn without_further_channels_it_is_the_correlated_predictor() {
        let f = |k: usize| [(0.1 * k as f64).sin(), (0.07 * k as f64).cos(), 0.3];
        let mut a = VarxPredictor::new(0, 4, settings(), Form::Standard);
        let mut b = RlsPredictor::new(Structure::Correlated, 4, settings());
        for k in 0..500 {
            a.observe(Some(f(k)));
            b.observe(Some(f(k)));
        }
        let (mut ha, mut hb) = (vec![[0.0; 3]; 5], vec![[0.0; 3]; 5]);
        a.predict(&mut ha);
        b.predict(&mut hb);
        for (x, y) in ha.iter().zip(&hb) {
            for j in 0..3 {
                assert!((x[j] - y[j]).abs() < 1e-9, "{x:?} {y:?}");
            }
        }
    }

    #[test]
    fn a_channel_that_leads_the_poi_is_used() {
        // The POI follows an auxiliary channel two samples late; alone, the POI is
        // white noise (unpredictable), with the channel it is known in advance.
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let nd = Normal::new(0.0, 1.0).unwrap();
        let u: Vec<f64> = (0..3000).map(|_| nd.sample(&mut rng)).collect();
        let poi = |k: usize| [u[k - 2], 0.5 * u[k - 2], 0.0];
        let mut with = VarxPredictor::new(1, 3, settings(), Form::Standard);
        let mut without = VarxPredictor::new(0, 3, settings(), Form::Standard);
        let (mut ew, mut eo) = (0.0, 0.0);
        for (k, &uk) in u.iter().enumerate().skip(2) {
            if k > 2500 {
                let (mut a, mut b) = ([[0.0; 3]; 1], [[0.0; 3]; 1]);
                with.predict(&mut a);
                without.predict(&mut b);
                ew += (a[0][0] - poi(k)[0]).powi(2);
                eo += (b[0][0] - poi(k)[0]).powi(2);
            }
            with.observe_aux(Some(poi(k)), &[uk]);
            without.observe(Some(poi(k)));
        }
        assert!(ew < 1e-6 * eo, "with the channel {ew}, without {eo}");
    }

    /// A beat whose fast phase is a different linear system from its slow phase (a
    /// sharp 0.1 s fall after a slow rise), with a beat-to-beat period that wanders.
    fn two_phase_beat(n: usize, rate: f64) -> Vec<[f64; 3]> {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let jitter = Normal::new(0.0, 0.03).unwrap();
        let noise = Normal::new(0.0, 0.005).unwrap();
        let (mut phase, mut period) = (0.0f64, 0.6);
        (0..n)
            .map(|_| {
                phase += 1.0 / (period * rate);
                if phase >= 1.0 {
                    phase -= 1.0;
                    period = 0.6 * (1.0 + jitter.sample(&mut rng));
                }
                let u = if phase < 0.8 {
                    phase / 0.8
                } else {
                    1.0 - (phase - 0.8) / 0.2
                };
                let z = 4.0 * u * u * (3.0 - 2.0 * u);
                [
                    z + noise.sample(&mut rng),
                    0.5 * z + noise.sample(&mut rng),
                    (std::f64::consts::TAU * phase).sin() + noise.sample(&mut rng),
                ]
            })
            .collect()
    }

    #[test]
    fn one_sector_is_the_ungated_model_and_sectors_learn_the_fast_phase() {
        let rate = 50.0;
        let s = RlsSettings {
            lambda: 0.999,
            delta: 1e-2,
            max_trace_factor: 1.0,
        };
        let y = two_phase_beat((120.0 * rate) as usize, rate);
        let lags = Lags::dense(12);
        let mut plain = VarxPredictor::with_lags(0, lags.clone(), s, Form::Standard);
        let mut one = VarxPredictor::with_lags(0, lags.clone(), s, Form::Standard).gated(
            1,
            rate,
            s,
            Form::Standard,
        );
        let mut eight =
            VarxPredictor::with_lags(0, lags, s, Form::Standard).gated(8, rate, s, Form::Standard);
        let (mut e_plain, mut e_eight) = (0.0, 0.0);
        let mut h = [[0.0; 3]; 1];
        let mut g = [[0.0; 3]; 1];
        for (k, yk) in y.iter().enumerate() {
            if k as f64 > 60.0 * rate {
                plain.predict(&mut h);
                one.predict(&mut g);
                assert_eq!(h, g, "one sector differs from the ungated model at {k}");
                e_plain += (0..3).map(|a| (h[0][a] - yk[a]).powi(2)).sum::<f64>();
                eight.predict(&mut g);
                e_eight += (0..3).map(|a| (g[0][a] - yk[a]).powi(2)).sum::<f64>();
            }
            plain.observe(Some(*yk));
            one.observe(Some(*yk));
            eight.observe(Some(*yk));
        }
        assert!(
            e_eight < 0.7 * e_plain,
            "8 sectors {e_eight:.4}, ungated {e_plain:.4}"
        );
    }

    #[test]
    fn a_gated_model_coasts_through_dropouts() {
        let rate = 50.0;
        let s = RlsSettings::default();
        let y = two_phase_beat((30.0 * rate) as usize, rate);
        let mut p = VarxPredictor::with_lags(0, Lags::dense(8), s, Form::Standard).gated(
            8,
            rate,
            s,
            Form::Standard,
        );
        let mut h = [[0.0; 3]; 10];
        for (k, yk) in y.iter().enumerate() {
            p.observe(if k % 97 < 5 { None } else { Some(*yk) });
            p.predict(&mut h);
            assert!(h.iter().flatten().all(|v| v.is_finite()), "{k}: {h:?}");
        }
    }
}
