//! FMI 2.0 Co-Simulation export for Rust models, written once for every FMU of armc.
//!
//! A model implements [`Model`] and declares its variables once in a table of
//! [`Variable`]s; [`export_fmu!`] then stamps out every fmi2 C function in the model's
//! cdylib, [`description::model_description`] writes modelDescription.xml from the same
//! table, and [`bundle::FmuArchive`] zips the result into a `.fmu`.
//!
//! What the exporter guarantees, after the Modelica Reference-FMUs: the GUID passed to
//! fmi2Instantiate must match; each call is checked against the FMI 2.0 call state
//! machine ([`state`]); no panic crosses the C boundary; instances share nothing; FMU
//! state get/set/serialize work for every model (`canGetAndSetFMUstate`,
//! `canSerializeFMUstate`).

pub mod bundle;
pub mod component;
pub mod description;
pub mod docs;
pub mod ffi;
pub mod files;
pub mod instance;
pub mod logger;
pub mod model;
pub mod registry;
pub mod restore;
pub mod state;
pub mod tamper;
pub mod units;
pub mod variable;

pub use model::{Context, DefaultExperiment, Log, Model, NoLog, StepOutcome};
pub use variable::{Access, BaseType, Causality, Initial, Variability, Variable};
