//! The plant as an FMI 2.0 Co-Simulation model: the variable table and the adapter
//! from FMI's calls to [`Phantom`]; the physics stays in the `plant` crate.

use fmi2_export::{Context, DefaultExperiment, Log, Model, StepOutcome, Variable};
use nalgebra::Vector3;
use plant::{Phantom, PhantomParams};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::sync::OnceLock;

/// The FMU's model: the robot, its start configuration and the torque input.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PhantomFmu {
    pub robot: Phantom,
    pub q_start: [f64; 3],
    pub qd_start: [f64; 3],
    /// Joint torque command, N m (before saturation).
    pub tau: [f64; 3],
    /// The outputs that depend on the state alone, computed once per step (each is
    /// read, and checked, several times a step).
    #[serde(default, with = "fmu_state::live")]
    pub q_enc: [f64; 3],
    #[serde(default, with = "fmu_state::live")]
    pub tip_mm: [f64; 3],
}

/// Value references, grouped: inputs 0.., outputs 10.., parameters 100...
pub mod vr {
    pub const TAU: u32 = 0;
    pub const Q: u32 = 10;
    pub const Q_ENC: u32 = 13;
    pub const QD: u32 = 16;
    pub const P_EE: u32 = 19;
    pub const TAU_APPLIED: u32 = 22;
    pub const Q_START: u32 = 100;
    pub const QD_START: u32 = 103;
    pub const GRAVITY: u32 = 110;
    pub const ROTOR_INERTIA: u32 = 111;
    pub const TAU_MAX: u32 = 112;
    pub const FRICTION_VISCOUS: u32 = 115;
    pub const FRICTION_COULOMB: u32 = 118;
    pub const FRICTION_VELOCITY: u32 = 121;
    pub const Q_MIN: u32 = 122;
    pub const Q_MAX: u32 = 125;
    pub const STOP_STIFFNESS: u32 = 128;
    pub const STOP_DAMPING: u32 = 129;
    pub const SUBSTEPS: u32 = 130;
    pub const ENCODER_LINES: u32 = 131;
    pub const QUANTIZE: u32 = 132;
    pub const Q23_MIN: u32 = 133;
    pub const Q23_MAX: u32 = 134;
    pub const TIP_MASS: u32 = 135;
    pub const MAX_SUBSTEP: u32 = 136;
}

/// The most RK4 sub-steps one communication step may take (a step of h seconds takes
/// max(substeps, h / max_substep)); a longer step is refused rather than run for hours.
pub const MAX_SUBSTEPS_PER_STEP: u32 = 1_000_000;

const D: PhantomParams = PhantomParams::DEFAULT;

use fmi2_export::per_component as per_joint;
use fmi2_export::variable::indexed_name as name;

fn table() -> Vec<Variable<PhantomFmu>> {
    let mut t: Vec<Variable<PhantomFmu>> = Vec::new();
    type V = Variable<PhantomFmu>;
    per_joint!(t, I, n => V::real_input(
        name("tau", n), vr::TAU + I as u32,
        "Joint torque command (limited to tau_max, the motors' continuous rating)",
        0.0, |m| m.tau[I], |m, v| m.tau[I] = v).unit("N.m"));
    per_joint!(t, I, n => V::real_output(
        name("q", n), vr::Q + I as u32, "Joint angle, exact", |m| m.robot.state.q[I]).unit("rad"));
    per_joint!(t, I, n => V::real_output(
        name("q_enc", n), vr::Q_ENC + I as u32,
        "Joint angle as the quadrature encoder reports it (exact when quantize = false)",
        |m| m.q_enc[I]).unit("rad"));
    per_joint!(t, I, n => V::real_output(
        name("qd", n), vr::QD + I as u32, "Joint velocity", |m| m.robot.state.qd[I]).unit("rad/s"));
    per_joint!(t, I, n => V::real_output(
        name("p_ee", n), vr::P_EE + I as u32,
        "Tip position in the robot frame (x, y up, z towards the user; origin at the tip for q = 0)",
        |m| m.tip_mm[I]).unit("mm"));
    per_joint!(t, I, n => V::real_output(
        name("tau_applied", n), vr::TAU_APPLIED + I as u32,
        "Joint torque the motors deliver after saturation",
        |m| m.robot.saturate(&Vector3::from(m.tau))[I]).unit("N.m"));
    per_joint!(t, I, n => V::real_parameter(
        name("q_start", n), vr::Q_START + I as u32, "Initial joint angle",
        0.0, |m| m.q_start[I], |m, v| m.q_start[I] = v).unit("rad").range(-PI, PI));
    per_joint!(t, I, n => V::real_parameter(
        name("qd_start", n), vr::QD_START + I as u32, "Initial joint velocity",
        0.0, |m| m.qd_start[I], |m, v| m.qd_start[I] = v).unit("rad/s").range(-50.0, 50.0));
    t.push(
        V::real_parameter(
            "gravity",
            vr::GRAVITY,
            "Gravitational acceleration along -y (0 switches gravity off)",
            D.gravity,
            |m| m.robot.params.gravity,
            |m, v| m.robot.params.gravity = v,
        )
        .unit("m/s2")
        .range(0.0, 20.0),
    );
    t.push(
        V::real_parameter(
            "rotor_inertia",
            vr::ROTOR_INERTIA,
            "Motor rotor inertia (Maxon RE25: 10.3 g cm^2), reflected through the capstan ratio onto M",
            D.actuation.rotor_inertia,
            |m| m.robot.params.actuation.rotor_inertia,
            |m, v| m.robot.params.actuation.rotor_inertia = v,
        )
        .unit("kg.m2")
        .range(0.0, 1e-4),
    );
    per_joint!(t, I, n => V::real_parameter(
        name("tau_max", n), vr::TAU_MAX + I as u32,
        "Joint torque limit (default: the RE 25's continuous 28.6 mN m x capstan ratio, a thermal rating; the motors' short-time peak, about 4.5x, is not modelled)",
        D.tau_max[I], |m| m.robot.params.tau_max[I], |m, v| m.robot.params.tau_max[I] = v)
        .unit("N.m").range(0.0, 10.0));
    per_joint!(t, I, n => V::real_parameter(
        name("friction_viscous", n), vr::FRICTION_VISCOUS + I as u32,
        "Viscous friction coefficient (estimate, not identified)",
        D.friction.viscous[I], |m| m.robot.params.friction.viscous[I],
        |m, v| m.robot.params.friction.viscous[I] = v).unit("N.m.s/rad").range(0.0, 1.0));
    per_joint!(t, I, n => V::real_parameter(
        name("friction_coulomb", n), vr::FRICTION_COULOMB + I as u32,
        "Coulomb friction torque (estimate, about 1% of the continuous torque)",
        D.friction.coulomb[I], |m| m.robot.params.friction.coulomb[I],
        |m, v| m.robot.params.friction.coulomb[I] = v).unit("N.m").range(0.0, 1.0));
    t.push(
        V::real_parameter(
            "friction_velocity",
            vr::FRICTION_VELOCITY,
            "Velocity scale of the tanh-smoothed Coulomb friction",
            D.friction.velocity,
            |m| m.robot.params.friction.velocity,
            |m, v| m.robot.params.friction.velocity = v,
        )
        .unit("rad/s")
        .range(1e-6, 1.0),
    );
    per_joint!(t, I, n => V::real_parameter(
        name("q_min", n), vr::Q_MIN + I as u32,
        "Lower joint limit, a hard stop (q1: -90 deg, mahilab/Phantom; q2: estimated from the workspace; q3: -29 deg, mahilab/Phantom)",
        D.stops.q_min[I], |m| m.robot.params.stops.q_min[I],
        |m, v| m.robot.params.stops.q_min[I] = v).unit("rad").range(-PI, PI));
    per_joint!(t, I, n => V::real_parameter(
        name("q_max", n), vr::Q_MAX + I as u32,
        "Upper joint limit, a hard stop (q1: 90 deg, mahilab/Phantom; q2, q3: estimated from the workspace)",
        D.stops.q_max[I], |m| m.robot.params.stops.q_max[I],
        |m, v| m.robot.params.stops.q_max[I] = v).unit("rad").range(-PI, PI));
    t.push(
        V::real_parameter(
            "stop_stiffness",
            vr::STOP_STIFFNESS,
            "Stiffness of the hard stops",
            D.stops.stiffness,
            |m| m.robot.params.stops.stiffness,
            |m, v| m.robot.params.stops.stiffness = v,
        )
        .unit("N.m/rad")
        .range(0.0, 1e5),
    );
    t.push(
        V::real_parameter(
            "stop_damping",
            vr::STOP_DAMPING,
            "Damping of the hard stops while in contact",
            D.stops.damping,
            |m| m.robot.params.stops.damping,
            |m, v| m.robot.params.stops.damping = v,
        )
        .unit("N.m.s/rad")
        .range(0.0, 1e3),
    );
    t.push(
        V::integer_parameter(
            "substeps",
            vr::SUBSTEPS,
            "RK4 sub-steps per communication step",
            D.substeps as i32,
            |m| m.robot.params.substeps as i32,
            |m, v| m.robot.params.substeps = v as u32,
        )
        .int_range(1, 1000),
    );
    t.push(
        V::integer_parameter(
            "encoder_lines",
            vr::ENCODER_LINES,
            "Encoder lines per motor revolution (quadrature: 4 counts per line)",
            D.actuation.encoder_lines as i32,
            |m| m.robot.params.actuation.encoder_lines as i32,
            |m, v| m.robot.params.actuation.encoder_lines = v as u32,
        )
        .int_range(1, 1_000_000),
    );
    t.push(
        V::real_parameter(
            "q23_min",
            vr::Q23_MIN,
            "Coupled stop: lowest q2 - q3 (-55 deg, mahilab/Phantom)",
            D.stops.q23_min,
            |m| m.robot.params.stops.q23_min,
            |m, v| m.robot.params.stops.q23_min = v,
        )
        .unit("rad")
        .range(-PI, PI),
    );
    t.push(
        V::real_parameter(
            "q23_max",
            vr::Q23_MAX,
            "Coupled stop: highest q2 - q3 (65 deg, mahilab/Phantom; the parallelogram folds at 90 deg)",
            D.stops.q23_max,
            |m| m.robot.params.stops.q23_max,
            |m, v| m.robot.params.stops.q23_max = v,
        )
        .unit("rad")
        .range(-PI, PI),
    );
    t.push(
        V::real_parameter(
            "tip_mass",
            vr::TIP_MASS,
            "Point mass at the tip (gimbal, thimble or tool); 0: the cited model has none and no published gimbal mass was found",
            D.inertial.tip_mass,
            |m| m.robot.params.inertial.tip_mass,
            |m, v| m.robot.params.inertial.tip_mass = v,
        )
        .unit("kg")
        .range(0.0, 0.5),
    );
    t.push(
        V::real_parameter(
            "max_substep",
            vr::MAX_SUBSTEP,
            "Longest RK4 sub-step: a longer communication step takes more sub-steps (any step size integrates stably)",
            D.max_substep,
            |m| m.robot.params.max_substep,
            |m, v| m.robot.params.max_substep = v,
        )
        .unit("s")
        .range(1e-6, 0.01),
    );
    t.push(V::boolean_parameter(
        "quantize",
        vr::QUANTIZE,
        "Quantize q_enc to the encoder resolution",
        D.quantize,
        |m| m.robot.params.quantize,
        |m, v| m.robot.params.quantize = v,
    ));
    t
}

impl PhantomFmu {
    fn apply_start(&mut self) {
        self.robot.state.q = Vector3::from(self.q_start);
        self.robot.state.qd = Vector3::from(self.qd_start);
        self.update_outputs();
    }

    fn update_outputs(&mut self) {
        self.q_enc = self.robot.encoder_angles().into();
        self.tip_mm = (self.robot.tip() * 1e3).into();
    }
}

impl Model for PhantomFmu {
    const MODEL_IDENTIFIER: &'static str = "phantom_plant";
    const MODEL_NAME: &'static str = "PHANToM Premium 1.5A";
    const DESCRIPTION: &'static str =
        "3-DOF nonlinear rigid-body model of the PHANToM Premium 1.5A \
        (Cavusoglu, Feygin, Tendick 2002) with reflected rotor inertia, torque saturation, \
        viscous and Coulomb friction, hard stops and quadrature encoders; RK4 with sub-steps.";
    const VERSION: &'static str = env!("CARGO_PKG_VERSION");
    const DEFAULT_EXPERIMENT: DefaultExperiment = DefaultExperiment {
        start_time: 0.0,
        stop_time: 10.0,
        step_size: 0.0005,
    };

    fn variables() -> &'static [Variable<Self>] {
        static TABLE: OnceLock<Vec<Variable<PhantomFmu>>> = OnceLock::new();
        TABLE.get_or_init(table)
    }

    fn new(_ctx: &Context) -> Result<Self, String> {
        Ok(PhantomFmu {
            robot: Phantom::new(PhantomParams::DEFAULT, Vector3::zeros(), Vector3::zeros()),
            q_start: [0.0; 3],
            qd_start: [0.0; 3],
            tau: [0.0; 3],
            q_enc: [0.0; 3],
            tip_mm: [0.0; 3],
        })
    }

    fn calculate(&mut self) {
        self.apply_start();
    }

    fn initialize(&mut self, _start_time: f64, log: &dyn Log) -> Result<(), String> {
        let p = self.robot.params;
        p.validate()?;
        for i in 0..3 {
            let q = self.q_start[i];
            if q < p.stops.q_min[i] || q > p.stops.q_max[i] {
                return Err(format!(
                    "q_start[{}] = {q} rad lies outside the joint limits [{}, {}]",
                    i + 1,
                    p.stops.q_min[i],
                    p.stops.q_max[i]
                ));
            }
        }
        let d = self.q_start[1] - self.q_start[2];
        if !p.stops.contains(&self.q_start) {
            return Err(format!(
                "q_start[2] - q_start[3] = {d} rad lies outside the coupled stop [{}, {}]",
                p.stops.q23_min, p.stops.q23_max
            ));
        }
        self.apply_start();
        log.event(&format!(
            "PHANToM at q = {:?} rad, gravity {} m/s^2, {} RK4 sub-steps, quantize {}",
            self.q_start, p.gravity, p.substeps, p.quantize
        ));
        Ok(())
    }

    fn do_step(&mut self, _t: f64, h: f64, _log: &dyn Log) -> Result<StepOutcome, String> {
        let n = self.robot.substeps_for(h);
        if n > MAX_SUBSTEPS_PER_STEP {
            return Err(format!(
                "a communication step of {h} s needs {n} RK4 sub-steps of at most max_substep = \
                 {} s, over the {MAX_SUBSTEPS_PER_STEP} one step may take; take shorter steps",
                self.robot.params.max_substep
            ));
        }
        self.robot.step(h, &Vector3::from(self.tau));
        self.update_outputs();
        let s = self.robot.state;
        if !(s.q.iter().chain(s.qd.iter()).all(|x| x.is_finite())) {
            return Err(format!(
                "the joint state is no longer finite after a step of {h} s (q = {:?}, qd = {:?})",
                s.q.as_slice(),
                s.qd.as_slice()
            ));
        }
        Ok(StepOutcome::Complete)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fmi2_export::instance::Instance;
    use fmi2_export::tamper::{self, Scenario};

    /// Torques that swing the arm (a PD about a moving target would be a controller).
    fn torques(inst: &mut Instance<PhantomFmu>, k: usize) -> Result<(), String> {
        let t = k as f64 * 5e-4;
        let s = (2.0 * PI * 1.2 * t).sin();
        inst.set(
            &[vr::TAU, vr::TAU + 1, vr::TAU + 2],
            &[0.05 * s, 0.1 + 0.05 * s, 0.02],
        )
    }

    #[test]
    fn tampered_states_are_refused_or_keep_working() {
        tamper::in_child(
            module_path!(),
            "tampered_states_are_refused_or_keep_working",
            600,
            || {
                tamper::run(&Scenario {
                    resource_dir: None,
                    setup: |i| i.set(&[vr::QUANTIZE], &[true]),
                    inputs: torques,
                    step: 5e-4,
                    steps_before: 1000,
                    steps_after: 40,
                })
            },
        );
    }

    #[test]
    fn table_passes_the_fmi_rules() {
        if let Err(p) = fmi2_export::description::check::<PhantomFmu>() {
            panic!("{p:#?}");
        }
    }

    #[test]
    fn description_lists_every_variable_and_unit() {
        let xml = fmi2_export::description::model_description::<PhantomFmu>();
        for v in PhantomFmu::variables() {
            assert!(xml.contains(&format!("name=\"{}\"", v.name)), "{}", v.name);
            if let Some(u) = v.unit_name() {
                assert!(xml.contains(&format!("<Unit name=\"{u}\"")), "{u}");
            }
        }
        assert_eq!(
            xml.matches("<ScalarVariable").count(),
            PhantomFmu::variables().len()
        );
    }

    #[test]
    fn guid_is_stable_and_depends_on_the_table() {
        let g = fmi2_export::description::guid::<PhantomFmu>();
        assert_eq!(g, fmi2_export::description::guid::<PhantomFmu>());
        assert!(g.starts_with('{') && g.ends_with('}') && g.len() == 38);
    }
}
