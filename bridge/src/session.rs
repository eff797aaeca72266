//! Zenoh session settings shared by the server, the proxy and the benchmarks.

use anyhow::{anyhow, Result};
use std::path::PathBuf;
use zenoh::Wait;

/// The zenoh modes: peer, client (of a router or a listening peer), and router
/// (`armc router`: what zenohd does, in-process).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Peer,
    Client,
    Router,
}

/// How to open a session. Defaults: peer, no endpoints, multicast scouting off.
#[derive(Debug, Clone)]
pub struct SessionOptions {
    /// First level of every key. Default "armc".
    pub prefix: String,
    pub mode: Mode,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
    pub listen: Vec<String>,
    /// Endpoints to connect to (a router or a listening peer).
    pub connect: Vec<String>,
    /// Multicast scouting (off by default: studies sharing a LAN stay apart).
    pub multicast: bool,
    /// A zenoh JSON5 configuration file to start from; the settings above override it.
    pub config: Option<PathBuf>,
    /// A secure setup's directory ([`crate::secure`]): a session presents the
    /// credentials of its `client.txt` if there is one (a server also admits the users
    /// of `users.txt`, under access control). Default none.
    pub secure: Option<PathBuf>,
}

impl Default for SessionOptions {
    fn default() -> Self {
        SessionOptions {
            prefix: "armc".into(),
            mode: Mode::Peer,
            listen: Vec::new(),
            connect: Vec::new(),
            multicast: false,
            config: None,
            secure: None,
        }
    }
}

fn json_list(v: &[String]) -> String {
    serde_json::to_string(v).expect("strings encode")
}

/// Handshakes a listening session keeps pending at once (zenoh's default: 100).
pub const ACCEPT_PENDING: usize = 1024;
/// How long a listening session waits for a connection's handshake, ms (zenoh's
/// default: 10000).
pub const ACCEPT_TIMEOUT_MS: u64 = 2000;

/// The largest zenoh configuration file read, bytes.
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// The zenoh configuration these options describe.
pub fn config(o: &SessionOptions) -> Result<zenoh::Config> {
    let mut c = match &o.config {
        Some(p) => {
            // A regular file of a sane size (a device read without end: 4 GB in 3 s).
            let meta =
                fmi2_export::files::regular_file(p).map_err(|e| anyhow!("zenoh config {e}"))?;
            if meta.len() > MAX_CONFIG_BYTES {
                return Err(anyhow!(
                    "zenoh config {}: {} bytes, at most {MAX_CONFIG_BYTES}",
                    p.display(),
                    meta.len()
                ));
            }
            zenoh::Config::from_file(p).map_err(|e| anyhow!("zenoh config {}: {e}", p.display()))?
        }
        None => zenoh::Config::default(),
    };
    let set = |c: &mut zenoh::Config, k: &str, v: &str| {
        c.insert_json5(k, v)
            .map_err(|e| anyhow!("zenoh config {k} = {v}: {e}"))
    };
    let mode = match o.mode {
        Mode::Peer => "\"peer\"",
        Mode::Client => "\"client\"",
        Mode::Router => "\"router\"",
    };
    set(&mut c, "mode", mode)?;
    if !o.listen.is_empty() {
        set(&mut c, "listen/endpoints", &json_list(&o.listen))?;
    }
    if !o.connect.is_empty() {
        set(&mut c, "connect/endpoints", &json_list(&o.connect))?;
    }
    set(
        &mut c,
        "scouting/multicast/enabled",
        if o.multicast { "true" } else { "false" },
    )?;
    if !o.listen.is_empty() && o.config.is_none() {
        // A listener's handshake slots: zenoh's defaults (100 pending, each held 10 s)
        // let 100 idle TCP connections lock every new session out. More slots, held
        // [`ACCEPT_TIMEOUT_MS`] (a handshake on a lab network takes milliseconds).
        set(
            &mut c,
            "transport/unicast/accept_pending",
            &ACCEPT_PENDING.to_string(),
        )?;
        set(
            &mut c,
            "transport/unicast/accept_timeout",
            &ACCEPT_TIMEOUT_MS.to_string(),
        )?;
    }
    if let Some(d) = &o.secure {
        if !d.is_dir() {
            anyhow::bail!("secure setup {}: not a directory", d.display());
        }
        if d.join("client.txt").exists() {
            crate::secure::Secure::new(d).apply_client(&mut c)?;
        }
    }
    Ok(c)
}

/// Open a session (blocking; zenoh runs its own runtime).
pub fn open_session(o: &SessionOptions) -> Result<zenoh::Session> {
    zenoh::open(config(o)?).wait().map_err(|e| {
        anyhow!(
            "opening a zenoh session ({:?}, listen {:?}, connect {:?}): {e}",
            o.mode,
            o.listen,
            o.connect
        )
    })
}

/// Close a session (blocking).
pub fn close_session(s: zenoh::Session) -> Result<()> {
    s.close()
        .wait()
        .map_err(|e| anyhow!("closing the zenoh session: {e}"))
}
