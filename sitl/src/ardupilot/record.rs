//! What the driver hears from the autopilot, recorded as it arrives: the simulator's truth
//! (SIMSTATE), ArduPilot's own estimate (GLOBAL_POSITION_INT), its origin, modes, parameters,
//! command acknowledgements, STATUSTEXTs, and any pose it forwards from mqnavd. Sans-IO: fed
//! decoded frames.
//!
//! Time: one monotonic flight clock, the autopilot's boot clock (from the timestamped messages
//! ATTITUDE, GLOBAL_POSITION_INT, SYSTEM_TIME, RAW_IMU) continued across reboots. SIMSTATE has
//! no timestamp: it is stamped with the latest boot time heard, which at the 50 Hz the flight
//! asks for is at most one stream period (20 ms, 0.09 m at 4.5 m/s) late.

use mavlink::dialects::ardupilotmega::*;
use mavlink::MavHeader;
use mqnav::earth::Geodetic;
use std::collections::HashMap;

/// The simulator's truth at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    pub t: f64,
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Roll, pitch, yaw, rad.
    pub rpy: [f32; 3],
    /// The simulated specific force in the body frame (FRD), m/s²: what a noise-free,
    /// bias-free accelerometer reads.
    pub f_b: [f32; 3],
}

/// ArduPilot's estimate at one instant (GLOBAL_POSITION_INT).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ApFix {
    pub t: f64,
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Above home, m.
    pub rel_alt_m: f64,
}

/// A pose as mqnavd sent it (VISION_POSITION_ESTIMATE), on the flight clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// The sample time it carries (`usec`), flight clock, s.
    pub t: f64,
    /// NED about the EKF origin, m.
    pub p: [f64; 3],
    /// Variances at covariance indices 0, 1, 6, 11 (NN, NE, EE, DD), m².
    pub cov: [f64; 4],
    pub rpy: [f32; 3],
    pub reset_counter: u8,
}

impl Pose {
    pub fn from_vpe(t: f64, v: &VISION_POSITION_ESTIMATE_DATA) -> Self {
        Self {
            t,
            p: [v.x as f64, v.y as f64, v.z as f64],
            cov: [0, 1, 6, 11].map(|i| v.covariance[i] as f64),
            rpy: [v.roll, v.pitch, v.yaw],
            reset_counter: v.reset_counter,
        }
    }
}

#[derive(Debug, Clone, Default)]
pub struct Record {
    pub autopilot_system: Option<u8>,
    /// Reboots seen (the boot clock went back).
    pub boots: u32,
    /// Flight time at the start of the current boot, s.
    base_s: f64,
    /// Latest boot time heard, s.
    boot_s: f64,
    pending_boot: bool,
    pub truth: Vec<Truth>,
    pub ap: Vec<ApFix>,
    /// ATTITUDE: (flight time, roll, pitch, yaw rad).
    pub ap_att: Vec<(f64, [f32; 3])>,
    /// LOCAL_POSITION_NED, latest.
    pub local_ned: Option<[f32; 3]>,
    pub origin: Option<Geodetic>,
    pub params: HashMap<String, f32>,
    pub acks: Vec<(MavCmd, MavResult)>,
    /// (flight time, severity, text) from the autopilot.
    pub statustexts: Vec<(f64, MavSeverity, String)>,
    /// Mode changes: (flight time, custom_mode, armed).
    pub modes: Vec<(f64, u32, bool)>,
    /// Poses mqnavd's frames forwarded to us by the autopilot (component 197), if any.
    pub poses: Vec<Pose>,
    /// GPS_RAW_INT fix type, latest.
    pub gps_fix_type: u8,
    /// EKF_STATUS_REPORT flags, latest.
    pub ekf_flags: u16,
    /// (flight time, flags) at each change of the EKF_STATUS_REPORT flags: what the autopilot
    /// says of its own solution (e.g. across a reboot, while its GPS checks run).
    pub ekf_flag_changes: Vec<(f64, u16)>,
}

/// ArduCopter's custom modes used here.
pub mod mode {
    pub const GUIDED: u32 = 4;
    pub const LAND: u32 = 9;
}

impl Record {
    /// The flight clock now, s.
    pub fn now(&self) -> f64 {
        self.base_s + self.boot_s
    }

    /// The link was re-opened after a reboot: the next boot time heard starts a new boot.
    pub fn new_boot(&mut self) {
        self.pending_boot = true;
    }

    fn boot_time(&mut self, s: f64) {
        // Back by more than a second: a reboot (a frame late by a few ms is not). The re-open's
        // mark is taken either way: left behind, it made the next frame a second boot and moved
        // the clock on by that boot's first reading (2.4 s in SITL).
        let reopened = std::mem::take(&mut self.pending_boot);
        if s + 1.0 < self.boot_s || reopened {
            self.base_s += self.boot_s;
            self.boots += 1;
            self.boot_s = s;
        } else {
            self.boot_s = self.boot_s.max(s);
        }
    }

    /// The flight time of a boot-clock stamp of the current boot.
    pub fn flight_time(&self, boot_s: f64) -> f64 {
        self.base_s + boot_s
    }

    pub fn armed(&self) -> bool {
        self.modes.last().is_some_and(|m| m.2)
    }

    pub fn mode(&self) -> Option<u32> {
        self.modes.last().map(|m| m.1)
    }

    /// Whether any STATUSTEXT so far contains `needle` (case-insensitive).
    pub fn said(&self, needle: &str) -> bool {
        let n = needle.to_lowercase();
        self.statustexts
            .iter()
            .any(|s| s.2.to_lowercase().contains(&n))
    }

    pub fn on_message(&mut self, h: &MavHeader, m: &MavMessage) {
        let from_autopilot = h.component_id == 1;
        match m {
            MavMessage::HEARTBEAT(hb) if from_autopilot => {
                if self.autopilot_system.is_none() {
                    self.autopilot_system = Some(h.system_id as u8);
                }
                let armed = hb
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                if self.modes.last().map(|x| (x.1, x.2)) != Some((hb.custom_mode, armed)) {
                    self.modes.push((self.now(), hb.custom_mode, armed));
                }
            }
            MavMessage::ATTITUDE(a) => {
                self.boot_time(a.time_boot_ms as f64 * 1e-3);
                self.ap_att.push((self.now(), [a.roll, a.pitch, a.yaw]));
            }
            MavMessage::SYSTEM_TIME(s) => self.boot_time(s.time_boot_ms as f64 * 1e-3),
            MavMessage::RAW_IMU(r) => self.boot_time(r.time_usec as f64 * 1e-6),
            MavMessage::GLOBAL_POSITION_INT(g) => {
                self.boot_time(g.time_boot_ms as f64 * 1e-3);
                self.ap.push(ApFix {
                    t: self.now(),
                    lat_deg: g.lat as f64 * 1e-7,
                    lon_deg: g.lon as f64 * 1e-7,
                    rel_alt_m: g.relative_alt as f64 * 1e-3,
                });
            }
            MavMessage::SIMSTATE(s) => self.truth.push(Truth {
                t: self.now(),
                lat_deg: s.lat as f64 * 1e-7,
                lon_deg: s.lng as f64 * 1e-7,
                rpy: [s.roll, s.pitch, s.yaw],
                f_b: [s.xacc, s.yacc, s.zacc],
            }),
            MavMessage::LOCAL_POSITION_NED(l) => {
                self.boot_time(l.time_boot_ms as f64 * 1e-3);
                self.local_ned = Some([l.x, l.y, l.z]);
            }
            MavMessage::GPS_GLOBAL_ORIGIN(o) => {
                self.origin = Some(Geodetic::from_degrees(
                    o.latitude as f64 * 1e-7,
                    o.longitude as f64 * 1e-7,
                    o.altitude as f64 * 1e-3,
                ))
            }
            MavMessage::GPS_RAW_INT(g) => self.gps_fix_type = g.fix_type as u8,
            MavMessage::EKF_STATUS_REPORT(e) => {
                let flags = e.flags.bits();
                if self.ekf_flag_changes.last().map(|c| c.1) != Some(flags) {
                    self.ekf_flag_changes.push((self.now(), flags));
                }
                self.ekf_flags = flags;
            }
            MavMessage::PARAM_VALUE(p) => {
                if let Ok(name) = p.param_id.to_str() {
                    self.params
                        .insert(name.trim_end_matches('\0').to_string(), p.param_value);
                }
            }
            MavMessage::COMMAND_ACK(a) => self.acks.push((a.command, a.result)),
            MavMessage::STATUSTEXT(s) if from_autopilot => {
                let text = String::from_utf8_lossy(&s.text[..])
                    .trim_end_matches('\0')
                    .to_string();
                self.statustexts.push((self.now(), s.severity, text));
            }
            MavMessage::VISION_POSITION_ESTIMATE(v) if h.component_id == 197 => {
                let t = self.flight_time(v.usec as f64 * 1e-6);
                self.poses.push(Pose::from_vpe(t, v));
            }
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn att(ms: u32) -> MavMessage {
        MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: ms,
            ..Default::default()
        })
    }

    #[test]
    fn the_flight_clock_continues_across_a_reboot() {
        let h = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        };
        let mut r = Record::default();
        r.on_message(&h, &att(5_000));
        r.on_message(&h, &att(7_500));
        assert_eq!(r.now(), 7.5);
        r.on_message(&h, &att(200));
        assert_eq!(r.boots, 1);
        assert!((r.now() - 7.7).abs() < 1e-9);
        r.on_message(&h, &att(1_200));
        assert!((r.now() - 8.7).abs() < 1e-9);
        // A late frame of the same boot (out of order by a few ms) does not count as a reboot.
        r.on_message(&h, &att(1_190));
        assert_eq!(r.boots, 1);
        // A reboot after the link was re-opened, whose clock also went back: one boot, the
        // clock continues from its first reading.
        r.new_boot();
        r.on_message(&h, &att(300));
        r.on_message(&h, &att(310));
        assert_eq!(r.boots, 2);
        assert!((r.now() - 9.01).abs() < 1e-9, "{}", r.now());
    }
}
