//! The async shell: moves frames between the simulated autopilot (through the faulty link) and
//! the daemon over UDP, and keeps time, in real time or in accelerated lockstep.
//!
//! Lockstep contract (the daemon's, relied on here): the daemon handles messages strictly in
//! arrival order and answers a TIMESYNC request (tc1 = 0) after everything received before it.
//! So each step sends the frames due up to the next epoch (1/30 s of IMU time by default), then a
//! TIMESYNC with a fresh ts1, and waits for its answer (resending on a timeout) before the next
//! step; everything the daemon sent in reply to the step has arrived by then. The barrier frames
//! bypass the injected faults. Without faults the daemon sees the same messages in the same order
//! as in real time, only faster.
//!
//! Before the flight starts (replay time held at t0) the autopilot sends HEARTBEATs until the
//! daemon has asked for an IMU stream: the daemon's start-up requests are answered before the
//! first IMU sample in both modes.

use crate::autopilot::{Autopilot, Emitted};
use crate::impair::{Impairment, Lane};
use crate::observe::Observed;
use anyhow::{bail, Context, Result};
use mavlink::dialects::ardupilotmega::{self as ap, MavMessage};
use mqnav::mavlink::tlog::{parse_frame, Frame, FrameVersion, TlogWriter};
use std::net::SocketAddr;
use std::time::{Duration, Instant};
use tokio::net::UdpSocket;

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub enum Timing {
    /// Accelerated: one barrier per epoch of `epoch_hz`.
    Lockstep { epoch_hz: f64 },
    /// Paced by the wall clock, `speed` × real time.
    RealTime { speed: f64 },
}

/// MAVLink 2 signing of the harness's frames (the daemon's `link.signing_key_file`).
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Signing {
    /// The 32-byte secret key ([`mqnav::mavlink::config::signing_key`] reads the daemon's file format).
    pub key: [u8; 32],
    pub link_id: u8,
    /// Send the autopilot's own frames (streams, replies, preroll) unsigned; only the lockstep
    /// barrier (the harness's clock, not autopilot traffic) stays signed, so that a daemon that
    /// refuses them all can still be stepped and scored as having produced nothing.
    pub autopilot_unsigned: bool,
}

impl std::fmt::Debug for Signing {
    // The key is a secret: never printed.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Signing")
            .field("key", &"<redacted>")
            .field("link_id", &self.link_id)
            .field("autopilot_unsigned", &self.autopilot_unsigned)
            .finish()
    }
}

#[derive(Debug, Clone, Copy)]
pub struct RunOptions {
    pub timing: Timing,
    /// Wait this long for a barrier answer before resending it.
    pub barrier_timeout: Duration,
    /// Give up after this long without any barrier answer.
    pub stall_timeout: Duration,
    /// Give up if the daemon has not asked for an IMU stream by then.
    pub startup_timeout: Duration,
    /// Sign what the harness sends (None: unsigned MAVLink 2).
    pub signing: Option<Signing>,
}

impl Default for RunOptions {
    fn default() -> Self {
        Self {
            timing: Timing::Lockstep { epoch_hz: 30.0 },
            barrier_timeout: Duration::from_millis(200),
            stall_timeout: Duration::from_secs(10),
            startup_timeout: Duration::from_secs(30),
            signing: None,
        }
    }
}

/// Counters of the shell itself.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct ShellStats {
    pub epochs: u64,
    pub barrier_resends: u64,
    /// Frames from the daemon dropped because the link was down.
    pub uplink_dropped: u64,
    pub frames_sent: u64,
    /// Of those, signed (MAVLink 2 signing) and unsigned.
    pub frames_signed: u64,
    pub frames_unsigned: u64,
    pub frames_received: u64,
    /// Frames from the daemon that carried a signature.
    pub frames_received_signed: u64,
    pub wall_s: f64,
    /// Wall time from the first preroll heartbeat to the daemon's IMU request.
    pub startup_s: f64,
}

/// A progress callback: (replay time done, replay time total).
pub type Progress<'p> = &'p (dyn Fn(f64, f64) + Sync);

/// Everything the shell needs while it runs.
struct Shell<'a, 'b> {
    sock: UdpSocket,
    ap: &'b mut Autopilot<'a>,
    link: Impairment,
    seen: Observed,
    tlog: Option<TlogWriter<std::io::BufWriter<std::fs::File>>>,
    /// UNIX µs at replay time t0, for the tlog's timestamps.
    tlog_base_us: u64,
    last_ts1: i64,
    stats: ShellStats,
    buf: Vec<u8>,
    /// Before the flight: replies bypass the faulty link and go out at once.
    preflight: bool,
    direct: Vec<Emitted>,
    signer: Option<(mavlink::SigningData, Signing)>,
}

/// What a run produced.
pub struct RunResult {
    pub observed: Observed,
    pub link: crate::impair::LinkStats,
    pub shell: ShellStats,
}

/// Replay the autopilot's recording to the daemon at `daemon` (its udpin address).
pub async fn run(
    ap: &mut Autopilot<'_>,
    link: Impairment,
    daemon: SocketAddr,
    opts: RunOptions,
    tlog: Option<std::path::PathBuf>,
    progress: Progress<'_>,
) -> Result<RunResult> {
    let sock = UdpSocket::bind("127.0.0.1:0")
        .await
        .context("binding the autopilot's UDP socket")?;
    sock.connect(daemon)
        .await
        .with_context(|| format!("addressing the daemon at {daemon}"))?;
    let tlog = match tlog {
        Some(p) => Some(TlogWriter::new(std::io::BufWriter::new(
            std::fs::File::create(&p).with_context(|| format!("creating {}", p.display()))?,
        ))),
        None => None,
    };
    let started = Instant::now();
    let mut sh = Shell {
        sock,
        ap,
        link,
        seen: Observed::default(),
        tlog,
        tlog_base_us: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_micros() as u64),
        last_ts1: 0,
        stats: ShellStats::default(),
        buf: vec![0u8; 65536],
        preflight: true,
        direct: Vec::new(),
        signer: opts.signing.map(|g| {
            (
                mavlink::SigningData::from_config(mavlink::SigningConfig::new(
                    g.key, g.link_id, true, false,
                )),
                g,
            )
        }),
    };
    sh.startup(opts).await?;
    sh.stats.startup_s = started.elapsed().as_secs_f64();
    match opts.timing {
        Timing::Lockstep { epoch_hz } => sh.lockstep(epoch_hz, opts, progress).await?,
        Timing::RealTime { speed } => sh.real_time(speed, progress).await?,
    }
    if let Some(w) = &mut sh.tlog {
        w.flush().context("writing the tlog")?;
    }
    sh.stats.wall_s = started.elapsed().as_secs_f64();
    Ok(RunResult {
        observed: sh.seen,
        link: *sh.link.stats(),
        shell: sh.stats,
    })
}

impl<'a, 'b> Shell<'a, 'b> {
    fn t0(&self) -> f64 {
        self.ap.recording().t0
    }

    fn record(&mut self, t: f64, bytes: &[u8]) {
        let us = self.tlog_base_us as i64 + ((t - self.t0()) * 1e6).round() as i64;
        if let Some(w) = &mut self.tlog {
            // A failing tlog must not stop the replay; the error surfaces at the final flush.
            let _ = w.write(us.max(0) as u64, bytes);
        }
    }

    async fn send_raw(&mut self, t: f64, bytes: &[u8]) {
        self.record(t, bytes);
        self.stats.frames_sent += 1;
        // Before the daemon listens, sends fail with ECONNREFUSED: the preroll repeats them.
        let _ = self.sock.send(bytes).await;
    }

    /// The autopilot's frame of `msg`.
    fn encode(&mut self, msg: &MavMessage) -> Vec<u8> {
        let sign = self
            .signer
            .as_ref()
            .is_some_and(|(_, g)| !g.autopilot_unsigned);
        self.encode_with(msg, sign)
    }

    /// A frame of `msg`, signed if `sign` and a key is set.
    fn encode_with(&mut self, msg: &MavMessage, sign: bool) -> Vec<u8> {
        let header = self.ap.next_header();
        match &self.signer {
            Some((data, _)) if sign => {
                self.stats.frames_signed += 1;
                let mut raw = mavlink::MAVLinkV2MessageRaw::new();
                raw.serialize_message_for_signing(header, msg);
                data.sign_message(&mut raw);
                raw.raw_bytes().to_vec()
            }
            _ => {
                self.stats.frames_unsigned += 1;
                Frame::encode(FrameVersion::V2, header, msg).bytes
            }
        }
    }

    /// Send messages straight, bypassing the faulty link (the preroll).
    async fn send_direct(&mut self, msgs: Vec<Emitted>) {
        for e in msgs {
            let b = self.encode(&e.msg);
            self.send_raw(e.t, &b).await;
        }
    }

    /// Hand messages to the faulty link.
    fn submit(&mut self, lane: Lane, msgs: Vec<Emitted>) {
        for e in msgs {
            let b = self.encode(&e.msg);
            self.link.submit(e.t, lane, b);
        }
    }

    /// Send what the link delivers by t.
    async fn deliver(&mut self, t: f64) {
        let mut out = Vec::new();
        self.link.deliver(t, &mut out);
        for b in out {
            self.send_raw(t, &b).await;
        }
    }

    /// Handle every frame in a datagram from the daemon at replay time t; returns whether it
    /// answered the barrier `want`.
    fn on_datagram(&mut self, t: f64, n: usize, want: Option<i64>) -> bool {
        let mut answered = false;
        let mut at = 0;
        let mut reactions = Vec::new();
        while at < n {
            let (frame, len) = match parse_frame(&self.buf[at..n]) {
                Ok(x) => x,
                Err(_) => {
                    self.seen.garbage_bytes += 1;
                    at += 1;
                    continue;
                }
            };
            at += len;
            self.stats.frames_received += 1;
            if frame.bytes.len() > 10 && frame.bytes[0] == 0xFD && frame.bytes[2] & 0x01 != 0 {
                self.stats.frames_received_signed += 1;
            }
            let bytes = frame.bytes.clone();
            self.record(t, &bytes);
            let Ok(msg) = frame.decode() else {
                self.seen.undecodable += 1;
                continue;
            };
            if let MavMessage::TIMESYNC(ts) = &msg {
                if ts.tc1 != 0 {
                    answered |= Some(ts.ts1) == want;
                    continue;
                }
            }
            self.seen.on_message(t, frame.header(), &msg);
            if self.link.link_down(t) {
                self.stats.uplink_dropped += 1;
                continue;
            }
            self.ap.on_message(t, frame.header(), &msg, &mut reactions);
        }
        if self.preflight {
            self.direct.extend(reactions);
        } else {
            self.submit(Lane::Replies, reactions);
        }
        answered
    }

    fn next_ts1(&mut self, t: f64) -> i64 {
        let ns = (self.ap.clock_us(t) * 1000) as i64;
        self.last_ts1 = ns.max(self.last_ts1 + 1);
        self.last_ts1
    }

    /// Send a TIMESYNC request and wait for its answer, handling everything else that arrives.
    /// `give_up`: how long to try in total. Ok(false) if no answer came in time.
    async fn barrier(&mut self, t: f64, resend: Duration, give_up: Duration) -> Result<bool> {
        let ts1 = self.next_ts1(t);
        let msg = MavMessage::TIMESYNC(ap::TIMESYNC_DATA {
            tc1: 0,
            ts1,
            target_system: 0,
            target_component: 0,
        });
        // The barrier is signed whenever a key is set (see [`Signing::autopilot_unsigned`]).
        let frame = self.encode_with(&msg, true);
        let end = Instant::now() + give_up;
        loop {
            self.send_raw(t, &frame).await;
            let resend_at = (Instant::now() + resend).min(end);
            loop {
                let r =
                    tokio::time::timeout_at(resend_at.into(), self.sock.recv(&mut self.buf)).await;
                match r {
                    Err(_) => break,
                    Ok(Err(_)) => continue, // ECONNREFUSED until the daemon listens
                    Ok(Ok(n)) => {
                        if self.on_datagram(t, n, Some(ts1)) {
                            return Ok(true);
                        }
                    }
                }
            }
            if Instant::now() >= end {
                return Ok(false);
            }
            self.stats.barrier_resends += 1;
        }
    }

    /// Receive (and handle) whatever arrives until `deadline`.
    async fn receive_until(&mut self, deadline: Instant, t_of: impl Fn(Instant) -> f64) {
        loop {
            match tokio::time::timeout_at(deadline.into(), self.sock.recv(&mut self.buf)).await {
                Err(_) => return,
                Ok(Err(_)) => continue,
                Ok(Ok(n)) => {
                    let t = t_of(Instant::now());
                    self.on_datagram(t, n, None);
                }
            }
        }
    }

    async fn startup(&mut self, opts: RunOptions) -> Result<()> {
        let end = Instant::now() + opts.startup_timeout;
        let t0 = self.t0();
        let mut last_hb = None::<Instant>;
        while !self.ap.imu_streaming() {
            if Instant::now() >= end {
                bail!(
                    "the daemon did not ask for an IMU stream within {:.0} s (is it running and \
                     listening where --connection says? frames received from it: {})",
                    opts.startup_timeout.as_secs_f64(),
                    self.stats.frames_received
                );
            }
            // Heartbeats every 50 ms until the daemon is heard (it may still be starting), then
            // at 1 Hz of wall time.
            let period = if self.stats.frames_received == 0 {
                Duration::from_millis(50)
            } else {
                Duration::from_secs(1)
            };
            if last_hb.is_none_or(|h| h.elapsed() >= period) {
                let mut out = Vec::new();
                self.ap.preroll(&mut out);
                self.send_direct(out).await;
                last_hb = Some(Instant::now());
            }
            match opts.timing {
                Timing::Lockstep { .. } => {
                    self.barrier(t0, Duration::from_millis(50), Duration::from_millis(50))
                        .await?;
                }
                Timing::RealTime { .. } => {
                    self.receive_until(Instant::now() + Duration::from_millis(50), |_| t0)
                        .await
                }
            }
            // Answers to the daemon's requests go straight out (the flight has not begun).
            let d = std::mem::take(&mut self.direct);
            self.send_direct(d).await;
        }
        // One more round trip: every request the daemon sent with the IMU request has arrived.
        if let Timing::Lockstep { .. } = opts.timing {
            self.barrier(t0, opts.barrier_timeout, opts.stall_timeout)
                .await?;
        } else {
            self.receive_until(Instant::now() + Duration::from_millis(200), |_| t0)
                .await;
        }
        let d = std::mem::take(&mut self.direct);
        self.send_direct(d).await;
        self.preflight = false;
        Ok(())
    }

    async fn lockstep(
        &mut self,
        epoch_hz: f64,
        opts: RunOptions,
        progress: Progress<'_>,
    ) -> Result<()> {
        let (t0, t_end) = (self.t0(), self.ap.recording().t_end);
        let mut k: u64 = 0;
        loop {
            k += 1;
            let t = t0 + k as f64 / epoch_hz;
            let mut out = Vec::new();
            self.ap.advance(t, &mut out);
            self.submit(Lane::Streams, out);
            self.deliver(t).await;
            if !self
                .barrier(t, opts.barrier_timeout, opts.stall_timeout)
                .await?
            {
                bail!(
                    "the daemon stopped answering TIMESYNC at replay time {:.3} s (t0 + {:.3} s)",
                    t,
                    t - t0
                );
            }
            self.stats.epochs += 1;
            if k.is_multiple_of(30) {
                progress((t - t0).min(t_end - t0), t_end - t0);
            }
            if self.ap.done() && !self.link.pending() {
                break;
            }
        }
        progress(t_end - t0, t_end - t0);
        Ok(())
    }

    async fn real_time(&mut self, speed: f64, progress: Progress<'_>) -> Result<()> {
        let (t0, t_end) = (self.t0(), self.ap.recording().t_end);
        let start = Instant::now();
        let wall = |t: f64| start + Duration::from_secs_f64(((t - t0) / speed).max(0.0));
        let replay_t =
            move |i: Instant| t0 + i.saturating_duration_since(start).as_secs_f64() * speed;
        let mut last_progress = t0;
        loop {
            let next = match (self.ap.next_tick(), self.link.next_due()) {
                (Some(a), Some(b)) => a.min(b),
                (Some(a), None) => a,
                (None, Some(b)) => b,
                (None, None) => break,
            };
            self.receive_until(wall(next), replay_t).await;
            let mut out = Vec::new();
            self.ap.advance(next, &mut out);
            self.submit(Lane::Streams, out);
            self.deliver(next).await;
            if next - last_progress >= 1.0 {
                progress(next - t0, t_end - t0);
                last_progress = next;
            }
        }
        // The daemon's answers to the last samples.
        self.receive_until(Instant::now() + Duration::from_millis(300), replay_t)
            .await;
        progress(t_end - t0, t_end - t0);
        Ok(())
    }
}
