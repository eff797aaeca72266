//! Predictor settings in physical units, so one default serves 25 Hz, 133 Hz and 2 kHz:
//! the history regressed on in seconds (not an order in samples), the forgetting as a
//! time constant (not a factor per sample), and a bound on the taps (the cost).

use crate::horizon::Lags;

/// Default history, s: half a beat at 120 bpm. Chosen on both records, in the loop
/// and off line (README, *Predictors*): in the loop 0.5 / 0.75 / 1 s track to 0.344 /
/// 0.340 / 0.345 mm on the default record and 0.245 / 0.245 / 0.250 mm on the phantom,
/// but through sensor dropouts (12 a minute) 0.371 / 0.405 / 0.468 mm (1.12 / 1.22 /
/// 1.38 times the record without them): every lag regresses on the guesses that fill
/// a gap until they leave the window. Off line a longer history predicts better (at
/// 52.5 ms 0.340 / 0.318 / 0.321 mm; the phantom at 40 ms 0.271 / 0.254 / 0.248 mm).
pub const HISTORY_S: f64 = 0.5;
/// Default memory of the forgetting, s (lambda = exp(-1 / (memory x rate))).
pub const MEMORY_S: f64 = 20.0;
/// Default bound on the taps (the cost: 3 x 33 = 99 regressors, under 10 us an update).
pub const MAX_TAPS: usize = 33;

/// The taps and the span (samples) of a predictor's regression.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shape {
    /// Number of lags regressed on (the order M when dense), >= 1.
    pub taps: usize,
    /// The oldest lag, samples, >= taps.
    pub span: usize,
}

impl Shape {
    /// The paper's dense order M: lags 1..=M.
    pub fn dense(order: usize) -> Self {
        Shape {
            taps: order,
            span: order,
        }
    }

    /// The settings' shape: `history_s` seconds with at most `taps` taps, or with
    /// `history_s` = 0 the paper's dense order `taps`.
    pub fn new(history_s: f64, taps: usize, rate: f64) -> Result<Self, String> {
        crate::limits::ORDER.check("order (taps)", taps)?;
        if history_s == 0.0 {
            return Ok(Shape::dense(taps));
        }
        Self::from_history(history_s, rate, taps)
    }

    /// At least `history_s` seconds at `rate` Hz with `taps` taps: spread over the
    /// history when it holds more samples, dense (reaching further back) when it holds
    /// fewer, so a slow record gets every tap the cost allows (at 25 Hz, 0.5 s is only
    /// 13 samples: 0.271 mm at 40 ms on the phantom, 33 dense taps 0.249).
    pub fn from_history(history_s: f64, rate: f64, taps: usize) -> Result<Self, String> {
        crate::limits::HISTORY_S.check("history", history_s)?;
        if history_s == 0.0 {
            return Err("history 0 s: the dense order has no history (Shape::dense)".into());
        }
        crate::limits::ORDER.check("taps", taps)?;
        let span = ((history_s * rate).round() as usize).max(taps).max(2);
        if span > 4000 {
            return Err(format!(
                "history {history_s} s at {rate} Hz is {span} samples: at most 4000"
            ));
        }
        Ok(Shape {
            taps: taps.min(span),
            span,
        })
    }

    /// The lags: dense when taps = span, else [`Lags::spread`].
    pub fn lags(&self) -> Lags {
        Lags::spread(self.taps, self.span)
    }

    /// The same history with at most `taps` taps.
    pub fn with_taps(self, taps: usize) -> Self {
        Shape {
            taps: taps.clamp(1, self.span),
            span: self.span,
        }
    }
}

impl From<usize> for Shape {
    fn from(order: usize) -> Self {
        Shape::dense(order)
    }
}

/// The forgetting factor of a memory of `memory_s` seconds at `rate` Hz.
pub fn lambda_for(memory_s: f64, rate: f64) -> f64 {
    (-1.0 / (memory_s * rate)).exp()
}

/// The memory in seconds of forgetting factor `lambda` at `rate` Hz (infinite at 1).
pub fn memory_of(lambda: f64, rate: f64) -> f64 {
    if lambda >= 1.0 {
        return f64::INFINITY; // no forgetting (-1 / 0 printed -inf)
    }
    -1.0 / (rate * lambda.ln())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_history_serves_every_rate() {
        let s = Shape::from_history(1.0, 25.0, 33).unwrap();
        assert_eq!((s.taps, s.span), (33, 33));
        let s = Shape::from_history(1.0, 25.0, 20).unwrap();
        assert_eq!((s.taps, s.span), (20, 25));
        let s = Shape::from_history(1.0, 2000.0 / 15.0, 33).unwrap();
        assert_eq!((s.taps, s.span), (33, 133));
        let s = Shape::from_history(HISTORY_S, 2000.0 / 15.0, MAX_TAPS).unwrap();
        assert_eq!((s.taps, s.span), (33, 67));
        assert!(Shape::from_history(0.0, 25.0, 33).is_err());
        assert!(Shape::from_history(f64::NAN, 25.0, 33).is_err());
        assert_eq!(Shape::new(0.0, 25, 133.0).unwrap(), Shape::dense(25));
        assert!(Shape::new(1.0, 0, 133.0).is_err());
        let l = lambda_for(20.0, 2000.0 / 15.0);
        assert!((l - 0.999625).abs() < 1e-6, "{l}");
        assert!((memory_of(l, 2000.0 / 15.0) - 20.0).abs() < 1e-9);
        assert_eq!(memory_of(1.0, 25.0), f64::INFINITY);
    }
}
