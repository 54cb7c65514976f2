//! The network's systematic error as filter states (issue 12 item 3), and the trust the network
//! earns by agreeing with GNSS-aided motion (item 5).
//!
//! On a vehicle and a day it was not trained on, the network's error is not white: a wind, a
//! payload or another pilot makes it read every window's distance a few tens of percent long or
//! short, and adds a velocity it never sees (issue 12's leave-one-session-out figures). A white R
//! per window cannot represent that: N windows with a common error e are N·e of position, with a
//! variance N² σ_e², not N σ_e². So the error is part of the state, as an INS's biases are
//! (Groves §14.2.6 for the random-walk model; the same construction as an odometer's scale-factor
//! state, Groves §16.1.6):
//!
//!   m = (1 + k) · d_h + u · τ + w,   d_h = R_z(ψ_a)ᵀ (p_b − p_a) on the horizontal axes,
//!
//! with d_h the window's true displacement in the heading frame of its start (the
//! [`Displacement`] measurement), k the distance scale error, u = (u_x, u_y) a heading-frame
//! velocity offset in m/s (a forward-speed bias, a sideways drift), τ the window's span, and w the
//! network's own noise, R = λ · diag(var_h). k and u are random walks (densities
//! [`NetworkErrorConfig::scale_walk_per_sqrt_s`], [`NetworkErrorConfig::offset_walk_m_s_per_sqrt_s`]).
//! A wind is fixed in the navigation frame, not the heading frame; u stands for it while the
//! heading holds, as it does on the quadrotor's recordings (the heading's SD within a path
//! 1–3°, the course's 19–51°: a navigation-frame offset explains the residual no better,
//! `cargo run --example network_error_frames`), not through a yaw turn in an outage.
//!
//! * **While GNSS aids** every window is a *learning* update: a Schmidt (consider) update that
//!   corrects k and u only ([`crate::nav::ekf::Measurement::only`]). The GNSS-aided INS knows the
//!   window's displacement to centimetres, so the window's residual is the network's error; the
//!   aided solution is left exactly as GNSS made it (the network cannot make it worse).
//! * **In an outage** the windows aid the INS through the same model, with H's columns at k and u:
//!   the filter carries what it learnt and its covariance, so the outage covariance grows with the
//!   distance flown by the scale's and the offset's uncertainty, as the real error does.
//! * **The gate learns** ([`Agreement`]): the learning updates' normalised innovations squared
//!   measure how well the network agrees with GNSS on this vehicle today. From them the R
//!   inflation λ (covariance matching, Mehra 1972: the NIS of a consistent 3-D measurement has
//!   mean 3, so λ = mean(NIS·λ_used)/3, never below 1) is used for every later window; once
//!   `min_windows` are measured the network is trusted in an outage only while λ ≤
//!   `max_inflation`: a network that disagreed with GNSS by more than that is outside what it was
//!   trained on (a box flight for a network trained on periodic ones), and the INS carries the
//!   outage alone. A window teaches only where the aided INS knows its displacement well
//!   against the network's noise (`learn_ins_ratio`, [`ErrorAwareDisplacement::ins_share`]):
//!   the consider update counts the INS's uncertainty in S, but where it is a large part of S the
//!   INS's error (more of it than P says, early in a flight) is taught as the network's. With the
//!   S7 receiver's velocity that is from the first seconds; with position fixes alone, never.
//! * **The learnt error is bounded by its prior** (`max_error_sigmas`): the states' prior is the
//!   error the network is expected to make on a vehicle it may meet. Windows whose NIS looks
//!   fine can still be fine only because the states absorbed an error far outside that prior:
//!   beside ArduCopter SITL the shipped quadrotor network read 33 % short with a 0.6 m/s
//!   offset (‖(k/σ_k, u/σ_u)‖ ≈ 5) while λ stayed under 10 (issue 13). A network that needs
//!   such a correction is outside what it was trained on, and the learnt correction (still
//!   moving when the outage began) is no ground to aid the INS on: it is not trusted.

use crate::config::{Problems, Validate};
use crate::frames::Vec3;
use crate::mqn::window::{RATE_HZ, WINDOW};
use crate::nav::aiding::network::Displacement;
use crate::nav::aiding::{MeasurementModel, Nominal};
use crate::nav::ekf::{Ekf, INK, INU, N};
use nalgebra::{Matrix3, SMatrix};
use std::collections::VecDeque;

/// A window's span, clone to update: WINDOW − 1 sample intervals, s.
pub const SPAN_S: f64 = (WINDOW - 1) as f64 / RATE_HZ;

/// Settings of the network's error states and of the learned gate (`navigator.network_error`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetworkErrorConfig {
    /// Carry the states and learn them while GNSS aids, with `network_use: outages` and the
    /// displacement update (the network is then run on every window). Off: the network's windows
    /// are white measurements, as with `always` (the paper's S4/S5, which this never changes).
    pub enabled: bool,
    /// Initial 1-σ of the distance scale error (a fraction) and of the velocity offset, m/s.
    /// Chosen on the bundled sample's S6/S7 (training sessions; 0.1/0.2 against 0.2/0.3,
    /// 0.15/0.15, 0.2/0.1, 0.1/0.1: the lowest S6 NEES_h with S7 no worse than without states).
    pub scale_sigma: f64,
    pub offset_sigma_m_s: f64,
    /// Random-walk densities: of the scale, 1/√s, and of the offset, m/s/√s.
    pub scale_walk_per_sqrt_s: f64,
    pub offset_walk_m_s_per_sqrt_s: f64,
    /// Windows are learnt from only after this long of GNSS aiding without a break, s (0: from
    /// the first; `learn_ins_ratio` decides).
    pub learn_after_s: f64,
    /// A window teaches the states only while the aided INS knows the window's displacement
    /// well against the network's noise: the horizontal trace of H P Hᵀ without the error
    /// states' columns (the clone's and the current pose's uncertainty, attitude included) at
    /// most this times that of R ([`ErrorAwareDisplacement::ins_share`]); 0: every window
    /// (`learn_after_s` alone). Where the INS's share is larger the residual is the INS's
    /// error as much as the network's, and more of it than P says: the windows' NIS (S has
    /// H P Hᵀ in it) is 2.5 / 3.2 with a share under 0.1 / 0.25, 5.6 / 6.6 / 8.4 / 9.0 with
    /// 0.25–0.5 / 0.5–1 / 1–2 / above (S7's first 10 s, training and validation sessions, 2
    /// draws, 2,950 windows). On the training sessions (S7, learning from 0 s without it)
    /// those windows drove λ to 16 after 10 s
    /// (median 1.24), the learnt gate kept out 9 % of the outage windows (RMS error 0.78 m
    /// against 0.72 m of those used) and the INS alone went off by hundreds of metres: HRMSE
    /// 8.96 → 66.7 m (5 draws). With 0.25 (against 0.1, 0.5), 20 draws, never learning → 0.25:
    /// training HRMSE 8.98 → 8.43 m, outages under 10 m for 30 s 57 → 65 %, λ at most 7.7;
    /// validation 13.52 5.10 → 5.62 m (the 90th percentile at 5 s 3.7 → 4.6 m), 78 → 79 %,
    /// median at 20 s 5.5 → 4.8 m; NEES_h 1.5 / 1.3 (`mqnav eval --paths … --scenario S7
    /// --draws 20`). Position-only fixes (S6) never get the INS's share this low: no window
    /// teaches there. The growth of the NIS with the share was the aided INS's own
    /// overconfidence, an error on the receiver's velocity it did not model
    /// ([`crate::nav::aiding::gnss::VELOCITY_SIGMA_ADDED_M_S`]); with that error in R, every
    /// window learning (S7, training and validation sessions, 2 draws, 7,108 windows), the NIS
    /// is 4.5 / 4.7 / 6.7 / 6.6 / 4.1 / 3.0 by share (without it 5.4 / 7.1 / 8.7 / 7.9 / 6.6 /
    /// 5.9): consistent where the INS dominates S, the network's own excess (λ's part) where it
    /// does not. Relaxed to 0.5 / 1 / 0 then (5 draws): training under 10 m for 30 s 68 → 68 /
    /// 69 / 69 %, 90th percentile at 30 s 14.0 → 10.3 / 10.1 / 10.0 m; validation 95 → 87 / 81
    /// / 81 %, median at 20 s 4.3 → 5.6 / 5.8 / 5.9 m: kept at 0.25.
    pub learn_ins_ratio: f64,
    /// The agreement is measured over the last this many learning windows.
    pub agreement_windows: usize,
    /// Once this many learning windows are measured, the network is trusted in an outage only
    /// while the R inflation they call for stays within `max_inflation` (fewer: the error
    /// states' prior alone stands for what is not known).
    pub min_windows: usize,
    pub max_inflation: f64,
    /// Once `min_windows` are measured, the network is trusted in an outage only while its
    /// learnt error (k, u_x, u_y), normalised by the prior 1-σ (`scale_sigma`,
    /// `offset_sigma_m_s`), has a norm within this (3: a χ²(3) tail of 3 %); 0 disables the
    /// check (the datasets' evaluations, whose figures were made without it).
    pub max_error_sigmas: f64,
}

impl Default for NetworkErrorConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            scale_sigma: 0.1,
            offset_sigma_m_s: 0.2,
            scale_walk_per_sqrt_s: 0.002,
            offset_walk_m_s_per_sqrt_s: 0.005,
            learn_after_s: 0.0,
            learn_ins_ratio: 0.25,
            agreement_windows: 30,
            min_windows: 5,
            max_inflation: 10.0,
            max_error_sigmas: 0.0,
        }
    }
}

impl Validate for NetworkErrorConfig {
    fn check(&self, p: &mut Problems) {
        p.positive("scale_sigma", self.scale_sigma);
        p.positive("offset_sigma_m_s", self.offset_sigma_m_s);
        p.non_negative("scale_walk_per_sqrt_s", self.scale_walk_per_sqrt_s);
        p.non_negative(
            "offset_walk_m_s_per_sqrt_s",
            self.offset_walk_m_s_per_sqrt_s,
        );
        p.non_negative("learn_after_s", self.learn_after_s);
        p.non_negative("learn_ins_ratio", self.learn_ins_ratio);
        p.check("agreement_windows", self.agreement_windows >= 1, || {
            "must be at least 1".into()
        });
        p.check(
            "max_inflation",
            self.max_inflation.is_finite() && self.max_inflation >= 1.0,
            || format!("must be ≥ 1 (got {})", self.max_inflation),
        );
        p.non_negative("max_error_sigmas", self.max_error_sigmas);
    }
}

impl NetworkErrorConfig {
    /// The states' initial 1-σ and random-walk densities, [k, u_x, u_y].
    pub fn sigma_and_walk(&self) -> (Vec3, Vec3) {
        let (s, u) = (self.scale_sigma, self.offset_sigma_m_s);
        let (ws, wu) = (self.scale_walk_per_sqrt_s, self.offset_walk_m_s_per_sqrt_s);
        (Vec3::new(s, u, u), Vec3::new(ws, wu, wu))
    }

    /// The learnt error (k, u_x, u_y) in prior 1-σ: ‖(k/σ_k, u_x/σ_u, u_y/σ_u)‖.
    pub fn error_sigmas(&self, error: &Vec3) -> f64 {
        let (sigma, _) = self.sigma_and_walk();
        error.component_div(&sigma).norm()
    }
}

/// What a window is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WindowRole {
    /// GNSS aids: the window teaches the error states only (a Schmidt update).
    Learn,
    /// The window aids the INS.
    Aid,
}

/// The displacement with the network's error: h(x) = (1 + k) d̂_h + u τ on x, y and d̂_z on z
/// (see the module's equation), d̂ the [`Displacement`]'s prediction.
#[derive(Debug, Clone, Copy)]
pub struct ErrorAwareDisplacement {
    pub disp: Displacement,
    pub role: WindowRole,
}

impl ErrorAwareDisplacement {
    /// tr(H P Hᵀ) / tr(R) on the horizontal rows, with H's error-state columns left out: how
    /// much of the window's residual the filter's own uncertainty of the displacement (the
    /// clone's and the current pose's, the heading's share included) may explain, against the
    /// network's noise. Small: the residual is the network's error, and the window can teach
    /// the states; None without a clone or the states.
    pub fn ins_share(&self, ekf: &Ekf) -> Option<f64> {
        let x = Nominal::of(ekf);
        self.predict(&x)?;
        let (mut h, hc) = self.jacobian(&x);
        h.fixed_columns_mut::<3>(INK).fill(0.0);
        let hph = ekf.predicted_covariance(&h, hc.as_ref());
        let r = self.noise();
        let ratio = (hph[(0, 0)] + hph[(1, 1)]) / (r[(0, 0)] + r[(1, 1)]);
        ratio.is_finite().then_some(ratio)
    }

    fn scaled(x: &Nominal) -> Option<(Vec3, Vec3)> {
        let e = x.network_error?;
        Some((e, Vec3::new(1.0 + e.x, 1.0 + e.x, 1.0)))
    }
}

impl MeasurementModel<3> for ErrorAwareDisplacement {
    /// None without a clone or with the states off.
    fn predict(&self, x: &Nominal) -> Option<Vec3> {
        let (e, s) = Self::scaled(x)?;
        let d = self.disp.predict(x)?;
        Some(d.component_mul(&s) + Vec3::new(e.y, e.z, 0.0) * SPAN_S)
    }
    fn residual(&self, x: &Nominal) -> Option<Vec3> {
        self.predict(x).map(|m_hat| self.disp.m - m_hat)
    }
    /// The displacement's H with its horizontal rows scaled by (1 + k), and ∂h/∂k = (d̂_x, d̂_y, 0),
    /// ∂h/∂u = τ I on the horizontal rows.
    fn jacobian(&self, x: &Nominal) -> (SMatrix<f64, 3, N>, Option<Matrix3<f64>>) {
        let (mut h, mut hc) = self.disp.jacobian(x);
        let (Some((_, s)), Some(d)) = (Self::scaled(x), self.disp.predict(x)) else {
            return (h, hc);
        };
        for r in 0..2 {
            h.row_mut(r).scale_mut(s[r]);
            if let Some(hc) = &mut hc {
                hc.row_mut(r).scale_mut(s[r]);
            }
            h[(r, INK)] = d[r];
            h[(r, INU + r)] = SPAN_S;
        }
        (h, hc)
    }
    fn noise(&self) -> Matrix3<f64> {
        self.disp.r
    }
    fn gate(&self) -> Option<f64> {
        self.disp.gate
    }
    fn only(&self) -> Option<std::ops::Range<usize>> {
        (self.role == WindowRole::Learn).then_some(INK..INK + 3)
    }
}

/// The network's recent agreement with GNSS-aided motion: the learned gate.
#[derive(Debug, Clone)]
pub struct Agreement {
    cfg: NetworkErrorConfig,
    /// NIS × the inflation it was computed with, of the last learning windows.
    q: VecDeque<f64>,
    inflation: f64,
}

impl Agreement {
    pub fn new(cfg: NetworkErrorConfig) -> Self {
        Self {
            cfg,
            q: VecDeque::new(),
            inflation: 1.0,
        }
    }

    /// The R inflation λ the network's recent residuals call for (1 until measured).
    pub fn inflation(&self) -> f64 {
        self.inflation
    }

    /// Learning windows seen (up to `agreement_windows`).
    pub fn windows(&self) -> usize {
        self.q.len()
    }

    /// A learning window was fused with normalised innovation squared `nis` (its R inflated by
    /// the λ in force): re-estimate λ over the last windows.
    pub fn learnt(&mut self, nis: f64) {
        if !nis.is_finite() {
            return;
        }
        if self.q.len() >= self.cfg.agreement_windows {
            self.q.pop_front();
        }
        self.q.push_back(nis * self.inflation);
        let mean = self.q.iter().sum::<f64>() / self.q.len() as f64;
        self.inflation = (mean / 3.0).max(1.0);
    }

    /// Whether the network may aid the INS now, with `error` the error states' estimate: not
    /// measured yet (the states' prior stands for the unknown), or measured to agree with GNSS
    /// within the inflation bound and with a learnt error within `max_error_sigmas` of its prior.
    pub fn trusted(&self, error: Option<&Vec3>) -> bool {
        self.verdict(error) == Trust::Trusted
    }

    /// [`Agreement::trusted`], with the reason where not (the inflation bound is checked first).
    pub fn verdict(&self, error: Option<&Vec3>) -> Trust {
        if self.q.len() < self.cfg.min_windows {
            return Trust::Trusted;
        }
        let m = self.cfg.max_error_sigmas;
        let within = match error {
            Some(e) if m > 0.0 => self.cfg.error_sigmas(e) <= m,
            _ => true,
        };
        match (self.inflation <= self.cfg.max_inflation, within) {
            (false, _) => Trust::Disagrees,
            (true, false) => Trust::ErrorOutOfBounds,
            (true, true) => Trust::Trusted,
        }
    }
}

/// Whether the network's agreement with GNSS earned it trust ([`Agreement::verdict`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Trust {
    Trusted,
    /// λ above `max_inflation`.
    Disagrees,
    /// The learnt error beyond `max_error_sigmas` of its prior.
    ErrorOutOfBounds,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::earth::{self, Geodetic};
    use crate::frames::{Euler, ImuSample, Quat};
    use crate::nav::aiding::fuse;
    use crate::nav::aiding::gnss::{Position, Velocity};
    use crate::nav::aiding::network::LabelFrame;
    use crate::nav::ekf::{Ekf, InitialSigma, UpdateOutcome, IP};
    use crate::nav::ins::NavState;

    fn ekf_flying_east() -> Ekf {
        ekf_flying_east_with(0.02)
    }

    /// [`ekf_flying_east`] with a heading 1-σ of `yaw_sigma`, rad.
    fn ekf_flying_east_with(yaw_sigma: f64) -> Ekf {
        let st = NavState {
            t: 0.0,
            pos: Geodetic::from_degrees(32.77, 35.02, 10.0),
            v_n: Vec3::new(0.0, 3.0, 0.0),
            q: Euler {
                roll: 0.0,
                pitch: 0.0,
                yaw: std::f64::consts::FRAC_PI_2,
            }
            .to_quat(),
            b_a: Vec3::zeros(),
            b_g: Vec3::zeros(),
        };
        let sig = InitialSigma {
            pos: Vec3::repeat(0.5),
            vel: Vec3::repeat(0.1),
            att: Vec3::new(0.01, 0.01, yaw_sigma),
            accel_bias: Vec3::repeat(0.05),
            gyro_bias: Vec3::repeat(0.001),
        };
        let mut ekf = Ekf::new(
            st,
            &sig,
            crate::nav::config::ImuSpec::default().process_noise(),
        );
        let (s, w) = NetworkErrorConfig::default().sigma_and_walk();
        ekf.init_network_error(s, w);
        ekf
    }

    /// One window of level, unaccelerated flight nose east from `t0` (the IMU of the truth,
    /// whatever the filter believes): clone at the first sample.
    fn fly_window(ekf: &mut Ekf, t0: f64) {
        let g = earth::gravity(ekf.state().pos.lat, ekf.state().pos.h);
        let q: Quat = ekf_flying_east().state().q;
        for k in 0..WINDOW {
            let f_b = q.inverse() * Vec3::new(0.0, 0.0, -g);
            ekf.propagate(&ImuSample {
                t: t0 + k as f64 / RATE_HZ,
                f_b,
                w_b: Vec3::zeros(),
            })
            .unwrap();
            if k == 0 {
                ekf.clone_position();
            }
        }
    }

    /// A window the network reads 20 % long plus 0.3 m/s to the right, σ 5 cm per axis, of the
    /// displacement `truth` flew since its clone.
    fn biased_window(truth: &Ekf, role: WindowRole) -> ErrorAwareDisplacement {
        let truth = Displacement {
            m: Vec3::zeros(),
            r: Matrix3::identity(),
            gate: None,
            correct_heading: true,
            frame: LabelFrame::Heading,
        }
        .predict(&Nominal::of(truth))
        .unwrap();
        let m = Vec3::new(1.2 * truth.x, 1.2 * truth.y + 0.3 * SPAN_S, truth.z);
        ErrorAwareDisplacement {
            disp: Displacement {
                m,
                r: Matrix3::identity() * 0.05f64.powi(2),
                gate: None,
                correct_heading: true,
                frame: LabelFrame::Heading,
            },
            role,
        }
    }

    /// GNSS position and velocity at the truth (the INS flies exactly the truth here).
    fn gnss(ekf: &mut Ekf) {
        let z = ekf.state().pos;
        let r = Matrix3::identity() * 0.25;
        fuse(ekf, &Position { z, r, gate: None });
        let v_n = ekf.state().v_n;
        let sigma = Vec3::repeat(0.1);
        fuse(
            ekf,
            &Velocity {
                v_n,
                sigma,
                gate: None,
                lever_arm: Vec3::zeros(),
                w_b: Vec3::zeros(),
            },
        );
    }

    #[test]
    fn the_ins_share_of_a_window_carries_its_heading_uncertainty_across_the_track() {
        // Level, unaccelerated flight: a heading error does not move the INS's track (f × ε = 0
        // for f along the vertical), it turns the frame the displacement is read in, so it adds
        // (d σ_ψ)² across the track of d = 2.975 m. From σ_ψ 0.02 to 0.2 rad: 0.350 m².
        let share = |yaw_sigma: f64| {
            let mut ekf = ekf_flying_east_with(yaw_sigma);
            fly_window(&mut ekf, 0.0);
            let w = biased_window(&ekf, WindowRole::Learn);
            let tr_r = w.disp.r[(0, 0)] + w.disp.r[(1, 1)];
            w.ins_share(&ekf).unwrap() * tr_r
        };
        let d = 3.0 * SPAN_S;
        let want = d * d * (0.2f64.powi(2) - 0.02f64.powi(2));
        let got = share(0.2) - share(0.02);
        assert!((got - want).abs() < 0.05 * want, "{got} against {want}");
    }

    #[test]
    fn learning_windows_find_the_scale_and_offset_and_leave_the_navigation_alone() {
        let mut ekf = ekf_flying_east();
        for w in 0..20 {
            fly_window(&mut ekf, w as f64);
            gnss(&mut ekf);
            let (x0, p0) = (*ekf.state(), *ekf.covariance());
            let out = {
                let w = biased_window(&ekf, WindowRole::Learn);
                fuse(&mut ekf, &w)
            };
            assert!(matches!(out, UpdateOutcome::Accepted { .. }), "{out:?}");
            // The Schmidt update: the navigation state and its covariance exactly as they were.
            assert_eq!(ekf.state().pos, x0.pos);
            assert_eq!(ekf.state().v_n, x0.v_n);
            let (pn, pn0) = (
                ekf.covariance().fixed_view::<15, 15>(0, 0).into_owned(),
                p0.fixed_view::<15, 15>(0, 0).into_owned(),
            );
            assert_eq!(pn, pn0);
        }
        let e = ekf.network_error().unwrap();
        let p = ekf.covariance();
        // Straight flight at one speed: k and u_x are told apart only by their priors, so their
        // combination k·d + u_x·τ is what must be right (0.2 · 2.975 m), and u_y alone.
        let along = e.x * 3.0 * SPAN_S + e.y * SPAN_S;
        assert!((along - 0.2 * 3.0 * SPAN_S).abs() < 0.03, "{e}");
        assert!((e.z - 0.3).abs() < 0.03, "{e}");
        // The GNSS-aided velocity (σ 0.1 m/s per fix) bounds how well an offset can be known.
        assert!(
            p[(INU + 1, INU + 1)].sqrt() < 0.1,
            "{}",
            p[(INU + 1, INU + 1)]
        );
    }

    /// `windows` outage windows of the biased network from the filter's state, against the
    /// truth (the INS is exact here: a copy of it never updated): the horizontal error and its
    /// NEES, with the error states (`states`, Aid windows) or as white windows (the plain
    /// displacement).
    fn outage(ekf: &mut Ekf, t0: usize, windows: usize, states: bool) -> (f64, f64) {
        let mut truth = ekf.clone();
        for w in t0..t0 + windows {
            fly_window(ekf, w as f64);
            fly_window(&mut truth, w as f64);
            let m = biased_window(&truth, WindowRole::Aid);
            let out = match states {
                true => fuse(ekf, &m),
                false => fuse(ekf, &m.disp),
            };
            assert!(matches!(out, UpdateOutcome::Accepted { .. }), "{out:?}");
        }
        let e = earth::local_delta_ned(&ekf.state().pos, &truth.state().pos).xy();
        let p = ekf.covariance().fixed_view::<2, 2>(IP, IP).into_owned();
        (
            e.norm(),
            (e.transpose() * p.try_inverse().unwrap() * e)[(0, 0)],
        )
    }

    /// An EKF with or without the error states after `learn` GNSS-aided windows.
    fn after_learning(learn: usize, states: bool) -> Ekf {
        let mut ekf = ekf_flying_east();
        if !states {
            ekf = Ekf::new(
                *ekf.state(),
                &InitialSigma {
                    pos: Vec3::repeat(0.5),
                    vel: Vec3::repeat(0.1),
                    att: Vec3::new(0.01, 0.01, 0.02),
                    accel_bias: Vec3::repeat(0.05),
                    gyro_bias: Vec3::repeat(0.001),
                },
                crate::nav::config::ImuSpec::default().process_noise(),
            );
        }
        for w in 0..learn {
            fly_window(&mut ekf, w as f64);
            gnss(&mut ekf);
            if states {
                let m = biased_window(&ekf, WindowRole::Learn);
                fuse(&mut ekf, &m);
            }
        }
        ekf
    }

    #[test]
    fn in_an_outage_the_learnt_error_is_removed_and_its_uncertainty_carried() {
        // 20 learning windows, then 30 s without GNSS under the network that reads 20 % long and
        // 0.3 m/s to the right: white windows drag the INS off by metres and claim centimetres;
        // with what the states learnt the error is a fraction of that, and within its covariance.
        let (e_white, nees_white) = outage(&mut after_learning(20, false), 20, 30, false);
        let (e, nees) = outage(&mut after_learning(20, true), 20, 30, true);
        assert!(
            e_white > 10.0 && nees_white > 25.0,
            "{e_white} {nees_white}"
        );
        assert!(e < 0.3 * e_white, "{e} against {e_white}");
        assert!(nees < 9.0, "NEES_h {nees} (error {e} m)");
    }

    #[test]
    fn an_outage_with_unlearnt_states_is_still_honest() {
        // One GNSS epoch only (nothing learnt): the states at their prior make the filter lean
        // on the INS as much as the scale's uncertainty says, and the covariance covers the error.
        let (e_white, nees_white) = outage(&mut after_learning(1, false), 1, 30, false);
        let (e, nees) = outage(&mut after_learning(1, true), 1, 30, true);
        assert!(nees_white > 25.0, "{e_white} {nees_white}");
        assert!(nees < 9.0, "NEES_h {nees} (error {e} m)");
    }

    #[test]
    fn the_gate_trusts_agreement_and_inflates_by_the_measured_nis() {
        let cfg = NetworkErrorConfig::default();
        let mut a = Agreement::new(cfg);
        for _ in 0..cfg.min_windows {
            a.learnt(3.0);
        }
        assert!(a.trusted(None));
        assert_eq!(a.inflation(), 1.0);
        // A network four times noisier than it says: NIS ≈ 12 with R as given; once inflated by
        // 4 its NIS is 3 again, and λ stays at 4.
        let mut b = Agreement::new(cfg);
        b.learnt(12.0);
        assert!((b.inflation() - 4.0).abs() < 1e-12);
        for _ in 0..40 {
            b.learnt(3.0);
        }
        assert!((b.inflation() - 4.0).abs() < 1e-9, "{}", b.inflation());
        assert!(b.trusted(None));
        // One that disagrees by more than the bound is not trusted, once measured.
        let mut c = Agreement::new(cfg);
        for _ in 0..cfg.min_windows - 1 {
            c.learnt(100.0);
        }
        assert!(c.trusted(None), "not measured yet");
        for _ in 0..10 {
            c.learnt(100.0);
        }
        assert!(!c.trusted(None));
        c.learnt(f64::NAN);
        assert_eq!(c.windows(), cfg.min_windows + 9);
    }

    #[test]
    fn the_gate_refuses_a_network_whose_learnt_error_is_beyond_its_prior() {
        // Consistent windows (NIS 3, λ 1): trusted on the inflation alone, whatever was learnt.
        let off = NetworkErrorConfig::default();
        let cfg = NetworkErrorConfig {
            max_error_sigmas: 3.0,
            ..off
        };
        let (mut a, mut b) = (Agreement::new(off), Agreement::new(cfg));
        for _ in 0..cfg.min_windows {
            a.learnt(3.0);
            b.learnt(3.0);
        }
        // Issue 13's SITL flight: 33 % short, u = (−0.63, +0.44) m/s: 5.1 prior σ (σ 0.1, 0.2).
        let far = Vec3::new(-0.33, -0.63, 0.44);
        assert!((cfg.error_sigmas(&far) - 5.06).abs() < 0.01);
        assert!(a.trusted(Some(&far)), "the check off");
        assert!(!b.trusted(Some(&far)));
        assert_eq!(b.verdict(Some(&far)), Trust::ErrorOutOfBounds);
        // Disagreeing too: the inflation is named first.
        let mut d = b.clone();
        for _ in 0..10 {
            d.learnt(100.0);
        }
        assert_eq!(d.verdict(Some(&far)), Trust::Disagrees);
        // Within the prior: 2 σ of scale and 1 σ of each offset (‖·‖ = 2.45).
        let near = Vec3::new(0.2, 0.2, -0.2);
        assert!(b.trusted(Some(&near)));
        // Before min_windows nothing is measured: the prior stands.
        let c = Agreement::new(cfg);
        assert!(c.trusted(Some(&far)));
    }
}
