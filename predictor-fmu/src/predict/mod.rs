//! The heart-motion predictors behind one trait, run at their own sample rate (the
//! decimated one, see [`crate::multirate`]): each observes one sample at a time (None
//! for a sensor dropout, when it coasts on its own one-step prediction) and predicts
//! the next K samples.
//!
//! - [`var`]: the paper's RLS VAR predictor (correlated or independent), with its
//!   change detector;
//! - [`varx`]: the correlated VAR over the POI and a record's further channels, and
//!   `rls-gated`, the same split by where in the cycle a sample is ([`gate`]);
//! - [`bank`]: `rls-bank`, the default: a bank of RLS models of different structure
//!   blended at each lead by their recent error there;
//! - [`baselines`]: last value, NLMS, previous cycle;
//! - [`fourier`]: the adaptive Fourier series tracked by an EKF;
//! - [`krls`]: kernel RLS with a bounded dictionary (nonlinear);
//! - [`concurrent`]: the published protocol's estimate from neighbours measured at
//!   the same instant (an evaluation, not a predictor);
//! - [`period`]: the sliding autocorrelation that finds a beat's period;
//! - [`shape`]: settings in physical units (history s, memory s, a bound on the taps);
//! - [`kinds`]: every predictor by name ([`Kind`]) and as one serializable value
//!   ([`AnyPredictor`], what an FMU's state holds).

pub mod bank;
pub mod baselines;
pub mod concurrent;
pub mod fourier;
pub mod gate;
pub mod kinds;
pub mod krls;
pub mod period;
pub mod shape;
pub mod var;
pub mod varx;

pub use baselines::{LastValue, Nlms, PreviousCycle};
pub use kinds::{AnyPredictor, Kind};
pub use shape::Shape;
pub use var::{Adaptation, RlsPredictor, Structure};

/// A one-sample-at-a-time predictor of the 3-D POI position (mm).
pub trait Predictor: Send {
    /// A short name for tables.
    fn name(&self) -> String;
    /// Take the newest sample; None is a dropout.
    fn observe(&mut self, y: Option<[f64; 3]>);
    /// Take the newest sample with the record's further channels at the same instant
    /// (NaN where missing). Predictors that use none ignore them.
    fn observe_aux(&mut self, y: Option<[f64; 3]>, _aux: &[f64]) {
        self.observe(y)
    }
    /// How many further channels it regresses on (0: the POI alone).
    fn aux_channels(&self) -> usize {
        0
    }
    /// Predict the next `out.len()` samples.
    fn predict(&mut self, out: &mut [[f64; 3]]);
    /// Stop adapting (for the batch evaluation: fit once, then predict).
    fn freeze(&mut self, _frozen: bool) {}
    /// After a saved FMU state was restored into it: whether its run-time counters
    /// (`fmu_state::count` fields: a ring's head, a dictionary's size) are in range.
    fn check_restored(&self) -> Result<(), String> {
        Ok(())
    }
}
