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
}

/// Write a daemon configuration for a replay: the documented defaults plus `g`. Connection and
/// tlog come from the command line.
pub fn write_config(file: &Path, g: &GeneratedConfig) -> Result<()> {
    let mut y =
        String::from("# Written by mqnav-sitl for one replay; every other key has its default.\n");
    y += &format!("input: {{imu_source: {}}}\n", g.imu_source);
    y += &format!(
        "autopilot: {{ekf_source_switching: {}}}\n",
        g.ekf_source_switching
    );
    if let Some(m) = &g.model {
        let m = std::fs::canonicalize(m).with_context(|| format!("model {}", m.display()))?;
        let imu = g.model_imu.map_or("null".to_string(), |k| k.to_string());
        y += &format!("model: {{path: '{}', imu_id: {imu}}}\n", m.display());
    }
    y += &format!("output: {{odometry: {}}}\n", g.odometry);
    y += "health: {interval_s: 10}\n";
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
        let out =
            std::fs::File::create(log).with_context(|| format!("creating {}", log.display()))?;
        let err = out.try_clone()?;
        let mut cmd = Command::new(bin);
        cmd.arg("--config")
            .arg(config)
            .arg("--connection")
            .arg(format!("udpin:127.0.0.1:{port}"))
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

    /// SIGTERM, then SIGKILL if it has not exited within 3 s.
    pub fn stop(&mut self) {
        if let Ok(Some(_)) = self.child.try_wait() {
            return;
        }
        // SAFETY: kill(2) on our own child's pid; no memory is involved.
        unsafe {
            libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM);
        }
        let end = Instant::now() + Duration::from_secs(3);
        while Instant::now() < end {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        self.stop();
    }
}

/// The last lines of a log file, for error messages.
pub fn tail(file: &Path) -> String {
    let text = std::fs::read_to_string(file).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(15)..].join("\n")
}
