//! `armc simulate`: the closed loop of the paper's Table I under a Rust co-simulation
//! master (the `fmi` crate) that loads the two FMUs.
//!
//! Master algorithm, at every communication step k (t = k h, h = 0.5 ms): read the
//! plant's outputs q_enc, qd, p_ee; set the controller's inputs poi(t) (the record),
//! q, qd; controller doStep(t, h); read tau; set it on the plant; plant doStep(t, h)
//! (Gauss-Seidel, controller first). The error is |p_ee(t + h) - poi(t + h)| in mm,
//! with the record as the target, as the paper reports it.

use anyhow::{anyhow, bail, Context as _, Result};
use fmi::fmi2::import::Fmi2Import;
use fmi::fmi2::instance::{CoSimulation, Common, InstanceCS};
use fmi::traits::FmiImport;
use predictor::heart::end::{AtEnd, DEFAULT_CROSSFADE};
use predictor::heart::HeartData;
use std::ffi::CString;
use std::path::{Path, PathBuf};
use std::time::Instant;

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
    /// exact and rls-correlated) to --out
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
    /// Output folder of Table I (table1.csv, table1.svg), the sweeps and Figure 8
    #[arg(long, default_value = "out/figures")]
    pub out: PathBuf,
}

/// Options of one loop beyond the reference.
#[derive(Debug, Clone, Default)]
pub struct LoopOptions {
    /// The controller's `factor` parameter (None: its default).
    pub factor: Option<i32>,
    /// Keep (t, |e| mm, poi x mm) of every step.
    pub trace: bool,
    /// Controller parameters to set, (name, value as text).
    pub params: Vec<(String, String)>,
    /// Pace the steps against the wall clock (one per 0.5 ms), for a remote
    /// controller in real-time mode.
    pub realtime: bool,
    /// Controller variables (Real or Integer, by name) to read after the last step.
    pub report: Vec<String>,
    /// Past the record's end: stop the run there (the default), hold or loop.
    pub at_end: Option<AtEnd>,
    /// The record the error is scored against (None: the driving one).
    pub truth: Option<std::sync::Arc<HeartData>>,
}

/// Refuse `--param NAME=VALUE` outside the range the controller's model description
/// declares, saying the range and what the parameter is (the FMU would refuse it too,
/// but its message goes to its logger, not to the command line).
fn check_param(
    declared: &[fmi2_export::docs::DeclaredVariable],
    name: &str,
    value: &str,
) -> Result<()> {
    let Some(v) = declared.iter().find(|v| v.name == name) else {
        return Ok(()); // set_param names the missing variable
    };
    if v.causality != "parameter" {
        bail!(
            "--param {name}: a {} of the controller, not a parameter",
            v.causality
        );
    }
    let (Ok(x), Ok(lo), Ok(hi)) = (
        value.parse::<f64>(),
        v.min.parse::<f64>(),
        v.max.parse::<f64>(),
    ) else {
        return Ok(());
    };
    if !(lo..=hi).contains(&x) {
        bail!(
            "--param {name}={value}: outside the controller's range [{}, {}]{} ({})",
            v.min,
            v.max,
            if v.unit.is_empty() {
                String::new()
            } else {
                format!(" {}", v.unit)
            },
            v.description
        );
    }
    Ok(())
}

/// Set a parameter of any base type by name, the value parsed as that type (`owner`
/// names the FMU in the messages).
pub(crate) fn set_param(
    inst: &mut InstanceCS,
    md: &fmi::fmi2::schema::Fmi2ModelDescription,
    owner: &str,
    name: &str,
    value: &str,
) -> Result<()> {
    use fmi::fmi2::schema::ScalarVariableElement as E;
    let v = md
        .model_variables
        .variables
        .iter()
        .find(|v| v.name == name)
        .ok_or_else(|| anyhow!("--param {name}: the {owner} has no such variable"))?;
    let bad = |what: &str| anyhow!("--param {name}={value}: not {what}");
    let vr = [v.value_reference];
    let r = match &v.elem {
        E::Real(_) => inst
            .set_real(&vr, &[value.parse::<f64>().map_err(|_| bad("a number"))?])
            .map(|_| ()),
        E::Integer(_) | E::Enumeration => inst
            .set_integer(&vr, &[value.parse::<i32>().map_err(|_| bad("an integer"))?])
            .map(|_| ()),
        E::Boolean(_) => {
            let b = match value {
                "true" | "1" => 1,
                "false" | "0" => 0,
                _ => return Err(bad("true or false")),
            };
            inst.set_boolean(&vr, &[b]).map(|_| ())
        }
        E::String => inst
            .set_string(
                &vr,
                &[CString::new(value).map_err(|_| bad("a string without NUL"))?],
            )
            .map(|_| ()),
    };
    r.map_err(|e| anyhow!("--param {name}={value}: refused by the FMU ({e})"))
}

/// One closed-loop run.
#[derive(Debug, Clone)]
pub struct LoopResult {
    pub reference: String,
    pub rms_mm: f64,
    pub max_mm: f64,
    pub steps: usize,
    pub wall_s: f64,
    pub constrained_steps: usize,
    /// Counted steps whose reference was the held measurement (the fallback), and the
    /// steps counted (after the warm-up, outside dropouts).
    pub fallback_steps: usize,
    pub scored_steps: usize,
    pub trace: Vec<(f64, f64, f64)>,
    /// The values of [`LoopOptions::report`], in its order.
    pub reported: Vec<f64>,
}

pub(crate) struct Loaded {
    pub(crate) inst: InstanceCS,
    pub(crate) _import: Box<Fmi2Import>,
}

pub(crate) fn load(path: &Path, name: &str) -> Result<Loaded> {
    load_with(path, name, false)
}

/// As [`load`], with the FMU's logging on (its warnings reach [`crate::fmu_log`]).
pub(crate) fn load_with(path: &Path, name: &str, logging_on: bool) -> Result<Loaded> {
    use crate::guard::{caught, is_identifier};
    // The library an FMU names must be inside its archive: a modelIdentifier that is
    // not an identifier ("../../x") would load one from elsewhere.
    let xml = fmi2_export::docs::read_description(path).map_err(anyhow::Error::msg)?;
    let md = <fmi::fmi2::schema::Fmi2ModelDescription as std::str::FromStr>::from_str(&xml)
        .map_err(|e| anyhow!("{}: modelDescription.xml: {e}", path.display()))?;
    let Some(cs) = &md.co_simulation else {
        bail!("{}: not a Co-Simulation FMU", path.display());
    };
    if !is_identifier(&cs.model_identifier) {
        bail!(
            "{}: modelIdentifier {:?} is not an identifier (FMI 2.0: the name of its library, \
             which must be inside the archive)",
            path.display(),
            cs.model_identifier.chars().take(80).collect::<String>()
        );
    }
    let import: Box<Fmi2Import> = Box::new(
        caught(|| fmi::import::from_path(path))
            .map_err(|p| anyhow!("loading {}: {p}", path.display()))?
            .with_context(|| format!("loading {}", path.display()))?,
    );
    let inst = caught(|| import.instantiate_cs(name, false, logging_on))
        .map_err(|p| {
            anyhow!(
                "{}: its library cannot be used as an FMI 2.0 Co-Simulation library ({p})",
                path.display()
            )
        })?
        .map_err(|e| anyhow!("fmi2Instantiate of {}: {e}", path.display()))?;
    Ok(Loaded {
        inst,
        _import: import,
    })
}

fn vr(md: &fmi::fmi2::schema::Fmi2ModelDescription, name: &str) -> Result<u32> {
    md.model_variables
        .variables
        .iter()
        .find(|v| v.name == name)
        .map(|v| v.value_reference)
        .ok_or_else(|| anyhow!("no variable {name}"))
}

/// Run the loop once with `reference` on `data` (2 kHz).
pub fn run_loop(
    plant_fmu: &Path,
    ctrl_fmu: &Path,
    data: &HeartData,
    data_path: &Path,
    reference: &str,
    warmup: f64,
    duration: f64,
) -> Result<LoopResult> {
    let opt = LoopOptions::default();
    run_loop_with(
        plant_fmu, ctrl_fmu, data, data_path, reference, warmup, duration, opt,
    )
}

/// As [`run_loop`], with options.
#[allow(clippy::too_many_arguments)]
pub fn run_loop_with(
    plant_fmu: &Path,
    ctrl_fmu: &Path,
    data: &HeartData,
    data_path: &Path,
    reference: &str,
    warmup: f64,
    duration: f64,
    opt: LoopOptions,
) -> Result<LoopResult> {
    let h = 1.0 / data.sample_rate;
    let end = opt.at_end.unwrap_or(AtEnd::Stop);
    let poi_at = |k: usize| {
        data.at_extended(k as f64 * h, end, DEFAULT_CROSSFADE)
            .unwrap_or([f64::NAN; 3])
    };
    let mut plant = load(plant_fmu, "plant")?;
    let mut ctrl = load(ctrl_fmu, "controller")?;
    let names = |base: &str| [1, 2, 3].map(|i| format!("{base}[{i}]"));
    let (pmd, cmd) = (
        plant._import.model_description(),
        ctrl._import.model_description(),
    );
    let find = |md: &fmi::fmi2::schema::Fmi2ModelDescription, base: &str| -> Result<[u32; 3]> {
        let n = names(base);
        Ok([vr(md, &n[0])?, vr(md, &n[1])?, vr(md, &n[2])?])
    };
    let (p_q, p_qd, p_ee, p_tau) = (
        find(pmd, "q_enc")?,
        find(pmd, "qd")?,
        find(pmd, "p_ee")?,
        find(pmd, "tau")?,
    );
    let (c_poi, c_q, c_qd, c_tau) = (
        find(cmd, "poi")?,
        find(cmd, "q")?,
        find(cmd, "qd")?,
        find(cmd, "tau")?,
    );
    let c_status = [vr(cmd, "mpc_status")?, vr(cmd, "in_fallback")?];
    fn e(what: &'static str) -> impl Fn(fmi::fmi2::Fmi2Error) -> anyhow::Error {
        move |err| anyhow!("{what}: {err}")
    }
    for (inst, what) in [(&mut plant.inst, "plant"), (&mut ctrl.inst, "controller")] {
        Common::setup_experiment(inst, None, 0.0, None).map_err(e(what))?;
        Common::enter_initialization_mode(inst).map_err(e(what))?;
    }
    let abs = std::fs::canonicalize(data_path).unwrap_or_else(|_| data_path.to_path_buf());
    let strings = [
        CString::new(reference).expect("no NUL"),
        CString::new(abs.display().to_string()).expect("no NUL"),
    ];
    ctrl.inst
        .set_string(&[0, 1], &strings)
        .map_err(e("controller reference"))?;
    ctrl.inst
        .set_real(&[vr(cmd, "step")?], &[h])
        .map_err(e("controller step"))?;
    ctrl.inst
        .set_integer(&[vr(cmd, "at_end")?], &[end.code()])
        .map_err(e("controller at_end"))?;
    if let Some(f) = opt.factor {
        ctrl.inst
            .set_integer(&[vr(cmd, "factor")?], &[f])
            .map_err(e("controller factor"))?;
    }
    // The record's further channels go to the controller's aux inputs (the heart FMU's
    // aux outputs in an FMI tool), at most MAX_AUX_CHANNELS; a --param aux_channels=
    // overrides.
    use predictor::controller::MAX_AUX_CHANNELS;
    let n_aux = data.channel_count().min(MAX_AUX_CHANNELS);
    static SAID: std::sync::Once = std::sync::Once::new();
    if data.channel_count() > MAX_AUX_CHANNELS {
        SAID.call_once(|| {
            eprintln!(
                "{}: {} further channels, the controller takes the first {MAX_AUX_CHANNELS}",
                data_path.display(),
                data.channel_count()
            )
        });
    }
    let c_aux: Vec<u32> = (1..=n_aux)
        .map(|k| vr(cmd, &format!("aux[{k}]")))
        .collect::<Result<_>>()?;
    if n_aux > 0 {
        ctrl.inst
            .set_integer(&[vr(cmd, "aux_channels")?], &[n_aux as i32])
            .map_err(e("controller aux_channels"))?;
    }
    let mut aux = vec![f64::NAN; n_aux];
    if !opt.params.is_empty() {
        let declared =
            fmi2_export::docs::declared_variables(&crate::proxy_fmu::read_description(ctrl_fmu)?)
                .map_err(anyhow::Error::msg)?;
        for (name, value) in &opt.params {
            check_param(&declared, name, value)?;
            set_param(&mut ctrl.inst, cmd, "controller", name, value)?;
        }
    }
    for (inst, what) in [(&mut plant.inst, "plant"), (&mut ctrl.inst, "controller")] {
        Common::exit_initialization_mode(inst).map_err(e(what))?;
    }
    // The controller works in the data frame with the robot's origin (the tip at q = 0)
    // at `base`: the error is scored in the data frame, tip + base against the POI.
    let mut base = [0.0; 3];
    let c_base: Vec<u32> = (1..=3)
        .map(|k| vr(cmd, &format!("base[{k}]")))
        .collect::<Result<_>>()?;
    ctrl.inst
        .get_real(&c_base, &mut base)
        .map_err(e("controller base"))?;
    let steps = match end {
        AtEnd::Stop => ((duration / h).round() as usize).min(data.len() - 1),
        AtEnd::Hold | AtEnd::Loop => (duration / h).round() as usize,
    };
    let (mut sq, mut max, mut count, mut constrained) = (0.0, 0.0f64, 0usize, 0usize);
    let (mut q, mut qd, mut tip, mut tau) = ([0.0; 3], [0.0; 3], [0.0; 3], [0.0; 3]);
    let mut status = [0, 0];
    let mut fallback_steps = 0usize;
    let mut trace = Vec::new();
    let start = Instant::now();
    for k in 0..steps {
        let t = k as f64 * h;
        if opt.realtime {
            let due = std::time::Duration::from_secs_f64(t);
            let now = start.elapsed();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
        plant.inst.get_real(&p_q, &mut q).map_err(e("plant q"))?;
        plant.inst.get_real(&p_qd, &mut qd).map_err(e("plant qd"))?;
        ctrl.inst
            .set_real(&c_poi, &poi_at(k))
            .map_err(e("controller poi"))?;
        if n_aux > 0 {
            data.channels_at_extended(k as f64 * h, end, DEFAULT_CROSSFADE, &mut aux);
            ctrl.inst
                .set_real(&c_aux, &aux)
                .map_err(e("controller aux"))?;
        }
        ctrl.inst.set_real(&c_q, &q).map_err(e("controller q"))?;
        ctrl.inst.set_real(&c_qd, &qd).map_err(e("controller qd"))?;
        ctrl.inst
            .do_step(t, h, true)
            .map_err(e("controller doStep"))?;
        ctrl.inst
            .get_real(&c_tau, &mut tau)
            .map_err(e("controller tau"))?;
        ctrl.inst
            .get_integer(&c_status, &mut status)
            .map_err(e("controller status"))?;
        plant.inst.set_real(&p_tau, &tau).map_err(e("plant tau"))?;
        plant.inst.do_step(t, h, true).map_err(e("plant doStep"))?;
        plant
            .inst
            .get_real(&p_ee, &mut tip)
            .map_err(e("plant p_ee"))?;
        let target = match &opt.truth {
            Some(tr) => tr
                .at_extended((k + 1) as f64 * h, end, DEFAULT_CROSSFADE)
                .unwrap_or([f64::NAN; 3]),
            None => poi_at(k + 1),
        };
        if t + h >= warmup && target[0].is_finite() {
            let err: f64 = (0..3).map(|a| (tip[a] + base[a] - target[a]).powi(2)).sum();
            sq += err;
            max = max.max(err.sqrt());
            count += 1;
            if status[0] != 0 {
                constrained += 1;
            }
            if status[1] != 0 {
                fallback_steps += 1;
            }
            if opt.trace {
                trace.push((t + h, err.sqrt(), target[0]));
            }
        }
    }
    let mut reported = Vec::new();
    for name in &opt.report {
        use fmi::fmi2::schema::ScalarVariableElement as E;
        let v = cmd
            .model_variables
            .variables
            .iter()
            .find(|v| &v.name == name)
            .ok_or_else(|| anyhow!("the controller has no variable {name}"))?;
        let vr = [v.value_reference];
        reported.push(match v.elem {
            E::Integer(_) => {
                let mut x = [0];
                ctrl.inst.get_integer(&vr, &mut x).map_err(e("report"))?;
                x[0] as f64
            }
            _ => {
                let mut x = [0.0];
                ctrl.inst.get_real(&vr, &mut x).map_err(e("report"))?;
                x[0]
            }
        });
    }
    if count == 0 {
        bail!(
            "{}: no step was scored ({reference}): after the {} s warm-up every sample is a \
             dropout, or the run ended",
            data_path.display(),
            fmt_s(warmup)
        );
    }
    Ok(LoopResult {
        reported,
        reference: reference.to_string(),
        rms_mm: (sq / count as f64).sqrt(),
        max_mm: max,
        steps,
        wall_s: start.elapsed().as_secs_f64(),
        constrained_steps: constrained,
        fallback_steps,
        scored_steps: count,
        trace,
    })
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

/// Table I as the paper reports it: a closing mark at its simulated exact-reference
/// figure and the clinical target.
fn table1_plot(path: &Path, title: &str, bars: Vec<crate::report::Bar>) -> Result<()> {
    crate::report::bar_plot(
        path,
        title,
        "RMS end-effector error (mm)",
        &bars,
        &[
            ("paper, exact reference (sim.) 0.283 mm".into(), 0.283),
            ("clinical target 0.25 mm".into(), 0.25),
        ],
    )
}

pub fn run(a: &SimulateArgs) -> Result<()> {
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
    let mut rows = Vec::new();
    for r in &refs {
        let mut per = Vec::new();
        for rec in &recs {
            let opt = LoopOptions {
                params: params.clone(),
                at_end: Some(at_end),
                truth: truth.clone(),
                ..LoopOptions::default()
            };
            per.push(run_loop_with(
                &plant, &ctrl, &rec.data, &rec.path, r, a.warmup, duration, opt,
            )?);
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
        figure8(a, &plant, &ctrl, data, duration, &params)?;
    }
    write_table1(a, &rows, duration)?;
    if a.json {
        print_table1_json(a, &rows, duration)
    } else {
        print_table1(a, &rows, duration);
        Ok(())
    }
}

/// The record's mean POI over its measured samples, mm.
fn record_centre(data: &HeartData) -> [f64; 3] {
    let mut sum = [0.0; 3];
    let mut n = 0usize;
    for p in data.p.iter().filter(|p| p.iter().all(|v| v.is_finite())) {
        (0..3).for_each(|a| sum[a] += p[a]);
        n += 1;
    }
    sum.map(|v| v / n.max(1) as f64)
}

/// The controller's base[1..3] as the --param list sets them (default 0), mm.
fn base_of(params: &[(String, String)]) -> Result<[f64; 3]> {
    let mut base = [0.0; 3];
    for (n, v) in params {
        for (i, b) in base.iter_mut().enumerate() {
            if *n == format!("base[{}]", i + 1) {
                *b = v
                    .parse()
                    .map_err(|_| anyhow!("--param {n}={v}: not a number"))?;
            }
        }
    }
    Ok(base)
}

/// Whether the record, seen from `base`, lies where the PHANToM can reach without its
/// stops (a record off the workspace gets the arm pressed on a stop and an error of
/// millimetres, whatever the predictor): a warning naming the share of samples out of
/// reach, or None. Every 20th measured sample is tried by inverse kinematics.
fn workspace_warning(data: &HeartData, base: &[f64; 3]) -> Option<String> {
    use plant::PhantomParams;
    let p = PhantomParams::DEFAULT;
    let (l1, l2) = (p.inertial.l1, p.inertial.l2);
    let (mut tried, mut out) = (0usize, 0usize);
    for y in data
        .p
        .iter()
        .step_by(20)
        .filter(|y| y.iter().all(|v| v.is_finite()))
    {
        tried += 1;
        let r = nalgebra::Vector3::from([0, 1, 2].map(|a| (y[a] - base[a]) * 1e-3));
        let ok = plant::kinematics::inverse(l1, l2, &r)
            .is_some_and(|q| p.stops.allow(&[q[0], q[1], q[2]]));
        if !ok {
            out += 1;
        }
    }
    (out > 0).then(|| {
        let c = record_centre(data);
        format!(
            "{:.0}% of the record lies outside the PHANToM's workspace seen from base \
             ({}, {}, {}) mm (its centre ({:.1}, {:.1}, {:.1}) mm): the arm will sit on its \
             stops there; --center puts the record's centre at the workspace's, or set \
             --param base[1..3]",
            100.0 * out as f64 / tried.max(1) as f64,
            base[0],
            base[1],
            base[2],
            c[0],
            c[1],
            c[2]
        )
    })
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
            "history" | "order" => (
                kinds.iter().any(|k| k.has_order()),
                "the RLS and NLMS predictors that take it (not rls-bank, krls)",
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

/// One reference's runs (one per record) and what Table I shows of them.
struct Summary {
    reference: String,
    runs: Vec<LoopResult>,
    /// RMS per record, mm; their mean and 95% half-width (NaN for one record).
    rms: Vec<f64>,
    mean: f64,
    ci95: f64,
    /// The largest error of any step, mm.
    max: f64,
    /// Simulated seconds per wall second, and the share of steps with a limit active.
    realtime: f64,
    constrained: f64,
    /// Share of the counted steps in the fallback (the held measurement as reference).
    fallback: f64,
}

impl Summary {
    fn of(reference: &str, runs: Vec<LoopResult>, rate: f64) -> Self {
        let rms: Vec<f64> = runs.iter().map(|r| r.rms_mm).collect();
        let (mean, ci95) = crate::report::mean_ci(&rms);
        let steps: usize = runs.iter().map(|r| r.steps).sum();
        let wall: f64 = runs.iter().map(|r| r.wall_s).sum();
        let cons: usize = runs.iter().map(|r| r.constrained_steps).sum();
        let fb: usize = runs.iter().map(|r| r.fallback_steps).sum();
        let scored: usize = runs.iter().map(|r| r.scored_steps).sum();
        Summary {
            fallback: fb as f64 / scored.max(1) as f64,
            reference: reference.to_string(),
            max: runs.iter().map(|r| r.max_mm).fold(0.0, f64::max),
            realtime: steps as f64 / rate / wall,
            constrained: cons as f64 / steps.max(1) as f64,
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
fn write_table1(a: &SimulateArgs, rows: &[Summary], duration: f64) -> Result<()> {
    use crate::report::Bar;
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
    let bars = rows
        .iter()
        .map(|r| Bar {
            label: r.reference.clone(),
            value: r.mean,
            interval: seeded.then_some((r.mean - r.ci95, r.mean + r.ci95)),
        })
        .collect();
    let svg = a.out.join("table1.svg");
    table1_plot(
        &svg,
        &format!(
            "Table I: closed loop, {}, {duration:.0} s, after {} s",
            table1_source(a),
            a.warmup
        ),
        bars,
    )?;
    eprintln!("wrote {}, {}", csv_path.display(), svg.display());
    Ok(())
}

fn print_table1_json(a: &SimulateArgs, rows: &[Summary], duration: f64) -> Result<()> {
    let v: Vec<serde_json::Value> = rows
        .iter()
        .map(|r| {
            let mut o = serde_json::json!({"reference": r.reference, "rms_mm": r.mean,
                "max_mm": r.max, "steps": r.runs[0].steps,
                "wall_s": r.runs.iter().map(|p| p.wall_s).sum::<f64>(),
                "realtime_factor": r.realtime, "constrained_fraction": r.constrained,
                "fallback_fraction": r.fallback});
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

fn print_table1(a: &SimulateArgs, rows: &[Summary], duration: f64) {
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
            "{:<16} {:>9} {:>9} {:>9} {:>14} {:>9} {:>12}",
            "reference", "RMS mean", "95% CI", "max", "limits active", "fallback", "sim s/wall s"
        );
    } else {
        println!(
            "{:<16} {:>9} {:>9} {:>14} {:>9} {:>12}",
            "reference", "RMS", "max", "limits active", "fallback", "sim s/wall s"
        );
    }
    for r in rows {
        let ci = if seeded {
            format!(" {:>9.4}", r.ci95)
        } else {
            String::new()
        };
        println!(
            "{:<16} {:>9.4}{ci} {:>9.4} {:>13.1}% {:>8.1}% {:>12.1}",
            r.reference,
            r.mean,
            r.max,
            100.0 * r.constrained,
            100.0 * r.fallback,
            r.realtime
        );
    }
}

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
fn sweep_param(
    a: &SimulateArgs,
    plant: &Path,
    ctrl: &Path,
    data: &HeartData,
    duration: f64,
    spec: &str,
    refs: &[&str],
    params: &[(String, String)],
) -> Result<()> {
    use crate::report::{line_plot, Series, Table};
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
    for (text, x) in &values {
        let mut row = vec![*x];
        for r in refs {
            let mut p = params.to_vec();
            p.retain(|(n, _)| n != name);
            p.push((name.to_string(), text.clone()));
            let opt = LoopOptions {
                params: p,
                ..LoopOptions::default()
            };
            row.push(run_loop_with(plant, ctrl, data, &a.data, r, a.warmup, duration, opt)?.rms_mm);
        }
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
        .map(|(i, r)| Series {
            name: r.to_string(),
            points: xs
                .iter()
                .zip(t.column(&cols[i + 1]))
                .map(|(x, y)| (*x, y))
                .collect(),
            dotted: false,
        })
        .collect();
    line_plot(
        &a.out.join(format!("{stem}.svg")),
        &format!("Closed loop: error against {name}"),
        &if log {
            format!("log10 {name}")
        } else {
            name.to_string()
        },
        "RMS end-effector error (mm)",
        &series,
    )?;
    print_sweep(a, &t.to_text());
    eprintln!("wrote {}/{stem}.csv, {stem}.svg", a.out.display());
    Ok(())
}

/// The closed-loop downsampling sweep (the paper's Figure 7 is measured in closed loop).
fn sweep(
    a: &SimulateArgs,
    plant: &Path,
    ctrl: &Path,
    data: &HeartData,
    duration: f64,
    list: &str,
    params: &[(String, String)],
) -> Result<()> {
    use crate::report::{line_plot, Series, Table};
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
    for f in factors {
        if !(1..=100).contains(&f) {
            bail!("--sweep-factor {f}: must be in [1, 100]");
        }
        let opt = LoopOptions {
            factor: Some(f),
            params: params.to_vec(),
            ..LoopOptions::default()
        };
        let r = run_loop_with(
            plant,
            ctrl,
            data,
            &a.data,
            "rls-correlated",
            a.warmup,
            duration,
            opt,
        )?;
        t.rows.push(vec![
            f as f64,
            data.sample_rate / f as f64,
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
        "Closed loop: error against downsampling factor",
        "downsampling factor D",
        "RMS end-effector error (mm)",
        &[Series {
            name: "rls-correlated".into(),
            points: pts,
            dotted: false,
        }],
    )?;
    print_sweep(a, &t.to_text());
    Ok(())
}

/// The window Figure 8 shows, s (the paper's).
const FIG8_START: f64 = 20.0;
const FIG8_END: f64 = 25.0;

/// Seconds for a message: short whatever the number (1e308, not 309 digits).
fn fmt_s(x: f64) -> String {
    fmi2_export::variable::format_real(x)
}

/// Figure 8: error magnitude over time with the reference's x superimposed.
fn figure8(
    a: &SimulateArgs,
    plant: &Path,
    ctrl: &Path,
    data: &HeartData,
    duration: f64,
    params: &[(String, String)],
) -> Result<()> {
    use crate::report::{line_plot, Series, Table};
    let opt = LoopOptions {
        trace: true,
        params: params.to_vec(),
        ..LoopOptions::default()
    };
    let mut t = Table::new(
        "Figure 8: error magnitude (mm) over time and the POI's x (mm)",
        &["t", "error_exact", "error_rls", "poi_x"],
    );
    let ex = run_loop_with(
        plant,
        ctrl,
        data,
        &a.data,
        "exact",
        a.warmup,
        duration,
        opt.clone(),
    )?;
    let rl = run_loop_with(
        plant,
        ctrl,
        data,
        &a.data,
        "rls-correlated",
        a.warmup,
        duration,
        opt,
    )?;
    let (t0, t1) = (FIG8_START, FIG8_END);
    let mut s = [Vec::new(), Vec::new(), Vec::new()];
    for (e, r) in ex.trace.iter().zip(&rl.trace).step_by(4) {
        if (t0..t1).contains(&e.0) {
            t.rows.push(vec![e.0, e.1, r.1, e.2]);
            s[0].push((e.0, e.1));
            s[1].push((e.0, r.1));
            s[2].push((e.0, e.2));
        }
    }
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("--out {}: cannot make the folder", a.out.display()))?;
    t.write_csv(&a.out.join("fig8.csv"))?;
    let [se, sr, sx] = s;
    line_plot(
        &a.out.join("fig8.svg"),
        "Figure 8: end-effector error magnitude and the POI's x",
        "t (s)",
        "mm",
        &[
            Series {
                name: "POI x".into(),
                points: sx,
                dotted: false,
            },
            Series {
                name: "|error|, rls-correlated".into(),
                points: sr,
                dotted: false,
            },
            Series {
                name: "|error|, exact reference".into(),
                points: se,
                dotted: false,
            },
        ],
    )?;
    eprintln!("wrote {}/fig8.csv, fig8.svg", a.out.display());
    Ok(())
}
