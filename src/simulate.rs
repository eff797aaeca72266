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
use predictor::heart::HeartData;
use std::ffi::CString;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct SimulateArgs {
    /// Heart-motion record driving the loop (t,x,y,z, mm); its rate must be 2 kHz
    #[arg(long, default_value = "models/heart_default.csv")]
    pub data: PathBuf,
    /// Reference sources, comma separated: exact, none, and the predictors of `predict`
    #[arg(
        long,
        default_value = "exact,rls-correlated,rls-independent,fourier-ekf,previous-cycle,nlms,none"
    )]
    pub reference: String,
    /// Seconds at the start left out of the error statistics (the arm's approach)
    #[arg(long, default_value_t = 4.0)]
    pub warmup: f64,
    /// Simulated seconds (default: the whole record)
    #[arg(long)]
    pub duration: Option<f64>,
    /// Print JSON instead of a table
    #[arg(long)]
    pub json: bool,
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
}

struct Loaded {
    inst: InstanceCS,
    _import: Box<Fmi2Import>,
}

fn load(path: &Path, name: &str) -> Result<Loaded> {
    let import: Box<Fmi2Import> = Box::new(
        fmi::import::from_path(path).with_context(|| format!("loading {}", path.display()))?,
    );
    let inst = import
        .instantiate_cs(name, false, false)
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
    let h = 1.0 / data.sample_rate;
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
    let c_status = vr(cmd, "mpc_status")?;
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
        .set_real(&[113], &[h])
        .map_err(e("controller step"))?;
    for (inst, what) in [(&mut plant.inst, "plant"), (&mut ctrl.inst, "controller")] {
        Common::exit_initialization_mode(inst).map_err(e(what))?;
    }
    let steps = ((duration / h).round() as usize).min(data.len() - 1);
    let (mut sq, mut max, mut count, mut constrained) = (0.0, 0.0f64, 0usize, 0usize);
    let (mut q, mut qd, mut tip, mut tau) = ([0.0; 3], [0.0; 3], [0.0; 3], [0.0; 3]);
    let mut status = [0];
    let start = Instant::now();
    for k in 0..steps {
        let t = k as f64 * h;
        plant.inst.get_real(&p_q, &mut q).map_err(e("plant q"))?;
        plant.inst.get_real(&p_qd, &mut qd).map_err(e("plant qd"))?;
        ctrl.inst
            .set_real(&c_poi, &data.p[k])
            .map_err(e("controller poi"))?;
        ctrl.inst.set_real(&c_q, &q).map_err(e("controller q"))?;
        ctrl.inst.set_real(&c_qd, &qd).map_err(e("controller qd"))?;
        ctrl.inst
            .do_step(t, h, true)
            .map_err(e("controller doStep"))?;
        ctrl.inst
            .get_real(&c_tau, &mut tau)
            .map_err(e("controller tau"))?;
        ctrl.inst
            .get_integer(&[c_status], &mut status)
            .map_err(e("controller status"))?;
        plant.inst.set_real(&p_tau, &tau).map_err(e("plant tau"))?;
        plant.inst.do_step(t, h, true).map_err(e("plant doStep"))?;
        plant
            .inst
            .get_real(&p_ee, &mut tip)
            .map_err(e("plant p_ee"))?;
        let target = data.p[k + 1];
        if t + h >= warmup && target[0].is_finite() {
            let err: f64 = (0..3).map(|a| (tip[a] - target[a]).powi(2)).sum();
            sq += err;
            max = max.max(err.sqrt());
            count += 1;
            if status[0] != 0 {
                constrained += 1;
            }
        }
    }
    Ok(LoopResult {
        reference: reference.to_string(),
        rms_mm: (sq / count.max(1) as f64).sqrt(),
        max_mm: max,
        steps,
        wall_s: start.elapsed().as_secs_f64(),
        constrained_steps: constrained,
    })
}

pub fn run(a: &SimulateArgs) -> Result<()> {
    let data = HeartData::read_csv(&a.data)?;
    if (data.sample_rate - 2000.0).abs() > 1e-6 {
        bail!(
            "{}: the closed loop runs at 2 kHz; this record is at {} Hz",
            a.data.display(),
            data.sample_rate
        );
    }
    let plant = crate::fmus::fmu_path("phantom_plant");
    let ctrl = crate::fmus::fmu_path("armc_controller");
    if !plant.exists() || !ctrl.exists() {
        let t = crate::fmus::targets();
        crate::fmus::build_libraries(&t)?;
        crate::fmus::bundle(&t, &crate::fmus::default_fmu_dir())?;
    }
    let duration = a.duration.unwrap_or(data.duration());
    let mut rows = Vec::new();
    for r in a.reference.split(',').map(str::trim) {
        predictor::controller::Reference::parse(r)
            .map_err(anyhow::Error::msg)
            .context("--reference")?;
        rows.push(run_loop(
            &plant, &ctrl, &data, &a.data, r, a.warmup, duration,
        )?);
    }
    if a.json {
        let v: Vec<serde_json::Value> = rows
            .iter()
            .map(|r| {
                serde_json::json!({"reference": r.reference, "rms_mm": r.rms_mm, "max_mm": r.max_mm,
                    "steps": r.steps, "wall_s": r.wall_s, "realtime_factor": r.steps as f64 / data.sample_rate / r.wall_s,
                    "constrained_fraction": r.constrained_steps as f64 / r.steps.max(1) as f64})
            })
            .collect();
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
            "data": a.data.display().to_string(), "duration_s": duration, "warmup_s": a.warmup, "results": v}))?
        );
        return Ok(());
    }
    println!(
        "Closed loop, {} ({:.0} s at 2 kHz, error after {} s): end-effector error |p_ee - poi|, mm",
        a.data.display(),
        duration,
        a.warmup
    );
    println!(
        "{:<16} {:>9} {:>9} {:>14} {:>12}",
        "reference", "RMS", "max", "limits active", "sim s/wall s"
    );
    for r in &rows {
        println!(
            "{:<16} {:>9.4} {:>9.4} {:>13.1}% {:>12.1}",
            r.reference,
            r.rms_mm,
            r.max_mm,
            100.0 * r.constrained_steps as f64 / r.steps.max(1) as f64,
            r.steps as f64 / data.sample_rate / r.wall_s
        );
    }
    Ok(())
}
