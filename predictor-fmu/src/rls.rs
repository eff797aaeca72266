//! Exponentially weighted recursive least squares with a shared regressor.
//!
//! One `Rls` solves min_W sum_k lambda^(n-k) |y_k - W^T phi_k|^2 for `outputs`
//! simultaneous outputs that share the regressor phi (Haykin, Adaptive Filter Theory,
//! ch. 9, vector form as in the paper's eq. 5 and 6). The correlated VAR predictor is one
//! `Rls` with phi = [y_{n-1}; ...; y_{n-M}] (3M) and 3 outputs; the independent one is
//! three `Rls` of M regressors and 1 output.
//!
//! The update keeps P exactly symmetric (the upper triangle is computed and mirrored),
//! allocates nothing, and stops forgetting while trace(P) exceeds its initial value, so
//! P cannot wind up when the input does not excite every direction.

/// Settings of an RLS filter.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RlsSettings {
    /// Forgetting factor lambda in (0, 1]. Default 0.999 (memory about 1000 samples).
    pub lambda: f64,
    /// Initialization P(0) = I / delta (Haykin's delta), delta > 0. Default
    /// [`DEFAULT_DELTA`].
    pub delta: f64,
    /// Anti-windup: no forgetting while trace(P) > this factor x trace(P(0)). Default 1.
    pub max_trace_factor: f64,
}

/// The default delta: 0.01 (P(0) = 100 I, positions in mm). Chosen on both records,
/// on line and in the loop: the default record does not care (0.3285 mm at 52.5 ms
/// for 0.001 to 0.1; the loop 0.364 mm); the phantom at its 25 Hz prefers 0.1 (0.241
/// against 0.248 mm at 40 ms) but in the loop at 133 Hz 0.01 (0.263 mm, 0.273 at 0.1):
/// the anti-windup bound on trace(P) is a multiple of trace(P(0)) = n / delta, and the
/// oversampled record's weak directions reach a low bound and stop the forgetting.
pub const DEFAULT_DELTA: f64 = 0.01;

impl Default for RlsSettings {
    fn default() -> Self {
        RlsSettings {
            lambda: 0.999,
            delta: DEFAULT_DELTA,
            max_trace_factor: 1.0,
        }
    }
}

impl RlsSettings {
    pub fn validate(&self) -> Result<(), String> {
        if self.lambda.is_nan() || self.lambda <= 0.0 || self.lambda > 1.0 {
            return Err(format!("lambda = {} must be in (0, 1]", self.lambda));
        }
        if self.delta.is_nan() || self.delta <= 0.0 || self.delta.is_infinite() {
            return Err(format!("delta = {} must be > 0", self.delta));
        }
        if self.max_trace_factor.is_nan() || self.max_trace_factor < 1.0 {
            return Err("max_trace_factor must be >= 1".into());
        }
        Ok(())
    }
}

/// An RLS filter with `n` regressors and `outputs` outputs.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Rls {
    n: usize,
    outputs: usize,
    /// Weights, n x outputs, row-major.
    #[serde(with = "fmu_state::live")]
    w: Vec<f64>,
    /// Inverse correlation matrix, symmetric, packed: the upper triangle row by row
    /// (row i holds P[i][i..n]); half the memory, so it stays in L1 for M = 25.
    #[serde(with = "fmu_state::live")]
    p: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    u: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    settings: RlsSettings,
    max_trace: f64,
    #[serde(with = "fmu_state::live")]
    trace: f64,
}

impl Rls {
    pub fn new(n: usize, outputs: usize, settings: RlsSettings) -> Self {
        assert!(n > 0 && outputs > 0);
        let mut p = vec![0.0; n * (n + 1) / 2];
        let mut off = 0;
        for i in 0..n {
            p[off] = 1.0 / settings.delta;
            off += n - i;
        }
        let trace = n as f64 / settings.delta;
        Rls {
            n,
            outputs,
            w: vec![0.0; n * outputs],
            p,
            u: vec![0.0; n],
            settings,
            max_trace: trace * settings.max_trace_factor,
            trace,
        }
    }

    pub fn regressors(&self) -> usize {
        self.n
    }

    pub fn outputs(&self) -> usize {
        self.outputs
    }

    /// Change the forgetting factor from the next update on (variable forgetting).
    pub fn set_lambda(&mut self, lambda: f64) {
        self.settings.lambda = lambda;
    }

    /// Weights, row i = regressor i, column j = output j.
    pub fn weights(&self) -> &[f64] {
        &self.w
    }

    /// The inverse correlation matrix P, unpacked (row-major n x n).
    pub fn p(&self) -> Vec<f64> {
        let n = self.n;
        let mut full = vec![0.0; n * n];
        let mut off = 0;
        for i in 0..n {
            for j in i..n {
                full[i * n + j] = self.p[off + j - i];
                full[j * n + i] = self.p[off + j - i];
            }
            off += n - i;
        }
        full
    }

    /// y = W^T phi.
    pub fn predict(&self, phi: &[f64], y: &mut [f64]) {
        debug_assert_eq!(phi.len(), self.n);
        let o = self.outputs;
        y[..o].iter_mut().for_each(|v| *v = 0.0);
        for (i, &x) in phi.iter().enumerate() {
            let row = &self.w[i * o..(i + 1) * o];
            for (yj, wj) in y[..o].iter_mut().zip(row) {
                *yj += wj * x;
            }
        }
    }

    /// One update with regressor `phi` and desired output `y`; writes the a-priori
    /// error y - W^T phi into `err`.
    ///
    /// Cost: two passes over P (n^2 multiply-adds each), written as row-wise axpys so
    /// they vectorize; no allocation.
    pub fn update(&mut self, phi: &[f64], y: &[f64], err: &mut [f64]) {
        let n = self.n;
        let o = self.outputs;
        debug_assert_eq!(phi.len(), n);
        // Anti-windup: while P is too large this update does not forget (lambda = 1),
        // in the gain as in the covariance update, exactly as the inverse QR form does.
        let lambda = if self.trace > self.max_trace {
            1.0
        } else {
            self.settings.lambda
        };
        // u = P phi, as a sum of rows (P is symmetric): no serial reduction chain.
        kernels::sym_mat_vec(&self.p, phi, &mut self.u);
        let alpha = lambda + dot(&self.u, phi);
        // g = u / sqrt(alpha): P - g g^T is exactly symmetric (g_i g_j = g_j g_i).
        let s = alpha.sqrt().recip();
        self.u.iter_mut().for_each(|v| *v *= s);
        // a-priori error and weight update W += (u / alpha) e^T = g (s e)^T
        self.predict(phi, err);
        for j in 0..o {
            err[j] = y[j] - err[j];
        }
        for (row, &g) in self.w.chunks_exact_mut(o).zip(&self.u) {
            let k = g * s;
            for (wj, ej) in row.iter_mut().zip(&err[..o]) {
                *wj += k * ej;
            }
        }
        // P = (P - g g^T) / lambda.
        self.trace = kernels::sym_rank_one(&mut self.p, &self.u, 1.0 / lambda);
    }
}

/// The two O(n^2) passes over P. Compiled twice: for the baseline x86-64 target and
/// with AVX2 + FMA, chosen at run time (the FMUs must run on any x86-64).
mod kernels {
    /// u = P x with P packed (upper triangle by rows). Row i contributes its dot
    /// product with x[i..] to u[i] and, by symmetry, P[i][j] x[i] to u[j] for j > i.
    #[inline(always)]
    fn mat_vec<const FMA: bool>(p: &[f64], x: &[f64], u: &mut [f64]) {
        let n = x.len();
        u.iter_mut().for_each(|v| *v = 0.0);
        let mut off = 0;
        for i in 0..n {
            let row = &p[off..off + n - i];
            off += n - i;
            let xi = x[i];
            let (xs, us) = (&x[i + 1..], &mut u[i + 1..]);
            let mut acc = [0.0f64; 4];
            let mut tail = row[0] * xi;
            let split = (n - i - 1) / 4 * 4;
            for ((a, b), c) in row[1 + split..]
                .iter()
                .zip(&xs[split..])
                .zip(&mut us[split..])
            {
                tail += a * b;
                *c += a * xi;
            }
            let rc = row[1..1 + split].chunks_exact(4);
            let xc = xs[..split].chunks_exact(4);
            for ((a, b), c) in rc.zip(xc).zip(us[..split].chunks_exact_mut(4)) {
                for k in 0..4 {
                    if FMA {
                        acc[k] = a[k].mul_add(b[k], acc[k]);
                        c[k] = a[k].mul_add(xi, c[k]);
                    } else {
                        acc[k] += a[k] * b[k];
                        c[k] += a[k] * xi;
                    }
                }
            }
            u[i] += (acc[0] + acc[2]) + (acc[1] + acc[3]) + tail;
        }
    }

    /// Packed P = (P - g g^T) * forget; returns trace(P).
    #[inline(always)]
    fn rank_one<const FMA: bool>(p: &mut [f64], g: &[f64], forget: f64) -> f64 {
        let n = g.len();
        let mut trace = 0.0;
        let mut off = 0;
        for i in 0..n {
            let row = &mut p[off..off + n - i];
            off += n - i;
            let gi = -g[i];
            for (pij, gj) in row.iter_mut().zip(&g[i..]) {
                *pij = if FMA {
                    gi.mul_add(*gj, *pij) * forget
                } else {
                    (*pij + gi * gj) * forget
                };
            }
            trace += row[0];
        }
        trace
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn mat_vec_avx2(p: &[f64], x: &[f64], u: &mut [f64]) {
        mat_vec::<true>(p, x, u)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn rank_one_avx2(p: &mut [f64], g: &[f64], forget: f64) -> f64 {
        rank_one::<true>(p, g, forget)
    }

    fn have_avx2() -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            false
        }
    }

    /// The inverse QR-RLS rotations (see [`super::InverseQrRls`]); returns x0.
    #[inline(always)]
    fn rotate_body(s: &mut [f64], phi: &[f64], a: &mut [f64], col0: &mut [f64], f: f64) -> f64 {
        let n = phi.len();
        for (aj, col) in a.iter_mut().zip(s.chunks_exact_mut(n)) {
            let mut d = 0.0;
            for (sij, x) in col.iter_mut().zip(phi) {
                d += *sij * x;
                *sij *= f;
            }
            *aj = d * f;
        }
        let mut x0: f64 = 1.0;
        col0.iter_mut().for_each(|v| *v = 0.0);
        for (aj, col) in a.iter().zip(s.chunks_exact_mut(n)) {
            let r = (x0 * x0 + aj * aj).sqrt();
            if r == 0.0 {
                continue;
            }
            let (c, sn) = (x0 / r, aj / r);
            x0 = r;
            for (z, sij) in col0.iter_mut().zip(col.iter_mut()) {
                let (u, v) = (*z, *sij);
                *z = c * u + sn * v;
                *sij = c * v - sn * u;
            }
        }
        x0
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn rotate_avx2(
        s: &mut [f64],
        phi: &[f64],
        a: &mut [f64],
        col0: &mut [f64],
        f: f64,
    ) -> f64 {
        rotate_body(s, phi, a, col0, f)
    }

    pub fn rotate(s: &mut [f64], phi: &[f64], a: &mut [f64], col0: &mut [f64], f: f64) -> f64 {
        #[cfg(target_arch = "x86_64")]
        if have_avx2() {
            // SAFETY: the CPU has AVX2 and FMA (checked just above).
            return unsafe { rotate_avx2(s, phi, a, col0, f) };
        }
        rotate_body(s, phi, a, col0, f)
    }

    pub fn sym_mat_vec(p: &[f64], x: &[f64], u: &mut [f64]) {
        #[cfg(target_arch = "x86_64")]
        if have_avx2() {
            // SAFETY: the CPU has AVX2 and FMA (checked just above).
            return unsafe { mat_vec_avx2(p, x, u) };
        }
        mat_vec::<false>(p, x, u)
    }

    /// Symmetric exactly: each element is computed from g_i g_j = g_j g_i.
    pub fn sym_rank_one(p: &mut [f64], g: &[f64], forget: f64) -> f64 {
        #[cfg(target_arch = "x86_64")]
        if have_avx2() {
            // SAFETY: the CPU has AVX2 and FMA (checked just above).
            return unsafe { rank_one_avx2(p, g, forget) };
        }
        rank_one::<false>(p, g, forget)
    }
}

/// A dot product with four accumulators (a short reduction chain).
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for k in 0..4 {
            acc[k] += x[k] * y[k];
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// Which algebraic form of RLS runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum Form {
    /// The covariance form above (cheapest).
    #[default]
    Standard,
    /// Inverse QR-RLS (Alexander and Ghirnikar 1993; Haykin ch. 15): propagates a square
    /// root S of P (P = S S^T) by Givens rotations, so P stays positive definite by
    /// construction whatever the rounding.
    InverseQr,
}

/// Inverse QR-RLS: the same solution as [`Rls`], numerically robust.
///
/// Each update rotates the pre-array [1, a^T; 0, S/sqrt(lambda)] with
/// a = S^T phi / sqrt(lambda) into [gamma^-1/2, 0; k gamma^-1/2, S(n)] by one Givens
/// rotation per column; k is the gain. S is stored column-major so every rotation
/// runs over contiguous memory.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct InverseQrRls {
    n: usize,
    outputs: usize,
    #[serde(with = "fmu_state::live")]
    w: Vec<f64>,
    /// S, column-major: column j is s[j * n .. (j + 1) * n].
    #[serde(with = "fmu_state::live")]
    s: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    a: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    col0: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    settings: RlsSettings,
    max_trace: f64,
    #[serde(with = "fmu_state::live")]
    trace: f64,
}

impl InverseQrRls {
    pub fn new(n: usize, outputs: usize, settings: RlsSettings) -> Self {
        assert!(n > 0 && outputs > 0);
        let mut s = vec![0.0; n * n];
        let d = settings.delta.sqrt().recip();
        for i in 0..n {
            s[i * n + i] = d;
        }
        let trace = n as f64 / settings.delta;
        InverseQrRls {
            n,
            outputs,
            w: vec![0.0; n * outputs],
            s,
            a: vec![0.0; n],
            col0: vec![0.0; n],
            settings,
            max_trace: trace * settings.max_trace_factor,
            trace,
        }
    }

    pub fn weights(&self) -> &[f64] {
        &self.w
    }

    /// P = S S^T (row-major), for comparisons.
    pub fn p(&self) -> Vec<f64> {
        let n = self.n;
        let mut p = vec![0.0; n * n];
        for col in self.s.chunks_exact(n) {
            for i in 0..n {
                for j in 0..n {
                    p[i * n + j] += col[i] * col[j];
                }
            }
        }
        p
    }

    pub fn predict(&self, phi: &[f64], y: &mut [f64]) {
        predict_with(&self.w, self.outputs, phi, y)
    }

    pub fn update(&mut self, phi: &[f64], y: &[f64], err: &mut [f64]) {
        debug_assert_eq!(phi.len(), self.n);
        let o = self.outputs;
        // No forgetting while P is too large: the same anti-windup as the standard form.
        let f = if self.trace > self.max_trace {
            1.0
        } else {
            self.settings.lambda.sqrt().recip()
        };
        let x0 = kernels::rotate(&mut self.s, phi, &mut self.a, &mut self.col0, f);
        // x0 = gamma^-1/2 = sqrt(lambda + phi^T P phi)/sqrt(lambda) up to the forgetting;
        // col0 = k gamma^-1/2, so the gain is col0 / x0.
        predict_with(&self.w, o, phi, err);
        for j in 0..o {
            err[j] = y[j] - err[j];
        }
        for (row, z) in self.w.chunks_exact_mut(o).zip(&self.col0) {
            let k = z / x0;
            for (wj, ej) in row.iter_mut().zip(&err[..o]) {
                *wj += k * ej;
            }
        }
        self.trace = self.s.iter().map(|v| v * v).sum();
    }
}

fn predict_with(w: &[f64], o: usize, phi: &[f64], y: &mut [f64]) {
    y[..o].iter_mut().for_each(|v| *v = 0.0);
    for (row, &x) in w.chunks_exact(o).zip(phi) {
        for (yj, wj) in y[..o].iter_mut().zip(row) {
            *yj += wj * x;
        }
    }
}

/// Either form, behind one interface.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub enum Filter {
    Standard(Rls),
    InverseQr(InverseQrRls),
}

impl Filter {
    pub fn new(form: Form, n: usize, outputs: usize, settings: RlsSettings) -> Self {
        match form {
            Form::Standard => Filter::Standard(Rls::new(n, outputs, settings)),
            Form::InverseQr => Filter::InverseQr(InverseQrRls::new(n, outputs, settings)),
        }
    }
    pub fn weights(&self) -> &[f64] {
        match self {
            Filter::Standard(r) => r.weights(),
            Filter::InverseQr(r) => r.weights(),
        }
    }
    pub fn update(&mut self, phi: &[f64], y: &[f64], err: &mut [f64]) {
        match self {
            Filter::Standard(r) => r.update(phi, y, err),
            Filter::InverseQr(r) => r.update(phi, y, err),
        }
    }
    pub fn set_lambda(&mut self, lambda: f64) {
        match self {
            Filter::Standard(r) => r.set_lambda(lambda),
            Filter::InverseQr(r) => r.settings.lambda = lambda,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn matches_exponentially_weighted_batch_least_squares() {
        let (n, o, len) = (6, 2, 400);
        let lambda = 0.98;
        let delta = 1e-6; // a vanishing prior, so RLS equals the batch solution
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let phis: Vec<Vec<f64>> = (0..len)
            .map(|_| (0..n).map(|_| rng.random::<f64>() - 0.5).collect())
            .collect();
        let ys: Vec<Vec<f64>> = (0..len)
            .map(|_| (0..o).map(|_| rng.random::<f64>() - 0.5).collect())
            .collect();
        let mut r = Rls::new(
            n,
            o,
            RlsSettings {
                lambda,
                delta,
                max_trace_factor: 1.0,
            },
        );
        let mut e = vec![0.0; o];
        for (phi, y) in phis.iter().zip(&ys) {
            r.update(phi, y, &mut e);
        }
        // Batch: (sum lambda^(N-k) phi phi^T) W = sum lambda^(N-k) phi y^T
        let mut a = DMatrix::<f64>::zeros(n, n);
        let mut b = DMatrix::<f64>::zeros(n, o);
        for (k, (phi, y)) in phis.iter().zip(&ys).enumerate() {
            let wgt = lambda.powi((len - 1 - k) as i32);
            let p = DVector::from_column_slice(phi);
            a += &p * p.transpose() * wgt;
            b += &p * DVector::from_column_slice(y).transpose() * wgt;
        }
        let w = a.lu().solve(&b).unwrap();
        for i in 0..n {
            for j in 0..o {
                assert!((w[(i, j)] - r.weights()[i * o + j]).abs() < 1e-6, "{i},{j}");
            }
        }
    }

    #[test]
    fn p_stays_exactly_symmetric_and_bounded_without_excitation() {
        let mut r = Rls::new(
            4,
            1,
            RlsSettings {
                lambda: 0.95,
                delta: 0.01,
                ..Default::default()
            },
        );
        let mut e = [0.0];
        // Only the first regressor is ever excited: without protection the other
        // directions of P would grow as lambda^-n.
        for _ in 0..10_000 {
            r.update(&[1.0, 0.0, 0.0, 0.0], &[2.0], &mut e);
        }
        let p = r.p();
        for i in 0..4 {
            for j in 0..4 {
                assert_eq!(p[i * 4 + j], p[j * 4 + i]);
            }
        }
        let trace: f64 = (0..4).map(|i| p[i * 4 + i]).sum();
        assert!(trace <= 4.0 / 0.01 / 0.95 + 1e-9, "{trace}");
        // The weight still converges (the bias left is the delta prior: 2 n / (n + delta)).
        assert!((r.weights()[0] - 2.0).abs() < 1e-5, "{:?}", r.weights());
    }

    #[test]
    fn inverse_qr_agrees_with_the_standard_form() {
        let (n, o) = (9, 3);
        let set = RlsSettings {
            lambda: 0.99,
            ..Default::default()
        };
        let mut a = Rls::new(n, o, set);
        let mut b = InverseQrRls::new(n, o, set);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let (mut ea, mut eb) = (vec![0.0; o], vec![0.0; o]);
        for _ in 0..3000 {
            let phi: Vec<f64> = (0..n).map(|_| rng.random::<f64>() - 0.5).collect();
            let y: Vec<f64> = (0..o).map(|_| rng.random::<f64>()).collect();
            a.update(&phi, &y, &mut ea);
            b.update(&phi, &y, &mut eb);
        }
        for (x, y) in a.weights().iter().zip(b.weights()) {
            assert!((x - y).abs() < 1e-9 * (1.0 + x.abs()), "{x} vs {y}");
        }
        for (x, y) in a.p().iter().zip(b.p()) {
            assert!((x - y).abs() < 1e-9 * (1.0 + x.abs()), "{x} vs {y}");
        }
    }

    #[test]
    fn both_forms_agree_while_the_anti_windup_is_engaged() {
        // Two of six regressors excited: the others' variance grows until trace(P)
        // passes its bound, and from then on most updates do not forget. Both forms
        // must then use lambda = 1 in the gain as well as in P.
        let (n, o) = (6, 2);
        let set = RlsSettings {
            lambda: 0.98,
            delta: 0.01,
            max_trace_factor: 1.0,
        };
        let mut a = Rls::new(n, o, set);
        let mut b = InverseQrRls::new(n, o, set);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (mut ea, mut eb) = (vec![0.0; o], vec![0.0; o]);
        let mut engaged = 0;
        for _ in 0..4000 {
            let mut phi = vec![0.0; n];
            phi[0] = rng.random::<f64>() - 0.5;
            phi[1] = rng.random::<f64>() - 0.5;
            phi[2] = 1e-3 * (rng.random::<f64>() - 0.5);
            let y: Vec<f64> = (0..o).map(|_| rng.random::<f64>()).collect();
            if a.trace > a.max_trace {
                engaged += 1;
            }
            a.update(&phi, &y, &mut ea);
            b.update(&phi, &y, &mut eb);
        }
        assert!(
            engaged > 1000,
            "the anti-windup engaged only {engaged} times"
        );
        for (x, y) in a.weights().iter().zip(b.weights()) {
            assert!((x - y).abs() < 1e-8 * (1.0 + x.abs()), "{x} vs {y}");
        }
        for (x, y) in a.p().iter().zip(b.p()) {
            assert!((x - y).abs() < 1e-8 * (1.0 + x.abs()), "{x} vs {y}");
        }
    }
}

#[cfg(test)]
mod robustness {
    use super::*;

    /// A noise-free sinusoid excites 2 of 12 directions; with lambda = 0.999 and the
    /// anti-windup off, P grows as lambda^-n in the other ten and the covariance form
    /// loses positive definiteness (its diagonal goes NaN or negative) while the square
    /// root form keeps S finite and keeps predicting the sinusoid.
    #[test]
    fn square_root_form_survives_where_the_covariance_form_breaks() {
        let n = 12;
        let set = RlsSettings {
            lambda: 0.999,
            delta: 0.01,
            max_trace_factor: f64::INFINITY,
        };
        let mut a = Rls::new(n, 1, set);
        let mut b = InverseQrRls::new(n, 1, set);
        let x = |k: usize| (0.05 * k as f64).sin();
        let mut e = [0.0];
        let mut worst_b: f64 = 0.0;
        for k in n..60_000 {
            let phi: Vec<f64> = (0..n).map(|i| x(k - 1 - i)).collect();
            a.update(&phi, &[x(k)], &mut e);
            b.update(&phi, &[x(k)], &mut e);
            if k > 1000 {
                worst_b = worst_b.max(e[0].abs());
            }
        }
        let diag_ok = (0..n).all(|i| a.p()[i * n + i] > 0.0);
        assert!(
            !diag_ok,
            "the covariance form was expected to break down here"
        );
        assert!(b.s.iter().all(|v| v.is_finite()));
        assert!(worst_b < 1e-4, "square-root form one-step error {worst_b}");
    }
}
