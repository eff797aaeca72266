//! The latency study's table, CSV and figure, from its rows (no network here).

use super::args::LatencyArgs;
use crate::simulate::LoopResult;
use anyhow::{Context as _, Result};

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
pub const COUNTERS: [&str; 7] = [
    "bridge.held",
    "bridge.lost",
    "bridge.uplink_lost",
    "bridge.late",
    "bridge.fallback",
    "bridge.age",
    "bridge.rtt",
];

fn counter(r: &LatencyRow, name: &str) -> Option<f64> {
    let i = COUNTERS.iter().position(|c| *c == name)?;
    r.result.reported.get(i).copied()
}

/// A run with an RMS over this multiple of the local run's is marked unstable.
const UNSTABLE_RATIO: f64 = 10.0;

/// latency.csv, latency.svg and latency.png in `a.out`.
pub fn write_outputs(a: &LatencyArgs, rows: &[LatencyRow]) -> Result<()> {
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
                stop_steps: 0,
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
