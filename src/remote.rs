//! `armc serve` (host an FMU on a Zenoh session) and `armc latency` (the closed loop
//! with the controller behind the bridge, swept over an emulated link's delay).

use crate::proxy_fmu::ProxyEndpoint;
use crate::simulate::{run_loop_with, LoopOptions, LoopResult};
use anyhow::{anyhow, bail, Context as _, Result};
use bridge::server::{self, ServerOptions};
use bridge::session::{Mode, SessionOptions};
use std::path::{Path, PathBuf};

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub enum ModeArg {
    Peer,
    Client,
}

#[derive(clap::Args, Debug)]
pub struct ServeArgs {
    /// The FMU to host [default: target/fmu/armc_controller.fmu]
    #[arg(long)]
    pub fmu: Option<PathBuf>,
    /// Server name: the second level of its keys (<prefix>/<name>/...)
    #[arg(long, default_value = "armc")]
    pub name: String,
    /// First key level, so studies sharing a router stay apart
    #[arg(long, default_value = "armc")]
    pub prefix: String,
    /// Zenoh mode: peer (listens itself) or client (of a router given by --connect)
    #[arg(long, value_enum, default_value = "peer")]
    pub mode: ModeArg,
    /// Endpoint to listen on (repeatable) [default in peer mode: tcp/127.0.0.1:7447]
    #[arg(long)]
    pub listen: Vec<String>,
    /// Endpoint to connect to (repeatable), e.g. a zenoh router's
    #[arg(long)]
    pub connect: Vec<String>,
    /// Multicast scouting on (off by default)
    #[arg(long)]
    pub multicast: bool,
    /// A zenoh JSON5 configuration file to start from (the options above override it)
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Secure setup: admit only the users of DIR/users.txt (user:password lines,
    /// zenoh's user-password authentication) under access control that lets no one
    /// else declare this server's keys
    #[arg(long)]
    pub secure: Option<PathBuf>,
    /// Stop after this many seconds (default: run until killed)
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Fault injection: wait this long (ms) before each step, as a hung FMU's doStep
    /// would, to test a client's timeout
    #[arg(long, default_value_t = 0.0)]
    pub stall_ms: f64,
    /// Stall only the instances opened with this instance name (default: all)
    #[arg(long, requires = "stall_ms")]
    pub stall_name: Option<String>,
    /// Free an instance after this many seconds without a request, in [0.05, 86400]
    #[arg(long, default_value_t = 60.0)]
    pub lease: f64,
    /// Most instances open at once, in [1, 100000]
    #[arg(long, default_value_t = 64)]
    pub max_instances: usize,
    /// Largest request frame, bytes, in [4096, 2^30] (zenoh's own message limit is set
    /// 64 KiB above it)
    #[arg(long, default_value_t = 1 << 20)]
    pub max_frame: usize,
    /// Most values set and read in one request, in [1, 1e7]
    #[arg(long, default_value_t = 4096)]
    pub max_values: usize,
    /// Longest string (instance name, String value), bytes, in [16, 2^20]
    #[arg(long, default_value_t = 4096)]
    pub max_string: usize,
    /// Let clients name files (`data_file`) inside this directory only: resolved,
    /// regular files of at most 512 MiB (default: clients may name no file)
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
}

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

#[derive(clap::Args, Debug)]
pub struct RouterArgs {
    /// Endpoint to listen on (repeatable) [default: tcp/127.0.0.1:7447]
    #[arg(long)]
    pub listen: Vec<String>,
    /// A zenoh JSON5 configuration file to start from (the options above override it)
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Stop after this many seconds (default: run until killed)
    #[arg(long)]
    pub seconds: Option<f64>,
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

#[derive(clap::Args, Debug)]
pub struct LatencyArgs {
    /// Heart-motion record (2 kHz)
    #[arg(long, default_value = "models/heart_default.csv")]
    pub data: PathBuf,
    /// Round-trip delays to sweep, ms, comma separated
    #[arg(long, default_value = "0,5,10,15,20,30,50")]
    pub delays: String,
    /// Delay jitter (SD), ms
    #[arg(long, default_value_t = 0.0)]
    pub jitter: f64,
    /// Reply loss fraction [0, 1)
    #[arg(long, default_value_t = 0.0)]
    pub loss: f64,
    /// Request (uplink) loss fraction [0, 1): the remote controller misses that
    /// sample and steps on its previous inputs
    #[arg(long, default_value_t = 0.0)]
    pub uplink_loss: f64,
    /// Mean loss burst length (1: Bernoulli)
    #[arg(long, default_value_t = 1.0)]
    pub burst: f64,
    /// Seed of jitter and loss
    #[arg(long, default_value_t = 1)]
    pub seed: i32,
    /// The controller's reference source (default: the default predictor)
    #[arg(long, default_value = predictor::predict::Kind::DEFAULT.name())]
    pub reference: String,
    /// Seconds at the start left out of the statistics
    #[arg(long, default_value_t = 4.0)]
    pub warmup: f64,
    /// Simulated seconds (each remote run takes about half of it in wall time on
    /// loopback); the README's table is the whole record, --duration 60
    #[arg(long, default_value_t = 20.0)]
    pub duration: f64,
    /// Use a running server at this endpoint instead of starting one on 127.0.0.1
    #[arg(long)]
    pub connect: Option<String>,
    /// Its name
    #[arg(long, default_value = "armc")]
    pub server: String,
    /// A secure server's setup directory: present the credentials of DIR/client.txt
    /// (user:password); with --connect only
    #[arg(long, requires = "connect")]
    pub secure: Option<PathBuf>,
    /// Also run in real time (the master paces the wall clock, replies are not
    /// awaited) over the real loopback link, with and without compensation
    #[arg(long)]
    pub realtime: bool,
    /// Folder of latency.csv, latency.svg and latency.png
    #[arg(long, default_value = "out/figures")]
    pub out: PathBuf,
    #[command(flatten)]
    pub figures: crate::plot::FigureArgs,
    /// Print JSON instead of a table
    #[arg(long)]
    pub json: bool,
}

/// One row of the latency table.
#[derive(Debug, Clone)]
pub struct LatencyRow {
    /// local, local-exact, remote-lockstep, remote-emulated, remote-realtime.
    pub run: String,
    pub delay_ms: f64,
    /// none; plan (the proxy plays the plan element matching the age, Bemporad);
    /// predict (the controller also plans for the delay: latency = delay).
    pub compensation: &'static str,
    pub result: LoopResult,
}

/// The proxy's counters read after a remote run, in this order.
const COUNTERS: [&str; 7] = [
    "bridge.held",
    "bridge.lost",
    "bridge.uplink_lost",
    "bridge.late",
    "bridge.fallback",
    "bridge.age",
    "bridge.rtt",
];

pub fn latency(a: &LatencyArgs) -> Result<Vec<LatencyRow>> {
    // Every setting before any run (a --delays 201 ran every local loop first and was
    // refused at the first remote one).
    let f = fmi2_export::variable::format_real;
    if !(a.warmup.is_finite() && (0.0..=3600.0).contains(&a.warmup)) {
        bail!("--warmup {}: must be in [0, 3600] s", f(a.warmup));
    }
    if !(a.duration.is_finite() && a.duration > a.warmup && a.duration <= 3600.0) {
        bail!(
            "--duration {}: must be in (warmup, 3600] s, the warm-up being {} s",
            f(a.duration),
            f(a.warmup)
        );
    }
    bridge::link::LinkSettings {
        delay: 0.0,
        jitter: a.jitter * 1e-3,
        loss: a.loss,
        uplink_loss: a.uplink_loss,
        burst: a.burst,
        ..bridge::link::LinkSettings::default()
    }
    .validate()
    .map_err(|e| anyhow!("--jitter/--loss/--uplink-loss/--burst: {e}"))?;
    let data = crate::simulate::loop_record(&a.data)?.data;
    let plant = crate::fmus::project_fmu("phantom_plant")?;
    let ctrl = crate::fmus::project_fmu("armc_controller")?;
    // The proxy in the project's folder tells where the proxy library is built; the one
    // this study loads is bundled for its server below (its resources/bridge.json says
    // where), so nothing is passed through the process's environment.
    crate::fmus::project_fmu("armc_controller_proxy")?;
    let delays: Vec<f64> = a
        .delays
        .split(',')
        .map(|d| {
            d.trim()
                .parse::<f64>()
                .map_err(|_| anyhow!("--delays: {d:?} is not a number (ms)"))
        })
        .collect::<Result<_>>()?;
    // The controller compensates at most 0.2 s (its `latency` parameter).
    if let Some(d) = delays.iter().find(|d| !(0.0..=200.0).contains(*d)) {
        bail!("--delays: {d} ms must be in [0, 200] (the controller compensates at most 0.2 s)");
    }
    let (local_server, endpoint) = match &a.connect {
        Some(c) => {
            let mut ep = ProxyEndpoint {
                connect: c.clone(),
                server: a.server.clone(),
                ..ProxyEndpoint::default()
            };
            if let Some(d) = &a.secure {
                bridge::secure::Secure::new(d).credentials()?;
                let d = std::fs::canonicalize(d).unwrap_or_else(|_| d.clone());
                ep.secure = d.display().to_string();
            }
            (None, ep)
        }
        None => {
            let dir = std::fs::canonicalize(&a.data)
                .ok()
                .and_then(|p| p.parent().map(Path::to_path_buf));
            let s = LocalServer::start(
                &crate::fmus::fmu_path("armc_controller"),
                &a.server,
                dir.as_deref(),
            )?;
            let ep = s.proxy_endpoint();
            (Some(s), ep)
        }
    };
    let proxy_dir = tempfile::tempdir().context("a folder for the study's proxy FMU")?;
    let host = fmi2_export::bundle::Platform::host()
        .ok_or_else(|| anyhow!("armc runs its FMUs on x86_64 Linux or Windows only"))?;
    let (proxy, _) = crate::fmus::bundle_proxy(
        &crate::fmus::fmu_path("armc_controller"),
        proxy_dir.path(),
        &endpoint,
        &[host],
    )?;
    let duration = a.duration.min(data.duration());
    if duration <= a.warmup {
        bail!(
            "--duration {duration} s must exceed --warmup {} s",
            a.warmup
        );
    }
    // Progress on stderr: the full study is about 25 closed loops of `duration` each
    // (about 10 minutes with the defaults on this project's 2-core machine).
    let total = 3 + 3 * delays.len() as u64 + if a.realtime { 2 } else { 0 };
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} closed loops, {elapsed} (about {eta} left) {msg}",
        )
        .expect("template"),
    );
    let run = |fmu: &Path, reference: &str, params: Vec<(String, String)>, realtime: bool| {
        let remote = fmu == proxy.as_path();
        let what = params
            .iter()
            .find(|(n, _)| n == "bridge.delay")
            .map_or(String::new(), |(_, d)| format!("delay {d} s"));
        bar.set_message(format!(
            "{} {reference} {what}",
            if remote { "remote" } else { "local" }
        ));
        let r = run_loop_with(
            &plant,
            fmu,
            &data,
            &a.data,
            reference,
            a.warmup,
            duration,
            LoopOptions {
                params,
                realtime,
                report: if remote {
                    COUNTERS.iter().map(|s| s.to_string()).collect()
                } else {
                    Vec::new()
                },
                ..LoopOptions::default()
            },
        );
        bar.inc(1);
        r
    };
    let row =
        |run: &str, delay_ms: f64, compensation: &'static str, result: LoopResult| LatencyRow {
            run: run.into(),
            delay_ms,
            compensation,
            result,
        };
    let mut rows = vec![
        row(
            "local",
            0.0,
            "none",
            run(&ctrl, &a.reference, vec![], false)?,
        ),
        row(
            "local-exact",
            0.0,
            "none",
            run(&ctrl, "exact", vec![], false)?,
        ),
        row(
            "remote-lockstep",
            0.0,
            "none",
            run(&proxy, &a.reference, vec![], false).context("the remote lock-step run")?,
        ),
    ];
    let p = |n: &str, v: String| (format!("bridge.{n}"), v);
    for &d in &delays {
        for comp in ["none", "plan", "predict"] {
            let mut params = vec![
                p("mode", "1".into()),
                p("compensate", ((comp != "none") as i32).to_string()),
                p("delay", format!("{}", d / 1000.0)),
                p("jitter", format!("{}", a.jitter / 1000.0)),
                p("loss", format!("{}", a.loss)),
                p("uplink_loss", format!("{}", a.uplink_loss)),
                p("burst", format!("{}", a.burst)),
                p("seed", format!("{}", a.seed)),
            ];
            if comp == "predict" {
                params.push(("latency".into(), format!("{}", d / 1000.0)));
            }
            let r = run(&proxy, &a.reference, params, false)
                .with_context(|| format!("the remote run at {d} ms"))?;
            rows.push(row("remote-emulated", d, comp, r));
        }
    }
    if a.realtime {
        for comp in ["none", "plan"] {
            let params = vec![
                p("mode", "2".into()),
                p("compensate", ((comp != "none") as i32).to_string()),
            ];
            let r = run(&proxy, &a.reference, params, true).context("the real-time run")?;
            rows.push(row("remote-realtime", f64::NAN, comp, r));
        }
    }
    bar.finish_and_clear();
    if let Some(s) = local_server {
        s.server.stop()?;
    }
    write_outputs(a, &rows)?;
    Ok(rows)
}

fn counter(r: &LatencyRow, name: &str) -> Option<f64> {
    let i = COUNTERS.iter().position(|c| *c == name)?;
    r.result.reported.get(i).copied()
}

/// A run with an RMS over this multiple of the local run's is marked unstable.
const UNSTABLE_RATIO: f64 = 10.0;

fn write_outputs(a: &LatencyArgs, rows: &[LatencyRow]) -> Result<()> {
    use crate::plot::{line_plot, LinePlot, Series};
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let mut csv = String::from(
        "run,delay_ms,compensation,jitter_ms,loss,uplink_loss,rms_mm,max_mm,held,lost,uplink_lost,late,fallback\n",
    );
    for r in rows {
        let (j, l, u) = if r.run == "remote-emulated" {
            (a.jitter, a.loss, a.uplink_loss)
        } else {
            (0.0, 0.0, 0.0)
        };
        let c = |n| counter(r, n).map_or(String::new(), |v| format!("{v}"));
        csv += &format!(
            "{},{},{},{j},{l},{u},{},{},{},{},{},{},{}\n",
            r.run,
            if r.delay_ms.is_nan() {
                String::new()
            } else {
                format!("{}", r.delay_ms)
            },
            r.compensation,
            r.result.rms_mm,
            r.result.max_mm,
            c("bridge.held"),
            c("bridge.lost"),
            c("bridge.uplink_lost"),
            c("bridge.late"),
            c("bridge.fallback")
        );
    }
    crate::report::replace_file(&a.out.join("latency.csv"), |tmp| {
        Ok(std::fs::write(tmp, &csv)?)
    })?;
    // A run whose RMS is ten times the local one's has lost the heart (the loop is
    // unstable at that delay): drawn at its figure on the log axis and crossed out.
    let local = rows[0].result.rms_mm;
    // NaN (a run that produced no figure) counts as unstable too.
    let unstable =
        |r: &LatencyRow| r.result.rms_mm.is_nan() || r.result.rms_mm > UNSTABLE_RATIO * local;
    let sweep = |comp: &str| -> Vec<(f64, f64)> {
        rows.iter()
            .filter(|r| r.run == "remote-emulated" && r.compensation == comp)
            .map(|r| (r.delay_ms, r.result.rms_mm))
            .collect()
    };
    let flagged: Vec<(f64, f64)> = rows
        .iter()
        .filter(|r| r.run == "remote-emulated" && unstable(r))
        .map(|r| (r.delay_ms, r.result.rms_mm))
        .collect();
    let (plain, plan, predict) = (sweep("none"), sweep("plan"), sweep("predict"));
    let (x0, x1) = plain
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let flat = |y: f64| vec![(x0, y), (x1, y)];
    let mut series = vec![
        Series::markers("remote, no compensation", plain),
        Series::markers("remote, plan played by its age", plan),
        Series::markers("remote, controller plans for the delay", predict),
        Series::line("local", flat(local)),
        Series::line("local, exact reference", flat(rows[1].result.rms_mm)),
    ];
    if !flagged.is_empty() {
        series.push(Series::flagged(
            format!("unstable: RMS over {UNSTABLE_RATIO:.0} x local"),
            flagged,
        ));
    }
    line_plot(
        &a.out.join("latency.svg"),
        a.figures.size,
        &LinePlot {
            title: "Controller behind the bridge: RMS error against round-trip delay".into(),
            subtitle: format!(
                "{}, {} s, scored after {} s, reference {}; jitter {} ms, reply loss {}, request loss {}\n\
                 plan played by its age: the proxy applies tau_plan[k] for a plan k mpc_dt old; \
                 plans for the delay: controller latency = delay",
                a.data.display(),
                a.duration,
                a.warmup,
                a.reference,
                a.jitter,
                a.loss,
                a.uplink_loss
            ),
            x_label: "emulated round-trip delay (ms), a marker per measured delay".into(),
            y_label: "RMS end-effector error (mm, log scale)".into(),
            series,
            log_y: true,
        },
    )?;
    Ok(())
}

pub fn print(a: &LatencyArgs, rows: &[LatencyRow]) -> Result<()> {
    if a.json {
        let v: Vec<serde_json::Value> = rows
            .iter()
            .map(|r| {
                let mut o = serde_json::json!({"run": r.run,
                    "delay_ms": if r.delay_ms.is_nan() { serde_json::Value::Null } else { serde_json::json!(r.delay_ms) },
                    "compensation": r.compensation, "rms_mm": r.result.rms_mm,
                    "max_mm": r.result.max_mm, "steps": r.result.steps, "wall_s": r.result.wall_s});
                for c in COUNTERS {
                    if let Some(x) = counter(r, c) {
                        o[c.trim_start_matches("bridge.")] = serde_json::json!(x);
                    }
                }
                o
            })
            .collect();
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({"reference": a.reference,
                "jitter_ms": a.jitter, "loss": a.loss, "uplink_loss": a.uplink_loss, "burst": a.burst, "seed": a.seed, "rows": v}))?
        );
        return Ok(());
    }
    println!(
        "Controller FMU behind the Zenoh bridge ({}; jitter {} ms, loss {}, uplink loss {}, burst {}): end-effector error, mm",
        a.reference, a.jitter, a.loss, a.uplink_loss, a.burst
    );
    println!(
        "{:<16} {:>8} {:>8} {:>9} {:>9} {:>7} {:>6} {:>7} {:>6} {:>8} {:>8}",
        "run",
        "delay ms",
        "comp.",
        "RMS",
        "max",
        "held",
        "lost",
        "up lost",
        "late",
        "fallback",
        "sim/wall"
    );
    for r in rows {
        let c = |n| counter(r, n).map_or("-".to_string(), |v| format!("{v}"));
        println!(
            "{:<16} {:>8} {:>8} {:>9.4} {:>9.4} {:>7} {:>6} {:>7} {:>6} {:>8} {:>8.1}",
            r.run,
            if r.delay_ms.is_nan() {
                "real".to_string()
            } else {
                format!("{}", r.delay_ms)
            },
            r.compensation,
            r.result.rms_mm,
            r.result.max_mm,
            c("bridge.held"),
            c("bridge.lost"),
            c("bridge.uplink_lost"),
            c("bridge.late"),
            c("bridge.fallback"),
            r.result.steps as f64 * 0.0005 / r.result.wall_s
        );
    }
    eprintln!(
        "wrote {}/latency.csv, latency.svg, latency.png",
        a.out.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser as _;

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        latency: LatencyArgs,
    }

    fn row(run: &str, delay_ms: f64, compensation: &'static str, rms_mm: f64) -> LatencyRow {
        LatencyRow {
            run: run.into(),
            delay_ms,
            compensation,
            result: LoopResult {
                reference: "rls-bank".into(),
                rms_mm,
                max_mm: 2.0 * rms_mm,
                steps: 1,
                wall_s: 1.0,
                constrained_steps: 0,
                fallback_steps: 0,
                scored_steps: 1,
                trace: Vec::new(),
                reported: Vec::new(),
            },
        }
    }

    #[test]
    fn the_latency_figure_marks_unstable_runs_at_their_figure_on_a_log_axis() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().to_str().unwrap();
        let a = Cli::parse_from(["latency", "--out", out, "--size", "800x500"]).latency;
        let mut rows = vec![
            row("local", f64::NAN, "none", 0.34),
            row("local-exact", f64::NAN, "none", 0.28),
        ];
        for (d, rms) in [(0.0, 0.34), (10.0, 0.31), (50.0, 441.0)] {
            for c in ["none", "plan", "predict"] {
                rows.push(row(
                    "remote-emulated",
                    d,
                    c,
                    if c == "none" { rms } else { 0.5 },
                ));
            }
        }
        write_outputs(&a, &rows).unwrap();
        let svg = std::fs::read_to_string(dir.path().join("latency.svg")).unwrap();
        assert!(
            svg.contains("unstable: RMS over 10 x local"),
            "the legend names the flag"
        );
        assert!(svg.contains("log scale") && !svg.contains("clipped"));
        // The log axis reaches the 441 mm run's decade, with a tick at 1000.
        let labels: Vec<&str> = svg
            .split("</text>")
            .filter_map(|t| t.rsplit('>').next())
            .map(str::trim)
            .collect();
        assert!(labels.contains(&"1000"), "no tick at 1000: {labels:?}");
        let png = std::fs::read(dir.path().join("latency.png")).unwrap();
        assert_eq!(u32::from_be_bytes(png[16..20].try_into().unwrap()), 800);
        assert_eq!(u32::from_be_bytes(png[20..24].try_into().unwrap()), 500);
    }
}
