//! The range of every predictor setting, declared once: the controller FMU's variable
//! table, the models' own checks, the CLI's checks and `--help` read these, so the FMU
//! and the tools cannot disagree on what a setting may be.

use std::fmt::Display;

/// A closed range of a setting, [min, max], with the setting's unit for messages.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limit<T> {
    pub min: T,
    pub max: T,
    /// Unit appended in messages ("s"), or "".
    pub unit: &'static str,
}

/// Taps M of the RLS and NLMS predictors (the cost grows as M squared).
pub const ORDER: Limit<usize> = Limit {
    min: 1,
    max: 200,
    unit: "",
};
/// Decimation factor D of the predictor (a 100 kHz record reaches 133 Hz at D = 750).
pub const FACTOR: Limit<usize> = Limit {
    min: 1,
    max: 1000,
    unit: "",
};
/// Anti-aliasing FIR length in multiples of D (taps = k D + 1).
pub const AA_TAPS: Limit<usize> = Limit {
    min: 1,
    max: 16,
    unit: "",
};
/// History the RLS regresses on at least, s (0: the paper's dense lags).
pub const HISTORY_S: Limit<f64> = Limit {
    min: 0.0,
    max: 10.0,
    unit: "s",
};
/// RLS forgetting time constant, s.
pub const MEMORY_S: Limit<f64> = Limit {
    min: 0.1,
    max: 1000.0,
    unit: "s",
};
/// RLS initialization P(0) = I / delta (beyond 1e6 the covariance form lost P's
/// positive definiteness to rounding).
pub const DELTA: Limit<f64> = Limit {
    min: 1e-6,
    max: 1e6,
    unit: "",
};

/// A number as a person writes it: 1e-6 and 1e6 rather than 0.000001 and 1000000.
fn short(v: f64) -> String {
    if v != 0.0 && (v.abs() < 1e-3 || v.abs() >= 1e5) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// How a bound is written.
pub trait Bound: Copy + PartialOrd + Display {
    fn text(self) -> String;
}
impl Bound for usize {
    fn text(self) -> String {
        self.to_string()
    }
}
impl Bound for f64 {
    fn text(self) -> String {
        short(self)
    }
}

impl<T: Bound> Limit<T> {
    /// Whether `v` is in [min, max] (NaN is not).
    pub fn contains(&self, v: T) -> bool {
        self.min <= v && v <= self.max
    }

    /// "[min, max]" with the unit: what a message or `--help` says.
    pub fn text(&self) -> String {
        let r = format!("[{}, {}]", self.min.text(), self.max.text());
        if self.unit.is_empty() {
            r
        } else {
            format!("{r} {}", self.unit)
        }
    }

    /// `Err("NAME = v: must be in [min, max]")` outside the range.
    pub fn check(&self, name: &str, v: T) -> Result<(), String> {
        if self.contains(v) {
            Ok(())
        } else {
            Err(format!("{name} = {}: must be in {}", v.text(), self.text()))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_read_as_written_and_hold_their_bounds() {
        assert_eq!(DELTA.text(), "[1e-6, 1e6]");
        assert_eq!(MEMORY_S.text(), "[0.1, 1000] s");
        assert_eq!(ORDER.text(), "[1, 200]");
        assert!(ORDER.contains(1) && ORDER.contains(200) && !ORDER.contains(201));
        assert!(!HISTORY_S.contains(f64::NAN) && HISTORY_S.contains(0.0));
        assert_eq!(
            MEMORY_S.check("memory", 0.05).unwrap_err(),
            "memory = 0.05: must be in [0.1, 1000] s"
        );
    }
}
