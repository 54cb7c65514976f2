//! Navigator → MAVLink: the pose as VISION_POSITION_ESTIMATE or ODOMETRY, the daemon's HEARTBEAT.
//! (The autopilot's side of the decoder's scalings is the simulator's: `mqnav_sim::encode`.)

use super::pose::{triangle_index, PoseEstimate};
use crate::frames::Vec3;
use crate::nav::navigator::PoseView;
use mavlink::dialects::ardupilotmega::{self as ap, MavMessage};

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
