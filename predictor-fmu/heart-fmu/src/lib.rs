//! The heart-motion record FMU (modelIdentifier `armc_heart`): its variable table and
//! adapter ([`model`]) over the `predictor` crate's records, and every FMI 2.0 function,
//! stamped out by the shared exporter.

pub mod model;

fmi2_export::export_fmu!(model::HeartSourceFmu);
