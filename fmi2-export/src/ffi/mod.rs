//! The FMI 2.0 C entry points, generic over the [`Component`] behind `fmi2Component`
//! (a model's [`crate::instance::Instance`], or the bridge's proxy).
//! [`crate::export_fmu!`] and [`crate::export_component!`] stamp them out as
//! `#[no_mangle] extern "C"` functions in a cdylib.
//!
//! Every function here catches panics (none crosses the C boundary), checks its
//! pointers, logs why it refuses a call, and returns fmi2Error rather than guessing.

use crate::component::{Component, Instantiation};
use crate::instance::CallResult;
use crate::logger::{Level, Logger};
use crate::model::{Model, StepOutcome};
use crate::state::Call;
use fmi_sys::fmi2 as sys;
use std::any::Any;
use std::ffi::{c_char, CStr};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;

pub use sys::{
    fmi2Boolean, fmi2Byte, fmi2CallbackFunctions, fmi2Component, fmi2FMUstate, fmi2Integer,
    fmi2Real, fmi2Status, fmi2StatusKind, fmi2String, fmi2Type, fmi2ValueReference,
};

const OK: fmi2Status = sys::fmi2Status_fmi2OK;
const DISCARD: fmi2Status = sys::fmi2Status_fmi2Discard;
const ERROR: fmi2Status = sys::fmi2Status_fmi2Error;

/// The text of a caught panic, for the log line that replaces it.
pub fn panic_text(p: &(dyn Any + Send)) -> String {
    if let Some(s) = p.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = p.downcast_ref::<String>() {
        s.clone()
    } else {
        "unknown panic".into()
    }
}

thread_local! {
    /// Where the last panic on this thread happened (set by [`quiet_panics`]' hook).
    static PANIC_AT: std::cell::RefCell<Option<String>> = const { std::cell::RefCell::new(None) };
}

/// Replace the panic hook of this library's own runtime (a cdylib links its own std):
/// a panic inside an FMI call prints nothing on the host's stderr (no backtrace); its
/// location goes into the logged fmi2Error instead. Called by [`crate::export_fmu!`]'s
/// fmi2Instantiate, so Rust code that links the exporter as a library keeps its hook.
pub fn quiet_panics() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        std::panic::set_hook(Box::new(|info| {
            let at = info
                .location()
                .map(|l| format!("{}:{}", l.file(), l.line()))
                .unwrap_or_default();
            PANIC_AT.with(|p| *p.borrow_mut() = Some(at));
        }))
    });
}

/// The text of a caught panic with its location when the hook recorded one.
fn panic_message(p: &(dyn Any + Send)) -> String {
    let at = PANIC_AT.with(|a| a.borrow_mut().take());
    match at {
        Some(at) if !at.is_empty() => format!("{} (at {at})", panic_text(p)),
        _ => panic_text(p),
    }
}

thread_local! {
    /// A re-entry refusal is being logged on this thread (an importer whose logger
    /// re-enters again is not answered with a log line each time, without end).
    static REPORTING: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Run `f` on the instance behind handle `c`, turning errors and panics into a logged
/// fmi2Error. A handle that is not a live instance of this library is refused unread;
/// a call that re-enters an instance while another call runs on it (from the
/// importer's logger) is refused without touching it, through the instance's own
/// logger kept in the registry.
fn with<C: Component>(
    c: fmi2Component,
    fname: &str,
    f: impl FnOnce(&mut C) -> CallResult<fmi2Status>,
) -> fmi2Status {
    let handle = c as usize;
    let ptr: *mut C = match crate::registry::enter::<C>(handle) {
        Ok(p) => p,
        Err(crate::registry::Refused::NotLive) => return ERROR,
        Err(crate::registry::Refused::Busy) => {
            if let Some(log) = crate::registry::reporter(handle) {
                if !REPORTING.with(|r| r.replace(true)) {
                    log.error(&format!(
                        "{fname}: called while another call on this instance is running \
                         (from the logger callback?); refused"
                    ));
                    REPORTING.with(|r| r.set(false));
                }
            }
            return ERROR;
        }
    };
    // SAFETY: `ptr` is a live instance made by our fmi2Instantiate (registry), marked
    // busy for this call, and FMI forbids concurrent calls on one instance.
    let result = catch_unwind(AssertUnwindSafe(|| {
        let inst = unsafe { &mut *ptr };
        inst.log().call(fname);
        f(inst)
    }));
    let status = finish(unsafe { &mut *ptr }, fname, result);
    // Freed from inside the call (the importer's logger called fmi2FreeInstance): now.
    if let Some(p) = crate::registry::leave::<C>(handle) {
        unsafe { lifecycle::release::<C>(handle, p) };
    }
    status
}

/// The status of a call's result; an error or panic is logged.
fn finish<C: Component>(
    inst: &mut C,
    fname: &str,
    result: std::thread::Result<CallResult<fmi2Status>>,
) -> fmi2Status {
    match result {
        Ok(Ok(status)) => status,
        Ok(Err(msg)) => {
            inst.log().error(&msg);
            ERROR
        }
        Err(p) => {
            inst.fail();
            inst.log().error(&format!(
                "{fname}: internal error (panic): {}",
                panic_message(&*p)
            ));
            ERROR
        }
    }
}

/// Borrow a C array of `n` elements; null is refused unless `n` is 0.
///
/// # Safety
/// `p` points to `n` valid elements (FMI contract).
pub unsafe fn slice<'a, T>(p: *const T, n: usize, what: &str) -> CallResult<&'a [T]> {
    if n == 0 {
        Ok(&[])
    } else if p.is_null() {
        Err(format!("{what} is NULL"))
    } else {
        Ok(std::slice::from_raw_parts(p, n))
    }
}

/// As [`slice`], mutable (the importer's output arrays).
///
/// # Safety
/// `p` points to `n` writable elements (FMI contract).
pub unsafe fn slice_mut<'a, T>(p: *mut T, n: usize, what: &str) -> CallResult<&'a mut [T]> {
    if n == 0 {
        Ok(&mut [])
    } else if p.is_null() {
        Err(format!("{what} is NULL"))
    } else {
        Ok(std::slice::from_raw_parts_mut(p, n))
    }
}

/// A C string argument; None for NULL.
///
/// # Safety
/// `p` is NULL or a NUL-terminated string.
pub unsafe fn string(p: fmi2String) -> Option<String> {
    if p.is_null() {
        None
    } else {
        Some(CStr::from_ptr(p).to_string_lossy().into_owned())
    }
}

/// `file:///path/resources` (or `file:/path`) to a path; None if absent or not a file URI.
pub fn resource_dir(uri: Option<&str>) -> Option<PathBuf> {
    let uri = uri?;
    url::Url::parse(uri).ok()?.to_file_path().ok()
}

/// Room for `n` values, or a refusal: a count from the caller must never reach the
/// allocator's abort (a 2^31-element array of value references is legal to pass).
pub(crate) fn room<T>(n: usize, what: &str) -> CallResult<Vec<T>> {
    let mut v = Vec::new();
    v.try_reserve_exact(n)
        .map_err(|_| format!("{what}: {n} values do not fit in memory"))?;
    Ok(v)
}

mod export;
mod lifecycle;
mod state;
mod values;

pub use export::*;
pub use lifecycle::*;
pub use state::*;
pub use values::*;
