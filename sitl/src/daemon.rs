//! Starting and stopping `mqnavd` for a replay: finds the binary, writes its configuration,
//! gives it a free loopback port, sends its output to a log file, and stops it with SIGTERM (so
//! it flushes its tlog) when the replay is done.

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The daemon binary: `$MQNAVD`, else next to this executable (cargo puts every binary of the
/// workspace in one folder; tests run from `deps/`, one level down), else target/{release,debug}
/// under the current folder.
pub fn locate() -> Result<PathBuf> {
    if let Some(p) = std::env::var_os("MQNAVD") {
        let p = PathBuf::from(p);
        if p.is_file() {
            return Ok(p);
        }
        bail!("MQNAVD={} is not a file", p.display());
    }
    let mut tried = Vec::new();
    if let Ok(exe) = std::env::current_exe() {
        if let Some(dir) = exe.parent() {
            tried.push(dir.join("mqnavd"));
            if let Some(up) = dir.parent() {
                tried.push(up.join("mqnavd"));
            }
        }
    }
    tried.push(PathBuf::from("target/release/mqnavd"));
    tried.push(PathBuf::from("target/debug/mqnavd"));
    tried
        .iter()
        .find(|p| p.is_file())
        .cloned()
        .with_context(|| {
            format!(
                "mqnavd not found (tried $MQNAVD, {}); build it with `cargo build --release --bin mqnavd` or pass --daemon",
                tried
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        })
}

/// A free UDP port on loopback (bound and released; the daemon binds it right after).
pub fn free_udp_port() -> Result<u16> {
    Ok(std::net::UdpSocket::bind("127.0.0.1:0")
        .context("finding a free UDP port")?
        .local_addr()?
        .port())
}

/// The shipped model for a platform, under the current folder or the source tree.
pub fn default_model(platform: mqnav::dataset::Platform) -> PathBuf {
    let name = match platform {
        mqnav::dataset::Platform::Quadrotor => "quadrotor-compact.onnx",
        mqnav::dataset::Platform::RcCar => "rccar-compact.onnx",
    };
    let here = PathBuf::from("models").join(name);
    if here.exists() {
        return here;
    }
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("models")
        .join(name)
}

/// What the generated configuration says besides the documented defaults.
#[derive(Debug, Clone)]
pub struct GeneratedConfig {
    pub imu_source: &'static str,
    pub model: Option<PathBuf>,
    /// The model's per-IMU normaliser (as `mqnav eval` uses it).
    pub model_imu: Option<u32>,
    pub ekf_source_switching: bool,
    pub odometry: bool,
    /// `output.max_horizontal_sigma_m` (None: the documented 50 m).
    pub max_horizontal_sigma_m: Option<f64>,
    /// `link.signing_key_file` (with `link.require_signed`'s default, true).
    pub signing_key_file: Option<PathBuf>,
    /// `health.interval_s` (the daemon's wall clock).
    pub health_interval_s: f64,
    /// `estimator.gnss.receiver_delay_ms` (the simulated receiver's lag).
    pub gnss_receiver_delay_ms: f64,
    /// The replay's ATTITUDE yaw is the IMU's gyro integrated (a recording without a reference
    /// attitude: the RC car), which drifts like the daemon's own heading and measures nothing
    /// absolute: `navigator.heading_sigma_deg: 0` (not fused). Fused at the default 3°, it held
    /// σ_ψ small while the heading drifted (car missions j-m, r: outage NEES_h 30.0, 2.35
    /// without it).
    pub yaw_not_a_heading: bool,
}

impl Default for GeneratedConfig {
    fn default() -> Self {
        Self {
            imu_source: "RAW_IMU",
            model: None,
            model_imu: None,
            ekf_source_switching: true,
            odometry: false,
            max_horizontal_sigma_m: None,
            signing_key_file: None,
            health_interval_s: 10.0,
            gnss_receiver_delay_ms: 0.0,
            yaw_not_a_heading: false,
        }
    }
}

/// Write a daemon configuration for a replay: the documented defaults plus `g`. Connection and
/// tlog come from the command line.
pub fn write_config(file: &Path, g: &GeneratedConfig) -> Result<()> {
    let mut y =
        String::from("# Written by mqnav-sitl for one replay; every other key has its default.\n");
    // PX4's barometer comes in HIGHRES_IMU; ArduPilot's is SCALED_PRESSURE (the default).
    let baro = if g.imu_source == "HIGHRES_IMU" {
        "HIGHRES_IMU"
    } else {
        "SCALED_PRESSURE"
    };
    y += &format!(
        "input: {{imu_source: {}, baro_source: {baro}}}\n",
        g.imu_source
    );
    y += &format!(
        "autopilot: {{ekf_source_switching: {}}}\n",
        g.ekf_source_switching
    );
    if let Some(m) = &g.model {
        let m = std::fs::canonicalize(m).with_context(|| format!("model {}", m.display()))?;
        let imu = g.model_imu.map_or("null".to_string(), |k| k.to_string());
        y += &format!("model: {{path: '{}', imu_id: {imu}}}\n", m.display());
    }
    match g.max_horizontal_sigma_m {
        Some(m) => {
            y += &format!(
                "output: {{odometry: {}, max_horizontal_sigma_m: {m}}}\n",
                g.odometry
            )
        }
        None => y += &format!("output: {{odometry: {}}}\n", g.odometry),
    }
    if let Some(k) = &g.signing_key_file {
        let k = std::fs::canonicalize(k).with_context(|| format!("signing key {}", k.display()))?;
        y += &format!("link: {{signing_key_file: '{}'}}\n", k.display());
    }
    y += &format!("health: {{interval_s: {}}}\n", g.health_interval_s);
    if g.yaw_not_a_heading {
        y += "navigator: {heading_sigma_deg: 0.0}   # ATTITUDE's yaw is gyro-integrated here\n";
    }
    if g.gnss_receiver_delay_ms > 0.0 {
        let d = g.gnss_receiver_delay_ms;
        y += &format!("estimator: {{gnss: {{receiver_delay_ms: {d}}}}}\n");
    }
    std::fs::write(file, y).with_context(|| format!("writing {}", file.display()))
}

/// A running daemon, stopped on drop.
pub struct Daemon {
    child: Child,
    pub port: u16,
    pub log: PathBuf,
}

impl Daemon {
    /// Start `bin --config config --connection udpin:127.0.0.1:<free port> [--tlog tlog]`,
    /// stdout and stderr to `log`.
    pub fn start(bin: &Path, config: &Path, tlog: Option<&Path>, log: &Path) -> Result<Self> {
        let port = free_udp_port()?;
        let mut d = Self::start_on(bin, config, &format!("udpin:127.0.0.1:{port}"), tlog, log)?;
        d.port = port;
        Ok(d)
    }

    /// Start `bin --config config --connection connection [--tlog tlog]` (`port` is 0).
    pub fn start_on(
        bin: &Path,
        config: &Path,
        connection: &str,
        tlog: Option<&Path>,
        log: &Path,
    ) -> Result<Self> {
        let port = 0;
        let out =
            std::fs::File::create(log).with_context(|| format!("creating {}", log.display()))?;
        let err = out.try_clone()?;
        let mut cmd = Command::new(bin);
        cmd.arg("--config")
            .arg(config)
            .arg("--connection")
            .arg(connection)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err);
        if let Some(t) = tlog {
            cmd.arg("--tlog").arg(t);
        }
        // Plain text: the log is read by people and by the tests.
        cmd.env("NO_COLOR", "1");
        if std::env::var_os("RUST_LOG").is_none() {
            cmd.env("RUST_LOG", "info");
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("starting {}", bin.display()))?;
        Ok(Self {
            child,
            port,
            log: log.to_path_buf(),
        })
    }

    /// Its process id (for /proc/<pid>/status).
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    pub fn addr(&self) -> std::net::SocketAddr {
        std::net::SocketAddr::from(([127, 0, 0, 1], self.port))
    }

    /// If it has exited: its status and the end of its log.
    pub fn exited(&mut self) -> Option<String> {
        match self.child.try_wait() {
            Ok(Some(st)) => Some(format!(
                "{st}; its log {}:\n{}",
                self.log.display(),
                tail(&self.log)
            )),
            _ => None,
        }
    }

    /// A replay's error; when the daemon died, its exit status and log are the error (what the
    /// harness saw next, e.g. "did not ask for an IMU stream", is only the consequence).
    pub fn explain(daemon: Option<&mut Daemon>, e: anyhow::Error) -> anyhow::Error {
        match daemon.and_then(|d| d.exited()) {
            Some(w) => anyhow::anyhow!("mqnavd exited: {w}"),
            None => e,
        }
    }

    /// SIGTERM, then SIGKILL if it has not exited within 3 s.
    pub fn stop(&mut self) {
        terminate(&mut self.child, Duration::from_secs(3));
    }
}

/// SIGTERM a child of ours, then SIGKILL if it has not exited within `grace`; reaped either way.
pub fn terminate(child: &mut std::process::Child, grace: Duration) {
    if let Ok(Some(_)) = child.try_wait() {
        return;
    }
    // SAFETY: kill(2) on our own child's pid; no memory is involved.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
    }
    let end = Instant::now() + grace;
    while Instant::now() < end {
        if let Ok(Some(_)) = child.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let _ = child.kill();
    let _ = child.wait();
}

impl Drop for Daemon {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Resident memory of a process, kB (VmRSS in /proc/<pid>/status; None off Linux or once it
/// has exited).
pub fn rss_kb(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// The `key=value` fields of the last line of `log` that contains `marker` (the daemon's health
/// lines contain `mode=`, its final line "mqnavd stopped"), colour codes removed.
pub fn log_fields(log: &Path, marker: &str) -> Option<std::collections::BTreeMap<String, String>> {
    let text = std::fs::read_to_string(log).ok()?;
    let line = text.lines().rev().find(|l| l.contains(marker))?;
    let clean: String = {
        // Strip ANSI escapes (ESC [ ... letter), in case NO_COLOR was not honoured.
        let mut out = String::with_capacity(line.len());
        let mut chars = line.chars();
        while let Some(c) = chars.next() {
            if c == '\u{1b}' {
                for d in chars.by_ref() {
                    if d.is_ascii_alphabetic() {
                        break;
                    }
                }
            } else {
                out.push(c);
            }
        }
        out
    };
    Some(
        clean
            .split_whitespace()
            .filter_map(|w| w.split_once('='))
            .map(|(k, v)| (k.to_string(), v.trim_matches('"').to_string()))
            .collect(),
    )
}

/// A numeric field of [`log_fields`] (leading digits of the value: `12.0s` → 12).
pub fn log_number(log: &Path, marker: &str, key: &str) -> Option<u64> {
    let f = log_fields(log, marker)?;
    let v = f.get(key)?;
    let digits: String = v.chars().take_while(|c| c.is_ascii_digit()).collect();
    digits.parse().ok()
}

/// The last lines of a log file, for error messages.
pub fn tail(file: &Path) -> String {
    let text = std::fs::read_to_string(file).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(15)..].join("\n")
}
