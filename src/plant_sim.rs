//! `armc plant-sim`: the plant FMU under a Rust co-simulation master (the `fmi` crate),
//! beside the same robot stepped directly as a library, both driven by one joint-space
//! PD + gravity-compensation controller that follows a sinusoidal joint reference.
//! It shows the FMU works in closed loop, that FMI adds nothing to the numbers (the two
//! runs agree bit for bit), and how fast each runs.

use anyhow::{anyhow, Context as _, Result};
use fmi::fmi2::import::Fmi2Import;
use fmi::fmi2::instance::{CoSimulation, Common, InstanceCS};
use fmi::traits::FmiImport;
use nalgebra::Vector3;
use plant::{Phantom, PhantomParams};
use std::io::Write;
use std::path::Path;
use std::time::Instant;

/// The demo controller and reference. Gains in N m/rad and N m s/rad.
#[derive(Debug, Clone, Copy)]
pub struct Scenario {
    pub duration: f64,
    pub step: f64,
    pub kp: [f64; 3],
    pub kd: [f64; 3],
    /// Reference q_ref = centre + amplitude sin(2 pi f t), rad and Hz.
    pub centre: [f64; 3],
    pub amplitude: [f64; 3],
    pub frequency: [f64; 3],
}

impl Default for Scenario {
    fn default() -> Self {
        Scenario {
            duration: 60.0,
            step: 0.0005,
            kp: [3.0; 3],
            kd: [0.1; 3],
            centre: [0.0, 0.0, 0.0],
            amplitude: [0.15, 0.1, 0.1],
            frequency: [0.5, 0.7, 0.9],
        }
    }
}

impl Scenario {
    fn reference(&self, t: f64) -> Vector3<f64> {
        Vector3::from_fn(|i, _| {
            self.centre[i]
                + self.amplitude[i] * (2.0 * std::f64::consts::PI * self.frequency[i] * t).sin()
        })
    }

    /// Joint torque from the measured (encoder) angles and velocities.
    fn control(
        &self,
        nominal: &PhantomParams,
        t: f64,
        q: &Vector3<f64>,
        qd: &Vector3<f64>,
    ) -> Vector3<f64> {
        let e = self.reference(t) - q;
        let g = plant::dynamics::gravity(&nominal.inertial, nominal.gravity, q);
        Vector3::from_fn(|i, _| g[i] + self.kp[i] * e[i] - self.kd[i] * qd[i])
    }
}

/// A plant the demo can drive: the FMU or the library.
pub trait Plant {
    /// (encoder angles, velocities, tip in mm).
    fn read(&mut self) -> Result<(Vector3<f64>, Vector3<f64>, Vector3<f64>)>;
    fn step(&mut self, tau: &Vector3<f64>, t: f64, h: f64) -> Result<()>;
}

/// The robot stepped directly, as the FMU does internally.
pub struct Direct(pub Phantom);

impl Plant for Direct {
    fn read(&mut self) -> Result<(Vector3<f64>, Vector3<f64>, Vector3<f64>)> {
        Ok((self.0.encoder_angles(), self.0.state.qd, self.0.tip() * 1e3))
    }
    fn step(&mut self, tau: &Vector3<f64>, _t: f64, h: f64) -> Result<()> {
        self.0.step(h, tau);
        Ok(())
    }
}

/// The plant FMU loaded with the `fmi` crate.
pub struct Fmu {
    pub inst: InstanceCS,
    /// Value references of tau[1..3], and of q_enc, qd, p_ee (what the master reads),
    /// looked up by name in the FMU's model description.
    pub tau_vr: [u32; 3],
    pub read_vr: [u32; 9],
    // Keeps the unpacked FMU alive as long as the instance.
    _import: Box<Fmi2Import>,
}

pub use crate::loader::value_reference;

impl Fmu {
    /// Load, instantiate and initialize the plant FMU at `path`.
    pub fn load(path: &Path, start_time: f64) -> Result<Self> {
        let crate::loader::Loaded {
            mut inst,
            _import: import,
        } = crate::loader::load_with(path, "plant", true)?;
        let md = import.model_description();
        let vrs = |base: &str| -> Result<Vec<u32>> {
            (1..=3)
                .map(|i| value_reference(md, &format!("{base}[{i}]")))
                .collect()
        };
        let tau = vrs("tau")?;
        let read: Vec<u32> = [vrs("q_enc")?, vrs("qd")?, vrs("p_ee")?].concat();
        Common::setup_experiment(&mut inst, None, start_time, None)
            .map_err(|e| anyhow!("fmi2SetupExperiment: {e}"))?;
        Common::enter_initialization_mode(&mut inst)
            .map_err(|e| anyhow!("fmi2EnterInitializationMode: {e}"))?;
        Common::exit_initialization_mode(&mut inst)
            .map_err(|e| anyhow!("fmi2ExitInitializationMode: {e}"))?;
        Ok(Fmu {
            inst,
            tau_vr: [tau[0], tau[1], tau[2]],
            read_vr: read.try_into().expect("nine value references"),
            _import: import,
        })
    }
}

impl Plant for Fmu {
    fn read(&mut self) -> Result<(Vector3<f64>, Vector3<f64>, Vector3<f64>)> {
        let mut v = [0.0; 9];
        self.inst
            .get_real(&self.read_vr, &mut v)
            .map_err(|e| anyhow!("fmi2GetReal: {e}"))?;
        Ok((
            Vector3::new(v[0], v[1], v[2]),
            Vector3::new(v[3], v[4], v[5]),
            Vector3::new(v[6], v[7], v[8]),
        ))
    }
    fn step(&mut self, tau: &Vector3<f64>, t: f64, h: f64) -> Result<()> {
        self.inst
            .set_real(&self.tau_vr, tau.as_slice())
            .map_err(|e| anyhow!("fmi2SetReal: {e}"))?;
        self.inst
            .do_step(t, h, true)
            .map_err(|e| anyhow!("fmi2DoStep at t = {t}: {e}"))?;
        Ok(())
    }
}

/// What one run gives.
#[derive(Debug, Clone)]
pub struct Run {
    pub steps: usize,
    pub wall_seconds: f64,
    pub rms_joint_error: f64,
    pub max_torque: f64,
    /// Every sample (t, q_enc, tau, tip mm) for the CSV and for comparing runs.
    pub trace: Vec<[f64; 10]>,
}

impl Run {
    pub fn realtime_factor(&self, step: f64) -> f64 {
        self.steps as f64 * step / self.wall_seconds
    }
}

/// Drive `plant` through the scenario (master: read outputs, compute, set, doStep).
pub fn run(plant: &mut dyn Plant, s: &Scenario, keep_trace: bool) -> Result<Run> {
    let nominal = PhantomParams::DEFAULT;
    let steps = (s.duration / s.step).round() as usize;
    let mut trace = Vec::with_capacity(if keep_trace { steps } else { 0 });
    let mut sq = 0.0;
    let mut max_torque: f64 = 0.0;
    let start = Instant::now();
    for k in 0..steps {
        let t = k as f64 * s.step;
        let (q, qd, tip) = plant.read()?;
        let tau = s.control(&nominal, t, &q, &qd);
        sq += (s.reference(t) - q).norm_squared();
        max_torque = max_torque.max(tau.amax());
        if keep_trace {
            trace.push([
                t, q[0], q[1], q[2], tau[0], tau[1], tau[2], tip[0], tip[1], tip[2],
            ]);
        }
        plant.step(&tau, t, s.step)?;
    }
    Ok(Run {
        steps,
        wall_seconds: start.elapsed().as_secs_f64(),
        rms_joint_error: (sq / steps as f64).sqrt(),
        max_torque,
        trace,
    })
}

/// Write a run's trace as CSV.
pub fn write_csv(path: &Path, run: &Run) -> Result<()> {
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?,
    );
    writeln!(f, "t,q1,q2,q3,tau1,tau2,tau3,x_mm,y_mm,z_mm")?;
    for r in &run.trace {
        let line: Vec<String> = r.iter().map(|v| format!("{v}")).collect();
        writeln!(f, "{}", line.join(","))?;
    }
    Ok(())
}

/// A fresh library robot with the FMU's default parameters and start values.
pub fn direct_default() -> Direct {
    Direct(Phantom::new(
        PhantomParams::DEFAULT,
        Vector3::zeros(),
        Vector3::zeros(),
    ))
}
