//! A simulated autopilot and a companion core stepped in one process (quinn-proto's test
//! `Pair`): no sockets, no threads, no wall clock. Each step goes to the earlier of the
//! autopilot's next tick and the companion's next timer, delivers what is due in both
//! directions as real MAVLink 2 frames, and records what the companion sent. Host time is the
//! replay time, so a flight is deterministic and runs as fast as the estimator does.
//!
//! What travels: autopilot → companion as frames (header and sequence numbers from the
//! autopilot, through [`Companion::on_frame`], signing policy and lost-frame counting included);
//! companion → autopilot as the messages it queued, seen by the autopilot (commands answered)
//! and by [`Observed`] (estimates, status texts). The faulty link of [`crate::impair`] is the
//! harness's business; tests that need it drive the pieces themselves.

use crate::autopilot::{Autopilot, Emitted};
use crate::observe::Observed;
use mavlink::MavHeader;
use mqnav::mavlink::companion::Companion;
use mqnav::mavlink::encode::COMPONENT_ID;
use mqnav::mavlink::tlog::{Frame, FrameVersion};

/// The companion's timers (heartbeat, requests) are served at this period, s.
const TIMER_PERIOD_S: f64 = 0.1;
/// Preroll rounds (one HEARTBEAT each) before the flight starts without an IMU request.
const MAX_PREROLL: usize = 10;

/// Counts of what crossed the in-process link.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PairStats {
    pub frames_to_companion: u64,
    pub messages_to_autopilot: u64,
    pub steps: u64,
}

pub struct Pair<'a> {
    pub autopilot: Autopilot<'a>,
    pub companion: Companion,
    pub observed: Observed,
    stats: PairStats,
    /// The autopilot's replies to the companion, delivered at the next step.
    replies: Vec<Emitted>,
    next_timer: f64,
    seq: u8,
    now: f64,
    started: bool,
}

impl<'a> Pair<'a> {
    pub fn new(autopilot: Autopilot<'a>, companion: Companion) -> Self {
        let now = autopilot.recording().t0;
        Self {
            autopilot,
            companion,
            observed: Observed::default(),
            stats: PairStats::default(),
            replies: Vec::new(),
            next_timer: now,
            seq: 0,
            now,
            started: false,
        }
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
            self.serve_timers(self.now, true);
            self.exchange(self.now);
            self.deliver_replies();
            if self.autopilot.imu_streaming() {
                break;
            }
        }
        self.started = true;
    }

    /// One step; false once the recording has been played to its end.
    pub fn step(&mut self) -> bool {
        if !self.started {
            self.preroll();
        }
        let Some(tick) = self.autopilot.next_tick() else {
            return false;
        };
        let t = tick.min(self.next_timer.max(self.now));
        self.deliver_replies();
        let mut out = Vec::new();
        self.autopilot.advance(t, &mut out);
        self.deliver(out);
        self.serve_timers(t, false);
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

    fn deliver(&mut self, msgs: Vec<Emitted>) {
        for e in msgs {
            let frame = Frame::encode(FrameVersion::V2, self.autopilot.next_header(), &e.msg);
            self.companion.on_frame(e.t, &frame.raw());
            self.stats.frames_to_companion += 1;
        }
    }

    fn deliver_replies(&mut self) {
        let replies = std::mem::take(&mut self.replies);
        self.deliver(replies);
    }

    fn serve_timers(&mut self, t: f64, force: bool) {
        if force || t >= self.next_timer {
            self.companion.on_tick(t);
            self.next_timer = t + TIMER_PERIOD_S;
        }
    }

    /// What the companion queued goes to the autopilot (and to the observer); the network's
    /// deferred work runs after it, as in the daemon.
    fn exchange(&mut self, t: f64) {
        self.send_companion_output(t);
        self.companion.run_deferred();
        self.send_companion_output(t);
    }

    fn send_companion_output(&mut self, t: f64) {
        for msg in self.companion.take_outgoing() {
            let h = MavHeader {
                system_id: self.companion.system_id() as u32,
                component_id: COMPONENT_ID,
                sequence: self.seq,
            };
            self.seq = self.seq.wrapping_add(1);
            self.observed.on_message(t, h, &msg);
            self.autopilot.on_message(t, h, &msg, &mut self.replies);
            self.stats.messages_to_autopilot += 1;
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
