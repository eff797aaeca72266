//! The one way armc loads an FMU: the archive a regular file of bounded size, its
//! modelIdentifier an identifier (so the library it names is inside the archive), a
//! Co-Simulation FMU, and a panic of the importer or of the library's first call
//! reported as an error of that file. Every master (`simulate`, `run-fmu`,
//! `plant-sim`, `latency`) loads through here.

use anyhow::{anyhow, bail, Context as _, Result};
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
    use crate::guard::{caught, is_identifier};
    // The library an FMU names must be inside its archive: a modelIdentifier that is
    // not an identifier ("../../x") would load one from elsewhere.
    let xml = fmi2_export::docs::read_description(path).map_err(anyhow::Error::msg)?;
    let md = <fmi::fmi2::schema::Fmi2ModelDescription as std::str::FromStr>::from_str(&xml)
        .map_err(|e| anyhow!("{}: modelDescription.xml: {e}", path.display()))?;
    let Some(cs) = &md.co_simulation else {
        bail!("{}: not a Co-Simulation FMU", path.display());
    };
    if !is_identifier(&cs.model_identifier) {
        bail!(
            "{}: modelIdentifier {:?} is not an identifier (FMI 2.0: the name of its library, \
             which must be inside the archive)",
            path.display(),
            cs.model_identifier.chars().take(80).collect::<String>()
        );
    }
    let import: Box<Fmi2Import> = Box::new(
        caught(|| fmi::import::from_path(path))
            .map_err(|p| anyhow!("loading {}: {p}", path.display()))?
            .with_context(|| format!("loading {}", path.display()))?,
    );
    let inst = caught(|| import.instantiate_cs(name, false, logging_on))
        .map_err(|p| {
            anyhow!(
                "{}: its library cannot be used as an FMI 2.0 Co-Simulation library ({p})",
                path.display()
            )
        })?
        .map_err(|e| anyhow!("fmi2Instantiate of {}: {e}", path.display()))?;
    Ok(Loaded {
        inst,
        _import: import,
    })
}
