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
use crate::frames::{wrap_pi, Euler, Vec3};
use crate::mqn::dr::{self, DrEquations};
use crate::mqn::model::Prediction;
use crate::mqn::window::{ned_to_heading, WINDOW};
use crate::nav::aiding::constraints::Vehicle;
use crate::nav::aiding::gnss::Position;
use crate::nav::aiding::heading::yaw_error_derivative;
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
    /// The frame of the network's displacement: what its training labels were expressed in.
    /// None: the model's `output.label_frame`, else the platform's
    /// ([`NetworkUpdateConfig::for_model`]); a setting that contradicts the model's is refused
    /// at the daemon's start-up.
    pub frame: Option<LabelFrame>,
    /// Multiplies the network's variance per axis of its frame (forward, lateral, down), on top
    /// of `variance_scale`. None: the platform's for a model whose variance was not calibrated
    /// at export ([`NetworkUpdateConfig::for_model`]).
    pub axis_variance_scale: Option<[f64; 3]>,
    /// Lower bound on the lateral 1-σ, m. None: the platform's
    /// ([`NetworkUpdateConfig::for_model`]).
    pub lateral_sigma_floor_m: Option<f64>,
}

/// The frame of the network's displacement ([`crate::mqn::model::LabelFrame`]).
///
/// A chord-frame network's lateral 0 read in the heading-at-start frame would be wrong by
/// d·sin(ω τ / 2) on a turn at rate ω (0.1 m on a 1-m window at 15 °/s, against a 1-σ of
/// 0.05 m), and the heading column would drag the filter's heading half a window's turn toward
/// the chord every window. The filter takes the chord's direction as the mean of the window's
/// first and last heading, exact for a constant turn rate without slip (the chord of a
/// circular arc is parallel to the tangent at its middle).
pub use crate::mqn::model::LabelFrame;

/// What a model's metadata says about its output ([`crate::mqn::model::OutputSpec`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ModelOutput {
    /// `output.label_frame`, where stated.
    pub frame: Option<LabelFrame>,
    /// Whether `output.variance_calibrated` is set: the variance was inflated to a held-out
    /// error at export, so the platform's own inflation is not applied on top.
    pub variance_calibrated: bool,
}

/// `navigator.network.frame` and the model's `output.label_frame` disagree: the filter would
/// read the displacement in a frame its labels were not made in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "navigator.network.frame is {} but the model's output.label_frame is {} (its labels were \
     made in that frame; remove the setting or use a model trained for it)",
    configured.name(),
    model.name()
)]
pub struct FrameConflict {
    pub configured: LabelFrame,
    pub model: LabelFrame,
}

/// The platform's frame for a model that does not state one: a ground vehicle's network is the
/// car's (chord labels, the shipped `rccar-compact`); any other the quadrotor's (heading labels).
pub fn platform_frame(vehicle: Option<Vehicle>) -> LabelFrame {
    match vehicle {
        Some(Vehicle::Ground) => LabelFrame::Chord,
        _ => LabelFrame::Heading,
    }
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
            frame: None,
            axis_variance_scale: None,
            lateral_sigma_floor_m: None,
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
        for k in self.axis_variance_scale.iter().flatten() {
            p.positive("axis_variance_scale", *k);
        }
        if let Some(f) = self.lateral_sigma_floor_m {
            p.non_negative("lateral_sigma_floor_m", f);
        }
    }
}

/// The car network's variance inflation along (forward) and down: its leave-one-path-out z² on
/// the car's training sessions (`training/reports/judge-rc-car.json`, `var_factor` x 20.5 and
/// z 5.0 of session snake-4dot; issue 12's judge). Its variance head was fitted on windows it
/// had seen, and its error is correlated from window to window (a path's speed, the slip), so
/// the in-sample variance is far below the error on a path it has not seen. The judge's lateral
/// factor measures smoothed labels in another frame and is not taken.
const GROUND_AXIS_VARIANCE_SCALE: [f64; 3] = [20.0, 1.0, 5.0];

/// The chord model's lateral 1-σ on a ground vehicle, m ([`LabelFrame::Chord`]): the car
/// network's lateral is the label's 0 with a variance to match, while the chord leaves the mean
/// heading by the slip and by a turn rate that changes within the window. Chosen on the car's
/// training missions h, j–n (S4, 1 draw; 0.05, 0.1, 0.2, 0.5 m tried: 0.2 the lowest RMSE).
const GROUND_LATERAL_SIGMA_M: f64 = 0.2;

impl NetworkUpdateConfig {
    fn gate(&self) -> Option<f64> {
        (self.gate_chi2 > 0.0).then_some(self.gate_chi2)
    }

    /// The settings left unset, filled in from the model's metadata, then from the platform's
    /// own. The frame: the configured one, else the model's `output.label_frame`, else the
    /// platform's ([`platform_frame`]; a contradiction of the first two is the caller's to
    /// refuse, [`NetworkUpdateConfig::frame_conflict`]). The per-axis variance scale: the
    /// ground vehicle's [`GROUND_AXIS_VARIANCE_SCALE`] for a model whose variance is as trained
    /// (the shipped car network's), none for one calibrated at export (its held-out z² is in
    /// it already; twice would count it twice) or on another platform. The lateral floor
    /// [`GROUND_LATERAL_SIGMA_M`] on a ground vehicle either way: it covers the chord leaving
    /// the mean heading (slip, a changing turn rate), an error of the filter's frame model that
    /// a calibration against chord labels cannot see, and a floor cannot count anything twice.
    pub fn for_model(mut self, vehicle: Option<Vehicle>, model: ModelOutput) -> Self {
        let ground = vehicle == Some(Vehicle::Ground);
        self.frame = self.frame.or(model.frame).or(Some(platform_frame(vehicle)));
        self.axis_variance_scale
            .get_or_insert(match ground && !model.variance_calibrated {
                true => GROUND_AXIS_VARIANCE_SCALE,
                false => [1.0; 3],
            });
        let lateral = match ground {
            true => GROUND_LATERAL_SIGMA_M,
            false => self.sigma_floor_m,
        };
        self.lateral_sigma_floor_m.get_or_insert(lateral);
        self
    }

    /// The configured frame where the model's metadata states another.
    pub fn frame_conflict(&self, model: ModelOutput) -> Result<(), FrameConflict> {
        match (self.frame, model.frame) {
            (Some(configured), Some(m)) if configured != m => Err(FrameConflict {
                configured,
                model: m,
            }),
            _ => Ok(()),
        }
    }

    /// The network's measurement covariance in its frame: the network's variance times
    /// `variance_scale`, at least the floors, times the axis's scale (the whole R is inflated,
    /// its floor too).
    pub fn covariance(&self, p: &Prediction) -> Matrix3<f64> {
        let floor = self.sigma_floor_m * self.sigma_floor_m;
        let lateral = self.lateral_sigma_floor_m.unwrap_or(self.sigma_floor_m);
        let floors = Vec3::new(floor, lateral.powi(2).max(floor), floor);
        let axis = Vec3::from(self.axis_variance_scale.unwrap_or([1.0; 3]));
        let v = p.var_h.unwrap_or(Vec3::repeat(floor)) * self.variance_scale;
        Matrix3::from_diagonal(&v.sup(&floors).component_mul(&axis))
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
/// h(x) = R_z(ψ_a)ᵀ (p_b − p_a), or, for a chord-frame network ([`LabelFrame::Chord`]), in the
/// frame of the chord, h(x) = R_z(ψ_c)ᵀ (p_b − p_a) with ψ_c = ψ_a + wrap(ψ_b − ψ_a)/2.
#[derive(Debug, Clone, Copy)]
pub struct Displacement {
    pub m: Vec3,
    pub r: Matrix3<f64>,
    pub gate: Option<f64>,
    /// Include the heading column of H ([`NetworkUpdateConfig::correct_heading`]).
    pub correct_heading: bool,
    pub frame: LabelFrame,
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
    /// The measurement frame's heading (the clone's ψ_a, or the chord's ψ_c) and h(x); None
    /// without a clone.
    fn at(&self, x: &Nominal) -> Option<(f64, Vec3)> {
        let (pos_a, q_a) = x.clone?;
        let psi_a = Euler::from_quat(&q_a).yaw;
        let psi = match self.frame {
            LabelFrame::Heading => psi_a,
            LabelFrame::Chord => psi_a + wrap_pi(Euler::from_quat(&x.state.q).yaw - psi_a) / 2.0,
        };
        let dp = earth::local_delta_ned(&x.state.pos, &pos_a);
        Some((psi, ned_to_heading(&dp, psi)))
    }

    /// ∂ψ/∂ε of the frame's heading, ε the current attitude error, which the clone shares
    /// ([`Displacement::jacobian`]). The heading frame keeps ε_D alone (its figures were made
    /// so; the tilt's share is tan θ, small for a level clone); the chord's is the mean of both
    /// ends' exact derivatives, δψ = ε_D + tan θ (cos ψ ε_N + sin ψ ε_E) (as for
    /// [`crate::nav::aiding::heading::Heading`]).
    fn heading_derivative(&self, x: &Nominal) -> Vec3 {
        match (self.frame, x.clone) {
            (LabelFrame::Chord, Some((_, q_a))) => {
                (yaw_error_derivative(&q_a) + yaw_error_derivative(&x.state.q)) / 2.0
            }
            _ => Vec3::z(),
        }
    }
}

impl MeasurementModel<3> for Displacement {
    fn predict(&self, x: &Nominal) -> Option<Vec3> {
        self.at(x).map(|(_, m_hat)| m_hat)
    }
    fn residual(&self, x: &Nominal) -> Option<Vec3> {
        self.predict(x).map(|m_hat| self.m - m_hat)
    }
    /// R_z(ψ̂)ᵀ at δp, −R_z(ψ̂)ᵀ at the clone's δp_a and, with `correct_heading`,
    /// ∂h/∂ψ = (m̂_y, −m̂_x, 0) times ∂ψ/∂ε at the attitude error
    /// ([`Displacement::heading_derivative`]): the clone has no attitude error of its own, so its
    /// heading error is taken to be the current one (a window lasts 1 s).
    fn jacobian(&self, x: &Nominal) -> (SMatrix<f64, 3, N>, Option<Matrix3<f64>>) {
        let mut h = SMatrix::<f64, 3, N>::zeros();
        let Some((psi, m_hat)) = self.at(x) else {
            return (h, Some(Matrix3::zeros()));
        };
        let rt = ned_to_heading_matrix(psi);
        h.fixed_view_mut::<3, 3>(0, IP).copy_from(&rt);
        if self.correct_heading {
            let dpsi = self.heading_derivative(x);
            for j in 0..3 {
                h[(0, IE + j)] = m_hat.y * dpsi[j];
                h[(1, IE + j)] = -m_hat.x * dpsi[j];
            }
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

    /// The displacement update of the network's prediction (None without a displacement).
    fn displacement(&self, p: &Prediction) -> Option<Displacement> {
        Some(Displacement {
            m: p.disp_h?,
            r: self.cfg.covariance(p),
            gate: self.cfg.gate(),
            correct_heading: self.cfg.correct_heading,
            frame: self.cfg.frame.unwrap_or(LabelFrame::Heading),
        })
    }

    /// Whether the window that just ended can teach the error states now: the aided INS's
    /// share of its uncertainty ([`ErrorAwareDisplacement::ins_share`]) within
    /// `learn_ins_ratio` (always where that is 0), with the share (None where not computed).
    pub fn can_learn(&self, ekf: &Ekf, p: &Prediction) -> (bool, Option<f64>) {
        let Some((cfg, _)) = &self.errors else {
            return (false, None);
        };
        let share = self.displacement(p).and_then(|disp| {
            let e = ErrorAwareDisplacement {
                disp,
                role: WindowRole::Learn,
            };
            e.ins_share(ekf)
        });
        let ok = cfg.learn_ins_ratio <= 0.0 || share.is_some_and(|s| s <= cfg.learn_ins_ratio);
        (ok, share)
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
                let Some(mut d) = self.displacement(p) else {
                    return UpdateOutcome::Invalid;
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
    use crate::nav::aiding::network_error::SPAN_S;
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
            frame: LabelFrame::Heading,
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

    /// One second of a level car turning right at `rate` rad/s at 3 m/s, nose east at the start,
    /// the IMU exact: the INS flies the truth. Returns the filter and the yaw at the start.
    fn car_turning(rate: f64) -> (Ekf, f64) {
        let yaw0 = std::f64::consts::FRAC_PI_2;
        let mut ekf = ekf_moving_east(yaw0);
        let g = earth::gravity(ekf.state().pos.lat, ekf.state().pos.h);
        for k in 0..=119 {
            // Body FRD: the centripetal acceleration v·ω to the right.
            ekf.propagate(&ImuSample {
                t: k as f64 / 120.0,
                f_b: Vec3::new(0.0, 3.0 * rate, -g),
                w_b: Vec3::new(0.0, 0.0, rate),
            })
            .unwrap();
            if k == 0 {
                ekf.clone_position();
            }
        }
        (ekf, yaw0)
    }

    #[test]
    fn a_chord_frame_network_on_a_turn_leaves_a_true_heading_alone() {
        // The car network's label: the window's chord, lateral 0 (a reference without attitude,
        // `reference_label`). On a 0.5 rad/s turn the chord points a quarter radian right of
        // the heading at the window start.
        let rate = 0.5;
        let (ekf0, _) = car_turning(rate);
        let in_heading_frame = predicted(&ekf0).unwrap();
        let chord = in_heading_frame.xy().norm();
        let lateral = in_heading_frame.y.atan2(in_heading_frame.x);
        assert!((lateral - rate * SPAN_S / 2.0).abs() < 0.01, "{lateral}");
        let p = Prediction {
            d: chord,
            dh: -in_heading_frame.z,
            disp_h: Some(Vec3::new(chord, 0.0, in_heading_frame.z)),
            var_h: Some(Vec3::repeat(0.05f64.powi(2))),
        };
        let yaw_after = |frame| {
            let mut ekf = ekf0.clone();
            let cfg = NetworkUpdateConfig {
                frame: Some(frame),
                ..Default::default()
            };
            let out = displacement_update(&mut ekf, &p, &cfg);
            let nis = match out {
                UpdateOutcome::Accepted { nis } => nis,
                other => panic!("{other:?}"),
            };
            let d_yaw =
                wrap_pi(Euler::from_quat(&ekf.state().q).yaw - ekf0.state().q.euler_angles().2);
            (d_yaw.to_degrees(), nis)
        };
        // Read as the chord it is, the window agrees with the truth the INS flew.
        let (chord_turn, chord_nis) = yaw_after(LabelFrame::Chord);
        assert!(
            chord_turn.abs() < 0.05 && chord_nis < 0.01,
            "{chord_turn}° NIS {chord_nis}"
        );
        // Read in the heading frame, it drags a true heading toward the chord, degrees a window.
        let (heading_turn, _) = yaw_after(LabelFrame::Heading);
        assert!(heading_turn > 3.0, "{heading_turn}°");
    }

    /// A window 1 m straight ahead with a chord network's variances (lateral next to none).
    fn one_metre_ahead() -> Prediction {
        Prediction {
            d: 1.0,
            dh: 0.0,
            disp_h: Some(Vec3::new(1.0, 0.0, 0.0)),
            var_h: Some(Vec3::new(1e-4, 1e-12, 0.04)),
        }
    }

    #[test]
    fn the_platform_fills_in_the_networks_frame_and_variance() {
        let (p, base) = (one_metre_ahead(), NetworkUpdateConfig::default());
        // The quadrotor's (and an unknown platform's) R is the network's variance floored, as before.
        for v in [Some(Vehicle::Multirotor), None] {
            let c = base.for_model(v, ModelOutput::default());
            assert_eq!(c.frame, Some(LabelFrame::Heading));
            let r = c.covariance(&p).diagonal();
            assert!(
                (r - Vec3::new(0.0025, 0.0025, 0.04)).amax() < 1e-15,
                "{v:?}: {r}"
            );
            assert_eq!(r, base.covariance(&p).diagonal());
        }
        let car = base.for_model(Some(Vehicle::Ground), ModelOutput::default());
        assert_eq!(car.frame, Some(LabelFrame::Chord));
        let r = car.covariance(&p).diagonal();
        let want = Vec3::new(20.0 * 0.0025, 0.04, 5.0 * 0.04);
        assert!((r - want).amax() < 1e-12, "{r}");
        // A configured value stands.
        let own = NetworkUpdateConfig {
            frame: Some(LabelFrame::Heading),
            axis_variance_scale: Some([1.0; 3]),
            lateral_sigma_floor_m: Some(0.05),
            ..base
        }
        .for_model(Some(Vehicle::Ground), ModelOutput::default());
        assert_eq!(
            own.covariance(&p).diagonal(),
            base.covariance(&p).diagonal()
        );
        assert_eq!(own.frame, Some(LabelFrame::Heading));
    }

    #[test]
    fn the_models_metadata_comes_between_the_configuration_and_the_platform() {
        let (p, base) = (one_metre_ahead(), NetworkUpdateConfig::default());
        let ground = Some(Vehicle::Ground);
        // A car network calibrated at export: its variance has its held-out z² in it already,
        // so the platform's inflation stays out; the chord's lateral floor stays in.
        let calibrated = ModelOutput {
            frame: Some(LabelFrame::Chord),
            variance_calibrated: true,
        };
        let r = base.for_model(ground, calibrated).covariance(&p).diagonal();
        let want = Vec3::new(0.0025, GROUND_LATERAL_SIGMA_M.powi(2), 0.04);
        assert!((r - want).amax() < 1e-15, "{r}");
        // Uncalibrated (the shipped car network): inflated per axis.
        let as_trained = ModelOutput {
            variance_calibrated: false,
            ..calibrated
        };
        let r = base.for_model(ground, as_trained).covariance(&p).diagonal();
        let want = Vec3::new(20.0 * 0.0025, GROUND_LATERAL_SIGMA_M.powi(2), 5.0 * 0.04);
        assert!((r - want).amax() < 1e-12, "{r}");
        // The metadata's frame over the platform's, the configured one over both.
        let heading = ModelOutput {
            frame: Some(LabelFrame::Heading),
            variance_calibrated: false,
        };
        assert_eq!(
            base.for_model(ground, heading).frame,
            Some(LabelFrame::Heading)
        );
        let chord = ModelOutput {
            frame: Some(LabelFrame::Chord),
            ..heading
        };
        assert_eq!(
            base.for_model(Some(Vehicle::Multirotor), chord).frame,
            Some(LabelFrame::Chord)
        );
        let configured = NetworkUpdateConfig {
            frame: Some(LabelFrame::Heading),
            ..base
        };
        assert_eq!(
            configured.for_model(ground, chord).frame,
            Some(LabelFrame::Heading)
        );
        // ... which contradicts the model's: refused by whoever starts the navigator.
        assert_eq!(
            configured.frame_conflict(chord),
            Err(FrameConflict {
                configured: LabelFrame::Heading,
                model: LabelFrame::Chord
            })
        );
        assert_eq!(configured.frame_conflict(heading), Ok(()));
        assert_eq!(configured.frame_conflict(ModelOutput::default()), Ok(()));
        assert_eq!(base.frame_conflict(chord), Ok(()));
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
