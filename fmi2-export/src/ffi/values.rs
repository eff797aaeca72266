//! fmi2Get/Set Real, Integer, Boolean and String: every pointer and length checked
//! before any value moves.

use super::*;

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn get_real<C: Component>(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    n: usize,
    value: *mut fmi2Real,
) -> fmi2Status {
    with::<C>(c, "fmi2GetReal", |inst| {
        let vr = slice(vr, n, "fmi2GetReal: vr[]")?;
        let out = slice_mut(value, n, "fmi2GetReal: value[]")?;
        inst.get_real(vr, out)?;
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn get_integer<C: Component>(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    n: usize,
    value: *mut fmi2Integer,
) -> fmi2Status {
    with::<C>(c, "fmi2GetInteger", |inst| {
        let vr = slice(vr, n, "fmi2GetInteger: vr[]")?;
        let out = slice_mut(value, n, "fmi2GetInteger: value[]")?;
        inst.get_integer(vr, out)?;
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn get_boolean<C: Component>(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    n: usize,
    value: *mut fmi2Boolean,
) -> fmi2Status {
    with::<C>(c, "fmi2GetBoolean", |inst| {
        let vr = slice(vr, n, "fmi2GetBoolean: vr[]")?;
        let out = slice_mut(value, n, "fmi2GetBoolean: value[]")?;
        let mut b = room(n, "fmi2GetBoolean")?;
        b.resize(n, false);
        inst.get_boolean(vr, &mut b)?;
        for (o, b) in out.iter_mut().zip(b) {
            *o = b as fmi2Boolean;
        }
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn get_string<C: Component>(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    n: usize,
    value: *mut fmi2String,
) -> fmi2Status {
    with::<C>(c, "fmi2GetString", |inst| {
        let vr = slice(vr, n, "fmi2GetString: vr[]")?;
        let out = slice_mut(value, n, "fmi2GetString: value[]")?;
        let strings = inst.get_string(vr)?;
        for (o, s) in out.iter_mut().zip(strings) {
            *o = s.as_ptr();
        }
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn set_real<C: Component>(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    n: usize,
    value: *const fmi2Real,
) -> fmi2Status {
    with::<C>(c, "fmi2SetReal", |inst| {
        let vr = slice(vr, n, "fmi2SetReal: vr[]")?;
        let v = slice(value, n, "fmi2SetReal: value[]")?;
        inst.set_real(vr, v)?;
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn set_integer<C: Component>(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    n: usize,
    value: *const fmi2Integer,
) -> fmi2Status {
    with::<C>(c, "fmi2SetInteger", |inst| {
        let vr = slice(vr, n, "fmi2SetInteger: vr[]")?;
        let v = slice(value, n, "fmi2SetInteger: value[]")?;
        inst.set_integer(vr, v)?;
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn set_boolean<C: Component>(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    n: usize,
    value: *const fmi2Boolean,
) -> fmi2Status {
    with::<C>(c, "fmi2SetBoolean", |inst| {
        let vr = slice(vr, n, "fmi2SetBoolean: vr[]")?;
        let mut v = room(n, "fmi2SetBoolean")?;
        v.extend(
            slice(value, n, "fmi2SetBoolean: value[]")?
                .iter()
                .map(|&b| b != 0),
        );
        inst.set_boolean(vr, &v)?;
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn set_string<C: Component>(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    n: usize,
    value: *const fmi2String,
) -> fmi2Status {
    with::<C>(c, "fmi2SetString", |inst| {
        let vr = slice(vr, n, "fmi2SetString: vr[]")?;
        let values = slice(value, n, "fmi2SetString: value[]")?;
        if values.iter().any(|p| p.is_null()) {
            return Err("fmi2SetString: a value is NULL".into());
        }
        let mut v = room(n, "fmi2SetString")?;
        for (i, &p) in values.iter().enumerate() {
            // Strictly UTF-8: a value is never stored altered (no replacement marks).
            let text = CStr::from_ptr(p)
                .to_str()
                .map_err(|_| format!("fmi2SetString: value {i} is not UTF-8"))?;
            v.push(text.to_string());
        }
        inst.set_string(vr, &v)?;
        Ok(OK)
    })
}
