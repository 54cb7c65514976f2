//! ArduCopter SITL as a child process: started by PID in a folder of its own (it writes
//! `eeprom.bin`, `logs/` and `terrain/` where it runs), stopped by that PID on drop, also when a
//! flight fails or panics. Ports: SERIAL0 on TCP 5760 + 10·instance, SERIAL1 on 5762 + 10·instance
//! (`../shared/ardupilot-sitl/README.md`); each waits for its client.

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The SITL binary: `$ARDUCOPTER_SITL`, else `../shared/ardupilot-sitl/arducopter` beside the
/// source tree. None where neither exists (the tests say so and skip).
pub fn locate() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("ARDUCOPTER_SITL") {
        return Some(PathBuf::from(p)).filter(|p| p.is_file());
    }
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/ardupilot-sitl/arducopter");
    p.is_file().then_some(p)
}

/// Where the binary would be, for the message that says why a test is skipped.
pub fn expected_location() -> String {
    match std::env::var_os("ARDUCOPTER_SITL") {
        Some(p) => format!("$ARDUCOPTER_SITL={}", PathBuf::from(p).display()),
        None => Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../shared/ardupilot-sitl/arducopter")
            .display()
            .to_string(),
    }
}

/// How to start it.
#[derive(Debug, Clone)]
pub struct SitlOptions {
    pub binary: PathBuf,
    /// `-I`: ports 5760 + 10·instance etc. Parallel runs need distinct instances.
    pub instance: u16,
    /// `--speedup`: simulation time runs this many times faster than wall time.
    pub speedup: f64,
    /// `--home LAT,LON,ALT,HDG`.
    pub home: String,
}

impl SitlOptions {
    pub fn new(binary: PathBuf, instance: u16, speedup: f64) -> Self {
        Self {
            binary,
            instance,
            speedup,
            home: "32.8,35.0,10,0".into(),
        }
    }
}

/// A running SITL, killed (by its PID) and its folder removed on drop.
pub struct Sitl {
    child: Child,
    pub dir: PathBuf,
    pub instance: u16,
    pub speedup: f64,
    keep_dir: bool,
}

impl Sitl {
    /// `arducopter -w --model + --speedup N --defaults copter.parm -I<instance> --home …` in a
    /// fresh folder under the system's temporary folder; output to `sitl.log` there.
    pub fn start(o: &SitlOptions) -> Result<Self> {
        let defaults = o.binary.with_file_name("copter.parm");
        if !defaults.is_file() {
            bail!(
                "{}: not found (copter.parm beside the SITL binary)",
                defaults.display()
            );
        }
        let dir = std::env::temp_dir().join(format!(
            "mqnav-copter-{}-I{}",
            std::process::id(),
            o.instance
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let log = std::fs::File::create(dir.join("sitl.log"))?;
        let err = log.try_clone()?;
        let child = Command::new(&o.binary)
            .current_dir(&dir)
            .args(["-w", "--model", "+", "--speedup"])
            .arg(o.speedup.to_string())
            .arg("--defaults")
            .arg(&defaults)
            .arg(format!("-I{}", o.instance))
            .arg("--home")
            .arg(&o.home)
            .stdin(Stdio::null())
            .stdout(log)
            .stderr(err)
            .spawn()
            .with_context(|| format!("starting {}", o.binary.display()))?;
        Ok(Self {
            child,
            dir,
            instance: o.instance,
            speedup: o.speedup,
            keep_dir: std::env::var_os("MQNAV_KEEP_SITL").is_some(),
        })
    }

    /// SERIAL0's TCP port (a ground station's).
    pub fn serial0_port(&self) -> u16 {
        5760 + 10 * self.instance
    }

    /// SERIAL1's TCP port (the companion's).
    pub fn serial1_port(&self) -> u16 {
        5762 + 10 * self.instance
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Connect to a port of it, retrying while it starts (it binds SERIAL0 at once, the other
    /// ports only once SERIAL0 has its client).
    pub fn wait_port(&mut self, port: u16, timeout: Duration) -> Result<()> {
        let end = Instant::now() + timeout;
        loop {
            if let Ok(Some(st)) = self.child.try_wait() {
                bail!("arducopter exited ({st}); its log:\n{}", self.log_tail());
            }
            // A listening port is enough: connecting here would take the one client it accepts.
            if listening(port) {
                return Ok(());
            }
            if Instant::now() > end {
                bail!("arducopter: nothing listens on TCP port {port} after {timeout:?}");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    pub fn log_tail(&self) -> String {
        crate::daemon::tail(&self.dir.join("sitl.log"))
    }

    /// SIGTERM, SIGKILL after 2 s, by PID.
    pub fn stop(&mut self) {
        crate::daemon::terminate(&mut self.child, Duration::from_secs(2));
    }
}

impl Drop for Sitl {
    fn drop(&mut self) {
        self.stop();
        if !self.keep_dir {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// Whether a TCP port on loopback is in LISTEN state (/proc/net/tcp, state 0A).
fn listening(port: u16) -> bool {
    let want = format!(":{port:04X}");
    ["/proc/net/tcp", "/proc/net/tcp6"].iter().any(|f| {
        std::fs::read_to_string(f).is_ok_and(|s| {
            s.lines().skip(1).any(|l| {
                let mut w = l.split_whitespace();
                let local = w.nth(1).unwrap_or("");
                let state = w.nth(1).unwrap_or("");
                local.ends_with(&want) && state == "0A"
            })
        })
    })
}
