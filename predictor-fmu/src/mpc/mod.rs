//! Receding-horizon MPC of the tip on the computed-torque-linearized PHANToM.
//!
//! After computed torque ([`plant::control`]) each Cartesian axis is a double
//! integrator p'' = a. Over a horizon of `steps` intervals of `dt` with the
//! acceleration held in each, the predicted positions are p = Sx x0 + Su a; the cost
//!
//!   J = sum_k w_k (p_k - r_k)^2 + effort sum_k a_k^2 + smooth sum_k (a_k - a_(k-1))^2
//!
//! (r the predicted POI, w the tracking weights: uniform, or by how reliable each
//! predicted point is) is the same quadratic for the three axes, so its Hessian is
//! factored once. The joint torque limits, mapped through the model
//! (tau = A a + b, [`plant::control::TorqueMap`]), are linear constraints coupling the
//! axes. Each solve first takes the unconstrained optimum (a closed form); for this
//! convex QP, if it satisfies the constraints it *is* the constrained optimum.
//! Otherwise, with only the first move constrained (the default), the answer is the
//! projection of the unconstrained first move onto the torque box, solved exactly by
//! enumerating its active sets ([`project`]). With the constraints over the whole
//! horizon ([`Constraints::Horizon`]) the torque limits hold at every move and the
//! joint limits on the predicted joint path, one QP solved by Clarabel ([`horizon`]).
//! A solve allocates nothing once the controller runs. SI units inside.

mod horizon;
mod project;

use horizon::{HorizonQp, Problem, Shape};
use nalgebra::{DMatrix, DVector, Matrix3, Vector3};
use plant::control::TorqueMap;
use project::{project, scale_into};

/// How the tracking error is weighted over the horizon.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Weights {
    /// w_k = 1.
    Uniform,
    /// w_k = (sigma0 / (sigma0 + slope t_k))^2: the inverse variance of a prediction
    /// error that grows linearly with lead time t_k (the paper's Figure 6), normalized
    /// to 1 at t = 0. sigma0 in m, slope in m/s.
    Reliability { sigma0: f64, slope: f64 },
}

/// MPC settings. Defaults in [`MpcSettings::default`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MpcSettings {
    /// Prediction interval, s. Default 2.5 ms. Range [0.1 ms, 50 ms].
    pub dt: f64,
    /// Number of intervals. Default 20 (a 50 ms horizon). Range [1, 200].
    pub steps: usize,
    /// Weight on a^2 (s^4), relative to the squared tracking error in m. It sets the
    /// loop's bandwidth, roughly effort^(-1/4) rad/s: the default 4.5e-8 (about 70 rad/s,
    /// 11 Hz) is calibrated so that the exact-future reference gives the paper's
    /// simulated 0.283 mm on the default record (the paper gives no weights); 1e-11
    /// (about 90 Hz) is an ideal, stiff robot. Range [0, 1].
    pub effort: f64,
    /// Weight on (a_k - a_(k-1))^2. Default 1e-10.
    pub smooth: f64,
    pub weights: Weights,
    /// Joint torque limits, N m (the plant's continuous torques by default).
    pub tau_max: [f64; 3],
    /// Which moves the limits constrain. Default [`Constraints::First`].
    #[serde(default)]
    pub constraints: Constraints,
    /// The joint limits [`Constraints::Horizon`] keeps the predicted path inside.
    #[serde(default)]
    pub joints: JointLimits,
}

/// Which moves of the plan the limits constrain.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Constraints {
    /// The torque limits on the first move, the one commanded (the exact projection):
    /// fast, and what tracking needs where the arm is far from its stops.
    #[default]
    First,
    /// The torque limits on every move and the joint limits on the whole predicted
    /// joint path (Clarabel): the plan keeps the arm off its stops near the workspace's
    /// edge, where the first move alone would drive it into them.
    Horizon,
}

impl Constraints {
    /// Every choice with its parameter name, in order.
    pub const ALL: [(Constraints, &'static str); 2] = [
        (Constraints::First, "first"),
        (Constraints::Horizon, "horizon"),
    ];

    pub fn name(self) -> &'static str {
        Self::ALL
            .iter()
            .find(|(c, _)| *c == self)
            .map_or("first", |(_, n)| n)
    }

    pub fn parse(s: &str) -> Result<Self, String> {
        Self::ALL
            .iter()
            .find(|(_, n)| *n == s)
            .map(|(c, _)| *c)
            .ok_or_else(|| format!("mpc_constraints = {s:?}: expected first or horizon"))
    }
}

/// The joint limits the horizon constraints hold the predicted joint path to, rad: each
/// joint's own and the coupled q2 - q3 stop, less a margin.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct JointLimits {
    pub q_min: [f64; 3],
    pub q_max: [f64; 3],
    pub q23_min: f64,
    pub q23_max: f64,
    /// Distance kept from every stop, rad. Default 0.002 (about 0.4 mm at the tip). Range
    /// [0, 0.3].
    pub margin: f64,
}

impl JointLimits {
    pub const DEFAULT_MARGIN: f64 = 0.002;

    /// The limits of a plant's stops with `margin`.
    pub fn of(stops: &plant::params::Stops, margin: f64) -> Self {
        JointLimits {
            q_min: stops.q_min,
            q_max: stops.q_max,
            q23_min: stops.q23_min,
            q23_max: stops.q23_max,
            margin,
        }
    }

    /// Whether joint angles `q` keep the margin from every limit.
    pub fn keep(&self, q: &Vector3<f64>) -> bool {
        let m = self.margin;
        (0..3).all(|j| q[j] >= self.q_min[j] + m && q[j] <= self.q_max[j] - m)
            && q[1] - q[2] >= self.q23_min + m
            && q[1] - q[2] <= self.q23_max - m
    }
}

impl Default for JointLimits {
    fn default() -> Self {
        JointLimits::of(&plant::params::Stops::DEFAULT, Self::DEFAULT_MARGIN)
    }
}

/// Where the arm is, for the joint limits over the horizon: the joint angles (rad), the
/// tip they put it at (m) and the inverse Jacobian there (rad/m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointFrame {
    pub q: Vector3<f64>,
    pub tip: Vector3<f64>,
    pub j_inv: Matrix3<f64>,
}

impl Default for MpcSettings {
    fn default() -> Self {
        MpcSettings {
            dt: 0.0025,
            steps: 20,
            effort: 4.5e-8,
            smooth: 1e-10,
            weights: Weights::Uniform,
            tau_max: plant::PhantomParams::DEFAULT.tau_max,
            constraints: Constraints::First,
            joints: JointLimits::default(),
        }
    }
}

impl MpcSettings {
    pub fn validate(&self) -> Result<(), String> {
        if !(1e-4..=0.05).contains(&self.dt) {
            return Err(format!("dt = {} s must be in [1e-4, 0.05]", self.dt));
        }
        if !(1..=200).contains(&self.steps) {
            return Err(format!("steps = {} must be in [1, 200]", self.steps));
        }
        if self.effort < 0.0 || self.smooth < 0.0 || self.effort + self.smooth <= 0.0 {
            return Err("effort and smooth must be >= 0, not both 0".into());
        }
        if self.tau_max.iter().any(|t| t.is_nan() || *t <= 0.0) {
            return Err("tau_max must be > 0".into());
        }
        let m = self.joints.margin;
        if !(0.0..=0.3).contains(&m) {
            return Err(format!("joint_margin = {m} rad must be in [0, 0.3]"));
        }
        if let Weights::Reliability { sigma0, slope } = self.weights {
            if sigma0.is_nan() || sigma0 <= 0.0 || slope.is_nan() || slope < 0.0 {
                return Err("reliability weights need sigma0 > 0 and slope >= 0".into());
            }
        }
        Ok(())
    }

    /// Lead time of step k (1-based), s.
    pub fn lead(&self, k: usize) -> f64 {
        k as f64 * self.dt
    }
}

/// How a solve went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MpcStatus {
    /// The unconstrained optimum met the constraints.
    Unconstrained,
    /// The QP was solved with constraints active.
    Constrained,
    /// The QP solver failed; the first move alone is constrained (projected, or
    /// scaled into the limits if even that fails).
    Fallback,
}

impl MpcStatus {
    pub fn code(self) -> i32 {
        match self {
            MpcStatus::Unconstrained => 0,
            MpcStatus::Constrained => 1,
            MpcStatus::Fallback => 2,
        }
    }
}

/// The controller: matrices built once from the settings.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Mpc {
    s: MpcSettings,
    /// Position rows of the prediction: p = sx_p p0 + sx_v v0 + su a.
    sx_p: DVector<f64>,
    sx_v: DVector<f64>,
    su: DMatrix<f64>,
    w: DVector<f64>,
    h: DMatrix<f64>,
    h_inv: DMatrix<f64>,
    /// The unconstrained optimum in one product: a = G (Sx x0 - r) + g0 smooth a_last,
    /// G = -H^-1 Su^T W (row-major, steps x steps) and g0 the first column of H^-1.
    gain: Vec<f64>,
    g0: Vec<f64>,
    /// The last first move per axis, for the smoothing term.
    #[serde(with = "fmu_state::live")]
    last: Vector3<f64>,
    /// The last solve's whole move sequence per axis (the unconstrained optimum, its
    /// first move replaced by the one commanded): the plan a networked plant side
    /// follows while a newer one is on its way (Bemporad 1998).
    #[serde(default, with = "fmu_state::live")]
    moves: Vec<[f64; 3]>,
    /// Per-solve work space (gradients and moves per axis, steps long), made once.
    #[serde(skip)]
    work: Work,
    /// The horizon QP, set up at its first use ([`Constraints::Horizon`] only).
    #[serde(skip)]
    qp: QpCache,
}

/// The set-up horizon QP; a copy of a controller sets its own up again.
#[derive(Default)]
struct QpCache(Option<Box<HorizonQp>>);

impl Clone for QpCache {
    fn clone(&self) -> Self {
        QpCache(None)
    }
}

impl std::fmt::Debug for QpCache {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str(if self.0.is_some() {
            "QpCache(set up)"
        } else {
            "QpCache(none)"
        })
    }
}

/// The buffers of one solve, kept so a solve allocates nothing.
#[derive(Debug, Clone, Default)]
struct Work {
    f: [Vec<f64>; 3],
    a: [Vec<f64>; 3],
    free: Vec<f64>,
}

/// One solve's answer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MpcOutput {
    /// First move: the tip acceleration to command, m/s^2.
    pub acc: Vector3<f64>,
    pub status: MpcStatus,
}

impl Mpc {
    pub fn new(s: MpcSettings) -> Result<Self, String> {
        s.validate()?;
        let n = s.steps;
        let dt = s.dt;
        let mut sx_p = DVector::zeros(n);
        let mut sx_v = DVector::zeros(n);
        let mut su = DMatrix::zeros(n, n);
        for k in 0..n {
            let t = (k + 1) as f64 * dt;
            sx_p[k] = 1.0;
            sx_v[k] = t;
            // Move j (held over [j dt, (j+1) dt]) moves p at (k+1) dt by
            // dt^2/2 + dt ((k+1) dt - (j+1) dt).
            for j in 0..=k {
                su[(k, j)] = dt * dt / 2.0 + dt * ((k - j) as f64) * dt;
            }
        }
        let w = DVector::from_iterator(
            n,
            (1..=n).map(|k| match s.weights {
                Weights::Uniform => 1.0,
                Weights::Reliability { sigma0, slope } => {
                    (sigma0 / (sigma0 + slope * s.lead(k))).powi(2)
                }
            }),
        );
        let mut d = DMatrix::<f64>::identity(n, n);
        for k in 1..n {
            d[(k, k - 1)] = -1.0;
        }
        let h = su.transpose() * DMatrix::from_diagonal(&w) * &su
            + DMatrix::identity(n, n) * s.effort
            + d.transpose() * &d * s.smooth;
        let h_inv = h
            .clone()
            .cholesky()
            .ok_or("the MPC Hessian is not positive definite")?
            .inverse();
        let g = -(&h_inv * su.transpose() * DMatrix::from_diagonal(&w));
        let gain = (0..n)
            .flat_map(|r| (0..n).map(move |c| (r, c)))
            .map(|(r, c)| g[(r, c)])
            .collect();
        let g0 = h_inv.column(0).iter().copied().collect();
        Ok(Mpc {
            gain,
            g0,
            s,
            sx_p,
            sx_v,
            su,
            w,
            h,
            h_inv,
            last: Vector3::zeros(),
            moves: vec![[0.0; 3]; n],
            work: Work::default(),
            qp: QpCache::default(),
        })
    }

    pub fn settings(&self) -> &MpcSettings {
        &self.s
    }

    /// Forget the last move (after a reset).
    pub fn reset(&mut self) {
        self.last = Vector3::zeros();
    }

    /// The last solve's moves (tip accelerations, m/s^2), one per interval of `dt`.
    pub fn moves(&self) -> &[[f64; 3]] {
        &self.moves
    }

    /// Linear term of the cost for one axis, into `f` (steps long), `free` as work:
    /// f = Su^T W (Sx x0 - r), less the smoothing term of the last move.
    #[cfg(test)]
    fn gradient_into(
        &self,
        p0: f64,
        v0: f64,
        r: &[f64],
        last: f64,
        free: &mut [f64],
        f: &mut [f64],
    ) {
        let n = self.s.steps;
        for k in 0..n {
            free[k] = (self.sx_p[k] * p0 + self.sx_v[k] * v0 - r[k]) * self.w[k];
        }
        // Su is lower triangular: column j has rows j..n.
        for (j, fj) in f.iter_mut().enumerate().take(n) {
            *fj = (j..n).map(|k| self.su[(k, j)] * free[k]).sum();
        }
        f[0] -= self.s.smooth * last;
    }

    /// The gradient of one axis as a vector (for tests).
    #[cfg(test)]
    fn gradient(&self, p0: f64, v0: f64, r: &[f64], last: f64) -> DVector<f64> {
        let n = self.s.steps;
        let (mut free, mut f) = (vec![0.0; n], vec![0.0; n]);
        self.gradient_into(p0, v0, r, last, &mut free, &mut f);
        DVector::from_vec(f)
    }

    /// Cost of moves `a` (3 x steps, axis-major) given the gradients, up to a constant.
    pub fn cost(&self, a: &[DVector<f64>; 3], f: &[DVector<f64>; 3]) -> f64 {
        (0..3)
            .map(|i| 0.5 * a[i].dot(&(&self.h * &a[i])) + f[i].dot(&a[i]))
            .sum()
    }

    /// Solve for position `p` and velocity `v` of the tip (m, m/s), the reference
    /// `reference[axis][k]` at leads k = 1..=steps (m), and the torque map at this state.
    /// With [`Constraints::Horizon`] only the torque limits hold over the horizon; give
    /// the joints with [`Mpc::solve_at`].
    pub fn solve(
        &mut self,
        p: &Vector3<f64>,
        v: &Vector3<f64>,
        reference: &[Vec<f64>; 3],
        map: &TorqueMap,
    ) -> MpcOutput {
        self.solve_at(p, v, reference, map, None)
    }

    /// [`Mpc::solve`] with the arm's joints, so that [`Constraints::Horizon`] also keeps
    /// the predicted joint path inside [`MpcSettings::joints`].
    pub fn solve_at(
        &mut self,
        p: &Vector3<f64>,
        v: &Vector3<f64>,
        reference: &[Vec<f64>; 3],
        map: &TorqueMap,
        joints: Option<&JointFrame>,
    ) -> MpcOutput {
        let n = self.s.steps;
        let mut w = std::mem::take(&mut self.work);
        if w.free.len() != n {
            // Once per controller (or after its state was restored), never per step.
            w.free = vec![0.0; n];
            w.f = [vec![0.0; n], vec![0.0; n], vec![0.0; n]];
            w.a = [vec![0.0; n], vec![0.0; n], vec![0.0; n]];
        }
        for i in 0..3 {
            // a = -H^-1 f = G (Sx x0 - r) + g0 smooth a_last
            for (k, fk) in w.free.iter_mut().enumerate() {
                *fk = self.sx_p[k] * p[i] + self.sx_v[k] * v[i] - reference[i][k];
            }
            let s_last = self.s.smooth * self.last[i];
            for (r, ar) in w.a[i].iter_mut().enumerate() {
                let row = &self.gain[r * n..(r + 1) * n];
                *ar =
                    row.iter().zip(&w.free).map(|(g, x)| g * x).sum::<f64>() + self.g0[r] * s_last;
            }
        }
        let first = |a: &[Vec<f64>; 3]| Vector3::new(a[0][0], a[1][0], a[2][0]);
        let fits = |a: &[Vec<f64>; 3], k: usize| {
            let tau = map.torque(&Vector3::new(a[0][k], a[1][k], a[2][k]));
            (0..3).all(|j| tau[j].abs() <= self.s.tau_max[j])
        };
        let status = match self.s.constraints {
            Constraints::First if fits(&w.a, 0) => MpcStatus::Unconstrained,
            Constraints::First if constrain_first(map, &self.s.tau_max, &mut w.a) => {
                MpcStatus::Constrained
            }
            Constraints::First => MpcStatus::Fallback,
            Constraints::Horizon
                if (0..n).all(|k| fits(&w.a, k))
                    && joints.is_none_or(|fr| self.path_keeps(fr, p, v, &w.a)) =>
            {
                MpcStatus::Unconstrained
            }
            Constraints::Horizon => {
                let pr = Problem {
                    reference,
                    last: &self.last,
                    map,
                    tau_max: &self.s.tau_max,
                    p,
                    v,
                    joints,
                    limits: &self.s.joints,
                };
                if !self
                    .qp
                    .0
                    .as_ref()
                    .is_some_and(|q| q.serves(joints.is_some()))
                {
                    // Once per controller: the QP's structure and equilibration.
                    self.qp.0 = HorizonQp::new(
                        Shape::of(&self.s, self.w.as_slice(), joints.is_some()),
                        &pr,
                    )
                    .map(Box::new);
                }
                let solved = match self.qp.0.as_mut() {
                    Some(qp) => qp.solve(&pr, &mut w.a),
                    None => false,
                };
                if solved {
                    MpcStatus::Constrained
                } else {
                    constrain_first(map, &self.s.tau_max, &mut w.a);
                    MpcStatus::Fallback
                }
            }
        };
        let a = &w.a;
        let out = MpcOutput {
            acc: first(a),
            status,
        };
        self.last = out.acc;
        self.moves.resize(n, [0.0; 3]);
        for (k, m) in self.moves.iter_mut().enumerate() {
            *m = [a[0][k], a[1][k], a[2][k]];
        }
        self.work = w;
        out
    }

    /// Whether moves `a` from tip position `p` and velocity `v` keep the joint path,
    /// linearized at `fr`, inside the joint limits at every lead.
    fn path_keeps(
        &self,
        fr: &JointFrame,
        p: &Vector3<f64>,
        v: &Vector3<f64>,
        a: &[Vec<f64>; 3],
    ) -> bool {
        let dt = self.s.dt;
        let (mut p, mut v) = (*p, *v);
        (0..self.s.steps).all(|k| {
            let acc = Vector3::new(a[0][k], a[1][k], a[2][k]);
            p += v * dt + acc * (0.5 * dt * dt);
            v += acc * dt;
            self.s.joints.keep(&(fr.q + fr.j_inv * (p - fr.tip)))
        })
    }
}

/// Put the first move of `a` inside the torque limits: its projection onto the torque
/// box, or (A singular) the move scaled into the limits. Whether it was projected.
fn constrain_first(map: &TorqueMap, tau_max: &[f64; 3], a: &mut [Vec<f64>; 3]) -> bool {
    let a_u = Vector3::new(a[0][0], a[1][0], a[2][0]);
    let (acc, projected) = match project(map, &a_u, tau_max) {
        Some(acc) => (acc, true),
        None => (scale_into(map, &a_u, tau_max), false),
    };
    (0..3).for_each(|i| a[i][0] = acc[i]);
    projected
}

#[cfg(test)]
mod tests;
