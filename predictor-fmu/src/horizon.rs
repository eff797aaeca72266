//! The observation window and the iterated horizon (the paper's eq. 4 and Fig. 4).
//!
//! The prediction of y_{n+k} is C Phi^k X_n; instead of matrix powers the one-step
//! predictor is iterated K times on the stacked state, each estimate treated as an
//! observation: O(M) work per step (9M multiplications for the correlated model).

/// The last M observations, readable newest-first as one contiguous slice: a ring
/// buffer written twice (at `head` and `head + M`), so no shifting is ever needed.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Window {
    m: usize,
    #[serde(with = "fmu_state::live")]
    buf: Vec<[f64; 3]>,
    #[serde(with = "fmu_state::count")]
    head: usize,
    #[serde(with = "fmu_state::count")]
    filled: usize,
}

impl Window {
    pub fn new(m: usize) -> Self {
        assert!(m > 0);
        Window {
            m,
            buf: vec![[0.0; 3]; 2 * m],
            head: 0,
            filled: 0,
        }
    }

    pub fn order(&self) -> usize {
        self.m
    }

    pub fn push(&mut self, y: [f64; 3]) {
        self.head = (self.head + self.m - 1) % self.m;
        self.buf[self.head] = y;
        self.buf[self.head + self.m] = y;
        self.filled = (self.filled + 1).min(self.m);
    }

    pub fn is_full(&self) -> bool {
        self.filled == self.m
    }

    /// y_n, y_{n-1}, ..., y_{n-M+1}.
    pub fn newest_first(&self) -> &[[f64; 3]] {
        &self.buf[self.head..self.head + self.m]
    }

    /// Add `delta` to y_{n-i} (i = 0 the newest): to correct samples that were guessed.
    pub fn correct(&mut self, i: usize, delta: [f64; 3]) {
        let at = (self.head + i) % self.m;
        for (a, d) in delta.iter().enumerate() {
            self.buf[at][a] += d;
            self.buf[at + self.m][a] += d;
        }
    }

    /// The newest observation, if any.
    pub fn newest(&self) -> Option<[f64; 3]> {
        (self.filled > 0).then(|| self.buf[self.head])
    }

    /// Its counters in range after a restore (see [`crate::predict::Predictor::check_restored`]).
    pub fn check_restored(&self) -> Result<(), String> {
        fmu_state::below("window head", self.head, self.m)?;
        fmu_state::at_most("window filled", self.filled, self.m)
    }
}

/// Which past samples a predictor regresses on: lags l_1 < l_2 < ... (1 = the newest),
/// so a history of a whole beat (1 s, 133 samples at 133 Hz) costs a bounded number of
/// taps. Dense (1..=M) is the paper's model; spread keeps the recent half of the taps
/// dense and spaces the rest evenly back to the span.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Lags(Vec<usize>);

impl Lags {
    /// 1, 2, ..., m.
    pub fn dense(m: usize) -> Self {
        assert!(m > 0);
        Lags((1..=m).collect())
    }

    /// `taps` lags covering `span` samples: dense when `taps >= span`; otherwise
    /// 1..=d with d = ceil(taps / 4), then `taps - d` lags evenly spaced from d to `span`
    /// (the last is `span`). The quarter was chosen on both records (README): a half
    /// dense cost 0.007 mm at 52.5 ms on the default record and 0.04 on the phantom.
    pub fn spread(taps: usize, span: usize) -> Self {
        assert!(taps > 0 && span > 0);
        if taps >= span {
            return Lags::dense(span);
        }
        let d = taps.div_ceil(4);
        let r = taps - d;
        let mut v: Vec<usize> = (1..=d).collect();
        for j in 1..=r {
            let l = d + ((j * (span - d)) as f64 / r as f64).round() as usize;
            let l = l.max(v.last().copied().unwrap_or(0) + 1);
            v.push(l);
        }
        Lags(v)
    }

    /// The lags, increasing.
    pub fn as_slice(&self) -> &[usize] {
        &self.0
    }

    /// Number of taps.
    pub fn taps(&self) -> usize {
        self.0.len()
    }

    /// The oldest lag: how many samples the window must keep.
    pub fn span(&self) -> usize {
        *self.0.last().expect("at least one lag")
    }

    /// Whether the lags are 1..=M.
    pub fn is_dense(&self) -> bool {
        self.span() == self.taps()
    }
}

/// A one-step linear predictor y_{n+1} = sum_j A_j y_{n+1-l_j} over lags l_j.
#[derive(Debug, Clone, Copy)]
pub enum VarModel<'a> {
    /// Correlated: weights W (3T x 3, row-major), row 3(i-1)+c, column j is A_i[j][c]
    /// (tap i of T).
    Correlated(&'a [f64]),
    /// Independent: one weight vector of T per axis.
    Independent([&'a [f64]; 3]),
}

impl VarModel<'_> {
    /// The one-step prediction from `past(l)` = y_{n+1-l} at each lag l of `lags`.
    #[inline]
    pub fn one_step(&self, lags: &[usize], past: impl Fn(usize) -> [f64; 3]) -> [f64; 3] {
        let mut y = [0.0; 3];
        match self {
            VarModel::Correlated(w) => {
                for (i, &l) in lags.iter().enumerate() {
                    let x = past(l);
                    let r = &w[9 * i..9 * i + 9];
                    for c in 0..3 {
                        for (j, yj) in y.iter_mut().enumerate() {
                            *yj += r[3 * c + j] * x[c];
                        }
                    }
                }
            }
            VarModel::Independent(w) => {
                for (i, &l) in lags.iter().enumerate() {
                    let x = past(l);
                    for a in 0..3 {
                        y[a] += w[a][i] * x[a];
                    }
                }
            }
        }
        y
    }
}

/// Iterate `model` over `lags` from `window` (newest first, at least the lags' span
/// long) to fill `out` with the predictions of the next `out.len()` samples. `scratch`
/// is reused between calls.
pub fn iterate(
    model: VarModel<'_>,
    lags: &[usize],
    window: &[[f64; 3]],
    out: &mut [[f64; 3]],
    scratch: &mut Vec<[f64; 3]>,
) {
    let m = window.len();
    scratch.clear();
    scratch.extend(window.iter().rev()); // oldest first
    for (k, o) in out.iter_mut().enumerate() {
        let top = m + k; // index the next value goes to
        let y = model.one_step(lags, |i| scratch[top - i]);
        scratch.push(y);
        *o = y;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};

    #[test]
    fn spread_lags_are_increasing_and_reach_the_span() {
        assert_eq!(Lags::spread(6, 4), Lags::dense(4));
        let l = Lags::spread(33, 133);
        assert_eq!(l.taps(), 33);
        assert_eq!(l.span(), 133);
        assert_eq!(&l.as_slice()[..9], Lags::dense(9).as_slice());
        assert!(l.as_slice().windows(2).all(|w| w[0] < w[1]));
        let l = Lags::spread(5, 9);
        assert_eq!(l.as_slice(), &[1, 2, 4, 7, 9]);
    }

    #[test]
    fn window_is_newest_first_and_contiguous() {
        let mut w = Window::new(3);
        for i in 0..5 {
            w.push([i as f64; 3]);
        }
        let v: Vec<f64> = w.newest_first().iter().map(|y| y[0]).collect();
        assert_eq!(v, vec![4.0, 3.0, 2.0]);
        assert!(w.is_full());
    }

    #[test]
    fn iterated_horizon_equals_c_phi_k_x() {
        let m = 4;
        // Some stable-ish correlated weights.
        let w: Vec<f64> = (0..9 * m)
            .map(|i| ((i * 37 % 17) as f64 - 8.0) * 0.02)
            .collect();
        let window: Vec<[f64; 3]> = (0..m)
            .map(|i| [1.0 + i as f64, -0.5 * i as f64, 0.3])
            .collect();
        let mut out = vec![[0.0; 3]; 6];
        let mut scratch = Vec::new();
        let lags = Lags::dense(m);
        iterate(
            VarModel::Correlated(&w),
            lags.as_slice(),
            &window,
            &mut out,
            &mut scratch,
        );
        // Phi in companion form (eq. 3) on the stacked state X = [y_n; ...; y_{n-M+1}].
        let n = 3 * m;
        let mut phi = DMatrix::<f64>::zeros(n, n);
        for i in 0..m {
            for j in 0..3 {
                for c in 0..3 {
                    phi[(j, 3 * i + c)] = w[9 * i + 3 * c + j];
                }
            }
        }
        for r in 3..n {
            phi[(r, r - 3)] = 1.0;
        }
        let x = DVector::from_iterator(n, window.iter().flat_map(|y| y.iter().copied()));
        for (k, o) in out.iter().enumerate() {
            let xk = phi.pow((k + 1) as u32) * &x;
            for j in 0..3 {
                assert!((xk[j] - o[j]).abs() < 1e-12, "k = {}", k + 1);
            }
        }
    }
}
