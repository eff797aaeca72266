//! `armc figure N`: the paper's Figures 1, 5, 6 and 7 on a record, as a table
//! (terminal, CSV, JSON) and an SVG plot in `--out`.

use crate::plot::{line_plot, LinePlot, Series};
use crate::predict::{evaluate_kind, DetectArgs, FilterArgs, RecordArgs};
use crate::report::Table;
use anyhow::{bail, Context as _, Result};
use indicatif::{ProgressBar, ProgressStyle};
use plotters::style::RGBColor;
use predictor::eval::{Evaluation, Mode};
use predictor::heart::HeartData;
use predictor::multirate::Multirate;
use predictor::predict::{Kind, Shape};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

#[derive(clap::Args, Debug)]
// The paper's figures name their own dense orders and are on line or batch: the
// shared --history, --order and --split would act on nothing, so they are not listed
// (and are refused with that reason if given).
#[command(
    mut_arg("history", |a| a.hide(true)),
    mut_arg("order", |a| a.hide(true)),
    mut_arg("split", |a| a.hide(true))
)]
pub struct FigureArgs {
    /// Which figure: 1 (horizons over the data), 5 (error against complexity),
    /// 6 (error against lead time), 7 (error against downsampling factor)
    pub figure: u32,
    #[command(flatten)]
    pub filter: FilterArgs,
    #[command(flatten)]
    pub record: RecordArgs,
    /// Lead time of Figures 5 and 7, ms (default: 7 samples at 133 Hz)
    #[arg(long, default_value_t = 52.5)]
    pub lead_ms: f64,
    /// Output folder for figN.csv, figN.json, figN.svg and figN.png
    #[arg(long, default_value = "out/figures")]
    pub out: PathBuf,
    #[command(flatten)]
    pub figures: crate::plot::FigureArgs,
}

/// One evaluation to run.
struct Job {
    kind: Kind,
    order: usize,
    factor: usize,
    mode: Mode,
}

/// Run the jobs on every core with a progress bar; results in job order.
fn run_all(
    a: &FigureArgs,
    data: &HeartData,
    jobs: &[Job],
    leads: &(dyn Fn(&Job) -> Vec<f64> + Sync),
) -> Result<Vec<Evaluation>> {
    let bar = ProgressBar::new(jobs.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} evaluations {elapsed}")
            .expect("template"),
    );
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<Evaluation>>>> =
        Mutex::new((0..jobs.len()).map(|_| None).collect());
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .min(jobs.len().max(1));
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(j) = jobs.get(i) else { break };
                let r = evaluate_kind(
                    &a.filter,
                    &DetectArgs::default(),
                    &a.record,
                    None,
                    data,
                    j.kind,
                    Some(Shape::dense(j.order)),
                    j.factor,
                    &leads(j),
                    j.mode,
                    false,
                );
                results.lock().expect("no poisoned lock")[i] = Some(r);
                bar.inc(1);
            });
        }
    });
    bar.finish_and_clear();
    results
        .into_inner()
        .expect("no poisoned lock")
        .into_iter()
        .map(|r| r.expect("every job ran"))
        .collect()
}

fn save(out: &Path, n: u32, t: &Table, plot: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    std::fs::create_dir_all(out)
        .with_context(|| format!("--out {}: cannot make the folder", out.display()))?;
    t.write_csv(&out.join(format!("fig{n}.csv")))?;
    t.write_json(&out.join(format!("fig{n}.json")))?;
    let svg = out.join(format!("fig{n}.svg"));
    plot(&svg)?;
    print!("{}", t.to_text());
    println!("wrote {}/fig{n}.csv, .json, .svg, .png", out.display());
    Ok(())
}

fn series(t: &Table, x: &str, y: &str, name: &str) -> Series {
    Series::line(name, t.column(x).into_iter().zip(t.column(y)).collect())
}

/// What a figure ran on, for its subtitle: the record, its rate and the predictors'.
fn source(a: &FigureArgs, data: &HeartData, factor: Option<usize>) -> String {
    let fs = data.sample_rate;
    let rec = a.record.data[0].display();
    match factor {
        Some(d) => format!(
            "{rec}, {fs:.0} Hz; predictors at {:.1} Hz (D = {d})",
            fs / d as f64
        ),
        None => format!("{rec}, {fs:.0} Hz"),
    }
}

/// The figure's plot, written at `--size`.
fn plot(a: &FigureArgs, svg: &Path, p: LinePlot) -> Result<()> {
    line_plot(svg, a.figures.size, &p)
}

/// Figure 5: error at a fixed lead time and one step ahead against complexity
/// (correlated order x 3 = independent order), both fits.
fn figure5(a: &FigureArgs, data: &HeartData) -> Result<()> {
    let c = &a.filter;
    let low = data.sample_rate / c.factor_for(data.sample_rate) as f64;
    let (lead, one) = (a.lead_ms * 1e-3, 1.0 / low);
    let complexities: Vec<usize> = (1..=25).map(|k| 3 * k).collect();
    let mut jobs = Vec::new();
    for &cx in &complexities {
        for mode in [Mode::Batch, Mode::Online] {
            jobs.push(Job {
                kind: Kind::RlsCorrelated,
                order: cx / 3,
                factor: c.factor_for(data.sample_rate),
                mode,
            });
            jobs.push(Job {
                kind: Kind::RlsIndependent,
                order: cx,
                factor: c.factor_for(data.sample_rate),
                mode,
            });
        }
    }
    let r = run_all(a, data, &jobs, &|_| vec![one, lead])?;
    let mut t = Table::new(
        &format!(
            "Figure 5: RMS error (mm) against complexity, lead {:.1} ms and one step ({:.1} ms), D = {}",
            a.lead_ms,
            one * 1e3,
            c.factor_for(data.sample_rate)
        ),
        &[
            "complexity",
            "corr_batch",
            "indep_batch",
            "corr_batch_1step",
            "indep_batch_1step",
            "corr_online",
            "indep_online",
        ],
    );
    for (i, &cx) in complexities.iter().enumerate() {
        let q = &r[4 * i..4 * i + 4]; // corr batch, indep batch, corr online, indep online
        t.rows.push(vec![
            cx as f64,
            q[0].errors[1].rms,
            q[1].errors[1].rms,
            q[0].errors[0].rms,
            q[1].errors[0].rms,
            q[2].errors[1].rms,
            q[3].errors[1].rms,
        ]);
    }
    let d = c.factor_for(data.sample_rate);
    save(&a.out, 5, &t, |p| {
        plot(a, p, LinePlot {
            title: format!("Figure 5: error at {:.1} ms against complexity", a.lead_ms),
            subtitle: format!(
                "{}\ncomplexity: coefficients per coordinate (correlated VAR: 3 x its order, independent: its order)",
                source(a, data, Some(d))
            ),
            x_label: "complexity (coefficients per coordinate)".into(),
            y_label: "RMS error norm (mm)".into(),
            series: vec![
                series(&t, "complexity", "corr_batch", "correlated, batch LS"),
                series(&t, "complexity", "indep_batch", "independent, batch LS"),
                series(&t, "complexity", "corr_online", "correlated, on-line RLS"),
                series(&t, "complexity", "indep_online", "independent, on-line RLS"),
                series(&t, "complexity", "corr_batch_1step", "correlated, one step"),
                series(
                    &t,
                    "complexity",
                    "indep_batch_1step",
                    "independent, one step",
                ),
            ],
            log_y: false,
        })
    })
}

/// Figure 6: error against lead time for several complexities (correlated).
fn figure6(a: &FigureArgs, data: &HeartData) -> Result<()> {
    let c = &a.filter;
    let low = data.sample_rate / c.factor_for(data.sample_rate) as f64;
    let leads: Vec<f64> = (1..=20).map(|k| k as f64 / low).collect();
    let orders = [2usize, 5, 10, 15, 25];
    let mut jobs = Vec::new();
    for &o in &orders {
        jobs.push(Job {
            kind: Kind::RlsCorrelated,
            order: o,
            factor: c.factor_for(data.sample_rate),
            mode: a.record.mode(),
        });
    }
    let r = run_all(a, data, &jobs, &|_| leads.clone())?;
    let mut cols = vec!["lead_ms".to_string()];
    cols.extend(orders.iter().map(|o| format!("complexity_{}", 3 * o)));
    let colrefs: Vec<&str> = cols.iter().map(|s| s.as_str()).collect();
    let mut t = Table::new(
        &format!(
            "Figure 6: RMS error (mm) of the correlated predictor against lead time, D = {}, {} fit",
            c.factor_for(data.sample_rate),
            a.record.mode().name()
        ),
        &colrefs,
    );
    for (i, l) in leads.iter().enumerate() {
        let mut row = vec![l * 1e3];
        row.extend(r.iter().map(|e| e.errors[i].rms));
        t.rows.push(row);
    }
    let d = c.factor_for(data.sample_rate);
    save(&a.out, 6, &t, |p| {
        let s: Vec<Series> = cols[1..]
            .iter()
            .zip(&orders)
            .map(|(c, o)| {
                series(
                    &t,
                    "lead_ms",
                    c,
                    &format!("order {o} (complexity {})", 3 * o),
                )
            })
            .collect();
        plot(
            a,
            p,
            LinePlot {
                title: "Figure 6: error against lead time, correlated RLS".into(),
                subtitle: format!(
                    "{}, {} fit\ncomplexity: coefficients per coordinate, 3 x the order",
                    source(a, data, Some(d)),
                    a.record.mode().name()
                ),
                x_label: "lead time (ms)".into(),
                y_label: "RMS error norm (mm)".into(),
                series: s,
                log_y: false,
            },
        )
    })
}

/// Figure 7: error at a fixed lead time against the downsampling factor.
fn figure7(a: &FigureArgs, data: &HeartData) -> Result<()> {
    let lead = a.lead_ms * 1e-3;
    let factors: Vec<usize> = (1..=40).collect();
    let mut jobs = Vec::new();
    for &d in &factors {
        for mode in [Mode::Batch, Mode::Online] {
            jobs.push(Job {
                kind: Kind::RlsCorrelated,
                order: 25,
                factor: d,
                mode,
            });
        }
    }
    let r = run_all(a, data, &jobs, &|_| vec![lead])?;
    let mut t = Table::new(
        &format!(
            "Figure 7: RMS error (mm) at {:.1} ms against downsampling factor, correlated order 25",
            a.lead_ms
        ),
        &["factor", "rate_hz", "batch", "online"],
    );
    for (i, &d) in factors.iter().enumerate() {
        t.rows.push(vec![
            d as f64,
            data.sample_rate / d as f64,
            r[2 * i].errors[0].rms,
            r[2 * i + 1].errors[0].rms,
        ]);
    }
    save(&a.out, 7, &t, |p| {
        plot(
            a,
            p,
            LinePlot {
                title: format!(
                    "Figure 7: error at {:.1} ms against the downsampling factor",
                    a.lead_ms
                ),
                subtitle: format!(
                    "{}; correlated VAR of order 25 at {:.0} Hz / D",
                    source(a, data, None),
                    data.sample_rate
                ),
                x_label: format!("downsampling factor D ({:.0} Hz / D)", data.sample_rate),
                y_label: "RMS error norm (mm)".into(),
                series: vec![
                    series(&t, "factor", "batch", "batch least squares"),
                    series(&t, "factor", "online", "on-line RLS"),
                ],
                log_y: false,
            },
        )
    })
}

/// Figure 1: a stretch of the y axis with the horizon predicted at a few instants.
fn figure1(a: &FigureArgs, data: &HeartData) -> Result<()> {
    let c = &a.filter;
    let fs = data.sample_rate;
    let (t0, t1) = (20.0, 22.0);
    if data.t[data.len() - 1] < t1 {
        bail!(
            "Figure 1 shows t = {t0} to {t1} s: {} ends at {:.3} s",
            a.record.data[0].display(),
            data.t[data.len() - 1]
        );
    }
    let order = 12;
    let low = fs / c.factor_for(data.sample_rate) as f64;
    let settings = c.settings(Mode::Online, low)?;
    let p = Kind::RlsCorrelated.build(
        order,
        settings,
        c.form(),
        DetectArgs::default().adaptation(low),
        None,
        low,
    );
    let mut m = Multirate::new(
        Box::new(p) as Box<dyn predictor::predict::Predictor>,
        fs,
        &c.multirate(c.factor_for(data.sample_rate))?,
    );
    let horizon: Vec<f64> = (0..=40).map(|k| k as f64 * 0.0025).collect(); // 0 to 100 ms
    let mut out = vec![[0.0; 3]; horizon.len()];
    let mut t = Table::new(
        "Figure 1: y (mm) of the record and of horizons predicted every 0.25 s (correlated, order 12)",
        &["t", "y", "instant", "y_predicted"],
    );
    let mut lines =
        vec![Series::points("the record (y)", Vec::new()).coloured(RGBColor(150, 150, 150))];
    let mut next_instant = t0;
    for i in 0..data.len() {
        let ti = data.t[i];
        let fresh = m.observe(ti, data.p[i]);
        if (t0..=t1).contains(&ti) {
            if i % 10 == 0 && data.p[i][1].is_finite() {
                t.rows.push(vec![ti, data.p[i][1], f64::NAN, f64::NAN]);
                lines[0].points.push((ti, data.p[i][1]));
            }
            if fresh && ti >= next_instant {
                next_instant += 0.25;
                if !m.horizon_at(&horizon, &mut out) {
                    continue;
                }
                let pts: Vec<(f64, f64)> = horizon
                    .iter()
                    .zip(&out)
                    .map(|(l, o)| (ti + l, o[1]))
                    .collect();
                for &(tp, yp) in &pts {
                    t.rows.push(vec![tp, f64::NAN, ti, yp]);
                }
                let first = lines.len() == 1;
                let h = Series::line("predicted horizon, 0 to 100 ms ahead", pts)
                    .coloured(RGBColor(213, 94, 0));
                lines.push(if first { h } else { h.unlisted() });
            }
        }
        if ti > t1 {
            break;
        }
    }
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("--out {}: cannot make the folder", a.out.display()))?;
    t.write_csv(&a.out.join("fig1.csv"))?;
    t.write_json(&a.out.join("fig1.json"))?;
    let n_horizons = lines.len() - 1;
    plot(
        a,
        &a.out.join("fig1.svg"),
        LinePlot {
            title: "Figure 1: heart motion (y) and predicted horizons of 100 ms".into(),
            subtitle: format!(
                "{}; correlated VAR of order 12, a horizon every 0.25 s",
                source(a, data, Some(c.factor_for(fs)))
            ),
            x_label: "t (s)".into(),
            y_label: "y (mm)".into(),
            series: lines,
            log_y: false,
        },
    )?;
    println!(
        "Figure 1: {n_horizons} horizons over {t0} to {t1} s; wrote {}/fig1.csv, .json, .svg, .png",
        a.out.display()
    );
    Ok(())
}

/// A lead time in (0, 1000] ms (1e9 ms spun without end; NaN printed NaN tables).
pub fn check_lead_ms(ms: f64) -> Result<()> {
    if !(ms.is_finite() && ms > 0.0 && ms <= 1000.0) {
        anyhow::bail!(
            "--lead-ms {}: must be in (0, 1000] ms",
            fmi2_export::variable::format_real(ms)
        );
    }
    Ok(())
}

pub fn run(a: &FigureArgs, m: &clap::ArgMatches) -> Result<()> {
    use crate::predict::refuse_given;
    check_lead_ms(a.lead_ms)?;
    if let Some(d) = a.filter.factor {
        a.filter.multirate(d)?;
    }
    refuse_given(
        m,
        &["order", "history"],
        "the paper's figures use its dense orders (each figure names its own)",
    )?;
    refuse_given(
        m,
        &["split"],
        "the paper's figures are on line or batch, no train/test split",
    )?;
    match a.figure {
        1 => refuse_given(
            m,
            &["batch", "warmup", "lead_ms"],
            "Figure 1 draws on-line horizons of 0 to 100 ms, no statistics",
        )?,
        5 => refuse_given(m, &["batch"], "Figure 5 shows both fits, batch and on-line")?,
        6 => refuse_given(m, &["lead_ms"], "Figure 6 sweeps the lead time")?,
        7 => {
            refuse_given(m, &["batch"], "Figure 7 shows both fits, batch and on-line")?;
            refuse_given(m, &["factor"], "Figure 7 sweeps the factor from 1 to 40")?;
        }
        _ => {}
    }
    let data = a.record.load()?;
    match a.figure {
        1 => figure1(a, &data),
        5 => figure5(a, &data),
        6 => figure6(a, &data),
        7 => figure7(a, &data),
        n => bail!("no figure {n}: the paper's evaluated figures are 1, 5, 6 and 7"),
    }
}
