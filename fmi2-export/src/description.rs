//! modelDescription.xml, written from the variable table in FMI 2.0 XSD order, and the
//! GUID derived from it (same table, same GUID; change a variable, get a new GUID).

use crate::model::{Model, LOG_CATEGORIES};
use crate::units;
use crate::variable::{BaseType, Causality, Initial, Variability, Variable};
use quick_xml::Writer;
use std::collections::{BTreeSet, HashSet};
use std::io;

/// Name and version of the tool written as `generationTool`.
pub const GENERATION_TOOL: &str = concat!("armc fmi2-export ", env!("CARGO_PKG_VERSION"));

/// The model's GUID: a name-based (v5) UUID of its model description with an empty
/// guid attribute, in braces as FMI tools usually print it.
pub fn guid<M: Model>() -> String {
    let body = render::<M>("");
    let id = uuid::Uuid::new_v5(&uuid::Uuid::NAMESPACE_OID, body.as_bytes());
    format!("{{{id}}}")
}

/// The complete modelDescription.xml of a model.
pub fn model_description<M: Model>() -> String {
    render::<M>(&guid::<M>())
}

/// Check the table against the FMI 2.0 rules importers enforce. Returns every problem.
pub fn check<M: Model>() -> Result<(), Vec<String>> {
    let mut problems = Vec::new();
    let vars = M::variables();
    let mut names = HashSet::new();
    let mut refs = HashSet::new();
    for v in vars {
        if !names.insert(v.name) {
            problems.push(format!("duplicate variable name {}", v.name));
        }
        if !refs.insert((v.base_type(), v.vr)) {
            problems.push(format!(
                "duplicate value reference {} for {} ({})",
                v.vr,
                v.base_type().as_str(),
                v.name
            ));
        }
        if let Some(u) = v.unit_name() {
            if units::find(u).is_none() {
                problems.push(format!("{}: unit {u} is not in the unit table", v.name));
            }
        }
        if v.base_type() != BaseType::Real && v.variability == Variability::Continuous {
            problems.push(format!("{}: only Real variables can be continuous", v.name));
        }
        if let Err(e) = check_combination(v) {
            problems.push(format!("{}: {e}", v.name));
        }
    }
    if problems.is_empty() {
        Ok(())
    } else {
        Err(problems)
    }
}

fn check_combination<M>(v: &Variable<M>) -> Result<(), String> {
    use Causality as C;
    use Variability as V;
    // The legal triples of FMI 2.0 (section 2.2.7, table of causality x variability).
    let ok = matches!(
        (v.causality, v.variability, v.initial),
        (C::Parameter, V::Fixed | V::Tunable, Some(Initial::Exact))
            | (
                C::CalculatedParameter,
                V::Fixed | V::Tunable,
                Some(Initial::Approx | Initial::Calculated)
            )
            | (C::Input, V::Discrete | V::Continuous, None)
            | (C::Output, V::Discrete | V::Continuous, Some(_))
            | (C::Output, V::Constant, Some(Initial::Exact))
            | (C::Local, _, _)
    );
    if !ok {
        return Err(format!(
            "illegal causality/variability/initial: {}/{}/{:?}",
            v.causality.as_str(),
            v.variability.as_str(),
            v.initial
        ));
    }
    let needs_start =
        matches!(v.initial, Some(Initial::Exact | Initial::Approx)) || v.causality == C::Input;
    let forbids_start = v.initial == Some(Initial::Calculated);
    if needs_start && !v.has_start() {
        return Err("a start value is required".into());
    }
    if forbids_start && v.has_start() {
        return Err("a calculated variable must not have a start value".into());
    }
    Ok(())
}

/// The units the table uses, in the order of the unit catalog.
fn used_units<M: Model>() -> Vec<&'static units::Unit> {
    let used: BTreeSet<&str> = M::variables()
        .iter()
        .filter_map(|v| v.unit_name())
        .collect();
    units::UNITS
        .iter()
        .filter(|u| used.contains(u.name))
        .collect()
}

fn render<M: Model>(guid: &str) -> String {
    let mut w = Writer::new_with_indent(Vec::new(), b' ', 2);
    write_all::<M>(&mut w, guid).expect("writing XML to memory cannot fail");
    let mut s = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    s.push_str(std::str::from_utf8(&w.into_inner()).expect("XML is UTF-8"));
    s.push('\n');
    s
}

fn write_all<M: Model>(w: &mut Writer<Vec<u8>>, guid: &str) -> io::Result<()> {
    let vars = M::variables();
    let n_events = "0";
    w.create_element("fmiModelDescription")
        .with_attributes([
            ("fmiVersion", "2.0"),
            ("modelName", M::MODEL_NAME),
            ("guid", guid),
            ("description", M::DESCRIPTION),
            ("version", M::VERSION),
            ("generationTool", GENERATION_TOOL),
            ("variableNamingConvention", "structured"),
            ("numberOfEventIndicators", n_events),
        ])
        .write_inner_content(|w| {
            w.create_element("CoSimulation")
                .with_attributes([
                    ("modelIdentifier", M::MODEL_IDENTIFIER),
                    ("needsExecutionTool", "false"),
                    (
                        "canHandleVariableCommunicationStepSize",
                        if M::CAN_HANDLE_VARIABLE_STEP {
                            "true"
                        } else {
                            "false"
                        },
                    ),
                    ("canInterpolateInputs", "false"),
                    ("maxOutputDerivativeOrder", "0"),
                    ("canRunAsynchronuously", "false"),
                    ("canBeInstantiatedOnlyOncePerProcess", "false"),
                    ("canNotUseMemoryManagementFunctions", "true"),
                    ("canGetAndSetFMUstate", "true"),
                    ("canSerializeFMUstate", "true"),
                    ("providesDirectionalDerivative", "false"),
                ])
                .write_empty()?;
            let units = used_units::<M>();
            if !units.is_empty() {
                w.create_element("UnitDefinitions")
                    .write_inner_content(|w| {
                        for u in &units {
                            write_unit(w, u)?;
                        }
                        Ok(())
                    })?;
            }
            w.create_element("LogCategories").write_inner_content(|w| {
                for c in LOG_CATEGORIES {
                    w.create_element("Category")
                        .with_attributes([("name", c.name), ("description", c.description)])
                        .write_empty()?;
                }
                Ok(())
            })?;
            let e = M::DEFAULT_EXPERIMENT;
            w.create_element("DefaultExperiment")
                .with_attribute((
                    "startTime",
                    crate::variable::format_real(e.start_time).as_str(),
                ))
                .with_attribute((
                    "stopTime",
                    crate::variable::format_real(e.stop_time).as_str(),
                ))
                .with_attribute((
                    "stepSize",
                    crate::variable::format_real(e.step_size).as_str(),
                ))
                .write_empty()?;
            write_annotations(w, vars)?;
            w.create_element("ModelVariables")
                .write_inner_content(|w| {
                    for v in vars {
                        write_variable(w, v)?;
                    }
                    Ok(())
                })?;
            w.create_element("ModelStructure")
                .write_inner_content(|w| {
                    let outputs: Vec<usize> = indices(vars, |v| v.causality == Causality::Output);
                    if !outputs.is_empty() {
                        w.create_element("Outputs")
                            .write_inner_content(|w| unknowns(w, &outputs))?;
                    }
                    let initial: Vec<usize> = indices(vars, |v| {
                        (v.causality == Causality::Output
                            && matches!(v.initial, Some(Initial::Approx | Initial::Calculated)))
                            || v.causality == Causality::CalculatedParameter
                    });
                    if !initial.is_empty() {
                        w.create_element("InitialUnknowns")
                            .write_inner_content(|w| unknowns(w, &initial))?;
                    }
                    Ok(())
                })?;
            Ok(())
        })?;
    Ok(())
}

/// 1-based positions in ModelVariables of the variables that satisfy `pred`.
fn indices<M>(vars: &[Variable<M>], pred: impl Fn(&Variable<M>) -> bool) -> Vec<usize> {
    vars.iter()
        .enumerate()
        .filter(|(_, v)| pred(v))
        .map(|(i, _)| i + 1)
        .collect()
}

fn unknowns(w: &mut Writer<Vec<u8>>, idx: &[usize]) -> io::Result<()> {
    for i in idx {
        w.create_element("Unknown")
            .with_attribute(("index", i.to_string().as_str()))
            .write_empty()?;
    }
    Ok(())
}

fn write_unit(w: &mut Writer<Vec<u8>>, u: &units::Unit) -> io::Result<()> {
    w.create_element("Unit")
        .with_attribute(("name", u.name))
        .write_inner_content(|w| {
            let mut base = w.create_element("BaseUnit");
            for (name, exp) in [
                ("kg", u.kg),
                ("m", u.m),
                ("s", u.s),
                ("A", u.a),
                ("rad", u.rad),
            ] {
                if exp != 0 {
                    base = base.with_attribute((name, exp.to_string().as_str()));
                }
            }
            if u.factor != 1.0 {
                base = base
                    .with_attribute(("factor", crate::variable::format_real(u.factor).as_str()));
            }
            base.write_empty()?;
            Ok(())
        })?;
    Ok(())
}

/// What a program must know of the variables beyond FMI's attributes (what a settable
/// String holds, what NaN means), as `VendorAnnotations` of tool
/// [`crate::variable::ANNOTATION_TOOL`], one `Variable` a variable with something to
/// say. (Not the ScalarVariable's own `Annotations`: the fmi crate's reader refuses
/// them.) Nothing where no variable has anything to say.
fn write_annotations<M>(w: &mut Writer<Vec<u8>>, vars: &[Variable<M>]) -> io::Result<()> {
    let said: Vec<Vec<(&str, &str)>> = vars
        .iter()
        .map(|v| {
            let mut attrs = vec![("name", v.name)];
            if let Some(kind) = v.string_kind().filter(|_| v.is_settable()) {
                attrs.push(("string", kind.as_str()));
            }
            if let Some(m) = v.nan_meaning() {
                attrs.push(("nan", m));
            }
            attrs
        })
        .filter(|a| a.len() > 1)
        .collect();
    if said.is_empty() {
        return Ok(());
    }
    w.create_element("VendorAnnotations")
        .write_inner_content(|w| {
            w.create_element("Tool")
                .with_attribute(("name", crate::variable::ANNOTATION_TOOL))
                .write_inner_content(|w| {
                    w.create_element("Variables").write_inner_content(|w| {
                        for attrs in &said {
                            w.create_element("Variable")
                                .with_attributes(attrs.iter().copied())
                                .write_empty()?;
                        }
                        Ok(())
                    })?;
                    Ok(())
                })?;
            Ok(())
        })?;
    Ok(())
}

fn write_variable<M>(w: &mut Writer<Vec<u8>>, v: &Variable<M>) -> io::Result<()> {
    let vr = v.vr.to_string();
    let mut e = w
        .create_element("ScalarVariable")
        .with_attributes([("name", v.name), ("valueReference", vr.as_str())]);
    let description = v.full_description();
    if !description.is_empty() {
        e = e.with_attribute(("description", description.as_str()));
    }
    e = e.with_attributes([
        ("causality", v.causality.as_str()),
        ("variability", v.variability.as_str()),
    ]);
    if let Some(i) = v.initial {
        e = e.with_attribute(("initial", i.as_str()));
    }
    e.write_inner_content(|w| {
        let mut t = w.create_element(v.base_type().as_str());
        if let Some(s) = v.start_text() {
            t = t.with_attribute(("start", s.as_str()));
        }
        if let Some(u) = v.unit_name() {
            t = t.with_attribute(("unit", u));
        }
        let (lo, hi) = v.range_text();
        if let Some(lo) = lo {
            t = t.with_attribute(("min", lo.as_str()));
        }
        if let Some(hi) = hi {
            t = t.with_attribute(("max", hi.as_str()));
        }
        t.write_empty()?;
        Ok(())
    })?;
    Ok(())
}
