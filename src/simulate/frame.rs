//! The frame the loop is scored in: the controller's base, the record's centre and
//! whether the record lies in the PHANToM's workspace seen from the base.

use anyhow::{anyhow, Result};
use predictor::heart::HeartData;

/// The record's mean POI over its measured samples, mm.
pub(super) fn record_centre(data: &HeartData) -> [f64; 3] {
    let mut sum = [0.0; 3];
    let mut n = 0usize;
    for p in data.p.iter().filter(|p| p.iter().all(|v| v.is_finite())) {
        (0..3).for_each(|a| sum[a] += p[a]);
        n += 1;
    }
    sum.map(|v| v / n.max(1) as f64)
}

/// The controller's base[1..3] as the --param list sets them (default 0), mm.
pub(super) fn base_of(params: &[(String, String)]) -> Result<[f64; 3]> {
    let mut base = [0.0; 3];
    for (n, v) in params {
        for (i, b) in base.iter_mut().enumerate() {
            if *n == format!("base[{}]", i + 1) {
                *b = v
                    .parse()
                    .map_err(|_| anyhow!("--param {n}={v}: not a number"))?;
            }
        }
    }
    Ok(base)
}

/// Whether the record, seen from `base`, lies where the PHANToM can reach without its
/// stops (a record off the workspace gets the arm pressed on a stop and an error of
/// millimetres, whatever the predictor): a warning naming the share of samples out of
/// reach, or None. Every 20th measured sample is tried by inverse kinematics.
pub(super) fn workspace_warning(data: &HeartData, base: &[f64; 3]) -> Option<String> {
    use plant::PhantomParams;
    let p = PhantomParams::DEFAULT;
    let (l1, l2) = (p.inertial.l1, p.inertial.l2);
    let (mut tried, mut out) = (0usize, 0usize);
    for y in data
        .p
        .iter()
        .step_by(20)
        .filter(|y| y.iter().all(|v| v.is_finite()))
    {
        tried += 1;
        let r = nalgebra::Vector3::from([0, 1, 2].map(|a| (y[a] - base[a]) * 1e-3));
        let ok = plant::kinematics::inverse(l1, l2, &r)
            .is_some_and(|q| p.stops.allow(&[q[0], q[1], q[2]]));
        if !ok {
            out += 1;
        }
    }
    (out > 0).then(|| {
        let c = record_centre(data);
        format!(
            "{:.0}% of the record lies outside the PHANToM's workspace seen from base \
             ({}, {}, {}) mm (its centre ({:.1}, {:.1}, {:.1}) mm): the arm will sit on its \
             stops there; --center puts the record's centre at the workspace's, or set \
             --param base[1..3]",
            100.0 * out as f64 / tried.max(1) as f64,
            base[0],
            base[1],
            base[2],
            c[0],
            c[1],
            c[2]
        )
    })
}
