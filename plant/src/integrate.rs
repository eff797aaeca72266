//! The simulated robot: state, the forces acting on it (motors with saturation,
//! friction, hard stops, gravity) and a fixed-step RK4 integrator with sub-steps.

use crate::dynamics;
use crate::kinematics;
use crate::params::PhantomParams;
use nalgebra::{Vector3, Vector6};
use serde::{Deserialize, Serialize};

/// Joint state: angles (rad) and velocities (rad/s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    pub q: Vector3<f64>,
    pub qd: Vector3<f64>,
}

/// A PHANToM with its parameters and state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Phantom {
    pub params: PhantomParams,
    #[serde(with = "fmu_state::live")]
    pub state: JointState,
}

impl Phantom {
    pub fn new(params: PhantomParams, q: Vector3<f64>, qd: Vector3<f64>) -> Self {
        Phantom {
            params,
            state: JointState { q, qd },
        }
    }

    /// The torque the motors actually deliver for a command: saturated at tau_max.
    pub fn saturate(&self, tau: &Vector3<f64>) -> Vector3<f64> {
        let m = self.params.tau_max;
        Vector3::new(
            tau[0].clamp(-m[0], m[0]),
            tau[1].clamp(-m[1], m[1]),
            tau[2].clamp(-m[2], m[2]),
        )
    }

    /// Friction torque at velocity `qd` (opposes motion).
    pub fn friction(&self, qd: &Vector3<f64>) -> Vector3<f64> {
        let f = &self.params.friction;
        Vector3::from_fn(|i, _| -f.viscous[i] * qd[i] - f.coulomb[i] * (qd[i] / f.velocity).tanh())
    }

    /// Hard-stop torque: a spring-damper past a limit that only pushes back; the
    /// coupled stop on q2 - q3 pushes q2 and q3 apart (or together), equal and opposite.
    pub fn stops(&self, q: &Vector3<f64>, qd: &Vector3<f64>) -> Vector3<f64> {
        let s = &self.params.stops;
        let push = |x: f64, v: f64, lo: f64, hi: f64| {
            if x > hi {
                (-s.stiffness * (x - hi) - s.damping * v).min(0.0)
            } else if x < lo {
                (-s.stiffness * (x - lo) - s.damping * v).max(0.0)
            } else {
                0.0
            }
        };
        let mut t = Vector3::from_fn(|i, _| push(q[i], qd[i], s.q_min[i], s.q_max[i]));
        let c = push(q[1] - q[2], qd[1] - qd[2], s.q23_min, s.q23_max);
        t[1] += c;
        t[2] -= c;
        t
    }

    /// Joint accelerations for state (q, qd) under applied motor torque `tau`.
    pub fn acceleration(
        &self,
        q: &Vector3<f64>,
        qd: &Vector3<f64>,
        tau: &Vector3<f64>,
    ) -> Vector3<f64> {
        let p = &self.params;
        let rotor = p.actuation.reflected_inertia();
        let trig = dynamics::Trig::of(q);
        let m = dynamics::mass_matrix_at(&p.inertial, &rotor, &trig);
        let c = dynamics::coriolis_at(&p.inertial, &trig, qd);
        let n = dynamics::gravity_at(&p.inertial, p.gravity, &trig);
        let rhs = tau + self.friction(qd) + self.stops(q, qd) - c * qd - n;
        match m.cholesky() {
            Some(ch) => ch.solve(&rhs),
            // M is positive definite for every finite q (a test checks it over the
            // workspace); only a state that has already diverged gets here. NaN makes
            // the step report that, instead of a panic.
            None => Vector3::repeat(f64::NAN),
        }
    }

    /// Advance by `h` seconds holding the torque command (zero-order hold), with
    /// `params.substeps` classical RK4 steps, more if a sub-step would exceed
    /// `params.max_substep`.
    pub fn step(&mut self, h: f64, tau_command: &Vector3<f64>) {
        let tau = self.saturate(tau_command);
        let n = self.substeps_for(h);
        let dt = h / n as f64;
        let f = |x: &Vector6<f64>| -> Vector6<f64> {
            let q = x.fixed_rows::<3>(0).into_owned();
            let qd = x.fixed_rows::<3>(3).into_owned();
            let qdd = self.acceleration(&q, &qd, &tau);
            Vector6::new(qd[0], qd[1], qd[2], qdd[0], qdd[1], qdd[2])
        };
        let s = self.state;
        let mut x = Vector6::new(s.q[0], s.q[1], s.q[2], s.qd[0], s.qd[1], s.qd[2]);
        for _ in 0..n {
            let k1 = f(&x);
            let k2 = f(&(x + k1 * (dt / 2.0)));
            let k3 = f(&(x + k2 * (dt / 2.0)));
            let k4 = f(&(x + k3 * dt));
            x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt / 6.0);
        }
        self.state = JointState {
            q: x.fixed_rows::<3>(0).into_owned(),
            qd: x.fixed_rows::<3>(3).into_owned(),
        };
    }

    /// The RK4 sub-steps a communication step of `h` seconds takes.
    pub fn substeps_for(&self, h: f64) -> u32 {
        let need = (h / self.params.max_substep).ceil();
        let need = if need.is_finite() {
            need.min(1e9) as u32
        } else {
            1
        };
        self.params.substeps.max(1).max(need)
    }

    /// Joint angles as the encoders report them: counted in whole steps of the
    /// encoder resolution from q = 0 (floor), or exact when quantization is off.
    pub fn encoder_angles(&self) -> Vector3<f64> {
        let q = self.state.q;
        if !self.params.quantize {
            return q;
        }
        let r = self.params.actuation.encoder_resolution();
        Vector3::from_fn(|i, _| (q[i] / r[i]).floor() * r[i])
    }

    /// Tip position in the robot frame, m.
    pub fn tip(&self) -> Vector3<f64> {
        let p = &self.params.inertial;
        kinematics::forward(p.l1, p.l2, &self.state.q)
    }

    /// Kinetic plus potential energy, J.
    pub fn energy(&self) -> f64 {
        let p = &self.params;
        let rotor = p.actuation.reflected_inertia();
        dynamics::kinetic_energy(&p.inertial, &rotor, &self.state.q, &self.state.qd)
            + dynamics::potential_energy(&p.inertial, p.gravity, &self.state.q)
    }

    /// The gravity torque at the current configuration (what holds the robot still).
    pub fn gravity_torque(&self) -> Vector3<f64> {
        let p = &self.params;
        dynamics::gravity(&p.inertial, p.gravity, &self.state.q)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::PhantomParams;

    const H: f64 = 0.0005;

    #[test]
    fn energy_is_conserved_without_torque_friction_or_gravity() {
        let mut r = Phantom::new(
            PhantomParams::frictionless(),
            Vector3::new(0.2, 0.3, -0.2),
            Vector3::new(1.5, -2.0, 3.0),
        );
        let e0 = r.energy();
        for _ in 0..20_000 {
            r.step(H, &Vector3::zeros());
        }
        let drift = (r.energy() - e0).abs() / e0;
        assert!(drift < 1e-7, "relative energy drift {drift} over 10 s");
        assert!(r.state.q.norm() > 0.0);
    }

    #[test]
    fn energy_is_conserved_with_gravity_alone() {
        let mut p = PhantomParams::frictionless();
        p.gravity = 9.81;
        let mut r = Phantom::new(p, Vector3::new(0.1, 0.2, 0.4), Vector3::zeros());
        let e0 = r.energy();
        let mut ke_max: f64 = 0.0;
        let mut err_max: f64 = 0.0;
        for _ in 0..4_000 {
            r.step(H, &Vector3::zeros());
            let s = r.state;
            let rotor = r.params.actuation.reflected_inertia();
            ke_max = ke_max.max(dynamics::kinetic_energy(
                &r.params.inertial,
                &rotor,
                &s.q,
                &s.qd,
            ));
            err_max = err_max.max((r.energy() - e0).abs());
        }
        assert!(ke_max > 1e-4, "gravity must move the robot (KE {ke_max} J)");
        assert!(
            err_max < 1e-6 * ke_max,
            "energy error {err_max} J, KE up to {ke_max} J"
        );
    }

    #[test]
    fn gravity_alone_accelerates_as_minus_m_inverse_n() {
        let mut p = PhantomParams::frictionless();
        p.gravity = 9.81;
        let q0 = Vector3::new(0.0, 0.3, 0.5);
        let mut r = Phantom::new(p, q0, Vector3::zeros());
        let rotor = p.actuation.reflected_inertia();
        let m = dynamics::mass_matrix(&p.inertial, &rotor, &q0);
        let expected = -m.try_inverse().unwrap() * dynamics::gravity(&p.inertial, 9.81, &q0);
        let t = 0.002;
        for _ in 0..4 {
            r.step(t / 4.0, &Vector3::zeros());
        }
        // From rest, q(t) = q0 + a t^2 / 2 + O(t^3).
        let a = (r.state.q - q0) * 2.0 / (t * t);
        assert!(
            (a - expected).norm() < 1e-2 * expected.norm(),
            "{a} vs {expected}"
        );
        assert_eq!(a[0], 0.0);
        // The counterweight wins on joint 2: the upper arm rises (N2 < 0).
        assert!(expected[1] > 0.0);
    }

    #[test]
    fn gravity_compensation_holds_the_robot_still() {
        let p = PhantomParams {
            quantize: false,
            ..PhantomParams::DEFAULT
        };
        let q0 = Vector3::new(0.3, 0.4, 0.2);
        let mut r = Phantom::new(p, q0, Vector3::zeros());
        for _ in 0..2_000 {
            let tau = r.gravity_torque();
            r.step(H, &tau);
        }
        assert!((r.state.q - q0).norm() < 1e-6, "{}", r.state.q - q0);
    }

    #[test]
    fn saturation_limits_the_torque() {
        let r = Phantom::new(PhantomParams::DEFAULT, Vector3::zeros(), Vector3::zeros());
        let t = r.saturate(&Vector3::new(10.0, -10.0, 0.1));
        assert_eq!(t, Vector3::new(0.38038, -0.32032, 0.1));
    }

    #[test]
    fn hard_stop_keeps_the_joint_near_its_limit() {
        let p = PhantomParams {
            gravity: 0.0,
            ..PhantomParams::DEFAULT
        };
        let mut r = Phantom::new(p, Vector3::zeros(), Vector3::zeros());
        for _ in 0..4_000 {
            r.step(H, &Vector3::new(0.38, 0.0, 0.0));
        }
        let over = r.state.q[0] - p.stops.q_max[0];
        // Pushing with 0.38 N m into a 50 N m/rad stop: about 7.6 mrad of penetration.
        assert!(over > 0.0 && over < 0.01, "{over}");
    }

    #[test]
    fn unpowered_the_arm_comes_to_rest_within_the_coupled_stop() {
        // No torque: the counterweights lift the upper arm onto its stop; the lower
        // arm must not fold past q2 - q3 = 65 deg (it went to 109 deg before the
        // coupled stop was modelled).
        let mut r = Phantom::new(PhantomParams::DEFAULT, Vector3::zeros(), Vector3::zeros());
        for _ in 0..20_000 {
            r.step(H, &Vector3::zeros());
        }
        let s = PhantomParams::DEFAULT.stops;
        let q = r.state.q;
        assert!(r.state.qd.norm() < 1e-3, "still moving: {}", r.state.qd);
        // Resting on stops: within the penetration a 50 N m/rad stop allows.
        assert!(q[1] - q[2] < s.q23_max + 0.01, "q2 - q3 = {}", q[1] - q[2]);
        assert!(q[1] > s.q_max[1] - 0.01, "q2 = {}", q[1]);
    }

    #[test]
    fn a_long_step_takes_more_substeps_and_stays_finite() {
        // One step of 1 s (it used to panic: RK4 at 0.25 s diverged) against 2000 steps of
        // 0.5 ms, through the arm's fall onto its stops.
        let run = |max_substep: f64, h: f64, n: usize| {
            let p = PhantomParams {
                max_substep,
                ..PhantomParams::DEFAULT
            };
            let mut r = Phantom::new(p, Vector3::zeros(), Vector3::zeros());
            for _ in 0..n {
                r.step(h, &Vector3::zeros());
            }
            r
        };
        let d = PhantomParams::DEFAULT.max_substep;
        assert_eq!(run(d, H, 0).substeps_for(H), 4);
        assert_eq!(run(d, H, 0).substeps_for(1.0), 1000);
        let (long, short) = (run(d, 1.0, 1), run(d, H, 2000));
        assert!(long
            .state
            .q
            .iter()
            .chain(long.state.qd.iter())
            .all(|x| x.is_finite()));
        // 1 ms sub-steps against 0.125 ms: the same pose to a few mrad (stop contact).
        assert!((long.state.q - short.state.q).norm() < 1e-2);
        // With the same sub-step (0.125 ms) the two are the same integration.
        let fine = run(H / 4.0, 1.0, 1);
        assert!(
            (fine.state.q - short.state.q).norm() < 1e-9,
            "{} vs {}",
            fine.state.q,
            short.state.q
        );
    }

    #[test]
    fn friction_decelerates_a_free_joint() {
        let p = PhantomParams {
            gravity: 0.0,
            ..PhantomParams::DEFAULT
        };
        let mut r = Phantom::new(p, Vector3::zeros(), Vector3::new(2.0, 0.0, 0.0));
        // 0.2 s: the joint travels about 0.4 rad, short of its stop at 1 rad.
        for _ in 0..400 {
            r.step(H, &Vector3::zeros());
        }
        assert!(r.state.qd[0] > 0.0 && r.state.qd[0] < 2.0);
    }

    #[test]
    fn encoder_quantizes_to_its_resolution() {
        let r = Phantom::new(
            PhantomParams::DEFAULT,
            Vector3::new(0.1, -0.2, 0.3),
            Vector3::zeros(),
        );
        let res = PhantomParams::DEFAULT.actuation.encoder_resolution();
        let e = r.encoder_angles();
        for i in 0..3 {
            let d = r.state.q[i] - e[i];
            assert!((0.0..res[i]).contains(&d), "joint {i}: {d}");
            assert!(((e[i] / res[i]) - (e[i] / res[i]).round()).abs() < 1e-6);
        }
    }
}
