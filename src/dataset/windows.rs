//! Labelled training and test windows of a recording (PROTOCOL.md, "Windows"; the labels are
//! described in [`crate::mqn::window`]), and their time- or space-scaled copies for speed
//! augmentation ([`scaled_windows`]).

use super::{interpolate_reference, FlightPath};
use crate::earth::{gravity, Origin};
use crate::frames::{wrap_pi, ImuSample, Quat, Vec3};
use crate::mqn::model::LabelFrame;
use crate::mqn::window::{ned_to_heading, pack, RATE_HZ, WINDOW};

/// One labelled window.
#[derive(Debug, Clone)]
pub struct Window {
    /// Index of the first IMU sample in the stream.
    pub start: usize,
    /// First and last sample time of the window on the recording's clock (for a time-scaled
    /// window: of the original stretch it was made from, which spans `scaling.time` × 119/120 s).
    pub t_a: f64,
    pub t_b: f64,
    /// Channel-major input: [f_x, f_y, f_z, w_x, w_y, w_z] × WINDOW, FRD, m/s² and rad/s.
    pub input: [[f32; WINDOW]; 6],
    pub d: f64,
    pub dh: f64,
    pub disp_h: Vec3,
    pub psi_a: f64,
    /// The scaling of [`scaled_windows`] ([`Scaling::RECORDED`] for a recorded window).
    pub scaling: Scaling,
}

impl Window {
    /// The window of `samples` (its first [`WINDOW`]) labelled with the NED displacement `dp`
    /// and the heading `psi_a` at its start.
    fn labelled(
        start: usize,
        t_a: f64,
        t_b: f64,
        samples: &[ImuSample],
        dp: Vec3,
        psi_a: f64,
    ) -> Self {
        Self {
            start,
            t_a,
            t_b,
            input: pack(samples),
            d: dp.xy().norm(),
            dh: -dp.z,
            disp_h: ned_to_heading(&dp, psi_a),
            psi_a,
            scaling: Scaling::RECORDED,
        }
    }
}

/// The reference samples around t and the interpolation weight of the later one, where both
/// carry an attitude.
fn attitude_bracket(
    path: &FlightPath,
    t: f64,
) -> Option<(crate::frames::Euler, crate::frames::Euler, f64)> {
    let r = &path.reference;
    let i = r.partition_point(|s| s.t <= t);
    if i == 0 || i >= r.len() {
        return None;
    }
    let (a, b) = (r[i - 1].att?, r[i].att?);
    Some((a, b, (t - r[i - 1].t) / (r[i].t - r[i - 1].t)))
}

/// Heading of the reference at t (circular interpolation), where the reference has attitude.
pub fn reference_heading(path: &FlightPath, t: f64) -> Option<f64> {
    let (a, b, w) = attitude_bracket(path, t)?;
    Some(wrap_pi(a.yaw + wrap_pi(b.yaw - a.yaw) * w))
}

/// Attitude C_b^n of the reference at t (spherical interpolation between its samples), where the
/// reference has attitude.
pub fn reference_attitude(path: &FlightPath, t: f64) -> Option<Quat> {
    let (a, b, w) = attitude_bracket(path, t)?;
    Some(a.to_quat().slerp(&b.to_quat(), w))
}

/// Build the labelled windows of one IMU of a path with the given stride, labelled from the
/// reference. Windows whose span is not covered by the reference are skipped.
pub fn windows(path: &FlightPath, imu_index: usize, stride: usize) -> Vec<Window> {
    label_windows(&path.imus[imu_index].samples, stride, |_, t_a, t_b| {
        reference_label(path, t_a, t_b)
    })
}

/// The reference's label of the window from `t_a` to `t_b`: its NED displacement and the heading
/// at t_a (the reference's, else the course over the window: [`reference_frame`]); None where
/// the reference does not cover the span.
pub fn reference_label(path: &FlightPath, t_a: f64, t_b: f64) -> Option<(Vec3, f64)> {
    let pa = interpolate_reference(&path.reference, t_a)?;
    let pb = interpolate_reference(&path.reference, t_b)?;
    let dp = pb - pa;
    let psi_a = reference_heading(path, t_a).unwrap_or(dp.y.atan2(dp.x));
    Some((dp, psi_a))
}

/// The frame [`reference_label`] expresses the window starting at `t_a` in: the heading where
/// the reference has one there, else the chord (`mqnav windows` writes it per window, and the
/// training export into the model's `output.label_frame`).
pub fn reference_frame(path: &FlightPath, t_a: f64) -> LabelFrame {
    match reference_heading(path, t_a) {
        Some(_) => LabelFrame::Heading,
        None => LabelFrame::Chord,
    }
}

/// The windows of an IMU stream (120-Hz grid) every `stride` samples, labelled by `label(start,
/// t_a, t_b)`: the NED displacement between the window's first and last sample time and the
/// heading at the first (from the reference, or a smoothed solution: [`crate::nav::smoother`]
/// through the caller). A window `label` refuses (None) is skipped.
pub fn label_windows(
    s: &[ImuSample],
    stride: usize,
    mut label: impl FnMut(usize, f64, f64) -> Option<(Vec3, f64)>,
) -> Vec<Window> {
    let mut out = Vec::new();
    let mut start = 0;
    while start + WINDOW <= s.len() {
        let (t_a, t_b) = (s[start].t, s[start + WINDOW - 1].t);
        if let Some((dp, psi_a)) = label(start, t_a, t_b) {
            out.push(Window::labelled(start, t_a, t_b, &s[start..], dp, psi_a));
        }
        start += stride.max(1);
    }
    out
}

/// A speed augmentation of [`scaled_windows`]: the trajectory p(t) flown as p_ab(t) = b p(a t),
/// i.e. `time` = a times faster along the same path and `space` = b times larger in the same
/// time; the speed is a·b times the recorded one.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Scaling {
    pub time: f64,
    pub space: f64,
}

impl Scaling {
    pub const RECORDED: Self = Self {
        time: 1.0,
        space: 1.0,
    };
}

/// The scale factors [`scaled_windows`] accepts.
pub const SCALE_RANGE: std::ops::RangeInclusive<f64> = 0.25..=4.0;

/// Why the windows of a path cannot be scaled.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TimeScaleError {
    #[error("scale factor {0} is not a finite number in [0.25, 4]")]
    BadScale(f64),
    #[error(
        "{0}: time scaling needs the reference attitude (to take gravity out of the specific \
         force and put it back), which this recording does not have"
    )]
    NoAttitude(String),
}

/// Speed augmentation: the windows of one IMU of a path as if the trajectory had been flown as
/// p_ab(t) = b p(a t) (`scaling` = (a, b): a times faster along the same path, b times larger in
/// the same time), labelled from the reference.
///
/// The rigid-body kinematics give (Groves eqs. 2.56, 2.125 with the transport and earth rates
/// neglected over 1 s, as the windows' labels do): attitude C_ab(t) = C(a t), angular rate
/// ω_ab(t) = a ω(a t), kinematic acceleration b a² a(a t). The accelerometer measures
/// f = C_n^b (a − g_n) (g_n = (0, 0, g) in NED: f ≈ (0, 0, −g) at rest in FRD, [`crate::frames`]),
/// so the kinematic part f + C_n^b g_n is scaled and gravity put back:
/// f_ab(t) = b a² (f(a t) + C(a t)ᵀ g_n) − C(a t)ᵀ g_n, with C from the reference attitude.
/// The window starting at sample k (every `stride` samples of the recording) takes its 120
/// samples at the recording's sample positions k + a·j (linear interpolation between grid
/// samples; a > 1 decimates without a pre-filter, so content between 60/a and 60 Hz aliases), and
/// its label is b times the reference displacement from t_k to t_k + a·119/120 s, in the heading
/// at t_k. Both keep the centripetal relation of a turn (lateral acceleration = speed × turn rate).
///
/// What does not scale: sensor errors (bias, noise) and rotor vibration are multiplied by b a²
/// with the kinematic part and compressed in time by a, whereas a faster flight would keep the
/// vibration near the rotors' frequencies; and the attitude is the original one, whereas a
/// quadrotor flown faster tilts further (its thrust must supply the larger acceleration) and
/// meets a rotor drag ∝ a b v. The windows are those of a rigid body carrying the IMU along the
/// scaled path, kinematically exact, not of the same vehicle flying it. [`Scaling::RECORDED`]
/// gives [`windows`] unchanged. Windows whose stretch the reference (position and attitude) does
/// not cover are skipped.
pub fn scaled_windows(
    path: &FlightPath,
    imu_index: usize,
    stride: usize,
    scaling: Scaling,
) -> Result<Vec<Window>, TimeScaleError> {
    for k in [scaling.time, scaling.space] {
        if !SCALE_RANGE.contains(&k) {
            return Err(TimeScaleError::BadScale(k));
        }
    }
    if scaling == Scaling::RECORDED {
        return Ok(windows(path, imu_index, stride));
    }
    let (scale, space) = (scaling.time, scaling.space);
    if !path.reference.iter().any(|r| r.att.is_some()) {
        return Err(TimeScaleError::NoAttitude(path.name.clone()));
    }
    // The protocol's origin, as every scenario's INS uses (PROTOCOL.md); the error of a wrong g
    // enters f_a as (a² − 1) δg, millimetres per second squared across the dataset's latitudes.
    let geo = Origin::protocol_default().geo;
    let g_n = Vec3::new(0.0, 0.0, gravity(geo.lat, geo.h));
    let s = &path.imus[imu_index].samples;
    let span = scale * (WINDOW - 1) as f64;
    // The stream at fractional sample position u (linear interpolation on the 120-Hz grid).
    let at = |u: f64| {
        let i = (u.floor() as usize).min(s.len() - 2);
        let w = u - i as f64;
        let (x0, x1) = (&s[i], &s[i + 1]);
        ImuSample {
            t: x0.t + (x1.t - x0.t) * w,
            f_b: x0.f_b.lerp(&x1.f_b, w),
            w_b: x0.w_b.lerp(&x1.w_b, w),
        }
    };
    let mut out = Vec::new();
    let mut buf = Vec::with_capacity(WINDOW);
    let mut start = 0;
    while s.len() > 1 && start as f64 + span <= (s.len() - 1) as f64 {
        buf.clear();
        for j in 0..WINDOW {
            let x = at(start as f64 + scale * j as f64);
            let Some(c_bn) = reference_attitude(path, x.t) else {
                break;
            };
            let g_b = c_bn.inverse() * g_n;
            buf.push(ImuSample {
                t: s[start].t + j as f64 / RATE_HZ,
                f_b: (x.f_b + g_b) * (space * scale * scale) - g_b,
                w_b: x.w_b * scale,
            });
        }
        let (t_a, t_b) = (s[start].t, at(start as f64 + span).t);
        if buf.len() == WINDOW {
            if let Some((dp, psi_a)) = reference_label(path, t_a, t_b) {
                let mut win = Window::labelled(start, t_a, t_b, &buf, dp * space, psi_a);
                win.scaling = scaling;
                out.push(win);
            }
        }
        start += stride.max(1);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::{ImuStream, LoadReport, Platform, Trajectory};
    use crate::frames::{Euler, RefSample};

    /// The synthetic flight at path parameter u (u = c t for a flight c times faster): a snake
    /// forward at 3.4 m/s with height and attitude changes of a quadrotor's size.
    fn position(u: f64) -> Vec3 {
        Vec3::new(
            3.4 * u,
            2.0 * (0.9 * u).sin(),
            -10.0 - 0.5 * (0.6 * u + 0.3).sin(),
        )
    }
    fn attitude(u: f64) -> Quat {
        Euler {
            roll: 0.15 * (0.9 * u + 0.5).sin(),
            pitch: -0.1 + 0.05 * (0.7 * u).cos(),
            yaw: 0.2 + 0.3 * (0.4 * u).sin(),
        }
        .to_quat()
    }

    /// The flight b · position(c t), 30 s: reference at 10 Hz (as the quadrotor's GT.csv), the
    /// IMU at 120 Hz from the kinematics by central differences (h = 1 ms; independent of
    /// [`scaled_windows`]'s formulas): f = C_n^b (a − g_n), ω from C(t−h)ᵀ C(t+h).
    fn flight(c: f64, b: f64) -> FlightPath {
        let position = |u: f64| position(u) * b;
        let geo = Origin::protocol_default().geo;
        let g_n = Vec3::new(0.0, 0.0, gravity(geo.lat, geo.h));
        let h = 1e-3;
        let imu = |t: f64| {
            let acc =
                (position(c * (t + h)) - 2.0 * position(c * t) + position(c * (t - h))) / (h * h);
            let q = attitude(c * t);
            let dq = attitude(c * (t - h)).inverse() * attitude(c * (t + h));
            ImuSample {
                t,
                f_b: q.inverse() * (acc - g_n),
                w_b: dq.scaled_axis() / (2.0 * h),
            }
        };
        let reference = (0..=300)
            .map(|k| {
                let t = k as f64 / 10.0;
                RefSample {
                    t,
                    p_n: position(c * t),
                    att: Some(Euler::from_quat(&attitude(c * t))),
                }
            })
            .collect();
        FlightPath {
            dataset: "synthetic".into(),
            platform: Platform::Quadrotor,
            name: format!("speed-{c}-size-{b}"),
            session: None,
            trajectory: Trajectory::Pts,
            reference,
            imus: vec![ImuStream {
                id: 1,
                file: "synthetic".into(),
                samples: (0..30 * 120).map(|k| imu(k as f64 / RATE_HZ)).collect(),
                ahrs_yaw: None,
                lag_s: 0.0,
                lag_score: 1.0,
                report: LoadReport::default(),
            }],
            lag_s: 0.0,
        }
    }

    /// Largest differences (specific force m/s², rate rad/s, heading-frame label m) of two windows.
    fn differences(a: &Window, b: &Window) -> (f64, f64, f64) {
        let mut df = 0f64;
        let mut dw = 0f64;
        for ch in 0..3 {
            for j in 0..WINDOW {
                df = df.max((a.input[ch][j] - b.input[ch][j]).abs() as f64);
                dw = dw.max((a.input[3 + ch][j] - b.input[3 + ch][j]).abs() as f64);
            }
        }
        (df, dw, (a.disp_h - b.disp_h).norm())
    }

    /// The slow flight's windows scaled by `sc` against the fast flight's (flown as the scaling
    /// says) at the same point of the path: window start k of the slow one is start k / a of the
    /// fast one.
    fn scaled_against(
        slow: &FlightPath,
        fast: &FlightPath,
        sc: Scaling,
        stride: usize,
    ) -> (usize, f64, f64, f64) {
        let a = sc.time;
        let aug = scaled_windows(slow, 0, stride, sc).unwrap();
        let reference = windows(fast, 0, 1);
        let (mut n, mut df, mut dw, mut dl) = (0, 0f64, 0f64, 0f64);
        for w in &aug {
            assert_eq!(w.scaling, sc);
            let k = w.start as f64 / a;
            assert!(
                (k - k.round()).abs() < 1e-9,
                "start {} is not on the fast grid",
                w.start
            );
            let Some(r) = reference.iter().find(|r| r.start == k.round() as usize) else {
                continue;
            };
            let (f, g, l) = differences(w, r);
            (df, dw, dl) = (df.max(f), dw.max(g), dl.max(l));
            n += 1;
        }
        (n, df, dw, dl)
    }

    // Tolerances from the interpolations, not from the scaling: the attitude (gravity) comes from
    // the 10-Hz reference by slerp, ≤ h²/8 · |θ̈| ≈ 3e-4 rad here, i.e. ≈ 3e-3 m/s² of gravity
    // times (a² − 1); the IMU between 120-Hz samples, ≤ 1e-3 m/s²; the labels from the 10-Hz
    // positions linearly, ≤ h²/8 · |p̈| ≈ 3 mm at each end; f32 inputs, 1e-5.
    // Measured: 8.7e-4 m/s², 1.5e-6 rad/s, 1.6 mm (a = 0.8 and 1.25; b alone: smaller).
    const TOL_F: f64 = 5e-3;
    const TOL_W: f64 = 1e-4;
    const TOL_LABEL: f64 = 5e-3;

    fn sc(time: f64, space: f64) -> Scaling {
        Scaling { time, space }
    }

    #[test]
    fn slow_flight_scaled_is_the_fast_flight() {
        let (slow, fast, large) = (flight(1.0, 1.0), flight(1.25, 1.0), flight(1.0, 1.25));
        // Faster: the slow flight at a = 1.25 is the fast one (starts every 5 samples map to
        // the fast grid); slower: the fast flight at a = 0.8 is the slow one; larger: the flight
        // at b = 1.25 is the same path 1.25 times larger in the same time, and back at b = 0.8.
        for (from, to, s) in [
            (&slow, &fast, sc(1.25, 1.0)),
            (&fast, &slow, sc(0.8, 1.0)),
            (&slow, &large, sc(1.0, 1.25)),
            (&large, &slow, sc(1.0, 0.8)),
        ] {
            let (n, df, dw, dl) = scaled_against(from, to, s, 60);
            eprintln!(
                "{s:?}: {n} windows, max diff f {df:.2e} m/s², w {dw:.2e} rad/s, label {dl:.2e} m"
            );
            assert!(n >= 20, "{s:?}: only {n} windows compared");
            assert!(df < TOL_F, "{s:?}: specific force differs by {df} m/s²");
            assert!(dw < TOL_W, "{s:?}: angular rate differs by {dw} rad/s");
            assert!(dl < TOL_LABEL, "{s:?}: label differs by {dl} m");
        }
        // The comparison can fail: the unscaled slow windows against the fast ones differ by far
        // more than the tolerances (0.85 m of the 3.4 m travelled per second; the snake's
        // accelerations and rates), and so does scaling f without taking gravity out.
        let plain = windows(&slow, 0, 60);
        let fast_w = windows(&fast, 0, 1);
        let (mut df, mut dl) = (0f64, 0f64);
        for w in &plain {
            if let Some(r) = fast_w.iter().find(|r| r.start * 5 == w.start * 4) {
                let (f, _, l) = differences(w, r);
                (df, dl) = (df.max(f), dl.max(l));
            }
        }
        eprintln!("unscaled: f {df:.2e} m/s², label {dl:.2e} m");
        assert!(df > 20.0 * TOL_F && dl > 20.0 * TOL_LABEL, "{df} {dl}");
        let aug = scaled_windows(&slow, 0, 60, sc(1.25, 1.0)).unwrap();
        let w = &aug[3];
        let naive_fz = 1.25f64.powi(2) * w.input[2][0] as f64;
        let r = fast_w.iter().find(|r| r.start * 5 == w.start * 4).unwrap();
        assert!((naive_fz - r.input[2][0] as f64).abs() > 1.0);
    }

    #[test]
    fn unit_scale_is_the_recorded_windows_and_bad_input_is_an_error() {
        let slow = flight(1.0, 1.0);
        let (a, b) = (
            windows(&slow, 0, 60),
            scaled_windows(&slow, 0, 60, Scaling::RECORDED).unwrap(),
        );
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(&b) {
            assert_eq!((x.start, x.input, x.disp_h), (y.start, y.input, y.disp_h));
        }
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY, 10.0] {
            for s in [sc(bad, 1.0), sc(1.0, bad)] {
                assert!(matches!(
                    scaled_windows(&slow, 0, 60, s),
                    Err(TimeScaleError::BadScale(_))
                ));
            }
        }
        let mut car = slow.clone();
        car.reference.iter_mut().for_each(|r| r.att = None);
        let e = scaled_windows(&car, 0, 60, sc(1.25, 1.0)).unwrap_err();
        assert_eq!(e, TimeScaleError::NoAttitude("speed-1-size-1".into()));
        assert!(e.to_string().contains("reference attitude"));
        // Each window's stretch lies inside the recording: a = 1.25 spans 149 samples.
        let fast = scaled_windows(&slow, 0, 60, sc(1.25, 1.0)).unwrap();
        let last = fast.last().unwrap();
        assert!(last.start + 149 < slow.imus[0].samples.len());
        assert!((last.t_b - last.t_a - 1.25 * 119.0 / RATE_HZ).abs() < 1e-9);
    }

    #[test]
    fn the_label_frame_is_the_heading_with_a_reference_attitude_else_the_chord() {
        let quad = flight(1.0, 1.0);
        let mut car = quad.clone();
        car.reference.iter_mut().for_each(|r| r.att = None);
        for w in windows(&quad, 0, 120) {
            assert_eq!(reference_frame(&quad, w.t_a), LabelFrame::Heading);
            // The label is the displacement in the reference's heading at the start.
            let psi = reference_heading(&quad, w.t_a).unwrap();
            assert!(wrap_pi(w.psi_a - psi).abs() < 1e-12);
        }
        for w in windows(&car, 0, 120) {
            assert_eq!(reference_frame(&car, w.t_a), LabelFrame::Chord);
            // In the chord: all of it forward, none lateral.
            assert!(w.disp_h.y.abs() < 1e-9 && (w.disp_h.x - w.d).abs() < 1e-9);
        }
    }
}
