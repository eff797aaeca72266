//! What `predict` prints: per record and point a compact table (predictors down, leads
//! across, under 100 columns) with the best at each lead and the default marked, the
//! record's noise floor and holding's figure beside them; a pooled table over every
//! record and point; `--wide` for every column; JSON for programs.

use super::{PredictArgs, Scored};
use predictor::heart::stats;
use predictor::predict::Kind;
use serde_json::{json, Value};
use std::fmt::Write as _;

/// The most lead columns of the compact table (the rest with `--wide`).
const COMPACT_LEADS: usize = 6;

/// Which leads the compact table shows: all up to [`COMPACT_LEADS`], else spread
/// from the first to the last.
fn shown_leads(n: usize, wide: bool) -> Vec<usize> {
    if wide || n <= COMPACT_LEADS {
        return (0..n).collect();
    }
    let mut v: Vec<usize> = (0..COMPACT_LEADS)
        .map(|i| (i * (n - 1) + (COMPACT_LEADS - 1) / 2) / (COMPACT_LEADS - 1))
        .collect();
    v.dedup();
    v
}

fn name_of(k: Kind) -> String {
    if k == Kind::DEFAULT {
        format!("{} (default)", k.name())
    } else {
        k.name().to_string()
    }
}

/// The lowest RMS at each lead: which predictors are best there (ties to 0.1 um).
fn best_at(s: &Scored, lead: usize) -> Vec<Kind> {
    let best = s
        .results
        .iter()
        .map(|(_, e)| e.errors[lead].rms)
        .fold(f64::INFINITY, f64::min);
    s.results
        .iter()
        .filter(|(_, e)| e.errors[lead].rms <= best + 1e-7)
        .map(|(k, _)| *k)
        .collect()
}

fn header(a: &PredictArgs, s: &Scored) -> String {
    let d = &s.case.data;
    let mut h = format!(
        "{}: {:.4} Hz, predictors at {:.4} Hz (D = {}{}), {}",
        s.case.label(),
        d.sample_rate,
        s.predictor_rate,
        s.factor,
        if a.filter.factor.is_some() {
            ""
        } else {
            ", from the record's rate"
        },
        match a.record.mode() {
            predictor::eval::Mode::Online => "on line".to_string(),
            predictor::eval::Mode::Batch => "batch fit".to_string(),
            predictor::eval::Mode::Split => format!(
                "adapted on the first {:.0}%, scored on the rest",
                a.record.split.unwrap_or(0.8) * 100.0
            ),
        }
    );
    if let Some(bpm) = s.heart_bpm {
        let _ = write!(h, ", heart {bpm:.0} bpm");
    }
    h.push('\n');
    match s.noise_sd {
        Some(sd) => {
            let _ = writeln!(
                h,
                "  sensor noise {:.3} / {:.3} / {:.3} mm (x / y / z, an upper bound): no \
                 predictor scores below {:.3} mm",
                sd[0],
                sd[1],
                sd[2],
                stats::floor(sd)
            );
        }
        None => h.push_str("  sensor noise: too few complete samples to estimate\n"),
    }
    h
}

/// The compact or wide tables of every record and point, then the pooled one.
pub fn text(a: &PredictArgs, all: &[Scored]) -> String {
    let mut out = String::new();
    for s in all {
        out.push_str(&header(a, s));
        out.push_str(&case_table(a, s));
        if let Some((rms, axes, count)) = s.given {
            let _ = writeln!(
                out,
                "  given channels (the further channels measured at the instant predicted, \
                 {:.2} ms ahead): {rms:.4} mm RMS (x/y/z {:.3}/{:.3}/{:.3}), {count} samples",
                1e3 / s.case.data.sample_rate,
                axes[0],
                axes[1],
                axes[2]
            );
        }
        out.push('\n');
    }
    if all.len() > 1 {
        out.push_str(&pooled_table(all));
    }
    out
}

fn case_table(a: &PredictArgs, s: &Scored) -> String {
    let leads: Vec<f64> = s.results[0].1.errors.iter().map(|e| e.lead).collect();
    let cols = shown_leads(leads.len(), a.wide);
    let fallback = s.results.iter().any(|(_, e)| e.fallback > 0.0);
    let mut out = String::new();
    let _ = write!(out, "  {:<26}", "RMS error, mm, at (ms)");
    for &i in &cols {
        let _ = write!(out, "{:>9.1}", leads[i] * 1e3);
    }
    if fallback {
        let _ = write!(out, "{:>10}", "held");
    }
    out.push('\n');
    let best: Vec<Vec<Kind>> = cols.iter().map(|&i| best_at(s, i)).collect();
    for (k, e) in &s.results {
        let _ = write!(out, "  {:<26}", name_of(*k));
        for (c, &i) in cols.iter().enumerate() {
            let mark = if best[c].contains(k) { "*" } else { " " };
            let _ = write!(out, "{:>8.3}{mark}", e.errors[i].rms);
        }
        if fallback {
            let _ = write!(out, "{:>9.0}%", e.fallback * 100.0);
        }
        out.push('\n');
    }
    let _ = writeln!(
        out,
        "  * best at that lead{}{}",
        if fallback {
            "; held: the time the predictor was worse than holding and held the last sample"
        } else {
            ""
        },
        if cols.len() < leads.len() {
            format!(
                "; {} of {} leads shown (--wide for all)",
                cols.len(),
                leads.len()
            )
        } else {
            String::new()
        }
    );
    if a.wide {
        let _ = writeln!(out, "  mean error, mm, and RMS per axis x / y / z, mm");
        for (k, e) in &s.results {
            let _ = writeln!(out, "  {}", k.name());
            for x in &e.errors {
                let _ = writeln!(
                    out,
                    "    {:>7.1} ms  mean {:.4}  axes {:.4} / {:.4} / {:.4}  ({} samples)",
                    x.lead * 1e3,
                    x.mean,
                    x.axes[0],
                    x.axes[1],
                    x.axes[2],
                    x.count
                );
            }
        }
    }
    out
}

/// Per predictor and lead (by position): the RMS over every record and point (their
/// squared errors pooled by count), and the geometric mean of its ratio to holding's.
fn pooled(all: &[Scored]) -> Vec<(Kind, Vec<f64>, Option<Vec<f64>>)> {
    let kinds: Vec<Kind> = all[0].results.iter().map(|(k, _)| *k).collect();
    let n = all
        .iter()
        .map(|s| s.results[0].1.errors.len())
        .min()
        .unwrap_or(0);
    kinds
        .iter()
        .map(|&k| {
            let rms = (0..n)
                .map(|i| {
                    let (mut sq, mut c) = (0.0, 0usize);
                    for s in all {
                        if let Some((_, e)) = s.results.iter().find(|(kk, _)| *kk == k) {
                            sq += e.errors[i].rms.powi(2) * e.errors[i].count as f64;
                            c += e.errors[i].count;
                        }
                    }
                    (sq / c.max(1) as f64).sqrt()
                })
                .collect();
            let ratio = all
                .iter()
                .all(|s| s.rms(Kind::LastValue).is_some())
                .then(|| {
                    (0..n)
                        .map(|i| {
                            let logs: f64 = all
                                .iter()
                                .map(|s| {
                                    let hold = s.rms(Kind::LastValue).expect("checked")[i];
                                    (s.rms(k).expect("every case ran every kind")[i] / hold).ln()
                                })
                                .sum();
                            (logs / all.len() as f64).exp()
                        })
                        .collect()
                });
            (k, rms, ratio)
        })
        .collect()
}

fn pooled_table(all: &[Scored]) -> String {
    let rows = pooled(all);
    let n = rows.first().map_or(0, |r| r.1.len());
    let same_leads = all.iter().all(|s| {
        s.results[0].1.errors[..n]
            .iter()
            .zip(&all[0].results[0].1.errors)
            .all(|(a, b)| (a.lead - b.lead).abs() < 1e-9)
    });
    let cols = shown_leads(n, false);
    let mut out = format!(
        "pooled over {} records and points (RMS of every squared error; x hold: the geometric mean of the ratio to holding the last sample)\n",
        all.len()
    );
    let _ = write!(
        out,
        "  {:<26}",
        if same_leads {
            "at (ms)"
        } else {
            "at lead (samples)"
        }
    );
    for &i in &cols {
        if same_leads {
            let _ = write!(out, "{:>9.1}", all[0].results[0].1.errors[i].lead * 1e3);
        } else {
            let _ = write!(out, "{:>9}", i + 1);
        }
    }
    let with_ratio = rows.iter().all(|r| r.2.is_some());
    if with_ratio {
        out.push_str("   x hold at each");
    }
    out.push('\n');
    let best: Vec<f64> = cols
        .iter()
        .map(|&i| rows.iter().map(|r| r.1[i]).fold(f64::INFINITY, f64::min))
        .collect();
    for (k, rms, ratio) in &rows {
        let _ = write!(out, "  {:<26}", name_of(*k));
        for (c, &i) in cols.iter().enumerate() {
            let mark = if rms[i] <= best[c] + 1e-7 { "*" } else { " " };
            let _ = write!(out, "{:>8.3}{mark}", rms[i]);
        }
        if let Some(r) = ratio {
            out.push_str("  ");
            for &i in &cols {
                let _ = write!(out, " {:.2}", r[i]);
            }
        }
        out.push('\n');
    }
    out
}

/// Everything as JSON: per record and point, then pooled.
pub fn json(a: &PredictArgs, all: &[Scored]) -> Value {
    let cases: Vec<Value> = all
        .iter()
        .map(|s| {
            let leads: Vec<f64> = s.results[0].1.errors.iter().map(|e| e.lead * 1e3).collect();
            let best: Vec<Vec<&str>> = (0..leads.len())
                .map(|i| best_at(s, i).iter().map(|k| k.name()).collect())
                .collect();
            json!({
                "data": s.case.file.display().to_string(),
                "poi": s.case.point,
                "notes": s.case.notes,
                "sample_rate_hz": s.case.data.sample_rate,
                "factor": s.factor,
                "predictor_rate_hz": s.predictor_rate,
                "mode": a.record.mode().name(),
                // The VARs' forgetting factor at the predictor rate (the bank has its own).
                "lambda": a.filter.settings(a.record.mode(), s.predictor_rate).ok().map(|r| r.lambda),
                "warmup_s": a.record.warmup,
                "split": a.record.split,
                "heart_rate_bpm": s.heart_bpm,
                "noise_sd_mm": s.noise_sd,
                "floor_mm": s.noise_sd.map(stats::floor),
                "lead_ms": leads,
                "best": best,
                "predictors": s.results.iter().map(|(k, e)| json!({
                    "predictor": k.name(),
                    "model": e.name,
                    "default": *k == Kind::DEFAULT,
                    "lead_ms": leads,
                    "rms_mm": e.errors.iter().map(|x| x.rms).collect::<Vec<_>>(),
                    "mean_mm": e.errors.iter().map(|x| x.mean).collect::<Vec<_>>(),
                    "rms_axes_mm": e.errors.iter().map(|x| x.axes).collect::<Vec<_>>(),
                    "count": e.errors.iter().map(|x| x.count).collect::<Vec<_>>(),
                    "held": e.fallback,
                })).collect::<Vec<_>>(),
                "given_channels": s.given.map(|(rms, axes, count)| json!({
                    "lead_ms": 1e3 / s.case.data.sample_rate,
                    "rms_mm": rms,
                    "rms_axes_mm": axes,
                    "count": count,
                })),
            })
        })
        .collect();
    let pooled: Vec<Value> = pooled(all)
        .into_iter()
        .map(
            |(k, rms, ratio)| json!({"predictor": k.name(), "rms_mm": rms, "ratio_to_hold": ratio}),
        )
        .collect();
    json!({"default": Kind::DEFAULT.name(), "cases": cases, "pooled": pooled})
}
