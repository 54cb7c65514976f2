//! The network's input window (PROTOCOL.md, "Windows") and the heading frame its outputs are
//! resolved in. The labelled windows of a recording are built in [`crate::dataset::windows`].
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

use crate::frames::Vec3;

/// The IMU rate the networks run at (every loader resamples onto it, and `mqnavd` resamples the
/// autopilot's stream onto it), Hz.
pub const RATE_HZ: f64 = 120.0;

/// Samples per window (1 s at [`RATE_HZ`]).
pub const WINDOW: usize = 120;
/// Training stride (half a window); test windows do not overlap (stride = WINDOW).
pub const TRAIN_STRIDE: usize = 60;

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
