//! The predictor + MPC controller as an FMI 2.0 Co-Simulation model: the variable table
//! and the adapter to [`Controller`]; the algorithms stay in the `predictor` crate.

use fmi2_export::per_component;
use fmi2_export::variable::indexed_name as name;
use fmi2_export::{Context, DefaultExperiment, Log, Model, StepOutcome, Variable};
use predictor::controller::{Controller, ControllerSettings, Reference};
use predictor::heart::end::AtEnd;
use predictor::limits;
use predictor::mpc::{Constraints, Weights};
use predictor::predict::Kind;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::path::PathBuf;
use std::sync::OnceLock;

/// The default record shipped in the FMU's resources (for the exact reference).
pub const DEFAULT_DATA: &str = predictor::heart::DEFAULT_RECORD;

/// The model: settings (parameters), inputs, and the controller once initialized.
#[derive(Clone, Serialize, Deserialize)]
pub struct ControllerFmu {
    pub s: ControllerSettings,
    pub reference: String,
    pub data_file: String,
    /// `mpc_constraints`, read at initialization ([`Constraints::parse`]).
    pub mpc_constraints: String,
    pub reliability: bool,
    /// Reliability weights: error SD at lead 0 (mm) and its growth (mm/s).
    pub sigma0_mm: f64,
    pub slope_mm_s: f64,
    /// Communication step the controller is built for, s.
    pub step: f64,
    pub poi: [f64; 3],
    /// The record's further channels at the same instant (`aux[1..16]`; the first
    /// `aux_channels` reach the predictor).
    pub aux: [f64; MAX_AUX],
    pub q: [f64; 3],
    pub qd: [f64; 3],
    #[serde(with = "fmu_state::local")]
    resource_dir: Option<PathBuf>,
    ctrl: Option<Controller>,
}

impl ControllerFmu {
    fn out(&self) -> Option<&Controller> {
        self.ctrl.as_ref()
    }

    fn track_error(&self) -> f64 {
        self.out().map_or(0.0, |c| {
            let e: f64 = (0..3)
                .map(|a| (c.tip[a] + self.s.base[a] - self.poi[a]).powi(2))
                .sum();
            e.sqrt()
        })
    }
}

/// The controller's value references, one namespace per FMI 2.0 type (a value
/// reference names a variable within its type, so Real 21 and Integer 21 are two
/// variables). A vector's constant is its first element's; element i (from 0) is
/// that plus i. Masters and tests find variables by name; these are the table's.
pub mod vr {
    /// Real variables.
    pub mod real {
        /// `poi[1]`.
        pub const POI: u32 = 0;
        /// `q[1]`.
        pub const Q: u32 = 3;
        /// `qd[1]`.
        pub const QD: u32 = 6;
        /// `tau[1]`.
        pub const TAU: u32 = 10;
        /// `poi_pred[1]`.
        pub const POI_PRED: u32 = 13;
        /// `tip[1]`.
        pub const TIP: u32 = 16;
        /// `track_error`.
        pub const TRACK_ERROR: u32 = 19;
        /// `plan_dt`.
        pub const PLAN_DT: u32 = 21;
        /// `plan_start`.
        pub const PLAN_START: u32 = 22;
        /// `history`.
        pub const HISTORY: u32 = 100;
        /// `mpc_dt`.
        pub const MPC_DT: u32 = 101;
        /// `effort`.
        pub const EFFORT: u32 = 102;
        /// `smooth`.
        pub const SMOOTH: u32 = 103;
        /// `sigma0`.
        pub const SIGMA0: u32 = 104;
        /// `slope`.
        pub const SLOPE: u32 = 105;
        /// `mass_scale`.
        pub const MASS_SCALE: u32 = 106;
        /// `tau_max[1]`.
        pub const TAU_MAX: u32 = 107;
        /// `base[1]`.
        pub const BASE: u32 = 110;
        /// `step`.
        pub const STEP: u32 = 113;
        /// `latency`.
        pub const LATENCY: u32 = 114;
        /// `crossfade`.
        pub const CROSSFADE: u32 = 115;
        /// `fallback_s`.
        pub const FALLBACK_S: u32 = 116;
        /// `memory`.
        pub const MEMORY: u32 = 120;
        /// `delta`.
        pub const DELTA: u32 = 121;
        /// `nlms_step`.
        pub const NLMS_STEP: u32 = 122;
        /// `joint_margin`.
        pub const JOINT_MARGIN: u32 = 123;
        /// `aux[1]`; `aux[k + 1]` is `AUX + k`.
        pub const AUX: u32 = 400;
        /// `tau_plan[1,1]`; element k (from 0), joint i (from 0) is `TAU_PLAN + 3 k + i`.
        pub const TAU_PLAN: u32 = 300;
    }
    /// Integer variables.
    pub mod integer {
        /// `mpc_status`.
        pub const MPC_STATUS: u32 = 20;
        /// `plan_len`.
        pub const PLAN_LEN: u32 = 21;
        /// `in_fallback`.
        pub const IN_FALLBACK: u32 = 22;
        /// `order`.
        pub const ORDER: u32 = 100;
        /// `factor`.
        pub const FACTOR: u32 = 101;
        /// `aa_taps`.
        pub const AA_TAPS: u32 = 102;
        /// `mpc_steps`.
        pub const MPC_STEPS: u32 = 103;
        /// `at_end`.
        pub const AT_END: u32 = 104;
        /// `aux_channels`.
        pub const AUX_CHANNELS: u32 = 105;
    }
    /// Boolean variables.
    pub mod boolean {
        /// `reliability`.
        pub const RELIABILITY: u32 = 0;
        /// `fallback`.
        pub const FALLBACK: u32 = 1;
    }
    /// String variables.
    pub mod string {
        /// `reference`.
        pub const REFERENCE: u32 = 0;
        /// `data_file`.
        pub const DATA_FILE: u32 = 1;
        /// `mpc_constraints`.
        pub const MPC_CONSTRAINTS: u32 = 2;
    }
}

/// Elements of the torque plan the FMU publishes (`tau_plan[k,i]`): 20 intervals,
/// 50 ms at the default `mpc_dt`.
pub const PLAN_LEN: usize = 20;

/// Further channels the controller takes (`aux[1..16]`, as the heart FMU gives them).
pub const MAX_AUX: usize = predictor::controller::MAX_AUX_CHANNELS;

macro_rules! aux_inputs {
    ($t:ident; $($k:literal)*) => {
        $(
            $t.push(Variable::real_input(
                Box::leak(format!("aux[{}]", $k + 1).into_boxed_str()),
                vr::real::AUX + $k,
                "Further channel of the record at the instant of poi (auxiliary points, ECG, respiration: the heart FMU's aux[k]); the first aux_channels reach the predictor (rls-bank: the centroid of points; rls-varx, rls-gated, krls: each channel)",
                f64::NAN,
                |m: &ControllerFmu| m.aux[$k],
                |m: &mut ControllerFmu, v| m.aux[$k] = v)
                .range(-1e6, 1e6)
                .nan_means("missing (the predictor imputes it from its own prediction)"));
        )*
    };
}

impl ControllerFmu {
    fn plan(&self, k: usize, i: usize) -> f64 {
        self.out().map_or(0.0, |c| {
            // Past the horizon (mpc_steps < PLAN_LEN) the plan holds its last element.
            c.plan.get(k).or(c.plan.last()).map_or(0.0, |p| p[i])
        })
    }
}

macro_rules! plan_outputs {
    ($t:ident; $($k:literal)*) => {
        $(
            per_component!($t, I, n => Variable::real_output(
                Box::leak(format!("tau_plan[{},{n}]", $k + 1).into_boxed_str()),
                vr::real::TAU_PLAN + 3 * $k + I as u32,
                "Torque the MPC's plan gives for interval k (from the torque map at this step; k = 1 is tau): what a plant behind a delayed link applies when the newest plan is (k - 1) mpc_dt old",
                |m: &ControllerFmu| m.plan($k, I)).unit("N.m"));
        )*
    };
}

/// The `reference` parameter's description: every source, the default first.
fn reference_description() -> &'static str {
    let mut names: Vec<&str> = Kind::ALL.iter().map(|k| k.name()).collect();
    names.retain(|n| *n != Kind::DEFAULT.name());
    Box::leak(
        format!(
            "Reference source: {} (the default: a bank of RLS models blended by their recent error), {}, exact (the recorded future), none (the measurement held)",
            Kind::DEFAULT.name(),
            names.join(", ")
        )
        .into_boxed_str(),
    )
}

fn table() -> Vec<Variable<ControllerFmu>> {
    type V = Variable<ControllerFmu>;
    let d = ControllerSettings::default();
    let mut t: Vec<V> = Vec::new();
    per_component!(t, I, n => V::real_input(
        name("poi", n), vr::real::POI + I as u32, "Measured POI position (data frame)",
        0.0, |m| m.poi[I], |m, v| m.poi[I] = v).unit("mm").range(-1e3, 1e3)
        .nan_means("a sensor dropout (any NaN component drops the whole sample; the predictor coasts)"));
    aux_inputs!(t; 0 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15);
    t.push(
        V::integer_parameter(
            "aux_channels",
            vr::integer::AUX_CHANNELS,
            "How many of aux[1..16] reach the predictor (rls-bank takes the centroid of points when a multiple of three; rls-varx, rls-gated and krls regress on each; the others ignore them)",
            0,
            |m| m.s.aux_channels as i32,
            |m, v| m.s.aux_channels = v as usize,
        )
        .int_range(0, MAX_AUX as i32),
    );
    per_component!(t, I, n => V::real_input(
        name("q", n), vr::real::Q + I as u32, "Joint angle (from the encoders)",
        0.0, |m| m.q[I], |m, v| m.q[I] = v).unit("rad").range(-2.0 * PI, 2.0 * PI));
    per_component!(t, I, n => V::real_input(
        name("qd", n), vr::real::QD + I as u32, "Joint velocity",
        0.0, |m| m.qd[I], |m, v| m.qd[I] = v).unit("rad/s").range(-100.0, 100.0));
    per_component!(t, I, n => V::real_output(
        name("tau", n), vr::real::TAU + I as u32, "Joint torque command (computed torque of the MPC's move, within tau_max)",
        |m| m.out().map_or(0.0, |c| c.tau[I])).unit("N.m"));
    per_component!(t, I, n => V::real_output(
        name("poi_pred", n), vr::real::POI_PRED + I as u32, "The reference at the first MPC lead (predicted POI)",
        |m| m.out().map_or(0.0, |c| c.poi_pred[I])).unit("mm"));
    per_component!(t, I, n => V::real_output(
        name("tip", n), vr::real::TIP + I as u32, "Tip position from the joint angles (nominal kinematics, robot frame)",
        |m| m.out().map_or(0.0, |c| c.tip[I])).unit("mm"));
    t.push(
        V::real_output(
            "track_error",
            vr::real::TRACK_ERROR,
            "|tip + base - poi|: the tracking error as measured",
            |m| m.track_error(),
        )
        .unit("mm")
        .nan_means("a dropout: nothing was measured this step"),
    );
    t.push(
        V::real_output(
            "plan_dt",
            vr::real::PLAN_DT,
            "Interval of the torque plan tau_plan (= mpc_dt)",
            |m| m.s.mpc.dt,
        )
        .unit("s"),
    );
    t.push(
        V::real_output(
            "plan_start",
            vr::real::PLAN_START,
            "Age of a result at which tau_plan[1,.] is meant to act (= latency)",
            |m| m.s.latency,
        )
        .unit("s"),
    );
    t.push(V::integer_output(
        "plan_len",
        vr::integer::PLAN_LEN,
        "Elements of tau_plan that hold a planned move (min(mpc_steps, 20)); later ones repeat the last",
        |m| m.s.mpc.steps.min(PLAN_LEN) as i32,
    ));
    plan_outputs!(t; 0 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 17 18 19);
    t.push(V::integer_output(
        "in_fallback",
        vr::integer::IN_FALLBACK,
        "1 while the predictor's recent one-step error is worse than holding the last sample's and the reference is the held measurement (parameter fallback), else 0",
        |m| m.out().map_or(0, |c| c.in_fallback as i32),
    ));
    t.push(V::boolean_parameter(
        "fallback",
        vr::boolean::FALLBACK,
        "Fall back to the held measurement while the predictor is worse than holding it (enter at 1.0x its one-step mean squared error, leave under 0.8x)",
        true,
        |m| m.s.fallback,
        |m, v| m.s.fallback = v,
    ));
    t.push(
        V::real_parameter(
            "fallback_s",
            vr::real::FALLBACK_S,
            "Time constant of the error averages the fallback compares",
            2.0,
            |m| m.s.fallback_s,
            |m, v| m.s.fallback_s = v,
        )
        .unit("s")
        .range(0.05, 60.0),
    );
    t.push(V::integer_output(
        "mpc_status",
        vr::integer::MPC_STATUS,
        "0 unconstrained optimum, 1 torque limits active (QP), 2 QP failed (scaled move), 3 singular pose",
        |m| m.out().map_or(0, |c| c.status),
    ));
    t.push(
        V::string_parameter(
            "reference",
            vr::string::REFERENCE,
            reference_description(),
            Kind::DEFAULT.name(),
            |m| &m.reference,
            |m, v| m.reference = v.to_string(),
        )
        .text(),
    );
    t.push(V::string_parameter(
        "data_file",
        vr::string::DATA_FILE,
        "Record for the exact reference (t,x,y,z CSV at any rate, brought to the control rate by Lanczos interpolation); empty: the default record in resources/",
        "",
        |m| &m.data_file,
        |m, v| m.data_file = v.to_string(),
    ));
    t.push(
        V::integer_parameter(
            "order",
            vr::integer::ORDER,
            "RLS/NLMS taps M, spread over the history (history 0: the dense order M)",
            d.order as i32,
            |m| m.s.order as i32,
            |m, v| m.s.order = v as usize,
        )
        .int_range(limits::ORDER.min as i32, limits::ORDER.max as i32),
    );
    t.push(
        V::integer_parameter(
            "factor",
            vr::integer::FACTOR,
            "Predictor decimation factor (15: 133 Hz)",
            d.factor as i32,
            |m| m.s.factor as i32,
            |m, v| m.s.factor = v as usize,
        )
        .int_range(limits::FACTOR.min as i32, limits::FACTOR.max as i32),
    );
    t.push(
        V::integer_parameter(
            "aa_taps",
            vr::integer::AA_TAPS,
            "Anti-aliasing FIR length / factor",
            d.aa_taps as i32,
            |m| m.s.aa_taps as i32,
            |m, v| m.s.aa_taps = v as usize,
        )
        .int_range(limits::AA_TAPS.min as i32, limits::AA_TAPS.max as i32),
    );
    t.push(
        V::integer_parameter(
            "mpc_steps",
            vr::integer::MPC_STEPS,
            "MPC horizon in intervals",
            d.mpc.steps as i32,
            |m| m.s.mpc.steps as i32,
            |m, v| m.s.mpc.steps = v as usize,
        )
        .int_range(1, 200),
    );
    t.push(
        V::real_parameter(
            "history",
            vr::real::HISTORY,
            "History the RLS regresses on at least: order taps spread over history x rate samples, dense where fewer; 0: the paper's dense lags 1..order",
            d.history,
            |m| m.s.history,
            |m, v| m.s.history = v,
        )
        .unit("s")
        .range(limits::HISTORY_S.min, limits::HISTORY_S.max),
    );
    t.push(
        V::real_parameter(
            "memory",
            vr::real::MEMORY,
            "RLS forgetting time constant: lambda = exp(-1 / (memory x rate))",
            d.memory,
            |m| m.s.memory,
            |m, v| m.s.memory = v,
        )
        .unit("s")
        .range(limits::MEMORY_S.min, limits::MEMORY_S.max),
    );
    t.push(
        V::real_parameter(
            "nlms_step",
            vr::real::NLMS_STEP,
            "NLMS normalized step (near 2 it overshoots: a predictor made to lose lock)",
            d.nlms_step,
            |m| m.s.nlms_step,
            |m, v| m.s.nlms_step = v,
        )
        .range(1e-6, 1.999),
    );
    t.push(
        V::real_parameter(
            "delta",
            vr::real::DELTA,
            "RLS initialization P(0) = I / delta (positions in mm)",
            d.delta,
            |m| m.s.delta,
            |m, v| m.s.delta = v,
        )
        .range(limits::DELTA.min, limits::DELTA.max),
    );
    t.push(
        V::real_parameter(
            "mpc_dt",
            vr::real::MPC_DT,
            "MPC prediction interval",
            d.mpc.dt,
            |m| m.s.mpc.dt,
            |m, v| m.s.mpc.dt = v,
        )
        .unit("s")
        .range(1e-4, 0.05),
    );
    t.push(
        V::real_parameter(
            "effort",
            vr::real::EFFORT,
            "MPC weight on acceleration^2 (s^4, against m^2 of error); bandwidth about effort^(-1/4) rad/s",
            d.mpc.effort,
            |m| m.s.mpc.effort,
            |m, v| m.s.mpc.effort = v,
        )
        .range(0.0, 1.0),
    );
    t.push(
        V::real_parameter(
            "smooth",
            vr::real::SMOOTH,
            "MPC weight on acceleration increments^2",
            d.mpc.smooth,
            |m| m.s.mpc.smooth,
            |m, v| m.s.mpc.smooth = v,
        )
        .range(0.0, 1.0),
    );
    t.push(
        V::string_parameter(
            "mpc_constraints",
            vr::string::MPC_CONSTRAINTS,
            "Which moves the limits constrain: first (the torque limits on the commanded move, exact and fast) or horizon (the torque limits on every move and the joint limits, less joint_margin, on the whole predicted joint path; Clarabel)",
            Constraints::First.name(),
            |m| &m.mpc_constraints,
            |m, v| m.mpc_constraints = v.to_string(),
        )
        .text(),
    );
    t.push(
        V::real_parameter(
            "joint_margin",
            vr::real::JOINT_MARGIN,
            "Distance mpc_constraints = horizon keeps the predicted joint path from every stop (each joint's and the coupled q2 - q3)",
            d.mpc.joints.margin,
            |m| m.s.mpc.joints.margin,
            |m, v| m.s.mpc.joints.margin = v,
        )
        .unit("rad")
        .range(0.0, 0.3),
    );
    t.push(V::boolean_parameter(
        "reliability",
        vr::boolean::RELIABILITY,
        "Weight the tracking cost by the inverse variance of the prediction error over lead time",
        false,
        |m| m.reliability,
        |m, v| m.reliability = v,
    ));
    t.push(
        V::real_parameter(
            "sigma0",
            vr::real::SIGMA0,
            "Prediction error SD at lead 0 (reliability weights)",
            0.2,
            |m| m.sigma0_mm,
            |m, v| m.sigma0_mm = v,
        )
        .unit("mm")
        .range(1e-3, 10.0),
    );
    t.push(
        V::real_parameter(
            "slope",
            vr::real::SLOPE,
            "Growth of the prediction error SD with lead time",
            8.0,
            |m| m.slope_mm_s,
            |m, v| m.slope_mm_s = v,
        )
        .unit("mm/s")
        .range(0.0, 1e3),
    );
    t.push(
        V::real_parameter(
            "latency",
            vr::real::LATENCY,
            "Round-trip delay the controller compensates (a remote controller): it plans from the state its in-flight moves will have brought the arm to, for a reference that much further ahead; tau_plan then starts at this age (plan_start)",
            d.latency,
            |m| m.s.latency,
            |m, v| m.s.latency = v,
        )
        .unit("s")
        .range(0.0, 0.2),
    );
    t.push(
        V::real_parameter(
            "mass_scale",
            vr::real::MASS_SCALE,
            "Nominal model masses and inertias / the plant's (mismatch)",
            1.0,
            |m| m.s.mass_scale,
            |m, v| m.s.mass_scale = v,
        )
        .range(0.1, 10.0),
    );
    per_component!(t, I, n => V::real_parameter(
        name("tau_max", n), vr::real::TAU_MAX + I as u32, "Joint torque limit used as MPC constraint",
        d.mpc.tau_max[I], |m| m.s.mpc.tau_max[I], |m, v| m.s.mpc.tau_max[I] = v).unit("N.m").range(1e-3, 10.0));
    per_component!(t, I, n => V::real_parameter(
        name("base", n), vr::real::BASE + I as u32, "Robot frame origin (tip at q = 0) in the data frame",
        0.0, |m| m.s.base[I], |m, v| m.s.base[I] = v).unit("mm").range(-1e3, 1e3));
    t.push(
        V::integer_parameter(
            "at_end",
            vr::integer::AT_END,
            "The exact reference past the record's end: 0 hold the last sample, 1 loop (crossfaded), 2 stop (held too; the master ends the run there)",
            0,
            |m| m.s.at_end.code(),
            |m, v| m.s.at_end = AtEnd::from_code(v).unwrap_or(AtEnd::Hold),
        )
        .int_range(0, 2),
    );
    t.push(
        V::real_parameter(
            "crossfade",
            vr::real::CROSSFADE,
            "Crossfade of a looped record (at_end = 1)",
            predictor::heart::end::DEFAULT_CROSSFADE,
            |m| m.s.crossfade,
            |m, v| m.s.crossfade = v,
        )
        .unit("s")
        .range(0.0, 10.0),
    );
    t.push(
        V::real_parameter(
            "step",
            vr::real::STEP,
            "Communication step the controller runs at",
            0.0005,
            |m| m.step,
            |m, v| m.step = v,
        )
        .unit("s")
        .range(1e-5, 0.1),
    );
    t
}

impl Model for ControllerFmu {
    const MODEL_IDENTIFIER: &'static str = "armc_controller";
    const MODEL_NAME: &'static str = "ARMC predictor + MPC controller";
    const DESCRIPTION: &'static str = "Heart-motion predictor (RLS VAR and baselines, decimated) feeding a \
        receding-horizon MPC on the computed-torque-linearized PHANToM, with joint torque limits as \
        constraints (Clarabel).";
    const VERSION: &'static str = env!("CARGO_PKG_VERSION");
    const DEFAULT_EXPERIMENT: DefaultExperiment = DefaultExperiment {
        start_time: 0.0,
        stop_time: 10.0,
        step_size: 0.0005,
    };
    /// The predictor decimates by counting samples of the `step` parameter's period.
    const CAN_HANDLE_VARIABLE_STEP: bool = false;

    fn variables() -> &'static [Variable<Self>] {
        static TABLE: OnceLock<Vec<Variable<ControllerFmu>>> = OnceLock::new();
        TABLE.get_or_init(table)
    }

    fn new(ctx: &Context) -> Result<Self, String> {
        Ok(ControllerFmu {
            s: ControllerSettings::default(),
            reference: String::new(),
            data_file: String::new(),
            mpc_constraints: Constraints::default().name().into(),
            reliability: false,
            sigma0_mm: 0.2,
            slope_mm_s: 8.0,
            step: 0.0005,
            poi: [0.0; 3],
            aux: [f64::NAN; MAX_AUX],
            q: [0.0; 3],
            qd: [0.0; 3],
            resource_dir: ctx.resource_dir.clone(),
            ctrl: None,
        })
    }

    fn initialize(&mut self, _start_time: f64, log: &dyn Log) -> Result<(), String> {
        let mut s = self.s.clone();
        s.reference = self.reference.clone();
        Reference::parse(&s.reference)?;
        s.mpc.constraints = Constraints::parse(&self.mpc_constraints)?;
        s.data_file = if !self.data_file.is_empty() {
            PathBuf::from(&self.data_file)
        } else if let Some(d) = &self.resource_dir {
            d.join(DEFAULT_DATA)
        } else if self.reference == "exact" {
            // Resources come only from the FMU's own location, never the working folder.
            return Err(
                "reference = exact needs a record: fmi2Instantiate gave no fmuResourceLocation \
                 that is a file URI \
                 (where the default record ships), so set data_file"
                    .into(),
            );
        } else {
            PathBuf::new()
        };
        if self.reliability {
            s.mpc.weights = Weights::Reliability {
                sigma0: self.sigma0_mm * 1e-3,
                slope: self.slope_mm_s * 1e-3,
            };
        }
        let mut c = Controller::new(s, 1.0 / self.step)?;
        // Until the first step the outputs hold the arm against gravity at the joint
        // angles given (what a plant behind a delayed link applies first).
        c.hold(self.q);
        log.event(&format!(
            "controller: reference {}, MPC {} x {} s",
            c.reference().name(),
            self.s.mpc.steps,
            self.s.mpc.dt
        ));
        self.ctrl = Some(c);
        Ok(())
    }

    fn do_step(&mut self, t: f64, h: f64, _log: &dyn Log) -> Result<StepOutcome, String> {
        if (h - self.step).abs() > 1e-9 * self.step {
            return Err(format!(
                "communication step {h} s differs from the parameter step = {} s the controller \
                 runs at (canHandleVariableCommunicationStepSize = false)",
                self.step
            ));
        }
        let c = self.ctrl.as_mut().ok_or("not initialized")?;
        c.step_with(t, self.poi, &self.aux, self.q, self.qd)?;
        Ok(StepOutcome::Complete)
    }

    fn check_restored(&self) -> Result<(), String> {
        self.ctrl
            .as_ref()
            .map_or(Ok(()), Controller::check_restored)
    }

    fn resources() -> Vec<(String, Vec<u8>)> {
        predictor::heart::default_record_resource()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fmi2_export::instance::Instance;
    use fmi2_export::tamper::{self, Scenario};

    #[test]
    fn table_passes_the_fmi_rules() {
        if let Err(p) = fmi2_export::description::check::<ControllerFmu>() {
            panic!("{p:#?}");
        }
    }

    #[test]
    fn the_description_says_which_strings_are_files_and_where_nan_may_go() {
        // What the bridge reads to confine a file and to let a dropout through.
        let xml = fmi2_export::description::model_description::<ControllerFmu>();
        let vars = fmi2_export::docs::declared_variables(&xml).unwrap();
        let of = |n: &str| vars.iter().find(|v| v.name == n).unwrap();
        assert_eq!(of("data_file").string_kind, "path");
        assert_eq!(of("reference").string_kind, "text");
        assert!(of("poi[1]").nan.contains("dropout"));
        assert!(of("aux[1]").nan.starts_with("missing"));
        assert_eq!(of("q[1]").nan, "");
    }

    fn vr(name: &str) -> u32 {
        ControllerFmu::variables()
            .iter()
            .find(|v| v.name == name)
            .map(|v| v.vr)
            .unwrap()
    }

    /// A POI on a 1.5 Hz circle and further points beside it; the arm at rest.
    fn inputs(inst: &mut Instance<ControllerFmu>, k: usize) -> Result<(), String> {
        let t = k as f64 * 5e-4;
        let (s, c) = (2.0 * PI * 1.5 * t).sin_cos();
        let mut v = vec![s, c, 0.5 * s];
        let mut vrs = vec![vr("poi[1]"), vr("poi[2]"), vr("poi[3]")];
        for a in 0..6 {
            vrs.push(vr(&format!("aux[{}]", a + 1)));
            v.push(v[a % 3] + a as f64);
        }
        inst.set(&vrs, &v)
    }

    fn scenario(
        setup: fn(&mut Instance<ControllerFmu>) -> Result<(), String>,
    ) -> Scenario<ControllerFmu> {
        Scenario {
            resource_dir: Some(
                std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models"),
            ),
            setup,
            inputs,
            step: 5e-4,
            steps_before: 1000,
            steps_after: 40,
        }
    }

    fn reference(inst: &mut Instance<ControllerFmu>, name: &str, aux: i32) -> Result<(), String> {
        inst.set_string(&[vr("reference")], &[name.to_string()])?;
        inst.set(&[vr("aux_channels")], &[aux])
    }

    #[test]
    fn tampered_states_of_the_default_controller_are_refused_or_keep_working() {
        tamper::in_child(
            module_path!(),
            "tampered_states_of_the_default_controller_are_refused_or_keep_working",
            600,
            || tamper::run(&scenario(|_| Ok(()))),
        );
    }

    /// One test per reference kind: each holds its own run-time state.
    macro_rules! tampered {
        ($($test:ident: $name:literal, $aux:literal;)*) => {$(
            #[test]
            fn $test() {
                tamper::in_child(module_path!(), stringify!($test), 600, || {
                    tamper::run(&Scenario {
                        steps_after: 10,
                        ..scenario(|i| reference(i, $name, $aux))
                    })
                });
            }
        )*};
    }

    tampered! {
        tampered_rls_bank_states_with_points_are_refused_or_keep_working: "rls-bank", 6;
        tampered_rls_gated_states_are_refused_or_keep_working: "rls-gated", 3;
        tampered_rls_adaptive_states_are_refused_or_keep_working: "rls-adaptive", 0;
        tampered_fourier_ekf_states_are_refused_or_keep_working: "fourier-ekf", 0;
        tampered_previous_cycle_states_are_refused_or_keep_working: "previous-cycle", 0;
        tampered_nlms_states_are_refused_or_keep_working: "nlms", 0;
        tampered_krls_states_are_refused_or_keep_working: "krls", 3;
        tampered_exact_states_are_refused_or_keep_working: "exact", 0;
    }
}
