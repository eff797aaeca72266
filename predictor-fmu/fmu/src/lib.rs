//! The controller FMU (modelIdentifier `armc_controller`): its variable table and
//! adapter ([`model`]) over the `predictor` crate's controller, and every FMI 2.0
//! function, stamped out by the shared exporter.

pub mod model;

fmi2_export::export_fmu!(model::ControllerFmu);
