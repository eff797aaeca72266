//! The ARMC controller: predictor, MPC and computed torque, one 2 kHz step at a time.
//!
//! Each step: the measured POI goes into the (decimating) predictor; the MPC's
//! reference is read from the predicted horizon at its lead times (or, for the paper's
//! "exact reference", from the recorded future; for "none", the current measurement
//! held); the tip state comes from the joint angles and velocities through the nominal
//! kinematics; the MPC gives a tip acceleration, the computed-torque map the joint
//! torques. Positions in mm at the interface, SI inside.

use crate::heart::end::{AtEnd, DEFAULT_CROSSFADE};
use crate::heart::HeartData;
use crate::mpc::{JointFrame, Mpc, MpcSettings};
use crate::multirate::{Multirate, MultirateSettings};
use crate::predict::kinds::Extras;
use crate::predict::{shape, Adaptation, AnyPredictor, Kind, Shape};
use crate::rls::{Form, RlsSettings};
use nalgebra::Vector3;
use plant::control::{torque_map, NominalModel};
use plant::kinematics;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::Arc;

/// Where the MPC's reference comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Reference {
    /// A predictor of [`Kind`].
    Predicted(Kind),
    /// The recorded future (needs the record).
    Exact,
    /// The current measurement over the whole horizon: no prediction.
    None,
}

impl Reference {
    pub fn parse(s: &str) -> Result<Reference, String> {
        match s {
            "exact" => Ok(Reference::Exact),
            "none" => Ok(Reference::None),
            other => Kind::parse(other)
                .map(Reference::Predicted)
                .map_err(|e| format!("{e}, exact, none")),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Reference::Predicted(k) => k.name(),
            Reference::Exact => "exact",
            Reference::None => "none",
        }
    }
}

/// Further channels of a record the controller takes with each sample (the heart
/// FMU's `aux[1..16]`).
pub const MAX_AUX_CHANNELS: usize = 16;

/// Everything the controller is configured with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerSettings {
    pub reference: String,
    /// Taps of the RLS/NLMS predictor (its order M when `history` is 0). Default 33,
    /// range [`crate::limits::ORDER`].
    pub order: usize,
    /// History the RLS regresses on at least, s: `order` taps spread over
    /// history x rate samples, dense where that is fewer. 0: the paper's dense lags 1..M. Default 0.5, range
    /// [`crate::limits::HISTORY_S`].
    #[serde(default = "half")]
    pub history: f64,
    /// RLS forgetting time constant, s: lambda = exp(-1 / (memory x rate)). Default 20,
    /// range [`crate::limits::MEMORY_S`].
    #[serde(default = "twenty")]
    pub memory: f64,
    /// NLMS's normalized step, (0, 2): near 2 it overshoots every update (a way to make
    /// a predictor lose lock on purpose). Default [`crate::predict::kinds::NLMS_STEP`].
    #[serde(default = "nlms_step")]
    pub nlms_step: f64,
    /// RLS initialization P(0) = I / delta. Default 0.01, range [`crate::limits::DELTA`].
    #[serde(default = "default_delta")]
    pub delta: f64,
    /// How many further channels of the record (auxiliary points, ECG, respiration)
    /// come with each sample for the predictor (rls-bank takes the centroid of
    /// points, rls-varx, rls-gated and krls regress on them). Default 0, range [0, 16].
    #[serde(default)]
    pub aux_channels: usize,
    /// Decimation factor of the predictor. Default 15, range [`crate::limits::FACTOR`].
    pub factor: usize,
    /// Anti-aliasing FIR length in multiples of the factor. Default 2 (see
    /// [`crate::multirate::DEFAULT_AA_TAPS`]), range [`crate::limits::AA_TAPS`].
    pub aa_taps: usize,
    pub mpc: MpcSettings,
    /// Scale of the nominal model's masses and inertias against the plant's. Default 1.
    pub mass_scale: f64,
    /// Position of the robot frame's origin in the data frame, mm. Default 0.
    pub base: [f64; 3],
    /// The record for the exact reference.
    #[serde(with = "fmu_state::local")]
    pub data_file: PathBuf,
    /// Round-trip delay to compensate, s (a controller behind a network): plan from
    /// the state the moves in flight will have brought the arm to, for a reference
    /// that much further ahead (a Smith predictor on the double integrators).
    /// Default 0. Range [0, 0.2].
    #[serde(default)]
    pub latency: f64,
    /// The exact reference past the record's end: held (default), looped with a
    /// crossfade of `crossfade` s, or held at the last sample for `Stop` too (the
    /// master ends the run there).
    #[serde(default = "hold")]
    pub at_end: AtEnd,
    #[serde(default = "default_crossfade")]
    pub crossfade: f64,
    /// Fall back to the held measurement while the predictor's one-step error is worse
    /// than holding the last sample's (see [`crate::skill`]), averaged over
    /// `fallback_s` seconds. Default on, 2 s.
    #[serde(default = "yes")]
    pub fallback: bool,
    #[serde(default = "two")]
    pub fallback_s: f64,
}

fn yes() -> bool {
    true
}

fn one() -> f64 {
    1.0
}

/// How long the reference takes to move between the prediction and the held
/// measurement when the fallback engages or ends, s.
pub const SWITCH_S: f64 = 0.1;

fn two() -> f64 {
    2.0
}

fn nlms_step() -> f64 {
    crate::predict::kinds::NLMS_STEP
}

fn half() -> f64 {
    shape::HISTORY_S
}

fn twenty() -> f64 {
    shape::MEMORY_S
}

fn default_delta() -> f64 {
    crate::rls::DEFAULT_DELTA
}

fn hold() -> AtEnd {
    AtEnd::Hold
}

fn default_crossfade() -> f64 {
    DEFAULT_CROSSFADE
}

impl Default for ControllerSettings {
    fn default() -> Self {
        ControllerSettings {
            reference: crate::predict::Kind::DEFAULT.name().into(),
            order: shape::MAX_TAPS,
            history: shape::HISTORY_S,
            memory: shape::MEMORY_S,
            delta: crate::rls::DEFAULT_DELTA,
            nlms_step: crate::predict::kinds::NLMS_STEP,
            aux_channels: 0,
            factor: 15,
            aa_taps: crate::multirate::DEFAULT_AA_TAPS,
            mpc: MpcSettings::default(),
            mass_scale: 1.0,
            base: [0.0; 3],
            data_file: PathBuf::new(),
            latency: 0.0,
            at_end: AtEnd::Hold,
            crossfade: DEFAULT_CROSSFADE,
            fallback: true,
            fallback_s: 2.0,
        }
    }
}

/// The controller's state.
#[derive(Clone, Serialize, Deserialize)]
pub struct Controller {
    settings: ControllerSettings,
    reference: Reference,
    predictor: Multirate<AnyPredictor>,
    mpc: Mpc,
    nominal: NominalModel,
    /// Read at creation for the exact reference; not saved in FMU states, so read again
    /// from `data_file` after a state is deserialized into a fresh instance.
    #[serde(skip)]
    data: Option<Arc<HeartData>>,
    // Outputs of the last step.
    #[serde(with = "fmu_state::live")]
    pub tau: [f64; 3],
    /// The torques of the MPC's whole plan, one per interval of `mpc.dt`, from the
    /// torque map at this state; `plan[0]` is `tau`. For a plant behind a delayed link.
    #[serde(with = "fmu_state::live")]
    pub plan: Vec<[f64; 3]>,
    #[serde(with = "fmu_state::live")]
    pub poi_pred: [f64; 3],
    #[serde(with = "fmu_state::live")]
    pub tip: [f64; 3],
    #[serde(with = "fmu_state::count")]
    pub status: i32,
    /// Whether this step's reference is the held measurement because the predictor
    /// was worse than holding it.
    #[serde(default, with = "fmu_state::live")]
    pub in_fallback: bool,
    /// How much of the predicted horizon the reference takes (1 all, 0 the held
    /// measurement): it moves towards 0 in the fallback and back to 1 after it over
    /// [`SWITCH_S`], so switching does not step the reference.
    #[serde(default = "one", with = "fmu_state::live")]
    follow: f64,
    /// The newest complete POI measurement (data frame, mm), if any yet: what the
    /// reference holds through a dropout before the predictor has output.
    #[serde(default, with = "fmu_state::live")]
    last_poi: Option<[f64; 3]>,
    leads: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    horizon: Vec<[f64; 3]>,
    /// The MPC reference per axis in the robot frame, m (reused every step).
    #[serde(with = "fmu_state::live")]
    refs: [Vec<f64>; 3],
    /// Control period, s.
    h: f64,
    /// Tip accelerations commanded in the last `latency` (oldest first): what the arm
    /// will still do before this step's command acts.
    #[serde(with = "fmu_state::grows")]
    inflight: std::collections::VecDeque<[f64; 3]>,
}

impl Controller {
    pub fn new(settings: ControllerSettings, rate: f64) -> Result<Self, String> {
        let reference = Reference::parse(&settings.reference)?;
        let ms = MultirateSettings {
            factor: settings.factor,
            taps_per_factor: settings.aa_taps,
            ..MultirateSettings::default()
        };
        use crate::limits;
        limits::FACTOR.check("factor", settings.factor)?;
        limits::AA_TAPS.check("aa_taps", settings.aa_taps)?;
        limits::MEMORY_S.check("memory", settings.memory)?;
        limits::DELTA.check("delta", settings.delta)?;
        let low = rate / settings.factor as f64;
        if settings.aux_channels > MAX_AUX_CHANNELS {
            return Err(format!(
                "aux_channels = {} must be in [0, {MAX_AUX_CHANNELS}]",
                settings.aux_channels
            ));
        }
        let rls = RlsSettings {
            lambda: shape::lambda_for(settings.memory, low),
            delta: settings.delta,
            ..RlsSettings::default()
        };
        rls.validate()?;
        let shape = Shape::new(settings.history, settings.order, low)?;
        let kind = match reference {
            Reference::Predicted(k) => k,
            _ => Kind::LastValue,
        };
        if !(settings.nlms_step > 0.0 && settings.nlms_step < 2.0) {
            return Err(format!(
                "nlms_step = {} must be in (0, 2)",
                settings.nlms_step
            ));
        }
        let p = kind.build_with_channels(
            shape,
            rls,
            Form::Standard,
            Adaptation::at_rate(low),
            None,
            low,
            Extras {
                channels: settings.aux_channels,
                nlms_step: settings.nlms_step,
                // The FMU gets a count, not names: points when a multiple of three.
                points: None,
            },
        );
        let mut nominal = NominalModel::phantom();
        nominal.inertial = nominal.inertial.scaled(settings.mass_scale);
        let mpc = Mpc::new(settings.mpc)?;
        let n = settings.mpc.steps;
        if !(0.0..=0.2).contains(&settings.latency) {
            return Err(format!(
                "latency = {} s must be in [0, 0.2]",
                settings.latency
            ));
        }
        let leads = (1..=n)
            .map(|k| settings.mpc.lead(k) + settings.latency)
            .collect();
        let mut predictor = Multirate::new(p, rate, &ms);
        if settings.fallback && matches!(reference, Reference::Predicted(_)) {
            if !(settings.fallback_s > 0.0 && settings.fallback_s <= 60.0) {
                return Err(format!(
                    "fallback_s = {} s must be in (0, 60]",
                    settings.fallback_s
                ));
            }
            let horizon = settings.mpc.lead(settings.mpc.steps) + settings.latency;
            predictor.watch_skill(settings.fallback_s, horizon);
        }
        let mut c = Controller {
            predictor,
            mpc,
            nominal,
            reference,
            settings,
            data: None,
            tau: [0.0; 3],
            plan: vec![[0.0; 3]; n],
            poi_pred: [0.0; 3],
            tip: [0.0; 3],
            status: 0,
            in_fallback: false,
            follow: 1.0,
            last_poi: None,
            leads,
            horizon: vec![[0.0; 3]; n],
            refs: [vec![0.0; n], vec![0.0; n], vec![0.0; n]],
            h: 1.0 / rate,
            inflight: std::collections::VecDeque::new(),
        };
        if c.reference == Reference::Exact {
            // Read the record now, not in the first step (it takes tens of ms).
            c.load_data()?;
        }
        Ok(c)
    }

    /// Whether the run-time counters are in range, after a saved FMU state was restored
    /// (everything else was held to a controller rebuilt from the same settings).
    pub fn check_restored(&self) -> Result<(), String> {
        self.predictor.check_restored()
    }

    pub fn reference(&self) -> Reference {
        self.reference
    }

    /// Set the outputs to a safe hold: gravity compensation at joint angles `q` (from
    /// the nominal model), the same over the whole plan.
    pub fn hold(&mut self, q: [f64; 3]) {
        let g = plant::dynamics::gravity(
            &self.nominal.inertial,
            self.nominal.gravity,
            &Vector3::from(q),
        );
        let m = self.settings.mpc.tau_max;
        self.tau = [0, 1, 2].map(|j| g[j].clamp(-m[j], m[j]));
        self.plan.iter_mut().for_each(|p| *p = self.tau);
    }

    fn load_data(&mut self) -> Result<Arc<HeartData>, String> {
        if let Some(d) = &self.data {
            return Ok(d.clone());
        }
        // At the control rate, by the same band-limited resampling a master applies
        // to the record it plays, so the exact future is the POI it will measure.
        let d = HeartData::shared_at_rate(&self.settings.data_file, 1.0 / self.h)
            .map_err(|e| e.to_string())?;
        self.data = Some(d.clone());
        Ok(d)
    }

    /// One control step at time t with the measured POI (mm, NaN for a dropout) and the
    /// joint angles and velocities; sets `tau` and the diagnostics.
    pub fn step(&mut self, t: f64, poi: [f64; 3], q: [f64; 3], qd: [f64; 3]) -> Result<(), String> {
        self.step_with(t, poi, &[], q, qd)
    }

    /// [`Controller::step`] with the record's further channels at the same instant
    /// (the first `aux_channels` of them are used; NaN where missing).
    pub fn step_with(
        &mut self,
        t: f64,
        poi: [f64; 3],
        aux: &[f64],
        q: [f64; 3],
        qd: [f64; 3],
    ) -> Result<(), String> {
        // A sample with any component missing is a dropout as a whole.
        let have = poi.iter().all(|v| v.is_finite());
        let poi = if have { poi } else { [f64::NAN; 3] };
        let n = self.settings.aux_channels.min(aux.len());
        self.predictor.observe_with(t, poi, &aux[..n]);
        let qv = Vector3::from(q);
        let qdv = Vector3::from(qd);
        let l = &self.nominal.inertial;
        let tip = kinematics::forward(l.l1, l.l2, &qv);
        let vel = kinematics::jacobian(l.l1, l.l2, &qv) * qdv;
        self.tip = [tip[0] * 1e3, tip[1] * 1e3, tip[2] * 1e3];
        let base = self.settings.base;
        if have {
            self.last_poi = Some(poi);
        }
        // With nothing measured yet the arm holds where it is (its tip in the data frame),
        // never the data frame's origin.
        let held = self
            .last_poi
            .unwrap_or([0, 1, 2].map(|a| self.tip[a] + base[a]));
        match self.reference {
            Reference::Exact => {
                let d = self.load_data()?;
                let mut last = held;
                let (end, fade) = (self.settings.at_end, self.settings.crossfade);
                for (h, l) in self.horizon.iter_mut().zip(&self.leads) {
                    let v = d.at_extended(t + l, end, fade).unwrap_or(last);
                    // Through a dropout in the record, hold the last good point.
                    *h = if v.iter().all(|x| x.is_finite()) {
                        v
                    } else {
                        last
                    };
                    last = *h;
                }
            }
            Reference::None => {
                self.horizon.iter_mut().for_each(|h| *h = held);
            }
            Reference::Predicted(_) => {
                self.in_fallback = self.predictor.skill().is_some_and(|s| s.fallback);
                let target = if self.in_fallback { 0.0 } else { 1.0 };
                let rate = self.h / SWITCH_S;
                self.follow += (target - self.follow).clamp(-rate, rate);
                if self.follow <= 0.0 || !self.predictor.horizon_at(&self.leads, &mut self.horizon)
                {
                    self.horizon.iter_mut().for_each(|h| *h = held);
                } else if self.follow < 1.0 {
                    let w = self.follow;
                    for h in self.horizon.iter_mut() {
                        *h = [0, 1, 2].map(|a| w * h[a] + (1.0 - w) * held[a]);
                    }
                }
            }
        }
        self.poi_pred = self.horizon[0];
        for (ax, r) in self.refs.iter_mut().enumerate() {
            for (rk, h) in r.iter_mut().zip(&self.horizon) {
                *rk = (h[ax] - base[ax]) * 1e-3;
            }
        }
        // Where the moves in flight take the arm before this step's command acts.
        let delay_steps = (self.settings.latency / self.h).round() as usize;
        let (mut p, mut v) = (tip, vel);
        for a in &self.inflight {
            let a = Vector3::from(*a);
            p += v * self.h + a * (0.5 * self.h * self.h);
            v += a * self.h;
        }
        let Some(map) = torque_map(&self.nominal, &qv, &qdv) else {
            // Singular pose: hold against gravity only.
            if delay_steps > 0 {
                self.inflight.push_back([0.0; 3]);
                while self.inflight.len() > delay_steps {
                    self.inflight.pop_front();
                }
            }
            self.hold(q);
            self.status = 3;
            return Ok(());
        };
        let l = &self.nominal.inertial;
        let frame = kinematics::jacobian(l.l1, l.l2, &qv)
            .try_inverse()
            .map(|j_inv| JointFrame { q: qv, tip, j_inv });
        let out = self.mpc.solve_at(&p, &v, &self.refs, &map, frame.as_ref());
        if delay_steps > 0 {
            self.inflight
                .push_back([out.acc[0], out.acc[1], out.acc[2]]);
            while self.inflight.len() > delay_steps {
                self.inflight.pop_front();
            }
        }
        let tau = map.torque(&out.acc);
        let m = self.settings.mpc.tau_max;
        self.tau = [0, 1, 2].map(|j| tau[j].clamp(-m[j], m[j]));
        self.plan[0] = self.tau;
        for (p, a) in self.plan.iter_mut().zip(self.mpc.moves()).skip(1) {
            let t = map.torque(&Vector3::from(*a));
            *p = [0, 1, 2].map(|j| t[j].clamp(-m[j], m[j]));
        }
        self.status = out.status.code();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn controller(reference: &str, tau_max: f64) -> Controller {
        let mut s = ControllerSettings {
            reference: reference.into(),
            base: [1.0, -2.0, 3.0],
            ..ControllerSettings::default()
        };
        s.mpc.tau_max = [tau_max; 3];
        Controller::new(s, 2000.0).unwrap()
    }

    #[test]
    fn before_any_measurement_the_reference_holds_the_tip() {
        // A record that starts with a dropout: nothing measured yet, so the arm must
        // hold where it is, not go to the data frame's origin.
        for reference in ["rls-correlated", "none"] {
            let mut c = controller(reference, 0.32);
            let q = [0.2, 0.3, 0.1];
            for k in 0..40 {
                c.step(k as f64 * 5e-4, [f64::NAN, 1.0, 2.0], q, [0.0; 3])
                    .unwrap();
                for (a, p) in c.poi_pred.iter().enumerate() {
                    let held = c.tip[a] + c.settings.base[a];
                    assert!((p - held).abs() < 1e-12, "{reference}: {:?}", c.poi_pred);
                }
            }
            // Once measured, the measurement is what it holds through the next dropout.
            c.step(0.02, [4.0, 5.0, 6.0], q, [0.0; 3]).unwrap();
            c.step(0.0205, [f64::NAN; 3], q, [0.0; 3]).unwrap();
            if reference == "none" {
                assert_eq!(c.poi_pred, [4.0, 5.0, 6.0]);
            }
        }
    }

    #[test]
    fn at_a_singular_pose_the_hold_stays_within_the_torque_limits() {
        // q2 - q3 = pi/2: the parallelogram's singularity, no torque map.
        let mut c = controller("none", 0.01);
        let q = [0.0, 1.0, 1.0 - std::f64::consts::FRAC_PI_2];
        c.step(0.0, [0.0; 3], q, [0.0; 3]).unwrap();
        assert_eq!(c.status, 3);
        let g = plant::dynamics::gravity(&c.nominal.inertial, c.nominal.gravity, &Vector3::from(q));
        assert!(g.amax() > 0.01, "gravity here must exceed the limit: {g}");
        for j in 0..3 {
            assert!(c.tau[j].abs() <= 0.01, "tau = {:?}", c.tau);
            assert!(c.plan.iter().all(|p| p[j].abs() <= 0.01));
        }
    }

    /// When the fallback engages the reference moves from the prediction to the held
    /// measurement at a constant rate over SWITCH_S (0.1 s: 200 steps at 2 kHz), and
    /// back the same way when it ends: no step in the reference.
    #[test]
    fn the_fallback_blends_over_a_tenth_of_a_second() {
        use crate::heart::generate::{generate, HeartParams};
        let rec = generate(&HeartParams {
            duration: 20.0,
            seed: 2,
            ..HeartParams::default()
        })
        .unwrap();
        // NLMS with its normalized step at 1 overshoots every update: it loses lock.
        let mut s = ControllerSettings {
            reference: "nlms".into(),
            nlms_step: 1.0,
            ..ControllerSettings::default()
        };
        s.mpc.tau_max = [0.32; 3];
        let mut c = Controller::new(s, 2000.0).unwrap();
        let q = [0.0; 3];
        let mut follows = Vec::new();
        for (k, p) in rec.data.p.iter().enumerate() {
            c.step(k as f64 * 5e-4, *p, q, [0.0; 3]).unwrap();
            follows.push((c.in_fallback, c.follow));
        }
        let start = follows
            .iter()
            .position(|f| f.0)
            .expect("the fallback engaged");
        let per_step = 5e-4 / SWITCH_S;
        for (i, (_, w)) in follows[start..start + 200].iter().enumerate() {
            let want = (1.0 - per_step * (i + 1) as f64).max(0.0);
            assert!(
                (w - want).abs() < 1e-9,
                "step {i} after engaging: {w} (want {want})"
            );
        }
        assert!(follows[start + 199].1 <= 1e-9 && follows[start + 198].1 > 0.0);
    }
}
