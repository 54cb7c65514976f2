//! Training labels without ground truth on the datasets (PROTOCOL.md, "Without ground truth"):
//! the S7 receiver (position and velocity, [`gnss_sim`]) and barometer over the *whole* path, the
//! navigator's GNSS-aided solution smoothed forward and backward ([`crate::nav::smoother`]), and
//! the windows labelled from it. The reference is used for the initial state (as in every
//! scenario) and for scoring only.

use super::{gnss_sim, run_span, EvalError};
use crate::dataset::windows::{label_windows, reference_heading, Window};
use crate::dataset::{interpolate_reference, FlightPath};
use crate::earth::Origin;
use crate::nav::config::EstimatorConfig;
use crate::nav::imu_shift;
use crate::nav::navigator::{Navigator, NavigatorConfig, NetworkUse};
use crate::nav::smoother::{self, is_window_end, Flight, Refusal, Smoothed};
pub use crate::nav::smoother::{label_estimator, LABEL_VIBRATION_FACTOR};
use std::collections::BTreeMap;

/// Sums of squared label errors against the reference, poolable across paths.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct LabelErrors {
    pub windows: u64,
    /// ‖Δp̂_NE − Δp_NE‖² (the horizontal displacement vector in NED), smoothed and forward-filtered.
    pub disp_sq: f64,
    pub disp_filtered_sq: f64,
    /// (d̂ − d)², (Δĥ − Δh)², and the heading-frame horizontal vector ‖d̂_h − d_h‖² (each label in
    /// its own heading: the smoothed yaw against the reference heading).
    pub d_sq: f64,
    pub dh_sq: f64,
    pub heading_frame_sq: f64,
    /// The smoother's own claim for the horizontal displacement error: Σ tr C (its claimed
    /// squared error) and Σ eᵀC⁻¹e (the NEES, 2 degrees of freedom), over the windows it has one.
    pub disp_claimed_sq: f64,
    pub disp_nees: f64,
}

impl LabelErrors {
    pub fn add(&mut self, o: &Self) {
        self.windows += o.windows;
        self.disp_sq += o.disp_sq;
        self.disp_filtered_sq += o.disp_filtered_sq;
        self.d_sq += o.d_sq;
        self.dh_sq += o.dh_sq;
        self.heading_frame_sq += o.heading_frame_sq;
        self.disp_claimed_sq += o.disp_claimed_sq;
        self.disp_nees += o.disp_nees;
    }
    fn rms(&self, sq: f64) -> f64 {
        (sq / self.windows.max(1) as f64).sqrt()
    }
    /// RMS of the horizontal displacement error per window, m (the label error of issue 12).
    pub fn disp_rms(&self) -> f64 {
        self.rms(self.disp_sq)
    }
    pub fn disp_filtered_rms(&self) -> f64 {
        self.rms(self.disp_filtered_sq)
    }
    pub fn d_rms(&self) -> f64 {
        self.rms(self.d_sq)
    }
    pub fn dh_rms(&self) -> f64 {
        self.rms(self.dh_sq)
    }
    pub fn heading_frame_rms(&self) -> f64 {
        self.rms(self.heading_frame_sq)
    }
    /// RMS of the smoother's claimed horizontal displacement σ (√ of the mean trace).
    pub fn disp_claimed_rms(&self) -> f64 {
        self.rms(self.disp_claimed_sq)
    }
    /// Mean NEES of the horizontal displacement per degree of freedom (1 when honest).
    pub fn disp_nees_per_dof(&self) -> f64 {
        self.disp_nees / (2.0 * self.windows.max(1) as f64)
    }
}

/// The smoothed windows of one IMU of a path.
#[derive(Debug, Clone)]
pub struct PathLabels {
    pub windows: Vec<Window>,
    /// Windows refused, by reason.
    pub refused: BTreeMap<Refusal, u64>,
    /// Where the smoother's chain broke, and why.
    pub splits: Vec<smoother::Split>,
    /// Against the reference (windows it covers).
    pub errors: LabelErrors,
    /// The IMU's shift against the receiver the labels were smoothed with, samples
    /// ([`estimate_imu_shift`]).
    pub imu_shift_samples: i64,
}

/// Smoothed labels of one IMU of a path for GNSS draw `draw`, the IMU shifted against the
/// receiver by [`estimate_imu_shift`].
pub fn smoothed_windows(
    path: &FlightPath,
    imu_index: usize,
    stride: usize,
    estimator: &EstimatorConfig,
    navigator: &NavigatorConfig,
    draw: u32,
) -> Result<PathLabels, EvalError> {
    let shift = estimate_imu_shift(path, imu_index, estimator, navigator, draw)?;
    let sm = smooth_path(path, imu_index, stride, estimator, navigator, draw, shift)?;
    let mut l = label_and_score(path, imu_index, stride, &sm);
    l.imu_shift_samples = shift;
    Ok(l)
}

/// The search's bounds and rule, shared with the tlog labeller ([`crate::nav::imu_shift`]).
pub use crate::nav::imu_shift::{MAX_IMU_SHIFT, MIN_NIS_RATIO, SHIFT_SPAN_S};

/// The IMU-to-receiver time shift of one IMU of a path under the simulated receiver of draw
/// `draw`, in whole samples ([`imu_shift::search`] on the receiver velocities' NIS). The IMU and
/// the receiver need not share a clock: on the quadrotor the reference positions the receiver is
/// simulated from lag or lead the attitude the loader aligned the IMU with by up to 0.15 s, path
/// by path, and at 4 m/s² that is 0.4 m/s of velocity the INS contradicts the receiver with.
pub fn estimate_imu_shift(
    path: &FlightPath,
    imu_index: usize,
    estimator: &EstimatorConfig,
    navigator: &NavigatorConfig,
    draw: u32,
) -> Result<i64, EvalError> {
    imu_shift::search(|m| {
        // A stride longer than any flight: nodes only where the filter fuses something.
        let run = (usize::MAX / 2, estimator, navigator, draw);
        let sm = smooth_span(path, imu_index, run, m, SHIFT_SPAN_S)?;
        Ok(imu_shift::mean_velocity_nis(&sm.nav))
    })
}

/// The smoothed flight of one IMU of a path (S7 receiver of draw `draw`, barometer), with a node
/// at every window end of `stride`. `imu_shift`: sample k's specific force and rate are taken as
/// measured at the time of sample k + `imu_shift` (the stream's own grid, so the window ends stay
/// nodes at their times: the labels are on the receiver's clock, the one the reference's
/// positions and the protocol's labels are on).
pub fn smooth_path(
    path: &FlightPath,
    imu_index: usize,
    stride: usize,
    estimator: &EstimatorConfig,
    navigator: &NavigatorConfig,
    draw: u32,
    imu_shift: i64,
) -> Result<Smoothed, EvalError> {
    let run = (stride, estimator, navigator, draw);
    smooth_span(path, imu_index, run, imu_shift, f64::INFINITY)
}

/// [`smooth_path`] over the first `span_s` seconds of the run.
fn smooth_span(
    path: &FlightPath,
    imu_index: usize,
    (stride, estimator, navigator, draw): (usize, &EstimatorConfig, &NavigatorConfig, u32),
    imu_shift: i64,
    span_s: f64,
) -> Result<Smoothed, EvalError> {
    let imu = &path.imus[imu_index];
    let origin = Origin::protocol_default();
    let (k0, init, t_end) = run_span(path, imu, &origin)?;
    let field = &gnss_sim::FieldSensors::PROTOCOL;
    let model = &estimator.gnss.simulation;
    let t_end = t_end.min(init.t + span_s);
    let fixes = gnss_sim::simulate_receiver(model, Some(field), path, imu.id, draw, init.t, t_end);
    let baro = gnss_sim::simulate_baro(field, path, imu.id, draw, init.t, t_end);
    let mut ncfg = *navigator;
    ncfg.network_use = NetworkUse::Off;
    let mut nav = Navigator::new(ncfg, *estimator, origin, None, Some(imu.id));
    nav.initialise(init);
    let all = &imu.samples;
    let n_use = all.partition_point(|s| s.t <= t_end + 1e-9);
    // Times j = k0.. of the stream, each with the data of sample j − shift.
    let (idx, samples) = imu_shift::shifted(all, k0, n_use, imu_shift);
    Ok(smoother::smooth_flight(
        nav,
        Flight {
            samples: &samples,
            fixes: &fixes,
            baro: &baro,
        },
        |i| is_window_end(idx[i], stride),
    ))
}

/// Windows of the stream labelled from `sm`, refusals counted, scored against the reference.
pub fn label_and_score(
    path: &FlightPath,
    imu_index: usize,
    stride: usize,
    sm: &Smoothed,
) -> PathLabels {
    let mut refused = BTreeMap::new();
    let mut errors = LabelErrors::default();
    let windows = label_windows(
        &path.imus[imu_index].samples,
        stride,
        sm.labeller(&mut refused),
    );
    for w in &windows {
        let (Some(pa), Some(pb)) = (
            interpolate_reference(&path.reference, w.t_a),
            interpolate_reference(&path.reference, w.t_b),
        ) else {
            continue;
        };
        let dp = pb - pa;
        let psi = reference_heading(path, w.t_a).unwrap_or(dp.y.atan2(dp.x));
        let hf = crate::mqn::window::ned_to_heading(&dp, psi);
        let dp_s = crate::mqn::window::heading_to_ned(&w.disp_h, w.psi_a);
        let (Ok((dp_f, _)), Ok(c)) = (
            sm.displacement(w.t_a, w.t_b, true),
            sm.displacement_cov(w.t_a, w.t_b),
        ) else {
            continue;
        };
        let e = dp_s.xy() - dp.xy();
        let c = c.fixed_view::<2, 2>(0, 0).into_owned();
        errors.windows += 1;
        errors.disp_sq += e.norm_squared();
        errors.disp_claimed_sq += c.trace();
        errors.disp_nees += c
            .try_inverse()
            .map_or(f64::INFINITY, |ci| (e.transpose() * ci * e)[0]);
        errors.disp_filtered_sq += (dp_f.xy() - dp.xy()).norm_squared();
        errors.d_sq += (w.d - dp.xy().norm()).powi(2);
        errors.dh_sq += (w.dh + dp.z).powi(2);
        errors.heading_frame_sq += (w.disp_h.xy() - hf.xy()).norm_squared();
    }
    PathLabels {
        windows,
        refused,
        splits: sm.splits.clone(),
        errors,
        imu_shift_samples: 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::{load_dir, Selection};

    /// The sample paths (CC BY 4.0, in the repository) smoothed with draw 0: the label error
    /// against the reference stays under 0.26 m per window (measured 0.22 m with the IMU's shift
    /// estimated, 0.30 m without: the 0.15 m is not reached), well below the forward
    /// filter's, and the distance label under 0.15 m (measured 0.10 m).
    #[test]
    fn smoothed_labels_on_the_sample_are_within_the_target() {
        let dir =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/ansfl-quadrotor-sample");
        let sel = Selection {
            paths: vec!["Horizontal".into()],
            imus: vec![1],
        };
        let paths = load_dir(&dir, &sel).unwrap();
        let (est, nav) = (
            label_estimator(&EstimatorConfig::default()),
            NavigatorConfig::default(),
        );
        let mut total = LabelErrors::default();
        for p in &paths {
            let l = smoothed_windows(p, 0, 60, &est, &nav, 0).unwrap();
            assert!(
                l.windows.len() > 10,
                "{}: {} windows",
                p.name,
                l.windows.len()
            );
            // Uniform sample streams, a good receiver: no break, one window at the start refused
            // and, where the IMU is shifted back, perhaps the last (no sample to shift in).
            assert!(l.splits.is_empty(), "{:?}", l.splits);
            let refused = l.refused.values().sum::<u64>();
            assert!((1..=2).contains(&refused), "{:?}", l.refused);
            total.add(&l.errors);
        }
        eprintln!(
            "sample: {} windows, displacement RMS {:.3} m (filtered {:.3} m), d {:.3} m",
            total.windows,
            total.disp_rms(),
            total.disp_filtered_rms(),
            total.d_rms()
        );
        assert!(total.disp_rms() < 0.26, "{}", total.disp_rms());
        assert!(total.d_rms() < 0.15, "{}", total.d_rms());
        assert!(total.disp_rms() < 0.6 * total.disp_filtered_rms());
    }

    /// A quadrotor-like snake (3.4 m/s forward, ±4 m sideways at 1.2 rad/s: 5.8 m/s² peak) for
    /// 60 s, reference at 10 Hz, an exact IMU at 120 Hz (central differences of the kinematics,
    /// h = 1 ms) whose every sample carries the motion of `lag_s` earlier.
    fn lagged_flight(lag_s: f64) -> FlightPath {
        use crate::dataset::{ImuStream, LoadReport, Platform, Trajectory};
        use crate::frames::{Euler, ImuSample, RefSample, Vec3};
        let position = |t: f64| {
            Vec3::new(
                3.4 * t,
                4.0 * (1.2 * t).sin(),
                -10.0 - 0.5 * (0.6 * t).sin(),
            )
        };
        let attitude = |t: f64| {
            Euler {
                roll: 0.15 * (0.9 * t + 0.5).sin(),
                pitch: -0.1 + 0.05 * (0.7 * t).cos(),
                yaw: 0.2 + 0.3 * (0.4 * t).sin(),
            }
            .to_quat()
        };
        let geo = Origin::protocol_default().geo;
        let g_n = Vec3::new(0.0, 0.0, crate::earth::gravity(geo.lat, geo.h));
        let h = 1e-3;
        let imu = |t: f64| {
            let u = t - lag_s;
            let acc = (position(u + h) - 2.0 * position(u) + position(u - h)) / (h * h);
            let q = attitude(u);
            let dq = attitude(u - h).inverse() * attitude(u + h);
            ImuSample {
                t,
                f_b: q.inverse() * (acc - g_n),
                w_b: dq.scaled_axis() / (2.0 * h),
            }
        };
        let reference = (0..=600)
            .map(|k| {
                let t = f64::from(k) / 10.0;
                RefSample {
                    t,
                    p_n: position(t),
                    att: Some(Euler::from_quat(&attitude(t))),
                }
            })
            .collect();
        FlightPath {
            dataset: "synthetic".into(),
            platform: Platform::Quadrotor,
            name: "lagged".into(),
            session: None,
            trajectory: Trajectory::Pts,
            reference,
            imus: vec![ImuStream {
                id: 1,
                file: "synthetic".into(),
                samples: (0..60 * 120).map(|k| imu(f64::from(k) / 120.0)).collect(),
                ahrs_yaw: None,
                lag_s: 0.0,
                lag_score: 1.0,
                report: LoadReport::default(),
            }],
            lag_s: 0.0,
        }
    }

    /// An IMU 0.1 s late against the receiver (12 samples): the shift is found from the
    /// receiver velocity's innovations alone (a punctual IMU's is 0), and the labels smoothed
    /// with it are closer to the true displacement than unshifted (the labeller before the
    /// shift): measured 0.114 against 0.129 m. Small here: with an exact IMU the labeller's
    /// vibration factor 300 lets the receiver's velocity (σ 0.1 m/s) set the labels, 0.11 m.
    #[test]
    fn a_late_imu_is_found_and_its_labels_match_the_truth() {
        let path = lagged_flight(0.1);
        let (est, nav) = (
            label_estimator(&EstimatorConfig::default()),
            NavigatorConfig::default(),
        );
        let shift = estimate_imu_shift(&path, 0, &est, &nav, 0).unwrap();
        assert!((shift + 12).abs() <= 1, "shift {shift}");
        // Stride 60: window ends at the fixes and between them (where the INS carries them).
        let score = |m: i64| {
            let sm = smooth_path(&path, 0, 60, &est, &nav, 0, m).unwrap();
            label_and_score(&path, 0, 60, &sm).errors
        };
        let (found, none) = (score(shift), score(0));
        eprintln!(
            "late IMU: shift {shift}: {:.3} m (NEES {:.2}); unshifted {:.3} m (NEES {:.2})",
            found.disp_rms(),
            found.disp_nees_per_dof(),
            none.disp_rms(),
            none.disp_nees_per_dof()
        );
        assert!(found.windows > 100, "{}", found.windows);
        assert!(found.disp_rms() < 0.13, "{}", found.disp_rms());
        assert!(
            found.disp_rms() < 0.95 * none.disp_rms(),
            "{} vs {}",
            found.disp_rms(),
            none.disp_rms()
        );
        // And a punctual IMU is left alone.
        let punctual = lagged_flight(0.0);
        let s0 = estimate_imu_shift(&punctual, 0, &est, &nav, 0).unwrap();
        assert!(s0.abs() <= 1, "shift {s0}");
    }

    #[test]
    fn window_ends_of_both_strides() {
        assert!(is_window_end(0, 60) && is_window_end(119, 60) && is_window_end(179, 60));
        assert!(!is_window_end(118, 60) && !is_window_end(61, 60));
        assert!(is_window_end(239, 120) && !is_window_end(179, 120));
    }
}
