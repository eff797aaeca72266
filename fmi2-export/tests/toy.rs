//! The exporter's C entry points on a toy model, called as an importer would: what the
//! plant FMU cannot show (panics, String/Integer/Boolean variables, tunable
//! parameters, foreign serialized states, NULL pointers).

use fmi2_export::ffi::{self, *};
use fmi2_export::instance::Instance;
use fmi2_export::{Context, DefaultExperiment, Log, Model, StepOutcome, Variable};
use fmi_sys::fmi2 as sys;
use serde::{Deserialize, Serialize};
use std::ffi::{CStr, CString};
use std::sync::{Mutex, OnceLock};

#[derive(Clone, Serialize, Deserialize)]
struct Toy {
    u: f64,
    x: f64,
    gain: f64,
    steps: i32,
    boom: bool,
    label: String,
}

type V = Variable<Toy>;
static TOY: &[V] = &[
    V::real_input("u", 0, "input", 0.0, |m| m.u, |m, v| m.u = v),
    V::real_output("x", 1, "integral of gain * u", |m| m.x),
    V::real_parameter(
        "gain",
        2,
        "tunable gain",
        1.0,
        |m| m.gain,
        |m, v| m.gain = v,
    )
    .tunable()
    .range(0.0, 10.0),
    V::integer_output("steps", 0, "doSteps so far", |m| m.steps),
    V::boolean_parameter(
        "boom",
        0,
        "panic in the next doStep",
        false,
        |m| m.boom,
        |m, v| m.boom = v,
    )
    .tunable(),
    V::string_parameter(
        "label",
        0,
        "a name",
        "toy",
        |m| &m.label,
        |m, v| m.label = v.to_string(),
    ),
];

impl Model for Toy {
    const MODEL_IDENTIFIER: &'static str = "toy";
    const MODEL_NAME: &'static str = "Toy";
    const DESCRIPTION: &'static str = "x' = gain u";
    const VERSION: &'static str = "1";
    const DEFAULT_EXPERIMENT: DefaultExperiment = DefaultExperiment {
        start_time: 0.0,
        stop_time: 1.0,
        step_size: 0.1,
    };
    fn variables() -> &'static [Variable<Self>] {
        TOY
    }
    fn new(_: &Context) -> Result<Self, String> {
        Ok(Toy {
            u: f64::NAN,
            x: 0.0,
            gain: f64::NAN,
            steps: 0,
            boom: true,
            label: String::new(),
        })
    }
    fn initialize(&mut self, _: f64, log: &dyn Log) -> Result<(), String> {
        log.event("toy up");
        Ok(())
    }
    fn do_step(&mut self, _t: f64, h: f64, _: &dyn Log) -> Result<StepOutcome, String> {
        if self.boom {
            panic!("boom at step {}", self.steps);
        }
        self.x += self.gain * self.u * h;
        self.steps += 1;
        Ok(if self.x > 100.0 {
            StepOutcome::Terminate
        } else {
            StepOutcome::Complete
        })
    }
}

/// A second model, identical but for its name: another GUID.
#[derive(Clone, Serialize, Deserialize)]
struct Other(Toy);
impl Model for Other {
    const MODEL_IDENTIFIER: &'static str = "other";
    const MODEL_NAME: &'static str = "Other";
    const DESCRIPTION: &'static str = "";
    const VERSION: &'static str = "1";
    const DEFAULT_EXPERIMENT: DefaultExperiment = Toy::DEFAULT_EXPERIMENT;
    fn variables() -> &'static [Variable<Self>] {
        static T: &[Variable<Other>] = &[Variable::real_input(
            "u",
            0,
            "",
            0.0,
            |m| m.0.u,
            |m, v| m.0.u = v,
        )];
        T
    }
    fn new(c: &Context) -> Result<Self, String> {
        Toy::new(c).map(Other)
    }
    fn initialize(&mut self, _: f64, _: &dyn Log) -> Result<(), String> {
        Ok(())
    }
    fn do_step(&mut self, _: f64, _: f64, _: &dyn Log) -> Result<StepOutcome, String> {
        Ok(StepOutcome::Complete)
    }
}

/// Messages reach us through fmi-sys's C logger, which formats the variadic call and
/// hands it to the `log` crate; this logger keeps them.
struct Capture;
static LINES: Mutex<Vec<(String, String)>> = Mutex::new(Vec::new());
impl log::Log for Capture {
    fn enabled(&self, _: &log::Metadata) -> bool {
        true
    }
    fn log(&self, r: &log::Record) {
        LINES
            .lock()
            .unwrap()
            .push((r.target().to_string(), r.args().to_string()));
    }
    fn flush(&self) {}
}

fn lines(instance: &str) -> String {
    LINES
        .lock()
        .unwrap()
        .iter()
        .filter(|(t, _)| t == instance)
        .map(|(_, m)| m.as_str())
        .collect::<Vec<_>>()
        .join("\n")
}

fn callbacks() -> &'static fmi2CallbackFunctions {
    static INIT: OnceLock<()> = OnceLock::new();
    INIT.get_or_init(|| {
        log::set_logger(&Capture).unwrap();
        log::set_max_level(log::LevelFilter::Trace);
    });
    static CB: OnceLock<usize> = OnceLock::new();
    let p = *CB.get_or_init(|| {
        Box::into_raw(Box::new(fmi2CallbackFunctions {
            logger: Some(sys::logger::callback_logger_handler),
            allocateMemory: None,
            freeMemory: None,
            stepFinished: None,
            componentEnvironment: std::ptr::null_mut(),
        })) as usize
    });
    unsafe { &*(p as *const fmi2CallbackFunctions) }
}

const OK: fmi2Status = sys::fmi2Status_fmi2OK;
const ERR: fmi2Status = sys::fmi2Status_fmi2Error;

fn new_toy(name: &str) -> fmi2Component {
    let name = CString::new(name).unwrap();
    let guid = CString::new(fmi2_export::description::guid::<Toy>()).unwrap();
    let c = unsafe {
        ffi::instantiate::<Instance<Toy>>(
            name.as_ptr(),
            sys::fmi2Type_fmi2CoSimulation,
            guid.as_ptr(),
            c"file:///tmp/toy/resources".as_ptr(),
            callbacks(),
            0,
            1,
        )
    };
    assert!(!c.is_null());
    c
}

fn init(c: fmi2Component) {
    unsafe {
        assert_eq!(
            ffi::setup_experiment::<Instance<Toy>>(c, 0, 0.0, 0.0, 0, 0.0),
            OK
        );
        assert_eq!(ffi::enter_initialization_mode::<Instance<Toy>>(c), OK);
        assert_eq!(ffi::exit_initialization_mode::<Instance<Toy>>(c), OK);
    }
}

fn get_x(c: fmi2Component) -> f64 {
    let mut x = 0.0;
    assert_eq!(
        unsafe { ffi::get_real::<Instance<Toy>>(c, [1].as_ptr(), 1, &mut x) },
        OK
    );
    x
}

#[test]
fn start_values_come_from_the_table() {
    let c = new_toy("starts");
    unsafe {
        assert_eq!(ffi::enter_initialization_mode::<Instance<Toy>>(c), OK);
        let mut g = 0.0;
        assert_eq!(
            ffi::get_real::<Instance<Toy>>(c, [2].as_ptr(), 1, &mut g),
            OK
        );
        assert_eq!(g, 1.0); // not the NAN of Toy::new
        let mut s: fmi2String = std::ptr::null();
        assert_eq!(
            ffi::get_string::<Instance<Toy>>(c, [0].as_ptr(), 1, &mut s),
            OK
        );
        assert_eq!(CStr::from_ptr(s).to_str().unwrap(), "toy");
        let mut b = 7;
        assert_eq!(
            ffi::get_boolean::<Instance<Toy>>(c, [0].as_ptr(), 1, &mut b),
            OK
        );
        assert_eq!(b, 0);
        ffi::free_instance::<Instance<Toy>>(c);
    }
}

#[test]
fn a_panic_becomes_a_logged_error_and_reset_recovers() {
    let c = new_toy("panics");
    unsafe {
        assert_eq!(
            ffi::set_boolean::<Instance<Toy>>(c, [0].as_ptr(), 1, [1].as_ptr()),
            OK
        );
        init(c);
        assert_eq!(ffi::do_step::<Instance<Toy>>(c, 0.0, 0.1, 1), ERR);
        assert!(lines("panics").contains("internal error (panic): boom at step 0"));
        // Error state: outputs can be read, stepping is refused, reset works.
        get_x(c);
        assert_eq!(ffi::do_step::<Instance<Toy>>(c, 0.0, 0.1, 1), ERR);
        assert_eq!(ffi::reset::<Instance<Toy>>(c), OK);
        init(c);
        assert_eq!(
            ffi::set_real::<Instance<Toy>>(c, [0].as_ptr(), 1, [2.0].as_ptr()),
            OK
        );
        assert_eq!(ffi::do_step::<Instance<Toy>>(c, 0.0, 0.5, 1), OK);
        assert!((get_x(c) - 1.0).abs() < 1e-15);
        ffi::free_instance::<Instance<Toy>>(c);
    }
}

#[test]
fn tunable_parameters_change_while_stepping_fixed_ones_do_not() {
    let c = new_toy("tunable");
    unsafe {
        init(c);
        assert_eq!(
            ffi::set_real::<Instance<Toy>>(c, [0, 2].as_ptr(), 2, [1.0, 3.0].as_ptr()),
            OK
        );
        assert_eq!(ffi::do_step::<Instance<Toy>>(c, 0.0, 1.0, 1), OK);
        assert_eq!(get_x(c), 3.0);
        let label = CString::new("renamed").unwrap();
        assert_eq!(
            ffi::set_string::<Instance<Toy>>(c, [0].as_ptr(), 1, [label.as_ptr()].as_ptr()),
            ERR
        );
        assert!(lines("tunable")
            .contains("label (parameter fixed) cannot be set in state StepComplete"));
        let mut n = 0;
        assert_eq!(
            ffi::get_integer::<Instance<Toy>>(c, [0].as_ptr(), 1, &mut n),
            OK
        );
        assert_eq!(n, 1);
        ffi::free_instance::<Instance<Toy>>(c);
    }
}

#[test]
fn strings_round_trip_and_null_is_refused() {
    let c = new_toy("strings");
    unsafe {
        let v = CString::new("50% of 100%s").unwrap();
        assert_eq!(
            ffi::set_string::<Instance<Toy>>(c, [0].as_ptr(), 1, [v.as_ptr()].as_ptr()),
            OK
        );
        assert_eq!(
            ffi::set_string::<Instance<Toy>>(c, [0].as_ptr(), 1, [std::ptr::null()].as_ptr()),
            ERR
        );
        assert_eq!(ffi::enter_initialization_mode::<Instance<Toy>>(c), OK);
        let mut s: fmi2String = std::ptr::null();
        assert_eq!(
            ffi::get_string::<Instance<Toy>>(c, [0].as_ptr(), 1, &mut s),
            OK
        );
        assert_eq!(CStr::from_ptr(s).to_str().unwrap(), "50% of 100%s");
        ffi::free_instance::<Instance<Toy>>(c);
    }
}

#[test]
fn null_arrays_are_refused_unless_empty() {
    let c = new_toy("nulls");
    unsafe {
        init(c);
        assert_eq!(
            ffi::get_real::<Instance<Toy>>(c, [1].as_ptr(), 1, std::ptr::null_mut()),
            ERR
        );
        assert_eq!(
            ffi::get_real::<Instance<Toy>>(c, std::ptr::null(), 0, std::ptr::null_mut()),
            OK
        );
        assert_eq!(
            ffi::set_real::<Instance<Toy>>(c, std::ptr::null(), 1, [1.0].as_ptr()),
            ERR
        );
        assert_eq!(
            ffi::get_fmu_state::<Instance<Toy>>(c, std::ptr::null_mut()),
            ERR
        );
        assert_eq!(
            ffi::free_fmu_state::<Instance<Toy>>(c, std::ptr::null_mut()),
            OK
        );
        assert!(lines("nulls").contains("value[] is NULL"));
        assert_eq!(
            ffi::do_step::<Instance<Toy>>(std::ptr::null_mut(), 0.0, 0.1, 1),
            ERR
        );
        ffi::free_instance::<Instance<Toy>>(c);
    }
}

#[test]
fn instantiate_refuses_bad_arguments() {
    let guid = CString::new(fmi2_export::description::guid::<Toy>()).unwrap();
    unsafe {
        let c = ffi::instantiate::<Instance<Toy>>(
            c"x".as_ptr(),
            sys::fmi2Type_fmi2CoSimulation,
            guid.as_ptr(),
            std::ptr::null(),
            std::ptr::null(),
            0,
            0,
        );
        assert!(c.is_null(), "no callbacks");
        let c = ffi::instantiate::<Instance<Toy>>(
            c"".as_ptr(),
            sys::fmi2Type_fmi2CoSimulation,
            guid.as_ptr(),
            std::ptr::null(),
            callbacks(),
            0,
            0,
        );
        assert!(c.is_null(), "empty name");
        let c = ffi::instantiate::<Instance<Toy>>(
            c"noguid".as_ptr(),
            sys::fmi2Type_fmi2CoSimulation,
            std::ptr::null(),
            std::ptr::null(),
            callbacks(),
            0,
            0,
        );
        assert!(c.is_null(), "NULL guid");
        assert!(lines("noguid").contains("does not match"));
    }
}

#[test]
fn a_state_of_another_fmu_is_refused() {
    let c = new_toy("foreign");
    let name = CString::new("o").unwrap();
    let guid = CString::new(fmi2_export::description::guid::<Other>()).unwrap();
    assert_ne!(
        guid.to_str().unwrap(),
        fmi2_export::description::guid::<Toy>()
    );
    unsafe {
        let o = ffi::instantiate::<Instance<Other>>(
            name.as_ptr(),
            sys::fmi2Type_fmi2CoSimulation,
            guid.as_ptr(),
            std::ptr::null(),
            callbacks(),
            0,
            0,
        );
        assert!(!o.is_null());
        let mut s: fmi2FMUstate = std::ptr::null_mut();
        assert_eq!(ffi::get_fmu_state::<Instance<Other>>(o, &mut s), OK);
        let mut n = 0usize;
        assert_eq!(
            ffi::serialized_fmu_state_size::<Instance<Other>>(o, s, &mut n),
            OK
        );
        let mut buf = vec![0 as fmi2Byte; n];
        assert_eq!(
            ffi::serialize_fmu_state::<Instance<Other>>(o, s, buf.as_mut_ptr(), n - 1),
            ERR
        );
        assert_eq!(
            ffi::serialize_fmu_state::<Instance<Other>>(o, s, buf.as_mut_ptr(), n),
            OK
        );
        let mut t: fmi2FMUstate = std::ptr::null_mut();
        assert_eq!(
            ffi::deserialize_fmu_state::<Instance<Toy>>(c, buf.as_ptr(), n, &mut t),
            ERR
        );
        assert!(t.is_null());
        assert!(lines("foreign").contains("saved by another FMU"));
        assert_eq!(ffi::free_fmu_state::<Instance<Other>>(o, &mut s), OK);
        assert!(s.is_null());
        ffi::free_instance::<Instance<Other>>(o);
        ffi::free_instance::<Instance<Toy>>(c);
    }
}

#[test]
fn terminate_request_is_a_discard_with_the_flag_set() {
    let c = new_toy("terminates");
    unsafe {
        init(c);
        assert_eq!(
            ffi::set_real::<Instance<Toy>>(c, [0, 2].as_ptr(), 2, [1000.0, 1.0].as_ptr()),
            OK
        );
        assert_eq!(
            ffi::do_step::<Instance<Toy>>(c, 0.0, 1.0, 1),
            sys::fmi2Status_fmi2Discard
        );
        let mut flag = 0;
        let st = ffi::get_status::<Instance<Toy>>(
            c,
            "fmi2GetBooleanStatus",
            sys::fmi2StatusKind_fmi2Terminated,
            Some(StatusValue::Boolean(&mut flag)),
        );
        assert_eq!((st, flag), (OK, 1));
        assert_eq!(ffi::do_step::<Instance<Toy>>(c, 1.0, 1.0, 1), ERR); // StepFailed
        assert_eq!(ffi::terminate::<Instance<Toy>>(c), OK);
        ffi::free_instance::<Instance<Toy>>(c);
    }
}

#[test]
fn logging_is_off_unless_asked_but_errors_always_pass() {
    let name = CString::new("silent").unwrap();
    let guid = CString::new(fmi2_export::description::guid::<Toy>()).unwrap();
    unsafe {
        let c = ffi::instantiate::<Instance<Toy>>(
            name.as_ptr(),
            sys::fmi2Type_fmi2CoSimulation,
            guid.as_ptr(),
            std::ptr::null(),
            callbacks(),
            0,
            0,
        );
        init(c);
        assert!(!lines("silent").contains("toy up"));
        assert_eq!(ffi::do_step::<Instance<Toy>>(c, 5.0, 0.1, 1), ERR);
        assert!(lines("silent").contains("does not match"));
        let cats = [c"logEvents".as_ptr()];
        assert_eq!(
            ffi::set_debug_logging::<Instance<Toy>>(c, 1, 1, cats.as_ptr()),
            OK
        );
        assert_eq!(ffi::reset::<Instance<Toy>>(c), OK);
        assert!(lines("silent").contains("reset to start values"));
        ffi::free_instance::<Instance<Toy>>(c);
    }
}

#[test]
fn no_step_reports_ok_with_a_non_finite_output() {
    // u unbounded, gain at its maximum: x overflows to infinity on the second step.
    let c = new_toy("overflow");
    unsafe {
        assert_eq!(
            ffi::set_boolean::<Instance<Toy>>(c, [0].as_ptr(), 1, [0].as_ptr()),
            OK
        );
        init(c);
        assert_eq!(
            ffi::set_real::<Instance<Toy>>(c, [0].as_ptr(), 1, [f64::MAX].as_ptr()),
            OK
        );
        assert_eq!(
            ffi::set_real::<Instance<Toy>>(c, [2].as_ptr(), 1, [10.0].as_ptr()),
            OK
        );
        // x = 10 u 0.1 = 1.8e308 overflows: the step is an error, not OK with x = inf.
        assert_eq!(ffi::do_step::<Instance<Toy>>(c, 0.0, 0.1, 1), ERR);
        assert!(lines("overflow").contains("output x = inf is not finite"));
        ffi::free_instance::<Instance<Toy>>(c);
    }
}

#[test]
fn a_pointer_that_is_not_a_live_instance_is_refused_unread() {
    let c = new_toy("freed");
    unsafe {
        init(c);
        ffi::free_instance::<Instance<Toy>>(c);
        // Freed: every call is refused, a second free is harmless.
        assert_eq!(ffi::do_step::<Instance<Toy>>(c, 0.0, 0.1, 1), ERR);
        ffi::free_instance::<Instance<Toy>>(c);
        // Garbage and another model's instance are refused the same way.
        let mut junk = vec![0xffu8; 4096];
        let j = junk.as_mut_ptr() as fmi2Component;
        assert_eq!(ffi::do_step::<Instance<Toy>>(j, 0.0, 0.1, 1), ERR);
        let o = new_toy("the-other");
        assert_eq!(ffi::terminate::<Instance<Other>>(o), ERR);
        ffi::free_instance::<Instance<Toy>>(o);
    }
}

#[test]
fn states_are_freed_with_their_instance() {
    use fmi2_export::instance::Snapshot;
    let before = fmi2_export::registry::count::<Snapshot<Toy>>();
    let c = new_toy("states");
    unsafe {
        init(c);
        for _ in 0..5 {
            let mut s: fmi2FMUstate = std::ptr::null_mut();
            assert_eq!(ffi::get_fmu_state::<Instance<Toy>>(c, &mut s), OK);
        }
        assert_eq!(fmi2_export::registry::count::<Snapshot<Toy>>(), before + 5);
        ffi::free_instance::<Instance<Toy>>(c);
    }
    assert_eq!(fmi2_export::registry::count::<Snapshot<Toy>>(), before);
}

#[test]
fn a_string_parameter_is_a_path_unless_declared_text() {
    // The toy's `label` declares nothing: a host that confines files takes it for one.
    let xml = fmi2_export::description::model_description::<Toy>();
    let vars = fmi2_export::docs::declared_variables(&xml).unwrap();
    let label = vars.iter().find(|v| v.name == "label").unwrap();
    assert_eq!(label.string_kind, "path");
    assert!(xml.contains(r#"<Variable name="label" string="path"/>"#));
}
