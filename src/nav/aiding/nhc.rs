//! A ground vehicle's motion constraints (Groves §15.4.1, Shin 2001): its wheels neither slide
//! sideways nor leave the ground, so its lateral and vertical velocity in the vehicle frame are
//! zero up to a variance ([`NonHolonomic`]); and the network's distance per window is its forward
//! speed ([`ForwardSpeed`]), signed, so reversing is covered.
//!
//! The 1-σ values cover what the ideal model leaves out: a slip or a skid, the IMU's lever arm
//! about the rear axle (a yaw rate ω at a lever l reads ω·l sideways), a mounting misalignment
//! of a few degrees (v·sin α) and a rough surface.

use crate::config::{Problems, Validate};
use crate::mqn::model::Prediction;
use crate::nav::aiding::constraints::Mounting;
use crate::nav::aiding::{MeasurementModel, Nominal};
use crate::nav::ekf::N;
use nalgebra::{SMatrix, SVector, Vector1, Vector2};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NhcConfig {
    pub enabled: bool,
    /// 1-σ of the lateral and vertical vehicle-frame velocity, m/s.
    pub sigma_lateral_m_s: f64,
    pub sigma_vertical_m_s: f64,
}

impl Default for NhcConfig {
    /// The RC car: 0.85 m/s snake drives at about ±0.5 rad/s of yaw rate, IMUs some 0.1–0.2 m
    /// from the axle and rolled or yawed by a few degrees (DATA.md): ≈ 0.1 m/s sideways, doubled.
    fn default() -> Self {
        Self {
            enabled: true,
            sigma_lateral_m_s: 0.2,
            sigma_vertical_m_s: 0.1,
        }
    }
}

impl Validate for NhcConfig {
    fn check(&self, p: &mut Problems) {
        p.positive("sigma_lateral_m_s", self.sigma_lateral_m_s);
        p.positive("sigma_vertical_m_s", self.sigma_vertical_m_s);
    }
}

/// z = 0 = (v_v,y, v_v,z): no lateral, no vertical velocity in the vehicle frame.
#[derive(Debug, Clone, Copy)]
pub struct NonHolonomic {
    pub mounting: Mounting,
    pub sigma_lateral: f64,
    pub sigma_vertical: f64,
    pub gate: Option<f64>,
}

impl MeasurementModel<2> for NonHolonomic {
    fn predict(&self, x: &Nominal) -> Option<Vector2<f64>> {
        let (v, _) = self.mounting.velocity(x);
        Some(Vector2::new(v.y, v.z))
    }
    fn residual(&self, x: &Nominal) -> Option<Vector2<f64>> {
        self.predict(x).map(|h| -h)
    }
    fn jacobian(&self, x: &Nominal) -> (SMatrix<f64, 2, N>, Option<SMatrix<f64, 2, 3>>) {
        let (_, h) = self.mounting.velocity(x);
        (h.fixed_rows::<2>(1).into_owned(), None)
    }
    fn noise(&self) -> SMatrix<f64, 2, 2> {
        SMatrix::<f64, 2, 2>::from_diagonal(&Vector2::new(
            self.sigma_lateral.powi(2),
            self.sigma_vertical.powi(2),
        ))
    }
    fn gate(&self) -> Option<f64> {
        self.gate
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ForwardSpeedConfig {
    pub enabled: bool,
    /// 1-σ added (in quadrature) to the network's for the difference between the window's mean
    /// speed, which the network measures, and the speed at its end, which the state holds, m/s.
    pub extra_sigma_m_s: f64,
    /// A distance-only network gives no sign: below this estimated forward speed the direction
    /// of travel is unknown and the window is not used, m/s.
    pub min_unsigned_speed_m_s: f64,
}

impl Default for ForwardSpeedConfig {
    /// The RC car's 1-s distance has a standard deviation of 0.11–0.26 m between windows
    /// (DATA.md): the speed changes by about that much per second, half of it within a window.
    fn default() -> Self {
        Self {
            enabled: true,
            extra_sigma_m_s: 0.1,
            min_unsigned_speed_m_s: 0.3,
        }
    }
}

impl Validate for ForwardSpeedConfig {
    fn check(&self, p: &mut Problems) {
        p.non_negative("extra_sigma_m_s", self.extra_sigma_m_s);
        p.non_negative("min_unsigned_speed_m_s", self.min_unsigned_speed_m_s);
    }
}

/// z = the forward speed (vehicle x), m/s; h(x) = v_v,x.
#[derive(Debug, Clone, Copy)]
pub struct ForwardSpeed {
    pub mounting: Mounting,
    pub speed: f64,
    pub sigma: f64,
    pub gate: Option<f64>,
}

impl ForwardSpeed {
    /// The forward speed of a window spanning `span_s`: the signed forward displacement of our
    /// network (its heading frame is the vehicle's nose, so a reversing car reads negative), or
    /// the paper network's distance, signed by the estimated forward speed `v_fwd` (None while
    /// that is too slow to tell).
    pub fn from_prediction(
        p: &Prediction,
        var_fwd: f64,
        span_s: f64,
        v_fwd: f64,
        cfg: &ForwardSpeedConfig,
        mounting: Mounting,
        gate: Option<f64>,
    ) -> Option<Self> {
        let d = match p.disp_h {
            Some(m) => m.x,
            None if v_fwd.abs() >= cfg.min_unsigned_speed_m_s => p.d * v_fwd.signum(),
            None => return None,
        };
        let sigma = (var_fwd / (span_s * span_s) + cfg.extra_sigma_m_s.powi(2)).sqrt();
        (d.is_finite() && sigma.is_finite() && sigma > 0.0).then_some(Self {
            mounting,
            speed: d / span_s,
            sigma,
            gate,
        })
    }
}

impl MeasurementModel<1> for ForwardSpeed {
    fn predict(&self, x: &Nominal) -> Option<Vector1<f64>> {
        Some(Vector1::new(self.mounting.velocity(x).0.x))
    }
    fn residual(&self, x: &Nominal) -> Option<Vector1<f64>> {
        self.predict(x)
            .map(|h| SVector::<f64, 1>::new(self.speed - h.x))
    }
    fn jacobian(&self, x: &Nominal) -> (SMatrix<f64, 1, N>, Option<SMatrix<f64, 1, 3>>) {
        let (_, h) = self.mounting.velocity(x);
        (h.fixed_rows::<1>(0).into_owned(), None)
    }
    fn noise(&self) -> SMatrix<f64, 1, 1> {
        SMatrix::<f64, 1, 1>::new(self.sigma * self.sigma)
    }
    fn gate(&self) -> Option<f64> {
        self.gate
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frames::{Euler, Vec3};
    use crate::nav::aiding::fuse;
    use crate::nav::ekf::tests::{moving_state, noise, sigma};
    use crate::nav::ekf::{Ekf, UpdateOutcome};

    /// A car heading 30° whose INS believes it slides sideways at 1 m/s: the constraint takes
    /// most of the slide out and leaves the forward speed alone.
    #[test]
    fn nhc_removes_a_sideways_slide_and_keeps_the_forward_speed() {
        let mut st = moving_state();
        let yaw: f64 = 0.5;
        st.q = Euler {
            roll: 0.0,
            pitch: 0.0,
            yaw,
        }
        .to_quat();
        let (fwd, right) = (
            Vec3::new(yaw.cos(), yaw.sin(), 0.0),
            Vec3::new(-yaw.sin(), yaw.cos(), 0.0),
        );
        st.v_n = 5.0 * fwd + 1.0 * right;
        let mut s = sigma();
        s.vel = Vec3::repeat(2.0);
        let mut ekf = Ekf::new(st, &s, noise());
        let m = NonHolonomic {
            mounting: Mounting::default(),
            sigma_lateral: 0.1,
            sigma_vertical: 0.1,
            gate: None,
        };
        assert!(matches!(fuse(&mut ekf, &m), UpdateOutcome::Accepted { .. }));
        let v = ekf.state().v_n;
        // Prior 2 m/s, measurement 0.1 m/s: the lateral speed shrinks by σ_m²/(σ_m² + σ_p²).
        assert!(v.dot(&right).abs() < 0.01, "lateral {}", v.dot(&right));
        assert!((v.dot(&fwd) - 5.0).abs() < 0.05, "forward {}", v.dot(&fwd));
    }

    #[test]
    fn forward_speed_is_signed_and_needs_a_direction_for_a_bare_distance() {
        let cfg = ForwardSpeedConfig::default();
        let m = Mounting::default();
        let rev = Prediction {
            d: 0.8,
            dh: 0.0,
            disp_h: Some(Vec3::new(-0.8, 0.0, 0.0)),
            var_h: None,
        };
        let s = ForwardSpeed::from_prediction(&rev, 0.01, 0.99, 0.5, &cfg, m, None).unwrap();
        assert!((s.speed + 0.8 / 0.99).abs() < 1e-12);
        // σ² = 0.01/0.99² + 0.1².
        assert!((s.sigma - (0.01 / 0.9801 + 0.01f64).sqrt()).abs() < 1e-12);
        let bare = Prediction {
            disp_h: None,
            ..rev
        };
        let s = ForwardSpeed::from_prediction(&bare, 0.01, 0.99, -0.6, &cfg, m, None).unwrap();
        assert!(s.speed < 0.0);
        assert!(ForwardSpeed::from_prediction(&bare, 0.01, 0.99, 0.1, &cfg, m, None).is_none());
        let nan = Prediction {
            disp_h: Some(Vec3::new(f64::NAN, 0.0, 0.0)),
            ..rev
        };
        assert!(ForwardSpeed::from_prediction(&nan, 0.01, 0.99, 1.0, &cfg, m, None).is_none());
    }
}
