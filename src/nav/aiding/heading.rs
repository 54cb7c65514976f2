//! Heading aiding: the AHRS's or the autopilot's yaw, rad clockwise from north. Its errors are
//! correlated in time, so it is taken about once a second however often it comes; the callers
//! feed every heading and [`HeadingRate`] decides. The 1-σ is `navigator.heading_sigma_deg`.

use crate::frames::{wrap_pi, Euler, Quat, Vec3};
use crate::nav::aiding::{MeasurementModel, Nominal};
use crate::nav::ekf::{Ekf, UpdateOutcome, IE, N};
use crate::nav::history::{fuse_at, Past};
use nalgebra::{SMatrix, SVector};

/// χ² gate of a heading measurement (1 dof).
const GATE: f64 = 16.0;

/// ∂ψ/∂ε: the yaw's change per attitude error ε, with C(true) = (I + [ε×]) C(est):
/// δψ = ε_D + tan θ (cos ψ ε_N + sin ψ ε_E).
pub fn yaw_error_derivative(q: &Quat) -> Vec3 {
    let e = Euler::from_quat(q);
    let tp = e.pitch.tan();
    Vec3::new(tp * e.yaw.cos(), tp * e.yaw.sin(), 1.0)
}

/// A heading measurement: h(x) = the yaw of the nominal attitude. With
/// C(true) = (I + [ε×]) C(est), yaw changes by δψ = ε_D + tan θ (cos ψ ε_N + sin ψ ε_E).
#[derive(Debug, Clone, Copy)]
pub struct Heading {
    pub psi: f64,
    /// 1-σ, rad.
    pub sigma: f64,
    pub gate: Option<f64>,
}

impl MeasurementModel<1> for Heading {
    /// None near ±90° of pitch, where the yaw is undefined, and for an unusable measurement.
    fn predict(&self, x: &Nominal) -> Option<SVector<f64, 1>> {
        let e = Euler::from_quat(&x.state.q);
        let usable = self.psi.is_finite() && self.sigma.is_finite() && self.sigma > 0.0;
        // Not `>= 0.1`: a NaN attitude goes on to the update, which counts it as refused.
        let vertical = e.pitch.cos().abs() < 0.1;
        (usable && !vertical).then(|| SVector::<f64, 1>::new(e.yaw))
    }
    /// Wrapped to (−π, π].
    fn residual(&self, x: &Nominal) -> Option<SVector<f64, 1>> {
        self.predict(x)
            .map(|h| h.map(|yaw| wrap_pi(self.psi - yaw)))
    }
    fn jacobian(&self, x: &Nominal) -> (SMatrix<f64, 1, N>, Option<SMatrix<f64, 1, 3>>) {
        let mut h = SMatrix::<f64, 1, N>::zeros();
        h.fixed_view_mut::<1, 3>(0, IE)
            .copy_from(&yaw_error_derivative(&x.state.q).transpose());
        (h, None)
    }
    fn noise(&self) -> SMatrix<f64, 1, 1> {
        SMatrix::<f64, 1, 1>::new(self.sigma * self.sigma)
    }
    fn gate(&self) -> Option<f64> {
        self.gate
    }
    fn absolute_heading(&self) -> bool {
        true
    }
}

/// Which headings are taken. The two callers have different clocks, hence two rules (each keeps
/// the figures it was measured with).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum HeadingRate {
    /// The first heading at or after each whole second from the start on a fixed grid
    /// (⌊t₀⌋ + 1, + 2, …, to 1 ns), one grid point per heading: `eval`, whose AHRS heading comes
    /// with every IMU sample.
    WholeSeconds,
    /// A heading at least `min_interval_s` after the last one taken: the daemon, whose headings
    /// come in ATTITUDE messages at the autopilot's rate (half an IMU period short of 1 s, so
    /// that jitter does not skip a second).
    MinInterval { min_interval_s: f64 },
}

impl Default for HeadingRate {
    fn default() -> Self {
        HeadingRate::MinInterval {
            min_interval_s: 1.0 - 0.5 / crate::mqn::window::RATE_HZ,
        }
    }
}

/// The heading source: its rate policy and 1-σ.
#[derive(Debug, Clone)]
pub struct HeadingAiding {
    /// 1-σ, rad; 0 takes headings (for the paper's dead reckoning) without fusing them.
    sigma: f64,
    rate: HeadingRate,
    /// Time from which the next heading is taken.
    next_t: f64,
}

impl HeadingAiding {
    pub fn new(sigma_deg: f64, rate: HeadingRate) -> Self {
        Self {
            sigma: sigma_deg.to_radians(),
            rate,
            next_t: f64::NEG_INFINITY,
        }
    }

    /// Restart the rate policy for a filter started at `t0`.
    pub fn reset(&mut self, t0: f64) {
        self.next_t = match self.rate {
            HeadingRate::WholeSeconds => t0.floor() + 1.0,
            HeadingRate::MinInterval { .. } => f64::NEG_INFINITY,
        };
    }

    /// Whether a heading at `t` is taken (the rate policy; advances it when so).
    pub fn take(&mut self, t: f64) -> bool {
        match self.rate {
            HeadingRate::WholeSeconds if t >= self.next_t - 1e-9 => self.next_t += 1.0,
            HeadingRate::MinInterval { min_interval_s } if t >= self.next_t => {
                self.next_t = t + min_interval_s
            }
            _ => return false,
        }
        true
    }

    /// Whether taken headings are fused (a configured 1-σ).
    pub fn fuses(&self) -> bool {
        self.sigma > 0.0
    }

    /// Fuse a taken heading, gated, at the current state or at a past one ([`crate::nav::history`]).
    pub fn update(&self, ekf: &mut Ekf, psi: f64, past: Option<&Past>) -> UpdateOutcome {
        let m = Heading {
            psi,
            sigma: self.sigma,
            gate: Some(GATE),
        };
        fuse_at(ekf, past, &m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frames::Quat;
    use crate::nav::aiding::fuse;
    use crate::nav::ekf::tests::{moving_state, noise, sigma};

    #[test]
    fn heading_update_moves_the_yaw_toward_the_measurement() {
        let st = moving_state();
        let e0 = Euler::from_quat(&st.q);
        let mut ekf = Ekf::new(st, &sigma(), noise());
        let m = Heading {
            psi: e0.yaw + 0.02,
            sigma: 0.01,
            gate: None,
        };
        assert!(matches!(fuse(&mut ekf, &m), UpdateOutcome::Accepted { .. }));
        let after = Euler::from_quat(&ekf.state().q).yaw;
        assert!(after > e0.yaw && after < e0.yaw + 0.02);
    }

    #[test]
    fn no_heading_is_fused_near_vertical_or_when_unusable() {
        let mut st = moving_state();
        st.q = Euler {
            roll: 0.0,
            pitch: 1.52,
            yaw: 0.3,
        }
        .to_quat();
        let mut ekf = Ekf::new(st, &sigma(), noise());
        let m = Heading {
            psi: 0.3,
            sigma: 0.01,
            gate: None,
        };
        assert_eq!(fuse(&mut ekf, &m), UpdateOutcome::Invalid);
        ekf.reset_attitude(Quat::identity(), &nalgebra::Vector3::repeat(0.01));
        let nan = Heading { psi: f64::NAN, ..m };
        assert_eq!(fuse(&mut ekf, &nan), UpdateOutcome::Invalid);
        assert_eq!(ekf.stats().rejected_updates, 0);
    }

    fn taken(rate: HeadingRate, t0: f64, times: &[f64]) -> Vec<f64> {
        let mut a = HeadingAiding::new(3.0, rate);
        a.reset(t0);
        times.iter().copied().filter(|t| a.take(*t)).collect()
    }

    #[test]
    fn whole_seconds_keep_to_the_grid_from_the_start() {
        // 10 Hz headings from t0 = 0.55 s: the grid is 1, 2, 3 s.
        let times: Vec<f64> = (6..=35).map(|k| k as f64 / 10.0).collect();
        assert_eq!(
            taken(HeadingRate::WholeSeconds, 0.55, &times),
            [1.0, 2.0, 3.0]
        );
        // After a silence the grid catches up one point per heading (as eval always did).
        assert_eq!(
            taken(HeadingRate::WholeSeconds, 0.0, &[0.5, 3.2, 3.3, 3.4, 3.5]),
            [3.2, 3.3, 3.4]
        );
    }

    #[test]
    fn min_interval_counts_from_the_last_heading_taken() {
        let rate = HeadingRate::MinInterval {
            min_interval_s: 0.9,
        };
        let times = [0.55, 1.0, 1.46, 1.5, 2.3, 2.4, 5.0];
        assert_eq!(taken(rate, 0.0, &times), [0.55, 1.46, 2.4, 5.0]);
    }
}
