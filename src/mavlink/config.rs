//! The daemon's configuration (`mqnavd --config`): one YAML document, every key optional, each
//! section validated beside its definition ([`Validate`]); the signing key file.

use super::decode::InputConfig;
use super::pose::OutputConfig;
use crate::config::{ConfigError, Problems, Validate};
use crate::mqn::window::RATE_HZ;
use crate::nav::config::EstimatorConfig;
use crate::nav::navigator::NavigatorConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The daemon's configuration (`mqnavd --config`): one YAML document, every key optional.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct DaemonConfig {
    pub link: LinkSettings,
    pub autopilot: AutopilotSettings,
    pub input: InputConfig,
    pub estimator: EstimatorConfig,
    pub navigator: NavigatorConfig,
    pub model: ModelSettings,
    pub output: OutputConfig,
    pub recording: RecordingSettings,
    pub health: HealthSettings,
}

/// The MAVLink link to the autopilot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkSettings {
    /// Connection string as the MAVLink tools spell it: `udpin:127.0.0.1:14550`,
    /// `udpout:192.168.1.10:14550`, `tcpin:0.0.0.0:5760`, `tcpout:127.0.0.1:5760`,
    /// `serial:/dev/ttyAMA0:921600`.
    pub connection: String,
    /// Accept MAVLink 1 frames from the autopilot (we always send MAVLink 2).
    pub accept_mavlink1: bool,
    /// MAVLink 2 signing key: a file holding 64 hex digits (the 32-byte key) or a passphrase
    /// (hashed with SHA-256, as MAVProxy's `signing setup` does). The key is never logged.
    pub signing_key_file: Option<PathBuf>,
    /// With a key: refuse (and count) unsigned frames. Without a key this has no effect.
    pub require_signed: bool,
    /// MAVLink 2 signing link id of this link.
    pub signing_link_id: u8,
    /// Nothing heard from the autopilot for this long: the link is reported lost (and a
    /// TCP or serial link is re-opened), s.
    pub silence_timeout_s: f64,
    /// Wait between attempts to (re-)open the link, s.
    pub reconnect_delay_s: f64,
}

impl Default for LinkSettings {
    fn default() -> Self {
        Self {
            connection: "udpin:127.0.0.1:14550".into(),
            accept_mavlink1: false,
            signing_key_file: None,
            require_signed: true,
            signing_link_id: 0,
            silence_timeout_s: 3.0,
            reconnect_delay_s: 1.0,
        }
    }
}

impl LinkSettings {
    /// Whether a silent autopilot means a dead link to re-open: a TCP or serial link can break
    /// under us; a UDP socket cannot (it just waits for datagrams).
    pub fn reopens_on_silence(&self) -> bool {
        !self.connection.starts_with("udp")
    }
}

/// What the mavlink crate's parser lets through but can never open: a network address without a
/// port or with one outside 1..=65535, a serial port without a baud rate (`udpin:127.0.0.1`,
/// `tcpout:host:99999`, `serial:/dev/ttyS0`).
fn connection_problem(connection: &str) -> Option<String> {
    let (scheme, rest) = connection.split_once(':')?;
    match scheme {
        "udpin" | "udpout" | "udpbcast" | "udp" | "tcpin" | "tcpout" | "tcp" => {
            let Some((host, port)) = rest.rsplit_once(':') else {
                return Some("no port (expected HOST:PORT)".into());
            };
            if host.is_empty() {
                return Some("no host (expected HOST:PORT)".into());
            }
            match port.parse::<u16>() {
                Ok(p) if p > 0 => None,
                _ => Some(format!("port {port:?} is not in 1..=65535")),
            }
        }
        "serial" => {
            let baud = rest.rsplit_once(':').map(|(_, b)| b);
            match baud.and_then(|b| b.parse::<u32>().ok()) {
                Some(b) if b > 0 => None,
                _ => Some("no baud rate (expected serial:DEVICE:BAUD)".into()),
            }
        }
        _ => None,
    }
}

impl Validate for LinkSettings {
    fn check(&self, p: &mut Problems) {
        const EXPECTED: &str =
            "expected udpin:HOST:PORT, udpout:, tcpin:, tcpout: or serial:DEVICE:BAUD";
        let why = match mavlink::ConnectionAddress::parse_address(&self.connection) {
            Err(e) => Some(e.to_string()),
            Ok(_) => connection_problem(&self.connection),
        };
        if let Some(why) = why {
            p.check("connection", false, || {
                format!("{:?}: {why} ({EXPECTED})", self.connection)
            });
        }
        p.positive("silence_timeout_s", self.silence_timeout_s);
        p.positive("reconnect_delay_s", self.reconnect_delay_s);
    }
}

/// What the daemon asks of the autopilot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AutopilotSettings {
    /// Ask for the streams below with MAV_CMD_SET_MESSAGE_INTERVAL (repeated while a stream
    /// runs below half its rate), and for the EKF origin with MAV_CMD_REQUEST_MESSAGE.
    pub request_streams: bool,
    /// Rate asked for the IMU message, Hz (it is resampled to `input.imu_rate_hz` anyway).
    pub imu_rate_hz: f64,
    pub gnss_rate_hz: f64,
    pub attitude_rate_hz: f64,
    /// Rate asked for the barometer message (`input.baro_source`; PX4's comes with HIGHRES_IMU).
    pub baro_rate_hz: f64,
    /// Rate asked for EXTENDED_SYS_STATE (its `landed_state` tells a multirotor's zero-velocity
    /// detector that it is on the ground), Hz: a take-off shows within 1/rate (2 bytes a message).
    pub landed_state_rate_hz: f64,
    /// Seconds between stream and origin requests while they are unanswered.
    pub request_interval_s: f64,
    /// ArduPilot: switch the EKF source set with MAV_CMD_SET_EKF_SOURCE_SET, to
    /// `external_nav_source_set` on entering dead reckoning and to `gnss_source_set` on recovery.
    pub ekf_source_switching: bool,
    pub gnss_source_set: u8,
    pub external_nav_source_set: u8,
    /// Tell the pilot's ground station of mode changes with STATUSTEXT.
    pub statustext: bool,
    /// When the autopilot has not reported an EKF origin this long after the first good fix, set
    /// it to that fix with SET_GPS_GLOBAL_ORIGIN, s (0: never; wait for the autopilot's).
    pub set_origin_after_s: f64,
    /// No pose goes out until this long (autopilot IMU time) after the autopilot reported its EKF
    /// origin (GPS_GLOBAL_ORIGIN), at the start and after a reboot: ArduPilot's second EKF core
    /// sets its origin later, and a pose before that put it thousands of km away (issue 13).
    pub origin_hold_s: f64,
    /// After a reboot, tell the autopilot at once the EKF origin it had before
    /// (SET_GPS_GLOBAL_ORIGIN), rather than wait for its GPS checks to set one (ArduCopter SITL:
    /// 15–20 s); poses resume when it echoes that origin, after `own_origin_hold_s` (issue 13).
    /// It is told again every 0.2 s until it echoes it: EKF3 takes an origin only once its cores
    /// run, and echoes it only once the AHRS has switched to EKF3 (ArduCopter SITL: 2 s and
    /// 2.5 s after "ArduPilot Ready").
    pub reassert_origin_after_reboot: bool,
    /// ArduPilot: the hold in place of `origin_hold_s` when the origin the autopilot reports is
    /// the one we told it (SET_GPS_GLOBAL_ORIGIN), s: EKF3 sets a told origin in every core in the same call
    /// (`NavEKF3::setOriginLLH`; SITL logs "EKF3 IMU0/IMU1 origin set" in the same millisecond),
    /// so the later second core that `origin_hold_s` waits for does not arise.
    pub own_origin_hold_s: f64,
    /// ArduPilot: after a boot of the autopilot, the GNSS source set is selected no sooner than
    /// this long after the boot's first 3-D fix, s. EKF3 checks a new boot's GPS for 10 s before
    /// it uses it (`calcGpsGoodToAlign`, and `calcGpsGoodForFlight`'s 10 s of passing
    /// innovations); selected sooner, it has no horizontal aiding and says "GPS Glitch or Compass
    /// error" until then (ArduCopter SITL, issue 13). A GPS that returns after an outage within
    /// a boot is selected at once. At mqnavd's start the boot's first fix is the first it sees
    /// (the autopilot's own may have been earlier: the wait errs long).
    pub gps_checks_after_boot_s: f64,
}

impl Default for AutopilotSettings {
    fn default() -> Self {
        Self {
            request_streams: true,
            imu_rate_hz: 120.0,
            gnss_rate_hz: 5.0,
            attitude_rate_hz: 10.0,
            baro_rate_hz: 10.0,
            landed_state_rate_hz: 5.0,
            request_interval_s: 5.0,
            ekf_source_switching: false,
            gnss_source_set: 1,
            external_nav_source_set: 2,
            statustext: true,
            set_origin_after_s: 0.0,
            origin_hold_s: 1.0,
            reassert_origin_after_reboot: false,
            own_origin_hold_s: 0.2,
            gps_checks_after_boot_s: 12.0,
        }
    }
}

impl Validate for AutopilotSettings {
    fn check(&self, p: &mut Problems) {
        // Bounds a link can have (found by fuzzing: at 10⁻³²⁰ Hz the stream interval asked for
        // is infinite).
        for (k, v) in [
            ("imu_rate_hz", self.imu_rate_hz),
            ("gnss_rate_hz", self.gnss_rate_hz),
            ("attitude_rate_hz", self.attitude_rate_hz),
            ("baro_rate_hz", self.baro_rate_hz),
            ("landed_state_rate_hz", self.landed_state_rate_hz),
        ] {
            p.positive(k, v);
            p.within(k, v, 1e-3, 1e4);
        }
        p.positive("request_interval_s", self.request_interval_s);
        p.non_negative("set_origin_after_s", self.set_origin_after_s);
        p.non_negative("origin_hold_s", self.origin_hold_s);
        p.within("origin_hold_s", self.origin_hold_s, 0.0, 60.0);
        p.non_negative("own_origin_hold_s", self.own_origin_hold_s);
        p.within("own_origin_hold_s", self.own_origin_hold_s, 0.0, 60.0);
        p.non_negative("gps_checks_after_boot_s", self.gps_checks_after_boot_s);
        p.within(
            "gps_checks_after_boot_s",
            self.gps_checks_after_boot_s,
            0.0,
            600.0,
        );
        for (k, v) in [
            ("gnss_source_set", self.gnss_source_set),
            ("external_nav_source_set", self.external_nav_source_set),
        ] {
            p.check(k, (1..=3).contains(&v), || {
                format!("must be 1, 2 or 3 (got {v})")
            });
        }
    }
}

/// The network used during GNSS outages.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct ModelSettings {
    /// ONNX file (its `.json` metadata beside it); none: inertial dead reckoning only.
    pub path: Option<PathBuf>,
    /// Which of the model's per-IMU normalisers to use (none: the pooled one).
    pub imu_id: Option<u32>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RecordingSettings {
    /// Write every frame exchanged to a tlog in this directory (`mqnavd-<UNIX time>.tlog`).
    pub tlog_dir: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HealthSettings {
    /// Seconds between one-line health summaries in the log (0: none).
    pub interval_s: f64,
}

impl Default for HealthSettings {
    fn default() -> Self {
        Self { interval_s: 10.0 }
    }
}

impl Validate for HealthSettings {
    fn check(&self, p: &mut Problems) {
        p.non_negative("interval_s", self.interval_s);
    }
}

impl Validate for DaemonConfig {
    fn check(&self, p: &mut Problems) {
        p.nested("link", &self.link);
        p.nested("autopilot", &self.autopilot);
        p.nested("input", &self.input);
        p.nested("estimator", &self.estimator);
        p.nested("navigator", &self.navigator);
        p.nested("output", &self.output);
        p.nested("health", &self.health);
        // Across sections.
        p.check(
            "input.imu_rate_hz",
            self.input.imu_rate_hz == RATE_HZ || self.model.path.is_none(),
            || {
                format!(
                    "is {} but the networks take {RATE_HZ} Hz windows",
                    self.input.imu_rate_hz
                )
            },
        );
        p.check(
            "output.rate_hz",
            // Only "greater" is this check's (a NaN rate is refused by its own).
            self.output.rate_hz.partial_cmp(&self.input.imu_rate_hz)
                != Some(std::cmp::Ordering::Greater),
            || {
                format!(
                    "({}) cannot exceed input.imu_rate_hz ({})",
                    self.output.rate_hz, self.input.imu_rate_hz
                )
            },
        );
    }
}

/// Read and validate the daemon's configuration file. Its relative paths (`model.path`,
/// `link.signing_key_file`, `recording.tlog_dir`) are resolved against the file's own folder,
/// not the working directory, so that a file finds what ships beside it from anywhere
/// (`config/ardupilot.yaml` names `../models/quadrotor-compact.onnx`); absolute paths stay.
pub fn load_daemon(path: &Path) -> Result<DaemonConfig, ConfigError> {
    let mut cfg: DaemonConfig = crate::config::load(path)?;
    let dir = path.parent().unwrap_or(Path::new(""));
    for p in [
        &mut cfg.model.path,
        &mut cfg.link.signing_key_file,
        &mut cfg.recording.tlog_dir,
    ]
    .into_iter()
    .flatten()
    {
        if p.is_relative() {
            let joined = dir.join(&*p);
            // Without the `..`s where the file exists: the path the logs show.
            *p = joined.canonicalize().unwrap_or(joined);
        }
    }
    Ok(cfg)
}

/// The 32-byte MAVLink 2 signing key from a file: 64 hex digits, or a passphrase hashed with
/// SHA-256 (MAVProxy's convention). Errors name the file, never the content.
pub fn signing_key(path: &Path) -> Result<[u8; 32], ConfigError> {
    use sha2::Digest;
    let io = |e| ConfigError::Io {
        file: path.display().to_string(),
        source: e,
    };
    let text = std::fs::read_to_string(path).map_err(io)?;
    let text = text.trim();
    if text.is_empty() {
        return Err(ConfigError::invalid(
            path.display().to_string(),
            "the signing key file is empty",
        ));
    }
    let mut key = [0u8; 32];
    if text.len() == 64 && text.bytes().all(|b| b.is_ascii_hexdigit()) {
        for (i, k) in key.iter_mut().enumerate() {
            *k = u8::from_str_radix(&text[2 * i..2 * i + 2], 16).expect("checked hex");
        }
    } else {
        key.copy_from_slice(&sha2::Sha256::digest(text.as_bytes()));
    }
    Ok(key)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::from_yaml_str;

    #[test]
    fn absurd_rates_are_refused() {
        // Regressions (fuzz/regressions/config/): each of these validated, then hung the
        // daemon (IMU resampled at 2·10⁹ Hz) or made it ask for an infinite stream interval.
        for (text, key) in [
            ("input: {imu_rate_hz: 0x7fffffff}", "input.imu_rate_hz"),
            ("input: {max_imu_gap_s: 1e9}", "input.max_imu_gap_s"),
            ("autopilot: {imu_rate_hz: 1e-320}", "autopilot.imu_rate_hz"),
            (
                "autopilot: {gnss_rate_hz: 1e-300}",
                "autopilot.gnss_rate_hz",
            ),
        ] {
            let c: DaemonConfig = from_yaml_str(text, "x").unwrap();
            let e = c.validate().expect_err(text).to_string();
            assert!(e.contains(key), "{text}: {e}");
        }
        DaemonConfig::default().validate().unwrap();
    }

    #[test]
    fn the_documented_defaults_are_the_codes_defaults() {
        // config/default.yaml and config/estimator.yaml spell out every default: a default
        // changed in the code without the files (or the other way round) fails here.
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("config");
        let d: DaemonConfig = crate::config::load(&dir.join("default.yaml")).unwrap();
        assert_eq!(d, DaemonConfig::default());
        let e: EstimatorConfig = crate::config::load(&dir.join("estimator.yaml")).unwrap();
        assert_eq!(e, EstimatorConfig::default());
    }

    #[test]
    fn connection_strings_that_can_never_open_are_refused() {
        // Each of these passed --check-config (and the daemon retried it for ever).
        for bad in [
            "udpin:127.0.0.1",
            "udpout:127.0.0.1:99999",
            "tcpin:0.0.0.0:0",
            "tcpout::5760",
            "serial:/dev/ttyS0",
        ] {
            let c = LinkSettings {
                connection: bad.into(),
                ..LinkSettings::default()
            };
            let e = c.validate().expect_err(bad).to_string();
            assert!(e.contains("connection") && e.contains(bad), "{bad}: {e}");
        }
        for good in [
            "udpin:127.0.0.1:14550",
            "udpout:192.168.1.10:14550",
            "tcpin:0.0.0.0:5760",
            "tcpout:localhost:5760",
            "serial:/dev/ttyAMA0:921600",
        ] {
            let c = LinkSettings {
                connection: good.into(),
                ..LinkSettings::default()
            };
            c.validate().unwrap_or_else(|e| panic!("{good}: {e}"));
        }
    }

    #[test]
    fn shipped_config_files_parse() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("config");
        crate::config::load::<EstimatorConfig>(&dir.join("estimator.yaml"))
            .unwrap_or_else(|e| panic!("estimator.yaml: {e}"));
        for f in ["default.yaml", "ardupilot.yaml", "px4.yaml"] {
            load_daemon(&dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        }
    }

    /// Issue 11 item 6: the autopilot configs use every aid by default. Each is read as the
    /// daemon reads it; its stream requests are the companion's own ([`StreamRequests`] from the
    /// same keys), its model is loaded and checked against the vehicle as at start-up.
    #[test]
    fn the_autopilot_configs_ask_for_and_use_every_aid() {
        use crate::mavlink::decode::BaroSource;
        use crate::mavlink::streams::StreamRequests;
        use crate::nav::aiding::constraints::{ConstraintUse, Vehicle};
        use crate::nav::navigator::NetworkUse;
        use mavlink::dialects::ardupilotmega as ap;
        use mavlink::MessageData;
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("config");
        // The message that carries each autopilot's barometer.
        for (f, baro, baro_message) in [
            (
                "ardupilot.yaml",
                BaroSource::ScaledPressure,
                ap::SCALED_PRESSURE_DATA::ID,
            ),
            ("px4.yaml", BaroSource::HighresImu, ap::HIGHRES_IMU_DATA::ID),
        ] {
            let c = load_daemon(&dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
            c.validate().unwrap_or_else(|e| panic!("{f}: {e}"));
            // The streams asked for at the start: the barometer's and the receiver's (position
            // and velocity: GPS_RAW_INT) among them.
            assert!(c.autopilot.request_streams, "{f}");
            assert_eq!(c.input.baro_source, baro, "{f}");
            let (first, _) =
                StreamRequests::new(c.input.imu_source, c.input.baro_source, &c.autopilot)
                    .requests(0.0, false);
            let asked: Vec<u32> = first
                .iter()
                .filter(|(cmd, _)| *cmd == ap::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL)
                .map(|(_, p)| p[0] as u32)
                .collect();
            for id in [
                baro_message,
                ap::GPS_RAW_INT_DATA::ID,
                ap::ATTITUDE_DATA::ID,
                ap::EXTENDED_SYS_STATE_DATA::ID,
            ] {
                assert!(
                    asked.contains(&id),
                    "{f}: message {id} not asked for: {asked:?}"
                );
            }
            // Fused: the barometer, the receiver's velocity (where it reports its accuracy).
            assert!(c.estimator.baro.enabled, "{f}");
            assert!(c.estimator.gnss.fuse_velocity, "{f}");
            // The platform's constraints in outages.
            assert_eq!(c.estimator.vehicle, Some(Vehicle::Multirotor), "{f}");
            assert_eq!(c.estimator.constraints.apply, ConstraintUse::Outages, "{f}");
            assert!(c.estimator.constraints.drag.k_per_s > 0.0, "{f}");
            // A zero-velocity detector only where the autopilot says the vehicle is on the
            // ground (in the air an unaccelerated multirotor looks at rest).
            let z = c.estimator.constraints.zupt;
            assert!(z.enabled && z.multirotor_needs_ground_state, "{f}");
            // The shipped network, in outages, behind the periodicity gate and the learnt bound.
            assert_eq!(c.navigator.network_use, NetworkUse::Outages, "{f}");
            let periodic = c.navigator.require_periodic;
            assert!(
                periodic.unwrap_or(
                    crate::nav::navigator::NavigatorConfig::platform_requires_periodic(
                        c.estimator.vehicle
                    )
                ),
                "{f}"
            );
            assert!(c.navigator.network_error.enabled, "{f}");
            assert!(c.navigator.network_error.max_error_sigmas > 0.0, "{f}");
            let path = c
                .model
                .path
                .as_ref()
                .unwrap_or_else(|| panic!("{f}: no model"));
            let model = crate::mqn::model::Model::load(path)
                .unwrap_or_else(|e| panic!("{f}: {}: {e}", path.display()));
            let v = Vehicle::resolve(c.estimator.vehicle, Some(&model.meta.platform));
            assert_eq!(v, Ok(Some(Vehicle::Multirotor)), "{f}");
        }
    }

    #[test]
    fn daemon_defaults_are_valid_and_errors_name_keys() {
        let c: DaemonConfig = from_yaml_str("{}", "d.yaml").unwrap();
        c.validate().unwrap();
        assert_eq!(
            c.link.connection, "udpin:127.0.0.1:14550",
            "loopback by default"
        );
        let e = from_yaml_str::<DaemonConfig>("output:\n  rate_hz: 30\n  ratehz: 4\n", "d.yaml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("ratehz") && e.contains('3'), "{e}");
        let c: DaemonConfig = from_yaml_str(
            "link: {connection: 'udp:1.2.3.4'}\noutput: {rate_hz: 0}\nestimator: {initial: {tilt_deg: -1}}\n",
            "d.yaml",
        )
        .unwrap();
        let e = c.validate().unwrap_err().to_string();
        for k in [
            "link.connection",
            "output.rate_hz",
            "estimator.initial.tilt_deg",
        ] {
            assert!(e.contains(k), "{k} missing from {e}");
        }
    }

    #[test]
    fn navigator_keys_are_range_checked() {
        // Fuzz regression (fuzz/regressions/config/nan-gap-rate.bin): a NaN went through.
        let c: DaemonConfig = from_yaml_str(
            "navigator: {gap_rate_deg_s: .nan, network: {variance_scale: 0}, periodicity: {horizon_s: -1}}\n",
            "d.yaml",
        )
        .unwrap();
        let e = c.validate().unwrap_err().to_string();
        for k in [
            "navigator.gap_rate_deg_s",
            "navigator.network.variance_scale",
            "navigator.periodicity.horizon_s",
        ] {
            assert!(e.contains(k), "{k} missing from {e}");
        }
    }

    #[test]
    fn relative_paths_are_read_from_the_files_folder() {
        let dir = tempfile::tempdir().unwrap();
        let etc = dir.path().join("etc");
        let models = dir.path().join("models");
        std::fs::create_dir_all(&etc).unwrap();
        std::fs::create_dir_all(&models).unwrap();
        std::fs::write(models.join("m.onnx"), b"").unwrap();
        std::fs::write(etc.join("key"), "k").unwrap();
        let file = etc.join("d.yaml");
        std::fs::write(
            &file,
            "model: {path: ../models/m.onnx}\nlink: {signing_key_file: key}\n\
             recording: {tlog_dir: /abs/tlogs}\n",
        )
        .unwrap();
        let c = load_daemon(&file).unwrap();
        let real = |p: PathBuf| p.canonicalize().unwrap();
        assert_eq!(c.model.path, Some(real(models.join("m.onnx"))));
        assert_eq!(c.link.signing_key_file, Some(real(etc.join("key"))));
        assert_eq!(c.recording.tlog_dir, Some(PathBuf::from("/abs/tlogs")));
        // One that is not there keeps its `..`: the error names where it was looked for.
        std::fs::write(&file, "model: {path: ../nope.onnx}\n").unwrap();
        let c = load_daemon(&file).unwrap();
        assert_eq!(c.model.path, Some(etc.join("../nope.onnx")));
    }

    #[test]
    fn signing_keys_from_hex_or_passphrase() {
        let dir = tempfile::tempdir().unwrap();
        let hex = dir.path().join("hex");
        std::fs::write(&hex, format!("{}\n", "0f".repeat(32))).unwrap();
        assert_eq!(signing_key(&hex).unwrap(), [0x0f; 32]);
        let pass = dir.path().join("pass");
        std::fs::write(&pass, "correct horse").unwrap();
        // SHA-256("correct horse"), computed independently (Python hashlib).
        let k = signing_key(&pass).unwrap();
        assert_eq!(&k[..2], &[0x41, 0x04]);
        let empty = dir.path().join("empty");
        std::fs::write(&empty, " \n").unwrap();
        let e = signing_key(&empty).unwrap_err().to_string();
        assert!(e.contains("empty") && !e.contains("horse"), "{e}");
    }
}
