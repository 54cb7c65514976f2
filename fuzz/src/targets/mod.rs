//! The fuzz targets, one module each, and what they share: the registry, the checks of what the
//! companion sends, and the simulated autopilot's flights (mqnav-sim) their seeds are made from.
//! Each target returns `Err` for a broken invariant; a panic is caught by the engine.

use crate::engine::Target;
use mavlink::dialects::ardupilotmega::{self as ap, MavMessage};
use mavlink::MavHeader;
use mqnav::frames::Vec3;
use mqnav::mavlink::companion::{Companion, Event};
use mqnav::mavlink::health::Health;
use mqnav::mavlink::tlog::{Frame, FrameVersion};
use mqnav::nav::aiding::gnss::GnssModel;
use mqnav_sim::autopilot::{Autopilot, AutopilotConfig, AutopilotKind, Emitted, ImuMessage};
use mqnav_sim::recording::Recording;
use mqnav_sim::scenario::{Reboot, Scenario, Window};

macro_rules! ensure {
    ($cond:expr, $($fmt:tt)*) => {{
        // Bound first: the condition holds or not as written, NaN comparisons included.
        let holds: bool = $cond;
        if !holds {
            return Err(format!($($fmt)*));
        }
    }};
}

mod config;
mod frames;
mod model_metadata;
mod navigator;
mod tlog;

pub use frames::{frames_companion, seeds as seeds_frames};
pub use navigator::{check_filter, check_output, seeds as seeds_navigator};

pub fn all() -> Vec<Target> {
    vec![
        Target {
            name: "frames",
            about: "bytes off the link → framing → Companion::handle_frame with poll_timeout/handle_timeout, poll_transmit, poll_event, health",
            run: frames::run,
            seeds: frames::seeds,
            generate: Some(frames::generate),
            fixup: Some(frames::fixup),
        },
        Target {
            name: "config",
            about: "YAML → config::from_yaml_str::<DaemonConfig> → validate (→ a short flight when valid)",
            run: config::run,
            seeds: config::seeds,
            generate: Some(config::generate),
            fixup: None,
        },
        Target {
            name: "model-metadata",
            about: "model metadata JSON → Model::load (parse and validate; the ONNX beside it is empty)",
            run: model_metadata::run,
            seeds: model_metadata::seeds,
            generate: Some(model_metadata::generate),
            fixup: None,
        },
        Target {
            name: "tlog",
            about: "bytes → TlogReader (whole and in random chunks)",
            run: tlog::run,
            seeds: tlog::seeds,
            generate: None,
            fixup: Some(tlog::fixup),
        },
        Target {
            name: "navigator",
            about: "op sequences → Navigator on_imu / on_gnss / on_heading / imu_gap / run_network (+ OutputBuilder)",
            run: navigator::run,
            seeds: navigator::seeds,
            generate: Some(navigator::generate),
            fixup: None,
        },
    ]
}

pub fn by_name(name: &str) -> Option<Target> {
    all().into_iter().find(|t| t.name == name)
}

// ---------------------------------------------------------------- outgoing messages (shared)

const DIAG: [usize; 6] = [0, 6, 11, 15, 18, 20];

/// The pose covariance as the autopilot reads it: finite, positive variances.
fn check_cov21(what: &str, c: &[f32; 21]) -> Result<(), String> {
    ensure!(
        c.iter().all(|x| x.is_finite()),
        "{what}: covariance not finite: {c:?}"
    );
    for i in DIAG {
        ensure!(c[i] > 0.0, "{what}: variance [{i}] = {} not positive", c[i]);
    }
    Ok(())
}

/// The duties due by `now`, as the daemon runs them: one call does all that is due.
fn run_timers(c: &mut Companion, now: f64) -> Result<(), String> {
    if let Some(t) = c.poll_timeout().filter(|t| *t <= now) {
        c.handle_timeout(now);
        let next = c.poll_timeout();
        ensure!(
            next.is_none_or(|n| n > now),
            "the timeout due at {t} is still due at {next:?} after handle_timeout({now})"
        );
    }
    Ok(())
}

/// What the daemon sends must be what the autopilot can use: whole MAVLink 2 frames from our
/// component, numbered in order, that read back; its events must be sound.
fn check_outgoing(c: &mut Companion, next_seq: &mut u8) -> Result<(), String> {
    while let Some(ev) = c.poll_event() {
        match ev {
            Event::Health(h) => check_health_line(&h)?,
            Event::LinkSilent { silent_s, .. } => {
                ensure!(
                    silent_s.is_finite() && silent_s >= 0.0,
                    "silent for {silent_s} s"
                )
            }
            _ => {}
        }
    }
    while let Some(t) = c.poll_transmit() {
        ensure!(
            t.sequence() == *next_seq,
            "sequence {} after {}",
            t.sequence(),
            next_seq.wrapping_sub(1)
        );
        *next_seq = next_seq.wrapping_add(1);
        let (f, n) = mqnav::mavlink::tlog::parse_frame(t.bytes())
            .map_err(|e| format!("{t:?} does not frame: {e:?}"))?;
        ensure!(
            n == t.bytes().len() && f.component_id == mqnav::mavlink::encode::COMPONENT_ID,
            "{t:?}: frame of {n} bytes from component {}",
            f.component_id
        );
        let m = t
            .decode()
            .map_err(|e| format!("{t:?} does not decode: {e}"))?;
        match &m {
            MavMessage::VISION_POSITION_ESTIMATE(v) => {
                ensure!(
                    [v.x, v.y, v.z, v.roll, v.pitch, v.yaw]
                        .iter()
                        .all(|x| x.is_finite()),
                    "VISION_POSITION_ESTIMATE not finite: {v:?}"
                );
                check_cov21("VISION_POSITION_ESTIMATE", &v.covariance)?;
            }
            MavMessage::ODOMETRY(o) => {
                ensure!(
                    [o.x, o.y, o.z, o.vx, o.vy, o.vz]
                        .iter()
                        .all(|x| x.is_finite())
                        && o.q.iter().all(|x| x.is_finite()),
                    "ODOMETRY not finite: {o:?}"
                );
                check_cov21("ODOMETRY pose", &o.pose_covariance)?;
                ensure!(
                    o.velocity_covariance.iter().all(|x| x.is_finite()),
                    "ODOMETRY velocity covariance not finite: {o:?}"
                );
            }
            MavMessage::COMMAND_LONG(k) => ensure!(
                [k.param1, k.param2].iter().all(|x| x.is_finite()),
                "COMMAND_LONG with non-finite parameters: {k:?}"
            ),
            _ => {}
        }
    }
    Ok(())
}

fn check_health(c: &mut Companion, now: f64) -> Result<(), String> {
    check_health_line(&c.health(now))
}

fn check_health_line(h: &Health) -> Result<(), String> {
    let line = h.to_string();
    ensure!(
        [h.imu_hz, h.gnss_hz, h.pose_hz]
            .iter()
            .all(|x| x.is_finite() && *x >= 0.0),
        "health rates: {line}"
    );
    ensure!(
        h.horizontal_sigma_m.is_none_or(|s| !s.is_nan() && s >= 0.0),
        "health sigma: {line}"
    );
    ensure!(h.nis.is_none_or(|x| !x.is_nan()), "health NIS: {line}");
    Ok(())
}

// ---------------------------------------------------------------- the simulated autopilot's flights

/// The seeds' flight: mqnav-sim's level flight at `SPEED` m/s towards `YAW`, 2 m up.
pub const SPEED: f64 = 3.0;
pub const YAW: f64 = 0.6;

/// Where that flight is at flight time t (its reference path).
pub fn truth(t: f64) -> Vec3 {
    Vec3::new(SPEED * YAW.cos() * t, SPEED * YAW.sin() * t, -2.0)
}

/// What the simulated autopilot does in a seed: the options become mqnav-sim's recording,
/// scenario and autopilot configuration.
#[derive(Debug, Clone, Copy)]
pub struct Flight {
    pub seconds: f64,
    /// The autopilot's uptime at the start, s.
    pub boot_s: f64,
    /// GNSS is lost (GPS_RAW_INT without a fix) from this flight time on, s.
    pub gnss_until: Option<f64>,
    /// PX4 (HEARTBEAT autopilot PX4, HIGHRES_IMU) rather than ArduPilot (RAW_IMU).
    pub px4: bool,
    /// A TIMESYNC request after every this many IMU messages (0: none).
    pub timesync_every: usize,
    /// The autopilot reboots at this flight time (silent for 0.2 s, its clock restarts at zero), s.
    pub reboot_at: Option<f64>,
}

impl Default for Flight {
    fn default() -> Self {
        Self {
            seconds: 3.0,
            boot_s: 10.0,
            gnss_until: None,
            px4: false,
            timesync_every: 0,
            reboot_at: None,
        }
    }
}

/// A message as the autopilot sent it: flight time (s), its header, the message.
#[derive(Debug, Clone)]
pub struct Sent {
    pub t: f64,
    pub header: MavHeader,
    pub msg: MavMessage,
}

/// Everything the autopilot sends in flight `f`, in order. It streams from boot (nothing here
/// answers it): IMU at the recording's 120 Hz, ATTITUDE at 10 Hz, GPS_RAW_INT at 5 Hz (with the
/// receiver's velocity), the barometer at 10 Hz, HEARTBEAT at 1 Hz, the origin after each boot.
pub fn flight(f: &Flight) -> Vec<Sent> {
    let path = mqnav_sim::flights::level_flight(SPEED, YAW, f.seconds);
    let gnss = GnssModel {
        rate_hz: 5.0,
        ..GnssModel::default()
    };
    // The fuzzer's own flights, not its input: a failure here is a defect of the harness.
    let rec = Recording::new(&path, 0, &gnss, 0).expect("a level flight is a valid recording");
    let sc = Scenario {
        outages: f
            .gnss_until
            .map(|start| Window { start, dur: None })
            .into_iter()
            .collect(),
        reboots: f
            .reboot_at
            .map(|at| Reboot {
                at,
                downtime_s: 0.2,
            })
            .into_iter()
            .collect(),
        // The barometer and the receiver's velocity (S7) too, for their decoding.
        barometer: true,
        receiver_velocity: true,
        ..Scenario::default()
    };
    let kind = if f.px4 {
        AutopilotKind::Px4
    } else {
        AutopilotKind::ArduPilot
    };
    let mut ap = Autopilot::new(
        AutopilotConfig {
            kind,
            imu_message: ImuMessage::for_autopilot(kind),
            boot_offset_s: f.boot_s,
            streams_at_boot: true,
            ..AutopilotConfig::default()
        },
        &rec,
        &sc,
    );
    let mut emitted = Vec::new();
    ap.preroll(&mut emitted);
    ap.advance(rec.t_end, &mut emitted);
    let imu_id = ImuMessage::for_autopilot(kind).id();
    let mut out = Vec::with_capacity(emitted.len());
    let mut imus = 0;
    for Emitted { t, msg } in emitted {
        let t = t - rec.t0;
        let is_imu = mavlink::Message::message_id(&msg) == imu_id;
        out.push(Sent {
            t,
            header: ap.next_header(),
            msg,
        });
        if is_imu {
            imus += 1;
            if f.timesync_every > 0 && imus % f.timesync_every == 0 {
                let msg = MavMessage::TIMESYNC(ap::TIMESYNC_DATA {
                    tc1: 0,
                    ts1: (t * 1e9) as i64,
                    ..Default::default()
                });
                out.push(Sent {
                    t,
                    header: ap.next_header(),
                    msg,
                });
            }
        }
    }
    out
}

/// Serialise a message as the frame the autopilot sent.
pub fn frame(version: FrameVersion, s: &Sent) -> Vec<u8> {
    Frame::encode(version, s.header, &s.msg).bytes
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
