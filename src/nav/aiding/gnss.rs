//! GNSS position aiding: the fix type the filter consumes, the position measurement (also the
//! paper's network update), its covariance, the gate and the re-anchoring rule. The receiver noise model ([`GnssModel`]) is the configuration of the
//! simulated receiver in [`crate::eval::gnss_sim`].
use crate::config::{Problems, Validate};
use crate::earth::{self, Geodetic, Origin};
use crate::frames::Vec3;
use crate::nav::aiding::{MeasurementModel, Nominal};
use crate::nav::ekf::{Ekf, UpdateOutcome, IP, N};
use crate::nav::history::{fuse_at, Past};
use nalgebra::{Matrix3, SMatrix, SVector};

/// An absolute position measurement z (geodetic): h(x) = the position, H = [I 0 0 0 0].
#[derive(Debug, Clone, Copy)]
pub struct Position {
    pub z: Geodetic,
    pub r: Matrix3<f64>,
    pub gate: Option<f64>,
}

impl MeasurementModel<3> for Position {
    /// Latitude, longitude (rad) and height (m).
    fn predict(&self, x: &Nominal) -> Option<SVector<f64, 3>> {
        let p = x.state.pos;
        Some(SVector::<f64, 3>::new(p.lat, p.lon, p.h))
    }
    /// z ⊖ h(x) in NED metres at the estimate.
    fn residual(&self, x: &Nominal) -> Option<SVector<f64, 3>> {
        Some(earth::local_delta_ned(&self.z, &x.state.pos))
    }
    fn jacobian(&self, _: &Nominal) -> (SMatrix<f64, 3, N>, Option<SMatrix<f64, 3, 3>>) {
        let mut h = SMatrix::<f64, 3, N>::zeros();
        h.fixed_view_mut::<3, 3>(0, IP)
            .copy_from(&Matrix3::identity());
        (h, None)
    }
    fn noise(&self) -> Matrix3<f64> {
        self.r
    }
    fn gate(&self) -> Option<f64> {
        self.gate
    }
}

/// One GNSS position fix in the local NED tangent plane of the flight's origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GnssFix {
    /// Seconds, on the same clock as the IMU samples.
    pub t: f64,
    pub p_n: Vec3,
    /// 1-σ horizontal (per axis) and vertical accuracy, m.
    pub h_acc: f64,
    pub v_acc: f64,
    /// The receiver's velocity at the same epoch, where it reports one (S7, GPS_RAW_INT `vel`/`cog`).
    /// S1–S6 are position-only, as in the paper: `None`.
    pub vel: Option<GnssVelocity>,
}

/// A receiver's velocity measurement, NED m/s, with its 1-σ accuracy per axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GnssVelocity {
    pub v_n: Vec3,
    /// 1-σ of v_n's north, east and down components, m/s. `down` is `None` where the receiver
    /// reports ground speed and course only (GPS_RAW_INT has no vertical velocity).
    pub sigma_ne: f64,
    pub sigma_d: Option<f64>,
}

impl GnssFix {
    /// Measurement covariance R from the receiver's reported accuracies.
    pub fn covariance(&self) -> Matrix3<f64> {
        Matrix3::from_diagonal(&Vec3::new(
            self.h_acc.powi(2),
            self.h_acc.powi(2),
            self.v_acc.powi(2),
        ))
    }
}

/// What the GNSS aiding did with one fix.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GnssOutcome {
    Fused {
        nis: f64,
    },
    Rejected {
        nis: f64,
    },
    /// Fixes were rejected for longer than the reset time: the filter, not the receiver, is taken
    /// to be wrong, and its position is re-anchored on the fix.
    Reset,
    Invalid,
}

/// GNSS position aiding of the filter (one control per aiding source, as in PX4's EKF2):
/// gated fusion, and a reset when consistent fixes are rejected for too long.
#[derive(Debug, Clone)]
pub struct GnssAiding {
    gate: Option<f64>,
    reset_after_s: f64,
    /// Time of the first fix of the current run of rejections.
    rejecting_since: Option<f64>,
    /// Residual (fix − filter, NED m) of the last rejected fix.
    rejected_residual: Option<Vec3>,
}

impl GnssAiding {
    /// `gate`: χ² threshold (None: no gate). `reset_after_s`: how long rejections may last before
    /// the filter is re-anchored on the fixes.
    pub fn new(gate: Option<f64>, reset_after_s: f64) -> Self {
        Self {
            gate,
            reset_after_s,
            rejecting_since: None,
            rejected_residual: None,
        }
    }

    /// Fuse one fix (the filter must have been propagated to the fix time).
    ///
    /// During a run of rejections the filter's uncertainty grows, so a fix carrying the same
    /// offset as the rejected one (a GNSS jump, spoofing) would soon pass the gate and drag the
    /// filter. Such a fix — its residual within 3σ of the rejected fix's residual — is refused
    /// as well; a fix that agrees with the filter again (the jump is over) is tested as usual.
    /// An offset that persists for `reset_after_s` is taken to be the filter's error and
    /// re-anchored on (the trade-off between a drifted filter and a long spoof).
    pub fn update(&mut self, ekf: &mut Ekf, origin: &Origin, fix: &GnssFix) -> GnssOutcome {
        self.update_at(ekf, origin, fix, None)
    }

    /// [`GnssAiding::update`] at the filter's state of the fix time where that is `past`
    /// ([`crate::nav::history`]).
    pub fn update_at(
        &mut self,
        ekf: &mut Ekf,
        origin: &Origin,
        fix: &GnssFix,
        past: Option<&Past>,
    ) -> GnssOutcome {
        let z = origin.to_geodetic(&fix.p_n);
        let at = past.map_or(ekf.state().pos, |p| p.state.pos);
        let residual = earth::local_delta_ned(&z, &at);
        let same_offset = self.rejected_residual.is_some_and(|r| {
            let d = residual - r;
            let s2 = 2.0 * fix.h_acc * fix.h_acc;
            d.x * d.x + d.y * d.y < 9.0 * s2
        });
        // A gate of 0 rejects any innovation and still reports its NIS.
        let gate = if same_offset { Some(0.0) } else { self.gate };
        let position = Position {
            z,
            r: fix.covariance(),
            gate,
        };
        match fuse_at(ekf, past, &position) {
            UpdateOutcome::Accepted { nis } => {
                self.rejecting_since = None;
                self.rejected_residual = None;
                GnssOutcome::Fused { nis }
            }
            UpdateOutcome::Rejected { nis } => {
                let since = *self.rejecting_since.get_or_insert(fix.t);
                self.rejected_residual = Some(residual);
                if fix.t - since >= self.reset_after_s {
                    // Re-anchor on the fix with its own accuracy; the velocity is widened to what
                    // a position error growing over the rejection time implies.
                    let dv = residual.norm() / self.reset_after_s.max(1.0);
                    let z = past.map_or(z, |p| earth::displace(&z, &p.moved_since(ekf)));
                    ekf.reset_position(z, &Vec3::new(fix.h_acc, fix.h_acc, fix.v_acc), dv.max(1.0));
                    self.rejecting_since = None;
                    self.rejected_residual = None;
                    GnssOutcome::Reset
                } else {
                    GnssOutcome::Rejected { nis }
                }
            }
            UpdateOutcome::Invalid => GnssOutcome::Invalid,
        }
    }
}
/// GNSS position fusion settings (`estimator.gnss`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GnssFusion {
    /// χ² gate on the 3-D position innovation (3 dof; 16.27 = 99.9 %). 0 disables the gate.
    pub gate_chi2: f64,
    /// Re-anchor the position on the fixes after they have been rejected for this long, s.
    pub reset_after_s: f64,
    /// How long before its reported time a fix was measured (the receiver's own lag, ArduPilot's
    /// `GPS_DELAY_MS`, PX4's `EKF2_GPS_DELAY`), ms: the daemon fuses a fix at GPS_RAW_INT's
    /// `time_usec` minus this. `eval`'s simulated fixes carry their measurement time.
    pub receiver_delay_ms: f64,
    /// The simulated receiver used by `eval` (PROTOCOL.md's model by default).
    pub simulation: GnssModel,
}

impl Default for GnssFusion {
    fn default() -> Self {
        Self {
            gate_chi2: 16.27,
            reset_after_s: 3.0,
            // The fix time is the measurement time unless configured (config/ardupilot.yaml,
            // config/px4.yaml): a daemon test or replay of an exact receiver needs no lag.
            receiver_delay_ms: 0.0,
            simulation: GnssModel::default(),
        }
    }
}

impl Validate for GnssFusion {
    fn check(&self, p: &mut Problems) {
        p.non_negative("gate_chi2", self.gate_chi2);
        p.positive("reset_after_s", self.reset_after_s);
        p.within("receiver_delay_ms", self.receiver_delay_ms, 0.0, 500.0);
        p.nested("simulation", &self.simulation);
    }
}

/// A receiver's noise: PROTOCOL.md's model by default; what [`crate::eval::gnss_sim`] draws with.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GnssModel {
    pub rate_hz: f64,
    pub sigma_h_m: f64,
    pub sigma_v_m: f64,
}

impl Default for GnssModel {
    fn default() -> Self {
        Self {
            rate_hz: 1.0,
            sigma_h_m: 3.0,
            sigma_v_m: 5.0,
        }
    }
}

impl Validate for GnssModel {
    fn check(&self, p: &mut Problems) {
        p.positive("rate_hz", self.rate_hz);
        p.positive("sigma_h_m", self.sigma_h_m);
        p.positive("sigma_v_m", self.sigma_v_m);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::aiding::fuse;
    use crate::nav::ekf::tests::{moving_state, noise, sigma};

    fn fuse_at(ekf: &mut Ekf, z: Geodetic, gate: Option<f64>) -> UpdateOutcome {
        let r = Matrix3::identity();
        fuse(ekf, &Position { z, r, gate })
    }

    #[test]
    fn position_update_pulls_towards_fix_and_shrinks_covariance() {
        let st = moving_state();
        let mut ekf = Ekf::new(st, &sigma(), noise());
        let z = earth::displace(&st.pos, &Vec3::new(2.0, 0.0, 0.0));
        let before = ekf.covariance()[(0, 0)];
        let out = fuse_at(&mut ekf, z, None);
        assert!(matches!(out, UpdateOutcome::Accepted { .. }));
        // σ² = 1 prior, 1 measurement: posterior moves half-way with half the variance.
        let moved = earth::local_delta_ned(&ekf.state().pos, &st.pos);
        assert!((moved.x - 1.0).abs() < 1e-6, "{moved}");
        assert!((ekf.covariance()[(0, 0)] - before / 2.0).abs() < 1e-9);
    }

    #[test]
    fn gate_rejects_a_jump_and_counts_it() {
        let st = moving_state();
        let mut ekf = Ekf::new(st, &sigma(), noise());
        let z = earth::displace(&st.pos, &Vec3::new(50.0, 0.0, 0.0));
        let out = fuse_at(&mut ekf, z, Some(16.27));
        assert!(matches!(out, UpdateOutcome::Rejected { nis } if nis > 1000.0));
        assert_eq!(ekf.stats().rejected_updates, 1);
        assert_eq!(ekf.state().pos, st.pos);
    }

    #[test]
    fn nan_measurement_is_invalid_not_fused() {
        let st = moving_state();
        let mut ekf = Ekf::new(st, &sigma(), noise());
        let mut z = st.pos;
        z.lat = f64::NAN;
        assert_eq!(fuse_at(&mut ekf, z, None), UpdateOutcome::Invalid);
        assert!(ekf.covariance().iter().all(|x| x.is_finite()));
    }

    /// A stationary filter with a vibrating airframe's process noise (its uncertainty grows
    /// fast between fixes), fed fixes at the truth except where `offset` says.
    fn stationary_run(offset: impl Fn(f64) -> f64, secs: u32) -> (Vec<GnssOutcome>, Ekf) {
        use crate::frames::{ImuSample, Quat};
        use crate::nav::ekf::{InitialSigma, ProcessNoise};
        use crate::nav::ins::NavState;
        let origin = Origin::protocol_default();
        let g = crate::earth::gravity(origin.geo.lat, 0.0);
        let mut ekf = Ekf::new(
            NavState {
                t: 0.0,
                pos: origin.geo,
                v_n: Vec3::zeros(),
                q: Quat::identity(),
                b_a: Vec3::zeros(),
                b_g: Vec3::zeros(),
            },
            &InitialSigma {
                pos: Vec3::repeat(3.0),
                vel: Vec3::repeat(0.3),
                att: Vec3::repeat(0.05),
                accel_bias: Vec3::repeat(0.5),
                gyro_bias: Vec3::repeat(0.01),
            },
            ProcessNoise {
                accel: Vec3::repeat(0.5),
                gyro: Vec3::repeat(1e-3),
                accel_bias: Vec3::repeat(1e-3),
                gyro_bias: Vec3::repeat(1e-5),
            },
        );
        let mut aiding = GnssAiding::new(Some(16.27), 3.0);
        let mut out = Vec::new();
        for k in 1..=secs * 100 {
            let t = k as f64 / 100.0;
            let w = crate::earth::earth_rate_n(origin.geo.lat);
            ekf.propagate(&ImuSample {
                t,
                f_b: Vec3::new(0.0, 0.0, -g),
                w_b: w,
            })
            .unwrap();
            if k % 100 == 0 {
                let fix = GnssFix {
                    t,
                    p_n: Vec3::new(offset(t), 0.0, 0.0),
                    h_acc: 3.0,
                    v_acc: 5.0,
                    vel: None,
                };
                out.push(aiding.update(&mut ekf, &origin, &fix));
            }
        }
        (out, ekf)
    }

    #[test]
    fn a_short_gnss_jump_is_refused_even_as_the_uncertainty_grows() {
        // 25 m north at t = 20, 21, 22 s: three fixes, under the 3-s re-anchoring time.
        let jump = |t: f64| if (19.5..22.5).contains(&t) { 25.0 } else { 0.0 };
        let (out, ekf) = stationary_run(jump, 30);
        let during = &out[19..22];
        assert!(
            during
                .iter()
                .all(|o| matches!(o, GnssOutcome::Rejected { .. })),
            "{during:?}"
        );
        // The plain χ² gate would have let the later ones in: their NIS fell under 16.27.
        assert!(
            matches!(during[2], GnssOutcome::Rejected { nis } if nis < 16.27),
            "{during:?}"
        );
        assert!(
            matches!(out[22], GnssOutcome::Fused { .. }),
            "{:?}",
            out[22]
        );
        let p = crate::earth::local_delta_ned(&ekf.state().pos, &Origin::protocol_default().geo);
        assert!(p.norm() < 3.0, "the filter stayed at the truth: {p:?}");
    }

    #[test]
    fn a_persisting_offset_is_re_anchored_on() {
        let (out, ekf) = stationary_run(|t| if t > 19.5 { 30.0 } else { 0.0 }, 30);
        assert!(out[19..].contains(&GnssOutcome::Reset), "{:?}", &out[19..]);
        let p = crate::earth::local_delta_ned(&ekf.state().pos, &Origin::protocol_default().geo);
        assert!((p.x - 30.0).abs() < 3.0, "{p:?}");
    }
}
