//! Measurements fused at their measurement time: a short history of the nominal state, so that a
//! GNSS fix or a heading that arrives after the filter has moved on is compared with the state of
//! *its* epoch, not of its arrival (a fix 0.25 s late at 4.5 m/s is 1.1 m behind).
//!
//! PX4's EKF2 and ArduPilot's EKF3 run the whole filter on a delayed horizon and predict the
//! output forward. This is the cheaper first-order alternative, the retrodiction of one delayed
//! measurement (Bar-Shalom 2002, "Update with out-of-sequence measurements in tracking: exact
//! solution", IEEE TAES 38(3), its one-lag solution without the process-noise terms; Larsen et al.
//! 1998 for the same idea in a discrete Kalman filter):
//!
//! * the nominal state is kept at every IMU epoch for `navigator.max_delay_s` (bounded);
//! * the estimate of the past state *now* is the nominal state then plus the corrections applied
//!   since, each carried back from its own time t_i: Σ Φ(t_i, t_m)⁻¹ δx_i ≈ Σ (I − F·(t_i − t_m)) δx_i,
//!   which two running sums give in O(1) ([`Corrections`]);
//! * the residual is formed against that corrected past state, and H maps the current error state
//!   to the past one: δx(t_m) = Φ(now, t_m)⁻¹ δx(now) ≈ (I − F·Δt) δx(now), Δt = now − t_m
//!   (for a position, δp(t_m) ≈ δp(now) − Δt·δv(now));
//! * a measurement older than the history is refused (and counted by the navigator).
//!
//! Error: second order in Δt (½Δt²·F², e.g. ½Δt²·g·ε ≈ 4 mm of position for Δt = 0.3 s and
//! ε = 10 mrad) and the process noise between t_m and now, which is neglected: for a position its
//! variance is q_a²·Δt³/3 (2·10⁻³ m² at 0.5 m/s²/√Hz and Δt = 0.3 s) against a fix's 9 m², for a
//! heading q_g²·Δt (3·10⁻⁷ rad²) against (3°)² = 2.7·10⁻³ rad². Measured (the tests below): within
//! 2 cm of the in-order filter over 30 s of 3-m fixes fused 0.2 s late. What no method removes is
//! the latency itself: the output knows the fixes 0.2 s later than an on-time receiver would tell.
//!
//! A measurement within the latest IMU interval is fused at the current state exactly as before
//! (the offline evaluation feeds every fix and heading so), and so is every measurement when the
//! history is off (`max_delay_s: 0`).

use crate::frames::{ImuSample, Vec3};
use crate::nav::aiding::{fuse, MeasurementModel, Nominal};
use crate::nav::ekf::{perturbed, Cov, Ekf, UpdateOutcome, N};
use crate::nav::ins::NavState;
use nalgebra::SVector;
use std::collections::VecDeque;

/// The corrections the filter has applied, as the running sums Σ δx_i and Σ t_i·δx_i: what a past
/// epoch needs to know of the corrections since ([`History`]). Kept by [`Ekf`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Corrections {
    sum: SVector<f64, N>,
    t_sum: SVector<f64, N>,
}

impl Default for Corrections {
    fn default() -> Self {
        Self {
            sum: SVector::zeros(),
            t_sum: SVector::zeros(),
        }
    }
}

impl Corrections {
    /// The filter corrected its state by δx at time t (an update, or a deliberate reset).
    pub fn add(&mut self, t: f64, dx: &SVector<f64, N>) {
        self.sum += dx;
        self.t_sum += dx * t;
    }
}

/// One IMU epoch: the nominal state then and the correction sums at that moment.
#[derive(Debug, Clone, Copy)]
struct Entry {
    state: NavState,
    corrections: Corrections,
}

/// A measurement older than the history (or with no usable time).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error(
    "measurement at t={t} s is {lag_s} s older than the filter, beyond its {horizon_s}-s history"
)]
pub struct TooOld {
    pub t: f64,
    pub lag_s: f64,
    pub horizon_s: f64,
}

/// The filter's estimate of an earlier epoch, for one delayed measurement.
#[derive(Debug, Clone, Copy)]
pub struct Past {
    /// The nominal state at the measurement time, with every correction since carried back.
    pub state: NavState,
    /// now − measurement time, s.
    pub lag_s: f64,
    /// Φ(now, t_m)⁻¹ ≈ I − F·Δt: the current error state → the error state at t_m.
    back: Cov,
}

impl Past {
    /// Fuse a measurement of the past state: linearised at it, H mapped to the current error state.
    pub fn fuse<const M: usize>(
        &self,
        ekf: &mut Ekf,
        model: &impl MeasurementModel<M>,
    ) -> UpdateOutcome {
        // The past state, with the clone and the barometer bias as they are now (the bias drifts
        // by millimetres over the history).
        let x = Nominal {
            state: self.state,
            ..Nominal::of(ekf)
        };
        let Some(mut m) = model.linearise(&x) else {
            return UpdateOutcome::Invalid;
        };
        m.h *= self.back;
        ekf.update(&m)
    }

    /// The displacement of the current state from the past one, NED m: where a position measured
    /// then puts the vehicle now.
    pub fn moved_since(&self, ekf: &Ekf) -> Vec3 {
        crate::earth::local_delta_ned(&ekf.state().pos, &self.state.pos)
    }
}

/// Fuse at the current state (`past` None) or at a past one.
pub fn fuse_at<const M: usize>(
    ekf: &mut Ekf,
    past: Option<&Past>,
    model: &impl MeasurementModel<M>,
) -> UpdateOutcome {
    match past {
        None => fuse(ekf, model),
        Some(p) => p.fuse(ekf, model),
    }
}

/// The nominal state at IMU epochs over the last `horizon_s` (none when 0).
#[derive(Debug, Clone)]
pub struct History {
    horizon_s: f64,
    entries: VecDeque<Entry>,
    /// The latest specific force in NED (for F), m/s².
    f_n: Vec3,
}

impl History {
    pub fn new(horizon_s: f64) -> Self {
        Self {
            horizon_s,
            entries: VecDeque::new(),
            f_n: Vec3::zeros(),
        }
    }

    /// Forget everything (a new filter).
    pub fn clear(&mut self) {
        self.entries.clear();
    }

    /// Record the filter's state after it integrated `s` (or was started: `s` None).
    pub fn record(&mut self, ekf: &Ekf, s: Option<&ImuSample>) {
        if self.horizon_s <= 0.0 {
            return;
        }
        let state = *ekf.state();
        if let Some(s) = s {
            self.f_n = state.q * (s.f_b - state.b_a);
        }
        if self.entries.back().is_some_and(|e| e.state.t >= state.t) {
            self.entries.pop_back();
        }
        self.entries.push_back(Entry {
            state,
            corrections: *ekf.corrections(),
        });
        while self
            .entries
            .front()
            .is_some_and(|e| e.state.t < state.t - self.horizon_s)
        {
            self.entries.pop_front();
        }
    }

    /// Where a measurement of time `t` is fused: `None` at the current state (within the latest IMU
    /// interval, after it, or with the history off), a [`Past`] state within the history, or
    /// refused as older than it.
    pub fn at(&self, ekf: &Ekf, t: f64) -> Result<Option<Past>, TooOld> {
        let now = ekf.state().t;
        let too_old = TooOld {
            t,
            lag_s: now - t,
            horizon_s: self.horizon_s,
        };
        if !t.is_finite() {
            return Err(too_old);
        }
        let n = self.entries.len();
        // The start of the latest IMU interval: a measurement after it is fused as it always was.
        let latest = match n {
            0 => return Ok(None),
            1 => self.entries[0].state.t - 2e-9,
            _ => self.entries[n - 2].state.t,
        };
        if t > latest + 1e-9 {
            return Ok(None);
        }
        let i = self.entries.partition_point(|e| e.state.t <= t);
        if i == 0 {
            return Err(too_old);
        }
        let f = Ekf::system_matrix(ekf.state(), &self.f_n);
        let now_c = ekf.corrections();
        let corrected = |e: &Entry| {
            // Σ δx_i and Σ (t_i − t)·δx_i over the corrections since the entry.
            let d0 = now_c.sum - e.corrections.sum;
            let d1 = (now_c.t_sum - e.corrections.t_sum) - d0 * t;
            perturbed(&e.state, &(d0 - f * d1))
        };
        let a = corrected(&self.entries[i - 1]);
        let state = match self.entries.get(i) {
            Some(e) if e.state.t > a.t => {
                let b = corrected(e);
                let u = (t - a.t) / (b.t - a.t);
                let dp = crate::earth::local_delta_ned(&b.pos, &a.pos);
                NavState {
                    t,
                    pos: crate::earth::displace(&a.pos, &(dp * u)),
                    v_n: a.v_n + (b.v_n - a.v_n) * u,
                    q: a.q.slerp(&b.q, u),
                    ..a
                }
            }
            _ => NavState { t, ..a },
        };
        let lag_s = now - t;
        Ok(Some(Past {
            state,
            lag_s,
            back: Cov::identity() - f * lag_s,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::earth::{self, Geodetic};
    use crate::frames::{Euler, Quat};
    use crate::nav::aiding::gnss::Position;
    use crate::nav::ekf::{InitialSigma, ProcessNoise, IP, IV};
    use nalgebra::Matrix3;

    const RATE: f64 = 120.0;

    /// Level flight at 5 m/s towards 0.6 rad, sensed exactly (gravity and earth rate).
    fn start() -> (Ekf, NavState) {
        let st = NavState {
            t: 0.0,
            pos: Geodetic::from_degrees(32.77, 35.02, 100.0),
            v_n: Vec3::new(5.0 * 0.6f64.cos(), 5.0 * 0.6f64.sin(), 0.0),
            q: Euler {
                roll: 0.0,
                pitch: 0.0,
                yaw: 0.6,
            }
            .to_quat(),
            b_a: Vec3::zeros(),
            b_g: Vec3::zeros(),
        };
        // No process noise: the exact solution of a delayed measurement is then the in-order one.
        let noise = ProcessNoise {
            accel: Vec3::zeros(),
            gyro: Vec3::zeros(),
            accel_bias: Vec3::zeros(),
            gyro_bias: Vec3::zeros(),
        };
        let sigma = InitialSigma {
            pos: Vec3::repeat(2.0),
            vel: Vec3::repeat(1.0),
            att: Vec3::repeat(0.01),
            accel_bias: Vec3::repeat(0.05),
            gyro_bias: Vec3::repeat(1e-3),
        };
        (Ekf::new(st, &sigma, noise), st)
    }

    fn sample(st: &NavState, k: usize) -> ImuSample {
        let g = earth::gravity(st.pos.lat, st.pos.h);
        ImuSample {
            t: k as f64 / RATE,
            f_b: st.q.inverse() * Vec3::new(0.0, 0.0, -g),
            w_b: st.q.inverse() * earth::earth_rate_n(st.pos.lat),
        }
    }

    fn fix(st: &NavState, t: f64, offset: Vec3) -> Position {
        Position {
            z: earth::displace(&st.pos, &(st.v_n * t + offset)),
            r: Matrix3::identity(),
            gate: None,
        }
    }

    /// Fixes at 0.25 s (3 m off the track) and 0.4 s (1 m off): fused in time order by one filter,
    /// and by another at 0.5 s, the second first, the first 0.25 s late out of its history.
    fn run(delayed: bool) -> (Ekf, Ekf) {
        let (mut a, st) = start();
        let (mut b, _) = start();
        let mut h = History::new(0.5);
        h.record(&b, None);
        let (f1, f2) = (
            fix(&st, 0.25, Vec3::new(3.0, -2.0, 1.0)),
            fix(&st, 0.4, Vec3::new(1.0, 1.0, 0.0)),
        );
        for k in 0..=60 {
            let s = sample(&st, k);
            a.propagate(&s).unwrap();
            b.propagate(&s).unwrap();
            h.record(&b, Some(&s));
            match k {
                30 => assert!(matches!(fuse(&mut a, &f1), UpdateOutcome::Accepted { .. })),
                48 => {
                    fuse(&mut a, &f2);
                    fuse(&mut b, &f2);
                }
                _ => {}
            }
        }
        let past = h.at(&b, 0.25).unwrap().expect("0.25 s ago");
        assert!((past.lag_s - 0.25).abs() < 1e-9);
        let out = if delayed {
            past.fuse(&mut b, &f1)
        } else {
            fuse(&mut b, &f1)
        };
        assert!(matches!(out, UpdateOutcome::Accepted { .. }));
        (a, b)
    }

    #[test]
    fn a_late_fix_out_of_the_history_gives_the_in_order_solution() {
        let (a, b) = run(true);
        let dp = earth::local_delta_ned(&b.state().pos, &a.state().pos);
        let dv = b.state().v_n - a.state().v_n;
        // Second order in the lag: ½·0.25²·g·(attitude correction) and the like, millimetres.
        assert!(dp.norm() < 0.01 && dv.norm() < 0.01, "{dp:?} {dv:?}");
        let (pa, pb) = (a.covariance(), b.covariance());
        for (i, j) in [(IP, IP), (IP, IV), (IV, IV)] {
            let d = (pb.fixed_view::<3, 3>(i, j) - pa.fixed_view::<3, 3>(i, j))
                .abs()
                .max();
            assert!(d < 2e-3, "block ({i}, {j}): {d}");
        }
        // The same fix fused as if it were current (the old behaviour) is far off: 5 m/s × 0.25 s
        // of motion, weighted by the gain.
        let (a, c) = run(false);
        let dp = earth::local_delta_ned(&c.state().pos, &a.state().pos);
        assert!(dp.norm() > 0.3, "{dp:?}");
    }

    #[test]
    fn measurements_older_than_the_history_are_refused_and_recent_ones_are_current() {
        let (mut ekf, st) = start();
        let mut h = History::new(0.5);
        h.record(&ekf, None);
        for k in 0..=120 {
            let s = sample(&st, k);
            ekf.propagate(&s).unwrap();
            h.record(&ekf, Some(&s));
        }
        assert!(h.entries.len() <= 62, "bounded: {}", h.entries.len());
        let e = h.at(&ekf, 0.45).unwrap_err();
        assert!((e.lag_s - 0.55).abs() < 1e-9, "{e}");
        assert!(h.at(&ekf, f64::NAN).is_err());
        // Within the latest IMU interval, or ahead of the filter: the current state.
        assert!(h.at(&ekf, 1.0 - 0.5 / RATE).unwrap().is_none());
        assert!(h.at(&ekf, 1.2).unwrap().is_none());
        // Between two epochs: interpolated, on the track.
        let p = h.at(&ekf, 0.7 + 0.3 / RATE).unwrap().unwrap();
        let want = earth::displace(&st.pos, &(st.v_n * (0.7 + 0.3 / RATE)));
        assert!(earth::local_delta_ned(&p.state.pos, &want).norm() < 1e-3);
        // Off: everything current, as before.
        assert!(History::new(0.0).at(&ekf, 0.1).unwrap().is_none());
    }

    /// 30 s of noisy fixes (3 m, 5 Hz) with the estimator's own noise model and a biased IMU, each
    /// fused 0.2 s late: the result is the in-order filter's (each fix fused at its time, then
    /// propagated to the same moment) to within centimetres, where the fixes' noise is metres.
    #[test]
    fn a_stream_of_late_fixes_keeps_to_the_in_order_solution() {
        let est = crate::nav::config::EstimatorConfig::default();
        let (_, st) = start();
        let mut a = Ekf::new(st, &est.initial_sigma(), est.imu.process_noise());
        let mut b = a.clone();
        let mut h = History::new(0.5);
        h.record(&b, None);
        // A fixed pseudo-random sequence in [−3√3, 3√3) m: σ = 3 m.
        let mut seed = 1u64;
        let mut noise = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 6.0 * 3f64.sqrt()
        };
        let r = Matrix3::from_diagonal(&Vec3::new(9.0, 9.0, 25.0));
        let mut late: Option<(Position, Ekf)> = None;
        let (mut worst, mut sse, mut n) = (0.0f64, 0.0, 0);
        for k in 0..=30 * 120 {
            let mut s = sample(&st, k);
            s.f_b += Vec3::new(0.05, -0.03, 0.0);
            s.w_b.z += 0.002;
            a.propagate(&s).unwrap();
            b.propagate(&s).unwrap();
            h.record(&b, Some(&s));
            if let Some((_, snap)) = late.as_mut() {
                snap.propagate(&s).unwrap();
            }
            if k % 24 != 0 || k == 0 {
                continue;
            }
            let t = s.t;
            if let Some((m, snap)) = late.take() {
                let past = h.at(&b, t - 0.2).unwrap().expect("0.2 s ago");
                assert!(matches!(
                    past.fuse(&mut b, &m),
                    UpdateOutcome::Accepted { .. }
                ));
                let d = earth::local_delta_ned(&b.state().pos, &snap.state().pos);
                worst = worst.max(d.norm());
                let truth = earth::displace(&st.pos, &(st.v_n * t));
                sse += earth::local_delta_ned(&snap.state().pos, &truth).norm_squared();
                n += 1;
            }
            let truth = earth::displace(&st.pos, &(st.v_n * t));
            let z = earth::displace(&truth, &Vec3::new(noise(), noise(), noise()));
            let m = Position { z, r, gate: None };
            fuse(&mut a, &m);
            late = Some((m, a.clone()));
        }
        let rmse = (sse / n as f64).sqrt();
        assert!(
            worst < 0.05 && rmse > 1.0,
            "worst {worst:.3} m, RMSE {rmse:.2} m"
        );
    }

    /// Hovering while yawing at 30°/s, a heading measured 0.1 s before it is fused: at its own
    /// time it agrees with the (exact) filter; taken as current it is 3° behind and drags the yaw.
    #[test]
    fn a_late_heading_in_a_turn_is_compared_with_the_yaw_of_its_time() {
        use crate::nav::aiding::heading::Heading;
        let rate = 30f64.to_radians();
        let est = crate::nav::config::EstimatorConfig::default();
        let (_, mut st) = start();
        st.v_n = Vec3::zeros();
        st.q = Quat::identity();
        let mut ekf = Ekf::new(st, &est.initial_sigma(), est.imu.process_noise());
        let mut h = History::new(0.5);
        h.record(&ekf, None);
        let g = earth::gravity(st.pos.lat, st.pos.h);
        let yaw = |t: f64| rate * t;
        for k in 0..=120 {
            let t = k as f64 / RATE;
            let q = Euler {
                roll: 0.0,
                pitch: 0.0,
                yaw: yaw(t),
            }
            .to_quat();
            let s = ImuSample {
                t,
                f_b: q.inverse() * Vec3::new(0.0, 0.0, -g),
                w_b: Vec3::new(0.0, 0.0, rate) + q.inverse() * earth::earth_rate_n(st.pos.lat),
            };
            ekf.propagate(&s).unwrap();
            h.record(&ekf, Some(&s));
        }
        let m = Heading {
            psi: yaw(0.9),
            sigma: 3f64.to_radians(),
            gate: None,
        };
        let yaw_after = |past: Option<&Past>| {
            let mut e = ekf.clone();
            assert!(matches!(
                fuse_at(&mut e, past, &m),
                UpdateOutcome::Accepted { .. }
            ));
            Euler::from_quat(&e.state().q).yaw - yaw(1.0)
        };
        let past = h.at(&ekf, 0.9).unwrap().expect("0.1 s ago");
        let (at_its_time, as_current) = (yaw_after(Some(&past)), yaw_after(None));
        assert!(at_its_time.abs() < 0.1f64.to_radians(), "{at_its_time}");
        assert!(as_current < -1f64.to_radians(), "{as_current}");
    }
}
