//! `armc adapt`: how long each predictor takes to recover after the heart changes (a
//! heart-rate step, premature beats), and whether change detection shortens it.
//!
//! Two scenario records are generated from the default settings (seed 1): a step from
//! 120 to 90 bpm at 30 s, and premature beats with probability 0.05. For each
//! predictor the error norm at the lead time is traced at every decimated instant and
//! smoothed by a rolling RMS; the tables give the level before and after, the peak,
//! and the time until the rolling RMS settles within 20% of the level after.

use crate::plot::{line_plot, LinePlot, Series};
use crate::predict::{DetectArgs, FilterArgs};
use crate::report::Table;
use anyhow::{Context as _, Result};
use predictor::eval::error_trace;
use predictor::heart::generate::{generate, HeartParams, RateChange};
use predictor::predict::Kind;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct AdaptArgs {
    #[command(flatten)]
    pub filter: FilterArgs,
    #[command(flatten)]
    pub detect: DetectArgs,
    /// Lead time, ms
    #[arg(long, default_value_t = 52.5)]
    pub lead_ms: f64,
    /// Output folder for adapt_*.csv/.json/.svg/.png
    #[arg(long, default_value = "out/figures")]
    pub out: PathBuf,
    #[command(flatten)]
    pub figures: crate::plot::FigureArgs,
}

/// Every predictor, in the order of the tables.
const KINDS: [Kind; 11] = Kind::ALL;

/// RMS of the values with t in [a, b).
fn rms_between(tr: &[(f64, f64)], a: f64, b: f64) -> f64 {
    let v: Vec<f64> = tr
        .iter()
        .filter(|(t, _)| *t >= a && *t < b)
        .map(|p| p.1)
        .collect();
    (v.iter().map(|e| e * e).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

/// Rolling RMS over `w` seconds, centred on each sample's window end.
fn rolling(tr: &[(f64, f64)], w: f64) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(tr.len());
    let (mut j, mut acc) = (0, 0.0);
    for (i, &(t, e)) in tr.iter().enumerate() {
        acc += e * e;
        while tr[j].0 < t - w {
            acc -= tr[j].1 * tr[j].1;
            j += 1;
        }
        out.push((t, (acc.max(0.0) / (i - j + 1) as f64).sqrt()));
    }
    out
}

/// Seconds from `at` until the rolling RMS, past its peak in [at, until), first falls
/// back below `limit` (0 if it never rose above; `until - at` if it never came back).
fn settle(roll: &[(f64, f64)], at: f64, until: f64, limit: f64) -> f64 {
    let span: Vec<&(f64, f64)> = roll
        .iter()
        .filter(|(t, _)| *t >= at && *t < until)
        .collect();
    let Some(peak) = span
        .iter()
        .enumerate()
        .max_by(|a, b| a.1 .1.total_cmp(&b.1 .1))
        .map(|(i, _)| i)
    else {
        return 0.0;
    };
    if span[peak].1 <= limit {
        return 0.0;
    }
    span[peak..]
        .iter()
        .find(|p| p.1 <= limit)
        .map_or(until - at, |p| p.0 - at)
}

/// Two records made here (a heart-rate step, premature beats), predictors on line.
pub fn run(a: &AdaptArgs) -> Result<()> {
    let c = &a.filter;
    crate::figures::check_lead_ms(a.lead_ms)?;
    c.multirate(c.factor_for(2000.0))?;
    a.detect.validate()?;
    let form = c.form();
    let lead = a.lead_ms * 1e-3;
    let ms = c.multirate(c.factor_for(2000.0))?;
    let low = 2000.0 / c.factor_for(2000.0) as f64;
    let settings = c.settings(predictor::eval::Mode::Online, low)?;
    let shape = c.shape(low)?;
    let make = |k: Kind| {
        move |rate: f64| {
            Box::new(k.build(shape, settings, form, a.detect.adaptation(rate), None, rate))
                as Box<dyn predictor::predict::Predictor>
        }
    };
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("--out {}: cannot make the folder", a.out.display()))?;

    // Heart-rate step.
    let step_at = 30.0;
    let step = generate(&HeartParams {
        rate_changes: vec![RateChange::Step {
            at: step_at,
            bpm: 90.0,
        }],
        ..HeartParams::default()
    })
    .map_err(anyhow::Error::msg)?;
    let mut t1 = Table::new(
        &format!(
            "Recovery after a 120 -> 90 bpm step at {step_at} s: error norm at {} ms, rolling 1 s RMS (mm), D = {}",
            a.lead_ms, c.factor_for(2000.0)
        ),
        &["predictor", "before", "after", "peak", "recovery_s"],
    );
    let mut names = Vec::new();
    let mut plot = Vec::new();
    for (i, k) in KINDS.iter().enumerate() {
        let tr = error_trace(&step.data, &make(*k), &ms, lead);
        let roll = rolling(&tr, 1.0);
        let before = rms_between(&tr, 20.0, step_at);
        let after = rms_between(&tr, 50.0, 60.0);
        let peak = roll
            .iter()
            .filter(|(t, _)| (step_at..step_at + 10.0).contains(t))
            .map(|p| p.1)
            .fold(0.0, f64::max);
        let rec = settle(&roll, step_at, 50.0, 1.2 * after);
        t1.rows.push(vec![i as f64, before, after, peak, rec]);
        names.push(k.name());
        plot.push(Series::line(
            k.name(),
            roll.into_iter()
                .filter(|(t, _)| (20.0..45.0).contains(t))
                .collect(),
        ));
    }
    let text = t1.to_text();
    let text = relabel(&text, &names);
    print!("{text}");
    t1.write_csv(&a.out.join("adapt_step.csv"))?;
    t1.write_json(&a.out.join("adapt_step.json"))?;
    line_plot(
        &a.out.join("adapt_step.svg"),
        a.figures.size,
        &LinePlot {
            title: "Rolling 1 s RMS error around a 120 -> 90 bpm step at 30 s".into(),
            subtitle: format!(
                "generated record (seed 1, 2 kHz), every predictor at its defaults, lead {} ms",
                a.lead_ms
            ),
            x_label: "t (s)".into(),
            y_label: format!("RMS error norm at {} ms (mm)", a.lead_ms),
            series: plot,
            log_y: false,
        },
    )?;

    // Premature beats.
    let arr = generate(&HeartParams {
        arrhythmia_probability: 0.05,
        ..HeartParams::default()
    })
    .map_err(anyhow::Error::msg)?;
    let events: Vec<f64> = arr
        .beats
        .iter()
        .zip(&arr.premature)
        .filter(|(t, p)| **p && **t > 8.0 && **t < 57.0)
        .map(|(t, _)| *t)
        .collect();
    let mut t2 = Table::new(
        &format!(
            "Premature beats ({} in 8 to 57 s): error norm at {} ms (mm), rolling 0.25 s RMS",
            events.len(),
            a.lead_ms
        ),
        &["predictor", "baseline", "within_2s", "peak", "recovery_s"],
    );
    for (i, k) in KINDS.iter().enumerate() {
        let tr = error_trace(&arr.data, &make(*k), &ms, lead);
        let roll = rolling(&tr, 0.25);
        let quiet: Vec<(f64, f64)> = tr
            .iter()
            .copied()
            .filter(|(t, _)| *t > 8.0 && events.iter().all(|b| *t < b - 0.1 || *t > b + 2.0))
            .collect();
        let base = rms_between(&quiet, 0.0, 1e9);
        let mut within = 0.0;
        let mut peak: f64 = 0.0;
        let mut rec = 0.0;
        for &b in &events {
            within += rms_between(&tr, b, b + 2.0).powi(2);
            peak = peak.max(
                roll.iter()
                    .filter(|(t, _)| (b..b + 2.0).contains(t))
                    .map(|p| p.1)
                    .fold(0.0, f64::max),
            );
            rec += settle(&roll, b, b + 2.0, 1.2 * base);
        }
        let n = events.len().max(1) as f64;
        t2.rows
            .push(vec![i as f64, base, (within / n).sqrt(), peak, rec / n]);
    }
    print!("{}", relabel(&t2.to_text(), &names));
    t2.write_csv(&a.out.join("adapt_premature.csv"))?;
    t2.write_json(&a.out.join("adapt_premature.json"))?;
    println!(
        "(predictor column: {}); wrote {}/adapt_step.*, adapt_premature.*; predictors at {:.1} Hz",
        names
            .iter()
            .enumerate()
            .map(|(i, n)| format!("{i} = {n}"))
            .collect::<Vec<_>>()
            .join(", "),
        a.out.display(),
        low
    );
    Ok(())
}

/// Replace the numeric predictor column of a text table with names.
fn relabel(text: &str, names: &[&str]) -> String {
    let mut out = String::new();
    for (i, line) in text.lines().enumerate() {
        if i >= 2 {
            let mut parts = line.split_whitespace();
            if let Some(idx) = parts.next().and_then(|s| s.parse::<usize>().ok()) {
                let rest: Vec<String> = parts.map(|p| format!("{p:>10}")).collect();
                out.push_str(&format!("{:>16} {}\n", names[idx], rest.join(" ")));
                continue;
            }
        }
        if i == 1 {
            let mut parts = line.split_whitespace();
            let first = parts.next().unwrap_or("");
            let rest: Vec<String> = parts.map(|p| format!("{p:>10}")).collect();
            out.push_str(&format!("{first:>16} {}\n", rest.join(" ")));
            continue;
        }
        out.push_str(line);
        out.push('\n');
    }
    out
}
