//! What a saved FMU state may carry, marked on the model's own fields.
//!
//! A serialized FMU state comes from outside: anyone can rewrite it and recompute its
//! checksum. So a restore does not trust the bytes for anything the model's settings
//! determine. The exporter rebuilds a model from the saved settings (a template) and
//! takes from the saved state only what these marks allow:
//!
//! - unmarked fields are derived from the settings (copies of a step size, filter
//!   taps, buffer lengths, matrices built from parameters): the saved value must equal
//!   the template's, bit for bit, or the state is refused with the field's path;
//! - [`live`] fields are run-time state (signal histories, estimates, the last
//!   outputs): their floats and booleans come from the saved state, but every
//!   sequence inside keeps the template's length and every integer (a matrix's
//!   dimensions) the template's value, so no size is ever read from the bytes;
//! - [`count`] fields are run-time integers (a ring's head, samples seen): any value,
//!   and the model checks its range when a state is restored
//!   (`fmi2_export::Model::check_restored`);
//! - [`grows`] fields are run-time sequences whose length changes as the model runs
//!   (a queue of moves in flight): any length the bytes hold, and the code that reads
//!   them must bound what it does with it;
//! - [`local`] fields belong to the instance, not to the state (where its resources
//!   were unpacked): always the template's, whatever the bytes say.
//!
//! Use them as `#[serde(with = "fmu_state::live")]`; [`below`] and [`at_most`] word
//! the range checks of counters alike. In a binary format without type
//! names (postcard) a mark costs nothing: it is a newtype, encoded as its content.

use serde::de::{Deserialize, Deserializer, Visitor};
use serde::ser::{Serialize, Serializer};
use std::fmt;
use std::marker::PhantomData;

/// The newtype name of [`live`] fields, as a serializer that reads names sees it.
pub const LIVE: &str = "fmu_state::live";
/// The newtype name of [`count`] fields.
pub const COUNT: &str = "fmu_state::count";
/// The newtype name of [`grows`] fields.
pub const GROWS: &str = "fmu_state::grows";
/// The newtype name of [`local`] fields.
pub const LOCAL: &str = "fmu_state::local";

struct Marked<'a, T: ?Sized>(&'static str, &'a T);

impl<T: Serialize + ?Sized> Serialize for Marked<'_, T> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_newtype_struct(self.0, self.1)
    }
}

struct Unmark<T>(PhantomData<T>);

impl<'de, T: Deserialize<'de>> Visitor<'de> for Unmark<T> {
    type Value = T;
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a marked field of an FMU state")
    }
    fn visit_newtype_struct<D: Deserializer<'de>>(self, d: D) -> Result<T, D::Error> {
        T::deserialize(d)
    }
}

fn unmark<'de, D: Deserializer<'de>, T: Deserialize<'de>>(
    name: &'static str,
    d: D,
) -> Result<T, D::Error> {
    d.deserialize_newtype_struct(name, Unmark(PhantomData))
}

macro_rules! mark {
    ($(#[$doc:meta])* $module:ident, $name:ident) => {
        $(#[$doc])*
        pub mod $module {
            use super::*;
            pub fn serialize<T: Serialize + ?Sized, S: Serializer>(
                v: &T,
                s: S,
            ) -> Result<S::Ok, S::Error> {
                Marked($name, v).serialize(s)
            }
            pub fn deserialize<'de, T: Deserialize<'de>, D: Deserializer<'de>>(
                d: D,
            ) -> Result<T, D::Error> {
                unmark($name, d)
            }
        }
    };
}

mark!(
    /// Run-time state: values from the saved state, sequence lengths from the settings.
    live,
    LIVE
);
mark!(
    /// Run-time integers (indexes, counters): any value, range-checked by the model.
    count,
    COUNT
);
mark!(
    /// Run-time sequences of changing length: taken whole from the saved state.
    grows,
    GROWS
);
mark!(
    /// The instance's own (paths of its resources): never taken from a saved state.
    local,
    LOCAL
);

/// `value < bound`, or why not (a restored counter that indexes a buffer).
pub fn below(name: &str, value: usize, bound: usize) -> Result<(), String> {
    if value < bound {
        Ok(())
    } else {
        Err(format!("{name} = {value} is not below {bound}"))
    }
}

/// `value <= bound`, or why not.
pub fn at_most(name: &str, value: usize, bound: usize) -> Result<(), String> {
    if value <= bound {
        Ok(())
    } else {
        Err(format!("{name} = {value} is over {bound}"))
    }
}

#[cfg(test)]
mod tests {
    use serde::{Deserialize, Serialize};

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct S {
        fixed: f64,
        #[serde(with = "crate::live")]
        x: Vec<f64>,
        #[serde(with = "crate::grows")]
        q: std::collections::VecDeque<[f64; 3]>,
        #[serde(with = "crate::local")]
        dir: Option<String>,
    }

    #[test]
    fn marks_cost_nothing_in_postcard() {
        #[derive(Serialize)]
        struct Plain {
            fixed: f64,
            x: Vec<f64>,
            q: std::collections::VecDeque<[f64; 3]>,
            dir: Option<String>,
        }
        let s = S {
            fixed: 0.5,
            x: vec![1.0, 2.0],
            q: [[1.0, 2.0, 3.0]].into(),
            dir: Some("r".into()),
        };
        let p = Plain {
            fixed: s.fixed,
            x: s.x.clone(),
            q: s.q.clone(),
            dir: s.dir.clone(),
        };
        let bytes = postcard::to_stdvec(&s).unwrap();
        assert_eq!(bytes, postcard::to_stdvec(&p).unwrap());
        assert_eq!(postcard::from_bytes::<S>(&bytes).unwrap(), s);
    }
}
