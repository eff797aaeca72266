//! The bridge server: hosts one FMI 2.0 Co-Simulation FMU (loaded with the `fmi`
//! crate) and serves its instances on a Zenoh session.
//!
//! Keys, under `<prefix>/<server>/`: `ping`, `open`, and `<instance id>` for the
//! instance's steps, resets and close; any other key under the server is answered
//! Malformed. The serving thread only routes: each instance has its own worker thread,
//! which decodes, checks (token, sequence, every value reference and value) and calls
//! the FMU, so a big request or a hung FMU delays only its own instance. An instance is
//! freed by its owner's Close, when its owner's liveliness token goes away, or after
//! `lease` without a request.

use crate::catalog::{self, Catalog, Limits, Phase, Refusal};
use crate::session::{config, SessionOptions};
use crate::wire::{self, Encoding, Envelope, ErrorKind, Gets, Reply, Request, Sets, Values};
use anyhow::{anyhow, bail, Context as _, Result};
use fmi::fmi2::import::Fmi2Import;
use fmi::fmi2::instance::{CoSimulation, Common, InstanceCS};
use fmi::traits::FmiImport;
use std::collections::HashMap;
use std::ffi::CString;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// Requests queued for one instance before further ones are refused with `Limit`
/// (a real-time client sends without waiting: a hiccup of the server must not cost it
/// steps).
pub const QUEUE: usize = 4096;
/// Bytes queued for one instance before further requests are refused with `Limit`.
pub const QUEUE_BYTES: usize = 16 << 20;
/// Opens decoded and instantiated at once; further ones wait for a turn (at most
/// [`OPEN_WAIT`]), so a flood of big Opens takes two threads' time, not every core's.
pub const OPENING: usize = 2;
/// How long an Open waits for its turn before it is refused with `Limit`.
pub const OPEN_WAIT: Duration = Duration::from_secs(10);
/// Characters of a client's text (a GUID, a name, a message quoting them) that reach
/// the log or a reply; control characters are escaped.
pub const LOG_TEXT: usize = 300;

/// `s` as it may appear in the operator's log: control characters escaped (no forged
/// lines, no terminal escapes) and at most [`LOG_TEXT`] characters.
pub fn log_text(s: &str) -> String {
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if i == LOG_TEXT {
            out.push_str(&format!("... ({} bytes)", s.len()));
            break;
        }
        if c.is_control() {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    out
}

/// Turns to open an instance: at most [`OPENING`] at once.
struct Turns {
    busy: Mutex<usize>,
    freed: std::sync::Condvar,
}

/// One turn; given back when dropped.
struct Turn<'a>(&'a Turns);

impl Turns {
    fn take(&self, wait: Duration) -> Option<Turn<'_>> {
        let busy = self.busy.lock().unwrap_or_else(|p| p.into_inner());
        let (mut busy, _) = self
            .freed
            .wait_timeout_while(busy, wait, |b| *b >= OPENING)
            .unwrap_or_else(|p| p.into_inner());
        if *busy >= OPENING {
            return None;
        }
        *busy += 1;
        Some(Turn(self))
    }
}

impl Drop for Turn<'_> {
    fn drop(&mut self) {
        *self.0.busy.lock().unwrap_or_else(|p| p.into_inner()) -= 1;
        self.0.freed.notify_one();
    }
}
/// Largest forward jump of an instance's sequence number (strictly increasing, never
/// near a wrap).
pub const MAX_SEQ_GAP: u64 = 1 << 32;

/// What to host and where.
#[derive(Debug, Clone)]
pub struct ServerOptions {
    /// The FMU to host (.fmu).
    pub fmu: PathBuf,
    /// This server's name, the second level of its keys. Default "armc".
    pub name: String,
    /// Zenoh session settings.
    pub session: SessionOptions,
    /// Fault injection: wait this long before each step, as a hung FMU's doStep
    /// would (to test the clients' timeouts). Default zero.
    pub stall: Duration,
    /// Stall only instances opened with this name (None: all). Default None.
    pub stall_name: Option<String>,
    /// Fault injection: wait this long in each Open of an instance the stall applies
    /// to (`stall_name`), holding its turn to open (see [`OPENING`]), before
    /// fmi2Instantiate, as a hung FMU's fmi2Instantiate would (to test the turns).
    /// Default zero. Set only by the program hosting the server (no `armc serve`
    /// flag): a client cannot turn it on.
    pub stall_open: Duration,
    /// Fault injection: each Step of an instance opened with this name panics in its
    /// worker after the checks (to test that a panic frees the instance with an `Fmu`
    /// reply). Default None. Set only by the program hosting the server (no `armc
    /// serve` flag): a client cannot turn it on.
    pub panic_name: Option<String>,
    /// An instance without a request for this long is freed. Default 60 s, range
    /// [0.05 s, 1 day].
    pub lease: Duration,
    /// Sizes and counts. Defaults in [`Limits`].
    pub limits: Limits,
    /// Where clients may name files (`data_file`): none by default, so a client
    /// cannot make the server read any path.
    pub data_dir: Option<PathBuf>,
}

impl ServerOptions {
    /// Defaults for hosting `fmu` as `name`.
    pub fn new(fmu: PathBuf, name: &str, session: SessionOptions) -> ServerOptions {
        ServerOptions {
            fmu,
            name: name.into(),
            session,
            stall: Duration::ZERO,
            stall_name: None,
            stall_open: Duration::ZERO,
            panic_name: None,
            lease: Duration::from_secs(60),
            limits: Limits::default(),
            data_dir: None,
        }
    }
}

/// Counters a server keeps (also printed when it stops).
#[derive(Debug, Default)]
pub struct ServerStats {
    pub requests: AtomicU64,
    pub errors: AtomicU64,
    pub opened: AtomicU64,
    /// Instances freed without a Close (lease, or the owner's session gone).
    pub expired: AtomicU64,
    /// Requests with another instance's token.
    pub forbidden: AtomicU64,
}

/// What the workers share.
struct Shared {
    import: Fmi2Import,
    catalog: Catalog,
    guid: String,
    model_identifier: String,
    model_name: String,
    opts: ServerOptions,
    stats: Arc<ServerStats>,
    /// The live instances, by id.
    table: Mutex<HashMap<String, Slot>>,
    /// Instances open or being opened (the `max_instances` count).
    count: AtomicU64,
    /// Opens being decoded and instantiated.
    turns: Turns,
    t0: Instant,
}

impl Shared {
    fn now_ms(&self) -> u64 {
        self.t0.elapsed().as_millis() as u64
    }

    fn envelope(&self, instance: &str, seq: u64, body: Reply) -> Envelope<Reply> {
        Envelope {
            version: wire::VERSION,
            guid: self.guid.clone(),
            instance: instance.to_string(),
            token: String::new(),
            seq,
            body,
        }
    }

    fn refusal(&self, instance: &str, seq: u64, kind: ErrorKind, m: String) -> Envelope<Reply> {
        self.envelope(instance, seq, Reply::Error { kind, message: m })
    }

    /// Send a reply, counting and logging refusals.
    fn answer(&self, q: &zenoh::query::Query, reply: &Envelope<Reply>, enc: Encoding) {
        if let Reply::Error { kind, message } = &reply.body {
            self.stats.errors.fetch_add(1, Ordering::Relaxed);
            if *kind == ErrorKind::Forbidden {
                self.stats.forbidden.fetch_add(1, Ordering::Relaxed);
            }
            eprintln!(
                "bridge server {}: refused a request on {}: {kind:?}: {}",
                self.opts.name,
                log_text(q.key_expr().as_str()),
                log_text(message)
            );
        }
        if let Err(e) = q
            .reply(q.key_expr().clone(), wire::encode(reply, enc))
            .wait()
        {
            eprintln!("bridge server {}: reply failed: {e}", self.opts.name);
        }
    }

    fn free(&self, id: &str, why: &str) {
        let slot = self
            .table
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .remove(id);
        if let Some(s) = slot {
            self.stats.expired.fetch_add(1, Ordering::Relaxed);
            eprintln!(
                "bridge server {}: freed instance {id}: {why}",
                self.opts.name
            );
            let _ = s.tx.try_send(Job::Expire);
        }
    }
}

/// A live instance as the router sees it.
struct Slot {
    tx: mpsc::SyncSender<Job>,
    /// The last part of the owner's liveliness key `<base>/lease/<id>/<lease>`: a
    /// second secret of the Open's reply, so no one who has not been told it can
    /// declare (and undeclare) that key to free the instance.
    lease: String,
    /// When its last request arrived (ms since the server started).
    active: Arc<AtomicU64>,
    /// Bytes of the frames waiting for the worker.
    queued: Arc<AtomicU64>,
    /// The owner's secret: a frame without it is refused before it is queued.
    token: String,
}

enum Job {
    Request(zenoh::query::Query, Vec<u8>),
    Expire,
}

/// An FMU instance moved to its worker thread. The FMI 2.0 functions of one instance
/// are only ever called from that thread, one call at a time; different instances run
/// on different threads, as FMI 3 requires of every FMU and this project's FMUs allow.
struct Owned(InstanceCS);
// SAFETY: see above; the instance holds its own handle of the library.
unsafe impl Send for Owned {}

/// 128 bits from the operating system's generator, as 32 hex digits.
fn secret() -> Result<String> {
    let mut b = [0u8; 16];
    getrandom::fill(&mut b).map_err(|e| anyhow!("the system's random generator: {e}"))?;
    Ok(b.iter().map(|x| format!("{x:02x}")).collect())
}

/// Whether a liveliness query's replies hold a token on exactly `key`, waiting at most
/// 400 ms and reading at most 64 replies. A token on a wildcard (`lease/**`, declared
/// by any session) intersects every key and answers every query: it must not keep
/// another's instance alive.
fn token_on_exactly(
    replies: &zenoh::handlers::FifoChannelHandler<zenoh::query::Reply>,
    key: &str,
) -> bool {
    let deadline = Instant::now() + Duration::from_millis(400);
    for _ in 0..64 {
        let left = deadline.saturating_duration_since(Instant::now());
        match replies.recv_timeout(left) {
            Ok(Some(r)) => {
                if r.result().is_ok_and(|s| s.key_expr().as_str() == key) {
                    return true;
                }
            }
            _ => return false,
        }
    }
    false
}

/// Compare secrets in time independent of where they differ.
fn same_secret(a: &str, b: &str) -> bool {
    a.len() == b.len() && a.bytes().zip(b.bytes()).fold(0u8, |d, (x, y)| d | (x ^ y)) == 0
}

fn is_instance_key(s: &str) -> bool {
    s.len() == 32
        && s.bytes()
            .all(|c| c.is_ascii_hexdigit() && !c.is_ascii_uppercase())
}

fn cstrings(v: &[(u32, String)]) -> Result<(Vec<u32>, Vec<CString>), String> {
    let mut vrs = Vec::with_capacity(v.len());
    let mut cs = Vec::with_capacity(v.len());
    for (vr, s) in v {
        vrs.push(*vr);
        cs.push(CString::new(s.as_str()).map_err(|_| format!("string for vr {vr} has a NUL"))?);
    }
    Ok((vrs, cs))
}

fn apply_sets(inst: &mut InstanceCS, s: &Sets) -> Result<(), String> {
    fn e(what: &'static str) -> impl Fn(fmi::fmi2::Fmi2Error) -> String {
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

fn read_gets(inst: &mut InstanceCS, g: &Gets) -> Result<Values, String> {
    fn e(what: &'static str) -> impl Fn(fmi::fmi2::Fmi2Error) -> String {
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

fn refused(r: Refusal) -> (ErrorKind, String) {
    match r {
        Refusal::Limit(m) => (ErrorKind::Limit, m),
        Refusal::Invalid(m) => (ErrorKind::Invalid, m),
        Refusal::Forbidden(m) => (ErrorKind::Forbidden, m),
    }
}

/// Check an experiment's times before they reach the FMU.
fn check_times(start: f64, stop: Option<f64>) -> Result<(), (ErrorKind, String)> {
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
fn initialize(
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
struct Worker {
    shared: Arc<Shared>,
    id: String,
    token: String,
    name: String,
    inst: Owned,
    last_seq: u64,
    /// The last executed request's digest and reply, for a repeat of its seq.
    last: Option<(u64, Envelope<Reply>)>,
    active: Arc<AtomicU64>,
    queued: Arc<AtomicU64>,
}

/// A request's fingerprint: its frame's bytes (a retry resends the same frame).
fn digest(frame: &[u8]) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    frame.hash(&mut h);
    h.finish()
}

impl Worker {
    /// Handle an Open frame for the fresh id: on success the instance is in the table
    /// before the reply leaves.
    fn open(shared: Arc<Shared>, id: String, q: zenoh::query::Query, bytes: Vec<u8>) {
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
        };
        w.run(rx);
    }

    fn run(&mut self, rx: mpsc::Receiver<Job>) {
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
    fn drain(&self, rx: mpsc::Receiver<Job>) {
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
    fn release(&mut self, why: &str) {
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
    fn handle(&mut self, bytes: &[u8]) -> (Envelope<Reply>, bool) {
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
fn in_clients_words(message: String, asked: &Sets, resolved: &Sets) -> String {
    asked
        .string
        .iter()
        .zip(&resolved.string)
        .filter(|((_, a), (_, r))| a != r && !r.is_empty())
        .fold(message, |m, ((_, a), (_, r))| m.replace(r.as_str(), a))
}

fn guid_message(sh: &Shared, theirs: &str) -> String {
    format!(
        "this server hosts {} (GUID {}), not GUID {}",
        sh.model_identifier,
        sh.guid,
        log_text(theirs)
    )
}

/// A server running on its own thread; stops when dropped or on [`RunningServer::stop`].
pub struct RunningServer {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<()>>>,
    pub stats: Arc<ServerStats>,
    /// Model identifier and GUID of the hosted FMU.
    pub model_identifier: String,
    pub guid: String,
}

impl RunningServer {
    /// Stop serving, close the session and unload the FMU.
    pub fn stop(mut self) -> Result<()> {
        self.shutdown()
    }

    /// Has the serving thread ended by itself (an error, or a panic)? Then the error.
    pub fn failed(&mut self) -> Option<anyhow::Error> {
        if !self.thread.as_ref().is_some_and(|t| t.is_finished()) {
            return None;
        }
        Some(match self.thread.take().map(|t| t.join()) {
            Some(Ok(Err(e))) => e,
            Some(Ok(Ok(()))) => anyhow!("the serving thread ended"),
            Some(Err(_)) | None => anyhow!("the serving thread panicked"),
        })
    }

    fn shutdown(&mut self) -> Result<()> {
        self.stop.store(true, Ordering::SeqCst);
        match self.thread.take() {
            Some(t) => t.join().map_err(|_| anyhow!("server thread panicked"))?,
            None => Ok(()),
        }
    }
}

impl Drop for RunningServer {
    fn drop(&mut self) {
        let _ = self.shutdown();
    }
}

/// Start a server on a thread; returns once it is ready to answer (or failed to start).
pub fn start(opts: ServerOptions) -> Result<RunningServer> {
    let stop = Arc::new(AtomicBool::new(false));
    let stats = Arc::new(ServerStats::default());
    let (tx, rx) = mpsc::channel();
    let (s2, st2) = (stop.clone(), stats.clone());
    let thread = std::thread::Builder::new()
        .name(format!("bridge-server-{}", opts.name))
        .spawn(move || serve(&opts, &s2, st2, Some(tx)))?;
    match rx.recv() {
        Ok(Ok((model_identifier, guid))) => Ok(RunningServer {
            stop,
            thread: Some(thread),
            stats,
            model_identifier,
            guid,
        }),
        Ok(Err(e)) => {
            let _ = thread.join();
            Err(anyhow!(e))
        }
        Err(_) => match thread.join() {
            Ok(Err(e)) => Err(e),
            _ => Err(anyhow!("server thread ended before it was ready")),
        },
    }
}

type Ready = mpsc::Sender<Result<(String, String), String>>;

/// The zenoh configuration of a server: the session's, with the transport's message
/// limit just above the frame limit, so a larger message never reaches the server.
/// With `--secure`, also the user dictionary zenoh reads while the session opens.
fn server_config(o: &ServerOptions) -> Result<(zenoh::Config, Option<tempfile::NamedTempFile>)> {
    let mut c = config(&o.session)?;
    let dict = match &o.session.secure {
        Some(d) => {
            Some(crate::secure::Secure::new(d).apply_server(&mut c, &o.session.prefix, &o.name)?)
        }
        None => None,
    };
    let max = o.limits.max_frame + 64 * 1024;
    c.insert_json5("transport/link/rx/max_message_size", &max.to_string())
        .map_err(|e| anyhow!("zenoh config max_message_size: {e}"))?;
    Ok((c, dict))
}

fn load(opts: &ServerOptions, stats: Arc<ServerStats>) -> Result<Shared> {
    opts.limits.check().map_err(|e| anyhow!(e))?;
    let lease = opts.lease.as_secs_f64();
    if !(0.05..=86400.0).contains(&lease) {
        bail!("lease {lease} s must be in [0.05, 86400]");
    }
    if let Some(d) = &opts.data_dir {
        if !d.is_dir() {
            bail!("--data-dir {}: not a directory", d.display());
        }
    }
    // A regular file only (a FIFO hung the archive reader).
    fmi2_export::files::regular_file(&opts.fmu).map_err(|e| anyhow!("--fmu {e}"))?;
    let import: Fmi2Import = fmi::import::from_path(&opts.fmu)
        .with_context(|| format!("loading {}", opts.fmu.display()))?;
    let catalog =
        Catalog::from_xml(&fmi2_export::docs::read_description(&opts.fmu).map_err(|e| anyhow!(e))?)
            .map_err(|e| anyhow!("{}: {e}", opts.fmu.display()))?;
    let md = import.model_description();
    let guid = md.guid.clone();
    let model_name = md.model_name.clone();
    let model_identifier = md
        .co_simulation
        .as_ref()
        .map(|c| c.model_identifier.clone())
        .ok_or_else(|| anyhow!("{}: not a Co-Simulation FMU", opts.fmu.display()))?;
    Ok(Shared {
        import,
        catalog,
        guid,
        model_identifier,
        model_name,
        opts: opts.clone(),
        stats,
        table: Mutex::new(HashMap::new()),
        count: AtomicU64::new(0),
        turns: Turns {
            busy: Mutex::new(0),
            freed: std::sync::Condvar::new(),
        },
        t0: Instant::now(),
    })
}

/// Serve until `stop` is set (checked every 50 ms). `ready` hears once the queryable
/// is declared (model identifier, GUID) or why starting failed.
pub fn serve(
    opts: &ServerOptions,
    stop: &AtomicBool,
    stats: Arc<ServerStats>,
    ready: Option<Ready>,
) -> Result<()> {
    let started = (|| -> Result<_> {
        let shared = Arc::new(load(opts, stats)?);
        let (config, _dictionary) = server_config(opts)?;
        let session = zenoh::open(config)
            .wait()
            .map_err(|e| anyhow!("opening a zenoh session: {e}"))?;
        let base = format!("{}/{}", opts.session.prefix, opts.name);
        let key = format!("{base}/**");
        // Routing runs in zenoh's own callback (no hop through a thread of ours): it
        // only looks at the key and size, answers a ping and hands the frame to the
        // instance's worker.
        let (sh, b) = (shared.clone(), base.clone());
        let workers = Arc::new(Mutex::new(Vec::<JoinHandle<()>>::new()));
        let w2 = workers.clone();
        let queryable = session
            .declare_queryable(&key)
            .callback(move |query| {
                let r = catch_unwind(AssertUnwindSafe(|| route(&sh, &b, query, &w2)));
                if r.is_err() {
                    eprintln!(
                        "bridge server {}: a request panicked while routed",
                        sh.opts.name
                    );
                }
            })
            .wait()
            .map_err(|e| anyhow!("declaring queryable {key}: {e}"))?;
        let leases = session
            .liveliness()
            .declare_subscriber(format!("{base}/lease/*/*"))
            .wait()
            .map_err(|e| anyhow!("subscribing to the clients' liveliness: {e}"))?;
        Ok((shared, session, queryable, leases, workers))
    })();
    let (shared, session, queryable, leases, workers) = match started {
        Ok(s) => s,
        Err(e) => {
            if let Some(r) = &ready {
                let _ = r.send(Err(format!("{e:#}")));
            }
            return Err(e);
        }
    };
    if let Some(r) = ready {
        let _ = r.send(Ok((shared.model_identifier.clone(), shared.guid.clone())));
    }
    let lease_ms = opts.lease.as_millis() as u64;
    let mut last_sweep = Instant::now();
    let result: Result<()> = loop {
        if stop.load(Ordering::SeqCst) {
            break Ok(());
        }
        // The owners' sessions that went away: free their instances once zenoh
        // confirms that no token of that key remains (another session declaring the
        // same key cannot free an instance it does not own).
        while let Ok(Some(sample)) = leases.try_recv() {
            if sample.kind() != zenoh::sample::SampleKind::Delete {
                continue;
            }
            let key = sample.key_expr().as_str().to_string();
            let mut parts = key.rsplit('/');
            let (tag, id) = (
                parts.next().unwrap_or("").to_string(),
                parts.next().unwrap_or("").to_string(),
            );
            // Only the key the owner was told frees it: another session's token (a
            // guessed tag, or the bare id) going away is no news of the owner.
            let owners = shared
                .table
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .get(&id)
                .is_some_and(|s| same_secret(&s.lease, &tag));
            if !owners {
                continue;
            }
            let alive = session
                .liveliness()
                .get(&key)
                .timeout(Duration::from_millis(200))
                .wait()
                .ok()
                .is_some_and(|replies| token_on_exactly(&replies, &key));
            if !alive {
                shared.free(&id, "its client's session ended (liveliness token gone)");
            }
        }
        if last_sweep.elapsed() >= Duration::from_millis(50) {
            last_sweep = Instant::now();
            let now = shared.now_ms();
            let idle: Vec<String> = shared
                .table
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .iter()
                .filter(|(_, s)| now.saturating_sub(s.active.load(Ordering::Relaxed)) > lease_ms)
                .map(|(id, _)| id.clone())
                .collect();
            for id in idle {
                shared.free(
                    &id,
                    &format!("no request for the lease of {:?}", opts.lease),
                );
            }
            workers
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .retain(|w| !w.is_finished());
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    if let Err(e) = queryable.undeclare().wait() {
        eprintln!(
            "bridge server {}: undeclaring the queryable: {e}",
            opts.name
        );
    }
    // Instances still open are terminated and freed by their workers.
    let slots: Vec<Slot> = shared
        .table
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .drain()
        .map(|(_, s)| s)
        .collect();
    for s in slots {
        let _ = s.tx.send(Job::Expire);
    }
    let handles: Vec<_> = workers
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .drain(..)
        .collect();
    for w in handles {
        let _ = w.join();
    }
    session
        .close()
        .wait()
        .map_err(|e| anyhow!("closing the session: {e}"))?;
    result
}

/// The serving thread's whole part of a request: look at its key and size, answer a
/// ping, start an instance's worker, or queue the frame for its instance's worker.
fn route(
    shared: &Arc<Shared>,
    base: &str,
    query: zenoh::query::Query,
    workers: &Mutex<Vec<JoinHandle<()>>>,
) {
    shared.stats.requests.fetch_add(1, Ordering::Relaxed);
    let key = query.key_expr().as_str().to_string();
    let bytes = query
        .payload()
        .map(|p| p.to_bytes().into_owned())
        .unwrap_or_default();
    let enc = wire::encoding_of(&bytes);
    // A refusal echoes the seq of the frame's header (bounded to read: see wire::header).
    let no = |kind, m: String| {
        let r = shared.refusal("", wire::seq_hint(&bytes), kind, m);
        shared.answer(&query, &r, enc)
    };
    if bytes.len() > shared.opts.limits.max_frame {
        // Refused by its size before it is read: seq 0.
        let m = format!(
            "a frame of {} bytes, at most {}",
            bytes.len(),
            shared.opts.limits.max_frame
        );
        return shared.answer(&query, &shared.refusal("", 0, ErrorKind::Limit, m), enc);
    }
    let rest = key
        .strip_prefix(base)
        .and_then(|r| r.strip_prefix('/'))
        .unwrap_or("");
    match rest {
        "ping" => {
            let reply = match wire::decode::<Request>(&bytes) {
                Ok((_, env)) if matches!(env.body, Request::Ping) => shared.envelope(
                    &env.instance,
                    env.seq,
                    Reply::Pong {
                        model_identifier: shared.model_identifier.clone(),
                        model_name: shared.model_name.clone(),
                    },
                ),
                Ok((_, env)) => shared.refusal(
                    &env.instance,
                    env.seq,
                    ErrorKind::Malformed,
                    "the `ping` key takes Ping only".into(),
                ),
                Err(e) => shared.refusal("", wire::seq_hint(&bytes), e.kind, e.message),
            };
            shared.answer(&query, &reply, enc);
        }
        "open" => {
            let max = shared.opts.limits.max_instances as u64;
            if shared.count.fetch_add(1, Ordering::SeqCst) >= max {
                shared.count.fetch_sub(1, Ordering::SeqCst);
                return no(
                    ErrorKind::Limit,
                    format!("{max} instances open, the server's limit (--max-instances)"),
                );
            }
            let id = match secret() {
                Ok(id) => id,
                Err(e) => {
                    shared.count.fetch_sub(1, Ordering::SeqCst);
                    return no(ErrorKind::Fmu, format!("{e:#}"));
                }
            };
            let sh = shared.clone();
            match std::thread::Builder::new()
                .name(format!("bridge-{}", &id[..8]))
                .spawn(move || Worker::open(sh, id, query, bytes))
            {
                Ok(h) => workers.lock().unwrap_or_else(|p| p.into_inner()).push(h),
                Err(e) => {
                    shared.count.fetch_sub(1, Ordering::SeqCst);
                    eprintln!("bridge server: no thread for an instance: {e}");
                }
            }
        }
        id if is_instance_key(id) => {
            let slot = shared
                .table
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .get(id)
                .map(|s| (s.tx.clone(), s.queued.clone(), s.token.clone()));
            // Refused here, the reply still echoes the key's instance and the frame's
            // sequence number (read from its header only).
            let to = |kind, m: String| {
                let r = shared.refusal(id, wire::seq_hint(&bytes), kind, m);
                shared.answer(&query, &r, enc)
            };
            let Some((tx, queued, token)) = slot else {
                return to(
                    ErrorKind::NoInstance,
                    format!("no instance {id} on this server (closed, expired, or the server restarted)"),
                );
            };
            // The owner's token before anything else: another client's frames never
            // take the owner's queue or its worker's time (nor renew its lease). The
            // header is read without the body, in time bounded by the header.
            match wire::header(&bytes) {
                Err(e) => return to(e.kind, e.message),
                Ok(h) if !same_secret(&h.token, &token) => {
                    return to(
                        ErrorKind::Forbidden,
                        format!("instance {id} belongs to another client (wrong token)"),
                    )
                }
                Ok(_) => {}
            }
            let n = bytes.len() as u64;
            if queued.fetch_add(n, Ordering::Relaxed) + n > QUEUE_BYTES as u64 {
                queued.fetch_sub(n, Ordering::Relaxed);
                return to(
                    ErrorKind::Limit,
                    format!("{QUEUE_BYTES} bytes already queued for instance {id}"),
                );
            }
            match tx.try_send(Job::Request(query, bytes)) {
                Ok(()) => {}
                Err(mpsc::TrySendError::Full(Job::Request(q, b))) => {
                    queued.fetch_sub(b.len() as u64, Ordering::Relaxed);
                    shared.answer(
                    &q,
                    &shared.refusal(
                        id,
                        wire::seq_hint(&b),
                        ErrorKind::Limit,
                        format!("{QUEUE} requests already queued for instance {id}"),
                    ),
                    enc,
                    )
                }
                Err(mpsc::TrySendError::Disconnected(Job::Request(q, b))) => shared.answer(
                    &q,
                    &shared.refusal(
                        id,
                        wire::seq_hint(&b),
                        ErrorKind::NoInstance,
                        format!("instance {id} was just freed"),
                    ),
                    enc,
                ),
                Err(_) => {}
            }
        }
        _ => no(
            ErrorKind::Malformed,
            format!("key {key:?} names nothing this server serves (ping, open, or an instance id of 32 hex digits)"),
        ),
    }
}
