//! GNSS aiding: the fix type the filter consumes, the position measurement (also the paper's
//! network update), the receiver's velocity, their covariances, the gates, the re-anchoring rule
//! and the recovery after an outage. The receiver noise model ([`GnssModel`]) is the
//! configuration of the simulated receiver in [`crate::eval::gnss_sim`].
use crate::config::{Problems, Validate};
use crate::earth::{self, Geodetic, Origin};
use crate::frames::Vec3;
use crate::nav::aiding::{MeasurementModel, Nominal};
use crate::nav::ekf::{Ekf, UpdateOutcome, IBG, IE, IP, IV, N};
use crate::nav::history::{fuse_at, Past};
use crate::nav::ins::NavState;
use nalgebra::{Matrix3, SMatrix, SVector};

/// Where the antenna sits against the IMU at the state `x`, `lever` (body FRD, IMU → antenna, m)
/// away: C_b^n r, and its Jacobian in the attitude error, −[(C r)×] (C_true = (I + [ε×]) C, so
/// C_true r = C r − [(C r)×] ε; Groves 2013 §14.3.2, eq. 14.111's lever-arm term).
pub fn antenna_offset(x: &NavState, lever: &Vec3) -> (Vec3, Matrix3<f64>) {
    let off = x.q * lever;
    (off, -off.cross_matrix())
}

/// The antenna's velocity against the IMU's, C_b^n (ω × r) with ω = ω̃ − b_g (the measured rate
/// less the estimated bias; the earth's rate, 7e-5 rad/s, left in: µm/s at a lever of
/// decimetres), and its Jacobians in the attitude error, −[(C (ω × r))×], and in the gyro bias,
/// C [r×] (ω_true = ω − δb_g; Groves 2013 eq. 14.112's lever-arm term).
pub fn antenna_swing(x: &NavState, w_b: &Vec3, lever: &Vec3) -> (Vec3, Matrix3<f64>, Matrix3<f64>) {
    let c = *x.q.to_rotation_matrix().matrix();
    let swing = c * (w_b - x.b_g).cross(lever);
    (swing, -swing.cross_matrix(), c * lever.cross_matrix())
}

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
    fn absolute_position(&self) -> bool {
        true
    }
}

/// A receiver's position fix, its antenna `lever_arm` (body FRD, from the IMU, m) away from the
/// IMU whose position the filter carries: h(x) = p + C_b^n r, H = [I 0 −[(C r)×] 0 0]
/// ([`antenna_offset`]). With r = 0 it is [`Position`].
#[derive(Debug, Clone, Copy)]
pub struct AntennaPosition {
    pub fix: Position,
    pub lever_arm: Vec3,
}

impl MeasurementModel<3> for AntennaPosition {
    fn predict(&self, x: &Nominal) -> Option<SVector<f64, 3>> {
        let (off, _) = antenna_offset(&x.state, &self.lever_arm);
        let p = earth::displace(&x.state.pos, &off);
        Some(SVector::<f64, 3>::new(p.lat, p.lon, p.h))
    }
    /// z ⊖ p − C r in NED metres at the estimate (exactly [`Position`]'s for r = 0).
    fn residual(&self, x: &Nominal) -> Option<SVector<f64, 3>> {
        let (off, _) = antenna_offset(&x.state, &self.lever_arm);
        self.fix.residual(x).map(|y| y - off)
    }
    fn jacobian(&self, x: &Nominal) -> (SMatrix<f64, 3, N>, Option<SMatrix<f64, 3, 3>>) {
        let (mut h, hc) = self.fix.jacobian(x);
        let (_, h_att) = antenna_offset(&x.state, &self.lever_arm);
        h.fixed_view_mut::<3, 3>(0, IE).copy_from(&h_att);
        (h, hc)
    }
    fn noise(&self) -> Matrix3<f64> {
        self.fix.noise()
    }
    fn gate(&self) -> Option<f64> {
        self.fix.gate()
    }
    fn absolute_position(&self) -> bool {
        true
    }
}

/// A velocity measurement of the first M NED components (M = 3, or 2 for a receiver without a
/// vertical velocity) at an antenna `lever_arm` from the IMU: h(x) = v_n + C_b^n (ω × r),
/// H = [0 I −[(C (ω × r))×] 0 C [r×]] on those rows ([`antenna_swing`]).
#[derive(Debug, Clone, Copy)]
pub struct Velocity<const M: usize> {
    pub v_n: SVector<f64, M>,
    /// 1-σ per component, m/s.
    pub sigma: SVector<f64, M>,
    pub gate: Option<f64>,
    /// IMU → antenna, body FRD, m (zero: the receiver at the IMU).
    pub lever_arm: Vec3,
    /// The measured angular rate (bias not removed), body, rad/s: the rate of the swing.
    pub w_b: Vec3,
}

impl<const M: usize> MeasurementModel<M> for Velocity<M> {
    fn predict(&self, x: &Nominal) -> Option<SVector<f64, M>> {
        let (swing, ..) = antenna_swing(&x.state, &self.w_b, &self.lever_arm);
        Some(SVector::<f64, M>::from_fn(|i, _| x.state.v_n[i] + swing[i]))
    }
    fn residual(&self, x: &Nominal) -> Option<SVector<f64, M>> {
        self.predict(x).map(|h| self.v_n - h)
    }
    fn jacobian(&self, x: &Nominal) -> (SMatrix<f64, M, N>, Option<SMatrix<f64, M, 3>>) {
        let (_, h_att, h_bg) = antenna_swing(&x.state, &self.w_b, &self.lever_arm);
        let mut h = SMatrix::<f64, M, N>::zeros();
        for i in 0..M {
            h[(i, IV + i)] = 1.0;
            for j in 0..3 {
                h[(i, IE + j)] = h_att[(i, j)];
                h[(i, IBG + j)] = h_bg[(i, j)];
            }
        }
        (h, None)
    }
    fn noise(&self) -> SMatrix<f64, M, M> {
        SMatrix::<f64, M, M>::from_diagonal(&self.sigma.component_mul(&self.sigma))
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

impl GnssVelocity {
    /// Finite components and positive, finite accuracies (a receiver reporting 0 has none).
    pub fn usable(&self) -> bool {
        let ok = |s: f64| s.is_finite() && s > 0.0;
        self.v_n.iter().all(|x| x.is_finite()) && ok(self.sigma_ne) && self.sigma_d.is_none_or(ok)
    }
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
    /// Just after an outage, a fix the gate refused but consistent with the outage's widened
    /// covariance: re-anchored on at once ([`GnssAiding::begin_recovery`]).
    Recovered,
    Invalid,
}

/// What the GNSS aiding did with a fix's velocity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VelocityOutcome {
    Fused {
        nis: f64,
    },
    Rejected {
        nis: f64,
    },
    /// Refused for `reset_after_s`, then taken as the filter's error: the velocity and the tilt
    /// widened by what that error implies, and fused (`nis` of the refused innovation).
    Reanchored {
        nis: f64,
    },
    /// Non-finite, or a zero, negative or non-finite accuracy; or the filter refused it.
    Invalid,
}

/// GNSS aiding of the filter (one control per aiding source, as in PX4's EKF2): gated fusion of
/// the position and the velocity, a reset when consistent fixes are rejected for too long, and
/// the recovery after an outage.
#[derive(Debug, Clone)]
pub struct GnssAiding {
    gate: Option<f64>,
    reset_after_s: f64,
    /// χ² gates of the velocity with and without its vertical component (None: no gate).
    vel_gate_3d: Option<f64>,
    vel_gate_2d: Option<f64>,
    fuse_velocity: bool,
    /// Added in quadrature to the receiver's velocity accuracy, m/s
    /// ([`GnssFusion::velocity_sigma_added_m_s`]).
    vel_sigma_added: f64,
    /// IMU → antenna, body FRD, m ([`GnssFusion::lever_arm_m`]).
    lever_arm: Vec3,
    recovery_s: f64,
    /// Time of the first fix of the current run of rejections.
    rejecting_since: Option<f64>,
    /// The filter's position covariance (NED m²) when the current run of rejections began.
    rejected_p: Option<Matrix3<f64>>,
    recovery: Option<Recovery>,
    /// Time of the last fix fused or re-anchored on.
    last_taken_t: Option<f64>,
    /// Time of the first receiver velocity of the current run of refused ones.
    vel_rejecting_since: Option<f64>,
}

/// The first seconds after an outage ([`GnssAiding::begin_recovery`]).
#[derive(Debug, Clone, Copy)]
struct Recovery {
    until: f64,
    /// Position covariance of the filter when the outage ended (widened by the dead reckoning).
    p_pos: Matrix3<f64>,
}

fn gate_of(chi2: f64) -> Option<f64> {
    (chi2 > 0.0).then_some(chi2)
}

impl GnssAiding {
    /// `gate`: χ² threshold (None: no gate). `reset_after_s`: how long rejections may last before
    /// the filter is re-anchored on the fixes. The velocity settings are the defaults.
    pub fn new(gate: Option<f64>, reset_after_s: f64) -> Self {
        let d = GnssFusion::default();
        Self {
            gate,
            reset_after_s,
            vel_gate_3d: gate_of(d.velocity_gate_chi2),
            vel_gate_2d: gate_of(d.velocity_gate_chi2_2d),
            fuse_velocity: d.fuse_velocity,
            vel_sigma_added: d.velocity_sigma_added_m_s,
            lever_arm: Vec3::from(d.lever_arm_m),
            recovery_s: d.recovery_s,
            rejecting_since: None,
            rejected_p: None,
            recovery: None,
            last_taken_t: None,
            vel_rejecting_since: None,
        }
    }

    pub fn from_config(c: &GnssFusion) -> Self {
        Self {
            vel_gate_3d: gate_of(c.velocity_gate_chi2),
            vel_gate_2d: gate_of(c.velocity_gate_chi2_2d),
            fuse_velocity: c.fuse_velocity,
            vel_sigma_added: c.velocity_sigma_added_m_s,
            lever_arm: Vec3::from(c.lever_arm_m),
            recovery_s: c.recovery_s,
            ..Self::new(gate_of(c.gate_chi2), c.reset_after_s)
        }
    }

    /// GNSS comes back after an outage (a gap in the fixes) at time `t`: for the next
    /// `recovery_s` (and as long after each re-anchoring), a fix that the filter's gate refuses
    /// but that is consistent with the
    /// covariance it has now — widened by the outage — is re-anchored on at once. Without this a
    /// first fix collapses σ_h, the filter's velocity (still the outage's) carries it off the next
    /// fixes, those are refused as a jump and the navigator falls back to dead reckoning
    /// (issue 13 defect 4). A fix outside the widened covariance is still refused as a jump.
    pub fn begin_recovery(&mut self, ekf: &Ekf, t: f64) {
        // Velocities refused before the gap and after it are no one run of refusals.
        self.vel_rejecting_since = None;
        if self.recovery.is_some_and(|r| t <= r.until) {
            return;
        }
        self.recovery = Some(Recovery {
            until: t + self.recovery_s,
            p_pos: ekf.covariance().fixed_view::<3, 3>(IP, IP).into_owned(),
        });
    }

    /// Whether the fix's residual passes the gate against the outage's widened covariance.
    fn consistent_with_outage(&self, t: f64, residual: &Vec3, r: &Matrix3<f64>) -> bool {
        let Some(rec) = self.recovery.filter(|rec| t <= rec.until) else {
            return false;
        };
        let Some(s_inv) = (rec.p_pos + r).try_inverse() else {
            return false;
        };
        let nis = (residual.transpose() * s_inv * residual)[(0, 0)];
        self.gate.is_none_or(|g| nis <= g)
    }

    /// Fuse the velocity of a fix (after its position), gated; None where the fix has none or
    /// velocity fusion is off. `w_b`: the measured angular rate (bias not removed) that swings the
    /// antenna about the IMU, the latest sample's (a fix delayed by Δt sees the rate of Δt ago:
    /// at a lever of decimetres, millimetres per second of the rate's change).
    pub fn update_velocity(
        &mut self,
        ekf: &mut Ekf,
        fix: &GnssFix,
        past: Option<&Past>,
        w_b: &Vec3,
    ) -> Option<VelocityOutcome> {
        let vel = fix.vel.filter(|_| self.fuse_velocity)?;
        if !vel.usable() {
            return Some(VelocityOutcome::Invalid);
        }
        let added = |s: f64| s.hypot(self.vel_sigma_added);
        let sigma_ne = added(vel.sigma_ne);
        let fuse = |ekf: &mut Ekf, gated: bool| match vel.sigma_d {
            Some(sd) => fuse_at(
                ekf,
                past,
                &Velocity::<3> {
                    v_n: vel.v_n,
                    sigma: Vec3::new(sigma_ne, sigma_ne, added(sd)),
                    gate: self.vel_gate_3d.filter(|_| gated),
                    lever_arm: self.lever_arm,
                    w_b: *w_b,
                },
            ),
            None => fuse_at(
                ekf,
                past,
                &Velocity::<2> {
                    v_n: vel.v_n.xy(),
                    sigma: nalgebra::Vector2::repeat(sigma_ne),
                    gate: self.vel_gate_2d.filter(|_| gated),
                    lever_arm: self.lever_arm,
                    w_b: *w_b,
                },
            ),
        };
        Some(match fuse(ekf, true) {
            UpdateOutcome::Accepted { nis } => {
                self.vel_rejecting_since = None;
                VelocityOutcome::Fused { nis }
            }
            UpdateOutcome::Rejected { nis } => {
                let since = *self.vel_rejecting_since.get_or_insert(fix.t);
                if fix.t - since < self.reset_after_s {
                    return Some(VelocityOutcome::Rejected { nis });
                }
                // As for the position: a velocity refused for `reset_after_s` is the filter's
                // error, not the receiver's (after a reboot an overconfident tilt let the INS's
                // velocity run off while the gate refused every velocity that showed it, soak
                // --s7: 79 m at +9 s). Widen the velocity by the innovation and the tilt by the
                // one that grows such an error over the run (δv = g·δθ·T, Groves §14.2), fuse.
                let st = past.map_or(*ekf.state(), |p| p.state);
                let at = st.v_n + antenna_swing(&st, w_b, &self.lever_arm).0;
                let dv = match vel.sigma_d {
                    Some(_) => (vel.v_n - at).norm(),
                    None => (vel.v_n - at).xy().norm(),
                };
                let pos = ekf.state().pos;
                let g = crate::earth::gravity(pos.lat, pos.h);
                let tilt = dv / (g * self.reset_after_s.max(1.0));
                ekf.widen(0.0, dv, tilt);
                self.vel_rejecting_since = None;
                match fuse(ekf, false) {
                    UpdateOutcome::Invalid => VelocityOutcome::Invalid,
                    _ => VelocityOutcome::Reanchored { nis },
                }
            }
            UpdateOutcome::Invalid => VelocityOutcome::Invalid,
        })
    }

    /// Fuse one fix (the filter must have been propagated to the fix time).
    ///
    /// During a run of rejections the filter's uncertainty grows, so a fix carrying the same
    /// offset as the rejected one (a GNSS jump, spoofing) would soon pass the gate and drag the
    /// filter. While the run lasts, a fix must therefore also pass the gate against the
    /// covariance the filter had when the run began; a fix that agrees with the filter again (the
    /// jump is over) passes both. (Refusing every fix within 3σ of the rejected fix's residual
    /// instead, as before, refused nearly every fix after a single rejection: with σ = 3 m fixes
    /// that bound is 12.7 m, and an overconfident filter was then re-anchored on one noisy fix
    /// after `reset_after_s`.) An offset that persists for `reset_after_s` is taken to be the
    /// filter's error and re-anchored on (the trade-off between a drifted filter and a long spoof).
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
        let st = past.map_or(*ekf.state(), |p| p.state);
        // The antenna's offset from the IMU at the fix's epoch: the residual is the antenna's.
        let (off, _) = antenna_offset(&st, &self.lever_arm);
        let residual = earth::local_delta_ned(&z, &st.pos) - off;
        let p_now = ekf.covariance().fixed_view::<3, 3>(IP, IP).into_owned();
        let held = match (self.rejected_p, self.gate) {
            (Some(p), Some(g)) => (p + fix.covariance())
                .try_inverse()
                .is_some_and(|s_inv| residual.dot(&(s_inv * residual)) > g),
            _ => false,
        };
        // A gate of 0 rejects any innovation and still reports its NIS.
        let gate = if held { Some(0.0) } else { self.gate };
        let position = AntennaPosition {
            fix: Position {
                z,
                r: fix.covariance(),
                gate,
            },
            lever_arm: self.lever_arm,
        };
        match fuse_at(ekf, past, &position) {
            UpdateOutcome::Accepted { nis } => {
                self.rejecting_since = None;
                self.rejected_p = None;
                self.last_taken_t = Some(fix.t);
                GnssOutcome::Fused { nis }
            }
            UpdateOutcome::Rejected { nis } => {
                let since = *self.rejecting_since.get_or_insert(fix.t);
                self.rejected_p.get_or_insert(p_now);
                let recovering = self.consistent_with_outage(fix.t, &residual, &position.fix.r);
                if recovering || fix.t - since >= self.reset_after_s {
                    // Re-anchor on the fix with its own accuracy; the velocity is widened to what
                    // a position error growing over the rejection time implies — in a recovery,
                    // over the time since the fix last taken (the velocity is what carried the
                    // filter off it).
                    let grown_over = match (recovering, self.last_taken_t) {
                        (true, Some(t0)) => (fix.t - t0).clamp(0.1, self.reset_after_s),
                        _ => self.reset_after_s.max(1.0),
                    };
                    let dv = residual.norm() / grown_over;
                    self.last_taken_t = Some(fix.t);
                    // The IMU's position under the antenna's fix, moved to now.
                    let z = earth::displace(&z, &-off);
                    let z = past.map_or(z, |p| earth::displace(&z, &p.moved_since(ekf)));
                    ekf.reset_position(z, &Vec3::new(fix.h_acc, fix.h_acc, fix.v_acc), dv.max(1.0));
                    self.rejecting_since = None;
                    self.rejected_p = None;
                    if recovering {
                        // The filter is still settling: the recovery lasts until fixes have been
                        // fused for `recovery_s` without one.
                        if let Some(rec) = &mut self.recovery {
                            rec.until = fix.t + self.recovery_s;
                        }
                        GnssOutcome::Recovered
                    } else {
                        GnssOutcome::Reset
                    }
                } else {
                    GnssOutcome::Rejected { nis }
                }
            }
            UpdateOutcome::Invalid => GnssOutcome::Invalid,
        }
    }
}
/// The default of [`GnssFusion::velocity_sigma_added_m_s`], m/s: measured on the quadrotor's
/// training sessions (`cargo run --example imu_vs_reference`, 3,088 1-s windows of Horizontal
/// 12.25/12.49, Vertical and StraightLine). The IMU's velocity change over each second
/// (C_b^n f_b + g, the reference attitude) less the reference's, e_k, has the autocovariances
/// c0 0.137, c1 −0.022, c2 0.045 (m/s)² per axis at lags 0, 1, 2 windows: negative at lag 1, the
/// signature of an error on the velocity at each second, e_k = b + w_k + n_{k+1} − n_k, not of
/// an IMU random walk (which is uncorrelated from window to window): σ_n² = c2 − c1, σ_n = 0.26
/// m/s (Horizontal 0.36, Vertical 0.10, StraightLine 0.09), against the receiver's own 0.10.
/// Without it the filter took the receiver's 0.10 m/s as the error against its own motion: the
/// aided INS's 1-s displacement was 3× its claimed σ (NEES 9.3 against 3), the velocity gate
/// refused 14 % of the receiver's velocities (60 % on Horizontal 6 and 7) and the network's
/// learning windows, whose S holds H P Hᵀ, had NIS up to 9 where the INS's share is large
/// (`cargo run --example window_displacement_diag`, S7 first 10 s, training sessions, 2 draws).
/// With it: NEES 2.4, 0.6 % refused.
pub const VELOCITY_SIGMA_ADDED_M_S: f64 = 0.26;

/// GNSS position fusion settings (`estimator.gnss`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GnssFusion {
    /// χ² gate on the 3-D position innovation (3 dof; 16.27 = 99.9 %). 0 disables the gate.
    pub gate_chi2: f64,
    /// Re-anchor the position on the fixes after they have been rejected for this long, s.
    pub reset_after_s: f64,
    /// After an outage, for this long (and as long after each re-anchoring), a fix refused by the
    /// gate but consistent with the outage's widened covariance is re-anchored on at once, s
    /// ([`GnssAiding::begin_recovery`]).
    pub recovery_s: f64,
    /// Fuse the receiver's velocity where a fix has one.
    pub fuse_velocity: bool,
    /// χ² gates on the velocity innovation: 3 dof (16.27 = 99.9 %), and 2 dof for a receiver
    /// without vertical velocity (13.82 = 99.9 %). 0 disables a gate.
    pub velocity_gate_chi2: f64,
    pub velocity_gate_chi2_2d: f64,
    /// Added in quadrature to the receiver's velocity accuracy (each axis), m/s: the velocity's
    /// error against the motion the IMU senses that the receiver's own accuracy does not
    /// include (the receiver-IMU timing, the lever arm, the receiver's own filtering; on the
    /// datasets the reference's velocity, from which PROTOCOL.md's receiver is drawn).
    /// [`VELOCITY_SIGMA_ADDED_M_S`] by default.
    pub velocity_sigma_added_m_s: f64,
    /// The receiver's antenna from the IMU, body FRD (forward, right, down), m: ArduPilot's
    /// `GPS_POS1_X/Y/Z`, PX4's `EKF2_GPS_POS_X/Y/Z`. The fixes' position and velocity are the
    /// antenna's, p + C_b^n r and v + C_b^n (ω × r) ([`AntennaPosition`], [`Velocity`]).
    /// [0, 0, 0] (the receiver at the IMU) by default. The quadrotor's [0, 0, −0.25] on S7,
    /// training paths (`mqnav eval --data ../shared/data/ansfl-quadrotor --paths
    /// Horizontal/path_3,_5,_6,_7,_8,_9,_10,_12,_13,_14,_15 --scenario S7 --draws 3`, full names):
    /// velocities refused 2.1 → 0 %, INS + network under 10 m for 30 s 87 → 93 %, outage HRMSE
    /// 4.55 → 4.07 m, NEES 0.44 → 0.41; the INS alone 8 → 12 %, 43.6 → 45.8 m. With the added
    /// velocity σ lowered to 0.15 (0.10) as well: 90 (89) %, 4.22 (4.59) m, 1.6 (5.6) % refused.
    pub lever_arm_m: [f64; 3],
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
            recovery_s: 10.0,
            fuse_velocity: true,
            velocity_gate_chi2: 16.27,
            velocity_gate_chi2_2d: 13.82,
            velocity_sigma_added_m_s: VELOCITY_SIGMA_ADDED_M_S,
            lever_arm_m: [0.0; 3],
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
        p.non_negative("recovery_s", self.recovery_s);
        p.non_negative("velocity_gate_chi2", self.velocity_gate_chi2);
        p.non_negative("velocity_gate_chi2_2d", self.velocity_gate_chi2_2d);
        p.non_negative("velocity_sigma_added_m_s", self.velocity_sigma_added_m_s);
        for (i, l) in self.lever_arm_m.iter().enumerate() {
            p.within(&format!("lever_arm_m[{i}]"), *l, -10.0, 10.0);
        }
        p.non_negative("receiver_delay_ms", self.receiver_delay_ms);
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

    fn with_velocity(v_n: Vec3, sigma_ne: f64, sigma_d: Option<f64>) -> GnssFix {
        GnssFix {
            t: 0.0,
            p_n: Vec3::zeros(),
            h_acc: 3.0,
            v_acc: 5.0,
            vel: Some(GnssVelocity {
                v_n,
                sigma_ne,
                sigma_d,
            }),
        }
    }

    /// The aiding with `added` m/s in quadrature on the receiver's velocity accuracy.
    fn with_added(added: f64) -> GnssAiding {
        GnssAiding::from_config(&GnssFusion {
            velocity_sigma_added_m_s: added,
            ..GnssFusion::default()
        })
    }

    #[test]
    fn velocity_update_pulls_the_velocity_and_its_vertical_row_needs_sigma_d() {
        let st = moving_state();
        let off = Vec3::new(0.1, -0.1, 0.1);
        for sigma_d in [Some(0.1), None] {
            let mut ekf = Ekf::new(st, &sigma(), noise());
            let mut aiding = with_added(0.0);
            let out = aiding.update_velocity(
                &mut ekf,
                &with_velocity(st.v_n + off, 0.1, sigma_d),
                None,
                &Vec3::zeros(),
            );
            assert!(
                matches!(out, Some(VelocityOutcome::Fused { .. })),
                "{out:?}"
            );
            // σ² = 0.01 prior (sigma()), 0.01 measurement: half-way, half the variance.
            let dv = ekf.state().v_n - st.v_n;
            assert!(
                (dv.x - 0.05).abs() < 1e-9 && (dv.y + 0.05).abs() < 1e-9,
                "{dv}"
            );
            assert!((ekf.covariance()[(IV, IV)] - 0.005).abs() < 1e-12);
            let want_d = if sigma_d.is_some() { 0.05 } else { 0.0 };
            assert!((dv.z - want_d).abs() < 1e-9, "{sigma_d:?}: {dv}");
        }
    }

    /// The added σ enters R in quadrature on every axis: the scalar Kalman update of a prior
    /// σ² = 0.01 m²/s² (sigma()) by R = 0.1² + 0.26² moves the velocity by P/(P + R) of the
    /// residual and leaves P·R/(P + R); the default adds it.
    #[test]
    fn the_added_velocity_sigma_weighs_the_receiver_as_that_much_less_certain() {
        assert_eq!(
            GnssFusion::default().velocity_sigma_added_m_s,
            VELOCITY_SIGMA_ADDED_M_S
        );
        let st = moving_state();
        let off = Vec3::new(0.3, -0.3, 0.3);
        let (p, r) = (0.01, 0.1f64.powi(2) + 0.26f64.powi(2));
        let mut ekf = Ekf::new(st, &sigma(), noise());
        let out = with_added(0.26).update_velocity(
            &mut ekf,
            &with_velocity(st.v_n + off, 0.1, Some(0.1)),
            None,
            &Vec3::zeros(),
        );
        assert!(
            matches!(out, Some(VelocityOutcome::Fused { .. })),
            "{out:?}"
        );
        let dv = ekf.state().v_n - st.v_n;
        for i in 0..3 {
            assert!((dv[i] - off[i] * p / (p + r)).abs() < 1e-9, "{dv}");
            let var = ekf.covariance()[(IV + i, IV + i)];
            assert!((var - p * r / (p + r)).abs() < 1e-12, "axis {i}: {var}");
        }
    }

    /// An antenna 0.25 m above an IMU rolled 0.3 rad, pitched −0.2 rad and turning at
    /// (0.8, −0.5, 0.3) rad/s (a gyro bias in the measured rate): its fix, from the rigid body's
    /// motion (the antenna's position at t ± 1 ms under the attitude rotated by the body rate), is
    /// the filter's state with the lever arm (NIS ≈ 0, the state not moved) and not without
    /// (C r = 0.25 m, C (ω × r) ≈ 0.24 m/s off).
    #[test]
    fn an_antenna_above_a_tilting_turning_imu_is_explained_by_the_lever_arm() {
        use crate::frames::{Euler, Quat};
        let mut st = moving_state();
        st.q = Euler {
            roll: 0.3,
            pitch: -0.2,
            yaw: 1.0,
        }
        .to_quat();
        st.b_g = Vec3::new(0.01, -0.02, 0.005);
        let lever = [0.0, 0.0, -0.25];
        let r = Vec3::from(lever);
        let w_b = Vec3::new(0.8, -0.5, 0.3);
        let antenna = |dt: f64| (st.q * Quat::from_scaled_axis((w_b - st.b_g) * dt)) * r;
        let h = 1e-3;
        let origin = Origin::new(st.pos);
        let fix = GnssFix {
            t: 0.0,
            p_n: origin.to_ned(&st.pos) + antenna(0.0),
            h_acc: 0.1,
            v_acc: 0.1,
            vel: Some(GnssVelocity {
                v_n: st.v_n + (antenna(h) - antenna(-h)) / (2.0 * h),
                sigma_ne: 0.05,
                sigma_d: Some(0.05),
            }),
        };
        let run = |lever_arm_m: [f64; 3]| {
            let mut aiding = GnssAiding::from_config(&GnssFusion {
                lever_arm_m,
                velocity_sigma_added_m_s: 0.0,
                gate_chi2: 0.0,
                velocity_gate_chi2: 0.0,
                ..GnssFusion::default()
            });
            let mut ekf = Ekf::new(st, &sigma(), noise());
            let pos = aiding.update(&mut ekf, &origin, &fix);
            let moved = earth::local_delta_ned(&ekf.state().pos, &st.pos).norm();
            let vel = aiding.update_velocity(&mut ekf, &fix, None, &w_b);
            let nis = |o: GnssOutcome| match o {
                GnssOutcome::Fused { nis } => nis,
                o => panic!("{o:?}"),
            };
            let vel_nis = match vel {
                Some(VelocityOutcome::Fused { nis }) => nis,
                o => panic!("{o:?}"),
            };
            (nis(pos), moved, vel_nis)
        };
        let (pos_nis, moved, vel_nis) = run(lever);
        assert!(pos_nis < 1e-8 && moved < 1e-5, "{pos_nis} {moved}");
        assert!(vel_nis < 1e-6, "{vel_nis}");
        // Without: 0.25 m against σ 0.1 m and a prior of ~1 m; 0.24 m/s against σ ≈ 0.11 m/s.
        let (pos_nis, moved, vel_nis) = run([0.0; 3]);
        assert!(pos_nis > 0.04 && moved > 0.1, "{pos_nis} {moved}");
        assert!(vel_nis > 2.0, "{vel_nis}");
    }

    #[test]
    fn velocity_outliers_and_unusable_accuracies_are_refused() {
        let st = moving_state();
        let mut ekf = Ekf::new(st, &sigma(), noise());
        // A receiver accuracy of 0 is refused before anything is added to it.
        let mut aiding = with_added(0.26);
        let jump = with_velocity(st.v_n + Vec3::new(5.0, 0.0, 0.0), 0.1, Some(0.2));
        let out = aiding.update_velocity(&mut ekf, &jump, None, &Vec3::zeros());
        assert!(
            matches!(out, Some(VelocityOutcome::Rejected { nis }) if nis > 200.0),
            "{out:?}"
        );
        for bad in [
            with_velocity(st.v_n, 0.0, None),
            with_velocity(st.v_n, f64::NAN, None),
            with_velocity(st.v_n, 0.1, Some(-1.0)),
            with_velocity(Vec3::new(f64::INFINITY, 0.0, 0.0), 0.1, None),
        ] {
            let out = aiding.update_velocity(&mut ekf, &bad, None, &Vec3::zeros());
            assert_eq!(out, Some(VelocityOutcome::Invalid), "{bad:?}");
        }
        assert_eq!(ekf.state().v_n, st.v_n);
        let none = GnssFix { vel: None, ..jump };
        assert_eq!(
            aiding.update_velocity(&mut ekf, &none, None, &Vec3::zeros()),
            None
        );
    }

    /// A velocity the overconfident filter refuses at every fix (5 m/s off, P_v 0.01) is its own
    /// error once refused for `reset_after_s`: then the velocity is widened, the measurement fused
    /// and the filter's velocity taken to the receiver's; before, it was refused for ever.
    #[test]
    fn a_velocity_refused_for_reset_after_s_is_re_anchored_on() {
        let st = moving_state();
        let mut ekf = Ekf::new(st, &sigma(), noise());
        let mut aiding = with_added(0.0);
        let off = Vec3::new(5.0, 0.0, 0.0);
        let mut outs = Vec::new();
        for k in 0..5 {
            let fix = GnssFix {
                t: k as f64,
                ..with_velocity(st.v_n + off, 0.1, Some(0.2))
            };
            outs.push(
                aiding
                    .update_velocity(&mut ekf, &fix, None, &Vec3::zeros())
                    .unwrap(),
            );
        }
        // Refused at 0, 1, 2 s; at 3 s (reset_after_s) re-anchored; then fused.
        assert!(
            outs[..3]
                .iter()
                .all(|o| matches!(o, VelocityOutcome::Rejected { .. })),
            "{outs:?}"
        );
        assert!(
            matches!(outs[3], VelocityOutcome::Reanchored { nis } if nis > 200.0),
            "{outs:?}"
        );
        assert!(matches!(outs[4], VelocityOutcome::Fused { .. }), "{outs:?}");
        let dv = ekf.state().v_n - st.v_n;
        assert!((dv.x - 5.0).abs() < 0.1, "{dv}");
        // The tilt widened by the one that grows 5 m/s over 3 s: 5/(g·3) = 0.17 rad.
        assert!(ekf.covariance()[(crate::nav::ekf::IE, crate::nav::ekf::IE)] > 0.15f64.powi(2));
    }

    /// Refusals before an outage and after it are two runs: the first velocity refused after the
    /// gap is not re-anchored on at once.
    #[test]
    fn refused_velocities_across_an_outage_are_no_one_run() {
        let st = moving_state();
        let mut ekf = Ekf::new(st, &sigma(), noise());
        let mut aiding = with_added(0.0);
        let at = |t: f64| GnssFix {
            t,
            ..with_velocity(st.v_n + Vec3::new(5.0, 0.0, 0.0), 0.1, Some(0.2))
        };
        for t in [0.0, 1.0] {
            let out = aiding.update_velocity(&mut ekf, &at(t), None, &Vec3::zeros());
            assert!(
                matches!(out, Some(VelocityOutcome::Rejected { .. })),
                "{out:?}"
            );
        }
        aiding.begin_recovery(&ekf, 60.0);
        let out = aiding.update_velocity(&mut ekf, &at(60.0), None, &Vec3::zeros());
        assert!(
            matches!(out, Some(VelocityOutcome::Rejected { .. })),
            "{out:?}"
        );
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
    fn after_one_rejected_fix_a_consistent_one_is_fused() {
        // A 20-m outlier at t = 20 s is refused; the next fix is 8 m off, a noise a consistent
        // filter takes (NIS ≈ 4 against the covariance of the first rejection). Refusing every fix
        // within 3σ (12.7 m) of the rejected one's residual, as the jump rule once did, refused it
        // and re-anchored the filter on one noisy fix three seconds later: the RC car's S5
        // regression (2.84 → 4.29 m on missions i, o, b, c).
        let off = |t: f64| match t {
            t if (19.5..20.5).contains(&t) => 20.0,
            t if (20.5..21.5).contains(&t) => 8.0,
            _ => 0.0,
        };
        let (out, _) = stationary_run(off, 30);
        assert!(
            matches!(out[19], GnssOutcome::Rejected { .. }),
            "{:?}",
            out[19]
        );
        assert!(
            matches!(out[20], GnssOutcome::Fused { .. }),
            "{:?}",
            &out[19..]
        );
        assert!(!out.contains(&GnssOutcome::Reset), "{out:?}");
    }

    #[test]
    fn a_persisting_offset_is_re_anchored_on() {
        let (out, ekf) = stationary_run(|t| if t > 19.5 { 30.0 } else { 0.0 }, 30);
        assert!(out[19..].contains(&GnssOutcome::Reset), "{:?}", &out[19..]);
        let p = crate::earth::local_delta_ned(&ekf.state().pos, &Origin::protocol_default().geo);
        assert!((p.x - 30.0).abs() < 3.0, "{p:?}");
    }
}
