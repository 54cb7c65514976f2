//! The companion's core, sans-IO (quinn-proto's shape): everything `mqnavd` does between the
//! bytes off the link and the bytes it sends, as a plain value driven by the caller. The core
//! reads no clock and does no I/O; every call takes `now`, the host's monotonic clock in seconds.
//!
//! The call order, for every driver (the daemon, the fuzzer, the tests, the benches):
//!
//! 1. Feed what arrived: [`Companion::handle_frame`] (a raw frame: signing policy, lost-frame
//!    counting, decode) or [`Companion::handle_message`] (a decoded message).
//! 2. Drain [`Companion::poll_transmit`] (finished MAVLink 2 frames: header, sequence number and
//!    signature are the core's) and send them in order, then drain [`Companion::poll_event`]
//!    (mode changes, the autopilot found, the link silent or heard again, ...).
//! 3. Wait for the next frame or until [`Companion::poll_timeout`], whichever comes first; at the
//!    timeout call [`Companion::handle_timeout`] and go to 2. A deadline already past (the
//!    network's deferred work after a frame, the first HEARTBEAT) means "now".
//! 4. After re-opening the link, call [`Companion::handle_reconnected`] so that the silence that
//!    made it re-open is not counted again.
//!
//! Time. The navigator runs on the autopilot's IMU clock, mapped by [`super::clock`]. Poses go
//! out at `output.rate_hz` of IMU time, each stamped with the autopilot's own IMU timestamp of
//! the sample it refers to: PX4 maps it through TIMESYNC (answered here with the same clock),
//! ArduPilot through its jitter correction, and the capture time is exact in both. A TIMESYNC
//! request is answered after every message received before it, which is what the replay
//! harness's lockstep relies on.
//!
//! Initialisation waits for the autopilot's EKF origin (GPS_GLOBAL_ORIGIN; the poses are NED
//! about it), a good 3-D fix, an ATTITUDE and IMU samples: position from the fix, velocity from
//! its ground speed and course, attitude from the autopilot's AHRS.

use crate::earth::{Geodetic, Origin};
use crate::frames::{Euler, ImuSample, Vec3};
use crate::mavlink::clock::ImuClock;
use crate::mavlink::config::DaemonConfig;
use crate::mavlink::decode::{self, AutopilotKind, GnssReading, Input, InputDecoder};
use crate::mavlink::ground_state::GroundStateTracker;
use crate::mavlink::health::{Counts, Health, HealthWindow};
use crate::mavlink::pose::{OutputBuilder, Withheld};
use crate::mavlink::sequences::{Sequence, Sequences};
use crate::mavlink::signing::{self, Verdict, Verifier};
use crate::mavlink::streams::StreamRequests;
use crate::mavlink::timer::{Timer, TimerTable};
use crate::mavlink::transmit::{Framer, Signing, Transmit};
use crate::nav::aiding::baro::BaroSample;
use crate::nav::aiding::gnss::{GnssFix, GnssVelocity};
use crate::nav::aiding::heading::HeadingRate;
use crate::nav::config::EstimatorConfig;
use crate::nav::ins::NavState;
use crate::nav::navigator::{GroundState, Mode, Navigator, Regressor};
use mavlink::dialects::ardupilotmega::{self as ap, MavMessage};
use mavlink::{MAVLinkMessageRaw, Message, MessageData};
use std::collections::VecDeque;
use std::sync::Arc;

/// The shortest health interval, s (as the shell's interval had; a configured 10⁻³²⁰ s would
/// spin the loop — a fuzz finding).
const MIN_HEALTH_INTERVAL_S: f64 = 0.1;

/// The shortest request interval and silence timeout honoured, s: the shell's old 50-ms tick,
/// which kept a tiny configured value from flooding the link with requests.
const MIN_PERIOD_S: f64 = 0.05;

/// How often a rebooted autopilot is told its EKF origin until it echoes it, s of host time.
/// EKF3 takes a told origin once its cores run and echoes it once the AHRS uses EKF3, about
/// 0.5 s apart in ArduCopter SITL: at the 1-Hz heartbeat each waited up to a second more
/// (issue 13: 5.04 s from the reboot to the first pose).
const REASSERT_ORIGIN_INTERVAL_S: f64 = 0.2;

/// Counters for the health line and the tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct CompanionStats {
    pub frames: u64,
    /// Frames whose payload did not decode as its message.
    pub undecodable: u64,
    /// Unsigned (or MAVLink 1) frames refused because signing is required.
    pub unsigned_rejected: u64,
    /// Signed frames whose signature does not match our key (the sender's key differs).
    pub bad_signature_rejected: u64,
    /// Signed frames with an old timestamp (MAVLink's replay rule).
    pub replayed_rejected: u64,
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
    /// Poses not sent because the autopilot's EKF origin is not yet confirmed (`origin_hold_s`).
    pub poses_held: u64,
    /// Barometer samples fed to the navigator, and those dropped for going back in time.
    pub baro_samples: u64,
    pub baro_out_of_order: u64,
    /// Receiver velocities passed to the navigator with their accuracy.
    pub gnss_velocities: u64,
    /// Fixes and attitudes whose own time is not on the IMU clock: stamped with their arrival.
    pub stamps_off_clock: u64,
    /// EXTENDED_SYS_STATE frames that did not decode (a `landed_state` or `vtol_state` out of
    /// its enum's range): ignored, also counted in `undecodable`.
    pub landed_state_refused: u64,
    /// Ground states (on the ground, airborne, unknown) passed to the navigator.
    pub ground_states: u64,
}

/// What the caller may react to (drained with [`Companion::poll_event`]).
#[derive(Debug, Clone)]
pub enum Event {
    /// The first HEARTBEAT of the autopilot served.
    AutopilotFound {
        system_id: u8,
        component_id: u8,
        kind: AutopilotKind,
    },
    /// The navigator changed mode (the first one: initialised).
    ModeChanged {
        from: Mode,
        to: Mode,
        reason: String,
    },
    /// Nothing heard from the autopilot for `link.silence_timeout_s`. `reopen`: the link is one
    /// that breaks under us (TCP, serial), which the caller should re-open.
    LinkSilent { silent_s: f64, reopen: bool },
    /// The autopilot is heard again after [`Event::LinkSilent`].
    LinkHeard,
    /// The estimator's state stopped being finite: dropped, to start again from GNSS.
    EstimatorRestarted,
    /// The autopilot's EKF origin: the first one (`moved_m` None), or moved.
    OriginChanged { moved_m: Option<f64> },
    /// The autopilot's IMU clock restarted (a reboot), bridged over `gap_s`.
    ClockRestarted { gap_s: f64 },
    /// The autopilot's IMU clock jumped `jump_s` ahead of real time and was re-based.
    ClockRebased { jump_s: f64 },
    /// The periodic health snapshot (every `health.interval_s`).
    Health(Health),
}

/// The autopilot served, from its first HEARTBEAT.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Autopilot {
    system_id: u8,
    component_id: u8,
    kind: AutopilotKind,
}

/// A reading with the navigator time it arrived at.
#[derive(Debug, Clone, Copy)]
struct Stamped<T> {
    t: f64,
    value: T,
}

/// The oldest a barometer reading may be stamped behind the last IMU sample, s: older stamps
/// (another boot's clock, a stalled stream) are taken at that bound.
const MAX_BARO_AGE_S: f64 = 0.5;

/// Whether the autopilot has reported its EKF origin itself (not merely been told one), and when:
/// poses wait `autopilot.origin_hold_s` after it.
#[derive(Debug, Clone, Copy, PartialEq)]
enum OriginEcho {
    Awaiting,
    /// Heard before the first IMU sample: the hold counts from that sample.
    BeforeImu,
    /// Heard at this navigator time; `own`: the origin we had told it.
    At {
        t: f64,
        own: bool,
    },
}

/// Whether the autopilot is heard: the silence clock and what was said about it.
#[derive(Debug, Clone, Copy, Default)]
struct Silence {
    /// Host time the autopilot was last heard.
    last_heard: Option<f64>,
    /// Host time the silence counts from: the last heard, or the link re-opened since.
    since: Option<f64>,
    reported: bool,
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
    origin_echo: OriginEcho,
    /// A GPS_GLOBAL_ORIGIN arrived since the last IMU sample (after a reboot it comes before the
    /// new boot's first sample, which is what reveals the reboot).
    origin_since_imu: bool,
    /// The origin told to a rebooted autopilot, until it reports one
    /// (`autopilot.reassert_origin_after_reboot`).
    reassert_origin: Option<Origin>,
    /// The last origin we told the autopilot (SET_GPS_GLOBAL_ORIGIN): an echo of it is ours.
    told_origin: Option<Geodetic>,
    /// Whether the origin heard since the last IMU sample was the one we told.
    origin_since_imu_own: bool,
    /// Navigator time of the first 3-D fix of the autopilot's current boot (ArduPilot's GPS
    /// checks count from it: `autopilot.gps_checks_after_boot_s`).
    boot_first_fix_t: Option<f64>,
    /// The EKF source set last selected (None: not since the autopilot's boot).
    source_set: Option<u8>,
    /// GNSS is back but the autopilot's GPS checks may not have passed: the GNSS source set is
    /// selected once they have.
    gnss_set_pending: bool,
    /// Navigator time of the last barometer sample fed.
    last_baro_t: Option<f64>,
    /// The autopilot's armed flag and landed state, for the navigator's ground state.
    ground: GroundStateTracker,
    output: OutputBuilder,
    autopilot: Option<Autopilot>,
    last_fix: Option<Stamped<GnssReading>>,
    first_fix_host_t: Option<f64>,
    last_attitude: Option<Stamped<Euler>>,
    clock: ImuClock,
    last_sample: Option<ImuSample>,
    next_output_t: Option<f64>,
    withholding: bool,
    /// The IMU was silent: take the next ATTITUDE as our attitude.
    attitude_after_gap: bool,
    streams: StreamRequests,
    silence: Silence,
    sequences: Sequences,
    health_window: Option<HealthWindow>,
    stats: CompanionStats,
    timers: TimerTable,
    /// The `now` of the call being handled (what is sent is framed and signed at it).
    now: f64,
    started: bool,
    framer: Framer,
    /// Checks incoming signatures (with the key we sign with).
    verifier: Option<Verifier>,
    transmits: VecDeque<Transmit>,
    events: VecDeque<Event>,
}

impl Companion {
    /// A core for a validated configuration and an optional network.
    pub fn new(cfg: DaemonConfig, regressor: Option<Arc<dyn Regressor>>) -> Self {
        let mut timers = TimerTable::default();
        let ground_timeout_s = cfg.estimator.constraints.zupt.ground_state_timeout_s;
        // Our first HEARTBEAT goes at the first call.
        timers.set(Timer::Heartbeat, f64::NEG_INFINITY);
        Self {
            decoder: InputDecoder::new(cfg.input),
            output: OutputBuilder::new(cfg.output),
            streams: StreamRequests::new(
                cfg.input.imu_source,
                cfg.input.baro_source,
                &cfg.autopilot,
            ),
            cfg,
            regressor,
            nav: None,
            nav_origin: None,
            ap_origin: None,
            origin_echo: OriginEcho::Awaiting,
            origin_since_imu: false,
            reassert_origin: None,
            told_origin: None,
            origin_since_imu_own: false,
            boot_first_fix_t: None,
            source_set: None,
            gnss_set_pending: false,
            last_baro_t: None,
            ground: GroundStateTracker::new(ground_timeout_s),
            autopilot: None,
            last_fix: None,
            first_fix_host_t: None,
            last_attitude: None,
            clock: ImuClock::default(),
            last_sample: None,
            next_output_t: None,
            withholding: false,
            attitude_after_gap: false,
            silence: Silence::default(),
            sequences: Sequences::default(),
            health_window: None,
            stats: CompanionStats::default(),
            timers,
            now: 0.0,
            started: false,
            framer: Framer::new(None),
            verifier: None,
            transmits: VecDeque::new(),
            events: VecDeque::new(),
        }
    }

    /// Sign what is sent with this key (MAVLink 2 signing), and refuse signed frames that do not
    /// verify with it.
    pub fn with_signing(mut self, signing: Signing) -> Self {
        self.verifier = Some(Verifier::new(signing.key));
        self.framer = Framer::new(Some(signing));
        self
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
        self.autopilot.map(|a| a.kind)
    }
    /// Our system id: the autopilot's once heard (else the configured one, else 1).
    pub fn system_id(&self) -> u8 {
        self.autopilot
            .map(|a| a.system_id)
            .or(self.decoder.system_id())
            .unwrap_or(1)
    }
    /// Seconds since anything was heard from the autopilot (None: never).
    pub fn silent_for(&self, now: f64) -> Option<f64> {
        self.silence.last_heard.map(|t| now - t)
    }

    /// The next finished frame to send, in order.
    pub fn poll_transmit(&mut self) -> Option<Transmit> {
        self.transmits.pop_front()
    }

    /// The next event, in order.
    pub fn poll_event(&mut self) -> Option<Event> {
        self.events.pop_front()
    }

    /// When [`Companion::handle_timeout`] is due, s of host time (a past one: now).
    pub fn poll_timeout(&self) -> Option<f64> {
        self.timers.next()
    }

    /// The wall clock reads `unix_s` at `now` (signing timestamps follow it; without signing it
    /// is not needed).
    pub fn set_unix_time(&mut self, now: f64, unix_s: f64) {
        self.framer.set_unix_time(now, unix_s);
    }

    /// The link was re-opened at `now`: a silence counts from here, not from the last frame
    /// heard on the old one (else the new link would be found silent at once, for ever).
    pub fn handle_reconnected(&mut self, now: f64) {
        self.enter(now);
        if self.silence.since.is_some() {
            self.silence.since = Some(now);
            self.silence.reported = false;
            self.timers
                .set_after(Timer::Silence, now, self.silence_timeout());
        }
    }

    fn silence_timeout(&self) -> f64 {
        self.cfg.link.silence_timeout_s.max(MIN_PERIOD_S)
    }

    fn health_interval(&self) -> f64 {
        self.cfg.health.interval_s.max(MIN_HEALTH_INTERVAL_S)
    }

    /// Every call's first step: the time of what it sends, and the timers' start.
    fn enter(&mut self, now: f64) {
        self.now = now;
        if !self.started {
            self.started = true;
            if self.cfg.health.interval_s > 0.0 {
                self.timers
                    .set_after(Timer::Health, now, self.health_interval());
            }
        }
    }

    /// Frame `msg` for sending now.
    fn send(&mut self, msg: MavMessage) {
        let t = self.framer.frame(self.now, self.system_id(), &msg);
        self.transmits.push_back(t);
    }

    /// One frame off the link.
    pub fn handle_frame(&mut self, now: f64, raw: &MAVLinkMessageRaw) {
        self.enter(now);
        self.stats.frames += 1;
        let signed = match raw {
            MAVLinkMessageRaw::V1(_) => None,
            MAVLinkMessageRaw::V2(m) => signing::is_signed(m).then_some(m),
        };
        // Sequence numbers of every frame received, refused or not: what is missing was lost
        // on the link.
        match self
            .sequences
            .track(raw.system_id(), raw.component_id(), raw.sequence())
        {
            Sequence::Next { lost } => self.stats.frames_lost += lost as u64,
            Sequence::OutOfOrder => self.stats.frames_out_of_order += 1,
        }
        if let (Some(frame), Some(v)) = (signed, self.verifier.as_mut()) {
            let verdict = v.check(frame);
            if !self.refused_signature(verdict, raw) {
                return;
            }
        }
        if self.cfg.link.signing_key_file.is_some()
            && self.cfg.link.require_signed
            && signed.is_none()
        {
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
                self.handle_message(now, sysid, raw.component_id(), &msg);
            }
            Err(e) => {
                self.stats.undecodable += 1;
                tracing::debug!(msgid = raw.message_id(), error = %e, "undecodable frame");
                if raw.message_id() == ap::EXTENDED_SYS_STATE_DATA::ID {
                    self.stats.landed_state_refused += 1;
                    if self.stats.landed_state_refused.is_power_of_two() {
                        tracing::warn!(
                            count = self.stats.landed_state_refused,
                            error = %e,
                            "EXTENDED_SYS_STATE refused: a state out of range"
                        );
                    }
                }
            }
        }
    }

    /// Count and log a signed frame refused; true if it was accepted. Logged at the first and
    /// then at powers of two, naming the likely cause.
    fn refused_signature(&mut self, verdict: Verdict, raw: &MAVLinkMessageRaw) -> bool {
        let (count, why) = match verdict {
            Verdict::Accepted => return true,
            Verdict::BadSignature => (
                &mut self.stats.bad_signature_rejected,
                "refused a frame whose signature does not match our key (wrong signing key?)",
            ),
            Verdict::Replayed => (
                &mut self.stats.replayed_rejected,
                "refused a signed frame with an old timestamp (replayed, or the sender's clock went back?)",
            ),
        };
        *count += 1;
        if count.is_power_of_two() {
            tracing::warn!(
                count = *count,
                sysid = raw.system_id(),
                msgid = raw.message_id(),
                "{why}"
            );
        }
        false
    }

    /// One decoded message from system `sysid`, component `compid`.
    pub fn handle_message(&mut self, now: f64, sysid: u8, compid: u8, msg: &MavMessage) {
        self.enter(now);
        if self.decoder.system_id().is_none_or(|s| s == sysid) {
            self.heard(now);
        }
        match msg {
            MavMessage::TIMESYNC(m) if m.tc1 == 0 => {
                let clock = self
                    .clock
                    .autopilot_clock_s(now, self.decoder.last_imu_time());
                self.send(MavMessage::TIMESYNC(ap::TIMESYNC_DATA {
                    tc1: (clock * 1e9) as i64,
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
        self.streams.seen(msg.message_id());
        let before = self.decoder.last_imu_time();
        let inputs = self.decoder.on_message(sysid, compid, msg);
        if self.decoder.last_imu_time() != before {
            self.clock.imu_message(now);
        }
        for input in inputs {
            self.on_input(now, sysid, compid, input);
        }
        // The network's update on a window that just completed (~0.2 ms) waits until what this
        // frame produced has been sent, so that it does not delay that window's pose.
        if self.nav.as_ref().is_some_and(|n| n.has_pending_window()) {
            self.timers.set(Timer::Deferred, now);
        }
    }

    fn heard(&mut self, now: f64) {
        self.silence.last_heard = Some(now);
        self.silence.since = Some(now);
        self.timers
            .set_after(Timer::Silence, now, self.silence_timeout());
        if std::mem::take(&mut self.silence.reported) {
            self.events.push_back(Event::LinkHeard);
        }
    }

    /// The duties due at `now`: the deferred network update, our HEARTBEAT at 1 Hz, stream and
    /// origin requests while they are unanswered, the silence check, the health snapshot.
    pub fn handle_timeout(&mut self, now: f64) {
        self.enter(now);
        if self.timers.expire(Timer::Deferred, now) {
            if let Some(nav) = self.nav.as_mut() {
                nav.run_network();
                self.report_transitions();
            }
        }
        if self.timers.expire(Timer::Heartbeat, now) {
            self.send(crate::mavlink::encode::heartbeat());
            self.timers.set_after(Timer::Heartbeat, now, 1.0);
        }
        if self.timers.expire(Timer::Request, now) {
            self.request(now);
        }
        if self.timers.expire(Timer::Origin, now) {
            self.reassert_origin_now(now);
        }
        if self.timers.expire(Timer::Silence, now) {
            let silent_s = now - self.silence.since.unwrap_or(now);
            self.silence.reported = true;
            self.events.push_back(Event::LinkSilent {
                silent_s,
                reopen: self.cfg.link.reopens_on_silence(),
            });
        }
        if let Some(at) = self.timers.get(Timer::Health) {
            if self.timers.expire(Timer::Health, now) {
                let h = self.health(now);
                self.events.push_back(Event::Health(h));
                let every = self.health_interval();
                // On the grid, but never catching up after a stall.
                if at + every > now {
                    self.timers.set(Timer::Health, at + every);
                } else {
                    self.timers.set_after(Timer::Health, now, every);
                }
            }
        }
    }

    fn on_input(&mut self, now: f64, sysid: u8, compid: u8, input: Input) {
        match input {
            Input::Heartbeat(kind) => {
                let silent_imu = self.streams.heartbeat();
                if self.autopilot.is_none() {
                    tracing::info!(sysid, compid, autopilot = ?kind, "autopilot found");
                    self.autopilot = Some(Autopilot {
                        system_id: sysid,
                        component_id: compid,
                        kind,
                    });
                    self.events.push_back(Event::AutopilotFound {
                        system_id: sysid,
                        component_id: compid,
                        kind,
                    });
                    self.request(now);
                } else if silent_imu {
                    // A whole heartbeat period of the autopilot without IMU: ask again now, on
                    // its clock rather than ours.
                    self.request(now);
                }
            }
            Input::Imu(samples) => {
                self.streams.imu_seen();
                for s in samples {
                    self.on_sample(now, s);
                }
            }
            Input::Gnss { fix: g, time_s } => {
                self.first_fix_host_t.get_or_insert(now);
                let Some(t) = self.measurement_time(time_s) else {
                    return;
                };
                // The receiver's own lag before it reports the fix (ArduPilot's GPS_DELAY_MS).
                let t = t - self.cfg.estimator.gnss.receiver_delay_ms * 1e-3;
                self.last_fix = Some(Stamped { t, value: g });
                if self.boot_first_fix_t.is_none() {
                    self.boot_first_fix_t = self.clock.last();
                }
                if let (Some(nav), Some(o)) = (self.nav.as_mut(), self.nav_origin) {
                    // GPS_RAW_INT has no vertical velocity.
                    let vel = g.vel_n.zip(g.vel_acc).map(|(v_n, sigma)| GnssVelocity {
                        v_n,
                        sigma_ne: sigma,
                        sigma_d: None,
                    });
                    self.stats.gnss_velocities += vel.is_some() as u64;
                    nav.on_gnss(&GnssFix {
                        t,
                        p_n: o.to_ned(&g.pos),
                        h_acc: g.h_acc,
                        v_acc: g.v_acc,
                        vel,
                    });
                    self.report_transitions();
                }
                self.select_gnss_set_when_checked();
            }
            Input::Heading { psi, time_s } => {
                let Some(t) = self.measurement_time(time_s) else {
                    return;
                };
                if let Some(nav) = self.nav.as_mut() {
                    nav.on_heading(t, psi);
                }
            }
            Input::Attitude { roll, pitch, yaw } => {
                let att = Euler { roll, pitch, yaw };
                if let Some(t) = self.clock.last() {
                    self.last_attitude = Some(Stamped { t, value: att });
                }
                // The first attitude after an IMU silence: the autopilot kept (or, after a
                // reboot, re-established) its own; ours only coasted.
                if let (true, Some(nav)) = (self.attitude_after_gap, self.nav.as_mut()) {
                    nav.reset_attitude(att);
                    self.attitude_after_gap = false;
                }
            }
            Input::Origin(g) => {
                // Ours if it is the one we told, to the 1e-7° and mm of the message, and EKF3's
                // (`own_origin_hold_s` is what its cores do with a told origin).
                let ardupilot = self.autopilot() == Some(AutopilotKind::ArduPilot);
                let own = ardupilot
                    && self.told_origin.is_some_and(|o| {
                        let d = |a: f64, b: f64| ((a - b).to_degrees() * 1e7).abs() < 1.0;
                        d(o.lat, g.lat) && d(o.lon, g.lon) && ((o.h - g.h) * 1e3).abs() < 1.0
                    });
                self.origin_since_imu = true;
                self.origin_since_imu_own = own;
                self.reassert_origin = None;
                self.timers.stop(Timer::Origin);
                if self.origin_echo == OriginEcho::Awaiting {
                    self.origin_echo = self
                        .clock
                        .last()
                        .map_or(OriginEcho::BeforeImu, |t| OriginEcho::At { t, own });
                }
                self.on_origin(g);
            }
            Input::Baro { raw_t, alt_m } => self.on_baro(raw_t, alt_m),
            Input::Armed(armed) => {
                if let Some(t) = self.clock.last() {
                    let g = self.ground.armed(t, armed);
                    self.ground_state(t, g);
                }
            }
            Input::Landed(landed) => {
                if let Some(t) = self.clock.last() {
                    let g = self.ground.landed(t, landed);
                    self.ground_state(t, g);
                }
            }
        }
    }

    /// The autopilot's word on the vehicle being on the ground, at navigator time t.
    fn ground_state(&mut self, t: f64, g: GroundState) {
        if let Some(nav) = self.nav.as_mut() {
            nav.on_ground_state(t, g);
            self.stats.ground_states += 1;
        }
    }

    /// A barometer reading stamped on the autopilot's boot clock: onto the navigator's, never
    /// ahead of the last IMU sample (the filter cannot take a measurement ahead of its state),
    /// in time order.
    fn on_baro(&mut self, raw_t: f64, alt_m: f64) {
        let (Some(last), Some(nav)) = (self.clock.last(), self.nav.as_mut()) else {
            return;
        };
        let t = self
            .clock
            .nav_time(raw_t)
            .clamp(last - MAX_BARO_AGE_S, last);
        if self.last_baro_t.is_some_and(|p| t <= p) {
            self.stats.baro_out_of_order += 1;
            return;
        }
        self.last_baro_t = Some(t);
        self.stats.baro_samples += 1;
        nav.on_baro(&BaroSample { t, alt_m });
        self.report_transitions();
    }

    /// Whether the autopilot's EKF has had its origin long enough for a pose at navigator time t.
    fn origin_settled(&self, t: f64) -> bool {
        let a = &self.cfg.autopilot;
        match self.origin_echo {
            OriginEcho::At { t: t0, own } => {
                let hold = if own {
                    a.own_origin_hold_s
                } else {
                    a.origin_hold_s
                };
                t >= t0 + hold - 1e-9
            }
            _ => false,
        }
    }

    /// A fix's or an attitude's own time on the navigator's clock, or its arrival time (the latest
    /// IMU sample's, counted) where it is not on the IMU clock; None before the first sample.
    fn measurement_time(&mut self, raw_t: f64) -> Option<f64> {
        let arrival = self.clock.last()?;
        Some(self.clock.stamp(raw_t).unwrap_or_else(|| {
            self.stats.stamps_off_clock += 1;
            if self.stats.stamps_off_clock == 1 {
                tracing::warn!(
                    raw_t,
                    "a fix or attitude time is not on the IMU clock: arrival time used"
                );
            }
            arrival
        }))
    }

    fn on_origin(&mut self, g: Geodetic) {
        let o = Origin::new(g);
        if let Some(old) = self.ap_origin {
            let moved_m = old.to_ned(&g).norm();
            if moved_m < 0.01 {
                return;
            }
            // The autopilot moved its frame: our poses move with it, and it must be told.
            self.stats.origin_changes += 1;
            self.output.frame_changed();
            tracing::warn!(moved_m, "the autopilot's EKF origin changed");
            self.events.push_back(Event::OriginChanged {
                moved_m: Some(moved_m),
            });
        } else {
            tracing::info!(
                lat = g.lat.to_degrees(),
                lon = g.lon.to_degrees(),
                alt = g.h,
                "EKF origin"
            );
            self.events
                .push_back(Event::OriginChanged { moved_m: None });
        }
        self.ap_origin = Some(o);
    }

    fn on_sample(&mut self, now: f64, mut s: ImuSample) {
        let raw_t = s.t;
        let Some(m) = self.clock.map(now, raw_t, self.cfg.input.imu_rate_hz) else {
            self.stats.imu_out_of_order += 1;
            return;
        };
        if let Some(gap_s) = m.restarted_gap_s {
            // Its EKF origin may have changed too: ask again.
            self.stats.clock_restarts += 1;
            self.streams.request_all();
            self.request(now);
            tracing::warn!(gap_s, "autopilot clock restarted (reboot?)");
            self.events.push_back(Event::ClockRestarted { gap_s });
        }
        if let Some(jump_s) = m.rebased_jump_s {
            self.stats.clock_restarts += 1;
            tracing::warn!(
                jumped_s = jump_s,
                "autopilot IMU clock jumped ahead of real time: re-based"
            );
            self.events.push_back(Event::ClockRebased { jump_s });
        }
        s.t = m.t;
        if m.restarted_gap_s.is_some() {
            // A rebooted EKF sets its origin again: poses wait for it (or from now, if the new
            // boot already reported it).
            self.origin_echo = if self.origin_since_imu {
                OriginEcho::At {
                    t: s.t,
                    own: self.origin_since_imu_own,
                }
            } else {
                OriginEcho::Awaiting
            };
            // A new boot: its GPS checks start again, and its source set is its default, which
            // is the GNSS one: in dead reckoning ours is selected again.
            self.boot_first_fix_t = None;
            self.source_set = None;
            self.gnss_set_pending = false;
            let a = self.cfg.autopilot;
            if a.ekf_source_switching
                && self.autopilot() == Some(AutopilotKind::ArduPilot)
                && self.mode() == Mode::DeadReckoning
            {
                self.select_source_set(a.external_nav_source_set);
            }
            if let (true, OriginEcho::Awaiting, Some(o)) = (
                self.cfg.autopilot.reassert_origin_after_reboot,
                self.origin_echo,
                self.ap_origin,
            ) {
                // The flight's frame, not one the rebooted EKF would choose from its first GPS
                // checks: the poses continue in it once the autopilot echoes it.
                tracing::info!("autopilot rebooted: telling it the EKF origin it had");
                self.reassert_origin = Some(o);
                self.reassert_origin_now(now);
            }
        } else if self.origin_echo == OriginEcho::BeforeImu {
            self.origin_echo = OriginEcho::At {
                t: s.t,
                own: self.origin_since_imu_own,
            };
        }
        self.origin_since_imu = false;
        if let (Some(last), Some(nav)) = (m.prev, self.nav.as_mut()) {
            if s.t - last > self.cfg.input.max_imu_gap_s {
                nav.bridge_gap(s.t);
                self.attitude_after_gap = true;
            }
        }
        self.last_sample = Some(s);
        match self.nav.as_mut() {
            Some(nav) => {
                // A window left queued by a caller that did not call `handle_timeout`.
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

    /// Tell a rebooted autopilot its origin, and again after REASSERT_ORIGIN_INTERVAL_S until it
    /// echoes one.
    fn reassert_origin_now(&mut self, now: f64) {
        if let (Some(o), OriginEcho::Awaiting) = (self.reassert_origin, self.origin_echo) {
            self.send_origin(&o.geo);
            self.timers
                .set_after(Timer::Origin, now, REASSERT_ORIGIN_INTERVAL_S);
        }
    }

    // SET_GPS_GLOBAL_ORIGIN is deprecated in the XML, but both autopilots still handle it and
    // not all handle its successor (AUTOPILOTS.md).
    #[allow(deprecated)]
    fn send_origin(&mut self, g: &Geodetic) {
        self.told_origin = Some(*g);
        self.send(MavMessage::SET_GPS_GLOBAL_ORIGIN(
            ap::SET_GPS_GLOBAL_ORIGIN_DATA {
                latitude: (g.lat.to_degrees() * 1e7).round() as i32,
                longitude: (g.lon.to_degrees() * 1e7).round() as i32,
                altitude: (g.h * 1e3).round() as i32,
                target_system: self.system_id(),
                time_usec: 0,
            },
        ));
    }

    fn try_initialise(&mut self, now: f64, t: f64) {
        if self.ap_origin.is_none() {
            let after = self.cfg.autopilot.set_origin_after_s;
            match (self.last_fix, self.first_fix_host_t) {
                (Some(fix), Some(t0)) if after > 0.0 && now - t0 >= after => {
                    let g = fix.value;
                    tracing::warn!("no EKF origin from the autopilot: setting it to the first fix");
                    self.send_origin(&g.pos);
                    self.on_origin(g.pos);
                }
                _ => return,
            }
        }
        let (Some(fix), Some(att), Some(origin)) =
            (self.last_fix, self.last_attitude, self.ap_origin)
        else {
            return;
        };
        let (tf, fix, ta, att) = (fix.t, fix.value, att.t, att.value);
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
            // The fix was measured at tf.
            pos: fix.vel_n.map_or(fix.pos, |v| {
                crate::earth::displace(&fix.pos, &(v * (t - tf)))
            }),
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
        nav.on_ground_state(t, self.ground.state(t));
        self.nav = Some(nav);
        self.nav_origin = Some(origin);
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

    /// An event, STATUSTEXT and EKF source switching for every new mode transition.
    fn report_transitions(&mut self) {
        while let Some(tr) = self.nav.as_mut().and_then(|n| n.poll_transition()) {
            let (from, to) = (tr.from, tr.to);
            self.events.push_back(Event::ModeChanged {
                from,
                to,
                reason: tr.reason,
            });
            let (severity, text) = match (from, to) {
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
            if a.ekf_source_switching && ardupilot && from != Mode::Initialising {
                self.gnss_set_pending = to == Mode::GnssAided;
                if to == Mode::DeadReckoning {
                    self.select_source_set(a.external_nav_source_set);
                } else {
                    self.select_gnss_set_when_checked();
                    if self.gnss_set_pending {
                        tracing::info!(
                            after_first_fix_s = a.gps_checks_after_boot_s,
                            "GNSS back: the GNSS source set waits for the autopilot's GPS checks"
                        );
                    }
                }
            }
        }
    }

    /// The GNSS source set, once GNSS is back and the autopilot's own GPS checks of this boot
    /// have had `autopilot.gps_checks_after_boot_s` since its first fix (until then ArduPilot
    /// flies on our GNSS-aided poses in the external-navigation set).
    fn select_gnss_set_when_checked(&mut self) {
        if !self.gnss_set_pending {
            return;
        }
        let (Some(now), Some(first)) = (self.clock.last(), self.boot_first_fix_t) else {
            return;
        };
        let due = first + self.cfg.autopilot.gps_checks_after_boot_s;
        if now + 1e-9 < due {
            return;
        }
        self.gnss_set_pending = false;
        self.select_source_set(self.cfg.autopilot.gnss_source_set);
    }

    /// MAV_CMD_SET_EKF_SOURCE_SET, unless `set` is already selected in this boot.
    fn select_source_set(&mut self, set: u8) {
        if self.source_set == Some(set) {
            return;
        }
        self.source_set = Some(set);
        self.command(ap::MavCmd::MAV_CMD_SET_EKF_SOURCE_SET, [set as f32, 0.0]);
    }

    fn statustext(&mut self, severity: ap::MavSeverity, text: &str) {
        if !self.cfg.autopilot.statustext {
            return;
        }
        self.stats.statustexts += 1;
        self.send(MavMessage::STATUSTEXT(ap::STATUSTEXT_DATA {
            severity,
            text: text.into(),
            id: 0,
            chunk_seq: 0,
        }));
    }

    fn command(&mut self, command: ap::MavCmd, params: [f32; 2]) {
        let (target_system, target_component) = self
            .autopilot
            .map_or((self.system_id(), 1), |a| (a.system_id, a.component_id));
        self.stats.commands_sent += 1;
        self.send(MavMessage::COMMAND_LONG(ap::COMMAND_LONG_DATA {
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
        let (Some(view), Some(origin)) = (self.nav.as_ref().and_then(|n| n.pose()), self.ap_origin)
        else {
            return;
        };
        if !self.origin_settled(t) {
            self.stats.poses_held += 1;
            if self.stats.poses_held == 1 {
                tracing::info!(
                    hold_s = self.cfg.autopilot.origin_hold_s,
                    "poses held until the autopilot's EKF origin is settled"
                );
            }
            return;
        }
        match self.output.build(&view, &origin) {
            Ok(pose) => {
                let usec = (raw_t * 1e6).round().max(0.0) as u64;
                if self.cfg.output.vision_position_estimate {
                    self.send(crate::mavlink::encode::vision_position_estimate(
                        usec, &pose,
                    ));
                    self.stats.poses_sent += 1;
                }
                if self.cfg.output.odometry {
                    let w = self.last_sample.map_or(Vec3::zeros(), |s| s.w_b);
                    let odo = crate::mavlink::encode::odometry(
                        usec,
                        &pose,
                        &view,
                        &w,
                        self.cfg.output.max_horizontal_sigma_m,
                    );
                    self.send(odo);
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
                    self.timers.stop(Timer::Deferred);
                    self.events.push_back(Event::EstimatorRestarted);
                }
                if !self.withholding {
                    self.withholding = true;
                    let text = match w {
                        // σ rounded up to 0.1 m, so that it reads larger than the bound it passed
                        // ("sigma 50 m > 50 m" did not).
                        Withheld::TooUncertain { horizontal_sigma_m } => format!(
                            "mqnav: position withheld, sigma {:.1} m > {:.1} m",
                            (horizontal_sigma_m * 10.0).ceil() / 10.0,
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

    /// The stream and origin requests due (see [`StreamRequests::requests`]), and the next one.
    fn request(&mut self, now: f64) {
        if !self.cfg.autopilot.request_streams || self.autopilot.is_none() {
            return;
        }
        // An origin we set ourselves is asked for until the autopilot reports it.
        let confirmed = self.origin_echo != OriginEcho::Awaiting;
        let (requests, next) = self.streams.requests(now, confirmed);
        for (command, params) in requests {
            self.command(command, params);
        }
        self.timers
            .set_after(Timer::Request, now, (next - now).max(MIN_PERIOD_S));
    }

    /// The health line's numbers since the previous call.
    pub fn health(&mut self, now: f64) -> Health {
        let link = *self.decoder.stats();
        let view = self.nav.as_ref().and_then(|n| n.pose());
        let filter = self.nav.as_ref().and_then(|n| n.ekf()).map(|e| *e.stats());
        let nav = self.nav.as_ref().map(|n| *n.stats()).unwrap_or_default();
        let counts = Counts {
            imu_messages: link.imu_messages,
            gnss_messages: link.gnss_messages,
            baro_messages: link.baro_messages,
            poses: self.stats.poses_sent + self.stats.odometry_sent,
            nis_sum: filter.map_or(0.0, |f| f.nis_sum),
            nis_updates: filter.map_or(0, |f| f.updates),
        };
        let (rates, window) = HealthWindow::rates(self.health_window, now, counts);
        self.health_window = Some(window);
        Health {
            mode: self.mode().describe(),
            autopilot: self.autopilot(),
            imu_hz: rates.imu_hz,
            gnss_hz: rates.gnss_hz,
            baro_hz: rates.baro_hz,
            pose_hz: rates.pose_hz,
            horizontal_sigma_m: view.map(|v| v.horizontal_sigma_m()),
            nis: rates.nis,
            gnss_rejected: nav.gnss_rejected,
            gnss_velocity_refused: link.gnss_velocity_refused,
            baro_refused: link.baro_refused,
            frames_lost: self.stats.frames_lost,
            unsigned_rejected: self.stats.unsigned_rejected,
            bad_signature_rejected: self.stats.bad_signature_rejected,
            replayed_rejected: self.stats.replayed_rejected,
            imu_gaps: self.decoder.imu_stats().gaps,
            withheld: self.stats.poses_withheld,
            silent_s: self.silent_for(now).unwrap_or(f64::INFINITY),
        }
    }
}

// Its flight-level tests drive it against the simulated autopilot: `tests/companion.rs`.
