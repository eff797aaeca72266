//! A panic inside an FMI call, with the hook an exported FMU installs: the host's
//! stderr gets nothing (no "panicked at", no backtrace) and the logged error says where
//! it happened. Run in a child process of this test binary, whose stderr is captured.

use fmi2_export::ffi::{self, *};
use fmi2_export::instance::Instance;
use fmi2_export::{Context, DefaultExperiment, Log, Model, StepOutcome, Variable};
use fmi_sys::fmi2 as sys;
use serde::{Deserialize, Serialize};
use std::ffi::CString;
use std::sync::Mutex;

#[derive(Clone, Serialize, Deserialize)]
struct Bomb;

impl Model for Bomb {
    const MODEL_IDENTIFIER: &'static str = "bomb";
    const MODEL_NAME: &'static str = "Bomb";
    const DESCRIPTION: &'static str = "panics in doStep";
    const VERSION: &'static str = "1";
    const DEFAULT_EXPERIMENT: DefaultExperiment = DefaultExperiment {
        start_time: 0.0,
        stop_time: 1.0,
        step_size: 0.1,
    };
    fn variables() -> &'static [Variable<Self>] {
        &[]
    }
    fn new(_: &Context) -> Result<Self, String> {
        Ok(Bomb)
    }
    fn initialize(&mut self, _: f64, _: &dyn Log) -> Result<(), String> {
        Ok(())
    }
    fn do_step(&mut self, _: f64, _: f64, _: &dyn Log) -> Result<StepOutcome, String> {
        let v: Vec<u8> = Vec::new();
        Ok(if v[3] == 0 {
            StepOutcome::Complete
        } else {
            StepOutcome::Terminate
        })
    }
}

static LINES: Mutex<Vec<String>> = Mutex::new(Vec::new());
struct Capture;
impl log::Log for Capture {
    fn enabled(&self, _: &log::Metadata) -> bool {
        true
    }
    fn log(&self, r: &log::Record) {
        LINES.lock().unwrap().push(r.args().to_string());
    }
    fn flush(&self) {}
}

fn child() {
    log::set_logger(&Capture).unwrap();
    log::set_max_level(log::LevelFilter::Trace);
    let cb = fmi2CallbackFunctions {
        logger: Some(sys::logger::callback_logger_handler),
        allocateMemory: None,
        freeMemory: None,
        stepFinished: None,
        componentEnvironment: std::ptr::null_mut(),
    };
    ffi::quiet_panics();
    let guid = CString::new(fmi2_export::description::guid::<Bomb>()).unwrap();
    unsafe {
        let c = ffi::instantiate::<Instance<Bomb>>(
            c"bomb".as_ptr(),
            sys::fmi2Type_fmi2CoSimulation,
            guid.as_ptr(),
            std::ptr::null(),
            &cb,
            0,
            1,
        );
        assert!(!c.is_null());
        assert_eq!(
            ffi::setup_experiment::<Instance<Bomb>>(c, 0, 0.0, 0.0, 0, 0.0),
            0
        );
        assert_eq!(ffi::enter_initialization_mode::<Instance<Bomb>>(c), 0);
        assert_eq!(ffi::exit_initialization_mode::<Instance<Bomb>>(c), 0);
        assert_eq!(ffi::do_step::<Instance<Bomb>>(c, 0.0, 0.1, 1), 3);
        ffi::free_instance::<Instance<Bomb>>(c);
    }
    let all = LINES.lock().unwrap().join("\n");
    // The panic is reported through the logger, with where it happened.
    println!("LOGGED: {all}");
}

#[test]
fn a_panic_prints_nothing_and_is_logged_with_its_place() {
    if std::env::var_os("ARMC_QUIET_PANIC_CHILD").is_some() {
        child();
        return;
    }
    let out = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "a_panic_prints_nothing_and_is_logged_with_its_place",
            "--nocapture",
            "--test-threads=1",
        ])
        .env("ARMC_QUIET_PANIC_CHILD", "1")
        .env("RUST_BACKTRACE", "1")
        .output()
        .unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(
        !stderr.contains("panicked") && !stderr.contains("backtrace"),
        "stderr: {stderr}"
    );
    assert!(
        stdout.contains("internal error (panic): index out of bounds")
            && stdout.contains("quiet_panics.rs:"),
        "{stdout}"
    );
}
