//! The scripted flight: parameters (verified), a reboot where they need one, GUIDED, arm, take
//! off to 10 m, a 50-m box at 4.5 m/s as a moving SET_POSITION_TARGET_LOCAL_NED set-point
//! (position and velocity feed-forward, 10 Hz of autopilot time), an optional GPS cut
//! (`SIM_GPS1_ENABLE = 0`) and its restore, with mqnavd beside it on the companion's port.

use super::link::Link;
use super::process::{Sitl, SitlOptions};
use super::record::{mode, Record};
use super::tlog::{self, DaemonLog};
use crate::daemon::{self, Daemon};
use anyhow::{bail, Context, Result};
use mavlink::dialects::ardupilotmega::MavCmd;
use mqnav::mavlink::config::{load_daemon, DaemonConfig};
use mqnav::nav::navigator::NetworkUse;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Where the autopilot is.
#[derive(Debug, Clone)]
pub enum Autopilot {
    /// Start SITL.
    Sitl(SitlOptions),
    /// An autopilot already running: our link (a ground station's) and mqnavd's connection
    /// string to it.
    Running {
        connection: String,
        companion: String,
    },
}

/// mqnavd beside the autopilot.
#[derive(Debug, Clone)]
pub struct Companion {
    pub binary: PathBuf,
    /// The configuration it starts from (default: the shipped `config/ardupilot.yaml`, so that
    /// the flights measure what a user installs); the flight sets the link, the model, the key,
    /// the source switching and the health interval over it.
    pub config: PathBuf,
    /// The network in outages: as `config` says (the shipped config: its model, in outages,
    /// behind its gates), off, or another model.
    pub network: Network,
    pub ekf_source_switching: bool,
    /// `link.signing_key_file` for mqnavd.
    pub signing_key_file: Option<PathBuf>,
    /// A rotor-drag k fitted for this airframe: `estimator.constraints.drag.k_per_s`, with the
    /// 1-σ for a fitted k (1 m/s²), as the shipped configuration's comments tell a user.
    pub fitted_drag_k: Option<f64>,
    /// With it, the quadratic term of a drag that is not linear (f = −(k + k₂|v|)·v):
    /// `estimator.constraints.drag.quadratic_per_m`.
    pub fitted_drag_k2: Option<f64>,
}

impl Companion {
    pub fn new(binary: PathBuf) -> Self {
        Self {
            binary,
            config: shipped_config(),
            network: Network::AsConfigured,
            ekf_source_switching: true,
            signing_key_file: None,
            fitted_drag_k: None,
            fitted_drag_k2: None,
        }
    }
}

/// The network mqnavd flies with.
#[derive(Debug, Clone, PartialEq)]
pub enum Network {
    /// `model.path` and `navigator` as the configuration has them (what a user installs).
    AsConfigured,
    /// None: inertial dead reckoning, the barometer and the constraints only.
    Off,
    /// This model, used in outages (`network_use: outages` where the configuration has "off").
    Model(PathBuf),
}

/// The shipped ArduPilot configuration in this checkout.
pub fn shipped_config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/ardupilot.yaml")
}

/// The flight.
#[derive(Debug, Clone)]
pub struct Plan {
    /// EKF3 source set 1 = ExternalNav (VISO_TYPE 1) instead of GPS.
    pub external_nav_primary: bool,
    /// Laps flown before the cut (or in all, without one).
    pub laps_before: f64,
    /// GPS cut, s (None: no cut). Without `fly`: on the ground, disarmed, once ready.
    pub gps_cut_s: Option<f64>,
    /// Flown (or, without `fly`, waited on the ground) after the restore, s.
    pub after_s: f64,
    /// The shape flown, its side (a line's length) and speed.
    pub shape: Shape,
    pub side_m: f32,
    pub speed_m_s: f32,
    pub altitude_m: f32,
    /// Reboot the autopilot once on the ground after mqnavd's first pose (it refuses to
    /// reboot armed), and wait for mqnavd's poses again before flying.
    pub reboot_on_ground: bool,
    /// Arm, take off and fly (false: stop once ready, after the reboot on the ground if any).
    pub fly: bool,
    /// More ArduPilot parameters, set (and verified) before the reboot.
    pub params: Vec<(String, f32)>,
    /// Give the autopilot this MAVLink 2 signing key (SETUP_SIGNING) before the reboot, and
    /// sign our own link with it from then on.
    pub signing_key: Option<[u8; 32]>,
}

impl Default for Plan {
    fn default() -> Self {
        Self {
            external_nav_primary: false,
            laps_before: 1.0,
            gps_cut_s: Some(60.0),
            after_s: 20.0,
            shape: Shape::Box,
            side_m: 50.0,
            speed_m_s: 4.5,
            altitude_m: 10.0,
            reboot_on_ground: false,
            fly: true,
            params: Vec::new(),
            signing_key: None,
        }
    }
}

/// The flight's shape, flown in laps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Shape {
    /// A square: north, east, south, west.
    Box,
    /// Out and back: north, then south (a 180° turn at each end).
    Line,
}

/// What the flight gave: the autopilot's record, mqnavd's tlog read back, and the times of
/// the script's events (flight clock, s).
pub struct Flown {
    pub record: Record,
    pub daemon: Option<DaemonLog>,
    pub daemon_log: Option<PathBuf>,
    /// The reboot on the ground (flight clock when its boot was first heard).
    pub reboot_t: Option<f64>,
    pub takeoff_t: f64,
    pub box_start_t: f64,
    pub cut_t: Option<f64>,
    pub restore_t: Option<f64>,
    pub end_t: f64,
    pub speedup: f64,
}

/// ArduPilot parameters for mqnavd on SERIAL1 (ours on SERIAL0).
fn companion_params(plan: &Plan) -> Vec<(&'static str, f32)> {
    let mut p = vec![
        ("SERIAL1_PROTOCOL", 2.0),
        ("VISO_TYPE", 1.0),
        ("EK3_SRC2_POSXY", 6.0),
        ("EK3_SRC2_VELXY", 0.0),
        ("EK3_SRC2_POSZ", 1.0),
        ("EK3_SRC2_YAW", 1.0),
        ("EK3_SRC_OPTIONS", 0.0),
    ];
    if plan.external_nav_primary {
        p.extend([
            ("EK3_SRC1_POSXY", 6.0),
            ("EK3_SRC1_VELXY", 0.0),
            ("EK3_SRC1_POSZ", 1.0),
            ("EK3_SRC1_YAW", 1.0),
        ]);
    } else {
        p.extend([
            ("EK3_SRC1_POSXY", 3.0),
            ("EK3_SRC1_VELXY", 3.0),
            ("EK3_SRC1_POSZ", 1.0),
            ("EK3_SRC1_YAW", 1.0),
        ]);
    }
    p
}

/// Streams on our own link: truth and ArduPilot's estimate at 50 Hz, the rest slower.
fn request_streams(link: &mut Link) -> Result<()> {
    for (id, hz) in [
        (164u32, 50.0), // SIMSTATE
        (33, 50.0),     // GLOBAL_POSITION_INT
        (30, 50.0),     // ATTITUDE
        (32, 10.0),     // LOCAL_POSITION_NED
        (24, 5.0),      // GPS_RAW_INT
        (193, 5.0),     // EKF_STATUS_REPORT
    ] {
        link.stream(id, hz)?;
    }
    // GPS_GLOBAL_ORIGIN once it exists; asked again before the flight.
    let _ = link.command(
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [49.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    Ok(())
}

/// Fly `plan` with `companion` (None: ArduPilot alone), writing logs to `out`.
pub fn fly(
    autopilot: &Autopilot,
    companion: Option<&Companion>,
    plan: &Plan,
    out: &Path,
    gcs_key: Option<[u8; 32]>,
) -> Result<Flown> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let (mut sitl, gcs, companion_conn, speedup) = match autopilot {
        Autopilot::Sitl(o) => {
            let mut s = Sitl::start(o)?;
            s.wait_port(s.serial0_port(), Duration::from_secs(20))?;
            let gcs = format!("tcpout:127.0.0.1:{}", s.serial0_port());
            let comp = format!("tcpout:127.0.0.1:{}", s.serial1_port());
            (Some(s), gcs, comp, o.speedup)
        }
        Autopilot::Running {
            connection,
            companion,
        } => (None, connection.clone(), companion.clone(), 1.0),
    };
    let result = (|| {
        let mut link = Link::open(&gcs, gcs_key, 1.0 / speedup)?;
        request_streams(&mut link)?;
        // Parameters, and the reboot VISO_TYPE and the source sets need.
        if companion.is_some() {
            for (name, v) in companion_params(plan) {
                link.set_param(name, v)?;
            }
        }
        for (name, v) in &plan.params {
            link.set_param(name, *v)?;
        }
        if let Some(k) = plan.signing_key {
            link.setup_signing(k)?;
            link.sign_with(k)?;
            // ArduPilot answers nothing to SETUP_SIGNING: a signed command acknowledged
            // shows the key is in place.
            link.stream(30, 50.0)?;
        }
        if companion.is_some() || !plan.params.is_empty() || plan.signing_key.is_some() {
            link.reboot()?;
            request_streams(&mut link)?;
        }
        let mqnavd_base = link.record.flight_time(0.0);
        let mut mqnavd = match companion {
            Some(c) => Some(start_mqnavd(c, &companion_conn, out)?),
            None => None,
        };
        let r = script(&mut link, plan, mqnavd.is_some());
        let (times, script_err) = match r {
            Ok(t) => (t, None),
            Err(e) => (Times::default(), Some(e)),
        };
        let daemon_log = mqnavd.as_ref().map(|d| d.log.clone());
        if let Some(d) = mqnavd.as_mut() {
            d.stop();
        }
        if let Some(e) = script_err {
            let mut e = e;
            if let Some(l) = &daemon_log {
                e = e.context(format!(
                    "mqnavd's log {}:\n{}",
                    l.display(),
                    daemon::tail(l)
                ));
            }
            return Err(e);
        }
        let daemon = match &daemon_log {
            Some(_) => Some(tlog::read(&out.join("mqnavd.tlog"), mqnavd_base)?),
            None => None,
        };
        Ok(Flown {
            record: std::mem::take(&mut link.record),
            daemon,
            daemon_log,
            reboot_t: times.reboot,
            takeoff_t: times.takeoff,
            box_start_t: times.box_start,
            cut_t: times.cut,
            restore_t: times.restore,
            end_t: times.end,
            speedup,
        })
    })();
    match (result, sitl.as_mut()) {
        (Err(e), Some(s)) => Err(e.context(format!("arducopter's log:\n{}", s.log_tail()))),
        (r, _) => r,
    }
}

/// mqnavd's configuration for this flight: `c.config` with the flight's settings over it.
pub fn companion_config(c: &Companion) -> Result<DaemonConfig> {
    let mut cfg = load_daemon(&c.config).with_context(|| format!("{}", c.config.display()))?;
    let abs = |p: &Path| std::fs::canonicalize(p).with_context(|| format!("{}", p.display()));
    match &c.network {
        // `load_daemon` has read a relative model path from the configuration's folder.
        Network::AsConfigured => {}
        Network::Off => {
            cfg.model.path = None;
            cfg.navigator.network_use = NetworkUse::Off;
        }
        Network::Model(m) => {
            cfg.model.path = Some(abs(m)?);
            if cfg.navigator.network_use == NetworkUse::Off {
                cfg.navigator.network_use = NetworkUse::Outages;
            }
        }
    }
    cfg.model.imu_id = None;
    cfg.autopilot.ekf_source_switching = c.ekf_source_switching;
    cfg.link.signing_key_file = c.signing_key_file.as_deref().map(abs).transpose()?;
    // The tlog is named on the command line; the health line every 5 s of wall time.
    cfg.recording.tlog_dir = None;
    cfg.health.interval_s = 5.0;
    if let Some(k) = c.fitted_drag_k {
        let d = &mut cfg.estimator.constraints.drag;
        d.k_per_s = k;
        d.quadratic_per_m = c.fitted_drag_k2.unwrap_or(0.0);
        d.sigma_m_s2 = 1.0;
    }
    Ok(cfg)
}

fn start_mqnavd(c: &Companion, connection: &str, out: &Path) -> Result<Daemon> {
    let cfg = companion_config(c)?;
    let file = out.join("mqnavd.yaml");
    // JSON is YAML: every key written out, so the file shows what mqnavd ran with.
    let text = format!(
        "# Written by mqnav-sitl copter from {} and the flight's settings.\n{}\n",
        c.config.display(),
        serde_json::to_string_pretty(&cfg)?
    );
    std::fs::write(&file, text).with_context(|| format!("writing {}", file.display()))?;
    let back = load_daemon(&file).with_context(|| format!("{}", file.display()))?;
    if back != cfg {
        bail!(
            "{} does not read back as written: {back:?} != {cfg:?}",
            file.display()
        );
    }
    Daemon::start_on(
        &c.binary,
        &file,
        connection,
        Some(&out.join("mqnavd.tlog")),
        &out.join("mqnavd.log"),
    )
}

#[derive(Default)]
struct Times {
    reboot: Option<f64>,
    takeoff: f64,
    box_start: f64,
    cut: Option<f64>,
    restore: Option<f64>,
    end: f64,
}

/// GUIDED, arm (retried until the pre-arm checks pass), take off, the box, the cut.
fn script(link: &mut Link, plan: &Plan, with_companion: bool) -> Result<Times> {
    let mut t = Times::default();
    // Ready: a 3-D fix (or, ExternalNav primary, EKF3 on it) and the EKF origin.
    if plan.external_nav_primary {
        link.wait_sim(90.0, "\"using external nav data\"", |r| {
            r.said("using external nav data")
        })?;
    } else {
        link.wait_sim(90.0, "a 3-D GPS fix", |r| r.gps_fix_type >= 3)?;
    }
    if with_companion {
        // mqnavd's poses reach us through ArduPilot's routing; the first one means it runs.
        link.wait_sim(60.0, "mqnavd's first pose", |r| !r.poses.is_empty())?;
        if plan.reboot_on_ground {
            link.reboot()?;
            request_streams(link)?;
            t.reboot = Some(link.record.now());
            let n = link.record.poses.len();
            link.wait_sim(30.0, "mqnavd's poses after the reboot", |r| {
                r.poses.len() > n
            })?;
            if !plan.external_nav_primary {
                link.wait_sim(90.0, "a 3-D GPS fix", |r| r.gps_fix_type >= 3)?;
            }
        }
    }
    if !plan.fly {
        if let Some(cut) = plan.gps_cut_s {
            // On the pad, disarmed: ArduCopter says ON_GROUND (EXTENDED_SYS_STATE).
            link.set_param("SIM_GPS1_ENABLE", 0.0)?;
            t.cut = Some(link.record.now());
            link.sleep_sim(cut)?;
            link.set_param("SIM_GPS1_ENABLE", 1.0)?;
            t.restore = Some(link.record.now());
            link.sleep_sim(plan.after_s)?;
        } else {
            // Long enough to see the poses keep coming (a link dropped again would stop them),
            // also after a reboot: its GPS needs about 10 s for a fix.
            link.sleep_sim(20.0)?;
        }
        t.end = link.record.now();
        return Ok(t);
    }
    link.command_ok(
        MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, mode::GUIDED as f32, 0.0, 0.0, 0.0, 0.0, 0.0],
    )?;
    let mut armed = false;
    for _ in 0..60 {
        if link.command(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )? == mavlink::dialects::ardupilotmega::MavResult::MAV_RESULT_ACCEPTED
        {
            armed = true;
            break;
        }
        link.sleep_sim(2.0)?;
    }
    if !armed {
        bail!(
            "not armed after 120 s of pre-arm checks; the autopilot said: {:?}",
            last_texts(&link.record, 5)
        );
    }
    let _ = link.command(
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [49.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    link.command_ok(
        MavCmd::MAV_CMD_NAV_TAKEOFF,
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, plan.altitude_m],
    )?;
    t.takeoff = link.record.now();
    let alt = plan.altitude_m as f64 - 0.5;
    link.wait_sim(40.0, "the take-off altitude", |r| {
        r.ap.last().is_some_and(|a| a.rel_alt_m >= alt)
    })?;
    let start = link
        .record
        .local_ned
        .context("no LOCAL_POSITION_NED from the autopilot")?;
    t.box_start = link.record.now();
    let lap_s = plan.lap_m() / plan.speed_m_s as f64;
    let before = plan.laps_before * lap_s;
    let (cut, after) = (plan.gps_cut_s.unwrap_or(0.0), plan.after_s);
    let total = before + cut + after;
    let z = -plan.altitude_m;
    loop {
        let s = link.record.now() - t.box_start;
        if s >= total {
            break;
        }
        if plan.gps_cut_s.is_some() && t.cut.is_none() && s >= before {
            link.set_param("SIM_GPS1_ENABLE", 0.0)?;
            t.cut = Some(link.record.now());
        }
        if t.cut.is_some() && t.restore.is_none() && s >= before + cut {
            link.set_param("SIM_GPS1_ENABLE", 1.0)?;
            t.restore = Some(link.record.now());
        }
        let (p, v) = box_point(plan, s);
        link.goto([start[0] + p[0], start[1] + p[1], z], [v[0], v[1], 0.0])?;
        link.sleep_sim(0.1)?;
    }
    t.end = link.record.now();
    Ok(t)
}

impl Plan {
    /// The length of one lap, m.
    pub fn lap_m(&self) -> f64 {
        let legs = match self.shape {
            Shape::Box => 4.0,
            Shape::Line => 2.0,
        };
        legs * self.side_m as f64
    }
}

/// The set-point `s` seconds into the shape: position from the start corner and velocity, NED.
/// A box: north `side`, east `side`, south, west; a line: north `side`, south; at `speed`.
pub fn box_point(plan: &Plan, s: f64) -> ([f32; 2], [f32; 2]) {
    let side = plan.side_m as f64;
    let d = (s * plan.speed_m_s as f64).rem_euclid(plan.lap_m());
    let leg = (d / side).floor() as usize;
    let x = (d - leg as f64 * side) as f32;
    let (sd, v) = (plan.side_m, plan.speed_m_s);
    match (plan.shape, leg) {
        (_, 0) => ([x, 0.0], [v, 0.0]),
        (Shape::Line, _) => ([sd - x, 0.0], [-v, 0.0]),
        (Shape::Box, 1) => ([sd, x], [0.0, v]),
        (Shape::Box, 2) => ([sd - x, sd], [-v, 0.0]),
        (Shape::Box, _) => ([0.0, sd - x], [0.0, -v]),
    }
}

fn last_texts(r: &Record, n: usize) -> Vec<String> {
    let k = r.statustexts.len().saturating_sub(n);
    r.statustexts[k..].iter().map(|s| s.2.clone()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_box_is_a_closed_square_flown_at_the_speed() {
        let p = Plan::default();
        let close = |a: [f32; 2], b: [f32; 2]| (a[0] - b[0]).hypot(a[1] - b[1]) < 1e-3;
        let lap = 4.0 * 50.0 / 4.5;
        // The corners, in order (north, east, south, west), and back to the start after a lap.
        for (k, c) in [[50.0, 0.0], [50.0, 50.0], [0.0, 50.0], [0.0, 0.0]]
            .iter()
            .enumerate()
        {
            let (pt, _) = box_point(&p, (k + 1) as f64 * 50.0 / 4.5 - 1e-7);
            assert!(close(pt, *c), "corner {k}: {pt:?}");
        }
        assert!(close(box_point(&p, lap + 1.0).0, box_point(&p, 1.0).0));
        // Every set-point lies on the square, and moves by its velocity (4.5 m/s) along it.
        for i in 0..400 {
            let s = i as f64 * 0.137;
            let ((a, v), (b, _)) = (box_point(&p, s), box_point(&p, s + 0.01));
            let on_edge = a.iter().any(|x| x.abs() < 1e-3 || (x - 50.0).abs() < 1e-3);
            assert!(
                on_edge && a.iter().all(|x| (-1e-3..=50.001).contains(x)),
                "{a:?}"
            );
            assert!((v[0].hypot(v[1]) - 4.5).abs() < 1e-5);
            if (box_point(&p, s).1) == (box_point(&p, s + 0.01).1) {
                let moved = [(b[0] - a[0]) / 0.01, (b[1] - a[1]) / 0.01];
                assert!((moved[0] - v[0]).abs() < 1e-2 && (moved[1] - v[1]).abs() < 1e-2);
            }
        }
    }

    #[test]
    fn the_line_goes_out_and_back_along_north_at_the_speed() {
        let p = Plan {
            shape: Shape::Line,
            side_m: 80.0,
            speed_m_s: 4.0,
            ..Plan::default()
        };
        // Out in 20 s, back in 20 s: the far end at 20 s, the start again at 40 s.
        assert_eq!(p.lap_m(), 160.0);
        let (end, _) = box_point(&p, 20.0 - 1e-7);
        assert!((end[0] - 80.0).abs() < 1e-3 && end[1] == 0.0, "{end:?}");
        let (back, _) = box_point(&p, 40.0 - 1e-7);
        assert!(back[0].abs() < 1e-3, "{back:?}");
        for i in 0..300 {
            let s = i as f64 * 0.137;
            let ((a, v), (b, w)) = (box_point(&p, s), box_point(&p, s + 0.01));
            assert!((-1e-3..=80.001).contains(&a[0]) && a[1] == 0.0, "{a:?}");
            assert!(v[1] == 0.0 && (v[0].abs() - 4.0).abs() < 1e-6);
            // North on the way out (the first 20 s of each lap), south on the way back.
            assert_eq!(v[0] > 0.0, s.rem_euclid(40.0) < 20.0, "{s}");
            if v == w {
                assert!(((b[0] - a[0]) / 0.01 - v[0]).abs() < 1e-2);
            }
        }
    }
}
