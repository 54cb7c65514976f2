//! Navigator → MAVLink: the pose as VISION_POSITION_ESTIMATE or ODOMETRY, the daemon's HEARTBEAT; and the
//! autopilot's side of the decoder's scalings (RAW_IMU, GPS_RAW_INT) for the simulated autopilots.

use super::decode::GnssReading;
use super::pose::{triangle_index, PoseEstimate};
use crate::frames::Vec3;
use crate::nav::navigator::PoseView;
use mavlink::dialects::ardupilotmega::{self as ap, MavMessage};

/// The autopilot's side of the scaling, for simulated autopilots (the replay harness, the tests,
/// the fuzzer): the inverse of [`super::imu_stream::from_scaled_imu`], rounded and saturated to i16 (milli-g,
/// milli-rad/s).
pub fn to_scaled_imu(f_b: &Vec3, w_b: &Vec3) -> ([i16; 3], [i16; 3]) {
    let q = |v: f64| (v * 1000.0).round().clamp(i16::MIN as f64, i16::MAX as f64) as i16;
    let a = f_b / super::imu_stream::G0;
    ([q(a.x), q(a.y), q(a.z)], [q(w_b.x), q(w_b.y), q(w_b.z)])
}

/// RAW_IMU as ArduPilot sends it (body FRD, SI in), the inverse of the decoder's scaling.
pub fn raw_imu(time_usec: u64, f_b: &Vec3, w_b: &Vec3) -> MavMessage {
    let ([xacc, yacc, zacc], [xgyro, ygyro, zgyro]) = to_scaled_imu(f_b, w_b);
    MavMessage::RAW_IMU(ap::RAW_IMU_DATA {
        time_usec,
        xacc,
        yacc,
        zacc,
        xgyro,
        ygyro,
        zgyro,
        ..Default::default()
    })
}

/// GPS_RAW_INT for a 3-D fix as a receiver reports it, the inverse of the decoder: h_acc/v_acc
/// in mm, eph/epv as the 1-σ in cm (what decoders without h_acc fall back to), ground speed and
/// course from the velocity (unknown: UINT16_MAX).
pub fn gps_raw_int(time_usec: u64, r: &GnssReading) -> MavMessage {
    let cm16 = |m: f64| (m * 100.0).round().clamp(0.0, u16::MAX as f64 - 1.0) as u16;
    let (vel, cog) = match r.vel_n {
        Some(v) => (
            cm16(v.xy().norm()),
            ((v.y.atan2(v.x).to_degrees().rem_euclid(360.0) * 100.0).round() as u32 % 36000) as u16,
        ),
        None => (u16::MAX, u16::MAX),
    };
    let mm = |m: f64| (m * 1000.0).round().clamp(0.0, u32::MAX as f64) as u32;
    let alt = (r.pos.h * 1e3).round() as i32;
    MavMessage::GPS_RAW_INT(ap::GPS_RAW_INT_DATA {
        time_usec,
        lat: (r.pos.lat.to_degrees() * 1e7).round() as i32,
        lon: (r.pos.lon.to_degrees() * 1e7).round() as i32,
        alt,
        eph: cm16(r.h_acc),
        epv: cm16(r.v_acc),
        vel,
        cog,
        fix_type: ap::GpsFixType::GPS_FIX_TYPE_3D_FIX,
        satellites_visible: 12,
        alt_ellipsoid: alt,
        h_acc: mm(r.h_acc),
        v_acc: mm(r.v_acc),
        ..Default::default()
    })
}

/// VISION_POSITION_ESTIMATE for a pose; `usec` on the sender's clock (µs).
pub fn vision_position_estimate(usec: u64, p: &PoseEstimate) -> MavMessage {
    MavMessage::VISION_POSITION_ESTIMATE(ap::VISION_POSITION_ESTIMATE_DATA {
        usec,
        x: p.position.x as f32,
        y: p.position.y as f32,
        z: p.position.z as f32,
        roll: p.attitude.roll as f32,
        pitch: p.attitude.pitch as f32,
        yaw: p.attitude.yaw as f32,
        covariance: p.covariance,
        reset_counter: p.reset_counter,
    })
}

/// ODOMETRY as ArduPilot accepts it (frame LOCAL_FRD, child BODY_FRD) and PX4 reads it: pose
/// from the pose estimate, velocity in the body frame with its covariance rotated there.
pub fn odometry(
    usec: u64,
    pose: &PoseEstimate,
    view: &PoseView,
    w_b: &Vec3,
    max_sigma: f64,
) -> MavMessage {
    let st = &view.state;
    let q = st.q;
    let c = q.to_rotation_matrix().into_inner();
    let v_b = c.transpose() * st.v_n;
    let pv_b = c.transpose() * view.p_vel * c;
    let mut vel_cov = [0f32; 21];
    for i in 0..3 {
        for k in i..3 {
            // Kept inside f32 (a variance of 1e12 m²/s² already says "do not use").
            vel_cov[triangle_index(i, k)] = pv_b[(i, k)].clamp(-1e12, 1e12) as f32;
        }
    }
    // Angular rates: the gyro's noise, finite so no autopilot reads it as "unknown".
    for i in 3..6 {
        vel_cov[triangle_index(i, i)] = 1e-4;
    }
    let rate = w_b - st.b_g;
    let sigma_h = ((pose.covariance[0] + pose.covariance[6]) as f64).sqrt();
    let quality = (100.0 * (1.0 - sigma_h / max_sigma)).clamp(1.0, 100.0) as i8;
    MavMessage::ODOMETRY(ap::ODOMETRY_DATA {
        time_usec: usec,
        x: pose.position.x as f32,
        y: pose.position.y as f32,
        z: pose.position.z as f32,
        q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
        vx: v_b.x as f32,
        vy: v_b.y as f32,
        vz: v_b.z as f32,
        rollspeed: rate.x as f32,
        pitchspeed: rate.y as f32,
        yawspeed: rate.z as f32,
        pose_covariance: pose.covariance,
        velocity_covariance: vel_cov,
        frame_id: ap::MavFrame::MAV_FRAME_LOCAL_FRD,
        child_frame_id: ap::MavFrame::MAV_FRAME_BODY_FRD,
        reset_counter: pose.reset_counter,
        estimator_type: ap::MavEstimatorType::MAV_ESTIMATOR_TYPE_VIO,
        quality,
    })
}
/// The daemon's own HEARTBEAT: an onboard controller (sent from component 197).
pub fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(ap::HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: ap::MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: ap::MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: ap::MavModeFlag::empty(),
        system_status: ap::MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// Our component id (MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY).
pub const COMPONENT_ID: u8 = 197;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vpe_carries_pose_covariance_and_reset_counter() {
        let pose = PoseEstimate {
            position: Vec3::new(1.0, 2.0, -3.0),
            attitude: crate::frames::Euler {
                roll: 0.1,
                pitch: 0.2,
                yaw: 0.3,
            },
            covariance: std::array::from_fn(|i| i as f32),
            reset_counter: 7,
        };
        match vision_position_estimate(123, &pose) {
            MavMessage::VISION_POSITION_ESTIMATE(v) => {
                assert_eq!(
                    (v.usec, v.x, v.y, v.z, v.reset_counter),
                    (123, 1.0, 2.0, -3.0, 7)
                );
                assert_eq!(v.covariance[20], 20.0);
            }
            other => panic!("{other:?}"),
        }
        match heartbeat() {
            MavMessage::HEARTBEAT(h) => {
                assert_eq!(h.mavtype, ap::MavType::MAV_TYPE_ONBOARD_CONTROLLER)
            }
            other => panic!("{other:?}"),
        }
    }
}
