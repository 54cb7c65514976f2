//! Whether the autopilot says the vehicle is on the ground, sans-IO, by the MAVLink conventions:
//! EXTENDED_SYS_STATE's `landed_state` where the autopilot sends it, else HEARTBEAT's
//! MAV_MODE_FLAG_SAFETY_ARMED, since a multirotor does not fly disarmed. ArduCopter reports
//! ON_GROUND while `land_complete` holds (disarmed, or its land detector after a landing),
//! TAKEOFF and LANDING in those phases, IN_AIR otherwise (`GCS_MAVLINK_Copter::landed_state`);
//! PX4 from its land detector (`vehicle_land_detected`). What it says feeds the navigator's
//! [`GroundState`]: a multirotor's zero-velocity detector needs OnGround.

use crate::nav::aiding::zupt::GroundState;
use mavlink::dialects::ardupilotmega::MavLandedState;

/// The armed flag and the landed state last heard, at navigator time.
#[derive(Debug, Clone, Copy)]
pub struct GroundStateTracker {
    /// Either one older than this is not taken, s.
    timeout_s: f64,
    armed: Option<(f64, bool)>,
    landed: Option<(f64, MavLandedState)>,
}

impl GroundStateTracker {
    pub fn new(timeout_s: f64) -> Self {
        Self {
            timeout_s,
            armed: None,
            landed: None,
        }
    }

    /// A HEARTBEAT at time t: armed or not.
    pub fn armed(&mut self, t: f64, armed: bool) -> GroundState {
        self.armed = Some((t, armed));
        self.state(t)
    }

    /// An EXTENDED_SYS_STATE at time t.
    pub fn landed(&mut self, t: f64, landed: MavLandedState) -> GroundState {
        self.landed = Some((t, landed));
        self.state(t)
    }

    /// What the autopilot says at time t. A landed state, where one was heard lately, decides
    /// (IN_AIR beside a disarmed flag is a contradiction: not on the ground); without one a
    /// disarmed vehicle is on the ground and an armed one unknown (it may be flying).
    pub fn state(&self, t: f64) -> GroundState {
        let landed = fresh(self.landed, t, self.timeout_s)
            .filter(|l| *l != MavLandedState::MAV_LANDED_STATE_UNDEFINED);
        match (fresh(self.armed, t, self.timeout_s), landed) {
            (_, Some(MavLandedState::MAV_LANDED_STATE_ON_GROUND)) => GroundState::OnGround,
            (_, Some(_)) => GroundState::Airborne,
            (Some(false), None) => GroundState::OnGround,
            (Some(true), None) | (None, None) => GroundState::Unknown,
        }
    }
}

/// A value heard at t0, if no more than `timeout_s` before t.
fn fresh<T>(heard: Option<(f64, T)>, t: f64, timeout_s: f64) -> Option<T> {
    heard.filter(|(t0, _)| t - t0 <= timeout_s).map(|(_, v)| v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use GroundState::*;
    use MavLandedState::*;

    #[test]
    fn the_landed_state_decides_and_the_armed_flag_stands_in_for_it() {
        let mut g = GroundStateTracker::new(3.0);
        assert_eq!(g.state(0.0), Unknown, "nothing heard");
        // Disarmed, no EXTENDED_SYS_STATE: on the ground; armed: maybe flying.
        assert_eq!(g.armed(1.0, false), OnGround);
        assert_eq!(g.armed(2.0, true), Unknown);
        // Armed on the pad, then the take-off and the flight.
        assert_eq!(g.landed(2.1, MAV_LANDED_STATE_ON_GROUND), OnGround);
        assert_eq!(g.landed(2.5, MAV_LANDED_STATE_TAKEOFF), Airborne);
        assert_eq!(g.landed(3.0, MAV_LANDED_STATE_IN_AIR), Airborne);
        assert_eq!(g.landed(9.0, MAV_LANDED_STATE_LANDING), Airborne);
        // Undefined (a vehicle that does not say): the armed flag again.
        assert_eq!(g.armed(9.5, false), Airborne, "LANDING heard 0.5 s ago");
        assert_eq!(g.landed(9.6, MAV_LANDED_STATE_UNDEFINED), OnGround);
        // In the air but disarmed: a contradiction, not on the ground.
        assert_eq!(g.landed(9.7, MAV_LANDED_STATE_IN_AIR), Airborne);
    }

    #[test]
    fn what_was_not_heard_lately_is_not_taken() {
        let mut g = GroundStateTracker::new(3.0);
        g.armed(0.0, true);
        assert_eq!(g.landed(0.0, MAV_LANDED_STATE_ON_GROUND), OnGround);
        assert_eq!(g.state(3.0), OnGround);
        // Both stale: unknown. HEARTBEATs go on (armed) but EXTENDED_SYS_STATE stopped: the
        // stale ON_GROUND is not taken.
        assert_eq!(g.state(3.1), Unknown);
        assert_eq!(g.armed(3.5, true), Unknown);
        // Disarmed without a landed state heard lately: on the ground.
        assert_eq!(g.armed(4.0, false), OnGround);
        assert_eq!(g.state(7.5), Unknown);
    }
}
