//! Routing of messages to the importer's fmi2CallbackLogger, with categories and
//! `loggingOn`. Errors are always passed on, everything else only when its category is
//! on. `loggingOn` at instantiation switches the default categories on (all but
//! `logCalls` and `logAll`) or all off; fmi2SetDebugLogging then sets the categories it
//! names (or, naming none, every category) to its `loggingOn`.

use crate::model::{Log, LOG_CATEGORIES};
use fmi_sys::fmi2 as sys;
use std::ffi::CString;

/// Message severities, mapped to fmi2Status for the callback.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    Ok,
    Warning,
    Discard,
    Error,
    Fatal,
}

impl Level {
    fn status(self) -> sys::fmi2Status {
        match self {
            Level::Ok => sys::fmi2Status_fmi2OK,
            Level::Warning => sys::fmi2Status_fmi2Warning,
            Level::Discard => sys::fmi2Status_fmi2Discard,
            Level::Error => sys::fmi2Status_fmi2Error,
            Level::Fatal => sys::fmi2Status_fmi2Fatal,
        }
    }
}

/// The logger of one instance.
#[derive(Clone)]
pub struct Logger {
    callback: sys::fmi2CallbackLogger,
    env: sys::fmi2ComponentEnvironment,
    instance_name: CString,
    /// One flag per entry of [`LOG_CATEGORIES`].
    enabled: Vec<bool>,
}

// The environment pointer is opaque to us and only handed back to the importer's own
// callback; FMI lets an instance be used from any one thread at a time.
unsafe impl Send for Logger {}

impl Logger {
    pub fn new(
        callback: sys::fmi2CallbackLogger,
        env: sys::fmi2ComponentEnvironment,
        instance_name: &str,
        logging_on: bool,
    ) -> Self {
        Logger {
            callback,
            env,
            instance_name: to_cstring(instance_name),
            // With logging on, every category but the per-call trace (and logAll, which
            // includes it); with logging off, none.
            enabled: LOG_CATEGORIES
                .iter()
                .map(|c| logging_on && !matches!(c.name, "logCalls" | "logAll"))
                .collect(),
        }
    }

    /// fmi2SetDebugLogging: `on` for every category when none is named (FMI 2.0: "the
    /// setting applies to all categories"), else for the named ones only. An unknown
    /// name refuses the whole call and changes nothing.
    pub fn set_debug_logging(&mut self, on: bool, categories: &[String]) -> Result<(), String> {
        if categories.is_empty() {
            self.enabled.iter_mut().for_each(|e| *e = on);
            return Ok(());
        }
        // Every name checked first (nothing changes if one is unknown); no room
        // proportional to the caller's count is needed.
        if let Some(c) = categories
            .iter()
            .find(|c| !LOG_CATEGORIES.iter().any(|k| k.name == c.as_str()))
        {
            return Err(format!("unknown log category {c:?}"));
        }
        for c in categories {
            if let Some(i) = LOG_CATEGORIES.iter().position(|k| k.name == c.as_str()) {
                self.enabled[i] = on;
            }
        }
        Ok(())
    }

    /// Whether a message of `category` (not an error) would be passed on now.
    pub fn is_on(&self, category: &str) -> bool {
        self.category_on(category)
    }

    fn category_on(&self, category: &str) -> bool {
        let all = LOG_CATEGORIES.iter().position(|k| k.name == "logAll");
        let this = LOG_CATEGORIES.iter().position(|k| k.name == category);
        let on = |i: Option<usize>| i.map(|i| self.enabled[i]).unwrap_or(false);
        on(this) || on(all)
    }

    /// Send a message if its level and category say so.
    pub fn log(&self, level: Level, category: &str, message: &str) {
        let always = matches!(level, Level::Error | Level::Fatal);
        if !(always || self.category_on(category)) {
            return;
        }
        let Some(cb) = self.callback else { return };
        let category = to_cstring(category);
        let message = to_cstring(message);
        // SAFETY: the callback comes from the importer's fmi2CallbackFunctions; the
        // message is passed as an argument of a "%s" format so '%' in it is harmless.
        unsafe {
            cb(
                self.env,
                self.instance_name.as_ptr(),
                level.status(),
                category.as_ptr(),
                c"%s".as_ptr(),
                message.as_ptr(),
            );
        }
    }

    pub fn error(&self, message: &str) {
        self.log(Level::Error, "logStatusError", message);
    }

    pub fn call(&self, message: &str) {
        self.log(Level::Ok, "logCalls", message);
    }
}

impl Log for Logger {
    fn event(&self, message: &str) {
        self.log(Level::Ok, "logEvents", message);
    }

    fn warning(&self, message: &str) {
        self.log(Level::Warning, "logStatusWarning", message);
    }
}

/// A C string of `s`, with any interior NUL replaced so nothing is lost silently.
pub fn to_cstring(s: &str) -> CString {
    CString::new(s.replace('\0', "\\0")).expect("NULs were replaced")
}
