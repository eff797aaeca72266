//! Link emulation in simulation time: a round-trip delay (constant, or with seeded
//! Gaussian jitter), reply loss and request (uplink) loss (each Bernoulli, or bursty
//! after Gilbert, from its own seeded stream), so a latency
//! sweep is reproducible and runs faster than real time. (This machine kind's kernel
//! has no `tc netem`; see the README for the real-time mode.)

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Link settings. Defaults: a perfect link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkSettings {
    /// Mean round-trip delay, s. Default 0. Range [0, 1].
    pub delay: f64,
    /// Standard deviation of the delay, s (Gaussian, clipped at 0). Default 0. Range [0, 1].
    pub jitter: f64,
    /// Long-run fraction of replies lost. Default 0. Range [0, 1).
    pub loss: f64,
    /// Long-run fraction of requests lost on the way to the server (the remote FMU
    /// then steps on its previous inputs: it misses that sample). Default 0. Range
    /// [0, 1).
    pub uplink_loss: f64,
    /// Mean length of a loss burst, in messages: 1 is independent (Bernoulli) loss,
    /// more is bursty (a two-state Gilbert chain with the same long-run loss).
    /// Default 1. Range [1, 1000].
    pub burst: f64,
    /// Seed of the jitter and loss draws. Default 1.
    pub seed: u64,
}

impl Default for LinkSettings {
    fn default() -> Self {
        LinkSettings {
            delay: 0.0,
            jitter: 0.0,
            loss: 0.0,
            uplink_loss: 0.0,
            burst: 1.0,
            seed: 1,
        }
    }
}

impl LinkSettings {
    pub fn validate(&self) -> Result<(), String> {
        if !(0.0..=1.0).contains(&self.delay) {
            return Err(format!("delay {} s must be in [0, 1]", self.delay));
        }
        if !(0.0..=1.0).contains(&self.jitter) {
            return Err(format!("jitter {} s must be in [0, 1]", self.jitter));
        }
        if !(0.0..1.0).contains(&self.loss) {
            return Err(format!("loss {} must be in [0, 1)", self.loss));
        }
        if !(0.0..1.0).contains(&self.uplink_loss) {
            return Err(format!(
                "uplink loss {} must be in [0, 1)",
                self.uplink_loss
            ));
        }
        if !(1.0..=1000.0).contains(&self.burst) {
            return Err(format!("burst {} must be in [1, 1000]", self.burst));
        }
        Ok(())
    }

    /// True when the link changes nothing (lock-step results then equal local ones).
    pub fn is_perfect(&self) -> bool {
        self.delay == 0.0 && self.jitter == 0.0 && self.loss == 0.0 && self.uplink_loss == 0.0
    }
}

/// The emulated link: draws each message's fate.
#[derive(Debug, Clone)]
pub struct Link {
    s: LinkSettings,
    rng: ChaCha8Rng,
    /// Gilbert chain: in the loss state.
    bad: bool,
    /// The uplink's own stream and chain, so adding uplink loss leaves the reply
    /// draws of a seed unchanged.
    up_rng: ChaCha8Rng,
    up_bad: bool,
}

/// One step of a loss process: Bernoulli for burst 1, else a Gilbert chain with the
/// same long-run fraction.
fn lose(rng: &mut ChaCha8Rng, bad: &mut bool, loss: f64, burst: f64) -> bool {
    if loss == 0.0 {
        false
    } else if burst <= 1.0 {
        rng.random::<f64>() < loss
    } else {
        // Leave the burst with probability 1/burst; enter one so that the stationary
        // loss fraction is `loss`.
        let p_exit = 1.0 / burst;
        let p_enter = loss * p_exit / (1.0 - loss);
        let u = rng.random::<f64>();
        *bad = if *bad { u >= p_exit } else { u < p_enter };
        *bad
    }
}

impl Link {
    pub fn new(s: LinkSettings) -> Result<Self, String> {
        s.validate()?;
        Ok(Link {
            s,
            rng: ChaCha8Rng::seed_from_u64(s.seed),
            bad: false,
            up_rng: ChaCha8Rng::seed_from_u64(s.seed ^ 0x0005_eed0_f0b1_10ad),
            up_bad: false,
        })
    }

    pub fn settings(&self) -> LinkSettings {
        self.s
    }

    /// Is the next request lost on its way to the server?
    pub fn draw_uplink(&mut self) -> bool {
        lose(
            &mut self.up_rng,
            &mut self.up_bad,
            self.s.uplink_loss,
            self.s.burst,
        )
    }

    /// The next message's round-trip delay in s, or None if it is lost.
    pub fn draw(&mut self) -> Option<f64> {
        let lost = lose(&mut self.rng, &mut self.bad, self.s.loss, self.s.burst);
        let d = if self.s.jitter > 0.0 {
            // Box-Muller: one Gaussian from two uniforms.
            let (u1, u2): (f64, f64) = (
                self.rng.random::<f64>().max(f64::MIN_POSITIVE),
                self.rng.random::<f64>(),
            );
            let z = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
            (self.s.delay + self.s.jitter * z).max(0.0)
        } else {
            self.s.delay
        };
        (!lost).then_some(d)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stats(s: LinkSettings, n: usize) -> (f64, f64, f64, f64) {
        let mut l = Link::new(s).unwrap();
        let (mut lost, mut sum, mut sq, mut runs, mut prev) = (0, 0.0, 0.0, 0, false);
        let mut got = 0;
        for _ in 0..n {
            match l.draw() {
                None => {
                    lost += 1;
                    if !prev {
                        runs += 1;
                    }
                    prev = true;
                }
                Some(d) => {
                    got += 1;
                    sum += d;
                    sq += d * d;
                    prev = false;
                }
            }
        }
        let mean = sum / got as f64;
        let sd = (sq / got as f64 - mean * mean).max(0.0).sqrt();
        let burst = lost as f64 / runs.max(1) as f64;
        (lost as f64 / n as f64, mean, sd, burst)
    }

    #[test]
    fn a_perfect_link_delivers_everything_at_once() {
        let (loss, mean, sd, _) = stats(LinkSettings::default(), 1000);
        assert_eq!((loss, mean, sd), (0.0, 0.0, 0.0));
    }

    #[test]
    fn delay_and_jitter_have_the_asked_statistics() {
        let s = LinkSettings {
            delay: 0.02,
            jitter: 0.002,
            ..Default::default()
        };
        let (loss, mean, sd, _) = stats(s, 100_000);
        assert_eq!(loss, 0.0);
        assert!((mean - 0.02).abs() < 5e-5, "{mean}");
        assert!((sd - 0.002).abs() < 5e-5, "{sd}");
    }

    #[test]
    fn bernoulli_and_bursty_loss_keep_the_long_run_fraction() {
        for burst in [1.0, 5.0] {
            let s = LinkSettings {
                loss: 0.1,
                burst,
                ..Default::default()
            };
            let (loss, _, _, b) = stats(s, 200_000);
            assert!((loss - 0.1).abs() < 0.005, "burst {burst}: loss {loss}");
            // Bernoulli runs average 1 / (1 - p) = 1.11; Gilbert's the asked length.
            let want = if burst == 1.0 { 1.0 / 0.9 } else { burst };
            assert!((b - want).abs() < 0.1 * want, "burst {burst}: runs {b}");
        }
    }

    #[test]
    fn uplink_loss_has_its_fraction_and_leaves_the_reply_draws_alone() {
        let base = LinkSettings {
            jitter: 0.01,
            loss: 0.2,
            ..Default::default()
        };
        let with = LinkSettings {
            uplink_loss: 0.3,
            burst: 1.0,
            ..base
        };
        let (mut a, mut b) = (Link::new(base).unwrap(), Link::new(with).unwrap());
        let mut up = 0;
        for _ in 0..100_000 {
            up += b.draw_uplink() as usize;
            assert!(!a.draw_uplink());
            assert_eq!(a.draw(), b.draw());
        }
        let f = up as f64 / 1e5;
        assert!((f - 0.3).abs() < 0.01, "{f}");
    }

    #[test]
    fn the_seed_decides_the_draws() {
        let s = LinkSettings {
            jitter: 0.01,
            loss: 0.2,
            ..Default::default()
        };
        let draw = |seed| {
            let mut l = Link::new(LinkSettings { seed, ..s }).unwrap();
            (0..50).map(|_| l.draw()).collect::<Vec<_>>()
        };
        assert_eq!(draw(3), draw(3));
        assert_ne!(draw(3), draw(4));
    }

    #[test]
    fn out_of_range_settings_are_refused() {
        for s in [
            LinkSettings {
                delay: -1.0,
                ..Default::default()
            },
            LinkSettings {
                loss: 1.0,
                ..Default::default()
            },
            LinkSettings {
                burst: 0.5,
                ..Default::default()
            },
        ] {
            assert!(Link::new(s).is_err(), "{s:?}");
        }
    }
}
