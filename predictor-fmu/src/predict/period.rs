//! The period of a quasi-periodic signal from its sliding autocorrelation, kept up to
//! date one sample at a time: what previous-cycle and the Fourier/EKF start from.

/// Normalized autocorrelation of the differenced signal (summed over the axes) over a
/// sliding window of `k` differences, for every lag in [lo, hi], kept up to date one
/// sample at a time: O(hi - lo) per sample and no allocation, where recomputing it
/// every 0.5 s cost window x lags work in one step (20 M multiply-adds at 2 kHz).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Autocorrelation {
    pub lo: usize,
    hi: usize,
    /// Window length in differences.
    k: usize,
    /// The last k + hi + 1 differences, a ring; `n` counts differences pushed.
    #[serde(with = "fmu_state::live")]
    ring: Vec<f64>,
    #[serde(with = "fmu_state::count")]
    n: usize,
    /// Per lag l (index l - lo): sum d[j] d[j-l], sum d[j]^2, sum d[j-l]^2 over the
    /// pairs (j - l, j) inside the window.
    #[serde(with = "fmu_state::live")]
    pub s: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    e1: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    e2: Vec<f64>,
}

impl Autocorrelation {
    pub fn new(lo: usize, hi: usize, k: usize) -> Self {
        let lags = hi + 1 - lo;
        Autocorrelation {
            lo,
            hi,
            k,
            ring: vec![0.0; k + hi + 1],
            n: 0,
            s: vec![0.0; lags],
            e1: vec![0.0; lags],
            e2: vec![0.0; lags],
        }
    }

    /// Difference number `j` (j < n, not older than the ring).
    fn d(&self, j: usize) -> f64 {
        self.ring[j % self.ring.len()]
    }

    /// Add the newest difference; the window drops its oldest.
    pub fn push(&mut self, v: f64) {
        let len = self.ring.len();
        self.ring[self.n % len] = v;
        let j = self.n;
        self.n += 1;
        for (i, l) in (self.lo..=self.hi).enumerate() {
            // The pair (j - l, j) enters the window ...
            if j >= l {
                let w = self.d(j - l);
                self.s[i] += v * w;
                self.e1[i] += v * v;
                self.e2[i] += w * w;
            }
            // ... and the pair whose older element just left it goes: the window holds
            // differences j - k + 1 ..= j.
            if j >= self.k {
                let (a, b) = (self.d(j - self.k + l), self.d(j - self.k));
                self.s[i] -= a * b;
                self.e1[i] -= a * a;
                self.e2[i] -= b * b;
            }
        }
    }

    /// Whether the window is full.
    pub fn ready(&self) -> bool {
        self.n >= self.k
    }

    /// The normalized autocorrelation at lag index i.
    fn r(&self, i: usize) -> f64 {
        self.s[i] / (self.e1[i] * self.e2[i]).sqrt().max(1e-12)
    }

    /// The period: the first local maximum within 90% of the best lag (multiples of the
    /// period correlate as well).
    pub fn period(&self) -> Option<usize> {
        let lags = self.s.len();
        let best = (0..lags).map(|i| self.r(i)).fold(f64::MIN, f64::max);
        (0..lags)
            .find(|&i| {
                let r = self.r(i);
                r >= 0.9 * best
                    && (i == 0 || r >= self.r(i - 1))
                    && (i + 1 == lags || r >= self.r(i + 1))
            })
            .map(|i| self.lo + i)
    }

    /// [`Autocorrelation::period`] to a fraction of a sample: the vertex of the parabola
    /// through the peak and its neighbours (a 25 Hz record's 1.5 Hz beat is 16.7
    /// samples; whole samples would be 2% off).
    pub fn refined_period(&self) -> Option<f64> {
        let p = self.period()?;
        let i = p - self.lo;
        if i == 0 || i + 1 >= self.s.len() {
            return Some(p as f64);
        }
        let (a, b, c) = (self.r(i - 1), self.r(i), self.r(i + 1));
        let den = a - 2.0 * b + c;
        let off = if den < 0.0 {
            (0.5 * (a - c) / den).clamp(-0.5, 0.5)
        } else {
            0.0
        };
        Some(p as f64 + off)
    }
}
