//! The simulated autopilot, sans-IO: time in → messages out, messages in → reactions.
//!
//! It behaves as ArduPilot or PX4 does towards a companion computer (`shared/AUTOPILOTS.md`):
//! * HEARTBEAT at 1 Hz (MAV_AUTOPILOT_ARDUPILOTMEGA or _PX4, MAV_TYPE_QUADROTOR or
//!   _GROUND_ROVER), GPS_GLOBAL_ORIGIN once after boot (once its EKF has an origin) and again
//!   when the origin moves;
//! * sensor streams only at the rates asked for with MAV_CMD_SET_MESSAGE_INTERVAL (or
//!   REQUEST_DATA_STREAM), unless configured to stream at boot (ArduPilot's SRx_ parameters):
//!   IMU messages at min(requested, recording rate) by decimation, GPS_RAW_INT at the receiver's
//!   fixes (asking for more than the receiver gives repeats nothing), ATTITUDE at the rate asked;
//! * where the scenario has the S7 barometer: SCALED_PRESSURE at the barometer's 10 Hz when asked
//!   (ArduPilot), or its readings in the next HIGHRES_IMU with `fields_updated` marking them (PX4);
//!   GPS_RAW_INT's velocity is the S7 receiver's with its accuracy where the scenario says so;
//! * HEARTBEAT's MAV_MODE_FLAG_SAFETY_ARMED, and EXTENDED_SYS_STATE at the rate asked: armed
//!   and IN_AIR (a rover: UNDEFINED) but where the scenario has the vehicle on the ground,
//!   disarmed and ON_GROUND;
//! * COMMAND_ACK for every COMMAND_LONG addressed to it: SET_MESSAGE_INTERVAL, REQUEST_MESSAGE
//!   (GPS_GLOBAL_ORIGIN, HEARTBEAT), SET_EKF_SOURCE_SET (recorded), anything else UNSUPPORTED;
//! * TIMESYNC requests answered with its clock in ns.
//!
//! Clock: µs since the simulated autopilot booted, `boot_offset_s` before the replay start; a
//! reboot restarts it at 0, silences the autopilot for its downtime and forgets the requested
//! intervals. [`Autopilot::dataset_time`] undoes that for scoring.

use crate::recording::Recording;
use crate::scenario::Scenario;
use mavlink::dialects::ardupilotmega::{self as ap, MavCmd, MavMessage, MavResult};
use mavlink::{MavHeader, Message, MessageData};
use mqnav::earth::{Geodetic, Origin};
use mqnav::frames::Vec3;
use std::collections::BTreeMap;

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum AutopilotKind {
    #[value(name = "ardupilot")]
    ArduPilot,
    #[value(name = "px4")]
    Px4,
}

/// The IMU message the autopilot streams at boot (all three can be requested).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, clap::ValueEnum)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum ImuMessage {
    /// ArduPilot: milli-g, milli-rad/s, `time_usec`.
    #[value(name = "raw-imu")]
    RawImu,
    /// Same scaling, `time_boot_ms`.
    #[value(name = "scaled-imu")]
    ScaledImu,
    /// PX4: SI floats.
    #[value(name = "highres-imu")]
    HighresImu,
}

impl ImuMessage {
    pub fn id(self) -> u32 {
        match self {
            Self::RawImu => ap::RAW_IMU_DATA::ID,
            Self::ScaledImu => ap::SCALED_IMU_DATA::ID,
            Self::HighresImu => ap::HIGHRES_IMU_DATA::ID,
        }
    }
    pub fn for_autopilot(kind: AutopilotKind) -> Self {
        match kind {
            AutopilotKind::ArduPilot => Self::RawImu,
            AutopilotKind::Px4 => Self::HighresImu,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct AutopilotConfig {
    pub kind: AutopilotKind,
    pub imu_message: ImuMessage,
    pub system_id: u8,
    pub component_id: u8,
    /// The autopilot's uptime at the replay start, s.
    pub boot_offset_s: f64,
    /// Stream IMU, GPS_RAW_INT and ATTITUDE from boot without being asked.
    pub streams_at_boot: bool,
    /// ATTITUDE rate when a request asks for the default (interval 0) or at boot, Hz.
    pub default_attitude_hz: f64,
    /// Seconds after the replay start before the EKF has an origin (as an autopilot waiting for
    /// its GPS lock): until then GPS_GLOBAL_ORIGIN is neither sent nor given when asked for.
    pub origin_after_s: f64,
    /// Seconds after coming back from a reboot before the EKF sets an origin of its own (as
    /// ArduPilot's EKF3, which waits for its GPS checks: 15–20 s in SITL); until then it takes
    /// one told with SET_GPS_GLOBAL_ORIGIN, as EKF3 does while it has none.
    pub origin_after_reboot_s: f64,
    /// Seconds after coming back from a reboot before the EKF takes a told origin (ArduCopter
    /// SITL: EKF3's cores run about 1.6 s after "ArduPilot Ready"); one told sooner is ignored.
    pub told_origin_after_reboot_s: f64,
}

impl Default for AutopilotConfig {
    fn default() -> Self {
        Self {
            kind: AutopilotKind::ArduPilot,
            imu_message: ImuMessage::RawImu,
            system_id: 1,
            component_id: 1,
            boot_offset_s: 20.0,
            streams_at_boot: false,
            default_attitude_hz: 10.0,
            origin_after_s: 0.0,
            origin_after_reboot_s: 0.0,
            told_origin_after_reboot_s: 0.0,
        }
    }
}

/// A message and the replay time (reference clock, s) it leaves the autopilot at.
#[derive(Debug, Clone, PartialEq)]
pub struct Emitted {
    pub t: f64,
    pub msg: MavMessage,
}

/// A fix as sent, for the scorer and the plot.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct SentFix {
    pub t: f64,
    /// NED about the origin, m, including any jump.
    pub p_n: [f64; 3],
    pub jumped: bool,
}

/// A command the daemon sent and what the autopilot answered.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CommandRecord {
    pub t: f64,
    pub command: String,
    pub params: [f32; 2],
    pub result: String,
}

#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct AutopilotStats {
    /// Messages emitted, by name.
    pub sent: BTreeMap<String, u64>,
    /// Messages received from others, by name (ignored ones included).
    pub received: BTreeMap<String, u64>,
    pub commands: Vec<CommandRecord>,
    /// MAV_CMD_SET_EKF_SOURCE_SET: (time, source set).
    pub ekf_source_sets: Vec<(f64, u8)>,
    /// Messages that arrived while the autopilot was rebooting (lost).
    pub received_while_down: u64,
    pub reboots: u64,
    pub fixes: Vec<SentFix>,
    pub no_fix_messages: u64,
    pub imu_samples_withheld: u64,
    /// Time of the first 3-D fix sent: from then on the daemon can initialise.
    pub first_fix_t: Option<f64>,
}

#[derive(Debug, Clone, Copy)]
struct Stream {
    interval_s: f64,
    due: f64,
}

/// The simulated autopilot.
#[derive(Debug, Clone)]
pub struct Autopilot<'a> {
    cfg: AutopilotConfig,
    rec: &'a Recording,
    sc: &'a Scenario,
    origin: Origin,
    next_sample: usize,
    next_fix: usize,
    next_baro: usize,
    /// Replay time of the current boot (its clock's 0), and of every boot so far.
    boot_t: f64,
    boots: Vec<f64>,
    up_at: f64,
    reboots_done: usize,
    streams: BTreeMap<u32, Stream>,
    origin_due: bool,
    /// Replay time from which the EKF has an origin.
    origin_at: f64,
    seq: u8,
    now: f64,
    stats: AutopilotStats,
}

const HEARTBEAT_ID: u32 = ap::HEARTBEAT_DATA::ID;
const ORIGIN_ID: u32 = ap::GPS_GLOBAL_ORIGIN_DATA::ID;
const GPS_ID: u32 = ap::GPS_RAW_INT_DATA::ID;
const ATTITUDE_ID: u32 = ap::ATTITUDE_DATA::ID;
const BARO_ID: u32 = ap::SCALED_PRESSURE_DATA::ID;
const EXT_STATE_ID: u32 = ap::EXTENDED_SYS_STATE_DATA::ID;
const IMU_IDS: [u32; 3] = [
    ap::RAW_IMU_DATA::ID,
    ap::SCALED_IMU_DATA::ID,
    ap::HIGHRES_IMU_DATA::ID,
];

impl<'a> Autopilot<'a> {
    pub fn new(cfg: AutopilotConfig, rec: &'a Recording, sc: &'a Scenario) -> Self {
        let boot_t = rec.t0 - cfg.boot_offset_s;
        let mut a = Self {
            cfg,
            rec,
            sc,
            origin: Origin::protocol_default(),
            next_sample: 0,
            next_fix: 0,
            next_baro: 0,
            boot_t,
            boots: vec![boot_t],
            up_at: f64::NEG_INFINITY,
            reboots_done: 0,
            streams: BTreeMap::new(),
            origin_due: true,
            origin_at: rec.t0 + cfg.origin_after_s,
            seq: 0,
            now: rec.t0,
            stats: AutopilotStats::default(),
        };
        a.boot_streams(rec.t0);
        a
    }

    pub fn config(&self) -> &AutopilotConfig {
        &self.cfg
    }
    pub fn stats(&self) -> &AutopilotStats {
        &self.stats
    }
    pub fn recording(&self) -> &Recording {
        self.rec
    }
    /// Replay time of every boot's clock zero.
    pub fn boots(&self) -> &[f64] {
        &self.boots
    }
    /// Whether every IMU sample has been played.
    pub fn done(&self) -> bool {
        self.next_sample >= self.rec.samples.len()
    }
    /// Whether any IMU stream is on (the daemon asked for one, or it streams at boot).
    pub fn imu_streaming(&self) -> bool {
        IMU_IDS.iter().any(|id| self.streams.contains_key(id))
    }
    /// Whether the autopilot is down (rebooting) at replay time t.
    pub fn down_at(&self, t: f64) -> bool {
        t < self.up_at
    }
    /// Whether the EKF has its origin at replay time t.
    pub fn origin_known(&self, t: f64) -> bool {
        t >= self.origin_at - 1e-9
    }
    /// The EKF origin moves by `offset_n` (NED, m; as when the autopilot's EKF is reset to a new
    /// origin): GPS_GLOBAL_ORIGIN is sent again at the next tick. The fixes stay where they are.
    pub fn move_origin(&mut self, offset_n: &Vec3) {
        self.origin = Origin::new(mqnav::earth::displace(&self.origin.geo, offset_n));
        self.origin_due = true;
    }
    /// The time of the next IMU sample (the autopilot's tick), if any.
    pub fn next_tick(&self) -> Option<f64> {
        self.rec.samples.get(self.next_sample).map(|s| s.t)
    }

    /// The autopilot clock at replay time t, µs since boot.
    pub fn clock_us(&self, t: f64) -> u64 {
        ((t - self.boot_t) * 1e6).round().max(0.0) as u64
    }

    /// Replay time of a timestamp on the autopilot clock (µs since boot) that the daemon sent back
    /// at replay time `received_t`: the latest boot for which it lies within that boot's life
    /// and not in the future.
    pub fn dataset_time(&self, usec: u64, received_t: f64) -> Option<f64> {
        dataset_time(&self.boots, usec, received_t)
    }

    /// The header of the next frame (sequence numbers advance per frame, as on a real link).
    pub fn next_header(&mut self) -> MavHeader {
        let h = MavHeader {
            system_id: self.cfg.system_id as u32,
            component_id: self.cfg.component_id,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        h
    }

    fn boot_streams(&mut self, t: f64) {
        self.streams.clear();
        let on = |hz: f64| Stream {
            interval_s: 1.0 / hz,
            due: t,
        };
        self.streams.insert(HEARTBEAT_ID, on(1.0));
        if self.cfg.streams_at_boot {
            self.streams
                .insert(self.cfg.imu_message.id(), on(self.rec.rate_hz()));
            self.streams.insert(GPS_ID, on(self.rec.gnss.rate_hz));
            self.streams
                .insert(ATTITUDE_ID, on(self.cfg.default_attitude_hz));
            self.streams.insert(
                BARO_ID,
                on(mqnav::eval::gnss_sim::FieldSensors::PROTOCOL.baro_rate_hz),
            );
            self.streams.insert(EXT_STATE_ID, on(1.0));
        }
    }

    /// The messages sent before the replay starts, while the harness waits for the daemon's
    /// requests: a HEARTBEAT and, the first time, GPS_GLOBAL_ORIGIN. Replay time stays at t0.
    pub fn preroll(&mut self, out: &mut Vec<Emitted>) {
        let t = self.rec.t0;
        self.emit(t, self.heartbeat(), out);
        if self.origin_known(t) && std::mem::take(&mut self.origin_due) {
            self.emit(t, self.origin_msg(t), out);
        }
        if let Some(s) = self.streams.get_mut(&HEARTBEAT_ID) {
            s.due = t + s.interval_s;
        }
    }

    /// Play the recording up to replay time `until` (inclusive): everything due, in time order.
    pub fn advance(&mut self, until: f64, out: &mut Vec<Emitted>) {
        let dt = 1.0 / self.rec.rate_hz();
        while let Some(s) = self.rec.samples.get(self.next_sample) {
            if s.t > until + 1e-9 {
                break;
            }
            let (t, k) = (s.t, self.next_sample);
            self.next_sample += 1;
            self.now = t;
            let rel = t - self.rec.t0;
            if let Some(r) = self.sc.reboots.get(self.reboots_done) {
                if rel >= r.at - 1e-9 {
                    self.reboot(self.rec.t0 + r.at, r.downtime_s);
                }
            }
            if self.down_at(t) {
                // Fixes computed while down are never sent.
                while self.next_fix < self.rec.fixes.len()
                    && self.rec.fixes[self.next_fix].t <= t + 1e-9
                {
                    self.next_fix += 1;
                }
                self.baro_due(t);
                continue;
            }
            if self.take_due(HEARTBEAT_ID, t, dt) {
                self.emit(t, self.heartbeat(), out);
            }
            if self.origin_known(t)
                && (std::mem::take(&mut self.origin_due) || self.take_due(ORIGIN_ID, t, dt))
            {
                self.emit(t, self.origin_msg(t), out);
            }
            let gap = self.sc.in_imu_gap(rel);
            // The barometer's readings due by now (PX4's ride on its next HIGHRES_IMU).
            let baro = self.baro_due(t).last().map(|b| (b.t, b.alt_m));
            let mut baro_sent = false;
            for id in IMU_IDS {
                if self.take_due(id, t, dt) {
                    if gap {
                        self.stats.imu_samples_withheld += 1;
                    } else {
                        let px4_baro = baro.filter(|_| id == ap::HIGHRES_IMU_DATA::ID);
                        baro_sent |= px4_baro.is_some();
                        self.emit(t, self.imu_msg(id, k, px4_baro.map(|b| b.1)), out);
                    }
                }
            }
            if let Some((tb, alt)) = baro.filter(|_| !baro_sent) {
                if self.take_due(BARO_ID, t, dt) {
                    let ms = (self.clock_us(tb) / 1000) as u32;
                    self.emit(t, crate::encode::scaled_pressure(ms, alt), out);
                }
            }
            let fix_delay = self.sc.gnss_lag_s + self.sc.gnss_send_delay_s;
            while self.next_fix < self.rec.fixes.len()
                && self.rec.fixes[self.next_fix].t + fix_delay <= t + 1e-9
            {
                let j = self.next_fix;
                self.next_fix += 1;
                let period = 1.0 / self.rec.gnss.rate_hz;
                if self.take_due(GPS_ID, t, period) {
                    if let Some(m) = self.gps_msg(j, t) {
                        self.emit(t, m, out);
                    }
                }
            }
            if self.take_due(ATTITUDE_ID, t, dt) {
                self.emit(t, self.attitude_msg(k, t), out);
            }
            if self.take_due(EXT_STATE_ID, t, dt) {
                self.emit(t, self.extended_sys_state(), out);
            }
        }
        self.now = self.now.max(until.min(self.rec.t_end));
    }

    // REQUEST_DATA_STREAM is deprecated in the XML; ArduPilot still honours it.
    #[allow(deprecated)]
    /// React to a message from system `from` at replay time t (the barrier's TIMESYNC replies are
    /// the harness's business and never reach here).
    pub fn on_message(
        &mut self,
        t: f64,
        from: MavHeader,
        msg: &MavMessage,
        out: &mut Vec<Emitted>,
    ) {
        *self
            .stats
            .received
            .entry(msg.message_name().to_string())
            .or_default() += 1;
        if self.down_at(t) {
            self.stats.received_while_down += 1;
            return;
        }
        let for_me = |sys: u8, comp: u8| {
            (sys == 0 || sys == self.cfg.system_id) && (comp == 0 || comp == self.cfg.component_id)
        };
        match msg {
            MavMessage::COMMAND_LONG(c) if for_me(c.target_system, c.target_component) => {
                let mut follow = Vec::new();
                let result = self.command(t, c, &mut follow);
                self.stats.commands.push(CommandRecord {
                    t,
                    command: format!("{:?}", c.command),
                    params: [c.param1, c.param2],
                    result: format!("{result:?}"),
                });
                // The ACK goes first, then any message the command asked for.
                let ack = MavMessage::COMMAND_ACK(ap::COMMAND_ACK_DATA {
                    command: c.command,
                    result,
                    progress: 0,
                    result_param2: 0,
                    target_system: from.system_id as u8,
                    target_component: from.component_id,
                });
                self.emit(t, ack, out);
                for m in follow {
                    self.emit(t, m, out);
                }
            }
            // Taken only while the EKF has no origin (EKF3's setOriginLLH refuses one otherwise).
            MavMessage::SET_GPS_GLOBAL_ORIGIN(o)
                if o.target_system == self.cfg.system_id
                    && !self.origin_known(t)
                    && t >= self.up_at + self.cfg.told_origin_after_reboot_s =>
            {
                self.origin = Origin::new(Geodetic {
                    lat: (o.latitude as f64 * 1e-7).to_radians(),
                    lon: (o.longitude as f64 * 1e-7).to_radians(),
                    h: o.altitude as f64 * 1e-3,
                });
                self.origin_at = t;
                self.origin_due = true;
            }
            MavMessage::REQUEST_DATA_STREAM(r) if for_me(r.target_system, r.target_component) => {
                self.data_stream(t, r);
            }
            MavMessage::TIMESYNC(ts) if ts.tc1 == 0 => {
                let reply = MavMessage::TIMESYNC(ap::TIMESYNC_DATA {
                    tc1: (self.clock_us(t) * 1000) as i64,
                    ts1: ts.ts1,
                    target_system: from.system_id as u8,
                    target_component: from.component_id,
                });
                self.emit(t, reply, out);
            }
            _ => {}
        }
    }

    /// Execute a command; messages it asks for go to `follow`.
    fn command(
        &mut self,
        t: f64,
        c: &ap::COMMAND_LONG_DATA,
        follow: &mut Vec<MavMessage>,
    ) -> MavResult {
        match c.command {
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = c.param1 as u32;
                let Some(default_hz) = self.default_rate_hz(id) else {
                    return MavResult::MAV_RESULT_FAILED;
                };
                let us = c.param2;
                if !(us.is_finite() && c.param1.fract() == 0.0 && c.param1 >= 0.0) {
                    return MavResult::MAV_RESULT_DENIED;
                }
                if us == -1.0 {
                    self.streams.remove(&id);
                } else if us == 0.0 {
                    self.set_stream(id, 1.0 / default_hz, t);
                } else if us > 0.0 {
                    self.set_stream(id, us as f64 * 1e-6, t);
                } else {
                    return MavResult::MAV_RESULT_DENIED;
                }
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => match c.param1 as u32 {
                ORIGIN_ID if c.param1.fract() == 0.0 && self.origin_known(t) => {
                    follow.push(self.origin_msg(t));
                    MavResult::MAV_RESULT_ACCEPTED
                }
                HEARTBEAT_ID if c.param1 == 0.0 => {
                    follow.push(self.heartbeat());
                    MavResult::MAV_RESULT_ACCEPTED
                }
                _ => MavResult::MAV_RESULT_FAILED,
            },
            MavCmd::MAV_CMD_SET_EKF_SOURCE_SET => {
                if [1.0, 2.0, 3.0].contains(&c.param1) {
                    self.stats.ekf_source_sets.push((t, c.param1 as u8));
                    MavResult::MAV_RESULT_ACCEPTED
                } else {
                    MavResult::MAV_RESULT_DENIED
                }
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }

    /// ArduPilot's legacy stream groups: RAW_SENSORS → the IMU message, EXTENDED_STATUS →
    /// GPS_RAW_INT, EXTRA1 → ATTITUDE, ALL → all three.
    #[allow(deprecated)]
    fn data_stream(&mut self, t: f64, r: &ap::REQUEST_DATA_STREAM_DATA) {
        use ap::MavDataStream as S;
        let ids: Vec<u32> = match r.req_stream_id {
            S::MAV_DATA_STREAM_ALL => vec![self.cfg.imu_message.id(), GPS_ID, ATTITUDE_ID],
            S::MAV_DATA_STREAM_RAW_SENSORS => vec![self.cfg.imu_message.id()],
            S::MAV_DATA_STREAM_EXTENDED_STATUS => vec![GPS_ID],
            S::MAV_DATA_STREAM_EXTRA1 => vec![ATTITUDE_ID],
            _ => vec![],
        };
        for id in ids {
            if r.start_stop == 0 || r.req_message_rate == 0 {
                self.streams.remove(&id);
            } else {
                self.set_stream(id, 1.0 / r.req_message_rate as f64, t);
            }
        }
    }

    /// The barometer's readings up to t (none without the scenario's barometer), consumed.
    fn baro_due(&mut self, t: f64) -> Vec<mqnav::nav::aiding::baro::BaroSample> {
        let from = self.next_baro;
        while self.next_baro < self.rec.baro.len() && self.rec.baro[self.next_baro].t <= t + 1e-9 {
            self.next_baro += 1;
        }
        if self.sc.barometer {
            self.rec.baro[from..self.next_baro].to_vec()
        } else {
            Vec::new()
        }
    }

    fn default_rate_hz(&self, id: u32) -> Option<f64> {
        match id {
            HEARTBEAT_ID | ORIGIN_ID | EXT_STATE_ID => Some(1.0),
            BARO_ID => Some(mqnav::eval::gnss_sim::FieldSensors::PROTOCOL.baro_rate_hz),
            GPS_ID => Some(self.rec.gnss.rate_hz),
            ATTITUDE_ID => Some(self.cfg.default_attitude_hz),
            id if IMU_IDS.contains(&id) => Some(self.rec.rate_hz()),
            _ => None,
        }
    }

    fn set_stream(&mut self, id: u32, interval_s: f64, t: f64) {
        // Nothing streams faster than its source produces.
        let floor = match id {
            GPS_ID => 0.0,
            _ => 1.0 / self.rec.rate_hz(),
        };
        self.streams.insert(
            id,
            Stream {
                interval_s: interval_s.max(floor),
                due: t,
            },
        );
    }

    /// Whether stream `id` is due at t (`tol`: half its source's sample period absorbs rounding).
    fn take_due(&mut self, id: u32, t: f64, period: f64) -> bool {
        let Some(s) = self.streams.get_mut(&id) else {
            return false;
        };
        if t + 0.5 * period < s.due {
            return false;
        }
        s.due += s.interval_s;
        if s.due <= t {
            // Fell behind (a reboot, an IMU gap): restart the schedule from now.
            s.due = t + s.interval_s;
        }
        true
    }

    fn reboot(&mut self, at: f64, downtime: f64) {
        self.reboots_done += 1;
        self.stats.reboots += 1;
        self.boot_t = at;
        self.boots.push(at);
        self.up_at = at + downtime;
        self.origin_due = true;
        self.origin_at = self
            .origin_at
            .max(self.up_at + self.cfg.origin_after_reboot_s);
        self.boot_streams(self.up_at);
    }

    fn count_sent(&mut self, name: &str) {
        *self.stats.sent.entry(name.to_string()).or_default() += 1;
    }

    fn emit(&mut self, t: f64, msg: MavMessage, out: &mut Vec<Emitted>) {
        self.count_sent(msg.message_name());
        out.push(Emitted { t, msg });
    }

    /// Its HEARTBEAT.
    pub fn heartbeat(&self) -> MavMessage {
        let mavtype = match self.rec.platform {
            mqnav::dataset::Platform::Quadrotor => ap::MavType::MAV_TYPE_QUADROTOR,
            mqnav::dataset::Platform::RcCar => ap::MavType::MAV_TYPE_GROUND_ROVER,
        };
        let (autopilot, custom_mode) = match self.cfg.kind {
            // Copter mode 0 (STABILIZE).
            AutopilotKind::ArduPilot => (ap::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA, 0),
            // PX4 main mode MANUAL (1) in bits 16–23.
            AutopilotKind::Px4 => (ap::MavAutopilot::MAV_AUTOPILOT_PX4, 1 << 16),
        };
        use ap::MavModeFlag as F;
        let on_ground = self.on_ground();
        let armed = match on_ground {
            true => F::empty(),
            false => F::MAV_MODE_FLAG_SAFETY_ARMED,
        };
        MavMessage::HEARTBEAT(ap::HEARTBEAT_DATA {
            custom_mode,
            mavtype,
            autopilot,
            base_mode: F::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                | F::MAV_MODE_FLAG_STABILIZE_ENABLED
                | armed,
            system_status: match on_ground {
                true => ap::MavState::MAV_STATE_STANDBY,
                false => ap::MavState::MAV_STATE_ACTIVE,
            },
            mavlink_version: 3,
        })
    }

    /// Whether the scenario has the vehicle on the ground now.
    fn on_ground(&self) -> bool {
        self.sc.on_ground_at(self.now - self.rec.t0)
    }

    /// Its EXTENDED_SYS_STATE: ON_GROUND where the scenario says so, else a multirotor IN_AIR
    /// and a rover UNDEFINED (ArduPilot's default for vehicles without a land detector).
    fn extended_sys_state(&self) -> MavMessage {
        use ap::MavLandedState as L;
        let landed_state = match (self.on_ground(), self.rec.platform) {
            (true, _) => L::MAV_LANDED_STATE_ON_GROUND,
            (false, mqnav::dataset::Platform::Quadrotor) => L::MAV_LANDED_STATE_IN_AIR,
            (false, mqnav::dataset::Platform::RcCar) => L::MAV_LANDED_STATE_UNDEFINED,
        };
        MavMessage::EXTENDED_SYS_STATE(ap::EXTENDED_SYS_STATE_DATA {
            vtol_state: ap::MavVtolState::MAV_VTOL_STATE_UNDEFINED,
            landed_state,
        })
    }

    fn origin_msg(&self, t: f64) -> MavMessage {
        let g = self.origin.geo;
        MavMessage::GPS_GLOBAL_ORIGIN(ap::GPS_GLOBAL_ORIGIN_DATA {
            latitude: (g.lat.to_degrees() * 1e7).round() as i32,
            longitude: (g.lon.to_degrees() * 1e7).round() as i32,
            altitude: (g.h * 1e3).round() as i32,
            time_usec: self.clock_us(t),
        })
    }

    /// IMU message `id` of sample k; HIGHRES_IMU carries the barometer's `alt_m` when given.
    fn imu_msg(&self, id: u32, k: usize, alt_m: Option<f64>) -> MavMessage {
        let s = &self.rec.samples[k];
        let time_usec = self.clock_us(s.t);
        let w = s.w_b;
        match id {
            ap::RAW_IMU_DATA::ID => crate::encode::raw_imu(time_usec, &s.f_b, &w),
            ap::SCALED_IMU_DATA::ID => {
                crate::encode::scaled_imu((time_usec / 1000) as u32, &s.f_b, &w)
            }
            _ => match alt_m {
                Some(a) => crate::encode::highres_imu_with_pressure(time_usec, &s.f_b, &w, a),
                None => crate::encode::highres_imu(time_usec, &s.f_b, &w),
            },
        }
    }

    fn gps_msg(&mut self, j: usize, t: f64) -> Option<MavMessage> {
        let fix = self.rec.fixes[j];
        let rel = fix.t - self.rec.t0;
        // Stamped when the receiver delivers it (the fix time on ArduPilot's boot clock).
        let time_usec = self.clock_us(fix.t + self.sc.gnss_lag_s);
        if self.sc.fix_withheld(rel) {
            if self.sc.outage_silent {
                return None;
            }
            self.stats.no_fix_messages += 1;
            return Some(MavMessage::GPS_RAW_INT(ap::GPS_RAW_INT_DATA {
                time_usec,
                fix_type: ap::GpsFixType::GPS_FIX_TYPE_NO_FIX,
                eph: u16::MAX,
                epv: u16::MAX,
                vel: u16::MAX,
                cog: u16::MAX,
                ..Default::default()
            }));
        }
        let jump = self.sc.jump_at(rel);
        let p = fix.p_n + jump.unwrap_or_else(Vec3::zeros);
        let g = self.origin.to_geodetic(&p);
        // The S7 receiver's velocity with its accuracy, or (S1–S6) the reference velocity
        // without one, which initialises the daemon as the protocol's initial state but is
        // never fused.
        let (v, vel_acc) = match (self.sc.receiver_velocity, fix.vel) {
            (true, Some(v)) => (v.v_n, Some(v.sigma_ne)),
            _ => (self.rec.velocity(fix.t).unwrap_or_else(Vec3::zeros), None),
        };
        self.stats.fixes.push(SentFix {
            t,
            p_n: [p.x, p.y, p.z],
            jumped: jump.is_some(),
        });
        self.stats.first_fix_t.get_or_insert(t);
        Some(crate::encode::gps_raw_int(
            time_usec,
            &mqnav::mavlink::decode::GnssReading {
                pos: g,
                h_acc: fix.h_acc,
                v_acc: fix.v_acc,
                vel_n: Some(v),
                vel_acc,
            },
        ))
    }

    fn attitude_msg(&self, k: usize, t: f64) -> MavMessage {
        let a = self.rec.attitude[k];
        let w = self.rec.samples[k].w_b;
        MavMessage::ATTITUDE(ap::ATTITUDE_DATA {
            time_boot_ms: (self.clock_us(t) / 1000) as u32,
            roll: a.roll as f32,
            pitch: a.pitch as f32,
            yaw: a.yaw as f32,
            rollspeed: w.x as f32,
            pitchspeed: w.y as f32,
            yawspeed: w.z as f32,
        })
    }
}

/// See [`Autopilot::dataset_time`]: `boots` are the replay times of each boot's clock zero, in order.
pub fn dataset_time(boots: &[f64], usec: u64, received_t: f64) -> Option<f64> {
    let a = usec as f64 * 1e-6;
    let mut best = None;
    for (k, &b) in boots.iter().enumerate() {
        let t = b + a;
        let alive = boots.get(k + 1).is_none_or(|&next| t < next);
        if alive && t <= received_t + 0.5 {
            best = Some(t);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flights::synthetic_path;
    use mqnav::nav::aiding::gnss::GnssModel;

    fn rec() -> Recording {
        Recording::new(&synthetic_path(true), 0, &GnssModel::default(), 0).unwrap()
    }

    fn hdr() -> MavHeader {
        MavHeader {
            system_id: 1,
            component_id: 197,
            sequence: 0,
        }
    }

    fn cmd(command: MavCmd, p1: f32, p2: f32) -> MavMessage {
        MavMessage::COMMAND_LONG(ap::COMMAND_LONG_DATA {
            command,
            param1: p1,
            param2: p2,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        })
    }

    fn names(v: &[Emitted]) -> Vec<&'static str> {
        v.iter().map(|e| e.msg.message_name()).collect()
    }

    fn count(v: &[Emitted], name: &str) -> usize {
        v.iter().filter(|e| e.msg.message_name() == name).count()
    }

    fn interval(ap: &mut Autopilot, id: u32, us: f32, out: &mut Vec<Emitted>) {
        let t = ap.now;
        ap.on_message(
            t,
            hdr(),
            &cmd(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, id as f32, us),
            out,
        );
    }

    #[test]
    fn only_heartbeats_until_streams_are_requested_then_at_the_requested_rates() {
        let r = rec();
        let sc = Scenario::clean();
        let mut a = Autopilot::new(AutopilotConfig::default(), &r, &sc);
        let mut out = vec![];
        a.preroll(&mut out);
        assert_eq!(names(&out), ["HEARTBEAT", "GPS_GLOBAL_ORIGIN"]);
        out.clear();
        a.advance(2.0, &mut out);
        assert!(!a.imu_streaming());
        assert_eq!(names(&out), ["HEARTBEAT", "HEARTBEAT"], "t = 1 s and 2 s");
        out.clear();
        // IMU at 1000 Hz (capped at the recording's 120), GPS at 5 Hz (the receiver's 1 Hz),
        // ATTITUDE at 20 Hz.
        interval(&mut a, 27, 1000.0, &mut out);
        interval(&mut a, 24, 200_000.0, &mut out);
        interval(&mut a, 30, 50_000.0, &mut out);
        assert_eq!(count(&out, "COMMAND_ACK"), 3);
        assert!(out.iter().all(|e| matches!(&e.msg, MavMessage::COMMAND_ACK(k) if k.result == MavResult::MAV_RESULT_ACCEPTED)));
        out.clear();
        a.advance(12.0, &mut out);
        assert_eq!(count(&out, "RAW_IMU"), 10 * 120);
        assert_eq!(count(&out, "GPS_RAW_INT"), 10);
        // Streams start at the request (t = 2 s): 20 Hz over (2, 12] is 201 messages.
        assert_eq!(count(&out, "ATTITUDE"), 10 * 20 + 1);
        assert_eq!(count(&out, "HEARTBEAT"), 10);
        // Order at a whole second: the IMU sample, then the fix stamped after it (as eval feeds).
        let i = out
            .iter()
            .position(|e| e.msg.message_name() == "GPS_RAW_INT")
            .unwrap();
        assert_eq!(out[i - 1].msg.message_name(), "RAW_IMU");
        assert!((out[i].t - 3.0).abs() < 1e-9);
        // Decimation: RAW_IMU at 50 Hz gives every 2nd or 3rd sample, 50 per second.
        out.clear();
        interval(&mut a, 27, 20_000.0, &mut out);
        a.advance(14.0, &mut out);
        assert_eq!(count(&out, "RAW_IMU"), 2 * 50 + 1);
        // Disabled with −1.
        out.clear();
        interval(&mut a, 27, -1.0, &mut out);
        a.advance(15.0, &mut out);
        assert_eq!(count(&out, "RAW_IMU"), 0);
        // A message it cannot stream: FAILED.
        out.clear();
        interval(&mut a, 253, 1000.0, &mut out);
        assert!(
            matches!(&out[0].msg, MavMessage::COMMAND_ACK(k) if k.result == MavResult::MAV_RESULT_FAILED)
        );
    }

    #[test]
    fn raw_imu_carries_ardupilot_scaling_on_the_boot_clock_and_highres_si() {
        let r = rec();
        let sc = Scenario::default();
        let cfg = AutopilotConfig {
            streams_at_boot: true,
            ..Default::default()
        };
        let mut a = Autopilot::new(cfg, &r, &sc);
        let mut out = vec![];
        a.advance(0.0, &mut out);
        let m = out.iter().find_map(|e| match &e.msg {
            MavMessage::RAW_IMU(m) => Some(m.clone()),
            _ => None,
        });
        let m = m.unwrap();
        // 20 s of uptime at t0; f = (0.01, −0.02, −9.8) m/s², w_z = 0.01 rad/s.
        assert_eq!(m.time_usec, 20_000_000);
        let (f, w) = mqnav::mavlink::imu_stream::from_scaled_imu(
            [m.xacc, m.yacc, m.zacc],
            [m.xgyro, m.ygyro, m.zgyro],
        );
        assert!(
            (f - Vec3::new(0.01, -0.02, -9.8)).norm()
                < 0.5e-3 * mqnav::mavlink::imu_stream::G0 * 3f64.sqrt()
        );
        assert_eq!(m.zgyro, 10);
        assert!((w.z - 0.01).abs() < 1e-12);
        let cfg = AutopilotConfig {
            kind: AutopilotKind::Px4,
            imu_message: ImuMessage::HighresImu,
            streams_at_boot: true,
            ..Default::default()
        };
        let mut a = Autopilot::new(cfg, &r, &sc);
        out.clear();
        a.advance(1.0 / 120.0, &mut out);
        let h: Vec<_> = out
            .iter()
            .filter_map(|e| match &e.msg {
                MavMessage::HIGHRES_IMU(m) => Some(m.clone()),
                _ => None,
            })
            .collect();
        assert_eq!(h.len(), 2);
        assert_eq!(h[1].time_usec, 20_008_333);
        assert_eq!(h[1].zacc, -9.8f32);
        assert!(
            matches!(&out[0].msg, MavMessage::HEARTBEAT(b) if b.autopilot == ap::MavAutopilot::MAV_AUTOPILOT_PX4)
        );
    }

    #[test]
    fn gps_outage_and_jump_follow_the_schedule_with_velocity_and_accuracy() {
        let r = rec();
        let sc = Scenario {
            jumps: vec!["4+2:30".parse().unwrap()],
            ..Default::default()
        };
        let cfg = AutopilotConfig {
            streams_at_boot: true,
            ..Default::default()
        };
        let mut a = Autopilot::new(cfg, &r, &sc);
        let mut out = vec![];
        a.advance(r.t_end, &mut out);
        let gps: Vec<ap::GPS_RAW_INT_DATA> = out
            .iter()
            .filter_map(|e| match &e.msg {
                MavMessage::GPS_RAW_INT(m) => Some(m.clone()),
                _ => None,
            })
            .collect();
        assert_eq!(gps.len(), 20);
        let fix3d = |g: &ap::GPS_RAW_INT_DATA| g.fix_type == ap::GpsFixType::GPS_FIX_TYPE_3D_FIX;
        // Fixes at 1..=10 s; the outage starts after the fix at 10 s (S6).
        assert_eq!(gps.iter().filter(|g| fix3d(g)).count(), 10);
        assert!(gps[10..].iter().all(|g| !fix3d(g) && g.lat == 0));
        let g = &gps[0];
        assert_eq!(
            (g.h_acc, g.v_acc, g.eph, g.vel, g.cog),
            (3000, 5000, 300, 200, 0)
        );
        let o = Origin::protocol_default();
        let ned = |g: &ap::GPS_RAW_INT_DATA| {
            o.to_ned(&mqnav::earth::Geodetic::from_degrees(
                g.lat as f64 * 1e-7,
                g.lon as f64 * 1e-7,
                g.alt as f64 * 1e-3,
            ))
        };
        // Sent positions are the simulated fixes (+30 m north at 4 and 5 s).
        for (k, g) in gps[..10].iter().enumerate() {
            let jump = if (3..5).contains(&k) { 30.0 } else { 0.0 };
            let want = r.fixes[k].p_n + Vec3::new(jump, 0.0, 0.0);
            assert!(
                (ned(g) - want).norm() < 0.02,
                "fix {k}: {} vs {want}",
                ned(g)
            );
        }
        let s = a.stats();
        assert_eq!(s.fixes.iter().filter(|f| f.jumped).count(), 2);
        assert_eq!(s.first_fix_t, Some(1.0));
        assert_eq!(s.no_fix_messages, 10);
    }

    #[test]
    #[allow(deprecated)]
    fn commands_are_acknowledged_recorded_and_answered() {
        let r = rec();
        let sc = Scenario::default();
        let mut a = Autopilot::new(AutopilotConfig::default(), &r, &sc);
        let mut out = vec![];
        a.on_message(
            0.0,
            hdr(),
            &cmd(MavCmd::MAV_CMD_REQUEST_MESSAGE, 49.0, 0.0),
            &mut out,
        );
        assert_eq!(names(&out), ["COMMAND_ACK", "GPS_GLOBAL_ORIGIN"]);
        match &out[1].msg {
            MavMessage::GPS_GLOBAL_ORIGIN(o) => assert_eq!(
                (o.latitude, o.longitude, o.altitude),
                (327_700_000, 350_200_000, 0)
            ),
            m => panic!("{m:?}"),
        }
        match &out[0].msg {
            MavMessage::COMMAND_ACK(k) => {
                assert_eq!((k.target_system, k.target_component), (1, 197))
            }
            m => panic!("{m:?}"),
        }
        out.clear();
        a.on_message(
            0.5,
            hdr(),
            &cmd(MavCmd::MAV_CMD_SET_EKF_SOURCE_SET, 2.0, 0.0),
            &mut out,
        );
        a.on_message(
            0.5,
            hdr(),
            &cmd(MavCmd::MAV_CMD_SET_EKF_SOURCE_SET, 7.0, 0.0),
            &mut out,
        );
        a.on_message(
            0.5,
            hdr(),
            &cmd(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0),
            &mut out,
        );
        let results: Vec<MavResult> = out
            .iter()
            .filter_map(|e| match &e.msg {
                MavMessage::COMMAND_ACK(k) => Some(k.result),
                _ => None,
            })
            .collect();
        assert_eq!(
            results,
            [
                MavResult::MAV_RESULT_ACCEPTED,
                MavResult::MAV_RESULT_DENIED,
                MavResult::MAV_RESULT_UNSUPPORTED
            ]
        );
        assert_eq!(a.stats().ekf_source_sets, vec![(0.5, 2)]);
        assert_eq!(a.stats().commands.len(), 4);
        // A command for another system is not ours to answer.
        out.clear();
        let mut other = cmd(MavCmd::MAV_CMD_SET_EKF_SOURCE_SET, 2.0, 0.0);
        if let MavMessage::COMMAND_LONG(c) = &mut other {
            c.target_system = 7;
        }
        a.on_message(0.5, hdr(), &other, &mut out);
        assert!(out.is_empty());
        // TIMESYNC requests get the autopilot's clock in ns.
        let ts = MavMessage::TIMESYNC(ap::TIMESYNC_DATA {
            tc1: 0,
            ts1: 42,
            target_system: 0,
            target_component: 0,
        });
        a.on_message(1.0, hdr(), &ts, &mut out);
        assert!(
            matches!(&out[0].msg, MavMessage::TIMESYNC(t) if t.ts1 == 42 && t.tc1 == 21_000_000_000)
        );
        // Legacy stream requests.
        out.clear();
        let rds = MavMessage::REQUEST_DATA_STREAM(ap::REQUEST_DATA_STREAM_DATA {
            req_message_rate: 120,
            target_system: 1,
            target_component: 1,
            req_stream_id: ap::MavDataStream::MAV_DATA_STREAM_RAW_SENSORS,
            start_stop: 1,
        });
        a.on_message(1.0, hdr(), &rds, &mut out);
        assert!(a.imu_streaming());
    }

    #[test]
    fn reboot_restarts_the_clock_silences_and_forgets_requests_and_scoring_undoes_it() {
        let r = rec();
        let sc = Scenario {
            reboots: vec!["5+0.5".parse().unwrap()],
            ..Default::default()
        };
        let mut a = Autopilot::new(AutopilotConfig::default(), &r, &sc);
        let mut out = vec![];
        interval(&mut a, 27, 0.0, &mut out);
        out.clear();
        a.advance(8.0, &mut out);
        let imu_t: Vec<(f64, u64)> = out
            .iter()
            .filter_map(|e| match &e.msg {
                MavMessage::RAW_IMU(m) => Some((e.t, m.time_usec)),
                _ => None,
            })
            .collect();
        // IMU until the reboot at 5 s, then nothing: the request was forgotten.
        assert!(imu_t.iter().all(|(t, _)| *t < 5.0 - 1e-9));
        assert_eq!(
            imu_t.len(),
            5 * 120 + 1 - 1,
            "t in (0, 5) plus t = 0 minus the tick at 5 s"
        );
        // After the downtime: a heartbeat and the origin, on the new clock.
        let after: Vec<&Emitted> = out.iter().filter(|e| e.t >= 5.0).collect();
        assert!((after[0].t - 5.5).abs() < 1e-9);
        assert_eq!(after[0].msg.message_name(), "HEARTBEAT");
        assert_eq!(after[1].msg.message_name(), "GPS_GLOBAL_ORIGIN");
        assert!(a.clock_us(6.0) == 1_000_000);
        // A re-request starts the stream again.
        out.clear();
        interval(&mut a, 27, 0.0, &mut out);
        a.advance(9.0, &mut out);
        assert_eq!(count(&out, "RAW_IMU"), 120);
        // Scoring: 4.9 s after boot 0 is t = 4.9 − 20 + 20…; 1 s after the reboot is t = 6.
        assert_eq!(a.boots(), &[-20.0, 5.0]);
        assert!((a.dataset_time(24_900_000, 5.0).unwrap() - 4.9).abs() < 1e-9);
        assert!((a.dataset_time(1_000_000, 6.1).unwrap() - 6.0).abs() < 1e-9);
        // An old-boot stamp that arrives after the reboot still maps to the old boot.
        assert!((a.dataset_time(24_990_000, 5.6).unwrap() - 4.99).abs() < 1e-9);
        // Messages while down are lost.
        let mut b = Autopilot::new(AutopilotConfig::default(), &r, &sc);
        b.advance(5.2, &mut out);
        b.on_message(
            5.2,
            hdr(),
            &cmd(MavCmd::MAV_CMD_REQUEST_MESSAGE, 49.0, 0.0),
            &mut out,
        );
        assert_eq!(b.stats().received_while_down, 1);
    }

    #[test]
    fn the_origin_waits_for_origin_after_s_and_is_sent_again_when_it_moves() {
        let r = rec();
        let sc = Scenario::default();
        let cfg = AutopilotConfig {
            origin_after_s: 2.0,
            ..Default::default()
        };
        let mut a = Autopilot::new(cfg, &r, &sc);
        let mut out = vec![];
        a.preroll(&mut out);
        assert_eq!(names(&out), ["HEARTBEAT"], "no origin yet");
        out.clear();
        let ask = cmd(MavCmd::MAV_CMD_REQUEST_MESSAGE, 49.0, 0.0);
        a.on_message(1.0, hdr(), &ask, &mut out);
        assert!(
            matches!(&out[..], [e] if matches!(&e.msg, MavMessage::COMMAND_ACK(k) if k.result == MavResult::MAV_RESULT_FAILED))
        );
        out.clear();
        a.advance(2.5, &mut out);
        let origins: Vec<f64> = out
            .iter()
            .filter(|e| e.msg.message_name() == "GPS_GLOBAL_ORIGIN")
            .map(|e| e.t)
            .collect();
        assert_eq!(origins, [2.0], "sent once, when the EKF has it");
        out.clear();
        a.move_origin(&Vec3::new(10.0, 0.0, 0.0));
        a.advance(3.0, &mut out);
        let moved: Vec<i32> = out
            .iter()
            .filter_map(|e| match &e.msg {
                MavMessage::GPS_GLOBAL_ORIGIN(o) => Some(o.latitude),
                _ => None,
            })
            .collect();
        // 10 m north: 9e-5° of latitude, 900 in 1e-7°.
        assert!(
            moved.len() == 1 && (moved[0] - 327_700_000 - 902).abs() < 5,
            "{moved:?}"
        );
    }

    #[test]
    fn imu_gaps_withhold_samples() {
        let r = rec();
        let sc = Scenario {
            imu_gaps: vec!["2+0.5".parse().unwrap()],
            ..Default::default()
        };
        let cfg = AutopilotConfig {
            streams_at_boot: true,
            ..Default::default()
        };
        let mut a = Autopilot::new(cfg, &r, &sc);
        let mut out = vec![];
        a.advance(4.0, &mut out);
        assert_eq!(count(&out, "RAW_IMU"), 4 * 120 + 1 - 60);
        assert_eq!(a.stats().imu_samples_withheld, 60);
        assert_eq!(
            count(&out, "ATTITUDE"),
            41,
            "ATTITUDE continues through IMU gaps"
        );
    }
}
