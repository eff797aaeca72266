//! One instance's worker thread: it opens the instance, then decodes, checks (token,
//! sequence, every value reference and value) and executes its requests in order.

use super::*;

pub(super) fn cstrings(v: &[(u32, String)]) -> Result<(Vec<u32>, Vec<CString>), String> {
    let mut vrs = Vec::with_capacity(v.len());
    let mut cs = Vec::with_capacity(v.len());
    for (vr, s) in v {
        vrs.push(*vr);
        cs.push(CString::new(s.as_str()).map_err(|_| format!("string for vr {vr} has a NUL"))?);
    }
    Ok((vrs, cs))
}

pub(super) fn apply_sets(inst: &mut InstanceCS, s: &Sets) -> Result<(), String> {
    pub(super) fn e(what: &'static str) -> impl Fn(fmi::fmi2::Fmi2Error) -> String {
        move |err| format!("fmi2Set{what}: {err}")
    }
    if !s.real.is_empty() {
        let (vr, v): (Vec<u32>, Vec<f64>) = s.real.iter().copied().unzip();
        inst.set_real(&vr, &v).map_err(e("Real"))?;
    }
    if !s.integer.is_empty() {
        let (vr, v): (Vec<u32>, Vec<i32>) = s.integer.iter().copied().unzip();
        inst.set_integer(&vr, &v).map_err(e("Integer"))?;
    }
    if !s.boolean.is_empty() {
        let (vr, v): (Vec<u32>, Vec<i32>) = s.boolean.iter().map(|(r, b)| (*r, *b as i32)).unzip();
        inst.set_boolean(&vr, &v).map_err(e("Boolean"))?;
    }
    if !s.string.is_empty() {
        let (vr, v) = cstrings(&s.string)?;
        inst.set_string(&vr, &v).map_err(e("String"))?;
    }
    Ok(())
}

pub(super) fn read_gets(inst: &mut InstanceCS, g: &Gets) -> Result<Values, String> {
    pub(super) fn e(what: &'static str) -> impl Fn(fmi::fmi2::Fmi2Error) -> String {
        move |err| format!("fmi2Get{what}: {err}")
    }
    let mut v = Values {
        real: vec![0.0; g.real.len()],
        integer: vec![0; g.integer.len()],
        boolean: Vec::new(),
        string: Vec::new(),
    };
    if !g.real.is_empty() {
        inst.get_real(&g.real, &mut v.real).map_err(e("Real"))?;
    }
    if !g.integer.is_empty() {
        inst.get_integer(&g.integer, &mut v.integer)
            .map_err(e("Integer"))?;
    }
    if !g.boolean.is_empty() {
        let mut b = vec![0; g.boolean.len()];
        inst.get_boolean(&g.boolean, &mut b).map_err(e("Boolean"))?;
        v.boolean = b.into_iter().map(|x| x != 0).collect();
    }
    if !g.string.is_empty() {
        let mut s = vec![CString::default(); g.string.len()];
        inst.get_string(&g.string, &mut s).map_err(e("String"))?;
        v.string = s
            .into_iter()
            .map(|c| c.to_string_lossy().into_owned())
            .collect();
    }
    Ok(v)
}

pub(super) fn refused(r: Refusal) -> (ErrorKind, String) {
    match r {
        Refusal::Limit(m) => (ErrorKind::Limit, m),
        Refusal::Invalid(m) => (ErrorKind::Invalid, m),
        Refusal::Forbidden(m) => (ErrorKind::Forbidden, m),
    }
}

/// Check an experiment's times before they reach the FMU.
pub(super) fn check_times(start: f64, stop: Option<f64>) -> Result<(), (ErrorKind, String)> {
    if !start.is_finite() || stop.is_some_and(|s| !s.is_finite() || s < start) {
        return Err((
            ErrorKind::Invalid,
            format!("start {start}, stop {stop:?}: finite, stop not before start"),
        ));
    }
    Ok(())
}

/// setupExperiment, enterInitializationMode, set, exit, get: Open's and Reset's common
/// part, on an instantiated (or reset) instance.
pub(super) fn initialize(
    inst: &mut InstanceCS,
    start: f64,
    stop: Option<f64>,
    sets: &Sets,
    get: &Gets,
) -> Result<Values, String> {
    Common::setup_experiment(inst, None, start, stop)
        .map_err(|e| format!("fmi2SetupExperiment: {e}"))?;
    Common::enter_initialization_mode(inst)
        .map_err(|e| format!("fmi2EnterInitializationMode: {e}"))?;
    apply_sets(inst, sets)?;
    Common::exit_initialization_mode(inst)
        .map_err(|e| format!("fmi2ExitInitializationMode: {e}"))?;
    read_gets(inst, get)
}

/// One instance's life: open it, then serve its requests until Close, expiry or the
/// server's end.
pub(super) struct Worker {
    pub(super) shared: Arc<Shared>,
    pub(super) id: String,
    pub(super) token: String,
    pub(super) name: String,
    pub(super) inst: Owned,
    pub(super) last_seq: u64,
    /// The last executed request's digest and reply, for a repeat of its seq.
    pub(super) last: Option<(u64, Envelope<Reply>)>,
    pub(super) active: Arc<AtomicU64>,
    pub(super) queued: Arc<AtomicU64>,
    /// Steps with a sequence number below this are overtaken by the owner's Close or
    /// Reset (set by the router as it queues one): answered Stale, not executed.
    pub(super) overtaken: Arc<AtomicU64>,
}

/// A request's fingerprint: its frame's bytes (a retry resends the same frame).
pub(super) fn digest(frame: &[u8]) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    frame.hash(&mut h);
    h.finish()
}

impl Worker {
    /// Handle an Open frame for the fresh id: on success the instance is in the table
    /// before the reply leaves.
    pub(super) fn open(shared: Arc<Shared>, id: String, q: zenoh::query::Query, bytes: Vec<u8>) {
        let enc = wire::encoding_of(&bytes);
        let fail = |seq: u64, kind, m: String| {
            shared.answer(&q, &shared.refusal("", seq, kind, m), enc);
            shared.count.fetch_sub(1, Ordering::SeqCst);
        };
        // A turn first: a flood of big Opens decodes on OPENING threads at a time.
        let Some(turn) = shared.turns.take(OPEN_WAIT) else {
            return fail(
                wire::seq_hint(&bytes),
                ErrorKind::Limit,
                format!(
                    "the server is busy opening other instances ({OPENING} at a time; \
                     waited {} s)",
                    OPEN_WAIT.as_secs()
                ),
            );
        };
        let env = match wire::decode::<Request>(&bytes) {
            Ok((_, env)) => env,
            Err(e) => return fail(wire::seq_hint(&bytes), e.kind, e.message),
        };
        let seq = env.seq;
        if env.guid != shared.guid {
            return fail(seq, ErrorKind::Guid, guid_message(&shared, &env.guid));
        }
        let Request::Open {
            name,
            start_time,
            stop_time,
            sets,
            get,
        } = env.body
        else {
            return fail(
                seq,
                ErrorKind::Malformed,
                "the `open` key takes Open only".into(),
            );
        };
        if name.is_empty() {
            return fail(
                seq,
                ErrorKind::Invalid,
                "an empty instance name (fmi2Instantiate needs one)".into(),
            );
        }
        let checked = catalog::check_string("instance name", &name, &shared.opts.limits)
            .and_then(|_| {
                shared.catalog.check(
                    &sets,
                    &get,
                    Phase::Init,
                    &shared.opts.limits,
                    shared.opts.data_dir.as_deref(),
                )
            })
            .map_err(refused)
            .and_then(|s| check_times(start_time, stop_time).map(|_| s));
        let asked = sets.clone();
        let sets = match checked {
            Ok(s) => s,
            Err((k, m)) => return fail(seq, k, m),
        };
        if !shared.opts.stall_open.is_zero()
            && shared.opts.stall_name.as_ref().is_none_or(|n| *n == name)
        {
            std::thread::sleep(shared.opts.stall_open);
        }
        let (token, lease) = match (secret(), secret()) {
            (Ok(t), Ok(l)) => (t, l),
            (Err(e), _) | (_, Err(e)) => return fail(seq, ErrorKind::Fmu, format!("{e:#}")),
        };
        crate::fmu_messages::clear();
        let made = catch_unwind(AssertUnwindSafe(
            || -> Result<(InstanceCS, Values), String> {
                let mut inst = shared
                    .import
                    .instantiate_cs(&name, false, false)
                    .map_err(|e| format!("fmi2Instantiate: {e}"))?;
                let v = initialize(&mut inst, start_time, stop_time, &sets, &get)?;
                Ok((inst, v))
            },
        ))
        .unwrap_or_else(|_| Err("the FMU panicked while opening".into()));
        let (inst, values) = match made {
            Ok(x) => x,
            Err(m) => {
                let m = in_clients_words(crate::fmu_messages::explain(m), &asked, &sets);
                return fail(seq, ErrorKind::Fmu, m);
            }
        };
        let (tx, rx) = mpsc::sync_channel(QUEUE);
        let active = Arc::new(AtomicU64::new(shared.now_ms()));
        let queued = Arc::new(AtomicU64::new(0));
        let overtaken = Arc::new(AtomicU64::new(0));
        shared
            .table
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .insert(
                id.clone(),
                Slot {
                    tx,
                    lease: lease.clone(),
                    active: active.clone(),
                    queued: queued.clone(),
                    token: token.clone(),
                    overtaken: overtaken.clone(),
                },
            );
        shared.stats.opened.fetch_add(1, Ordering::Relaxed);
        let reply = shared.envelope(
            &id,
            seq,
            Reply::Opened {
                token: token.clone(),
                lease,
                values,
            },
        );
        shared.answer(&q, &reply, enc);
        // Dropping the query finalizes it: a client consolidating replies gets its
        // answer now, not at its timeout.
        drop(q);
        drop(turn);
        let mut w = Worker {
            shared,
            id,
            token,
            name,
            inst: Owned(inst),
            last_seq: seq,
            last: None,
            active,
            queued,
            overtaken,
        };
        w.run(rx);
    }

    pub(super) fn run(&mut self, rx: mpsc::Receiver<Job>) {
        let why = loop {
            match rx.recv() {
                Ok(Job::Request(q, bytes)) => {
                    self.queued.fetch_sub(bytes.len() as u64, Ordering::Relaxed);
                    let enc = wire::encoding_of(&bytes);
                    let r = catch_unwind(AssertUnwindSafe(|| self.handle(&bytes)));
                    match r {
                        Ok((reply, true)) => {
                            // Gone before the owner hears "Closed".
                            self.release("closed by its owner");
                            self.shared.answer(&q, &reply, enc);
                            return self.drain(rx);
                        }
                        Ok((reply, false)) => self.shared.answer(&q, &reply, enc),
                        Err(_) => {
                            // Freed before the owner hears of it, like a Close.
                            self.release("freed: a request panicked");
                            let reply = self.shared.refusal(
                                &self.id,
                                wire::seq_hint(&bytes),
                                ErrorKind::Fmu,
                                "internal error serving this instance; it is freed".into(),
                            );
                            self.shared.answer(&q, &reply, enc);
                            return self.drain(rx);
                        }
                    }
                }
                Ok(Job::Expire) => break "",
                Err(_) => break "",
            }
        };
        self.release(why);
        self.drain(rx);
    }

    /// After [`Worker::release`]: answer what is still queued, or routed from a slot
    /// taken just before, with `NoInstance` (never a dropped query). Ends when the
    /// router holds no sender of this instance any more (the table's went with its
    /// slot).
    pub(super) fn drain(&self, rx: mpsc::Receiver<Job>) {
        for job in rx.iter() {
            if let Job::Request(q, bytes) = job {
                let reply = self.shared.refusal(
                    &self.id,
                    wire::seq_hint(&bytes),
                    ErrorKind::NoInstance,
                    format!("instance {} was just freed", self.id),
                );
                self.shared.answer(&q, &reply, wire::encoding_of(&bytes));
            }
        }
    }

    /// Out of the table, terminated, uncounted (the instance is freed when the worker
    /// is dropped).
    pub(super) fn release(&mut self, why: &str) {
        self.shared
            .table
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .remove(&self.id);
        let _ = catch_unwind(AssertUnwindSafe(|| {
            let _ = Common::terminate(&mut self.inst.0);
        }));
        self.shared.count.fetch_sub(1, Ordering::SeqCst);
        if !why.is_empty() {
            eprintln!(
                "bridge server {}: instance {} ({}) {why}",
                self.shared.opts.name,
                self.id,
                log_text(&self.name)
            );
        }
    }

    /// One request for this instance: the reply, and whether the instance is done.
    pub(super) fn handle(&mut self, bytes: &[u8]) -> (Envelope<Reply>, bool) {
        crate::fmu_messages::clear();
        let sh = self.shared.clone();
        let env = match wire::decode::<Request>(bytes) {
            Ok((_, env)) => env,
            Err(e) => {
                let seq = wire::seq_hint(bytes);
                return (sh.refusal(&self.id, seq, e.kind, e.message), false);
            }
        };
        let seq = env.seq;
        let no = |kind, m: String| (sh.refusal(&self.id, seq, kind, m), false);
        if env.guid != sh.guid {
            return no(ErrorKind::Guid, guid_message(&sh, &env.guid));
        }
        if env.instance != self.id {
            return no(
                ErrorKind::Malformed,
                format!(
                    "key names instance {}, envelope {:?}",
                    self.id, env.instance
                ),
            );
        }
        if !same_secret(&env.token, &self.token) {
            return no(
                ErrorKind::Forbidden,
                format!(
                    "instance {} belongs to another client (wrong token)",
                    self.id
                ),
            );
        }
        // Only the owner's requests keep the instance alive: a refused one (another
        // client's, a malformed one) must not renew the lease of an instance it may
        // not touch.
        self.active.store(sh.now_ms(), Ordering::Relaxed);
        match env.body {
            Request::Ping => (
                sh.envelope(
                    &self.id,
                    seq,
                    Reply::Pong {
                        model_identifier: sh.model_identifier.clone(),
                        model_name: sh.model_name.clone(),
                    },
                ),
                false,
            ),
            Request::Open { .. } => no(
                ErrorKind::Malformed,
                "Open goes to the server's `open` key".into(),
            ),
            Request::Close => (sh.envelope(&self.id, seq, Reply::Closed), true),
            body => {
                let d = digest(bytes);
                if seq == self.last_seq {
                    return match &self.last {
                        Some((ld, reply)) if *ld == d => (reply.clone(), false),
                        Some(_) => no(
                            ErrorKind::Stale,
                            format!("sequence {seq} repeated with another request"),
                        ),
                        None => no(
                            ErrorKind::Stale,
                            format!("sequence {seq} was the Open's; steps go above it"),
                        ),
                    };
                }
                if seq < self.last_seq || seq - self.last_seq > MAX_SEQ_GAP {
                    return no(
                        ErrorKind::Stale,
                        format!(
                            "sequence {seq} after {}: the next must be above it (by at most 2^32), or equal to repeat it",
                            self.last_seq
                        ),
                    );
                }
                let below = self.overtaken.load(Ordering::SeqCst);
                if matches!(body, Request::Step { .. }) && seq < below {
                    let reply = sh.refusal(
                        &self.id,
                        seq,
                        ErrorKind::Stale,
                        format!(
                            "step {seq} overtaken by the owner's {} (not executed)",
                            if below == u64::MAX { "Close" } else { "Reset" }
                        ),
                    );
                    self.last_seq = seq;
                    self.last = Some((d, reply.clone()));
                    return (reply, false);
                }
                let (phase, sets, get) = match &body {
                    Request::Step { sets, get, .. } => (Phase::Step, sets, get),
                    Request::Reset { sets, get, .. } => (Phase::Init, sets, get),
                    _ => unreachable!("Ping, Open and Close handled above"),
                };
                let checked = sh
                    .catalog
                    .check(
                        sets,
                        get,
                        phase,
                        &sh.opts.limits,
                        sh.opts.data_dir.as_deref(),
                    )
                    .map_err(refused)
                    .and_then(|s| match &body {
                        Request::Step { t, h, .. }
                            if !(t.is_finite() && *h > 0.0 && h.is_finite()) =>
                        {
                            Err((
                                ErrorKind::Invalid,
                                format!("doStep(t = {t}, h = {h}): t finite, h finite and > 0"),
                            ))
                        }
                        Request::Reset {
                            start_time,
                            stop_time,
                            ..
                        } => check_times(*start_time, *stop_time).map(|_| s),
                        _ => Ok(s),
                    });
                let asked = sets;
                let sets = match checked {
                    Ok(s) => s,
                    Err((k, m)) => return no(k, m),
                };
                let reply = match &body {
                    Request::Step { t, h, .. } => {
                        let (t, h) = (*t, *h);
                        if !sh.opts.stall.is_zero()
                            && sh.opts.stall_name.as_ref().is_none_or(|n| *n == self.name)
                        {
                            std::thread::sleep(sh.opts.stall);
                        }
                        if sh.opts.panic_name.as_ref().is_some_and(|n| *n == self.name) {
                            panic!("fault injection: a step of instance {} panics", self.id);
                        }
                        let inst = &mut self.inst.0;
                        let r = apply_sets(inst, &sets)
                            .and_then(|_| {
                                inst.do_step(t, h, true)
                                    .map_err(|e| format!("fmi2DoStep(t = {t}, h = {h}): {e}"))
                            })
                            .and_then(|_| read_gets(inst, get));
                        match r {
                            Ok(v) => Reply::Stepped(v),
                            Err(m) => Reply::Error {
                                kind: ErrorKind::Fmu,
                                message: crate::fmu_messages::explain(m),
                            },
                        }
                    }
                    Request::Reset {
                        start_time,
                        stop_time,
                        ..
                    } => {
                        let (start_time, stop_time) = (*start_time, *stop_time);
                        let inst = &mut self.inst.0;
                        let r = Common::reset(inst)
                            .map_err(|e| format!("fmi2Reset: {e}"))
                            .and_then(|_| initialize(inst, start_time, stop_time, &sets, get));
                        match r {
                            Ok(v) => Reply::Reset(v),
                            Err(m) => Reply::Error {
                                kind: ErrorKind::Fmu,
                                message: in_clients_words(
                                    crate::fmu_messages::explain(m),
                                    asked,
                                    &sets,
                                ),
                            },
                        }
                    }
                    _ => unreachable!(),
                };
                let reply = sh.envelope(&self.id, seq, reply);
                self.last_seq = seq;
                self.last = Some((d, reply.clone()));
                (reply, false)
            }
        }
    }
}

/// An FMU's message about a file as the client named it: the absolute path the server
/// resolved under its data directory is the server's business, not the client's.
pub(super) fn in_clients_words(message: String, asked: &Sets, resolved: &Sets) -> String {
    asked
        .string
        .iter()
        .zip(&resolved.string)
        .filter(|((_, a), (_, r))| a != r && !r.is_empty())
        .fold(message, |m, ((_, a), (_, r))| m.replace(r.as_str(), a))
}

pub(super) fn guid_message(sh: &Shared, theirs: &str) -> String {
    format!(
        "this server hosts {} (GUID {}), not GUID {}",
        sh.model_identifier,
        sh.guid,
        log_text(theirs)
    )
}
