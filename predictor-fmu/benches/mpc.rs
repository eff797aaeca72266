//! One MPC solve (20 steps of 2.5 ms, three axes): the unconstrained fast path and a
//! solve with active torque limits (the exact active-set projection), at a PHANToM configuration.
//!
//!     cargo bench -p predictor-fmu --bench mpc

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::Vector3;
use plant::control::{torque_map, NominalModel};
use predictor::mpc::{Mpc, MpcSettings, MpcStatus};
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
}

criterion_group!(benches, solves);
criterion_main!(benches);
