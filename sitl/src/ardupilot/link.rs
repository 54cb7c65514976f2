//! The driver's own MAVLink link to the autopilot (a ground station's: SITL's SERIAL0 or a bench
//! autopilot's port): a reader thread hands every frame to the flight script, which records it
//! ([`super::record::Record`]) and sends commands, parameters and set-points. Time in the
//! script is the autopilot's boot clock, so a flight reads the same at any `--speedup`.

use super::record::Record;
use anyhow::{bail, Context, Result};
use mavlink::dialects::ardupilotmega::*;
use mavlink::{MavConnection, MavHeader};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::{Duration, Instant};

type Conn = mavlink::Connection<MavMessage>;

/// Our identity: a ground station (system 255, MAV_COMP_ID_MISSIONPLANNER).
const GCS_SYSTEM: u8 = 255;
const GCS_COMPONENT: u8 = 190;

pub struct Link {
    address: String,
    key: Option<[u8; 32]>,
    conn: Arc<Conn>,
    rx: mpsc::Receiver<(MavHeader, MavMessage)>,
    stop: Arc<AtomicBool>,
    reader: Option<std::thread::JoinHandle<()>>,
    /// The autopilot's system id (from its first HEARTBEAT).
    pub target_system: u8,
    pub record: Record,
    /// Wall-clock seconds per autopilot second (1 / speedup), for wall-time guards.
    pub wall_per_sim: f64,
    last_heartbeat: Instant,
    /// When the last frame arrived (a dead TCP link after a reboot is silent, not closed).
    last_rx: Instant,
}

impl Link {
    /// Open `address` (`tcpout:127.0.0.1:5760`, `udpin:…`, `serial:…`), optionally signed with
    /// `key`, and wait for the autopilot's HEARTBEAT.
    pub fn open(address: &str, key: Option<[u8; 32]>, wall_per_sim: f64) -> Result<Self> {
        let (conn, rx, stop, reader) = Self::connect(address, key)?;
        let mut link = Self {
            address: address.to_string(),
            key,
            conn,
            rx,
            stop,
            reader: Some(reader),
            target_system: 0,
            record: Record::default(),
            wall_per_sim,
            last_heartbeat: Instant::now() - Duration::from_secs(10),
            last_rx: Instant::now(),
        };
        link.wait_wall(Duration::from_secs(30), "the autopilot's HEARTBEAT", |r| {
            r.autopilot_system.is_some()
        })?;
        link.target_system = link.record.autopilot_system.unwrap_or(1);
        Ok(link)
    }

    #[allow(clippy::type_complexity)]
    fn connect(
        address: &str,
        key: Option<[u8; 32]>,
    ) -> Result<(
        Arc<Conn>,
        mpsc::Receiver<(MavHeader, MavMessage)>,
        Arc<AtomicBool>,
        std::thread::JoinHandle<()>,
    )> {
        let mut conn: Conn = mavlink::connect(address)
            .with_context(|| format!("connecting to the autopilot at {address}"))?;
        conn.set_protocol_version(mavlink::MavlinkVersion::V2);
        if let Some(k) = key {
            conn.setup_signing(Some(mavlink::SigningConfig::new(k, 1, true, false)));
        }
        let conn = Arc::new(conn);
        let (rx, stop, reader) = Self::spawn_reader(conn.clone());
        Ok((conn, rx, stop, reader))
    }

    /// The reader thread: every frame into the channel until `stop` or the link breaks.
    #[allow(clippy::type_complexity)]
    fn spawn_reader(
        conn: Arc<Conn>,
    ) -> (
        mpsc::Receiver<(MavHeader, MavMessage)>,
        Arc<AtomicBool>,
        std::thread::JoinHandle<()>,
    ) {
        let (tx, rx) = mpsc::channel();
        let stop = Arc::new(AtomicBool::new(false));
        let reader = {
            let stop = stop.clone();
            std::thread::spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    match conn.recv() {
                        Ok(m) => {
                            if tx.send(m).is_err() {
                                return;
                            }
                        }
                        Err(mavlink::error::MessageReadError::Io(e))
                            if matches!(
                                e.kind(),
                                std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                            ) => {}
                        Err(mavlink::error::MessageReadError::Io(_)) => return,
                        Err(_) => {}
                    }
                }
            })
        };
        (rx, stop, reader)
    }

    /// Sign our frames with `key` from now on (and after a re-open); frames already received
    /// stay in the channel.
    pub fn sign_with(&mut self, key: [u8; 32]) -> Result<()> {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(r) = self.reader.take() {
            let _ = r.join();
        }
        let pending: Vec<_> = self.rx.try_iter().collect();
        for (h, m) in &pending {
            self.record.on_message(h, m);
        }
        let conn = Arc::get_mut(&mut self.conn).context("the link is shared")?;
        conn.setup_signing(Some(mavlink::SigningConfig::new(key, 1, true, false)));
        self.key = Some(key);
        let (rx, stop, reader) = Self::spawn_reader(self.conn.clone());
        (self.rx, self.stop, self.reader) = (rx, stop, Some(reader));
        Ok(())
    }

    /// Close and open the link again (after the autopilot rebooted: SITL re-executes itself
    /// and its TCP ports wait for a client again), retrying for `wall`.
    pub fn reopen(&mut self, wall: Duration) -> Result<()> {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(r) = self.reader.take() {
            let _ = r.join();
        }
        let end = Instant::now() + wall;
        loop {
            match Self::connect(&self.address, self.key) {
                Ok((conn, rx, stop, reader)) => {
                    tracing::info!("re-opened the link to the autopilot at {}", self.address);
                    (self.conn, self.rx, self.stop) = (conn, rx, stop);
                    self.reader = Some(reader);
                    return Ok(());
                }
                Err(e) if Instant::now() > end => return Err(e),
                Err(_) => std::thread::sleep(Duration::from_millis(100)),
            }
        }
    }

    /// Receive and record for up to `wall` of wall time; our HEARTBEAT once a second.
    pub fn pump(&mut self, wall: Duration) -> Result<()> {
        let end = Instant::now() + wall;
        loop {
            if self.last_heartbeat.elapsed() >= Duration::from_secs(1) {
                self.last_heartbeat = Instant::now();
                self.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode: 0,
                    mavtype: MavType::MAV_TYPE_GCS,
                    autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                    base_mode: MavModeFlag::empty(),
                    system_status: MavState::MAV_STATE_ACTIVE,
                    mavlink_version: 3,
                }))?;
            }
            let left = end.saturating_duration_since(Instant::now());
            match self.rx.recv_timeout(left.min(Duration::from_millis(100))) {
                Ok((h, m)) => {
                    self.last_rx = Instant::now();
                    self.record.on_message(&h, &m)
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    bail!("the link to the autopilot closed")
                }
            }
            if Instant::now() >= end {
                return Ok(());
            }
        }
    }

    /// Pump until `done(record)` or `wall` has passed (an error naming `what`).
    pub fn wait_wall(
        &mut self,
        wall: Duration,
        what: &str,
        mut done: impl FnMut(&Record) -> bool,
    ) -> Result<()> {
        let end = Instant::now() + wall;
        while !done(&self.record) {
            if Instant::now() > end {
                bail!("timed out after {wall:?} of wall time waiting for {what}");
            }
            self.pump(Duration::from_millis(20))?;
        }
        Ok(())
    }

    /// Pump until `done(record)`, for at most `sim_s` of the autopilot's time (with a wall-time
    /// guard in case its clock stops).
    pub fn wait_sim(
        &mut self,
        sim_s: f64,
        what: &str,
        mut done: impl FnMut(&Record) -> bool,
    ) -> Result<()> {
        let t_end = self.record.now() + sim_s;
        let wall = Duration::from_secs_f64(sim_s * self.wall_per_sim * 4.0 + 20.0);
        self.wait_wall(wall, what, |r| done(r) || r.now() >= t_end)?;
        if !done(&self.record) {
            bail!("{what}: not within {sim_s} s of autopilot time");
        }
        Ok(())
    }

    /// Let `sim_s` of the autopilot's time pass.
    pub fn sleep_sim(&mut self, sim_s: f64) -> Result<()> {
        let t_end = self.record.now() + sim_s;
        let wall = Duration::from_secs_f64(sim_s * self.wall_per_sim * 4.0 + 20.0);
        self.wait_wall(wall, "the autopilot's clock", |r| r.now() >= t_end)
    }

    pub fn send(&self, m: &MavMessage) -> Result<()> {
        let h = MavHeader {
            system_id: GCS_SYSTEM as u32,
            component_id: GCS_COMPONENT,
            sequence: 0,
        };
        self.conn
            .send(&h, m)
            .map(|_| ())
            .map_err(|e| anyhow::anyhow!("sending {}: {e}", mavlink::Message::message_name(m)))
    }

    /// COMMAND_LONG, resent every 1 s (autopilot time) until its COMMAND_ACK; the result.
    pub fn command(&mut self, cmd: MavCmd, p: [f32; 7]) -> Result<MavResult> {
        let before = self.record.acks.len();
        for attempt in 0..5u8 {
            self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: p[0],
                param2: p[1],
                param3: p[2],
                param4: p[3],
                param5: p[4],
                param6: p[5],
                param7: p[6],
                command: cmd,
                target_system: self.target_system,
                target_component: 1,
                confirmation: attempt,
            }))?;
            let found = |r: &Record| r.acks[before..].iter().any(|a| a.0 == cmd);
            if self.wait_sim(1.0, "COMMAND_ACK", found).is_ok() {
                let ack = self.record.acks[before..].iter().find(|a| a.0 == cmd);
                return Ok(ack.expect("found").1);
            }
        }
        bail!("{cmd:?}: no COMMAND_ACK after 5 tries")
    }

    /// A command that must be accepted.
    pub fn command_ok(&mut self, cmd: MavCmd, p: [f32; 7]) -> Result<()> {
        match self.command(cmd, p)? {
            MavResult::MAV_RESULT_ACCEPTED => Ok(()),
            r => bail!("{cmd:?} {p:?}: {r:?}"),
        }
    }

    /// MAV_CMD_SET_MESSAGE_INTERVAL for message `id` at `hz`.
    pub fn stream(&mut self, id: u32, hz: f64) -> Result<()> {
        let us = (1e6 / hz) as f32;
        self.command_ok(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [id as f32, us, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
    }

    /// PARAM_SET, verified by the PARAM_VALUE it answers with (resent until it says `value`).
    pub fn set_param(&mut self, name: &str, value: f32) -> Result<()> {
        for _ in 0..5 {
            self.send(&MavMessage::PARAM_SET(PARAM_SET_DATA {
                param_value: value,
                target_system: self.target_system,
                target_component: 1,
                param_id: name.into(),
                param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
            }))?;
            let ok = |r: &Record| {
                r.params
                    .get(name)
                    .is_some_and(|v| (*v - value).abs() < 1e-4)
            };
            if self.wait_sim(1.0, name, ok).is_ok() {
                return Ok(());
            }
        }
        bail!(
            "parameter {name} = {value}: not confirmed by PARAM_VALUE (last seen {:?})",
            self.record.params.get(name)
        )
    }

    /// MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, then wait for the autopilot to come back (its boot
    /// clock restarts) and its HEARTBEAT.
    pub fn reboot(&mut self) -> Result<()> {
        let boots = self.record.boots;
        // The ACK may be lost with the link: the boot clock restarting is the evidence.
        let _ = self.command(
            MavCmd::MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        let end = Instant::now() + Duration::from_secs(60);
        let mut asked = Instant::now();
        while self.record.boots == boots {
            // Its streams start again only when asked: ATTITUDE's timestamp shows the new boot.
            if asked.elapsed() > Duration::from_millis(500) {
                asked = Instant::now();
                self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                    param1: 30.0,
                    param2: 20_000.0,
                    command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                    target_system: self.target_system,
                    target_component: 1,
                    ..Default::default()
                }))?;
            }
            if Instant::now() > end {
                bail!("the autopilot did not come back within 60 s of its reboot");
            }
            let pumped = self.pump(Duration::from_millis(50));
            // Silent after this pump, not before it: its frames may have been the new boot's.
            let silent = self.last_rx.elapsed() > Duration::from_secs(2);
            if self.record.boots == boots && (pumped.is_err() || silent) {
                self.reopen(Duration::from_secs(30))?;
                self.last_rx = Instant::now();
                // A re-executed SITL may be up longer than the old boot was when it is first
                // heard: the clock need not go back.
                self.record.new_boot();
            }
        }
        Ok(())
    }

    /// SET_POSITION_TARGET_LOCAL_NED: position and velocity feed-forward (NED about the EKF
    /// origin, m, m/s), yaw ignored.
    pub fn goto(&self, p: [f32; 3], v: [f32; 3]) -> Result<()> {
        use PositionTargetTypemask as M;
        let mask = M::POSITION_TARGET_TYPEMASK_AX_IGNORE
            | M::POSITION_TARGET_TYPEMASK_AY_IGNORE
            | M::POSITION_TARGET_TYPEMASK_AZ_IGNORE
            | M::POSITION_TARGET_TYPEMASK_YAW_IGNORE
            | M::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE;
        self.send(&MavMessage::SET_POSITION_TARGET_LOCAL_NED(
            SET_POSITION_TARGET_LOCAL_NED_DATA {
                time_boot_ms: (self.record.now() * 1e3) as u32,
                x: p[0],
                y: p[1],
                z: p[2],
                vx: v[0],
                vy: v[1],
                vz: v[2],
                afx: 0.0,
                afy: 0.0,
                afz: 0.0,
                yaw: 0.0,
                yaw_rate: 0.0,
                type_mask: mask,
                target_system: self.target_system,
                target_component: 1,
                coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            },
        ))
    }

    /// SETUP_SIGNING: give the autopilot `key` (stored, so it survives a reboot); it signs
    /// its frames from then on and checks the signatures of ours (ArduPilot answers nothing).
    pub fn setup_signing(&self, key: [u8; 32]) -> Result<()> {
        let now_us = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default()
            .as_micros() as u64;
        // MAVLink signing timestamps count 10 µs since 2015-01-01.
        let ts = now_us.saturating_sub(1_420_070_400_000_000) / 10;
        self.send(&MavMessage::SETUP_SIGNING(SETUP_SIGNING_DATA {
            initial_timestamp: ts,
            target_system: self.target_system,
            target_component: 1,
            secret_key: key,
        }))
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(r) = self.reader.take() {
            let _ = r.join();
        }
    }
}
