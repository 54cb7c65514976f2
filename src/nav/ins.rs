//! Strapdown inertial navigation in the local-level NED frame (Groves §5.4, "precision" form):
//! attitude by the exact rotation-vector exponential with a second-order coning term, velocity with
//! WGS-84 normal gravity, Coriolis and transport rate, curvilinear position by trapezoidal
//! integration. The IMU delivers rate samples (not increments), so each step integrates over the
//! interval between two samples with the rates of both (trapezoid).

use crate::earth::{self, Geodetic};
use crate::frames::{ImuSample, Quat, Vec3};

/// The INS's whole-state (nominal) solution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavState {
    /// Time of the last IMU sample integrated, s.
    pub t: f64,
    pub pos: Geodetic,
    /// Velocity over the earth, NED, m/s.
    pub v_n: Vec3,
    /// Attitude C_b^n.
    pub q: Quat,
    /// Accelerometer bias estimate, m/s², FRD (measured = true + bias).
    pub b_a: Vec3,
    /// Gyroscope bias estimate, rad/s, FRD (measured = true + bias).
    pub b_g: Vec3,
}

/// One mechanization step's by-products that the error-state filter needs for its F matrix.
#[derive(Debug, Clone, Copy)]
pub struct StepInfo {
    /// Interval integrated, s.
    pub dt: f64,
    /// Bias-compensated specific force resolved in NED, m/s² (mean over the step).
    pub f_n: Vec3,
}

/// Strapdown integrator. Holds the previous sample so each step uses both ends of its interval.
#[derive(Debug, Clone)]
pub struct Strapdown {
    pub state: NavState,
    prev: Option<ImuSample>,
}

impl Strapdown {
    pub fn new(state: NavState) -> Self {
        Self { state, prev: None }
    }

    /// The last sample integrated (None before the first).
    pub fn last_sample(&self) -> Option<&ImuSample> {
        self.prev.as_ref()
    }

    /// Forget the previous sample: the next one starts the integration afresh (after a gap
    /// that no interval may span).
    pub fn forget_last_sample(&mut self) {
        self.prev = None;
    }

    /// Integrate up to `s.t`. The first call only records the sample (the state is taken to be at
    /// that time). Returns None when no time elapsed (dt ≤ 0); the caller must have rejected
    /// backward time already.
    pub fn step(&mut self, s: &ImuSample) -> Option<StepInfo> {
        let Some(p) = self.prev.replace(*s) else {
            self.state.t = s.t;
            return None;
        };
        let dt = s.t - p.t;
        if dt <= 0.0 {
            return None;
        }
        let st = &mut self.state;
        let w0 = p.w_b - st.b_g;
        let w1 = s.w_b - st.b_g;
        let f0 = p.f_b - st.b_a;
        let f1 = s.f_b - st.b_a;

        let lat0 = st.pos.lat;
        let h0 = st.pos.h;
        let v0 = st.v_n;
        let w_ie = earth::earth_rate_n(lat0);
        let w_en = earth::transport_rate_n(lat0, h0, &v0);

        // Body rotation over the interval: rotation vector of a linearly varying rate with the
        // second-order coning term (Bortz; Savage, "Strapdown Analytics" §7.1.1.1).
        let alpha = (w0 + w1) * (0.5 * dt) + w0.cross(&w1) * (dt * dt / 12.0);
        // Velocity increment in the body frame with the sculling term for linear f and ω.
        // Velocity increment in the body frame: mean specific force plus the first-order rotation
        // of the body during the interval (Groves eq. 5.97 without the second-order sculling term).
        let nu0 = (f0 + f1) * (0.5 * dt);
        let nu = nu0 + alpha.cross(&nu0) * 0.5;
        let q_old = st.q;
        // Specific-force transformation (Groves eq. 5.84 with the rotation-vector form): nu already
        // carries the first-order rotation of the body over the interval, so it is resolved with the
        // attitude at the start of the interval, corrected for the navigation frame's own rotation.
        let w_in = w_ie + w_en;
        let f_n_dt = q_old * nu - (w_in * dt).cross(&(q_old * nu)) * 0.5;

        // Attitude: C(+) = Exp(−ω_in dt) C(−) Exp(α)  (Groves eq. 5.76 with exact exponentials).
        st.q = Quat::from_scaled_axis(-w_in * dt) * q_old * Quat::from_scaled_axis(alpha);

        // Velocity (Groves eq. 5.54): gravity at the start of the interval, Coriolis and transport
        // terms from the old velocity.
        let g_n = Vec3::new(0.0, 0.0, earth::gravity(lat0, h0));
        let v1 = v0 + f_n_dt + (g_n - (2.0 * w_ie + w_en).cross(&v0)) * dt;

        // Position (Groves eqs. 5.56): height, then latitude with the new height, then longitude.
        let h1 = h0 - 0.5 * dt * (v0.z + v1.z);
        let (rn0, re0) = earth::radii(lat0);
        let lat1_guess = lat0 + 0.5 * dt * (v0.x / (rn0 + h0) + v1.x / (rn0 + h1));
        let (rn1, re1) = earth::radii(lat1_guess);
        let lat1 = lat0 + 0.5 * dt * (v0.x / (rn0 + h0) + v1.x / (rn1 + h1));
        let lon1 = st.pos.lon
            + 0.5 * dt * (v0.y / ((re0 + h0) * lat0.cos()) + v1.y / ((re1 + h1) * lat1.cos()));

        st.pos = Geodetic {
            lat: lat1,
            lon: lon1,
            h: h1,
        };
        st.v_n = v1;
        st.t = s.t;
        Some(StepInfo {
            dt,
            f_n: f_n_dt / dt,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frames::Euler;

    fn at_rest(lat_deg: f64, yaw: f64) -> (NavState, Vec3, Vec3) {
        let pos = Geodetic::from_degrees(lat_deg, 35.0, 0.0);
        let q = Euler {
            roll: 0.0,
            pitch: 0.0,
            yaw,
        }
        .to_quat();
        let g = earth::gravity(pos.lat, pos.h);
        // A perfect IMU at rest on the earth: it measures −g (up) and the earth rate, in body axes.
        let f_b = q.inverse() * Vec3::new(0.0, 0.0, -g);
        let w_b = q.inverse() * earth::earth_rate_n(pos.lat);
        let st = NavState {
            t: 0.0,
            pos,
            v_n: Vec3::zeros(),
            q,
            b_a: Vec3::zeros(),
            b_g: Vec3::zeros(),
        };
        (st, f_b, w_b)
    }

    #[test]
    fn perfect_stationary_imu_stays_put_for_an_hour() {
        let (st, f_b, w_b) = at_rest(32.77, 0.7);
        let mut ins = Strapdown::new(st);
        let o = crate::earth::Origin::new(st.pos);
        for k in 0..=(3600 * 120) {
            ins.step(&ImuSample {
                t: k as f64 / 120.0,
                f_b,
                w_b,
            });
        }
        let p = o.to_ned(&ins.state.pos);
        // Only integration round-off and the neglected gravity-vector deflection remain: metres-level
        // drift in an hour would mean a wrong gravity, Coriolis or earth-rate term.
        assert!(p.norm() < 0.5, "drift {p}");
        assert!(ins.state.v_n.norm() < 1e-3, "{}", ins.state.v_n);
        let e = Euler::from_quat(&ins.state.q);
        assert!(e.roll.abs() < 1e-6 && e.pitch.abs() < 1e-6 && (e.yaw - 0.7).abs() < 1e-6);
    }

    #[test]
    fn ignoring_earth_rate_is_visible() {
        // The same IMU with the earth rate removed from the gyros must *not* stay put: the INS
        // sees the navigation frame rotating under it (a test that the earth-rate term matters).
        let (st, f_b, _) = at_rest(32.77, 0.0);
        let mut ins = Strapdown::new(st);
        for k in 0..=(600 * 120) {
            ins.step(&ImuSample {
                t: k as f64 / 120.0,
                f_b,
                w_b: Vec3::zeros(),
            });
        }
        let e = Euler::from_quat(&ins.state.q);
        // Over 600 s the frame turns by ω_ie·600 ≈ 0.044 rad: heading drifts by ω_ie·sinL·600.
        let expect = earth::OMEGA_IE * (32.77f64).to_radians().sin() * 600.0;
        assert!(
            (e.yaw.abs() - expect).abs() < 0.1 * expect,
            "{} vs {expect}",
            e.yaw
        );
    }

    #[test]
    fn constant_rotation_integrates_to_exact_attitude() {
        // Rotate about a fixed tilted body axis at 90 °/s (inertial rate) for 4 s, at 120 Hz, while
        // the accelerometers feel exactly the support force, so the vehicle stays put. The exact
        // attitude is C(t) = Exp(−ω_ie t) C(0) Exp(ω t).
        let (st, _, _) = at_rest(0.0, 0.0);
        let g = earth::gravity(0.0, 0.0);
        let axis = nalgebra::Unit::new_normalize(Vec3::new(1.0, -2.0, 3.0));
        let rate = std::f64::consts::FRAC_PI_2;
        let w_ie = earth::earth_rate_n(0.0);
        let exact =
            |t: f64| Quat::from_scaled_axis(-w_ie * t) * Quat::from_axis_angle(&axis, rate * t);
        let mut ins = Strapdown::new(st);
        for k in 0..=480 {
            let t = k as f64 / 120.0;
            let f_b = exact(t).inverse() * Vec3::new(0.0, 0.0, -g);
            ins.step(&ImuSample {
                t,
                f_b,
                w_b: axis.into_inner() * rate,
            });
        }
        let exact = exact(4.0);
        let err = (exact.inverse() * ins.state.q).angle();
        assert!(err < 1e-9, "attitude error {err} rad");
    }

    #[test]
    fn coning_motion_has_small_attitude_error() {
        // Coning: q(t) = Exp(β [0, cos Ωt, sin Ωt]) wobbles the body axis at 2 Hz; we integrate its
        // body rates sampled at 120 Hz (earth rate ignored in the rates, included in the truth) and
        // compare with the exact attitude after 10 s. A second-order coning algorithm leaves a drift of
        // order β²Ω(Ωh)²/24 per second (Savage §7.1.1.1), ≈ 2e-4 rad over these 10 s; uncompensated
        // single-sample integration would be an order of magnitude worse.
        let beta: f64 = 0.05;
        let om = 2.0 * std::f64::consts::PI * 2.0; // 2 Hz coning
        let q_at =
            |t: f64| Quat::from_scaled_axis(Vec3::new(0.0, (om * t).cos(), (om * t).sin()) * beta);
        let rate_at = |t: f64| {
            // ω_b = 2 q⁻¹ q̇ by central difference of the exact attitude (accurate to 1e-10).
            let h = 1e-5;
            let dq = q_at(t).inverse() * q_at(t + h);
            let dm = q_at(t).inverse() * q_at(t - h);
            (dq.scaled_axis() - dm.scaled_axis()) / (2.0 * h)
        };
        let (mut st, _, _) = at_rest(0.0, 0.0);
        st.q = q_at(0.0);
        let mut ins = Strapdown::new(st);
        let g = earth::gravity(0.0, 0.0);
        let w_ie = earth::earth_rate_n(0.0);
        let truth = |t: f64| Quat::from_scaled_axis(-w_ie * t) * q_at(t);
        for k in 0..=1200 {
            let t = k as f64 / 120.0;
            let f_b = truth(t).inverse() * Vec3::new(0.0, 0.0, -g);
            ins.step(&ImuSample {
                t,
                f_b,
                w_b: rate_at(t),
            });
        }
        let exact = truth(10.0);
        let err = (exact.inverse() * ins.state.q).angle();
        assert!(err < 5e-4, "coning attitude error {err} rad");
    }

    #[test]
    fn constant_acceleration_north() {
        // A level vehicle accelerating north at 1 m/s² for 20 s: v = 20 m/s, s = 200 m. To stay level
        // over the curved earth its gyros also sense the transport rate −v_N/(R_N+h) about east.
        let (st, f_b, w_b) = at_rest(32.77, 0.0);
        let mut ins = Strapdown::new(st);
        let o = crate::earth::Origin::new(st.pos);
        let (r_n, _) = earth::radii(st.pos.lat);
        for k in 0..=2400 {
            let t = k as f64 / 120.0;
            let f = f_b + Vec3::new(1.0, 0.0, 0.0);
            let w = w_b + Vec3::new(0.0, -t / r_n, 0.0);
            ins.step(&ImuSample { t, f_b: f, w_b: w });
        }
        let p = o.to_ned(&ins.state.pos);
        assert!((ins.state.v_n.x - 20.0).abs() < 1e-3, "{}", ins.state.v_n);
        // Coriolis deflects east by ω_ie sinL · a t³/3 ≈ 0.1 m: checks the sign of the term.
        let east = earth::OMEGA_IE * (32.77f64).to_radians().sin() * 1.0 * 20f64.powi(3) / 3.0;
        assert!((p.x - 200.0).abs() < 0.05, "{p}");
        assert!((p.y - east).abs() < 0.3 * east, "{} vs {east}", p.y);
    }
}
