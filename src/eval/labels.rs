//! Training labels without ground truth on the datasets (PROTOCOL.md, "Without ground truth"):
//! the S7 receiver (position and velocity, [`gnss_sim`]) and barometer over the *whole* path, the
//! navigator's GNSS-aided solution smoothed forward and backward ([`crate::nav::smoother`]), and
//! the windows labelled from it. The reference is used for the initial state (as in every
//! scenario) and for scoring only.

use super::{gnss_sim, run_span, EvalError};
use crate::dataset::windows::{label_windows, reference_heading, Window};
use crate::dataset::{interpolate_reference, FlightPath};
use crate::earth::Origin;
use crate::frames::Vec3;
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
    /// How the IMU was aligned with the receiver for these labels ([`estimate_alignment`]).
    pub alignment: Alignment,
}

/// How one IMU sits against the receiver: a time shift ([`estimate_imu_shift`]) and a lever arm
/// ([`estimate_lever_arm`]).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Alignment {
    /// Samples: sample k's specific force and rate are taken as measured at the time of sample
    /// k + `imu_shift`.
    pub imu_shift: i64,
    /// From the IMU to the point the receiver measures, body FRD, m.
    pub lever_arm: Vec3,
}

/// Smoothed labels of one IMU of a path for GNSS draw `draw`, the IMU aligned with the receiver
/// by [`estimate_alignment`].
pub fn smoothed_windows(
    path: &FlightPath,
    imu_index: usize,
    stride: usize,
    estimator: &EstimatorConfig,
    navigator: &NavigatorConfig,
    draw: u32,
) -> Result<PathLabels, EvalError> {
    let align = estimate_alignment(path, imu_index, estimator, navigator, draw)?;
    let sm = smooth_path(path, imu_index, stride, estimator, navigator, draw, align)?;
    let mut l = label_and_score(path, imu_index, stride, &sm);
    l.alignment = align;
    Ok(l)
}

/// The search's bounds and rule, shared with the tlog labeller ([`crate::nav::imu_shift`]).
pub use crate::nav::imu_shift::{MAX_IMU_SHIFT, MIN_NIS_RATIO, SHIFT_SPAN_S};

/// [`estimate_imu_shift`], then [`estimate_lever_arm`] at that shift. Uses no reference.
pub fn estimate_alignment(
    path: &FlightPath,
    imu_index: usize,
    estimator: &EstimatorConfig,
    navigator: &NavigatorConfig,
    draw: u32,
) -> Result<Alignment, EvalError> {
    let imu_shift = estimate_imu_shift(path, imu_index, estimator, navigator, draw)?;
    let lever_arm = estimate_lever_arm(path, imu_index, estimator, navigator, draw, imu_shift)?;
    Ok(Alignment {
        imu_shift,
        lever_arm,
    })
}

/// The mean normalised innovation squared of the receiver's velocity over the first
/// [`SHIFT_SPAN_S`] of the flight, aligned by `align`: how well the GNSS-aided filter explains it.
fn velocity_nis(
    path: &FlightPath,
    imu_index: usize,
    (estimator, navigator, draw): (&EstimatorConfig, &NavigatorConfig, u32),
    align: Alignment,
) -> Result<f64, EvalError> {
    // A stride longer than any flight: nodes only where the filter fuses something.
    let run = (usize::MAX / 2, estimator, navigator, draw);
    let sm = smooth_span(path, imu_index, run, align, SHIFT_SPAN_S)?;
    Ok(imu_shift::mean_velocity_nis(&sm.nav))
}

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
        let align = Alignment {
            imu_shift: m,
            ..Default::default()
        };
        velocity_nis(path, imu_index, (estimator, navigator, draw), align)
    })
}

/// The farthest [`estimate_lever_arm`] looks along the body's down axis, decimetres.
pub const MAX_LEVER_DM: i32 = 6;

/// The receiver's lever arm along the body's down axis, in whole centimetres, under which the
/// GNSS-aided filter (IMU shifted by `imu_shift`) explains the receiver's velocity best: the
/// smallest mean velocity NIS, as [`estimate_imu_shift`] (a grid of 0.1 m over
/// ±[`MAX_LEVER_DM`], then ±5 cm about its best; 0 unless the best beats it by
/// [`MIN_NIS_RATIO`]). A multirotor tilts to accelerate: over its swings at a rate ω the point
/// the receiver measures moves at C (ω × r) against the IMU, the bounded velocity error of
/// [`crate::nav::aiding::gnss::VELOCITY_SIGMA_ADDED_M_S`]; on the quadrotor's training sessions
/// the reference's velocity less the IMU's regresses on it with r_z −0.23 to −0.32 m on session
/// 12.25's paths, −0.05 to −0.31 m per IMU on 12.49's (`examples/imu_reference_structure.rs`,
/// the reference attitude). The forward and right parts are left at 0: the horizontal velocity
/// sees them only through the yaw rate, which these flights hardly have.
pub fn estimate_lever_arm(
    path: &FlightPath,
    imu_index: usize,
    estimator: &EstimatorConfig,
    navigator: &NavigatorConfig,
    draw: u32,
    imu_shift: i64,
) -> Result<Vec3, EvalError> {
    let lever = |cm: i32| Vec3::new(0.0, 0.0, f64::from(cm) / 100.0);
    let score = |cm: i32| {
        let align = Alignment {
            imu_shift,
            lever_arm: lever(cm),
        };
        velocity_nis(path, imu_index, (estimator, navigator, draw), align)
    };
    let mut best = (f64::INFINITY, 0);
    let mut at0 = f64::INFINITY;
    for cm in (-MAX_LEVER_DM..=MAX_LEVER_DM).map(|dm| dm * 10) {
        let nis = score(cm)?;
        if cm == 0 {
            at0 = nis;
        }
        if nis < best.0 {
            best = (nis, cm);
        }
    }
    let c = best.1;
    for cm in [c - 5, c + 5] {
        let nis = score(cm)?;
        if nis < best.0 {
            best = (nis, cm);
        }
    }
    Ok(lever(if best.0 < MIN_NIS_RATIO * at0 {
        best.1
    } else {
        0
    }))
}

/// The smoothed flight of one IMU of a path (S7 receiver of draw `draw`, barometer), with a node
/// at every window end of `stride`, aligned by `align`: the IMU shifted on the stream's own grid
/// (so the window ends stay nodes at their times: the labels are on the receiver's clock, the one
/// the reference's positions and the protocol's labels are on), the fixes moved to the IMU by the
/// lever arm and the labels back to the receiver's point ([`smoother::Flight::lever_arm`]).
pub fn smooth_path(
    path: &FlightPath,
    imu_index: usize,
    stride: usize,
    estimator: &EstimatorConfig,
    navigator: &NavigatorConfig,
    draw: u32,
    align: Alignment,
) -> Result<Smoothed, EvalError> {
    let run = (stride, estimator, navigator, draw);
    smooth_span(path, imu_index, run, align, f64::INFINITY)
}

/// [`smooth_path`] over the first `span_s` seconds of the run.
fn smooth_span(
    path: &FlightPath,
    imu_index: usize,
    (stride, estimator, navigator, draw): (usize, &EstimatorConfig, &NavigatorConfig, u32),
    align: Alignment,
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
    let (idx, samples) = imu_shift::shifted(all, k0, n_use, align.imu_shift);
    Ok(smoother::smooth_flight(
        nav,
        Flight {
            samples: &samples,
            fixes: &fixes,
            baro: &baro,
            lever_arm: align.lever_arm,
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
        alignment: Alignment::default(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::{load_dir, Selection};

    /// The sample paths (CC BY 4.0, in the repository) smoothed with draw 0: the label error
    /// against the reference is within the 0.15 m per window (measured 0.114 m with the
    /// IMU's shift and the receiver's lever arm estimated and the labeller's vibration factor 30;
    /// 0.22 m with the shift alone at 300, 0.30 m with neither), well below the forward filter's,
    /// and the distance label under 0.12 m (measured 0.089 m).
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
        assert!(total.disp_rms() < 0.15, "{}", total.disp_rms());
        assert!(total.d_rms() < 0.12, "{}", total.d_rms());
        assert!(total.disp_rms() < 0.6 * total.disp_filtered_rms());
    }

    /// A quadrotor-like snake (3.4 m/s forward, ±4 m sideways at 1.2 rad/s: 5.8 m/s² peak) for
    /// 60 s, reference at 10 Hz, an exact IMU at 120 Hz (central differences of the kinematics,
    /// h = 1 ms) whose every sample carries the motion of `lag_s` earlier.
    fn lagged_flight(lag_s: f64) -> FlightPath {
        synthetic_flight(lag_s, (0.15, 0.9), Vec3::zeros())
    }

    /// [`lagged_flight`] rolling ±`roll.0` rad at `roll.1` rad/s, with the reference (and the
    /// receiver drawn from it) at the point `lever` (body FRD) from the IMU: p_ref = p_imu + C r.
    fn synthetic_flight(lag_s: f64, roll: (f64, f64), lever: Vec3) -> FlightPath {
        use crate::dataset::{ImuStream, LoadReport, Platform, Trajectory};
        use crate::frames::{Euler, ImuSample, RefSample};
        let position = |t: f64| {
            Vec3::new(
                3.4 * t,
                4.0 * (1.2 * t).sin(),
                -10.0 - 0.5 * (0.6 * t).sin(),
            )
        };
        let attitude = |t: f64| {
            Euler {
                roll: roll.0 * (roll.1 * t + 0.5).sin(),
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
                    p_n: position(t) + attitude(t) * lever,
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

    /// The labels of IMU 0 of `path` (draw 0) aligned by `align`, scored. Stride 60: window
    /// ends at the fixes and between them (where the INS carries them).
    fn aligned_errors(path: &FlightPath, align: Alignment) -> LabelErrors {
        let (est, nav) = (
            label_estimator(&EstimatorConfig::default()),
            NavigatorConfig::default(),
        );
        let sm = smooth_path(path, 0, 60, &est, &nav, 0, align).unwrap();
        label_and_score(path, 0, 60, &sm).errors
    }

    /// Print the labels found against those without the alignment, and check they are scored.
    fn report(what: &str, found: &LabelErrors, none: &LabelErrors) {
        eprintln!(
            "{what}: {:.3} m (NEES {:.2}); without {:.3} m (NEES {:.2})",
            found.disp_rms(),
            found.disp_nees_per_dof(),
            none.disp_rms(),
            none.disp_nees_per_dof()
        );
        assert!(found.windows > 100, "{}", found.windows);
    }

    /// An IMU 0.1 s late against the receiver (12 samples): the shift is found from the
    /// receiver velocity's innovations alone (a punctual IMU's is 0), and the labels smoothed
    /// with it are closer to the true displacement than unshifted (the labeller before the
    /// shift): measured 0.076 against 0.378 m (0.114 against 0.129 m at the labeller's former
    /// vibration factor 300, which let the receiver's velocity set the labels).
    #[test]
    fn a_late_imu_is_found_and_its_labels_match_the_truth() {
        let path = lagged_flight(0.1);
        let (est, nav) = (
            label_estimator(&EstimatorConfig::default()),
            NavigatorConfig::default(),
        );
        let shift = estimate_imu_shift(&path, 0, &est, &nav, 0).unwrap();
        assert!((shift + 12).abs() <= 1, "shift {shift}");
        let score = |imu_shift: i64| {
            let align = Alignment {
                imu_shift,
                ..Default::default()
            };
            aligned_errors(&path, align)
        };
        let (found, none) = (score(shift), score(0));
        report(&format!("late IMU: shift {shift}"), &found, &none);
        assert!(found.disp_rms() < 0.1, "{}", found.disp_rms());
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

    /// The receiver 0.3 m above the IMU of a quadrotor that rolls ±0.4 rad at 3 rad/s (its
    /// point moves up to 0.36 m/s and 0.12 m against the IMU's): the lever arm is found from the
    /// receiver velocity's innovations alone (an IMU at the receiver's point gets none), and the
    /// labels smoothed with it are the receiver point's displacement (the reference's here, exact
    /// kinematics) within their claimed σ, closer than without it (the labeller before the lever
    /// arm), which is overconfident besides: measured 0.070 m (NEES 0.23) against 0.179 m (NEES
    /// 1.81).
    #[test]
    fn a_receiver_above_the_imu_is_found_and_its_labels_match_the_truth() {
        let lever = Vec3::new(0.0, 0.0, -0.3);
        let path = synthetic_flight(0.0, (0.4, 3.0), lever);
        let (est, nav) = (
            label_estimator(&EstimatorConfig::default()),
            NavigatorConfig::default(),
        );
        let found = estimate_lever_arm(&path, 0, &est, &nav, 0, 0).unwrap();
        assert!((found - lever).norm() <= 0.051, "lever {found:?}");
        let score = |lever_arm: Vec3| {
            let align = Alignment {
                imu_shift: 0,
                lever_arm,
            };
            aligned_errors(&path, align)
        };
        let (with, without) = (score(found), score(Vec3::zeros()));
        report(
            &format!("receiver above the IMU: lever {:.2} m", found.z),
            &with,
            &without,
        );
        assert!(with.disp_rms() < 0.1, "{}", with.disp_rms());
        assert!(with.disp_rms() < 0.6 * without.disp_rms());
        assert!(
            with.disp_nees_per_dof() < 1.5,
            "{}",
            with.disp_nees_per_dof()
        );
        // And a receiver at the IMU is left there.
        let at_imu = synthetic_flight(0.0, (0.4, 3.0), Vec3::zeros());
        let z = estimate_lever_arm(&at_imu, 0, &est, &nav, 0, 0).unwrap();
        assert!(z.norm() <= 0.051, "lever {z:?}");
    }

    #[test]
    fn window_ends_of_both_strides() {
        assert!(is_window_end(0, 60) && is_window_end(119, 60) && is_window_end(179, 60));
        assert!(!is_window_end(118, 60) && !is_window_end(61, 60));
        assert!(is_window_end(239, 120) && !is_window_end(179, 120));
    }
}
