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
    /// The relation's offset f_xy + k·v_xy not explained by the accelerometer bias state
    /// ([`DragOffset`]), vehicle frame, m/s²: its prior (an airframe's measured value), ...
    pub offset_m_s2: [f64; 2],
    /// ... the prior's 1-σ per axis, m/s² ...
    pub offset_sigma_m_s2: f64,
    /// ... learnt while GNSS aids (false: the prior stands) ...
    pub learn_offset: bool,
    /// ... over about this much of the latest aided flight, s (wind and trim change) ...
    pub offset_memory_s: f64,
    /// ... and in an outage its remaining error counted as constant over this long, s: each
    /// update's variance gains rate·this·σ_offset², so that the updates of that span together
    /// know the velocity no better than σ_offset/k (a constant error does not average out).
    pub offset_correlation_s: f64,
    /// The offset changes with the air and the airframe's trim (a wind shift, a turn in a
    /// steady wind: k·w resolved in the body turns with it): the mean residual of about this
    /// much of the latest aided flight, s, is checked against the long-memory offset, and where
    /// they differ beyond what the residuals' own scatter allows (4 σ) the offset is learnt
    /// afresh ([`DragOffset`]); the residuals' scatter about that mean inflates the variances
    /// where it exceeds the configured 1-σ. 0: neither.
    pub offset_check_s: f64,
    /// Fused only where the network gives no confident update (as `use: network-weak`
    /// decides), whichever `use:` the constraints have: where the network is confident the
    /// relation adds its offset's error for little information (after S7's 10 s of GNSS the
    /// offset is known to ~0.1 m/s², a velocity floor of 0.4 m/s).
    pub network_weak_only: bool,
}

impl Default for DragConfig {
    /// Fitted on the quadrotor's training sessions (12.23, 12.25, 12.49, 13.52; `cargo run
    /// --example fit_drag`): k = 0.243 1/s on 0.1-s means (0.235 forward, 0.245 sideways, the
    /// same to 0.001 on each of the four DOTs), residual 1-σ 0.66 m/s², R² 0.29; on 1-s means
    /// k = 0.251, residual 0.23 m/s² (R² 0.75), close to white. 1-σ 1.0 m/s² at 10 Hz: 1.5× the
    /// residual, for another airframe's k (±30 % at 3 m/s is 0.2 m/s² on a 1-s mean) and wind.
    ///
    /// The offset: on the same sessions f_xy + k·v_xy has a mean of (−1.5…−1.9, +0.5…+0.6)
    /// m/s² per DOT (the IMUs sit ~10° nose-down and ~3.5° rolled against the rotors' thrust
    /// axis, g·sin 10° = 1.7 m/s²), 0.18–0.23 m/s² from path to path (`FIT_DRAG_PER_PATH=1`).
    /// Unmodelled, the filter read 1.7 m/s² as 7 m/s of velocity. The prior's 1-σ 2.0 m/s²
    /// covers it (an airframe nobody measured); 60 s of memory; its error counted constant for
    /// 60 s, longer than the quadrotor's outages (16–45 s): S7 on the validation session 13.52
    /// (H 22-26, 2 draws), INS + network + constraints 17.8 m, NEES 4.07 without the offset;
    /// 6.20 m, 1.04 with it at 30 s; 5.80 m, 1.00 at 60 s (INS + network 5.27 m, 0.96).
    /// Only where the network is weak: 5.69 -> 5.24 m there, and on the training sessions
    /// 12.25/12.49 (H 3, 5-10) 17.4 -> 16.4 m (INS + network 37.1 m).
    fn default() -> Self {
        Self {
            enabled: true,
            k_per_s: 0.25,
            quadratic_per_m: 0.0,
            sigma_m_s2: 1.0,
            offset_m_s2: [0.0; 2],
            offset_sigma_m_s2: 2.0,
            learn_offset: true,
            offset_memory_s: 60.0,
            offset_correlation_s: 60.0,
            offset_check_s: 5.0,
            network_weak_only: true,
        }
    }
}

impl Validate for DragConfig {
    fn check(&self, p: &mut Problems) {
        p.positive("k_per_s", self.k_per_s);
        p.non_negative("quadratic_per_m", self.quadratic_per_m);
        p.positive("sigma_m_s2", self.sigma_m_s2);
        for (i, c) in self.offset_m_s2.iter().enumerate() {
            p.check(&format!("offset_m_s2[{i}]"), c.is_finite(), || {
                format!("must be finite (got {c})")
            });
        }
        p.positive("offset_sigma_m_s2", self.offset_sigma_m_s2);
        p.positive("offset_memory_s", self.offset_memory_s);
        p.non_negative("offset_correlation_s", self.offset_correlation_s);
        p.non_negative("offset_check_s", self.offset_check_s);
    }
}

/// The drag relation's offset, learnt while GNSS aids: the mean of the residual
/// f_xy − (−k·v_xy + b_a,xy) with the filter's (then GNSS-held) velocity and bias, each
/// weighed by its variance (the relation's [`DragConfig::sigma_m_s2`]² and the filter's
/// uncertainty of the prediction), combined with the configured prior by precision and
/// forgotten over [`DragConfig::offset_memory_s`]. Multirotor IMUs are seldom square to the
/// thrust axis: a tilt δ puts g·δ into the horizontal specific force, which the relation's
/// accelerometer-bias term cannot carry (the INS would apply it to every sample). Outside the
/// EKF (it is a constant of the airframe and the weather, not of the INS), its uncertainty
/// enters each update's variance ([`DragOffset::update_variance`]). A residual more than 4 σ
/// from the estimate (a manoeuvre, a velocity not yet converged) is refused.
///
/// The offset is piecewise constant, not constant: it holds k·w, the wind resolved in the
/// body, which a wind shift or a turn changes at once (the quadrotor's Vertical paths of one
/// session, IMU 1, k 0.25: a lateral offset from −0.44 to +1.15 m/s² as the heading differs by
/// up to 65°). A 60-s mean read 5 s after such a change is still the old regime's, and its
/// variance (σ²/n of a constant) claims it to ±0.1 m/s²: the soak's outage on Vertical/path_16,
/// flown after path_15, ended 38.5 m off with this. So a mean over the last
/// [`DragConfig::offset_check_s`] is kept beside it; where the two differ beyond 4 σ of their
/// difference, with σ from the residuals' own scatter (which the configured 1-σ may overstate;
/// 0.1 m/s² at the least),
/// the offset is learnt afresh from the prior (a change-point test, Basseville & Nikiforov
/// 1993 §2.2). A scatter above the configured 1-σ inflates the variances (never deflates them).
/// In the 1-h soak (shipped constraints) it fired 97 times: 60 in the 3-s synthetic joins
/// between paths (a manoeuvre with no rotor drag), the rest within paths (37, 23 of them
/// Vertical); the soak's worst error within 10 s after an outage went 40.8 -> 8.9 m.
/// A change younger than the check can see still leaves the long mean on the old regime, so
/// the recent mean's difference from it joins the offset's variance ([`Self::estimate`]): with
/// S7's sensors the soak's Vertical/path_16 (5 s of GNSS after path_15 and a 3-s join) began
/// its outage with (−1.04, +0.15) ± 0.12 m/s² held against about (−1.5, +0.8) flown, and
/// ended it 48.9 m off; with the difference in the variance, 2.2 m.
#[derive(Debug, Clone, Copy)]
pub struct DragOffset {
    cfg: DragConfig,
    /// Forgetting-weighted sums of the residuals over their variance and of 1/variance.
    sum: Vector2<f64>,
    precision: f64,
    /// The same over the last [`DragConfig::offset_check_s`]: the present regime's offset.
    recent_sum: Vector2<f64>,
    recent_precision: f64,
    /// Forgetting-weighted sum of the residuals' squared deviation from the recent offset per
    /// axis, in units of its variance, and the weight: the scatter against the configured one.
    scatter: f64,
    scatter_weight: f64,
    last_t: Option<f64>,
    /// When the present regime's learning began (the first sample, or the last change).
    regime_t: Option<f64>,
    /// The recent mean's latest difference from the long one, squared (per-axis max): how far
    /// the long mean may lag a change the test cannot yet tell from noise, (m/s²)².
    lag2: f64,
    changes: u64,
}

/// The change test's threshold, σ of the difference between the recent and the long offset.
const CHANGE_SIGMAS: f64 = 4.0;
/// The scatter's prior weight, samples at the configured 1-σ.
const SCATTER_PRIOR: f64 = 10.0;
/// The change test takes the residuals to scatter by at least this much per update, m/s²
/// (the bundled quadrotor's: 0.5-1.3; a vibration-free simulator's IMU: next to nothing,
/// where the test would divide by nothing).
const CHANGE_MIN_SCATTER_M_S2: f64 = 0.1;

impl DragOffset {
    pub fn new(cfg: DragConfig) -> Self {
        Self {
            cfg,
            sum: Vector2::zeros(),
            precision: 0.0,
            recent_sum: Vector2::zeros(),
            recent_precision: 0.0,
            scatter: SCATTER_PRIOR,
            scatter_weight: SCATTER_PRIOR,
            last_t: None,
            regime_t: None,
            lag2: 0.0,
            changes: 0,
        }
    }

    /// How often the offset was found to have changed and learnt anew.
    pub fn changes(&self) -> u64 {
        self.changes
    }

    /// The residuals' scatter about the recent offset over what the configured 1-σ (and the
    /// state's share) says: 1 where they agree.
    pub fn scatter_ratio(&self) -> f64 {
        self.scatter / self.scatter_weight
    }

    /// One aided interval's residual at time `t`, whose prediction the filter's own
    /// uncertainty (its velocity, attitude and bias: H P Hᵀ) makes uncertain by `state_var`
    /// (m/s²)² on top of the relation's: whether it was learnt (false: refused as an outlier or
    /// not finite; None: learning is off). A filter still converging weighs little.
    pub fn learn(&mut self, t: f64, residual: Vector2<f64>, state_var: f64) -> Option<bool> {
        if !self.cfg.learn_offset {
            return None;
        }
        let (c, var) = self.estimate();
        let var_r = self.cfg.sigma_m_s2.powi(2) + state_var.max(0.0);
        let lim = 4.0 * (var_r + var).sqrt();
        if !residual.iter().all(|r| r.is_finite())
            || !var_r.is_finite()
            || (residual - c).amax() > lim
        {
            return Some(false);
        }
        let dt = self.last_t.map_or(0.0, |t0| (t - t0).max(0.0));
        let keep = (-dt / self.cfg.offset_memory_s).exp();
        let check = self.cfg.offset_check_s > 0.0;
        let keep_recent = if check {
            (-dt / self.cfg.offset_check_s).exp()
        } else {
            0.0
        };
        if check && self.recent_precision > 0.0 {
            // The sample's deviation from the recent offset, whose variance it shares.
            let dev = residual - self.recent_sum / self.recent_precision;
            let z2 = 0.5 * dev.norm_squared() / (var_r + 1.0 / self.recent_precision);
            self.scatter = self.scatter * keep + z2;
            self.scatter_weight = self.scatter_weight * keep + 1.0;
        }
        self.sum = self.sum * keep + residual / var_r;
        self.precision = self.precision * keep + 1.0 / var_r;
        self.recent_sum = self.recent_sum * keep_recent + residual / var_r;
        self.recent_precision = self.recent_precision * keep_recent + 1.0 / var_r;
        self.last_t = Some(t);
        let since = *self.regime_t.get_or_insert(t);
        if check && t - since >= self.cfg.offset_check_s {
            let (c, var_long) = self.estimate_white();
            let var_recent = 1.0 / self.recent_precision;
            // The recent mean is part of the long one: their difference has the variance of
            // the part the long one has besides, at the scatter the residuals show.
            let floor = (CHANGE_MIN_SCATTER_M_S2 / self.cfg.sigma_m_s2).powi(2);
            let ratio = self.scatter_ratio().max(floor);
            let var_d = ratio * (var_recent - var_long).max(0.0);
            let d = self.recent_sum / self.recent_precision - c;
            self.lag2 = d.amax().powi(2);
            if d.amax() > CHANGE_SIGMAS * var_d.sqrt() {
                // The recent mean still holds the old regime's last seconds: start afresh.
                self.sum = Vector2::zeros();
                self.precision = 0.0;
                self.recent_sum = Vector2::zeros();
                self.recent_precision = 0.0;
                self.regime_t = Some(t);
                self.lag2 = 0.0;
                self.changes += 1;
            }
        }
        Some(true)
    }

    /// [`Self::estimate`] with the variance of white residuals at the configured 1-σ.
    fn estimate_white(&self) -> (Vector2<f64>, f64) {
        let p0 = self.cfg.offset_sigma_m_s2.powi(-2);
        let c0 = Vector2::from(self.cfg.offset_m_s2);
        let c = (c0 * p0 + self.sum) / (p0 + self.precision);
        (c, 1.0 / (p0 + self.precision))
    }

    /// The offset and its variance per axis, m/s² and (m/s²)²: the variance grown by the
    /// residuals' scatter where it exceeds the configured 1-σ, and by the recent mean's squared
    /// difference from it. A change less than 4 σ of that difference, or one a few seconds old
    /// (an outage soon after a turn or a new path), leaves the long mean on the old regime
    /// while σ²/n claims it to ±0.1 m/s²; the difference is the evidence of that lag (in a
    /// steady regime it is the noise of the recent mean, a small inflation, never a deflation).
    pub fn estimate(&self) -> (Vector2<f64>, f64) {
        let (c, var) = self.estimate_white();
        (c, var * self.scatter_ratio().max(1.0) + self.lag2)
    }

    /// Each update's variance at `rate_hz`: the white part (grown as [`Self::estimate`]'s)
    /// plus the offset's error, which stays for [`DragConfig::offset_correlation_s`], spread
    /// over that span's updates.
    pub fn update_variance(&self, rate_hz: f64) -> f64 {
        let (_, var) = self.estimate();
        self.cfg.sigma_m_s2.powi(2) * self.scatter_ratio().max(1.0)
            + rate_hz * self.cfg.offset_correlation_s * var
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
    /// The relation's offset ([`DragOffset`]), vehicle frame, m/s².
    pub offset: Vector2<f64>,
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
        Some(Vector2::new(f.x + b.x, f.y + b.y) + self.offset)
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
            offset: Vector2::zeros(),
            sigma: 0.2,
            gate: None,
        };
        assert!(matches!(fuse(&mut ekf, &m), UpdateOutcome::Accepted { .. }));
        let v = ekf.state().v_n;
        // Prior σ_v = 3, measurement σ_v = 0.2/0.4 = 0.5: the estimate moves 9/9.25 of the way.
        assert!((v.x - 4.0 * 9.0 / 9.25).abs() < 0.02, "{v}");
        assert!(v.y.abs() < 1e-9 && v.z.abs() < 1e-9, "{v}");
    }

    /// A constant offset is learnt to the precision of its samples (σ²/n against the prior),
    /// forgotten over the memory, refuses a sample 4 σ away, and leaves the prior where
    /// learning is off; the update variance counts the remaining error for the whole span.
    #[test]
    fn the_drag_offset_is_learnt_with_the_variance_of_a_mean() {
        // The mean alone (the change check and the scatter: below).
        let cfg = DragConfig {
            sigma_m_s2: 0.5,
            offset_sigma_m_s2: 2.0,
            offset_memory_s: 1e9,
            offset_check_s: 0.0,
            ..Default::default()
        };
        let truth = Vector2::new(-1.7, 0.6);
        let mut o = DragOffset::new(cfg);
        assert_eq!(o.estimate(), (Vector2::zeros(), 4.0));
        // ±σ alternately: the mean is the truth.
        for i in 0..100 {
            let e = if i % 2 == 0 { 0.5 } else { -0.5 };
            assert_eq!(
                o.learn(0.1 * i as f64, truth + Vector2::repeat(e), 0.0),
                Some(true)
            );
        }
        let (c, var) = o.estimate();
        let p = 1.0 / 4.0 + 100.0 / 0.25;
        // (The memory of 1e9 s forgets 1e-10 per step.)
        assert!((var * p - 1.0).abs() < 1e-6, "{var}");
        assert!((c - truth * (400.0 / p)).norm() < 1e-6, "{c}");
        // 60 s at 10 Hz of that variance on top of the white 0.25.
        let u = o.update_variance(10.0);
        assert!((u - (0.25 + 600.0 / p)).abs() < 1e-6, "{u}");
        assert_eq!(
            o.learn(10.0, truth + Vector2::new(2.5, 0.0), 0.0),
            Some(false)
        );
        assert_eq!(o.learn(10.0, Vector2::new(f64::NAN, 0.0), 0.0), Some(false));
        assert_eq!(o.estimate().1, var);
        // A sample the filter's state makes 4x as uncertain (0.75 on top of 0.25) weighs 1/4.
        let before = o.estimate().0;
        let far = truth + Vector2::new(1.5, 0.0);
        assert_eq!(o.learn(10.0, far, 0.75), Some(true));
        let expect = (before * p + far) / (p + 1.0);
        assert!(
            (o.estimate().0 - expect).norm() < 1e-6,
            "{}",
            o.estimate().0
        );
        // With a 1-s memory, 10 s later the old samples weigh e^-10: the new value takes over.
        let mut o = DragOffset::new(DragConfig {
            offset_memory_s: 1.0,
            ..cfg
        });
        for i in 0..50 {
            o.learn(0.1 * i as f64, truth, 0.0);
        }
        for i in 0..50 {
            o.learn(15.0 + 0.1 * i as f64, Vector2::zeros(), 0.0);
        }
        assert!(o.estimate().0.norm() < 0.01, "{}", o.estimate().0);
        let mut off = DragOffset::new(DragConfig {
            learn_offset: false,
            offset_m_s2: [0.3, -0.2],
            ..cfg
        });
        assert_eq!(off.learn(0.0, truth, 0.0), None);
        assert_eq!(off.estimate(), (Vector2::new(0.3, -0.2), 4.0));
    }

    /// Residuals scattered by ±`s` per axis (a deterministic pattern), the offset `c1` for 60 s
    /// and then `c2`, at 10 Hz, learnt up to `until` s.
    fn regimes(
        cfg: DragConfig,
        s: f64,
        c1: Vector2<f64>,
        c2: Vector2<f64>,
        until: f64,
    ) -> DragOffset {
        let mut o = DragOffset::new(cfg);
        for i in 0..(until * 10.0) as usize {
            let t = 0.1 * i as f64;
            let c = if t < 60.0 { c1 } else { c2 };
            let e = Vector2::new(
                if i % 2 == 0 { s } else { -s },
                if i % 4 < 2 { s } else { -s },
            );
            assert_eq!(o.learn(t, c + e, 0.0), Some(true), "{t}");
        }
        o
    }

    /// The relation at 1-σ 0.5 m/s² and the offset before and after a wind shift.
    fn wind_shift() -> (DragConfig, Vector2<f64>, Vector2<f64>) {
        let cfg = DragConfig {
            sigma_m_s2: 0.5,
            ..Default::default()
        };
        (cfg, Vector2::new(-1.5, 0.2), Vector2::new(-1.5, 1.0))
    }

    /// A wind shift 5 s before an outage: the offset (k·w in the body) steps by 0.8 m/s² across
    /// (3.2 m/s of wind at k 0.25). The 60-s mean alone still reads the old wind 0.74 m/s² off
    /// and claims it to ±0.02 m/s²; the check finds the change within 3 s and learns the new
    /// regime afresh, and its variance covers what is left. A steady offset is never taken for a
    /// change, and residuals that scatter wider than the configured 1-σ inflate the variances.
    #[test]
    fn a_changed_drag_offset_is_learnt_afresh_with_the_variance_of_the_new_regime() {
        let (cfg, c1, c2) = wind_shift();
        let o = regimes(cfg, 0.5, c1, c2, 65.0);
        let (c, var) = o.estimate();
        assert_eq!(o.changes(), 1);
        assert!((c - c2).amax() < 3.0 * var.sqrt(), "{c} ± {}", var.sqrt());
        assert!((c - c2).amax() < 0.05, "{c}");
        let off = regimes(
            DragConfig {
                offset_check_s: 0.0,
                ..cfg
            },
            0.5,
            c1,
            c2,
            65.0,
        );
        let (c, var) = off.estimate();
        assert_eq!(off.changes(), 0);
        assert!((c - c2).amax() > 10.0 * var.sqrt(), "{c} ± {}", var.sqrt());
        let steady = regimes(cfg, 0.5, c1, c1, 120.0);
        assert_eq!(steady.changes(), 0);
        assert!((steady.estimate().0 - c1).amax() < 0.01);
        let r = steady.scatter_ratio();
        assert!((0.9..=1.05).contains(&r), "{r}");
        // Twice the configured 1-σ: 4x the variances (the scatter's prior nearly forgotten).
        let wide = regimes(cfg, 1.0, c1, c1, 120.0);
        let r = wide.scatter_ratio();
        assert!((3.5..=4.0).contains(&r), "{r}");
        // The same samples' variance of a mean, which steady's ratio (≈ 1) grew by its own
        // (beside the recent mean's lag, next to nothing where nothing changed).
        let v = steady.estimate().1 / steady.scatter_ratio().max(1.0);
        let w = wide.estimate().1;
        assert!((w / (v * r) - 1.0).abs() < 0.05, "{w} {v}");
        let u = wide.update_variance(10.0);
        assert!((u - (0.25 * r + 600.0 * w)).abs() < 1e-9, "{u}");
    }

    /// An outage 2.5 s after the wind shift, before the check can tell it from noise: the
    /// 60-s mean is still 0.7 m/s² off the new offset; the recent mean's difference from it
    /// grows the variance to cover that (without it: ±0.03 m/s² claimed, the soak's
    /// Vertical/path_16 under S7, 5 s of GNSS after a 3-s join).
    #[test]
    fn a_drag_offset_change_too_young_to_test_widens_its_variance() {
        let (cfg, c1, c2) = wind_shift();
        let o = regimes(cfg, 0.5, c1, c2, 62.5);
        let (c, var) = o.estimate();
        assert_eq!(o.changes(), 0);
        assert!((c - c2).amax() > 0.6, "{c}");
        assert!((c - c2).amax() < 3.0 * var.sqrt(), "{c} ± {}", var.sqrt());
        // Where nothing changed the widening is next to nothing.
        let steady = regimes(cfg, 0.5, c1, c1, 64.0);
        let (_, var) = steady.estimate();
        assert!(var.sqrt() < 0.03, "{}", var.sqrt());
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
            offset: Vector2::zeros(),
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
