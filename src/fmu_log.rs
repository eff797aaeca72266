//! The FMUs' own messages on stderr: what an FMU sends its fmi2CallbackLogger reaches
//! the `log` facade through the `fmi` crate; warnings and errors are printed, so a
//! refusal says why (`armc: phantom_plant: error: ...`) instead of a bare status.

struct FmuLogger;

/// fmi-sys's logger callback marks its records with this module path.
const FMU_RECORDS: &str = "logger";

impl log::Log for FmuLogger {
    fn enabled(&self, m: &log::Metadata) -> bool {
        m.level() <= log::Level::Warn
    }

    fn log(&self, r: &log::Record) {
        if r.module_path() == Some(FMU_RECORDS) && self.enabled(r.metadata()) {
            let level = if r.level() == log::Level::Error {
                "error"
            } else {
                "warning"
            };
            eprintln!("armc: FMU instance {}: {level}: {}", r.target(), r.args());
            // A served instance's refusal carries these words to its remote client.
            bridge::fmu_messages::record(&r.args().to_string());
        }
    }

    fn flush(&self) {}
}

static LOGGER: FmuLogger = FmuLogger;

/// Print the FMUs' warnings and errors from now on (once per process; a second call
/// changes nothing).
pub fn install() {
    if log::set_logger(&LOGGER).is_ok() {
        log::set_max_level(log::LevelFilter::Warn);
    }
}
