//! A ground vehicle's motion constraints (Groves §15.4.1, Shin 2001): its wheels neither slide
//! sideways nor leave the ground, so its lateral and vertical velocity in the vehicle frame are
//! zero up to a variance ([`NonHolonomic`]); and the network's distance per window is its forward
//! speed ([`ForwardSpeed`]), signed, so reversing is covered.
//!
//! The constraint holds at the rear axle, not at the IMU: an IMU at r from the axle moves at
//! v_imu = v_axle + ω × r (a rigid body's lever arm), so on a snake (ω_z ±0.5 rad/s)
//! an IMU l ahead of the axle slides ω_z·l sideways. `lever_arm_m` takes it out; [`LeverFit`] measures
//! l from GNSS-aided motion. The 1-σ values cover what the model still leaves out: a slip or a
//! skid, a lever arm not configured, a mounting misalignment of a few degrees (v·sin α) and a
//! rough surface.

use crate::config::{Problems, Validate};
use crate::frames::Vec3;
use crate::mqn::model::Prediction;
use crate::nav::aiding::constraints::Mounting;
use crate::nav::aiding::{MeasurementModel, Nominal};
use crate::nav::ekf::{IBG, N};
use nalgebra::{SMatrix, SVector, Vector1, Vector2};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NhcConfig {
    pub enabled: bool,
    /// 1-σ of the lateral and vertical vehicle-frame velocity, m/s.
    pub sigma_lateral_m_s: f64,
    pub sigma_vertical_m_s: f64,
    /// Also while GNSS aids (with `use: outages`; `always` does anyway): a car that does not slide
    /// moves along its nose, so the receiver's velocity then observes the heading directly
    /// (Groves §15.4.1), which it barely does through the specific force at the car's ~1 m/s
    /// and gentle accelerations. The heading the outage starts from is what drives a car's
    /// outage error (`cargo run --example car_outage_heading`).
    pub while_aided: bool,
    /// The IMU's position from the rear axle's centre in the vehicle frame (FRD), m: the point
    /// the constraint holds at. The RC car's: the aided lateral velocity's slope on the yaw rate
    /// over S1's runs on the training missions h, j-n is +0.03 to +0.53 m per mission and DOT,
    /// ≈ 0.2 m typical (`cargo run --example car_nhc_lever`; DATA.md gives no position).
    pub lever_arm_m: [f64; 3],
}

impl Default for NhcConfig {
    /// The RC car: 0.85 m/s snake drives at about ±0.5 rad/s of yaw rate, IMUs some 0.1–0.2 m
    /// from the axle and rolled or yawed by a few degrees (DATA.md): ≈ 0.1 m/s sideways, doubled.
    /// With the lever arm modelled σ stays 0.2: the fitted lever differs per mission and DOT by
    /// ±0.15 m about 0.2 (≈ 0.08 m/s left at 0.5 rad/s); on h, j-n (S7, 3 draws) 0.1 gave HRMSE
    /// 60.3 m, NEES 1.10, 0.2 58.5 m, NEES 0.85 (with the rate of the update's sample; with the
    /// interval's mean rate, as now, 0.2 gives 58.4 m, NEES 0.83).
    fn default() -> Self {
        Self {
            enabled: true,
            sigma_lateral_m_s: 0.2,
            sigma_vertical_m_s: 0.1,
            while_aided: true,
            lever_arm_m: [0.2, 0.0, 0.0],
        }
    }
}

impl Validate for NhcConfig {
    fn check(&self, p: &mut Problems) {
        p.positive("sigma_lateral_m_s", self.sigma_lateral_m_s);
        p.positive("sigma_vertical_m_s", self.sigma_vertical_m_s);
        for (i, l) in self.lever_arm_m.iter().enumerate() {
            p.within(&format!("lever_arm_m[{i}]"), *l, -10.0, 10.0);
        }
    }
}

/// z = 0 = (v_a,y, v_a,z): no lateral, no vertical velocity of the rear axle in the vehicle
/// frame, v_a = C_b^v C_n^b v_n − ω_v × r, ω_v = C_b^v (ω̃ − b_g) (the earth's rate, 7e-5 rad/s,
/// left in ω̃: a few µm/s at the car's lever arms).
#[derive(Debug, Clone, Copy)]
pub struct NonHolonomic {
    pub mounting: Mounting,
    /// The IMU's position from the axle, vehicle frame, m.
    pub lever_arm: Vec3,
    /// The measured angular rate (bias not removed), IMU frame, rad/s.
    pub w_b: Vec3,
    pub sigma_lateral: f64,
    pub sigma_vertical: f64,
    pub gate: Option<f64>,
}

impl NonHolonomic {
    /// The axle's vehicle-frame velocity and its Jacobian: the IMU's, less ω_v × r, whose
    /// gyro-bias column is −[r×] C_b^v (b_g true = b_g + δb_g gives ω_v − C_b^v δb_g).
    pub fn axle_velocity(&self, x: &Nominal) -> (Vec3, SMatrix<f64, 3, N>) {
        let (v, mut h) = self.mounting.velocity(x);
        let w_v = self.mounting.c_vb * (self.w_b - x.state.b_g);
        h.fixed_view_mut::<3, 3>(0, IBG)
            .copy_from(&(-self.lever_arm.cross_matrix() * self.mounting.c_vb));
        (v - w_v.cross(&self.lever_arm), h)
    }
}

impl MeasurementModel<2> for NonHolonomic {
    fn predict(&self, x: &Nominal) -> Option<Vector2<f64>> {
        let (v, _) = self.axle_velocity(x);
        Some(Vector2::new(v.y, v.z))
    }
    fn residual(&self, x: &Nominal) -> Option<Vector2<f64>> {
        self.predict(x).map(|h| -h)
    }
    fn jacobian(&self, x: &Nominal) -> (SMatrix<f64, 2, N>, Option<SMatrix<f64, 2, 3>>) {
        let (_, h) = self.axle_velocity(x);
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

/// The least-squares line of the IMU's lateral vehicle-frame velocity on the vehicle's yaw rate
/// while GNSS aids (v_y = c + l·ω_z for an IMU l ahead of the axle; c a mounting yaw's v·sin α):
/// its slope is the lever arm the constraint should use. A diagnostic, in the navigator's
/// statistics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LeverFit {
    pub n: u64,
    sw: f64,
    sv: f64,
    sww: f64,
    swv: f64,
    svv: f64,
}

impl LeverFit {
    pub fn add(&mut self, w_z: f64, v_y: f64) {
        if !(w_z.is_finite() && v_y.is_finite()) {
            return;
        }
        self.n += 1;
        self.sw += w_z;
        self.sv += v_y;
        self.sww += w_z * w_z;
        self.swv += w_z * v_y;
        self.svv += v_y * v_y;
    }

    /// The slope l (m), its standard error and the correlation of v_y with ω_z; None with
    /// fewer than 10 points or no spread in ω_z.
    pub fn slope(&self) -> Option<(f64, f64, f64)> {
        let n = self.n as f64;
        let (cww, cwv, cvv) = (
            self.sww - self.sw * self.sw / n,
            self.swv - self.sw * self.sv / n,
            self.svv - self.sv * self.sv / n,
        );
        if self.n < 10 || cww <= 1e-12 * n {
            return None;
        }
        let l = cwv / cww;
        let resid = (cvv - l * cwv).max(0.0) / (n - 2.0);
        Some((
            l,
            (resid / cww).sqrt(),
            cwv / (cww * cvv).sqrt().max(1e-300),
        ))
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
            lever_arm: Vec3::zeros(),
            w_b: Vec3::zeros(),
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

    /// A car on a circle (rear axle at 1 m/s, yaw rate 0.5 rad/s to the right) with its IMU
    /// 0.2 m ahead of the axle: the IMU's velocity, differenced from its position on the circle,
    /// has ω·l = 0.1 m/s sideways. The constraint at the IMU reads that as a slide and pulls
    /// the velocity; at the axle it reads nothing and leaves the state alone.
    #[test]
    fn on_a_circle_the_lever_arm_is_no_sideways_slide() {
        let (speed, w, l) = (1.0, 0.5, 0.2);
        let (radius, t) = (speed / w, 3.0);
        // NED: the axle on a circle about the origin, heading ψ = ω t (clockwise from above).
        let imu_at = |t: f64| {
            let psi: f64 = w * t;
            let axle = Vec3::new(radius * psi.sin(), radius * (1.0 - psi.cos()), 0.0);
            axle + l * Vec3::new(psi.cos(), psi.sin(), 0.0)
        };
        let dt = 1e-5;
        let v_imu = (imu_at(t + dt) - imu_at(t - dt)) / (2.0 * dt);
        let yaw = w * t;
        let right = Vec3::new(-yaw.sin(), yaw.cos(), 0.0);
        assert!(
            (v_imu.dot(&right) - w * l).abs() < 1e-6,
            "the IMU slides ω·l"
        );
        let mut st = moving_state();
        st.q = Euler {
            roll: 0.0,
            pitch: 0.0,
            yaw,
        }
        .to_quat();
        st.v_n = v_imu;
        // The gyro reads the yaw rate plus the filter's bias (measured = true + bias).
        let w_b = Vec3::new(0.0, 0.0, w) + st.b_g;
        let lateral_after = |lever: f64| {
            let mut s = sigma();
            s.vel = Vec3::repeat(0.5);
            let mut ekf = Ekf::new(st, &s, noise());
            let m = NonHolonomic {
                mounting: Mounting::default(),
                lever_arm: Vec3::new(lever, 0.0, 0.0),
                w_b,
                sigma_lateral: 0.02,
                sigma_vertical: 0.02,
                gate: None,
            };
            let y = m.residual(&Nominal::of(&ekf)).unwrap();
            assert!(matches!(fuse(&mut ekf, &m), UpdateOutcome::Accepted { .. }));
            (y.x, ekf.state().v_n.dot(&right))
        };
        let (y_imu, v_imu_after) = lateral_after(0.0);
        let (y_axle, v_axle_after) = lateral_after(l);
        assert!((y_imu + w * l).abs() < 1e-6, "at the IMU: residual {y_imu}");
        assert!(
            v_imu_after < 0.5 * w * l,
            "pulled towards no slide: {v_imu_after}"
        );
        assert!(y_axle.abs() < 1e-6, "at the axle: residual {y_axle}");
        assert!(
            (v_axle_after - w * l).abs() < 1e-6,
            "left alone: {v_axle_after}"
        );
    }

    #[test]
    fn lever_fit_recovers_a_slope_and_refuses_no_spread() {
        let mut f = LeverFit::default();
        for k in 0..200 {
            let w = 0.5 * (0.1 * f64::from(k)).sin();
            // A mounting yaw's constant sideways speed and a ±1 mm/s wobble on top.
            f.add(w, 0.03 + 0.15 * w + 0.001 * (f64::from(k) * 2.3).cos());
        }
        f.add(f64::NAN, 1.0);
        let (l, se, r) = f.slope().unwrap();
        assert_eq!(f.n, 200);
        assert!(
            (l - 0.15).abs() < 3e-3 && se < 1e-3 && r > 0.99,
            "{l} {se} {r}"
        );
        let mut flat = LeverFit::default();
        for _ in 0..50 {
            flat.add(0.2, 0.1);
        }
        assert!(flat.slope().is_none());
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
