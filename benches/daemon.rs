//! mqnavd under its real load, over loopback UDP: a peer plays ArduPilot in real time (RAW_IMU at
//! 120 Hz, ATTITUDE at 10 Hz, GPS_RAW_INT at 5 Hz) to the release daemon running the compact
//! network on every window, and measures
//!
//! * latency: from sending the IMU message that completes a pose to receiving that pose
//!   (VISION_POSITION_ESTIMATE at 30 Hz), median / p99 / max;
//! * CPU: the daemon's user + system time over the run, in % of one core;
//! * memory: its resident set at the end and its peak (VmRSS, VmHWM).
//!
//! `cargo bench --bench daemon` (30 s); `cargo bench --bench daemon -- --seconds 60`;
//! `-- --no-network` for the same run without the network.
//! Targets (issue 4): p99 ≤ 200 µs, CPU ≤ 2 %, RSS ≤ 30 MB.

use mavlink::dialects::ardupilotmega::{self as ap, MavMessage};
use mavlink::MavHeader;
use mqnav::mavlink::tlog::{parse_frame, Frame, FrameVersion};
use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

const LAT: f64 = 32.77;
const LON: f64 = 35.02;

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
    let (tx, rx) = mpsc::channel::<(Instant, MavMessage)>();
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
                    if tx.send((at, m)).is_err() {
                        return;
                    }
                }
            }
        }
    });
    let mut seq = 0u8;
    let mut send = |m: &MavMessage| {
        let h = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: seq,
        };
        seq = seq.wrapping_add(1);
        let _ = sock.send(&Frame::encode(FrameVersion::V2, h, m).bytes);
    };
    let hb = MavMessage::HEARTBEAT(ap::HEARTBEAT_DATA {
        autopilot: ap::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        mavtype: ap::MavType::MAV_TYPE_QUADROTOR,
        ..Default::default()
    });
    // Until the daemon (model loaded) answers.
    let t0 = Instant::now();
    loop {
        send(&hb);
        let got: Vec<_> = rx.try_iter().collect();
        if got
            .iter()
            .any(|(_, m)| matches!(m, MavMessage::HEARTBEAT(_)))
        {
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "no answer from mqnavd"
        );
    }
    send(&MavMessage::GPS_GLOBAL_ORIGIN(ap::GPS_GLOBAL_ORIGIN_DATA {
        latitude: (LAT * 1e7) as i32,
        longitude: (LON * 1e7) as i32,
        altitude: 0,
        time_usec: 0,
    }));
    let n = (seconds * 120.0) as u64;
    let boot_us = 20_000_000u64;
    let stamp = |k: u64| boot_us + (k as f64 * 1e6 / 120.0).round() as u64;
    let mut sent_at = Vec::with_capacity(n as usize);
    let start = Instant::now();
    let (mut cpu0, mut wall0) = (0.0, start);
    for k in 0..n {
        let due = start + Duration::from_secs_f64(k as f64 / 120.0);
        if let Some(d) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
        if k == 240 {
            // CPU is counted after start-up (model load, initialisation).
            cpu0 = cpu_seconds(pid);
            wall0 = Instant::now();
        }
        let t_us = stamp(k);
        let ms = |t: u64| (t / 1000) as u32;
        // A gentle weave so that the filter and network see motion, not a constant.
        let w = (k as f64 / 120.0 * std::f64::consts::TAU / 2.0).sin();
        if k % 12 == 0 {
            send(&MavMessage::ATTITUDE(ap::ATTITUDE_DATA {
                time_boot_ms: ms(t_us),
                yaw: 0.3,
                ..Default::default()
            }));
        }
        if k % 24 == 0 {
            send(&MavMessage::GPS_RAW_INT(ap::GPS_RAW_INT_DATA {
                time_usec: t_us,
                lat: (LAT * 1e7) as i32,
                lon: (LON * 1e7) as i32,
                fix_type: ap::GpsFixType::GPS_FIX_TYPE_3D_FIX,
                h_acc: 1000,
                v_acc: 2000,
                eph: u16::MAX,
                epv: u16::MAX,
                vel: 0,
                cog: 0,
                ..Default::default()
            }));
        }
        let at = Instant::now();
        send(&MavMessage::RAW_IMU(ap::RAW_IMU_DATA {
            time_usec: t_us,
            yacc: (50.0 * w) as i16,
            zacc: -999,
            zgyro: (30.0 * w) as i16,
            ..Default::default()
        }));
        sent_at.push((t_us, at));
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
    // Each pose refers to a grid time; the IMU message that completed it is the first one sent
    // at or after that time.
    let mut lat_us = Vec::new();
    for (at, m) in rx.try_iter() {
        if let MavMessage::VISION_POSITION_ESTIMATE(v) = m {
            let i = sent_at.partition_point(|(t, _)| *t + 1 < v.usec);
            if let Some((_, sent)) = sent_at.get(i) {
                lat_us.push(at.saturating_duration_since(*sent).as_secs_f64() * 1e6);
            }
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
