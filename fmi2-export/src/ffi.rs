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
        unsafe { release::<C>(handle, p) };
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

pub fn get_types_platform() -> *const c_char {
    c"default".as_ptr()
}

pub fn get_version() -> *const c_char {
    c"2.0".as_ptr()
}

/// fmi2Instantiate: NULL (with a log line) unless the name is given, the type is
/// Co-Simulation and the component accepts the GUID and resources.
///
/// # Safety
/// Pointers as the FMI 2.0 standard defines them.
#[allow(clippy::too_many_arguments)]
pub unsafe fn instantiate<C: Component>(
    instance_name: fmi2String,
    fmu_type: fmi2Type,
    guid: fmi2String,
    resource_location: fmi2String,
    functions: *const fmi2CallbackFunctions,
    _visible: fmi2Boolean,
    logging_on: fmi2Boolean,
) -> fmi2Component {
    if functions.is_null() {
        return std::ptr::null_mut();
    }
    let result = catch_unwind(AssertUnwindSafe(|| {
        let cb = &*functions;
        let name = string(instance_name).unwrap_or_default();
        let log = Logger::new(cb.logger, cb.componentEnvironment, &name, logging_on != 0);
        if name.is_empty() {
            log.error("fmi2Instantiate: instanceName is NULL or empty");
            return std::ptr::null_mut();
        }
        if fmu_type != sys::fmi2Type_fmi2CoSimulation {
            log.error(&format!(
                "fmi2Instantiate: this FMU supports Co-Simulation only, not fmuType {}",
                fmu_type as i32
            ));
            return std::ptr::null_mut();
        }
        let uri = string(resource_location);
        let dir = resource_dir(uri.as_deref());
        if uri.is_some() && dir.is_none() {
            crate::model::Log::warning(
                &log,
                &format!(
                    "fmi2Instantiate: fmuResourceLocation {:?} is not a file URI; no resources",
                    uri.clone().unwrap_or_default()
                ),
            );
        }
        // The logger goes into the instance; a second one reports a refusal.
        let report = Logger::new(cb.logger, cb.componentEnvironment, &name, true);
        let args = Instantiation {
            instance_name: name,
            guid: string(guid).unwrap_or_default(),
            resource_dir: dir,
            log,
        };
        let reporter = report.clone();
        match C::instantiate(args) {
            Ok(inst) => {
                let p = Box::into_raw(Box::new(inst));
                crate::registry::register_instance(p, reporter) as fmi2Component
            }
            Err(e) => {
                report.error(&e);
                std::ptr::null_mut()
            }
        }
    }));
    result.unwrap_or(std::ptr::null_mut())
}

/// # Safety
/// `c` from fmi2Instantiate, not used afterwards.
pub unsafe fn free_instance<C: Component>(c: fmi2Component) {
    // A NULL, foreign or already freed handle is ignored: nothing to free. One freed
    // from inside a call on it is freed when that call returns.
    if let crate::registry::Free::Now(ptr) = crate::registry::unregister_instance::<C>(c as usize) {
        release::<C>(c as usize, ptr);
    }
}

/// Free instance `ptr` (handle `handle`, already out of the registry) and its states.
///
/// # Safety
/// `ptr` came from our fmi2Instantiate and no call runs on it.
unsafe fn release<C: Component>(handle: usize, ptr: *mut C) {
    let _ = catch_unwind(AssertUnwindSafe(|| {
        let mut inst = Box::from_raw(ptr);
        if let Err(e) = inst.check(Call::FreeInstance, "fmi2FreeInstance") {
            inst.log().log(Level::Warning, "logStatusWarning", &e);
        }
        inst.on_free();
        // The states this instance made go with it.
        for s in crate::registry::take_owned::<C::State>(handle) {
            drop(Box::from_raw(s));
        }
        drop(inst);
    }));
}

/// Room for `n` values, or a refusal: a count from the caller must never reach the
/// allocator's abort (a 2^31-element array of value references is legal to pass).
pub(crate) fn room<T>(n: usize, what: &str) -> CallResult<Vec<T>> {
    let mut v = Vec::new();
    v.try_reserve_exact(n)
        .map_err(|_| format!("{what}: {n} values do not fit in memory"))?;
    Ok(v)
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn set_debug_logging<C: Component>(
    c: fmi2Component,
    on: fmi2Boolean,
    n: usize,
    categories: *const fmi2String,
) -> fmi2Status {
    with::<C>(c, "fmi2SetDebugLogging", |inst| {
        inst.check(Call::SetDebugLogging, "fmi2SetDebugLogging")?;
        let cats = slice(categories, n, "fmi2SetDebugLogging: categories")?;
        if cats.iter().any(|p| p.is_null()) {
            return Err("fmi2SetDebugLogging: a category is NULL".into());
        }
        let mut names = room(n, "fmi2SetDebugLogging")?;
        for &p in cats {
            names.push(string(p).ok_or("fmi2SetDebugLogging: a category is NULL")?);
        }
        inst.log_mut()
            .set_debug_logging(on != 0, &names)
            .map_err(|e| format!("fmi2SetDebugLogging: {e}"))?;
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn setup_experiment<C: Component>(
    c: fmi2Component,
    tolerance_defined: fmi2Boolean,
    tolerance: fmi2Real,
    start: fmi2Real,
    stop_defined: fmi2Boolean,
    stop: fmi2Real,
) -> fmi2Status {
    with::<C>(c, "fmi2SetupExperiment", |inst| {
        // The models are fixed-step and use no tolerance, but a defined one must still
        // be one (a relative tolerance > 0), checked before anything changes.
        if tolerance_defined != 0 && !(tolerance.is_finite() && tolerance > 0.0) {
            return Err(format!(
                "fmi2SetupExperiment: tolerance {tolerance} (toleranceDefined) must be finite and > 0"
            ));
        }
        inst.setup_experiment(start, (stop_defined != 0).then_some(stop))?;
        Ok(OK)
    })
}

macro_rules! simple {
    ($(#[$doc:meta])* $fn_name:ident, $c_name:literal, $method:ident) => {
        $(#[$doc])*
        /// # Safety
        /// `c` from fmi2Instantiate.
        pub unsafe fn $fn_name<C: Component>(c: fmi2Component) -> fmi2Status {
            with::<C>(c, $c_name, |inst| {
                inst.$method()?;
                Ok(OK)
            })
        }
    };
}

simple!(
    enter_initialization_mode,
    "fmi2EnterInitializationMode",
    enter_initialization_mode
);
simple!(
    exit_initialization_mode,
    "fmi2ExitInitializationMode",
    exit_initialization_mode
);
simple!(terminate, "fmi2Terminate", terminate);
simple!(reset, "fmi2Reset", reset);

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn get_real<C: Component>(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    n: usize,
    value: *mut fmi2Real,
) -> fmi2Status {
    with::<C>(c, "fmi2GetReal", |inst| {
        let vr = slice(vr, n, "fmi2GetReal: vr[]")?;
        let out = slice_mut(value, n, "fmi2GetReal: value[]")?;
        inst.get_real(vr, out)?;
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn get_integer<C: Component>(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    n: usize,
    value: *mut fmi2Integer,
) -> fmi2Status {
    with::<C>(c, "fmi2GetInteger", |inst| {
        let vr = slice(vr, n, "fmi2GetInteger: vr[]")?;
        let out = slice_mut(value, n, "fmi2GetInteger: value[]")?;
        inst.get_integer(vr, out)?;
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn get_boolean<C: Component>(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    n: usize,
    value: *mut fmi2Boolean,
) -> fmi2Status {
    with::<C>(c, "fmi2GetBoolean", |inst| {
        let vr = slice(vr, n, "fmi2GetBoolean: vr[]")?;
        let out = slice_mut(value, n, "fmi2GetBoolean: value[]")?;
        let mut b = room(n, "fmi2GetBoolean")?;
        b.resize(n, false);
        inst.get_boolean(vr, &mut b)?;
        for (o, b) in out.iter_mut().zip(b) {
            *o = b as fmi2Boolean;
        }
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn get_string<C: Component>(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    n: usize,
    value: *mut fmi2String,
) -> fmi2Status {
    with::<C>(c, "fmi2GetString", |inst| {
        let vr = slice(vr, n, "fmi2GetString: vr[]")?;
        let out = slice_mut(value, n, "fmi2GetString: value[]")?;
        let strings = inst.get_string(vr)?;
        for (o, s) in out.iter_mut().zip(strings) {
            *o = s.as_ptr();
        }
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn set_real<C: Component>(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    n: usize,
    value: *const fmi2Real,
) -> fmi2Status {
    with::<C>(c, "fmi2SetReal", |inst| {
        let vr = slice(vr, n, "fmi2SetReal: vr[]")?;
        let v = slice(value, n, "fmi2SetReal: value[]")?;
        inst.set_real(vr, v)?;
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn set_integer<C: Component>(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    n: usize,
    value: *const fmi2Integer,
) -> fmi2Status {
    with::<C>(c, "fmi2SetInteger", |inst| {
        let vr = slice(vr, n, "fmi2SetInteger: vr[]")?;
        let v = slice(value, n, "fmi2SetInteger: value[]")?;
        inst.set_integer(vr, v)?;
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn set_boolean<C: Component>(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    n: usize,
    value: *const fmi2Boolean,
) -> fmi2Status {
    with::<C>(c, "fmi2SetBoolean", |inst| {
        let vr = slice(vr, n, "fmi2SetBoolean: vr[]")?;
        let mut v = room(n, "fmi2SetBoolean")?;
        v.extend(
            slice(value, n, "fmi2SetBoolean: value[]")?
                .iter()
                .map(|&b| b != 0),
        );
        inst.set_boolean(vr, &v)?;
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn set_string<C: Component>(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    n: usize,
    value: *const fmi2String,
) -> fmi2Status {
    with::<C>(c, "fmi2SetString", |inst| {
        let vr = slice(vr, n, "fmi2SetString: vr[]")?;
        let values = slice(value, n, "fmi2SetString: value[]")?;
        if values.iter().any(|p| p.is_null()) {
            return Err("fmi2SetString: a value is NULL".into());
        }
        let mut v = room(n, "fmi2SetString")?;
        for (i, &p) in values.iter().enumerate() {
            // Strictly UTF-8: a value is never stored altered (no replacement marks).
            let text = CStr::from_ptr(p)
                .to_str()
                .map_err(|_| format!("fmi2SetString: value {i} is not UTF-8"))?;
            v.push(text.to_string());
        }
        inst.set_string(vr, &v)?;
        Ok(OK)
    })
}

/// A snapshot behind an fmi2FMUstate pointer, checked against the registry before it
/// is read: a pointer this library did not hand out (or already freed) is refused.
/// A state belongs to the instance that made it: another instance of the same FMU
/// can neither overwrite, restore nor free it (its bytes travel by fmi2SerializeFMUstate
/// and fmi2DeSerializeFMUstate, which make a state of the receiving instance's own).
unsafe fn snapshot_ref<'a, C: Component>(
    owner: fmi2Component,
    s: fmi2FMUstate,
    fname: &str,
) -> CallResult<&'a mut C::State> {
    if s.is_null() {
        return Err(format!("{fname}: FMUstate is NULL"));
    }
    let h = s as usize;
    match crate::registry::owner_of::<C::State>(h) {
        None => Err(format!(
            "{fname}: FMUstate {s:p} was not made by this FMU (or was freed already)"
        )),
        Some(o) if o != owner as usize => Err(format!(
            "{fname}: FMUstate {s:p} belongs to another instance of this FMU; \
             states move between instances by fmi2SerializeFMUstate / fmi2DeSerializeFMUstate"
        )),
        Some(_) => crate::registry::get::<C::State>(h)
            .map(|p| &mut *p)
            .ok_or_else(|| format!("{fname}: FMUstate {s:p} was freed already")),
    }
}

/// A new snapshot on the heap, registered as owned by instance handle `owner`.
fn new_state<C: Component>(owner: fmi2Component, snap: C::State) -> fmi2FMUstate {
    let p = Box::into_raw(Box::new(snap));
    crate::registry::register_state(p, owner as usize) as fmi2FMUstate
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn get_fmu_state<C: Component>(
    c: fmi2Component,
    state: *mut fmi2FMUstate,
) -> fmi2Status {
    with::<C>(c, "fmi2GetFMUstate", |inst| {
        inst.check(Call::FmuState, "fmi2GetFMUstate")?;
        if state.is_null() {
            return Err("fmi2GetFMUstate: FMUstate* is NULL".into());
        }
        let snap = inst.get_state()?;
        if (*state).is_null() {
            *state = new_state::<C>(c, snap);
        } else {
            *snapshot_ref::<C>(c, *state, "fmi2GetFMUstate")? = snap;
        }
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn set_fmu_state<C: Component>(c: fmi2Component, state: fmi2FMUstate) -> fmi2Status {
    with::<C>(c, "fmi2SetFMUstate", |inst| {
        inst.check(Call::FmuState, "fmi2SetFMUstate")?;
        let snap = snapshot_ref::<C>(c, state, "fmi2SetFMUstate")?;
        inst.set_state(snap)?;
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn free_fmu_state<C: Component>(
    c: fmi2Component,
    state: *mut fmi2FMUstate,
) -> fmi2Status {
    with::<C>(c, "fmi2FreeFMUstate", |inst| {
        inst.check(Call::FmuState, "fmi2FreeFMUstate")?;
        if state.is_null() || (*state).is_null() {
            return Ok(OK);
        }
        snapshot_ref::<C>(c, *state, "fmi2FreeFMUstate")?;
        if let Some(p) = crate::registry::unregister::<C::State>(*state as usize) {
            drop(Box::from_raw(p));
        }
        *state = std::ptr::null_mut();
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn serialized_fmu_state_size<C: Component>(
    c: fmi2Component,
    state: fmi2FMUstate,
    size: *mut usize,
) -> fmi2Status {
    with::<C>(c, "fmi2SerializedFMUstateSize", |inst| {
        inst.check(Call::FmuState, "fmi2SerializedFMUstateSize")?;
        if size.is_null() {
            return Err("fmi2SerializedFMUstateSize: size is NULL".into());
        }
        let snap = snapshot_ref::<C>(c, state, "fmi2SerializedFMUstateSize")?;
        *size = inst.serialize(snap)?.len();
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn serialize_fmu_state<C: Component>(
    c: fmi2Component,
    state: fmi2FMUstate,
    buffer: *mut fmi2Byte,
    size: usize,
) -> fmi2Status {
    with::<C>(c, "fmi2SerializeFMUstate", |inst| {
        inst.check(Call::FmuState, "fmi2SerializeFMUstate")?;
        let snap = snapshot_ref::<C>(c, state, "fmi2SerializeFMUstate")?;
        let bytes = inst.serialize(snap)?;
        if size < bytes.len() {
            return Err(format!(
                "fmi2SerializeFMUstate: buffer has {size} bytes, the state needs {} \
                 (ask fmi2SerializedFMUstateSize)",
                bytes.len()
            ));
        }
        // A larger buffer is fine (FMI lets it be): the record says its own length.
        let out = slice_mut(buffer as *mut u8, size, "fmi2SerializeFMUstate: buffer")?;
        out[..bytes.len()].copy_from_slice(&bytes);
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn deserialize_fmu_state<C: Component>(
    c: fmi2Component,
    buffer: *const fmi2Byte,
    size: usize,
    state: *mut fmi2FMUstate,
) -> fmi2Status {
    with::<C>(c, "fmi2DeSerializeFMUstate", |inst| {
        inst.check(Call::FmuState, "fmi2DeSerializeFMUstate")?;
        if state.is_null() {
            return Err("fmi2DeSerializeFMUstate: FMUstate* is NULL".into());
        }
        let bytes = slice(buffer as *const u8, size, "fmi2DeSerializeFMUstate: buffer")?;
        let snap = inst.deserialize(bytes)?;
        if (*state).is_null() {
            *state = new_state::<C>(c, snap);
        } else {
            *snapshot_ref::<C>(c, *state, "fmi2DeSerializeFMUstate")? = snap;
        }
        Ok(OK)
    })
}

/// Not provided (providesDirectionalDerivative = false): a logged fmi2Error.
///
/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn get_directional_derivative<C: Component>(c: fmi2Component) -> fmi2Status {
    with::<C>(c, "fmi2GetDirectionalDerivative", |inst| {
        inst.check(
            Call::GetDirectionalDerivative,
            "fmi2GetDirectionalDerivative",
        )?;
        Err(format!(
            "fmi2GetDirectionalDerivative: {} does not provide directional derivatives \
             (providesDirectionalDerivative=false)",
            "this FMU"
        ))
    })
}

/// Not supported (canInterpolateInputs = false): a logged fmi2Error.
///
/// # Safety
/// `c` from fmi2Instantiate.
pub unsafe fn set_real_input_derivatives<C: Component>(c: fmi2Component) -> fmi2Status {
    with::<C>(c, "fmi2SetRealInputDerivatives", |inst| {
        inst.check(Call::SetRealInputDerivatives, "fmi2SetRealInputDerivatives")?;
        Err(
            "fmi2SetRealInputDerivatives: this FMU cannot interpolate inputs \
             (canInterpolateInputs=false)"
                .into(),
        )
    })
}

/// Not supported (maxOutputDerivativeOrder = 0): a logged fmi2Error.
///
/// # Safety
/// `c` from fmi2Instantiate.
pub unsafe fn get_real_output_derivatives<C: Component>(c: fmi2Component) -> fmi2Status {
    with::<C>(c, "fmi2GetRealOutputDerivatives", |inst| {
        inst.check(
            Call::GetRealOutputDerivatives,
            "fmi2GetRealOutputDerivatives",
        )?;
        Err(
            "fmi2GetRealOutputDerivatives: this FMU provides no output derivatives \
             (maxOutputDerivativeOrder=0)"
                .into(),
        )
    })
}

/// # Safety
/// `c` from fmi2Instantiate.
pub unsafe fn do_step<C: Component>(
    c: fmi2Component,
    t: fmi2Real,
    h: fmi2Real,
    _no_set_prior: fmi2Boolean,
) -> fmi2Status {
    with::<C>(c, "fmi2DoStep", |inst| match inst.do_step(t, h)? {
        StepOutcome::Complete => Ok(OK),
        StepOutcome::Terminate => {
            inst.log().log(
                Level::Discard,
                "logStatusDiscard",
                &format!(
                    "fmi2DoStep: the model asks to terminate at t = {}",
                    inst.time()
                ),
            );
            Ok(DISCARD)
        }
    })
}

/// doStep never returns fmi2Pending here, so there is nothing to cancel.
///
/// # Safety
/// `c` from fmi2Instantiate.
pub unsafe fn cancel_step<C: Component>(c: fmi2Component) -> fmi2Status {
    with::<C>(c, "fmi2CancelStep", |inst| {
        inst.check(Call::CancelStep, "fmi2CancelStep")?;
        Err("fmi2CancelStep: doStep never returned fmi2Pending".into())
    })
}

/// What the status getters answer: `Some` for a kind this FMU reports.
pub enum StatusValue<'a> {
    Status(&'a mut fmi2Status),
    Real(&'a mut fmi2Real),
    Integer(&'a mut fmi2Integer),
    Boolean(&'a mut fmi2Boolean),
    String(&'a mut fmi2String),
}

/// fmi2Get*Status: last successful time and the terminated flag are reported; the
/// pending-related kinds get fmi2Discard since doStep is never asynchronous.
///
/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn get_status<C: Component>(
    c: fmi2Component,
    fname: &str,
    kind: fmi2StatusKind,
    value: Option<StatusValue<'_>>,
) -> fmi2Status {
    with::<C>(c, fname, |inst| {
        inst.check(Call::GetStatus, fname)?;
        let Some(value) = value else {
            return Err(format!("{fname}: value is NULL"));
        };
        match (kind, value) {
            (sys::fmi2StatusKind_fmi2LastSuccessfulTime, StatusValue::Real(v)) => {
                *v = inst.time();
                Ok(OK)
            }
            (sys::fmi2StatusKind_fmi2Terminated, StatusValue::Boolean(v)) => {
                *v = inst.terminated() as fmi2Boolean;
                Ok(OK)
            }
            _ => {
                inst.log().log(
                    Level::Discard,
                    "logStatusDiscard",
                    &format!("{fname}: status kind {kind} is not available from this FMU"),
                );
                Ok(DISCARD)
            }
        }
    })
}

/// The bytes behind [`crate::bundle::MODEL_FILES_SYMBOL`], made once per library.
///
/// # Safety
/// `len` is NULL or writable.
pub unsafe fn model_files<M: Model>(
    cache: &'static std::sync::OnceLock<Vec<u8>>,
    len: *mut usize,
) -> *const u8 {
    let made = catch_unwind(|| cache.get_or_init(crate::bundle::encode_model_files::<M>));
    match (made, len.is_null()) {
        (Ok(bytes), false) => {
            *len = bytes.len();
            bytes.as_ptr()
        }
        _ => std::ptr::null(),
    }
}

/// Stamp out every FMI 2.0 common and Co-Simulation function for a model type, in the
/// cdylib crate of that model (one invocation per shared library), and the
/// `fmi2_export_model_files` entry the bundler reads the model description from.
#[macro_export]
macro_rules! export_fmu {
    ($model:ty) => {
        mod __fmi2_model_files {
            use super::*;
            /// The FMU's generated files, for the bundler (not an FMI function).
            #[no_mangle]
            pub unsafe extern "C" fn fmi2_export_model_files(len: *mut usize) -> *const u8 {
                static FILES: ::std::sync::OnceLock<Vec<u8>> = ::std::sync::OnceLock::new();
                $crate::ffi::model_files::<$model>(&FILES, len)
            }
        }
        $crate::export_component!($crate::instance::Instance<$model>);
    };
}

/// Stamp out every FMI 2.0 common and Co-Simulation function for a [`Component`] type
/// (one invocation per shared library): what [`crate::export_fmu!`] does for a model,
/// and what the bridge's proxy FMU uses for its remote instances.
#[macro_export]
macro_rules! export_component {
    ($component:ty) => {
        mod __fmi2_exports {
            use super::*;
            use $crate::ffi::*;
            type M = $component;

            #[no_mangle]
            pub extern "C" fn fmi2GetTypesPlatform() -> *const ::std::ffi::c_char {
                get_types_platform()
            }
            #[no_mangle]
            pub extern "C" fn fmi2GetVersion() -> *const ::std::ffi::c_char {
                get_version()
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2SetDebugLogging(
                c: fmi2Component,
                on: fmi2Boolean,
                n: usize,
                cats: *const fmi2String,
            ) -> fmi2Status {
                set_debug_logging::<M>(c, on, n, cats)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2Instantiate(
                name: fmi2String,
                ty: fmi2Type,
                guid: fmi2String,
                res: fmi2String,
                f: *const fmi2CallbackFunctions,
                visible: fmi2Boolean,
                logging_on: fmi2Boolean,
            ) -> fmi2Component {
                quiet_panics();
                instantiate::<M>(name, ty, guid, res, f, visible, logging_on)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2FreeInstance(c: fmi2Component) {
                free_instance::<M>(c)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2SetupExperiment(
                c: fmi2Component,
                tol_defined: fmi2Boolean,
                tol: fmi2Real,
                start: fmi2Real,
                stop_defined: fmi2Boolean,
                stop: fmi2Real,
            ) -> fmi2Status {
                setup_experiment::<M>(c, tol_defined, tol, start, stop_defined, stop)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2EnterInitializationMode(c: fmi2Component) -> fmi2Status {
                enter_initialization_mode::<M>(c)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2ExitInitializationMode(c: fmi2Component) -> fmi2Status {
                exit_initialization_mode::<M>(c)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2Terminate(c: fmi2Component) -> fmi2Status {
                terminate::<M>(c)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2Reset(c: fmi2Component) -> fmi2Status {
                reset::<M>(c)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2GetReal(
                c: fmi2Component,
                vr: *const fmi2ValueReference,
                n: usize,
                v: *mut fmi2Real,
            ) -> fmi2Status {
                get_real::<M>(c, vr, n, v)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2GetInteger(
                c: fmi2Component,
                vr: *const fmi2ValueReference,
                n: usize,
                v: *mut fmi2Integer,
            ) -> fmi2Status {
                get_integer::<M>(c, vr, n, v)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2GetBoolean(
                c: fmi2Component,
                vr: *const fmi2ValueReference,
                n: usize,
                v: *mut fmi2Boolean,
            ) -> fmi2Status {
                get_boolean::<M>(c, vr, n, v)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2GetString(
                c: fmi2Component,
                vr: *const fmi2ValueReference,
                n: usize,
                v: *mut fmi2String,
            ) -> fmi2Status {
                get_string::<M>(c, vr, n, v)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2SetReal(
                c: fmi2Component,
                vr: *const fmi2ValueReference,
                n: usize,
                v: *const fmi2Real,
            ) -> fmi2Status {
                set_real::<M>(c, vr, n, v)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2SetInteger(
                c: fmi2Component,
                vr: *const fmi2ValueReference,
                n: usize,
                v: *const fmi2Integer,
            ) -> fmi2Status {
                set_integer::<M>(c, vr, n, v)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2SetBoolean(
                c: fmi2Component,
                vr: *const fmi2ValueReference,
                n: usize,
                v: *const fmi2Boolean,
            ) -> fmi2Status {
                set_boolean::<M>(c, vr, n, v)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2SetString(
                c: fmi2Component,
                vr: *const fmi2ValueReference,
                n: usize,
                v: *const fmi2String,
            ) -> fmi2Status {
                set_string::<M>(c, vr, n, v)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2GetFMUstate(
                c: fmi2Component,
                s: *mut fmi2FMUstate,
            ) -> fmi2Status {
                get_fmu_state::<M>(c, s)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2SetFMUstate(
                c: fmi2Component,
                s: fmi2FMUstate,
            ) -> fmi2Status {
                set_fmu_state::<M>(c, s)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2FreeFMUstate(
                c: fmi2Component,
                s: *mut fmi2FMUstate,
            ) -> fmi2Status {
                free_fmu_state::<M>(c, s)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2SerializedFMUstateSize(
                c: fmi2Component,
                s: fmi2FMUstate,
                size: *mut usize,
            ) -> fmi2Status {
                serialized_fmu_state_size::<M>(c, s, size)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2SerializeFMUstate(
                c: fmi2Component,
                s: fmi2FMUstate,
                buf: *mut fmi2Byte,
                size: usize,
            ) -> fmi2Status {
                serialize_fmu_state::<M>(c, s, buf, size)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2DeSerializeFMUstate(
                c: fmi2Component,
                buf: *const fmi2Byte,
                size: usize,
                s: *mut fmi2FMUstate,
            ) -> fmi2Status {
                deserialize_fmu_state::<M>(c, buf, size, s)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2GetDirectionalDerivative(
                c: fmi2Component,
                _unknown: *const fmi2ValueReference,
                _n_unknown: usize,
                _known: *const fmi2ValueReference,
                _n_known: usize,
                _dv_known: *const fmi2Real,
                _dv_unknown: *mut fmi2Real,
            ) -> fmi2Status {
                get_directional_derivative::<M>(c)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2SetRealInputDerivatives(
                c: fmi2Component,
                _vr: *const fmi2ValueReference,
                _n: usize,
                _order: *const fmi2Integer,
                _v: *const fmi2Real,
            ) -> fmi2Status {
                set_real_input_derivatives::<M>(c)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2GetRealOutputDerivatives(
                c: fmi2Component,
                _vr: *const fmi2ValueReference,
                _n: usize,
                _order: *const fmi2Integer,
                _v: *mut fmi2Real,
            ) -> fmi2Status {
                get_real_output_derivatives::<M>(c)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2DoStep(
                c: fmi2Component,
                t: fmi2Real,
                h: fmi2Real,
                no_set_prior: fmi2Boolean,
            ) -> fmi2Status {
                do_step::<M>(c, t, h, no_set_prior)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2CancelStep(c: fmi2Component) -> fmi2Status {
                cancel_step::<M>(c)
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2GetStatus(
                c: fmi2Component,
                k: fmi2StatusKind,
                v: *mut fmi2Status,
            ) -> fmi2Status {
                get_status::<M>(c, "fmi2GetStatus", k, v.as_mut().map(StatusValue::Status))
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2GetRealStatus(
                c: fmi2Component,
                k: fmi2StatusKind,
                v: *mut fmi2Real,
            ) -> fmi2Status {
                get_status::<M>(c, "fmi2GetRealStatus", k, v.as_mut().map(StatusValue::Real))
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2GetIntegerStatus(
                c: fmi2Component,
                k: fmi2StatusKind,
                v: *mut fmi2Integer,
            ) -> fmi2Status {
                get_status::<M>(
                    c,
                    "fmi2GetIntegerStatus",
                    k,
                    v.as_mut().map(StatusValue::Integer),
                )
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2GetBooleanStatus(
                c: fmi2Component,
                k: fmi2StatusKind,
                v: *mut fmi2Boolean,
            ) -> fmi2Status {
                get_status::<M>(
                    c,
                    "fmi2GetBooleanStatus",
                    k,
                    v.as_mut().map(StatusValue::Boolean),
                )
            }
            #[no_mangle]
            pub unsafe extern "C" fn fmi2GetStringStatus(
                c: fmi2Component,
                k: fmi2StatusKind,
                v: *mut fmi2String,
            ) -> fmi2Status {
                get_status::<M>(
                    c,
                    "fmi2GetStringStatus",
                    k,
                    v.as_mut().map(StatusValue::String),
                )
            }
        }
    };
}
