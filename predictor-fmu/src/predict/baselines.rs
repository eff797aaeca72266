//! The baselines the RLS predictor is measured against: the last value held (what a
//! controller without prediction tracks), normalized LMS, and the previous heart cycle
//! (by autocorrelation, or synchronized by beat marks).

use super::Predictor;
use crate::horizon::{iterate, VarModel, Window};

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
