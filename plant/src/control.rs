//! Computed torque in Cartesian space: the inner loop that makes the PHANToM a set of
//! decoupled double integrators for the outer MPC (issue 4).
//!
//! With the nominal model, tau = M J^-1 (a - Jdot qd) + C qd + N gives tip
//! acceleration a exactly when the nominal model is the plant (and no friction or
//! saturation acts). The map is affine in a, tau = A a + b, so torque limits become
//! linear constraints on a.

use crate::dynamics;
use crate::params::{Actuation, Inertial};
use nalgebra::{Matrix3, Vector3};

/// The controller's model of the robot (its parameters may differ from the plant's).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NominalModel {
    pub inertial: Inertial,
    /// Reflected rotor inertia per joint, kg m^2.
    pub rotor: [f64; 3],
    /// Gravity along -y, m/s^2.
    pub gravity: f64,
}

impl NominalModel {
    /// The identified PHANToM with its motors.
    pub fn phantom() -> Self {
        NominalModel {
            inertial: Inertial::PHANTOM_1_5A,
            rotor: Actuation::PHANTOM_1_5A.reflected_inertia(),
            gravity: 9.81,
        }
    }
}

/// tau = A a + b at one state: the affine map from tip acceleration (m/s^2) to joint
/// torque (N m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TorqueMap {
    pub a: Matrix3<f64>,
    pub b: Vector3<f64>,
}

impl TorqueMap {
    pub fn torque(&self, acc: &Vector3<f64>) -> Vector3<f64> {
        self.a * acc + self.b
    }
}

/// Jdot qd: the tip acceleration the joint velocities alone produce (q'' = 0), m/s^2.
pub fn jdot_qd(l1: f64, l2: f64, q: &Vector3<f64>, qd: &Vector3<f64>) -> Vector3<f64> {
    let (s1, c1) = q[0].sin_cos();
    let (s2, c2) = q[1].sin_cos();
    let (s3, c3) = q[2].sin_cos();
    let (w1, w2, w3) = (qd[0], qd[1], qd[2]);
    let r = l1 * c2 + l2 * s3;
    let rd = -l1 * s2 * w2 + l2 * c3 * w3;
    let rdd = -l1 * c2 * w2 * w2 - l2 * s3 * w3 * w3;
    Vector3::new(
        -s1 * r * w1 * w1 + 2.0 * c1 * w1 * rd + s1 * rdd,
        l2 * c3 * w3 * w3 - l1 * s2 * w2 * w2,
        -c1 * r * w1 * w1 - 2.0 * s1 * w1 * rd + c1 * rdd,
    )
}

/// |det J| below which the arm counts as singular, m^3/rad^3 (at q = 0 it is
/// l1^2 l2 = 7.9e-3).
pub const SINGULAR_DET: f64 = 1e-9;

/// The computed-torque map at (q, qd); None at (or within rounding of) a singular
/// configuration, where no joint torque gives an arbitrary tip acceleration.
pub fn torque_map(m: &NominalModel, q: &Vector3<f64>, qd: &Vector3<f64>) -> Option<TorqueMap> {
    let p = &m.inertial;
    let j = crate::kinematics::jacobian(p.l1, p.l2, q);
    if j.determinant().abs() < SINGULAR_DET {
        return None;
    }
    let j_inv = j.try_inverse()?;
    let mass = dynamics::mass_matrix(p, &m.rotor, q);
    let a = mass * j_inv;
    let bias = dynamics::coriolis(p, q, qd) * qd + dynamics::gravity(p, m.gravity, q);
    let b = bias - a * jdot_qd(p.l1, p.l2, q, qd);
    Some(TorqueMap { a, b })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::integrate::Phantom;
    use crate::kinematics::{forward, jacobian};
    use crate::params::PhantomParams;

    const L1: f64 = Inertial::PHANTOM_1_5A.l1;
    const L2: f64 = Inertial::PHANTOM_1_5A.l2;

    #[test]
    fn jdot_qd_matches_the_second_derivative_of_the_kinematics() {
        // Along q(t) = q0 + qd t (q'' = 0), the tip acceleration is exactly Jdot qd.
        let h = 1e-4;
        for (q0, qd) in [
            (Vector3::new(0.2, 0.3, -0.1), Vector3::new(1.0, -0.5, 2.0)),
            (Vector3::new(-0.6, 0.9, 0.4), Vector3::new(-2.0, 1.5, 0.3)),
        ] {
            let x = |t: f64| forward(L1, L2, &(q0 + qd * t));
            let fd = (x(h) - 2.0 * x(0.0) + x(-h)) / (h * h);
            let an = jdot_qd(L1, L2, &q0, &qd);
            assert!((fd - an).norm() < 1e-5, "{fd} vs {an}");
            // And it is the derivative of J qd along the motion.
            let jd =
                (jacobian(L1, L2, &(q0 + qd * h)) - jacobian(L1, L2, &(q0 - qd * h))) / (2.0 * h);
            assert!((jd * qd - an).norm() < 1e-6);
        }
    }

    #[test]
    fn computed_torque_gives_the_commanded_tip_acceleration() {
        // Nominal model = plant, no friction, no saturation, no stops in reach.
        let mut params = PhantomParams::frictionless();
        params.gravity = 9.81;
        let nominal = NominalModel {
            inertial: params.inertial,
            rotor: params.actuation.reflected_inertia(),
            gravity: params.gravity,
        };
        let q0 = Vector3::new(0.1, 0.4, 0.2);
        let qd0 = Vector3::new(0.3, -0.2, 0.5);
        let acc = Vector3::new(0.5, -1.0, 2.0); // m/s^2
        let map = torque_map(&nominal, &q0, &qd0).expect("regular configuration");
        let mut robot = Phantom::new(params, q0, qd0);
        let qdd = robot.acceleration(&q0, &qd0, &map.torque(&acc));
        let tip_acc = jacobian(L1, L2, &q0) * qdd + jdot_qd(L1, L2, &q0, &qd0);
        assert!((tip_acc - acc).norm() < 1e-9, "{tip_acc} vs {acc}");
        // Over a short step the tip follows p0 + v0 t + a t^2 / 2.
        let p0 = robot.tip();
        let v0 = jacobian(L1, L2, &q0) * qd0;
        let t = 1e-3;
        for _ in 0..10 {
            let s = robot.state;
            let m = torque_map(&nominal, &s.q, &s.qd).unwrap();
            robot.step(t / 10.0, &m.torque(&acc));
        }
        let expected = p0 + v0 * t + acc * (0.5 * t * t);
        assert!(
            (robot.tip() - expected).norm() < 1e-9,
            "{}",
            robot.tip() - expected
        );
    }

    #[test]
    fn singular_configuration_is_reported() {
        // q3 - q2 = pi/2 stretches the elbow straight: the Jacobian loses rank.
        let q = Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let j = jacobian(L1, L2, &q);
        assert!(j.determinant().abs() < 1e-12);
        assert!(torque_map(&NominalModel::phantom(), &q, &Vector3::zeros()).is_none());
    }
}
