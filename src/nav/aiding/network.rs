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
//!   heading error column ∂h/∂ε_D = (m̂_y, −m̂_x, 0), so that the network's sense of which way the
//!   body moves also corrects the heading.

use crate::config::{Problems, Validate};
use crate::earth::{self, Origin};
use crate::frames::{Euler, Vec3};
use crate::mqn::dr::{self, DrEquations};
use crate::mqn::model::Prediction;
use crate::mqn::window::{ned_to_heading, WINDOW};
use crate::nav::aiding::gnss::Position;
use crate::nav::aiding::network_error::{
    Agreement, ErrorAwareDisplacement, NetworkErrorConfig, Trust, WindowRole,
};
use crate::nav::aiding::{fuse, Deweighted, MeasurementModel, Nominal};
use crate::nav::ekf::{Ekf, UpdateOutcome, IE, IP, N};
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
    /// Let the displacement correct the heading (the ∂h/∂ε_D column). Right when the network's
    /// frame is the body heading; wrong for a course-aligned network on a slipping vehicle.
    pub correct_heading: bool,
    /// A displacement whose correction would move the position by more than this many prior σ_h
    /// is down-weighted to fit, and then leaves σ_h as it was ([`StepRule::Deweight`]; issue 13
    /// defect 2). 0: the filter's own rule (refusal at `estimator.max_step_sigmas`).
    pub max_step_sigmas: f64,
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
            max_step_sigmas: 3.0,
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
        p.non_negative("max_step_sigmas", self.max_step_sigmas);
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

/// Which measurement model turns a window into an update.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum UpdateModel {
    /// The paper's: dead-reckoned position (x += d cos ψ, …) as an absolute position.
    Paper,
    /// Ours: displacement over the window against a position clone, with the network's variance.
    Displacement,
}

/// Ours: the window's displacement m in the heading frame of the clone taken at the window start,
/// h(x) = R_z(ψ_a)ᵀ (p_b − p_a).
#[derive(Debug, Clone, Copy)]
pub struct Displacement {
    pub m: Vec3,
    pub r: Matrix3<f64>,
    pub gate: Option<f64>,
    /// Include the heading column of H ([`NetworkUpdateConfig::correct_heading`]).
    pub correct_heading: bool,
}

/// R_z(ψ)ᵀ: NED → heading frame.
fn ned_to_heading_matrix(psi: f64) -> Matrix3<f64> {
    let (s, c) = psi.sin_cos();
    #[rustfmt::skip]
    let rt = Matrix3::new(
         c,   s,  0.0,
        -s,   c,  0.0,
        0.0, 0.0, 1.0,
    );
    rt
}

impl Displacement {
    /// The clone's heading ψ_a and h(x); None without a clone.
    fn at(&self, x: &Nominal) -> Option<(f64, Vec3)> {
        let (pos_a, q_a) = x.clone?;
        let psi_a = Euler::from_quat(&q_a).yaw;
        let dp = earth::local_delta_ned(&x.state.pos, &pos_a);
        Some((psi_a, ned_to_heading(&dp, psi_a)))
    }
}

impl MeasurementModel<3> for Displacement {
    fn predict(&self, x: &Nominal) -> Option<Vec3> {
        self.at(x).map(|(_, m_hat)| m_hat)
    }
    fn residual(&self, x: &Nominal) -> Option<Vec3> {
        self.predict(x).map(|m_hat| self.m - m_hat)
    }
    /// R_z(ψ̂_a)ᵀ at δp, −R_z(ψ̂_a)ᵀ at the clone's δp_a and, with `correct_heading`,
    /// ∂h/∂ψ_a = (m̂_y, −m̂_x, 0) at ε_D: the clone has no attitude error of its own, so its heading
    /// error is taken to be the current one (a window lasts 1 s), and the share of the tilt
    /// errors in the heading error (tan θ, small for a level clone) is neglected.
    fn jacobian(&self, x: &Nominal) -> (SMatrix<f64, 3, N>, Option<Matrix3<f64>>) {
        let mut h = SMatrix::<f64, 3, N>::zeros();
        let Some((psi_a, m_hat)) = self.at(x) else {
            return (h, Some(Matrix3::zeros()));
        };
        let rt = ned_to_heading_matrix(psi_a);
        h.fixed_view_mut::<3, 3>(0, IP).copy_from(&rt);
        if self.correct_heading {
            h[(0, IE + 2)] = m_hat.y;
            h[(1, IE + 2)] = -m_hat.x;
        }
        (h, Some(-rt))
    }
    fn noise(&self) -> Matrix3<f64> {
        self.r
    }
    fn gate(&self) -> Option<f64> {
        self.gate
    }
}

/// The network as an aiding source: turns each window's prediction into an update of the chosen
/// [`UpdateModel`], and keeps the paper's dead-reckoning chain.
#[derive(Debug, Clone)]
pub struct NetworkAiding {
    cfg: NetworkUpdateConfig,
    model: UpdateModel,
    /// The paper's dead-reckoning chain (NED about the origin) and the heading it uses.
    chain: Option<Vec3>,
    window_heading: Option<f64>,
    /// With the network's error states ([`crate::nav::aiding::network_error`]): its settings and
    /// the agreement with GNSS measured so far.
    errors: Option<(NetworkErrorConfig, Agreement)>,
}

impl NetworkAiding {
    pub fn new(cfg: NetworkUpdateConfig, model: UpdateModel) -> Self {
        Self {
            cfg,
            model,
            chain: None,
            window_heading: None,
            errors: None,
        }
    }

    /// Model the network's error as filter states, learnt in [`WindowRole::Learn`] windows
    /// (the displacement update only: the paper's has no window of its own to compare).
    pub fn with_error_states(mut self, cfg: NetworkErrorConfig) -> Self {
        if self.model == UpdateModel::Displacement {
            self.errors = Some((cfg, Agreement::new(cfg)));
        }
        self
    }

    /// Whether the error states are modelled (and GNSS-aided windows should be learnt from).
    pub fn learns(&self) -> bool {
        self.errors.is_some()
    }

    /// Whether the network may aid the INS: always without error states, else once its
    /// agreement with GNSS earned it ([`Agreement::trusted`], with the states `ekf` learnt).
    pub fn trusted(&self, ekf: &Ekf) -> bool {
        self.trust(ekf) == Trust::Trusted
    }

    /// [`NetworkAiding::trusted`], with the reason where not.
    pub fn trust(&self, ekf: &Ekf) -> Trust {
        let e = ekf.network_error();
        self.errors
            .as_ref()
            .map_or(Trust::Trusted, |(_, a)| a.verdict(e.as_ref()))
    }

    /// The agreement measured so far, with error states.
    pub fn agreement(&self) -> Option<&Agreement> {
        self.errors.as_ref().map(|(_, a)| a)
    }

    /// The filter started at `pos` (NED about the origin): the paper's chain starts there, and
    /// the error states, where modelled, at their prior.
    pub fn reset(&mut self, ekf: &mut Ekf, pos: Vec3) {
        self.chain = Some(pos);
        if let Some((cfg, _)) = &self.errors {
            let (sigma, walk) = cfg.sigma_and_walk();
            ekf.init_network_error(sigma, walk);
        }
    }

    /// A window starts: clone the position (ours), and take the heading the paper's dead
    /// reckoning uses: `heading` (the AHRS's) if any, else the INS's. `anchored`: GNSS anchors
    /// the filter, and the paper's chain restarts from it.
    pub fn start_window(
        &mut self,
        ekf: &mut Ekf,
        origin: &Origin,
        heading: Option<f64>,
        anchored: bool,
    ) {
        ekf.clone_position();
        self.window_heading = Some(heading.unwrap_or_else(|| Euler::from_quat(&ekf.state().q).yaw));
        if anchored {
            self.chain = Some(origin.to_ned(&ekf.state().pos));
        }
    }

    /// Fuse the network's prediction for the window that just ended, to aid the INS or, with
    /// error states, to learn them ([`WindowRole`]; without error states a learning window is
    /// not fused).
    pub fn update(
        &mut self,
        ekf: &mut Ekf,
        origin: &Origin,
        p: &Prediction,
        role: WindowRole,
    ) -> UpdateOutcome {
        match self.model {
            UpdateModel::Displacement => {
                let Some(m) = p.disp_h else {
                    return UpdateOutcome::Invalid;
                };
                let mut d = Displacement {
                    m,
                    r: self.cfg.covariance(p),
                    gate: self.cfg.gate(),
                    correct_heading: self.cfg.correct_heading,
                };
                let k = self.cfg.max_step_sigmas;
                match &mut self.errors {
                    Some((_, agreement)) if ekf.network_error().is_some() => {
                        d.r *= agreement.inflation();
                        let e = ErrorAwareDisplacement { disp: d, role };
                        let out = match k {
                            k if k > 0.0 => fuse(ekf, &Deweighted(e, k)),
                            _ => fuse(ekf, &e),
                        };
                        if let (WindowRole::Learn, UpdateOutcome::Accepted { nis }) = (role, out) {
                            agreement.learnt(nis);
                        }
                        out
                    }
                    _ if role == WindowRole::Learn => UpdateOutcome::Invalid,
                    _ if k > 0.0 => fuse(ekf, &Deweighted(d, k)),
                    _ => fuse(ekf, &d),
                }
            }
            UpdateModel::Paper => {
                let psi = self
                    .window_heading
                    .unwrap_or_else(|| Euler::from_quat(&ekf.state().q).yaw);
                let chain = self.chain.get_or_insert_with(Vec3::zeros);
                *chain += dr::window_displacement(p, psi, DrEquations::Paper)
                    * dr::span_to_stride(WINDOW);
                let (h, v) = (self.cfg.paper_sigma_h_m, self.cfg.paper_sigma_v_m);
                let position = Position {
                    z: origin.to_geodetic(chain),
                    r: Matrix3::from_diagonal(&Vec3::new(h.powi(2), h.powi(2), v.powi(2))),
                    gate: self.cfg.gate(),
                };
                fuse(ekf, &position)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::earth::{self, Geodetic};
    use crate::frames::{ImuSample, Quat};
    use crate::nav::ekf::tests::{moving_state, noise, sigma};
    use crate::nav::ekf::InitialSigma;
    use crate::nav::ins::NavState;

    fn displacement_update(
        ekf: &mut Ekf,
        p: &Prediction,
        cfg: &NetworkUpdateConfig,
    ) -> UpdateOutcome {
        let origin = Origin::protocol_default();
        NetworkAiding::new(*cfg, UpdateModel::Displacement).update(ekf, &origin, p, WindowRole::Aid)
    }

    /// A displacement in the clone's heading frame, without the heading column (as a plain
    /// NED displacement: the regressions below were found with one).
    fn plain(m: Vec3, var: f64) -> Displacement {
        Displacement {
            m,
            r: Matrix3::identity() * var,
            gate: None,
            correct_heading: false,
        }
    }

    /// What the filter predicts for the window (heading frame of the clone).
    fn predicted(ekf: &Ekf) -> Option<Vec3> {
        plain(Vec3::zeros(), 1.0).predict(&Nominal::of(ekf))
    }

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
        // The network says exactly what the INS did (about 2.975 m straight ahead, nose east).
        let m = predicted(&ekf).unwrap();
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
        let dp = predicted(&ekf).unwrap();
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

    #[test]
    fn displacement_update_needs_a_clone_and_uses_it() {
        let mut ekf = Ekf::new(moving_state(), &sigma(), noise());
        assert_eq!(
            fuse(&mut ekf, &plain(Vec3::zeros(), 1.0)),
            UpdateOutcome::Invalid
        );
        ekf.clone_position();
        // Right after cloning the displacement is known exactly (clone and state fully
        // correlated): a zero-displacement measurement changes nothing and keeps P.
        let p0 = *ekf.covariance();
        let out = fuse(&mut ekf, &plain(Vec3::zeros(), 0.01));
        assert!(matches!(out, UpdateOutcome::Accepted { nis } if nis.abs() < 1e-12));
        assert!((ekf.covariance() - p0).abs().max() < 1e-12);
    }

    #[test]
    fn coasting_carries_the_clone_cross_covariance() {
        // Regression (tests/properties.rs): clone, coast across a silence, then fuse a
        // displacement: with the clone's cross-covariance left behind, P lost definiteness.
        let mut ekf = Ekf::new(moving_state(), &sigma(), noise());
        ekf.propagate(&ImuSample {
            t: 0.0,
            f_b: Vec3::new(0.0, 0.0, -9.8),
            w_b: Vec3::zeros(),
        })
        .unwrap();
        // A velocity error correlated with the position one (coasting makes it), then the clone.
        ekf.reset_position(ekf.state().pos, &Vec3::repeat(0.1), 1.0);
        ekf.coast(0.05);
        ekf.clone_position();
        ekf.coast(8.6);
        let d = predicted(&ekf).unwrap();
        let out = fuse(&mut ekf, &plain(d, 1e-4));
        assert!(matches!(out, UpdateOutcome::Accepted { .. }), "{out:?}");
        let p = ekf.covariance();
        assert!(p.diagonal().iter().all(|x| *x > 0.0), "{:?}", p.diagonal());
        assert!(p.cholesky().is_some(), "{p}");
    }

    #[test]
    fn an_attitude_reset_drops_the_clone_correlation_too() {
        // Regression (tests/properties.rs): clone, reset the attitude, fuse a displacement.
        let mut ekf = Ekf::new(moving_state(), &sigma(), noise());
        let g = Vec3::new(0.0, 0.0, -9.8);
        for k in 0..240 {
            let t = k as f64 / 120.0;
            ekf.propagate(&ImuSample {
                t,
                f_b: ekf.state().q.inverse() * g,
                w_b: Vec3::new(0.0, 0.0, 0.3),
            })
            .unwrap();
        }
        ekf.clone_position();
        ekf.widen(0.0, 0.0, 0.3);
        for k in 240..480 {
            let t = k as f64 / 120.0;
            ekf.propagate(&ImuSample {
                t,
                f_b: ekf.state().q.inverse() * g + Vec3::new(1.0, 0.0, 0.0),
                w_b: Vec3::new(0.0, 0.0, 0.3),
            })
            .unwrap();
        }
        ekf.reset_attitude(moving_state().q, &Vec3::new(0.001, 0.001, 0.001));
        let d = predicted(&ekf).unwrap();
        fuse(&mut ekf, &plain(d, 1e-4));
        let p = ekf.covariance();
        assert!(p.diagonal().iter().all(|x| *x > 0.0), "{:?}", p.diagonal());
    }
}
