//! One 2 kHz controller step (predictor update when a decimated sample is due, the
//! horizon, the MPC solve, computed torque) in closed loop with the plant library on
//! the default record: median and 99th percentile against the 500 us budget.
//!
//!     cargo bench -p predictor-fmu --bench controller

use nalgebra::Vector3;
use plant::{Phantom, PhantomParams};
use predictor::controller::{Controller, ControllerSettings};
use predictor::heart::HeartData;
use std::time::Instant;

fn main() {
    let data = HeartData::read_csv(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/heart_default.csv"),
    )
    .expect("the default record");
    let h = 1.0 / data.sample_rate;
    println!("controller step, 60 s default record at 2 kHz, closed loop with the plant library");
    println!(
        "{:<16} {:>10} {:>10} {:>10} {:>14}",
        "reference", "p50 us", "p99 us", "max us", "share of 500 us"
    );
    let default = predictor::predict::Kind::DEFAULT.name();
    for reference in [default, "rls-correlated", "fourier-ekf", "exact", "none"] {
        let settings = ControllerSettings {
            reference: reference.into(),
            data_file: std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../models/heart_default.csv"),
            ..ControllerSettings::default()
        };
        let mut c = Controller::new(settings, data.sample_rate).unwrap();
        let mut robot = Phantom::new(PhantomParams::DEFAULT, Vector3::zeros(), Vector3::zeros());
        let mut times = Vec::with_capacity(data.len());
        for k in 0..data.len() - 1 {
            let (q, qd) = (robot.encoder_angles(), robot.state.qd);
            let t0 = Instant::now();
            c.step(
                k as f64 * h,
                data.p[k],
                [q[0], q[1], q[2]],
                [qd[0], qd[1], qd[2]],
            )
            .unwrap();
            times.push(t0.elapsed().as_secs_f64() * 1e6);
            robot.step(h, &Vector3::from(c.tau));
        }
        times.sort_by(|a, b| a.total_cmp(b));
        let pct = |p: f64| times[((times.len() - 1) as f64 * p) as usize];
        println!(
            "{:<16} {:>10.2} {:>10.2} {:>10.1} {:>13.1}%",
            reference,
            pct(0.5),
            pct(0.99),
            times[times.len() - 1],
            100.0 * pct(0.99) / 500.0
        );
    }
}
