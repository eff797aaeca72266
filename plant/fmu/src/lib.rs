//! The shared library of the PHANToM plant FMU (modelIdentifier `phantom_plant`):
//! every FMI 2.0 function, stamped out for [`plant::fmu::PhantomFmu`].

fmi2_export::export_fmu!(plant::fmu::PhantomFmu);
