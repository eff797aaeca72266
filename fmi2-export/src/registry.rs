//! The handles this library has handed out through the C API and not yet taken back:
//! instances (fmi2Component) and FMU states (fmi2FMUstate), each with its owner. Every
//! entry point looks a handle up here before it reads anything, so a stale, foreign or
//! forged handle (another FMU's state, a freed instance) is refused instead of
//! dereferenced, and the states an instance made are freed with it.
//!
//! A handle is not the object's address, which the allocator hands out again once the
//! object is freed (a stale handle would then reach the next instance), nor a number
//! counted in this library (another FMU, or a second loaded copy of this one, would
//! count the same numbers: a heart state's handle restored a plant state): it is an
//! address in a block of memory this library keeps for the life of the process, one
//! byte a handle, so no handle is handed out twice in the process by any FMU. An
//! instance is
//! marked busy while a call runs on it: a call that re-enters it (from the importer's
//! logger) is refused, and an fmi2FreeInstance from there frees it once the running
//! call returns.

use std::any::TypeId;
use std::collections::HashMap;
use std::sync::{Mutex, MutexGuard};

struct Entry {
    /// The object's address.
    addr: usize,
    ty: TypeId,
    /// The owning instance's handle (0: none).
    owner: usize,
    /// A call is running on it.
    busy: bool,
    /// Freed while busy: gone for every new call, freed when the running one returns.
    freeing: bool,
    /// An instance's own logger, for refusals that must not touch the instance (a call
    /// re-entering it while another runs).
    reporter: Option<crate::logger::Logger>,
}

static LIVE: Mutex<Option<HashMap<usize, Entry>>> = Mutex::new(None);
/// The next unused handle and the end of its block.
static HANDLES: Mutex<(usize, usize)> = Mutex::new((0, 0));
/// Handles a block holds (a byte each, kept for the life of the process: 64 KiB for
/// 65536 instances or states).
const BLOCK: usize = 1 << 16;

/// A handle no one in this process has had: the address of a byte of a block that is
/// never freed (no allocation by anyone can reuse it).
fn unique_handle() -> usize {
    let mut g = HANDLES.lock().unwrap_or_else(|p| p.into_inner());
    if g.0 == g.1 {
        let block: &'static mut [u8] = Box::leak(vec![0u8; BLOCK].into_boxed_slice());
        let start = block.as_ptr() as usize;
        *g = (start, start + BLOCK);
    }
    let h = g.0;
    g.0 += 1;
    h
}

fn live() -> MutexGuard<'static, Option<HashMap<usize, Entry>>> {
    // Each operation is a few lookups and one change made last: a panic elsewhere while
    // the lock was held cannot leave the map half-changed, so a poisoned lock is good.
    LIVE.lock().unwrap_or_else(|p| p.into_inner())
}

fn insert<T: 'static>(
    handle: usize,
    p: *mut T,
    owner: usize,
    reporter: Option<crate::logger::Logger>,
) -> usize {
    live().get_or_insert_with(HashMap::new).insert(
        handle,
        Entry {
            addr: p as usize,
            ty: TypeId::of::<T>(),
            owner,
            busy: false,
            freeing: false,
            reporter,
        },
    );
    handle
}

/// Hand out an instance `p`, with a logger for refusals that cannot go through it: its
/// handle, never handed out before in this process.
pub fn register_instance<T: 'static>(p: *mut T, reporter: crate::logger::Logger) -> usize {
    insert(unique_handle(), p, 0, Some(reporter))
}

/// Hand out a state `p` of instance `owner` (its handle): its handle.
pub fn register_state<T: 'static>(p: *mut T, owner: usize) -> usize {
    insert(unique_handle(), p, owner, None)
}

fn entry<T: 'static>(m: &HashMap<usize, Entry>, h: usize) -> Option<&Entry> {
    m.get(&h)
        .filter(|e| e.ty == TypeId::of::<T>() && !e.freeing)
}

/// The live `T` behind handle `h` (None: not ours, or freed).
pub fn get<T: 'static>(h: usize) -> Option<*mut T> {
    live()
        .as_ref()
        .and_then(|m| entry::<T>(m, h))
        .map(|e| e.addr as *mut T)
}

/// The owner of the live `T` behind `h` (None: not live).
pub fn owner_of<T: 'static>(h: usize) -> Option<usize> {
    live()
        .as_ref()
        .and_then(|m| entry::<T>(m, h))
        .map(|e| e.owner)
}

/// Why a call cannot run on a handle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refused {
    /// Not a live `T` of this library.
    NotLive,
    /// A call is already running on it (this one re-enters it).
    Busy,
}

/// A copy of instance `h`'s own logger (None: not a live instance).
pub fn reporter(h: usize) -> Option<crate::logger::Logger> {
    live()
        .as_ref()
        .and_then(|m| m.get(&h))
        .and_then(|e| e.reporter.clone())
}

/// Start a call on instance `h`: its address, marked busy until [`leave`].
pub fn enter<T: 'static>(h: usize) -> Result<*mut T, Refused> {
    let mut g = live();
    let e = g
        .as_mut()
        .and_then(|m| m.get_mut(&h))
        .filter(|e| e.ty == TypeId::of::<T>() && !e.freeing)
        .ok_or(Refused::NotLive)?;
    if e.busy {
        return Err(Refused::Busy);
    }
    e.busy = true;
    Ok(e.addr as *mut T)
}

/// End the call on instance `h`; the instance's address if it was freed meanwhile
/// (the caller frees it now).
pub fn leave<T: 'static>(h: usize) -> Option<*mut T> {
    let mut g = live();
    let m = g.as_mut()?;
    let e = m.get_mut(&h).filter(|e| e.ty == TypeId::of::<T>())?;
    e.busy = false;
    if e.freeing {
        m.remove(&h).map(|e| e.addr as *mut T)
    } else {
        None
    }
}

/// What fmi2FreeInstance may do with a handle.
#[derive(Debug, PartialEq, Eq)]
pub enum Free<T> {
    /// Not a live instance: nothing to free.
    NotLive,
    /// Forgotten: free it now.
    Now(*mut T),
    /// A call is running on it: it is gone for new calls and freed when that returns.
    Deferred,
}

/// Take instance `h` back for fmi2FreeInstance.
pub fn unregister_instance<T: 'static>(h: usize) -> Free<T> {
    let mut g = live();
    let Some(m) = g.as_mut() else {
        return Free::NotLive;
    };
    match m.get_mut(&h) {
        Some(e) if e.ty == TypeId::of::<T>() && !e.freeing => {
            if e.busy {
                e.freeing = true;
                Free::Deferred
            } else {
                m.remove(&h)
                    .map_or(Free::NotLive, |e| Free::Now(e.addr as *mut T))
            }
        }
        _ => Free::NotLive,
    }
}

/// Forget state `h`; its address if it was live.
pub fn unregister<T: 'static>(h: usize) -> Option<*mut T> {
    let mut g = live();
    let m = g.as_mut()?;
    match m.get(&h) {
        Some(e) if e.ty == TypeId::of::<T>() => m.remove(&h).map(|e| e.addr as *mut T),
        _ => None,
    }
}

/// Forget every live `T` owned by instance `owner` and return them (to be freed).
pub fn take_owned<T: 'static>(owner: usize) -> Vec<*mut T> {
    let mut g = live();
    let Some(m) = g.as_mut() else {
        return Vec::new();
    };
    let mine: Vec<usize> = m
        .iter()
        .filter(|(_, e)| e.ty == TypeId::of::<T>() && e.owner == owner)
        .map(|(h, _)| *h)
        .collect();
    mine.iter()
        .filter_map(|h| m.remove(h).map(|e| e.addr as *mut T))
        .collect()
}

/// How many handles of type `T` are live (for leak tests).
pub fn count<T: 'static>() -> usize {
    live().as_ref().map_or(0, |m| {
        m.values().filter(|e| e.ty == TypeId::of::<T>()).count()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quiet() -> crate::logger::Logger {
        crate::logger::Logger::new(None, std::ptr::null_mut(), "t", false)
    }

    #[test]
    fn a_freed_handle_is_never_handed_out_again() {
        let mut seen = std::collections::HashSet::new();
        for _ in 0..100 {
            let p = Box::into_raw(Box::new([0u64; 16]));
            let h = register_instance(p, quiet());
            assert!(seen.insert(h), "handle {h:#x} handed out twice");
            assert_eq!(get::<[u64; 16]>(h), Some(p));
            let Free::Now(q) = unregister_instance::<[u64; 16]>(h) else {
                panic!("not freed")
            };
            drop(unsafe { Box::from_raw(q) });
            assert_eq!(get::<[u64; 16]>(h), None);
            assert_eq!(enter::<[u64; 16]>(h), Err(Refused::NotLive));
        }
    }

    #[test]
    fn a_busy_instance_refuses_reentry_and_is_freed_after_its_call() {
        let p = Box::into_raw(Box::new(7u32));
        let h = register_instance(p, quiet());
        assert_eq!(enter::<u32>(h), Ok(p));
        assert_eq!(enter::<u32>(h), Err(Refused::Busy));
        assert_eq!(unregister_instance::<u32>(h), Free::Deferred);
        // Gone for any new call; a second free finds nothing.
        assert_eq!(get::<u32>(h), None);
        assert_eq!(unregister_instance::<u32>(h), Free::NotLive);
        assert_eq!(leave::<u32>(h), Some(p));
        drop(unsafe { Box::from_raw(p) });
        assert_eq!(leave::<u32>(h), None);
        // Another type behind the same number is not this one.
        let q = Box::into_raw(Box::new(1u8));
        let s = register_state(q, h);
        assert_eq!(get::<u32>(s), None);
        assert_eq!(owner_of::<u8>(s), Some(h));
        assert_eq!(take_owned::<u8>(h), vec![q]);
        drop(unsafe { Box::from_raw(q) });
    }
}
