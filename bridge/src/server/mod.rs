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
//!
//! Here: the options, the running server and its serving loop; [`shared`] what the
//! router and workers share, [`route`] the routing, [`worker`] an instance's worker,
//! [`leases`] the secrets and the two sweeps that free instances without a Close.

mod leases;
mod route;
mod shared;
mod worker;

use crate::catalog::{self, Catalog, Limits, Phase, Refusal};
use crate::session::{config, SessionOptions};
use crate::wire::{self, Encoding, Envelope, ErrorKind, Gets, Reply, Request, Sets, Values};
use anyhow::{anyhow, bail, Result};
use fmi::fmi2::import::Fmi2Import;
use fmi::fmi2::instance::{CoSimulation, Common, InstanceCS};
use fmi::traits::FmiImport;
use leases::{is_instance_key, same_secret, secret, sweep_idle, sweep_liveliness};
use route::route;
use shared::{Job, Owned, Shared, Slot, Turns};
use std::collections::HashMap;
use std::ffi::CString;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use worker::Worker;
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
    // The checks armc's masters make: a regular file (a FIFO hung the archive reader),
    // a Co-Simulation FMU whose library is inside its archive, no importer panic.
    let import: Fmi2Import = crate::import::checked(&opts.fmu).map_err(|e| anyhow!("--fmu {e}"))?;
    // One instance made and freed at start: a library without the FMI functions is
    // refused now, not at a client's first open.
    drop(
        crate::import::instantiate(&import, &opts.fmu, "armc-serve-probe", false)
            .map_err(|e| anyhow!("--fmu {e}"))?,
    );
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
    let mut last_sweep = Instant::now();
    let result: Result<()> = loop {
        if stop.load(Ordering::SeqCst) {
            break Ok(());
        }
        sweep_liveliness(&shared, &session, &leases);
        if last_sweep.elapsed() >= Duration::from_millis(50) {
            last_sweep = Instant::now();
            sweep_idle(&shared, opts.lease);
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
