//! armc: active relative motion canceling for robot-assisted beating-heart surgery.
//!
//! The library side of the `armc` command: which FMUs exist and how they are bundled
//! ([`fmus`]), and the Rust co-simulation masters that drive them ([`plant_sim`]).

pub mod adapt;
pub mod figures;
pub mod fmu_log;
pub mod fmus;
pub mod generate;
pub mod loader;
pub mod plant_sim;
pub mod plot;
pub mod predict;
pub mod proxy_fmu;
pub mod remote;
pub mod report;
pub mod run_fmu;
pub mod scratch;
pub mod simulate;
pub mod ssp;
