//! Labelled training and test windows of a recording (PROTOCOL.md, "Windows"; the labels are
//! described in [`crate::mqn::window`]).

use super::{interpolate_reference, FlightPath};
use crate::frames::{wrap_pi, Vec3};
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

/// Build the labelled windows of one IMU of a path with the given stride. Windows whose span is
/// not covered by the reference are skipped.
pub fn windows(path: &FlightPath, imu_index: usize, stride: usize) -> Vec<Window> {
    let imu = &path.imus[imu_index];
    let s = &imu.samples;
    let mut out = Vec::new();
    let mut start = 0;
    while start + WINDOW <= s.len() {
        let (t_a, t_b) = (s[start].t, s[start + WINDOW - 1].t);
        if let (Some(pa), Some(pb)) = (
            interpolate_reference(&path.reference, t_a),
            interpolate_reference(&path.reference, t_b),
        ) {
            let dp = pb - pa;
            let course = dp.y.atan2(dp.x);
            let psi_a = reference_heading(path, t_a).unwrap_or(course);
            let input = pack(&s[start..start + WINDOW]);
            out.push(Window {
                start,
                t_a,
                t_b,
                input,
                d: dp.xy().norm(),
                dh: -dp.z,
                disp_h: ned_to_heading(&dp, psi_a),
                psi_a,
            });
        }
        start += stride;
    }
    out
}
