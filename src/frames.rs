//! Frames, units and sample types: the project's conventions, stated once.
//!
//! * **Body frame b: FRD** — x forward, y right, z down. Loaders convert every sensor to it
//!   (the Movella DOT's native FLU frame becomes FRD by negating y and z).
//! * **Navigation frame n: NED** — local-level north, east, down about a geodetic origin.
//!   Positions are metres from the origin in that tangent plane ([`Origin`] converts to latitude,
//!   longitude and height for gravity and earth rate).
//! * **Units: SI** — m, s, m/s, m/s², rad, rad/s. Degrees exist only at the file and wire edges.
//! * **Specific force** f_b is what an accelerometer measures: about (0, 0, −g) at rest in FRD.
//! * **Time**: seconds (f64) since the start of the recording; microseconds (u64) only where a wire
//!   format (MAVLink) carries them.
//! * **Attitude**: the rotation C_b^n (body to NED) as a unit quaternion; Euler angles are
//!   roll φ, pitch θ, yaw ψ in the aerospace 3-2-1 order, ψ clockwise from north.
//! * All state is f64.

use nalgebra::{UnitQuaternion, Vector3};

pub type Vec3 = Vector3<f64>;
pub type Quat = UnitQuaternion<f64>;

/// One IMU sample in the body frame (FRD, SI).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuSample {
    /// Seconds since the start of the recording.
    pub t: f64,
    /// Specific force, m/s², FRD.
    pub f_b: Vec3,
    /// Angular rate, rad/s, FRD.
    pub w_b: Vec3,
}

/// Euler angles (3-2-1), radians; yaw clockwise from north.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Euler {
    pub roll: f64,
    pub pitch: f64,
    pub yaw: f64,
}

impl Euler {
    /// C_b^n for these angles.
    pub fn to_quat(self) -> Quat {
        // nalgebra's from_euler_angles(roll, pitch, yaw) is R = Rz(yaw)·Ry(pitch)·Rx(roll): the
        // 3-2-1 body-to-navigation rotation of Groves eq. 2.22 (transposed DCM C_n^b).
        Quat::from_euler_angles(self.roll, self.pitch, self.yaw)
    }

    pub fn from_quat(q: &Quat) -> Self {
        let (roll, pitch, yaw) = q.euler_angles();
        Self { roll, pitch, yaw }
    }
}

/// One reference (ground-truth) sample in NED, SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefSample {
    /// Seconds since the start of the recording, on the reference clock.
    pub t: f64,
    /// Position, m, NED about the dataset's origin.
    pub p_n: Vec3,
    /// Attitude of the body, where the dataset records one.
    pub att: Option<Euler>,
}

/// Wrap an angle to (−π, π].
pub fn wrap_pi(a: f64) -> f64 {
    let mut x =
        (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI;
    if x <= -std::f64::consts::PI {
        x += 2.0 * std::f64::consts::PI;
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn yaw_90_maps_body_x_to_east() {
        let q = Euler {
            roll: 0.0,
            pitch: 0.0,
            yaw: FRAC_PI_2,
        }
        .to_quat();
        let v = q * Vec3::x();
        assert!((v - Vec3::y()).norm() < 1e-12, "{v}");
    }

    #[test]
    fn pitch_up_raises_nose() {
        // Positive pitch: body x points up, i.e. toward −D.
        let q = Euler {
            roll: 0.0,
            pitch: 0.3,
            yaw: 0.0,
        }
        .to_quat();
        let v = q * Vec3::x();
        assert!(v.z < 0.0 && (v.z + 0.3f64.sin()).abs() < 1e-12);
    }

    #[test]
    fn euler_round_trip() {
        let e = Euler {
            roll: 0.2,
            pitch: -0.4,
            yaw: 2.9,
        };
        let back = Euler::from_quat(&e.to_quat());
        assert!((e.roll - back.roll).abs() < 1e-12);
        assert!((e.pitch - back.pitch).abs() < 1e-12);
        assert!((e.yaw - back.yaw).abs() < 1e-12);
    }

    #[test]
    fn wrap() {
        assert!((wrap_pi(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
        assert!((wrap_pi(-0.5) + 0.5).abs() < 1e-15);
    }
}
