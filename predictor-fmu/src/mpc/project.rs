//! The first move's torque limits: the exact projection onto the torque box (the
//! default constraint) and the scaling a failed solve falls back to.

#[cfg(test)]
use nalgebra::DMatrix;
use nalgebra::Vector3;
use plant::control::TorqueMap;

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
pub(super) fn project(
    map: &TorqueMap,
    a_u: &Vector3<f64>,
    tau_max: &[f64; 3],
) -> Option<Vector3<f64>> {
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

#[cfg(test)]
/// The rows A a_k + b <= tau_max and -(A a_k + b) <= tau_max for moves k < `moves`,
/// as (matrix, right-hand side) over `vars` variables; `col(k, axis)` places a_k.
pub(super) fn torque_limits(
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
pub(super) fn scale_into(map: &TorqueMap, acc: &Vector3<f64>, tau_max: &[f64; 3]) -> Vector3<f64> {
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
