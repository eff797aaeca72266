//! `armc simulate`: the closed loop of the paper's Table I under a Rust co-simulation
//! master (the `fmi` crate) that loads the two FMUs.
//!
//! Master algorithm, at every communication step k (t = k h, h = 0.5 ms): read the
//! plant's outputs q_enc, qd, p_ee; set the controller's inputs poi(t) (the record),
//! q, qd; controller doStep(t, h); read tau; set it on the plant; plant doStep(t, h)
//! (Gauss-Seidel, controller first). The error is |p_ee(t + h) - poi(t + h)| in mm,
//! with the record as the target, as the paper reports it.

mod frame;
mod master;
pub(crate) mod parallel;
mod studies;
mod table1;
mod trajectory;

pub(crate) use crate::loader::load_with;
pub(crate) use master::set_param;
pub use master::{run_loop, run_loop_with, LoopOptions, LoopResult, TraceRow};
pub use table1::table_i_rows;

use anyhow::{anyhow, bail, Context as _, Result};
use frame::{base_of, record_centre, workspace_warning};
use predictor::heart::end::AtEnd;
use predictor::heart::HeartData;
use std::path::{Path, PathBuf};
use studies::{figure8, sweep, sweep_param, FIG8_END, FIG8_START};
use table1::{print_table1, print_table1_json, write_table1, Summary};

#[derive(clap::Args, Debug)]
pub struct SimulateArgs {
    /// Heart-motion record driving the loop (t,x,y,z, mm, further channels allowed) at
    /// any constant rate: brought to the loop's 2 kHz by Lanczos interpolation
    #[arg(
        long,
        default_value = "models/heart_default.csv",
        conflicts_with = "seeds"
    )]
    pub data: PathBuf,
    /// Past the record's end (a --duration longer than the record): stop there, hold
    /// the last sample, or loop the record (crossfaded)
    #[arg(long, default_value = "stop", value_parser = ["stop", "hold", "loop"])]
    pub at_end: String,
    /// Reference sources, comma separated: exact, none, and the predictors of `predict` (default: exact, the default predictor, the paper's two VARs, the baselines, none)
    #[arg(long)]
    pub reference: Option<String>,
    /// Seconds at the start left out of the error statistics (the arm's approach)
    #[arg(long, default_value_t = 4.0)]
    pub warmup: f64,
    /// Simulated seconds (default: the whole record)
    #[arg(long)]
    pub duration: Option<f64>,
    /// Print JSON instead of a table
    #[arg(long)]
    pub json: bool,
    /// Set a controller parameter, NAME=VALUE (repeatable), e.g. reliability=true,
    /// mpc_steps=40, mass_scale=1.2
    #[arg(long = "param", value_name = "NAME=VALUE")]
    pub params: Vec<String>,
    /// Also sweep the predictor's downsampling factor in closed loop (rls-correlated),
    /// e.g. 1,2,4,8,15,20,30,40; table and SVG in --out
    #[arg(long)]
    pub sweep_factor: Option<String>,
    /// Also write Figure 8 (error magnitude over time with the POI's x superimposed,
    /// exact and the first predictor of --reference, rls-bank by default) to --out
    #[arg(long)]
    pub figure8: bool,
    /// Put the record's centre (its mean POI) where the tip is at q = 0, the middle of
    /// the workspace: sets the controller's base[1..3] to it (instead of --param base[i])
    #[arg(long)]
    pub center: bool,
    /// Every reference against one controller parameter, NAME=v1,v2,... (e.g.
    /// effort=1e-11,1e-9,1e-8,4.5e-8,1e-7); table and SVG in --out
    #[arg(long)]
    pub sweep_param: Option<String>,
    /// Table I over this many generated records (seeds 1..N, the generator's defaults,
    /// 60 s) instead of --data: mean and 95% confidence interval per reference, as the
    /// paper ran its simulations ten times. Range [2, 100]
    #[arg(long)]
    pub seeds: Option<usize>,
    /// Score the tracking against this record instead of the driving one: the same motion without the sensor's noise (e.g. `generate --config models/heart_default.json --noise 0`), so the error is the arm's from the heart, not from the measurement; same times as --data
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Output folder of Table I (table1.csv, table1.svg, table1.png), the sweeps and Figure 8
    #[arg(long, default_value = "out/figures")]
    pub out: PathBuf,
    #[command(flatten)]
    pub figures: crate::plot::FigureArgs,
    /// Write every step of each run to F (CSV: time, POI, tip, prediction, torques,
    /// error, scored; the data frame, mm, N.m); with several references, one file each,
    /// F's name with _REFERENCE before its extension
    #[arg(long, value_name = "F")]
    pub trajectory: Option<PathBuf>,
    /// Runs at once (Table I's references and records, the sweeps' points), each on
    /// its own FMU instances: the same figures as one at a time. Default: one per core.
    /// Range [1, 256]
    #[arg(long)]
    pub jobs: Option<usize>,
}

/// Parse `--param NAME=VALUE` items.
pub(crate) fn parse_params(items: &[String]) -> Result<Vec<(String, String)>> {
    items
        .iter()
        .map(|p| {
            p.split_once('=')
                .map(|(n, v)| (n.trim().to_string(), v.trim().to_string()))
                .ok_or_else(|| anyhow!("--param {p:?}: expected NAME=VALUE"))
        })
        .collect()
}

/// One record the loop runs on: the data and the file the controller's exact
/// reference reads.
pub(crate) struct Record {
    pub data: std::sync::Arc<HeartData>,
    pub path: PathBuf,
}

fn records(a: &SimulateArgs) -> Result<Vec<Record>> {
    let Some(n) = a.seeds else {
        return Ok(vec![loop_record(&a.data)?]);
    };
    if !(2..=100).contains(&n) {
        bail!("--seeds {n}: must be in [2, 100]");
    }
    let dir = a.out.join("records");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    (1..=n as u64)
        .map(|seed| {
            let p = predictor::heart::generate::HeartParams {
                seed,
                ..Default::default()
            };
            let g = predictor::heart::generate::generate(&p).map_err(anyhow::Error::msg)?;
            let path = dir.join(format!("heart_seed{seed}.csv"));
            let mut f = std::io::BufWriter::new(
                std::fs::File::create(&path)
                    .with_context(|| format!("creating {}", path.display()))?,
            );
            g.data.write_csv(&mut f)?;
            drop(f);
            Ok(Record {
                data: std::sync::Arc::new(g.data),
                path,
            })
        })
        .collect()
}

/// The loop's rate, Hz.
pub const LOOP_RATE: f64 = 2000.0;

/// A record at any constant rate as the 2 kHz loop plays it: brought to 2 kHz by the
/// Lanczos interpolation of `predictor::heart::resample` (the controller's exact
/// reference reads the same file the same way). Says so when it resamples.
pub(crate) fn loop_record(path: &Path) -> Result<Record> {
    let data = HeartData::shared_at_rate(path, LOOP_RATE)?;
    let original = HeartData::shared(path)?;
    if (original.sample_rate - LOOP_RATE).abs() > 1e-6 {
        eprintln!(
            "{}: {} Hz, brought to the loop's 2 kHz by Lanczos interpolation (a = {})",
            path.display(),
            original.sample_rate,
            predictor::heart::resample::LANCZOS_A
        );
    }
    Ok(Record {
        data,
        path: path.to_path_buf(),
    })
}

impl SimulateArgs {
    /// Runs at once: `--jobs`, or one per core.
    pub(crate) fn jobs(&self) -> usize {
        self.jobs.unwrap_or_else(parallel::default_jobs)
    }
}

pub fn run(a: &SimulateArgs) -> Result<()> {
    if let Some(j) = a.jobs {
        if !(1..=256).contains(&j) {
            bail!("--jobs {j}: must be in [1, 256]");
        }
    }
    // Every clash and range before anything is read or written (a refused --truth with
    // --seeds had already written the seeds' records over OUT/records/).
    if a.seeds.is_some() && (a.sweep_factor.is_some() || a.sweep_param.is_some() || a.figure8) {
        bail!("--seeds runs Table I only; sweeps and Figure 8 run on --data");
    }
    if a.truth.is_some()
        && (a.seeds.is_some() || a.sweep_factor.is_some() || a.sweep_param.is_some() || a.figure8)
    {
        bail!("--truth scores Table I of one record: not with --seeds, sweeps or Figure 8");
    }
    if let Some(f) = &a.trajectory {
        if a.seeds.is_some() {
            bail!("--trajectory writes the runs on one record: not with --seeds");
        }
        trajectory::check_path(f)?;
    }
    if !(a.warmup.is_finite() && (0.0..=3600.0).contains(&a.warmup)) {
        bail!("--warmup {}: must be in [0, 3600] s", fmt_s(a.warmup));
    }
    if let Some(d) = a.duration {
        if !(d.is_finite() && d > a.warmup && d <= 3600.0) {
            bail!(
                "--duration {}: must be in (warmup, 3600] s, the warm-up being {} s (nothing \
                 would be scored)",
                fmt_s(d),
                fmt_s(a.warmup)
            );
        }
    }
    if a.figure8 {
        if let Some(d) = a.duration {
            if d < FIG8_END {
                bail!(
                    "--figure8 shows t = {FIG8_START} to {FIG8_END} s: --duration {} s ends before",
                    fmt_s(d)
                );
            }
        }
    }
    let recs = records(a)?;
    let plant = crate::fmus::project_fmu("phantom_plant")?;
    let ctrl = crate::fmus::project_fmu("armc_controller")?;
    let duration = a.duration.unwrap_or(recs[0].data.duration());
    if duration <= a.warmup {
        bail!(
            "{}: {} s long, no longer than the warm-up ({} s): nothing would be scored \
             (--warmup)",
            recs[0].path.display(),
            fmt_s(duration),
            fmt_s(a.warmup)
        );
    }
    if a.figure8 && duration < FIG8_END {
        bail!(
            "--figure8 shows t = {FIG8_START} to {FIG8_END} s: {} is {} s long",
            recs[0].path.display(),
            fmt_s(duration)
        );
    }
    let at_end = AtEnd::parse(&a.at_end).map_err(anyhow::Error::msg)?;
    if duration > recs[0].data.duration() + 1e-9 {
        eprintln!(
            "--duration {duration} s is longer than the record ({:.3} s): --at-end {} {}",
            recs[0].data.duration(),
            at_end.name(),
            match at_end {
                AtEnd::Stop => "ends each run at the record's end",
                AtEnd::Hold => "holds its last sample",
                AtEnd::Loop => "plays it again, crossfaded",
            }
        );
    }
    let mut params = parse_params(&a.params)?;
    if a.center {
        if let Some((n, _)) = params.iter().find(|(n, _)| n.starts_with("base[")) {
            bail!("--center sets base[1..3] itself: --param {n} as well would contradict it");
        }
        let c = record_centre(&recs[0].data);
        eprintln!(
            "--center: base = ({:.3}, {:.3}, {:.3}) mm, the record's mean POI",
            c[0], c[1], c[2]
        );
        params.extend((0..3).map(|i| (format!("base[{}]", i + 1), format!("{}", c[i]))));
    }
    if a.seeds.is_none() {
        if let Some(w) = workspace_warning(&recs[0].data, &base_of(&params)?) {
            eprintln!("{}: {w}", recs[0].path.display());
        }
    }
    if let Some((_, v)) = params.iter().find(|(n, _)| n == "reference") {
        // Each row's reference is the controller's `reference`: a --param would put one
        // predictor's figures on every row under the others' names.
        bail!("--param reference={v}: the references are --reference's list, one row each");
    }
    let truth = match &a.truth {
        None => None,
        Some(path) => {
            let tr = loop_record(path)?.data;
            let d = &recs[0].data;
            if tr.len() != d.len() || (tr.t[0] - d.t[0]).abs() > 1e-9 {
                bail!(
                    "--truth {}: {} samples from t = {} s at the loop's rate, the record {} from {} s: not the same times",
                    path.display(),
                    tr.len(),
                    tr.t[0],
                    d.len(),
                    d.t[0]
                );
            }
            Some(tr)
        }
    };
    let rows = a.reference.clone().unwrap_or_else(table_i_rows);
    let refs: Vec<&str> = rows.split(',').map(str::trim).collect();
    for r in &refs {
        predictor::controller::Reference::parse(r)
            .map_err(anyhow::Error::msg)
            .context("--reference")?;
    }
    let swept = a
        .sweep_param
        .as_deref()
        .and_then(|spec| spec.split_once('='))
        .map(|(n, _)| n.trim());
    refuse_params_that_act_on_nothing(params.iter().map(|(n, _)| n.as_str()).chain(swept), &refs)?;
    let jobs: Vec<(&str, &Record)> = refs
        .iter()
        .flat_map(|r| recs.iter().map(move |rec| (*r, rec)))
        .collect();
    let mut runs = parallel::map(&jobs, a.jobs(), |(r, rec)| {
        let opt = LoopOptions {
            params: params.clone(),
            at_end: Some(at_end),
            truth: truth.clone(),
            trace: a.trajectory.is_some(),
            ..LoopOptions::default()
        };
        run_loop_with(
            &plant, &ctrl, &rec.data, &rec.path, r, a.warmup, duration, opt,
        )
    })?
    .into_iter();
    let mut rows = Vec::new();
    for r in &refs {
        let mut per: Vec<LoopResult> = runs.by_ref().take(recs.len()).collect();
        if let Some(f) = &a.trajectory {
            let path = trajectory::path_for(f, r, refs.len());
            trajectory::write(&path, &per[0].trace)?;
            eprintln!(
                "wrote {} ({} steps, {r})",
                path.display(),
                per[0].trace.len()
            );
            per[0].trace = Vec::new();
        }
        rows.push(Summary::of(r, per, recs[0].data.sample_rate));
    }
    let data = &recs[0].data;
    if let Some(list) = &a.sweep_factor {
        sweep(a, &plant, &ctrl, data, duration, list, &params)?;
    }
    if let Some(spec) = &a.sweep_param {
        sweep_param(a, &plant, &ctrl, data, duration, spec, &refs, &params)?;
    }
    if a.figure8 {
        let predictor = refs
            .iter()
            .copied()
            .find(|r| predictor::predict::Kind::parse(r).is_ok())
            .unwrap_or(predictor::predict::Kind::DEFAULT.name());
        figure8(a, &plant, &ctrl, data, duration, predictor, &params)?;
    }
    write_table1(a, &rows, duration)?;
    if a.json {
        print_table1_json(a, &rows, duration)
    } else {
        print_table1(a, &rows, duration);
        Ok(())
    }
}

/// A controller parameter that acts on none of the rows' references is refused
/// (`--param memory=5 --reference nlms` would change nothing and say nothing).
fn refuse_params_that_act_on_nothing<'a>(
    names: impl Iterator<Item = &'a str>,
    refs: &[&str],
) -> Result<()> {
    use predictor::predict::Kind;
    let kinds: Vec<Kind> = refs.iter().filter_map(|r| Kind::parse(r).ok()).collect();
    for name in names {
        let (acts, on) = match name {
            "order" => (
                kinds.iter().any(|k| k.has_order()),
                "the RLS and NLMS predictors that take it (not rls-bank, krls)",
            ),
            "history" => (
                kinds.iter().any(|k| k.has_history()),
                "the RLS predictors that take it (not nlms, rls-bank, krls)",
            ),
            "memory" | "delta" => (
                kinds.iter().any(|k| k.has_forgetting()),
                "the RLS predictors that take it (not nlms, rls-bank, krls)",
            ),
            "nlms_step" => (kinds.contains(&Kind::Nlms), "nlms"),
            "factor" | "aa_taps" | "fallback" | "fallback_s" => {
                (!kinds.is_empty(), "the predictors (not exact or none)")
            }
            _ => (true, ""),
        };
        if !acts {
            bail!(
                "--param {name}: acts on {on} only, none in --reference {}",
                refs.join(",")
            );
        }
    }
    Ok(())
}

/// Seconds for a message: short whatever the number (1e308, not 309 digits).
pub(super) fn fmt_s(x: f64) -> String {
    fmi2_export::variable::format_real(x)
}
