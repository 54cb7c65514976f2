//! A multirotor's rotor drag (Martin & Salaün 2010; Leishman, Macdonald, Beard & McLain 2014):
//! the rotors' thrust is along the body z axis, so the horizontal body-frame specific force is
//! the drag alone, which for a rotor is linear in the air velocity: f_v,xy ≈ −k·v_v,xy. Unlike a
//! zero-acceleration model it holds through manoeuvres; it measures the velocity relative to the
//! air, so the wind and the airframe's uncertainty belong in its 1-σ.
//!
//! The accelerometer reads truth + bias, so h(x) = −k·(C_b^v C_n^b v_n)_xy + (C_b^v b_a)_xy and
//! the drag relation also observes the horizontal accelerometer bias.
//!
//! Where the airframe's drag is measurably not linear, a quadratic term joins it (parasitic
//! drag of the frame, ∝ v|v|, beside the rotors' induced drag ∝ v: Leishman et al. 2014 §II):
//! f_xy = −(k + k₂|v_xy|)·v_xy. ArduCopter SITL's copter is f = −0.25 v − 0.036 v|v|
//! (`mqnav-sitl copter` fits it on its truth): the one k that fits 4.5 m/s (0.45) reads a
//! copter slowing through a corner at 2 m/s 0.45 m/s too slow.

use crate::config::{Problems, Validate};
use crate::frames::Vec3;
use crate::nav::aiding::constraints::Mounting;
use crate::nav::aiding::{MeasurementModel, Nominal};
use crate::nav::ekf::{IBA, N};
use nalgebra::{Matrix2, SMatrix, Vector2};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DragConfig {
    pub enabled: bool,
    /// Drag coefficient over mass, 1/s.
    pub k_per_s: f64,
    /// The quadratic term k₂ of f = −(k + k₂|v|)·v, 1/m (0: linear).
    pub quadratic_per_m: f64,
    /// 1-σ of the relation per update (the mean specific force over one constraint interval),
    /// m/s²: vibration, wind, the airframe's uncertainty in k.
    pub sigma_m_s2: f64,
}

impl Default for DragConfig {
    /// Fitted on the quadrotor's training sessions (12.23, 12.25, 12.49, 13.52; `cargo run
    /// --example fit_drag`): k = 0.243 1/s on 0.1-s means (0.235 forward, 0.245 sideways, the
    /// same to 0.001 on each of the four DOTs), residual 1-σ 0.66 m/s², R² 0.29; on 1-s means
    /// k = 0.251, residual 0.23 m/s² (R² 0.75), close to white. 1-σ 1.0 m/s² at 10 Hz: 1.5× the
    /// residual, for another airframe's k (±30 % at 3 m/s is 0.2 m/s² on a 1-s mean) and wind.
    fn default() -> Self {
        Self {
            enabled: true,
            k_per_s: 0.25,
            quadratic_per_m: 0.0,
            sigma_m_s2: 1.0,
        }
    }
}

impl Validate for DragConfig {
    fn check(&self, p: &mut Problems) {
        p.positive("k_per_s", self.k_per_s);
        p.non_negative("quadratic_per_m", self.quadratic_per_m);
        p.positive("sigma_m_s2", self.sigma_m_s2);
    }
}

/// z = the mean measured horizontal specific force in the vehicle frame.
#[derive(Debug, Clone, Copy)]
pub struct RotorDrag {
    pub mounting: Mounting,
    /// Mean measured specific force, IMU frame, m/s².
    pub f_b: Vec3,
    pub k: f64,
    /// The quadratic term, 1/m ([`DragConfig::quadratic_per_m`]).
    pub k2: f64,
    pub sigma: f64,
    pub gate: Option<f64>,
}

impl RotorDrag {
    /// ∂f_xy/∂v_xy of f = −(k + k₂|v|)·v: −(k + k₂|v|) I − k₂ v vᵀ/|v|.
    fn slope(&self, v: &Vector2<f64>) -> Matrix2<f64> {
        let s = v.norm();
        let mut j = Matrix2::identity() * -(self.k + self.k2 * s);
        if s > 1e-9 {
            j -= v * v.transpose() * (self.k2 / s);
        }
        j
    }
}

impl MeasurementModel<2> for RotorDrag {
    fn predict(&self, x: &Nominal) -> Option<Vector2<f64>> {
        let (v, _) = self.mounting.velocity(x);
        let b = self.mounting.c_vb * x.state.b_a;
        let v = Vector2::new(v.x, v.y);
        let f = v * -(self.k + self.k2 * v.norm());
        Some(Vector2::new(f.x + b.x, f.y + b.y))
    }
    fn residual(&self, x: &Nominal) -> Option<Vector2<f64>> {
        let f = self.mounting.c_vb * self.f_b;
        self.predict(x).map(|h| Vector2::new(f.x, f.y) - h)
    }
    fn jacobian(&self, x: &Nominal) -> (SMatrix<f64, 2, N>, Option<SMatrix<f64, 2, 3>>) {
        let (v, hv) = self.mounting.velocity(x);
        let mut h = self.slope(&Vector2::new(v.x, v.y)) * hv.fixed_rows::<2>(0);
        h.fixed_view_mut::<2, 3>(0, IBA)
            .copy_from(&self.mounting.c_vb.fixed_rows::<2>(0));
        (h, None)
    }
    fn noise(&self) -> SMatrix<f64, 2, 2> {
        SMatrix::<f64, 2, 2>::identity() * self.sigma.powi(2)
    }
    fn gate(&self) -> Option<f64> {
        self.gate
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frames::Euler;
    use crate::nav::aiding::fuse;
    use crate::nav::ekf::tests::{moving_state, noise, sigma};
    use crate::nav::ekf::{Ekf, UpdateOutcome};

    /// A multirotor flying 4 m/s north with k = 0.4 reads −1.6 m/s² along its nose; an INS that
    /// believes it hovers is pulled toward 4 m/s.
    #[test]
    fn drag_pulls_the_velocity_toward_what_the_specific_force_says() {
        let mut st = moving_state();
        st.q = Euler::default().to_quat();
        st.v_n = Vec3::zeros();
        let mut s = sigma();
        s.vel = Vec3::repeat(3.0);
        s.accel_bias = Vec3::repeat(1e-3);
        let mut ekf = Ekf::new(st, &s, noise());
        let m = RotorDrag {
            mounting: Mounting::default(),
            f_b: Vec3::new(-1.6, 0.0, -9.8),
            k: 0.4,
            k2: 0.0,
            sigma: 0.2,
            gate: None,
        };
        assert!(matches!(fuse(&mut ekf, &m), UpdateOutcome::Accepted { .. }));
        let v = ekf.state().v_n;
        // Prior σ_v = 3, measurement σ_v = 0.2/0.4 = 0.5: the estimate moves 9/9.25 of the way.
        assert!((v.x - 4.0 * 9.0 / 9.25).abs() < 0.02, "{v}");
        assert!(v.y.abs() < 1e-9 && v.z.abs() < 1e-9, "{v}");
    }

    /// The quadratic model's prediction against f = −(k + k₂|v|)·v evaluated by hand (its
    /// Jacobian is checked with every source's in `aiding::tests`).
    #[test]
    fn quadratic_drag_predicts_its_formula() {
        let mut st = moving_state();
        st.q = Euler::default().to_quat();
        st.v_n = Vec3::new(3.0, -1.0, 0.2);
        st.b_a = Vec3::zeros();
        let ekf = Ekf::new(st, &sigma(), noise());
        let m = RotorDrag {
            mounting: Mounting::default(),
            f_b: Vec3::zeros(),
            k: 0.25,
            k2: 0.036,
            sigma: 0.2,
            gate: None,
        };
        let x = Nominal::of(&ekf);
        let s = 10f64.sqrt();
        let f = m.predict(&x).unwrap();
        assert!((f.x + (0.25 + 0.036 * s) * 3.0).abs() < 1e-12, "{f}");
        assert!((f.y - (0.25 + 0.036 * s) * 1.0).abs() < 1e-12, "{f}");
    }
}
