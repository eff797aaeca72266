//! What a misuse harness does to a serialized state, for the models' own tests: take a
//! real state, change one thing in its body (every float to 1e-300, 1e300, NaN, inf
//! and its negative; every integer to 0, 1, one off and the type's maximum; every
//! sequence one longer, one shorter, empty and doubled; every option emptied; every
//! call state), re-sign it as a caller can, and hand it to the instance. Each change
//! must be refused, or the instance must keep working: step, reset and start again,
//! with no panic. [`in_child`] runs a harness in a child process, so an abort (an
//! allocation failure cannot be caught) fails the test instead of killing the suite.

use crate::instance::{CallResult, Instance, Snapshot};
use crate::logger::Logger;
use crate::model::{Context, Model, StepOutcome};
use crate::state::State;
use serde_content::{Data, Number, Value};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;

/// How to run the model for the harness.
pub struct Scenario<M: Model> {
    /// Where the instance's resources are (the crate's own files, for a test).
    pub resource_dir: Option<PathBuf>,
    /// Parameters before initialization.
    pub setup: fn(&mut Instance<M>) -> CallResult,
    /// Inputs before step `k`.
    pub inputs: fn(&mut Instance<M>, usize) -> CallResult,
    /// Communication step, s.
    pub step: f64,
    /// Steps before the state is taken, and after each tampered state is restored.
    pub steps_before: usize,
    pub steps_after: usize,
}

/// What the harness saw.
#[derive(Debug, Default)]
pub struct Report {
    /// Changes tried, refused by fmi2DeSerializeFMUstate, accepted and run.
    pub tried: usize,
    pub refused: usize,
    pub accepted: usize,
    /// What went wrong: a panic, an instance that no longer resets or starts again.
    pub failures: Vec<String>,
}

fn instance<M: Model>(sc: &Scenario<M>) -> CallResult<Instance<M>> {
    let ctx = Context {
        instance_name: "tamper".into(),
        resource_dir: sc.resource_dir.clone(),
    };
    let log = Logger::new(None, std::ptr::null_mut(), "tamper", false);
    Instance::new(ctx, log, crate::description::guid::<M>())
}

fn start<M: Model>(sc: &Scenario<M>, inst: &mut Instance<M>) -> CallResult {
    inst.setup_experiment(0.0, None)?;
    inst.enter_initialization_mode()?;
    (sc.setup)(inst)?;
    inst.exit_initialization_mode()
}

fn run_steps<M: Model>(sc: &Scenario<M>, inst: &mut Instance<M>, n: usize) -> CallResult {
    for k in 0..n {
        (sc.inputs)(inst, k)?;
        let t = inst.time();
        if inst.do_step(t, sc.step)? == StepOutcome::Terminate {
            break;
        }
    }
    Ok(())
}

/// Every change of the classes above to the state of `sc` after its first steps.
pub fn run<M: Model>(sc: &Scenario<M>) -> Result<Report, String> {
    let mut inst = instance(sc)?;
    start(sc, &mut inst)?;
    run_steps(sc, &mut inst, sc.steps_before)?;
    let snap = inst.snapshot();
    let good = inst.serialize(&snap)?;
    // The honest state restores.
    inst.deserialize(&good)
        .map_err(|e| format!("the untouched state is refused: {e}"))?;
    let mut tree = serde_content::Serializer::new()
        .serialize(&snap)
        .map_err(|e| e.to_string())?;
    let mut report = Report::default();
    let mut sites = Vec::new();
    collect(&tree, &mut Vec::new(), &mut sites);
    for path in &sites {
        let original = at(&tree, path).clone();
        let name = show_path(&tree, path);
        for (what, changed) in changes(&original) {
            // The change made in place and encoded as postcard writes the type: a value
            // the type cannot hold (a fixed array one longer) gives bytes it refuses.
            *at_mut(&mut tree, path) = changed;
            let body = postcard::to_stdvec(&tree).map_err(|e| e.to_string())?;
            let bytes = inst.seal(&body)?;
            try_one(
                sc,
                &mut inst,
                &snap,
                &bytes,
                &format!("{name} {what}"),
                &mut report,
            );
        }
        *at_mut(&mut tree, path) = original;
    }
    for state in [
        State::Instantiated,
        State::InitializationMode,
        State::StepComplete,
        State::StepInProgress,
        State::StepFailed,
        State::StepCanceled,
        State::Terminated,
        State::Error,
        State::Fatal,
    ] {
        let mut s = snap.clone();
        s.set_call_state(state);
        let bytes = inst.serialize(&s)?;
        try_one(
            sc,
            &mut inst,
            &snap,
            &bytes,
            &format!("call state {}", state.name()),
            &mut report,
        );
    }
    Ok(report)
}

fn try_one<M: Model>(
    sc: &Scenario<M>,
    inst: &mut Instance<M>,
    pristine: &Snapshot<M>,
    bytes: &[u8],
    what: &str,
    report: &mut Report,
) {
    report.tried += 1;
    let outcome = catch_unwind(AssertUnwindSafe(|| -> Result<bool, String> {
        let Ok(s) = inst.deserialize(bytes) else {
            return Ok(false);
        };
        inst.restore(&s);
        if inst.state() == State::StepComplete {
            // An error is a fine answer; only a panic or a dead instance is not.
            let _ = run_steps(sc, inst, sc.steps_after);
        }
        inst.reset().map_err(|e| format!("reset refused: {e}"))?;
        start(sc, inst).map_err(|e| format!("no fresh start after reset: {e}"))?;
        run_steps(sc, inst, 1).map_err(|e| format!("no step after reset: {e}"))?;
        Ok(true)
    }));
    match outcome {
        Ok(Ok(false)) => report.refused += 1,
        Ok(Ok(true)) => report.accepted += 1,
        Ok(Err(e)) => report.failures.push(format!("{what}: {e}")),
        Err(_) => report.failures.push(format!("{what}: panicked")),
    }
    // Whatever happened, the next change starts from the real state again.
    inst.restore(pristine);
}

/// Run `harness` in a child process (this test binary again, filtered to the test
/// `test` of `module` (its `module_path!()`), with `ARMC_TAMPER_CHILD` set); in the
/// child, run it here. An abort or a hang (over
/// `timeout_s`) in the child fails the calling test with the child's output.
pub fn in_child(
    module: &str,
    test: &str,
    timeout_s: u64,
    harness: impl FnOnce() -> Result<Report, String>,
) {
    // The test's name as the test binary filters it: its module path without the crate.
    let module = module.split_once("::").map_or("", |(_, m)| m);
    let test = &format!("{module}::{test}");
    if std::env::var("ARMC_TAMPER_CHILD").as_deref() == Ok(test) {
        let t0 = std::time::Instant::now();
        let r = harness().unwrap_or_else(|e| panic!("the harness did not start: {e}"));
        println!(
            "tamper: {} changes, {} refused, {} accepted and kept working, {} failed ({:.1} s)",
            r.tried,
            r.refused,
            r.accepted,
            r.failures.len(),
            t0.elapsed().as_secs_f64()
        );
        assert!(r.failures.is_empty(), "{}", r.failures.join("\n"));
        assert!(r.refused > 0 && r.accepted > 0, "{r:?}");
        return;
    }
    let exe = std::env::current_exe().expect("the test binary");
    let mut child = std::process::Command::new(exe)
        .args([test, "--exact", "--nocapture", "--test-threads=1"])
        .env("ARMC_TAMPER_CHILD", test)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn the child test");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(timeout_s);
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait for the child") {
            break Some(s);
        }
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            break None;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    let out = child.wait_with_output().expect("the child's output");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    match status {
        None => panic!("the tamper harness hung (over {timeout_s} s):\n{text}"),
        Some(s) if !s.success() => panic!("the tamper harness failed ({s}):\n{text}"),
        Some(_) => {
            let line = text
                .lines()
                .find_map(|l| l.find("tamper: ").map(|i| &l[i..]))
                .unwrap_or("");
            println!("{line}");
            assert!(
                line.contains("changes"),
                "the child ran no harness:\n{text}"
            );
        }
    }
}

/// Child positions of the nodes worth changing, depth first; long sequences are
/// sampled (first, second, middle, last), their elements being alike.
fn collect(v: &Value, path: &mut Vec<usize>, out: &mut Vec<Vec<usize>>) {
    if !matches!(
        v,
        Value::Struct(_) | Value::Tuple(_) | Value::Unit | Value::Enum(_)
    ) {
        out.push(path.clone());
    }
    let kids = children(v);
    let n = kids.len();
    let sampled: Vec<usize> = if matches!(v, Value::Seq(_)) && n > 8 {
        vec![0, 1, n / 2, n - 1]
    } else {
        (0..n).collect()
    };
    for i in sampled {
        path.push(i);
        collect(kids[i], path, out);
        path.pop();
    }
}

fn children<'a, 'b>(v: &'b Value<'a>) -> Vec<&'b Value<'a>> {
    fn data<'a, 'b>(d: &'b Data<'a>) -> Vec<&'b Value<'a>> {
        match d {
            Data::Unit => vec![],
            Data::NewType { value } => vec![value],
            Data::Tuple { values } => values.iter().collect(),
            Data::Struct { fields } => fields.iter().map(|(_, v)| v).collect(),
        }
    }
    match v {
        Value::Seq(vs) | Value::Tuple(vs) => vs.iter().collect(),
        Value::Map(kv) => kv.iter().map(|(_, v)| v).collect(),
        Value::Option(Some(b)) => vec![&**b],
        Value::Struct(s) => data(&s.data),
        Value::Enum(e) => data(&e.data),
        _ => vec![],
    }
}

fn child_mut<'a, 'b>(v: &'b mut Value<'a>, i: usize) -> &'b mut Value<'a> {
    fn data<'a, 'b>(d: &'b mut Data<'a>, i: usize) -> &'b mut Value<'a> {
        match d {
            Data::Unit => unreachable!("no children"),
            Data::NewType { value } => value,
            Data::Tuple { values } => &mut values[i],
            Data::Struct { fields } => &mut fields[i].1,
        }
    }
    match v {
        Value::Seq(vs) | Value::Tuple(vs) => &mut vs[i],
        Value::Map(kv) => &mut kv[i].1,
        Value::Option(Some(b)) => b,
        Value::Struct(s) => data(&mut s.data, i),
        Value::Enum(e) => data(&mut e.data, i),
        _ => unreachable!("no children"),
    }
}

fn at<'a, 'b>(v: &'b Value<'a>, path: &[usize]) -> &'b Value<'a> {
    path.iter().fold(v, |v, &i| children(v)[i])
}

fn at_mut<'a, 'b>(v: &'b mut Value<'a>, path: &[usize]) -> &'b mut Value<'a> {
    path.iter().fold(v, |v, &i| child_mut(v, i))
}

/// The field names along `path`, for the report.
fn show_path(v: &Value, path: &[usize]) -> String {
    let mut out = String::new();
    let mut v = v;
    for &i in path {
        let name = match v {
            Value::Struct(s) => match &s.data {
                Data::Struct { fields } => Some(fields[i].0.to_string()),
                _ => None,
            },
            Value::Enum(e) => Some(format!("{}", e.variant)),
            _ => None,
        };
        match name {
            Some(n) => {
                out.push('.');
                out.push_str(&n);
            }
            None if matches!(v, Value::Seq(_) | Value::Tuple(_)) => {
                out.push_str(&format!("[{i}]"));
            }
            None => {}
        }
        v = children(v)[i];
    }
    out
}

/// The changes tried at one node.
fn changes<'a>(v: &Value<'a>) -> Vec<(String, Value<'a>)> {
    let num = |n: Number| Value::Number(n);
    match v {
        Value::Number(Number::F64(x)) => {
            [1e-300, 1e300, f64::NAN, f64::INFINITY, -x.abs().max(1.0)]
                .into_iter()
                .map(|y| (format!("= {y:e}"), num(Number::F64(y))))
                .collect()
        }
        Value::Number(n) => {
            let as_u64 = match *n {
                Number::U8(x) => x as u64,
                Number::U16(x) => x as u64,
                Number::U32(x) => x as u64,
                Number::U64(x) => x,
                Number::I32(x) => x.max(0) as u64,
                Number::I64(x) => x.max(0) as u64,
                _ => return vec![],
            };
            let make = |y: u64| -> Option<Number> {
                Some(match n {
                    Number::U8(_) => Number::U8(u8::try_from(y).ok()?),
                    Number::U16(_) => Number::U16(u16::try_from(y).ok()?),
                    Number::U32(_) => Number::U32(u32::try_from(y).ok()?),
                    Number::U64(_) => Number::U64(y),
                    Number::I32(_) => Number::I32(i32::try_from(y).ok()?),
                    Number::I64(_) => Number::I64(i64::try_from(y).ok()?),
                    _ => return None,
                })
            };
            let max = match n {
                Number::U8(_) => u8::MAX as u64,
                Number::U16(_) => u16::MAX as u64,
                Number::U32(_) => u32::MAX as u64,
                Number::I32(_) => i32::MAX as u64,
                Number::I64(_) => i64::MAX as u64,
                _ => u64::MAX,
            };
            let mut c = vec![0, 1, as_u64 + 1, as_u64.saturating_sub(1), 1 << 31, max];
            c.dedup();
            let mut out: Vec<(String, Value)> = c
                .into_iter()
                .filter(|&y| y != as_u64)
                .filter_map(|y| make(y).map(|m| (format!("= {y}"), num(m))))
                .collect();
            if let Number::I32(x) = n {
                out.push((
                    format!("= {}", -x.abs().max(1)),
                    num(Number::I32(-x.abs().max(1))),
                ));
            }
            out
        }
        Value::Bool(b) => vec![(format!("= {}", !b), Value::Bool(!b))],
        Value::Seq(vs) => {
            let mut out = vec![];
            if let Some(last) = vs.last() {
                let mut longer = vs.clone();
                longer.push(last.clone());
                out.push(("one longer".into(), Value::Seq(longer)));
                out.push((
                    "one shorter".into(),
                    Value::Seq(vs[..vs.len() - 1].to_vec()),
                ));
                out.push(("emptied".into(), Value::Seq(vec![])));
                let mut doubled = vs.clone();
                doubled.extend(vs.iter().cloned());
                out.push(("doubled".into(), Value::Seq(doubled)));
            }
            out
        }
        Value::Option(Some(_)) => vec![("emptied".into(), Value::Option(None))],
        Value::String(s) if !s.is_empty() => vec![("emptied".into(), Value::String("".into()))],
        _ => vec![],
    }
}
