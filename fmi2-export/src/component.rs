//! What the C entry points in [`crate::ffi`] drive: one FMU instance behind an
//! `fmi2Component`. [`crate::instance::Instance`] (a [`crate::Model`] with its variable
//! table) is one; the bridge's proxy FMU, whose values live on a remote server, is
//! another. Both get the same C layer: pointer checks against the registry, panics
//! caught and logged, the call state machine, logging, FMU states where supported.

use crate::instance::CallResult;
use crate::logger::Logger;
use crate::model::StepOutcome;
use crate::state::Call;
use std::ffi::CString;
use std::path::PathBuf;

/// The arguments of fmi2Instantiate once the C layer checked them (a name, a
/// Co-Simulation request) and made the logger.
pub struct Instantiation {
    pub instance_name: String,
    pub guid: String,
    /// The unpacked `resources/` folder, when the importer passed a file URI.
    pub resource_dir: Option<PathBuf>,
    pub log: Logger,
}

/// One FMU instance as the C layer sees it.
pub trait Component: Sized + 'static {
    /// The FMU's saved state (fmi2GetFMUstate), if it supports saving.
    type State: 'static;
    /// Whether `get_state` and friends are supported (`canGetAndSetFMUstate`).
    const HAS_STATE: bool;

    /// fmi2Instantiate: the instance, or why not (the error is logged, NULL returned).
    fn instantiate(args: Instantiation) -> Result<Self, String>;
    fn log(&self) -> &Logger;
    fn log_mut(&mut self) -> &mut Logger;
    /// Refuse a call that is illegal in the current state.
    fn check(&self, call: Call, fname: &str) -> CallResult;
    /// Enter the error state (after a failure the instance cannot vouch for).
    fn fail(&mut self);
    fn setup_experiment(&mut self, start: f64, stop: Option<f64>) -> CallResult;
    fn enter_initialization_mode(&mut self) -> CallResult;
    fn exit_initialization_mode(&mut self) -> CallResult;
    fn terminate(&mut self) -> CallResult;
    fn reset(&mut self) -> CallResult;
    fn get_real(&mut self, vr: &[u32], out: &mut [f64]) -> CallResult;
    fn get_integer(&mut self, vr: &[u32], out: &mut [i32]) -> CallResult;
    fn get_boolean(&mut self, vr: &[u32], out: &mut [bool]) -> CallResult;
    /// The strings stay valid until the next fmi2GetString on this instance.
    fn get_string(&mut self, vr: &[u32]) -> CallResult<&[CString]>;
    fn set_real(&mut self, vr: &[u32], v: &[f64]) -> CallResult;
    fn set_integer(&mut self, vr: &[u32], v: &[i32]) -> CallResult;
    fn set_boolean(&mut self, vr: &[u32], v: &[bool]) -> CallResult;
    fn set_string(&mut self, vr: &[u32], v: &[String]) -> CallResult;
    fn do_step(&mut self, t: f64, h: f64) -> CallResult<StepOutcome>;
    /// The time reached (fmi2LastSuccessfulTime) and the terminate flag.
    fn time(&self) -> f64;
    fn terminated(&self) -> bool;
    /// fmi2FreeInstance is about to drop the instance (close what it holds open).
    fn on_free(&mut self) {}

    fn get_state(&self) -> CallResult<Self::State> {
        Err("this FMU cannot save its state (canGetAndSetFMUstate=false)".into())
    }
    fn set_state(&mut self, _s: &Self::State) -> CallResult {
        Err("this FMU cannot restore a state (canGetAndSetFMUstate=false)".into())
    }
    fn serialize(&self, _s: &Self::State) -> CallResult<Vec<u8>> {
        Err("this FMU cannot serialize states (canSerializeFMUstate=false)".into())
    }
    fn deserialize(&self, _bytes: &[u8]) -> CallResult<Self::State> {
        Err("this FMU cannot serialize states (canSerializeFMUstate=false)".into())
    }
}
