//! One closed loop of the plant and controller FMUs under the `fmi` crate, step by step.

use super::fmt_s;
use crate::loader::{load, value_reference as vr};
use anyhow::{anyhow, bail, Result};
use fmi::fmi2::instance::{CoSimulation, Common, InstanceCS};
use fmi::traits::FmiImport;
use predictor::heart::end::{AtEnd, DEFAULT_CROSSFADE};
use predictor::heart::HeartData;
use std::ffi::CString;
use std::path::Path;
use std::time::Instant;

/// Options of one loop beyond the reference.
#[derive(Debug, Clone, Default)]
pub struct LoopOptions {
    /// The controller's `factor` parameter (None: its default).
    pub factor: Option<i32>,
    /// Keep a [`TraceRow`] of every step.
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

/// One step of a traced run, in the data frame, mm (torques N.m): what
/// `simulate --trajectory` writes and Figure 8 draws.
#[derive(Debug, Clone, Copy)]
pub struct TraceRow {
    /// Time at the end of the step, s.
    pub t: f64,
    /// The POI the tip is scored against (the record, or `--truth`), NaN in a dropout.
    pub target: [f64; 3],
    /// The tip, tip + base.
    pub tip: [f64; 3],
    /// The controller's reference at its first MPC lead (`poi_pred`), data frame.
    pub predicted: [f64; 3],
    /// The joint torques commanded this step.
    pub tau: [f64; 3],
    /// |tip - target|, NaN where the target is not known.
    pub error: f64,
    /// Whether the step counts in the statistics (after the warm-up, not a dropout).
    pub scored: bool,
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
    /// Counted steps with the arm past a stop (the plant's exact joint angles outside
    /// its joint limits, the coupled q2 - q3 included).
    pub stop_steps: usize,
    /// Every step's [`TraceRow`] where [`LoopOptions::trace`] asked for them.
    pub trace: Vec<TraceRow>,
    /// The values of [`LoopOptions::report`], in its order.
    pub reported: Vec<f64>,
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
    let (p_q, p_q_exact, p_qd, p_ee, p_tau) = (
        find(pmd, "q_enc")?,
        find(pmd, "q")?,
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
        .set_string(&[vr(cmd, "reference")?, vr(cmd, "data_file")?], &strings)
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
    let stops = plant_stops(&mut plant.inst, pmd)?;
    let steps = match end {
        AtEnd::Stop => ((duration / h).round() as usize).min(data.len() - 1),
        AtEnd::Hold | AtEnd::Loop => (duration / h).round() as usize,
    };
    let (mut sq, mut max, mut count, mut constrained) = (0.0, 0.0f64, 0usize, 0usize);
    let (mut q, mut qd, mut tip, mut tau) = ([0.0; 3], [0.0; 3], [0.0; 3], [0.0; 3]);
    let mut status = [0, 0];
    let (mut fallback_steps, mut stop_steps) = (0usize, 0usize);
    let mut q_exact = [0.0; 3];
    let mut trace = Vec::new();
    let c_pred: Vec<u32> = (1..=3)
        .map(|k| vr(cmd, &format!("poi_pred[{k}]")))
        .collect::<Result<_>>()?;
    let mut predicted = [f64::NAN; 3];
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
        let err: f64 = (0..3).map(|a| (tip[a] + base[a] - target[a]).powi(2)).sum();
        let scored = t + h >= warmup && target[0].is_finite();
        if opt.trace {
            ctrl.inst
                .get_real(&c_pred, &mut predicted)
                .map_err(e("controller poi_pred"))?;
            trace.push(TraceRow {
                t: t + h,
                target,
                tip: [0, 1, 2].map(|a| tip[a] + base[a]),
                predicted,
                tau,
                error: err.sqrt(),
                scored,
            });
        }
        if scored {
            sq += err;
            max = max.max(err.sqrt());
            count += 1;
            if status[0] != 0 {
                constrained += 1;
            }
            if status[1] != 0 {
                fallback_steps += 1;
            }
            plant
                .inst
                .get_real(&p_q_exact, &mut q_exact)
                .map_err(e("plant q"))?;
            if !stops.contains(&q_exact) {
                stop_steps += 1;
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
        stop_steps,
        trace,
    })
}

/// The plant's stops as its parameters set them (after initialization).
fn plant_stops(
    inst: &mut InstanceCS,
    md: &fmi::fmi2::schema::Fmi2ModelDescription,
) -> Result<plant::params::Stops> {
    let mut s = plant::params::Stops::DEFAULT;
    let mut get = |name: &str| -> Result<f64> {
        let mut x = [0.0];
        inst.get_real(&[vr(md, name)?], &mut x)
            .map_err(|err| anyhow!("plant {name}: {err}"))?;
        Ok(x[0])
    };
    for j in 0..3 {
        s.q_min[j] = get(&format!("q_min[{}]", j + 1))?;
        s.q_max[j] = get(&format!("q_max[{}]", j + 1))?;
    }
    s.q23_min = get("q23_min")?;
    s.q23_max = get("q23_max")?;
    Ok(s)
}
