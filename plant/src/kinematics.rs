//! Forward and inverse kinematics of the PHANToM and its Jacobian.
//!
//! Frame (Cavusoglu et al. 2002): origin at the tip for q = 0, y up (gravity along -y),
//! z towards the user, x to the side. At q = 0 the upper arm (l1) is horizontal along z
//! and the lower arm (l2) hangs vertically. Positions in metres.

use nalgebra::{Matrix3, Vector3};

/// Tip position for joint angles `q`, m.
pub fn forward(l1: f64, l2: f64, q: &Vector3<f64>) -> Vector3<f64> {
    let (s1, c1) = q[0].sin_cos();
    let (s2, c2) = q[1].sin_cos();
    let (s3, c3) = q[2].sin_cos();
    let r = l1 * c2 + l2 * s3;
    Vector3::new(s1 * r, l2 - l2 * c3 + l1 * s2, -l1 + c1 * r)
}

/// d(tip)/dq, m/rad.
pub fn jacobian(l1: f64, l2: f64, q: &Vector3<f64>) -> Matrix3<f64> {
    let (s1, c1) = q[0].sin_cos();
    let (s2, c2) = q[1].sin_cos();
    let (s3, c3) = q[2].sin_cos();
    let r = l1 * c2 + l2 * s3;
    Matrix3::new(
        c1 * r,
        -l1 * s1 * s2,
        l2 * s1 * c3,
        0.0,
        l1 * c2,
        l2 * s3,
        -s1 * r,
        -l1 * c1 * s2,
        l2 * c1 * c3,
    )
}

/// Joint angles that put the tip at `p`, or None when `p` is out of reach of the two
/// links. Of the two elbow solutions it returns the one with |q2 - q3| < pi/2, the
/// PHANToM's (the elbow between folded and stretched), which contains q = 0; and of
/// the two base angles, the one with the tip in front of the joint-1 axis
/// (r = l1 c2 + l2 s3 > 0). Every pose the stops allow has r > 0 (tested over the
/// limits, the coupled q2 - q3 stop included), so this is the whole workspace.
pub fn inverse(l1: f64, l2: f64, p: &Vector3<f64>) -> Option<Vector3<f64>> {
    let q1 = p[0].atan2(p[2] + l1);
    let r = (p[0] * p[0] + (p[2] + l1) * (p[2] + l1)).sqrt();
    let h = p[1] - l2;
    // l1 c2 = r - l2 s3, l1 s2 = h + l2 c3  =>  r s3 - h c3 = (r^2 + h^2 + l2^2 - l1^2) / (2 l2)
    let rho = (r * r + h * h).sqrt();
    let k = (r * r + h * h + l2 * l2 - l1 * l1) / (2.0 * l2);
    if rho == 0.0 || (k / rho).abs() > 1.0 {
        return None;
    }
    let phi = h.atan2(r);
    let q3 = phi + (k / rho).asin();
    let q2 = (h + l2 * q3.cos()).atan2(r - l2 * q3.sin());
    Some(Vector3::new(q1, q2, q3))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Stops;

    #[test]
    fn every_allowed_pose_has_the_tip_in_front_and_inverts() {
        let (l1, l2) = (0.215, 0.170);
        let s = Stops::DEFAULT;
        let mut n = 0;
        for i in 0..=12 {
            for j in 0..=24 {
                for k in 0..=24 {
                    let f = |n: usize, a: usize, of: usize| {
                        s.q_min[a] + (s.q_max[a] - s.q_min[a]) * n as f64 / of as f64
                    };
                    let q = [f(i, 0, 12), f(j, 1, 24), f(k, 2, 24)];
                    if !s.contains(&q) {
                        continue;
                    }
                    n += 1;
                    let q = Vector3::from(q);
                    let r = l1 * q[1].cos() + l2 * q[2].sin();
                    assert!(r > 0.01, "q = {q:?}: r = {r}");
                    let back = inverse(l1, l2, &forward(l1, l2, &q)).expect("reachable");
                    assert!((back - q).norm() < 1e-9, "{q:?} -> {back:?}");
                }
            }
        }
        assert!(n > 2000, "{n} poses");
    }
    use crate::params::Inertial;
    use std::f64::consts::FRAC_PI_2;

    const L1: f64 = Inertial::PHANTOM_1_5A.l1;
    const L2: f64 = Inertial::PHANTOM_1_5A.l2;

    fn samples() -> Vec<Vector3<f64>> {
        let mut v = Vec::new();
        for a in [-0.9, -0.3, 0.0, 0.4, 0.9] {
            for b in [-0.3, 0.0, 0.5, 1.1] {
                for c in [-0.6, 0.0, 0.3, 1.0] {
                    v.push(Vector3::new(a, b, c));
                }
            }
        }
        v
    }

    #[test]
    fn tip_at_origin_for_zero_angles() {
        assert!(forward(L1, L2, &Vector3::zeros()).norm() < 1e-15);
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let h = 1e-7;
        for q in samples() {
            let j = jacobian(L1, L2, &q);
            for i in 0..3 {
                let mut qp = q;
                let mut qm = q;
                qp[i] += h;
                qm[i] -= h;
                let fd = (forward(L1, L2, &qp) - forward(L1, L2, &qm)) / (2.0 * h);
                assert!((fd - j.column(i)).norm() < 1e-8, "q = {q:?}, column {i}");
            }
        }
    }

    #[test]
    fn inverse_undoes_forward() {
        for q in samples()
            .into_iter()
            .filter(|q| (q[1] - q[2]).abs() < FRAC_PI_2)
        {
            let p = forward(L1, L2, &q);
            let qi = inverse(L1, L2, &p).expect("reachable");
            assert!(
                (forward(L1, L2, &qi) - p).norm() < 1e-12,
                "q = {q:?} -> {qi:?}"
            );
            assert!((qi - q).norm() < 1e-9, "branch: q = {q:?} -> {qi:?}");
        }
        assert!(inverse(L1, L2, &Vector3::new(0.0, 0.0, 1.0)).is_none());
    }
}
