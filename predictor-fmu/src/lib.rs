//! The heart-motion predictor of armc: data ([`heart`]), the RLS filter ([`rls`]), the
//! iterated horizon ([`horizon`]), the predictor family ([`predictor`]), decimation and
//! interpolation ([`multirate`]) and their evaluation ([`eval`]). No FMI in here; the
//! controller FMU (issue 4) wraps it.

pub mod controller;
pub mod eval;
pub mod fmu;
pub mod fourier;
pub mod heart;
pub mod horizon;
pub mod mpc;
pub mod multirate;
pub mod predictor;
pub mod rls;
pub mod source_fmu;
