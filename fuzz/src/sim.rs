//! Valid seeds from the project's own encoders: a simulated autopilot (as in `src/companion.rs`'s
//! tests) flying level at constant velocity, its messages serialised with the `mavlink` crate.

use mavlink::dialects::ardupilotmega::{self as ap, MavMessage};
use mavlink::MavHeader;
use mqnav::earth::{self, Origin};
use mqnav::frames::{Euler, Vec3};
use mqnav::mavlink::tlog::{Frame, FrameVersion};

pub const SPEED: f64 = 3.0;
pub const YAW: f64 = 0.6;

/// What the simulated autopilot does.
#[derive(Debug, Clone, Copy)]
pub struct Flight {
    pub seconds: f64,
    /// Its IMU clock at the start, µs.
    pub boot_us: i64,
    /// GNSS stops at this flight time, s.
    pub gnss_until: f64,
    /// PX4 (HEARTBEAT autopilot PX4, HIGHRES_IMU) rather than ArduPilot (RAW_IMU).
    pub px4: bool,
    /// A TIMESYNC request every this many ticks (0: none).
    pub timesync_every: u64,
    /// The autopilot reboots (its clock restarts near zero) at this flight time.
    pub reboot_at: Option<f64>,
}

impl Default for Flight {
    fn default() -> Self {
        Self {
            seconds: 3.0,
            boot_us: 10_000_000,
            gnss_until: f64::INFINITY,
            px4: false,
            timesync_every: 0,
            reboot_at: None,
        }
    }
}

pub fn truth(t: f64) -> Vec3 {
    Vec3::new(SPEED * YAW.cos() * t, SPEED * YAW.sin() * t, -2.0)
}

pub fn heartbeat(px4: bool) -> MavMessage {
    MavMessage::HEARTBEAT(ap::HEARTBEAT_DATA {
        autopilot: if px4 {
            ap::MavAutopilot::MAV_AUTOPILOT_PX4
        } else {
            ap::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA
        },
        mavtype: ap::MavType::MAV_TYPE_QUADROTOR,
        ..Default::default()
    })
}

pub fn origin_msg(o: &Origin) -> MavMessage {
    let g = o.geo;
    MavMessage::GPS_GLOBAL_ORIGIN(ap::GPS_GLOBAL_ORIGIN_DATA {
        latitude: (g.lat.to_degrees() * 1e7).round() as i32,
        longitude: (g.lon.to_degrees() * 1e7).round() as i32,
        altitude: (g.h * 1e3).round() as i32,
        time_usec: 0,
    })
}

/// Messages with their flight time (s), 10-ms ticks: IMU at 100 Hz, ATTITUDE at 10 Hz,
/// GPS_RAW_INT at 5 Hz, HEARTBEAT at 1 Hz, the origin first.
pub fn messages(f: &Flight) -> Vec<(f64, MavMessage)> {
    let origin = Origin::protocol_default();
    let mut out = vec![(0.0, heartbeat(f.px4)), (0.0, origin_msg(&origin))];
    let g = earth::gravity(origin.geo.lat, 0.0);
    let q = Euler {
        roll: 0.0,
        pitch: 0.0,
        yaw: YAW,
    }
    .to_quat();
    let sf = q.inverse() * Vec3::new(0.0, 0.0, -g);
    let ticks = (f.seconds * 100.0) as u64;
    let mut boot = f.boot_us;
    for k in 0..ticks {
        let t = k as f64 / 100.0;
        if f.reboot_at.is_some_and(|r| (t - r).abs() < 0.005) {
            boot = 100_000 - k as i64 * 10_000;
        }
        let time_us = (boot + k as i64 * 10_000).max(0) as u64;
        if f.px4 {
            out.push((
                t,
                MavMessage::HIGHRES_IMU(ap::HIGHRES_IMU_DATA {
                    time_usec: time_us,
                    xacc: sf.x as f32,
                    yacc: sf.y as f32,
                    zacc: sf.z as f32,
                    ..Default::default()
                }),
            ));
        } else {
            out.push((t, mqnav_sim::encode::raw_imu(time_us, &sf, &Vec3::zeros())));
        }
        if k % 10 == 0 {
            out.push((
                t,
                MavMessage::ATTITUDE(ap::ATTITUDE_DATA {
                    time_boot_ms: (time_us / 1000) as u32,
                    yaw: YAW as f32,
                    ..Default::default()
                }),
            ));
        }
        if k % 20 == 0 && t < f.gnss_until {
            let fix = mqnav::mavlink::decode::GnssReading {
                pos: origin.to_geodetic(&truth(t)),
                h_acc: 1.0,
                v_acc: 2.0,
                vel_n: Some(Vec3::new(SPEED * YAW.cos(), SPEED * YAW.sin(), 0.0)),
            };
            out.push((t, mqnav_sim::encode::gps_raw_int(time_us, &fix)));
        }
        if k % 100 == 50 {
            out.push((t, heartbeat(f.px4)));
        }
        if f.timesync_every > 0 && k % f.timesync_every == 0 {
            out.push((
                t,
                MavMessage::TIMESYNC(ap::TIMESYNC_DATA {
                    tc1: 0,
                    ts1: k as i64 * 1000,
                    ..Default::default()
                }),
            ));
        }
    }
    out
}

/// Serialise a message as a frame from the autopilot (system 1, component 1).
pub fn frame(version: FrameVersion, seq: u8, msg: &MavMessage) -> Vec<u8> {
    let header = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: seq,
    };
    Frame::encode(version, header, msg).bytes
}

/// Recompute the checksum of every structurally whole MAVLink frame in `buf` whose message id
/// the dialect knows (so that mutated payloads reach the decoder). Scans from every start marker.
pub fn reseal_crcs(buf: &mut [u8]) {
    use mavlink::Message;
    let mut i = 0;
    while i + 2 < buf.len() {
        let stx = buf[i];
        if stx != 0xFD && stx != 0xFE {
            i += 1;
            continue;
        }
        let len = buf[i + 1] as usize;
        let (hlen, id) = if stx == 0xFE {
            if i + 6 > buf.len() {
                break;
            }
            (6, buf[i + 5] as u32)
        } else {
            let flags = buf[i + 2];
            if flags & !0x03 != 0 {
                i += 1;
                continue;
            }
            let h = if flags & 0x02 != 0 { 13 } else { 10 };
            if i + h > buf.len() {
                break;
            }
            let id = u32::from_le_bytes([buf[i + h - 3], buf[i + h - 2], buf[i + h - 1], 0]);
            (h, id)
        };
        let crc_end = i + hlen + len;
        if crc_end + 2 > buf.len() {
            break;
        }
        if MavMessage::default_message_from_id(id).is_some() {
            let crc = mavlink::calculate_crc(&buf[i + 1..crc_end], MavMessage::extra_crc(id));
            buf[crc_end..crc_end + 2].copy_from_slice(&crc.to_le_bytes());
        }
        i = crc_end + 2;
    }
}
