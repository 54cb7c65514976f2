//! The `mqnavd` process over a real loopback UDP link: identity, stream requests, TIMESYNC,
//! poses on the autopilot's clock, the tlog, SIGTERM, and refusing bad set-ups before the link
//! opens. The peer is mqnav-sim's simulated ArduPilot flying a synthetic level flight, as fast
//! as a TIMESYNC barrier lets it. The flight-level end-to-end tests (outages, faults, scores) are
//! the replay harness's (`sitl/tests`). pymavlink's independent decoding of what is recorded
//! here: `tests/pymavlink`.

use mavlink::dialects::ardupilotmega::{self as ap, MavMessage};
use mavlink::{MavConnection, MavHeader};
use mqnav::mavlink::tlog::{parse_frame, Frame, FrameVersion};
use mqnav_sim::autopilot::{Autopilot, AutopilotConfig, Emitted};
use mqnav_sim::flights::level_recording;
use mqnav_sim::recording::Recording;
use mqnav_sim::scenario::Scenario;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::{Duration, Instant};

const DAEMON: &str = env!("CARGO_BIN_EXE_mqnavd");

fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn write_config(dir: &Path, port: u16, extra: &str) -> PathBuf {
    let p = dir.join("mqnavd.yaml");
    let mut f = std::fs::File::create(&p).unwrap();
    writeln!(
        f,
        "link: {{connection: 'udpin:127.0.0.1:{port}'}}\nhealth: {{interval_s: 1}}\n{extra}"
    )
    .unwrap();
    p
}

struct Daemon(Child);

impl Daemon {
    fn start(config: &Path, tlog: &Path) -> Self {
        let child = Command::new(DAEMON)
            .arg("--config")
            .arg(config)
            .arg("--tlog")
            .arg(tlog)
            .env("RUST_LOG", "info")
            .env("NO_COLOR", "1")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("mqnavd starts");
        Daemon(child)
    }
    /// SIGTERM; returns the exit status and the log.
    fn stop(mut self) -> (Option<i32>, String) {
        let pid = self.0.id().to_string();
        Command::new("kill").args(["-TERM", &pid]).status().unwrap();
        let deadline = Instant::now() + Duration::from_secs(5);
        while Instant::now() < deadline {
            if let Some(st) = self.0.try_wait().unwrap() {
                let mut log = String::new();
                use std::io::Read;
                self.0
                    .stderr
                    .take()
                    .unwrap()
                    .read_to_string(&mut log)
                    .unwrap();
                return (st.code(), log);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.0.kill();
        panic!("mqnavd did not stop within 5 s of SIGTERM");
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.0.kill();
    }
}

/// The flight the test's autopilot plays: mqnav-sim's level flight (3 m/s, 2 m up), GNSS
/// throughout at 5 Hz.
struct Flight {
    rec: Recording,
    sc: Scenario,
}

impl Flight {
    fn new(secs: f64) -> Self {
        Self {
            rec: level_recording(secs),
            sc: Scenario::clean(),
        }
    }

    /// ArduPilot (sysid 1, compid 1), `boot_s` s after its boot, streaming what it is asked for.
    fn autopilot(&self, boot_s: f64) -> Autopilot<'_> {
        let cfg = AutopilotConfig {
            boot_offset_s: boot_s,
            ..AutopilotConfig::default()
        };
        Autopilot::new(cfg, &self.rec, &self.sc)
    }
}

/// The simulated autopilot's first frame, its HEARTBEAT.
fn heartbeat_frame(version: FrameVersion) -> Frame {
    let f = Flight::new(2.0);
    let mut ap = f.autopilot(20.0);
    let mut out = Vec::new();
    ap.preroll(&mut out);
    Frame::encode(version, ap.next_header(), &out[0].msg)
}

/// The simulated autopilot on a real link: `udpout:` to the daemon. What it hears from the
/// daemon reaches the simulation (commands are answered, streams start when asked for).
struct Peer<'a> {
    sim: Autopilot<'a>,
    conn: Arc<mavlink::Connection<MavMessage>>,
    rx: mpsc::Receiver<(MavHeader, MavMessage)>,
    /// The simulation's replay time, s.
    now: f64,
}

impl<'a> Peer<'a> {
    fn connect(port: u16, sim: Autopilot<'a>) -> Self {
        let conn =
            Arc::new(mavlink::connect::<MavMessage>(&format!("udpout:127.0.0.1:{port}")).unwrap());
        let (tx, rx) = mpsc::channel();
        let c = conn.clone();
        std::thread::spawn(move || {
            while let Ok(m) = c.recv() {
                if tx.send(m).is_err() {
                    return;
                }
            }
        });
        let now = sim.recording().t0;
        Self { sim, conn, rx, now }
    }

    fn send(&mut self, msgs: Vec<Emitted>) {
        for e in msgs {
            let h = self.sim.next_header();
            self.conn.send(&h, &e.msg).unwrap();
        }
    }

    /// Before the flight: a HEARTBEAT (and the origin, the first time).
    fn preroll(&mut self) {
        let mut out = Vec::new();
        self.sim.preroll(&mut out);
        self.send(out);
    }

    /// Play the flight up to its next tick: the IMU time sent, µs on the autopilot's clock, if
    /// the tick sent an IMU message; None at the end of the flight.
    fn tick(&mut self) -> Option<Option<u64>> {
        let t = self.sim.next_tick()?;
        let mut out = Vec::new();
        self.sim.advance(t, &mut out);
        self.now = t;
        let imu = out
            .iter()
            .any(|e| matches!(e.msg, MavMessage::RAW_IMU(_)))
            .then(|| self.sim.clock_us(t));
        self.send(out);
        Some(imu)
    }

    /// Wait until `pred` accepts a message; everything received meanwhile is kept in `log`.
    fn wait_for(
        &mut self,
        log: &mut Vec<(MavHeader, MavMessage)>,
        timeout: Duration,
        pred: impl Fn(&MavHeader, &MavMessage) -> bool,
    ) -> bool {
        let deadline = Instant::now() + timeout;
        while let Some(left) = deadline.checked_duration_since(Instant::now()) {
            match self.rx.recv_timeout(left) {
                Ok((h, m)) => {
                    let mut replies = Vec::new();
                    self.sim.on_message(self.now, h, &m, &mut replies);
                    self.send(replies);
                    let hit = pred(&h, &m);
                    log.push((h, m));
                    if hit {
                        return true;
                    }
                }
                Err(_) => return false,
            }
        }
        false
    }
}

#[test]
fn serves_an_autopilot_over_loopback_udp_and_stops_on_sigterm() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_udp_port();
    let cfg = write_config(dir.path(), port, "");
    let tlog = dir.path().join("run.tlog");
    let daemon = Daemon::start(&cfg, &tlog);
    let flight = Flight::new(6.0);
    let boot_s = 5.0;
    let mut ap = Peer::connect(port, flight.autopilot(boot_s));
    let mut log = Vec::new();
    // Heartbeats until the daemon has heard us and answers as an onboard controller, comp 197.
    let mut identified = false;
    for _ in 0..50 {
        ap.preroll();
        if ap.wait_for(&mut log, Duration::from_millis(100), |h, m| {
            matches!(m, MavMessage::HEARTBEAT(hb) if hb.mavtype == ap::MavType::MAV_TYPE_ONBOARD_CONTROLLER
                && h.component_id == 197 && h.system_id == 1)
        }) {
            identified = true;
            break;
        }
    }
    assert!(
        identified,
        "no HEARTBEAT from comp 197 of system 1: {log:?}"
    );
    let imu_request = |_: &MavHeader, m: &MavMessage| {
        matches!(m,
            MavMessage::COMMAND_LONG(c) if c.command == ap::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL
                && c.param1 == 27.0 && (c.param2 - 1e6 / 120.0).abs() < 1.0 && c.target_system == 1)
    };
    assert!(
        log.iter().any(|(h, m)| imu_request(h, m))
            || ap.wait_for(&mut log, Duration::from_secs(2), imu_request),
        "RAW_IMU stream not requested: {log:?}"
    );
    // The other start-up requests (ATTITUDE, GPS_RAW_INT, the origin) are answered as they come.
    let _ = ap.wait_for(&mut log, Duration::from_millis(300), |_, _| false);
    assert!(ap.sim.imu_streaming(), "{:?}", ap.sim.stats().commands);
    // 6 s of level flight as ArduPilot streams it when asked (RAW_IMU 120 Hz, ATTITUDE 10 Hz,
    // GPS_RAW_INT 5 Hz); a TIMESYNC every 4 IMU messages is the lockstep barrier (answered after
    // everything before it).
    let mut poses = Vec::new();
    let (mut imus, mut last_imu_us) = (0u64, 0u64);
    while let Some(imu) = ap.tick() {
        let Some(t_us) = imu else {
            continue;
        };
        imus += 1;
        last_imu_us = t_us;
        if imus % 4 != 0 {
            continue;
        }
        let ts1 = imus as i64;
        let barrier = MavMessage::TIMESYNC(ap::TIMESYNC_DATA {
            tc1: 0,
            ts1,
            target_system: 1,
            target_component: 197,
        });
        ap.send(vec![Emitted {
            t: ap.now,
            msg: barrier,
        }]);
        let mut got = Vec::new();
        let answered = ap.wait_for(
            &mut got,
            Duration::from_secs(2),
            |_, m| matches!(m, MavMessage::TIMESYNC(t) if t.ts1 == ts1),
        );
        assert!(answered, "TIMESYNC {ts1} not answered");
        if let Some((_, MavMessage::TIMESYNC(t))) = got.last() {
            // The daemon's clock is the autopilot's (its last IMU time, plus what elapsed since).
            let tc1_us = t.tc1 as f64 * 1e-3;
            assert!(
                tc1_us >= t_us as f64 && tc1_us < t_us as f64 + 500_000.0,
                "tc1 {tc1_us} µs vs last IMU {t_us} µs"
            );
        }
        for (_, m) in got {
            if let MavMessage::VISION_POSITION_ESTIMATE(v) = m {
                poses.push(v);
            }
        }
    }
    assert!(imus > 700, "{imus} IMU messages sent");
    // Initialised within the first second; 30 Hz of IMU time after that.
    assert!(
        poses.len() > 140 && poses.len() < 182,
        "{} poses",
        poses.len()
    );
    let boot_us = (boot_s * 1e6) as u64;
    for v in &poses {
        assert!(
            v.usec >= boot_us && v.usec <= last_imu_us,
            "{} µs outside the flight",
            v.usec
        );
        // On the autopilot's clock: where the flight was at that time, within the fixes' noise.
        let t = ap.sim.dataset_time(v.usec, ap.now).unwrap();
        let truth = flight.rec.position(t).unwrap();
        let err = ((v.x as f64 - truth.x).powi(2) + (v.y as f64 - truth.y).powi(2)).sqrt();
        assert!(err < 8.0, "{err:.1} m from the flight at {t:.2} s: {v:?}");
        assert!(v.covariance.iter().all(|c| c.is_finite()) && v.covariance[0] > 0.0);
    }
    for w in poses.windows(2) {
        assert!(w[1].usec > w[0].usec, "poses in time order");
    }
    // One more health line, now that the navigator runs.
    std::thread::sleep(Duration::from_millis(1200));
    let (code, log_text) = daemon.stop();
    assert_eq!(code, Some(0), "exit status after SIGTERM; log:\n{log_text}");
    assert!(log_text.contains("SIGTERM"), "{log_text}");
    assert!(
        log_text.contains("mode=GNSS-aided"),
        "health line missing:\n{log_text}"
    );
    // The tlog holds both directions, decodable.
    let reader = mqnav::mavlink::tlog::TlogReader::new(std::fs::File::open(&tlog).unwrap());
    let (mut ours, mut theirs) = (0, 0);
    for rec in reader.flatten() {
        match rec.frame.header().component_id {
            197 => ours += 1,
            1 => theirs += 1,
            _ => {}
        }
    }
    assert!(theirs > 700 && ours > 140, "tlog: {theirs} in, {ours} out");
}

#[test]
fn refuses_bad_setups_before_opening_the_link() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_udp_port();
    let run = |cfg: &Path| {
        let out = Command::new(DAEMON)
            .arg("--config")
            .arg(cfg)
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).to_string(),
        )
    };
    let bad_key = write_config(dir.path(), port, "output: {rate_hz: 30, ratehz: 5}");
    let (code, err) = run(&bad_key);
    assert_eq!(code, Some(78), "{err}");
    assert!(err.contains("ratehz") && err.contains("line 3"), "{err}");
    let no_model = write_config(dir.path(), port, "model: {path: /nonexistent/m.onnx}");
    let (code, err) = run(&no_model);
    assert_eq!(code, Some(78), "{err}");
    assert!(err.contains("/nonexistent/m"), "{err}");
    let (code, err) = run(&dir.path().join("missing.yaml"));
    assert_eq!(code, Some(78), "{err}");
    assert!(err.contains("missing.yaml"), "{err}");
    // A tlog folder that is not there: refused, not a daemon that runs unrecorded.
    let no_tlog_dir = write_config(
        dir.path(),
        port,
        "recording: {tlog_dir: /nonexistent/tlogs}",
    );
    let (code, err) = run(&no_tlog_dir);
    assert_eq!(code, Some(78), "{err}");
    assert!(err.contains("/nonexistent/tlogs"), "{err}");
    // A model for another class of vehicle than the configured one (the motion constraints).
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/quadrotor-compact.onnx");
    let extra = format!(
        "estimator: {{vehicle: ground}}\nmodel: {{path: '{}'}}",
        model.display()
    );
    let (code, err) = run(&write_config(dir.path(), port, &extra));
    assert_eq!(code, Some(78), "{err}");
    assert!(
        err.contains("quadrotor") && err.contains("vehicle"),
        "{err}"
    );
    // A network frame the model's metadata contradicts (the quadrotor's labels are in its
    // heading): refused by --check-config too, which prints the frame where it agrees.
    let check = |extra: &str| {
        let out = Command::new(DAEMON)
            .arg("--check-config")
            .arg("--config")
            .arg(write_config(dir.path(), port, extra))
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout).to_string()
            + &String::from_utf8_lossy(&out.stderr);
        (out.status.code(), text)
    };
    let with_frame = |frame: &str| {
        format!(
            "navigator: {{network: {{frame: {frame}}}}}\nmodel: {{path: '{}'}}",
            model.display()
        )
    };
    let (code, err) = check(&with_frame("chord"));
    assert_eq!(code, Some(78), "{err}");
    assert!(
        err.contains("navigator.network.frame") && err.contains("output.label_frame"),
        "{err}"
    );
    let (code, out) = check(&with_frame("heading"));
    assert_eq!(code, Some(0), "{out}");
    assert!(out.contains("frame heading"), "{out}");
    // The car's network, which has no out-of-distribution statistics: no periodicity detector
    // on a ground vehicle unless configured (navigator.require_periodic), and the summary says
    // which gate it gets.
    let car = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/rccar-compact.onnx");
    let car_with = |nav: &str| format!("{nav}model: {{path: '{}'}}", car.display());
    let (code, out) = check(&car_with(""));
    assert_eq!(code, Some(0), "{out}");
    assert!(
        out.contains("gate none but the learnt agreement")
            && !out.contains("periodicity detector alone"),
        "{out}"
    );
    let (code, out) = check(&car_with("navigator: {require_periodic: true}\n"));
    assert_eq!(code, Some(0), "{out}");
    assert!(out.contains("gate the periodicity detector alone"), "{out}");
    // An address that can never open (no port): refused at validation.
    let no_port = dir.path().join("no-port.yaml");
    std::fs::write(&no_port, "link: {connection: 'udpin:127.0.0.1'}\n").unwrap();
    let (code, err) = run(&no_port);
    assert_eq!(code, Some(78), "{err}");
    assert!(
        err.contains("link.connection") && err.contains("no port"),
        "{err}"
    );
    // Nothing was bound: the port is still free.
    assert!(std::net::UdpSocket::bind(("127.0.0.1", port)).is_ok());
}

/// A TCP link that the autopilot side closes is re-opened, and the daemon serves the new one.
#[test]
fn a_lost_tcp_link_is_reopened() {
    use std::io::Read;
    let dir = tempfile::tempdir().unwrap();
    let port = {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        l.local_addr().unwrap().port()
    };
    let cfg = dir.path().join("tcp.yaml");
    std::fs::write(
        &cfg,
        format!("link: {{connection: 'tcpin:127.0.0.1:{port}', reconnect_delay_s: 0.2}}\n"),
    )
    .unwrap();
    let daemon = Daemon::start(&cfg, &dir.path().join("tcp.tlog"));
    let hb = heartbeat_frame(FrameVersion::V2);
    // Connect, say who we are, and read until a frame from component 197 arrives.
    let session = || -> bool {
        let deadline = Instant::now() + Duration::from_secs(5);
        let mut s = loop {
            match std::net::TcpStream::connect(("127.0.0.1", port)) {
                Ok(s) => break s,
                Err(_) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(50))
                }
                Err(e) => panic!("cannot connect: {e}"),
            }
        };
        s.set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        let mut buf = Vec::new();
        while Instant::now() < deadline {
            let _ = s.write_all(&hb.bytes);
            let mut chunk = [0u8; 512];
            if let Ok(n) = s.read(&mut chunk) {
                buf.extend_from_slice(&chunk[..n]);
            }
            let mut at = 0;
            while at < buf.len() {
                match parse_frame(&buf[at..]) {
                    Ok((f, len)) => {
                        if f.component_id == 197 {
                            return true;
                        }
                        at += len;
                    }
                    Err(_) => at += 1,
                }
            }
        }
        false
    };
    assert!(session(), "no answer on the first connection");
    // The first connection is closed here; the daemon must come back on the port.
    assert!(session(), "no answer after the link was lost and re-opened");
    let (code, log) = daemon.stop();
    assert_eq!(code, Some(0), "{log}");
    assert!(log.contains("link lost; re-opening"), "{log}");
}

/// MAVLink 1 from the autopilot is ignored unless `link.accept_mavlink1` is set.
#[test]
fn mavlink1_is_accepted_only_when_configured() {
    let v1 = heartbeat_frame(FrameVersion::V1);
    let answered = |accept: bool| -> bool {
        let dir = tempfile::tempdir().unwrap();
        let port = free_udp_port();
        let cfg = write_config(dir.path(), port, "");
        let text = std::fs::read_to_string(&cfg).unwrap().replace(
            &format!("'udpin:127.0.0.1:{port}'"),
            &format!("'udpin:127.0.0.1:{port}', accept_mavlink1: {accept}"),
        );
        std::fs::write(&cfg, text).unwrap();
        let daemon = Daemon::start(&cfg, &dir.path().join("v1.tlog"));
        let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        sock.set_read_timeout(Some(Duration::from_millis(100)))
            .unwrap();
        let mut got = false;
        let deadline = Instant::now() + Duration::from_secs(3);
        while Instant::now() < deadline && !got {
            let _ = sock.send_to(&v1.bytes, ("127.0.0.1", port));
            let mut buf = [0u8; 512];
            // Its HEARTBEAT comes to any peer (udpin answers the last one heard, decoded or not);
            // stream requests only once our HEARTBEAT was understood.
            if let Ok(n) = sock.recv(&mut buf) {
                got = parse_frame(&buf[..n])
                    .is_ok_and(|(f, _)| matches!(f.decode(), Ok(MavMessage::COMMAND_LONG(_))));
            }
        }
        daemon.stop();
        got
    };
    assert!(
        !answered(false),
        "a MAVLink 1 frame was used without accept_mavlink1"
    );
    assert!(answered(true), "accept_mavlink1: true, but no answer");
}

/// systemd's notification protocol (Type=notify): READY=1 once set up, WATCHDOG=1 at half the
/// watchdog period, STOPPING=1 on SIGTERM, over the socket systemd names in NOTIFY_SOCKET.
#[test]
fn tells_systemd_it_is_ready_and_alive() {
    use std::os::unix::net::UnixDatagram;
    let dir = tempfile::tempdir().unwrap();
    let sock_path = dir.path().join("notify.sock");
    let sock = UnixDatagram::bind(&sock_path).unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let cfg = write_config(dir.path(), free_udp_port(), "");
    // systemd names the watched process in WATCHDOG_PID: `exec` keeps the shell's pid.
    let child = Command::new("sh")
        .arg("-c")
        .arg("WATCHDOG_PID=$$ exec \"$0\" --config \"$1\"")
        .arg(DAEMON)
        .arg(&cfg)
        .env("NOTIFY_SOCKET", &sock_path)
        .env("WATCHDOG_USEC", "200000")
        .env("NO_COLOR", "1")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let daemon = Daemon(child);
    let mut seen = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(3);
    while Instant::now() < deadline {
        let mut buf = [0u8; 256];
        if let Ok(n) = sock.recv(&mut buf) {
            seen.push(String::from_utf8_lossy(&buf[..n]).to_string());
        }
        if seen.iter().filter(|s| s.contains("WATCHDOG=1")).count() >= 3 {
            break;
        }
    }
    assert!(seen.iter().any(|s| s.contains("READY=1")), "{seen:?}");
    assert!(
        seen.iter().filter(|s| s.contains("WATCHDOG=1")).count() >= 3,
        "{seen:?}"
    );
    let (code, _) = daemon.stop();
    assert_eq!(code, Some(0));
    let mut buf = [0u8; 256];
    let mut stopping = false;
    while let Ok(n) = sock.recv(&mut buf) {
        stopping |= String::from_utf8_lossy(&buf[..n]).contains("STOPPING=1");
    }
    assert!(stopping, "no STOPPING=1 on SIGTERM");
}

/// The signing key never reaches the logs or the configuration summary.
#[test]
fn the_signing_key_is_not_logged() {
    let dir = tempfile::tempdir().unwrap();
    let key = dir.path().join("signing.key");
    let secret = "correct horse battery staple";
    std::fs::write(&key, secret).unwrap();
    let port = free_udp_port();
    let cfg = write_config(dir.path(), port, "");
    let text = std::fs::read_to_string(&cfg).unwrap().replace(
        &format!("'udpin:127.0.0.1:{port}'"),
        &format!(
            "'udpin:127.0.0.1:{port}', signing_key_file: '{}'",
            key.display()
        ),
    );
    std::fs::write(&cfg, text).unwrap();
    let check = Command::new(DAEMON)
        .args(["--check-config", "--config"])
        .arg(&cfg)
        .output()
        .unwrap();
    let summary = String::from_utf8_lossy(&check.stdout).to_string();
    assert!(
        check.status.success() && summary.contains("signing: required"),
        "{summary}"
    );
    // A run with debug logs, an unsigned autopilot talking to it, and SIGTERM.
    let tlog = dir.path().join("signed.tlog");
    let child = Command::new(DAEMON)
        .arg("--config")
        .arg(&cfg)
        .arg("--tlog")
        .arg(&tlog)
        .env("RUST_LOG", "trace")
        .env("NO_COLOR", "1")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let daemon = Daemon(child);
    let flight = Flight::new(2.0);
    let mut ap = Peer::connect(port, flight.autopilot(20.0));
    for _ in 0..10 {
        ap.preroll();
        std::thread::sleep(Duration::from_millis(50));
    }
    let (code, log) = daemon.stop();
    assert_eq!(code, Some(0));
    // Every frame heard was refused (the first may predate the daemon's socket).
    let field = |k: &str| {
        log.split_whitespace()
            .find_map(|w| w.strip_prefix(k))
            .and_then(|v| v.parse::<u64>().ok())
    };
    let (frames, refused) = (field("frames="), field("unsigned_rejected="));
    assert!(frames >= Some(5) && refused == frames, "{log}");
    use sha2::Digest;
    let hex: String = sha2::Sha256::digest(secret.as_bytes())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    for leak in [secret, "horse", &hex[..16]] {
        assert!(
            !log.contains(leak) && !summary.contains(leak),
            "{leak:?} in the output"
        );
    }
    // What the daemon sent is signed with the key, and the tlog holds those very bytes.
    let key: [u8; 32] = sha2::Sha256::digest(secret.as_bytes()).into();
    let verify =
        mavlink::SigningData::from_config(mavlink::SigningConfig::new(key, 0, false, false));
    let reader = mqnav::mavlink::tlog::TlogReader::new(std::fs::File::open(&tlog).unwrap());
    let mut ours = 0;
    for rec in reader.flatten() {
        if rec.frame.header().component_id != 197 {
            continue;
        }
        ours += 1;
        match rec.frame.raw() {
            mavlink::MAVLinkMessageRaw::V2(raw) => assert!(
                raw.incompatibility_flags() & 1 == 1 && verify.verify_signature(&raw),
                "an unsigned or badly signed frame: {:?}",
                rec.frame
            ),
            mavlink::MAVLinkMessageRaw::V1(_) => panic!("MAVLink 1 sent: {:?}", rec.frame),
        }
    }
    assert!(ours >= 1, "nothing of ours in the tlog");
}
