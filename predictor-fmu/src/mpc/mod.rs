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
            Constraints::First => {
                let a_u = first(&w.a);
                let (acc, status) = match project(map, &a_u, &self.s.tau_max) {
                    Some(acc) => (acc, MpcStatus::Constrained),
                    None => (scale_into(map, &a_u, &self.s.tau_max), MpcStatus::Fallback),
                };
                (0..3).for_each(|i| w.a[i][0] = acc[i]);
                status
            }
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
                    let a_u = first(&w.a);
                    let acc = project(map, &a_u, &self.s.tau_max)
                        .unwrap_or_else(|| scale_into(map, &a_u, &self.s.tau_max));
                    (0..3).for_each(|i| w.a[i][0] = acc[i]);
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

#[cfg(test)]
mod tests {
    use super::project::torque_limits;
    use super::*;
    use clarabel::algebra::CscMatrix;
    use clarabel::solver::{
        DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
    };
    use nalgebra::Matrix3;

    /// The QP with the torque limits on the first move only, by Clarabel: the reference
    /// the fast path and the projection are held to.
    fn first_move_qp(mpc: &Mpc, f: &[DVector<f64>; 3], map: &TorqueMap) -> Option<Vector3<f64>> {
        let n = mpc.s.steps;
        let nv = 3 * n;
        let mut p = DMatrix::<f64>::zeros(nv, nv);
        for ax in 0..3 {
            p.view_mut((ax * n, ax * n), (n, n)).copy_from(&mpc.h);
        }
        let scale = 1.0 / mpc.h.amax();
        p *= scale;
        let q: Vec<f64> = (0..3)
            .flat_map(|ax| f[ax].iter().map(|v| v * scale).collect::<Vec<_>>())
            .collect();
        let (a, b) = torque_limits(map, &mpc.s.tau_max, 1, nv, |k, ax| ax * n + k);
        let pc = CscMatrix::from(p.row_iter()).to_triu();
        let ac = CscMatrix::from(a.row_iter());
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .build()
            .ok()?;
        let mut solver =
            DefaultSolver::new(&pc, &q, &ac, &b, &[NonnegativeConeT(6)], settings).ok()?;
        solver.solve();
        match solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {
                let x = &solver.solution.x;
                Some(Vector3::new(x[0], x[n], x[2 * n]))
            }
            _ => None,
        }
    }

    /// A torque map of a unit-mass point robot with no bias: tau = a.
    fn unit_map() -> TorqueMap {
        TorqueMap {
            a: Matrix3::identity(),
            b: Vector3::zeros(),
        }
    }

    fn reference(f: impl Fn(usize, f64) -> f64, s: &MpcSettings, t0: f64) -> [Vec<f64>; 3] {
        [0, 1, 2].map(|ax| (1..=s.steps).map(|k| f(ax, t0 + s.lead(k))).collect())
    }

    /// Tight limits (0.5 N m) and a torque map that couples the axes.
    fn tight() -> (MpcSettings, Mpc, TorqueMap) {
        let s = MpcSettings {
            tau_max: [0.5, 0.5, 0.5],
            ..MpcSettings::default()
        };
        let map = TorqueMap {
            a: Matrix3::new(1.0, 0.3, 0.0, 0.2, 1.0, 0.1, 0.0, 0.4, 1.0),
            b: Vector3::new(0.1, -0.2, 0.0),
        };
        (s, Mpc::new(s).unwrap(), map)
    }

    /// Run the MPC on ideal double integrators; the tracking RMS over the last half.
    fn track(
        s: MpcSettings,
        f: &dyn Fn(usize, f64) -> f64,
        seconds: f64,
        map: &TorqueMap,
    ) -> (f64, usize) {
        let mut mpc = Mpc::new(s).unwrap();
        let h = 0.0005;
        let (mut p, mut v) = (Vector3::zeros(), Vector3::zeros());
        let mut sq = 0.0;
        let mut count = 0;
        let mut constrained = 0;
        let n = (seconds / h) as usize;
        for i in 0..n {
            let t = i as f64 * h;
            let out = mpc.solve(&p, &v, &reference(f, &s, t), map);
            if out.status != MpcStatus::Unconstrained {
                constrained += 1;
            }
            // With tau = A a + b the robot realizes the commanded a (if it fits).
            p += v * h + out.acc * (0.5 * h * h);
            v += out.acc * h;
            if i > n / 2 {
                sq += (0..3).map(|ax| (p[ax] - f(ax, t + h)).powi(2)).sum::<f64>();
                count += 1;
            }
        }
        ((sq / count as f64).sqrt(), constrained)
    }

    #[test]
    fn tracks_a_heart_like_reference_closely() {
        // 5 mm at 2 Hz plus a harmonic: the MPC sees the future, so the lag is small.
        let f = |ax: usize, t: f64| {
            0.005 * (2.0 * std::f64::consts::PI * 2.0 * t + ax as f64).sin()
                + 0.002 * (2.0 * std::f64::consts::PI * 6.0 * t).cos()
        };
        // A stiff tuning (effort 1e-11, about 90 Hz) follows to within 10 um.
        let stiff = MpcSettings {
            tau_max: [1e9; 3],
            effort: 1e-11,
            ..MpcSettings::default()
        };
        let (rms, constrained) = track(stiff, &f, 2.0, &unit_map());
        assert!(rms < 1e-5, "RMS tracking error {rms} m");
        assert_eq!(constrained, 0);
        // The default (about 11 Hz, calibrated to the paper's Table I) trades error for
        // effort: measured 0.37 mm on this 5 mm, 2 Hz + 6 Hz reference.
        let soft = MpcSettings {
            tau_max: [1e9; 3],
            ..MpcSettings::default()
        };
        let (rms_soft, _) = track(soft, &f, 2.0, &unit_map());
        assert!(rms < rms_soft && rms_soft < 5e-4, "{rms} {rms_soft}");
    }

    #[test]
    fn the_fast_path_is_the_qp_optimum_when_no_limit_is_active() {
        let s = MpcSettings {
            tau_max: [1e3; 3],
            ..MpcSettings::default()
        };
        let mut mpc = Mpc::new(s).unwrap();
        let r = reference(|ax, t: f64| 0.001 * (t * 10.0 + ax as f64).sin(), &s, 0.0);
        let p = Vector3::new(0.0005, -0.0002, 0.0);
        let v = Vector3::new(0.01, 0.0, -0.02);
        let map = unit_map();
        let out = mpc.solve(&p, &v, &r, &map);
        assert_eq!(out.status, MpcStatus::Unconstrained);
        mpc.reset();
        let f = [0, 1, 2].map(|i| mpc.gradient(p[i], v[i], &r[i], 0.0));
        let qp = first_move_qp(&mpc, &f, &map).expect("solved");
        assert!(
            (qp - out.acc).norm() < 1e-6 * (1.0 + out.acc.norm()),
            "{qp} vs {}",
            out.acc
        );
    }

    #[test]
    fn active_limits_are_respected_and_the_qp_beats_scaling() {
        // A far reference with tight, coupled torque limits.
        let (s, mut mpc, map) = tight();
        let r = reference(|ax, _| 0.01 * (ax as f64 + 1.0), &s, 0.0);
        let (p, v) = (Vector3::zeros(), Vector3::zeros());
        let f = [0, 1, 2].map(|i| mpc.gradient(p[i], v[i], &r[i], 0.0));
        let out = mpc.solve(&p, &v, &r, &map);
        assert_eq!(out.status, MpcStatus::Constrained);
        let tau = map.torque(&out.acc);
        for j in 0..3 {
            assert!(tau[j].abs() <= 0.5 + 1e-6, "tau = {tau}");
        }
        // The QP's first move is at least as good as the unconstrained one scaled into
        // the limits (with the later moves free): compare the optimal costs.
        let cost_with_first = |a0: Vector3<f64>| {
            // Best later moves given a0: minimize over a[1..] in closed form per axis.
            let n = s.steps;
            let mut total = 0.0;
            for ax in 0..3 {
                let h = &mpc.h;
                let h11 = h.view((1, 1), (n - 1, n - 1)).clone_owned();
                let h10 = h.view((1, 0), (n - 1, 1)).clone_owned();
                let rhs = -(h10 * a0[ax]) - f[ax].rows(1, n - 1);
                let rest = h11.cholesky().unwrap().solve(&rhs);
                let mut a = DVector::zeros(n);
                a[0] = a0[ax];
                a.rows_mut(1, n - 1).copy_from(&rest);
                total += 0.5 * a.dot(&(h * &a)) + f[ax].dot(&a);
            }
            total
        };
        let unconstrained = Vector3::from_fn(|i, _| -(&mpc.h_inv * &f[i])[0]);
        let scaled = scale_into(&map, &unconstrained, &s.tau_max);
        assert!(cost_with_first(out.acc) <= cost_with_first(scaled) + 1e-12);
    }

    #[test]
    fn reliability_weights_fall_with_lead_and_uniform_is_the_limit() {
        let s = MpcSettings {
            weights: Weights::Reliability {
                sigma0: 1e-4,
                slope: 0.01,
            },
            ..MpcSettings::default()
        };
        let m = Mpc::new(s).unwrap();
        assert!(m.w.iter().zip(m.w.iter().skip(1)).all(|(a, b)| b < a));
        let flat = Mpc::new(MpcSettings {
            weights: Weights::Reliability {
                sigma0: 1e-4,
                slope: 0.0,
            },
            ..MpcSettings::default()
        })
        .unwrap();
        assert!(flat.w.iter().all(|w| (*w - 1.0).abs() < 1e-15));
    }

    #[test]
    fn bad_settings_are_refused() {
        assert!(Mpc::new(MpcSettings {
            steps: 0,
            ..Default::default()
        })
        .is_err());
        assert!(Mpc::new(MpcSettings {
            dt: 1.0,
            ..Default::default()
        })
        .is_err());
        assert!(Mpc::new(MpcSettings {
            tau_max: [0.0; 3],
            ..Default::default()
        })
        .is_err());
    }

    /// The projection as a Clarabel QP (what the closed form replaced), the reference.
    fn project_by_clarabel(
        map: &TorqueMap,
        a_u: &Vector3<f64>,
        tau_max: &[f64; 3],
    ) -> Option<Vector3<f64>> {
        let p = CscMatrix::new(3, 3, vec![0, 1, 2, 3], vec![0, 1, 2], vec![1.0, 1.0, 1.0]);
        let q = vec![-a_u[0], -a_u[1], -a_u[2]];
        let (a, b) = torque_limits(map, tau_max, 1, 3, |_, ax| ax);
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .tol_gap_abs(1e-12)
            .tol_gap_rel(1e-12)
            .tol_feas(1e-12)
            .build()
            .ok()?;
        let ac = CscMatrix::from(a.row_iter());
        let mut solver =
            DefaultSolver::new(&p, &q, &ac, &b, &[NonnegativeConeT(6)], settings).ok()?;
        solver.solve();
        let x = &solver.solution.x;
        Some(Vector3::new(x[0], x[1], x[2]))
    }

    #[test]
    fn the_closed_form_projection_is_the_qp_optimum() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
        let mut active = [0usize; 4];
        for _ in 0..2000 {
            let m =
                Matrix3::from_fn(|i, j| rng.random::<f64>() - 0.5 + if i == j { 1.0 } else { 0.0 });
            let map = TorqueMap {
                a: m,
                b: Vector3::from_fn(|_, _| 0.2 * (rng.random::<f64>() - 0.5)),
            };
            let tau_max = [0.3 + rng.random::<f64>(), 0.3 + rng.random::<f64>(), 0.5];
            let a_u = Vector3::from_fn(|_, _| 4.0 * (rng.random::<f64>() - 0.5));
            let tau_u = map.torque(&a_u);
            if (0..3).all(|j| tau_u[j].abs() <= tau_max[j]) {
                continue;
            }
            let x = project(&map, &a_u, &tau_max).expect("A is invertible");
            let tau = map.torque(&x);
            let on = (0..3)
                .filter(|&j| (tau[j].abs() - tau_max[j]).abs() < 1e-9)
                .count();
            active[on] += 1;
            for j in 0..3 {
                assert!(
                    tau[j].abs() <= tau_max[j] * (1.0 + 1e-9),
                    "{tau} {tau_max:?}"
                );
            }
            let r = project_by_clarabel(&map, &a_u, &tau_max).unwrap();
            // Clarabel is an interior-point method: optimal to about 1e-8; the closed
            // form is exact, so it is never further from a_u than Clarabel's answer.
            assert!((x - r).norm() < 1e-6 * (1.0 + r.norm()), "{x} vs {r}");
            assert!((x - a_u).norm() <= (r - a_u).norm() + 1e-9);
        }
        // Faces of every dimension were exercised: one, two and three active limits.
        assert!(
            active[1] > 50 && active[2] > 50 && active[3] > 5,
            "{active:?}"
        );
    }

    #[test]
    fn the_projection_equals_the_full_qp_with_the_first_move_constrained() {
        let (s, mut mpc, map) = tight();
        let r = reference(
            |ax, t: f64| 0.01 * (ax as f64 + 1.0) * (1.0 + 5.0 * t),
            &s,
            0.0,
        );
        let (p, v) = (
            Vector3::new(0.001, 0.0, -0.002),
            Vector3::new(0.0, 0.05, 0.0),
        );
        let f = [0, 1, 2].map(|i| mpc.gradient(p[i], v[i], &r[i], 0.0));
        let full = first_move_qp(&mpc, &f, &map).unwrap();
        let out = mpc.solve(&p, &v, &r, &map);
        assert_eq!(out.status, MpcStatus::Constrained);
        // The 60-variable QP is solved to about 1e-5 relative, the 3-variable one tighter.
        assert!(
            (out.acc - full).norm() < 1e-4 * full.norm(),
            "{} vs {full}",
            out.acc
        );
    }

    fn horizon(s: MpcSettings) -> MpcSettings {
        MpcSettings {
            constraints: Constraints::Horizon,
            ..s
        }
    }

    /// A frame of the PHANToM at `q` (nominal link lengths).
    fn frame(q: Vector3<f64>) -> JointFrame {
        let l = plant::params::Inertial::PHANTOM_1_5A;
        JointFrame {
            q,
            tip: plant::kinematics::forward(l.l1, l.l2, &q),
            j_inv: plant::kinematics::jacobian(l.l1, l.l2, &q)
                .try_inverse()
                .unwrap(),
        }
    }

    /// The joint path the last solve plans, linearized as the constraints are.
    fn planned_path(
        mpc: &Mpc,
        fr: &JointFrame,
        p: Vector3<f64>,
        v: Vector3<f64>,
    ) -> Vec<Vector3<f64>> {
        let dt = mpc.s.dt;
        let (mut p, mut v) = (p, v);
        mpc.moves()
            .iter()
            .map(|a| {
                let a = Vector3::from(*a);
                p += v * dt + a * (0.5 * dt * dt);
                v += a * dt;
                fr.q + fr.j_inv * (p - fr.tip)
            })
            .collect()
    }

    #[test]
    fn constraint_names_round_trip_and_others_are_refused() {
        for (c, name) in Constraints::ALL {
            assert_eq!(Constraints::parse(name), Ok(c));
            assert_eq!(c.name(), name);
        }
        assert!(Constraints::parse("all").is_err());
        assert!(Mpc::new(MpcSettings {
            joints: JointLimits {
                margin: 0.5,
                ..JointLimits::default()
            },
            ..Default::default()
        })
        .is_err());
    }

    #[test]
    fn over_the_horizon_with_no_limit_reached_the_answer_is_the_unconstrained_one() {
        let s = MpcSettings {
            tau_max: [1e3; 3],
            ..MpcSettings::default()
        };
        let r = reference(|ax, t: f64| 0.001 * (t * 10.0 + ax as f64).sin(), &s, 0.0);
        let (p, v) = (Vector3::new(0.0005, 0.0, 0.0), Vector3::zeros());
        let fr = frame(Vector3::new(0.1, 0.3, 0.2));
        let mut first = Mpc::new(s).unwrap();
        let mut over = Mpc::new(horizon(s)).unwrap();
        let a = first.solve(&p, &v, &r, &unit_map());
        let b = over.solve_at(
            &(p + fr.tip),
            &v,
            &shift(&r, &fr.tip),
            &unit_map(),
            Some(&fr),
        );
        assert_eq!(a.status, MpcStatus::Unconstrained);
        assert_eq!(b.status, MpcStatus::Unconstrained);
        assert!(
            (a.acc - b.acc).norm() < 1e-9 * a.acc.norm(),
            "{} vs {}",
            a.acc,
            b.acc
        );
    }

    /// `r` moved by `by` (the tip's position in the robot frame).
    fn shift(r: &[Vec<f64>; 3], by: &Vector3<f64>) -> [Vec<f64>; 3] {
        [0, 1, 2].map(|ax| r[ax].iter().map(|x| x + by[ax]).collect())
    }

    #[test]
    fn the_torque_limits_hold_at_every_move_and_equal_the_dense_qp() {
        // A far reference and tight, coupled limits: every move of the plan is limited.
        let (s, _, map) = tight();
        let mut mpc = Mpc::new(horizon(s)).unwrap();
        let r = reference(|ax, _| 0.01 * (ax as f64 + 1.0), &s, 0.0);
        let (p, v) = (Vector3::zeros(), Vector3::zeros());
        let out = mpc.solve(&p, &v, &r, &map);
        assert_eq!(out.status, MpcStatus::Constrained);
        for a in mpc.moves() {
            let tau = map.torque(&Vector3::from(*a));
            assert!((0..3).all(|j| tau[j].abs() <= 0.5 * (1.0 + 1e-6)), "{tau}");
        }
        // The same QP written densely (torque rows only) gives the same optimum: the same
        // cost to 1e-6 and the same first move (the last moves barely change the cost).
        let n = s.steps;
        let f = [0, 1, 2].map(|i| mpc.gradient(p[i], v[i], &r[i], 0.0));
        let dense = dense_torque_qp(&mpc, &f, &map).unwrap();
        let dense = [0, 1, 2].map(|ax| DVector::from_column_slice(&dense[ax * n..(ax + 1) * n]));
        let plan = [0, 1, 2].map(|ax| DVector::from_iterator(n, mpc.moves().iter().map(|a| a[ax])));
        let (c_plan, c_dense) = (mpc.cost(&plan, &f), mpc.cost(&dense, &f));
        assert!(
            (c_plan - c_dense).abs() <= 1e-6 * c_dense.abs(),
            "{c_plan} vs {c_dense}"
        );
        let d0 = Vector3::new(dense[0][0], dense[1][0], dense[2][0]);
        assert!(
            (out.acc - d0).norm() < 1e-4 * d0.norm(),
            "{} vs {d0}",
            out.acc
        );
        // And a second solve from another state reuses the set-up solver.
        let out2 = mpc.solve(&Vector3::new(0.002, 0.0, 0.0), &v, &r, &map);
        assert_eq!(out2.status, MpcStatus::Constrained);
    }

    /// Every move's torque limits as one dense Clarabel QP (the moves, axis-major).
    fn dense_torque_qp(mpc: &Mpc, f: &[DVector<f64>; 3], map: &TorqueMap) -> Option<Vec<f64>> {
        let n = mpc.s.steps;
        let nv = 3 * n;
        let mut p = DMatrix::<f64>::zeros(nv, nv);
        for ax in 0..3 {
            p.view_mut((ax * n, ax * n), (n, n)).copy_from(&mpc.h);
        }
        let scale = 1.0 / mpc.h.amax();
        p *= scale;
        let q: Vec<f64> = (0..3)
            .flat_map(|ax| f[ax].iter().map(|v| v * scale).collect::<Vec<_>>())
            .collect();
        let (a, b) = torque_limits(map, &mpc.s.tau_max, n, nv, |k, ax| ax * n + k);
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .build()
            .ok()?;
        let mut solver = DefaultSolver::new(
            &CscMatrix::from(p.row_iter()).to_triu(),
            &q,
            &CscMatrix::from(a.row_iter()),
            &b,
            &[NonnegativeConeT(6 * n)],
            settings,
        )
        .ok()?;
        solver.solve();
        Some(solver.solution.x.clone())
    }

    #[test]
    fn the_planned_joint_path_keeps_off_the_stops_where_the_first_move_alone_does_not() {
        // The arm near its q2 lower stop (-0.35 rad) and a reference beyond it: q2 falls
        // as the tip goes down (y), so a reference 3 cm lower pulls q2 past the stop.
        let s = MpcSettings::default();
        let q = Vector3::new(0.0, -0.25, 0.1);
        let fr = frame(q);
        let (p, v) = (fr.tip, Vector3::zeros());
        let r = [0, 1, 2].map(|ax| {
            (1..=s.steps)
                .map(|_| fr.tip[ax] - if ax == 1 { 0.03 } else { 0.0 })
                .collect::<Vec<_>>()
        });
        let map = TorqueMap {
            a: Matrix3::identity() * 0.01,
            b: Vector3::zeros(),
        };
        let lim = s.joints;
        let mut first = Mpc::new(s).unwrap();
        first.solve_at(&p, &v, &r, &map, Some(&fr));
        let worst = |path: &[Vector3<f64>]| path.iter().map(|q| q[1]).fold(f64::INFINITY, f64::min);
        let free = worst(&planned_path(&first, &fr, p, v));
        assert!(
            free < lim.q_min[1],
            "the unconstrained plan reaches q2 = {free}"
        );
        let mut over = Mpc::new(horizon(s)).unwrap();
        let out = over.solve_at(&p, &v, &r, &map, Some(&fr));
        assert_eq!(out.status, MpcStatus::Constrained);
        let path = planned_path(&over, &fr, p, v);
        let bound = lim.q_min[1] + lim.margin;
        assert!(
            worst(&path) >= bound - 1e-6,
            "q2 = {} against {bound}",
            worst(&path)
        );
        // It still goes as far towards the reference as the bound lets it.
        assert!(worst(&path) < bound + 1e-3, "q2 = {}", worst(&path));
    }

    #[test]
    fn past_the_margin_already_the_plan_leads_back_instead_of_failing() {
        // q2 inside the margin zone, moving towards the stop: no plan meets the bound at
        // the first lead, the slacks take it, and the plan turns back.
        let s = horizon(MpcSettings::default());
        let lim = s.joints;
        let q = Vector3::new(0.0, lim.q_min[1] + 0.2 * lim.margin, 0.1);
        let fr = frame(q);
        let v = Vector3::new(0.0, -0.1, 0.0);
        let r = [0, 1, 2].map(|ax| vec![fr.tip[ax]; s.steps]);
        let map = TorqueMap {
            a: Matrix3::identity() * 0.01,
            b: Vector3::zeros(),
        };
        let mut mpc = Mpc::new(s).unwrap();
        let out = mpc.solve_at(&fr.tip, &v, &r, &map, Some(&fr));
        assert_eq!(out.status, MpcStatus::Constrained);
        let path = planned_path(&mpc, &fr, fr.tip, v);
        // Never onto the stop, and back within a tenth of the margin by the end.
        let low = path.iter().map(|q| q[1]).fold(f64::INFINITY, f64::min);
        assert!(low > lim.q_min[1], "the plan reaches q2 = {low}");
        let last = path.last().unwrap()[1];
        let bound = lim.q_min[1] + lim.margin;
        assert!(
            last >= bound - 0.1 * lim.margin,
            "the plan ends at q2 = {last}"
        );
    }
}
