//! A seeded generator of 3-D point-of-interest motion on a beating heart.
//!
//! The paper's porcine sonomicrometry recording is not public, so armc ships motion
//! built from what is known of it and of the physiology (sources on each field):
//! a heartbeat Fourier series in a cardiac phase driven by a stochastic beat-to-beat
//! interval coupled to respiration, a short fast (systolic) phase each beat, a
//! ventilator-driven respiration, and sensor noise. Positions in mm, time in s.

use super::HeartData;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// A change of heart rate during the record.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum RateChange {
    /// Jump to `bpm` at time `at` (s).
    Step { at: f64, bpm: f64 },
    /// Go linearly to `bpm` between `from` and `to` (s).
    Ramp { from: f64, to: f64, bpm: f64 },
}

/// Everything the generator uses; defaults in [`HeartParams::default`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
// A misspelt key is an error, not a setting silently left at its default.
#[serde(deny_unknown_fields)]
pub struct HeartParams {
    /// Seed of every random draw. Default 1.
    pub seed: u64,
    /// Length of the record, s. Default 60 (range 1 to 3600).
    pub duration: f64,
    /// Sample rate, Hz. Default 2000, the control rate of the paper's test bed (range 10,
    /// a slow camera, to 100000).
    pub sample_rate: f64,
    /// Mean heart rate, beats per minute. Default 120 (2 Hz, the paper's porcine data;
    /// anaesthetized subjects 50 to 120).
    pub heart_rate_bpm: f64,
    /// Beat-to-beat interval SD, s, of an AR(1) process (coefficient `rr_ar`). Default
    /// 0.03 (20 to 50 ms is the range asked for).
    pub rr_sd: f64,
    /// AR(1) coefficient of the interval fluctuations. Default 0.5.
    pub rr_ar: f64,
    /// Respiratory sinus arrhythmia: interval modulation amplitude, s. Default 0.01.
    pub rsa: f64,
    /// Ventilator rate, Hz. Default 0.3 (0.2 to 0.4).
    pub resp_rate: f64,
    /// Fraction of a breath spent in inspiration (ventilator I:E = 1:2). Default 1/3.
    pub inspiration_fraction: f64,
    /// Respiratory excursion peak to peak per axis, mm. Default (1.3, 4.9, 1.0): 4.9 mm
    /// caudal (2.4 to 8.0) and 1.3 mm anterior, Shechter et al., IEEE TMI 2004.
    pub resp_amplitude: [f64; 3],
    /// Heartbeat excursion peak to peak per axis, mm. Default (3.0, 5.0, 2.5).
    pub beat_amplitude: [f64; 3],
    /// Relative magnitude of the harmonics of the beat (first five dominant, as in the
    /// paper's spectrum). Default 1, 0.55, 0.35, 0.22, 0.14, 0.05, 0.03, 0.02.
    pub harmonics: Vec<f64>,
    /// Duration of the fast systolic phase, s. Default 0.1 (coronary rest periods last
    /// only 65 to 112 ms, Shechter et al., Med Phys 2005).
    pub fast_phase: f64,
    /// Displacement during the fast phase per axis, mm. Default (0.8, 1.2, 0.6).
    pub fast_amplitude: [f64; 3],
    /// Systole as a fraction of the mean interval (stays near constant when the rate
    /// changes; diastole absorbs the change). Default 0.4.
    pub systole_fraction: f64,
    /// Sensor noise SD per axis, mm. Default 0.07 (0.05 to 0.1).
    pub noise_sd: f64,
    /// Probability that a beat is premature (an arrhythmic beat: 60% interval, a
    /// compensatory pause after, 70% amplitude). Default 0.
    pub arrhythmia_probability: f64,
    /// Heart-rate changes. Default none.
    pub rate_changes: Vec<RateChange>,
    /// Mean number of sensor dropouts per minute (NaN samples). Default 0.
    pub dropouts_per_minute: f64,
    /// Mean dropout length, s (exponential). Default 0.05.
    pub dropout_length: f64,
}

impl Default for HeartParams {
    fn default() -> Self {
        HeartParams {
            seed: 1,
            duration: 60.0,
            sample_rate: 2000.0,
            heart_rate_bpm: 120.0,
            rr_sd: 0.03,
            rr_ar: 0.5,
            rsa: 0.01,
            resp_rate: 0.3,
            inspiration_fraction: 1.0 / 3.0,
            resp_amplitude: [1.3, 4.9, 1.0],
            beat_amplitude: [3.0, 5.0, 2.5],
            harmonics: vec![1.0, 0.55, 0.35, 0.22, 0.14, 0.05, 0.03, 0.02],
            fast_phase: 0.1,
            fast_amplitude: [0.8, 1.2, 0.6],
            systole_fraction: 0.4,
            noise_sd: 0.07,
            arrhythmia_probability: 0.0,
            rate_changes: Vec::new(),
            dropouts_per_minute: 0.0,
            dropout_length: 0.05,
        }
    }
}

impl HeartParams {
    /// Check ranges; the reason if a value makes no sense.
    pub fn validate(&self) -> Result<(), String> {
        let check = |ok: bool, what: &str| if ok { Ok(()) } else { Err(what.to_string()) };
        check(
            (1.0..=3600.0).contains(&self.duration),
            "duration must be in [1, 3600] s",
        )?;
        check(
            (10.0..=100_000.0).contains(&self.sample_rate),
            "sample rate must be in [10, 100000] Hz (a 25 Hz camera to a 2 kHz encoder loop)",
        )?;
        check(
            (30.0..=240.0).contains(&self.heart_rate_bpm),
            "heart rate must be in [30, 240] bpm",
        )?;
        check(
            (0.0..=0.2).contains(&self.rr_sd),
            "rr_sd must be in [0, 0.2] s",
        )?;
        check((0.0..1.0).contains(&self.rr_ar), "rr_ar must be in [0, 1)")?;
        check(
            (0.05..=1.0).contains(&self.resp_rate),
            "resp_rate must be in [0.05, 1] Hz",
        )?;
        check(
            (0.1..=0.9).contains(&self.inspiration_fraction),
            "inspiration_fraction must be in [0.1, 0.9]",
        )?;
        check(
            (0.0..=1.0).contains(&self.noise_sd),
            "noise_sd must be in [0, 1] mm",
        )?;
        check(
            (0.0..=0.5).contains(&self.arrhythmia_probability),
            "arrhythmia probability must be in [0, 0.5]",
        )?;
        check(
            !self.harmonics.is_empty() && self.harmonics.len() <= 20,
            "1 to 20 harmonics",
        )?;
        check(
            (0.01..=0.3).contains(&self.fast_phase),
            "fast_phase must be in [0.01, 0.3] s",
        )?;
        check(
            (0.1..=0.7).contains(&self.systole_fraction),
            "systole_fraction must be in [0.1, 0.7]",
        )?;
        check(
            (0.0..=600.0).contains(&self.dropouts_per_minute),
            "dropouts per minute must be in [0, 600]",
        )?;
        check(
            self.dropout_length > 0.0 && self.dropout_length <= 10.0,
            "dropout_length must be in (0, 10] s",
        )?;
        // The file it makes stays one every reader takes (a record over 512 MiB is
        // refused; about 60 bytes a row): 3600 s at 100 kHz would be 21 GB.
        check(
            self.duration * self.sample_rate * 60.0 <= super::MAX_RECORD_BYTES as f64,
            "duration x sample rate must stay under 8.9 M samples (the 512 MiB a record may have)",
        )?;
        // Amplitudes in mm, as a heart moves: every finite, none negative, at most 100.
        let mm = |v: &[f64]| v.iter().all(|x| x.is_finite() && (0.0..=100.0).contains(x));
        check(
            mm(&self.beat_amplitude),
            "beat_amplitude must be in [0, 100] mm",
        )?;
        check(
            mm(&self.resp_amplitude),
            "resp_amplitude must be in [0, 100] mm",
        )?;
        check(
            mm(&self.fast_amplitude),
            "fast_amplitude must be in [0, 100] mm",
        )?;
        check(
            self.harmonics
                .iter()
                .all(|x| x.is_finite() && x.abs() <= 10.0),
            "harmonics must be in [-10, 10] (relative weights)",
        )?;
        check(
            self.rsa.is_finite() && (0.0..=0.5).contains(&self.rsa),
            "rsa must be in [0, 0.5]",
        )?;
        for c in &self.rate_changes {
            let bpm = match *c {
                RateChange::Step { bpm, at } => {
                    check(at.is_finite(), "a rate step's time must be finite")?;
                    bpm
                }
                RateChange::Ramp { from, to, bpm } => {
                    check(
                        from.is_finite() && to.is_finite() && from < to,
                        "a ramp must end after it starts",
                    )?;
                    bpm
                }
            };
            check(
                (30.0..=240.0).contains(&bpm),
                "rate changes must go to [30, 240] bpm",
            )?;
        }
        Ok(())
    }

    /// The scheduled mean interval (s) at time `t`, after the rate changes.
    fn mean_interval(&self, t: f64) -> f64 {
        let mut bpm = self.heart_rate_bpm;
        for c in &self.rate_changes {
            match *c {
                RateChange::Step { at, bpm: b } if t >= at => bpm = b,
                RateChange::Ramp { from, to, bpm: b } if t >= from => {
                    let f = ((t - from) / (to - from)).min(1.0);
                    bpm += f * (b - bpm);
                }
                _ => {}
            }
        }
        60.0 / bpm
    }
}

/// A generated record and what made it.
#[derive(Debug, Clone)]
pub struct Generated {
    pub data: HeartData,
    /// Beat onset times (the R-waves an ECG would give), s.
    pub beats: Vec<f64>,
    /// Which beats were premature.
    pub premature: Vec<bool>,
    /// The noise-free position, mm (for the exact-future reference).
    pub clean: Vec<[f64; 3]>,
}

/// The respiratory waveform in [0, 1] for a breath phase in [0, 1): a cosine warped
/// so that inspiration takes `fi` of the breath (mostly one harmonic).
fn breath(phase: f64, fi: f64) -> f64 {
    let w = if phase < fi {
        0.5 * phase / fi
    } else {
        0.5 + 0.5 * (phase - fi) / (1.0 - fi)
    };
    0.5 - 0.5 * (2.0 * PI * w).cos()
}

/// Smooth step from 0 to 1 over [0, 1] (raised cosine).
fn smooth_step(x: f64) -> f64 {
    if x <= 0.0 {
        0.0
    } else if x >= 1.0 {
        1.0
    } else {
        0.5 - 0.5 * (PI * x).cos()
    }
}

/// Generate a record.
pub fn generate(p: &HeartParams) -> Result<Generated, String> {
    p.validate()?;
    let mut rng = ChaCha8Rng::seed_from_u64(p.seed);
    let std = Normal::new(0.0, 1.0).expect("unit normal");
    let n = (p.duration * p.sample_rate).round() as usize + 1;
    let dt = 1.0 / p.sample_rate;

    // Beat shape: per axis, the harmonics with seeded phases, normalised to a peak-to-
    // peak of 1 so beat_amplitude is what it says.
    let nh = p.harmonics.len();
    let phases: Vec<[f64; 3]> = (0..nh)
        .map(|_| [0; 3].map(|_| rng.random::<f64>() * 2.0 * PI))
        .collect();
    let shape = |axis: usize, phi: f64| -> f64 {
        (0..nh)
            .map(|h| p.harmonics[h] * (2.0 * PI * (h + 1) as f64 * phi + phases[h][axis]).cos())
            .sum::<f64>()
    };
    let mut scale = [0.0; 3];
    for (axis, s) in scale.iter_mut().enumerate() {
        let vals: Vec<f64> = (0..1000).map(|i| shape(axis, i as f64 / 1000.0)).collect();
        let (lo, hi) = vals
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        *s = p.beat_amplitude[axis] / (hi - lo);
    }

    // Beat onsets: an AR(1) interval process plus respiratory sinus arrhythmia, around
    // the scheduled mean; premature beats with a compensatory pause.
    let mut beats = vec![-rng.random::<f64>() * p.mean_interval(0.0)];
    let mut premature = vec![false];
    let mut ar = 0.0;
    let innovation = p.rr_sd * (1.0 - p.rr_ar * p.rr_ar).sqrt();
    let mut pause_due = false;
    while *beats.last().expect("one beat") < p.duration + 2.0 {
        let t = *beats.last().expect("one beat");
        let mean = p.mean_interval(t);
        ar = p.rr_ar * ar + innovation * std.sample(&mut rng);
        let resp_phase = (t * p.resp_rate).rem_euclid(1.0);
        let mut rr = mean + ar + p.rsa * (2.0 * PI * resp_phase).sin();
        let is_premature = !pause_due && rng.random::<f64>() < p.arrhythmia_probability;
        if is_premature {
            rr = 0.6 * mean;
        } else if pause_due {
            rr = 1.4 * mean;
        }
        pause_due = is_premature;
        beats.push(t + rr.max(0.25 * mean));
        premature.push(is_premature);
    }

    // Dropouts: a Poisson number of intervals of exponential length.
    let mut dropped = vec![false; n];
    if p.dropouts_per_minute > 0.0 {
        let mut t = 0.0;
        let rate = p.dropouts_per_minute / 60.0;
        loop {
            t += -(1.0 - rng.random::<f64>()).ln() / rate;
            if t >= p.duration {
                break;
            }
            let len = -(1.0 - rng.random::<f64>()).ln() * p.dropout_length;
            let (a, b) = (
                (t * p.sample_rate) as usize,
                ((t + len) * p.sample_rate) as usize,
            );
            for d in dropped.iter_mut().take(b.min(n - 1) + 1).skip(a) {
                *d = true;
            }
        }
    }

    let resp_phase0 = rng.random::<f64>();
    let mut t_out = Vec::with_capacity(n);
    let mut clean = Vec::with_capacity(n);
    let mut noisy = Vec::with_capacity(n);
    let mut k = 0; // current beat
    for (i, &drop) in dropped.iter().enumerate() {
        let t = i as f64 * dt;
        while beats[k + 1] <= t {
            k += 1;
        }
        let (t0, t1) = (beats[k], beats[k + 1]);
        let rr = t1 - t0;
        // Cardiac phase: systole lasts about systole_fraction of the mean interval,
        // diastole takes up the rest of this beat's interval.
        let sys = (p.systole_fraction * p.mean_interval(t0)).min(0.8 * rr);
        let tau = t - t0;
        let phi = if tau < sys {
            p.systole_fraction * tau / sys
        } else {
            p.systole_fraction + (1.0 - p.systole_fraction) * (tau - sys) / (rr - sys)
        };
        let amp = if premature[k] { 0.7 } else { 1.0 };
        // Fast phase: a quick displacement at the start of systole that relaxes over
        // the rest of the beat, so each beat has one sharp velocity peak.
        let fast = smooth_step(tau / p.fast_phase)
            * (1.0 - smooth_step((tau - p.fast_phase) / (rr - p.fast_phase)));
        let b = breath(
            (resp_phase0 + t * p.resp_rate).rem_euclid(1.0),
            p.inspiration_fraction,
        );
        let mut c = [0.0; 3];
        for axis in 0..3 {
            c[axis] = amp * (scale[axis] * shape(axis, phi) + p.fast_amplitude[axis] * fast)
                + p.resp_amplitude[axis] * (b - 0.5);
        }
        let y = if drop {
            [f64::NAN; 3]
        } else {
            c.map(|v| v + p.noise_sd * std.sample(&mut rng))
        };
        t_out.push(t);
        clean.push(c);
        noisy.push(y);
    }
    let keep = |v: &[f64]| -> Vec<f64> {
        v.iter()
            .copied()
            .filter(|&t| (0.0..=p.duration).contains(&t))
            .collect()
    };
    let premature_kept = beats
        .iter()
        .zip(&premature)
        .filter(|(t, _)| (0.0..=p.duration).contains(*t))
        .map(|(_, &b)| b)
        .collect();
    Ok(Generated {
        data: HeartData::new(t_out, noisy).expect("the generator makes a constant rate"),
        beats: keep(&beats),
        premature: premature_kept,
        clean,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> HeartParams {
        HeartParams {
            duration: 20.0,
            ..HeartParams::default()
        }
    }

    #[test]
    fn same_seed_same_record_other_seed_other_record() {
        let a = generate(&small()).unwrap();
        let b = generate(&small()).unwrap();
        assert_eq!(a.data.p, b.data.p);
        let c = generate(&HeartParams { seed: 2, ..small() }).unwrap();
        assert_ne!(a.data.p, c.data.p);
    }

    #[test]
    fn rate_amplitude_and_noise_are_as_asked() {
        let g = generate(&small()).unwrap();
        assert_eq!(g.data.len(), 40_001);
        assert!((g.data.sample_rate - 2000.0).abs() < 1e-9);
        // Mean interval 0.5 s, beat-to-beat SD near 30 ms (plus the RSA).
        let rr: Vec<f64> = g.beats.windows(2).map(|w| w[1] - w[0]).collect();
        let mean = rr.iter().sum::<f64>() / rr.len() as f64;
        let sd = (rr.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / rr.len() as f64).sqrt();
        assert!((mean - 0.5).abs() < 0.02, "{mean}");
        assert!((0.015..0.06).contains(&sd), "{sd}");
        // Noise: the difference to the clean signal.
        let e: Vec<f64> = g
            .data
            .p
            .iter()
            .zip(&g.clean)
            .map(|(y, c)| y[1] - c[1])
            .collect();
        let sd_e = (e.iter().map(|v| v * v).sum::<f64>() / e.len() as f64).sqrt();
        assert!((sd_e - 0.07).abs() < 0.005, "{sd_e}");
        // Excursion of a few mm on each axis, largest on y.
        let range = |a: usize| {
            let v: Vec<f64> = g.clean.iter().map(|c| c[a]).collect();
            v.iter().cloned().fold(f64::MIN, f64::max) - v.iter().cloned().fold(f64::MAX, f64::min)
        };
        assert!(range(1) > range(0) && range(1) > range(2));
        assert!((4.0..15.0).contains(&range(1)), "{}", range(1));
    }

    #[test]
    fn rate_step_changes_the_interval() {
        let p = HeartParams {
            rate_changes: vec![RateChange::Step {
                at: 10.0,
                bpm: 90.0,
            }],
            rr_sd: 0.0,
            rsa: 0.0,
            ..small()
        };
        let g = generate(&p).unwrap();
        let rr: Vec<(f64, f64)> = g.beats.windows(2).map(|w| (w[0], w[1] - w[0])).collect();
        assert!(rr
            .iter()
            .filter(|(t, _)| *t < 9.0)
            .all(|(_, r)| (r - 0.5).abs() < 1e-9));
        assert!(rr
            .iter()
            .filter(|(t, _)| *t > 10.0)
            .all(|(_, r)| (r - 60.0 / 90.0).abs() < 1e-9));
    }

    #[test]
    fn arrhythmia_and_dropouts() {
        let p = HeartParams {
            arrhythmia_probability: 0.2,
            dropouts_per_minute: 30.0,
            ..small()
        };
        let g = generate(&p).unwrap();
        assert!(g.premature.iter().filter(|&&b| b).count() >= 2);
        let nan = g.data.p.iter().filter(|y| y[0].is_nan()).count();
        assert!(nan > 100, "{nan}");
        assert!(g.clean.iter().all(|c| c[0].is_finite()));
    }

    #[test]
    fn bad_parameters_are_refused() {
        let p = HeartParams {
            heart_rate_bpm: 500.0,
            ..small()
        };
        assert!(generate(&p).unwrap_err().contains("heart rate"));
    }
}
