//! The studies beside Table I on one record: the closed-loop factor sweep, a sweep of
//! any controller parameter, and the paper's Figure 8.

use super::{run_loop_with, LoopOptions, SimulateArgs};
use anyhow::{anyhow, bail, Context as _, Result};
use predictor::heart::HeartData;
use std::path::Path;

/// Where a sweep's table goes: stdout, unless stdout carries `--json`.
fn print_sweep(a: &SimulateArgs, text: &str) {
    if a.json {
        eprint!("{text}");
    } else {
        print!("{text}");
    }
}

/// Every reference against one controller parameter: `NAME=v1,v2,...` (e.g. how much
/// prediction buys as the loop gets slower, `effort=1e-11,1e-9,1e-8,4.5e-8,1e-7`).
#[allow(clippy::too_many_arguments)]
pub(super) fn sweep_param(
    a: &SimulateArgs,
    plant: &Path,
    ctrl: &Path,
    data: &HeartData,
    duration: f64,
    spec: &str,
    refs: &[&str],
    params: &[(String, String)],
) -> Result<()> {
    use crate::plot::{line_plot, LinePlot, Series};
    use crate::report::Table;
    let (name, list) = spec
        .split_once('=')
        .ok_or_else(|| anyhow!("--sweep-param {spec:?}: expected NAME=v1,v2,..."))?;
    let name = name.trim();
    let values: Vec<(String, f64)> = list
        .split(',')
        .map(|v| {
            let v = v.trim();
            v.parse::<f64>()
                .map(|x| (v.to_string(), x))
                .map_err(|_| anyhow!("--sweep-param {name}: {v:?} is not a number"))
        })
        .collect::<Result<_>>()?;
    let mut cols = vec![name.to_string()];
    cols.extend(refs.iter().map(|r| format!("{r}_rms_mm")));
    let colrefs: Vec<&str> = cols.iter().map(String::as_str).collect();
    let mut t = Table::new(
        &format!("Closed loop: RMS end-effector error (mm) against {name}"),
        &colrefs,
    );
    let jobs: Vec<(&String, &str)> = values
        .iter()
        .flat_map(|(text, _)| refs.iter().map(move |r| (text, *r)))
        .collect();
    let rms = super::parallel::map(&jobs, a.jobs(), |(text, r)| {
        let mut p = params.to_vec();
        p.retain(|(n, _)| n != name);
        p.push((name.to_string(), (*text).clone()));
        let opt = LoopOptions {
            params: p,
            ..LoopOptions::default()
        };
        Ok(run_loop_with(plant, ctrl, data, &a.data, r, a.warmup, duration, opt)?.rms_mm)
    })?;
    for ((_, x), per) in values.iter().zip(rms.chunks(refs.len())) {
        let mut row = vec![*x];
        row.extend_from_slice(per);
        t.rows.push(row);
    }
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("--out {}: cannot make the folder", a.out.display()))?;
    let stem = format!("closed_loop_{name}");
    t.write_csv(&a.out.join(format!("{stem}.csv")))?;
    let log = values.iter().all(|v| v.1 > 0.0) && {
        let (lo, hi) = values
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), v| (l.min(v.1), h.max(v.1)));
        hi / lo > 100.0
    };
    let xs: Vec<f64> = values
        .iter()
        .map(|v| if log { v.1.log10() } else { v.1 })
        .collect();
    let series: Vec<Series> = refs
        .iter()
        .enumerate()
        .map(|(i, r)| {
            Series::markers(
                *r,
                xs.iter()
                    .zip(t.column(&cols[i + 1]))
                    .map(|(x, y)| (*x, y))
                    .collect(),
            )
        })
        .collect();
    line_plot(
        &a.out.join(format!("{stem}.svg")),
        a.figures.size,
        &LinePlot {
            title: format!("Closed loop: RMS error against the controller's {name}"),
            subtitle: format!(
                "{}, 2 kHz loop, {duration:.0} s, scored after {} s; a marker per run",
                a.data.display(),
                a.warmup
            ),
            x_label: if log {
                format!("log10 {name}")
            } else {
                name.to_string()
            },
            y_label: "RMS end-effector error (mm)".into(),
            series,
            log_y: false,
        },
    )?;
    print_sweep(a, &t.to_text());
    eprintln!(
        "wrote {}/{stem}.csv, {stem}.svg, {stem}.png",
        a.out.display()
    );
    Ok(())
}

/// The closed-loop downsampling sweep (the paper's Figure 7 is measured in closed loop).
pub(super) fn sweep(
    a: &SimulateArgs,
    plant: &Path,
    ctrl: &Path,
    data: &HeartData,
    duration: f64,
    list: &str,
    params: &[(String, String)],
) -> Result<()> {
    use crate::plot::{line_plot, LinePlot, Series};
    use crate::report::Table;
    let factors: Vec<i32> = list
        .split(',')
        .map(|f| {
            f.trim()
                .parse::<i32>()
                .with_context(|| format!("--sweep-factor: {f:?}"))
        })
        .collect::<Result<_>>()?;
    let mut t = Table::new(
        "Closed loop: RMS end-effector error (mm) against the predictor's downsampling factor (rls-correlated, its history in seconds at every rate)",
        &["factor", "rate_hz", "rms_mm", "max_mm"],
    );
    let limit = predictor::limits::FACTOR;
    if let Some(f) = factors
        .iter()
        .find(|&&f| !(f >= 1 && limit.contains(f as usize)))
    {
        bail!("--sweep-factor {f}: must be in {}", limit.text());
    }
    let runs = super::parallel::map(&factors, a.jobs(), |&f| {
        let opt = LoopOptions {
            factor: Some(f),
            params: params.to_vec(),
            ..LoopOptions::default()
        };
        run_loop_with(
            plant,
            ctrl,
            data,
            &a.data,
            "rls-correlated",
            a.warmup,
            duration,
            opt,
        )
    })?;
    for (f, r) in factors.iter().zip(&runs) {
        t.rows.push(vec![
            *f as f64,
            data.sample_rate / *f as f64,
            r.rms_mm,
            r.max_mm,
        ]);
    }
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("--out {}: cannot make the folder", a.out.display()))?;
    t.write_csv(&a.out.join("closed_loop_factor.csv"))?;
    t.write_json(&a.out.join("closed_loop_factor.json"))?;
    let pts = t
        .column("factor")
        .into_iter()
        .zip(t.column("rms_mm"))
        .collect();
    line_plot(
        &a.out.join("closed_loop_factor.svg"),
        a.figures.size,
        &LinePlot {
            title: "Closed loop: RMS error against the predictor's downsampling factor".into(),
            subtitle: format!(
                "{}, 2 kHz loop, {duration:.0} s, scored after {} s; rls-correlated at 2 kHz / D",
                a.data.display(),
                a.warmup
            ),
            x_label: "downsampling factor D (predictor at 2 kHz / D)".into(),
            y_label: "RMS end-effector error (mm)".into(),
            series: vec![Series::markers("rls-correlated", pts)],
            log_y: false,
        },
    )?;
    print_sweep(a, &t.to_text());
    Ok(())
}

/// The window Figure 8 shows, s (the paper's).
pub(super) const FIG8_START: f64 = 20.0;
pub(super) const FIG8_END: f64 = 25.0;

/// Figure 8: error magnitude over time with the POI's x superimposed, for the exact
/// reference and `predictor` (the first predictor of `--reference`).
#[allow(clippy::too_many_arguments)]
pub(super) fn figure8(
    a: &SimulateArgs,
    plant: &Path,
    ctrl: &Path,
    data: &HeartData,
    duration: f64,
    predictor: &str,
    params: &[(String, String)],
) -> Result<()> {
    use crate::plot::{line_plot, LinePlot, Series};
    use crate::report::Table;
    let opt = LoopOptions {
        trace: true,
        params: params.to_vec(),
        ..LoopOptions::default()
    };
    let mut t = Table::new(
        &format!(
            "Figure 8: error magnitude (mm) over time and the POI's x (mm), exact and {predictor}"
        ),
        &["t", "error_exact", "error_predictor", "poi_x"],
    );
    let run = |reference: &str| {
        run_loop_with(
            plant,
            ctrl,
            data,
            &a.data,
            reference,
            a.warmup,
            duration,
            opt.clone(),
        )
    };
    let mut both = super::parallel::map(&["exact", predictor], a.jobs(), |r| run(r))?;
    let (pr, ex) = (both.pop().expect("two runs"), both.pop().expect("two runs"));
    let (t0, t1) = (FIG8_START, FIG8_END);
    let mut s = [Vec::new(), Vec::new(), Vec::new()];
    let scored = |r: &&super::TraceRow| r.scored;
    for (e, r) in ex
        .trace
        .iter()
        .filter(scored)
        .zip(pr.trace.iter().filter(scored))
        .step_by(4)
    {
        if (t0..t1).contains(&e.t) {
            t.rows.push(vec![e.t, e.error, r.error, e.target[0]]);
            s[0].push((e.t, e.error));
            s[1].push((e.t, r.error));
            s[2].push((e.t, e.target[0]));
        }
    }
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("--out {}: cannot make the folder", a.out.display()))?;
    t.write_csv(&a.out.join("fig8.csv"))?;
    let [se, sr, sx] = s;
    line_plot(
        &a.out.join("fig8.svg"),
        a.figures.size,
        &LinePlot {
            title: "Figure 8: end-effector error magnitude and the POI's x".into(),
            subtitle: format!(
                "{}, 2 kHz loop, t = {t0} to {t1} s; the exact future and {predictor} as reference",
                a.data.display()
            ),
            x_label: "t (s)".into(),
            y_label: "mm".into(),
            series: vec![
                Series::line("POI x", sx),
                Series::line(format!("|error|, {predictor}"), sr),
                Series::line("|error|, exact reference", se),
            ],
            log_y: false,
        },
    )?;
    eprintln!("wrote {}/fig8.csv, fig8.svg, fig8.png", a.out.display());
    Ok(())
}
