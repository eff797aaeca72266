//! Calls into a foreign FMU's import that may panic (the `fmi` crate panics on a
//! library without the FMI functions): caught, quiet, and turned into an error that
//! says what the FMU lacks, instead of a panic report and a backtrace.

use std::cell::Cell;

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
