//! The one way armc loads an FMU: imported by [`bridge::import::checked`] (a regular
//! file of bounded size, a Co-Simulation FMU, its modelIdentifier an identifier, the
//! importer's panics caught; the bridge server imports the same way), and a panic of
//! the library's first call reported as an error of that file. Every master (`simulate`, `run-fmu`,
//! `plant-sim`, `latency`) loads through here.

use anyhow::{anyhow, Result};
use fmi::fmi2::import::Fmi2Import;
use fmi::fmi2::instance::InstanceCS;
use fmi::traits::FmiImport;
use std::path::Path;

/// An instantiated FMU and the import it came from (the unpacked archive and its
/// library live as long as the instance).
pub struct Loaded {
    pub inst: InstanceCS,
    pub(crate) _import: Box<Fmi2Import>,
}

impl Loaded {
    /// The FMU's model description, as the importer read it.
    pub fn model_description(&self) -> &fmi::fmi2::schema::Fmi2ModelDescription {
        self._import.model_description()
    }
}

/// The value reference of the variable called `name` (masters and tests find every
/// variable by name, never by a literal number).
pub fn value_reference(md: &fmi::fmi2::schema::Fmi2ModelDescription, name: &str) -> Result<u32> {
    md.model_variables
        .variables
        .iter()
        .find(|v| v.name == name)
        .map(|v| v.value_reference)
        .ok_or_else(|| anyhow!("the FMU has no variable {name}"))
}

/// Load `path` and instantiate it as Co-Simulation instance `name`, logging off.
pub fn load(path: &Path, name: &str) -> Result<Loaded> {
    load_with(path, name, false)
}

/// As [`load`], with the FMU's logging on (its warnings reach [`crate::fmu_log`]).
pub fn load_with(path: &Path, name: &str, logging_on: bool) -> Result<Loaded> {
    let import = Box::new(bridge::import::checked(path)?);
    let inst = bridge::import::instantiate(&import, path, name, logging_on)?;
    Ok(Loaded {
        inst,
        _import: import,
    })
}
