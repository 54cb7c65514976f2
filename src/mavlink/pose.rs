//! What the daemon tells the autopilot: the content of VISION_POSITION_ESTIMATE (or ODOMETRY) built
//! from the filter, with the rules of `shared/AUTOPILOTS.md`:
//!
//! * position in NED metres from the autopilot's EKF origin, attitude as roll/pitch/yaw;
//! * covariance as MAVLink lays it out: the upper triangle of the 6×6 pose covariance (x, y, z,
//!   roll, pitch, yaw) row by row, so the variances sit at 0, 6, 11, 15, 18, 20 — both autopilots
//!   read those; never NaN (ArduPilot raises an internal error on NaN angle terms), never zero;
//! * `reset_counter` changes only when the filter deliberately re-anchors its position, never on a
//!   tracking loss;
//! * nothing is sent while the horizontal uncertainty exceeds a bound: a drifting estimate with a
//!   small covariance is worse for the autopilot than no estimate.

use crate::config::{Problems, Validate};
use crate::earth::Origin;
use crate::frames::{Euler, Quat, Vec3};
use crate::nav::navigator::PoseView;
use nalgebra::{Matrix3, SMatrix};

/// Output settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutputConfig {
    /// Smallest 1-σ reported per position axis, m (a filter this sure of itself is not believed).
    pub min_position_sigma_m: f64,
    /// Smallest 1-σ reported per angle, rad.
    pub min_angle_sigma_rad: f64,
    /// Stop sending while the horizontal 1-σ (√(σ_N² + σ_E²)) exceeds this, m.
    pub max_horizontal_sigma_m: f64,
    /// Poses per second of IMU time (ArduPilot needs ≥ 4 Hz, PX4 30–50 Hz).
    pub rate_hz: f64,
    /// Send VISION_POSITION_ESTIMATE.
    pub vision_position_estimate: bool,
    /// Send ODOMETRY (frame LOCAL_FRD, child BODY_FRD, with body velocity) as well.
    pub odometry: bool,
}

impl Default for OutputConfig {
    fn default() -> Self {
        Self {
            min_position_sigma_m: 0.1,
            min_angle_sigma_rad: 0.01,
            max_horizontal_sigma_m: 50.0,
            rate_hz: 30.0,
            vision_position_estimate: true,
            odometry: false,
        }
    }
}

impl Validate for OutputConfig {
    fn check(&self, p: &mut Problems) {
        p.positive("rate_hz", self.rate_hz);
        p.positive("min_position_sigma_m", self.min_position_sigma_m);
        p.positive("min_angle_sigma_rad", self.min_angle_sigma_rad);
        p.positive("max_horizontal_sigma_m", self.max_horizontal_sigma_m);
        p.check(
            "vision_position_estimate",
            self.vision_position_estimate || self.odometry,
            || "and odometry are both disabled: nothing would be sent".into(),
        );
    }
}

/// One pose for the autopilot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseEstimate {
    /// NED metres from the autopilot's EKF origin.
    pub position: Vec3,
    pub attitude: Euler,
    /// Upper triangle of the 6×6 covariance of (x, y, z, roll, pitch, yaw), row-major.
    pub covariance: [f32; 21],
    pub reset_counter: u8,
}

/// Why nothing was sent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Withheld {
    /// The filter's state or covariance is not finite (or its pose covariance not positive
    /// definite).
    NotFinite,
    /// The horizontal 1-σ exceeds the configured bound.
    TooUncertain { horizontal_sigma_m: f64 },
}

/// Index of element (i, j), i ≤ j, of a 6×6 upper triangle stored row-major.
pub const fn triangle_index(i: usize, j: usize) -> usize {
    i * 6 - i * (i.saturating_sub(1)) / 2 + (j - i)
}

/// Builds the output and keeps the reset counter.
#[derive(Debug, Clone, Default)]
pub struct OutputBuilder {
    cfg: OutputConfig,
    seen_resets: u64,
    reset_counter: u8,
    pub withheld: u64,
}

impl OutputBuilder {
    pub fn new(cfg: OutputConfig) -> Self {
        Self {
            cfg,
            ..Default::default()
        }
    }

    /// The frame the poses are expressed in moved (the autopilot's EKF origin changed): a
    /// deliberate re-anchoring the autopilot must be told of.
    pub fn frame_changed(&mut self) {
        self.reset_counter = self.reset_counter.wrapping_add(1);
    }

    /// The pose to send now, or why not.
    pub fn build(&mut self, view: &PoseView, origin: &Origin) -> Result<PoseEstimate, Withheld> {
        let r = self.pose(view, origin);
        if r.is_err() {
            self.withheld += 1;
        }
        r
    }

    fn pose(&mut self, view: &PoseView, origin: &Origin) -> Result<PoseEstimate, Withheld> {
        let st = &view.state;
        // A deliberate re-anchoring since the last output: tell the autopilot it is one.
        if view.position_resets != self.seen_resets {
            self.seen_resets = view.position_resets;
            self.reset_counter = self.reset_counter.wrapping_add(1);
        }
        let position = origin.to_ned(&st.pos);
        let attitude = Euler::from_quat(&st.q);
        if !(position.iter().all(|x| x.is_finite()) && view.covariance_finite) {
            return Err(Withheld::NotFinite);
        }
        let h = view.horizontal_sigma_m();
        if h > self.cfg.max_horizontal_sigma_m {
            return Err(Withheld::TooUncertain {
                horizontal_sigma_m: h,
            });
        }
        // Pose covariance: position block as is; angles through the Jacobian of the Euler angles
        // with respect to the filter's attitude error ε (evaluated numerically, exact to O(h²)).
        let j = euler_jacobian(&st.q);
        let mut full = SMatrix::<f64, 6, 6>::zeros();
        let (ppp, ppe, pee) = (view.p_pos, view.p_pos_att, view.p_att);
        full.fixed_view_mut::<3, 3>(0, 0).copy_from(&ppp);
        full.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(ppe * j.transpose()));
        full.fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&(j * ppe.transpose()));
        full.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&(j * pee * j.transpose()));
        for i in 0..6 {
            let floor = if i < 3 {
                self.cfg.min_position_sigma_m
            } else {
                self.cfg.min_angle_sigma_rad
            };
            full[(i, i)] = full[(i, i)].max(floor * floor);
        }
        // A covariance that round-off has made indefinite (after a huge widening, say) would go
        // out with the floors' false certainty: the filter has failed (found by fuzzing).
        if full.cholesky().is_none() {
            return Err(Withheld::NotFinite);
        }
        let mut covariance = [0f32; 21];
        for i in 0..6 {
            for k in i..6 {
                covariance[triangle_index(i, k)] = full[(i, k)] as f32;
            }
        }
        if covariance.iter().any(|x| !x.is_finite()) {
            return Err(Withheld::NotFinite);
        }
        Ok(PoseEstimate {
            position,
            attitude,
            covariance,
            reset_counter: self.reset_counter,
        })
    }
}

/// ∂(roll, pitch, yaw)/∂ε at attitude q, with C(true) = Exp(ε) C(q).
fn euler_jacobian(q: &Quat) -> Matrix3<f64> {
    let h = 1e-6;
    let mut j = Matrix3::zeros();
    for k in 0..3 {
        let mut d = Vec3::zeros();
        d[k] = h;
        let ep = Euler::from_quat(&(Quat::from_scaled_axis(d) * q));
        let em = Euler::from_quat(&(Quat::from_scaled_axis(-d) * q));
        let diff = |a: f64, b: f64| crate::frames::wrap_pi(a - b) / (2.0 * h);
        j[(0, k)] = diff(ep.roll, em.roll);
        j[(1, k)] = diff(ep.pitch, em.pitch);
        j[(2, k)] = diff(ep.yaw, em.yaw);
    }
    j
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frames::ImuSample;
    use crate::nav::aiding::fuse;
    use crate::nav::aiding::gnss::{GnssAiding, GnssFix, Position};
    use crate::nav::ekf::{Ekf, InitialSigma};
    use crate::nav::ins::NavState;

    fn ekf(yaw: f64) -> (Ekf, Origin) {
        let origin = Origin::protocol_default();
        let st = NavState {
            t: 0.0,
            pos: origin.to_geodetic(&Vec3::new(10.0, -5.0, -2.0)),
            v_n: Vec3::zeros(),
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
            pos: Vec3::new(1.0, 2.0, 3.0),
            vel: Vec3::repeat(0.1),
            att: Vec3::new(0.01, 0.02, 0.05),
            accel_bias: Vec3::repeat(0.1),
            gyro_bias: Vec3::repeat(0.01),
        };
        (
            Ekf::new(
                st,
                &sig,
                crate::nav::config::ImuSpec::default().process_noise(),
            ),
            origin,
        )
    }

    #[test]
    fn triangle_layout_matches_mavlink() {
        // The variances both autopilots read: 0, 6, 11, 15, 18, 20 (AUTOPILOTS.md).
        let diag: Vec<usize> = (0..6).map(|i| triangle_index(i, i)).collect();
        assert_eq!(diag, [0, 6, 11, 15, 18, 20]);
        assert_eq!(triangle_index(0, 5), 5);
        assert_eq!(triangle_index(1, 2), 7);
        assert_eq!(triangle_index(4, 5), 19);
    }

    #[test]
    fn covariance_comes_from_the_filter() {
        let (e, o) = ekf(0.0);
        let pose = OutputBuilder::new(OutputConfig::default())
            .build(&PoseView::of(&e), &o)
            .unwrap();
        assert!((pose.position - Vec3::new(10.0, -5.0, -2.0)).norm() < 1e-6);
        let c = pose.covariance;
        assert!(
            (c[0] - 1.0).abs() < 1e-6 && (c[6] - 4.0).abs() < 1e-6 && (c[11] - 9.0).abs() < 1e-6,
            "{c:?}"
        );
        // Level and heading north: roll, pitch, yaw errors are ε_N, ε_E, ε_D.
        assert!(
            (c[15] as f64 - 1e-4).abs() < 1e-8
                && (c[18] as f64 - 4e-4).abs() < 1e-8
                && (c[20] as f64 - 25e-4).abs() < 1e-7,
            "{c:?}"
        );
        assert!(c.iter().all(|x| x.is_finite()));
    }

    #[test]
    fn heading_east_swaps_roll_and_pitch_axes() {
        // Nose east: roll is about the east axis (ε_E), pitch about north (−ε_N).
        let (e, o) = ekf(std::f64::consts::FRAC_PI_2);
        let c = OutputBuilder::new(OutputConfig::default())
            .build(&PoseView::of(&e), &o)
            .unwrap()
            .covariance;
        assert!(
            (c[15] as f64 - 4e-4).abs() < 1e-8 && (c[18] as f64 - 1e-4).abs() < 1e-8,
            "{c:?}"
        );
    }

    #[test]
    fn a_drifting_filter_stops_being_sent() {
        let (mut e, o) = ekf(0.0);
        let mut out = OutputBuilder::new(OutputConfig {
            max_horizontal_sigma_m: 20.0,
            ..Default::default()
        });
        assert!(out.build(&PoseView::of(&e), &o).is_ok());
        let g = crate::earth::gravity(o.geo.lat, 2.0);
        for k in 1..=(120 * 120) {
            e.propagate(&ImuSample {
                t: k as f64 / 120.0,
                f_b: Vec3::new(0.0, 0.0, -g),
                w_b: Vec3::zeros(),
            })
            .unwrap();
        }
        match out.build(&PoseView::of(&e), &o) {
            Err(Withheld::TooUncertain { horizontal_sigma_m }) => {
                assert!(horizontal_sigma_m > 20.0)
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(out.withheld, 1);
    }

    #[test]
    fn an_indefinite_covariance_is_not_sent() {
        // Regression (fuzz/regressions/frames/odometry-huge-imu-gap.bin): one IMU timestamp
        // 285 years ahead widened the state by ~1e20 m; the fixes fused after it left a
        // covariance indefinite by round-off, whose pose went out at the floors' 0.1 m.
        let (mut e, o) = ekf(0.0);
        let gap: f64 = 9.007e9;
        e.widen(1.5 * gap * gap, 3.0 * gap, 0.35 * gap);
        let mut out = OutputBuilder::new(OutputConfig::default());
        let r = nalgebra::Matrix3::identity();
        for k in 0..5 {
            let z = o.to_geodetic(&Vec3::new(k as f64, 0.0, 0.0));
            fuse(&mut e, &Position { z, r, gate: None });
            if let Ok(p) = out.build(&PoseView::of(&e), &o) {
                let mut m = SMatrix::<f64, 6, 6>::zeros();
                for i in 0..6 {
                    for j in i..6 {
                        m[(i, j)] = p.covariance[triangle_index(i, j)] as f64;
                        m[(j, i)] = m[(i, j)];
                    }
                }
                assert!(m.cholesky().is_some(), "update {k}: {:?}", p.covariance);
            }
        }
    }

    #[test]
    fn reset_counter_changes_only_on_re_anchoring() {
        let (mut e, o) = ekf(0.0);
        let mut out = OutputBuilder::new(OutputConfig::default());
        let first = out.build(&PoseView::of(&e), &o).unwrap().reset_counter;
        let mut aiding = GnssAiding::new(Some(16.27), 3.0);
        let g = crate::earth::gravity(o.geo.lat, 2.0);
        let mut t = 0.0;
        let mut fly = |e: &mut Ekf, secs: f64| {
            for _ in 0..(secs * 120.0) as usize {
                t += 1.0 / 120.0;
                e.propagate(&ImuSample {
                    t,
                    f_b: Vec3::new(0.0, 0.0, -g),
                    w_b: Vec3::zeros(),
                })
                .unwrap();
            }
            t
        };
        // Consistent fixes: fused, no re-anchoring, the counter stays.
        for _ in 0..5 {
            let t = fly(&mut e, 1.0);
            aiding.update(
                &mut e,
                &o,
                &GnssFix {
                    t,
                    p_n: Vec3::new(10.0, -5.0, -2.0),
                    h_acc: 1.0,
                    v_acc: 2.0,
                    vel: None,
                },
            );
            assert_eq!(
                out.build(&PoseView::of(&e), &o).unwrap().reset_counter,
                first
            );
        }
        // The truth jumps 200 m (a re-survey): rejected at first, then re-anchored deliberately.
        let mut counters = Vec::new();
        for _ in 0..6 {
            let t = fly(&mut e, 1.0);
            aiding.update(
                &mut e,
                &o,
                &GnssFix {
                    t,
                    p_n: Vec3::new(210.0, -5.0, -2.0),
                    h_acc: 1.0,
                    v_acc: 2.0,
                    vel: None,
                },
            );
            counters.push(out.build(&PoseView::of(&e), &o).unwrap().reset_counter);
        }
        assert_eq!(
            counters.iter().filter(|c| **c != first).count(),
            counters.len() - counters.iter().position(|c| *c != first).unwrap()
        );
        assert_eq!(
            *counters.last().unwrap(),
            first.wrapping_add(1),
            "{counters:?}"
        );
    }
}
