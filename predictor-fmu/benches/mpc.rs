//! One MPC solve (20 steps of 2.5 ms, three axes): the unconstrained fast path, a
//! solve with active torque limits on the first move (the exact active-set projection),
//! and the constraints over the whole horizon (torque limits at every move, the joint
//! limits on the predicted path; Clarabel) near the q2 stop.
//!
//!     cargo bench -p predictor-fmu --bench mpc

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::Vector3;
use plant::control::{torque_map, NominalModel};
use plant::kinematics::{forward, jacobian};
use predictor::mpc::{Constraints, JointFrame, Mpc, MpcSettings, MpcStatus};
use std::hint::black_box;

fn solves(c: &mut Criterion) {
    let s = MpcSettings::default();
    let q = Vector3::new(0.1, 0.3, 0.2);
    let map = torque_map(&NominalModel::phantom(), &q, &Vector3::new(0.2, -0.1, 0.3)).unwrap();
    let near: [Vec<f64>; 3] = [0, 1, 2].map(|ax| {
        (1..=s.steps)
            .map(|k| 1e-4 * (k as f64 * 0.1 + ax as f64).sin())
            .collect()
    });
    let far: [Vec<f64>; 3] = [0, 1, 2].map(|_| vec![0.05; s.steps]);
    let (p, v) = (Vector3::zeros(), Vector3::zeros());
    for (name, r, expect) in [
        (
            "unconstrained (limits inactive)",
            &near,
            MpcStatus::Unconstrained,
        ),
        (
            "constrained (closed-form projection)",
            &far,
            MpcStatus::Constrained,
        ),
    ] {
        let mut mpc = Mpc::new(s).unwrap();
        assert_eq!(mpc.solve(&p, &v, r, &map).status, expect, "{name}");
        c.bench_function(&format!("MPC solve, 3 x 20 steps, {name}"), |b| {
            b.iter(|| {
                mpc.reset();
                black_box(mpc.solve(black_box(&p), &v, r, &map))
            })
        });
    }
    // Near the q2 stop with a reference 1 cm beyond it: the joint rows are active.
    let l = NominalModel::phantom().inertial;
    let q = Vector3::new(0.0, -0.3, 0.07);
    let fr = JointFrame {
        q,
        tip: forward(l.l1, l.l2, &q),
        j_inv: jacobian(l.l1, l.l2, &q).try_inverse().unwrap(),
    };
    let map = torque_map(&NominalModel::phantom(), &q, &Vector3::zeros()).unwrap();
    let below: [Vec<f64>; 3] =
        [0, 1, 2].map(|ax| vec![fr.tip[ax] - if ax == 1 { 0.01 } else { 0.0 }; s.steps]);
    let mut mpc = Mpc::new(MpcSettings {
        constraints: Constraints::Horizon,
        ..s
    })
    .unwrap();
    let out = mpc.solve_at(&fr.tip, &v, &below, &map, Some(&fr));
    assert_eq!(out.status, MpcStatus::Constrained);
    c.bench_function(
        "MPC solve, 3 x 20 steps, horizon constraints (Clarabel, joint rows active)",
        |b| {
            b.iter(|| {
                mpc.reset();
                black_box(mpc.solve_at(black_box(&fr.tip), &v, &below, &map, Some(&fr)))
            })
        },
    );
}

criterion_group!(benches, solves);
criterion_main!(benches);
