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
//! enumerating its active sets ([`project`]); with every move constrained the QP goes
//! to Clarabel. A solve allocates nothing once the controller runs. SI units inside.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
};
use nalgebra::{DMatrix, DVector, Vector3};
use plant::control::TorqueMap;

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
    /// Constrain every move with the current torque map (true) or only the first.
    /// Default false: the map is exact only at the current state.
    pub constrain_all: bool,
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
            constrain_all: false,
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
    /// The QP solver failed; the unconstrained first move, scaled into the limits, is
    /// returned.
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
    pub fn solve(
        &mut self,
        p: &Vector3<f64>,
        v: &Vector3<f64>,
        reference: &[Vec<f64>; 3],
        map: &TorqueMap,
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
        let a = &w.a;
        let moves = if self.s.constrain_all { n } else { 1 };
        let feasible = (0..moves).all(|k| {
            let tau = map.torque(&Vector3::new(a[0][k], a[1][k], a[2][k]));
            (0..3).all(|j| tau[j].abs() <= self.s.tau_max[j])
        });
        let out = if feasible {
            MpcOutput {
                acc: Vector3::new(a[0][0], a[1][0], a[2][0]),
                status: MpcStatus::Unconstrained,
            }
        } else {
            let qp = if self.s.constrain_all {
                for i in 0..3 {
                    self.gradient_into(
                        p[i],
                        v[i],
                        &reference[i],
                        self.last[i],
                        &mut w.free,
                        &mut w.f[i],
                    );
                }
                let f = [0, 1, 2].map(|i| DVector::from_column_slice(&w.f[i]));
                self.solve_qp(&f, map, moves)
            } else {
                let first = Vector3::new(a[0][0], a[1][0], a[2][0]);
                project(map, &first, &self.s.tau_max)
            };
            match qp {
                Some(acc) => MpcOutput {
                    acc,
                    status: MpcStatus::Constrained,
                },
                None => MpcOutput {
                    acc: scale_into(
                        map,
                        &Vector3::new(a[0][0], a[1][0], a[2][0]),
                        &self.s.tau_max,
                    ),
                    status: MpcStatus::Fallback,
                },
            }
        };
        self.last = out.acc;
        self.moves.resize(n, [0.0; 3]);
        for (k, m) in self.moves.iter_mut().enumerate() {
            *m = [a[0][k], a[1][k], a[2][k]];
        }
        self.moves[0] = [out.acc[0], out.acc[1], out.acc[2]];
        self.work = w;
        out
    }

    /// The QP with the torque constraints on the first `moves` moves, by Clarabel.
    fn solve_qp(
        &self,
        f: &[DVector<f64>; 3],
        map: &TorqueMap,
        moves: usize,
    ) -> Option<Vector3<f64>> {
        let n = self.s.steps;
        let nv = 3 * n;
        // Variables ordered axis-major: x = [a_x(0..n), a_y(0..n), a_z(0..n)].
        let mut p = DMatrix::<f64>::zeros(nv, nv);
        for ax in 0..3 {
            p.view_mut((ax * n, ax * n), (n, n)).copy_from(&self.h);
        }
        // The cost is tiny in SI units (entries of H about dt^4); scale it to order 1 so
        // the solver's tolerances mean something. The minimizer does not change.
        let scale = 1.0 / self.h.amax();
        p *= scale;
        let q: Vec<f64> = (0..3)
            .flat_map(|ax| f[ax].iter().map(|v| v * scale).collect::<Vec<_>>())
            .collect();
        let (a, b) = torque_limits(map, &self.s.tau_max, moves, nv, |k, ax| ax * n + k);
        let pc = CscMatrix::from(p.row_iter()).to_triu();
        let ac = CscMatrix::from(a.row_iter());
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .max_iter(100)
            .build()
            .ok()?;
        let mut solver =
            DefaultSolver::new(&pc, &q, &ac, &b, &[NonnegativeConeT(6 * moves)], settings).ok()?;
        solver.solve();
        match solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {
                let x = &solver.solution.x;
                Some(Vector3::new(x[0], x[n], x[2 * n]))
            }
            _ => None,
        }
    }
}

/// The first move when only it is constrained. Eliminating the later moves (for a
/// given first move a0 the best ones are linear in a0) leaves, per axis,
/// h0/2 (a0 - a_u)^2 + const with h0 = H00 - H01 H11^-1 H10 the same on every axis and
/// a_u the unconstrained first move. So the answer is the Euclidean projection of a_u
/// onto {a : |A a + b| <= tau_max}. In torque coordinates (tau = A a + b) that is the
/// box |tau_j| <= tau_max_j under the metric G = (A A^T)^-1: a strictly convex QP in
/// three variables whose optimum lies on exactly one face of the box. Each of the 27
/// faces (every joint free, at its lower or at its upper limit) has a closed-form
/// minimizer; the feasible one of least cost is the optimum. Exact and deterministic,
/// no iterations, no allocation. None only when A is singular.
fn project(map: &TorqueMap, a_u: &Vector3<f64>, tau_max: &[f64; 3]) -> Option<Vector3<f64>> {
    let a_inv = map.a.try_inverse()?;
    let g = a_inv.transpose() * a_inv;
    let t_u = map.torque(a_u);
    let cost = |t: &Vector3<f64>| {
        let d = t - t_u;
        d.dot(&(g * d))
    };
    let mut best: Option<(f64, Vector3<f64>)> = None;
    for code in 0..27usize {
        // Per joint: 0 free, 1 at -tau_max, 2 at +tau_max.
        let side = [code % 3, code / 3 % 3, code / 9];
        let mut t = t_u;
        let free: Vec3Set = Vec3Set::from_fn(|j| side[j] == 0);
        for j in 0..3 {
            match side[j] {
                1 => t[j] = -tau_max[j],
                2 => t[j] = tau_max[j],
                _ => {}
            }
        }
        // Free joints: minimize (t - t_u)^T G (t - t_u) with the fixed ones fixed:
        // G_UU (t_U - t_u,U) = -G_UF (t_F - t_u,F).
        let d = t - t_u;
        let rhs = |i: usize| -> f64 {
            -(0..3)
                .filter(|&k| !free.has(k))
                .map(|k| g[(i, k)] * d[k])
                .sum::<f64>()
        };
        let u = free.members();
        match u.len() {
            0 => {}
            1 => t[u[0]] = t_u[u[0]] + rhs(u[0]) / g[(u[0], u[0])],
            2 => {
                let (i, k) = (u[0], u[1]);
                let m = nalgebra::Matrix2::new(g[(i, i)], g[(i, k)], g[(k, i)], g[(k, k)]);
                let x = m.try_inverse()? * nalgebra::Vector2::new(rhs(i), rhs(k));
                t[i] = t_u[i] + x[0];
                t[k] = t_u[k] + x[1];
            }
            _ => continue, // all free: the unconstrained optimum, infeasible here
        }
        let tol = 1e-12;
        if (0..3).any(|j| t[j].abs() > tau_max[j] * (1.0 + tol)) {
            continue;
        }
        let c = cost(&t);
        if best.is_none_or(|(bc, _)| c < bc) {
            best = Some((c, t));
        }
    }
    let (_, t) = best?;
    Some(a_inv * (t - map.b))
}

/// A subset of the three joints (the free ones of a face), without allocating.
#[derive(Clone, Copy)]
struct Vec3Set([bool; 3]);

impl Vec3Set {
    fn from_fn(f: impl Fn(usize) -> bool) -> Self {
        Vec3Set([f(0), f(1), f(2)])
    }
    fn has(&self, j: usize) -> bool {
        self.0[j]
    }
    /// The members in order (at most three), as a fixed-capacity list.
    fn members(&self) -> Members {
        let mut m = Members {
            idx: [0; 3],
            len: 0,
        };
        for j in 0..3 {
            if self.0[j] {
                m.idx[m.len] = j;
                m.len += 1;
            }
        }
        m
    }
}

struct Members {
    idx: [usize; 3],
    len: usize,
}

impl Members {
    fn len(&self) -> usize {
        self.len
    }
}

impl std::ops::Index<usize> for Members {
    type Output = usize;
    fn index(&self, i: usize) -> &usize {
        &self.idx[..self.len][i]
    }
}

/// The rows A a_k + b <= tau_max and -(A a_k + b) <= tau_max for moves k < `moves`,
/// as (matrix, right-hand side) over `vars` variables; `col(k, axis)` places a_k.
fn torque_limits(
    map: &TorqueMap,
    tau_max: &[f64; 3],
    moves: usize,
    vars: usize,
    col: impl Fn(usize, usize) -> usize,
) -> (DMatrix<f64>, Vec<f64>) {
    let mut a = DMatrix::<f64>::zeros(6 * moves, vars);
    let mut b = vec![0.0; 6 * moves];
    for k in 0..moves {
        for j in 0..3 {
            for ax in 0..3 {
                a[(6 * k + j, col(k, ax))] = map.a[(j, ax)];
                a[(6 * k + 3 + j, col(k, ax))] = -map.a[(j, ax)];
            }
            b[6 * k + j] = tau_max[j] - map.b[j];
            b[6 * k + 3 + j] = tau_max[j] + map.b[j];
        }
    }
    (a, b)
}

/// Scale `acc` towards the gravity-and-bias torque until the torque fits the limits.
fn scale_into(map: &TorqueMap, acc: &Vector3<f64>, tau_max: &[f64; 3]) -> Vector3<f64> {
    let mut lo: f64 = 0.0;
    let mut hi: f64 = 1.0;
    let fits = |s: f64| {
        let t = map.torque(&(acc * s));
        (0..3).all(|j| t[j].abs() <= tau_max[j])
    };
    if fits(1.0) {
        return *acc;
    }
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if fits(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    acc * lo
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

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
        let qp = mpc.solve_qp(&f, &map, 1).expect("solved");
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
        let full = mpc.solve_qp(&f, &map, 1).unwrap();
        let out = mpc.solve(&p, &v, &r, &map);
        assert_eq!(out.status, MpcStatus::Constrained);
        // The 60-variable QP is solved to about 1e-5 relative, the 3-variable one tighter.
        assert!(
            (out.acc - full).norm() < 1e-4 * full.norm(),
            "{} vs {full}",
            out.acc
        );
    }
}
