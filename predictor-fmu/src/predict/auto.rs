//! `rls-auto`: a small bank of RLS predictors run side by side (forgetting, and the
//! record's further channels when it has them), predicting with the blend that has
//! done best lately: each member weighted by a sharp power of the inverse of its
//! recent mean squared error `lead` samples ahead (the controller's horizon, 50 ms: one
//! step ahead every member is nearly as good at 133 Hz). The bank's members are set in physical units from the
//! rate, so the same bank serves 25 Hz, 133 Hz and 2 kHz.

use super::shape::Shape;
use super::var::{RlsPredictor, Structure};
use super::varx::VarxPredictor;
use super::Predictor;
use crate::rls::{Form, RlsSettings};

/// One member and its recent error.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
enum Member {
    Var(RlsPredictor),
    Varx(VarxPredictor),
}

impl Member {
    fn p(&mut self) -> &mut dyn Predictor {
        match self {
            Member::Var(p) => p,
            Member::Varx(p) => p,
        }
    }
}

/// The bank.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct AutoPredictor {
    members: Vec<Member>,
    /// Each member's predictions `lead` samples ahead, made at each of the last `lead`
    /// samples (a ring per member), and its recent mean squared error there.
    lead: usize,
    #[serde(with = "fmu_state::live")]
    ring: Vec<[f64; 3]>,
    #[serde(with = "fmu_state::count")]
    n: usize,
    #[serde(with = "fmu_state::live")]
    mse: Vec<f64>,
    /// Weight of a new error in the averages (1 / (averaging time x rate)).
    alpha: f64,
    aux: usize,
    /// Work space of the blended horizon.
    #[serde(skip)]
    seq: Vec<[f64; 3]>,
    #[serde(with = "fmu_state::live")]
    started: bool,
}

/// Seconds the blend's error averages cover.
pub const BLEND_S: f64 = 1.0;
/// The lead the members are compared at, s (the MPC's horizon).
pub const BLEND_LEAD: f64 = 0.05;
/// Member k's weight is proportional to (best recent MSE / its recent MSE)^8: nearly
/// the best member, blending those within a few percent of it. Chosen on both
/// records: an exponent of 1 (inverse MSE) lost to the default member alone on the
/// default record (0.331 against 0.329 mm at 52.5 ms), 8 beat it (0.326) and gained
/// on the phantom (0.217 against 0.225).
pub const BLEND_SHARPNESS: i32 = 8;
/// The VARX's P(0) = I / (delta x this): 4 times the weights of the VAR on the
/// phantom's 4 points want a stronger prior (0.212 against 0.256 mm at 40 ms with
/// delta alone; chosen on the phantom, the one record with further channels).
pub const VARX_DELTA_FACTOR: f64 = 100.0;

impl AutoPredictor {
    /// The bank at `rate` Hz for a record with `aux` further channels: the correlated
    /// RLS with `order` and `lambda` (the defaults from history and memory), the same
    /// with a quarter of the memory (it follows change faster), one of half the order,
    /// and, with further channels, the VARX over them with the order that keeps its
    /// regressors near the VAR's.
    pub fn new(
        shape: impl Into<Shape>,
        settings: RlsSettings,
        form: Form,
        rate: f64,
        aux: usize,
    ) -> Self {
        let shape: Shape = shape.into();
        let lead = ((BLEND_LEAD * rate).round() as usize).clamp(1, 64);
        let fast = RlsSettings {
            lambda: 1.0 - 4.0 * (1.0 - settings.lambda),
            ..settings
        };
        let var = |sh: Shape, s: RlsSettings| {
            Member::Var(RlsPredictor::with_lags(
                Structure::Correlated,
                sh.lags(),
                s,
                form,
            ))
        };
        let slow = RlsSettings {
            lambda: 1.0 - 0.25 * (1.0 - settings.lambda),
            ..settings
        };
        let mut members = vec![var(shape, settings), var(shape, fast), var(shape, slow)];
        if aux > 0 {
            let vs = RlsSettings {
                delta: settings.delta * VARX_DELTA_FACTOR,
                ..settings
            };
            members.push(Member::Varx(VarxPredictor::with_lags(
                aux,
                shape.lags(),
                vs,
                form,
            )));
        }
        let n = members.len();
        AutoPredictor {
            members,
            lead,
            ring: vec![[0.0; 3]; n * lead],
            n: 0,
            mse: vec![1.0; n],
            alpha: 1.0 / (BLEND_S * rate).max(1.0),
            aux,
            seq: Vec::new(),
            started: false,
        }
    }

    /// The blend's weights now (they sum to 1).
    pub fn weights(&self) -> Vec<f64> {
        let w = self.weights_fixed();
        w[..self.mse.len()].to_vec()
    }
}

impl Predictor for AutoPredictor {
    fn check_restored(&self) -> Result<(), String> {
        self.members.iter().try_for_each(|m| match m {
            Member::Var(p) => p.check_restored(),
            Member::Varx(p) => p.check_restored(),
        })
    }

    fn name(&self) -> String {
        format!("rls-auto-{}", self.members.len())
    }

    fn observe(&mut self, y: Option<[f64; 3]>) {
        self.observe_aux(y, &[]);
    }

    fn observe_aux(&mut self, y: Option<[f64; 3]>, aux: &[f64]) {
        let lead = self.lead;
        let slot = self.n % lead;
        if let (Some(y), true) = (y, self.n >= lead) {
            // The predictions made `lead` samples ago for this one.
            for (k, m) in self.mse.iter_mut().enumerate() {
                let p = self.ring[k * lead + slot];
                let e: f64 = (0..3).map(|a| (y[a] - p[a]).powi(2)).sum();
                *m += self.alpha * (e - *m);
            }
        }
        let mut seq = std::mem::take(&mut self.seq);
        seq.resize(lead, [0.0; 3]);
        for (k, m) in self.members.iter_mut().enumerate() {
            let p = m.p();
            p.observe_aux(y, aux);
            p.predict(&mut seq);
            self.ring[k * lead + slot] = seq[lead - 1];
        }
        self.seq = seq;
        self.n += 1;
        self.started = true;
    }

    fn predict(&mut self, out: &mut [[f64; 3]]) {
        let w = self.weights_fixed();
        out.iter_mut().for_each(|o| *o = [0.0; 3]);
        let mut seq = std::mem::take(&mut self.seq);
        seq.resize(out.len(), [0.0; 3]);
        for (m, wk) in self.members.iter_mut().zip(w.iter()) {
            m.p().predict(&mut seq);
            for (o, s) in out.iter_mut().zip(&seq) {
                for a in 0..3 {
                    o[a] += wk * s[a];
                }
            }
        }
        self.seq = seq;
    }

    fn freeze(&mut self, frozen: bool) {
        for m in &mut self.members {
            m.p().freeze(frozen);
        }
    }

    fn aux_channels(&self) -> usize {
        self.aux
    }
}

impl AutoPredictor {
    /// The weights without allocating (at most 8 members).
    fn weights_fixed(&self) -> [f64; 8] {
        let mut w = [0.0; 8];
        let mut s = 0.0;
        let best = self
            .mse
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min)
            .max(1e-12);
        for (k, m) in self.mse.iter().enumerate().take(8) {
            w[k] = (best / m.max(1e-12)).powi(BLEND_SHARPNESS);
            s += w[k];
        }
        w.iter_mut().for_each(|v| *v /= s);
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A beat whose rate jumps from 1.2 to 1.6 Hz halfway, with a little noise.
    fn signal(k: usize, rate: f64) -> [f64; 3] {
        let t = k as f64 / rate;
        let f = if t < 20.0 { 1.2 } else { 1.6 };
        let ph = 2.0 * std::f64::consts::PI * f * t;
        let n = ((k * 7919) % 1000) as f64 * 1e-6;
        [ph.sin() + 0.3 * (2.0 * ph).sin() + n, 0.5 * ph.cos(), n]
    }

    #[test]
    fn the_blend_follows_the_member_that_does_best_and_is_no_worse_than_the_default() {
        let rate = 50.0;
        let s = RlsSettings {
            lambda: 0.999,
            delta: 1e-3,
            max_trace_factor: 1.0,
        };
        let mut auto = AutoPredictor::new(12, s, Form::Standard, rate, 0);
        let mut alone = RlsPredictor::with_form(Structure::Correlated, 12, s, Form::Standard);
        let lead = auto.lead;
        let (mut ea, mut eo) = (0.0, 0.0);
        let (mut ha, mut ho) = (vec![[0.0; 3]; lead], vec![[0.0; 3]; lead]);
        let n = (40.0 * rate) as usize;
        for k in 0..n - lead {
            auto.observe(Some(signal(k, rate)));
            alone.observe(Some(signal(k, rate)));
            auto.predict(&mut ha);
            alone.predict(&mut ho);
            if k as f64 / rate > 21.0 {
                let y = signal(k + lead, rate);
                ea += (0..3)
                    .map(|a| (ha[lead - 1][a] - y[a]).powi(2))
                    .sum::<f64>();
                eo += (0..3)
                    .map(|a| (ho[lead - 1][a] - y[a]).powi(2))
                    .sum::<f64>();
            }
        }
        let w = auto.weights();
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12, "{w:?}");
        // After the change the member with a quarter of the memory re-learns first.
        assert!(w[1] > w[2], "fast {} slow {}", w[1], w[2]);
        assert!(ea <= eo * 1.02, "blend {ea}, default member alone {eo}");
    }
}
