//! Whether a predictor is worth following: its recent error over the leads the
//! controller uses against holding the last sample over the same leads, with
//! hysteresis. (One step ahead is not enough: at 133 Hz holding is nearly as good as
//! anything one step ahead, while an NLMS that beats it there can be far worse 50 ms
//! out.) A predictor that has lost lock (a Fourier series
//! off its frequency, an NLMS that diverged) then never makes tracking worse than no
//! prediction: the controller falls back to the held measurement until it recovers.

/// Enter the fallback when the predictor's mean squared one-step error exceeds this
/// multiple of holding the last sample's; leave it when it is back under
/// [`LEAVE_RATIO`] times. The gap is the hysteresis.
pub const ENTER_RATIO: f64 = 0.8;
pub const LEAVE_RATIO: f64 = 0.6;

/// The predictor's and holding's mean squared errors over the last `fallback_s`
/// seconds (a moving window, so the huge errors of a predictor that is still learning
/// leave the average after that long, instead of decaying for many time constants).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Skill {
    /// The window's squared errors, predictor and hold, as a ring.
    #[serde(with = "fmu_state::live")]
    window: Vec<(f64, f64)>,
    #[serde(with = "fmu_state::count")]
    next: usize,
    #[serde(with = "fmu_state::count")]
    seen: u64,
    #[serde(with = "fmu_state::live")]
    sum_pred: f64,
    #[serde(with = "fmu_state::live")]
    sum_hold: f64,
    #[serde(with = "fmu_state::live")]
    pub mse_pred: f64,
    #[serde(with = "fmu_state::live")]
    pub mse_hold: f64,
    #[serde(with = "fmu_state::live")]
    pub fallback: bool,
}

impl Skill {
    /// Means over `seconds` at `rate` Hz (the predictor's rate).
    pub fn new(seconds: f64, rate: f64) -> Self {
        let n = (seconds * rate).round().max(1.0) as usize;
        Skill {
            window: vec![(0.0, 0.0); n],
            next: 0,
            seen: 0,
            sum_pred: 0.0,
            sum_hold: 0.0,
            mse_pred: 0.0,
            mse_hold: 0.0,
            fallback: false,
        }
    }

    /// Its counters in range after a restore.
    pub fn check_restored(&self) -> Result<(), String> {
        fmu_state::below("skill window position", self.next, self.window.len())
    }

    /// One low-rate sample `y`: the predictor had said `pred`, holding gives `last`.
    pub fn observe(&mut self, y: &[f64; 3], pred: &[f64; 3], last: &[f64; 3]) {
        let e = |p: &[f64; 3]| (0..3).map(|a| (y[a] - p[a]).powi(2)).sum::<f64>();
        self.observe_errors(e(pred), e(last));
    }

    /// One low-rate sample's squared errors, the predictor's and holding's (each a
    /// mean over the leads compared).
    pub fn observe_errors(&mut self, ep: f64, eh: f64) {
        if !(ep.is_finite() && eh.is_finite()) {
            // A predictor that gives non-finite values has lost lock for good.
            self.fallback = true;
            return;
        }
        let n = self.window.len();
        let (op, oh) = self.window[self.next];
        self.window[self.next] = (ep, eh);
        self.next = (self.next + 1) % n;
        self.seen += 1;
        if self.next == 0 {
            // Once a window, the sums afresh: no drift from adding and subtracting.
            self.sum_pred = self.window.iter().map(|w| w.0).sum();
            self.sum_hold = self.window.iter().map(|w| w.1).sum();
        } else {
            self.sum_pred += ep - op;
            self.sum_hold += eh - oh;
        }
        let m = (self.seen as usize).min(n) as f64;
        self.mse_pred = self.sum_pred / m;
        self.mse_hold = self.sum_hold / m;
        // Decide only once the window is full.
        if (self.seen as usize) < n {
            return;
        }
        if self.fallback {
            if self.mse_pred < LEAVE_RATIO * self.mse_hold {
                self.fallback = false;
            }
        } else if self.mse_pred > ENTER_RATIO * self.mse_hold {
            self.fallback = true;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn falls_back_when_worse_than_holding_and_returns_with_hysteresis() {
        let mut s = Skill::new(1.0, 100.0);
        let y = |k: usize| [(k as f64 * 0.1).sin(), 0.0, 0.0];
        // A good predictor (exact), then a bad one (twice the hold's error), then good.
        let mut states = Vec::new();
        for k in 1..1000 {
            let pred = if (300..600).contains(&k) {
                let d = y(k)[0] - y(k - 1)[0];
                [y(k)[0] + 2.0 * d, 0.0, 0.0]
            } else {
                y(k)
            };
            s.observe(&y(k), &pred, &y(k - 1));
            states.push(s.fallback);
        }
        assert!(!states[250], "a good predictor is followed");
        assert!(states[450], "a predictor worse than holding is not");
        assert!(!states[900], "and it is followed again once it recovers");
        // Hysteresis: it did not flap once in the bad stretch.
        let flips = states.windows(2).filter(|w| w[0] != w[1]).count();
        assert_eq!(flips, 2);
    }

    /// The thresholds the docs give (docs/predictors.md): in above 0.8 times holding's
    /// error, out below 0.6, and between the two it stays as it was.
    #[test]
    fn enters_above_0_8_of_holding_and_leaves_below_0_6() {
        let run = |ratios: &[f64]| {
            let mut s = Skill::new(1.0, 10.0); // a window of 10 samples
            for r in ratios {
                for _ in 0..10 {
                    s.observe_errors(*r, 1.0);
                }
            }
            s.fallback
        };
        assert!(!run(&[0.79]));
        assert!(run(&[0.81]));
        assert!(run(&[0.81, 0.61]), "0.61: still in");
        assert!(!run(&[0.81, 0.59]), "0.59: out");
        assert!(!run(&[0.79, 0.7]), "0.7 from outside: still out");
        assert!(run(&[f64::NAN]), "a non-finite prediction is lost for good");
    }
}
