//! A simulated autopilot and a companion core stepped in one process (quinn-proto's test
//! `Pair`): no sockets, no threads, no wall clock. Each step goes to the earlier of the
//! autopilot's next tick and the companion's next timer, delivers what is due in both
//! directions as real MAVLink 2 frames, and records what the companion sent. Host time is the
//! replay time, so a flight is deterministic and runs as fast as the estimator does.
//!
//! What travels, both ways as the bytes a link would carry: autopilot → companion as frames
//! (header and sequence numbers from the autopilot) into [`Companion::handle_frame`] (signing
//! policy and lost-frame counting included); companion → autopilot as the finished frames of
//! [`Companion::poll_transmit`], parsed back and seen by the autopilot (commands answered) and by
//! [`Observed`] (estimates, status texts), and, if asked for ([`Pair::keep_sent`]), kept decoded
//! for the tests. The companion's typed events are kept in order. The faulty link of
//! [`crate::impair`] is the harness's business; tests that need a particular frame (a sequence
//! number, a MAVLink 1 frame, a message the autopilot would not send) [`Pair::inject`] it. The
//! autopilot signs its frames if asked ([`Pair::signed_with`]), timestamped on replay time.

use crate::autopilot::{Autopilot, Emitted};
use crate::observe::Observed;
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MavHeader, Message};
use mqnav::mavlink::companion::{Companion, Event};
use mqnav::mavlink::signing::{Signing, TIMESTAMP_UNIT_S};
use mqnav::mavlink::tlog::{parse_frame, Frame, FrameVersion};

/// Preroll rounds (one HEARTBEAT each) before the flight starts without an IMU request.
const MAX_PREROLL: usize = 10;

/// Counts of what crossed the in-process link.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PairStats {
    pub frames_to_companion: u64,
    pub frames_to_autopilot: u64,
    /// Frames of the companion that did not parse or decode (a defect of the core).
    pub bad_frames: u64,
    pub steps: u64,
}

pub struct Pair<'a> {
    pub autopilot: Autopilot<'a>,
    pub companion: Companion,
    pub observed: Observed,
    /// The companion's events with the replay time they were drained at.
    pub events: Vec<(f64, Event)>,
    /// What the companion sent, decoded, with the replay time it was sent at (kept only after
    /// [`Pair::keep_sent`]: a long flight's poses add up).
    pub sent: Vec<(f64, MavMessage)>,
    keep_sent: bool,
    stats: PairStats,
    /// The autopilot's replies to the companion, delivered at the next step.
    replies: Vec<Emitted>,
    now: f64,
    started: bool,
    /// The autopilot's signing key and link id, and its last signing timestamp.
    signing: Option<(Signing, u64)>,
}

impl<'a> Pair<'a> {
    pub fn new(autopilot: Autopilot<'a>, companion: Companion) -> Self {
        let now = autopilot.recording().t0;
        Self {
            autopilot,
            companion,
            observed: Observed::default(),
            events: Vec::new(),
            sent: Vec::new(),
            keep_sent: false,
            stats: PairStats::default(),
            replies: Vec::new(),
            now,
            started: false,
            signing: None,
        }
    }

    /// Keep every message the companion sends in [`Pair::sent`].
    pub fn keep_sent(mut self) -> Self {
        self.keep_sent = true;
        self
    }

    /// The autopilot signs what it sends with this key (the key may differ from the companion's).
    pub fn signed_with(mut self, signing: Signing) -> Self {
        self.signing = Some((signing, 0));
        self
    }

    /// `msg` framed as the autopilot's next frame at replay time `t` (signed if it signs).
    pub fn frame(&mut self, t: f64, msg: &MavMessage) -> Frame {
        let header = self.autopilot.next_header();
        let Some((s, last)) = &mut self.signing else {
            return Frame::encode(FrameVersion::V2, header, msg);
        };
        // Increasing, as a sender's must be; NaN or negative times saturate to 0.
        let stamp = ((t / TIMESTAMP_UNIT_S).max(0.0) as u64).max(*last + 1);
        *last = stamp;
        Frame::encode_signed(header, msg, s, stamp)
    }

    pub fn stats(&self) -> &PairStats {
        &self.stats
    }

    /// Replay time reached, s.
    pub fn now(&self) -> f64 {
        self.now
    }

    /// Before the flight: HEARTBEATs (and the origin) at t0 until the companion has asked for an
    /// IMU stream, as the replay harness does, so its start-up requests are answered before the
    /// first sample.
    fn preroll(&mut self) {
        for _ in 0..MAX_PREROLL {
            let mut out = Vec::new();
            self.autopilot.preroll(&mut out);
            self.deliver(out);
            self.serve_timers(self.now);
            self.exchange(self.now);
            self.deliver_replies();
            if self.autopilot.imu_streaming() {
                break;
            }
        }
        self.started = true;
    }

    /// One step, to min(next autopilot tick, the companion's poll_timeout()); false once the
    /// recording has been played to its end.
    pub fn step(&mut self) -> bool {
        if !self.started {
            self.preroll();
        }
        let Some(tick) = self.autopilot.next_tick() else {
            return false;
        };
        let timeout = self.companion.poll_timeout().unwrap_or(f64::INFINITY);
        let t = tick.min(timeout.max(self.now));
        self.deliver_replies();
        let mut out = Vec::new();
        self.autopilot.advance(t, &mut out);
        self.deliver(out);
        self.exchange(t);
        self.serve_timers(t);
        self.exchange(t);
        self.now = t;
        self.stats.steps += 1;
        true
    }

    /// Step until replay time `t` (the recording's clock) or the end.
    pub fn run_until(&mut self, t: f64) {
        while self.now < t && self.step() {}
    }

    /// Fly the whole recording.
    pub fn run(&mut self) {
        while self.step() {}
    }

    /// A message from the autopilot (its system and component, the next sequence number) that
    /// it would not send itself, delivered at replay time `t`, and what the companion answers.
    /// `t` is held between the time reached and the next tick, so host time only moves forward.
    pub fn inject(&mut self, t: f64, msg: &MavMessage) {
        let frame = self.frame(t, msg);
        self.inject_frame(t, &frame);
    }

    /// Any frame (another sender, a chosen sequence number, MAVLink 1), as [`Pair::inject`].
    pub fn inject_frame(&mut self, t: f64, frame: &Frame) {
        let next_tick = self.autopilot.next_tick().unwrap_or(f64::INFINITY);
        let t = t.min(next_tick).max(self.now);
        self.companion.handle_frame(t, &frame.raw());
        self.stats.frames_to_companion += 1;
        self.exchange(t);
        self.now = t;
    }

    fn deliver(&mut self, msgs: Vec<Emitted>) {
        for e in msgs {
            let frame = self.frame(e.t, &e.msg);
            self.companion.handle_frame(e.t, &frame.raw());
            self.stats.frames_to_companion += 1;
        }
    }

    fn deliver_replies(&mut self) {
        let replies = std::mem::take(&mut self.replies);
        self.deliver(replies);
    }

    /// Serve the companion's timers that are due at `t` (the network's deferred work among them).
    fn serve_timers(&mut self, t: f64) {
        while self.companion.poll_timeout().is_some_and(|d| d <= t) {
            self.companion.handle_timeout(t);
            self.exchange(t);
        }
    }

    /// The companion's frames go to the autopilot (and to the observer); its events are kept.
    fn exchange(&mut self, t: f64) {
        while let Some(tx) = self.companion.poll_transmit() {
            self.stats.frames_to_autopilot += 1;
            let Ok((frame, _)) = parse_frame(tx.bytes()) else {
                self.stats.bad_frames += 1;
                continue;
            };
            let raw = frame.raw();
            let Ok(msg) = MavMessage::parse(raw.version(), raw.message_id(), raw.payload()) else {
                self.stats.bad_frames += 1;
                continue;
            };
            let h = MavHeader {
                system_id: frame.system_id,
                component_id: frame.component_id,
                sequence: frame.sequence,
            };
            self.observed.on_message(t, h, &msg);
            self.autopilot.on_message(t, h, &msg, &mut self.replies);
            if self.keep_sent {
                self.sent.push((t, msg));
            }
        }
        while let Some(e) = self.companion.poll_event() {
            self.events.push((t, e));
        }
    }

    /// The estimates heard so far with their replay times (the sample time each refers to,
    /// mapped back through the autopilot's boots).
    pub fn estimates(&self) -> Vec<(f64, [f64; 3], [f64; 3])> {
        self.observed
            .estimates
            .iter()
            .filter_map(|e| {
                let t = self.autopilot.dataset_time(e.usec, e.received_t)?;
                Some((t, e.p, e.var))
            })
            .collect()
    }

    /// The status texts the companion sent, in order.
    pub fn texts(&self) -> Vec<&str> {
        self.observed
            .statustexts
            .iter()
            .map(|(_, s)| s.as_str())
            .collect()
    }
}
