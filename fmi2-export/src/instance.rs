//! One FMU instance on the Rust side: the model, the call state, time, and the
//! table-driven get/set. The C entry points in [`crate::ffi`] only unpack pointers and
//! call in here; everything that can be checked is checked here.

use crate::logger::Logger;
use crate::model::{Context, Model, StepOutcome};
use crate::state::{Call, State};
use crate::variable::{Access, BaseType, Causality, Variable};
use serde::{Deserialize, Serialize};
use std::ffi::CString;

/// The error of an FMI call: the message is logged and fmi2Error returned.
pub type CallResult<T = ()> = Result<T, String>;

/// A saved FMU state (fmi2GetFMUstate): everything needed to continue exactly. The
/// pointers handed out for snapshots are kept in [`crate::registry`], so a pointer that
/// is not one of ours is refused before it is read.
#[derive(Clone, Serialize, Deserialize)]
pub struct Snapshot<M> {
    model: M,
    state: State,
    time: f64,
    start_time: f64,
    stop_time: Option<f64>,
    terminated: bool,
    /// Whether fmi2ExitInitializationMode succeeded since the last reset: a restore
    /// rebuilds the model from its settings up to the same point.
    initialized: bool,
}

impl<M> Snapshot<M> {
    /// For the tamper harness: a state with another call state, as a forger writes it.
    pub(crate) fn set_call_state(&mut self, s: State) {
        self.state = s;
    }
}

/// Templates an instance keeps for restoring states (the one of the run and one other).
const TEMPLATES: usize = 2;

/// Serialized states: `ARMCFMU4`, the record's length (u32, all of it), the GUID's
/// length (u32) and the GUID, the postcard encoding of the [`Snapshot`], and a CRC-32 of
/// everything before it. A buffer longer than the record is accepted both ways.
const SERIAL_MAGIC: &[u8; 8] = b"ARMCFMU4";

/// An instance of model `M`.
pub struct Instance<M: Model> {
    pub log: Logger,
    ctx: Context,
    model: M,
    state: State,
    time: f64,
    start_time: f64,
    stop_time: Option<f64>,
    terminated: bool,
    initialized: bool,
    dirty: bool,
    index: VrIndex,
    /// Positions in the table of the Real outputs, checked after every step.
    real_outputs: Vec<usize>,
    guid: String,
    /// Keeps the strings returned by fmi2GetString alive until the next call.
    strings: Vec<CString>,
    /// The models deserialized states were last held to (newest first, at most
    /// [`TEMPLATES`]), by the settings they were built from: restoring many states of
    /// one run builds its template once.
    templates: std::cell::RefCell<Vec<(Vec<u8>, serde_content::Value<'static>)>>,
}

impl<M: Model> Instance<M> {
    /// Create the model and apply the start values of the table.
    pub fn new(ctx: Context, log: Logger, guid: String) -> CallResult<Self> {
        let index = VrIndex::new(M::variables().iter().map(|v| (v.base_type(), v.vr)));
        let real_outputs = M::variables()
            .iter()
            .enumerate()
            .filter(|(_, v)| v.causality == Causality::Output && v.base_type() == BaseType::Real)
            .map(|(i, _)| i)
            .collect();
        let model = fresh_model::<M>(&ctx)?;
        Ok(Instance {
            real_outputs,
            log,
            ctx,
            model,
            state: State::Instantiated,
            time: 0.0,
            start_time: 0.0,
            stop_time: None,
            terminated: false,
            initialized: false,
            dirty: true,
            index,
            guid,
            strings: Vec::new(),
            templates: Default::default(),
        })
    }

    pub fn state(&self) -> State {
        self.state
    }

    pub fn time(&self) -> f64 {
        self.time
    }

    pub fn model(&self) -> &M {
        &self.model
    }

    /// Refuse a call that is illegal in the current state.
    pub fn check(&self, call: Call, name: &str) -> CallResult {
        if call.is_allowed_in(self.state) {
            Ok(())
        } else {
            Err(format!(
                "{name}: illegal call sequence: not allowed in state {}",
                self.state.name()
            ))
        }
    }

    /// Put the instance into the error state (after a failure the model can't vouch for).
    pub fn fail(&mut self) {
        if self.state != State::Fatal {
            self.state = State::Error;
        }
    }

    pub fn setup_experiment(&mut self, start: f64, stop: Option<f64>) -> CallResult {
        self.check(Call::SetupExperiment, "fmi2SetupExperiment")?;
        if !start.is_finite() {
            return Err(format!(
                "fmi2SetupExperiment: startTime {start} is not finite"
            ));
        }
        if let Some(stop) = stop {
            if stop.is_nan() {
                return Err("fmi2SetupExperiment: stopTime is NaN".into());
            }
            if stop < start {
                return Err(format!(
                    "fmi2SetupExperiment: stopTime {} is before startTime {}",
                    crate::variable::format_real(stop),
                    crate::variable::format_real(start)
                ));
            }
        }
        self.start_time = start;
        self.stop_time = stop;
        self.time = start;
        Ok(())
    }

    pub fn enter_initialization_mode(&mut self) -> CallResult {
        self.check(Call::EnterInitializationMode, "fmi2EnterInitializationMode")?;
        self.state = State::InitializationMode;
        Ok(())
    }

    pub fn exit_initialization_mode(&mut self) -> CallResult {
        self.check(Call::ExitInitializationMode, "fmi2ExitInitializationMode")?;
        match self.model.initialize(self.start_time, &self.log) {
            Ok(()) => {
                self.model.calculate();
                self.dirty = false;
                self.initialized = true;
                self.state = State::StepComplete;
                crate::model::Log::event(
                    &self.log,
                    &format!("initialized at t = {} s", self.start_time),
                );
                Ok(())
            }
            Err(e) => {
                self.state = State::Error;
                Err(format!("fmi2ExitInitializationMode: {e}"))
            }
        }
    }

    pub fn terminate(&mut self) -> CallResult {
        self.check(Call::Terminate, "fmi2Terminate")?;
        self.state = State::Terminated;
        Ok(())
    }

    /// fmi2Reset: back to Instantiated with the start values.
    pub fn reset(&mut self) -> CallResult {
        self.check(Call::Reset, "fmi2Reset")?;
        self.model = fresh_model::<M>(&self.ctx)?;
        self.state = State::Instantiated;
        self.time = 0.0;
        self.start_time = 0.0;
        self.stop_time = None;
        self.terminated = false;
        self.initialized = false;
        self.dirty = true;
        crate::model::Log::event(&self.log, "reset to start values");
        Ok(())
    }

    fn lookup(&self, ty: BaseType, vr: u32, fname: &str) -> CallResult<&'static Variable<M>> {
        match self.index.get(ty, vr) {
            Some(i) => Ok(&M::variables()[i]),
            None => Err(format!(
                "{fname}: no {} variable has value reference {vr}",
                ty.as_str()
            )),
        }
    }

    fn before_get(&mut self, call: &str) -> CallResult {
        self.check(Call::GetValues, call)?;
        if self.dirty && self.state == State::InitializationMode {
            self.model.calculate();
            self.dirty = false;
        }
        Ok(())
    }

    /// fmi2GetReal, fmi2GetInteger, fmi2GetBoolean.
    pub fn get<T: Scalar>(&mut self, vrs: &[u32], out: &mut [T]) -> CallResult {
        self.before_get(T::GET)?;
        for (vr, o) in vrs.iter().zip(out.iter_mut()) {
            let v = self.lookup(T::TYPE, *vr, T::GET)?;
            *o = T::getter(&v.access)(&self.model);
        }
        Ok(())
    }

    /// The strings stay valid until the next fmi2GetString on this instance.
    pub fn get_string(&mut self, vrs: &[u32]) -> CallResult<&[CString]> {
        self.before_get("fmi2GetString")?;
        // Every reference checked before room is made for the answers.
        for vr in vrs {
            self.lookup(BaseType::String, *vr, "fmi2GetString")?;
        }
        let mut strings = crate::ffi::room(vrs.len(), "fmi2GetString")?;
        for vr in vrs {
            let v = self.lookup(BaseType::String, *vr, "fmi2GetString")?;
            let Access::String { get, .. } = &v.access else {
                unreachable!("the index is per base type")
            };
            strings.push(crate::logger::to_cstring(get(&self.model)));
        }
        self.strings = strings;
        Ok(&self.strings)
    }

    /// Check that `v` may be set now; the reason if not.
    fn settable_now(&self, v: &Variable<M>, fname: &str) -> CallResult {
        let ok = match self.state {
            State::Instantiated | State::InitializationMode => v.is_settable(),
            State::StepComplete => v.is_settable_while_stepping(),
            _ => false,
        };
        if ok {
            Ok(())
        } else {
            Err(format!(
                "{fname}: {} ({} {}) cannot be set in state {}",
                v.name,
                v.causality.as_str(),
                v.variability.as_str(),
                self.state.name()
            ))
        }
    }

    /// fmi2SetReal, fmi2SetInteger, fmi2SetBoolean: every value is checked first, and
    /// none is applied if one is refused (two passes, so nothing is allocated).
    pub fn set<T: Scalar>(&mut self, vrs: &[u32], values: &[T]) -> CallResult {
        self.check(T::CALL, T::SET)?;
        for (vr, &x) in vrs.iter().zip(values) {
            let v = self.lookup(T::TYPE, *vr, T::SET)?;
            self.settable_now(v, T::SET)?;
            T::validate(&v.access, x).map_err(|why| format!("{}: {} = {why}", T::SET, v.name))?;
        }
        for (vr, &x) in vrs.iter().zip(values) {
            let v = self.lookup(T::TYPE, *vr, T::SET)?;
            let set = T::setter(&v.access).expect("settable variables have a setter");
            set(&mut self.model, x);
        }
        self.dirty = true;
        Ok(())
    }

    /// fmi2SetString, with the same all-or-nothing rule.
    pub fn set_string(&mut self, vrs: &[u32], values: &[String]) -> CallResult {
        self.check(Call::SetOther, "fmi2SetString")?;
        for vr in vrs {
            let v = self.lookup(BaseType::String, *vr, "fmi2SetString")?;
            self.settable_now(v, "fmi2SetString")?;
        }
        let mut setters = crate::ffi::room(vrs.len(), "fmi2SetString")?;
        for (vr, x) in vrs.iter().zip(values) {
            let v = self.lookup(BaseType::String, *vr, "fmi2SetString")?;
            self.settable_now(v, "fmi2SetString")?;
            let Access::String { set: Some(set), .. } = &v.access else {
                unreachable!("settable String variables have a setter")
            };
            setters.push((set, x));
        }
        for (set, x) in setters {
            set(&mut self.model, x);
        }
        self.dirty = true;
        Ok(())
    }

    /// fmi2DoStep: checks the communication point and the step size, then steps.
    pub fn do_step(&mut self, t: f64, h: f64) -> CallResult<StepOutcome> {
        self.check(Call::DoStep, "fmi2DoStep")?;
        if h.is_nan() || h <= 0.0 || !h.is_finite() {
            self.state = State::Error;
            return Err(format!(
                "fmi2DoStep: communication step size must be > 0 and finite, got {h}"
            ));
        }
        let tol = 1e-9 * self.time.abs().max(1.0);
        if !t.is_finite() || (t - self.time).abs() > tol {
            self.state = State::Error;
            return Err(format!(
                "fmi2DoStep: communication point {t} does not match the FMU's time {}",
                self.time
            ));
        }
        if let Some(stop) = self.stop_time {
            // Refused before anything moves: the instance stays where it was.
            if t + h > stop + 1e-9 * stop.abs().max(1.0) {
                return Err(format!(
                    "fmi2DoStep: a step of {h} s from t = {t} s ends past stopTime = {stop} s \
                     (fmi2SetupExperiment); refused, nothing changed"
                ));
            }
        }
        match self.model.do_step(self.time, h, &self.log) {
            Ok(outcome) => {
                // A step the model ended instead of taking leaves the time (and the
                // outputs) where they were: fmi2LastSuccessfulTime is the end of the
                // last step completed, not of the one refused.
                if outcome == StepOutcome::Complete {
                    self.time = t + h;
                }
                if let Err(e) = self.check_outputs() {
                    self.state = State::Error;
                    return Err(format!("fmi2DoStep at t = {t}: {e}"));
                }
                if outcome == StepOutcome::Terminate {
                    // FMI 2.0: doStep returns fmi2Discard, fmi2Terminated reads true.
                    self.terminated = true;
                    self.state = State::StepFailed;
                }
                Ok(outcome)
            }
            Err(e) => {
                self.state = State::Error;
                Err(format!("fmi2DoStep at t = {t}: {e}"))
            }
        }
    }

    /// Every Real output finite (or NaN where the table says what NaN means): no step
    /// reports fmi2OK with an output the model cannot vouch for.
    fn check_outputs(&self) -> CallResult {
        self.outputs_ok(&self.model)
    }

    fn outputs_ok(&self, model: &M) -> CallResult {
        for &i in &self.real_outputs {
            let v = &M::variables()[i];
            let x = f64::getter(&v.access)(model);
            let allowed = x.is_finite() || (x.is_nan() && v.nan_meaning().is_some());
            if !allowed {
                return Err(format!(
                    "output {} = {x} is not finite: the inputs or parameters took the model \
                     outside what it computes (the instance is now in the error state)",
                    v.name
                ));
            }
        }
        Ok(())
    }

    pub fn terminated_flag(&self) -> bool {
        self.terminated
    }

    pub fn snapshot(&self) -> Snapshot<M> {
        Snapshot {
            model: self.model.clone(),
            state: self.state,
            time: self.time,
            start_time: self.start_time,
            stop_time: self.stop_time,
            terminated: self.terminated,
            initialized: self.initialized,
        }
    }

    pub fn restore(&mut self, s: &Snapshot<M>) {
        self.model = s.model.clone();
        self.state = s.state;
        self.time = s.time;
        self.start_time = s.start_time;
        self.stop_time = s.stop_time;
        self.terminated = s.terminated;
        self.initialized = s.initialized;
        self.dirty = true;
    }

    /// Bytes of a snapshot (the format at [`SERIAL_MAGIC`]).
    pub fn serialize(&self, s: &Snapshot<M>) -> CallResult<Vec<u8>> {
        let body =
            postcard::to_stdvec(s).map_err(|e| format!("cannot serialize the state: {e}"))?;
        self.seal(&body)
    }

    /// A serialized state around `body` (a snapshot's postcard encoding): the header
    /// and the checksum, as anyone can write them.
    pub fn seal(&self, body: &[u8]) -> CallResult<Vec<u8>> {
        let len = 8 + 4 + 4 + self.guid.len() + body.len() + 4;
        let len32 = u32::try_from(len).map_err(|_| "the state is over 4 GiB".to_string())?;
        let mut out = Vec::with_capacity(len);
        out.extend_from_slice(SERIAL_MAGIC);
        out.extend_from_slice(&len32.to_le_bytes());
        out.extend_from_slice(&(self.guid.len() as u32).to_le_bytes());
        out.extend_from_slice(self.guid.as_bytes());
        out.extend_from_slice(body);
        let crc = crc32fast::hash(&out);
        out.extend_from_slice(&crc.to_le_bytes());
        Ok(out)
    }

    /// The inverse of [`Instance::serialize`]: refuses bytes of another FMU or format,
    /// truncated or corrupted ones (the checksum), before anything is decoded.
    pub fn deserialize(&self, bytes: &[u8]) -> CallResult<Snapshot<M>> {
        let err = |why: &str| format!("fmi2DeSerializeFMUstate: {why}");
        let u32_at = |i: usize| {
            bytes
                .get(i..i + 4)
                .map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")) as usize)
        };
        if bytes.len() < 16 + 4 || &bytes[..8] != SERIAL_MAGIC {
            return Err(err("not a serialized state of this exporter (bad magic)"));
        }
        let len = u32_at(8).expect("checked length");
        if len < 20 || len > bytes.len() {
            return Err(err(&format!(
                "truncated: the record says {len} bytes, the buffer has {}",
                bytes.len()
            )));
        }
        let rec = &bytes[..len];
        let crc = u32::from_le_bytes(rec[len - 4..].try_into().expect("4 bytes"));
        if crc32fast::hash(&rec[..len - 4]) != crc {
            return Err(err("corrupt state: the checksum does not match"));
        }
        let n = u32_at(12).expect("checked length");
        let guid = rec
            .get(16..16 + n)
            .filter(|_| 16 + n <= len - 4)
            .ok_or_else(|| err("truncated header"))?;
        if guid != self.guid.as_bytes() {
            return Err(err(&format!(
                "the state was saved by another FMU (GUID {}), this is {}",
                String::from_utf8_lossy(guid),
                self.guid
            )));
        }
        let (s, rest): (Snapshot<M>, _) = postcard::take_from_bytes(&rec[16 + n..len - 4])
            .map_err(|e| err(&format!("corrupt state: {e}")))?;
        if !rest.is_empty() {
            return Err(err("trailing bytes inside the record"));
        }
        self.checked(s).map_err(|e| err(&format!("refused: {e}")))
    }

    /// A decoded snapshot made to hold what a real one holds: a call state that
    /// fmi2GetFMUstate can be called in, finite times in order, every settable
    /// variable at a value its set would take, and the model itself rebuilt from those
    /// settings with only its run-time state taken from the bytes (see [`crate::restore`]).
    fn checked(&self, mut s: Snapshot<M>) -> Result<Snapshot<M>, String> {
        if !Call::FmuState.is_allowed_in(s.state) {
            return Err(format!(
                "its call state is {}: no fmi2GetFMUstate is allowed there, so no state holds it",
                s.state.name()
            ));
        }
        let before_init = matches!(s.state, State::Instantiated | State::InitializationMode);
        let stepping = matches!(
            s.state,
            State::StepComplete | State::StepFailed | State::StepCanceled | State::Terminated
        );
        if (before_init && s.initialized) || (stepping && !s.initialized) {
            return Err(format!(
                "its call state {} says {}initialized, its flag the opposite",
                s.state.name(),
                if before_init { "not " } else { "" }
            ));
        }
        if s.terminated
            && !matches!(
                s.state,
                State::StepFailed | State::Terminated | State::Error
            )
        {
            return Err(format!(
                "it is terminated in call state {}, where no model is",
                s.state.name()
            ));
        }
        let finite = |what: &str, t: f64| {
            if t.is_finite() {
                Ok(())
            } else {
                Err(format!("its {what} is {t}"))
            }
        };
        finite("time", s.time)?;
        finite("start time", s.start_time)?;
        if s.time < s.start_time {
            return Err(format!(
                "its time {} is before its start time {}",
                s.time, s.start_time
            ));
        }
        if let Some(stop) = s.stop_time {
            finite("stop time", stop)?;
            if stop < s.start_time {
                return Err(format!(
                    "its stop time {stop} is before its start time {}",
                    s.start_time
                ));
            }
        }
        let key = settings_key(&s);
        let mut cache = self.templates.borrow_mut();
        match cache.iter().position(|(k, _)| *k == key) {
            Some(i) => cache[..=i].rotate_right(1),
            None => {
                let t = crate::restore::template_of(&self.template(&s)?)?;
                cache.truncate(TEMPLATES - 1);
                cache.insert(0, (key, t));
            }
        }
        s.model = crate::restore::rebuild_from(&s.model, &cache[0].1)?;
        s.model.check_restored()?;
        if s.initialized && s.state != State::Error {
            self.outputs_ok(&s.model)?;
        }
        Ok(s)
    }

    /// A fresh model with the snapshot's settable values applied through the table's
    /// checks, initialized if the snapshot's was: what the saved settings give.
    fn template(&self, s: &Snapshot<M>) -> Result<M, String> {
        let mut m = fresh_model::<M>(&self.ctx)?;
        for v in M::variables() {
            let r = match &v.access {
                a @ Access::Real { set: Some(f), .. } => {
                    let x = <f64 as Scalar>::getter(a)(&s.model);
                    <f64 as Scalar>::validate(a, x).map(|()| f(&mut m, x))
                }
                a @ Access::Integer { set: Some(f), .. } => {
                    let x = <i32 as Scalar>::getter(a)(&s.model);
                    <i32 as Scalar>::validate(a, x).map(|()| f(&mut m, x))
                }
                Access::Boolean {
                    get, set: Some(f), ..
                } => {
                    f(&mut m, get(&s.model));
                    Ok(())
                }
                Access::String {
                    get, set: Some(f), ..
                } => {
                    f(&mut m, get(&s.model));
                    Ok(())
                }
                _ => Ok(()),
            };
            r.map_err(|e| format!("{}: {e}", v.name))?;
        }
        if s.initialized {
            m.initialize(s.start_time, &crate::model::NoLog)
                .map_err(|e| format!("its settings do not initialize: {e}"))?;
            m.calculate();
        }
        Ok(m)
    }
}

/// What a template is built from: the initialization flag, the start time and every
/// settable variable's value, as bytes.
fn settings_key<M: Model>(s: &Snapshot<M>) -> Vec<u8> {
    let mut k = vec![s.initialized as u8];
    k.extend_from_slice(&s.start_time.to_bits().to_le_bytes());
    for v in M::variables() {
        match &v.access {
            Access::Real {
                get, set: Some(_), ..
            } => k.extend_from_slice(&get(&s.model).to_bits().to_le_bytes()),
            Access::Integer {
                get, set: Some(_), ..
            } => k.extend_from_slice(&get(&s.model).to_le_bytes()),
            Access::Boolean {
                get, set: Some(_), ..
            } => k.push(get(&s.model) as u8),
            Access::String {
                get, set: Some(_), ..
            } => {
                let text = get(&s.model);
                k.extend_from_slice(&(text.len() as u64).to_le_bytes());
                k.extend_from_slice(text.as_bytes());
            }
            _ => {}
        }
    }
    k
}

/// A model with its defaults and then every start value of the table applied.
fn fresh_model<M: Model>(ctx: &Context) -> CallResult<M> {
    let mut m = M::new(ctx)?;
    for v in M::variables() {
        match &v.access {
            Access::Real {
                start: Some(s),
                set: Some(f),
                ..
            } => f(&mut m, *s),
            Access::Integer {
                start: Some(s),
                set: Some(f),
                ..
            } => f(&mut m, *s),
            Access::Boolean {
                start: Some(s),
                set: Some(f),
                ..
            } => f(&mut m, *s),
            Access::String {
                start: Some(s),
                set: Some(f),
                ..
            } => f(&mut m, s),
            _ => {}
        }
    }
    Ok(m)
}

/// How one numeric FMI base type is read, written and checked: the one generic path
/// behind fmi2Get/fmi2Set for Real, Integer and Boolean.
pub trait Scalar: Copy + 'static {
    const TYPE: BaseType;
    const GET: &'static str;
    const SET: &'static str;
    const CALL: Call;
    fn getter<M>(a: &Access<M>) -> fn(&M) -> Self;
    fn setter<M>(a: &Access<M>) -> Option<fn(&mut M, Self)>;
    /// Whether `x` may be assigned; on refusal, "value refused: why".
    fn validate<M>(a: &Access<M>, x: Self) -> Result<(), String>;
}

/// Refuse `x` outside [min, max]; the message (with `unit`) is made only then, so a
/// valid set formats and allocates nothing.
fn out_of_range<T: PartialOrd>(
    x: T,
    min: Option<T>,
    max: Option<T>,
    unit: Option<&str>,
    text: impl Fn(T) -> String,
) -> Result<(), String> {
    if min.as_ref().is_some_and(|lo| x < *lo) || max.as_ref().is_some_and(|hi| x > *hi) {
        let lo = min.map_or("-inf".into(), &text);
        let hi = max.map_or("inf".into(), &text);
        let unit = unit.map(|u| format!(" {u}")).unwrap_or_default();
        return Err(format!("{}{unit} refused: outside [{lo}, {hi}]", text(x)));
    }
    Ok(())
}

impl Scalar for f64 {
    const TYPE: BaseType = BaseType::Real;
    const GET: &'static str = "fmi2GetReal";
    const SET: &'static str = "fmi2SetReal";
    const CALL: Call = Call::SetReal;
    fn getter<M>(a: &Access<M>) -> fn(&M) -> f64 {
        match a {
            Access::Real { get, .. } => *get,
            _ => unreachable!("the index is per base type"),
        }
    }
    fn setter<M>(a: &Access<M>) -> Option<fn(&mut M, f64)> {
        match a {
            Access::Real { set, .. } => *set,
            _ => unreachable!("the index is per base type"),
        }
    }
    fn validate<M>(a: &Access<M>, x: f64) -> Result<(), String> {
        let Access::Real {
            min,
            max,
            unit,
            nan,
            ..
        } = a
        else {
            unreachable!("the index is per base type")
        };
        if x.is_nan() && nan.is_none() {
            return Err(format!(
                "{x} refused: not a number, and this variable has no NaN meaning"
            ));
        }
        if x.is_infinite() {
            return Err(format!("{x} refused: not a finite number"));
        }
        if x.is_nan() {
            return Ok(());
        }
        out_of_range(x, *min, *max, *unit, crate::variable::format_real)
    }
}

impl Scalar for i32 {
    const TYPE: BaseType = BaseType::Integer;
    const GET: &'static str = "fmi2GetInteger";
    const SET: &'static str = "fmi2SetInteger";
    const CALL: Call = Call::SetOther;
    fn getter<M>(a: &Access<M>) -> fn(&M) -> i32 {
        match a {
            Access::Integer { get, .. } => *get,
            _ => unreachable!("the index is per base type"),
        }
    }
    fn setter<M>(a: &Access<M>) -> Option<fn(&mut M, i32)> {
        match a {
            Access::Integer { set, .. } => *set,
            _ => unreachable!("the index is per base type"),
        }
    }
    fn validate<M>(a: &Access<M>, x: i32) -> Result<(), String> {
        let Access::Integer { min, max, .. } = a else {
            unreachable!("the index is per base type")
        };
        out_of_range(x, *min, *max, None, |v| v.to_string())
    }
}

impl Scalar for bool {
    const TYPE: BaseType = BaseType::Boolean;
    const GET: &'static str = "fmi2GetBoolean";
    const SET: &'static str = "fmi2SetBoolean";
    const CALL: Call = Call::SetOther;
    fn getter<M>(a: &Access<M>) -> fn(&M) -> bool {
        match a {
            Access::Boolean { get, .. } => *get,
            _ => unreachable!("the index is per base type"),
        }
    }
    fn setter<M>(a: &Access<M>) -> Option<fn(&mut M, bool)> {
        match a {
            Access::Boolean { set, .. } => *set,
            _ => unreachable!("the index is per base type"),
        }
    }
    fn validate<M>(_: &Access<M>, _: bool) -> Result<(), String> {
        Ok(())
    }
}

impl<M: Model> crate::component::Component for Instance<M> {
    type State = Snapshot<M>;
    const HAS_STATE: bool = true;

    fn instantiate(a: crate::component::Instantiation) -> Result<Self, String> {
        let expected = crate::description::guid::<M>();
        if a.guid != expected {
            return Err(format!(
                "fmi2Instantiate: GUID {:?} does not match this binary's {expected}",
                a.guid
            ));
        }
        let ctx = Context {
            instance_name: a.instance_name,
            resource_dir: a.resource_dir,
        };
        let inst = Instance::<M>::new(ctx, a.log, expected)
            .map_err(|e| format!("fmi2Instantiate: {e}"))?;
        crate::model::Log::event(&inst.log, "instantiated");
        Ok(inst)
    }
    fn log(&self) -> &Logger {
        &self.log
    }
    fn log_mut(&mut self) -> &mut Logger {
        &mut self.log
    }
    fn check(&self, call: Call, fname: &str) -> CallResult {
        Instance::check(self, call, fname)
    }
    fn fail(&mut self) {
        Instance::fail(self)
    }
    fn setup_experiment(&mut self, start: f64, stop: Option<f64>) -> CallResult {
        Instance::setup_experiment(self, start, stop)
    }
    fn enter_initialization_mode(&mut self) -> CallResult {
        Instance::enter_initialization_mode(self)
    }
    fn exit_initialization_mode(&mut self) -> CallResult {
        Instance::exit_initialization_mode(self)
    }
    fn terminate(&mut self) -> CallResult {
        Instance::terminate(self)
    }
    fn reset(&mut self) -> CallResult {
        Instance::reset(self)
    }
    fn get_real(&mut self, vr: &[u32], out: &mut [f64]) -> CallResult {
        self.get(vr, out)
    }
    fn get_integer(&mut self, vr: &[u32], out: &mut [i32]) -> CallResult {
        self.get(vr, out)
    }
    fn get_boolean(&mut self, vr: &[u32], out: &mut [bool]) -> CallResult {
        self.get(vr, out)
    }
    fn get_string(&mut self, vr: &[u32]) -> CallResult<&[CString]> {
        Instance::get_string(self, vr)
    }
    fn set_real(&mut self, vr: &[u32], v: &[f64]) -> CallResult {
        self.set(vr, v)
    }
    fn set_integer(&mut self, vr: &[u32], v: &[i32]) -> CallResult {
        self.set(vr, v)
    }
    fn set_boolean(&mut self, vr: &[u32], v: &[bool]) -> CallResult {
        self.set(vr, v)
    }
    fn set_string(&mut self, vr: &[u32], v: &[String]) -> CallResult {
        Instance::set_string(self, vr, v)
    }
    fn do_step(&mut self, t: f64, h: f64) -> CallResult<StepOutcome> {
        Instance::do_step(self, t, h)
    }
    fn time(&self) -> f64 {
        self.time
    }
    fn terminated(&self) -> bool {
        self.terminated
    }
    fn get_state(&self) -> CallResult<Snapshot<M>> {
        Ok(self.snapshot())
    }
    fn set_state(&mut self, s: &Snapshot<M>) -> CallResult {
        self.restore(s);
        Ok(())
    }
    fn serialize(&self, s: &Snapshot<M>) -> CallResult<Vec<u8>> {
        Instance::serialize(self, s)
    }
    fn deserialize(&self, bytes: &[u8]) -> CallResult<Snapshot<M>> {
        Instance::deserialize(self, bytes)
    }
}

/// Value reference to table position, per base type: sorted pairs searched by
/// bisection (a few comparisons for a hundred variables, no hashing on the hot path).
struct VrIndex {
    by_type: [Vec<(u32, usize)>; 4],
}

impl VrIndex {
    fn new(vars: impl Iterator<Item = (BaseType, u32)>) -> Self {
        let mut by_type: [Vec<(u32, usize)>; 4] = Default::default();
        for (i, (ty, vr)) in vars.enumerate() {
            by_type[ty as usize].push((vr, i));
        }
        for v in &mut by_type {
            v.sort_unstable();
        }
        VrIndex { by_type }
    }

    fn get(&self, ty: BaseType, vr: u32) -> Option<usize> {
        let v = &self.by_type[ty as usize];
        v.binary_search_by_key(&vr, |e| e.0).ok().map(|k| v[k].1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_refused_value_is_printed_as_the_bounds_are() {
        let e = out_of_range(
            1e300,
            Some(0.0),
            Some(1.0),
            Some("m"),
            crate::variable::format_real,
        )
        .unwrap_err();
        assert_eq!(e, "1e300 m refused: outside [0, 1]");
        let e = out_of_range(-3i32, Some(0), None, None, |v| v.to_string()).unwrap_err();
        assert_eq!(e, "-3 refused: outside [0, inf]");
        assert!(out_of_range(
            0.5,
            Some(0.0),
            Some(1.0),
            None,
            crate::variable::format_real
        )
        .is_ok());
    }
}
