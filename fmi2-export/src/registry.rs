//! The pointers this library has handed out through the C API and not yet taken back:
//! instances (fmi2Component) and FMU states (fmi2FMUstate), each with its owner. Every
//! entry point looks a pointer up here before reading through it, so a stale, foreign
//! or forged pointer (another FMU's state, a freed instance) is refused instead of
//! dereferenced, and the states an instance made are freed with it.

use std::any::TypeId;
use std::collections::HashMap;
use std::sync::{Mutex, MutexGuard};

type Key = (usize, TypeId);
static LIVE: Mutex<Option<HashMap<Key, usize>>> = Mutex::new(None);

fn live() -> MutexGuard<'static, Option<HashMap<Key, usize>>> {
    // Each operation is one insert, remove or lookup: a panic elsewhere while the lock
    // was held cannot leave the map half-changed, so a poisoned lock is still good.
    LIVE.lock().unwrap_or_else(|p| p.into_inner())
}

fn key<T: 'static>(p: *const T) -> Key {
    (p as usize, TypeId::of::<T>())
}

/// Record `p` (an allocation of a `T`) as handed out, owned by `owner` (an instance's
/// address; 0 for none).
pub fn register<T: 'static>(p: *const T, owner: usize) {
    live()
        .get_or_insert_with(HashMap::new)
        .insert(key(p), owner);
}

/// Forget `p`; whether it was live (false: not ours, or already freed).
pub fn unregister<T: 'static>(p: *const T) -> bool {
    live().as_mut().is_some_and(|m| m.remove(&key(p)).is_some())
}

/// Whether `p` is a live `T` handed out by this library.
pub fn is_live<T: 'static>(p: *const T) -> bool {
    live().as_ref().is_some_and(|m| m.contains_key(&key(p)))
}

/// The owner of a live `p` (None: not live).
pub fn owner_of<T: 'static>(p: *const T) -> Option<usize> {
    live().as_ref().and_then(|m| m.get(&key(p)).copied())
}

/// Forget every live `T` owned by `owner` and return them (to be freed).
pub fn take_owned<T: 'static>(owner: usize) -> Vec<*mut T> {
    let mut g = live();
    let Some(m) = g.as_mut() else {
        return Vec::new();
    };
    let mine: Vec<Key> = m
        .iter()
        .filter(|((_, t), o)| *t == TypeId::of::<T>() && **o == owner)
        .map(|(k, _)| *k)
        .collect();
    mine.iter()
        .map(|k| {
            m.remove(k);
            k.0 as *mut T
        })
        .collect()
}

/// How many pointers of type `T` are live (for leak tests).
pub fn count<T: 'static>() -> usize {
    live().as_ref().map_or(0, |m| {
        m.keys().filter(|(_, t)| *t == TypeId::of::<T>()).count()
    })
}
