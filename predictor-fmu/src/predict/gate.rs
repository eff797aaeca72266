//! Where in the heart's cycle a sample is, from the motion alone (no period estimate,
//! no ECG): the angle of the sample in the position-velocity plane of the motion's
//! dominant axis. It re-locks on every beat by construction, so beat-to-beat changes
//! of the heart rate do not accumulate into a phase error as an integrated period does
//! (on the phantom record a sliding-autocorrelation period 0.1 sample long drifted the
//! phase by a quarter cycle in 30 s).
//!
//! `rls-gated` keeps one RLS filter per bin of this angle (a locally linear model:
//! the cycle's fast phases get weights of their own).

/// Time constant of the slow mean the position is taken from, s: about a beat, so the
/// breathing drift (3 s and longer) moves with it and the beat stays in the angle.
pub const MEAN_S: f64 = 0.7;
/// Time constant of the running covariance and spreads that give the axis and scale
/// the plane, s.
pub const SPREAD_S: f64 = 0.5;

/// The cycle gate: `bins` equal sectors of the angle, each sample between two of them.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct CycleGate {
    bins: usize,
    a_mean: f64,
    a_spread: f64,
    #[serde(with = "fmu_state::live")]
    mean: [f64; 3],
    /// Running covariance of the position about the mean (row-major 3x3).
    #[serde(with = "fmu_state::live")]
    cov: [f64; 9],
    /// The dominant axis (unit), kept by one power-iteration step a sample.
    #[serde(with = "fmu_state::live")]
    dir: [f64; 3],
    /// Running mean squares of the position and the velocity along the axis.
    #[serde(with = "fmu_state::live")]
    s2: f64,
    #[serde(with = "fmu_state::live")]
    v2: f64,
    #[serde(with = "fmu_state::count")]
    seen: usize,
}

impl CycleGate {
    /// `bins` sectors, for samples at `rate` Hz.
    pub fn new(bins: usize, rate: f64) -> Self {
        CycleGate {
            bins: bins.max(1),
            a_mean: (1.0 / (MEAN_S * rate)).min(1.0),
            a_spread: (1.0 / (SPREAD_S * rate)).min(1.0),
            mean: [0.0; 3],
            cov: [0.0; 9],
            dir: [1.0 / 3f64.sqrt(); 3],
            s2: 0.0,
            v2: 0.0,
            seen: 0,
        }
    }

    pub fn bins(&self) -> usize {
        self.bins
    }

    /// Learn from the newest sample `y` and the one before it.
    pub fn observe(&mut self, y: [f64; 3], before: [f64; 3]) {
        if self.seen == 0 {
            self.mean = y;
        }
        self.seen += 1;
        for (m, v) in self.mean.iter_mut().zip(y) {
            *m += self.a_mean * (v - *m);
        }
        let d = [0, 1, 2].map(|a| y[a] - self.mean[a]);
        for r in 0..3 {
            for c in 0..3 {
                self.cov[3 * r + c] += self.a_spread * (d[r] * d[c] - self.cov[3 * r + c]);
            }
        }
        // One power-iteration step from the last axis: it follows a slowly turning
        // axis and keeps its sign (no flips of the angle by half a turn).
        let mut n = [0.0; 3];
        for (r, nr) in n.iter_mut().enumerate() {
            *nr = (0..3).map(|c| self.cov[3 * r + c] * self.dir[c]).sum();
        }
        let norm = n.iter().map(|v| v * v).sum::<f64>().sqrt();
        if norm > 1e-300 && norm.is_finite() {
            self.dir = n.map(|v| v / norm);
        }
        let (s, v) = self.plane(y, before);
        self.s2 += self.a_spread * (s * s - self.s2);
        self.v2 += self.a_spread * (v * v - self.v2);
    }

    fn plane(&self, y: [f64; 3], before: [f64; 3]) -> (f64, f64) {
        let s = (0..3).map(|a| self.dir[a] * (y[a] - self.mean[a])).sum();
        let v = (0..3).map(|a| self.dir[a] * (y[a] - before[a])).sum();
        (s, v)
    }

    /// The two sectors around the angle of the sample `y` (with `before`, the sample
    /// one step earlier) and their weights (1 - f, f); all weight on sector 0 until
    /// the spreads are known.
    pub fn sectors(&self, y: [f64; 3], before: [f64; 3]) -> [(usize, f64); 2] {
        let b = self.bins;
        if b == 1 || self.s2 <= 0.0 || self.v2 <= 0.0 {
            return [(0, 1.0), (0, 0.0)];
        }
        let (s, v) = self.plane(y, before);
        // -v: s = cos, v = -sin for a turning phase, so the angle advances with it.
        let angle = (-v / self.v2.sqrt()).atan2(s / self.s2.sqrt());
        let u = (angle / std::f64::consts::TAU).rem_euclid(1.0) * b as f64;
        if !u.is_finite() {
            return [(0, 1.0), (0, 0.0)];
        }
        let i = (u.floor() as usize).min(b - 1);
        let f = u - i as f64;
        [(i, 1.0 - f), ((i + 1) % b, f)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_angle_advances_once_a_beat_whatever_the_rate_does() {
        // A beat whose period wanders between 0.4 and 0.6 s, with breathing drift:
        // the sector sequence still goes round once a beat.
        let rate = 133.0;
        let mut g = CycleGate::new(8, rate);
        let (mut phase, mut t) = (0.0f64, 0.0f64);
        let mut prev = [0.0; 3];
        let mut visits = vec![0usize; 8];
        let mut wraps = 0;
        let mut last = None;
        let mut beats = 0.0;
        for k in 0..(40.0 * rate) as usize {
            let period = 0.5 + 0.1 * (0.13 * t).sin();
            phase += 1.0 / (period * rate);
            t = k as f64 / rate;
            let th = std::f64::consts::TAU * phase;
            let y = [
                3.0 * th.cos() + 0.5 * (2.0 * th).sin(),
                2.0 * (0.3 * std::f64::consts::TAU * t).sin(),
                1.5 * th.cos(),
            ];
            if k > 0 {
                g.observe(y, prev);
            }
            if t > 10.0 {
                let [(i, wi), (j, wj)] = g.sectors(y, prev);
                let s = if wi >= wj { i } else { j };
                visits[s] += 1;
                if let Some(l) = last {
                    if s != l && (s + 8 - l) % 8 > 4 {
                        panic!("the angle went back from sector {l} to {s} at t = {t}");
                    }
                    if s < l {
                        wraps += 1;
                    }
                }
                last = Some(s);
                beats += 1.0 / (period * rate);
            }
            prev = y;
        }
        assert!(visits.iter().all(|&v| v > 0), "{visits:?}");
        assert!(
            (wraps as f64 - beats).abs() <= 1.5,
            "{wraps} turns against {beats:.1} beats"
        );
    }
}
