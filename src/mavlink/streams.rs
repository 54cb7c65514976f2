//! What the companion asks of the autopilot: the message intervals of the streams it needs, and
//! the EKF origin, at a start, after a reboot, and again while they are unanswered.

use crate::mavlink::config::AutopilotSettings;
use crate::mavlink::decode::{BaroSource, ImuSource};
use mavlink::dialects::ardupilotmega::{self as ap};
use mavlink::MessageData;

/// A stream asked of the autopilot, with the count seen since the last request.
#[derive(Debug, Clone)]
struct Stream {
    id: u32,
    hz: f64,
    seen: u64,
}

/// One request: MAV_CMD_SET_MESSAGE_INTERVAL or MAV_CMD_REQUEST_MESSAGE with its two parameters.
pub type Request = (ap::MavCmd, [f32; 2]);

/// The streams and their request schedule.
#[derive(Debug, Clone)]
pub struct StreamRequests {
    streams: Vec<Stream>,
    interval_s: f64,
    last_request_host_t: f64,
    /// Ask for every stream and the origin at the next request (start, autopilot reboot).
    request_all: bool,
    imu_since_heartbeat: u64,
    /// The autopilot's heartbeats since the last request. The "no IMU for a heartbeat period"
    /// rule asks again only at the second: a heartbeat that arrives with the one that made the
    /// request, before the autopilot could answer it (a TCP link's first read, a sped-up SITL),
    /// repeated every request in the same millisecond (issue 13 defect 6). Counted in the
    /// autopilot's heartbeats, not host time, which an accelerated replay or SITL compresses.
    heartbeats_since_request: u64,
}

impl StreamRequests {
    pub fn new(imu_source: ImuSource, baro_source: BaroSource, a: &AutopilotSettings) -> Self {
        let imu_id = match imu_source {
            ImuSource::RawImu => ap::RAW_IMU_DATA::ID,
            ImuSource::ScaledImu => ap::SCALED_IMU_DATA::ID,
            ImuSource::ScaledImu2 => ap::SCALED_IMU2_DATA::ID,
            ImuSource::ScaledImu3 => ap::SCALED_IMU3_DATA::ID,
            ImuSource::HighresImu => ap::HIGHRES_IMU_DATA::ID,
        };
        let stream = |id, hz| Stream { id, hz, seen: 0 };
        let mut streams = vec![
            stream(imu_id, a.imu_rate_hz),
            stream(ap::GPS_RAW_INT_DATA::ID, a.gnss_rate_hz),
            stream(ap::ATTITUDE_DATA::ID, a.attitude_rate_hz),
            stream(ap::EXTENDED_SYS_STATE_DATA::ID, a.landed_state_rate_hz),
        ];
        // PX4's barometer rides on HIGHRES_IMU: asked for once, as the IMU.
        match baro_source.message_id() {
            Some(id) if id != imu_id => streams.push(stream(id, a.baro_rate_hz)),
            _ => {}
        }
        Self {
            streams,
            interval_s: a.request_interval_s,
            last_request_host_t: 0.0,
            request_all: true,
            imu_since_heartbeat: 0,
            heartbeats_since_request: 0,
        }
    }

    /// The streams asked for: message id and rate, Hz.
    pub fn asked(&self) -> Vec<(u32, f64)> {
        self.streams.iter().map(|s| (s.id, s.hz)).collect()
    }

    /// Count a message towards its stream.
    pub fn seen(&mut self, message_id: u32) {
        for s in &mut self.streams {
            if s.id == message_id {
                s.seen += 1;
            }
        }
    }

    pub fn imu_seen(&mut self) {
        self.imu_since_heartbeat += 1;
    }

    /// A HEARTBEAT of the autopilot: whether a whole heartbeat period passed without IMU (it
    /// rebooted and forgot the intervals, or never started them) since one that followed the
    /// last request, which asks for everything.
    pub fn heartbeat(&mut self) -> bool {
        self.heartbeats_since_request += 1;
        let silent = self.imu_since_heartbeat == 0 && self.heartbeats_since_request >= 2;
        self.imu_since_heartbeat = 0;
        if silent {
            self.request_all = true;
        }
        silent
    }

    /// Ask for everything at the next request (the autopilot rebooted).
    pub fn request_all(&mut self) {
        self.request_all = true;
    }

    /// The requests due at `now`: the streams running below half their rate since the last
    /// request (all of them after a start or reboot), and the origin while unknown. Returns them
    /// with the time of the next request.
    pub fn requests(&mut self, now: f64, origin_known: bool) -> (Vec<Request>, f64) {
        let elapsed = (now - self.last_request_host_t).max(1e-3);
        let all = std::mem::take(&mut self.request_all);
        let mut out = Vec::new();
        for s in &mut self.streams {
            if all || (s.seen as f64) < 0.5 * s.hz * elapsed {
                out.push((
                    ap::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                    [s.id as f32, (1e6 / s.hz) as f32],
                ));
            }
            s.seen = 0;
        }
        if !origin_known || all {
            out.push((
                ap::MavCmd::MAV_CMD_REQUEST_MESSAGE,
                [ap::GPS_GLOBAL_ORIGIN_DATA::ID as f32, 0.0],
            ));
        }
        self.last_request_host_t = now;
        self.heartbeats_since_request = 0;
        (out, now + self.interval_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_streams_below_half_their_rate_are_asked_again() {
        let mut r = StreamRequests::new(
            ImuSource::RawImu,
            BaroSource::ScaledPressure,
            &AutopilotSettings::default(),
        );
        let (first, next) = r.requests(0.0, false);
        assert_eq!(first.len(), 6, "every stream and the origin: {first:?}");
        assert_eq!(next, 5.0);
        // 5 s: IMU at its 120 Hz, GNSS at 1 Hz of 5, no ATTITUDE; the origin is known.
        for _ in 0..600 {
            r.seen(ap::RAW_IMU_DATA::ID);
        }
        for _ in 0..5 {
            r.seen(ap::GPS_RAW_INT_DATA::ID);
        }
        for _ in 0..50 {
            r.seen(ap::SCALED_PRESSURE_DATA::ID);
        }
        for _ in 0..25 {
            r.seen(ap::EXTENDED_SYS_STATE_DATA::ID);
        }
        let (again, _) = r.requests(5.0, true);
        let ids: Vec<f32> = again.iter().map(|(_, p)| p[0]).collect();
        assert_eq!(ids, vec![24.0, 30.0]);
    }

    #[test]
    fn px4s_barometer_is_asked_for_with_its_imu_and_only_once() {
        let mut r = StreamRequests::new(
            ImuSource::HighresImu,
            BaroSource::HighresImu,
            &AutopilotSettings::default(),
        );
        let (first, _) = r.requests(0.0, true);
        let ids: Vec<f32> = first.iter().map(|(_, p)| p[0]).collect();
        assert_eq!(
            ids,
            vec![105.0, 24.0, 30.0, 245.0, 49.0],
            "HIGHRES_IMU once, then the origin"
        );
    }

    #[test]
    fn heartbeats_queued_before_a_request_is_answered_do_not_repeat_it() {
        let mut r = StreamRequests::new(
            ImuSource::RawImu,
            BaroSource::None,
            &AutopilotSettings::default(),
        );
        // The first heartbeat asks (the companion's call); one read in the same burst, before
        // any IMU could answer, must not.
        r.heartbeat();
        r.requests(10.0, false);
        assert!(!r.heartbeat(), "the heartbeat right after a request");
        // A heartbeat period later without IMU: the autopilot forgot or refused.
        assert!(r.heartbeat());
        r.requests(11.0, false);
        r.heartbeat();
        r.imu_seen();
        assert!(!r.heartbeat(), "IMU arrived");
    }
}
