//! Network measurements for the EKF: the paper's position update and ours.
//!
//! * **Paper** (its eqs. for z^MQN and H^MQN): the dead-reckoned position is fused as an absolute
//!   position, H = [I 0 0 0 0], with a fixed R. The paper notes that this ignores the correlation
//!   between the network's measurement (made of the same IMU data) and the INS's process noise.
//! * **Ours**: a displacement measurement between the window's first and last sample. The filter
//!   clones its position at the window start (stochastic cloning), so the measurement constrains the
//!   INS's motion *over the window* only, and is fused with the network's own variance; nothing is
//!   counted twice. The residual is taken in the heading frame of the clone:
//!   y = Δp_h(network) − R_z(ψ̂_a)ᵀ (p̂_b − p̂_a), H = R_z(ψ̂_a)ᵀ [I at δp_b, −I at δp_a] plus the
//!   heading error column ∂y/∂ε_D = (m̂_y, −m̂_x, 0), so that the network's sense of which way the
//!   body moves also corrects the heading.

use crate::config::{Problems, Validate};
use crate::frames::{Euler, Vec3};
use crate::mqn::model::Prediction;
use crate::mqn::window::ned_to_heading;
use crate::nav::ekf::{Ekf, Measurement, UpdateOutcome, IE, IP, N};
use nalgebra::{Matrix3, SMatrix};

/// Settings of the network measurement.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetworkUpdateConfig {
    /// Lower bound on the network's 1-σ per axis, m (the variance head is trusted above it).
    pub sigma_floor_m: f64,
    /// Multiplies the network's variance.
    pub variance_scale: f64,
    /// χ² gate (3 dof); 0 disables.
    pub gate_chi2: f64,
    /// The paper's update: fixed 1-σ of the dead-reckoned position, m (horizontal, vertical).
    pub paper_sigma_h_m: f64,
    pub paper_sigma_v_m: f64,
    /// Let the displacement correct the heading (the ∂y/∂ε_D column). Right when the network's
    /// frame is the body heading; wrong for a course-aligned network on a slipping vehicle.
    pub correct_heading: bool,
}

impl Default for NetworkUpdateConfig {
    fn default() -> Self {
        Self {
            sigma_floor_m: 0.05,
            variance_scale: 1.0,
            gate_chi2: 0.0,
            paper_sigma_h_m: 1.0,
            paper_sigma_v_m: 1.0,
            correct_heading: true,
        }
    }
}

impl Validate for NetworkUpdateConfig {
    fn check(&self, p: &mut Problems) {
        p.positive("variance_scale", self.variance_scale);
        p.positive("paper_sigma_h_m", self.paper_sigma_h_m);
        p.positive("paper_sigma_v_m", self.paper_sigma_v_m);
        p.non_negative("sigma_floor_m", self.sigma_floor_m);
        p.non_negative("gate_chi2", self.gate_chi2);
    }
}

impl NetworkUpdateConfig {
    fn gate(&self) -> Option<f64> {
        (self.gate_chi2 > 0.0).then_some(self.gate_chi2)
    }

    /// The network's measurement covariance in the heading frame.
    pub fn covariance(&self, p: &Prediction) -> Matrix3<f64> {
        let floor = self.sigma_floor_m * self.sigma_floor_m;
        let v = p
            .var_h
            .unwrap_or(Vec3::repeat(floor))
            .map(|x| (x * self.variance_scale).max(floor));
        Matrix3::from_diagonal(&v)
    }
}

/// Ours: fuse the window's displacement against the clone taken at the window start.
pub fn displacement_update(
    ekf: &mut Ekf,
    p: &Prediction,
    cfg: &NetworkUpdateConfig,
) -> UpdateOutcome {
    let (Some(m), Some((_, _, q_a)), Some(dp)) =
        (p.disp_h, ekf.clone_epoch(), ekf.predicted_displacement())
    else {
        return UpdateOutcome::Invalid;
    };
    let psi_a = Euler::from_quat(&q_a).yaw;
    let (s, c) = psi_a.sin_cos();
    // R_z(ψ)ᵀ: NED → heading frame.
    #[rustfmt::skip]
    let rt = Matrix3::new(
         c,   s,  0.0,
        -s,   c,  0.0,
        0.0, 0.0, 1.0,
    );
    let m_hat = ned_to_heading(&dp, psi_a);
    let mut h = SMatrix::<f64, 3, N>::zeros();
    h.fixed_view_mut::<3, 3>(0, IP).copy_from(&rt);
    if cfg.correct_heading {
        h[(0, IE + 2)] = m_hat.y;
        h[(1, IE + 2)] = -m_hat.x;
    }
    let meas = Measurement {
        residual: m - m_hat,
        h,
        h_clone: Some(-rt),
        r: cfg.covariance(p),
        gate: cfg.gate(),
    };
    ekf.update(&meas)
}

/// The paper's: fuse a dead-reckoned position z (NED tangent-plane metres about `origin`) as an
/// absolute position with the fixed R of the configuration.
pub fn paper_position_update(
    ekf: &mut Ekf,
    origin: &crate::earth::Origin,
    z_ned: &Vec3,
    cfg: &NetworkUpdateConfig,
) -> UpdateOutcome {
    let r = Matrix3::from_diagonal(&Vec3::new(
        cfg.paper_sigma_h_m.powi(2),
        cfg.paper_sigma_h_m.powi(2),
        cfg.paper_sigma_v_m.powi(2),
    ));
    ekf.update_position(&origin.to_geodetic(z_ned), &r, cfg.gate())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::earth::{self, Geodetic};
    use crate::frames::{ImuSample, Quat};
    use crate::nav::ekf::InitialSigma;
    use crate::nav::ins::NavState;

    fn ekf_moving_east(yaw: f64) -> Ekf {
        let st = NavState {
            t: 0.0,
            pos: Geodetic::from_degrees(32.77, 35.02, 10.0),
            v_n: Vec3::new(0.0, 3.0, 0.0),
            q: Euler {
                roll: 0.0,
                pitch: 0.0,
                yaw,
            }
            .to_quat(),
            b_a: Vec3::zeros(),
            b_g: Vec3::zeros(),
        };
        let sig = InitialSigma {
            pos: Vec3::repeat(1.0),
            vel: Vec3::repeat(1.0),
            att: Vec3::new(0.01, 0.01, 0.3),
            accel_bias: Vec3::repeat(0.05),
            gyro_bias: Vec3::repeat(0.001),
        };
        Ekf::new(
            st,
            &sig,
            crate::nav::config::ImuSpec::default().process_noise(),
        )
    }

    /// Propagate one second of level, unaccelerated flight.
    fn fly_one_second(ekf: &mut Ekf) {
        let g = earth::gravity(ekf.state().pos.lat, ekf.state().pos.h);
        let q: Quat = ekf.state().q;
        for k in 0..=119 {
            let f_b = q.inverse() * Vec3::new(0.0, 0.0, -g);
            ekf.propagate(&ImuSample {
                t: k as f64 / 120.0,
                f_b,
                w_b: Vec3::zeros(),
            })
            .unwrap();
            if k == 0 {
                ekf.clone_position();
            }
        }
    }

    #[test]
    fn consistent_displacement_changes_nothing_much() {
        let mut ekf = ekf_moving_east(std::f64::consts::FRAC_PI_2);
        fly_one_second(&mut ekf);
        let dp = ekf.predicted_displacement().unwrap();
        // The network says exactly what the INS did (about 2.975 m straight ahead, nose east).
        let m = ned_to_heading(&dp, std::f64::consts::FRAC_PI_2);
        assert!(
            (m.x - 3.0 * 119.0 / 120.0).abs() < 1e-3 && m.y.abs() < 1e-3,
            "{m}"
        );
        let p = Prediction {
            d: m.xy().norm(),
            dh: -m.z,
            disp_h: Some(m),
            var_h: Some(Vec3::repeat(0.01)),
        };
        let v0 = ekf.state().v_n;
        let out = displacement_update(&mut ekf, &p, &NetworkUpdateConfig::default());
        assert!(
            matches!(out, UpdateOutcome::Accepted { nis } if nis < 1e-9),
            "{out:?}"
        );
        assert!((ekf.state().v_n - v0).norm() < 1e-9);
    }

    #[test]
    fn a_shorter_displacement_slows_the_ins_down() {
        let mut ekf = ekf_moving_east(std::f64::consts::FRAC_PI_2);
        fly_one_second(&mut ekf);
        // The INS flew 3 m east; the network measured 2 m: velocity must drop toward 2 m/s.
        let p = Prediction {
            d: 2.0,
            dh: 0.0,
            disp_h: Some(Vec3::new(2.0 * 119.0 / 120.0, 0.0, 0.0)),
            var_h: Some(Vec3::repeat(0.01)),
        };
        let cfg = NetworkUpdateConfig {
            gate_chi2: 0.0,
            ..Default::default()
        };
        displacement_update(&mut ekf, &p, &cfg);
        let v = ekf.state().v_n;
        assert!(v.y < 2.7 && v.y > 1.5, "{v}");
        assert!(v.x.abs() < 0.2, "{v}");
    }

    #[test]
    fn the_displacement_corrects_a_wrong_heading() {
        // The INS believes the nose points north-east (45°) while flying east; the network says
        // the body moved straight ahead. Heading is the only way to reconcile both: it must move
        // toward 90°.
        let mut ekf = ekf_moving_east(45f64.to_radians());
        fly_one_second(&mut ekf);
        let dp = ekf.predicted_displacement().unwrap();
        let p = Prediction {
            d: dp.norm(),
            dh: 0.0,
            disp_h: Some(Vec3::new(dp.norm(), 0.0, 0.0)),
            var_h: Some(Vec3::repeat(0.0025)),
        };
        let cfg = NetworkUpdateConfig {
            gate_chi2: 0.0,
            ..Default::default()
        };
        displacement_update(&mut ekf, &p, &cfg);
        let yaw = Euler::from_quat(&ekf.state().q).yaw.to_degrees();
        assert!(yaw > 60.0, "heading {yaw}°");
    }

    #[test]
    fn without_a_clone_there_is_no_update() {
        let mut ekf = ekf_moving_east(0.0);
        let p = Prediction {
            d: 1.0,
            dh: 0.0,
            disp_h: Some(Vec3::new(1.0, 0.0, 0.0)),
            var_h: None,
        };
        assert_eq!(
            displacement_update(&mut ekf, &p, &NetworkUpdateConfig::default()),
            UpdateOutcome::Invalid
        );
    }
}
