//! `armc latency`: the closed loop with the controller behind the bridge, swept over an
//! emulated link's delay.

use super::args::LatencyArgs;
use super::serve::LocalServer;
use super::table::{write_outputs, LatencyRow, COUNTERS};
use crate::proxy_fmu::ProxyEndpoint;
use crate::simulate::{run_loop_with, LoopOptions, LoopResult};
use anyhow::{anyhow, bail, Context as _, Result};
use std::path::{Path, PathBuf};

pub fn latency(a: &LatencyArgs) -> Result<Vec<LatencyRow>> {
    // Every setting before any run (a --delays 201 ran every local loop first and was
    // refused at the first remote one).
    let f = fmi2_export::variable::format_real;
    if let Some(j) = a.jobs {
        if !(1..=256).contains(&j) {
            bail!("--jobs {j}: must be in [1, 256]");
        }
    }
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
    // Progress on stderr: the study is 3 + 3 per delay closed loops of `duration`
    // each (and two in real time), a few minutes in all.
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
    // Every run but the real-time ones is a job; they go on all cores at once (each its
    // own FMU instances, the remote ones their own server-side instance), the figures
    // those of one run after another.
    struct Job {
        run: &'static str,
        delay_ms: f64,
        compensation: &'static str,
        fmu: PathBuf,
        reference: String,
        params: Vec<(String, String)>,
        what: String,
    }
    let job = |run, delay_ms, compensation, fmu: &Path, reference: &str, params, what: &str| Job {
        run,
        delay_ms,
        compensation,
        fmu: fmu.to_path_buf(),
        reference: reference.to_string(),
        params,
        what: what.to_string(),
    };
    let mut jobs = vec![
        job(
            "local",
            0.0,
            "none",
            &ctrl,
            &a.reference,
            vec![],
            "the local run",
        ),
        job(
            "local-exact",
            0.0,
            "none",
            &ctrl,
            "exact",
            vec![],
            "the local exact run",
        ),
        job(
            "remote-lockstep",
            0.0,
            "none",
            &proxy,
            &a.reference,
            vec![],
            "the remote lock-step run",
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
            let what = format!("the remote run at {d} ms");
            jobs.push(job(
                "remote-emulated",
                d,
                comp,
                &proxy,
                &a.reference,
                params,
                &what,
            ));
        }
    }
    let results = crate::simulate::parallel::map(&jobs, a.jobs(), |j| {
        run(&j.fmu, &j.reference, j.params.clone(), false).context(j.what.clone())
    })?;
    let mut rows: Vec<LatencyRow> = jobs
        .iter()
        .zip(results)
        .map(|(j, r)| row(j.run, j.delay_ms, j.compensation, r))
        .collect();
    if a.realtime {
        // Paced against the wall clock: one at a time, after the others.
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
