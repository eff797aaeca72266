//! The published spatio-temporal protocol of the phantom record's source (Zhang et al.
//! 2022, whose public code feeds the network the *measured* auxiliary points at the
//! instant it predicts): the POI at t+1 from the further channels at t+1 and every
//! channel's past. This is estimation from neighbours measured at the same instant,
//! not a forecast (a tracker measures the POI and its neighbours together), so it is
//! an evaluation protocol only, never a controller reference: it is here to put our
//! figures beside the published ones on equal terms.

use crate::heart::HeartData;
use crate::horizon::Lags;
use crate::rls::{Filter, Form, RlsSettings};

/// RLS of the POI on the further channels now and every channel's lags.
#[derive(Debug, Clone)]
pub struct ConcurrentEstimator {
    aux: usize,
    lags: Lags,
    rls: Filter,
    phi: Vec<f64>,
    err: [f64; 3],
}

impl ConcurrentEstimator {
    pub fn new(aux: usize, lags: Lags, settings: RlsSettings) -> Self {
        let n = aux + lags.taps() * (3 + aux);
        ConcurrentEstimator {
            aux,
            lags,
            rls: Filter::new(Form::Standard, n, 3, settings),
            phi: vec![0.0; n],
            err: [0.0; 3],
        }
    }

    /// The regressor for sample `i` of `data` (its further channels and the lags
    /// before it); None where a value is missing or the history is short.
    fn regressor(&mut self, data: &HeartData, i: usize) -> bool {
        let c = 3 + self.aux;
        if i < self.lags.span() {
            return false;
        }
        let now = data.channels_of(i);
        if now.iter().any(|v| !v.is_finite()) {
            return false;
        }
        self.phi[..self.aux].copy_from_slice(now);
        for (k, &l) in self.lags.as_slice().iter().enumerate() {
            let j = i - l;
            let at = self.aux + k * c;
            let p = data.p[j];
            if p[0].is_nan() {
                return false;
            }
            self.phi[at..at + 3].copy_from_slice(&p);
            let ch = data.channels_of(j);
            if ch.iter().any(|v| !v.is_finite()) {
                return false;
            }
            self.phi[at + 3..at + c].copy_from_slice(ch);
        }
        true
    }

    /// The estimate of sample `i`'s POI (before adapting to it).
    fn estimate(&self) -> [f64; 3] {
        let w = self.rls.weights();
        let mut y = [0.0; 3];
        for (r, x) in self.phi.iter().enumerate() {
            for (j, yj) in y.iter_mut().enumerate() {
                *yj += w[r * 3 + j] * x;
            }
        }
        y
    }
}

/// RMS of the Euclidean error (mm), per axis, and the count: sample i's POI estimated
/// from its further channels and the past, on line, scored from `from` (and after
/// `warm` samples), adapting only before `freeze_at` (None: always).
pub fn evaluate_concurrent(
    data: &HeartData,
    est: &mut ConcurrentEstimator,
    from: usize,
    freeze_at: Option<usize>,
) -> (f64, [f64; 3], usize) {
    let (mut sq, mut axes, mut n) = (0.0, [0.0; 3], 0usize);
    for i in 0..data.len() {
        if !est.regressor(data, i) || data.p[i][0].is_nan() {
            continue;
        }
        let y = data.p[i];
        if i >= from {
            let e = est.estimate();
            for a in 0..3 {
                let d = e[a] - y[a];
                axes[a] += d * d;
                sq += d * d;
            }
            n += 1;
        }
        if freeze_at.is_none_or(|f| i < f) {
            let (phi, err) = (&est.phi, &mut est.err);
            est.rls.update(phi, &y, err);
        }
    }
    let k = n.max(1) as f64;
    ((sq / k).sqrt(), axes.map(|v| (v / k).sqrt()), n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_poi_that_is_a_mix_of_its_neighbours_now_is_found_exactly() {
        // The POI is the mean of two neighbours at the same instant, which wander
        // unpredictably: from the past alone it cannot be known, from now it is exact.
        let n = 2000;
        let mut text = String::from("t,x,y,z,a_x,b_x\n");
        let mut s = 1u64;
        for i in 0..n {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let a = ((s >> 33) as f64 / 2f64.powi(31)) - 0.5;
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let b = ((s >> 33) as f64 / 2f64.powi(31)) - 0.5;
            let t = i as f64 * 0.04;
            text += &format!("{t},{},{},0,{a},{b}\n", 0.5 * (a + b), a - b);
        }
        let dir = std::env::temp_dir().join(format!("armc-conc-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("mix.csv");
        std::fs::write(&f, text).unwrap();
        let d = HeartData::read_csv(&f).unwrap();
        let s = RlsSettings {
            lambda: 1.0,
            delta: 1e-6,
            max_trace_factor: 1.0,
        };
        let mut est = ConcurrentEstimator::new(2, Lags::dense(2), s);
        let (rms, _, count) = evaluate_concurrent(&d, &mut est, 1000, None);
        assert!(count > 900);
        assert!(rms < 1e-3, "{rms}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
