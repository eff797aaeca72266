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

use crate::simulate::{load_with, parse_params, set_param};
use anyhow::{anyhow, bail, Context as _, Result};
use fmi::fmi2::instance::{CoSimulation, Common};
use fmi::fmi2::schema::{Causality, ScalarVariableElement as E};
use fmi::traits::FmiImport as _;
use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::rc::Rc;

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

/// The largest input CSV read (a bound on memory; a record of 2 kHz for an hour with
/// 16 columns is about 1.5 GB, so this is generous for any run of <= 3600 s).
pub const MAX_INPUT_BYTES: u64 = 512 << 20;

/// A field as an error message shows it: at most 40 characters.
fn shown(text: &str) -> String {
    let mut t: String = text.chars().take(40).collect();
    if t.len() < text.len() {
        t.push_str("...");
    }
    format!("{t:?}")
}

/// Line numbers of a file's byte offsets: every \n, \r\n or lone \r ends a line.
struct LineIndex(Vec<u64>);

impl LineIndex {
    fn of(bytes: &[u8]) -> Self {
        let mut starts = vec![0u64];
        let mut i = 0;
        while i < bytes.len() {
            match bytes[i] {
                b'\n' => starts.push(i as u64 + 1),
                b'\r' if bytes.get(i + 1) != Some(&b'\n') => starts.push(i as u64 + 1),
                _ => {}
            }
            i += 1;
        }
        LineIndex(starts)
    }

    /// The 1-based line of the record the csv reader says starts at `byte` (it may
    /// point at the line ends and blank lines before the record's first field).
    fn line(&self, bytes: &[u8], byte: u64) -> usize {
        let mut b = byte as usize;
        while matches!(bytes.get(b), Some(b'\r' | b'\n')) {
            b += 1;
        }
        self.0.partition_point(|&s| s <= b as u64)
    }
}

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
    let shown_path = path.display();
    // A regular file of bounded size, checked before reading (/dev/zero, a FIFO or a
    // huge sparse file would read without end).
    let meta = std::fs::metadata(path).with_context(|| format!("reading {shown_path}"))?;
    if !meta.is_file() {
        bail!("{shown_path}: not a regular file");
    }
    if meta.len() > MAX_INPUT_BYTES {
        bail!(
            "{shown_path}: {} bytes, more than the {MAX_INPUT_BYTES} an input file may have",
            meta.len()
        );
    }
    let bytes = std::fs::read(path).with_context(|| format!("reading {shown_path}"))?;
    let lines = LineIndex::of(&bytes);
    let shown_path = shown_path.to_string();
    let shown = &shown_path;
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(bytes.as_slice());
    let names: Vec<String> = reader
        .headers()
        .map_err(|e| anyhow!("{shown}:1: the header: {e}"))?
        .iter()
        .map(str::to_string)
        .collect();
    if names.first().map(String::as_str) != Some("time") {
        bail!(
            "{shown}:1: the first column must be `time`, found {}",
            self::shown(names.first().map(String::as_str).unwrap_or(""))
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
            .ok_or_else(|| {
                anyhow!(
                    "{shown}:1: field {field}: the FMU has no variable {}",
                    self::shown(name)
                )
            })?;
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
        let record = record.map_err(|e| {
            let line = e.position().map_or(0, |p| lines.line(&bytes, p.byte()));
            match e.kind() {
                csv::ErrorKind::UnequalLengths {
                    len, expected_len, ..
                } => anyhow!("{shown}:{line}: {len} fields, the header has {expected_len}"),
                _ => anyhow!("{shown}:{line}: {e}"),
            }
        })?;
        let line = record
            .position()
            .map_or(0, |p| lines.line(&bytes, p.byte()));
        let num = |j: usize| -> Result<f64> {
            let text = record.get(j).unwrap_or("");
            match text.parse::<f64>() {
                Ok(x) if x.is_finite() || text.eq_ignore_ascii_case("nan") => Ok(x),
                Ok(_) => bail!(
                    "{shown}:{line}: field {} ({}): {} is not a finite number",
                    j + 1,
                    names[j],
                    self::shown(text)
                ),
                Err(_) if j > 0 && matches!(text, "true" | "false") => {
                    Ok(if text == "true" { 1.0 } else { 0.0 })
                }
                Err(_) => bail!(
                    "{shown}:{line}: field {} ({}): {} is not a number",
                    j + 1,
                    names[j],
                    self::shown(text)
                ),
            }
        };
        let t = num(0)?;
        if t.is_nan() {
            bail!("{shown}:{line}: field 1 (time): NaN is not a time");
        }
        if times.last().is_some_and(|&last| t <= last) {
            bail!("{shown}:{line}: field 1 (time): {t} does not increase");
        }
        let mut row = Vec::with_capacity(columns.len());
        for (j, c) in columns.iter().enumerate() {
            let x = num(j + 1)?;
            let bad = match c.kind {
                Kind::Real => None,
                Kind::Integer if x.fract() != 0.0 || x.is_nan() => Some("not an integer"),
                Kind::Integer if x < i32::MIN as f64 || x > i32::MAX as f64 => {
                    Some("outside the 32-bit Integer range")
                }
                Kind::Integer => None,
                Kind::Boolean if x == 0.0 || x == 1.0 => None,
                Kind::Boolean => Some("not 0, 1, true or false"),
            };
            if let Some(why) = bad {
                bail!("{shown}:{line}: field {} ({}): {x} is {why}", j + 2, c.name);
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
    /// The row in force at a step starting at t (None before the first); a row within
    /// `slack` after t counts as at t (t = k h is rounded: 5 x 0.0003 < 0.0015).
    fn at(&self, t: f64, slack: f64) -> Option<&[f64]> {
        let n = self.times.partition_point(|&ti| ti <= t + slack);
        n.checked_sub(1).map(|i| self.rows[i].as_slice())
    }
}

/// Resolve `fmu` to a path: a project FMU's identifier, else a path, which must be a
/// regular file with a modelDescription.xml (said before the importer unpacks it).
fn fmu_path(fmu: &str) -> Result<PathBuf> {
    let p = Path::new(fmu);
    let is_id = !fmu.is_empty() && fmu.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
    if is_id && !p.exists() {
        return crate::fmus::project_fmu(fmu);
    }
    let meta = std::fs::metadata(p).with_context(|| format!("{}", p.display()))?;
    if !meta.is_file() {
        bail!("{}: not a regular file (an .fmu)", p.display());
    }
    let xml = fmi2_export::docs::read_description(p).map_err(anyhow::Error::msg)?;
    if xml.contains("fmiVersion=\"3.") {
        bail!(
            "{}: an FMI 3.0 FMU; run-fmu runs FMI 2.0 Co-Simulation FMUs",
            p.display()
        );
    }
    Ok(p.to_path_buf())
}

/// Where the outputs go: a file written beside nothing until the run ends (a scratch
/// file moved into place, so an interrupted or failed run leaves an existing file as it
/// was), or standard output.
enum Sink {
    File {
        tmp: tempfile::NamedTempFile,
        dest: PathBuf,
    },
    Stdout(Rc<Cell<bool>>),
}

/// Standard output that notices its reader leaving (`armc run-fmu F | head`): the
/// rest is dropped and the run ends quietly instead of failing on EPIPE.
struct Stdout(Rc<Cell<bool>>);

impl Stdout {
    fn guard(&self, r: std::io::Result<()>) -> std::io::Result<()> {
        match r {
            Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => {
                self.0.set(true);
                Ok(())
            }
            r => r,
        }
    }
}

impl std::io::Write for Stdout {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        if !self.0.get() {
            self.guard(std::io::stdout().lock().write_all(b))?;
        }
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        if self.0.get() {
            return Ok(());
        }
        self.guard(std::io::stdout().lock().flush())
    }
}

impl Sink {
    /// Whether standard output's reader has gone.
    fn reader_gone(&self) -> bool {
        matches!(self, Sink::Stdout(g) if g.get())
    }

    fn open(out: Option<&Path>, input: Option<&Path>) -> Result<Sink> {
        let Some(dest) = out else {
            return Ok(Sink::Stdout(Rc::default()));
        };
        if let (Some(i), Ok(o)) = (input, std::fs::canonicalize(dest)) {
            if std::fs::canonicalize(i).is_ok_and(|i| i == o) {
                bail!("--out {}: the --input file; give another", dest.display());
            }
        }
        if dest.is_dir() {
            bail!("--out {}: a directory", dest.display());
        }
        if let Some(dir) = dest.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        // In the command's scratch directory (removed on Ctrl-C), moved at the end.
        let tmp = tempfile::NamedTempFile::new().context("a scratch file for --out")?;
        Ok(Sink::File {
            tmp,
            dest: dest.to_path_buf(),
        })
    }

    fn writer(&self) -> Result<Box<dyn std::io::Write>> {
        Ok(match self {
            Sink::File { tmp, .. } => Box::new(tmp.reopen().context("the scratch file")?),
            Sink::Stdout(g) => Box::new(Stdout(g.clone())),
        })
    }

    /// Put the finished file in place (a rename, or a copy across file systems).
    fn finish(self) -> Result<()> {
        let Sink::File { tmp, dest } = self else {
            return Ok(());
        };
        let w = |e: std::io::Error| anyhow!("writing {}: {e}", dest.display());
        // The scratch file is private (0600); the result gets the permissions of the
        // file it replaces, or those of a new file (0644), as a plain write would.
        let perms = std::fs::metadata(&dest).ok().map(|m| m.permissions());
        match tmp.persist(&dest) {
            Ok(_) => {}
            Err(e) => {
                std::fs::copy(e.file.path(), &dest).map_err(w)?;
            }
        }
        match perms.or_else(new_file_permissions) {
            Some(p) => std::fs::set_permissions(&dest, p).map_err(w),
            None => Ok(()),
        }
    }
}

/// A new output file's permissions: rw-r--r-- on Unix (elsewhere the scratch file's
/// are a plain file's already).
fn new_file_permissions() -> Option<std::fs::Permissions> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt as _;
        Some(std::fs::Permissions::from_mode(0o644))
    }
    #[cfg(not(unix))]
    {
        None
    }
}

/// Run the FMU as the arguments say; the number of steps taken.
pub fn run(a: &RunFmuArgs) -> Result<usize> {
    let path = fmu_path(&a.fmu)?;
    let params = parse_params(&a.params)?;
    let id = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut fmu = load_with(&path, &id, true)?;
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
    let num = |x: f64| {
        if x != 0.0 && (x.abs() < 1e-4 || x.abs() >= 1e7) {
            format!("{x:e}")
        } else {
            format!("{x}")
        }
    };
    if !(h > 0.0 && h <= 1.0) {
        bail!("--step {}: must be in (0, 1] s", num(h));
    }
    if !(stop > 0.0 && stop <= 3600.0) {
        bail!("--stop-time {}: must be in (0, 3600] s", num(stop));
    }
    let ratio = stop / h;
    if ratio > MAX_STEPS as f64 {
        bail!(
            "--stop-time {} / --step {}: {} steps, at most {MAX_STEPS}",
            num(stop),
            num(h),
            num(ratio.ceil())
        );
    }
    // The last step is short if h does not divide the stop time (and one step always).
    let steps = ((ratio * (1.0 - 1e-12)).ceil() as usize).max(1);
    let out = Sink::open(a.out.as_deref(), a.input.as_deref())?;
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
        let Some(row) = inp.at(t, 1e-9 * h) else {
            return Ok(());
        };
        for (c, &x) in inp.columns.iter().zip(row) {
            let r = match c.kind {
                Kind::Real => inst.set_real(&[c.vr], &[x]).map(|_| ()),
                Kind::Integer => inst.set_integer(&[c.vr], &[x as i32]).map(|_| ()),
                Kind::Boolean => inst.set_boolean(&[c.vr], &[x as i32]).map(|_| ()),
            };
            r.map_err(|err| {
                anyhow!(
                    "{}: input {} = {x} at t = {t} s: refused by the FMU ({err})",
                    a.input
                        .as_deref()
                        .map_or(String::new(), |p| p.display().to_string()),
                    c.name
                )
            })?;
        }
        Ok(())
    };
    set_inputs(inst, 0.0)?;
    Common::exit_initialization_mode(inst).map_err(e("fmi2ExitInitializationMode"))?;

    let writer = out.writer()?;
    // Quoted where a name needs it (`tau_plan[1,1]`); reals in Rust's shortest form
    // that reads back to the same bits.
    let mut sink = csv::Writer::from_writer(std::io::BufWriter::new(writer));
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
    let mut taken = 0;
    for k in 0..steps {
        let t = k as f64 * h;
        let step = h.min(stop - t);
        set_inputs(inst, t)?;
        match inst.do_step(t, step, true) {
            Ok(_) => {}
            // The FMU ends the run (fmi2Discard with fmi2Terminated): the rows so far
            // are the result, the run ends cleanly at the last successful time.
            Err(fmi::fmi2::Fmi2Error::Discard) if inst.terminated().unwrap_or(false) => {
                let end = inst.last_successful_time().unwrap_or(t);
                eprintln!(
                    "{}: the FMU ended the run at t = {end} s (fmi2Terminated)",
                    path.display()
                );
                break;
            }
            Err(err) => bail!("fmi2DoStep at t = {t} s: {err} (the FMU's messages above say why)"),
        }
        write_row(inst, t + step, &mut sink)?;
        taken += 1;
        if out.reader_gone() {
            break;
        }
    }
    sink.flush()?;
    drop(sink);
    Common::terminate(inst).map_err(e("fmi2Terminate"))?;
    out.finish()?;
    Ok(taken)
}
