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

/// Keeping the library loaded for the rest of the process once an instance exists.
///
/// Zenoh's runtime threads outlive every instance (they are process-wide), so an
/// importer that unloads the library after fmi2FreeInstance would pull their code from
/// under them: Windows' FreeLibrary does unload it, and the next wake-up of such a
/// thread crashes the host (seen under wine: a page fault on execute at exit). On
/// Windows the module is pinned (GetModuleHandleExW with
/// GET_MODULE_HANDLE_EX_FLAG_PIN); glibc already never unloads a library with live
/// thread-local destructors, so elsewhere nothing is done.
mod pin {
    #[cfg(windows)]
    pub fn this_library() {
        use std::sync::Once;
        static PINNED: Once = Once::new();
        PINNED.call_once(|| {
            #[link(name = "kernel32")]
            unsafe extern "system" {
                fn GetModuleHandleExW(
                    flags: u32,
                    module_name: *const u16,
                    module: *mut *mut core::ffi::c_void,
                ) -> i32;
            }
            const GET_MODULE_HANDLE_EX_FLAG_PIN: u32 = 0x1;
            const GET_MODULE_HANDLE_EX_FLAG_FROM_ADDRESS: u32 = 0x4;
            let mut module = std::ptr::null_mut();
            // SAFETY: FROM_ADDRESS takes any address inside this module (this
            // function's); the handle written is not used further.
            unsafe {
                GetModuleHandleExW(
                    GET_MODULE_HANDLE_EX_FLAG_PIN | GET_MODULE_HANDLE_EX_FLAG_FROM_ADDRESS,
                    this_library as *const () as *const u16,
                    &mut module,
                );
            }
        });
    }

    #[cfg(not(windows))]
    pub fn this_library() {}
}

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
        pin::this_library();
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
