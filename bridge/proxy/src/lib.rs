//! The proxy FMU library (`armc_proxy`): the bundler ships it, renamed to the
//! proxy's model identifier, beside a copy of the target's modelDescription.xml with
//! the [`bridge::proxy_spec`] variables added. An importer loads it as if it were the
//! target; each communication step is one request to the bridge server.
//!
//! Its C entry points are the exporter's own ([`fmi2_export::export_component!`]) over
//! [`ProxyComponent`]: the same pointer checks, panic handling, call state machine and
//! logging as every FMU of the project. State saving is not provided (declared so in
//! the XML).

pub mod proxy;

use fmi2_export::component::{Component, Instantiation};
use fmi2_export::instance::CallResult;
use fmi2_export::logger::{to_cstring, Logger};
use fmi2_export::state::Call;
use fmi2_export::StepOutcome;
use proxy::Proxy;
use std::ffi::CString;

/// One proxy instance behind an `fmi2Component`.
pub struct ProxyComponent {
    proxy: Proxy,
    /// C strings handed out by fmi2GetString, alive until the next call.
    strings: Vec<CString>,
}

impl Component for ProxyComponent {
    type State = ();
    const HAS_STATE: bool = false;

    fn instantiate(a: Instantiation) -> Result<Self, String> {
        Ok(ProxyComponent {
            proxy: Proxy::new(&a.instance_name, &a.guid, a.resource_dir, a.log)?,
            strings: Vec::new(),
        })
    }
    fn log(&self) -> &Logger {
        &self.proxy.log
    }
    fn log_mut(&mut self) -> &mut Logger {
        &mut self.proxy.log
    }
    fn check(&self, call: Call, fname: &str) -> CallResult {
        self.proxy.check(call, fname)
    }
    fn fail(&mut self) {
        self.proxy.fail()
    }
    fn setup_experiment(&mut self, start: f64, stop: Option<f64>) -> CallResult {
        self.proxy.setup_experiment(start, stop)
    }
    fn enter_initialization_mode(&mut self) -> CallResult {
        self.proxy.enter_initialization_mode()
    }
    fn exit_initialization_mode(&mut self) -> CallResult {
        self.proxy.exit_initialization_mode()
    }
    fn terminate(&mut self) -> CallResult {
        self.proxy.terminate()
    }
    fn reset(&mut self) -> CallResult {
        self.proxy.reset()
    }
    fn get_real(&mut self, vr: &[u32], out: &mut [f64]) -> CallResult {
        self.proxy.get_real(vr, out)
    }
    fn get_integer(&mut self, vr: &[u32], out: &mut [i32]) -> CallResult {
        self.proxy.get_integer(vr, out)
    }
    fn get_boolean(&mut self, vr: &[u32], out: &mut [bool]) -> CallResult {
        self.proxy.get_boolean(vr, out)
    }
    fn get_string(&mut self, vr: &[u32]) -> CallResult<&[CString]> {
        let s = self.proxy.get_string(vr)?;
        self.strings = s.iter().map(|x| to_cstring(x)).collect();
        Ok(&self.strings)
    }
    fn set_real(&mut self, vr: &[u32], v: &[f64]) -> CallResult {
        self.proxy.set_real(vr, v)
    }
    fn set_integer(&mut self, vr: &[u32], v: &[i32]) -> CallResult {
        self.proxy.set_integer(vr, v)
    }
    fn set_boolean(&mut self, vr: &[u32], v: &[bool]) -> CallResult {
        self.proxy.set_boolean(vr, v)
    }
    fn set_string(&mut self, vr: &[u32], v: &[String]) -> CallResult {
        self.proxy.set_string(vr, v)
    }
    fn do_step(&mut self, t: f64, h: f64) -> CallResult<StepOutcome> {
        self.proxy.do_step(t, h)?;
        Ok(StepOutcome::Complete)
    }
    fn time(&self) -> f64 {
        self.proxy.time()
    }
    fn terminated(&self) -> bool {
        false
    }
    fn on_free(&mut self) {
        self.proxy.close();
    }
}

fmi2_export::export_component!(ProxyComponent);
