//! `rls-bank`, the default predictor: a bank of RLS models of different structure run
//! side by side and blended at each lead time by their recent error there, so the
//! structure a record wants (a short or a long history, positions or increments, the
//! further points' centroid, or holding the last sample) is chosen from the data as
//! it runs, at any rate.
//!
//! Every member regresses on its channels' past (the POI, and with further points
//! their centroid) at lags spread over a history in seconds, with a bias, in units
//! normalized per channel over the first [`SCALE_S`] (so a prior means the same at 25
//! Hz and at 133 Hz); its horizon is its one-step model iterated. Each member's
//! squared 3-D error at each lead is averaged over [`BLEND_S`]; at each lead the
//! members are weighted by (least error / their error)^[`BLEND_Q`]. The members and
//! every setting were chosen by leave-one-out over records and points (see the guide,
//! `docs/predictors.md`).

use super::gate::CycleGate;
use super::Predictor;
use crate::rls::{Rls, RlsSettings};

/// What a group of regressors takes its channels' past as.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Basis {
    /// The positions at the lags, about the record's first sample.
    Position,
    /// The mean increment between successive lags (dense lags: each increment).
    Increment,
}

/// What a member predicts one sample ahead.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Target {
    /// The next increment (zero weights hold the last sample).
    Increment,
    /// The next position about the first sample.
    Position,
}

/// One group of a member's regressors: whose past, how far back, at most how many lags.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Group {
    /// The further points' centroid (channels 3..6) instead of the POI.
    pub centroid: bool,
    /// History, s.
    pub history_s: f64,
    /// The most lags (a bound on the cost at fast rates).
    pub taps: usize,
}

/// A member of the bank.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MemberSpec {
    pub name: &'static str,
    pub groups: &'static [Group],
    pub basis: Basis,
    pub target: Target,
    /// Sectors of the cardiac cycle gate (0: not gated).
    pub bins: usize,
    /// P(0) = p0 I, in normalized units.
    pub p0: f64,
}

const fn poi(history_s: f64, taps: usize) -> Group {
    Group {
        centroid: false,
        history_s,
        taps,
    }
}

const SURFACE: &[Group] = &[
    poi(0.16, 4),
    Group {
        centroid: true,
        history_s: 1.0,
        taps: 24,
    },
];

/// The members: three VARs of the POI's positions over a short, a middle and a long
/// history and two of its increments (what an in-vivo record favoured: no level to
/// revert to); with further points, the POI's short past and their centroid's long one
/// (their noise averages out), once gated by the phase of the cycle (`rls-surface`'s
/// structure) and once not (what drifting records favour); holding the last sample is
/// a member too. Chosen by leave-one-out over records and points (docs/predictors.md).
pub const MEMBERS: [MemberSpec; 7] = [
    MemberSpec {
        name: "var0.08",
        groups: &[poi(0.08, 33)],
        basis: Basis::Position,
        target: Target::Increment,
        bins: 0,
        p0: 100.0,
    },
    MemberSpec {
        name: "var0.32",
        groups: &[poi(0.32, 24)],
        basis: Basis::Position,
        target: Target::Increment,
        bins: 0,
        p0: 100.0,
    },
    MemberSpec {
        name: "var1.32",
        groups: &[poi(1.32, 33)],
        basis: Basis::Position,
        target: Target::Increment,
        bins: 0,
        p0: 100.0,
    },
    MemberSpec {
        name: "inc0.16",
        groups: &[poi(0.16, 16)],
        basis: Basis::Increment,
        target: Target::Increment,
        bins: 0,
        p0: 100.0,
    },
    MemberSpec {
        name: "inc0.64",
        groups: &[poi(0.64, 16)],
        basis: Basis::Increment,
        target: Target::Increment,
        bins: 0,
        p0: 100.0,
    },
    MemberSpec {
        name: "surface",
        groups: SURFACE,
        basis: Basis::Position,
        target: Target::Position,
        bins: 8,
        p0: 30.0,
    },
    MemberSpec {
        name: "centroid",
        groups: SURFACE,
        basis: Basis::Position,
        target: Target::Increment,
        bins: 0,
        p0: 100.0,
    },
];

/// The members' forgetting time constant, s: lambda = exp(-1 / (memory x rate)).
pub const MEMORY_S: f64 = 40.0;
/// The stretch the per-channel scales are taken from, s (then frozen).
pub const SCALE_S: f64 = 1.0;
/// The time constant of each member's error average at each lead, s.
pub const BLEND_S: f64 = 0.5;
/// The blend's sharpness: weight (least error / own error)^BLEND_Q.
pub const BLEND_Q: i32 = 4;
/// How lags spread over a history longer than the taps: l_i = 1 + (H - 1) (i / (K -
/// 1))^LAG_GAMMA, denser near now.
pub const LAG_GAMMA: f64 = 1.5;
/// The leads the blend scores, s (at least [`MIN_SCORED`] samples): longer leads take
/// the weights of the last.
pub const SCORED_S: f64 = 0.15;
pub const MIN_SCORED: usize = 3;

/// Lags over `history_s` at `rate`: dense 1..H when H fits `taps`, else `taps` lags
/// spread by [`LAG_GAMMA`] from 1 to H.
pub fn lags_for(history_s: f64, rate: f64, taps: usize) -> Vec<usize> {
    let h = ((history_s * rate).round() as usize).max(1);
    let k = taps.max(1);
    if h <= k {
        return (1..=h).collect();
    }
    let mut v: Vec<usize> = (0..k)
        .map(|i| {
            1 + ((h - 1) as f64 * (i as f64 / (k - 1).max(1) as f64).powf(LAG_GAMMA)).round()
                as usize
        })
        .collect();
    for i in 1..k {
        v[i] = v[i].max(v[i - 1] + 1);
    }
    v
}

/// One regressor entry: channel `ch` between lags `a` and `b` (positions: lag `b`),
/// and what turns the samples into it once the scales are known: (x - off) mult for a
/// position, (x_a - x_b) mult for a mean increment (no division on the hot path).
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
struct Term {
    ch: usize,
    a: usize,
    b: usize,
    off: f64,
    mult: f64,
}

/// A member running: its regressor terms, filters (one per gate sector), and work space.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Member {
    name: String,
    #[serde(with = "fmu_state::live")]
    terms: Vec<Term>,
    basis: Basis,
    target: Target,
    /// The channels it models (and so predicts in its horizon): 0..3 or 0..6.
    outputs: usize,
    filters: Vec<Rls>,
    gated: bool,
    /// The oldest lag it needs (`Increment`: the one before it too).
    span: usize,
    #[serde(with = "fmu_state::live")]
    phi: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    z: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    err: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    out: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    out2: Vec<f64>,
    /// The iterated horizon: the last span + 1 samples then the predictions, channels
    /// interleaved (oldest first).
    #[serde(with = "fmu_state::grows")]
    work: Vec<f64>,
    /// Its predictions of the POI for leads 1..=horizon made at the newest sample.
    #[serde(with = "fmu_state::grows")]
    now: Vec<[f64; 3]>,
}

/// The bank.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct BankPredictor {
    rate: f64,
    /// Channels of a sample: 3 (the POI) or 6 (and the further points' centroid).
    channels: usize,
    /// Further points given with each sample (x, y, z each); 0: none.
    points: usize,
    members: Vec<Member>,
    gate: Option<CycleGate>,
    /// The last `depth` samples of the channels, mm, a doubled ring newest first.
    depth: usize,
    #[serde(with = "fmu_state::live")]
    ring: Vec<f64>,
    #[serde(with = "fmu_state::count")]
    head: usize,
    /// Samples seen (complete or imputed) and since the last imputed POI / centroid.
    #[serde(with = "fmu_state::count")]
    seen: usize,
    #[serde(with = "fmu_state::count")]
    real_poi: usize,
    #[serde(with = "fmu_state::count")]
    real_centroid: usize,
    /// The first sample (the origin of positions) and the per-channel scales: RMS
    /// increment and RMS deviation from the origin over the first `scale_n` samples.
    #[serde(with = "fmu_state::live")]
    origin: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    sum_inc: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    sum_dev: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    s_inc: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    s_pos: Vec<f64>,
    scale_n: usize,
    /// Leads scored, and the horizon predicted at each sample (>= scored).
    scored: usize,
    #[serde(with = "fmu_state::count")]
    horizon: usize,
    /// Predictions made at each of the last `scored` samples, per member and hold
    /// (member-major, `scored + 1` slots of `scored` leads), whether each slot holds
    /// one, and each member's error average per lead.
    #[serde(with = "fmu_state::live")]
    made: Vec<[f64; 3]>,
    #[serde(with = "fmu_state::live")]
    made_ok: Vec<bool>,
    #[serde(with = "fmu_state::live")]
    e2: Vec<f64>,
    alpha: f64,
    /// The blended horizon at the newest sample.
    #[serde(with = "fmu_state::grows")]
    blend: Vec<[f64; 3]>,
    #[serde(with = "fmu_state::live")]
    sample: Vec<f64>,
    #[serde(with = "fmu_state::live")]
    frozen: bool,
}

impl BankPredictor {
    /// The bank at `rate` Hz over the POI and, when `points` > 0, the centroid of that
    /// many further points given with each sample (x, y, z each, in order).
    pub fn new(rate: f64, points: usize) -> Self {
        Self::with_members(rate, points, &MEMBERS)
    }

    /// With other members (for studies).
    pub fn with_members(rate: f64, points: usize, specs: &[MemberSpec]) -> Self {
        let channels = if points > 0 { 6 } else { 3 };
        let lambda = (-1.0 / (MEMORY_S * rate)).exp();
        let mut members = Vec::new();
        let mut needs_gate = false;
        for spec in specs {
            if spec.groups.iter().any(|g| g.centroid) && points == 0 {
                continue;
            }
            let mut terms = Vec::new();
            let mut outputs = 3;
            for g in spec.groups {
                let ch0 = if g.centroid { 3 } else { 0 };
                if g.centroid {
                    outputs = 6;
                }
                let lags = lags_for(g.history_s, rate, g.taps);
                let mut prev = 0;
                for &l in &lags {
                    for c in ch0..ch0 + 3 {
                        terms.push(Term {
                            ch: c,
                            a: prev,
                            b: l,
                            off: 0.0,
                            mult: 1.0,
                        });
                    }
                    prev = l;
                }
            }
            let span = terms.iter().map(|t| t.b).max().unwrap_or(1);
            let n = terms.len() + 1;
            let bins = spec.bins.max(1);
            // A gated member's sector sees a sample in 2 of its bins on average:
            // forgetting per sector at the rate a sector is updated.
            let lam = if spec.bins > 0 {
                lambda.powf(0.5 * spec.bins as f64)
            } else {
                lambda
            };
            let settings = RlsSettings {
                lambda: lam,
                delta: 1.0 / spec.p0,
                max_trace_factor: 1.0,
            };
            needs_gate |= spec.bins > 0;
            members.push(Member {
                name: spec.name.to_string(),
                terms,
                basis: spec.basis,
                target: spec.target,
                outputs,
                filters: (0..bins).map(|_| Rls::new(n, outputs, settings)).collect(),
                gated: spec.bins > 0,
                span,
                phi: vec![0.0; n],
                z: vec![0.0; outputs],
                err: vec![0.0; outputs],
                out: vec![0.0; outputs],
                out2: vec![0.0; outputs],
                work: Vec::new(),
                now: Vec::new(),
            });
        }
        let gate_bins = specs.iter().map(|s| s.bins).max().unwrap_or(0);
        let depth = members.iter().map(|m| m.span + 1).max().unwrap_or(2);
        let scored = ((SCORED_S * rate).ceil() as usize).max(MIN_SCORED);
        let count = members.len() + 1;
        let mut b = BankPredictor {
            rate,
            channels,
            points,
            gate: needs_gate.then(|| CycleGate::new(gate_bins, rate)),
            depth,
            ring: vec![0.0; 2 * depth * channels],
            head: 0,
            seen: 0,
            real_poi: 0,
            real_centroid: 0,
            origin: vec![0.0; channels],
            sum_inc: vec![0.0; channels],
            sum_dev: vec![0.0; channels],
            s_inc: vec![1.0; channels],
            s_pos: vec![1.0; channels],
            scale_n: ((SCALE_S * rate).round() as usize).max(2),
            scored,
            horizon: scored,
            made: vec![[0.0; 3]; count * (scored + 1) * scored],
            made_ok: vec![false; count * (scored + 1)],
            e2: vec![0.0; count * scored],
            alpha: (1.0 / (BLEND_S * rate)).min(1.0),
            blend: vec![[0.0; 3]; scored],
            sample: vec![0.0; channels],
            frozen: false,
            members,
        };
        b.size_work();
        b
    }

    /// Room for the current horizon (allocated at creation, and again only if a
    /// longer horizon is asked for).
    fn size_work(&mut self) {
        let (c, h) = (self.channels, self.horizon);
        for m in &mut self.members {
            m.work.resize((m.span + 1 + h) * c, 0.0);
            m.now.resize(h, [0.0; 3]);
        }
        self.blend.resize(h, [0.0; 3]);
    }

    /// The members' names, in order.
    pub fn member_names(&self) -> Vec<String> {
        self.members.iter().map(|m| m.name.clone()).collect()
    }

    /// Channel `c` of the sample `lag` back (1 = the newest).
    fn past(&self, lag: usize, c: usize) -> f64 {
        self.ring[(self.head + lag - 1) * self.channels + c]
    }

    fn push(&mut self, s: &[f64]) {
        let (d, c) = (self.depth, self.channels);
        self.head = (self.head + d - 1) % d;
        let (a, b) = (self.head * c, (self.head + d) * c);
        self.ring[a..a + c].copy_from_slice(s);
        self.ring[b..b + c].copy_from_slice(s);
    }

    /// The sample member `m` predicts from: its history full and the scales known
    /// (it adapts from the sample before, whose target completes the scales).
    fn start(&self, m: &Member) -> usize {
        (m.span + 2).max(self.scale_n)
    }

    fn ready(&self, m: &Member) -> bool {
        self.seen >= self.start(m)
    }

    /// Whether member `m`'s window holds real samples only (it adapts only then).
    fn real(&self, m: &Member) -> bool {
        self.real_poi > m.span + 1 && (m.outputs == 3 || self.real_centroid > m.span + 1)
    }

    /// Fill `phi` with a member's regressor from samples `at(lag, channel)`.
    #[inline(always)]
    fn regressor(terms: &[Term], basis: Basis, phi: &mut [f64], at: impl Fn(usize, usize) -> f64) {
        match basis {
            Basis::Position => {
                for (p, t) in phi.iter_mut().zip(terms) {
                    *p = (at(t.b, t.ch) - t.off) * t.mult;
                }
            }
            Basis::Increment => {
                for (p, t) in phi.iter_mut().zip(terms) {
                    *p = (at(t.a + 1, t.ch) - at(t.b + 1, t.ch)) * t.mult;
                }
            }
        }
        *phi.last_mut().expect("the bias") = 1.0;
    }

    /// The terms' offsets and multipliers from the scales (once they are frozen).
    fn scale_terms(&mut self) {
        for m in &mut self.members {
            for t in &mut m.terms {
                match m.basis {
                    Basis::Position => {
                        t.off = self.origin[t.ch];
                        t.mult = 1.0 / self.s_pos[t.ch];
                    }
                    Basis::Increment => {
                        t.off = 0.0;
                        t.mult = 1.0 / ((t.b - t.a) as f64 * self.s_inc[t.ch]);
                    }
                }
            }
        }
    }

    /// Adapt every member that may to the newest sample `y` (`sample`), from the
    /// window before it.
    fn adapt(&mut self) {
        let sectors = match &self.gate {
            Some(g) if self.seen >= 2 => {
                let p = |lag| [0, 1, 2].map(|c| self.past(lag, c));
                g.sectors(p(1), p(2))
            }
            _ => [(0, 1.0), (0, 0.0)],
        };
        for i in 0..self.members.len() {
            let m = &self.members[i];
            if self.seen + 1 < self.start(m) || !self.real(m) {
                continue;
            }
            let mut m = std::mem::take(&mut self.members[i].phi);
            {
                let me = &self.members[i];
                Self::regressor(&me.terms, me.basis, &mut m, |l, c| self.past(l, c));
            }
            let mut prev = [0.0; 6];
            for (c, v) in prev.iter_mut().enumerate().take(self.channels) {
                *v = self.past(1, c);
            }
            let (origin, s_inc, s_pos, sample) =
                (&self.origin, &self.s_inc, &self.s_pos, &self.sample);
            let me = &mut self.members[i];
            for o in 0..me.outputs {
                me.z[o] = match me.target {
                    Target::Increment => (sample[o] - prev[o]) / s_inc[o],
                    Target::Position => (sample[o] - origin[o]) / s_pos[o],
                };
            }
            if me.gated {
                for (sec, w) in sectors {
                    if w <= 1e-9 {
                        continue;
                    }
                    let r = w.sqrt();
                    m.iter_mut().for_each(|p| *p *= r);
                    me.z.iter_mut().for_each(|z| *z *= r);
                    me.filters[sec].update(&m, &me.z, &mut me.err);
                    m.iter_mut().for_each(|p| *p /= r);
                    me.z.iter_mut().for_each(|z| *z /= r);
                }
            } else {
                me.filters[0].update(&m, &me.z, &mut me.err);
            }
            me.phi = m;
        }
    }

    /// Each member's horizon from the newest sample: its one-step model iterated.
    fn predict_members(&mut self) {
        let (c, h) = (self.channels, self.horizon);
        let newest: [f64; 3] = [0, 1, 2].map(|a| self.past(1, a));
        for i in 0..self.members.len() {
            if !self.ready(&self.members[i]) {
                let me = &mut self.members[i];
                me.now.iter_mut().for_each(|p| *p = newest);
                continue;
            }
            let span = self.members[i].span;
            // The window, oldest first, then the predictions.
            let mut work = std::mem::take(&mut self.members[i].work);
            for k in 0..=span {
                for ch in 0..c {
                    work[k * c + ch] = self.past(span + 1 - k, ch);
                }
            }
            let me = &mut self.members[i];
            let mut phi = std::mem::take(&mut me.phi);
            for step in 0..h {
                let pos = span + step; // the newest row so far
                let at = |lag: usize, ch: usize| work[(pos + 1 - lag) * c + ch];
                Self::regressor(&me.terms, me.basis, &mut phi, at);
                if me.gated {
                    let g = self.gate.as_ref().expect("a gated member has the gate");
                    let row = |r: usize| [work[r * c], work[r * c + 1], work[r * c + 2]];
                    let [(si, wi), (sj, wj)] = g.sectors(row(pos), row(pos - 1));
                    me.filters[si].predict(&phi, &mut me.out);
                    me.filters[sj].predict(&phi, &mut me.out2);
                    for o in 0..me.outputs {
                        me.out[o] = wi * me.out[o] + wj * me.out2[o];
                    }
                } else {
                    me.filters[0].predict(&phi, &mut me.out);
                }
                let next = (pos + 1) * c;
                for ch in 0..c {
                    work[next + ch] = work[pos * c + ch];
                }
                for o in 0..me.outputs {
                    work[next + o] = match me.target {
                        Target::Increment => work[pos * c + o] + me.out[o] * self.s_inc[o],
                        Target::Position => self.origin[o] + me.out[o] * self.s_pos[o],
                    };
                }
                me.now[step] = [work[next], work[next + 1], work[next + 2]];
            }
            me.phi = phi;
            me.work = work;
        }
    }

    /// Score what each member (and holding) said of the newest POI `y` at each lead,
    /// then remember what they say now; blend.
    fn score_and_blend(&mut self, y: Option<[f64; 3]>) {
        let k = self.scored;
        let slots = k + 1;
        let count = self.members.len() + 1;
        let n = self.seen; // this sample's number
        if let (Some(y), false) = (y, self.frozen) {
            for m in 0..count {
                for h in 1..=k.min(n) {
                    let slot = (n - h) % slots;
                    if !self.made_ok[m * slots + slot] {
                        continue;
                    }
                    let p = self.made[(m * slots + slot) * k + h - 1];
                    let e: f64 = (0..3).map(|a| (p[a] - y[a]).powi(2)).sum();
                    let avg = &mut self.e2[m * k + h - 1];
                    *avg += self.alpha * (e - *avg);
                }
            }
        }
        let slot = n % slots;
        let newest: [f64; 3] = [0, 1, 2].map(|a| self.past(1, a));
        for m in 0..count {
            let ok = y.is_some();
            self.made_ok[m * slots + slot] = ok;
            for h in 0..k {
                self.made[(m * slots + slot) * k + h] = if m < self.members.len() {
                    self.members[m].now[h]
                } else {
                    newest
                };
            }
        }
        // The blend at each lead; past the leads scored, with the last lead's weights.
        for h in 0..self.horizon {
            let lead = h.min(k - 1);
            let best = (0..count)
                .map(|m| self.e2[m * k + lead])
                .fold(f64::INFINITY, f64::min);
            let (mut acc, mut wsum) = ([0.0; 3], 0.0);
            for m in 0..count {
                let e = self.e2[m * k + lead];
                let w = ((best + 1e-12) / (e + 1e-12)).powi(BLEND_Q);
                let p = if m < self.members.len() {
                    self.members[m].now[h]
                } else {
                    newest
                };
                for a in 0..3 {
                    acc[a] += w * p[a];
                }
                wsum += w;
            }
            self.blend[h] = acc.map(|v| v / wsum);
        }
    }

    /// The newest sample's channels into `sample`: the POI and the centroid of the
    /// further points present; None for a POI dropout (imputed from the blend).
    fn take(&mut self, y: Option<[f64; 3]>, aux: &[f64]) -> bool {
        let guess = self.blend.first().copied();
        let poi = match (y, guess) {
            (Some(y), _) => {
                self.real_poi += 1;
                y
            }
            (None, Some(g)) if self.seen > 0 => {
                self.real_poi = 0;
                g
            }
            _ => return false,
        };
        self.sample[..3].copy_from_slice(&poi);
        if self.channels == 6 {
            let mut acc = [0.0; 3];
            let mut count = 0;
            for p in 0..self.points {
                let v = aux.get(3 * p..3 * p + 3);
                if let Some(v) = v.filter(|v| v.iter().all(|x| x.is_finite())) {
                    for a in 0..3 {
                        acc[a] += v[a];
                    }
                    count += 1;
                }
            }
            if count > 0 {
                self.real_centroid += 1;
                for (s, a) in self.sample[3..6].iter_mut().zip(acc) {
                    *s = a / count as f64;
                }
            } else {
                // No further point this sample: the centroid held.
                self.real_centroid = 0;
                let held: [f64; 3] = if self.seen > 0 {
                    [3, 4, 5].map(|c| self.past(1, c))
                } else {
                    poi
                };
                self.sample[3..6].copy_from_slice(&held);
            }
        }
        true
    }

    /// The scales from the first `scale_n` samples, then frozen.
    fn learn_scales(&mut self) {
        let c = self.channels;
        if self.seen == 0 {
            self.origin.copy_from_slice(&self.sample[..c]);
        }
        if self.seen >= self.scale_n {
            return;
        }
        for ch in 0..c {
            if self.seen > 0 {
                self.sum_inc[ch] += (self.sample[ch] - self.past(1, ch)).powi(2);
            }
            self.sum_dev[ch] += (self.sample[ch] - self.origin[ch]).powi(2);
        }
        if self.seen + 1 == self.scale_n {
            let n = self.scale_n as f64;
            for ch in 0..c {
                self.s_inc[ch] = (self.sum_inc[ch] / (n - 1.0)).sqrt() + 1e-9;
                self.s_pos[ch] = (self.sum_dev[ch] / n).sqrt() + 1e-9;
            }
            self.scale_terms();
        }
    }
}

impl Predictor for BankPredictor {
    fn name(&self) -> String {
        format!("rls-bank-{}", self.members.len() + 1)
    }

    fn observe(&mut self, y: Option<[f64; 3]>) {
        self.observe_aux(y, &[]);
    }

    fn observe_aux(&mut self, y: Option<[f64; 3]>, aux: &[f64]) {
        if !self.take(y, aux) {
            return;
        }
        self.learn_scales();
        if !self.frozen && self.seen >= 1 {
            self.adapt();
        }
        let before: Option<[f64; 3]> = (self.seen >= 1).then(|| [0, 1, 2].map(|a| self.past(1, a)));
        let s = std::mem::take(&mut self.sample);
        self.push(&s);
        self.sample = s;
        if let (Some(g), Some(b)) = (&mut self.gate, before) {
            g.observe([self.sample[0], self.sample[1], self.sample[2]], b);
        }
        self.predict_members();
        self.score_and_blend(y);
        self.seen += 1;
    }

    fn aux_channels(&self) -> usize {
        3 * self.points
    }

    fn predict(&mut self, out: &mut [[f64; 3]]) {
        if self.seen == 0 {
            out.iter_mut().for_each(|o| *o = [0.0; 3]);
            return;
        }
        if out.len() > self.horizon {
            // A longer horizon than asked so far: room once, the members run again.
            self.horizon = out.len();
            self.size_work();
            self.predict_members();
            let k = self.scored;
            let count = self.members.len() + 1;
            let newest: [f64; 3] = [0, 1, 2].map(|a| self.past(1, a));
            for h in 0..self.horizon {
                let lead = h.min(k - 1);
                let best = (0..count)
                    .map(|m| self.e2[m * k + lead])
                    .fold(f64::INFINITY, f64::min);
                let (mut acc, mut wsum) = ([0.0; 3], 0.0);
                for m in 0..count {
                    let w = ((best + 1e-12) / (self.e2[m * k + lead] + 1e-12)).powi(BLEND_Q);
                    let p = if m < self.members.len() {
                        self.members[m].now[h]
                    } else {
                        newest
                    };
                    for a in 0..3 {
                        acc[a] += w * p[a];
                    }
                    wsum += w;
                }
                self.blend[h] = acc.map(|v| v / wsum);
            }
        }
        out.copy_from_slice(&self.blend[..out.len()]);
    }

    fn freeze(&mut self, frozen: bool) {
        self.frozen = frozen;
    }

    fn check_restored(&self) -> Result<(), String> {
        fmu_state::below("bank head", self.head, self.depth)?;
        if self.horizon < self.scored
            || self.members.iter().any(|m| {
                m.now.len() != self.horizon
                    || m.work.len() != (m.span + 1 + self.horizon) * self.channels
            })
            || self.blend.len() != self.horizon
        {
            return Err(format!(
                "bank horizon {} does not fit its work space",
                self.horizon
            ));
        }
        Ok(())
    }
}
