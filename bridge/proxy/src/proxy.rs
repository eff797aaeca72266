//! The proxy instance: the target FMU's variables served from a local cache, every
//! communication step one request to the bridge server, and the emulated link.

use bridge::client::{Client, ClientOptions};
use bridge::link::{Link, LinkSettings};
use bridge::proxy_spec::{self as spec, Kind};
use bridge::session::{Mode, SessionOptions};
use bridge::wire::{Gets, Sets, Values};
use fmi::fmi2::schema::{Causality, Fmi2ModelDescription, ScalarVariableElement as E, Variability};
use fmi2_export::logger::Logger;
use fmi2_export::state::{Call, State};
use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::str::FromStr;

pub type CallResult<T> = Result<T, String>;

/// A target variable as the proxy needs it.
#[derive(Debug, Clone)]
pub struct Var {
    pub name: String,
    pub ty: Ty,
    pub causality: Causality,
    pub variability: Variability,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Ty {
    Real,
    Integer,
    Boolean,
    String,
}

/// A cached value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Real(f64),
    Integer(i32),
    Boolean(bool),
    String(String),
}

/// The most bytes the proxy reads of resources/bridge.json and of its copy of the
/// target's modelDescription.xml.
pub const MAX_BRIDGE_JSON: u64 = 64 << 10;
pub const MAX_DESCRIPTION: u64 = 64 << 20;

/// A resource file, checked before it is opened: a regular file (a FIFO would block
/// fmi2Instantiate, /dev/zero would read without end) of at most `max` bytes, UTF-8.
/// `Ok(None)` where an `optional` file is absent.
fn read_resource(p: &Path, max: u64, optional: bool) -> CallResult<Option<String>> {
    use fmi2_export::files::{read_at_most, regular_file};
    if optional && !p.exists() && p.symlink_metadata().is_err() {
        return Ok(None);
    }
    let meta = regular_file(p)?;
    let file = std::fs::File::open(p).map_err(|e| format!("{}: {e}", p.display()))?;
    let bytes = read_at_most(file, meta.len(), max, &p.display().to_string())?;
    String::from_utf8(bytes)
        .map(Some)
        .map_err(|_| format!("{}: not UTF-8", p.display()))
}

/// The (value reference, value) pairs of a set call that are the target's (the
/// proxy's own parameters are numbered from [`spec::VR_BASE`]).
fn target_pairs<T: Copy>(vr: &[u32], v: &[T]) -> Vec<(u32, T)> {
    vr.iter()
        .zip(v)
        .filter(|(r, _)| **r < spec::VR_BASE)
        .map(|(r, x)| (*r, *x))
        .collect()
}

/// Where to connect, from resources/bridge.json, overridable by ARMC_BRIDGE_CONNECT,
/// ARMC_BRIDGE_SERVER, ARMC_BRIDGE_PREFIX; `secure` (ARMC_BRIDGE_SECURE) names a secure
/// setup's directory (its client.txt holds the credentials).
#[derive(Debug, Clone, PartialEq)]
pub struct Endpoint {
    pub connect: String,
    pub server: String,
    pub prefix: String,
    pub secure: String,
}

impl Endpoint {
    pub fn from_resources(dir: Option<&Path>) -> CallResult<Endpoint> {
        let mut e = Endpoint {
            connect: "tcp/127.0.0.1:7447".into(),
            server: "armc".into(),
            prefix: "armc".into(),
            secure: String::new(),
        };
        if let Some(d) = dir {
            let p = d.join("bridge.json");
            if let Some(text) = read_resource(&p, MAX_BRIDGE_JSON, true)? {
                let v: serde_json::Value =
                    serde_json::from_str(&text).map_err(|err| format!("{}: {err}", p.display()))?;
                for (k, slot) in [
                    ("connect", &mut e.connect),
                    ("server", &mut e.server),
                    ("prefix", &mut e.prefix),
                    ("secure", &mut e.secure),
                ] {
                    match v.get(k) {
                        None => {}
                        Some(serde_json::Value::String(s)) => *slot = s.clone(),
                        Some(other) => {
                            return Err(format!(
                                "{}: {k} must be a string, not {other}",
                                p.display()
                            ))
                        }
                    }
                }
            }
        }
        for (k, slot) in [
            ("ARMC_BRIDGE_CONNECT", &mut e.connect),
            ("ARMC_BRIDGE_SERVER", &mut e.server),
            ("ARMC_BRIDGE_PREFIX", &mut e.prefix),
            ("ARMC_BRIDGE_SECURE", &mut e.secure),
        ] {
            if let Ok(v) = std::env::var(k) {
                if !v.is_empty() {
                    *slot = v;
                }
            }
        }
        Ok(e)
    }

    fn client_options(&self, timeout: f64) -> ClientOptions {
        ClientOptions {
            session: SessionOptions {
                prefix: self.prefix.clone(),
                mode: Mode::Client,
                connect: self
                    .connect
                    .split(',')
                    .map(|s| s.trim().to_string())
                    .collect(),
                secure: (!self.secure.is_empty()).then(|| std::path::PathBuf::from(&self.secure)),
                ..SessionOptions::default()
            },
            server: self.server.clone(),
            timeout,
        }
    }
}

/// The proxy's model description, read from its own resources/modelDescription.xml
/// (a copy of the archive's: an importer need unpack nothing but binaries/ and
/// resources/).
pub struct Description {
    pub guid: String,
    /// The target's variables with their ranges: a set is checked here as the server
    /// will check it, so a refusal comes at the set, not at the next step.
    pub catalog: bridge::catalog::Catalog,
    pub vars: HashMap<(Ty, u32), Var>,
    pub starts: HashMap<(Ty, u32), Value>,
    /// The target's outputs, read back after every step.
    pub outputs: Gets,
    /// Published plans: (output X[i], the vrs of X_plan[k,i] for k = 1..), with the
    /// vrs of `plan_dt` (Real) and `plan_len` (Integer).
    pub plan: Option<Plan>,
}

/// How a target publishes its plan (see `bridge.compensate`).
#[derive(Debug, Clone)]
pub struct Plan {
    pub outputs: Vec<(u32, Vec<u32>)>,
    pub dt_vr: u32,
    pub len_vr: u32,
    /// `plan_start` (Real output, optional): the age the first element is meant for.
    pub start_vr: Option<u32>,
}

fn find_plan(md: &Fmi2ModelDescription) -> Option<Plan> {
    let real_out = |name: &str| {
        md.model_variables.variables.iter().find(|v| {
            v.name == name && v.causality == Causality::Output && matches!(v.elem, E::Real(_))
        })
    };
    let dt_vr = real_out("plan_dt")?.value_reference;
    let len_vr = md
        .model_variables
        .variables
        .iter()
        .find(|v| v.name == "plan_len" && matches!(v.elem, E::Integer(_)))?
        .value_reference;
    let mut outputs = Vec::new();
    for v in &md.model_variables.variables {
        let Some((base, idx)) = v.name.strip_suffix(']').and_then(|n| n.split_once('[')) else {
            continue;
        };
        if v.causality != Causality::Output || base.ends_with("_plan") {
            continue;
        }
        let mut seq = Vec::new();
        for k in 1.. {
            match real_out(&format!("{base}_plan[{k},{idx}]")) {
                Some(p) => seq.push(p.value_reference),
                None => break,
            }
        }
        if !seq.is_empty() {
            outputs.push((v.value_reference, seq));
        }
    }
    let start_vr = real_out("plan_start").map(|v| v.value_reference);
    (!outputs.is_empty()).then_some(Plan {
        outputs,
        dt_vr,
        len_vr,
        start_vr,
    })
}

impl Description {
    pub fn read(resources: &Path) -> CallResult<Description> {
        let p = resources.join("modelDescription.xml");
        let text = read_resource(&p, MAX_DESCRIPTION, false)?.unwrap_or_default();
        let md =
            Fmi2ModelDescription::from_str(&text).map_err(|e| format!("{}: {e}", p.display()))?;
        let mut vars = HashMap::new();
        let mut starts = HashMap::new();
        let mut outputs = Gets::default();
        for v in &md.model_variables.variables {
            if v.value_reference >= spec::VR_BASE {
                continue;
            }
            let ty = match &v.elem {
                E::Real(r) => {
                    if let Some(s) = r.start {
                        starts.insert((Ty::Real, v.value_reference), Value::Real(s));
                    }
                    Ty::Real
                }
                E::Integer(i) => {
                    if let Some(s) = i.start {
                        starts.insert((Ty::Integer, v.value_reference), Value::Integer(s));
                    }
                    Ty::Integer
                }
                E::Enumeration => Ty::Integer,
                E::Boolean(b) => {
                    if let Some(s) = b.start {
                        starts.insert((Ty::Boolean, v.value_reference), Value::Boolean(s));
                    }
                    Ty::Boolean
                }
                E::String => Ty::String,
            };
            if v.causality == Causality::Output {
                match ty {
                    Ty::Real => outputs.real.push(v.value_reference),
                    Ty::Integer => outputs.integer.push(v.value_reference),
                    Ty::Boolean => outputs.boolean.push(v.value_reference),
                    Ty::String => outputs.string.push(v.value_reference),
                }
            }
            vars.insert(
                (ty, v.value_reference),
                Var {
                    name: v.name.clone(),
                    ty,
                    causality: v.causality.clone(),
                    variability: v.variability.unwrap_or(Variability::Continuous),
                },
            );
        }
        Ok(Description {
            catalog: bridge::catalog::Catalog::from_xml(&text)
                .map_err(|e| format!("{}: {e}", p.display()))?,
            guid: md.guid.clone(),
            plan: find_plan(&md),
            vars,
            starts,
            outputs,
        })
    }
}

/// A result on its way back over the emulated link.
struct InFlight {
    arrival: f64,
    /// End of the step that sent its inputs.
    t_end: f64,
    values: Values,
}

/// The proxy's own settings (its parameters).
#[derive(Debug, Clone)]
pub struct Settings {
    pub mode: i32,
    pub compensate: i32,
    pub link: LinkSettings,
    pub timeout: f64,
    pub endpoint: Endpoint,
}

pub struct Proxy {
    pub log: Logger,
    pub state: State,
    name: String,
    desc: Description,
    pub settings: Settings,
    connected: Endpoint,
    client: Option<Client>,
    pending: Sets,
    cache: HashMap<(Ty, u32), Value>,
    start: f64,
    stop: Option<f64>,
    link: Option<Link>,
    flight: VecDeque<InFlight>,
    applied_t_end: f64,
    age: f64,
    lost: i32,
    uplink_lost: i32,
    held: i32,
    late: i32,
    fallback: i32,
    rtt: f64,
    /// Real-time mode: requests on their way.
    waiting: VecDeque<bridge::client::Pending>,
}

impl Proxy {
    /// Connect to the server and check it hosts this FMU (fails fast if absent).
    pub fn new(
        name: &str,
        guid: &str,
        resources: Option<PathBuf>,
        log: Logger,
    ) -> CallResult<Proxy> {
        let dir = resources
            .ok_or("fmi2Instantiate: the proxy needs its resources (fmuResourceLocation)")?;
        let desc = Description::read(&dir)?;
        if guid != desc.guid {
            return Err(format!(
                "fmi2Instantiate: GUID {guid:?} does not match this FMU's {}",
                desc.guid
            ));
        }
        let endpoint = Endpoint::from_resources(Some(&dir))?;
        let settings = Settings {
            mode: 0,
            compensate: 0,
            link: LinkSettings::default(),
            timeout: 2.0,
            endpoint: endpoint.clone(),
        };
        let client = Client::connect(&endpoint.client_options(settings.timeout), &desc.guid)
            .map_err(|e| {
                format!(
                    "fmi2Instantiate: no bridge server {:?} (prefix {:?}) reachable at {}: {e:#}",
                    endpoint.server, endpoint.prefix, endpoint.connect
                )
            })?;
        log.log(
            fmi2_export::logger::Level::Ok,
            "logEvents",
            &format!(
                "connected to bridge server {:?} at {} hosting {}",
                endpoint.server, endpoint.connect, client.model_identifier
            ),
        );
        Ok(Proxy {
            log,
            state: State::Instantiated,
            name: name.to_string(),
            desc,
            settings,
            connected: endpoint,
            client: Some(client),
            pending: Sets::default(),
            cache: HashMap::new(),
            start: 0.0,
            stop: None,
            link: None,
            flight: VecDeque::new(),
            applied_t_end: 0.0,
            age: 0.0,
            lost: 0,
            uplink_lost: 0,
            held: 0,
            late: 0,
            fallback: 0,
            rtt: 0.0,
            waiting: VecDeque::new(),
        })
    }

    pub fn check(&self, call: Call, fname: &str) -> CallResult<()> {
        if call.is_allowed_in(self.state) {
            Ok(())
        } else {
            Err(format!(
                "{fname} is not allowed in state {}",
                self.state.name()
            ))
        }
    }

    pub fn fail(&mut self) {
        self.state = State::Error;
    }

    /// The end of the last step applied (fmi2LastSuccessfulTime).
    pub fn time(&self) -> f64 {
        self.applied_t_end
    }

    pub fn setup_experiment(&mut self, start: f64, stop: Option<f64>) -> CallResult<()> {
        self.check(Call::SetupExperiment, "fmi2SetupExperiment")?;
        self.start = start;
        self.stop = stop;
        self.applied_t_end = start;
        Ok(())
    }

    pub fn enter_initialization_mode(&mut self) -> CallResult<()> {
        self.check(Call::EnterInitializationMode, "fmi2EnterInitializationMode")?;
        self.state = State::InitializationMode;
        Ok(())
    }

    /// Instantiate and initialize the remote instance with every value set so far,
    /// in one round trip.
    pub fn exit_initialization_mode(&mut self) -> CallResult<()> {
        self.check(Call::ExitInitializationMode, "fmi2ExitInitializationMode")?;
        // A failed exit leaves the instance in the error state, as the target's own
        // would be: a retry must not open the remote instance without the values set
        // before (they went with the refused Open). fmi2Reset is the way back.
        let r = self.open_remote();
        if r.is_err() {
            self.state = State::Error;
        }
        r
    }

    fn open_remote(&mut self) -> CallResult<()> {
        self.link = Some(Link::new(self.settings.link).map_err(|e| format!("bridge link: {e}"))?);
        if self.settings.compensate != 0 && self.desc.plan.is_none() {
            return Err("bridge.compensate = 1, but the target publishes no plan (outputs X_plan[k,i] with plan_dt and plan_len)".into());
        }
        if self.settings.endpoint != self.connected {
            if let Some(c) = self.client.take() {
                let _ = c.shutdown();
            }
            let e = self.settings.endpoint.clone();
            let c = Client::connect(&e.client_options(self.settings.timeout), &self.desc.guid)
                .map_err(|err| {
                    format!(
                        "fmi2ExitInitializationMode: bridge server {:?} at {}: {err:#}",
                        e.server, e.connect
                    )
                })?;
            self.client = Some(c);
            self.connected = e;
        }
        let sets = std::mem::take(&mut self.pending);
        let get = self.desc.outputs.clone();
        let (name, start, stop) = (self.name.clone(), self.start, self.stop);
        let client = self.client.as_mut().ok_or("not connected")?;
        let v = client
            .open(&name, start, stop, sets, get)
            .map_err(|e| format!("fmi2ExitInitializationMode (remote open): {e:#}"))?;
        self.store(&v);
        self.state = State::StepComplete;
        Ok(())
    }

    fn store(&mut self, v: &Values) {
        let g = &self.desc.outputs;
        for (vr, x) in g.real.iter().zip(&v.real) {
            self.cache.insert((Ty::Real, *vr), Value::Real(*x));
        }
        for (vr, x) in g.integer.iter().zip(&v.integer) {
            self.cache.insert((Ty::Integer, *vr), Value::Integer(*x));
        }
        for (vr, x) in g.boolean.iter().zip(&v.boolean) {
            self.cache.insert((Ty::Boolean, *vr), Value::Boolean(*x));
        }
        for (vr, x) in g.string.iter().zip(&v.string) {
            self.cache
                .insert((Ty::String, *vr), Value::String(x.clone()));
        }
    }

    pub fn do_step(&mut self, t: f64, h: f64) -> CallResult<()> {
        self.check(Call::DoStep, "fmi2DoStep")?;
        if h.is_nan() || h <= 0.0 {
            return Err(format!("fmi2DoStep: communication step {h} must be > 0"));
        }
        let sets = std::mem::take(&mut self.pending);
        let get = self.desc.outputs.clone();
        let t_end = t + h;
        if self.settings.mode == 2 {
            return self.real_time_step(sets, t, h, get);
        }
        // A request lost on the uplink (mode 1): the remote FMU steps on the inputs it
        // had, as a remote controller that misses a sample does.
        let sets = if self.settings.mode == 1
            && self
                .link
                .as_mut()
                .expect("set at exit initialization")
                .draw_uplink()
        {
            self.uplink_lost += 1;
            Sets::default()
        } else {
            sets
        };
        let client = self.client.as_mut().ok_or("not connected")?;
        let sent = std::time::Instant::now();
        let v = match client.step(sets, t, h, get) {
            Ok(v) => v,
            Err(e) => {
                self.state = State::Error;
                return Err(format!("fmi2DoStep(t = {t}): {e:#}"));
            }
        };
        self.rtt = sent.elapsed().as_secs_f64();
        if self.settings.mode == 0 {
            self.store(&v);
            self.applied_t_end = t_end;
            self.age = 0.0;
            self.compensate();
            return Ok(());
        }
        let link = self.link.as_mut().expect("set at exit initialization");
        match link.draw() {
            None => self.lost += 1,
            Some(d) => self.flight.push_back(InFlight {
                arrival: t_end + d,
                t_end,
                values: v,
            }),
        }
        // Deliver what has arrived by the end of this step; the newest result wins.
        let eps = 1e-9 * h;
        let mut newest: Option<InFlight> = None;
        let mut keep = VecDeque::with_capacity(self.flight.len());
        for f in self.flight.drain(..) {
            if f.arrival > t_end + eps {
                keep.push_back(f);
            } else if newest.as_ref().is_none_or(|n| f.t_end > n.t_end) {
                if newest.is_some() {
                    self.late += 1;
                }
                newest = Some(f);
            } else {
                self.late += 1;
            }
        }
        self.flight = keep;
        self.deliver(newest.map(|n| (n.t_end, n.values)), t_end);
        Ok(())
    }

    /// Use `newest` (end time of its step, values) if it is newer than what is in use.
    fn deliver(&mut self, newest: Option<(f64, Values)>, t_end: f64) {
        match newest {
            Some((te, v)) if te > self.applied_t_end || self.applied_t_end == self.start => {
                self.store(&v);
                self.applied_t_end = te;
            }
            Some(_) => {
                self.late += 1;
                self.held += 1;
            }
            None => self.held += 1,
        }
        self.age = t_end - self.applied_t_end;
        self.compensate();
    }

    /// Latency compensation: replace each planned output by the element of the newest
    /// plan that matches its age.
    fn compensate(&mut self) {
        if self.settings.compensate == 0 {
            return;
        }
        // Borrowed, not cloned: this runs in every doStep.
        let Some(plan) = self.desc.plan.as_ref() else {
            return;
        };
        let dt = match self.cache.get(&(Ty::Real, plan.dt_vr)) {
            Some(Value::Real(d)) if *d > 0.0 => *d,
            _ => return,
        };
        let len = match self.cache.get(&(Ty::Integer, plan.len_vr)) {
            Some(Value::Integer(n)) => (*n).max(1) as usize,
            _ => 1,
        };
        let start = match plan.start_vr.and_then(|v| self.cache.get(&(Ty::Real, v))) {
            Some(Value::Real(s)) => *s,
            _ => 0.0,
        };
        // A result younger than the plan expects uses its first element.
        let k = ((self.age - start).max(0.0) / dt + 1e-9).floor() as usize;
        let k = if k >= len {
            self.fallback += 1;
            len - 1
        } else {
            k
        };
        for (out, seq) in &plan.outputs {
            let Some(&vr) = seq.get(k.min(seq.len() - 1)) else {
                continue;
            };
            if let Some(v) = self.cache.get(&(Ty::Real, vr)).cloned() {
                self.cache.insert((Ty::Real, *out), v);
            }
        }
    }

    /// Real time: send this step's inputs without waiting, and use the newest reply
    /// that has arrived (the master paces the wall clock).
    fn real_time_step(&mut self, sets: Sets, t: f64, h: f64, get: Gets) -> CallResult<()> {
        let t_end = t + h;
        let client = self.client.as_mut().ok_or("not connected")?;
        let p = client
            .send_step(sets, t, h, get)
            .map_err(|e| format!("fmi2DoStep(t = {t}): {e:#}"))?;
        self.waiting.push_back(p);
        let mut newest: Option<(f64, Values)> = None;
        let mut still = VecDeque::with_capacity(self.waiting.len());
        let mut refused = None;
        for p in self.waiting.drain(..) {
            match client.poll(&p) {
                bridge::client::Poll::Waiting => still.push_back(p),
                bridge::client::Poll::Gone => self.lost += 1,
                bridge::client::Poll::Ready(Err(e)) => {
                    self.lost += 1;
                    refused = Some(e);
                }
                bridge::client::Poll::Ready(Ok(v)) => {
                    self.rtt = p.sent.elapsed().as_secs_f64();
                    if newest.as_ref().is_none_or(|n| p.t_end > n.0) {
                        if newest.is_some() {
                            self.late += 1;
                        }
                        newest = Some((p.t_end, v));
                    } else {
                        self.late += 1;
                    }
                }
            }
        }
        self.waiting = still;
        if let Some(e) = refused {
            self.log.log(
                fmi2_export::logger::Level::Warning,
                "logStatusWarning",
                &format!("a real-time step was refused or timed out: {e:#}"),
            );
        }
        self.deliver(newest, t_end);
        Ok(())
    }

    pub fn terminate(&mut self) -> CallResult<()> {
        self.check(Call::Terminate, "fmi2Terminate")?;
        if let Some(c) = self.client.as_mut() {
            c.close()
                .map_err(|e| format!("fmi2Terminate (remote close): {e:#}"))?;
        }
        self.state = State::Terminated;
        Ok(())
    }

    pub fn reset(&mut self) -> CallResult<()> {
        self.check(Call::Reset, "fmi2Reset")?;
        if let Some(c) = self.client.as_mut() {
            let _ = c.close();
        }
        self.pending = Sets::default();
        self.cache.clear();
        self.flight.clear();
        self.waiting.clear();
        (self.age, self.lost, self.held, self.late, self.fallback) = (0.0, 0, 0, 0, 0);
        self.uplink_lost = 0;
        self.state = State::Instantiated;
        Ok(())
    }

    /// Close the remote instance and the session (no thread or socket left).
    pub fn close(&mut self) {
        if let Some(mut c) = self.client.take() {
            if matches!(
                self.state,
                State::InitializationMode | State::StepComplete | State::StepFailed | State::Error
            ) {
                let _ = c.close();
            }
            let _ = c.shutdown();
        }
    }

    fn target(&self, ty: Ty, vr: u32) -> CallResult<&Var> {
        self.desc
            .vars
            .get(&(ty, vr))
            .ok_or_else(|| format!("no {ty:?} variable with value reference {vr}"))
    }

    fn settable(&self, vr: u32, ty: Ty) -> CallResult<()> {
        let v = self.target(ty, vr)?;
        let ok = match v.causality {
            Causality::Input => true,
            Causality::Parameter => match v.variability {
                Variability::Tunable => true,
                _ => matches!(self.state, State::Instantiated | State::InitializationMode),
            },
            _ => false,
        };
        if !ok {
            return Err(format!(
                "{} ({:?}, {:?}) cannot be set in state {}",
                v.name,
                v.causality,
                v.variability,
                self.state.name()
            ));
        }
        Ok(())
    }

    fn own_param(&self, vr: u32) -> CallResult<&'static spec::ProxyVar> {
        let p = spec::find(vr).ok_or_else(|| format!("no variable with value reference {vr}"))?;
        if p.causality != "parameter" {
            return Err(format!("{} is an output", p.name));
        }
        if p.variability == "fixed"
            && !matches!(self.state, State::Instantiated | State::InitializationMode)
        {
            return Err(format!("{} is fixed after initialization", p.name));
        }
        Ok(p)
    }

    fn in_range(p: &spec::ProxyVar, x: f64) -> CallResult<()> {
        if !x.is_finite() || p.min.is_some_and(|m| x < m) || p.max.is_some_and(|m| x > m) {
            return Err(format!(
                "{} = {x} is out of range [{}, {}]",
                p.name,
                p.min.unwrap_or(f64::NEG_INFINITY),
                p.max.unwrap_or(f64::INFINITY)
            ));
        }
        Ok(())
    }

    /// The target's own checks of `sets` (ranges, NaN, infinities, causality now), so
    /// the proxy refuses at the set what the server would refuse at the next step.
    fn in_catalog(&self, sets: &Sets, fname: &str) -> CallResult<()> {
        use bridge::catalog::{Limits, Phase, Refusal};
        let phase = match self.state {
            State::StepComplete => Phase::Step,
            _ => Phase::Init,
        };
        let limits = Limits {
            max_values: usize::MAX,
            ..Limits::default()
        };
        match self
            .desc
            .catalog
            .check(sets, &Gets::default(), phase, &limits, None)
        {
            Ok(_) => Ok(()),
            Err(Refusal::Limit(m) | Refusal::Invalid(m) | Refusal::Forbidden(m)) => {
                Err(format!("{fname}: {m}"))
            }
        }
    }

    pub fn set_real(&mut self, vr: &[u32], v: &[f64]) -> CallResult<()> {
        self.check(Call::SetReal, "fmi2SetReal")?;
        // All or nothing: check every value before storing any.
        for (&r, &x) in vr.iter().zip(v) {
            if r >= spec::VR_BASE {
                let p = self.own_param(r)?;
                if p.kind != Kind::Real {
                    return Err(format!("{} is not a Real", p.name));
                }
                Self::in_range(p, x)?;
            } else {
                self.settable(r, Ty::Real)?;
            }
        }
        let target = Sets {
            real: target_pairs(vr, v),
            ..Sets::default()
        };
        self.in_catalog(&target, "fmi2SetReal")?;
        for (&r, &x) in vr.iter().zip(v) {
            match r {
                spec::DELAY => self.settings.link.delay = x,
                spec::JITTER => self.settings.link.jitter = x,
                spec::LOSS => self.settings.link.loss = x,
                spec::UPLINK_LOSS => self.settings.link.uplink_loss = x,
                spec::BURST => self.settings.link.burst = x,
                spec::TIMEOUT => {
                    self.settings.timeout = x;
                    if let Some(c) = self.client.as_mut() {
                        c.set_timeout(x);
                    }
                }
                _ => {
                    self.cache.insert((Ty::Real, r), Value::Real(x));
                    self.pending.real.push((r, x));
                }
            }
        }
        Ok(())
    }

    pub fn set_integer(&mut self, vr: &[u32], v: &[i32]) -> CallResult<()> {
        self.check(Call::SetOther, "fmi2SetInteger")?;
        for (&r, &x) in vr.iter().zip(v) {
            if r >= spec::VR_BASE {
                let p = self.own_param(r)?;
                if p.kind != Kind::Integer {
                    return Err(format!("{} is not an Integer", p.name));
                }
                Self::in_range(p, x as f64)?;
            } else {
                self.settable(r, Ty::Integer)?;
            }
        }
        let target = Sets {
            integer: target_pairs(vr, v),
            ..Sets::default()
        };
        self.in_catalog(&target, "fmi2SetInteger")?;
        for (&r, &x) in vr.iter().zip(v) {
            match r {
                spec::MODE => self.settings.mode = x,
                spec::COMPENSATE => self.settings.compensate = x,
                spec::SEED => self.settings.link.seed = x as u64,
                _ => {
                    self.cache.insert((Ty::Integer, r), Value::Integer(x));
                    self.pending.integer.push((r, x));
                }
            }
        }
        Ok(())
    }

    pub fn set_boolean(&mut self, vr: &[u32], v: &[bool]) -> CallResult<()> {
        self.check(Call::SetOther, "fmi2SetBoolean")?;
        for &r in vr {
            self.settable(r, Ty::Boolean)?;
        }
        for (&r, &x) in vr.iter().zip(v) {
            self.cache.insert((Ty::Boolean, r), Value::Boolean(x));
            self.pending.boolean.push((r, x));
        }
        Ok(())
    }

    pub fn set_string(&mut self, vr: &[u32], v: &[String]) -> CallResult<()> {
        self.check(Call::SetOther, "fmi2SetString")?;
        for &r in vr {
            if r >= spec::VR_BASE {
                let p = self.own_param(r)?;
                if p.kind != Kind::String {
                    return Err(format!("{} is not a String", p.name));
                }
            } else {
                self.settable(r, Ty::String)?;
            }
        }
        for (&r, x) in vr.iter().zip(v) {
            match r {
                spec::ENDPOINT => self.settings.endpoint.connect = x.clone(),
                spec::SERVER => self.settings.endpoint.server = x.clone(),
                spec::PREFIX => self.settings.endpoint.prefix = x.clone(),
                _ => {
                    self.cache.insert((Ty::String, r), Value::String(x.clone()));
                    self.pending.string.push((r, x.clone()));
                }
            }
        }
        Ok(())
    }

    fn value(&self, ty: Ty, vr: u32) -> CallResult<Value> {
        if vr >= spec::VR_BASE {
            let s = &self.settings;
            return Ok(match vr {
                spec::MODE => Value::Integer(s.mode),
                spec::COMPENSATE => Value::Integer(s.compensate),
                spec::FALLBACK => Value::Integer(self.fallback),
                spec::RTT => Value::Real(self.rtt),
                spec::DELAY => Value::Real(s.link.delay),
                spec::JITTER => Value::Real(s.link.jitter),
                spec::LOSS => Value::Real(s.link.loss),
                spec::UPLINK_LOSS => Value::Real(s.link.uplink_loss),
                spec::BURST => Value::Real(s.link.burst),
                spec::SEED => Value::Integer(s.link.seed as i32),
                spec::TIMEOUT => Value::Real(s.timeout),
                spec::ENDPOINT => Value::String(s.endpoint.connect.clone()),
                spec::SERVER => Value::String(s.endpoint.server.clone()),
                spec::PREFIX => Value::String(s.endpoint.prefix.clone()),
                spec::AGE => Value::Real(self.age),
                spec::LOST => Value::Integer(self.lost),
                spec::UPLINK_LOST => Value::Integer(self.uplink_lost),
                spec::HELD => Value::Integer(self.held),
                spec::LATE => Value::Integer(self.late),
                _ => return Err(format!("no variable with value reference {vr}")),
            });
        }
        let v = self.target(ty, vr)?;
        self.cache
            .get(&(ty, vr))
            .or_else(|| self.desc.starts.get(&(ty, vr)))
            .cloned()
            .ok_or_else(|| {
                format!(
                    "{} has no value on the proxy yet (not set, not an output)",
                    v.name
                )
            })
    }

    pub fn get_real(&self, vr: &[u32], out: &mut [f64]) -> CallResult<()> {
        self.check(Call::GetValues, "fmi2GetReal")?;
        for (r, o) in vr.iter().zip(out.iter_mut()) {
            match self.value(Ty::Real, *r)? {
                Value::Real(x) => *o = x,
                _ => return Err(format!("value reference {r} is not a Real")),
            }
        }
        Ok(())
    }

    pub fn get_integer(&self, vr: &[u32], out: &mut [i32]) -> CallResult<()> {
        self.check(Call::GetValues, "fmi2GetInteger")?;
        for (r, o) in vr.iter().zip(out.iter_mut()) {
            match self.value(Ty::Integer, *r)? {
                Value::Integer(x) => *o = x,
                _ => return Err(format!("value reference {r} is not an Integer")),
            }
        }
        Ok(())
    }

    pub fn get_boolean(&self, vr: &[u32], out: &mut [bool]) -> CallResult<()> {
        self.check(Call::GetValues, "fmi2GetBoolean")?;
        for (r, o) in vr.iter().zip(out.iter_mut()) {
            match self.value(Ty::Boolean, *r)? {
                Value::Boolean(x) => *o = x,
                _ => return Err(format!("value reference {r} is not a Boolean")),
            }
        }
        Ok(())
    }

    pub fn get_string(&self, vr: &[u32]) -> CallResult<Vec<String>> {
        self.check(Call::GetValues, "fmi2GetString")?;
        vr.iter()
            .map(|r| match self.value(Ty::String, *r)? {
                Value::String(s) => Ok(s),
                _ => Err(format!("value reference {r} is not a String")),
            })
            .collect()
    }
}
