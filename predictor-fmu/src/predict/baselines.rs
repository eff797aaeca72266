//! The baselines the RLS predictor is measured against: the last value held (what a
//! controller without prediction tracks), normalized LMS, and the previous heart cycle
//! (by autocorrelation, or synchronized by beat marks).

use super::period::Autocorrelation;
use super::Predictor;
use crate::horizon::{iterate, Lags, VarModel, Window};

/// The last observation, held over the horizon: what a controller without prediction
/// tracks.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct LastValue {
    #[serde(with = "fmu_state::live")]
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

/// Normalized LMS on the same per-axis AR structure, on the signal's increments: the
/// cheap adaptive baseline. It predicts the next increment from the last M (so with
/// zero weights, where it starts, it is exactly "hold the last value"), normalized by
/// the increments' energy: on raw positions a record's offset (50 mm on the phantom's
/// z) dominated the normalization and the adaptation went along it, worse than holding.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Nlms {
    /// The last M increments (newest first).
    window: Window,
    lags: Lags,
    #[serde(with = "fmu_state::live")]
    w: [Vec<f64>; 3],
    mu: f64,
    #[serde(with = "fmu_state::live")]
    last: Option<[f64; 3]>,
    #[serde(with = "fmu_state::grows")]
    scratch: Vec<[f64; 3]>,
    #[serde(with = "fmu_state::live")]
    frozen: bool,
}

impl Nlms {
    /// Order M, step size mu in (0, 2) (normalized: independent of the signal's scale).
    pub fn new(order: usize, mu: f64) -> Self {
        Nlms {
            window: Window::new(order),
            lags: Lags::dense(order),
            w: [vec![0.0; order], vec![0.0; order], vec![0.0; order]],
            mu,
            last: None,
            scratch: Vec::new(),
            frozen: false,
        }
    }

    fn model(&self) -> VarModel<'_> {
        VarModel::Independent([&self.w[0], &self.w[1], &self.w[2]])
    }
}

impl Predictor for Nlms {
    fn check_restored(&self) -> Result<(), String> {
        self.window.check_restored()
    }

    fn name(&self) -> String {
        format!("nlms-{}", self.window.order())
    }
    fn observe(&mut self, y: Option<[f64; 3]>) {
        let Some(last) = self.last else {
            self.last = y;
            return;
        };
        let d_hat = if self.window.is_full() {
            let w = self.window.newest_first();
            self.model().one_step(self.lags.as_slice(), |i| w[i - 1])
        } else {
            [0.0; 3]
        };
        let d = match y {
            Some(y) => {
                let d = [0, 1, 2].map(|a| y[a] - last[a]);
                if self.window.is_full() && !self.frozen {
                    let win = self.window.newest_first();
                    for a in 0..3 {
                        let norm: f64 = 1e-12 + win.iter().map(|x| x[a] * x[a]).sum::<f64>();
                        let g = self.mu * (d[a] - d_hat[a]) / norm;
                        for (wi, x) in self.w[a].iter_mut().zip(win) {
                            *wi += g * x[a];
                        }
                    }
                }
                d
            }
            // Dropout: coast on the model's increment.
            None => d_hat,
        };
        self.last = Some([0, 1, 2].map(|a| last[a] + d[a]));
        self.window.push(d);
    }
    fn predict(&mut self, out: &mut [[f64; 3]]) {
        let last = self.last.unwrap_or([0.0; 3]);
        if !self.window.is_full() {
            out.iter_mut().for_each(|o| *o = last);
            return;
        }
        // The increments, iterated, then summed onto the last position.
        let mut scratch = std::mem::take(&mut self.scratch);
        iterate(
            self.model(),
            self.lags.as_slice(),
            self.window.newest_first(),
            out,
            &mut scratch,
        );
        self.scratch = scratch;
        let mut y = last;
        for o in out.iter_mut() {
            y = [0, 1, 2].map(|a| y[a] + o[a]);
            *o = y;
        }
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
    #[serde(with = "fmu_state::grows")]
    hist: Vec<[f64; 3]>,
    #[serde(with = "fmu_state::count")]
    period: usize,
    /// The period to a fraction of a sample (the autocorrelation's refined peak; the
    /// beat marks' interval), samples: the shape of the previous cycle is read between
    /// samples, so a beat of 16.7 samples is not rounded to 17.
    #[serde(default, with = "fmu_state::live")]
    period_f: f64,
    #[serde(with = "fmu_state::count")]
    since_estimate: usize,
    /// Beat onsets (s), when known (ECG R-waves; the generator's beat marks).
    beats: Vec<f64>,
    /// Time of the newest sample, s.
    #[serde(with = "fmu_state::live")]
    t: f64,
    /// The sliding autocorrelation of the differenced signal (see [`Autocorrelation`]).
    acf: Autocorrelation,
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
            period_f: (0.5 * rate).round().max(1.0),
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
            self.period_f = (rr * self.rate).max(1.0);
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
                if let Some(p) = self.acf.refined_period() {
                    self.period = p.round() as usize;
                    self.period_f = p;
                }
            }
        }
    }
    fn predict(&mut self, out: &mut [[f64; 3]]) {
        let n = self.hist.len();
        let t = self.period_f.max(1.0);
        let Some(&now) = self.hist.last() else {
            out.iter_mut().for_each(|o| *o = [0.0; 3]);
            return;
        };
        if (n as f64) <= t + 1.0 {
            out.iter_mut().for_each(|o| *o = now);
            return;
        }
        // The history at a fractional index, linear between samples.
        let at = |x: f64| -> [f64; 3] {
            let x = x.clamp(0.0, (n - 1) as f64);
            let i = (x.floor() as usize).min(n - 1);
            let j = (i + 1).min(n - 1);
            let u = x - i as f64;
            let (a, b) = (self.hist[i], self.hist[j]);
            [0, 1, 2].map(|k| a[k] + u * (b[k] - a[k]))
        };
        let newest = (n - 1) as f64;
        let base = at(newest - t);
        for (k, o) in out.iter_mut().enumerate() {
            // y_{n+k+1-T}, wrapping into the cycle before when the horizon exceeds it.
            let mut x = newest + (k + 1) as f64 - t;
            while x > newest {
                x -= t;
            }
            let past = at(x);
            *o = [0, 1, 2].map(|a| now[a] + past[a] - base[a]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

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
}
