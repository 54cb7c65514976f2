//! IMU time, the one owner of it: the navigator runs on the autopilot's IMU clock (`time_usec`,
//! µs since it booted) plus an offset that only changes when that clock restarts (an autopilot
//! reboot) or jumps far ahead of real time, so the estimator's time never goes backwards and its
//! state survives the reboot.

/// How far the autopilot's IMU clock may run ahead of the host's between two messages, s,
/// before it is taken as re-based rather than as a silence to bridge.
const MAX_CLOCK_LEAD_S: f64 = 10.0;

/// How far a fix's or an attitude's own time may lie behind and ahead of the last IMU sample's
/// and still be taken as on the IMU clock, s: fixes arrive 0.06–0.3 s after their time
/// (ArduPilot SITL), and a message may be sent just before the IMU sample of its instant.
/// Beyond, it is on another clock (PX4's GPS_RAW_INT may carry UNIX time) or from another boot.
const MAX_STAMP_BEHIND_S: f64 = 5.0;
const MAX_STAMP_AHEAD_S: f64 = 0.5;

/// The autopilot's IMU clock mapped onto the navigator's.
#[derive(Debug, Clone, Copy, Default)]
pub struct ImuClock {
    /// nav time = autopilot IMU time + offset.
    offset: f64,
    last_nav_t: Option<f64>,
    /// Host times of the last two IMU messages (the previous one measures a reboot's gap).
    host_at_last_imu: f64,
    host_at_prev_imu: f64,
}

/// One sample's time on the navigator's clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mapped {
    pub t: f64,
    /// The navigator time of the sample before.
    pub prev: Option<f64>,
    /// The clock went back (a reboot): the gap bridged, s.
    pub restarted_gap_s: Option<f64>,
    /// The clock jumped ahead of real time and was re-based: the jump, s.
    pub rebased_jump_s: Option<f64>,
}

impl ImuClock {
    /// An IMU message arrived at host time `now` (whether or not it produced samples).
    pub fn imu_message(&mut self, now: f64) {
        self.host_at_prev_imu = self.host_at_last_imu;
        self.host_at_last_imu = now;
    }

    /// The last sample's navigator time.
    pub fn last(&self) -> Option<f64> {
        self.last_nav_t
    }

    /// Navigator time of a stamp on the autopilot's current boot clock, s (another message's,
    /// e.g. SCALED_PRESSURE's `time_boot_ms`).
    pub fn nav_time(&self, raw_t: f64) -> f64 {
        raw_t + self.offset
    }

    /// A message's own time `raw_t` (s, the autopilot's clock) on the navigator's clock, where it
    /// is plausibly the IMU clock (see [`MAX_STAMP_BEHIND_S`]); None before the first sample.
    pub fn stamp(&self, raw_t: f64) -> Option<f64> {
        let last = self.last_nav_t?;
        let t = self.nav_time(raw_t);
        (t >= last - MAX_STAMP_BEHIND_S && t <= last + MAX_STAMP_AHEAD_S).then_some(t)
    }

    /// The autopilot's clock as we track it, s: its last IMU time plus the host time since.
    pub fn autopilot_clock_s(&self, now: f64, last_imu_time: Option<f64>) -> f64 {
        match last_imu_time {
            Some(t) => t + (now - self.host_at_last_imu).max(0.0),
            None => now,
        }
    }

    /// Map a sample stamped `raw_t` on the autopilot's clock, received at host time `now`; `None`:
    /// out of order (dropped).
    pub fn map(&mut self, now: f64, raw_t: f64, imu_rate_hz: f64) -> Option<Mapped> {
        let mut t = raw_t + self.offset;
        let prev = self.last_nav_t;
        let mut restarted_gap_s = None;
        let mut rebased_jump_s = None;
        if let Some(last) = prev {
            if t <= last {
                if last - t <= 1.0 {
                    return None;
                }
                // The clock restarted: carry on from where we were, across the host time that
                // passed. At least the new clock's own reading has passed since the reboot (a
                // replay in lockstep has no host time to measure).
                let gap = (now - self.host_at_prev_imu)
                    .max(raw_t)
                    .max(1.0 / imu_rate_hz);
                self.offset = last + gap - raw_t;
                t = raw_t + self.offset;
                restarted_gap_s = Some(gap);
            }
            // A clock that ran ahead of real time (a corrupt or re-based timestamp): bridge only
            // what the host saw pass, never years of "gap".
            let host_gap = (now - self.host_at_prev_imu).max(1.0 / imu_rate_hz);
            if t - last > host_gap + MAX_CLOCK_LEAD_S {
                self.offset = last + host_gap - raw_t;
                let jumped = t - last;
                t = raw_t + self.offset;
                rebased_jump_s = Some(jumped);
            }
        }
        self.last_nav_t = Some(t);
        Some(Mapped {
            t,
            prev,
            restarted_gap_s,
            rebased_jump_s,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reboot_continues_the_navigator_clock_across_the_host_gap() {
        let mut c = ImuClock::default();
        for k in 0..3 {
            c.imu_message(k as f64 * 0.01);
            let m = c
                .map(k as f64 * 0.01, 50.0 + k as f64 * 0.01, 100.0)
                .unwrap();
            assert_eq!(m.restarted_gap_s, None);
        }
        // Back to 0.1 s on its clock, 2 s later on ours.
        c.imu_message(2.02);
        let m = c.map(2.02, 0.1, 100.0).unwrap();
        let gap = m.restarted_gap_s.unwrap();
        assert!((gap - 2.0).abs() < 1e-9, "{gap}");
        assert!((m.t - (50.02 + 2.0)).abs() < 1e-9, "{m:?}");
        // A small step back is a reordering, not a reboot.
        c.imu_message(2.03);
        assert_eq!(c.map(2.03, 0.05, 100.0), None);
        // A fix stamped 0.2 s before the last sample on the new boot's clock maps with the new
        // offset; one from the old boot's clock, or in UNIX time, is not on the IMU clock.
        assert!((c.stamp(0.1 - 0.2).unwrap() - (m.t - 0.2)).abs() < 1e-9);
        assert_eq!(c.stamp(50.0), None);
        assert_eq!(c.stamp(1.7e9), None);
        assert_eq!(c.stamp(f64::NAN), None);
    }

    #[test]
    fn a_jump_ahead_of_real_time_is_rebased() {
        let mut c = ImuClock::default();
        c.imu_message(0.0);
        c.map(0.0, 1.0, 100.0).unwrap();
        c.imu_message(0.01);
        let m = c.map(0.01, 1e9, 100.0).unwrap();
        assert!(m.rebased_jump_s.unwrap() > 1e8);
        assert!((m.t - 1.01).abs() < 1e-6, "{m:?}");
    }
}
