//! Labelled training and test windows of a recording (PROTOCOL.md, "Windows"; the labels are
//! described in [`crate::mqn::window`]).

use super::{interpolate_reference, FlightPath};
use crate::frames::{wrap_pi, ImuSample, Vec3};
use crate::mqn::window::{ned_to_heading, pack, WINDOW};

/// One labelled window.
#[derive(Debug, Clone)]
pub struct Window {
    /// Index of the first IMU sample in the stream.
    pub start: usize,
    pub t_a: f64,
    pub t_b: f64,
    /// Channel-major input: [f_x, f_y, f_z, w_x, w_y, w_z] × WINDOW, FRD, m/s² and rad/s.
    pub input: [[f32; WINDOW]; 6],
    pub d: f64,
    pub dh: f64,
    pub disp_h: Vec3,
    pub psi_a: f64,
}

/// Heading of the reference at t (circular interpolation), where the reference has attitude.
pub fn reference_heading(path: &FlightPath, t: f64) -> Option<f64> {
    let r = &path.reference;
    let i = r.partition_point(|s| s.t <= t);
    if i == 0 || i >= r.len() {
        return None;
    }
    let (a, b) = (r[i - 1].att?, r[i].att?);
    let w = (t - r[i - 1].t) / (r[i].t - r[i - 1].t);
    Some(wrap_pi(a.yaw + wrap_pi(b.yaw - a.yaw) * w))
}

/// Build the labelled windows of one IMU of a path with the given stride, labelled from the
/// reference. Windows whose span is not covered by the reference are skipped.
pub fn windows(path: &FlightPath, imu_index: usize, stride: usize) -> Vec<Window> {
    label_windows(&path.imus[imu_index].samples, stride, |_, t_a, t_b| {
        reference_label(path, t_a, t_b)
    })
}

/// The reference's label of the window from `t_a` to `t_b`: its NED displacement and the heading
/// at t_a (the reference's, else the course over the window); None where the reference does not
/// cover the span.
pub fn reference_label(path: &FlightPath, t_a: f64, t_b: f64) -> Option<(Vec3, f64)> {
    let pa = interpolate_reference(&path.reference, t_a)?;
    let pb = interpolate_reference(&path.reference, t_b)?;
    let dp = pb - pa;
    let psi_a = reference_heading(path, t_a).unwrap_or(dp.y.atan2(dp.x));
    Some((dp, psi_a))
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
            out.push(Window {
                start,
                t_a,
                t_b,
                input: pack(&s[start..start + WINDOW]),
                d: dp.xy().norm(),
                dh: -dp.z,
                disp_h: ned_to_heading(&dp, psi_a),
                psi_a,
            });
        }
        start += stride.max(1);
    }
    out
}
