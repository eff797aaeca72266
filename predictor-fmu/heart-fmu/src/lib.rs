//! The shared library of the heart-motion record FMU (modelIdentifier `armc_heart`).

fmi2_export::export_fmu!(predictor::source_fmu::HeartSourceFmu);
