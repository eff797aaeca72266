//! Running a predictor on a decimated signal and giving its horizon back at any time.
//!
//! The 2 kHz input is low-pass filtered (a linear-phase windowed-sinc FIR, so it does
//! not alias) and kept every D-th sample. The FIR delays the signal by (L-1)/2 input
//! samples; the delay is known, so each decimated sample carries the time it stands
//! for, and a horizon requested at wall-clock lead times is read from the predicted
//! low-rate sequence (with the last filtered samples before it) by cubic
//! (Catmull-Rom) interpolation at those times.

use crate::predict::Predictor;
use std::f64::consts::PI;

/// Decimation and anti-aliasing settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MultirateSettings {
    /// Decimation factor D >= 1. Default 15 (2 kHz to 133 Hz, the paper's optimum).
    pub factor: usize,
    /// FIR length as a multiple of D (L = taps_per_factor x D + 1). Default
    /// [`DEFAULT_AA_TAPS`].
    pub taps_per_factor: usize,
    /// Cut-off as a fraction of the decimated Nyquist frequency. Default 0.8.
    pub cutoff: f64,
}

/// The anti-aliasing FIR's default length in multiples of D: 2 (31 taps at D = 15, a
/// group delay of 7.5 ms). Chosen in the loop on both records, where the delay is what
/// costs: RMS tracking with rls-correlated 0.339 / 0.345 / 0.364 mm for 1 / 2 / 4 on
/// the default record, 0.244 / 0.250 / 0.263 on the phantom; off line at 52.5 ms 2 is
/// the best (0.327 / 0.321 / 0.329). 1 would pass a 120 Hz tone at 0.65 (aliased to
/// 13 Hz, in the heart's band); 2 damps it to 0.23 and 200 Hz to 0.005.
pub const DEFAULT_AA_TAPS: usize = 2;

impl Default for MultirateSettings {
    fn default() -> Self {
        MultirateSettings {
            factor: 15,
            taps_per_factor: DEFAULT_AA_TAPS,
            cutoff: 0.8,
        }
    }
}

/// A decimating FIR filter for 3-D samples.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Decimator {
    factor: usize,
    taps: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    ring: Vec<[f64; 3]>,
    #[serde(with = "fmu_state::count")]
    pos: usize,
    #[serde(with = "fmu_state::count")]
    count: usize,
    /// Further channels (a record's auxiliary points, ECG, ...), filtered alike:
    /// `aux_n` of them per tap, in a ring beside the POI's.
    #[serde(default)]
    aux_n: usize,
    #[serde(default, with = "fmu_state::live")]
    aux_ring: Vec<f64>,
}

impl Decimator {
    pub fn new(s: &MultirateSettings) -> Self {
        let d = s.factor.max(1);
        let taps = if d == 1 {
            vec![1.0]
        } else {
            design_lowpass(s.taps_per_factor.max(1) * d + 1, s.cutoff * 0.5 / d as f64)
        };
        Decimator {
            factor: d,
            ring: vec![[f64::NAN; 3]; taps.len()],
            taps,
            pos: 0,
            count: 0,
            aux_n: 0,
            aux_ring: Vec::new(),
        }
    }

    /// Filter `n` further channels too (see [`Decimator::push_with`]).
    pub fn with_aux(mut self, n: usize) -> Self {
        self.aux_n = n;
        self.aux_ring = vec![f64::NAN; n * self.taps.len()];
        self
    }

    /// [`Decimator::push`] with the further channels of the same instant (NaN where
    /// missing); at a decimated instant their filtered values go to `aux_out`, NaN for
    /// a channel with less than half the filter's weight present.
    pub fn push_with(
        &mut self,
        y: [f64; 3],
        aux: &[f64],
        aux_out: &mut [f64],
    ) -> Option<Option<[f64; 3]>> {
        let n = self.aux_n;
        if n > 0 {
            let at = self.pos * n;
            for (k, slot) in self.aux_ring[at..at + n].iter_mut().enumerate() {
                *slot = aux.get(k).copied().unwrap_or(f64::NAN);
            }
        }
        let pos_before = self.pos;
        let out = self.push(y);
        if out.is_some() && n > 0 {
            let l = self.taps.len();
            let newest = pos_before; // the slot just written
            for (c, o) in aux_out.iter_mut().enumerate().take(n) {
                let (mut acc, mut wsum) = (0.0, 0.0);
                for (k, tap) in self.taps.iter().enumerate() {
                    let v = self.aux_ring[((newest + l - k) % l) * n + c];
                    if v.is_nan() {
                        continue;
                    }
                    wsum += tap;
                    acc += tap * v;
                }
                *o = if wsum > 0.5 { acc / wsum } else { f64::NAN };
            }
        }
        out
    }

    /// Its counters in range after a restore.
    pub fn check_restored(&self) -> Result<(), String> {
        fmu_state::below("decimator position", self.pos, self.ring.len())
    }

    /// Delay of the filter, in input samples.
    pub fn delay(&self) -> f64 {
        (self.taps.len() - 1) as f64 / 2.0
    }

    pub fn factor(&self) -> usize {
        self.factor
    }

    pub fn taps(&self) -> &[f64] {
        &self.taps
    }

    /// Push an input sample (NaN for a dropout). Every D-th call returns the filtered
    /// sample: Some(None) if too much of the window was missing, Some(Some(y)) else.
    pub fn push(&mut self, y: [f64; 3]) -> Option<Option<[f64; 3]>> {
        self.ring[self.pos] = y;
        self.pos = (self.pos + 1) % self.ring.len();
        self.count += 1;
        if self.count % self.factor != 0 {
            return None;
        }
        // Convolve; missing samples are skipped and the gain renormalised, refused if
        // less than half the filter's weight is present.
        let l = self.taps.len();
        let mut acc = [0.0; 3];
        let mut wsum = 0.0;
        for (k, tap) in self.taps.iter().enumerate() {
            let x = self.ring[(self.pos + l - 1 - k) % l];
            if x[0].is_nan() || x[1].is_nan() || x[2].is_nan() {
                continue;
            }
            wsum += tap;
            for a in 0..3 {
                acc[a] += tap * x[a];
            }
        }
        Some(if wsum > 0.5 {
            Some(acc.map(|v| v / wsum))
        } else {
            None
        })
    }
}

/// A Blackman-windowed sinc low-pass of `len` taps with cut-off `fc` (cycles per
/// sample), unit DC gain.
pub fn design_lowpass(len: usize, fc: f64) -> Vec<f64> {
    let m = (len - 1) as f64;
    let mut h: Vec<f64> = (0..len)
        .map(|i| {
            let x = i as f64 - m / 2.0;
            let sinc = if x == 0.0 {
                2.0 * fc
            } else {
                (2.0 * PI * fc * x).sin() / (PI * x)
            };
            let w = 0.42 - 0.5 * (2.0 * PI * i as f64 / m).cos()
                + 0.08 * (4.0 * PI * i as f64 / m).cos();
            sinc * w
        })
        .collect();
    let s: f64 = h.iter().sum();
    h.iter_mut().for_each(|v| *v /= s);
    h
}

/// Cubic interpolation through p0..p3 at u in [0, 1] between p1 and p2 (Catmull-Rom).
fn catmull_rom(p0: f64, p1: f64, p2: f64, p3: f64, u: f64) -> f64 {
    0.5 * ((2.0 * p1)
        + (-p0 + p2) * u
        + (2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3) * u * u
        + (-p0 + 3.0 * p1 - 3.0 * p2 + p3) * u * u * u)
}

/// A predictor run on the decimated signal, queried at the input rate. `P` is a boxed
/// predictor for experiments, or [`crate::predict::AnyPredictor`] where the whole
/// thing must be saved and restored (an FMU's state).
#[derive(Clone, serde::Serialize, serde::Deserialize)]
pub struct Multirate<P = Box<dyn Predictor>> {
    pub inner: P,
    dec: Decimator,
    /// Input sample period, s.
    dt: f64,
    /// Time of the newest input sample, s.
    #[serde(with = "fmu_state::live")]
    now: f64,
    /// Time the newest decimated sample stands for, s.
    #[serde(with = "fmu_state::live")]
    t_low: f64,
    /// The last decimated samples (oldest first): enough to interpolate back over the
    /// filter delay.
    #[serde(with = "fmu_state::grows")]
    recent: Vec<[f64; 3]>,
    keep: usize,
    /// The predicted low-rate sequence, valid until the next decimated sample (the
    /// predictor does not change between them, so a 2 kHz caller asks it once per
    /// decimated sample, not every step).
    #[serde(with = "fmu_state::grows")]
    seq: Vec<[f64; 3]>,
    #[serde(default, with = "fmu_state::live")]
    seq_valid: bool,
    /// The further channels of the newest decimated sample.
    #[serde(default, with = "fmu_state::live")]
    aux_low: Vec<f64>,
    /// The skill watch: how the predictor's predictions over the next `watch_leads`
    /// low-rate samples compared with holding, as each of those samples came.
    skill: Option<crate::skill::Skill>,
    #[serde(default)]
    watch: Watch,
}

/// The predictions and real samples the skill watch compares, in rings indexed by
/// the decimated-sample count (allocated once by [`Multirate::watch_skill`]).
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
struct Watch {
    leads: usize,
    #[serde(with = "fmu_state::count")]
    n: usize,
    /// Sequence made at sample m: `preds[(m % (leads + 1)) * leads ..][..leads]`.
    #[serde(with = "fmu_state::live")]
    preds: Vec<[f64; 3]>,
    #[serde(with = "fmu_state::live")]
    made: Vec<bool>,
    #[serde(with = "fmu_state::live")]
    real: Vec<Option<[f64; 3]>>,
}

impl Watch {
    /// Squared errors of the predictor and of holding for sample `y` (the newest),
    /// each the mean over the leads 1..=leads whose prediction and base exist.
    fn score(&self, y: &[f64; 3]) -> Option<(f64, f64)> {
        let ring = self.leads + 1;
        let (mut ep, mut eh, mut count) = (0.0, 0.0, 0);
        for k in 1..=self.leads.min(self.n) {
            let m = (self.n - k) % ring;
            let (Some(base), true) = (self.real[m], self.made[m]) else {
                continue;
            };
            let p = self.preds[m * self.leads + k - 1];
            ep += (0..3).map(|a| (y[a] - p[a]).powi(2)).sum::<f64>();
            eh += (0..3).map(|a| (y[a] - base[a]).powi(2)).sum::<f64>();
            count += 1;
        }
        (count > 0).then(|| (ep / count as f64, eh / count as f64))
    }
}

impl<P: Predictor> Multirate<P> {
    /// `inner` runs at input_rate / factor.
    pub fn new(inner: P, input_rate: f64, s: &MultirateSettings) -> Self {
        // The further channels the predictor regresses on are decimated alike.
        let aux = inner.aux_channels();
        let dec = Decimator::new(s).with_aux(aux);
        let keep = (dec.delay() / dec.factor() as f64).ceil() as usize + 3;
        Multirate {
            inner,
            keep,
            dec,
            dt: 1.0 / input_rate,
            now: f64::NAN,
            t_low: f64::NAN,
            recent: Vec::with_capacity(keep),
            seq: Vec::new(),
            seq_valid: false,
            skill: None,
            watch: Watch::default(),
            aux_low: vec![f64::NAN; aux],
        }
    }

    /// The counters of the decimator, the skill watch and the predictor in range, after
    /// a saved FMU state was restored.
    pub fn check_restored(&self) -> Result<(), String> {
        self.dec.check_restored()?;
        if let Some(s) = &self.skill {
            s.check_restored()?;
        }
        self.inner.check_restored()
    }

    /// Watch the predictor's error over the leads up to `horizon` seconds against
    /// holding the last sample over the same leads, averaged over `seconds` (see
    /// [`crate::skill`]).
    pub fn watch_skill(&mut self, seconds: f64, horizon: f64) {
        let rate = 1.0 / self.low_rate_period();
        let leads = ((horizon * rate).ceil() as usize).clamp(1, 200);
        self.skill = Some(crate::skill::Skill::new(seconds, rate));
        self.watch = Watch {
            leads,
            n: 0,
            preds: vec![[0.0; 3]; (leads + 1) * leads],
            made: vec![false; leads + 1],
            real: vec![None; leads + 1],
        };
    }

    /// Keep the newest decimated sample and the predictor's sequence from it (the
    /// same predictions `horizon_at` reads, so they are made once).
    fn remember(&mut self, low: Option<[f64; 3]>) {
        let slot = self.watch.n % (self.watch.leads + 1);
        self.watch.real[slot] = low;
        let ready = self.inner_ready();
        let leads = self.watch.leads;
        let seq = &mut self.watch.preds[slot * leads..(slot + 1) * leads];
        if ready {
            self.inner.predict(seq);
        }
        self.watch.made[slot] = ready;
        self.watch.n += 1;
    }

    /// Whether the predictor has seen a sample to predict from.
    fn inner_ready(&self) -> bool {
        !self.recent.is_empty() || self.watch.real.iter().any(Option::is_some)
    }

    /// The watch's verdict and figures, if watched.
    pub fn skill(&self) -> Option<&crate::skill::Skill> {
        self.skill.as_ref()
    }

    /// Whether a decimated sample has reached the predictor yet.
    pub fn has_output(&self) -> bool {
        !self.recent.is_empty()
    }

    pub fn low_rate_period(&self) -> f64 {
        self.dt * self.dec.factor() as f64
    }

    /// Feed an input sample at time `t` (NaN components for a dropout). Returns true
    /// when a decimated sample reached the predictor.
    pub fn observe(&mut self, t: f64, y: [f64; 3]) -> bool {
        self.observe_with(t, y, &[])
    }

    /// [`Multirate::observe`] with the further channels of the same instant.
    pub fn observe_with(&mut self, t: f64, y: [f64; 3], aux: &[f64]) -> bool {
        self.now = t;
        let mut aux_low = std::mem::take(&mut self.aux_low);
        let pushed = self.dec.push_with(y, aux, &mut aux_low);
        self.aux_low = aux_low;
        match pushed {
            None => false,
            Some(low) => {
                if let (Some(s), Some(y)) = (self.skill.as_mut(), low) {
                    if let Some((ep, eh)) = self.watch.score(&y) {
                        s.observe_errors(ep, eh);
                    }
                }
                if self.aux_low.is_empty() {
                    self.inner.observe(low);
                } else {
                    self.inner.observe_aux(low, &self.aux_low);
                }
                self.seq_valid = false;
                if self.skill.is_some() {
                    self.remember(low);
                }
                self.t_low = t - self.dec.delay() * self.dt;
                let kept = low.or_else(|| self.recent.last().copied());
                if let Some(v) = kept {
                    if self.recent.len() == self.keep {
                        self.recent.remove(0);
                    }
                    self.recent.push(v);
                }
                true
            }
        }
    }

    /// Positions at `now + lead` for each lead (s) into `out`; false (and `out` left as
    /// it was) while no decimated sample has reached the predictor (a record that
    /// starts with dropouts).
    pub fn horizon_at(&mut self, leads: &[f64], out: &mut [[f64; 3]]) -> bool {
        if self.recent.is_empty() {
            return false;
        }
        let t_low = self.low_rate_period();
        let max_lead = leads.iter().cloned().fold(0.0, f64::max);
        // The newest input is at most a filter delay and a factor of samples after the
        // newest decimated one: bounded so, a restored state's times never size `pred`.
        let since = (self.dec.delay() + self.dec.factor() as f64) * self.dt;
        let ahead = (self.now - self.t_low).clamp(0.0, since) + max_lead;
        let k = (ahead / t_low).ceil().max(0.0) as usize + 2;
        let mut pred = std::mem::take(&mut self.seq);
        if !self.seq_valid || pred.len() < k {
            // One more than needed now: the next steps before the next decimated
            // sample reach at most one low-rate sample further.
            pred.resize(k + 1, [0.0; 3]);
            self.inner.predict(&mut pred);
            self.seq_valid = true;
        }
        let k = pred.len();
        // Sequence: recent[..] (ending at t_low) then the predictions.
        let r = self.recent.len();
        let at = |j: isize| -> [f64; 3] {
            // j = 0 is the newest decimated sample, j > 0 predictions, j < 0 history.
            if j <= 0 {
                let idx = r as isize - 1 + j;
                self.recent[idx.clamp(0, r as isize - 1) as usize]
            } else {
                pred[(j as usize - 1).min(k - 1)]
            }
        };
        for (o, &lead) in out.iter_mut().zip(leads) {
            let x = (self.now + lead - self.t_low) / t_low;
            let j = x.floor() as isize;
            let u = x - j as f64;
            let (p0, p1, p2, p3) = (at(j - 1), at(j), at(j + 1), at(j + 2));
            *o = [0, 1, 2].map(|a| catmull_rom(p0[a], p1[a], p2[a], p3[a], u));
        }
        self.seq = pred;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Extrapolates the last two samples linearly: exact on a ramp.
    struct Linear(Vec<[f64; 3]>);
    impl Predictor for Linear {
        fn name(&self) -> String {
            "linear".into()
        }
        fn observe(&mut self, y: Option<[f64; 3]>) {
            self.0.extend(y);
        }
        fn predict(&mut self, out: &mut [[f64; 3]]) {
            let n = self.0.len();
            let (a, b) = (self.0[n - 2], self.0[n - 1]);
            for (k, o) in out.iter_mut().enumerate() {
                *o = [0, 1, 2].map(|i| b[i] + (k + 1) as f64 * (b[i] - a[i]));
            }
        }
    }

    fn amplitude_after(freq: f64, s: MultirateSettings) -> f64 {
        let fs = 2000.0;
        let mut d = Decimator::new(&s);
        let mut out = Vec::new();
        for k in 0..40_000 {
            let v = (2.0 * PI * freq * k as f64 / fs).sin();
            if let Some(Some(y)) = d.push([v, 0.0, 0.0]) {
                out.push(y[0]);
            }
        }
        let tail = &out[out.len() / 2..];
        tail.iter().fold(0.0f64, |m, v| m.max(v.abs()))
    }

    #[test]
    fn the_default_short_filter_keeps_the_band_and_damps_what_would_alias() {
        // 2 D + 1 taps: the heart's band passes, 200 Hz (which would alias to 67 Hz)
        // is 46 dB down, 120 Hz (to 13 Hz) only 13 dB: the price of a 7.5 ms delay
        // instead of 30 ms (see DEFAULT_AA_TAPS).
        let s = MultirateSettings::default();
        assert_eq!(s.taps_per_factor, 2);
        assert!(amplitude_after(10.0, s) > 0.98);
        assert!(amplitude_after(25.0, s) > 0.9);
        assert!(amplitude_after(120.0, s) < 0.25);
        assert!(amplitude_after(200.0, s) < 0.01);
    }

    #[test]
    fn decimation_keeps_the_band_and_does_not_alias_a_tone() {
        // 133 Hz after decimation: Nyquist 66.7 Hz. Heart content (< 25 Hz) passes...
        // (a filter of 8 D + 1 taps: the delay the loop's default avoids buys this)
        let s = MultirateSettings {
            taps_per_factor: 8,
            ..MultirateSettings::default()
        };
        assert!(amplitude_after(10.0, s) > 0.97);
        assert!(amplitude_after(25.0, s) > 0.85);
        // ... a tone at 120 Hz would alias to 13 Hz, into the heart band; it must not.
        let alias = amplitude_after(120.0, s);
        assert!(alias < 0.02, "aliased amplitude {alias}"); // 34 dB down
        assert!(amplitude_after(300.0, s) < 0.01);
    }

    #[test]
    fn horizon_interpolates_the_delayed_low_rate_signal() {
        // A ramp through the linear-phase filter is the ramp delayed: the past part of
        // the horizon (before the newest decimated sample) gives it back exactly.
        let fs = 2000.0;
        let mut m = Multirate::new(Linear(Vec::new()), fs, &MultirateSettings::default());
        for k in 0..4000 {
            let t = k as f64 / fs;
            m.observe(t, [t, 0.0, 0.0]);
        }
        let now = 3999.0 / fs;
        // The newest decimated sample came at input 3989 and stands for `delay` before.
        let t_low = (3989.0 - m.dec.delay()) / fs;
        let leads = [t_low - now, t_low - now - 0.004, 0.0, 0.05];
        let mut out = [[0.0; 3]; 4];
        assert!(m.horizon_at(&leads, &mut out));
        for (o, l) in out.iter().zip(leads) {
            assert!((o[0] - (now + l)).abs() < 1e-9, "lead {l}: {o:?}");
        }
    }

    #[test]
    fn a_record_that_starts_with_dropouts_has_no_horizon_yet() {
        // Before any decimated sample got through, there is nothing to interpolate
        // (this used to panic on the empty history).
        let mut m = Multirate::new(Linear(Vec::new()), 2000.0, &MultirateSettings::default());
        for k in 0..200 {
            m.observe(k as f64 / 2000.0, [f64::NAN; 3]);
        }
        assert!(!m.has_output());
        let mut out = [[7.0; 3]; 2];
        assert!(!m.horizon_at(&[0.0, 0.01], &mut out));
        assert_eq!(out, [[7.0; 3]; 2]);
    }

    #[test]
    fn factor_one_is_the_identity() {
        let mut d = Decimator::new(&MultirateSettings {
            factor: 1,
            ..Default::default()
        });
        assert_eq!(d.push([1.0, 2.0, 3.0]), Some(Some([1.0, 2.0, 3.0])));
        assert_eq!(d.delay(), 0.0);
    }
}
