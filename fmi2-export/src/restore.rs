//! A decoded FMU state held against a model rebuilt from its own settings.
//!
//! The checksum of a serialized state shows the bytes were not damaged, not that the
//! writer kept the model's invariants: a copy of the step size re-signed as 1e-13 once
//! sized a buffer of 865 GB. So [`rebuild`] walks the saved model beside a template
//! made from the saved settings (fresh model, the saved parameters and inputs applied
//! through the variable table's checks, initialized as the saved one was) and keeps
//! from the saved state only what the [`fmu_state`] marks allow: run-time values, in
//! buffers of the template's lengths. Whatever the settings determine must be what the
//! settings give; if not, the state is refused with the path of the first field that
//! disagrees.

use serde::{de::DeserializeOwned, Serialize};
use serde_content::{Data, Number, Value};

/// How a part of the state is taken (see the marks of [`fmu_state`]).
#[derive(Clone, Copy, PartialEq, Eq)]
enum Mode {
    /// Derived from the settings: the saved value must equal the template's.
    Fixed,
    /// Run-time values (floats, booleans) in the template's shape; integers inside
    /// (a matrix's dimensions) stay the template's.
    Live,
    /// A run-time counter or index: any integer (the model checks its range).
    Count,
    /// Run-time values, sequences of any length.
    Grows,
    /// The instance's own: the template's, always.
    Local,
}

/// The saved model with everything its settings determine checked against `template`:
/// the model to restore, or the path of the first field that does not fit and why.
pub fn rebuild<M: Serialize + DeserializeOwned>(saved: &M, template: &M) -> Result<M, String> {
    rebuild_from(saved, &template_of(template)?)
}

/// The value tree [`rebuild_from`] holds a saved model to (made once per template).
pub fn template_of<M: Serialize>(template: &M) -> Result<Value<'static>, String> {
    serde_content::Serializer::new()
        .serialize(template)
        .map_err(|e| format!("the rebuilt model does not encode: {e}"))
}

/// [`rebuild`] against a template already made a tree by [`template_of`].
pub fn rebuild_from<M: Serialize + DeserializeOwned>(
    saved: &M,
    template: &Value<'static>,
) -> Result<M, String> {
    let s = serde_content::Serializer::new()
        .serialize(saved)
        .map_err(|e| format!("the saved model does not encode: {e}"))?;
    let mut path = Vec::new();
    let merged = merge(template, s, Mode::Fixed, &mut path).map_err(|why| {
        let at = if path.is_empty() {
            "the model".to_string()
        } else {
            path.concat()
        };
        format!("{at}: {why}")
    })?;
    serde_content::Deserializer::new(merged)
        .deserialize()
        .map_err(|e| format!("the restored model does not decode: {e}"))
}

/// The mark a value carries, if it is one of ours.
fn mark_of(v: &Value) -> Option<Mode> {
    let Value::Struct(s) = v else { return None };
    if !matches!(s.data, Data::NewType { .. }) {
        return None;
    }
    match s.name.as_ref() {
        fmu_state::LIVE => Some(Mode::Live),
        fmu_state::GROWS => Some(Mode::Grows),
        fmu_state::COUNT => Some(Mode::Count),
        fmu_state::LOCAL => Some(Mode::Local),
        _ => None,
    }
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Unit => "a unit",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::Char(_) => "a character",
        Value::String(_) => "a string",
        Value::Bytes(_) => "bytes",
        Value::Seq(_) => "a sequence",
        Value::Map(_) => "a map",
        Value::Option(None) => "nothing",
        Value::Option(Some(_)) => "a value",
        Value::Struct(_) => "a struct",
        Value::Enum(_) => "an enum",
        Value::Tuple(_) => "a tuple",
    }
}

/// Whether a value is made of floats and booleans only (fixed arrays and structs of
/// them): taking such a value whole, where the template has none to hold it to,
/// can neither size nor index anything.
fn free_values(v: &Value) -> bool {
    match v {
        Value::String(_) | Value::Bytes(_) | Value::Seq(_) | Value::Map(_) => false,
        Value::Number(n) => {
            matches!(n, Number::F64(x) if !x.is_infinite())
                || matches!(n, Number::F32(x) if !x.is_infinite())
        }
        Value::Option(o) => o.as_deref().is_none_or(free_values),
        Value::Tuple(vs) => vs.iter().all(free_values),
        Value::Struct(s) => data_free_values(&s.data),
        Value::Enum(e) => data_free_values(&e.data),
        _ => true,
    }
}

fn data_free_values(d: &Data) -> bool {
    match d {
        Data::Unit => true,
        Data::NewType { value } => free_values(value),
        Data::Tuple { values } => values.iter().all(free_values),
        Data::Struct { fields } => fields.iter().all(|(_, v)| free_values(v)),
    }
}

/// Whether two numbers of one type are the same, floats bit for bit (NaN too).
fn same_number(a: &Number, b: &Number) -> bool {
    match (a, b) {
        (Number::F64(x), Number::F64(y)) => x.to_bits() == y.to_bits(),
        (Number::F32(x), Number::F32(y)) => x.to_bits() == y.to_bits(),
        _ => a == b,
    }
}

fn show(n: &Number) -> String {
    match *n {
        Number::F64(v) => format!("{v:e}"),
        Number::F32(v) => format!("{v:e}"),
        _ => format!("{n:?}"),
    }
}

/// Merge the saved value `s` into the template's `t` under `mode`; on refusal `path`
/// is left at the field that did not fit.
fn merge<'a>(
    t: &Value<'static>,
    s: Value<'a>,
    mode: Mode,
    path: &mut Vec<String>,
) -> Result<Value<'a>, String> {
    if let Some(m) = mark_of(t) {
        // A mark switches the mode for what it holds; the saved value must carry the same.
        if mark_of(&s) != Some(m) {
            return Err(format!("{} where a marked field belongs", kind(&s)));
        }
        let inner = match (mode, m) {
            (Mode::Local, _) => Mode::Local,
            (Mode::Grows, Mode::Live) => Mode::Grows,
            _ => m,
        };
        let (Value::Struct(ts), Value::Struct(ss)) = (t, s) else {
            unreachable!("marks are structs")
        };
        let (Data::NewType { value: tv }, Data::NewType { value: sv }) = (&ts.data, ss.data) else {
            unreachable!("marks are newtypes")
        };
        let v = merge(tv, sv, inner, path)?;
        return Ok(Value::Struct(Box::new(serde_content::Struct {
            name: ss.name,
            data: Data::NewType { value: v },
        })));
    }
    if mode == Mode::Local {
        return Ok(t.clone());
    }
    match (t, s) {
        (Value::Number(a), Value::Number(b)) => {
            if std::mem::discriminant(a) != std::mem::discriminant(&b) {
                return Err("a number of another type".into());
            }
            let float = matches!(a, Number::F64(_) | Number::F32(_));
            // Which numbers the saved state may set: run-time floats, marked counters.
            let free = match mode {
                Mode::Fixed | Mode::Local => false,
                Mode::Live | Mode::Grows => float,
                Mode::Count => !float,
            };
            if !free && !same_number(a, &b) {
                let why = if mode == Mode::Fixed {
                    "derived from the settings, not free"
                } else {
                    "a size or index of run-time state, not free"
                };
                return Err(format!(
                    "{} where the settings give {} ({why})",
                    show(&b),
                    show(a)
                ));
            }
            match b {
                Number::F64(x) if x.is_infinite() => {
                    Err(format!("{x}: no running model holds an infinite value"))
                }
                _ => Ok(Value::Number(b)),
            }
        }
        (Value::Bool(a), Value::Bool(b)) => {
            if matches!(mode, Mode::Fixed | Mode::Count) && *a != b {
                Err(format!("{b} where the settings give {a}"))
            } else {
                Ok(Value::Bool(b))
            }
        }
        (Value::Char(a), Value::Char(b)) => {
            if matches!(mode, Mode::Fixed | Mode::Count) && *a != b {
                Err("a character other than the settings give".into())
            } else {
                Ok(Value::Char(b))
            }
        }
        (Value::String(a), Value::String(b)) => {
            if mode == Mode::Grows || *a == b {
                Ok(Value::String(b))
            } else {
                Err(format!("{b:?} where the settings give {a:?}"))
            }
        }
        (Value::Bytes(a), Value::Bytes(b)) => {
            if mode == Mode::Grows || *a == b {
                Ok(Value::Bytes(b))
            } else {
                Err("bytes other than the settings give".into())
            }
        }
        (Value::Unit, Value::Unit) => Ok(Value::Unit),
        (Value::Seq(a), Value::Seq(b)) => merge_seq(a, b, mode, path).map(Value::Seq),
        (Value::Tuple(a), Value::Tuple(b)) => {
            if a.len() != b.len() {
                return Err(format!(
                    "{} elements where the type has {}",
                    b.len(),
                    a.len()
                ));
            }
            merge_seq(a, b, mode, path).map(Value::Tuple)
        }
        (Value::Map(a), Value::Map(b)) => {
            if a.len() != b.len() && mode != Mode::Grows {
                return Err(format!(
                    "{} entries where the settings give {}",
                    b.len(),
                    a.len()
                ));
            }
            if mode == Mode::Grows {
                return Ok(Value::Map(b));
            }
            let mut out = Vec::with_capacity(a.len());
            for (i, ((tk, tv), (sk, sv))) in a.iter().zip(b).enumerate() {
                path.push(format!("[{i}]"));
                let k = merge(tk, sk, mode, path)?;
                let v = merge(tv, sv, mode, path)?;
                path.pop();
                out.push((k, v));
            }
            Ok(Value::Map(out))
        }
        (Value::Option(a), Value::Option(b)) => match (a, b) {
            (None, None) => Ok(Value::Option(None)),
            (Some(a), Some(b)) => {
                path.push("?".into());
                let v = merge(a, *b, mode, path)?;
                path.pop();
                Ok(Value::Option(Some(Box::new(v))))
            }
            (a, b) => {
                let b = Value::Option(b);
                // Run-time state may be present or not, if it cannot size anything.
                let free = matches!(mode, Mode::Live | Mode::Grows) && free_values(&b);
                if free {
                    Ok(b)
                } else {
                    Err(format!(
                        "{} where the settings give {}",
                        kind(&b),
                        kind(&Value::Option(a.clone()))
                    ))
                }
            }
        },
        (Value::Struct(a), Value::Struct(b)) => {
            if a.name != b.name {
                return Err(format!("a {} where a {} belongs", b.name, a.name));
            }
            let data = merge_data(&a.data, b.data, mode, path)?;
            Ok(Value::Struct(Box::new(serde_content::Struct {
                name: b.name,
                data,
            })))
        }
        (Value::Enum(a), Value::Enum(b)) => {
            if a.name != b.name {
                return Err(format!("a {} where a {} belongs", b.name, a.name));
            }
            if a.variant_index != b.variant_index {
                let free = matches!(mode, Mode::Live | Mode::Grows) && data_free_values(&b.data);
                if !free {
                    return Err(format!(
                        "variant {} where the settings give {}",
                        b.variant, a.variant
                    ));
                }
                return Ok(Value::Enum(b));
            }
            path.push(format!("::{}", a.variant));
            let data = merge_data(&a.data, b.data, mode, path)?;
            path.pop();
            Ok(Value::Enum(Box::new(serde_content::Enum { data, ..*b })))
        }
        (a, b) => Err(format!("{} where {} belongs", kind(&b), kind(a))),
    }
}

fn merge_seq<'a>(
    a: &[Value<'static>],
    b: Vec<Value<'a>>,
    mode: Mode,
    path: &mut Vec<String>,
) -> Result<Vec<Value<'a>>, String> {
    if mode == Mode::Grows {
        // Any length: each element shaped as the template's first, if it has one.
        let Some(shape) = a.first() else {
            return match b.iter().position(|v| !free_values(v)) {
                None => Ok(b),
                Some(i) => {
                    path.push(format!("[{i}]"));
                    Err("a sized value where the settings give no shape to hold it to".into())
                }
            };
        };
        if is_float(shape) && b.iter().all(is_float) {
            return Ok(b);
        }
        let mut out = Vec::with_capacity(b.len());
        for (i, v) in b.into_iter().enumerate() {
            path.push(format!("[{i}]"));
            out.push(merge(shape, v, Mode::Live, path)?);
            path.pop();
        }
        return Ok(out);
    }
    if a.len() != b.len() {
        return Err(format!(
            "{} elements where the settings give {}",
            b.len(),
            a.len()
        ));
    }
    // A run-time buffer of floats (most of a state's bytes) in one pass.
    if mode == Mode::Live && a.iter().all(is_float) && b.iter().all(is_float) {
        return Ok(b);
    }
    let mut out = Vec::with_capacity(a.len());
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        path.push(format!("[{i}]"));
        out.push(merge(x, y, mode, path)?);
        path.pop();
    }
    Ok(out)
}

/// A finite or NaN float: what a run-time value may be.
fn is_float(v: &Value) -> bool {
    matches!(v, Value::Number(Number::F64(x)) if !x.is_infinite())
}

fn merge_data<'a>(
    a: &Data<'static>,
    b: Data<'a>,
    mode: Mode,
    path: &mut Vec<String>,
) -> Result<Data<'a>, String> {
    match (a, b) {
        (Data::Unit, Data::Unit) => Ok(Data::Unit),
        (Data::NewType { value: x }, Data::NewType { value: y }) => Ok(Data::NewType {
            value: merge(x, y, mode, path)?,
        }),
        (Data::Tuple { values: x }, Data::Tuple { values: y }) => {
            if x.len() != y.len() {
                return Err(format!("{} fields where the type has {}", y.len(), x.len()));
            }
            Ok(Data::Tuple {
                values: merge_seq(x, y, mode, path)?,
            })
        }
        (Data::Struct { fields: x }, Data::Struct { fields: y }) => {
            if x.len() != y.len() {
                return Err(format!("{} fields where the type has {}", y.len(), x.len()));
            }
            let mut out = Vec::with_capacity(x.len());
            for ((name, tv), (sname, sv)) in x.iter().zip(y) {
                if *name != sname {
                    return Err(format!("field {sname} where {name} belongs"));
                }
                path.push(format!(".{name}"));
                let v = merge(tv, sv, mode, path)?;
                path.pop();
                out.push((sname, v));
            }
            Ok(Data::Struct { fields: out })
        }
        _ => Err("another kind of data than the type has".into()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    struct Inner {
        h: f64,
        #[serde(with = "fmu_state::live")]
        ring: Vec<f64>,
        #[serde(with = "fmu_state::live")]
        last: Option<[f64; 3]>,
    }

    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    struct Model {
        inner: Option<Inner>,
        #[serde(with = "fmu_state::grows")]
        queue: std::collections::VecDeque<[f64; 3]>,
        #[serde(with = "fmu_state::local")]
        dir: Option<String>,
    }

    fn template() -> Model {
        Model {
            inner: Some(Inner {
                h: 0.0005,
                ring: vec![0.0; 4],
                last: None,
            }),
            queue: Default::default(),
            dir: Some("/here".into()),
        }
    }

    fn running() -> Model {
        Model {
            inner: Some(Inner {
                h: 0.0005,
                ring: vec![1.0, f64::NAN, 3.0, 4.0],
                last: Some([1.0, 2.0, 3.0]),
            }),
            queue: [[0.1, 0.2, 0.3]; 3].into(),
            dir: Some("/there".into()),
        }
    }

    #[test]
    fn run_time_values_come_from_the_state_and_the_instance_keeps_its_own() {
        let r = rebuild(&running(), &template()).unwrap();
        let want = Model {
            dir: Some("/here".into()),
            ..running()
        };
        assert_eq!(format!("{r:?}"), format!("{want:?}"));
    }

    #[test]
    fn a_copy_of_a_setting_that_disagrees_is_refused_by_its_path() {
        let mut s = running();
        s.inner.as_mut().unwrap().h = 1.16e-13;
        let e = rebuild(&s, &template()).unwrap_err();
        assert!(
            e.starts_with(".inner?.h: 1.16e-13 where the settings give 5e-4"),
            "{e}"
        );
    }

    #[test]
    fn a_run_time_buffer_keeps_the_length_the_settings_give() {
        let mut s = running();
        s.inner.as_mut().unwrap().ring.push(5.0);
        let e = rebuild(&s, &template()).unwrap_err();
        assert!(
            e.starts_with(".inner?.ring: 5 elements where the settings give 4"),
            "{e}"
        );
    }

    #[test]
    fn a_model_that_is_not_set_up_as_the_settings_say_is_refused() {
        let mut s = running();
        s.inner = None;
        let e = rebuild(&s, &template()).unwrap_err();
        assert!(
            e.starts_with(".inner: nothing where the settings give a value"),
            "{e}"
        );
    }

    #[test]
    fn an_infinite_run_time_value_is_refused() {
        let mut s = running();
        s.inner.as_mut().unwrap().ring[0] = f64::INFINITY;
        let e = rebuild(&s, &template()).unwrap_err();
        assert!(e.starts_with(".inner?.ring[0]: inf"), "{e}");
    }
}
