//! The variable table: the one declaration of a model's variables.
//!
//! Each [`Variable`] carries everything FMI needs to know (name, value reference,
//! causality, variability, initial, start, unit, range, description) *and* the accessor
//! that reads or writes it in the model. modelDescription.xml, the HTML documentation
//! and the fmi2Get/fmi2Set dispatch are all generated from the same table, so they
//! cannot drift apart.

/// FMI 2.0 `causality`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Causality {
    Parameter,
    CalculatedParameter,
    Input,
    Output,
    Local,
}

impl Causality {
    pub const fn as_str(self) -> &'static str {
        match self {
            Causality::Parameter => "parameter",
            Causality::CalculatedParameter => "calculatedParameter",
            Causality::Input => "input",
            Causality::Output => "output",
            Causality::Local => "local",
        }
    }
}

/// FMI 2.0 `variability`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variability {
    Constant,
    Fixed,
    Tunable,
    Discrete,
    Continuous,
}

impl Variability {
    pub const fn as_str(self) -> &'static str {
        match self {
            Variability::Constant => "constant",
            Variability::Fixed => "fixed",
            Variability::Tunable => "tunable",
            Variability::Discrete => "discrete",
            Variability::Continuous => "continuous",
        }
    }
}

/// FMI 2.0 `initial`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Initial {
    Exact,
    Approx,
    Calculated,
}

impl Initial {
    pub const fn as_str(self) -> &'static str {
        match self {
            Initial::Exact => "exact",
            Initial::Approx => "approx",
            Initial::Calculated => "calculated",
        }
    }
}

/// The FMI base type of a variable; value references are unique per base type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum BaseType {
    Real,
    Integer,
    Boolean,
    String,
}

impl BaseType {
    pub const fn as_str(self) -> &'static str {
        match self {
            BaseType::Real => "Real",
            BaseType::Integer => "Integer",
            BaseType::Boolean => "Boolean",
            BaseType::String => "String",
        }
    }
}

/// Typed start value, range and accessor of a variable.
pub enum Access<M> {
    Real {
        start: Option<f64>,
        min: Option<f64>,
        max: Option<f64>,
        unit: Option<&'static str>,
        /// What NaN means for this variable (a sensor dropout, say), if it may be NaN:
        /// then a NaN is accepted by fmi2SetReal and allowed as an output. None: only
        /// finite values, in and out. Infinities are never accepted.
        nan: Option<&'static str>,
        get: fn(&M) -> f64,
        set: Option<fn(&mut M, f64)>,
    },
    Integer {
        start: Option<i32>,
        min: Option<i32>,
        max: Option<i32>,
        get: fn(&M) -> i32,
        set: Option<fn(&mut M, i32)>,
    },
    Boolean {
        start: Option<bool>,
        get: fn(&M) -> bool,
        set: Option<fn(&mut M, bool)>,
    },
    String {
        start: Option<&'static str>,
        /// What the string holds: a host that lets others set it (the bridge) confines
        /// a path to its data directory and passes text as it is.
        kind: StringKind,
        get: fn(&M) -> &str,
        set: Option<fn(&mut M, &str)>,
    },
}

/// What a String variable holds, declared in the table and written to
/// modelDescription.xml (see [`ANNOTATION_TOOL`]) so that a host need not guess it from
/// the variable's name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StringKind {
    /// A file path: a host confines it (the bridge: inside its `--data-dir`).
    Path,
    /// A name or text, never opened as a file.
    Text,
}

impl StringKind {
    pub const fn as_str(self) -> &'static str {
        match self {
            StringKind::Path => "path",
            StringKind::Text => "text",
        }
    }
}

/// The `Tool` name of the `VendorAnnotations` this exporter writes, one `Variable` a
/// variable that has something to say beyond FMI's attributes:
/// `<Tool name="armc"><Variables><Variable name="data_file" string="path"/>
/// <Variable name="poi[1]" nan="a sensor dropout"/></Variables></Tool>`. A settable
/// String is `string="path"` (a host confines it) or `"text"`; `nan` says what NaN
/// means where a Real may be NaN. Programs read these, not the description's prose.
pub const ANNOTATION_TOOL: &str = "armc";

/// One scalar variable of a model.
pub struct Variable<M> {
    pub name: &'static str,
    pub vr: u32,
    pub description: &'static str,
    pub causality: Causality,
    pub variability: Variability,
    pub initial: Option<Initial>,
    pub access: Access<M>,
}

impl<M> Variable<M> {
    /// Any variable; the constructors below are the legal FMI 2.0 combinations.
    pub const fn new(
        name: &'static str,
        vr: u32,
        description: &'static str,
        causality: Causality,
        variability: Variability,
        initial: Option<Initial>,
        access: Access<M>,
    ) -> Self {
        Variable {
            name,
            vr,
            description,
            causality,
            variability,
            initial,
            access,
        }
    }

    /// A continuous Real input with its start value (inputs need one in FMI 2.0).
    pub const fn real_input(
        name: &'static str,
        vr: u32,
        description: &'static str,
        start: f64,
        get: fn(&M) -> f64,
        set: fn(&mut M, f64),
    ) -> Self {
        Self::new(
            name,
            vr,
            description,
            Causality::Input,
            Variability::Continuous,
            None,
            Access::Real {
                start: Some(start),
                min: None,
                max: None,
                unit: None,
                nan: None,
                get,
                set: Some(set),
            },
        )
    }

    /// A continuous Real output computed by the model (initial = calculated, no start).
    pub const fn real_output(
        name: &'static str,
        vr: u32,
        description: &'static str,
        get: fn(&M) -> f64,
    ) -> Self {
        Self::new(
            name,
            vr,
            description,
            Causality::Output,
            Variability::Continuous,
            Some(Initial::Calculated),
            Access::Real {
                start: None,
                min: None,
                max: None,
                unit: None,
                nan: None,
                get,
                set: None,
            },
        )
    }

    /// A fixed Real parameter (settable until exitInitializationMode).
    pub const fn real_parameter(
        name: &'static str,
        vr: u32,
        description: &'static str,
        start: f64,
        get: fn(&M) -> f64,
        set: fn(&mut M, f64),
    ) -> Self {
        Self::new(
            name,
            vr,
            description,
            Causality::Parameter,
            Variability::Fixed,
            Some(Initial::Exact),
            Access::Real {
                start: Some(start),
                min: None,
                max: None,
                unit: None,
                nan: None,
                get,
                set: Some(set),
            },
        )
    }

    /// A fixed Integer parameter.
    pub const fn integer_parameter(
        name: &'static str,
        vr: u32,
        description: &'static str,
        start: i32,
        get: fn(&M) -> i32,
        set: fn(&mut M, i32),
    ) -> Self {
        Self::new(
            name,
            vr,
            description,
            Causality::Parameter,
            Variability::Fixed,
            Some(Initial::Exact),
            Access::Integer {
                start: Some(start),
                min: None,
                max: None,
                get,
                set: Some(set),
            },
        )
    }

    /// A discrete Integer output (a counter or status code).
    pub const fn integer_output(
        name: &'static str,
        vr: u32,
        description: &'static str,
        get: fn(&M) -> i32,
    ) -> Self {
        Self::new(
            name,
            vr,
            description,
            Causality::Output,
            Variability::Discrete,
            Some(Initial::Calculated),
            Access::Integer {
                start: None,
                min: None,
                max: None,
                get,
                set: None,
            },
        )
    }

    /// A fixed Boolean parameter.
    pub const fn boolean_parameter(
        name: &'static str,
        vr: u32,
        description: &'static str,
        start: bool,
        get: fn(&M) -> bool,
        set: fn(&mut M, bool),
    ) -> Self {
        Self::new(
            name,
            vr,
            description,
            Causality::Parameter,
            Variability::Fixed,
            Some(Initial::Exact),
            Access::Boolean {
                start: Some(start),
                get,
                set: Some(set),
            },
        )
    }

    /// A discrete String output (names, a status text).
    pub const fn string_output(
        name: &'static str,
        vr: u32,
        description: &'static str,
        get: fn(&M) -> &str,
    ) -> Self {
        Self::new(
            name,
            vr,
            description,
            Causality::Output,
            Variability::Discrete,
            Some(Initial::Calculated),
            Access::String {
                start: None,
                kind: StringKind::Text,
                get,
                set: None,
            },
        )
    }

    /// A fixed String parameter, taken to be a file path (the safe reading for a host
    /// that confines paths); [`Variable::text`] declares one that is a name.
    pub const fn string_parameter(
        name: &'static str,
        vr: u32,
        description: &'static str,
        start: &'static str,
        get: fn(&M) -> &str,
        set: fn(&mut M, &str),
    ) -> Self {
        Self::new(
            name,
            vr,
            description,
            Causality::Parameter,
            Variability::Fixed,
            Some(Initial::Exact),
            Access::String {
                start: Some(start),
                kind: StringKind::Path,
                get,
                set: Some(set),
            },
        )
    }

    /// Declare that a String variable holds a name or text, not a file path.
    pub const fn text(mut self) -> Self {
        if let Access::String { kind, .. } = &mut self.access {
            *kind = StringKind::Text;
        }
        self
    }

    /// What a String variable holds (None for the other base types).
    pub fn string_kind(&self) -> Option<StringKind> {
        match &self.access {
            Access::String { kind, .. } => Some(*kind),
            _ => None,
        }
    }

    /// Make a parameter tunable: settable while stepping, between doSteps.
    pub const fn tunable(mut self) -> Self {
        self.variability = Variability::Tunable;
        self
    }

    /// Attach a unit (must be in [`crate::units::UNITS`]). Real variables only.
    pub const fn unit(mut self, unit: &'static str) -> Self {
        if let Access::Real { unit: u, .. } = &mut self.access {
            *u = Some(unit);
        }
        self
    }

    /// Declare that the Real variable may be NaN and what it means then (for example
    /// "a sensor dropout"): the description in the XML says so, fmi2SetReal accepts NaN,
    /// and a NaN output does not fail the step. Without it NaN is refused both ways.
    pub const fn nan_means(mut self, meaning: &'static str) -> Self {
        if let Access::Real { nan, .. } = &mut self.access {
            *nan = Some(meaning);
        }
        self
    }

    /// What NaN means for this variable, if it may be NaN.
    pub fn nan_meaning(&self) -> Option<&'static str> {
        match &self.access {
            Access::Real { nan, .. } => *nan,
            _ => None,
        }
    }

    /// The description as the XML and documentation give it: the table's text, plus
    /// what NaN means where the variable may be NaN.
    pub fn full_description(&self) -> String {
        match self.nan_meaning() {
            Some(m) if self.description.is_empty() => format!("NaN: {m}"),
            Some(m) => format!("{} (NaN: {m})", self.description),
            None => self.description.to_string(),
        }
    }

    /// Attach a closed range [min, max] for a Real variable; sets outside it are refused.
    pub const fn range(mut self, lo: f64, hi: f64) -> Self {
        if let Access::Real { min, max, .. } = &mut self.access {
            *min = Some(lo);
            *max = Some(hi);
        }
        self
    }

    /// Attach a closed range [min, max] for an Integer variable.
    pub const fn int_range(mut self, lo: i32, hi: i32) -> Self {
        if let Access::Integer { min, max, .. } = &mut self.access {
            *min = Some(lo);
            *max = Some(hi);
        }
        self
    }

    pub const fn base_type(&self) -> BaseType {
        match self.access {
            Access::Real { .. } => BaseType::Real,
            Access::Integer { .. } => BaseType::Integer,
            Access::Boolean { .. } => BaseType::Boolean,
            Access::String { .. } => BaseType::String,
        }
    }

    /// Whether the variable has a start value written to the XML.
    pub fn has_start(&self) -> bool {
        match &self.access {
            Access::Real { start, .. } => start.is_some(),
            Access::Integer { start, .. } => start.is_some(),
            Access::Boolean { start, .. } => start.is_some(),
            Access::String { start, .. } => start.is_some(),
        }
    }

    /// The unit of a Real variable.
    pub fn unit_name(&self) -> Option<&'static str> {
        match &self.access {
            Access::Real { unit, .. } => *unit,
            _ => None,
        }
    }

    /// The start value as it is written in modelDescription.xml.
    pub fn start_text(&self) -> Option<String> {
        match &self.access {
            Access::Real { start, .. } => start.map(format_real),
            Access::Integer { start, .. } => start.map(|s| s.to_string()),
            Access::Boolean { start, .. } => start.map(|s| s.to_string()),
            Access::String { start, .. } => start.map(|s| s.to_string()),
        }
    }

    /// The range as text (min, max), for the XML and the documentation.
    pub fn range_text(&self) -> (Option<String>, Option<String>) {
        match &self.access {
            Access::Real { min, max, .. } => (min.map(format_real), max.map(format_real)),
            Access::Integer { min, max, .. } => {
                (min.map(|v| v.to_string()), max.map(|v| v.to_string()))
            }
            _ => (None, None),
        }
    }

    /// Whether FMI lets the master set this variable at all (inputs, parameters,
    /// and variables with initial exact or approx).
    pub fn is_settable(&self) -> bool {
        let has_setter = match &self.access {
            Access::Real { set, .. } => set.is_some(),
            Access::Integer { set, .. } => set.is_some(),
            Access::Boolean { set, .. } => set.is_some(),
            Access::String { set, .. } => set.is_some(),
        };
        has_setter
            && self.variability != Variability::Constant
            && (self.causality == Causality::Input
                || self.causality == Causality::Parameter
                || matches!(self.initial, Some(Initial::Exact) | Some(Initial::Approx)))
    }

    /// Whether the variable may still be set once the FMU is stepping.
    pub fn is_settable_while_stepping(&self) -> bool {
        self.is_settable()
            && (self.causality == Causality::Input || self.variability == Variability::Tunable)
    }
}

/// `base[n]`, as a `&'static str` for a variable table built once per process.
pub fn indexed_name(base: &str, n: usize) -> &'static str {
    Box::leak(format!("{base}[{n}]").into_boxed_str())
}

/// Push one variable per component of a 3-vector into `$table`: `$i` is the index
/// (a const 0, 1, 2, so accessors stay plain fn pointers) and `$n` the number 1, 2, 3
/// for the structured name `base[n]`.
#[macro_export]
macro_rules! per_component {
    ($table:ident, $i:ident, $n:ident => $make:expr) => {{
        {
            const $i: usize = 0;
            let $n = 1;
            $table.push($make);
        }
        {
            const $i: usize = 1;
            let $n = 2;
            $table.push($make);
        }
        {
            const $i: usize = 2;
            let $n = 3;
            $table.push($make);
        }
    }};
}

/// Format a Real for XML: the shortest text that reads back to the same f64.
pub fn format_real(v: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if (1e-4..1e15).contains(&a) {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn real_text_round_trips() {
        for v in [0.0, 1.0, -0.5, 1.03e-6, 2e-3, 0.0005, 9.81, 1e20, -3.25e-12] {
            let t = format_real(v);
            assert_eq!(t.parse::<f64>().unwrap(), v, "{t}");
        }
    }

    struct M {
        x: f64,
    }

    #[test]
    fn settable_rules() {
        let input = Variable::<M>::real_input("u", 0, "", 0.0, |m| m.x, |m, v| m.x = v);
        let out = Variable::<M>::real_output("y", 1, "", |m| m.x);
        let p = Variable::<M>::real_parameter("p", 2, "", 1.0, |m| m.x, |m, v| m.x = v);
        assert!(input.is_settable() && input.is_settable_while_stepping());
        assert!(!out.is_settable());
        assert!(p.is_settable() && !p.is_settable_while_stepping());
        assert!(p.tunable().is_settable_while_stepping());
    }
}
