//! Instantiation, the experiment's phases, stepping and status; the calls armc's
//! FMUs do not provide (refused with a logged reason).

use super::*;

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
pub(super) unsafe fn release<C: Component>(handle: usize, ptr: *mut C) {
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
