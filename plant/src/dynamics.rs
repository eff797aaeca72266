//! Rigid-body dynamics M(q) q'' + C(q, q') q' + N(q) = tau of the PHANToM
//! (Cavusoglu, Feygin, Tendick 2002), with C derived from M by Christoffel symbols.
//!
//! Published transcriptions of C carry a sign error in C32; deriving C from the
//! analytic partial derivatives of M avoids copying it, and makes dM/dt - 2C
//! skew-symmetric by construction (tested against finite differences of M).

use crate::params::Inertial;
use nalgebra::{Matrix3, Vector3};

/// Coefficients of M that do not depend on q.
struct Coeffs {
    a0: f64,
    a2: f64,
    a3: f64,
    b: f64,
    m22: f64,
    m33: f64,
}

/// A point mass m at the tip adds m J^T J: m r^2 on M11 (r = l1 c2 + l2 s3), m l1^2,
/// m l2^2 and m l1 l2 sin(q3 - q2) on the lower block, which is the same form as the
/// lower arm's own terms, so it enters as coefficients.
fn coeffs(p: &Inertial) -> Coeffs {
    let (l1, l2, l3) = (p.l1, p.l2, p.l3);
    let (ma, mc, mt) = (p.ma, p.mc, p.tip_mass);
    let [iaxx, iayy, iazz] = p.ia;
    let [icxx, icyy, iczz] = p.ic;
    let [ibexx, ibeyy, ibezz] = p.ibe;
    let [idfxx, idfyy, idfzz] = p.idf;
    Coeffs {
        a0: (4.0 * iayy
            + 4.0 * iazz
            + 8.0 * p.ibase_yy
            + 4.0 * ibeyy
            + 4.0 * ibezz
            + 4.0 * icyy
            + 4.0 * iczz
            + 4.0 * idfyy
            + 4.0 * idfzz
            + 4.0 * l1 * l1 * ma
            + l2 * l2 * ma
            + l1 * l1 * mc
            + 4.0 * l3 * l3 * mc)
            / 8.0
            + mt * (l1 * l1 + l2 * l2) / 2.0,
        a2: (4.0 * ibeyy - 4.0 * ibezz + 4.0 * icyy - 4.0 * iczz + l1 * l1 * (4.0 * ma + mc)) / 8.0
            + mt * l1 * l1 / 2.0,
        a3: (4.0 * iayy - 4.0 * iazz + 4.0 * idfyy
            - 4.0 * idfzz
            - l2 * l2 * ma
            - 4.0 * l3 * l3 * mc)
            / 8.0
            - mt * l2 * l2 / 2.0,
        b: l1 * (l2 * ma + l3 * mc) + 2.0 * mt * l1 * l2,
        m22: (4.0 * (ibexx + icxx + l1 * l1 * ma) + l1 * l1 * mc) / 4.0 + mt * l1 * l1,
        m33: (4.0 * iaxx + 4.0 * idfxx + l2 * l2 * ma + 4.0 * l3 * l3 * mc) / 4.0 + mt * l2 * l2,
    }
}

/// The sines and cosines M, C and N need at one configuration, from two `sin_cos`
/// (the plant evaluates all three four times per RK4 step: trigonometry was its cost).
#[derive(Debug, Clone, Copy)]
pub struct Trig {
    pub s2: f64,
    pub c2: f64,
    pub s3: f64,
    pub c3: f64,
}

impl Trig {
    pub fn of(q: &Vector3<f64>) -> Self {
        let (s2, c2) = q[1].sin_cos();
        let (s3, c3) = q[2].sin_cos();
        Trig { s2, c2, s3, c3 }
    }
    /// sin(q2 - q3), cos(q2 - q3).
    fn d23(&self) -> (f64, f64) {
        (
            self.s2 * self.c3 - self.c2 * self.s3,
            self.c2 * self.c3 + self.s2 * self.s3,
        )
    }
}

/// The joint-space inertia matrix, with `rotor` (reflected rotor inertia per joint,
/// kg m^2) added on the diagonal.
pub fn mass_matrix(p: &Inertial, rotor: &[f64; 3], q: &Vector3<f64>) -> Matrix3<f64> {
    mass_matrix_at(p, rotor, &Trig::of(q))
}

/// [`mass_matrix`] from the configuration's [`Trig`].
pub fn mass_matrix_at(p: &Inertial, rotor: &[f64; 3], t: &Trig) -> Matrix3<f64> {
    let k = coeffs(p);
    let (cos2q2, cos2q3) = (t.c2 * t.c2 - t.s2 * t.s2, t.c3 * t.c3 - t.s3 * t.s3);
    let m11 = k.a0 + k.a2 * cos2q2 + k.a3 * cos2q3 + k.b * t.c2 * t.s3;
    let m23 = -0.5 * k.b * t.d23().0;
    Matrix3::new(
        m11 + rotor[0],
        0.0,
        0.0,
        0.0,
        k.m22 + rotor[1],
        m23,
        0.0,
        m23,
        k.m33 + rotor[2],
    )
}

/// dM/dq_i for i = 1, 2, 3 (M does not depend on q1).
pub fn mass_matrix_partials(p: &Inertial, q: &Vector3<f64>) -> [Matrix3<f64>; 3] {
    mass_matrix_partials_at(p, &Trig::of(q))
}

/// [`mass_matrix_partials`] from the configuration's [`Trig`].
pub fn mass_matrix_partials_at(p: &Inertial, t: &Trig) -> [Matrix3<f64>; 3] {
    let k = coeffs(p);
    let (sin2q2, sin2q3) = (2.0 * t.s2 * t.c2, 2.0 * t.s3 * t.c3);
    let d11_2 = -2.0 * k.a2 * sin2q2 - k.b * t.s2 * t.s3;
    let d11_3 = -2.0 * k.a3 * sin2q3 + k.b * t.c2 * t.c3;
    let cd = t.d23().1;
    let d23_2 = -0.5 * k.b * cd;
    let d23_3 = 0.5 * k.b * cd;
    let m = |d11: f64, d23: f64| Matrix3::new(d11, 0.0, 0.0, 0.0, 0.0, d23, 0.0, d23, 0.0);
    [Matrix3::zeros(), m(d11_2, d23_2), m(d11_3, d23_3)]
}

/// The Coriolis and centrifugal matrix from Christoffel symbols of the first kind:
/// C_kj = sum_i 1/2 (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k) qd_i.
pub fn coriolis(p: &Inertial, q: &Vector3<f64>, qd: &Vector3<f64>) -> Matrix3<f64> {
    coriolis_at(p, &Trig::of(q), qd)
}

/// [`coriolis`] from the configuration's [`Trig`].
pub fn coriolis_at(p: &Inertial, t: &Trig, qd: &Vector3<f64>) -> Matrix3<f64> {
    let d = mass_matrix_partials_at(p, t);
    let mut c = Matrix3::zeros();
    for k in 0..3 {
        for j in 0..3 {
            let mut s = 0.0;
            for i in 0..3 {
                s += 0.5 * (d[i][(k, j)] + d[j][(k, i)] - d[k][(i, j)]) * qd[i];
            }
            c[(k, j)] = s;
        }
    }
    c
}

/// The gravity torque N(q) for gravity `g` (m/s^2) along -y.
pub fn gravity(p: &Inertial, g: f64, q: &Vector3<f64>) -> Vector3<f64> {
    gravity_at(p, g, &Trig::of(q))
}

/// [`gravity`] from the configuration's [`Trig`].
pub fn gravity_at(p: &Inertial, g: f64, t: &Trig) -> Vector3<f64> {
    let (n2, n3) = gravity_coeffs(p, g);
    Vector3::new(0.0, n2 * t.c2, n3 * t.s3)
}

/// N2 / cos q2 and N3 / sin q3; the tip mass weighs m g at height l1 s2 - l2 c3.
fn gravity_coeffs(p: &Inertial, g: f64) -> (f64, f64) {
    (
        0.5 * g * (2.0 * p.l1 * p.ma + 2.0 * p.l5 * p.mbe + p.l1 * p.mc) + g * p.tip_mass * p.l1,
        0.5 * g * (p.l2 * p.ma + 2.0 * p.l3 * p.mc - 2.0 * p.l6 * p.mdf) + g * p.tip_mass * p.l2,
    )
}

/// The potential energy V(q) whose gradient is N(q), J (zero at q2 = 0, q3 = pi/2).
pub fn potential_energy(p: &Inertial, g: f64, q: &Vector3<f64>) -> f64 {
    let (n2, n3) = gravity_coeffs(p, g);
    n2 * q[1].sin() - n3 * q[2].cos()
}

/// The kinetic energy 1/2 qd' M qd, J.
pub fn kinetic_energy(p: &Inertial, rotor: &[f64; 3], q: &Vector3<f64>, qd: &Vector3<f64>) -> f64 {
    0.5 * qd.dot(&(mass_matrix(p, rotor, q) * qd))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::{Actuation, Stops};

    const P: Inertial = Inertial::PHANTOM_1_5A;
    /// The arm with a 30 g tool at the tip, for the tip-mass terms.
    const PT: Inertial = Inertial {
        tip_mass: 0.03,
        ..Inertial::PHANTOM_1_5A
    };

    /// A grid over the default joint limits.
    fn workspace() -> Vec<Vector3<f64>> {
        let s = Stops::DEFAULT;
        let mut out = Vec::new();
        for i in 0..=6 {
            for j in 0..=6 {
                for k in 0..=6 {
                    let f = |n: usize, a: usize| {
                        s.q_min[a] + (s.q_max[a] - s.q_min[a]) * n as f64 / 6.0
                    };
                    out.push(Vector3::new(f(i, 0), f(j, 1), f(k, 2)));
                }
            }
        }
        out
    }

    #[test]
    fn mass_matrix_is_symmetric_positive_definite_over_the_workspace() {
        let rotor = Actuation::PHANTOM_1_5A.reflected_inertia();
        for q in workspace() {
            for r in [[0.0; 3], rotor] {
                let m = mass_matrix(&P, &r, &q);
                assert_eq!(m, m.transpose());
                let eig = m.symmetric_eigenvalues();
                assert!(eig.min() > 1e-5, "q = {q:?}: eigenvalues {eig:?}");
            }
        }
    }

    /// Central difference of `f` along joint `i` at `q`.
    fn central<T>(f: impl Fn(&Vector3<f64>) -> T, q: &Vector3<f64>, i: usize) -> T
    where
        T: std::ops::Sub<Output = T> + std::ops::Div<f64, Output = T>,
    {
        let h = 1e-6;
        let (mut qp, mut qm) = (*q, *q);
        qp[i] += h;
        qm[i] -= h;
        (f(&qp) - f(&qm)) / (2.0 * h)
    }

    #[test]
    fn partials_match_finite_differences() {
        for p in [P, PT] {
            for q in workspace().into_iter().step_by(7) {
                let d = mass_matrix_partials(&p, &q);
                for (i, di) in d.iter().enumerate() {
                    let fd = central(|q| mass_matrix(&p, &[0.0; 3], q), &q, i);
                    assert!((fd - di).abs().max() < 1e-9, "dM/dq{}: {fd} vs {di}", i + 1);
                }
            }
        }
    }

    #[test]
    fn a_tip_mass_adds_m_jt_j_and_its_weight() {
        for q in workspace().into_iter().step_by(13) {
            let j = crate::kinematics::jacobian(P.l1, P.l2, &q);
            let dm = mass_matrix(&PT, &[0.0; 3], &q) - mass_matrix(&P, &[0.0; 3], &q);
            let expected = j.transpose() * j * PT.tip_mass;
            assert!((dm - expected).abs().max() < 1e-15, "{dm} vs {expected}");
            // Its weight: m g times the gradient of the tip's height (y up).
            let dn = gravity(&PT, 9.81, &q) - gravity(&P, 9.81, &q);
            let expected = j.row(1).transpose() * (PT.tip_mass * 9.81);
            assert!((dn - expected).norm() < 1e-14, "{dn} vs {expected}");
        }
    }

    #[test]
    fn mdot_minus_2c_is_skew_symmetric() {
        let qd = Vector3::new(0.7, -1.3, 2.1);
        for q in workspace().into_iter().step_by(5) {
            let d = mass_matrix_partials(&P, &q);
            let mdot = d[0] * qd[0] + d[1] * qd[1] + d[2] * qd[2];
            let s = mdot - 2.0 * coriolis(&P, &q, &qd);
            assert!((s + s.transpose()).abs().max() < 1e-14, "{s}");
        }
    }

    #[test]
    fn gravity_is_the_gradient_of_the_potential() {
        for p in [P, PT] {
            for q in workspace().into_iter().step_by(11) {
                let n = gravity(&p, 9.81, &q);
                for i in 0..3 {
                    let fd = central(|q| potential_energy(&p, 9.81, q), &q, i);
                    assert!((fd - n[i]).abs() < 1e-8);
                }
            }
        }
    }

    #[test]
    fn m23_is_the_published_expression() {
        let q = Vector3::new(0.1, 0.4, -0.3);
        let m = mass_matrix(&P, &[0.0; 3], &q);
        let expected = -0.5 * P.l1 * (P.l2 * P.ma + P.l3 * P.mc) * (0.4f64 - -0.3).sin();
        assert!((m[(1, 2)] - expected).abs() < 1e-15);
        assert_eq!(m[(0, 1)], 0.0);
        assert_eq!(m[(0, 2)], 0.0);
    }
}
