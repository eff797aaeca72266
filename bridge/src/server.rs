//! The bridge server: hosts one FMI 2.0 Co-Simulation FMU (loaded with the `fmi`
//! crate) and serves its instances on a Zenoh session.
//!
//! Keys, under `<prefix>/<server>/`: `ping`, `open`, and `<instance id>` for the
//! instance's steps and close. One thread owns the FMU and answers the queries in
//! arrival order, so an instance's calls are never concurrent.

use crate::session::{open_session, SessionOptions};
use crate::wire::{self, Encoding, Envelope, ErrorKind, Gets, Reply, Request, Sets, Values};
use anyhow::{anyhow, Context as _, Result};
use fmi::fmi2::import::Fmi2Import;
use fmi::fmi2::instance::{CoSimulation, Common, InstanceCS};
use fmi::traits::FmiImport;
use std::collections::HashMap;
use std::ffi::CString;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;
use std::time::Duration;
use zenoh::Wait;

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
}

/// Counters a server keeps (also printed when it stops).
#[derive(Debug, Default)]
pub struct ServerStats {
    pub requests: AtomicU64,
    pub errors: AtomicU64,
    pub opened: AtomicU64,
}

struct Hosted {
    inst: InstanceCS,
    last_seq: u64,
    terminated: bool,
}

struct Host {
    import: Box<Fmi2Import>,
    guid: String,
    model_identifier: String,
    model_name: String,
    instances: HashMap<u64, Hosted>,
    next_id: u64,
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

impl Host {
    fn load(path: &std::path::Path) -> Result<Host> {
        let import: Box<Fmi2Import> = Box::new(
            fmi::import::from_path(path).with_context(|| format!("loading {}", path.display()))?,
        );
        let md = import.model_description();
        let guid = md.guid.clone();
        let model_name = md.model_name.clone();
        let model_identifier = md
            .co_simulation
            .as_ref()
            .map(|c| c.model_identifier.clone())
            .ok_or_else(|| anyhow!("{}: not a Co-Simulation FMU", path.display()))?;
        // Instance ids differ between server runs, so a client of a restarted server
        // gets NoInstance, never another client's instance.
        let run = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(1);
        Ok(Host {
            import,
            guid,
            model_identifier,
            model_name,
            instances: HashMap::new(),
            next_id: (run & 0xffff_ffff) << 20 | 1,
        })
    }

    /// Answer one request (already decoded) for `instance` (`None`: the `open` or
    /// `ping` key).
    fn handle(&mut self, env: Envelope<Request>, key_instance: Option<u64>) -> Envelope<Reply> {
        let mut out = Envelope {
            version: wire::VERSION,
            guid: self.guid.clone(),
            instance: env.instance,
            seq: env.seq,
            body: Reply::Closed,
        };
        let err = |kind, message: String| Reply::Error { kind, message };
        if env.guid != self.guid && !matches!(env.body, Request::Ping) {
            out.body = err(
                ErrorKind::Guid,
                format!(
                    "this server hosts {} (GUID {}), not GUID {}",
                    self.model_identifier, self.guid, env.guid
                ),
            );
            return out;
        }
        out.body = match (env.body, key_instance) {
            (Request::Ping, _) => Reply::Pong {
                model_identifier: self.model_identifier.clone(),
                model_name: self.model_name.clone(),
            },
            (
                Request::Open {
                    name,
                    start_time,
                    stop_time,
                    sets,
                    get,
                },
                None,
            ) => match self.open(&name, start_time, stop_time, &sets, &get) {
                Ok((id, v)) => {
                    out.instance = id;
                    if let Some(h) = self.instances.get_mut(&id) {
                        h.last_seq = env.seq;
                    }
                    Reply::Opened(v)
                }
                Err(m) => err(ErrorKind::Fmu, m),
            },
            (Request::Open { .. }, Some(_)) => err(
                ErrorKind::Malformed,
                "Open goes to the server's `open` key".into(),
            ),
            (_, None) => err(
                ErrorKind::Malformed,
                "Step and Close go to the instance's key".into(),
            ),
            (body, Some(id)) => {
                if id != env.instance {
                    err(
                        ErrorKind::Malformed,
                        format!("key names instance {id}, envelope {}", env.instance),
                    )
                } else if let Some(h) = self.instances.get_mut(&id) {
                    if env.seq <= h.last_seq {
                        err(
                            ErrorKind::Stale,
                            format!(
                                "sequence {} after {}: stale or repeated",
                                env.seq, h.last_seq
                            ),
                        )
                    } else {
                        h.last_seq = env.seq;
                        match body {
                            Request::Step {
                                sets,
                                t,
                                h: dt,
                                get,
                            } => match Self::step(&mut h.inst, &sets, t, dt, &get) {
                                Ok(v) => Reply::Stepped(v),
                                Err(m) => err(ErrorKind::Fmu, m),
                            },
                            Request::Close => {
                                if let Some(mut h) = self.instances.remove(&id) {
                                    if !h.terminated {
                                        let _ = Common::terminate(&mut h.inst);
                                    }
                                }
                                Reply::Closed
                            }
                            _ => unreachable!("Ping and Open handled above"),
                        }
                    }
                } else {
                    err(
                        ErrorKind::NoInstance,
                        format!(
                            "no instance {id} on this server (closed, or the server restarted)"
                        ),
                    )
                }
            }
        };
        out
    }

    fn open(
        &mut self,
        name: &str,
        start: f64,
        stop: Option<f64>,
        sets: &Sets,
        get: &Gets,
    ) -> Result<(u64, Values), String> {
        let mut inst = self
            .import
            .instantiate_cs(name, false, false)
            .map_err(|e| format!("fmi2Instantiate: {e}"))?;
        Common::setup_experiment(&mut inst, None, start, stop)
            .map_err(|e| format!("fmi2SetupExperiment: {e}"))?;
        Common::enter_initialization_mode(&mut inst)
            .map_err(|e| format!("fmi2EnterInitializationMode: {e}"))?;
        apply_sets(&mut inst, sets)?;
        Common::exit_initialization_mode(&mut inst)
            .map_err(|e| format!("fmi2ExitInitializationMode: {e}"))?;
        let v = read_gets(&mut inst, get)?;
        let id = self.next_id;
        self.next_id += 1;
        self.instances.insert(
            id,
            Hosted {
                inst,
                last_seq: 0,
                terminated: false,
            },
        );
        Ok((id, v))
    }

    fn step(
        inst: &mut InstanceCS,
        sets: &Sets,
        t: f64,
        h: f64,
        get: &Gets,
    ) -> Result<Values, String> {
        apply_sets(inst, sets)?;
        inst.do_step(t, h, true)
            .map_err(|e| format!("fmi2DoStep(t = {t}, h = {h}): {e}"))?;
        read_gets(inst, get)
    }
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
        .spawn(move || serve(&opts, &s2, &st2, Some(tx)))?;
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

/// Serve until `stop` is set (checked every 50 ms). `ready` hears once the queryable
/// is declared (model identifier, GUID) or why starting failed.
pub fn serve(
    opts: &ServerOptions,
    stop: &AtomicBool,
    stats: &ServerStats,
    ready: Option<Ready>,
) -> Result<()> {
    let started = (|| -> Result<_> {
        let host = Host::load(&opts.fmu)?;
        let session = open_session(&opts.session)?;
        let key = format!("{}/{}/*", opts.session.prefix, opts.name);
        let queryable = session
            .declare_queryable(&key)
            .wait()
            .map_err(|e| anyhow!("declaring queryable {key}: {e}"))?;
        Ok((host, session, queryable))
    })();
    let (mut host, session, queryable) = match started {
        Ok(s) => s,
        Err(e) => {
            if let Some(r) = &ready {
                let _ = r.send(Err(format!("{e:#}")));
            }
            return Err(e);
        }
    };
    if let Some(r) = ready {
        let _ = r.send(Ok((host.model_identifier.clone(), host.guid.clone())));
    }
    while !stop.load(Ordering::SeqCst) {
        let query = match queryable.recv_timeout(Duration::from_millis(50)) {
            Ok(Some(q)) => q,
            Ok(None) => continue,
            Err(e) => return Err(anyhow!("queryable closed: {e}")),
        };
        stats.requests.fetch_add(1, Ordering::Relaxed);
        let last = query.key_expr().as_str().rsplit('/').next().unwrap_or("");
        let key_instance = match last {
            "ping" | "open" => None,
            id => id.parse::<u64>().ok(),
        };
        let bytes = query
            .payload()
            .map(|p| p.to_bytes().into_owned())
            .unwrap_or_default();
        let (enc, reply) = match wire::decode::<Request>(&bytes) {
            Ok((enc, env)) => {
                if key_instance.is_none() && !matches!(last, "ping" | "open") {
                    (
                        enc,
                        Envelope {
                            version: wire::VERSION,
                            guid: host.guid.clone(),
                            instance: env.instance,
                            seq: env.seq,
                            body: Reply::Error {
                                kind: ErrorKind::Malformed,
                                message: format!(
                                    "key {:?} names no instance",
                                    query.key_expr().as_str()
                                ),
                            },
                        },
                    )
                } else {
                    if matches!(env.body, Request::Open { .. }) {
                        stats.opened.fetch_add(1, Ordering::Relaxed);
                    }
                    if matches!(env.body, Request::Step { .. }) && !opts.stall.is_zero() {
                        std::thread::sleep(opts.stall);
                    }
                    (enc, host.handle(env, key_instance))
                }
            }
            Err(e) => (
                Encoding::Json,
                Envelope {
                    version: wire::VERSION,
                    guid: host.guid.clone(),
                    instance: 0,
                    seq: 0,
                    body: Reply::Error {
                        kind: e.kind,
                        message: e.message,
                    },
                },
            ),
        };
        if let Reply::Error { kind, message } = &reply.body {
            stats.errors.fetch_add(1, Ordering::Relaxed);
            eprintln!(
                "bridge server {}: refused a request on {}: {kind:?}: {message}",
                opts.name,
                query.key_expr().as_str()
            );
        }
        if let Err(e) = query
            .reply(query.key_expr().clone(), wire::encode(&reply, enc))
            .wait()
        {
            eprintln!("bridge server {}: reply failed: {e}", opts.name);
        }
    }
    drop(queryable);
    // Instances still open are terminated and freed with the import.
    for (_, mut h) in host.instances.drain() {
        if !h.terminated {
            let _ = Common::terminate(&mut h.inst);
        }
    }
    session
        .close()
        .wait()
        .map_err(|e| anyhow!("closing the session: {e}"))?;
    Ok(())
}
