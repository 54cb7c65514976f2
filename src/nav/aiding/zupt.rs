//! Zero-velocity updates (Groves §15.3; Skog et al. 2010's detectors): a vehicle at rest shows
//! neither vibration nor rotation, so a short window of IMU samples whose specific-force magnitude
//! and angular rate hardly vary says the velocity is zero. The test uses the spread, not the
//! level, so neither gravity nor the sensors' biases enter it. A hovering multirotor still
//! vibrates and drifts with the wind: its thresholds and 1-σ must allow for that.
//!
//! A multirotor that flies without acceleration shows the same quiet IMU at any constant speed
//! (vibration-free in ArduCopter SITL): its detector fires only where the autopilot also says
//! it is on the ground ([`GroundState`], MAVLink's EXTENDED_SYS_STATE and armed flag), the two
//! in agreement. A landed vehicle with its rotors spinning vibrates and stays unaided, which
//! errs on the safe side.

use crate::config::{Problems, Validate};
use crate::frames::{ImuSample, Vec3};
use crate::nav::aiding::{MeasurementModel, Nominal};
use crate::nav::ekf::{IV, N};
use nalgebra::{Matrix3, SMatrix};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZuptConfig {
    pub enabled: bool,
    /// Detector window, s.
    pub window_s: f64,
    /// At rest: standard deviation of |f| below this, m/s², …
    pub max_accel_std_m_s2: f64,
    /// … and the root-sum-square of the gyroscope axes' standard deviations below this, deg/s.
    pub max_gyro_std_deg_s: f64,
    /// 1-σ of the velocity at rest, m/s.
    pub sigma_m_s: f64,
    /// A multirotor's detector fires only where the autopilot says it is on the ground
    /// ([`GroundState::OnGround`]); false: the IMU alone decides, as for a ground vehicle.
    pub multirotor_needs_ground_state: bool,
    /// An autopilot's ground state not renewed for this long reverts to unknown, s.
    pub ground_state_timeout_s: f64,
}

/// Whether the vehicle is on the ground, as its autopilot says (the navigator's input).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GroundState {
    OnGround,
    Airborne,
    /// Not said, or not lately: taken as airborne.
    Unknown,
}

impl Default for ZuptConfig {
    /// A DOT at rest: 120 µg/√Hz at 120 Hz is about 0.01 m/s² and 0.06 deg/s per sample;
    /// thresholds an order of magnitude above let a parked car's idling through, not a slow roll.
    fn default() -> Self {
        Self {
            enabled: true,
            window_s: 0.5,
            max_accel_std_m_s2: 0.1,
            max_gyro_std_deg_s: 1.0,
            sigma_m_s: 0.05,
            multirotor_needs_ground_state: true,
            // Three missed HEARTBEATs (1 Hz on both autopilots).
            ground_state_timeout_s: 3.0,
        }
    }
}

impl Validate for ZuptConfig {
    fn check(&self, p: &mut Problems) {
        p.positive("window_s", self.window_s);
        p.within("window_s", self.window_s, 0.05, 10.0);
        p.positive("max_accel_std_m_s2", self.max_accel_std_m_s2);
        p.positive("max_gyro_std_deg_s", self.max_gyro_std_deg_s);
        p.positive("sigma_m_s", self.sigma_m_s);
        p.positive("ground_state_timeout_s", self.ground_state_timeout_s);
        p.within(
            "ground_state_timeout_s",
            self.ground_state_timeout_s,
            0.1,
            60.0,
        );
    }
}

/// The latest ground state the autopilot said, at navigator time: it holds for
/// `ground_state_timeout_s`, then reverts to unknown (a link that went quiet says nothing).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SaidGroundState {
    said: Option<(f64, GroundState)>,
}

impl SaidGroundState {
    pub fn set(&mut self, t: f64, g: GroundState) {
        if t.is_finite() {
            self.said = Some((t, g));
        }
    }

    /// The state at time t: the one said within `timeout_s` before it, else unknown.
    pub fn at(&self, t: f64, timeout_s: f64) -> GroundState {
        match self.said {
            Some((t0, g)) if t - t0 <= timeout_s => g,
            _ => GroundState::Unknown,
        }
    }
}

/// The detector: the last `window_s` of samples (time, |f|, ω).
#[derive(Debug, Clone)]
pub struct ZuptDetector {
    cfg: ZuptConfig,
    len: usize,
    samples: VecDeque<(f64, f64, Vec3)>,
}

impl ZuptDetector {
    pub fn new(cfg: ZuptConfig) -> Self {
        let len = ((cfg.window_s * crate::mqn::window::RATE_HZ).round() as usize).max(2);
        Self {
            cfg,
            len,
            samples: VecDeque::with_capacity(len + 1),
        }
    }

    pub fn clear(&mut self) {
        self.samples.clear();
    }

    pub fn push(&mut self, s: &ImuSample) {
        // A gap: the window no longer describes one stretch of time.
        if let Some(&(t_last, _, _)) = self.samples.back() {
            if s.t - t_last > 1.5 / crate::mqn::window::RATE_HZ {
                self.samples.clear();
            }
        }
        self.samples.push_back((s.t, s.f_b.norm(), s.w_b));
        while self.samples.len() > self.len {
            self.samples.pop_front();
        }
    }

    /// Whether the window is full and quiet.
    pub fn at_rest(&self) -> bool {
        if self.samples.len() < self.len {
            return false;
        }
        let n = self.samples.len() as f64;
        let (sf, sw) = self
            .samples
            .iter()
            .fold((0.0, Vec3::zeros()), |(a, w), (_, f, g)| (a + f, w + g));
        let (mf, mw) = (sf / n, sw / n);
        let (vf, vw) = self
            .samples
            .iter()
            .fold((0.0, Vec3::zeros()), |(a, w), (_, f, g)| {
                (a + (f - mf).powi(2), w + (g - mw).map(|x| x * x))
            });
        let f_std = (vf / n).sqrt();
        let w_std = (vw / n).sum().sqrt();
        f_std < self.cfg.max_accel_std_m_s2 && w_std < self.cfg.max_gyro_std_deg_s.to_radians()
    }
}

/// z = 0 = v_n.
#[derive(Debug, Clone, Copy)]
pub struct ZeroVelocity {
    pub sigma: f64,
    pub gate: Option<f64>,
}

impl MeasurementModel<3> for ZeroVelocity {
    fn predict(&self, x: &Nominal) -> Option<Vec3> {
        Some(x.state.v_n)
    }
    fn residual(&self, x: &Nominal) -> Option<Vec3> {
        self.predict(x).map(|v| -v)
    }
    fn jacobian(&self, _: &Nominal) -> (SMatrix<f64, 3, N>, Option<Matrix3<f64>>) {
        let mut h = SMatrix::<f64, 3, N>::zeros();
        h.fixed_view_mut::<3, 3>(0, IV)
            .copy_from(&Matrix3::identity());
        (h, None)
    }
    fn noise(&self) -> Matrix3<f64> {
        Matrix3::identity() * self.sigma.powi(2)
    }
    fn gate(&self) -> Option<f64> {
        self.gate
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t: f64, shake: f64) -> ImuSample {
        // A deterministic wobble of amplitude `shake` (m/s² and 0.1·shake rad/s).
        let w = (t * 97.0).sin() * shake;
        ImuSample {
            t,
            f_b: Vec3::new(0.3 + w, -0.2, -9.8 + w),
            w_b: Vec3::new(0.02 + 0.1 * w, 0.01, -0.03),
        }
    }

    #[test]
    fn a_still_imu_is_at_rest_and_a_vibrating_one_is_not() {
        let cfg = ZuptConfig::default();
        for (shake, rest) in [(0.0, true), (0.02, true), (1.0, false)] {
            let mut d = ZuptDetector::new(cfg);
            for k in 0..120 {
                d.push(&sample(k as f64 / 120.0, shake));
            }
            assert_eq!(d.at_rest(), rest, "shake {shake}");
        }
        // Biased but still (the constant offsets above) is at rest; a half-full window is not.
        let mut d = ZuptDetector::new(cfg);
        for k in 0..30 {
            d.push(&sample(k as f64 / 120.0, 0.0));
        }
        assert!(!d.at_rest());
        // A gap restarts the window.
        for k in 0..60 {
            d.push(&sample(10.0 + k as f64 / 120.0, 0.0));
        }
        assert!(d.at_rest());
        d.push(&sample(20.0, 0.0));
        assert!(!d.at_rest());
    }
}
