//! `armc generate`: write a heart-motion record (`t,x,y,z`), its beat marks and the
//! settings that made it.

use anyhow::{bail, Context as _, Result};
use predictor::heart::generate::{generate, HeartParams, RateChange};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Command-line options of `armc generate`.
#[derive(clap::Args, Debug)]
pub struct GenerateArgs {
    /// Output CSV (t,x,y,z in s and mm); FILE.beats.csv and FILE.json are written beside it.
    /// An existing file is not overwritten without --force
    #[arg(long, default_value = "out/heart.csv")]
    pub out: PathBuf,
    /// Overwrite the output files if they exist (models/heart_default.csv is the record
    /// every tool and test uses: regenerate it with --config models/heart_default.json)
    #[arg(long)]
    pub force: bool,
    /// Settings as JSON (the FILE.json of an earlier run); flags below override it
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Seed of every random draw
    #[arg(long)]
    pub seed: Option<u64>,
    /// Record length, s [1, 3600]
    #[arg(long)]
    pub duration: Option<f64>,
    /// Sample rate, Hz
    #[arg(long)]
    pub rate: Option<f64>,
    /// Mean heart rate, bpm [30, 240]
    #[arg(long)]
    pub bpm: Option<f64>,
    /// Heart-rate step, AT_S:BPM (repeatable)
    #[arg(long, value_name = "AT:BPM")]
    pub rate_step: Vec<String>,
    /// Heart-rate ramp, FROM_S:TO_S:BPM (repeatable)
    #[arg(long, value_name = "FROM:TO:BPM")]
    pub rate_ramp: Vec<String>,
    /// Probability that a beat is premature [0, 0.5]
    #[arg(long)]
    pub arrhythmia: Option<f64>,
    /// Sensor dropouts per minute (NaN samples)
    #[arg(long)]
    pub dropouts: Option<f64>,
    /// Sensor noise SD, mm [0, 1]
    #[arg(long)]
    pub noise: Option<f64>,
    /// Respiratory excursion peak to peak on its largest (caudal) axis, mm [0, 100]; the
    /// other axes in proportion (default 4.9: 1.3 / 4.9 / 1.0); 0 for none (apnoea)
    #[arg(long, value_name = "MM")]
    pub breathing: Option<f64>,
    /// Ventilator rate, Hz [0.05, 1] (default 0.3)
    #[arg(long, value_name = "HZ")]
    pub resp_rate: Option<f64>,
}

fn numbers(s: &str, n: usize, what: &str) -> Result<Vec<f64>> {
    let v: Vec<f64> = s
        .split(':')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("{what} {s:?}: not numbers"))?;
    if v.len() != n {
        bail!("{what} {s:?}: expected {n} numbers separated by ':'");
    }
    Ok(v)
}

/// The settings a run uses: defaults, then the config file, then the flags.
pub fn params(a: &GenerateArgs) -> Result<HeartParams> {
    let mut p = match &a.config {
        Some(f) => {
            // A regular file of at most 1 MiB (a FIFO blocked, /dev/zero grew without end).
            use fmi2_export::files::{read_at_most, regular_file};
            let bytes = regular_file(f)
                .and_then(|meta| {
                    let file =
                        std::fs::File::open(f).map_err(|e| format!("{}: {e}", f.display()))?;
                    read_at_most(file, meta.len(), 1 << 20, &f.display().to_string())
                })
                .map_err(|e| {
                    anyhow::anyhow!("{e} (a settings file: a regular file of at most 1 MiB)")
                })?;
            let text = String::from_utf8(bytes)
                .map_err(|_| anyhow::anyhow!("{}: not UTF-8", f.display()))?;
            serde_json::from_str(&text)
                .with_context(|| format!("{}: not a settings file", f.display()))?
        }
        None => HeartParams::default(),
    };
    if let Some(v) = a.seed {
        p.seed = v;
    }
    if let Some(v) = a.duration {
        p.duration = v;
    }
    if let Some(v) = a.rate {
        p.sample_rate = v;
    }
    if let Some(v) = a.bpm {
        p.heart_rate_bpm = v;
    }
    if let Some(v) = a.arrhythmia {
        p.arrhythmia_probability = v;
    }
    if let Some(v) = a.dropouts {
        p.dropouts_per_minute = v;
    }
    if let Some(v) = a.noise {
        p.noise_sd = v;
    }
    if let Some(mm) = a.breathing {
        if !(mm.is_finite() && (0.0..=100.0).contains(&mm)) {
            bail!("--breathing {mm}: must be in [0, 100] mm");
        }
        let largest = p.resp_amplitude.iter().fold(0.0f64, |a, &b| a.max(b));
        let shape = if largest > 0.0 {
            p.resp_amplitude.map(|v| v / largest)
        } else {
            HeartParams::default().resp_amplitude.map(|v| v / 4.9)
        };
        p.resp_amplitude = shape.map(|v| v * mm);
    }
    if let Some(v) = a.resp_rate {
        p.resp_rate = v;
    }
    for s in &a.rate_step {
        let v = numbers(s, 2, "--rate-step")?;
        p.rate_changes.push(RateChange::Step {
            at: v[0],
            bpm: v[1],
        });
    }
    for s in &a.rate_ramp {
        let v = numbers(s, 3, "--rate-ramp")?;
        p.rate_changes.push(RateChange::Ramp {
            from: v[0],
            to: v[1],
            bpm: v[2],
        });
    }
    p.validate().map_err(anyhow::Error::msg)?;
    Ok(p)
}

/// FILE.beats.csv beside FILE.csv.
pub fn beats_path(csv: &Path) -> PathBuf {
    csv.with_extension("beats.csv")
}

/// Generate and write; returns (samples, beats).
pub fn run(a: &GenerateArgs) -> Result<(usize, usize)> {
    let p = params(a)?;
    let outputs = [
        a.out.clone(),
        beats_path(&a.out),
        a.out.with_extension("json"),
    ];
    if !a.force {
        if let Some(f) = outputs.iter().find(|f| f.exists()) {
            bail!(
                "{} exists: not overwritten without --force (choose another --out)",
                f.display()
            );
        }
    }
    let g = generate(&p).map_err(anyhow::Error::msg)?;
    if let Some(dir) = a.out.parent() {
        std::fs::create_dir_all(dir).ok();
    }
    // Each file whole or not at all, and its name in any error (a full disk said only
    // "No space left on device").
    use crate::report::replace_file;
    replace_file(&a.out, |tmp| {
        let mut f = std::io::BufWriter::new(std::fs::File::create(tmp)?);
        g.data.write_csv(&mut f)?;
        f.flush()?;
        Ok(())
    })?;
    replace_file(&beats_path(&a.out), |tmp| {
        let mut b = std::io::BufWriter::new(std::fs::File::create(tmp)?);
        writeln!(b, "t,premature")?;
        for (t, pre) in g.beats.iter().zip(&g.premature) {
            writeln!(b, "{t:.6},{}", *pre as u8)?;
        }
        b.flush()?;
        Ok(())
    })?;
    let json = serde_json::to_string_pretty(&p)? + "\n";
    replace_file(&a.out.with_extension("json"), |tmp| {
        Ok(std::fs::write(tmp, &json)?)
    })?;
    Ok((g.data.len(), g.beats.len()))
}
