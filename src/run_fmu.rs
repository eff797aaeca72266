//! `armc run-fmu`: step any FMI 2.0 Co-Simulation FMU at a fixed communication step
//! with inputs from a CSV and write every output as CSV: the project's own master for
//! one FMU (what `fmpy simulate` does), on whichever platform armc runs. It is how the
//! win64 binaries are compared with the linux64 ones (armc.exe under wine).
//!
//! Master algorithm: instantiate, setupExperiment(0, stop), enterInitializationMode,
//! set the `--param`s, set the inputs at t = 0, exitInitializationMode, write the row of
//! t = 0; then at every step k: set the inputs at t_k, doStep(t_k, h), write the row of
//! t_k + h. An input's value at t is the CSV row with the largest time <= t (sample and
//! hold; before the first row, the variable keeps its start value).

use crate::simulate::{load, parse_params, set_param};
use anyhow::{anyhow, bail, Context as _, Result};
use fmi::fmi2::instance::{CoSimulation, Common};
use fmi::fmi2::schema::{Causality, ScalarVariableElement as E};
use fmi::traits::FmiImport as _;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct RunFmuArgs {
    /// The Co-Simulation FMU: a path to an .fmu, or a project FMU's model identifier
    /// (phantom_plant, armc_controller, armc_heart, armc_controller_proxy)
    pub fmu: String,
    /// Inputs as CSV: a `time` column (s, increasing) and one column per Real, Integer
    /// or Boolean input, named as in the model description; sample and hold
    #[arg(long)]
    pub input: Option<PathBuf>,
    /// Set a parameter, NAME=VALUE (repeatable)
    #[arg(long = "param", value_name = "NAME=VALUE")]
    pub params: Vec<String>,
    /// Communication step size, s, in (0, 1] [default: the FMU's DefaultExperiment
    /// stepSize]
    #[arg(long)]
    pub step: Option<f64>,
    /// Stop time, s, in (0, 3600] [default: the FMU's DefaultExperiment stopTime]
    #[arg(long)]
    pub stop_time: Option<f64>,
    /// Write the outputs here (CSV: time and every output, full precision) instead of
    /// standard output
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// At most this many communication steps in one run (a bound on the loop).
pub const MAX_STEPS: usize = 10_000_000;

/// One input variable's column.
struct Column {
    name: String,
    vr: u32,
    kind: Kind,
}

#[derive(Clone, Copy, PartialEq)]
enum Kind {
    Real,
    Integer,
    Boolean,
}

/// The input CSV: the times and, per row, one value per column (as f64; Integer and
/// Boolean checked to be whole numbers, 0/1).
struct Inputs {
    columns: Vec<Column>,
    times: Vec<f64>,
    rows: Vec<Vec<f64>>,
}

fn kind_of(elem: &E) -> Option<Kind> {
    match elem {
        E::Real(_) => Some(Kind::Real),
        E::Integer(_) | E::Enumeration => Some(Kind::Integer),
        E::Boolean(_) => Some(Kind::Boolean),
        E::String => None,
    }
}

fn read_inputs(path: &Path, md: &fmi::fmi2::schema::Fmi2ModelDescription) -> Result<Inputs> {
    let shown = path.display();
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_path(path)
        .with_context(|| format!("reading {shown}"))?;
    let names: Vec<String> = reader
        .headers()
        .with_context(|| format!("{shown}:1: the header"))?
        .iter()
        .map(str::to_string)
        .collect();
    if names.first().map(String::as_str) != Some("time") {
        bail!(
            "{shown}:1: the first column must be `time`, found {:?}",
            names.first().map(String::as_str).unwrap_or("")
        );
    }
    let mut columns: Vec<Column> = Vec::new();
    for (i, name) in names.iter().enumerate().skip(1) {
        let field = i + 1;
        let v = md
            .model_variables
            .variables
            .iter()
            .find(|v| v.name == *name)
            .ok_or_else(|| anyhow!("{shown}:1: field {field}: the FMU has no variable {name:?}"))?;
        if v.causality != Causality::Input {
            bail!(
                "{shown}:1: field {field} ({name}): not an input of the FMU but {:?}",
                v.causality
            );
        }
        let kind = kind_of(&v.elem).ok_or_else(|| {
            anyhow!("{shown}:1: field {field} ({name}): a String input, not taken from a CSV")
        })?;
        if columns.iter().any(|c| c.name == *name) {
            bail!("{shown}:1: field {field} ({name}): given twice");
        }
        columns.push(Column {
            name: name.clone(),
            vr: v.value_reference,
            kind,
        });
    }
    let (mut times, mut rows) = (Vec::new(), Vec::new());
    for record in reader.records() {
        let record = record.with_context(|| format!("reading {shown}"))?;
        let line = record.position().map_or(0, |p| p.line());
        let num = |j: usize| -> Result<f64> {
            let text = record.get(j).unwrap_or("");
            text.parse::<f64>().map_err(|_| {
                anyhow!(
                    "{shown}:{line}: field {} ({}): {text:?} is not a number",
                    j + 1,
                    names[j]
                )
            })
        };
        let t = num(0)?;
        if !t.is_finite() || times.last().is_some_and(|&last| t <= last) {
            bail!("{shown}:{line}: field 1 (time): {t} does not increase");
        }
        let mut row = Vec::with_capacity(columns.len());
        for (j, c) in columns.iter().enumerate() {
            let x = num(j + 1)?;
            let ok = match c.kind {
                Kind::Real => true,
                Kind::Integer => x.fract() == 0.0 && x.abs() <= i32::MAX as f64,
                Kind::Boolean => x == 0.0 || x == 1.0,
            };
            if !ok {
                bail!(
                    "{shown}:{line}: field {} ({}): {x} is not {}",
                    j + 2,
                    c.name,
                    if c.kind == Kind::Boolean {
                        "0 or 1"
                    } else {
                        "an integer"
                    }
                );
            }
            row.push(x);
        }
        times.push(t);
        rows.push(row);
    }
    Ok(Inputs {
        columns,
        times,
        rows,
    })
}

impl Inputs {
    /// The row in force at time t (None before the first).
    fn at(&self, t: f64) -> Option<&[f64]> {
        let n = self.times.partition_point(|&ti| ti <= t + 1e-12);
        n.checked_sub(1).map(|i| self.rows[i].as_slice())
    }
}

/// Resolve `fmu` to a path: an existing file, else a project FMU.
fn fmu_path(fmu: &str) -> Result<PathBuf> {
    let p = Path::new(fmu);
    if p.is_file() || fmu.ends_with(".fmu") {
        return Ok(p.to_path_buf());
    }
    crate::fmus::project_fmu(fmu)
}

/// Run the FMU as the arguments say; the number of steps taken.
pub fn run(a: &RunFmuArgs) -> Result<usize> {
    let path = fmu_path(&a.fmu)?;
    let params = parse_params(&a.params)?;
    let mut fmu = load(&path, "run-fmu")?;
    let md = fmu._import.model_description();
    let de = md.default_experiment.as_ref();
    let h = a.step.or(de.and_then(|d| d.step_size)).ok_or_else(|| {
        anyhow!(
            "{}: no DefaultExperiment stepSize; give --step",
            path.display()
        )
    })?;
    let stop = a
        .stop_time
        .or(de.and_then(|d| d.stop_time))
        .ok_or_else(|| {
            anyhow!(
                "{}: no DefaultExperiment stopTime; give --stop-time",
                path.display()
            )
        })?;
    if !(h > 0.0 && h <= 1.0) {
        bail!("--step {h}: must be in (0, 1] s");
    }
    if !(stop > 0.0 && stop <= 3600.0) {
        bail!("--stop-time {stop}: must be in (0, 3600] s");
    }
    let steps = (stop / h - 1e-9).ceil() as usize;
    if steps > MAX_STEPS {
        bail!("--stop-time {stop} / --step {h}: {steps} steps, at most {MAX_STEPS}");
    }
    let inputs = match &a.input {
        Some(p) => Some(read_inputs(p, md)?),
        None => None,
    };
    let outputs: Vec<(String, u32, Kind)> = md
        .model_variables
        .variables
        .iter()
        .filter(|v| v.causality == Causality::Output)
        .filter_map(|v| kind_of(&v.elem).map(|k| (v.name.clone(), v.value_reference, k)))
        .collect();
    let e = |what: &'static str| move |err: fmi::fmi2::Fmi2Error| anyhow!("{what}: {err}");
    let inst = &mut fmu.inst;
    Common::setup_experiment(inst, None, 0.0, Some(stop)).map_err(e("fmi2SetupExperiment"))?;
    Common::enter_initialization_mode(inst).map_err(e("fmi2EnterInitializationMode"))?;
    for (name, value) in &params {
        set_param(inst, md, "FMU", name, value)?;
    }
    let set_inputs = |inst: &mut fmi::fmi2::instance::InstanceCS, t: f64| -> Result<()> {
        let Some(inp) = &inputs else { return Ok(()) };
        let Some(row) = inp.at(t) else { return Ok(()) };
        for (c, &x) in inp.columns.iter().zip(row) {
            let r = match c.kind {
                Kind::Real => inst.set_real(&[c.vr], &[x]).map(|_| ()),
                Kind::Integer => inst.set_integer(&[c.vr], &[x as i32]).map(|_| ()),
                Kind::Boolean => inst.set_boolean(&[c.vr], &[x as i32]).map(|_| ()),
            };
            r.map_err(|err| {
                anyhow!(
                    "input {} = {x} at t = {t} s: refused by the FMU ({err})",
                    c.name
                )
            })?;
        }
        Ok(())
    };
    set_inputs(inst, 0.0)?;
    Common::exit_initialization_mode(inst).map_err(e("fmi2ExitInitializationMode"))?;

    let sink: Box<dyn std::io::Write> = match &a.out {
        Some(p) => {
            if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
            }
            Box::new(std::fs::File::create(p).with_context(|| format!("writing {}", p.display()))?)
        }
        None => Box::new(std::io::stdout().lock()),
    };
    // Quoted where a name needs it (`tau_plan[1,1]`); reals in Rust's shortest form
    // that reads back to the same bits.
    let mut sink = csv::Writer::from_writer(std::io::BufWriter::new(sink));
    sink.write_record(std::iter::once("time").chain(outputs.iter().map(|o| o.0.as_str())))?;
    let mut row: Vec<String> = Vec::with_capacity(outputs.len() + 1);
    let mut write_row = |inst: &mut fmi::fmi2::instance::InstanceCS,
                         t: f64,
                         sink: &mut csv::Writer<_>|
     -> Result<()> {
        row.clear();
        row.push(t.to_string());
        for &(ref name, vr, kind) in &outputs {
            let text = match kind {
                Kind::Real => {
                    let mut x = [0.0];
                    inst.get_real(&[vr], &mut x)
                        .map_err(|err| anyhow!("reading {name}: {err}"))?;
                    x[0].to_string()
                }
                Kind::Integer | Kind::Boolean => {
                    let mut x = [0];
                    let r = if kind == Kind::Integer {
                        inst.get_integer(&[vr], &mut x).map(|_| ())
                    } else {
                        inst.get_boolean(&[vr], &mut x).map(|_| ())
                    };
                    r.map_err(|err| anyhow!("reading {name}: {err}"))?;
                    x[0].to_string()
                }
            };
            row.push(text);
        }
        sink.write_record(&row)?;
        Ok(())
    };
    write_row(inst, 0.0, &mut sink)?;
    for k in 0..steps {
        let t = k as f64 * h;
        let step = h.min(stop - t);
        set_inputs(inst, t)?;
        inst.do_step(t, step, true)
            .map_err(|err| anyhow!("fmi2DoStep at t = {t} s: {err}"))?;
        write_row(inst, t + step, &mut sink)?;
    }
    sink.flush()?;
    Common::terminate(inst).map_err(e("fmi2Terminate"))?;
    Ok(steps)
}
