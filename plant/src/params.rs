//! Parameters of the PHANToM Premium 1.5A, SI units throughout, each with its source.
//!
//! - Masses, inertias and lengths, and the form of M(q) and N(q): Cavusoglu, Feygin and
//!   Tendick, "A critical study of the mechanical and electrical properties of the
//!   PHANToM haptic interface and improvements for high performance control", Presence
//!   11(6), 2002 (its table of link parameters; the same numbers are transcribed in the
//!   mahilab/Phantom rebuild, `PhantomModel.cpp`, `step_dynamics_cavusoglu`). They are
//!   that paper's estimates for the 1.5A, not measurements of any one robot.
//! - Motors: Maxon RE 25 (the motor the 1.5A carries; mahilab/Phantom's documentation
//!   names order number 118743): torque constant, continuous torque and rotor inertia
//!   from the RE 25 catalogue data as the Cavusoglu paper uses them; capstan ratios
//!   13.3 / 11.2 / 11.2 (the paper, and mahilab/Phantom's `Eta`).
//! - Joint limits: q1 within +-90 deg and the coupled limit -55 deg <= q2 - q3 <= 65 deg
//!   from mahilab/Phantom (`PhantomModel.hpp`: `Q_min`, `Q_max`, `Q23_max`, `Q32_max`);
//!   q2 and q3 on their own are estimated from the Premium 1.5's workspace
//!   (381 x 267 x 191 mm), inside mahilab's wider software limits.
//! - Friction, hard-stop stiffness and damping: order-of-magnitude estimates, not
//!   identified; parameters of the FMU.

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Masses, inertias and lengths of the links, named as in Cavusoglu et al. 2002:
/// a the lower arm (elbow to tip, length l2), c the parallelogram's coupler (driven by
/// the crank of length l3), be the upper arm (length l1) with its drive and
/// counterweight, df the lower arm's drive (crank and counterweight), and the base
/// turning about the vertical axis; plus an optional point mass at the tip.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Inertial {
    /// Link masses, kg.
    pub ma: f64,
    pub mc: f64,
    pub mbe: f64,
    pub mdf: f64,
    /// Principal inertias [xx, yy, zz], kg m^2.
    pub ia: [f64; 3],
    pub ic: [f64; 3],
    pub ibe: [f64; 3],
    pub idf: [f64; 3],
    /// Base inertia about its vertical axis, kg m^2.
    pub ibase_yy: f64,
    /// Lengths, m: l1 the upper arm (shoulder to elbow), l2 the lower arm (elbow to
    /// tip), l3 the crank that drives the coupler c; l5 and l6 the centre-of-mass
    /// offsets of be and df from the shoulder axis (l5 < 0: be's centre of mass lies
    /// behind it, the counterweight).
    pub l1: f64,
    pub l2: f64,
    pub l3: f64,
    pub l5: f64,
    pub l6: f64,
    /// A point mass at the tip, kg: a gimbal, thimble or tool. Default 0: the cited
    /// model has none and no published mass of the 1.5A's gimbal was found; set it for
    /// the end effector in use (it adds m J^T J to M(q) and m g to the tip's weight,
    /// against the counterweights). Range [0, 0.5].
    #[serde(default)]
    pub tip_mass: f64,
}

impl Inertial {
    /// The identified PHANToM Premium 1.5A (Cavusoglu et al. 2002).
    pub const PHANTOM_1_5A: Inertial = Inertial {
        ma: 0.0202,
        mc: 0.0249,
        mbe: 0.2359,
        mdf: 0.1906,
        ia: [0.4864e-4, 0.001843e-4, 0.4864e-4],
        ic: [0.959e-4, 0.959e-4, 0.0051e-4],
        ibe: [11.09e-4, 10.06e-4, 0.591e-4],
        idf: [7.11e-4, 0.629e-4, 6.246e-4],
        ibase_yy: 11.87e-4,
        l1: 0.215,
        l2: 0.170,
        l3: 0.0325,
        l5: -0.0368,
        l6: 0.0527,
        tip_mass: 0.0,
    };

    /// The same robot with every mass and inertia scaled by `k` (lengths kept): the
    /// simplest model mismatch for robustness studies.
    pub fn scaled(&self, k: f64) -> Inertial {
        let s3 = |v: [f64; 3]| [v[0] * k, v[1] * k, v[2] * k];
        Inertial {
            ma: self.ma * k,
            mc: self.mc * k,
            mbe: self.mbe * k,
            mdf: self.mdf * k,
            ia: s3(self.ia),
            ic: s3(self.ic),
            ibe: s3(self.ibe),
            idf: s3(self.idf),
            ibase_yy: self.ibase_yy * k,
            tip_mass: self.tip_mass * k,
            ..*self
        }
    }
}

/// Motors, capstan drives and encoders.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Actuation {
    /// Motor torque constant, N m/A (RE25: 23.4 mN m/A).
    pub torque_constant: f64,
    /// Motor maximum continuous torque, N m (RE25: 28.6 mN m).
    pub motor_continuous_torque: f64,
    /// Rotor inertia, kg m^2 (RE25: 10.3 g cm^2).
    pub rotor_inertia: f64,
    /// Capstan reduction ratio per joint (13.3, 11.2, 11.2).
    pub ratio: [f64; 3],
    /// Encoder lines per motor revolution; quadrature decoding gives 4x counts.
    pub encoder_lines: u32,
}

impl Actuation {
    pub const PHANTOM_1_5A: Actuation = Actuation {
        torque_constant: 23.4e-3,
        motor_continuous_torque: 28.6e-3,
        rotor_inertia: 10.3e-7,
        ratio: [13.3, 11.2, 11.2],
        encoder_lines: 1024,
    };

    /// Continuous joint torque a motor gives through its capstan, N m (0.380/0.320/0.320).
    pub fn joint_continuous_torque(&self) -> [f64; 3] {
        self.ratio.map(|n| n * self.motor_continuous_torque)
    }

    /// Rotor inertia seen at each joint, J n^2, kg m^2.
    pub fn reflected_inertia(&self) -> [f64; 3] {
        self.ratio.map(|n| self.rotor_inertia * n * n)
    }

    /// Joint-angle resolution of the quadrature encoders, rad per count.
    pub fn encoder_resolution(&self) -> [f64; 3] {
        let counts = 4.0 * self.encoder_lines as f64;
        self.ratio.map(|n| 2.0 * PI / (counts * n))
    }
}

/// Joint friction: viscous plus Coulomb, the latter smoothed by tanh(qd / velocity).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Friction {
    /// Viscous coefficient per joint, N m s/rad. Default 0.3e-3 (an estimate).
    pub viscous: [f64; 3],
    /// Coulomb torque per joint, N m. Default 3e-3, about 1% of the continuous torque.
    pub coulomb: [f64; 3],
    /// Velocity below which Coulomb friction is smoothed, rad/s. Default 0.01.
    pub velocity: f64,
}

impl Friction {
    pub const DEFAULT: Friction = Friction {
        viscous: [0.3e-3; 3],
        coulomb: [3e-3; 3],
        velocity: 0.01,
    };
    pub const NONE: Friction = Friction {
        viscous: [0.0; 3],
        coulomb: [0.0; 3],
        velocity: 0.01,
    };
}

/// Joint limits as stiff spring-dampers that only push (hard stops): each joint's own,
/// and the parallelogram's coupled stop on q2 - q3 (the angle between the upper and
/// lower arm's drives), which acts on both joints, equal and opposite.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stops {
    /// Lower joint limits, rad.
    pub q_min: [f64; 3],
    /// Upper joint limits, rad.
    pub q_max: [f64; 3],
    /// Coupled limits on q2 - q3, rad: [-55 deg, 65 deg] (mahilab/Phantom). Past the
    /// upper one the arm would fold through the parallelogram's singularity at pi/2.
    #[serde(default = "Stops::default_q23_min")]
    pub q23_min: f64,
    #[serde(default = "Stops::default_q23_max")]
    pub q23_max: f64,
    /// Stop stiffness, N m/rad. Default 50.
    pub stiffness: f64,
    /// Stop damping while in contact, N m s/rad. Default 0.1.
    pub damping: f64,
}

impl Stops {
    /// q1 +-90 deg and the coupled q2 - q3 limits from mahilab/Phantom; q2 in
    /// [-0.35, 1.2] and q3 up to 1.1 rad estimated from the workspace; q3 down to
    /// -29 deg (mahilab's). Stiffness and damping: estimates.
    pub const DEFAULT: Stops = Stops {
        q_min: [-std::f64::consts::FRAC_PI_2, -0.35, -29.0 * PI / 180.0],
        q_max: [std::f64::consts::FRAC_PI_2, 1.2, 1.1],
        q23_min: -55.0 * PI / 180.0,
        q23_max: 65.0 * PI / 180.0,
        stiffness: 50.0,
        damping: 0.1,
    };

    fn default_q23_min() -> f64 {
        Self::DEFAULT.q23_min
    }

    fn default_q23_max() -> f64 {
        Self::DEFAULT.q23_max
    }

    /// Whether the joint angles `q` are inside every stop: each joint's own and the
    /// coupled q2 - q3 (what a pose must satisfy for the arm to hold it).
    pub fn allow(&self, q: &[f64; 3]) -> bool {
        (0..3).all(|i| q[i] >= self.q_min[i] && q[i] <= self.q_max[i])
            && (self.q23_min..=self.q23_max).contains(&(q[1] - q[2]))
    }

    /// Whether `q` lies within every limit, the coupled one included.
    pub fn contains(&self, q: &[f64; 3]) -> bool {
        (0..3).all(|i| (self.q_min[i]..=self.q_max[i]).contains(&q[i]))
            && (self.q23_min..=self.q23_max).contains(&(q[1] - q[2]))
    }
}

/// Everything the plant model needs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PhantomParams {
    pub inertial: Inertial,
    pub actuation: Actuation,
    pub friction: Friction,
    pub stops: Stops,
    /// Gravitational acceleration along -y, m/s^2. Default 9.81.
    pub gravity: f64,
    /// Joint torque limit, N m. Default: the motors' continuous rating (RE 25,
    /// 28.6 mN m) through the capstans, a thermal limit; the amplifiers and motors give
    /// about 4.5 times that for short times, which this model does not offer.
    pub tau_max: [f64; 3],
    /// Whether the encoder output is quantized. Default true.
    pub quantize: bool,
    /// RK4 sub-steps per communication step. Default 4 (8 kHz at a 2 kHz step).
    pub substeps: u32,
    /// Longest RK4 sub-step, s: a longer communication step takes more sub-steps, so
    /// any step size integrates stably (the stops' stiffest mode needs well under 17 ms).
    /// Default 1 ms. Range [1e-6, 0.01].
    #[serde(default = "PhantomParams::default_max_substep")]
    pub max_substep: f64,
}

impl PhantomParams {
    pub const DEFAULT: PhantomParams = PhantomParams {
        inertial: Inertial::PHANTOM_1_5A,
        actuation: Actuation::PHANTOM_1_5A,
        friction: Friction::DEFAULT,
        stops: Stops::DEFAULT,
        gravity: 9.81,
        // 28.6 mN m x (13.3, 11.2, 11.2); kept literal so it can be a const.
        tau_max: [0.38038, 0.32032, 0.32032],
        quantize: true,
        substeps: 4,
        max_substep: 1e-3,
    };

    fn default_max_substep() -> f64 {
        Self::DEFAULT.max_substep
    }

    /// A conservative robot for checks: no friction, no gravity, no stops, no saturation.
    pub fn frictionless() -> PhantomParams {
        PhantomParams {
            friction: Friction::NONE,
            gravity: 0.0,
            stops: Stops {
                q_min: [-10.0; 3],
                q_max: [10.0; 3],
                q23_min: -20.0,
                q23_max: 20.0,
                stiffness: 0.0,
                damping: 0.0,
            },
            tau_max: [1e9; 3],
            quantize: false,
            ..PhantomParams::DEFAULT
        }
    }

    /// Check the parameters together; the reason if they make no sense.
    pub fn validate(&self) -> Result<(), String> {
        for i in 0..3 {
            let (lo, hi) = (self.stops.q_min[i], self.stops.q_max[i]);
            if lo.is_nan() || hi.is_nan() || lo >= hi {
                return Err(format!(
                    "joint {}: q_min = {lo} rad must be below q_max = {hi} rad",
                    i + 1
                ));
            }
            if self.tau_max[i] < 0.0 {
                return Err(format!("joint {}: tau_max must be >= 0", i + 1));
            }
        }
        let s = &self.stops;
        if s.q23_min.is_nan() || s.q23_max.is_nan() || s.q23_min >= s.q23_max {
            return Err(format!(
                "q23_min = {} rad must be below q23_max = {} rad",
                s.q23_min, s.q23_max
            ));
        }
        if self.substeps == 0 {
            return Err("substeps must be >= 1".into());
        }
        if self.max_substep.is_nan() || self.max_substep <= 0.0 {
            return Err("max_substep must be > 0".into());
        }
        if !(0.0..=0.5).contains(&self.inertial.tip_mass) {
            return Err(format!(
                "tip_mass = {} kg must be in [0, 0.5]",
                self.inertial.tip_mass
            ));
        }
        if self.friction.velocity <= 0.0 {
            return Err("friction_velocity must be > 0".into());
        }
        Ok(())
    }
}

impl Default for PhantomParams {
    fn default() -> Self {
        PhantomParams::DEFAULT
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_torque_limit_is_the_continuous_motor_torque() {
        let a = Actuation::PHANTOM_1_5A.joint_continuous_torque();
        for (a, m) in a.iter().zip(PhantomParams::DEFAULT.tau_max) {
            assert!((a - m).abs() < 1e-12);
        }
        assert!((a[0] - 0.38).abs() < 0.01 && (a[1] - 0.32).abs() < 0.01);
    }

    #[test]
    fn encoder_resolution_matches_the_nominal_0_03_mm() {
        // Premium 1.5: about 0.03 mm nominal position resolution at the tip.
        let r = Actuation::PHANTOM_1_5A.encoder_resolution();
        let tip = r[1] * Inertial::PHANTOM_1_5A.l1 * 1e3;
        assert!(tip > 0.01 && tip < 0.05, "{tip} mm");
    }
}
