//! The companion's core, sans-IO: everything `mqnavd` does between the bytes off the link and
//! the bytes it sends, as a plain value driven by the caller (quinn-proto's style).
//!
//! * In: raw MAVLink frames ([`Companion::on_frame`]: signing policy, lost-frame counting, decode)
//!   or decoded messages ([`Companion::on_message`]), and a periodic [`Companion::on_tick`]. Each
//!   call takes `now`, the host's monotonic clock in seconds; the core reads no clock itself.
//! * Out: messages to send, drained with [`Companion::take_outgoing`], always from our
//!   component (197) of the autopilot's system.
//!
//! Time. The navigator runs on the autopilot's IMU clock (`time_usec`, µs since it booted) plus
//! an offset that only changes when that clock restarts (an autopilot reboot), so the estimator's
//! time never goes backwards and its state survives the reboot. Poses go out at `output.rate_hz`
//! of IMU time, each stamped with the autopilot's own IMU timestamp of the sample it refers to:
//! PX4 maps it through TIMESYNC (answered here with the same clock), ArduPilot through its jitter
//! correction, and the capture time is exact in both. A TIMESYNC request is answered after every
//! message received before it, which is what the replay harness's lockstep relies on.
//!
//! Initialisation waits for the autopilot's EKF origin (GPS_GLOBAL_ORIGIN; the poses are NED
//! about it), a good 3-D fix, an ATTITUDE and IMU samples: position from the fix, velocity from
//! its ground speed and course, attitude from the autopilot's AHRS.

use crate::earth::{Geodetic, Origin};
use crate::frames::{Euler, ImuSample, Quat, Vec3};
use crate::mavlink::config::DaemonConfig;
use crate::mavlink::decode::{self, AutopilotKind, GnssReading, ImuSource, Input, InputDecoder};
use crate::mavlink::pose::{triangle_index, OutputBuilder, PoseEstimate, Withheld};
use crate::nav::aiding::gnss::GnssFix;
use crate::nav::aiding::heading::HeadingRate;
use crate::nav::config::EstimatorConfig;
use crate::nav::ekf::{Ekf, IV};
use crate::nav::ins::NavState;
use crate::nav::navigator::{Mode, Navigator, Regressor};
use mavlink::dialects::ardupilotmega::{self as ap, MavMessage};
use mavlink::{MAVLinkMessageRaw, Message, MessageData};
use std::sync::Arc;

/// How far the autopilot's IMU clock may run ahead of the host's between two messages, s,
/// before it is taken as re-based rather than as a silence to bridge.
const MAX_CLOCK_LEAD_S: f64 = 10.0;

/// Counters for the health line and the tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct CompanionStats {
    pub frames: u64,
    /// Frames whose payload did not decode as its message.
    pub undecodable: u64,
    /// Unsigned (or MAVLink 1) frames refused because signing is required.
    pub unsigned_rejected: u64,
    /// Frames missing in the senders' sequence numbers (loss on the link, CRC errors).
    pub frames_lost: u64,
    /// Frames whose sequence number went backwards (duplicated or reordered).
    pub frames_out_of_order: u64,
    pub initialisations: u64,
    /// The estimator's state stopped being finite and was dropped (re-initialised from GNSS).
    pub estimator_failures: u64,
    pub clock_restarts: u64,
    pub imu_out_of_order: u64,
    pub poses_sent: u64,
    pub odometry_sent: u64,
    pub poses_withheld: u64,
    pub statustexts: u64,
    pub commands_sent: u64,
    pub commands_accepted: u64,
    pub commands_refused: u64,
    pub timesync_answered: u64,
    pub origin_changes: u64,
}

/// A snapshot for the periodic health line.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Health {
    pub mode: &'static str,
    pub autopilot: Option<AutopilotKind>,
    pub imu_hz: f64,
    pub gnss_hz: f64,
    pub pose_hz: f64,
    pub horizontal_sigma_m: Option<f64>,
    /// Mean normalised innovation squared of the filter's accepted updates since the last line
    /// (about the measurement dimension, 3, when the filter is consistent).
    pub nis: Option<f64>,
    pub gnss_rejected: u64,
    pub frames_lost: u64,
    pub imu_gaps: u64,
    pub withheld: u64,
    pub silent_s: f64,
}

impl std::fmt::Display for Health {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let opt = |x: Option<f64>, d: usize| x.map_or("-".into(), |v| format!("{v:.d$}"));
        write!(
            f,
            "mode={} ap={} imu={:.0}Hz gnss={:.1}Hz pose={:.1}Hz sigma_h={}m nis={} rejected={} lost_frames={} imu_gaps={} withheld={} silent={:.1}s",
            self.mode.replace(' ', "-"),
            self.autopilot
                .map_or("none".into(), |k| format!("{k:?}").to_lowercase()),
            self.imu_hz,
            self.gnss_hz,
            self.pose_hz,
            opt(self.horizontal_sigma_m, 1),
            opt(self.nis, 2),
            self.gnss_rejected,
            self.frames_lost,
            self.imu_gaps,
            self.withheld,
            self.silent_s,
        )
    }
}

/// Why a configuration and model cannot run.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    #[error("{0}")]
    Config(#[from] crate::config::ConfigError),
    #[error("model: {0}")]
    Model(String),
}

/// Streams asked of the autopilot, with the counts seen since the last check.
#[derive(Debug, Clone)]
struct Stream {
    id: u32,
    hz: f64,
    seen: u64,
}

pub struct Companion {
    cfg: DaemonConfig,
    decoder: InputDecoder,
    regressor: Option<Arc<dyn Regressor>>,
    nav: Option<Navigator>,
    /// The navigator's local frame, fixed when it starts.
    nav_origin: Option<Origin>,
    /// The autopilot's EKF origin, which the poses are relative to.
    ap_origin: Option<Origin>,
    output: OutputBuilder,
    autopilot: Option<(u8, u8, AutopilotKind)>,
    last_fix: Option<(f64, GnssReading)>,
    first_fix_host_t: Option<f64>,
    last_attitude: Option<(f64, Euler)>,
    /// nav time = autopilot IMU time + offset.
    offset: f64,
    last_nav_t: Option<f64>,
    last_sample: Option<ImuSample>,
    /// Host times of the last two IMU messages (the previous one measures a reboot's gap).
    host_at_last_imu: f64,
    host_at_prev_imu: f64,
    next_output_t: Option<f64>,
    seen_transitions: usize,
    withholding: bool,
    next_heartbeat: f64,
    next_request: Option<f64>,
    last_request_host_t: f64,
    /// Ask for every stream and the origin at the next request (start, autopilot reboot).
    request_all: bool,
    imu_since_heartbeat: u64,
    /// The IMU was silent: take the next ATTITUDE as our attitude.
    attitude_after_gap: bool,
    streams: Vec<Stream>,
    last_heard: Option<f64>,
    sequences: Vec<((u32, u8), u8)>,
    health_window: Option<(f64, CompanionStats, u64, u64, f64, u64)>,
    stats: CompanionStats,
    out: Vec<MavMessage>,
}

impl Companion {
    /// A core for a validated configuration and an optional network.
    pub fn new(cfg: DaemonConfig, regressor: Option<Arc<dyn Regressor>>) -> Self {
        let imu_id = match cfg.input.imu_source {
            ImuSource::RawImu => ap::RAW_IMU_DATA::ID,
            ImuSource::ScaledImu => ap::SCALED_IMU_DATA::ID,
            ImuSource::ScaledImu2 => ap::SCALED_IMU2_DATA::ID,
            ImuSource::ScaledImu3 => ap::SCALED_IMU3_DATA::ID,
            ImuSource::HighresImu => ap::HIGHRES_IMU_DATA::ID,
        };
        let a = cfg.autopilot;
        let streams = vec![
            Stream {
                id: imu_id,
                hz: a.imu_rate_hz,
                seen: 0,
            },
            Stream {
                id: ap::GPS_RAW_INT_DATA::ID,
                hz: a.gnss_rate_hz,
                seen: 0,
            },
            Stream {
                id: ap::ATTITUDE_DATA::ID,
                hz: a.attitude_rate_hz,
                seen: 0,
            },
        ];
        Self {
            decoder: InputDecoder::new(cfg.input),
            output: OutputBuilder::new(cfg.output),
            cfg,
            regressor,
            nav: None,
            nav_origin: None,
            ap_origin: None,
            autopilot: None,
            last_fix: None,
            first_fix_host_t: None,
            last_attitude: None,
            offset: 0.0,
            last_nav_t: None,
            last_sample: None,
            host_at_last_imu: 0.0,
            host_at_prev_imu: 0.0,
            next_output_t: None,
            seen_transitions: 0,
            withholding: false,
            next_heartbeat: f64::NEG_INFINITY,
            next_request: None,
            last_request_host_t: 0.0,
            request_all: true,
            imu_since_heartbeat: 0,
            attitude_after_gap: false,
            streams,
            last_heard: None,
            sequences: Vec::new(),
            health_window: None,
            stats: CompanionStats::default(),
            out: Vec::new(),
        }
    }

    /// Load the network named by the configuration (checked against the input it will see).
    pub fn load_model(cfg: &DaemonConfig) -> Result<Option<Arc<dyn Regressor>>, SetupError> {
        let Some(path) = &cfg.model.path else {
            return Ok(None);
        };
        let m = crate::mqn::model::Model::load(path)
            .map_err(|e| SetupError::Model(format!("{}: {e}", path.display())))?;
        Ok(Some(Arc::new(m)))
    }

    pub fn stats(&self) -> &CompanionStats {
        &self.stats
    }
    pub fn link_stats(&self) -> &decode::LinkStats {
        self.decoder.stats()
    }
    pub fn imu_stats(&self) -> &crate::mavlink::imu_stream::ResamplerStats {
        self.decoder.imu_stats()
    }
    pub fn navigator(&self) -> Option<&Navigator> {
        self.nav.as_ref()
    }
    pub fn mode(&self) -> Mode {
        self.nav.as_ref().map_or(Mode::Initialising, |n| n.mode())
    }
    pub fn autopilot(&self) -> Option<AutopilotKind> {
        self.autopilot.map(|a| a.2)
    }
    /// Our system id: the autopilot's once heard (else the configured one, else 1).
    pub fn system_id(&self) -> u8 {
        self.autopilot
            .map(|a| a.0)
            .or(self.decoder.system_id())
            .unwrap_or(1)
    }
    /// Seconds since anything was heard from the autopilot (None: never).
    pub fn silent_for(&self, now: f64) -> Option<f64> {
        self.last_heard.map(|t| now - t)
    }

    /// Messages to send, in order.
    pub fn take_outgoing(&mut self) -> Vec<MavMessage> {
        std::mem::take(&mut self.out)
    }

    /// One frame off the link.
    pub fn on_frame(&mut self, now: f64, raw: &MAVLinkMessageRaw) {
        self.stats.frames += 1;
        let signed = match raw {
            MAVLinkMessageRaw::V1(_) => false,
            MAVLinkMessageRaw::V2(m) => m.incompatibility_flags() & 0x01 != 0,
        };
        // Sequence numbers of every frame received, refused or not: what is missing was lost
        // on the link.
        self.track_sequence(raw.system_id(), raw.component_id(), raw.sequence());
        if self.cfg.link.signing_key_file.is_some() && self.cfg.link.require_signed && !signed {
            self.stats.unsigned_rejected += 1;
            if self.stats.unsigned_rejected.is_power_of_two() {
                tracing::warn!(
                    count = self.stats.unsigned_rejected,
                    sysid = raw.system_id(),
                    msgid = raw.message_id(),
                    "refused an unsigned frame (signing is required)"
                );
            }
            return;
        }
        match MavMessage::parse(raw.version(), raw.message_id(), raw.payload()) {
            Ok(msg) => {
                let sysid = u8::try_from(raw.system_id()).unwrap_or(0);
                self.on_message(now, sysid, raw.component_id(), &msg);
            }
            Err(e) => {
                self.stats.undecodable += 1;
                tracing::debug!(msgid = raw.message_id(), error = %e, "undecodable frame");
            }
        }
    }

    fn track_sequence(&mut self, sysid: u32, compid: u8, seq: u8) {
        let key = (sysid, compid);
        let known = self.sequences.len();
        match self.sequences.iter_mut().find(|(k, _)| *k == key) {
            Some((_, last)) => {
                let ahead = seq.wrapping_sub(last.wrapping_add(1));
                if ahead < 128 {
                    self.stats.frames_lost += ahead as u64;
                    *last = seq;
                } else {
                    self.stats.frames_out_of_order += 1;
                }
            }
            // A bounded table: a flood of forged sender ids cannot grow it.
            None if known < 64 => self.sequences.push((key, seq)),
            None => {}
        }
    }

    /// One decoded message from system `sysid`, component `compid`.
    pub fn on_message(&mut self, now: f64, sysid: u8, compid: u8, msg: &MavMessage) {
        if self.decoder.system_id().is_none_or(|s| s == sysid) {
            self.last_heard = Some(now);
        }
        match msg {
            MavMessage::TIMESYNC(m) if m.tc1 == 0 => {
                let tc1 = (self.autopilot_clock_s(now) * 1e9) as i64;
                self.out.push(MavMessage::TIMESYNC(ap::TIMESYNC_DATA {
                    tc1,
                    ts1: m.ts1,
                    target_system: sysid,
                    target_component: compid,
                }));
                self.stats.timesync_answered += 1;
                return;
            }
            MavMessage::COMMAND_ACK(m) => {
                if m.result == ap::MavResult::MAV_RESULT_ACCEPTED {
                    self.stats.commands_accepted += 1;
                } else {
                    self.stats.commands_refused += 1;
                    tracing::warn!(command = ?m.command, result = ?m.result, "autopilot refused a command");
                }
                return;
            }
            _ => {}
        }
        for s in &mut self.streams {
            if s.id == msg.message_id() {
                s.seen += 1;
            }
        }
        let before = self.decoder.last_imu_time();
        let inputs = self.decoder.on_message(sysid, compid, msg);
        if self.decoder.last_imu_time() != before {
            self.host_at_prev_imu = self.host_at_last_imu;
            self.host_at_last_imu = now;
        }
        for input in inputs {
            self.on_input(now, sysid, compid, input);
        }
    }

    fn on_input(&mut self, now: f64, sysid: u8, compid: u8, input: Input) {
        match input {
            Input::Heartbeat(kind) => {
                if self.autopilot.is_none() {
                    tracing::info!(sysid, compid, autopilot = ?kind, "autopilot found");
                    self.autopilot = Some((sysid, compid, kind));
                    self.request(now);
                } else if self.imu_since_heartbeat == 0 {
                    // A whole heartbeat period of the autopilot without IMU (it rebooted and
                    // forgot the intervals, or never started them): ask again now, on its
                    // clock rather than ours.
                    self.request_all = true;
                    self.request(now);
                }
                self.imu_since_heartbeat = 0;
            }
            Input::Imu(samples) => {
                self.imu_since_heartbeat += 1;
                for s in samples {
                    self.on_sample(now, s);
                }
            }
            // The clock restart itself is detected from the sample times (see `on_sample`).
            Input::ImuRestarted => {}
            Input::Gnss(g) => {
                self.first_fix_host_t.get_or_insert(now);
                let Some(t) = self.last_nav_t else { return };
                self.last_fix = Some((t, g));
                if let (Some(nav), Some(o)) = (self.nav.as_mut(), self.nav_origin) {
                    nav.on_gnss(&GnssFix {
                        t,
                        p_n: o.to_ned(&g.pos),
                        h_acc: g.h_acc,
                        v_acc: g.v_acc,
                    });
                    self.report_transitions();
                }
            }
            Input::Heading(psi) => {
                let Some(t) = self.last_nav_t else { return };
                if let Some(nav) = self.nav.as_mut() {
                    nav.on_heading(t, psi);
                }
            }
            Input::Attitude { roll, pitch, yaw } => {
                let att = Euler { roll, pitch, yaw };
                if let Some(t) = self.last_nav_t {
                    self.last_attitude = Some((t, att));
                }
                // The first attitude after an IMU silence: the autopilot kept (or, after a
                // reboot, re-established) its own; ours only coasted.
                if let (true, Some(nav)) = (self.attitude_after_gap, self.nav.as_mut()) {
                    nav.reset_attitude(att);
                    self.attitude_after_gap = false;
                }
            }
            Input::Origin(g) => self.on_origin(g),
        }
    }

    fn on_origin(&mut self, g: Geodetic) {
        let o = Origin::new(g);
        if let Some(old) = self.ap_origin {
            if old.to_ned(&g).norm() < 0.01 {
                return;
            }
            // The autopilot moved its frame: our poses move with it, and it must be told.
            self.stats.origin_changes += 1;
            self.output.frame_changed();
            tracing::warn!(
                moved_m = old.to_ned(&g).norm(),
                "the autopilot's EKF origin changed"
            );
        } else {
            tracing::info!(
                lat = g.lat.to_degrees(),
                lon = g.lon.to_degrees(),
                alt = g.h,
                "EKF origin"
            );
        }
        self.ap_origin = Some(o);
    }

    /// The autopilot's clock as we track it, s: its last IMU time plus the host time since.
    fn autopilot_clock_s(&self, now: f64) -> f64 {
        match self.decoder.last_imu_time() {
            Some(t) => t + (now - self.host_at_last_imu).max(0.0),
            None => now,
        }
    }

    fn on_sample(&mut self, now: f64, mut s: ImuSample) {
        let raw_t = s.t;
        s.t += self.offset;
        if let Some(last) = self.last_nav_t {
            if s.t <= last {
                if last - s.t > 1.0 {
                    // The autopilot's clock restarted: carry on from where we were, across the
                    // host time that passed. Its EKF origin may have changed: ask again.
                    // At least the new clock's own reading has passed since the reboot (a
                    // replay in lockstep has no host time to measure).
                    let gap = (now - self.host_at_prev_imu)
                        .max(raw_t)
                        .max(1.0 / self.cfg.input.imu_rate_hz);
                    self.offset = last + gap - raw_t;
                    s.t = raw_t + self.offset;
                    self.stats.clock_restarts += 1;
                    self.request_all = true;
                    self.request(now);
                    tracing::warn!(gap_s = gap, "autopilot clock restarted (reboot?)");
                } else {
                    self.stats.imu_out_of_order += 1;
                    return;
                }
            }
        }
        // A clock that ran ahead of real time (a corrupt or re-based timestamp): bridge only what
        // the host saw pass, never years of "gap".
        if let Some(last) = self.last_nav_t {
            let host_gap = (now - self.host_at_prev_imu).max(1.0 / self.cfg.input.imu_rate_hz);
            if s.t - last > host_gap + MAX_CLOCK_LEAD_S {
                self.offset = last + host_gap - raw_t;
                s.t = raw_t + self.offset;
                self.stats.clock_restarts += 1;
                tracing::warn!(
                    jumped_s = s.t - last,
                    "autopilot IMU clock jumped ahead of real time: re-based"
                );
            }
        }
        if let (Some(last), Some(nav)) = (self.last_nav_t, self.nav.as_mut()) {
            if s.t - last > self.cfg.input.max_imu_gap_s {
                nav.bridge_gap(s.t);
                self.attitude_after_gap = true;
            }
        }
        self.last_nav_t = Some(s.t);
        self.last_sample = Some(s);
        match self.nav.as_mut() {
            Some(nav) => {
                // A window left queued by a caller that did not call `run_deferred`.
                nav.run_network();
                nav.on_imu_deferred(&s);
                self.report_transitions();
            }
            None => self.try_initialise(now, s.t),
        }
        if self.nav.is_some() {
            self.maybe_output(s.t, raw_t);
        }
    }

    // SET_GPS_GLOBAL_ORIGIN is deprecated in the XML, but both autopilots still handle it and
    // not all handle its successor (AUTOPILOTS.md).
    #[allow(deprecated)]
    fn try_initialise(&mut self, now: f64, t: f64) {
        if self.ap_origin.is_none() {
            let after = self.cfg.autopilot.set_origin_after_s;
            match (self.last_fix, self.first_fix_host_t) {
                (Some((_, g)), Some(t0)) if after > 0.0 && now - t0 >= after => {
                    tracing::warn!("no EKF origin from the autopilot: setting it to the first fix");
                    self.out.push(MavMessage::SET_GPS_GLOBAL_ORIGIN(
                        ap::SET_GPS_GLOBAL_ORIGIN_DATA {
                            latitude: (g.pos.lat.to_degrees() * 1e7).round() as i32,
                            longitude: (g.pos.lon.to_degrees() * 1e7).round() as i32,
                            altitude: (g.pos.h * 1e3).round() as i32,
                            target_system: self.system_id(),
                            time_usec: 0,
                        },
                    ));
                    self.on_origin(g.pos);
                }
                _ => return,
            }
        }
        let (Some((tf, fix)), Some((ta, att)), Some(origin)) =
            (self.last_fix, self.last_attitude, self.ap_origin)
        else {
            return;
        };
        if t - tf > 1.0 || t - ta > 1.0 || fix.h_acc > self.cfg.navigator.max_h_acc_m {
            return;
        }
        // The initial uncertainty is the fix's, not the configured "known pose" one.
        let mut est: EstimatorConfig = self.cfg.estimator;
        est.initial.position_m = est.initial.position_m.max(fix.h_acc);
        if fix.vel_n.is_none() {
            est.initial.velocity_m_s = est.initial.velocity_m_s.max(3.0);
        }
        let state = NavState {
            t,
            pos: fix.pos,
            v_n: fix.vel_n.unwrap_or_else(Vec3::zeros),
            q: att.to_quat(),
            b_a: Vec3::zeros(),
            b_g: Vec3::zeros(),
        };
        let mut nav = Navigator::new(
            self.cfg.navigator,
            est,
            origin,
            self.regressor
                .clone()
                .map(|r| Box::new(r) as Box<dyn Regressor>),
            self.cfg.model.imu_id,
        )
        .with_heading_rate(HeadingRate::MinInterval {
            min_interval_s: 1.0 - 0.5 / self.cfg.input.imu_rate_hz,
        });
        nav.initialise(state);
        self.nav = Some(nav);
        self.nav_origin = Some(origin);
        self.seen_transitions = 0;
        self.next_output_t = Some(t);
        self.stats.initialisations += 1;
        tracing::info!(
            t,
            h_acc = fix.h_acc,
            velocity_known = fix.vel_n.is_some(),
            "navigator initialised"
        );
        self.report_transitions();
    }

    /// STATUSTEXT and EKF source switching for every new mode transition.
    fn report_transitions(&mut self) {
        let Some(nav) = self.nav.as_ref() else { return };
        let new: Vec<_> = nav.transitions()[self.seen_transitions..].to_vec();
        self.seen_transitions = nav.transitions().len();
        for tr in new {
            let (severity, text) = match (tr.from, tr.to) {
                (_, Mode::DeadReckoning) => (
                    ap::MavSeverity::MAV_SEVERITY_WARNING,
                    "mqnav: GNSS lost: inertial dead reckoning",
                ),
                (Mode::DeadReckoning, Mode::GnssAided) => (
                    ap::MavSeverity::MAV_SEVERITY_NOTICE,
                    "mqnav: GNSS recovered: GNSS-aided",
                ),
                (_, Mode::GnssAided) => (
                    ap::MavSeverity::MAV_SEVERITY_INFO,
                    "mqnav: initialised, GNSS-aided",
                ),
                (_, Mode::Initialising) => continue,
            };
            self.statustext(severity, text);
            let a = self.cfg.autopilot;
            let ardupilot = self.autopilot() == Some(AutopilotKind::ArduPilot);
            if a.ekf_source_switching && ardupilot && tr.from != Mode::Initialising {
                let set = if tr.to == Mode::DeadReckoning {
                    a.external_nav_source_set
                } else {
                    a.gnss_source_set
                };
                self.command(ap::MavCmd::MAV_CMD_SET_EKF_SOURCE_SET, [set as f32, 0.0]);
            }
        }
    }

    fn statustext(&mut self, severity: ap::MavSeverity, text: &str) {
        if !self.cfg.autopilot.statustext {
            return;
        }
        self.stats.statustexts += 1;
        self.out.push(MavMessage::STATUSTEXT(ap::STATUSTEXT_DATA {
            severity,
            text: text.into(),
            id: 0,
            chunk_seq: 0,
        }));
    }

    fn command(&mut self, command: ap::MavCmd, params: [f32; 2]) {
        let (target_system, target_component) = self
            .autopilot
            .map_or((self.system_id(), 1), |(s, c, _)| (s, c));
        self.stats.commands_sent += 1;
        self.out
            .push(MavMessage::COMMAND_LONG(ap::COMMAND_LONG_DATA {
                param1: params[0],
                param2: params[1],
                command,
                target_system,
                target_component,
                ..Default::default()
            }));
    }

    fn maybe_output(&mut self, t: f64, raw_t: f64) {
        let Some(next) = self.next_output_t else {
            return;
        };
        let half = 0.5 / self.cfg.input.imu_rate_hz;
        if t < next - half {
            return;
        }
        let period = 1.0 / self.cfg.output.rate_hz;
        // Stay on the grid, but never try to catch up after a gap.
        self.next_output_t = Some(if t - next > period {
            t + period
        } else {
            next + period
        });
        let (Some(nav), Some(origin)) = (self.nav.as_ref(), self.ap_origin) else {
            return;
        };
        let Some(ekf) = nav.ekf() else { return };
        match self.output.build(ekf, &origin) {
            Ok(pose) => {
                let usec = (raw_t * 1e6).round().max(0.0) as u64;
                if self.cfg.output.vision_position_estimate {
                    self.out
                        .push(crate::mavlink::encode::vision_position_estimate(
                            usec, &pose,
                        ));
                    self.stats.poses_sent += 1;
                }
                if self.cfg.output.odometry {
                    let w = self.last_sample.map_or(Vec3::zeros(), |s| s.w_b);
                    let odo =
                        odometry(usec, &pose, ekf, &w, self.cfg.output.max_horizontal_sigma_m);
                    self.out.push(odo);
                    self.stats.odometry_sent += 1;
                }
                if self.withholding {
                    self.withholding = false;
                    self.statustext(
                        ap::MavSeverity::MAV_SEVERITY_NOTICE,
                        "mqnav: position output resumed",
                    );
                }
            }
            Err(w) => {
                self.stats.poses_withheld += 1;
                if let Withheld::NotFinite = w {
                    // Nothing to recover in a filter that is no longer finite: start again from
                    // the next good fix.
                    tracing::error!("estimator state not finite: re-initialising from GNSS");
                    self.stats.estimator_failures += 1;
                    self.nav = None;
                    self.next_output_t = None;
                    self.last_fix = None;
                }
                if !self.withholding {
                    self.withholding = true;
                    let text = match w {
                        Withheld::TooUncertain { horizontal_sigma_m } => format!(
                            "mqnav: position withheld, sigma {horizontal_sigma_m:.0} m > {:.0} m",
                            self.cfg.output.max_horizontal_sigma_m
                        ),
                        Withheld::NotFinite => "mqnav: estimator failed, restarting".into(),
                    };
                    tracing::warn!("{text}");
                    self.statustext(ap::MavSeverity::MAV_SEVERITY_CRITICAL, &text);
                }
            }
        }
    }

    /// Work that may wait until what `on_frame` produced has been sent: the network's update on
    /// a window that just completed (~0.2 ms), so that it does not delay that window's pose.
    pub fn run_deferred(&mut self) {
        if let Some(nav) = self.nav.as_mut() {
            nav.run_network();
            self.report_transitions();
        }
    }

    /// Periodic duties (call at ≥ 10 Hz): our HEARTBEAT at 1 Hz, stream and origin requests
    /// while they are unanswered.
    pub fn on_tick(&mut self, now: f64) {
        if now >= self.next_heartbeat {
            self.out.push(crate::mavlink::encode::heartbeat());
            self.next_heartbeat = now + 1.0;
        }
        if self.next_request.is_some_and(|t| now >= t) {
            self.request(now);
        }
    }

    /// MAV_CMD_SET_MESSAGE_INTERVAL for the streams running below half their rate since the
    /// last request (all of them after a start or reboot), and the origin while unknown.
    fn request(&mut self, now: f64) {
        if !self.cfg.autopilot.request_streams || self.autopilot.is_none() {
            return;
        }
        let elapsed = (now - self.last_request_host_t).max(1e-3);
        let all = std::mem::take(&mut self.request_all);
        let mut wanted = Vec::new();
        for s in &mut self.streams {
            if all || (s.seen as f64) < 0.5 * s.hz * elapsed {
                wanted.push((s.id, s.hz));
            }
            s.seen = 0;
        }
        for (id, hz) in wanted {
            self.command(
                ap::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                [id as f32, (1e6 / hz) as f32],
            );
        }
        if self.ap_origin.is_none() || all {
            self.command(
                ap::MavCmd::MAV_CMD_REQUEST_MESSAGE,
                [ap::GPS_GLOBAL_ORIGIN_DATA::ID as f32, 0.0],
            );
        }
        self.last_request_host_t = now;
        self.next_request = Some(now + self.cfg.autopilot.request_interval_s);
    }

    /// The health line's numbers since the previous call.
    pub fn health(&mut self, now: f64) -> Health {
        let link = *self.decoder.stats();
        let filter = self.nav.as_ref().and_then(|n| n.ekf()).map(|e| *e.stats());
        let nav = self.nav.as_ref().map(|n| *n.stats()).unwrap_or_default();
        let (nis_sum, nis_n) = filter.map_or((0.0, 0), |f| (f.nis_sum, f.updates));
        let (t0, s0, imu0, gnss0, nis0, nisn0) = self.health_window.unwrap_or((
            now,
            self.stats,
            link.imu_messages,
            link.gnss_messages,
            nis_sum,
            nis_n,
        ));
        let dt = (now - t0).max(1e-9);
        let h = Health {
            mode: self.mode().describe(),
            autopilot: self.autopilot(),
            imu_hz: (link.imu_messages - imu0) as f64 / dt,
            gnss_hz: (link.gnss_messages - gnss0) as f64 / dt,
            pose_hz: (self.stats.poses_sent + self.stats.odometry_sent
                - s0.poses_sent
                - s0.odometry_sent) as f64
                / dt,
            horizontal_sigma_m: self.nav.as_ref().and_then(|n| n.ekf()).map(|e| {
                let p = e.covariance();
                (p[(0, 0)] + p[(1, 1)]).max(0.0).sqrt()
            }),
            nis: (nis_n > nisn0).then(|| (nis_sum - nis0) / (nis_n - nisn0) as f64),
            gnss_rejected: nav.gnss_rejected,
            frames_lost: self.stats.frames_lost,
            imu_gaps: self.decoder.imu_stats().gaps,
            withheld: self.stats.poses_withheld,
            silent_s: self.silent_for(now).unwrap_or(f64::INFINITY),
        };
        self.health_window = Some((
            now,
            self.stats,
            link.imu_messages,
            link.gnss_messages,
            nis_sum,
            nis_n,
        ));
        h
    }
}

/// ODOMETRY as ArduPilot accepts it (frame LOCAL_FRD, child BODY_FRD) and PX4 reads it: pose
/// from the pose estimate, velocity in the body frame with its covariance rotated there.
fn odometry(usec: u64, pose: &PoseEstimate, ekf: &Ekf, w_b: &Vec3, max_sigma: f64) -> MavMessage {
    let st = ekf.state();
    let q: Quat = st.q;
    let c = q.to_rotation_matrix().into_inner();
    let v_b = c.transpose() * st.v_n;
    let pvv = ekf.covariance().fixed_view::<3, 3>(IV, IV).into_owned();
    let pv_b = c.transpose() * pvv * c;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::earth;
    use mavlink::{MAVLinkV1MessageRaw, MAVLinkV2MessageRaw, MavHeader};

    const SPEED: f64 = 3.0;
    const YAW: f64 = 0.6;
    const BOOT_US: i64 = 10_000_000;

    /// A simulated ArduPilot flying level at constant velocity: RAW_IMU at 100 Hz, ATTITUDE at
    /// 10 Hz, GPS_RAW_INT at 5 Hz (exact positions), µs since its boot.
    struct Autopilot {
        origin: Origin,
        gnss: bool,
    }

    impl Autopilot {
        fn truth(t: f64) -> Vec3 {
            Vec3::new(SPEED * YAW.cos() * t, SPEED * YAW.sin() * t, -2.0)
        }
        fn heartbeat() -> MavMessage {
            MavMessage::HEARTBEAT(ap::HEARTBEAT_DATA {
                autopilot: ap::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                mavtype: ap::MavType::MAV_TYPE_QUADROTOR,
                ..Default::default()
            })
        }
        /// Messages due at tick k (10 ms each) of flight time t = k/100, stamped `time_us`.
        fn at(&self, k: u64, time_us: u64) -> Vec<MavMessage> {
            let t = k as f64 / 100.0;
            let g = earth::gravity(self.origin.geo.lat, 0.0);
            let q = Euler {
                roll: 0.0,
                pitch: 0.0,
                yaw: YAW,
            }
            .to_quat();
            let f = q.inverse() * Vec3::new(0.0, 0.0, -g);
            let mut out = vec![crate::mavlink::encode::raw_imu(time_us, &f, &Vec3::zeros())];
            if k % 10 == 0 {
                out.push(MavMessage::ATTITUDE(ap::ATTITUDE_DATA {
                    time_boot_ms: (time_us / 1000) as u32,
                    yaw: YAW as f32,
                    ..Default::default()
                }));
            }
            if k % 20 == 0 && self.gnss {
                out.push(crate::mavlink::encode::gps_raw_int(
                    time_us,
                    &GnssReading {
                        pos: self.origin.to_geodetic(&Self::truth(t)),
                        h_acc: 1.0,
                        v_acc: 2.0,
                        vel_n: Some(Vec3::new(SPEED * YAW.cos(), SPEED * YAW.sin(), 0.0)),
                    },
                ));
            }
            out
        }
        fn origin_msg(&self) -> MavMessage {
            let g = self.origin.geo;
            MavMessage::GPS_GLOBAL_ORIGIN(ap::GPS_GLOBAL_ORIGIN_DATA {
                latitude: (g.lat.to_degrees() * 1e7).round() as i32,
                longitude: (g.lon.to_degrees() * 1e7).round() as i32,
                altitude: (g.h * 1e3).round() as i32,
                time_usec: 0,
            })
        }
    }

    impl Autopilot {
        fn default_flight() -> Self {
            Autopilot {
                origin: Origin::protocol_default(),
                gnss: true,
            }
        }
    }

    /// A companion that has been told the autopilot's origin.
    fn with_origin() -> (Autopilot, Companion) {
        let ap = Autopilot::default_flight();
        let mut c = Companion::new(config(), None);
        c.on_message(0.0, 1, 1, &ap.origin_msg());
        (ap, c)
    }

    fn config() -> DaemonConfig {
        let mut c = DaemonConfig::default();
        c.autopilot.ekf_source_switching = true;
        c
    }

    /// Fly ticks `from..to` (host time = flight time), returning what the companion sent.
    fn fly(c: &mut Companion, ap: &Autopilot, from: u64, to: u64, boot_us: i64) -> Vec<MavMessage> {
        let mut sent = Vec::new();
        for k in from..to {
            let now = k as f64 / 100.0;
            for m in ap.at(k, (boot_us + k as i64 * 10_000) as u64) {
                c.on_message(now, 1, 1, &m);
            }
            if k % 10 == 0 {
                c.on_message(now, 1, 1, &Autopilot::heartbeat());
                c.on_tick(now);
            }
            sent.extend(c.take_outgoing());
        }
        sent
    }

    fn poses(sent: &[MavMessage]) -> Vec<&ap::VISION_POSITION_ESTIMATE_DATA> {
        sent.iter()
            .filter_map(|m| match m {
                MavMessage::VISION_POSITION_ESTIMATE(v) => Some(v),
                _ => None,
            })
            .collect()
    }

    fn texts(sent: &[MavMessage]) -> Vec<String> {
        sent.iter()
            .filter_map(|m| match m {
                MavMessage::STATUSTEXT(s) => Some(s.text.to_str().unwrap_or("?").to_string()),
                _ => None,
            })
            .collect()
    }

    fn commands(sent: &[MavMessage]) -> Vec<(ap::MavCmd, f32)> {
        sent.iter()
            .filter_map(|m| match m {
                MavMessage::COMMAND_LONG(c) => Some((c.command, c.param1)),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn asks_for_streams_initialises_and_sends_poses_at_30_hz_on_the_imu_clock() {
        let ap = Autopilot::default_flight();
        let mut c = Companion::new(config(), None);
        // Before the origin: streams and the origin are requested, nothing is estimated.
        let sent = fly(&mut c, &ap, 0, 100, BOOT_US);
        let cmds = commands(&sent);
        for id in [27.0, 24.0, 30.0] {
            assert!(
                cmds.contains(&(ap::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, id)),
                "{cmds:?}"
            );
        }
        assert!(cmds.contains(&(ap::MavCmd::MAV_CMD_REQUEST_MESSAGE, 49.0)));
        assert!(poses(&sent).is_empty() && c.navigator().is_none());
        let hb = sent
            .iter()
            .filter(|m| matches!(m, MavMessage::HEARTBEAT(_)))
            .count();
        assert_eq!(hb, 1, "one HEARTBEAT a second");
        c.on_message(1.0, 1, 1, &ap.origin_msg());
        let sent = fly(&mut c, &ap, 100, 1100, BOOT_US);
        assert_eq!(c.stats().initialisations, 1);
        assert_eq!(texts(&sent), vec!["mqnav: initialised, GNSS-aided"]);
        let p = poses(&sent);
        // 10 s at 30 Hz (the first pose comes with the first IMU sample after initialisation).
        assert!((p.len() as i64 - 300).abs() <= 2, "{} poses", p.len());
        for w in p.windows(2) {
            let dt = w[1].usec - w[0].usec;
            assert!((33_000..=34_000).contains(&dt), "{dt} µs between poses");
        }
        let last = p.last().unwrap();
        let t = (last.usec as i64 - BOOT_US) as f64 * 1e-6;
        let err = Vec3::new(last.x as f64, last.y as f64, last.z as f64) - Autopilot::truth(t);
        assert!(err.norm() < 1.0, "{err:?} at {t}");
        // Covariance from the filter: GNSS-aided position ~ the fixes' 1 m, never zero or NaN.
        assert!(last.covariance.iter().all(|x| x.is_finite()));
        assert!(
            last.covariance[0] > 0.01 && last.covariance[0] < 4.0,
            "{:?}",
            last.covariance
        );
        assert_eq!(last.reset_counter, 0);
    }

    #[test]
    fn gnss_loss_and_recovery_tell_the_pilot_and_switch_the_ekf_source() {
        let (mut ap, mut c) = with_origin();
        fly(&mut c, &ap, 0, 1000, BOOT_US);
        ap.gnss = false;
        let lost = fly(&mut c, &ap, 1000, 1500, BOOT_US);
        assert_eq!(c.mode(), Mode::DeadReckoning);
        assert_eq!(
            texts(&lost),
            vec!["mqnav: GNSS lost: inertial dead reckoning"]
        );
        assert!(commands(&lost).contains(&(ap::MavCmd::MAV_CMD_SET_EKF_SOURCE_SET, 2.0)));
        assert!(
            !poses(&lost).is_empty(),
            "poses keep coming in dead reckoning"
        );
        ap.gnss = true;
        let back = fly(&mut c, &ap, 1500, 1600, BOOT_US);
        assert_eq!(c.mode(), Mode::GnssAided);
        assert_eq!(texts(&back), vec!["mqnav: GNSS recovered: GNSS-aided"]);
        assert!(commands(&back).contains(&(ap::MavCmd::MAV_CMD_SET_EKF_SOURCE_SET, 1.0)));
    }

    #[test]
    fn an_autopilot_reboot_keeps_the_state_and_restamps_on_the_new_clock() {
        let (ap, mut c) = with_origin();
        fly(&mut c, &ap, 0, 1000, BOOT_US);
        // The autopilot reboots: its clock starts again near zero 2 s later.
        let after = fly(&mut c, &ap, 1200, 1500, 100_000 - 1200 * 10_000);
        assert_eq!(c.stats().clock_restarts, 1);
        assert_eq!(c.stats().initialisations, 1, "no re-initialisation");
        let p = poses(&after);
        assert!(p.len() > 80, "{}", p.len());
        assert!(
            p[0].usec < 200_000,
            "stamped with the new clock: {}",
            p[0].usec
        );
        // The origin and the streams are asked for again.
        let cmds = commands(&after);
        assert!(
            cmds.contains(&(ap::MavCmd::MAV_CMD_REQUEST_MESSAGE, 49.0)),
            "{cmds:?}"
        );
        let last = p.last().unwrap();
        let t = 14.99;
        let err = Vec3::new(last.x as f64, last.y as f64, last.z as f64) - Autopilot::truth(t);
        assert!(err.norm() < 3.0, "{err:?}");
    }

    #[test]
    fn odometry_is_sent_in_the_frames_ardupilot_accepts() {
        let ap = Autopilot::default_flight();
        let mut cfg = config();
        cfg.output.odometry = true;
        let mut c = Companion::new(cfg, None);
        c.on_message(0.0, 1, 1, &ap.origin_msg());
        let sent = fly(&mut c, &ap, 0, 600, BOOT_US);
        let odo: Vec<_> = sent
            .iter()
            .filter_map(|m| match m {
                MavMessage::ODOMETRY(o) => Some(o),
                _ => None,
            })
            .collect();
        assert_eq!(odo.len(), poses(&sent).len(), "one ODOMETRY per pose");
        let o = odo.last().unwrap();
        assert_eq!(o.frame_id, ap::MavFrame::MAV_FRAME_LOCAL_FRD);
        assert_eq!(o.child_frame_id, ap::MavFrame::MAV_FRAME_BODY_FRD);
        // Flying along the nose at 3 m/s: body velocity ≈ (3, 0, 0); attitude quaternion of yaw 0.6.
        assert!(
            (o.vx as f64 - SPEED).abs() < 0.3 && (o.vy as f64).abs() < 0.3,
            "{o:?}"
        );
        assert!(
            (o.q[0] as f64 - (YAW / 2.0).cos()).abs() < 0.01,
            "{:?}",
            o.q
        );
        assert!(
            (o.q[3] as f64 - (YAW / 2.0).sin()).abs() < 0.01,
            "{:?}",
            o.q
        );
        for i in [0, 6, 11, 15, 18, 20] {
            assert!(
                o.pose_covariance[i] > 0.0 && o.velocity_covariance[i] > 0.0,
                "{o:?}"
            );
        }
        assert!(o.velocity_covariance.iter().all(|x| x.is_finite()));
        assert!(o.quality > 50, "{}", o.quality);
    }

    #[test]
    fn a_silent_imu_stream_is_requested_again() {
        let (ap, mut c) = with_origin();
        fly(&mut c, &ap, 0, 300, BOOT_US);
        // The autopilot keeps its heartbeat but streams nothing (rebooted, intervals forgotten):
        // the second heartbeat without IMU brings the requests, without waiting for our clock.
        c.on_message(3.0, 1, 1, &Autopilot::heartbeat());
        assert!(commands(&c.take_outgoing()).is_empty());
        c.on_message(3.001, 1, 1, &Autopilot::heartbeat());
        let cmds = commands(&c.take_outgoing());
        assert!(
            cmds.contains(&(ap::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, 27.0)),
            "{cmds:?}"
        );
    }

    #[test]
    fn an_imu_clock_far_ahead_of_real_time_is_rebased_not_bridged() {
        let (ap, mut c) = with_origin();
        fly(&mut c, &ap, 0, 500, BOOT_US);
        // One timestamp 285 years ahead (2^53 µs), 10 ms after the last one on the host's clock.
        let jump = MavMessage::RAW_IMU(ap::RAW_IMU_DATA {
            time_usec: 1 << 53,
            zacc: -999,
            ..Default::default()
        });
        c.on_message(5.0, 1, 1, &jump);
        assert_eq!(c.stats().clock_restarts, 1);
        let sigma = c.health(5.0).horizontal_sigma_m.unwrap();
        assert!(
            sigma < 5.0,
            "bridged as a tiny gap, not years: σ_h {sigma} m"
        );
        assert_eq!(c.stats().initialisations, 1);
    }

    #[test]
    fn timesync_is_answered_on_the_autopilot_clock() {
        let ap = Autopilot::default_flight();
        let mut c = Companion::new(config(), None);
        fly(&mut c, &ap, 0, 50, BOOT_US);
        c.on_message(
            0.495,
            1,
            1,
            &MavMessage::TIMESYNC(ap::TIMESYNC_DATA {
                tc1: 0,
                ts1: 42,
                ..Default::default()
            }),
        );
        match &c.take_outgoing()[..] {
            [MavMessage::TIMESYNC(t)] => {
                assert_eq!(t.ts1, 42);
                // Last IMU at 10.49 s of its clock, received 5 ms ago.
                assert!((t.tc1 as f64 * 1e-9 - 10.495).abs() < 1e-6, "{}", t.tc1);
            }
            other => panic!("{other:?}"),
        }
        // A reply to somebody else's request (tc1 ≠ 0) is not answered.
        c.on_message(
            0.5,
            1,
            1,
            &MavMessage::TIMESYNC(ap::TIMESYNC_DATA {
                tc1: 5,
                ts1: 42,
                ..Default::default()
            }),
        );
        assert!(c.take_outgoing().is_empty());
    }

    fn v2_frame(seq: u8, msg: &MavMessage) -> MAVLinkMessageRaw {
        let mut raw = MAVLinkV2MessageRaw::new();
        let header = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: seq,
        };
        raw.serialize_message(header, msg);
        MAVLinkMessageRaw::V2(raw)
    }

    #[test]
    fn lost_and_reordered_frames_are_counted_from_sequence_numbers() {
        let mut c = Companion::new(config(), None);
        let hb = Autopilot::heartbeat();
        for seq in [250u8, 251, 255, 0, 3, 2] {
            c.on_frame(0.0, &v2_frame(seq, &hb));
        }
        let s = c.stats();
        // 252–254 and 1–2 missing; 2 then arrives late.
        assert_eq!((s.frames_lost, s.frames_out_of_order), (5, 1), "{s:?}");
        assert_eq!(c.autopilot(), Some(AutopilotKind::ArduPilot));
    }

    #[test]
    fn unsigned_frames_are_refused_when_signing_is_required() {
        let mut cfg = config();
        cfg.link.signing_key_file = Some("/etc/mqnav/key".into());
        let mut c = Companion::new(cfg, None);
        c.on_frame(0.0, &v2_frame(0, &Autopilot::heartbeat()));
        let mut v1 = MAVLinkV1MessageRaw::new();
        v1.serialize_message(MavHeader::default(), &Autopilot::heartbeat());
        c.on_frame(0.0, &MAVLinkMessageRaw::V1(v1));
        assert_eq!(c.stats().unsigned_rejected, 2);
        assert_eq!(c.autopilot(), None, "nothing of them was used");
    }

    #[test]
    fn the_autopilots_origin_moving_is_a_reset() {
        let (ap, mut c) = with_origin();
        let before = fly(&mut c, &ap, 0, 300, BOOT_US);
        let moved = Autopilot {
            origin: Origin::new(earth::displace(&ap.origin.geo, &Vec3::new(10.0, 0.0, 0.0))),
            gnss: true,
        };
        c.on_message(3.0, 1, 1, &moved.origin_msg());
        let after = fly(&mut c, &ap, 300, 400, BOOT_US);
        let (b, a) = (poses(&before), poses(&after));
        assert_eq!(b.last().unwrap().reset_counter + 1, a[0].reset_counter);
        // The same place, 10 m further south of the new origin.
        let t = |p: &ap::VISION_POSITION_ESTIMATE_DATA| (p.usec as i64 - BOOT_US) as f64 * 1e-6;
        let expect = Autopilot::truth(t(a[0])).x - 10.0;
        assert!(
            (a[0].x as f64 - expect).abs() < 1.0,
            "{} vs {expect}",
            a[0].x
        );
    }

    #[test]
    fn health_line_reports_rates_and_mode() {
        let (ap, mut c) = with_origin();
        fly(&mut c, &ap, 0, 200, BOOT_US);
        c.health(1.99);
        fly(&mut c, &ap, 200, 700, BOOT_US);
        let h = c.health(6.99);
        assert!((h.imu_hz - 100.0).abs() < 1.0, "{h:?}");
        assert!(
            (h.gnss_hz - 5.0).abs() < 0.3 && (h.pose_hz - 30.0).abs() < 0.5,
            "{h:?}"
        );
        let line = h.to_string();
        assert!(
            line.starts_with("mode=GNSS-aided ap=ardupilot imu=100Hz"),
            "{line}"
        );
    }
}
