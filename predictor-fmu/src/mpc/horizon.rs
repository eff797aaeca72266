//! The MPC with its constraints over the whole horizon (`mpc_constraints = horizon`):
//! the torque limits at every move, and the joint limits (each joint's own and the
//! coupled q2 - q3 stop) on the predicted joint path, one QP solved by Clarabel.
//!
//! The QP is written in its sparse form: the moves a_k, the positions p_(k+1) and the
//! velocities v_(k+1) are all variables, tied by the double integrator's equations, so
//! each row touches one instant and the KKT system stays banded (a condensed QP in the
//! moves alone has joint rows as dense as the horizon and solved 10 times slower). The
//! cost is the condensed one's: sum w_k (p_k - r_k)^2 + effort a_k^2 + smooth
//! (a_k - a_(k-1))^2, halved, in mm^2.
//!
//! The joint path is the tip path through the Jacobian at this step:
//! q_k = q + J^-1 (p_k - tip), linear in the positions. Each of the eight joint bounds
//! (upper and lower of q1, q2, q3, q2 - q3), held at every fourth lead (10 ms apart
//! by default, the horizon's end among them), has one slack s >= 0 that relaxes it by
//! s (n - k) / n at lead k + 1 of n, a tolerance shrinking over the horizon, priced far
//! above any tracking gain: where the bounds can be met the slacks are 0 and the bounds
//! hold exactly (an exact penalty); where the arm already is past them, or moves too
//! fast to stop in time, the QP still has an answer, a path that comes back inside by
//! the horizon's end.
//!
//! The solver is set up once (sparsity pattern, equilibration, symbolic factorization)
//! and each solve only overwrites the numbers of A, b and q in place: no allocation
//! after setup. Clarabel is an interior-point method and takes no initial point, so
//! what carries over from one solve to the next is the setup, not the iterate.

use super::{JointFrame, JointLimits};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT,
    SolverStatus, ZeroConeT,
};
use nalgebra::{Matrix3, Matrix4x3, Vector3, Vector4};
use plant::control::TorqueMap;

/// The joint bounds hold at every JOINT_EVERY-th lead (10 ms apart at the default
/// 2.5 ms interval, the horizon's end among them): the path between is a smooth
/// double-integrator arc, and every lead would make the QP twice as slow to solve.
const JOINT_EVERY: usize = 4;

/// Rows per lead of the joint block: the upper bounds of q1, q2, q3, q2 - q3, then
/// their lower bounds; one slack each.
const JOINT_ROWS: usize = 8;

/// The cost's unit: mm^2 rather than m^2, so that its numbers are of order 1 and the
/// solver's tolerances mean something. The minimizer does not change.
const COST_SCALE: f64 = 1e6;
/// Price of a joint bound's slack, per rad, in the cost's units (m^2 of tracking error
/// summed over the horizon). A move of 1 rad takes the tip about 0.2 m, so no tracking
/// gain within the workspace is worth this: the bounds hold wherever they can.
const SLACK_LINEAR: f64 = 100.0;
/// A small quadratic price on the slacks keeps the QP strictly convex in them.
const SLACK_QUADRATIC: f64 = 1.0;

/// What one solve is given.
pub(super) struct Problem<'a> {
    /// The reference per axis at leads 1..=steps, m.
    pub reference: &'a [Vec<f64>; 3],
    /// The last commanded move per axis (the smoothing term's), m/s^2.
    pub last: &'a Vector3<f64>,
    pub map: &'a TorqueMap,
    pub tau_max: &'a [f64; 3],
    /// The tip's position and velocity the plan starts from, m, m/s.
    pub p: &'a Vector3<f64>,
    pub v: &'a Vector3<f64>,
    /// Where the joint path is linearized; None: the torque limits alone.
    pub joints: Option<&'a JointFrame>,
    pub limits: &'a JointLimits,
}

/// The MPC's numbers the QP is made of.
pub(super) struct Shape {
    pub steps: usize,
    pub dt: f64,
    pub effort: f64,
    pub smooth: f64,
    /// The tracking weight of each lead.
    pub w: Vec<f64>,
    /// Whether the QP has joint rows (a joint frame is given).
    pub joints: bool,
}

impl Shape {
    pub fn of(s: &super::MpcSettings, w: &[f64], joints: bool) -> Self {
        Shape {
            joints,
            steps: s.steps,
            dt: s.dt,
            effort: s.effort,
            smooth: s.smooth,
            w: w.to_vec(),
        }
    }

    fn vars(&self) -> usize {
        9 * self.steps + JOINT_ROWS
    }

    /// Move k (0-based) on `axis`, and the position and velocity at lead k + 1.
    fn a(k: usize, axis: usize) -> usize {
        9 * k + axis
    }
    fn p(k: usize, axis: usize) -> usize {
        9 * k + 3 + axis
    }
    fn v(k: usize, axis: usize) -> usize {
        9 * k + 6 + axis
    }
    fn slack(&self, c: usize) -> usize {
        9 * self.steps + c
    }

    /// Rows: the dynamics (6 per lead, equalities), then the torque limits (6 per
    /// move), the joint bounds (JOINT_ROWS per lead they hold at), the slacks' signs.
    fn equalities(&self) -> usize {
        6 * self.steps
    }
    fn torque_row(&self, k: usize) -> usize {
        6 * self.steps + 6 * k
    }
    /// The joint block's first row for lead k, if the bounds hold there (every
    /// JOINT_EVERY-th lead counted back from the horizon's end).
    fn joint_row(&self, k: usize) -> Option<usize> {
        let back = self.steps - 1 - k;
        (self.joints && back % JOINT_EVERY == 0)
            .then(|| 12 * self.steps + JOINT_ROWS * (back / JOINT_EVERY))
    }
    fn joint_leads(&self) -> usize {
        if self.joints {
            self.steps.div_ceil(JOINT_EVERY)
        } else {
            0
        }
    }
    fn sign_row(&self, c: usize) -> usize {
        12 * self.steps + JOINT_ROWS * self.joint_leads() + c
    }
    fn rows(&self) -> usize {
        self.sign_row(JOINT_ROWS)
    }

    /// Every entry of A, in a fixed order: `visit(row, column, value)`.
    fn entries(&self, pr: &Problem, mut visit: impl FnMut(usize, usize, f64)) {
        let (n, dt) = (self.steps, self.dt);
        let g = joint_rows(pr.joints);
        for k in 0..n {
            for ax in 0..3 {
                // p_(k+1) - p_k - dt v_k - dt^2/2 a_k = 0 (p_0, v_0 known: in b).
                let r = 6 * k + ax;
                visit(r, Self::p(k, ax), 1.0);
                visit(r, Self::a(k, ax), -0.5 * dt * dt);
                // v_(k+1) - v_k - dt a_k = 0.
                let rv = 6 * k + 3 + ax;
                visit(rv, Self::v(k, ax), 1.0);
                visit(rv, Self::a(k, ax), -dt);
                if k > 0 {
                    visit(r, Self::p(k - 1, ax), -1.0);
                    visit(r, Self::v(k - 1, ax), -dt);
                    visit(rv, Self::v(k - 1, ax), -1.0);
                }
            }
            let t = self.torque_row(k);
            for j in 0..3 {
                for ax in 0..3 {
                    visit(t + j, Self::a(k, ax), pr.map.a[(j, ax)]);
                    visit(t + 3 + j, Self::a(k, ax), -pr.map.a[(j, ax)]);
                }
            }
            let Some(jr) = self.joint_row(k) else {
                continue;
            };
            let taper = (n - k) as f64 / n as f64;
            for c in 0..4 {
                for ax in 0..3 {
                    visit(jr + c, Self::p(k, ax), g[(c, ax)]);
                    visit(jr + 4 + c, Self::p(k, ax), -g[(c, ax)]);
                }
                visit(jr + c, self.slack(c), -taper);
                visit(jr + 4 + c, self.slack(4 + c), -taper);
            }
        }
        for c in 0..JOINT_ROWS {
            visit(self.sign_row(c), self.slack(c), -1.0);
        }
    }

    /// b (the start state, the bounds) and q (the reference, the last move, the slacks'
    /// price), into `b` and `q`.
    fn vectors(&self, pr: &Problem, b: &mut [f64], q: &mut [f64]) {
        let (n, dt) = (self.steps, self.dt);
        b.fill(0.0);
        q.fill(0.0);
        for ax in 0..3 {
            b[ax] = pr.p[ax] + dt * pr.v[ax];
            b[3 + ax] = pr.v[ax];
        }
        let g = joint_rows(pr.joints);
        let l = pr.limits;
        let hi = [l.q_max[0], l.q_max[1], l.q_max[2], l.q23_max].map(|x| x - l.margin);
        let lo = [l.q_min[0], l.q_min[1], l.q_min[2], l.q23_min].map(|x| x + l.margin);
        // z = z0 + G p: the joint coordinates of tip position p.
        let z0 = pr
            .joints
            .map(|fr| Vector4::new(fr.q[0], fr.q[1], fr.q[2], fr.q[1] - fr.q[2]) - g * fr.tip);
        for k in 0..n {
            let t = self.torque_row(k);
            for j in 0..3 {
                b[t + j] = pr.tau_max[j] - pr.map.b[j];
                b[t + 3 + j] = pr.tau_max[j] + pr.map.b[j];
            }
            if let Some(jr) = self.joint_row(k) {
                let z0 = z0.unwrap_or_default();
                for c in 0..4 {
                    b[jr + c] = hi[c] - z0[c];
                    b[jr + 4 + c] = z0[c] - lo[c];
                }
            }
            for ax in 0..3 {
                q[Self::p(k, ax)] = -self.w[k] * pr.reference[ax][k] * COST_SCALE;
            }
        }
        for ax in 0..3 {
            q[Self::a(0, ax)] = -self.smooth * pr.last[ax] * COST_SCALE;
        }
        for c in 0..JOINT_ROWS {
            q[self.slack(c)] = SLACK_LINEAR * COST_SCALE;
        }
    }

    /// P, upper triangle, as CSC: w_k on the positions, effort I + smooth D^T D on
    /// each axis's moves (tridiagonal), the slacks' quadratic price.
    fn hessian(&self) -> CscMatrix<f64> {
        let n = self.steps;
        let mut t: Vec<(usize, usize, f64)> = Vec::new();
        for k in 0..n {
            for ax in 0..3 {
                let diag = self.effort + self.smooth * if k + 1 < n { 2.0 } else { 1.0 };
                t.push((Self::a(k, ax), Self::a(k, ax), diag * COST_SCALE));
                if k > 0 {
                    t.push((
                        Self::a(k - 1, ax),
                        Self::a(k, ax),
                        -self.smooth * COST_SCALE,
                    ));
                }
                t.push((Self::p(k, ax), Self::p(k, ax), self.w[k] * COST_SCALE));
            }
        }
        for c in 0..JOINT_ROWS {
            t.push((self.slack(c), self.slack(c), SLACK_QUADRATIC * COST_SCALE));
        }
        let (m, _) = csc(self.vars(), self.vars(), &mut t);
        m
    }
}

/// A CSC matrix from (row, column, value) triplets, and for each triplet (in the
/// order given) the index of its value in the matrix's values.
fn csc(rows: usize, cols: usize, t: &mut [(usize, usize, f64)]) -> (CscMatrix<f64>, Vec<usize>) {
    let mut order: Vec<usize> = (0..t.len()).collect();
    order.sort_by_key(|&i| (t[i].1, t[i].0));
    let mut slot = vec![0; t.len()];
    let (mut colptr, mut rowval, mut nzval) = (vec![0usize; cols + 1], Vec::new(), Vec::new());
    for (nz, &i) in order.iter().enumerate() {
        let (r, c, v) = t[i];
        debug_assert!(nz == 0 || (t[order[nz - 1]].1, t[order[nz - 1]].0) != (c, r));
        colptr[c + 1] += 1;
        rowval.push(r);
        nzval.push(v);
        slot[i] = nz;
    }
    for c in 0..cols {
        colptr[c + 1] += colptr[c];
    }
    (CscMatrix::new(rows, cols, colptr, rowval, nzval), slot)
}

/// The QP, set up once per controller.
pub(super) struct HorizonQp {
    shape: Shape,
    solver: DefaultSolver<f64>,
    /// Where each entry of [`Shape::entries`] goes in A's values.
    slot: Vec<usize>,
    /// Work space of one solve: A's values, b and q.
    a_values: Vec<f64>,
    b: Vec<f64>,
    q: Vec<f64>,
}

impl HorizonQp {
    /// Set the QP up for the MPC's `shape` and the first problem it will solve (the
    /// equilibration is computed from its numbers).
    pub fn new(shape: Shape, first: &Problem) -> Option<Self> {
        let mut t = Vec::new();
        shape.entries(first, |r, c, v| t.push((r, c, v)));
        let (a, slot) = csc(shape.rows(), shape.vars(), &mut t);
        let (mut b, mut q) = (vec![0.0; shape.rows()], vec![0.0; shape.vars()]);
        shape.vectors(first, &mut b, &mut q);
        let settings: DefaultSettings<f64> = DefaultSettingsBuilder::default()
            .verbose(false)
            // Data updates need the problem as given: no presolve, no dropped zeros.
            .presolve_enable(false)
            .input_sparse_dropzeros(false)
            // Refining each KKT solve took a third of the time and changed no answer
            // beyond the solver's tolerance (the tests hold it to the dense QP).
            .iterative_refinement_enable(false)
            .build()
            .ok()?;
        let cones = [
            ZeroConeT(shape.equalities()),
            NonnegativeConeT(shape.rows() - shape.equalities()),
        ];
        let solver = DefaultSolver::new(&shape.hessian(), &q, &a, &b, &cones, settings).ok()?;
        Some(HorizonQp {
            a_values: a.nzval.clone(),
            shape,
            solver,
            slot,
            b,
            q,
        })
    }

    /// Whether this setup serves a problem with (or without) a joint frame.
    pub fn serves(&self, joints: bool) -> bool {
        self.shape.joints == joints
    }

    /// Solve; the moves (per axis, steps long) into `moves`. False if the solver did
    /// not reach an optimum (the caller falls back).
    pub fn solve(&mut self, pr: &Problem, moves: &mut [Vec<f64>; 3]) -> bool {
        let (slot, vals) = (&self.slot, &mut self.a_values);
        let mut i = 0;
        self.shape.entries(pr, |_, _, v| {
            vals[slot[i]] = v;
            i += 1;
        });
        self.shape.vectors(pr, &mut self.b, &mut self.q);
        let ok = self.solver.update_A(&self.a_values).is_ok()
            && self.solver.update_b(&self.b).is_ok()
            && self.solver.update_q(&self.q).is_ok();
        if !ok {
            return false;
        }
        self.solver.solve();
        match self.solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {
                let x = &self.solver.solution.x;
                for (ax, m) in moves.iter_mut().enumerate() {
                    for (k, mk) in m.iter_mut().enumerate() {
                        *mk = x[Shape::a(k, ax)];
                    }
                }
                true
            }
            _ => false,
        }
    }
}

/// The joint coordinates' rows per tip displacement: J^-1 and its q2 - q3 difference
/// (4 x 3); zeros without a frame.
fn joint_rows(joints: Option<&JointFrame>) -> Matrix4x3<f64> {
    let ji: Matrix3<f64> = joints.map_or(Matrix3::zeros(), |f| f.j_inv);
    Matrix4x3::from_fn(|c, ax| {
        if c < 3 {
            ji[(c, ax)]
        } else {
            ji[(1, ax)] - ji[(2, ax)]
        }
    })
}
