//! The proxy FMU library (`armc_proxy`): the bundler ships it, renamed to the
//! proxy's model identifier, beside a copy of the target's modelDescription.xml with
//! the [`bridge::proxy_spec`] variables added. An importer loads it as if it were the
//! target; each communication step is one request to the bridge server.
//!
//! Every exported function catches panics and returns fmi2Error with a logged
//! message; state saving is not provided (declared so in the XML).

pub mod proxy;

use fmi2_export::ffi::{panic_text, resource_dir, slice, slice_mut, string};
use fmi2_export::logger::{to_cstring, Logger};
use fmi2_export::state::Call;
use fmi_sys::fmi2 as sys;
use proxy::Proxy;
use std::ffi::{c_char, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};
use sys::{
    fmi2Boolean, fmi2CallbackFunctions, fmi2Component, fmi2FMUstate, fmi2Integer, fmi2Real,
    fmi2Status, fmi2StatusKind, fmi2String, fmi2Type, fmi2ValueReference,
};

const OK: fmi2Status = sys::fmi2Status_fmi2OK;
const ERROR: fmi2Status = sys::fmi2Status_fmi2Error;

struct Component {
    proxy: Proxy,
    /// C strings handed out by fmi2GetString, alive until the next call.
    strings: Vec<CString>,
}

/// Run `f` on the component, turning errors and panics into a logged fmi2Error.
unsafe fn with(
    c: fmi2Component,
    fname: &str,
    f: impl FnOnce(&mut Component) -> Result<fmi2Status, String>,
) -> fmi2Status {
    if c.is_null() {
        return ERROR;
    }
    let ptr = c as *mut Component;
    let r = catch_unwind(AssertUnwindSafe(|| {
        let comp = &mut *ptr;
        comp.proxy.log.call(fname);
        f(comp)
    }));
    let comp = &mut *ptr;
    match r {
        Ok(Ok(s)) => s,
        Ok(Err(m)) => {
            comp.proxy.log.error(&m);
            ERROR
        }
        Err(p) => {
            comp.proxy.fail();
            comp.proxy.log.error(&format!(
                "{fname}: internal error (panic): {}",
                panic_text(&*p)
            ));
            ERROR
        }
    }
}

#[no_mangle]
pub extern "C" fn fmi2GetTypesPlatform() -> *const c_char {
    c"default".as_ptr()
}

#[no_mangle]
pub extern "C" fn fmi2GetVersion() -> *const c_char {
    c"2.0".as_ptr()
}

/// # Safety
/// FMI 2.0 pointers.
#[no_mangle]
pub unsafe extern "C" fn fmi2Instantiate(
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
    let r = catch_unwind(AssertUnwindSafe(|| {
        let cb = &*functions;
        let name = string(instance_name).unwrap_or_default();
        let log = Logger::new(cb.logger, cb.componentEnvironment, &name, logging_on != 0);
        if name.is_empty() {
            log.error("fmi2Instantiate: instanceName is NULL or empty");
            return std::ptr::null_mut();
        }
        if fmu_type != sys::fmi2Type_fmi2CoSimulation {
            log.error("fmi2Instantiate: the proxy supports Co-Simulation only");
            return std::ptr::null_mut();
        }
        let res = resource_dir(string(resource_location).as_deref());
        let guid = string(guid).unwrap_or_default();
        // The logger goes into the proxy; a second one reports a failure.
        let log2 = Logger::new(cb.logger, cb.componentEnvironment, &name, true);
        match Proxy::new(&name, &guid, res, log) {
            Ok(p) => Box::into_raw(Box::new(Component {
                proxy: p,
                strings: Vec::new(),
            })) as fmi2Component,
            Err(e) => {
                log2.error(&e);
                std::ptr::null_mut()
            }
        }
    }));
    r.unwrap_or(std::ptr::null_mut())
}

/// # Safety
/// `c` from fmi2Instantiate, not used afterwards.
#[no_mangle]
pub unsafe extern "C" fn fmi2FreeInstance(c: fmi2Component) {
    if c.is_null() {
        return;
    }
    let _ = catch_unwind(AssertUnwindSafe(|| {
        let mut comp = Box::from_raw(c as *mut Component);
        comp.proxy.close();
        drop(comp);
    }));
}

/// # Safety
/// FMI 2.0 pointers.
#[no_mangle]
pub unsafe extern "C" fn fmi2SetDebugLogging(
    c: fmi2Component,
    on: fmi2Boolean,
    n: usize,
    categories: *const fmi2String,
) -> fmi2Status {
    with(c, "fmi2SetDebugLogging", |comp| {
        comp.proxy
            .check(Call::SetDebugLogging, "fmi2SetDebugLogging")?;
        let cats = slice(categories, n, "categories")?;
        let mut names = Vec::with_capacity(n);
        for &p in cats {
            names.push(string(p).ok_or("fmi2SetDebugLogging: a category is NULL")?);
        }
        comp.proxy.log.set_debug_logging(on != 0, &names)?;
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
#[no_mangle]
pub unsafe extern "C" fn fmi2SetupExperiment(
    c: fmi2Component,
    _tol_defined: fmi2Boolean,
    _tol: fmi2Real,
    start: fmi2Real,
    stop_defined: fmi2Boolean,
    stop: fmi2Real,
) -> fmi2Status {
    with(c, "fmi2SetupExperiment", |comp| {
        comp.proxy
            .setup_experiment(start, (stop_defined != 0).then_some(stop))?;
        Ok(OK)
    })
}

macro_rules! simple {
    ($name:ident, $c:literal, $m:ident) => {
        /// # Safety
        /// `c` from fmi2Instantiate.
        #[no_mangle]
        pub unsafe extern "C" fn $name(c: fmi2Component) -> fmi2Status {
            with(c, $c, |comp| {
                comp.proxy.$m()?;
                Ok(OK)
            })
        }
    };
}

simple!(
    fmi2EnterInitializationMode,
    "fmi2EnterInitializationMode",
    enter_initialization_mode
);
simple!(
    fmi2ExitInitializationMode,
    "fmi2ExitInitializationMode",
    exit_initialization_mode
);
simple!(fmi2Terminate, "fmi2Terminate", terminate);
simple!(fmi2Reset, "fmi2Reset", reset);

/// # Safety
/// FMI 2.0 pointers.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetReal(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    n: usize,
    v: *mut fmi2Real,
) -> fmi2Status {
    with(c, "fmi2GetReal", |comp| {
        comp.proxy
            .get_real(slice(vr, n, "vr")?, slice_mut(v, n, "value")?)?;
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetInteger(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    n: usize,
    v: *mut fmi2Integer,
) -> fmi2Status {
    with(c, "fmi2GetInteger", |comp| {
        comp.proxy
            .get_integer(slice(vr, n, "vr")?, slice_mut(v, n, "value")?)?;
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetBoolean(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    n: usize,
    v: *mut fmi2Boolean,
) -> fmi2Status {
    with(c, "fmi2GetBoolean", |comp| {
        let out = slice_mut(v, n, "value")?;
        let mut b = vec![false; n];
        comp.proxy.get_boolean(slice(vr, n, "vr")?, &mut b)?;
        for (o, x) in out.iter_mut().zip(b) {
            *o = x as fmi2Boolean;
        }
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetString(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    n: usize,
    v: *mut fmi2String,
) -> fmi2Status {
    with(c, "fmi2GetString", |comp| {
        let out = slice_mut(v, n, "value")?;
        let s = comp.proxy.get_string(slice(vr, n, "vr")?)?;
        comp.strings = s.iter().map(|x| to_cstring(x)).collect();
        for (o, cs) in out.iter_mut().zip(&comp.strings) {
            *o = cs.as_ptr();
        }
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
#[no_mangle]
pub unsafe extern "C" fn fmi2SetReal(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    n: usize,
    v: *const fmi2Real,
) -> fmi2Status {
    with(c, "fmi2SetReal", |comp| {
        comp.proxy
            .set_real(slice(vr, n, "vr")?, slice(v, n, "value")?)?;
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
#[no_mangle]
pub unsafe extern "C" fn fmi2SetInteger(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    n: usize,
    v: *const fmi2Integer,
) -> fmi2Status {
    with(c, "fmi2SetInteger", |comp| {
        comp.proxy
            .set_integer(slice(vr, n, "vr")?, slice(v, n, "value")?)?;
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
#[no_mangle]
pub unsafe extern "C" fn fmi2SetBoolean(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    n: usize,
    v: *const fmi2Boolean,
) -> fmi2Status {
    with(c, "fmi2SetBoolean", |comp| {
        let b: Vec<bool> = slice(v, n, "value")?.iter().map(|&x| x != 0).collect();
        comp.proxy.set_boolean(slice(vr, n, "vr")?, &b)?;
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
#[no_mangle]
pub unsafe extern "C" fn fmi2SetString(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    n: usize,
    v: *const fmi2String,
) -> fmi2Status {
    with(c, "fmi2SetString", |comp| {
        let mut s = Vec::with_capacity(n);
        for &p in slice(v, n, "value")? {
            s.push(string(p).ok_or("fmi2SetString: a value is NULL")?);
        }
        comp.proxy.set_string(slice(vr, n, "vr")?, &s)?;
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
#[no_mangle]
pub unsafe extern "C" fn fmi2DoStep(
    c: fmi2Component,
    t: fmi2Real,
    h: fmi2Real,
    _no_set_prior: fmi2Boolean,
) -> fmi2Status {
    with(c, "fmi2DoStep", |comp| {
        comp.proxy.do_step(t, h)?;
        Ok(OK)
    })
}

macro_rules! refuse {
    ($name:ident, $c:literal, ($($arg:ident: $ty:ty),*), $why:literal) => {
        /// # Safety
        /// `c` from fmi2Instantiate.
        #[no_mangle]
        pub unsafe extern "C" fn $name(c: fmi2Component, $($arg: $ty),*) -> fmi2Status {
            $(let _ = $arg;)*
            with(c, $c, |_| Err(concat!($c, ": ", $why).to_string()))
        }
    };
}

refuse!(fmi2GetFMUstate, "fmi2GetFMUstate", (s: *mut fmi2FMUstate), "the proxy cannot save the remote FMU's state (canGetAndSetFMUstate is false)");
refuse!(fmi2SetFMUstate, "fmi2SetFMUstate", (s: fmi2FMUstate), "the proxy cannot restore FMU states");
refuse!(fmi2FreeFMUstate, "fmi2FreeFMUstate", (s: *mut fmi2FMUstate), "the proxy has no FMU states");
refuse!(fmi2SerializedFMUstateSize, "fmi2SerializedFMUstateSize", (s: fmi2FMUstate, n: *mut usize), "the proxy cannot serialize FMU states");
refuse!(fmi2SerializeFMUstate, "fmi2SerializeFMUstate", (s: fmi2FMUstate, b: *mut sys::fmi2Byte, n: usize), "the proxy cannot serialize FMU states");
refuse!(fmi2DeSerializeFMUstate, "fmi2DeSerializeFMUstate", (b: *const sys::fmi2Byte, n: usize, s: *mut fmi2FMUstate), "the proxy cannot serialize FMU states");
refuse!(fmi2GetDirectionalDerivative, "fmi2GetDirectionalDerivative", (a: *const fmi2ValueReference, na: usize, b: *const fmi2ValueReference, nb: usize, d: *const fmi2Real, o: *mut fmi2Real), "not provided");
refuse!(fmi2SetRealInputDerivatives, "fmi2SetRealInputDerivatives", (a: *const fmi2ValueReference, n: usize, o: *const fmi2Integer, d: *const fmi2Real), "not provided");
refuse!(fmi2GetRealOutputDerivatives, "fmi2GetRealOutputDerivatives", (a: *const fmi2ValueReference, n: usize, o: *const fmi2Integer, d: *mut fmi2Real), "not provided");
refuse!(
    fmi2CancelStep,
    "fmi2CancelStep",
    (),
    "steps are synchronous; there is none to cancel"
);
refuse!(fmi2GetStatus, "fmi2GetStatus", (k: fmi2StatusKind, s: *mut fmi2Status), "steps are synchronous; no asynchronous status");
refuse!(fmi2GetRealStatus, "fmi2GetRealStatus", (k: fmi2StatusKind, s: *mut fmi2Real), "steps are synchronous; no asynchronous status");
refuse!(fmi2GetIntegerStatus, "fmi2GetIntegerStatus", (k: fmi2StatusKind, s: *mut fmi2Integer), "steps are synchronous; no asynchronous status");
refuse!(fmi2GetBooleanStatus, "fmi2GetBooleanStatus", (k: fmi2StatusKind, s: *mut fmi2Boolean), "steps are synchronous; no asynchronous status");
refuse!(fmi2GetStringStatus, "fmi2GetStringStatus", (k: fmi2StatusKind, s: *mut fmi2String), "steps are synchronous; no asynchronous status");
