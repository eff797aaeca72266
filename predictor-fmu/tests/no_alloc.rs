//! A control step allocates nothing once the controller runs (the house habit: no
//! allocation in doStep, the RLS update or the MPC solve), counted by a global
//! allocator around steps of the controller in closed loop with the plant library,
//! for every reference source, with torque limits active and with dropouts.

use nalgebra::Vector3;
use plant::{Phantom, PhantomParams};
use predictor::controller::{Controller, ControllerSettings};
use predictor::heart::generate::{generate, HeartParams};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

struct Counting;
static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        System.alloc(l)
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        System.dealloc(p, l)
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        System.realloc(p, l, n)
    }
}

#[global_allocator]
static A: Counting = Counting;

/// Allocations in `steps` closed-loop steps after `warm` steps (seconds at 2 kHz).
fn allocations(reference: &str, tau_max: f64, dropouts: bool) -> usize {
    let rate = 2000.0;
    let hs = HeartParams {
        duration: 12.0,
        seed: 3,
        dropouts_per_minute: if dropouts { 60.0 } else { 0.0 },
        ..HeartParams::default()
    };
    let rec = generate(&hs).unwrap();
    let path = std::env::temp_dir().join(format!("armc-noalloc-{}.csv", std::process::id()));
    rec.data
        .write_csv(&mut std::fs::File::create(&path).unwrap())
        .unwrap();
    let mut s = ControllerSettings {
        reference: reference.into(),
        data_file: path.clone(),
        ..ControllerSettings::default()
    };
    s.mpc.tau_max = [tau_max; 3];
    let mut c = Controller::new(s, rate).unwrap();
    let mut robot = Phantom::new(PhantomParams::DEFAULT, Vector3::zeros(), Vector3::zeros());
    let mut total = 0;
    for k in 0..(10.0 * rate) as usize {
        let t = k as f64 / rate;
        let q = robot.encoder_angles();
        let qd = robot.state.qd;
        COUNTING.store(k >= (8.0 * rate) as usize, Ordering::Relaxed);
        let before = ALLOCS.load(Ordering::Relaxed);
        c.step(t, rec.data.p[k], q.into(), qd.into()).unwrap();
        total += ALLOCS.load(Ordering::Relaxed) - before;
        COUNTING.store(false, Ordering::Relaxed);
        robot.step(1.0 / rate, &Vector3::from(c.tau));
    }
    let _ = std::fs::remove_file(&path);
    total
}

#[test]
fn a_control_step_allocates_nothing() {
    for reference in [
        "rls-correlated",
        "rls-adaptive",
        "rls-independent",
        "fourier-ekf",
        "krls",
        "rls-varx",
        "rls-gated",
        "rls-auto",
        "nlms",
        "previous-cycle",
        "last-value",
        "exact",
        "none",
    ] {
        assert_eq!(allocations(reference, 0.32, false), 0, "{reference}");
    }
    // Tight torque limits: the constrained path (the projection) runs too.
    assert_eq!(allocations("rls-correlated", 0.02, false), 0, "constrained");
    assert_eq!(allocations("rls-correlated", 0.32, true), 0, "dropouts");
}
