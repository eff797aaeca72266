//! Band-limited resampling of a record to another constant rate (the loop's 2 kHz):
//! Lanczos interpolation, the sinc kernel of an ideal band-limited reconstruction
//! windowed by a wider sinc, `LANCZOS_A` lobes either side. It passes the band a heart
//! record carries (the heartbeat's harmonics up to about 0.7 of the record's Nyquist
//! frequency) to a small error (tested: 1.6 um on a 3.7 mm signal with content up to
//! 0.72 of Nyquist, 4e-4 of its amplitude) and
//! reproduces the input samples exactly where output instants fall on them.
//!
//! Dropouts: an output next to a missing input sample is missing too; missing (and,
//! at the ends, absent) samples further out are left out of the sum and the weights
//! of the rest renormalized, as the decimator of [`crate::multirate`] does.

use super::HeartData;

/// Lobes of the Lanczos kernel on each side (8 input samples each way).
pub const LANCZOS_A: usize = 8;

fn sinc(x: f64) -> f64 {
    if x == 0.0 {
        1.0
    } else {
        let px = std::f64::consts::PI * x;
        px.sin() / px
    }
}

/// The Lanczos kernel L(x) = sinc(x) sinc(x / a) for |x| < a, 0 outside.
pub fn lanczos(x: f64) -> f64 {
    let a = LANCZOS_A as f64;
    if x.abs() >= a {
        0.0
    } else {
        sinc(x) * sinc(x / a)
    }
}

/// Interpolate the series `get(i)` (i < n) at fractional index `x`; NaN where a
/// neighbour is missing.
fn at(n: usize, x: f64, get: impl Fn(usize) -> f64) -> f64 {
    let i0 = x.floor();
    let frac = x - i0;
    let i0 = i0 as isize;
    if frac < 1e-12 {
        return if (0..n as isize).contains(&i0) {
            get(i0 as usize)
        } else {
            f64::NAN
        };
    }
    let near = |i: isize| (0..n as isize).contains(&i) && !get(i as usize).is_nan();
    if !near(i0) || !near(i0 + 1) {
        return f64::NAN;
    }
    let a = LANCZOS_A as isize;
    let (mut acc, mut wsum) = (0.0, 0.0);
    for i in (i0 - a + 1)..=(i0 + a) {
        if !near(i) {
            continue;
        }
        let w = lanczos(x - i as f64);
        acc += w * get(i as usize);
        wsum += w;
    }
    acc / wsum
}

/// The most values (samples x (time, POI and further channels)) a resampled record
/// may hold: 2^27, 1 GiB of numbers (an hour at 2 kHz with 12 further channels is
/// 115 M). A file of three rows a day apart would otherwise ask for hundreds of GB
/// and abort the host.
pub const MAX_RESAMPLED_VALUES: usize = 1 << 27;

impl HeartData {
    /// The record at `rate` Hz from its first to its last sample time, POI and every
    /// further channel, by Lanczos interpolation. The same record if it is at that rate.
    pub fn resampled(&self, rate: f64) -> Result<HeartData, String> {
        if !(rate.is_finite() && rate > 0.0) {
            return Err(format!("resampling rate {rate} Hz must be > 0"));
        }
        if (self.sample_rate - rate).abs() <= 1e-9 * rate {
            return Ok(self.clone());
        }
        let n = self.len();
        let t0 = self.t[0];
        let nc = self.channel_count();
        let samples = (self.duration() * rate + 1e-9).floor() + 1.0;
        let values = samples * (4 + nc) as f64;
        if values.is_nan() || values > MAX_RESAMPLED_VALUES as f64 {
            return Err(format!(
                "the record is {:.6} s long: at {rate} Hz that is {samples:.0} samples of {} values, \
                 more than the {MAX_RESAMPLED_VALUES} values a resampled record may hold",
                self.duration(),
                4 + nc
            ));
        }
        let out_n = samples as usize;
        let ratio = self.sample_rate / rate;
        let room = |v: &mut Vec<_>, n: usize| {
            v.try_reserve_exact(n)
                .map_err(|_| format!("resampling to {rate} Hz: {n} values do not fit in memory"))
        };
        let (mut t, mut p, mut ch) = (Vec::new(), Vec::new(), Vec::new());
        room(&mut t, out_n)?;
        p.try_reserve_exact(out_n).map_err(|_| {
            format!("resampling to {rate} Hz: {out_n} samples do not fit in memory")
        })?;
        room(&mut ch, out_n * nc)?;
        for k in 0..out_n {
            let x = k as f64 * ratio;
            t.push(t0 + k as f64 / rate);
            p.push([0, 1, 2].map(|a| at(n, x, |i| self.p[i][a])));
            for c in 0..nc {
                ch.push(at(n, x, |i| self.channels[i * nc + c]));
            }
        }
        HeartData::new(t, p)?.with_channels(self.channel_names.clone(), ch)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// A heart-like band-limited signal: 1.5 Hz and harmonics up to 9 Hz (0.72 of
    /// the 12.5 Hz Nyquist frequency of a 25 Hz record), in mm.
    fn signal(t: f64) -> f64 {
        [(1.0, 2.0), (2.0, 1.0), (3.0, 0.5), (6.0, 0.2)]
            .iter()
            .map(|(h, a)| a * (2.0 * PI * 1.5 * h * t + h).sin())
            .sum()
    }

    #[test]
    fn a_short_file_of_a_long_record_is_refused_before_anything_is_allocated() {
        // Three rows 10^7 s apart: 320 GB at 2 kHz (this aborted the host).
        let d = HeartData::new(vec![0.0, 1e7, 2e7], vec![[1.0; 3], [2.0; 3], [3.0; 3]]).unwrap();
        let e = d.resampled(2000.0).unwrap_err();
        assert!(e.contains("values a resampled record may hold"), "{e}");
        // An hour at 2 kHz still resamples (the limit is not in the way of real use).
        let hour = HeartData::new(
            vec![0.0, 1800.0, 3600.0],
            vec![[1.0; 3], [2.0; 3], [3.0; 3]],
        )
        .unwrap();
        assert_eq!(hour.resampled(2000.0).unwrap().len(), 7_200_001);
    }

    fn record(rate: f64, seconds: f64) -> HeartData {
        let n = (seconds * rate) as usize + 1;
        let t: Vec<f64> = (0..n).map(|i| i as f64 / rate).collect();
        let p = t
            .iter()
            .map(|&t| [signal(t), -signal(t), 0.5 * signal(t)])
            .collect();
        let ch = t.iter().map(|&t| 10.0 * signal(t + 0.1)).collect();
        HeartData::new(t, p)
            .unwrap()
            .with_channels(vec!["ecg".into()], ch)
            .unwrap()
    }

    #[test]
    fn a_25_hz_record_comes_to_2_khz_within_its_band() {
        let r = record(25.0, 20.0).resampled(2000.0).unwrap();
        assert!((r.sample_rate - 2000.0).abs() < 1e-6);
        assert_eq!(r.len(), 40_001);
        assert_eq!(r.channel_names, vec!["ecg".to_string()]);
        let amplitude = 3.7; // the sum of the components' amplitudes
        let mut worst: f64 = 0.0;
        for i in 0..r.len() {
            let t = r.t[i];
            if !(1.0..19.0).contains(&t) {
                continue; // the ends lack half the kernel
            }
            worst = worst.max((r.p[i][0] - signal(t)).abs());
            worst = worst.max((r.channels_of(i)[0] - 10.0 * signal(t + 0.1)).abs() / 10.0);
        }
        // Measured 1.6e-3 mm (4.3e-4 of the amplitude).
        assert!(worst < 1e-3 * amplitude, "worst error {worst} mm");
        // Where an output instant falls on an input sample, it is that sample.
        assert_eq!(r.p[80], record(25.0, 20.0).p[1]);
    }

    #[test]
    fn dropouts_stay_dropouts_and_do_not_spread_far() {
        let mut d = record(25.0, 4.0);
        d.p[50] = [f64::NAN; 3];
        let r = d.resampled(2000.0).unwrap();
        // Around input 50 (t = 2 s) the outputs between samples 49 and 51 are missing,
        // and only those.
        let missing: Vec<f64> = (0..r.len())
            .filter(|&i| r.p[i][0].is_nan())
            .map(|i| r.t[i])
            .collect();
        assert!(missing.first().unwrap() > &1.96 && missing.last().unwrap() < &2.04);
        assert!(
            missing.len() > 100 && missing.len() < 160,
            "{}",
            missing.len()
        );
    }
}
