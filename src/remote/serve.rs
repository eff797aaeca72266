//! `armc serve` (host an FMU on a Zenoh session), `armc router`, and the in-process
//! server `armc latency` and the tests start.

use super::args::{ModeArg, RouterArgs, ServeArgs};
use crate::proxy_fmu::ProxyEndpoint;
use anyhow::{anyhow, bail, Result};
use bridge::server::{self, ServerOptions};
use bridge::session::{Mode, SessionOptions};
use std::path::{Path, PathBuf};

pub fn session_options(
    prefix: &str,
    mode: ModeArg,
    listen: &[String],
    connect: &[String],
    multicast: bool,
    config: Option<PathBuf>,
) -> SessionOptions {
    let mode = match mode {
        ModeArg::Peer => Mode::Peer,
        ModeArg::Client => Mode::Client,
    };
    let listen = if listen.is_empty() && mode == Mode::Peer && config.is_none() {
        vec!["tcp/127.0.0.1:7447".to_string()]
    } else {
        listen.to_vec()
    };
    SessionOptions {
        prefix: prefix.to_string(),
        mode,
        listen,
        connect: connect.to_vec(),
        multicast,
        config,
        secure: None,
    }
}

pub fn serve(a: &ServeArgs) -> Result<()> {
    if let Some(s) = a.seconds {
        if !(s > 0.0 && s <= 1e7) {
            bail!("--seconds {s} must be in (0, 1e7]");
        }
    }
    let fmu = a
        .fmu
        .clone()
        .unwrap_or_else(|| crate::fmus::fmu_path("armc_controller"));
    if !fmu.exists() {
        bail!("{}: no such FMU (run `armc bundle` first)", fmu.display());
    }
    let session = session_options(
        &a.prefix,
        a.mode,
        &a.listen,
        &a.connect,
        a.multicast,
        a.config.clone(),
    );
    if !(a.stall_ms >= 0.0 && a.stall_ms <= 3.6e6) {
        bail!("--stall-ms {} must be in [0, 3600000]", a.stall_ms);
    }
    if !(0.05..=86400.0).contains(&a.lease) {
        bail!("--lease {} s must be in [0.05, 86400]", a.lease);
    }
    let mut session = session;
    if let Some(d) = &a.secure {
        let users = bridge::secure::Secure::new(d).users()?;
        eprintln!(
            "armc serve: secure: {} user(s) of {} admitted, access control on {}/{}/**",
            users.len(),
            d.join("users.txt").display(),
            a.prefix,
            a.name
        );
        session.secure = Some(d.clone());
    }
    let mut opts = ServerOptions::new(fmu.clone(), &a.name, session.clone());
    opts.stall = std::time::Duration::from_secs_f64(a.stall_ms / 1000.0);
    opts.stall_name = a.stall_name.clone();
    opts.lease = std::time::Duration::from_secs_f64(a.lease);
    opts.limits = bridge::catalog::Limits {
        max_instances: a.max_instances,
        max_frame: a.max_frame,
        max_values: a.max_values,
        max_string: a.max_string,
    };
    opts.limits
        .check()
        .map_err(|e| anyhow!("armc serve: {e}"))?;
    opts.data_dir = a.data_dir.clone();
    let mut s = server::start(opts)?;
    eprintln!(
        "armc serve: hosting {} (GUID {}) as {}/{}/*, {:?}, listen {:?}, connect {:?}; lease {} s, at most {} instances, frames of {} bytes, files {}",
        s.model_identifier,
        s.guid,
        a.prefix,
        a.name,
        session.mode,
        session.listen,
        session.connect,
        a.lease,
        a.max_instances,
        a.max_frame,
        a.data_dir
            .as_ref()
            .map_or("none".to_string(), |d| format!("under {}", d.display()))
    );
    let t0 = std::time::Instant::now();
    loop {
        std::thread::sleep(std::time::Duration::from_millis(100));
        if let Some(e) = s.failed() {
            bail!("armc serve: the server stopped serving: {e:#}");
        }
        if a.seconds.is_some_and(|s| t0.elapsed().as_secs_f64() >= s) {
            break;
        }
    }
    let st = &s.stats;
    use std::sync::atomic::Ordering::Relaxed;
    eprintln!(
        "armc serve: stopping after {} requests ({} instances opened, {} refused)",
        st.requests.load(Relaxed),
        st.opened.load(Relaxed),
        st.errors.load(Relaxed)
    );
    s.stop()
}

/// A zenoh router in this process (what zenohd does): servers and proxies as its
/// clients reach each other through it.
pub fn router(a: &RouterArgs) -> Result<()> {
    let listen = if a.listen.is_empty() && a.config.is_none() {
        vec!["tcp/127.0.0.1:7447".to_string()]
    } else {
        a.listen.clone()
    };
    if let Some(s) = a.seconds {
        if !(s > 0.0 && s <= 1e7) {
            bail!("--seconds {s} must be in (0, 1e7]");
        }
    }
    let o = SessionOptions {
        mode: Mode::Router,
        listen: listen.clone(),
        config: a.config.clone(),
        ..SessionOptions::default()
    };
    let session = bridge::session::open_session(&o)?;
    eprintln!(
        "armc router: routing on {listen:?} (zenoh id {})",
        session.zid()
    );
    let t0 = std::time::Instant::now();
    while a.seconds.is_none_or(|s| t0.elapsed().as_secs_f64() < s) {
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    bridge::session::close_session(session)
}

/// A free TCP port on 127.0.0.1 (bound and released; the server binds it next).
pub fn free_port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(l.local_addr()?.port())
}

/// A bridge server for the controller FMU on 127.0.0.1, in this process, and the
/// environment that points proxies at it.
pub struct LocalServer {
    pub server: server::RunningServer,
    pub endpoint: String,
    pub name: String,
}

impl LocalServer {
    /// Clients may name files in `data_dir` only (the record the loop plays).
    pub fn start(fmu: &Path, name: &str, data_dir: Option<&Path>) -> Result<LocalServer> {
        Self::start_with(fmu, name, data_dir, std::time::Duration::ZERO)
    }

    /// As [`LocalServer::start`], stalling each step by `stall` (fault injection).
    pub fn start_with(
        fmu: &Path,
        name: &str,
        data_dir: Option<&Path>,
        stall: std::time::Duration,
    ) -> Result<LocalServer> {
        let port = free_port()?;
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let mut opts = ServerOptions::new(
            fmu.to_path_buf(),
            name,
            SessionOptions {
                listen: vec![endpoint.clone()],
                ..SessionOptions::default()
            },
        );
        opts.stall = stall;
        opts.data_dir = data_dir.map(Path::to_path_buf);
        let server = server::start(opts)?;
        Ok(LocalServer {
            server,
            endpoint,
            name: name.to_string(),
        })
    }

    /// Where a proxy reaches this server.
    pub fn proxy_endpoint(&self) -> ProxyEndpoint {
        ProxyEndpoint {
            connect: self.endpoint.clone(),
            server: self.name.clone(),
            ..ProxyEndpoint::default()
        }
    }
}
