//! FMU states: get, set, free, and the serialized form (sized, written, read back
//! with its checks).

use super::*;

/// A snapshot behind an fmi2FMUstate pointer, checked against the registry before it
/// is read: a pointer this library did not hand out (or already freed) is refused.
/// A state belongs to the instance that made it: another instance of the same FMU
/// can neither overwrite, restore nor free it (its bytes travel by fmi2SerializeFMUstate
/// and fmi2DeSerializeFMUstate, which make a state of the receiving instance's own).
unsafe fn snapshot_ref<'a, C: Component>(
    owner: fmi2Component,
    s: fmi2FMUstate,
    fname: &str,
) -> CallResult<&'a mut C::State> {
    if s.is_null() {
        return Err(format!("{fname}: FMUstate is NULL"));
    }
    let h = s as usize;
    match crate::registry::owner_of::<C::State>(h) {
        None => Err(format!(
            "{fname}: FMUstate {s:p} was not made by this FMU (or was freed already)"
        )),
        Some(o) if o != owner as usize => Err(format!(
            "{fname}: FMUstate {s:p} belongs to another instance of this FMU; \
             states move between instances by fmi2SerializeFMUstate / fmi2DeSerializeFMUstate"
        )),
        Some(_) => crate::registry::get::<C::State>(h)
            .map(|p| &mut *p)
            .ok_or_else(|| format!("{fname}: FMUstate {s:p} was freed already")),
    }
}

/// A new snapshot on the heap, registered as owned by instance handle `owner`.
fn new_state<C: Component>(owner: fmi2Component, snap: C::State) -> fmi2FMUstate {
    let p = Box::into_raw(Box::new(snap));
    crate::registry::register_state(p, owner as usize) as fmi2FMUstate
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn get_fmu_state<C: Component>(
    c: fmi2Component,
    state: *mut fmi2FMUstate,
) -> fmi2Status {
    with::<C>(c, "fmi2GetFMUstate", |inst| {
        inst.check(Call::FmuState, "fmi2GetFMUstate")?;
        if state.is_null() {
            return Err("fmi2GetFMUstate: FMUstate* is NULL".into());
        }
        let snap = inst.get_state()?;
        if (*state).is_null() {
            *state = new_state::<C>(c, snap);
        } else {
            *snapshot_ref::<C>(c, *state, "fmi2GetFMUstate")? = snap;
        }
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn set_fmu_state<C: Component>(c: fmi2Component, state: fmi2FMUstate) -> fmi2Status {
    with::<C>(c, "fmi2SetFMUstate", |inst| {
        inst.check(Call::FmuState, "fmi2SetFMUstate")?;
        let snap = snapshot_ref::<C>(c, state, "fmi2SetFMUstate")?;
        inst.set_state(snap)?;
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn free_fmu_state<C: Component>(
    c: fmi2Component,
    state: *mut fmi2FMUstate,
) -> fmi2Status {
    with::<C>(c, "fmi2FreeFMUstate", |inst| {
        inst.check(Call::FmuState, "fmi2FreeFMUstate")?;
        if state.is_null() || (*state).is_null() {
            return Ok(OK);
        }
        snapshot_ref::<C>(c, *state, "fmi2FreeFMUstate")?;
        if let Some(p) = crate::registry::unregister::<C::State>(*state as usize) {
            drop(Box::from_raw(p));
        }
        *state = std::ptr::null_mut();
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn serialized_fmu_state_size<C: Component>(
    c: fmi2Component,
    state: fmi2FMUstate,
    size: *mut usize,
) -> fmi2Status {
    with::<C>(c, "fmi2SerializedFMUstateSize", |inst| {
        inst.check(Call::FmuState, "fmi2SerializedFMUstateSize")?;
        if size.is_null() {
            return Err("fmi2SerializedFMUstateSize: size is NULL".into());
        }
        let snap = snapshot_ref::<C>(c, state, "fmi2SerializedFMUstateSize")?;
        *size = inst.serialize(snap)?.len();
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn serialize_fmu_state<C: Component>(
    c: fmi2Component,
    state: fmi2FMUstate,
    buffer: *mut fmi2Byte,
    size: usize,
) -> fmi2Status {
    with::<C>(c, "fmi2SerializeFMUstate", |inst| {
        inst.check(Call::FmuState, "fmi2SerializeFMUstate")?;
        let snap = snapshot_ref::<C>(c, state, "fmi2SerializeFMUstate")?;
        let bytes = inst.serialize(snap)?;
        if size < bytes.len() {
            return Err(format!(
                "fmi2SerializeFMUstate: buffer has {size} bytes, the state needs {} \
                 (ask fmi2SerializedFMUstateSize)",
                bytes.len()
            ));
        }
        // A larger buffer is fine (FMI lets it be): the record says its own length.
        let out = slice_mut(buffer as *mut u8, size, "fmi2SerializeFMUstate: buffer")?;
        out[..bytes.len()].copy_from_slice(&bytes);
        Ok(OK)
    })
}

/// # Safety
/// FMI 2.0 pointers.
pub unsafe fn deserialize_fmu_state<C: Component>(
    c: fmi2Component,
    buffer: *const fmi2Byte,
    size: usize,
    state: *mut fmi2FMUstate,
) -> fmi2Status {
    with::<C>(c, "fmi2DeSerializeFMUstate", |inst| {
        inst.check(Call::FmuState, "fmi2DeSerializeFMUstate")?;
        if state.is_null() {
            return Err("fmi2DeSerializeFMUstate: FMUstate* is NULL".into());
        }
        let bytes = slice(buffer as *const u8, size, "fmi2DeSerializeFMUstate: buffer")?;
        let snap = inst.deserialize(bytes)?;
        if (*state).is_null() {
            *state = new_state::<C>(c, snap);
        } else {
            *snapshot_ref::<C>(c, *state, "fmi2DeSerializeFMUstate")? = snap;
        }
        Ok(OK)
    })
}
