//! What a record gives past its last sample: a decision, not an accident.

use super::HeartData;

/// Past the end of a record.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum AtEnd {
    /// Hold the last sample (the heart FMU warns once).
    Hold,
    /// Play the record again and again, seamlessly: the last `crossfade` seconds of
    /// every pass (the first included) blend into the `crossfade` seconds after the
    /// start, and the next pass goes on from there, so neither position nor velocity
    /// jumps.
    Loop,
    /// Stop: the heart FMU reports fmi2Terminated, a master ends the run there.
    Stop,
}

impl AtEnd {
    pub const ALL: [AtEnd; 3] = [AtEnd::Hold, AtEnd::Loop, AtEnd::Stop];

    pub fn name(self) -> &'static str {
        match self {
            AtEnd::Hold => "hold",
            AtEnd::Loop => "loop",
            AtEnd::Stop => "stop",
        }
    }

    pub fn parse(s: &str) -> Result<AtEnd, String> {
        AtEnd::ALL
            .into_iter()
            .find(|a| a.name() == s)
            .ok_or_else(|| format!("{s:?}: past its end a record can hold, loop or stop"))
    }

    /// The integer code of the heart FMU's `at_end` parameter (0 hold, 1 loop, 2 stop).
    pub fn code(self) -> i32 {
        match self {
            AtEnd::Hold => 0,
            AtEnd::Loop => 1,
            AtEnd::Stop => 2,
        }
    }

    pub fn from_code(c: i32) -> Option<AtEnd> {
        AtEnd::ALL.into_iter().find(|a| a.code() == c)
    }
}

/// Default crossfade of a looped record, s: a quarter of a 120 bpm beat.
pub const DEFAULT_CROSSFADE: f64 = 0.125;

impl HeartData {
    /// The POI at any time `t` under the end-of-record rule: `at` inside the
    /// record (but for a loop's blended last `crossfade` s); past its end held,
    /// looped, or None (stop). `t` is the time since the record's first sample, s: a
    /// loop plays a record from its start whatever its first time stamp (one cut from
    /// 5 s on, times kept, was followed from its first sample for 5 s).
    pub fn at_extended(&self, t: f64, end: AtEnd, crossfade: f64) -> Option<[f64; 3]> {
        Some(match self.end_map(t, end, crossfade)? {
            Sample::At(tau) => self.at(tau),
            Sample::Mix(a, b, w) => {
                let (a, b) = (self.at(a), self.at(b));
                [0, 1, 2].map(|k| (1.0 - w) * a[k] + w * b[k])
            }
        })
    }

    /// The further channels at time `t` under the same rule, into `out`; false (and
    /// `out` untouched) past the end of a stopped record.
    pub fn channels_at_extended(
        &self,
        t: f64,
        end: AtEnd,
        crossfade: f64,
        out: &mut [f64],
    ) -> bool {
        match self.end_map(t, end, crossfade) {
            None => false,
            Some(Sample::At(tau)) => {
                self.channels_at(tau, out);
                true
            }
            Some(Sample::Mix(a, b, w)) => {
                self.channels_at(a, out);
                for (c, o) in out.iter_mut().enumerate() {
                    let vb = self.channel_at(b, c);
                    *o = (1.0 - w) * *o + w * vb;
                }
                true
            }
        }
    }

    /// Which record time(s) stand for time `t` since the record's first sample.
    fn end_map(&self, t: f64, end: AtEnd, crossfade: f64) -> Option<Sample> {
        let (t0, t_end) = (self.t[0], self.t[self.len() - 1]);
        let t = t0 + t;
        let dt = 1.0 / self.sample_rate;
        // At least a sample, at most half the record (a two-sample record: one sample).
        let fade = crossfade.min(0.5 * (t_end - t0)).max(dt);
        match end {
            AtEnd::Hold => return Some(Sample::At(t)),
            AtEnd::Stop if t > t_end + 1e-9 * dt => return None,
            AtEnd::Stop => return Some(Sample::At(t)),
            AtEnd::Loop if t <= t_end + dt - fade => return Some(Sample::At(t)),
            AtEnd::Loop => {}
        }
        // Every pass after the first plays [t0 + fade, t_end + dt), of length `len`.
        let seg0 = t0 + fade;
        let len = t_end + dt - seg0;
        let s = seg0 + (t - seg0).rem_euclid(len);
        let blend_from = t_end + dt - fade;
        if s < blend_from {
            return Some(Sample::At(s));
        }
        let w = (s - blend_from) / fade;
        let w = 0.5 - 0.5 * (std::f64::consts::PI * w).cos();
        Some(Sample::Mix(s.min(t_end), s - len, w))
    }
}

/// A time of the record, or a blend of two (value(a) (1 - w) + value(b) w).
enum Sample {
    At(f64),
    Mix(f64, f64, f64),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_record_plays_from_its_first_sample_whatever_its_first_time() {
        let t: Vec<f64> = (0..=100).map(|i| 5.0 + i as f64 * 0.01).collect();
        let p = t.iter().map(|&t| [t, 0.0, 0.0]).collect();
        let d = HeartData::new(t, p).unwrap();
        assert_eq!(d.at_extended(0.0, AtEnd::Stop, 0.1), Some([5.0, 0.0, 0.0]));
        assert_eq!(d.at_extended(0.5, AtEnd::Stop, 0.1), Some([5.5, 0.0, 0.0]));
        assert_eq!(d.at_extended(1.5, AtEnd::Stop, 0.1), None);
        assert_eq!(d.at_extended(1.5, AtEnd::Hold, 0.1), Some([6.0, 0.0, 0.0]));
    }

    #[test]
    fn a_two_sample_record_plays_in_every_mode() {
        // Half the record is less than a sample: the crossfade is one sample (this
        // panicked in f64::clamp with min > max).
        let d = HeartData::new(vec![0.0, 0.0005], vec![[1.0, 2.0, 3.0]; 2]).unwrap();
        for end in [AtEnd::Hold, AtEnd::Loop, AtEnd::Stop] {
            assert_eq!(d.at_extended(0.0, end, 0.125), Some([1.0, 2.0, 3.0]));
        }
        for t in [0.0007, 0.0011, 1.0] {
            assert_eq!(d.at_extended(t, AtEnd::Loop, 0.125), Some([1.0, 2.0, 3.0]));
        }
    }

    #[test]
    fn hold_loop_and_stop() {
        let t: Vec<f64> = (0..=100).map(|i| i as f64 * 0.01).collect();
        let p = t.iter().map(|&t| [t, 0.0, 0.0]).collect();
        let d = HeartData::new(t, p).unwrap();
        assert_eq!(d.at_extended(1.5, AtEnd::Hold, 0.1), Some([1.0, 0.0, 0.0]));
        assert_eq!(d.at_extended(1.5, AtEnd::Stop, 0.1), None);
        assert_eq!(d.at_extended(0.5, AtEnd::Stop, 0.1), Some([0.5, 0.0, 0.0]));
        // Looped: one period later the record repeats (away from the crossfade).
        let a = d.at_extended(0.3, AtEnd::Loop, 0.1).unwrap();
        let b = d.at_extended(0.3 + 0.91, AtEnd::Loop, 0.1).unwrap();
        assert!((a[0] - b[0]).abs() < 1e-12);
        // Across the seam the ramp is blended into its start without a jump.
        let mut last = d.at_extended(1.0, AtEnd::Loop, 0.1).unwrap()[0];
        let mut worst: f64 = 0.0;
        for k in 1..=200 {
            let v = d
                .at_extended(1.0 + k as f64 * 0.0005, AtEnd::Loop, 0.1)
                .unwrap()[0];
            worst = worst.max((v - last).abs());
            last = v;
        }
        assert!(worst < 0.02, "largest step across the seam {worst}");
    }
}
