//! A control step allocates nothing once the controller runs (the house habit: no
//! allocation in doStep, the RLS update or the MPC solve), counted by a global
//! allocator around steps of the controller in closed loop with the plant library,
//! for every reference source, with torque limits active and with dropouts.

use nalgebra::Vector3;
use plant::{Phantom, PhantomParams};
use predictor::controller::{Controller, ControllerSettings};
use predictor::heart::generate::{generate, HeartParams};
use predictor::predict::Kind;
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

/// What the counted steps (8 to 10 s of a closed loop at 2 kHz) allocated, and how many
/// of them the torque limits shaped (MPC status 1). `points` further points beside the
/// POI (its position plus an offset each, with noise) reach the predictor.
fn allocations(reference: &str, tau_max: f64, dropouts: bool, points: usize) -> (usize, usize) {
    allocations_with(reference, tau_max, dropouts, points, |_| {})
}

/// [`allocations`] with the controller's settings changed by `change`.
fn allocations_with(
    reference: &str,
    tau_max: f64,
    dropouts: bool,
    points: usize,
    change: impl Fn(&mut ControllerSettings),
) -> (usize, usize) {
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
        aux_channels: 3 * points,
        ..ControllerSettings::default()
    };
    s.mpc.tau_max = [tau_max; 3];
    change(&mut s);
    let mut c = Controller::new(s, rate).unwrap();
    let mut robot = Phantom::new(PhantomParams::DEFAULT, Vector3::zeros(), Vector3::zeros());
    let (mut total, mut limited) = (0, 0);
    let mut aux = vec![0.0; 3 * points];
    for k in 0..(10.0 * rate) as usize {
        let t = k as f64 / rate;
        let q = robot.encoder_angles();
        let qd = robot.state.qd;
        let y = rec.data.p[k];
        for (i, a) in aux.iter_mut().enumerate() {
            *a = y[i % 3] + (i / 3) as f64 + 0.05 * ((k * 7 + i * 13) % 11) as f64;
        }
        let counting = k >= (8.0 * rate) as usize;
        COUNTING.store(counting, Ordering::Relaxed);
        let before = ALLOCS.load(Ordering::Relaxed);
        c.step_with(t, y, &aux, q.into(), qd.into()).unwrap();
        total += ALLOCS.load(Ordering::Relaxed) - before;
        COUNTING.store(false, Ordering::Relaxed);
        if counting && c.status == 1 {
            limited += 1;
        }
        robot.step(1.0 / rate, &Vector3::from(c.tau));
    }
    let _ = std::fs::remove_file(&path);
    (total, limited)
}

#[test]
fn a_control_step_allocates_nothing() {
    // Every predictor (the default among them) and the two other sources.
    let sources = Kind::ALL.iter().map(|k| k.name()).chain(["exact", "none"]);
    for reference in sources {
        assert_eq!(allocations(reference, 0.32, false, 0).0, 0, "{reference}");
    }
    // The predictors that take further channels, with three further points.
    for k in [Kind::RlsBank, Kind::RlsVarx, Kind::RlsGated, Kind::Krls] {
        assert_eq!(
            allocations(k.name(), 0.32, false, 3).0,
            0,
            "{} with points",
            k.name()
        );
    }
    // Tight torque limits: the constrained path (the projection) runs too.
    let (allocs, limited) = allocations(Kind::DEFAULT.name(), 0.02, false, 0);
    assert_eq!(allocs, 0, "constrained");
    assert!(
        limited > 1000,
        "the torque limits shaped only {limited} of 4000 steps"
    );
    assert_eq!(
        allocations(Kind::DEFAULT.name(), 0.32, true, 3).0,
        0,
        "dropouts"
    );
    // The constraints over the horizon near the q2 stop (the heart 70 mm below the
    // workspace's centre): Clarabel's QP, set up in the first constrained step, then
    // only its numbers change. Clarabel 0.11 itself allocates once per solve, 404
    // bytes: its timers clear the nested timer maps of the last solve and build them
    // again (`Timers::start_as_current`); nothing else in the step allocates.
    let (allocs, limited) = allocations_with(Kind::DEFAULT.name(), 0.32, false, 0, |s| {
        s.mpc.constraints = predictor::mpc::Constraints::Horizon;
        // A wider margin than the default's, so that the QP runs in many counted steps.
        s.mpc.joints.margin = 0.01;
        s.base[1] = 70.0;
    });
    assert_eq!(
        allocs, limited,
        "horizon constraints: one allocation per QP solve ({limited} solves)"
    );
    assert!(
        limited > 100,
        "the horizon QP ran in only {limited} of 4000 steps"
    );
}
