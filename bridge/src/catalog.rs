//! What a client may set and read on the hosted FMU, from its own modelDescription.xml:
//! every value reference, value and string of a request is checked here before the
//! FMU is touched, so a refusal changes nothing.

use crate::wire::{Gets, Sets};
use std::borrow::Cow;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Largest record a client may name under `--data-dir` (the FMUs' own bound).
pub const MAX_FILE_BYTES: u64 = 512 << 20;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Base {
    Real,
    Integer,
    Boolean,
    String,
}

/// One variable as far as the bridge cares.
#[derive(Debug, Clone)]
pub struct Var {
    pub name: String,
    pub causality: String,
    pub variability: String,
    pub min: Option<f64>,
    pub max: Option<f64>,
    /// The variable's annotation says what NaN means (a dropout, say): NaN may be set.
    pub nan_ok: bool,
    /// A String parameter or input that names a file: a client may set it only inside
    /// the server's data directory. Every settable String is one unless its annotation
    /// declares it text: a name says nothing (a parameter called `filename` or `src`
    /// is confined as `data_file` is).
    pub path: bool,
}

impl Var {
    /// Refuse a value outside the declared `[min, max]`.
    fn in_range(&self, x: f64) -> Result<(), Refusal> {
        if self.min.is_some_and(|m| x < m) || self.max.is_some_and(|m| x > m) {
            return Err(Refusal::Invalid(format!(
                "{} = {x}: outside [{}, {}]",
                self.name,
                self.min.unwrap_or(f64::NEG_INFINITY),
                self.max.unwrap_or(f64::INFINITY)
            )));
        }
        Ok(())
    }
}

/// When in an instance's life a set comes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Open and Reset: initialization mode (parameters and inputs).
    Init,
    /// Step: inputs and tunable parameters only.
    Step,
}

/// Bounds on a request's size, checked before any work.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Open instances at once. Default 64, range [1, 100000].
    pub max_instances: usize,
    /// Largest frame, bytes (the zenoh transport's message limit is set a little above
    /// it). Default 1 MiB, range [4 KiB, 1 GiB].
    pub max_frame: usize,
    /// Entries in a request's sets and gets together. Default 4096, range [1, 1e7].
    pub max_values: usize,
    /// Bytes in one string (an instance name, a String value). Default 4096.
    pub max_string: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_instances: 64,
            max_frame: 1 << 20,
            max_values: 4096,
            max_string: 4096,
        }
    }
}

impl Limits {
    /// Refuse settings outside the documented ranges.
    pub fn check(&self) -> Result<(), String> {
        for (name, v, lo, hi, range) in [
            (
                "max_instances",
                self.max_instances,
                1,
                100_000,
                "[1, 100000]",
            ),
            (
                "max_frame",
                self.max_frame,
                4096,
                1 << 30,
                "[4096, 2^30] bytes",
            ),
            ("max_values", self.max_values, 1, 10_000_000, "[1, 1e7]"),
            (
                "max_string",
                self.max_string,
                16,
                1 << 20,
                "[16, 2^20] bytes",
            ),
        ] {
            if !(lo..=hi).contains(&v) {
                return Err(format!("{name} {v} must be in {range}"));
            }
        }
        Ok(())
    }
}

/// Why a request is refused before anything is done.
#[derive(Debug, Clone, PartialEq)]
pub enum Refusal {
    Limit(String),
    Invalid(String),
    Forbidden(String),
}

/// The hosted FMU's variables by base type and value reference.
#[derive(Debug, Clone, Default)]
pub struct Catalog {
    vars: HashMap<(Base, u32), Var>,
}

impl Catalog {
    /// From the text of a modelDescription.xml.
    pub fn from_xml(xml: &str) -> Result<Catalog, String> {
        let mut vars = HashMap::new();
        for v in fmi2_export::docs::declared_variables(xml)? {
            let base = match v.base_type.as_str() {
                "Real" => Base::Real,
                "Integer" | "Enumeration" => Base::Integer,
                "Boolean" => Base::Boolean,
                "String" => Base::String,
                _ => continue,
            };
            let vr: u32 = v
                .value_reference
                .parse()
                .map_err(|_| format!("{}: valueReference {:?}", v.name, v.value_reference))?;
            let num = |s: &str| s.parse::<f64>().ok();
            vars.insert(
                (base, vr),
                Var {
                    nan_ok: !v.nan.is_empty(),
                    path: base == Base::String && v.string_kind != "text",
                    min: num(&v.min),
                    max: num(&v.max),
                    name: v.name,
                    causality: v.causality,
                    variability: v.variability,
                },
            );
        }
        Ok(Catalog { vars })
    }

    pub fn get(&self, base: Base, vr: u32) -> Option<&Var> {
        self.vars.get(&(base, vr))
    }

    fn settable(&self, base: Base, vr: u32, phase: Phase) -> Result<&Var, Refusal> {
        let v = self.get(base, vr).ok_or_else(|| {
            Refusal::Invalid(format!("no {base:?} variable with value reference {vr}"))
        })?;
        let ok = match (v.causality.as_str(), phase) {
            ("input", _) => true,
            ("parameter", Phase::Init) => v.variability != "constant",
            ("parameter", Phase::Step) => v.variability == "tunable",
            _ => false,
        };
        if ok {
            Ok(v)
        } else {
            Err(Refusal::Invalid(format!(
                "{} (vr {vr}) is a {} {} variable: not settable {}",
                v.name,
                v.variability,
                v.causality,
                match phase {
                    Phase::Init => "at initialization",
                    Phase::Step => "in a step (inputs and tunable parameters only)",
                }
            )))
        }
    }

    /// Check every entry of `sets` and `gets` (and resolve file names in `sets` under
    /// `data_dir`); the returned sets are what to apply (`sets` itself unless a file
    /// name was resolved: a step copies nothing).
    pub fn check<'a>(
        &self,
        sets: &'a Sets,
        gets: &Gets,
        phase: Phase,
        limits: &Limits,
        data_dir: Option<&Path>,
    ) -> Result<Cow<'a, Sets>, Refusal> {
        let n = sets.real.len()
            + sets.integer.len()
            + sets.boolean.len()
            + sets.string.len()
            + gets.real.len()
            + gets.integer.len()
            + gets.boolean.len()
            + gets.string.len();
        if n > limits.max_values {
            return Err(Refusal::Limit(format!(
                "{n} values set and read in one request, at most {}",
                limits.max_values
            )));
        }
        for &(vr, x) in &sets.real {
            let v = self.settable(Base::Real, vr, phase)?;
            if x.is_nan() && !v.nan_ok {
                return Err(Refusal::Invalid(format!(
                    "{} = NaN: this variable declares no meaning for NaN",
                    v.name
                )));
            }
            if x.is_infinite() {
                return Err(Refusal::Invalid(format!("{} = {x}: not finite", v.name)));
            }
            v.in_range(x)?;
        }
        for &(vr, x) in &sets.integer {
            self.settable(Base::Integer, vr, phase)?
                .in_range(x as f64)?;
        }
        for &(vr, _) in &sets.boolean {
            self.settable(Base::Boolean, vr, phase)?;
        }
        let mut out = Cow::Borrowed(sets);
        for (k, (vr, s)) in sets.string.iter().enumerate() {
            let v = self.settable(Base::String, *vr, phase)?;
            check_string(&v.name, s, limits)?;
            if v.path {
                let resolved = confine(&v.name, s, data_dir)?;
                if resolved != *s {
                    out.to_mut().string[k].1 = resolved;
                }
            }
        }
        let known = |base: Base, vrs: &[u32]| -> Result<(), Refusal> {
            match vrs.iter().find(|vr| self.get(base, **vr).is_none()) {
                Some(vr) => Err(Refusal::Invalid(format!(
                    "no {base:?} variable with value reference {vr} to read"
                ))),
                None => Ok(()),
            }
        };
        known(Base::Real, &gets.real)?;
        known(Base::Integer, &gets.integer)?;
        known(Base::Boolean, &gets.boolean)?;
        known(Base::String, &gets.string)?;
        Ok(out)
    }
}

/// A string a client sends: bounded, and without the NUL a C string cannot carry.
pub fn check_string(what: &str, s: &str, limits: &Limits) -> Result<(), Refusal> {
    if s.len() > limits.max_string {
        return Err(Refusal::Limit(format!(
            "{what}: {} bytes, at most {}",
            s.len(),
            limits.max_string
        )));
    }
    if s.contains('\0') {
        return Err(Refusal::Invalid(format!("{what}: contains a NUL byte")));
    }
    Ok(())
}

/// `p` with `.` and `..` resolved by spelling alone (no link followed).
fn lexical(p: &Path) -> PathBuf {
    use std::path::Component;
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            Component::ParentDir => {
                out.pop();
            }
            Component::CurDir => {}
            other => out.push(other.as_os_str()),
        }
    }
    out
}

/// A file a client names, resolved under the server's data directory: a regular file
/// inside it (after following links), at most [`MAX_FILE_BYTES`]; the absolute path.
/// An empty name (the FMU's own default) passes as is.
pub fn confine(what: &str, name: &str, data_dir: Option<&Path>) -> Result<String, Refusal> {
    if name.is_empty() {
        return Ok(String::new());
    }
    let Some(dir) = data_dir else {
        return Err(Refusal::Forbidden(format!(
            "{what}: this server lets no client name files (start it with --data-dir DIR)"
        )));
    };
    // The server's own path stays on its side: a client hears of its name only.
    let root = dir
        .canonicalize()
        .map_err(|e| Refusal::Invalid(format!("{what}: the server's data directory: {e}")))?;
    let asked = PathBuf::from(name);
    let joined = if asked.is_absolute() {
        asked
    } else {
        root.join(asked)
    };
    // Outside by its spelling (`..` taken lexically) is refused before the file
    // system is asked, so the reply is the same whether such a path exists or not
    // (no probing of the server's disk).
    let outside = || {
        Refusal::Forbidden(format!(
            "{what} {name:?}: outside the server's data directory"
        ))
    };
    if !lexical(&joined).starts_with(&root) {
        return Err(outside());
    }
    let real = joined
        .canonicalize()
        .map_err(|e| Refusal::Invalid(format!("{what} {name:?}: in the data directory: {e}")))?;
    if !real.starts_with(&root) {
        return Err(Refusal::Forbidden(format!(
            "{what} {name:?}: outside the server's data directory"
        )));
    }
    let meta =
        std::fs::metadata(&real).map_err(|e| Refusal::Invalid(format!("{what} {name:?}: {e}")))?;
    if !meta.is_file() {
        return Err(Refusal::Invalid(format!(
            "{what} {name:?}: not a regular file"
        )));
    }
    if meta.len() > MAX_FILE_BYTES {
        return Err(Refusal::Limit(format!(
            "{what} {name:?}: {} bytes, at most {MAX_FILE_BYTES}",
            meta.len()
        )));
    }
    real.to_str()
        .map(str::to_string)
        .ok_or_else(|| Refusal::Invalid(format!("{what} {name:?}: not UTF-8")))
}

#[cfg(test)]
mod tests {
    use super::*;

    const XML: &str = r#"<?xml version="1.0"?>
<fmiModelDescription fmiVersion="2.0" modelName="m" guid="{g}">
<VendorAnnotations>
<Tool name="other"><Variables><Variable name="q[1]" nan="theirs"/></Variables></Tool>
<Tool name="armc"><Variables>
<Variable name="poi[1]" nan="a dropout"/><Variable name="data_file" string="path"/>
<Variable name="reference" string="text"/>
</Variables></Tool>
</VendorAnnotations>
<ModelVariables>
<ScalarVariable name="poi[1]" valueReference="0" causality="input" variability="continuous" description="POI (NaN: a dropout)"><Real start="0" min="-1000" max="1000"/></ScalarVariable>
<ScalarVariable name="q[1]" valueReference="3" causality="input" variability="continuous" description="joint (NaN: said in prose only)"><Real start="0"/><Annotations><Tool name="other"><Variable nan="theirs"/></Tool></Annotations></ScalarVariable>
<ScalarVariable name="tau[1]" valueReference="10" causality="output" variability="continuous"><Real/></ScalarVariable>
<ScalarVariable name="factor" valueReference="101" causality="parameter" variability="fixed"><Integer start="15" min="1" max="100"/></ScalarVariable>
<ScalarVariable name="effort" valueReference="102" causality="parameter" variability="tunable"><Real start="1"/></ScalarVariable>
<ScalarVariable name="data_file" valueReference="0" causality="parameter" variability="fixed"><String start=""/></ScalarVariable>
<ScalarVariable name="filename" valueReference="1" causality="parameter" variability="fixed"><String start=""/></ScalarVariable>
<ScalarVariable name="reference" valueReference="2" causality="parameter" variability="fixed"><String start="rls-bank"/></ScalarVariable>
</ModelVariables></fmiModelDescription>"#;

    fn reals(v: &[(u32, f64)]) -> Sets {
        Sets {
            real: v.to_vec(),
            ..Sets::default()
        }
    }

    #[test]
    fn checks_value_references_causality_ranges_and_nan() {
        let c = Catalog::from_xml(XML).unwrap();
        let l = Limits::default();
        let ok = |s: &Sets, g: &Gets, p| c.check(s, g, p, &l, None).map(Cow::into_owned);
        assert!(ok(
            &reals(&[(0, f64::NAN), (3, 1.0), (102, 2.0)]),
            &Gets::default(),
            Phase::Step
        )
        .is_ok());
        let invalid = |r: Result<Sets, Refusal>| matches!(r, Err(Refusal::Invalid(_)));
        assert!(invalid(ok(
            &reals(&[(3, f64::NAN)]),
            &Gets::default(),
            Phase::Step
        )));
        assert!(invalid(ok(
            &reals(&[(0, f64::INFINITY)]),
            &Gets::default(),
            Phase::Step
        )));
        assert!(invalid(ok(
            &reals(&[(0, 1e4)]),
            &Gets::default(),
            Phase::Step
        )));
        assert!(invalid(ok(
            &reals(&[(10, 0.0)]),
            &Gets::default(),
            Phase::Step
        )));
        assert!(invalid(ok(
            &reals(&[(99, 0.0)]),
            &Gets::default(),
            Phase::Step
        )));
        let factor = Sets {
            integer: vec![(101, 20)],
            ..Sets::default()
        };
        assert!(ok(&factor, &Gets::default(), Phase::Init).is_ok());
        assert!(invalid(ok(&factor, &Gets::default(), Phase::Step)));
        let big = Sets {
            integer: vec![(101, 200)],
            ..Sets::default()
        };
        assert!(invalid(ok(&big, &Gets::default(), Phase::Init)));
        let g = Gets {
            real: vec![10, 11],
            ..Gets::default()
        };
        assert!(invalid(ok(&Sets::default(), &g, Phase::Step)));
        let many = Gets {
            real: vec![10; 5000],
            ..Gets::default()
        };
        assert!(matches!(
            ok(&Sets::default(), &many, Phase::Step),
            Err(Refusal::Limit(_))
        ));
    }

    #[test]
    fn files_only_inside_the_data_directory() {
        let c = Catalog::from_xml(XML).unwrap();
        let l = Limits::default();
        let dir = std::env::temp_dir().join(format!("armc-catalog-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("sub")).unwrap();
        std::fs::write(dir.join("rec.csv"), "t,x,y,z\n").unwrap();
        let file = |name: &str| Sets {
            string: vec![(0, name.to_string())],
            ..Sets::default()
        };
        let run = |name: &str, d: Option<&Path>| {
            c.check(&file(name), &Gets::default(), Phase::Init, &l, d)
                .map(Cow::into_owned)
        };
        assert!(matches!(run("rec.csv", None), Err(Refusal::Forbidden(_))));
        let got = run("rec.csv", Some(&dir)).unwrap();
        assert!(got.string[0].1.ends_with("rec.csv") && Path::new(&got.string[0].1).is_absolute());
        assert!(matches!(
            run("../../etc/passwd", Some(&dir)),
            Err(Refusal::Forbidden(_)) | Err(Refusal::Invalid(_))
        ));
        assert!(matches!(
            run("/etc/passwd", Some(&dir)),
            Err(Refusal::Forbidden(_))
        ));
        assert!(matches!(run("sub", Some(&dir)), Err(Refusal::Invalid(_))));
        assert!(matches!(run("a\0b", Some(&dir)), Err(Refusal::Invalid(_))));
        // Outside, the reply does not tell whether the path exists (a misuse harness
        // told /etc/shadow from /etc/doesnotexist by the kind of refusal).
        let reply = |name: &str| match run(name, Some(&dir)) {
            Err(Refusal::Forbidden(m)) => m.replace(name, "NAME"),
            other => panic!("{name}: {other:?}"),
        };
        assert_eq!(reply("/etc/passwd"), reply("/etc/no-such-file-here"));
        assert_eq!(reply("../../etc/passwd"), reply("../../no-such-file-here"));
        assert!(matches!(
            run("missing.csv", Some(&dir)),
            Err(Refusal::Invalid(_))
        ));
        assert_eq!(run("", None).unwrap().string[0].1, "");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn what_a_string_is_comes_from_its_annotation_not_its_name() {
        let c = Catalog::from_xml(XML).unwrap();
        let l = Limits::default();
        let set = |vr: u32, text: &str| Sets {
            string: vec![(vr, text.to_string())],
            ..Sets::default()
        };
        let run = |s: &Sets| {
            c.check(s, &Gets::default(), Phase::Init, &l, None)
                .map(Cow::into_owned)
        };
        // Declaring nothing, `filename` is a path like any settable String: confined.
        assert!(c.get(Base::String, 1).unwrap().path);
        assert!(matches!(
            run(&set(1, "/etc/passwd")),
            Err(Refusal::Forbidden(_))
        ));
        // Declared text: passed as it is, with or without a data directory.
        assert!(!c.get(Base::String, 2).unwrap().path);
        assert_eq!(run(&set(2, "nlms")).unwrap().string[0].1, "nlms");
        // NaN: only where armc's annotation gives its meaning (not another tool's, not
        // the prose of a description).
        assert!(c.get(Base::Real, 0).unwrap().nan_ok);
        assert!(!c.get(Base::Real, 3).unwrap().nan_ok);
    }
}
