//! The heart-motion predictor of armc: data ([`heart`]), the RLS filter ([`rls`]), the
//! iterated horizon ([`horizon`]), the predictor family ([`predict`]), decimation and
//! interpolation ([`multirate`]) and their evaluation ([`eval`]). No FMI in here: the
//! controller and heart-record FMUs are adapters in `fmu/` and `heart-fmu/`.

pub mod controller;
pub mod eval;
pub mod heart;
pub mod horizon;
pub mod limits;
pub mod mpc;
pub mod multirate;
pub mod predict;
pub mod rls;
pub mod skill;
