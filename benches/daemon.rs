//! mqnavd under its real load, over loopback UDP: mqnav-sim's simulated ArduPilot flies a level
//! flight in real time (RAW_IMU at 120 Hz, ATTITUDE at 10 Hz, GPS_RAW_INT at 5 Hz, as the daemon
//! asks for them; its commands answered) to the release daemon running the compact network on
//! every window, and measures
//!
//! * latency: from sending the IMU message that completes a pose to receiving that pose
//!   (VISION_POSITION_ESTIMATE at 30 Hz), median / p99 / max;
//! * CPU: the daemon's user + system time over the run, in % of one core;
//! * memory: its resident set at the end and its peak (VmRSS, VmHWM).
//!
//! `cargo bench --bench daemon` (30 s); `cargo bench --bench daemon -- --seconds 60`;
//! `-- --no-network` for the same run without the network.
//! Targets (issue 4): p99 ≤ 200 µs, CPU ≤ 2 %, RSS ≤ 30 MB.

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::MavHeader;
use mqnav::mavlink::tlog::{parse_frame, Frame, FrameVersion};
use mqnav_sim::autopilot::{Autopilot, AutopilotConfig, Emitted};
use mqnav_sim::scenario::Scenario;
use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

fn proc_field(pid: u32, file: &str, key: &str) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/{file}")).ok()?;
    s.lines()
        .find(|l| l.starts_with(key))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

/// utime + stime of a process, seconds.
fn cpu_seconds(pid: u32) -> f64 {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // Fields after the command name (which may hold spaces) start at ") ".
    let rest = s.rsplit_once(") ").map_or("", |x| x.1);
    let f: Vec<u64> = rest
        .split_whitespace()
        .map(|x| x.parse().unwrap_or(0))
        .collect();
    let ticks = f.get(11).copied().unwrap_or(0) + f.get(12).copied().unwrap_or(0);
    // CLK_TCK is 100 on every Linux this runs on.
    ticks as f64 / 100.0
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    // `cargo bench` passes --bench; `cargo test --all-targets` does not: a 3-s smoke run then.
    let mut seconds = if args.iter().any(|a| a == "--bench") {
        30.0
    } else {
        3.0
    };
    if let Some(i) = args.iter().position(|a| a == "--seconds") {
        seconds = args.get(i + 1).and_then(|s| s.parse().ok()).unwrap_or(30.0);
    }
    // --no-network: the same run without the network (separates its cost from the link's).
    let network = !args.iter().any(|a| a == "--no-network");
    if args.iter().any(|a| a == "--list") {
        println!("daemon: benchmark");
        return;
    }
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let port = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let cfg = dir.path().join("bench.yaml");
    std::fs::write(
        &cfg,
        format!(
            "link: {{connection: 'udpin:127.0.0.1:{port}'}}\nhealth: {{interval_s: 0}}\n\
             model: {{path: '{}'}}\nnavigator: {{network_use: {}, require_periodic: false}}\n",
            root.join("models/quadrotor-compact.onnx").display(),
            if network { "always" } else { "off" }
        ),
    )
    .unwrap();
    let mut daemon = Command::new(env!("CARGO_BIN_EXE_mqnavd"))
        .arg("--config")
        .arg(&cfg)
        .env("RUST_LOG", "warn,mqnavd=info")
        .env("NO_COLOR", "1")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("mqnavd starts");
    let pid = daemon.id();
    // Whatever happens below, the daemon does not outlive the benchmark.
    struct Reap(u32);
    impl Drop for Reap {
        fn drop(&mut self) {
            let _ = Command::new("kill")
                .args(["-KILL", &self.0.to_string()])
                .status();
        }
    }
    let _reap = Reap(pid);
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.connect(("127.0.0.1", port)).unwrap();
    let rx_sock = sock.try_clone().unwrap();
    let (tx, rx) = mpsc::channel::<(Instant, MavHeader, MavMessage)>();
    std::thread::spawn(move || {
        let mut buf = [0u8; 512];
        loop {
            // A connected UDP socket reports an ICMP "port unreachable" (sent before the daemon
            // was listening) as an error on the next recv: not the end of the stream.
            let n = match rx_sock.recv(&mut buf) {
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => continue,
                Err(_) => return,
            };
            let at = Instant::now();
            let parsed = parse_frame(&buf[..n]);
            if let Ok((frame, _)) = parsed {
                if let Ok(m) = frame.decode() {
                    if tx.send((at, frame.header(), m)).is_err() {
                        return;
                    }
                }
            }
        }
    });
    let rec = mqnav_sim::flights::level_recording(seconds);
    let sc = Scenario::clean();
    let mut ap = Autopilot::new(AutopilotConfig::default(), &rec, &sc);
    let send = |ap: &mut Autopilot, msgs: Vec<Emitted>| {
        for e in msgs {
            let _ = sock.send(&Frame::encode(FrameVersion::V2, ap.next_header(), &e.msg).bytes);
        }
    };
    // What the daemon sends reaches the autopilot (its commands answered at once); its poses are
    // kept with their arrival times.
    let mut poses = Vec::new();
    let mut hear = |ap: &mut Autopilot, t: f64| {
        let mut replies = Vec::new();
        for (at, h, m) in rx.try_iter() {
            match m {
                MavMessage::VISION_POSITION_ESTIMATE(v) => poses.push((at, v)),
                m => ap.on_message(t, h, &m, &mut replies),
            }
        }
        send(ap, replies);
    };
    // Heartbeats (and the origin) until the daemon (model loaded) has asked for the IMU stream.
    let t0 = Instant::now();
    while !ap.imu_streaming() {
        let mut out = Vec::new();
        ap.preroll(&mut out);
        send(&mut ap, out);
        std::thread::sleep(Duration::from_millis(200));
        hear(&mut ap, rec.t0);
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "no stream request from mqnavd"
        );
    }
    let mut sent_at = Vec::with_capacity((seconds * 120.0) as usize);
    let start = Instant::now();
    let (mut cpu0, mut wall0) = (0.0, start);
    let mut k = 0;
    while let Some(t) = ap.next_tick() {
        let due = start + Duration::from_secs_f64(t - rec.t0);
        if let Some(d) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
        if k == 240 {
            // CPU is counted after start-up (model load, initialisation).
            cpu0 = cpu_seconds(pid);
            wall0 = Instant::now();
        }
        k += 1;
        hear(&mut ap, t);
        let mut out = Vec::new();
        ap.advance(t, &mut out);
        if out.iter().any(|e| matches!(e.msg, MavMessage::RAW_IMU(_))) {
            sent_at.push((ap.clock_us(t), Instant::now()));
        }
        send(&mut ap, out);
    }
    let wall = wall0.elapsed().as_secs_f64();
    let cpu = cpu_seconds(pid) - cpu0;
    std::thread::sleep(Duration::from_millis(200));
    let rss_kb = proc_field(pid, "status", "VmRSS:").unwrap_or(0);
    let hwm_kb = proc_field(pid, "status", "VmHWM:").unwrap_or(0);
    let _ = Command::new("kill")
        .args(["-TERM", &pid.to_string()])
        .status();
    let _ = daemon.wait();
    let mut log = String::new();
    if let Some(mut e) = daemon.stderr.take() {
        use std::io::Read;
        let _ = e.read_to_string(&mut log);
    }
    let own = |key: &str| {
        log.split_whitespace()
            .find_map(|w| w.strip_prefix(key))
            .and_then(|v| v.parse::<u64>().ok())
    };
    let (own50, own99) = (own("pose_latency_p50_us="), own("pose_latency_p99_us="));
    hear(&mut ap, rec.t_end);
    // Each pose refers to a grid time; the IMU message that completed it is the first one sent
    // at or after that time.
    let mut lat_us = Vec::new();
    for (at, v) in &poses {
        let i = sent_at.partition_point(|(t, _)| *t + 1 < v.usec);
        if let Some((_, sent)) = sent_at.get(i) {
            lat_us.push(at.saturating_duration_since(*sent).as_secs_f64() * 1e6);
        }
    }
    let poses = lat_us.len();
    lat_us.sort_by(|a, b| a.total_cmp(b));
    println!(
        "mqnavd over loopback UDP, {seconds:.0} s real time, RAW_IMU 120 Hz, poses 30 Hz, {}",
        if network {
            "compact network on every window"
        } else {
            "no network"
        }
    );
    println!(
        "  poses received      {poses} (expected ≈ {:.0})",
        seconds * 30.0
    );
    println!(
        "  latency             median {:.0} µs, p99 {:.0} µs, max {:.0} µs   (target p99 ≤ 200 µs)",
        percentile(&lat_us, 0.5),
        percentile(&lat_us, 0.99),
        lat_us.last().copied().unwrap_or(f64::NAN)
    );
    println!(
        "  of which in mqnavd  median ≤ {} µs, p99 ≤ {} µs   (frame in → pose sent, its own histogram)",
        own50.map_or("?".into(), |v| v.to_string()),
        own99.map_or("?".into(), |v| v.to_string())
    );
    println!(
        "  CPU                 {:.2} % of one core over {wall:.0} s   (target ≤ 2 %)",
        100.0 * cpu / wall
    );
    println!(
        "  memory              RSS {:.1} MB, peak {:.1} MB   (target ≤ 30 MB)",
        rss_kb as f64 / 1024.0,
        hwm_kb as f64 / 1024.0
    );
}
