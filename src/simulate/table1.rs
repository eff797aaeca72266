//! Table I: the rows, their summary over records, the table printed, CSV, JSON and plot.

use super::{LoopResult, SimulateArgs};
use anyhow::{Context as _, Result};

/// Table I's rows where `--reference` is not given: the exact future, the default
/// predictor, the paper's two VARs, the baselines, and no prediction.
pub fn table_i_rows() -> String {
    use predictor::predict::Kind;
    let mut rows = vec!["exact", Kind::DEFAULT.name()];
    for k in [
        Kind::RlsCorrelated,
        Kind::RlsIndependent,
        Kind::FourierEkf,
        Kind::PreviousCycle,
        Kind::Nlms,
    ] {
        if k != Kind::DEFAULT {
            rows.push(k.name());
        }
    }
    rows.push("none");
    rows.join(",")
}

/// One reference's runs (one per record) and what Table I shows of them.
pub(super) struct Summary {
    reference: String,
    runs: Vec<LoopResult>,
    /// RMS per record, mm; their mean and 95% half-width (NaN for one record).
    rms: Vec<f64>,
    mean: f64,
    ci95: f64,
    /// The largest error of any step, mm.
    max: f64,
    /// Simulated seconds per wall second, and the share of the counted steps with a
    /// limit active.
    realtime: f64,
    constrained: f64,
    /// Share of the counted steps in the fallback (the held measurement as reference).
    fallback: f64,
    /// Share of the counted steps with the arm past a stop.
    stops: f64,
}

impl Summary {
    pub(super) fn of(reference: &str, runs: Vec<LoopResult>, rate: f64) -> Self {
        let rms: Vec<f64> = runs.iter().map(|r| r.rms_mm).collect();
        let (mean, ci95) = crate::report::mean_ci(&rms);
        let steps: usize = runs.iter().map(|r| r.steps).sum();
        let wall: f64 = runs.iter().map(|r| r.wall_s).sum();
        let cons: usize = runs.iter().map(|r| r.constrained_steps).sum();
        let fb: usize = runs.iter().map(|r| r.fallback_steps).sum();
        let scored: usize = runs.iter().map(|r| r.scored_steps).sum();
        let on_stops: usize = runs.iter().map(|r| r.stop_steps).sum();
        Summary {
            stops: on_stops as f64 / scored.max(1) as f64,
            fallback: fb as f64 / scored.max(1) as f64,
            reference: reference.to_string(),
            max: runs.iter().map(|r| r.max_mm).fold(0.0, f64::max),
            realtime: steps as f64 / rate / wall,
            constrained: cons as f64 / scored.max(1) as f64,
            runs,
            rms,
            mean,
            ci95,
        }
    }
}

/// What Table I ran on, for its titles.
fn table1_source(a: &SimulateArgs) -> String {
    match a.seeds {
        Some(n) => format!("{n} seeded records"),
        None => a.data.display().to_string(),
    }
}

/// `table1.csv` (the 95% column only over seeds) and `table1.svg` in `--out`.
pub(super) fn write_table1(a: &SimulateArgs, rows: &[Summary], duration: f64) -> Result<()> {
    use crate::plot::{Bar, BarPlot};
    let seeded = a.seeds.is_some();
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let mut csv = String::from(if seeded {
        "reference,rms_mm,ci95_mm,max_mm\n"
    } else {
        "reference,rms_mm,max_mm\n"
    });
    for r in rows {
        csv += &if seeded {
            format!("{},{},{},{}\n", r.reference, r.mean, r.ci95, r.max)
        } else {
            format!("{},{},{}\n", r.reference, r.mean, r.max)
        };
    }
    let csv_path = a.out.join("table1.csv");
    crate::report::replace_file(&csv_path, |tmp| Ok(std::fs::write(tmp, &csv)?))?;
    let default = predictor::predict::Kind::DEFAULT.name();
    let bars = rows
        .iter()
        .map(|r| Bar {
            label: if r.reference == default {
                format!("{} (default)", r.reference)
            } else {
                r.reference.clone()
            },
            value: r.mean,
            interval: seeded.then_some((r.mean - r.ci95, r.mean + r.ci95)),
            spread: if seeded { r.rms.clone() } else { Vec::new() },
            note: format!("max {:.2}", r.max),
            highlight: r.reference == default,
        })
        .collect();
    let svg = a.out.join("table1.svg");
    let rate = format!("{:.0} kHz loop", super::LOOP_RATE / 1000.0);
    crate::plot::bar_plot(
        &svg,
        a.figures.size,
        &BarPlot {
            title: "Table I: closed-loop RMS end-effector error per reference".into(),
            subtitle: format!(
                "{}, {rate}, {duration:.0} s, scored after {} s\n{}; above each bar: its RMS and the largest error of any step (mm)",
                table1_source(a),
                a.warmup,
                if seeded {
                    "bar: mean over the records, whisker: its 95% interval, dots: each record"
                } else {
                    "one record (--seeds N: the spread over N generated records)"
                }
            ),
            y_label: "RMS end-effector error (mm)".into(),
            bars,
            marks: vec![
                ("paper, exact reference (simulated) 0.283 mm".into(), 0.283),
                ("clinical target 0.25 mm".into(), 0.25),
            ],
        },
    )?;
    let png = svg.with_extension("png");
    eprintln!(
        "wrote {}, {}, {}",
        csv_path.display(),
        svg.display(),
        png.display()
    );
    Ok(())
}

pub(super) fn print_table1_json(a: &SimulateArgs, rows: &[Summary], duration: f64) -> Result<()> {
    let v: Vec<serde_json::Value> = rows
        .iter()
        .map(|r| {
            let mut o = serde_json::json!({"reference": r.reference, "rms_mm": r.mean,
                "max_mm": r.max, "steps": r.runs[0].steps,
                "wall_s": r.runs.iter().map(|p| p.wall_s).sum::<f64>(),
                "realtime_factor": r.realtime, "constrained_fraction": r.constrained,
                "fallback_fraction": r.fallback, "stop_fraction": r.stops});
            if a.seeds.is_some() {
                o["rms_mm_ci95"] = serde_json::json!(r.ci95);
                o["rms_mm_per_seed"] = serde_json::json!(r.rms);
            }
            o
        })
        .collect();
    let data_name = match a.seeds {
        Some(_) => serde_json::Value::Null,
        None => serde_json::json!(a.data.display().to_string()),
    };
    println!(
        "{}",
        serde_json::to_string_pretty(&serde_json::json!({
        "data": data_name, "seeds": a.seeds, "duration_s": duration, "warmup_s": a.warmup,
        "results": v}))?
    );
    Ok(())
}

pub(super) fn print_table1(a: &SimulateArgs, rows: &[Summary], duration: f64) {
    println!(
        "Table I. Closed loop, {} ({duration:.0} s at 2 kHz, error after {} s): end-effector error |p_ee - poi|, mm{}",
        table1_source(a),
        a.warmup,
        a.truth
            .as_ref()
            .map(|t| format!(", poi from {}", t.display()))
            .unwrap_or_default()
    );
    let seeded = a.seeds.is_some();
    if seeded {
        println!(
            "{:<16} {:>9} {:>9} {:>9} {:>14} {:>9} {:>9} {:>12}",
            "reference",
            "RMS mean",
            "95% CI",
            "max",
            "limits active",
            "fallback",
            "on stops",
            "sim s/wall s"
        );
    } else {
        println!(
            "{:<16} {:>9} {:>9} {:>14} {:>9} {:>9} {:>12}",
            "reference", "RMS", "max", "limits active", "fallback", "on stops", "sim s/wall s"
        );
    }
    for r in rows {
        let ci = if seeded {
            format!(" {:>9.4}", r.ci95)
        } else {
            String::new()
        };
        println!(
            "{:<16} {:>9.4}{ci} {:>9.4} {:>13.1}% {:>8.1}% {:>8.1}% {:>12.1}",
            r.reference,
            r.mean,
            r.max,
            100.0 * r.constrained,
            100.0 * r.fallback,
            100.0 * r.stops,
            r.realtime
        );
    }
}
