//! Aiding sources: each file holds one source's settings and their validation, its measurement
//! model, its gating and rate policy (PX4 EKF2's `aid_sources/`):
//!
//! * [`baro`]: barometric altitude, with the filter's barometer-bias state;
//! * [`gnss`]: GNSS position fixes and the receiver's velocity;
//! * [`heading`]: the AHRS's or the autopilot's heading;
//! * [`network`]: the network's window (the paper's position update and our displacement update);
//! * [`network_error`]: the network's systematic error as filter states, learnt against GNSS-aided
//!   motion, and the trust the network earns by that agreement;
//! * [`constraints`]: the platform's motion model when nothing else aids the INS — a ground
//!   vehicle's [`nhc`] (no sideways or vertical velocity, the network's forward speed), a
//!   multirotor's rotor [`drag`], and zero velocity at rest ([`zupt`]).
//!
//! Every measurement is a [`MeasurementModel`]: h(x) on the nominal state, the residual
//! z ⊖ h(x), its Jacobian H and its covariance R. All of them end in the one generic
//! [`Ekf::update`] (as OpenVINS's updaters end in one `EKFUpdate`), through [`fuse`]. The test at
//! the end of this file checks every model's H against finite differences of its residual, so a
//! new source is checked by adding it to that list.
//!
//! Every update is also held to the step rule ([`StepRule`]): no correction moves the horizontal
//! position further than the prior covariance justifies.

pub mod baro;
pub mod constraints;
pub mod drag;
pub mod gnss;
pub mod heading;
pub mod network;
pub mod network_error;
pub mod nhc;
pub mod zupt;

use crate::earth::Geodetic;
use crate::frames::Quat;
use crate::nav::ekf::{Ekf, Measurement, StepRule, UpdateOutcome, N};
use crate::nav::ins::NavState;
use nalgebra::{SMatrix, SVector};

/// The nominal state a measurement is predicted from: the INS state, for measurements relative
/// to an earlier epoch the position clone (its position and attitude), the barometer bias
/// once a sample has set it, and the network's error [k, u_x, u_y] once its states are on.
#[derive(Debug, Clone, Copy)]
pub struct Nominal {
    pub state: NavState,
    pub clone: Option<(Geodetic, Quat)>,
    pub baro_bias: Option<f64>,
    pub network_error: Option<crate::frames::Vec3>,
}

impl Nominal {
    pub fn of(ekf: &Ekf) -> Self {
        Self {
            state: *ekf.state(),
            clone: ekf.clone_epoch().map(|(_, pos, q)| (pos, q)),
            baro_bias: ekf.baro_bias(),
            network_error: ekf.network_error(),
        }
    }
}

/// One measurement of an aiding source, z, with what the filter needs to fuse it.
pub trait MeasurementModel<const M: usize> {
    /// h(x): what the source would measure were the nominal state the truth; None where the
    /// state cannot predict it (a relative measurement without a clone, a singular attitude).
    fn predict(&self, x: &Nominal) -> Option<SVector<f64, M>>;

    /// The residual y = z ⊖ h(x). Plain subtraction unless the measurement lives on a manifold
    /// (a geodetic position, a wrapped angle), where the source overrides it.
    fn residual(&self, x: &Nominal) -> Option<SVector<f64, M>>;

    /// H and, for relative measurements, the Jacobian with respect to the clone's position
    /// error: y(truth) − y(x) ≈ −(H δx + H_c δp_c) for truth = x + δx ([`crate::nav::ekf`]'s
    /// convention), i.e. h(truth) − h(x) ≈ H δx + H_c δp_c.
    fn jacobian(&self, x: &Nominal) -> (SMatrix<f64, M, N>, Option<SMatrix<f64, M, 3>>);

    /// The measurement noise covariance R.
    fn noise(&self) -> SMatrix<f64, M, M>;

    /// χ² threshold on the normalised innovation squared (M dof); None: no gate.
    fn gate(&self) -> Option<f64>;

    /// What a correction beyond the step limit does: refused by default.
    fn step_rule(&self) -> StepRule {
        StepRule::Filter
    }

    /// The states the update may correct; None: all of them ([`Measurement::only`]).
    fn only(&self) -> Option<std::ops::Range<usize>> {
        None
    }

    /// Whether the source references the heading to the outside world (a compass, an AHRS),
    /// so that it corrects the heading even where body-frame motion cannot
    /// ([`crate::nav::ekf::Ekf::heading_unobservable`]).
    fn absolute_heading(&self) -> bool {
        false
    }

    /// Whether the source measures the position itself (a GNSS fix, the paper's dead-reckoned
    /// position), not only the motion ([`crate::nav::ekf::Ekf::dead_reckoning`]).
    fn absolute_position(&self) -> bool {
        false
    }

    /// The linearised measurement at the nominal state, None where h(x) cannot be predicted.
    fn linearise(&self, x: &Nominal) -> Option<Measurement<M>> {
        let residual = self.residual(x)?;
        let (h, h_clone) = self.jacobian(x);
        Some(Measurement {
            residual,
            h,
            h_clone,
            r: self.noise(),
            gate: self.gate(),
            step: self.step_rule(),
            only: self.only(),
            absolute_heading: self.absolute_heading(),
            absolute_position: self.absolute_position(),
        })
    }
}

/// A model whose corrections beyond k prior σ_h are down-weighted ([`StepRule::Deweight`])
/// rather than refused: the source that may be wrong for a while without being a fault (the
/// network outside the motion it was trained on).
#[derive(Debug, Clone, Copy)]
pub struct Deweighted<T>(pub T, pub f64);

impl<const M: usize, T: MeasurementModel<M>> MeasurementModel<M> for Deweighted<T> {
    fn predict(&self, x: &Nominal) -> Option<SVector<f64, M>> {
        self.0.predict(x)
    }
    fn residual(&self, x: &Nominal) -> Option<SVector<f64, M>> {
        self.0.residual(x)
    }
    fn jacobian(&self, x: &Nominal) -> (SMatrix<f64, M, N>, Option<SMatrix<f64, M, 3>>) {
        self.0.jacobian(x)
    }
    fn noise(&self) -> SMatrix<f64, M, M> {
        self.0.noise()
    }
    fn gate(&self) -> Option<f64> {
        self.0.gate()
    }
    fn step_rule(&self) -> StepRule {
        StepRule::Deweight(self.1)
    }
    fn only(&self) -> Option<std::ops::Range<usize>> {
        self.0.only()
    }
    fn absolute_heading(&self) -> bool {
        self.0.absolute_heading()
    }
    fn absolute_position(&self) -> bool {
        self.0.absolute_position()
    }
}

/// Fuse one measurement into the filter: [`UpdateOutcome::Invalid`], with the filter untouched,
/// where the state cannot predict it.
pub fn fuse<const M: usize>(ekf: &mut Ekf, model: &impl MeasurementModel<M>) -> UpdateOutcome {
    match model.linearise(&Nominal::of(ekf)) {
        Some(m) => ekf.update(&m),
        None => UpdateOutcome::Invalid,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::earth;
    use crate::frames::{Euler, Vec3};
    use crate::nav::ekf::{perturbed, tests::moving_state, IBB, IE, INK};
    use nalgebra::{DMatrix, DVector, Matrix3};

    /// A measurement model seen with a run-time dimension, so that one list holds them all.
    trait Checked {
        fn name(&self) -> String;
        /// (y(x), [H | H_c]) with H_c zero for absolute measurements.
        fn at(&self, x: &Nominal) -> (DVector<f64>, DMatrix<f64>);
    }

    /// A model with its dimension in the type, so that the const parameter is constrained.
    struct Model<const M: usize, T>(T);

    impl<const M: usize, T: MeasurementModel<M> + std::fmt::Debug> Checked for Model<M, T> {
        fn name(&self) -> String {
            format!("{:?}", self.0)
        }
        fn at(&self, x: &Nominal) -> (DVector<f64>, DMatrix<f64>) {
            let m = self
                .0
                .linearise(x)
                .expect("the test state predicts every measurement");
            let mut h = DMatrix::zeros(M, N + 3);
            h.view_mut((0, 0), (M, N)).copy_from(&m.h);
            if let Some(hc) = m.h_clone {
                h.view_mut((0, N), (M, 3)).copy_from(&hc);
            }
            (DVector::from_column_slice(m.residual.as_slice()), h)
        }
    }

    /// Every source's measurement, at an arbitrary z (the residual's derivative does not
    /// depend on it). Add a new source here.
    fn every_source() -> Vec<Box<dyn Checked>> {
        let z = earth::displace(&moving_state().pos, &Vec3::new(3.0, -2.0, 1.0));
        let r = Matrix3::from_diagonal(&Vec3::new(4.0, 4.0, 9.0));
        vec![
            Box::new(Model::<3, _>(gnss::Position { z, r, gate: None })),
            // The antenna off the IMU on every axis, turning on every axis.
            Box::new(Model::<3, _>(gnss::AntennaPosition {
                fix: gnss::Position { z, r, gate: None },
                lever_arm: Vec3::new(0.12, -0.07, -0.25),
            })),
            Box::new(Model::<3, _>(gnss::Velocity {
                v_n: Vec3::new(1.0, 2.0, -0.5),
                sigma: Vec3::new(0.1, 0.1, 0.2),
                gate: None,
                lever_arm: Vec3::new(0.12, -0.07, -0.25),
                w_b: Vec3::new(0.4, -0.6, 0.3),
            })),
            Box::new(Model::<2, _>(gnss::Velocity {
                v_n: nalgebra::Vector2::new(1.0, 2.0),
                sigma: nalgebra::Vector2::new(0.1, 0.1),
                gate: None,
                lever_arm: Vec3::new(0.12, -0.07, -0.25),
                w_b: Vec3::new(0.4, -0.6, 0.3),
            })),
            Box::new(Model::<1, _>(baro::Altitude {
                alt_m: 140.0,
                sigma: 0.5,
                gate: None,
            })),
            Box::new(Model::<1, _>(heading::Heading {
                psi: 1.1,
                sigma: 0.05,
                gate: None,
            })),
            // Not `correct_heading: false`: it leaves out the heading column on purpose (for a
            // course-aligned network), and this test finds that column missing.
            Box::new(Model::<3, _>(network::Displacement {
                m: Vec3::new(4.0, 0.5, -0.2),
                r,
                gate: None,
                correct_heading: true,
                frame: network::LabelFrame::Heading,
            })),
            Box::new(Model::<3, _>(network::Displacement {
                m: Vec3::new(4.0, 0.5, -0.2),
                r,
                gate: None,
                correct_heading: true,
                frame: network::LabelFrame::Chord,
            })),
            Box::new(Model::<3, _>(network_error::ErrorAwareDisplacement {
                disp: network::Displacement {
                    m: Vec3::new(4.0, 0.5, -0.2),
                    r,
                    gate: None,
                    correct_heading: true,
                    frame: network::LabelFrame::Chord,
                },
                role: network_error::WindowRole::Aid,
            })),
            // The IMU off the axle on every axis, turning on every axis.
            Box::new(Model::<2, _>(nhc::NonHolonomic {
                mounting: mounting(),
                lever_arm: Vec3::new(0.15, -0.04, -0.08),
                w_b: Vec3::new(0.1, -0.2, 0.5),
                sigma_lateral: 0.2,
                sigma_vertical: 0.1,
                gate: None,
            })),
            Box::new(Model::<1, _>(nhc::ForwardSpeed {
                mounting: mounting(),
                speed: 4.0,
                sigma: 0.1,
                gate: None,
            })),
            Box::new(Model::<2, _>(drag::RotorDrag {
                mounting: mounting(),
                f_b: Vec3::new(-1.5, 0.8, -9.7),
                // With the quadratic term (its Jacobian's −k₂ v vᵀ/|v| as well as −(k + k₂|v|) I).
                k: 0.25,
                k2: 0.036,
                offset: nalgebra::Vector2::new(-1.6, 0.6),
                sigma: 0.5,
                gate: None,
            })),
            Box::new(Model::<3, _>(zupt::ZeroVelocity {
                sigma: 0.05,
                gate: None,
            })),
        ]
    }

    /// A mounting off every axis, so that no column of the vehicle-frame models vanishes.
    fn mounting() -> constraints::Mounting {
        constraints::Mounting::from_rpy_deg([3.0, -2.0, 10.0])
    }

    /// A pitched state (so that every column of the heading's H is non-zero) 5 m from its clone,
    /// taken at another heading. The clone is level: the displacement's heading column neglects
    /// the tilt's share of the heading error.
    fn nominal() -> Nominal {
        let state = moving_state();
        let q_a = Euler {
            roll: 0.05,
            pitch: 0.0,
            yaw: 0.7,
        }
        .to_quat();
        let pos_a = earth::displace(&state.pos, &Vec3::new(-4.0, 3.0, 0.3));
        Nominal {
            state,
            clone: Some((pos_a, q_a)),
            baro_bias: Some(37.0),
            network_error: Some(Vec3::new(0.12, -0.3, 0.2)),
        }
    }

    #[test]
    fn every_jacobian_matches_finite_differences_of_its_residual() {
        let x = nominal();
        for source in every_source() {
            let (y0, h) = source.at(&x);
            for k in 0..N + 3 {
                // Central differences, each block with a step fitting its unit (the barometer
                // bias, the network's error and the clone after them in metres, m/s or 1).
                let step = if k >= IBB {
                    1e-3
                } else {
                    [1e-3, 1e-4, 1e-6, 1e-4, 1e-6][k / 3]
                };
                let y_at = |sign: f64| {
                    let mut dx = SVector::<f64, N>::zeros();
                    let mut xt = x;
                    if k < N {
                        dx[k] = sign * step;
                        xt.state = perturbed(&x.state, &dx);
                        xt.baro_bias = x.baro_bias.map(|b| b + dx[IBB]);
                        xt.network_error = x.network_error.map(|e| e + dx.fixed_rows::<3>(INK));
                        // The clone has no attitude error of its own: it shares the current one.
                        xt.clone = x.clone.map(|(pos_a, q_a)| {
                            let e = Quat::from_scaled_axis(dx.fixed_rows::<3>(IE).into_owned());
                            (pos_a, e * q_a)
                        });
                    } else {
                        let (pos_a, q_a) = x.clone.unwrap();
                        let mut dc = Vec3::zeros();
                        dc[k - N] = sign * step;
                        xt.clone = Some((earth::displace(&pos_a, &dc), q_a));
                    }
                    source.at(&xt).0
                };
                // y(x) − y(x + δ) ≈ H δ.
                let num = (y_at(-1.0) - y_at(1.0)) / (2.0 * step);
                let ana = h.column(k);
                let scale = 1.0 + ana.amax();
                assert!(
                    (&num - ana).amax() < 1e-5 * scale,
                    "{}: column {k}: numerical {num:.6e} analytic {ana:.6e} (y = {y0:.3e})",
                    source.name()
                );
            }
        }
    }
}
