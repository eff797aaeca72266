//! The units a model may use, with their SI base-unit exponents, so every unit that
//! appears in modelDescription.xml is also defined there (FMPy's validator checks it).

/// A unit definition: `name` as used on variables, exponents of the SI base units,
/// and the factor to SI (`value_SI = factor * value`).
#[derive(Debug, Clone, Copy)]
pub struct Unit {
    pub name: &'static str,
    pub kg: i32,
    pub m: i32,
    pub s: i32,
    pub a: i32,
    pub rad: i32,
    pub factor: f64,
}

const fn unit(name: &'static str, kg: i32, m: i32, s: i32, a: i32, rad: i32, factor: f64) -> Unit {
    Unit {
        name,
        kg,
        m,
        s,
        a,
        rad,
        factor,
    }
}

/// Every unit known to the exporter.
pub const UNITS: &[Unit] = &[
    unit("s", 0, 0, 1, 0, 0, 1.0),
    unit("ms", 0, 0, 1, 0, 0, 1e-3),
    unit("us", 0, 0, 1, 0, 0, 1e-6),
    unit("Hz", 0, 0, -1, 0, 0, 1.0),
    unit("m", 0, 1, 0, 0, 0, 1.0),
    unit("mm", 0, 1, 0, 0, 0, 1e-3),
    unit("mm/s", 0, 1, -1, 0, 0, 1e-3),
    unit("m/s2", 0, 1, -2, 0, 0, 1.0),
    unit("kg", 1, 0, 0, 0, 0, 1.0),
    unit("kg.m2", 1, 2, 0, 0, 0, 1.0),
    unit("rad", 0, 0, 0, 0, 1, 1.0),
    unit("rad/s", 0, 0, -1, 0, 1, 1.0),
    unit("rad/s2", 0, 0, -2, 0, 1, 1.0),
    unit("N", 1, 1, -2, 0, 0, 1.0),
    unit("N.m", 1, 2, -2, 0, 0, 1.0),
    unit("N.m/rad", 1, 2, -2, 0, -1, 1.0),
    unit("N.m.s/rad", 1, 2, -1, 0, -1, 1.0),
    unit("A", 0, 0, 0, 1, 0, 1.0),
    unit("1", 0, 0, 0, 0, 0, 1.0),
];

/// Look a unit up by name.
pub fn find(name: &str) -> Option<&'static Unit> {
    UNITS.iter().find(|u| u.name == name)
}

#[cfg(test)]
mod tests {
    #[test]
    fn names_unique() {
        let mut names: Vec<_> = super::UNITS.iter().map(|u| u.name).collect();
        names.sort();
        let n = names.len();
        names.dedup();
        assert_eq!(n, names.len());
    }
}
