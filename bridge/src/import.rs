//! The one checked way to import a foreign FMU, for armc's masters and the bridge
//! server alike: the archive a regular file of bounded size, a Co-Simulation FMU whose
//! modelIdentifier is an identifier (so the library it names is inside the archive),
//! and the importer's panics (the `fmi` crate panics on a library without the FMI
//! functions) caught, quiet, and turned into an error that says what the FMU lacks,
//! instead of a panic report and a backtrace.

use anyhow::{anyhow, bail, Context as _, Result};
use fmi::fmi2::import::Fmi2Import;
use std::cell::Cell;
use std::path::Path;

thread_local! {
    static QUIET: Cell<bool> = const { Cell::new(false) };
}

/// Whether a panic on this thread is being caught by [`caught`] (the panic hook
/// prints nothing then).
pub fn is_quiet() -> bool {
    QUIET.with(Cell::get)
}

/// Run `f`, a panic becoming `Err` with its message.
pub fn caught<T>(f: impl FnOnce() -> T) -> Result<T, String> {
    let was = QUIET.with(|q| q.replace(true));
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
    QUIET.with(|q| q.set(was));
    r.map_err(|p| {
        p.downcast_ref::<String>()
            .cloned()
            .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_else(|| "a panic without a message".into())
    })
}

/// Whether `id` can name a shared library inside an FMU's `binaries/<platform>/`
/// folder: a C identifier (no path separator, no `..`), as FMI 2.0 asks of a
/// modelIdentifier.
pub fn is_identifier(id: &str) -> bool {
    let mut c = id.chars();
    c.next()
        .is_some_and(|f| f.is_ascii_alphabetic() || f == '_')
        && c.all(|x| x.is_ascii_alphanumeric() || x == '_')
        && id.len() <= 200
}

/// Import the FMU at `path` after the checks above; nothing of it is loaded if one
/// fails. The error names the file.
pub fn checked(path: &Path) -> Result<Fmi2Import> {
    // read_description takes regular files of bounded size only (a FIFO hung the
    // archive reader).
    let xml = fmi2_export::docs::read_description(path).map_err(anyhow::Error::msg)?;
    let md = <fmi::fmi2::schema::Fmi2ModelDescription as std::str::FromStr>::from_str(&xml)
        .map_err(|e| anyhow!("{}: modelDescription.xml: {e}", path.display()))?;
    let Some(cs) = &md.co_simulation else {
        bail!("{}: not a Co-Simulation FMU", path.display());
    };
    // The library an FMU names must be inside its archive: a modelIdentifier that is
    // not an identifier ("../../x") would load one from elsewhere.
    if !is_identifier(&cs.model_identifier) {
        bail!(
            "{}: modelIdentifier {:?} is not an identifier (FMI 2.0: the name of its library, \
             which must be inside the archive)",
            path.display(),
            cs.model_identifier.chars().take(80).collect::<String>()
        );
    }
    caught(|| fmi::import::from_path(path))
        .map_err(|p| anyhow!("loading {}: {p}", path.display()))?
        .with_context(|| format!("loading {}", path.display()))
}

/// Instantiate `import` (from `path`) as Co-Simulation instance `name`, a panic of
/// its library (one without the FMI functions) reported as an error of that file.
pub fn instantiate(
    import: &Fmi2Import,
    path: &Path,
    name: &str,
    logging_on: bool,
) -> Result<fmi::fmi2::instance::InstanceCS> {
    caught(|| import.instantiate_cs(name, false, logging_on))
        .map_err(|p| {
            anyhow!(
                "{}: its library cannot be used as an FMI 2.0 Co-Simulation library ({p})",
                path.display()
            )
        })?
        .map_err(|e| anyhow!("fmi2Instantiate of {}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identifiers_and_panics() {
        assert!(is_identifier("armc_controller") && is_identifier("_x1"));
        for bad in ["", "../../tmp/evil", "a/b", "a.b", "1abc", "a b"] {
            assert!(!is_identifier(bad), "{bad}");
        }
        assert_eq!(caught(|| 3).unwrap(), 3);
        let e = caught(|| -> i32 { panic!("no fmi2Instantiate") }).unwrap_err();
        assert_eq!(e, "no fmi2Instantiate");
        assert!(!is_quiet());
    }
}
