//! The PHANToM plant FMU (modelIdentifier `phantom_plant`): its variable table and
//! adapter ([`model`]) over the `plant` crate's physics, and every FMI 2.0 function,
//! stamped out by the shared exporter.

pub mod model;

fmi2_export::export_fmu!(model::PhantomFmu);
