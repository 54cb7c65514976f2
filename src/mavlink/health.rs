//! The periodic health snapshot: rates and counters over the window since the previous one,
//! and the line the daemon logs.

use crate::mavlink::decode::AutopilotKind;

/// A snapshot for the periodic health line.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Health {
    pub mode: &'static str,
    pub autopilot: Option<AutopilotKind>,
    pub imu_hz: f64,
    pub gnss_hz: f64,
    pub baro_hz: f64,
    pub pose_hz: f64,
    pub horizontal_sigma_m: Option<f64>,
    /// Mean normalised innovation squared of the filter's accepted updates since the last line
    /// (about the measurement dimension, 3, when the filter is consistent).
    pub nis: Option<f64>,
    pub gnss_rejected: u64,
    /// Receiver velocities without an accuracy (not fused) and barometer readings refused.
    pub gnss_velocity_refused: u64,
    pub baro_refused: u64,
    pub frames_lost: u64,
    /// Frames refused by the signing policy: unsigned, a signature not of our key, replayed.
    pub unsigned_rejected: u64,
    pub bad_signature_rejected: u64,
    pub replayed_rejected: u64,
    pub imu_gaps: u64,
    pub withheld: u64,
    pub silent_s: f64,
}

impl std::fmt::Display for Health {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let opt = |x: Option<f64>, d: usize| x.map_or("-".into(), |v| format!("{v:.d$}"));
        write!(
            f,
            "mode={} ap={} imu={:.0}Hz gnss={:.1}Hz baro={:.1}Hz pose={:.1}Hz sigma_h={}m nis={} rejected={} vel_refused={} baro_refused={} lost_frames={} unsigned_rejected={} bad_signature_rejected={} replayed_rejected={} imu_gaps={} withheld={} silent={:.1}s",
            self.mode.replace(' ', "-"),
            self.autopilot
                .map_or("none".into(), |k| format!("{k:?}").to_lowercase()),
            self.imu_hz,
            self.gnss_hz,
            self.baro_hz,
            self.pose_hz,
            opt(self.horizontal_sigma_m, 1),
            opt(self.nis, 2),
            self.gnss_rejected,
            self.gnss_velocity_refused,
            self.baro_refused,
            self.frames_lost,
            self.unsigned_rejected,
            self.bad_signature_rejected,
            self.replayed_rejected,
            self.imu_gaps,
            self.withheld,
            self.silent_s,
        )
    }
}

/// The running totals a health window is measured from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Counts {
    pub imu_messages: u64,
    pub gnss_messages: u64,
    pub baro_messages: u64,
    /// Poses and ODOMETRY sent.
    pub poses: u64,
    /// The filter's sum of NIS over its accepted updates, and their number.
    pub nis_sum: f64,
    pub nis_updates: u64,
}

/// The start of the current window: when, and the totals then.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HealthWindow {
    pub t: f64,
    pub counts: Counts,
}

/// The rates since the window's start (the first call opens a window at `now`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rates {
    pub imu_hz: f64,
    pub gnss_hz: f64,
    pub baro_hz: f64,
    pub pose_hz: f64,
    pub nis: Option<f64>,
}

impl HealthWindow {
    /// Rates from `start` (None: a window opening now) to `now`, and the next window.
    pub fn rates(start: Option<HealthWindow>, now: f64, c: Counts) -> (Rates, HealthWindow) {
        let w = start.unwrap_or(HealthWindow { t: now, counts: c });
        let dt = (now - w.t).max(1e-9);
        let n = c.nis_updates.saturating_sub(w.counts.nis_updates);
        let rates = Rates {
            imu_hz: c.imu_messages.saturating_sub(w.counts.imu_messages) as f64 / dt,
            gnss_hz: c.gnss_messages.saturating_sub(w.counts.gnss_messages) as f64 / dt,
            baro_hz: c.baro_messages.saturating_sub(w.counts.baro_messages) as f64 / dt,
            pose_hz: c.poses.saturating_sub(w.counts.poses) as f64 / dt,
            nis: (n > 0).then(|| (c.nis_sum - w.counts.nis_sum) / n as f64),
        };
        (rates, HealthWindow { t: now, counts: c })
    }
}
