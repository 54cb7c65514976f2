//! Windows of IMU data and their labels (PROTOCOL.md, "Windows").
//!
//! A window is 120 consecutive IMU samples (1 s at 120 Hz) on the reference clock. Labels, from the
//! time-aligned reference interpolated at the first and last sample times t_a and t_b:
//! * `d`: horizontal distance ‖(ΔN, ΔE)‖, m;
//! * `dh`: change of height, −ΔD, m;
//! * `disp_h`: the displacement vector resolved in the **heading frame** at t_a: the NED frame turned
//!   about down by the heading ψ_a, so x is where the body's nose points (projected on the
//!   horizontal), y is to its right, z is down. Tail-first and sideways flight give negative or
//!   lateral components; a network that regresses this vector needs only ψ to navigate.
//! * `psi_a`: the heading ψ_a used, rad (reference heading where the dataset has one; otherwise
//!   the reference course over the window, so that for the RC car `disp_h` is course-aligned).

use crate::dataset::FlightPath;
use crate::frames::{wrap_pi, Vec3};
use crate::gnss::interpolate_reference;

/// Samples per window (1 s at 120 Hz).
pub const WINDOW: usize = 120;
/// Training stride (half a window); test windows do not overlap (stride = WINDOW).
pub const TRAIN_STRIDE: usize = 60;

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

/// The network's channel-major input [f_x f_y f_z w_x w_y w_z] × WINDOW from consecutive samples
/// (the first WINDOW of them; missing samples stay zero).
pub fn pack(samples: &[crate::frames::ImuSample]) -> [[f32; WINDOW]; 6] {
    let mut input = [[0f32; WINDOW]; 6];
    for (j, x) in samples.iter().take(WINDOW).enumerate() {
        for c in 0..3 {
            input[c][j] = x.f_b[c] as f32;
            input[3 + c][j] = x.w_b[c] as f32;
        }
    }
    input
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

/// Resolve a NED vector in the heading frame of heading ψ.
pub fn ned_to_heading(v: &Vec3, psi: f64) -> Vec3 {
    let (s, c) = psi.sin_cos();
    Vec3::new(c * v.x + s * v.y, -s * v.x + c * v.y, v.z)
}

/// Resolve a heading-frame vector in NED (the inverse of [`ned_to_heading`]).
pub fn heading_to_ned(v: &Vec3, psi: f64) -> Vec3 {
    let (s, c) = psi.sin_cos();
    Vec3::new(c * v.x - s * v.y, s * v.x + c * v.y, v.z)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heading_frame_round_trip_and_meaning() {
        // Heading east (ψ = 90°): moving east is straight ahead, moving north is to the left.
        let psi = std::f64::consts::FRAC_PI_2;
        let ahead = ned_to_heading(&Vec3::new(0.0, 2.0, 0.0), psi);
        assert!((ahead - Vec3::new(2.0, 0.0, 0.0)).norm() < 1e-12);
        let left = ned_to_heading(&Vec3::new(1.0, 0.0, 0.0), psi);
        assert!((left - Vec3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
        let v = Vec3::new(1.0, -2.0, 0.5);
        assert!((heading_to_ned(&ned_to_heading(&v, 0.7), 0.7) - v).norm() < 1e-12);
    }
}
