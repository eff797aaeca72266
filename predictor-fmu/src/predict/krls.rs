//! `krls`: a nonlinear adaptive predictor, kernel recursive least squares with an
//! approximately-linear-dependence (ALD) dictionary (Engel, Mannor, Meir 2004, "The
//! kernel recursive least-squares algorithm", IEEE Trans. Signal Processing 52(8)).
//!
//! It regresses the next increment of every channel (the POI and the record's further
//! channels) on a Gaussian kernel of the recent window: the newest sample's level and
//! the other lags' differences from it, each channel scaled by its spread over the
//! first [`KrlsSettings::scale_s`] seconds (then fixed, so the kernel does not drift).
//! A window joins the dictionary when the dictionary cannot represent it (ALD test:
//! the kernel residual without the ridge above `nu`), until `max_dictionary`; after
//! that the weights keep adapting by the reduced RLS step. Every buffer of the update
//! is allocated at construction (the horizon's work space at its first use and when a
//! longer horizon is asked): an update costs O(D^2) for a dictionary of D, bounded by
//! `max_dictionary`. The horizon is iterated, each predicted sample of every channel
//! fed back.

use super::Predictor;
use crate::horizon::Lags;
use crate::rls::dot;

/// Weight of the newest sample's level in the feature beside the lags' differences
/// (which carry the shape of the motion): 0.3, from the numpy prototype on the phantom.
pub const LEVEL_WEIGHT: f64 = 0.3;

/// The settings of [`KrlsPredictor`], in physical units where they have one.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct KrlsSettings {
    /// The window's span, s (default 0.8; range (0, 2]).
    pub history_s: f64,
    /// Lags in the window (spread over the span as the RLS kinds do; default 12,
    /// range 2..=32).
    pub taps: usize,
    /// Kernel width per square root of the feature dimension, in units of each
    /// channel's spread (default 0.7; range (0, 10]).
    pub width: f64,
    /// ALD threshold: a window joins the dictionary when its kernel residual exceeds
    /// it (default 0.01; range (0, 1)).
    pub nu: f64,
    /// Largest dictionary (default 300; range 1..=2000): the cost bound.
    pub max_dictionary: usize,
    /// Ridge added to the kernel's diagonal (default 1e-2; range [0, 1]).
    pub regularization: f64,
    /// Seconds of samples that fix each channel's scale before learning starts
    /// (default 2; range (0, 60]).
    pub scale_s: f64,
}

impl Default for KrlsSettings {
    fn default() -> Self {
        KrlsSettings {
            history_s: 0.8,
            taps: 12,
            width: 0.7,
            nu: 0.01,
            max_dictionary: 300,
            regularization: 1e-2,
            scale_s: 2.0,
        }
    }
}

impl KrlsSettings {
    /// The settings' ranges, as the documentation states them.
    pub fn check(&self) -> Result<(), String> {
        let ok = self.history_s > 0.0
            && self.history_s <= 2.0
            && (2..=32).contains(&self.taps)
            && self.width > 0.0
            && self.width <= 10.0
            && self.nu > 0.0
            && self.nu < 1.0
            && (1..=2000).contains(&self.max_dictionary)
            && (0.0..=1.0).contains(&self.regularization)
            && self.scale_s > 0.0
            && self.scale_s <= 60.0;
        if ok {
            Ok(())
        } else {
            Err(format!("krls settings out of range: {self:?}"))
        }
    }
}

/// Kernel RLS over the POI and `aux` further channels.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct KrlsPredictor {
    c: usize,
    m: usize,
    lags: Lags,
    settings: KrlsSettings,
    /// Feature dimension (taps * c) and the kernel's 1 / (2 sigma^2).
    dim: usize,
    gamma: f64,
    /// The last m samples, newest first, as a doubled ring (one contiguous window).
    #[serde(with = "fmu_state::live")]
    ring: Vec<f64>,
    #[serde(with = "fmu_state::count")]
    head: usize,
    #[serde(with = "fmu_state::count")]
    filled: usize,
    #[serde(with = "fmu_state::live")]
    sample: Vec<f64>,
    /// Samples until the scale is fixed (of scale_count), and its running sums.
    #[serde(with = "fmu_state::count")]
    scale_left: usize,
    scale_count: usize,
    #[serde(with = "fmu_state::live")]
    sum: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    sum2: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    mean: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    inv_scale: Vec<f64>,
    /// The dictionary (D rows of dim), K^-1 and P (D x D, stride max), alpha (D x c).
    #[serde(with = "fmu_state::count")]
    n: usize,
    #[serde(with = "fmu_state::live")]
    dict: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    kinv: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    p: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    alpha: Vec<f64>,
    /// Work space: the feature, k(D, f), K^-1 k, P a, the error, a prediction.
    #[serde(with = "fmu_state::live")]
    f: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    kv: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    a: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    pa: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    err: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    pred: Vec<f64>,
    #[serde(skip)]
    scratch: Vec<f64>,
    #[serde(with = "fmu_state::count")]
    imputed: usize,
    #[serde(with = "fmu_state::live")]
    frozen: bool,
}

impl KrlsPredictor {
    /// At `rate` Hz over the POI and `aux` further channels.
    pub fn new(aux: usize, rate: f64, settings: KrlsSettings) -> Self {
        debug_assert!(settings.check().is_ok(), "{settings:?}");
        let c = 3 + aux;
        let span = ((settings.history_s * rate).round() as usize).max(2);
        let lags = Lags::spread(settings.taps.min(span), span);
        let m = lags.span();
        let dim = lags.taps() * c;
        let sigma = settings.width * (dim as f64).sqrt();
        let d = settings.max_dictionary;
        let scale_count = ((settings.scale_s * rate).round() as usize).max(2);
        KrlsPredictor {
            c,
            m,
            lags,
            settings,
            dim,
            gamma: 1.0 / (2.0 * sigma * sigma),
            ring: vec![0.0; 2 * m * c],
            head: 0,
            filled: 0,
            sample: vec![0.0; c],
            scale_left: scale_count,
            scale_count,
            sum: vec![0.0; c],
            sum2: vec![0.0; c],
            mean: vec![0.0; c],
            inv_scale: vec![0.0; c],
            n: 0,
            dict: vec![0.0; d * dim],
            kinv: vec![0.0; d * d],
            p: vec![0.0; d * d],
            alpha: vec![0.0; d * c],
            f: vec![0.0; dim],
            kv: vec![0.0; d],
            a: vec![0.0; d],
            pa: vec![0.0; d],
            err: vec![0.0; c],
            pred: vec![0.0; c],
            scratch: Vec::new(),
            imputed: 0,
            frozen: false,
        }
    }

    /// Windows in the dictionary.
    pub fn dictionary_len(&self) -> usize {
        self.n
    }

    fn push(&mut self) {
        let (c, m) = (self.c, self.m);
        self.head = (self.head + m - 1) % m;
        let (a, b) = (self.head * c, (self.head + m) * c);
        self.ring[a..a + c].copy_from_slice(&self.sample);
        self.ring[b..b + c].copy_from_slice(&self.sample);
        self.filled = (self.filled + 1).min(m);
    }

    /// The feature of a window (m samples of c channels, newest first) into `f`.
    fn feature(&self, w: &[f64], f: &mut [f64]) {
        let c = self.c;
        let lags = self.lags.as_slice();
        let l0 = lags[0] - 1;
        for ch in 0..c {
            f[ch] = LEVEL_WEIGHT * (w[l0 * c + ch] - self.mean[ch]) * self.inv_scale[ch];
        }
        for (i, &l) in lags.iter().enumerate().skip(1) {
            for ch in 0..c {
                f[i * c + ch] = (w[(l - 1) * c + ch] - w[l0 * c + ch]) * self.inv_scale[ch];
            }
        }
    }

    /// k(d_j, f) for every dictionary row into `kv`.
    fn kernel(&self, f: &[f64], kv: &mut [f64]) {
        for (j, k) in kv.iter_mut().enumerate().take(self.n) {
            let d = &self.dict[j * self.dim..(j + 1) * self.dim];
            let s: f64 = d.iter().zip(f).map(|(x, y)| (x - y) * (x - y)).sum();
            *k = (-self.gamma * s).exp();
        }
    }

    /// The predicted increment of every channel for the feature whose kernel vector is
    /// `kv` (first n entries) into `out`.
    fn increment(&self, kv: &[f64], out: &mut [f64]) {
        let c = self.c;
        out.iter_mut().for_each(|o| *o = 0.0);
        for (j, &k) in kv.iter().enumerate().take(self.n) {
            for (o, w) in out.iter_mut().zip(&self.alpha[j * c..(j + 1) * c]) {
                *o += k * w;
            }
        }
    }

    fn ready(&self) -> bool {
        self.scale_left == 0 && self.filled == self.m
    }

    /// One KRLS step: the window's feature is in `f`, its kernel vector in `kv`, the
    /// target increment's error in `err`.
    fn learn(&mut self) {
        let (n, d, c) = (self.n, self.settings.max_dictionary, self.c);
        let reg = self.settings.regularization;
        if n == 0 {
            self.dict[..self.dim].copy_from_slice(&self.f);
            self.kinv[0] = 1.0 / (1.0 + reg);
            self.p[0] = 1.0;
            for ch in 0..c {
                self.alpha[ch] = self.err[ch] / (1.0 + reg);
            }
            self.n = 1;
            return;
        }
        // a = K^-1 k; delta = k(f, f) + reg - k . a (the ALD residual).
        for i in 0..n {
            let row = &self.kinv[i * d..i * d + n];
            self.a[i] = dot(row, &self.kv[..n]);
        }
        let ka = dot(&self.kv[..n], &self.a[..n]);
        let delta = 1.0 + reg - ka;
        // The ALD test on the residual without the ridge: with it, delta >= reg always,
        // and a ridge >= nu would admit every window.
        if delta - reg > self.settings.nu && n < d {
            // Grow: K^-1 <- [[delta K^-1 + a a^T, -a], [-a^T, 1]] / delta.
            for i in 0..n {
                for j in 0..n {
                    self.kinv[i * d + j] += self.a[i] * self.a[j] / delta;
                }
                self.kinv[i * d + n] = -self.a[i] / delta;
                self.kinv[n * d + i] = -self.a[i] / delta;
                self.p[i * d + n] = 0.0;
                self.p[n * d + i] = 0.0;
            }
            self.kinv[n * d + n] = 1.0 / delta;
            self.p[n * d + n] = 1.0;
            for i in 0..n {
                for ch in 0..c {
                    self.alpha[i * c + ch] -= self.a[i] * self.err[ch] / delta;
                }
            }
            for ch in 0..c {
                self.alpha[n * c + ch] = self.err[ch] / delta;
            }
            self.dict[n * self.dim..(n + 1) * self.dim].copy_from_slice(&self.f);
            self.n = n + 1;
        } else {
            // Reduced RLS: q = P a / (1 + a^T P a); P <- P - q (P a)^T;
            // alpha <- alpha + K^-1 q e^T.
            for i in 0..n {
                let row = &self.p[i * d..i * d + n];
                self.pa[i] = dot(row, &self.a[..n]);
            }
            let apa = dot(&self.a[..n], &self.pa[..n]);
            let s = 1.0 / (1.0 + apa);
            // P stays exactly symmetric: the upper triangle updated, then mirrored.
            for i in 0..n {
                let t = s * self.pa[i];
                for j in i..n {
                    let v = self.p[i * d + j] - t * self.pa[j];
                    self.p[i * d + j] = v;
                    self.p[j * d + i] = v;
                }
            }
            // q = s P_old a = s pa; K^-1 q into `a` (a is no longer needed).
            for i in 0..n {
                let row = &self.kinv[i * d..i * d + n];
                self.a[i] = s * dot(row, &self.pa[..n]);
            }
            for i in 0..n {
                for ch in 0..c {
                    self.alpha[i * c + ch] += self.a[i] * self.err[ch];
                }
            }
        }
    }
}

impl Predictor for KrlsPredictor {
    fn check_restored(&self) -> Result<(), String> {
        fmu_state::below("head", self.head, self.m)?;
        fmu_state::at_most("filled", self.filled, self.m)?;
        fmu_state::at_most("dictionary size", self.n, self.settings.max_dictionary)
    }

    fn name(&self) -> String {
        format!("krls-{}x{}of{}", self.c, self.lags.taps(), self.m)
    }

    fn observe(&mut self, y: Option<[f64; 3]>) {
        self.observe_aux(y, &[]);
    }

    fn aux_channels(&self) -> usize {
        self.c - 3
    }

    fn observe_aux(&mut self, y: Option<[f64; 3]>, aux: &[f64]) {
        let c = self.c;
        let ready = self.ready();
        let newest = |s: &Self, ch: usize| s.ring[s.head * c + ch];
        if ready {
            let mut f = std::mem::take(&mut self.f);
            let mut kv = std::mem::take(&mut self.kv);
            let mut pred = std::mem::take(&mut self.pred);
            let w = &self.ring[self.head * c..(self.head + self.m) * c];
            self.feature(w, &mut f);
            self.kernel(&f, &mut kv);
            self.increment(&kv, &mut pred);
            for (ch, p) in pred.iter_mut().enumerate() {
                *p += newest(self, ch);
            }
            (self.f, self.kv, self.pred) = (f, kv, pred);
        }
        let mut guessed = false;
        let fallback = |s: &Self, ch: usize| {
            if ready && s.pred[ch].is_finite() {
                s.pred[ch]
            } else if s.filled > 0 {
                newest(s, ch)
            } else {
                0.0
            }
        };
        match y {
            Some(y) if y.iter().all(|v| v.is_finite()) => self.sample[..3].copy_from_slice(&y),
            _ if self.filled > 0 => {
                for ch in 0..3 {
                    self.sample[ch] = fallback(self, ch);
                }
                guessed = true;
            }
            _ => return,
        }
        for k in 0..c - 3 {
            let v = aux.get(k).copied().unwrap_or(f64::NAN);
            self.sample[3 + k] = if v.is_finite() {
                v
            } else {
                guessed = true;
                fallback(self, 3 + k)
            };
        }
        if self.scale_left > 0 && !guessed {
            for ch in 0..c {
                self.sum[ch] += self.sample[ch];
                self.sum2[ch] += self.sample[ch] * self.sample[ch];
            }
            self.scale_left -= 1;
            if self.scale_left == 0 {
                let n = self.scale_count as f64;
                for ch in 0..c {
                    let mean = self.sum[ch] / n;
                    let sd = (self.sum2[ch] / n - mean * mean).max(0.0).sqrt();
                    self.mean[ch] = mean;
                    self.inv_scale[ch] = if sd > 1e-9 { 1.0 / sd } else { 1.0 };
                }
            }
        }
        if ready && !self.frozen && !guessed && self.imputed == 0 {
            for ch in 0..c {
                self.err[ch] = self.sample[ch] - self.pred[ch];
            }
            self.learn();
        }
        if guessed {
            self.imputed = self.m + 1;
        }
        self.imputed = self.imputed.saturating_sub(1);
        self.push();
    }

    fn predict(&mut self, out: &mut [[f64; 3]]) {
        let (c, m) = (self.c, self.m);
        if !self.ready() || self.n == 0 {
            let last = if self.filled > 0 {
                let w = &self.ring[self.head * c..];
                [w[0], w[1], w[2]]
            } else {
                [0.0; 3]
            };
            out.iter_mut().for_each(|o| *o = last);
            return;
        }
        // The work space holds the window newest first with room for K predictions in
        // front: the window of step s starts at (K - s).
        let k = out.len();
        let mut s = std::mem::take(&mut self.scratch);
        s.resize((m + k) * c, 0.0);
        s[k * c..].copy_from_slice(&self.ring[self.head * c..(self.head + m) * c]);
        let (mut f, mut kv, mut inc) = (
            std::mem::take(&mut self.f),
            std::mem::take(&mut self.kv),
            std::mem::take(&mut self.pred),
        );
        for (step, o) in out.iter_mut().enumerate() {
            let start = (k - step) * c;
            self.feature(&s[start..start + m * c], &mut f);
            self.kernel(&f, &mut kv);
            self.increment(&kv, &mut inc);
            for ch in 0..c {
                s[start - c + ch] = s[start + ch] + inc[ch];
            }
            *o = [s[start - c], s[start - c + 1], s[start - c + 2]];
        }
        (self.f, self.kv, self.pred) = (f, kv, inc);
        self.scratch = s;
    }

    fn freeze(&mut self, frozen: bool) {
        self.frozen = frozen;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::predict::var::{RlsPredictor, Structure};
    use crate::rls::RlsSettings;

    /// The logistic map in its chaotic regime on x (y, z constant): a one-step map no
    /// linear predictor can follow, a smooth one a kernel learns.
    fn logistic(n: usize) -> Vec<[f64; 3]> {
        let mut x = 0.3;
        (0..n)
            .map(|_| {
                x = 3.8 * x * (1.0 - x);
                [10.0 * x, 1.0, 2.0]
            })
            .collect()
    }

    fn one_step_rms(p: &mut dyn Predictor, s: &[[f64; 3]], from: usize) -> f64 {
        let mut e = 0.0;
        let mut out = [[0.0; 3]; 1];
        for (k, y) in s.iter().enumerate() {
            if k >= from {
                p.predict(&mut out);
                e += (out[0][0] - y[0]).powi(2);
            }
            p.observe(Some(*y));
        }
        (e / (s.len() - from) as f64).sqrt()
    }

    #[test]
    fn it_learns_a_nonlinear_map_a_linear_predictor_cannot() {
        let s = logistic(3000);
        // A smooth map of one variable: a finer dictionary than the default's (the
        // phantom's windows span many more dimensions).
        let settings = KrlsSettings {
            history_s: 0.02,
            taps: 2,
            nu: 1e-4,
            regularization: 1e-5,
            ..KrlsSettings::default()
        };
        let mut k = KrlsPredictor::new(0, 100.0, settings);
        let mut l = RlsPredictor::new(Structure::Correlated, 4, RlsSettings::default());
        let (ek, el) = (
            one_step_rms(&mut k, &s, 2000),
            one_step_rms(&mut l, &s, 2000),
        );
        assert!(ek < 0.1 * el, "kernel {ek}, linear {el}");
        assert!(k.dictionary_len() <= settings.max_dictionary);
    }

    #[test]
    fn the_dictionary_is_bounded_and_dropouts_coast() {
        let settings = KrlsSettings {
            max_dictionary: 20,
            ..KrlsSettings::default()
        };
        let mut k = KrlsPredictor::new(1, 50.0, settings);
        let mut out = [[0.0; 3]; 5];
        for n in 0..2000 {
            let t = n as f64 / 50.0;
            let y = [(7.0 * t).sin(), (3.0 * t).cos(), 0.1 * t.sin()];
            if n % 97 < 3 {
                k.observe_aux(None, &[f64::NAN]);
            } else {
                k.observe_aux(Some(y), &[(7.0 * t + 0.3).sin()]);
            }
            k.predict(&mut out);
            assert!(out.iter().flatten().all(|v| v.is_finite()), "step {n}");
        }
        assert_eq!(k.dictionary_len(), 20);
        assert_eq!(k.aux_channels(), 1);
    }

    #[test]
    fn settings_outside_their_ranges_are_refused() {
        assert!(KrlsSettings::default().check().is_ok());
        for bad in [
            KrlsSettings {
                taps: 1,
                ..KrlsSettings::default()
            },
            KrlsSettings {
                nu: 1.0,
                ..KrlsSettings::default()
            },
            KrlsSettings {
                max_dictionary: 0,
                ..KrlsSettings::default()
            },
            KrlsSettings {
                history_s: f64::NAN,
                ..KrlsSettings::default()
            },
        ] {
            assert!(bad.check().is_err(), "{bad:?}");
        }
    }
}
