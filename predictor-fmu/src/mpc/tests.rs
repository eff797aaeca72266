//! The MPC's tests: the fast path, the projection and the horizon QP against dense
//! Clarabel QPs, tracking, and the joint limits near a stop.

use super::project::torque_limits;
use super::*;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
};
use nalgebra::Matrix3;

/// The QP with the torque limits on the first `moves` moves, written densely and solved
/// by Clarabel: the moves, axis-major (3 x steps). The reference the fast path, the
/// projection and the horizon QP are held to.
fn dense_qp(mpc: &Mpc, f: &[DVector<f64>; 3], map: &TorqueMap, moves: usize) -> Option<Vec<f64>> {
    let n = mpc.s.steps;
    let nv = 3 * n;
    let mut p = DMatrix::<f64>::zeros(nv, nv);
    for ax in 0..3 {
        p.view_mut((ax * n, ax * n), (n, n)).copy_from(&mpc.h);
    }
    let scale = 1.0 / mpc.h.amax();
    p *= scale;
    let q: Vec<f64> = (0..3)
        .flat_map(|ax| f[ax].iter().map(|v| v * scale).collect::<Vec<_>>())
        .collect();
    let (a, b) = torque_limits(map, &mpc.s.tau_max, moves, nv, |k, ax| ax * n + k);
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .build()
        .ok()?;
    let mut solver = DefaultSolver::new(
        &CscMatrix::from(p.row_iter()).to_triu(),
        &q,
        &CscMatrix::from(a.row_iter()),
        &b,
        &[NonnegativeConeT(6 * moves)],
        settings,
    )
    .ok()?;
    solver.solve();
    matches!(
        solver.solution.status,
        SolverStatus::Solved | SolverStatus::AlmostSolved
    )
    .then(|| solver.solution.x.clone())
}

/// The first move of [`dense_qp`] with only it constrained.
fn first_move_qp(mpc: &Mpc, f: &[DVector<f64>; 3], map: &TorqueMap) -> Option<Vector3<f64>> {
    let n = mpc.s.steps;
    dense_qp(mpc, f, map, 1).map(|x| Vector3::new(x[0], x[n], x[2 * n]))
}

/// A torque map of a unit-mass point robot with no bias: tau = a.
fn unit_map() -> TorqueMap {
    TorqueMap {
        a: Matrix3::identity(),
        b: Vector3::zeros(),
    }
}

fn reference(f: impl Fn(usize, f64) -> f64, s: &MpcSettings, t0: f64) -> [Vec<f64>; 3] {
    [0, 1, 2].map(|ax| (1..=s.steps).map(|k| f(ax, t0 + s.lead(k))).collect())
}

/// Tight limits (0.5 N m) and a torque map that couples the axes.
fn tight() -> (MpcSettings, Mpc, TorqueMap) {
    let s = MpcSettings {
        tau_max: [0.5, 0.5, 0.5],
        ..MpcSettings::default()
    };
    let map = TorqueMap {
        a: Matrix3::new(1.0, 0.3, 0.0, 0.2, 1.0, 0.1, 0.0, 0.4, 1.0),
        b: Vector3::new(0.1, -0.2, 0.0),
    };
    (s, Mpc::new(s).unwrap(), map)
}

/// Run the MPC on ideal double integrators; the tracking RMS over the last half.
fn track(
    s: MpcSettings,
    f: &dyn Fn(usize, f64) -> f64,
    seconds: f64,
    map: &TorqueMap,
) -> (f64, usize) {
    let mut mpc = Mpc::new(s).unwrap();
    let h = 0.0005;
    let (mut p, mut v) = (Vector3::zeros(), Vector3::zeros());
    let mut sq = 0.0;
    let mut count = 0;
    let mut constrained = 0;
    let n = (seconds / h) as usize;
    for i in 0..n {
        let t = i as f64 * h;
        let out = mpc.solve(&p, &v, &reference(f, &s, t), map);
        if out.status != MpcStatus::Unconstrained {
            constrained += 1;
        }
        // With tau = A a + b the robot realizes the commanded a (if it fits).
        p += v * h + out.acc * (0.5 * h * h);
        v += out.acc * h;
        if i > n / 2 {
            sq += (0..3).map(|ax| (p[ax] - f(ax, t + h)).powi(2)).sum::<f64>();
            count += 1;
        }
    }
    ((sq / count as f64).sqrt(), constrained)
}

#[test]
fn tracks_a_heart_like_reference_closely() {
    // 5 mm at 2 Hz plus a harmonic: the MPC sees the future, so the lag is small.
    let f = |ax: usize, t: f64| {
        0.005 * (2.0 * std::f64::consts::PI * 2.0 * t + ax as f64).sin()
            + 0.002 * (2.0 * std::f64::consts::PI * 6.0 * t).cos()
    };
    // A stiff tuning (effort 1e-11, about 90 Hz) follows to within 10 um.
    let stiff = MpcSettings {
        tau_max: [1e9; 3],
        effort: 1e-11,
        ..MpcSettings::default()
    };
    let (rms, constrained) = track(stiff, &f, 2.0, &unit_map());
    assert!(rms < 1e-5, "RMS tracking error {rms} m");
    assert_eq!(constrained, 0);
    // The default (about 11 Hz, calibrated to the paper's Table I) trades error for
    // effort: measured 0.37 mm on this 5 mm, 2 Hz + 6 Hz reference.
    let soft = MpcSettings {
        tau_max: [1e9; 3],
        ..MpcSettings::default()
    };
    let (rms_soft, _) = track(soft, &f, 2.0, &unit_map());
    assert!(rms < rms_soft && rms_soft < 5e-4, "{rms} {rms_soft}");
}

#[test]
fn the_fast_path_is_the_qp_optimum_when_no_limit_is_active() {
    let s = MpcSettings {
        tau_max: [1e3; 3],
        ..MpcSettings::default()
    };
    let mut mpc = Mpc::new(s).unwrap();
    let r = reference(|ax, t: f64| 0.001 * (t * 10.0 + ax as f64).sin(), &s, 0.0);
    let p = Vector3::new(0.0005, -0.0002, 0.0);
    let v = Vector3::new(0.01, 0.0, -0.02);
    let map = unit_map();
    let out = mpc.solve(&p, &v, &r, &map);
    assert_eq!(out.status, MpcStatus::Unconstrained);
    mpc.reset();
    let f = [0, 1, 2].map(|i| mpc.gradient(p[i], v[i], &r[i], 0.0));
    let qp = first_move_qp(&mpc, &f, &map).expect("solved");
    assert!(
        (qp - out.acc).norm() < 1e-6 * (1.0 + out.acc.norm()),
        "{qp} vs {}",
        out.acc
    );
}

#[test]
fn active_limits_are_respected_and_the_qp_beats_scaling() {
    // A far reference with tight, coupled torque limits.
    let (s, mut mpc, map) = tight();
    let r = reference(|ax, _| 0.01 * (ax as f64 + 1.0), &s, 0.0);
    let (p, v) = (Vector3::zeros(), Vector3::zeros());
    let f = [0, 1, 2].map(|i| mpc.gradient(p[i], v[i], &r[i], 0.0));
    let out = mpc.solve(&p, &v, &r, &map);
    assert_eq!(out.status, MpcStatus::Constrained);
    let tau = map.torque(&out.acc);
    for j in 0..3 {
        assert!(tau[j].abs() <= 0.5 + 1e-6, "tau = {tau}");
    }
    // The QP's first move is at least as good as the unconstrained one scaled into
    // the limits (with the later moves free): compare the optimal costs.
    let cost_with_first = |a0: Vector3<f64>| {
        // Best later moves given a0: minimize over a[1..] in closed form per axis.
        let n = s.steps;
        let mut total = 0.0;
        for ax in 0..3 {
            let h = &mpc.h;
            let h11 = h.view((1, 1), (n - 1, n - 1)).clone_owned();
            let h10 = h.view((1, 0), (n - 1, 1)).clone_owned();
            let rhs = -(h10 * a0[ax]) - f[ax].rows(1, n - 1);
            let rest = h11.cholesky().unwrap().solve(&rhs);
            let mut a = DVector::zeros(n);
            a[0] = a0[ax];
            a.rows_mut(1, n - 1).copy_from(&rest);
            total += 0.5 * a.dot(&(h * &a)) + f[ax].dot(&a);
        }
        total
    };
    let unconstrained = Vector3::from_fn(|i, _| -(&mpc.h_inv * &f[i])[0]);
    let scaled = scale_into(&map, &unconstrained, &s.tau_max);
    assert!(cost_with_first(out.acc) <= cost_with_first(scaled) + 1e-12);
}

#[test]
fn reliability_weights_fall_with_lead_and_uniform_is_the_limit() {
    let s = MpcSettings {
        weights: Weights::Reliability {
            sigma0: 1e-4,
            slope: 0.01,
        },
        ..MpcSettings::default()
    };
    let m = Mpc::new(s).unwrap();
    assert!(m.w.iter().zip(m.w.iter().skip(1)).all(|(a, b)| b < a));
    let flat = Mpc::new(MpcSettings {
        weights: Weights::Reliability {
            sigma0: 1e-4,
            slope: 0.0,
        },
        ..MpcSettings::default()
    })
    .unwrap();
    assert!(flat.w.iter().all(|w| (*w - 1.0).abs() < 1e-15));
}

#[test]
fn bad_settings_are_refused() {
    assert!(Mpc::new(MpcSettings {
        steps: 0,
        ..Default::default()
    })
    .is_err());
    assert!(Mpc::new(MpcSettings {
        dt: 1.0,
        ..Default::default()
    })
    .is_err());
    assert!(Mpc::new(MpcSettings {
        tau_max: [0.0; 3],
        ..Default::default()
    })
    .is_err());
}

/// The projection as a Clarabel QP (what the closed form replaced), the reference.
fn project_by_clarabel(
    map: &TorqueMap,
    a_u: &Vector3<f64>,
    tau_max: &[f64; 3],
) -> Option<Vector3<f64>> {
    let p = CscMatrix::new(3, 3, vec![0, 1, 2, 3], vec![0, 1, 2], vec![1.0, 1.0, 1.0]);
    let q = vec![-a_u[0], -a_u[1], -a_u[2]];
    let (a, b) = torque_limits(map, tau_max, 1, 3, |_, ax| ax);
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .tol_gap_abs(1e-12)
        .tol_gap_rel(1e-12)
        .tol_feas(1e-12)
        .build()
        .ok()?;
    let ac = CscMatrix::from(a.row_iter());
    let mut solver = DefaultSolver::new(&p, &q, &ac, &b, &[NonnegativeConeT(6)], settings).ok()?;
    solver.solve();
    let x = &solver.solution.x;
    Some(Vector3::new(x[0], x[1], x[2]))
}

#[test]
fn the_closed_form_projection_is_the_qp_optimum() {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
    let mut active = [0usize; 4];
    for _ in 0..2000 {
        let m = Matrix3::from_fn(|i, j| rng.random::<f64>() - 0.5 + if i == j { 1.0 } else { 0.0 });
        let map = TorqueMap {
            a: m,
            b: Vector3::from_fn(|_, _| 0.2 * (rng.random::<f64>() - 0.5)),
        };
        let tau_max = [0.3 + rng.random::<f64>(), 0.3 + rng.random::<f64>(), 0.5];
        let a_u = Vector3::from_fn(|_, _| 4.0 * (rng.random::<f64>() - 0.5));
        let tau_u = map.torque(&a_u);
        if (0..3).all(|j| tau_u[j].abs() <= tau_max[j]) {
            continue;
        }
        let x = project(&map, &a_u, &tau_max).expect("A is invertible");
        let tau = map.torque(&x);
        let on = (0..3)
            .filter(|&j| (tau[j].abs() - tau_max[j]).abs() < 1e-9)
            .count();
        active[on] += 1;
        for j in 0..3 {
            assert!(
                tau[j].abs() <= tau_max[j] * (1.0 + 1e-9),
                "{tau} {tau_max:?}"
            );
        }
        let r = project_by_clarabel(&map, &a_u, &tau_max).unwrap();
        // Clarabel is an interior-point method: optimal to about 1e-8; the closed
        // form is exact, so it is never further from a_u than Clarabel's answer.
        assert!((x - r).norm() < 1e-6 * (1.0 + r.norm()), "{x} vs {r}");
        assert!((x - a_u).norm() <= (r - a_u).norm() + 1e-9);
    }
    // Faces of every dimension were exercised: one, two and three active limits.
    assert!(
        active[1] > 50 && active[2] > 50 && active[3] > 5,
        "{active:?}"
    );
}

#[test]
fn the_projection_equals_the_full_qp_with_the_first_move_constrained() {
    let (s, mut mpc, map) = tight();
    let r = reference(
        |ax, t: f64| 0.01 * (ax as f64 + 1.0) * (1.0 + 5.0 * t),
        &s,
        0.0,
    );
    let (p, v) = (
        Vector3::new(0.001, 0.0, -0.002),
        Vector3::new(0.0, 0.05, 0.0),
    );
    let f = [0, 1, 2].map(|i| mpc.gradient(p[i], v[i], &r[i], 0.0));
    let full = first_move_qp(&mpc, &f, &map).unwrap();
    let out = mpc.solve(&p, &v, &r, &map);
    assert_eq!(out.status, MpcStatus::Constrained);
    // The 60-variable QP is solved to about 1e-5 relative, the 3-variable one tighter.
    assert!(
        (out.acc - full).norm() < 1e-4 * full.norm(),
        "{} vs {full}",
        out.acc
    );
}

fn horizon(s: MpcSettings) -> MpcSettings {
    MpcSettings {
        constraints: Constraints::Horizon,
        ..s
    }
}

/// A frame of the PHANToM at `q` (nominal link lengths).
fn frame(q: Vector3<f64>) -> JointFrame {
    let l = plant::params::Inertial::PHANTOM_1_5A;
    JointFrame {
        q,
        tip: plant::kinematics::forward(l.l1, l.l2, &q),
        j_inv: plant::kinematics::jacobian(l.l1, l.l2, &q)
            .try_inverse()
            .unwrap(),
    }
}

/// The joint path the last solve plans, linearized as the constraints are.
fn planned_path(mpc: &Mpc, fr: &JointFrame, p: Vector3<f64>, v: Vector3<f64>) -> Vec<Vector3<f64>> {
    let dt = mpc.s.dt;
    let (mut p, mut v) = (p, v);
    mpc.moves()
        .iter()
        .map(|a| {
            let a = Vector3::from(*a);
            p += v * dt + a * (0.5 * dt * dt);
            v += a * dt;
            fr.q + fr.j_inv * (p - fr.tip)
        })
        .collect()
}

#[test]
fn constraint_names_round_trip_and_others_are_refused() {
    for (c, name) in Constraints::ALL {
        assert_eq!(Constraints::parse(name), Ok(c));
        assert_eq!(c.name(), name);
    }
    assert!(Constraints::parse("all").is_err());
    assert!(Mpc::new(MpcSettings {
        joints: JointLimits {
            margin: 0.5,
            ..JointLimits::default()
        },
        ..Default::default()
    })
    .is_err());
}

#[test]
fn over_the_horizon_with_no_limit_reached_the_answer_is_the_unconstrained_one() {
    let s = MpcSettings {
        tau_max: [1e3; 3],
        ..MpcSettings::default()
    };
    let r = reference(|ax, t: f64| 0.001 * (t * 10.0 + ax as f64).sin(), &s, 0.0);
    let (p, v) = (Vector3::new(0.0005, 0.0, 0.0), Vector3::zeros());
    let fr = frame(Vector3::new(0.1, 0.3, 0.2));
    let mut first = Mpc::new(s).unwrap();
    let mut over = Mpc::new(horizon(s)).unwrap();
    let a = first.solve(&p, &v, &r, &unit_map());
    let b = over.solve_at(
        &(p + fr.tip),
        &v,
        &shift(&r, &fr.tip),
        &unit_map(),
        Some(&fr),
    );
    assert_eq!(a.status, MpcStatus::Unconstrained);
    assert_eq!(b.status, MpcStatus::Unconstrained);
    assert!(
        (a.acc - b.acc).norm() < 1e-9 * a.acc.norm(),
        "{} vs {}",
        a.acc,
        b.acc
    );
}

/// `r` moved by `by` (the tip's position in the robot frame).
fn shift(r: &[Vec<f64>; 3], by: &Vector3<f64>) -> [Vec<f64>; 3] {
    [0, 1, 2].map(|ax| r[ax].iter().map(|x| x + by[ax]).collect())
}

#[test]
fn the_torque_limits_hold_at_every_move_and_equal_the_dense_qp() {
    // A far reference and tight, coupled limits: every move of the plan is limited.
    let (s, _, map) = tight();
    let mut mpc = Mpc::new(horizon(s)).unwrap();
    let r = reference(|ax, _| 0.01 * (ax as f64 + 1.0), &s, 0.0);
    let (p, v) = (Vector3::zeros(), Vector3::zeros());
    let out = mpc.solve(&p, &v, &r, &map);
    assert_eq!(out.status, MpcStatus::Constrained);
    for a in mpc.moves() {
        let tau = map.torque(&Vector3::from(*a));
        assert!((0..3).all(|j| tau[j].abs() <= 0.5 * (1.0 + 1e-6)), "{tau}");
    }
    // The same QP written densely (torque rows only) gives the same optimum: the same
    // cost to 1e-6 and the same first move (the last moves barely change the cost).
    let n = s.steps;
    let f = [0, 1, 2].map(|i| mpc.gradient(p[i], v[i], &r[i], 0.0));
    let dense = dense_qp(&mpc, &f, &map, n).unwrap();
    let dense = [0, 1, 2].map(|ax| DVector::from_column_slice(&dense[ax * n..(ax + 1) * n]));
    let plan = [0, 1, 2].map(|ax| DVector::from_iterator(n, mpc.moves().iter().map(|a| a[ax])));
    let (c_plan, c_dense) = (mpc.cost(&plan, &f), mpc.cost(&dense, &f));
    assert!(
        (c_plan - c_dense).abs() <= 1e-6 * c_dense.abs(),
        "{c_plan} vs {c_dense}"
    );
    let d0 = Vector3::new(dense[0][0], dense[1][0], dense[2][0]);
    assert!(
        (out.acc - d0).norm() < 1e-4 * d0.norm(),
        "{} vs {d0}",
        out.acc
    );
    // And a second solve from another state reuses the set-up solver.
    let out2 = mpc.solve(&Vector3::new(0.002, 0.0, 0.0), &v, &r, &map);
    assert_eq!(out2.status, MpcStatus::Constrained);
}

#[test]
fn the_planned_joint_path_keeps_off_the_stops_where_the_first_move_alone_does_not() {
    // The arm near its q2 lower stop (-0.35 rad) and a reference beyond it: q2 falls
    // as the tip goes down (y), so a reference 3 cm lower pulls q2 past the stop.
    let s = MpcSettings::default();
    let q = Vector3::new(0.0, -0.25, 0.1);
    let fr = frame(q);
    let (p, v) = (fr.tip, Vector3::zeros());
    let r = [0, 1, 2].map(|ax| {
        (1..=s.steps)
            .map(|_| fr.tip[ax] - if ax == 1 { 0.03 } else { 0.0 })
            .collect::<Vec<_>>()
    });
    let map = TorqueMap {
        a: Matrix3::identity() * 0.01,
        b: Vector3::zeros(),
    };
    let lim = s.joints;
    let mut first = Mpc::new(s).unwrap();
    first.solve_at(&p, &v, &r, &map, Some(&fr));
    let worst = |path: &[Vector3<f64>]| path.iter().map(|q| q[1]).fold(f64::INFINITY, f64::min);
    let free = worst(&planned_path(&first, &fr, p, v));
    assert!(
        free < lim.q_min[1],
        "the unconstrained plan reaches q2 = {free}"
    );
    let mut over = Mpc::new(horizon(s)).unwrap();
    let out = over.solve_at(&p, &v, &r, &map, Some(&fr));
    assert_eq!(out.status, MpcStatus::Constrained);
    let path = planned_path(&over, &fr, p, v);
    let bound = lim.q_min[1] + lim.margin;
    assert!(
        worst(&path) >= bound - 1e-6,
        "q2 = {} against {bound}",
        worst(&path)
    );
    // It still goes as far towards the reference as the bound lets it.
    assert!(worst(&path) < bound + 1e-3, "q2 = {}", worst(&path));
}

#[test]
fn past_the_margin_already_the_plan_leads_back_instead_of_failing() {
    // q2 inside the margin zone, moving towards the stop: no plan meets the bound at
    // the first lead, the slacks take it, and the plan turns back.
    let s = horizon(MpcSettings {
        joints: JointLimits {
            margin: 0.03,
            ..JointLimits::default()
        },
        ..MpcSettings::default()
    });
    let lim = s.joints;
    let q = Vector3::new(0.0, lim.q_min[1] + 0.2 * lim.margin, 0.1);
    let fr = frame(q);
    let v = Vector3::new(0.0, -0.1, 0.0);
    let r = [0, 1, 2].map(|ax| vec![fr.tip[ax]; s.steps]);
    let map = TorqueMap {
        a: Matrix3::identity() * 0.01,
        b: Vector3::zeros(),
    };
    let mut mpc = Mpc::new(s).unwrap();
    let out = mpc.solve_at(&fr.tip, &v, &r, &map, Some(&fr));
    assert_eq!(out.status, MpcStatus::Constrained);
    let path = planned_path(&mpc, &fr, fr.tip, v);
    // Never onto the stop, and back within a tenth of the margin by the end.
    let low = path.iter().map(|q| q[1]).fold(f64::INFINITY, f64::min);
    assert!(low > lim.q_min[1], "the plan reaches q2 = {low}");
    let last = path.last().unwrap()[1];
    let bound = lim.q_min[1] + lim.margin;
    assert!(
        last >= bound - 0.1 * lim.margin,
        "the plan ends at q2 = {last}"
    );
}
