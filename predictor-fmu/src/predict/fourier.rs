//! An adaptive Fourier-series predictor: heart and breathing as two quasi-periodic
//! components whose phases, frequencies and Fourier coefficients an extended Kalman
//! filter tracks (after Ginhoux et al., IEEE T-RO 2005, and Yuen et al., IJRR 2009).
//!
//! State: heart phase and frequency, breathing phase and frequency, an offset per axis,
//! and a_k, b_k per axis for `heart_harmonics` heart and `resp_harmonics` breathing
//! harmonics. The model is y = c + sum a_k cos(k theta) + b_k sin(k theta) for each
//! component; phases advance at their frequencies, everything else is a random walk.
//! The horizon is the series evaluated at the extrapolated phases.
//!
//! It starts from the record, not from fixed rates: for the first `warmup` seconds it
//! holds the last sample while a sliding autocorrelation finds the beat's period
//! ([`super::period`]), and starts the EKF at that heart rate. It re-acquires when it
//! has lost lock: when its one-step error stays above holding the last sample's for
//! `relock` seconds, it starts again from the autocorrelation's current period.

use super::Predictor;
use nalgebra::{DMatrix, DVector, Matrix3};
use std::f64::consts::PI;

/// Settings of the Fourier/EKF predictor.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FourierSettings {
    /// Initial heart rate, Hz. Default 2 (the paper's data; give the ECG's rate if known).
    pub heart_hz: f64,
    /// Initial breathing rate, Hz. Default 0.3 (a ventilator's is known).
    pub resp_hz: f64,
    /// Harmonics of the heartbeat. Default 8 (five significant in the paper's data; 8
    /// predicted better on the default record).
    pub heart_harmonics: usize,
    /// Harmonics of breathing. Default 2.
    pub resp_harmonics: usize,
    /// Measurement noise SD, mm. Default 0.3, chosen on both records (0.1 fitted the
    /// generator's 0.07 mm noise, but on the phantom's stereo depth, with its sharp
    /// systolic jumps, it let the phase run off: 1.43 mm at 40 ms, worse than holding;
    /// 0.3: 0.53 there, 0.38 instead of 0.36 mm at 52.5 ms on the default record).
    pub noise: f64,
    /// Random-walk SD of the heart frequency, Hz per sqrt(s). Default 0.5 (fast: the
    /// beat-to-beat variability is followed as phase jitter).
    pub heart_hz_walk: f64,
    /// Random-walk SD of the breathing frequency, Hz per sqrt(s). Default 0.005.
    pub resp_hz_walk: f64,
    /// Random-walk SD of the coefficients and offsets, mm per sqrt(s). Default 0.2.
    pub coef_walk: f64,
    /// Seconds of signal the heart rate is estimated from before the EKF starts
    /// (`heart_hz` is the fallback when no period is found). Default 4.
    pub warmup: f64,
    /// Seconds of one-step error above holding's after which the filter starts again.
    /// Default 2.
    pub relock: f64,
}

impl Default for FourierSettings {
    fn default() -> Self {
        FourierSettings {
            heart_hz: 2.0,
            resp_hz: 0.3,
            heart_harmonics: 8,
            resp_harmonics: 2,
            noise: 0.3,
            heart_hz_walk: 0.5,
            resp_hz_walk: 0.005,
            coef_walk: 0.2,
            warmup: 4.0,
            relock: 2.0,
        }
    }
}

/// The predictor.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct FourierEkf {
    s: FourierSettings,
    dt: f64,
    #[serde(with = "fmu_state::live")]
    x: DVector<f64>,
    #[serde(with = "fmu_state::live")]
    p: DMatrix<f64>,
    q: DVector<f64>,
    #[serde(with = "fmu_state::live")]
    started: bool,
    /// Samples seen, the heart period's autocorrelation, the last sample, the errors
    /// compared for re-acquiring (EW mean squares, one-step, EKF and hold), and how
    /// often it restarted.
    #[serde(default, with = "fmu_state::count")]
    seen: usize,
    acf: Option<super::period::Autocorrelation>,
    #[serde(default, with = "fmu_state::live")]
    last: Option<[f64; 3]>,
    #[serde(default, with = "fmu_state::live")]
    err_ekf: f64,
    #[serde(default, with = "fmu_state::live")]
    err_hold: f64,
    #[serde(default, with = "fmu_state::count")]
    bad: usize,
    #[serde(default, with = "fmu_state::count")]
    pub restarts: usize,
    /// Work space of the measurement update (H, H P, the gain), made once.
    #[serde(skip)]
    work: EkfWork,
}

/// The buffers of one EKF update, kept so an update allocates nothing.
#[derive(Debug, Clone, Default)]
struct EkfWork {
    h: DMatrix<f64>,
    hp: DMatrix<f64>,
    k: DMatrix<f64>,
}

const TH: usize = 0; // heart phase
const WH: usize = 1; // heart angular frequency
const TR: usize = 2; // breathing phase
const WR: usize = 3; // breathing angular frequency
const C0: usize = 4; // offsets x, y, z

impl FourierEkf {
    /// For samples at `rate` Hz.
    pub fn new(rate: f64, s: FourierSettings) -> Self {
        let nh = s.heart_harmonics;
        let nr = s.resp_harmonics;
        let n = C0 + 3 + 6 * (nh + nr);
        let dt = 1.0 / rate;
        let mut x = DVector::zeros(n);
        x[WH] = 2.0 * PI * s.heart_hz;
        x[WR] = 2.0 * PI * s.resp_hz;
        let mut p0 = DVector::from_element(n, 4.0); // coefficients: (2 mm)^2
        p0[TH] = PI * PI;
        p0[TR] = PI * PI;
        p0[WH] = (2.0 * PI * 0.3f64).powi(2);
        p0[WR] = (2.0 * PI * 0.05f64).powi(2);
        for a in 0..3 {
            p0[C0 + a] = 25.0;
        }
        let mut q = DVector::from_element(n, s.coef_walk.powi(2) * dt);
        q[TH] = 1e-8;
        q[TR] = 1e-8;
        q[WH] = (2.0 * PI * s.heart_hz_walk).powi(2) * dt;
        q[WR] = (2.0 * PI * s.resp_hz_walk).powi(2) * dt;
        let (lo, hi) = (
            ((0.25 * rate) as usize).max(1),
            ((2.0 * rate) as usize).max(2),
        );
        let win = ((s.warmup * rate) as usize).max(2 * hi);
        FourierEkf {
            s,
            dt,
            x,
            p: DMatrix::from_diagonal(&p0),
            q,
            started: false,
            seen: 0,
            acf: Some(super::period::Autocorrelation::new(lo, hi.max(lo), win - 1)),
            last: None,
            err_ekf: 0.0,
            err_hold: 0.0,
            bad: 0,
            restarts: 0,
            work: EkfWork::default(),
        }
    }

    /// Index of a_k (b_k follows) of `axis` for heart harmonic k (1-based) or breathing.
    fn coef(&self, heart: bool, k: usize, axis: usize) -> usize {
        let base = C0 + 3 + if heart { 0 } else { 6 * self.s.heart_harmonics };
        base + 6 * (k - 1) + 2 * axis
    }

    /// The series at phases (th, tr), and optionally its Jacobian rows.
    fn measure(&self, th: f64, tr: f64, jac: Option<&mut DMatrix<f64>>) -> [f64; 3] {
        let mut y = [self.x[C0], self.x[C0 + 1], self.x[C0 + 2]];
        let mut j = jac;
        for (heart, count, theta, col) in [
            (true, self.s.heart_harmonics, th, TH),
            (false, self.s.resp_harmonics, tr, TR),
        ] {
            for k in 1..=count {
                let (sn, cs) = (k as f64 * theta).sin_cos();
                for (axis, ya) in y.iter_mut().enumerate() {
                    let i = self.coef(heart, k, axis);
                    let (a, b) = (self.x[i], self.x[i + 1]);
                    *ya += a * cs + b * sn;
                    if let Some(h) = j.as_deref_mut() {
                        h[(axis, i)] = cs;
                        h[(axis, i + 1)] = sn;
                        h[(axis, col)] += k as f64 * (-a * sn + b * cs);
                    }
                }
            }
        }
        if let Some(h) = j {
            for axis in 0..3 {
                h[(axis, C0 + axis)] = 1.0;
            }
        }
        y
    }

    /// Start (or start again) at the autocorrelation's heart period, offsets at `y`.
    fn start(&mut self, y: [f64; 3]) {
        let rate = 1.0 / self.dt;
        let heart_hz = self
            .acf
            .as_ref()
            .filter(|a| a.ready())
            .and_then(|a| a.refined_period())
            .map_or(self.s.heart_hz, |p| rate / p);
        let fresh = FourierEkf::new(rate, FourierSettings { heart_hz, ..self.s });
        self.x.copy_from(&fresh.x);
        self.p.copy_from(&fresh.p);
        self.q.copy_from(&fresh.q);
        for (a, v) in y.iter().enumerate() {
            self.x[C0 + a] = *v;
        }
        // Only the harmonics the rate resolves: k f0 below 0.8 of the Nyquist frequency
        // (a 25 Hz record's 1.5 Hz beat has 6, not 8). The others stay zero: no
        // uncertainty, no walk, so the update never moves them.
        let top = 0.8 * 0.5 * rate;
        for (heart, count, f0) in [
            (true, self.s.heart_harmonics, heart_hz),
            (false, self.s.resp_harmonics, self.s.resp_hz),
        ] {
            for k in 1..=count {
                if k as f64 * f0 <= top {
                    continue;
                }
                for axis in 0..3 {
                    let i = self.coef(heart, k, axis);
                    for j in [i, i + 1] {
                        self.x[j] = 0.0;
                        self.q[j] = 0.0;
                        self.p.row_mut(j).fill(0.0);
                        self.p.column_mut(j).fill(0.0);
                    }
                }
            }
        }
        self.started = true;
        (self.err_ekf, self.err_hold, self.bad) = (0.0, 0.0, 0);
    }

    /// Compare the one-step prediction (the state after the time update) with holding
    /// the last sample; after `relock` seconds worse, start again.
    fn watch_lock(&mut self, y: &[f64; 3]) {
        let Some(last) = self.last else { return };
        let pred = self.measure(self.x[TH], self.x[TR], None);
        let e = |p: &[f64; 3]| (0..3).map(|a| (y[a] - p[a]).powi(2)).sum::<f64>();
        let alpha = (self.dt / self.s.relock.max(self.dt)).min(1.0);
        self.err_ekf += alpha * (e(&pred) - self.err_ekf);
        self.err_hold += alpha * (e(&last) - self.err_hold);
        self.bad = if self.err_ekf > self.err_hold {
            self.bad + 1
        } else {
            0
        };
        if self.bad as f64 * self.dt > self.s.relock {
            self.restarts += 1;
            self.start(*y);
        }
    }

    /// Time update: phases advance by their frequencies over dt.
    fn propagate(&mut self) {
        let dt = self.dt;
        self.x[TH] = (self.x[TH] + self.x[WH] * dt).rem_euclid(2.0 * PI);
        self.x[TR] = (self.x[TR] + self.x[WR] * dt).rem_euclid(2.0 * PI);
        // P = F P F^T + Q with F = I + dt (e_TH e_WH^T + e_TR e_WR^T).
        let n = self.p.nrows();
        for (t, w) in [(TH, WH), (TR, WR)] {
            for j in 0..n {
                let v = self.p[(w, j)];
                self.p[(t, j)] += dt * v;
            }
            for i in 0..n {
                let v = self.p[(i, w)];
                self.p[(i, t)] += dt * v;
            }
        }
        for i in 0..self.q.len() {
            self.p[(i, i)] += self.q[i];
        }
    }
}

impl Predictor for FourierEkf {
    fn name(&self) -> String {
        "fourier-ekf".into()
    }

    fn observe(&mut self, y: Option<[f64; 3]>) {
        if let (Some(y), Some(l)) = (y, self.last) {
            if let Some(acf) = self.acf.as_mut() {
                acf.push((0..3).map(|a| y[a] - l[a]).sum());
            }
        }
        if !self.started {
            let Some(y) = y else { return };
            self.last = Some(y);
            self.seen += 1;
            if self.seen as f64 * self.dt >= self.s.warmup {
                self.start(y);
            }
            return;
        }
        self.propagate();
        let Some(y) = y else { return };
        self.watch_lock(&y);
        self.last = Some(y);
        let n = self.x.len();
        let mut w = std::mem::take(&mut self.work);
        if w.h.ncols() != n {
            // Once per predictor (or after its state was restored), never per sample.
            w = EkfWork {
                h: DMatrix::zeros(3, n),
                hp: DMatrix::zeros(3, n),
                k: DMatrix::zeros(n, 3),
            };
        }
        w.h.fill(0.0);
        let pred = self.measure(self.x[TH], self.x[TR], Some(&mut w.h));
        // H P (3 x n); P is symmetric, so P H^T is its transpose.
        w.hp.gemm(1.0, &w.h, &self.p, 0.0);
        let mut s = Matrix3::from_diagonal_element(self.s.noise.powi(2));
        for a in 0..3 {
            for b in 0..3 {
                s[(a, b)] += (0..n).map(|j| w.hp[(a, j)] * w.h[(b, j)]).sum::<f64>();
            }
        }
        let Some(s_inv) = s.try_inverse() else {
            self.work = w;
            return;
        };
        // K = P H^T S^-1 (n x 3).
        for i in 0..n {
            for b in 0..3 {
                w.k[(i, b)] = (0..3).map(|a| w.hp[(a, i)] * s_inv[(a, b)]).sum();
            }
        }
        let innov = [0, 1, 2].map(|a| y[a] - pred[a]);
        for i in 0..n {
            self.x[i] += (0..3).map(|a| w.k[(i, a)] * innov[a]).sum::<f64>();
        }
        // P = P - K H P, symmetrized.
        for j in 0..n {
            for i in 0..n {
                self.p[(i, j)] -= (0..3).map(|a| w.k[(i, a)] * w.hp[(a, j)]).sum::<f64>();
            }
        }
        for j in 0..n {
            for i in 0..j {
                let m = 0.5 * (self.p[(i, j)] + self.p[(j, i)]);
                self.p[(i, j)] = m;
                self.p[(j, i)] = m;
            }
        }
        self.work = w;
    }

    fn predict(&mut self, out: &mut [[f64; 3]]) {
        if !self.started {
            let last = self.last.unwrap_or([0.0; 3]);
            out.iter_mut().for_each(|o| *o = last);
            return;
        }
        for (k, o) in out.iter_mut().enumerate() {
            let t = (k + 1) as f64 * self.dt;
            *o = self.measure(
                self.x[TH] + self.x[WH] * t,
                self.x[TR] + self.x[WR] * t,
                None,
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn locks_on_a_two_component_signal_and_tracks_its_rate() {
        // Heart at 1.9 Hz (the filter starts at 2), breathing at 0.3 Hz.
        let rate = 133.0;
        let f = |t: f64| {
            let h = (2.0 * PI * 1.9 * t).sin() + 0.5 * (2.0 * PI * 3.8 * t + 0.4).cos();
            let r = 2.0 * (2.0 * PI * 0.3 * t).sin();
            [h + r, 0.5 * h - r, 0.2 * h]
        };
        // With a slow frequency walk the filter must find the true rate; with the
        // defaults (a fast walk, tuned for beat-to-beat variability) it must predict.
        let slow = FourierSettings {
            heart_hz_walk: 0.05,
            coef_walk: 0.5,
            ..FourierSettings::default()
        };
        for (s, check_rate) in [(slow, true), (FourierSettings::default(), false)] {
            let mut p = FourierEkf::new(rate, s);
            let n = (30.0 * rate) as usize;
            for i in 0..n {
                p.observe(Some(f(i as f64 / rate)));
            }
            let hz = p.x[WH] / (2.0 * PI);
            if check_rate {
                assert!((hz - 1.9).abs() < 0.02, "heart rate {hz} Hz");
            }
            let mut h = vec![[0.0; 3]; 7];
            p.predict(&mut h);
            let t = (n - 1) as f64 / rate;
            for (k, o) in h.iter().enumerate() {
                let truth = f(t + (k + 1) as f64 / rate);
                let e: f64 = (0..3)
                    .map(|a| (o[a] - truth[a]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                assert!(e < 0.05, "{s:?} lead {}: error {e}", k + 1);
            }
        }
    }

    #[test]
    fn it_starts_at_the_records_rate_and_re_acquires_when_the_heart_jumps() {
        let rate = 50.0;
        let beat = |hz: f64, t: f64| {
            let ph = 2.0 * PI * hz * t;
            [
                ph.sin() + 0.4 * (2.0 * ph).cos(),
                0.5 * ph.sin(),
                0.2 * ph.cos(),
            ]
        };
        let mut p = FourierEkf::new(rate, FourierSettings::default());
        // 1.1 Hz, far from the 2 Hz default: the warm-up finds it.
        for i in 0..(5.0 * rate) as usize {
            p.observe(Some(beat(1.1, i as f64 / rate)));
        }
        let hz = p.x[WH] / (2.0 * PI);
        assert!((hz - 1.1).abs() < 0.05, "started at {hz} Hz");
        // The heart jumps to 1.7 Hz (a phase jump too): the filter loses lock, notices
        // it and starts again from the autocorrelation.
        for i in 0..(20.0 * rate) as usize {
            p.observe(Some(beat(1.7, 0.37 + i as f64 / rate)));
        }
        assert!(p.restarts >= 1, "it never restarted");
        let hz = p.x[WH] / (2.0 * PI);
        assert!((hz - 1.7).abs() < 0.05, "relocked at {hz} Hz");
    }
}
