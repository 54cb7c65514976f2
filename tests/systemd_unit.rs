//! The systemd unit `systemd/mqnavd.service` (issues 4 and 6): it is a notify service with a
//! watchdog that restarts on failure, it can reach the autopilot's serial ports, and
//! `systemd-analyze security` rates its exposure 2.0 or lower.
//!
//! Reads files and runs `systemd-analyze` only; builds nothing. Where `systemd-analyze` is not
//! installed (or is older than systemd 250, without `--offline`), the score test says so and passes;
//! everywhere else it fails on a worse score.

use std::path::{Path, PathBuf};
use std::process::Command;

/// The highest overall exposure level accepted (issue 6).
const MAX_EXPOSURE: f64 = 2.0;

fn unit_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("systemd/mqnavd.service")
}

/// The `Key=value` assignments of one section, in order, comments and blank lines dropped.
fn section(text: &str, name: &str) -> Vec<(String, String)> {
    let mut inside = false;
    let mut out = Vec::new();
    for line in text.lines() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') || line.starts_with(';') {
            continue;
        }
        if line.starts_with('[') {
            inside = line == format!("[{name}]");
            continue;
        }
        if inside {
            if let Some((k, v)) = line.split_once('=') {
                out.push((k.trim().to_string(), v.trim().to_string()));
            }
        }
    }
    out
}

/// The last assignment of `key` (the one systemd uses for single-valued settings).
fn last<'a>(entries: &'a [(String, String)], key: &str) -> Option<&'a str> {
    entries
        .iter()
        .rev()
        .find(|(k, _)| k == key)
        .map(|(_, v)| v.as_str())
}

fn all<'a>(entries: &'a [(String, String)], key: &str) -> Vec<&'a str> {
    entries
        .iter()
        .filter(|(k, _)| k == key)
        .map(|(_, v)| v.as_str())
        .collect()
}

fn service() -> Vec<(String, String)> {
    let path = unit_path();
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    section(&text, "Service")
}

/// The score in `systemd-analyze security`'s summary line, e.g.
/// `→ Overall exposure level for mqnavd.service: 1.1 OK 🙂`, or in the C locale
/// `-> Overall exposure level for mqnavd.service: 1.1 OK :-)`.
fn overall_exposure(output: &str) -> Option<f64> {
    const MARKER: &str = "Overall exposure level for ";
    let line = output.lines().find(|l| l.contains(MARKER))?;
    let (_, after) = line.split_once(MARKER)?;
    // Unit names contain no spaces, so the first ": " ends the name.
    let (_, rest) = after.split_once(": ")?;
    rest.split_whitespace().next()?.parse().ok()
}

#[test]
fn parses_the_summary_line() {
    let out = "✓ UMask=  Files created by service are accessible only by service's own user\n\n\
               → Overall exposure level for mqnavd.service: 1.1 OK 🙂\n";
    assert_eq!(overall_exposure(out), Some(1.1));
    assert_eq!(
        overall_exposure("-> Overall exposure level for mqnavd.service: 1.1 OK :-)"),
        Some(1.1)
    );
    assert_eq!(
        overall_exposure("→ Overall exposure level for x.service: 9.6 UNSAFE 😨"),
        Some(9.6)
    );
    assert_eq!(overall_exposure("no summary here"), None);
}

#[test]
fn notify_service_with_watchdog_and_restart() {
    let s = service();
    assert_eq!(
        last(&s, "Type"),
        Some("notify"),
        "Type=notify (sd_notify READY=1)"
    );
    let watchdog = last(&s, "WatchdogSec").expect("WatchdogSec= is set");
    assert!(
        !watchdog.is_empty() && watchdog != "0" && watchdog != "infinity",
        "WatchdogSec={watchdog} disables the watchdog"
    );
    assert_eq!(last(&s, "Restart"), Some("on-failure"));
    assert!(
        last(&s, "RestartSec").is_some(),
        "RestartSec= is set explicitly"
    );
    assert_eq!(
        last(&s, "ExecStart"),
        Some("/usr/bin/mqnavd --config /etc/mqnav/mqnavd.yaml --tlog-dir /var/lib/mqnav")
    );
    assert_eq!(
        last(&s, "StateDirectory"),
        Some("mqnav"),
        "tlogs in /var/lib/mqnav"
    );
    assert_eq!(last(&s, "ConfigurationDirectory"), Some("mqnav"));
    assert_eq!(last(&s, "DynamicUser"), Some("yes"));
}

/// PrivateDevices=yes would score better and silently hide every serial port: the unit must keep
/// the device allow list and the dialout group instead.
#[test]
fn serial_ports_stay_reachable() {
    let s = service();
    assert_ne!(
        last(&s, "PrivateDevices"),
        Some("yes"),
        "PrivateDevices=yes hides the serial ports"
    );
    assert_eq!(last(&s, "DevicePolicy"), Some("closed"));
    let allowed = all(&s, "DeviceAllow");
    for port in [
        "/dev/ttyAMA0",
        "/dev/ttyTHS1",
        "/dev/ttyACM0",
        "/dev/ttyUSB0",
    ] {
        assert!(
            allowed.contains(&format!("{port} rw").as_str()),
            "DeviceAllow={port} rw missing (have {allowed:?})"
        );
    }
    assert!(
        all(&s, "SupplementaryGroups")
            .iter()
            .any(|v| v.split_whitespace().any(|g| g == "dialout")),
        "SupplementaryGroups=dialout missing"
    );
    let families = last(&s, "RestrictAddressFamilies").unwrap_or_default();
    assert!(
        families.split_whitespace().any(|f| f == "AF_UNIX"),
        "AF_UNIX is needed for sd_notify (RestrictAddressFamilies={families})"
    );
}

#[test]
fn security_exposure_at_most_two() {
    let path = unit_path();
    let output = match Command::new("systemd-analyze")
        .args(["security", "--offline=yes", "--no-pager"])
        .arg(&path)
        .env("LC_ALL", "C")
        .env("SYSTEMD_COLORS", "0")
        .output()
    {
        Ok(o) => o,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            eprintln!(
                "skipped: systemd-analyze is not installed, the security score is not measured"
            );
            return;
        }
        Err(e) => panic!("cannot run systemd-analyze: {e}"),
    };
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    if !output.status.success() && stderr.contains("--offline") {
        eprintln!(
            "skipped: this systemd-analyze has no --offline (systemd < 250), the score is not measured: {}",
            stderr.trim()
        );
        return;
    }
    let score = overall_exposure(&stdout).unwrap_or_else(|| {
        panic!(
            "no \"Overall exposure level\" line from systemd-analyze security \
             (exit {:?})\nstdout:\n{stdout}\nstderr:\n{stderr}",
            output.status.code()
        )
    });
    let exposed: Vec<&str> = stdout
        .lines()
        .filter(|l| l.starts_with("✗ ") || l.starts_with("- "))
        .collect();
    println!("systemd-analyze security --offline=yes systemd/mqnavd.service: {score}");
    assert!(
        score <= MAX_EXPOSURE,
        "exposure {score} > {MAX_EXPOSURE}; exposed settings:\n{}",
        exposed.join("\n")
    );
}
