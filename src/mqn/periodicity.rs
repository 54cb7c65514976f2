//! Periodicity detector: does the recent motion look like the periodic trajectories (PTS) the
//! network was trained on? The paper applies its network only on PTS; this gates network updates.
//!
//! The lateral specific force f_y and the yaw rate w_z are averaged to 10 Hz over the last
//! `horizon_s` seconds. The score is the largest normalised autocorrelation of the two
//! (mean-removed, variance-weighted) signals over lags in [`min_period_s`, `max_period_s`]: near 1
//! for a steady weave, near 0 for straight flight with vibration. The detector fires when the score
//! exceeds `threshold` and the weave is strong enough (`min_rate_rms` rad/s of yaw rate, or
//! `min_accel_rms` m/s² of lateral force).

use crate::config::{Problems, Validate};
use crate::frames::ImuSample;
use std::collections::VecDeque;

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PeriodicityConfig {
    pub horizon_s: f64,
    pub min_period_s: f64,
    pub max_period_s: f64,
    pub threshold: f64,
    pub min_rate_rms: f64,
    pub min_accel_rms: f64,
}

impl Default for PeriodicityConfig {
    fn default() -> Self {
        Self {
            horizon_s: 8.0,
            min_period_s: 0.8,
            max_period_s: 4.0,
            threshold: 0.3,
            min_rate_rms: 0.05,
            min_accel_rms: 0.3,
        }
    }
}

impl Validate for PeriodicityConfig {
    fn check(&self, p: &mut Problems) {
        p.positive("horizon_s", self.horizon_s);
        p.positive("min_period_s", self.min_period_s);
        p.positive("max_period_s", self.max_period_s);
        p.non_negative("threshold", self.threshold);
        p.non_negative("min_rate_rms", self.min_rate_rms);
        p.non_negative("min_accel_rms", self.min_accel_rms);
    }
}

const RATE_HZ: f64 = 10.0;

#[derive(Debug, Clone)]
pub struct PeriodicityDetector {
    cfg: PeriodicityConfig,
    /// Current 0.1-s bin: start time, sums and count.
    bin: Option<(f64, f64, f64, u32)>,
    /// Averaged (f_y, w_z) at 10 Hz, oldest first.
    hist: VecDeque<(f64, f64)>,
    last_t: Option<f64>,
    /// Evaluations and how many fired (for reports).
    pub checks: u64,
    pub fired: u64,
}

impl PeriodicityDetector {
    pub fn new(cfg: PeriodicityConfig) -> Self {
        Self {
            cfg,
            bin: None,
            hist: VecDeque::new(),
            last_t: None,
            checks: 0,
            fired: 0,
        }
    }

    /// Feed one IMU sample. A gap of more than a second (or time going backwards) restarts the
    /// history: periodicity across a gap means nothing.
    pub fn push(&mut self, s: &ImuSample) {
        if let Some(t) = self.last_t {
            if s.t.partial_cmp(&t) != Some(std::cmp::Ordering::Greater) || s.t - t > 1.0 {
                self.reset();
            }
        }
        self.last_t = Some(s.t);
        if !(s.f_b.y.is_finite() && s.w_b.z.is_finite()) {
            return;
        }
        let cap = (self.cfg.horizon_s * RATE_HZ).ceil() as usize;
        match &mut self.bin {
            Some((t0, fy, wz, n)) if s.t - *t0 < 1.0 / RATE_HZ => {
                *fy += s.f_b.y;
                *wz += s.w_b.z;
                *n += 1;
            }
            _ => {
                if let Some((_, fy, wz, n)) = self.bin.take() {
                    self.hist.push_back((fy / n as f64, wz / n as f64));
                    while self.hist.len() > cap {
                        self.hist.pop_front();
                    }
                }
                self.bin = Some((s.t, s.f_b.y, s.w_b.z, 1));
            }
        }
    }

    pub fn reset(&mut self) {
        self.bin = None;
        self.hist.clear();
    }

    /// Periodicity score in [−1, 1] of the current history (None until the history is full).
    pub fn score(&self) -> Option<f64> {
        let n = self.hist.len();
        if (n as f64) < self.cfg.horizon_s * RATE_HZ - 0.5 {
            return None;
        }
        let (mut mf, mut mw) = (0.0, 0.0);
        for (f, w) in &self.hist {
            mf += f;
            mw += w;
        }
        mf /= n as f64;
        mw /= n as f64;
        let f: Vec<f64> = self.hist.iter().map(|x| x.0 - mf).collect();
        let w: Vec<f64> = self.hist.iter().map(|x| x.1 - mw).collect();
        let var = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>() / n as f64;
        let (vf, vw) = (var(&f), var(&w));
        if vf.sqrt() < self.cfg.min_accel_rms && vw.sqrt() < self.cfg.min_rate_rms {
            return Some(0.0);
        }
        let lo = (self.cfg.min_period_s * RATE_HZ).round() as usize;
        let hi = ((self.cfg.max_period_s * RATE_HZ).round() as usize).min(n - 1);
        let mut best = f64::MIN;
        for lag in lo..=hi {
            let m = n - lag;
            let ac = |v: &[f64]| {
                v[..m]
                    .iter()
                    .zip(&v[lag..])
                    .map(|(a, b)| a * b)
                    .sum::<f64>()
                    / m as f64
            };
            // Each signal normalised by its own variance, weighted equally.
            let r = 0.5 * (ac(&f) / vf.max(1e-12) + ac(&w) / vw.max(1e-12));
            best = best.max(r);
        }
        Some(best)
    }

    /// Whether network updates should be used now; counts the decision.
    pub fn check(&mut self) -> bool {
        self.checks += 1;
        let on = self.score().is_some_and(|s| s > self.cfg.threshold);
        if on {
            self.fired += 1;
        }
        on
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frames::Vec3;

    fn feed(det: &mut PeriodicityDetector, secs: f64, f: impl Fn(f64) -> (f64, f64)) {
        for k in 0..(secs * 120.0) as usize {
            let t = k as f64 / 120.0;
            let (fy, wz) = f(t);
            det.push(&ImuSample {
                t,
                f_b: Vec3::new(0.0, fy, -9.8),
                w_b: Vec3::new(0.0, 0.0, wz),
            });
        }
    }

    /// Deterministic pseudo-noise.
    fn noise(t: f64) -> f64 {
        ((t * 12345.678).sin() * 43758.5453).fract() - 0.5
    }

    #[test]
    fn a_weave_fires_and_straight_flight_does_not() {
        let mut weave = PeriodicityDetector::new(PeriodicityConfig::default());
        feed(&mut weave, 10.0, |t| {
            (
                1.5 * (2.0 * std::f64::consts::PI * t / 2.5).sin() + 0.5 * noise(t),
                0.4 * (2.0 * std::f64::consts::PI * t / 2.5).cos(),
            )
        });
        assert!(weave.score().unwrap() > 0.7, "{:?}", weave.score());
        assert!(weave.check());
        let mut straight = PeriodicityDetector::new(PeriodicityConfig::default());
        feed(&mut straight, 10.0, |t| {
            (2.0 * noise(t), 0.3 * noise(t + 1.0))
        });
        assert!(straight.score().unwrap() < 0.3, "{:?}", straight.score());
        assert!(!straight.check());
        assert_eq!((straight.checks, straight.fired), (1, 0));
    }

    #[test]
    fn needs_a_full_history_and_restarts_after_a_gap() {
        let mut d = PeriodicityDetector::new(PeriodicityConfig::default());
        feed(&mut d, 5.0, |t| ((t * 2.0).sin(), 0.0));
        assert_eq!(d.score(), None);
        feed(&mut d, 10.0, |t| ((t * 2.5).sin(), 0.3 * (t * 2.5).cos()));
        assert!(d.score().is_some());
        d.push(&ImuSample {
            t: 100.0,
            f_b: Vec3::zeros(),
            w_b: Vec3::zeros(),
        });
        assert_eq!(d.score(), None);
    }
}
