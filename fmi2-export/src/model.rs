//! The trait a model implements to become an FMI 2.0 Co-Simulation FMU.
//!
//! The model sees plain Rust: its variable table, a [`Context`] at creation, and a
//! [`Log`] sink. It never sees an `fmi2*` C type; the exporter does the C side, the
//! call state machine and the checks.

use crate::variable::Variable;
use serde::{de::DeserializeOwned, Serialize};
use std::path::PathBuf;

/// What a model knows about where and how it was instantiated.
#[derive(Debug, Clone)]
pub struct Context {
    /// The instance name given by the importer.
    pub instance_name: String,
    /// The unpacked `resources/` folder, when the importer passed one.
    pub resource_dir: Option<PathBuf>,
}

/// The DefaultExperiment of the model description.
#[derive(Debug, Clone, Copy)]
pub struct DefaultExperiment {
    pub start_time: f64,
    pub stop_time: f64,
    pub step_size: f64,
}

/// A log category of the model (FMI 2.0 `LogCategories`).
#[derive(Debug, Clone, Copy)]
pub struct LogCategory {
    pub name: &'static str,
    pub description: &'static str,
}

/// The categories every FMU of this exporter declares. Errors are logged under
/// `logStatusError` whatever `loggingOn` says; the rest only when enabled.
pub const LOG_CATEGORIES: &[LogCategory] = &[
    LogCategory {
        name: "logEvents",
        description: "Initialization, parameter changes, resets and other events",
    },
    LogCategory {
        name: "logStatusWarning",
        description: "Calls that returned fmi2Warning",
    },
    LogCategory {
        name: "logStatusDiscard",
        description: "Calls that returned fmi2Discard",
    },
    LogCategory {
        name: "logStatusError",
        description: "Calls that returned fmi2Error (always logged)",
    },
    LogCategory {
        name: "logStatusFatal",
        description: "Calls that returned fmi2Fatal (always logged)",
    },
    LogCategory {
        name: "logCalls",
        description: "Every FMI function call",
    },
    LogCategory {
        name: "logAll",
        description: "All of the above",
    },
];

/// Where a model writes its messages; the exporter routes them to the importer's
/// logger with the instance name and category.
pub trait Log {
    /// An informational event (category `logEvents`), shown when logging is on.
    fn event(&self, message: &str);
    /// A warning (category `logStatusWarning`).
    fn warning(&self, message: &str);
}

/// A sink that drops everything, for using models outside an FMU (tests, the CLI).
pub struct NoLog;

impl Log for NoLog {
    fn event(&self, _: &str) {}
    fn warning(&self, _: &str) {}
}

/// What a doStep did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepOutcome {
    /// The step reached the end of the communication interval.
    Complete,
    /// The model cannot take this step and asks the master to stop (fmi2Discard, then
    /// fmi2Terminated reads true); its state and outputs stay those of the step's start,
    /// which is what fmi2LastSuccessfulTime reports.
    Terminate,
}

/// A model that the exporter turns into an FMU.
///
/// The model's state (everything `do_step` reads and writes, its parameters included)
/// must be `Clone + Serialize + DeserializeOwned`, so the exporter can implement FMU
/// state get/set and serialization for it exactly.
pub trait Model: Clone + Serialize + DeserializeOwned + Send + 'static {
    /// The FMI modelIdentifier: the shared library's and the .fmu's file name.
    const MODEL_IDENTIFIER: &'static str;
    /// Human-readable model name.
    const MODEL_NAME: &'static str;
    /// One paragraph on what the model is.
    const DESCRIPTION: &'static str;
    /// Version of the model (goes into the GUID).
    const VERSION: &'static str;
    /// Default experiment written to the XML.
    const DEFAULT_EXPERIMENT: DefaultExperiment;
    /// Whether doStep takes any communication step size (the XML's
    /// `canHandleVariableCommunicationStepSize`). Default true; a model that runs at one
    /// fixed step says false and refuses any other in `do_step`.
    const CAN_HANDLE_VARIABLE_STEP: bool = true;

    /// The variable table: the one declaration of every variable.
    fn variables() -> &'static [Variable<Self>];

    /// A model with its built-in defaults; the exporter then applies every start value
    /// of the table, so the table is what an importer sees.
    fn new(ctx: &Context) -> Result<Self, String>;

    /// Recompute calculated outputs from the current parameters and state. Called
    /// before outputs are read during initialization and after `initialize`.
    fn calculate(&mut self) {}

    /// Called at fmi2ExitInitializationMode: check parameters together (ranges of
    /// single values are checked by the exporter), and set up the state.
    fn initialize(&mut self, start_time: f64, log: &dyn Log) -> Result<(), String>;

    /// Advance from `t` to `t + h` with the current inputs.
    fn do_step(&mut self, t: f64, h: f64, log: &dyn Log) -> Result<StepOutcome, String>;

    /// Check a model restored from a serialized state where the marks of `fmu_state`
    /// cannot: the range of each run-time counter (`fmu_state::count`), such as a
    /// ring's head below its length. Everything else was held to a model rebuilt from
    /// the same settings already. Default: no counters.
    fn check_restored(&self) -> Result<(), String> {
        Ok(())
    }

    /// Files to ship in the FMU's `resources/` folder (name, bytes).
    fn resources() -> Vec<(String, Vec<u8>)> {
        Vec::new()
    }
}
