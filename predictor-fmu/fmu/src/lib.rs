//! The shared library of the controller FMU (modelIdentifier `armc_controller`): every
//! FMI 2.0 function, stamped out for [`predictor::fmu::ControllerFmu`].

fmi2_export::export_fmu!(predictor::fmu::ControllerFmu);
