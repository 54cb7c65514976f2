//! Configuration, read from YAML (serde-saphyr) with unknown keys refused and a default for every
//! key. This part configures the estimator; the daemon adds its own sections later.
//!
//! Units in key names are the ones datasheets use (deg/√h, m/s/√h, deg/h, mg); everything is
//! converted to SI once, here.

use crate::ekf::{InitialSigma, ProcessNoise};
use crate::frames::Vec3;
use crate::gnss::GnssModel;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// IMU error specification, as on a datasheet, plus a factor for airframe vibration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImuSpec {
    /// Gyroscope angle random walk, deg/√h.
    pub gyro_arw_deg_per_sqrt_h: f64,
    /// Accelerometer velocity random walk, m/s/√h.
    pub accel_vrw_m_s_per_sqrt_h: f64,
    /// Gyroscope in-run bias instability, deg/h.
    pub gyro_bias_instability_deg_per_h: f64,
    /// Accelerometer in-run bias instability, mg.
    pub accel_bias_instability_mg: f64,
    /// Correlation time over which the bias wanders by its instability, s.
    pub bias_correlation_time_s: f64,
    /// Multiplies the white-noise densities: the airframe's vibration seen by the sensor.
    pub vibration_factor: f64,
    /// 1-σ turn-on gyroscope bias (the initial bias uncertainty), deg/s.
    pub gyro_turn_on_bias_deg_s: f64,
    /// 1-σ turn-on accelerometer bias, m/s².
    pub accel_turn_on_bias_m_s2: f64,
}

impl Default for ImuSpec {
    /// Movella DOT (the sensor of both datasets): datasheet noise 0.007 °/s/√Hz (0.42 °/√h) and
    /// 120 µg/√Hz (0.071 m/s/√h), in-run stability 10 °/h and 0.03 mg; turn-on biases as seen in
    /// the recordings (about 1 °/s and 0.5 m/s², DATA.md); vibration factor for a small quadrotor.
    fn default() -> Self {
        Self {
            gyro_arw_deg_per_sqrt_h: 0.42,
            accel_vrw_m_s_per_sqrt_h: 0.071,
            gyro_bias_instability_deg_per_h: 10.0,
            accel_bias_instability_mg: 0.03,
            bias_correlation_time_s: 100.0,
            vibration_factor: 10.0,
            gyro_turn_on_bias_deg_s: 1.0,
            accel_turn_on_bias_m_s2: 0.5,
        }
    }
}

impl ImuSpec {
    /// Continuous-time noise densities in SI. √h = 60 √s; a bias of instability B over a correlation
    /// time τ is driven as a random walk of density B·√(2/τ) (the first-order Gauss–Markov
    /// process with the same steady-state σ, Groves §4.4.3 / §14.2.6).
    pub fn process_noise(&self) -> ProcessNoise {
        let vib = self.vibration_factor;
        let gyro = self.gyro_arw_deg_per_sqrt_h.to_radians() / 60.0 * vib;
        let accel = self.accel_vrw_m_s_per_sqrt_h / 60.0 * vib;
        let k = (2.0 / self.bias_correlation_time_s).sqrt();
        let gyro_bias = (self.gyro_bias_instability_deg_per_h / 3600.0).to_radians() * k;
        let accel_bias = self.accel_bias_instability_mg * 1e-3 * 9.806_65 * k;
        ProcessNoise {
            accel: Vec3::repeat(accel),
            gyro: Vec3::repeat(gyro),
            accel_bias: Vec3::repeat(accel_bias),
            gyro_bias: Vec3::repeat(gyro_bias),
        }
    }

    fn check(&self, errs: &mut Vec<String>) {
        let fields = [
            ("imu.gyro_arw_deg_per_sqrt_h", self.gyro_arw_deg_per_sqrt_h),
            (
                "imu.accel_vrw_m_s_per_sqrt_h",
                self.accel_vrw_m_s_per_sqrt_h,
            ),
            (
                "imu.gyro_bias_instability_deg_per_h",
                self.gyro_bias_instability_deg_per_h,
            ),
            (
                "imu.accel_bias_instability_mg",
                self.accel_bias_instability_mg,
            ),
            ("imu.bias_correlation_time_s", self.bias_correlation_time_s),
            ("imu.vibration_factor", self.vibration_factor),
            ("imu.gyro_turn_on_bias_deg_s", self.gyro_turn_on_bias_deg_s),
            ("imu.accel_turn_on_bias_m_s2", self.accel_turn_on_bias_m_s2),
        ];
        for (k, v) in fields {
            if !(v.is_finite() && v > 0.0) {
                errs.push(format!("{k} must be a positive number (got {v})"));
            }
        }
    }
}

/// Initial uncertainty of the navigation state when it is initialised from a known pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InitialUncertainty {
    pub position_m: f64,
    pub velocity_m_s: f64,
    /// Roll and pitch, deg (covers the IMU's mounting misalignment).
    pub tilt_deg: f64,
    pub heading_deg: f64,
}

impl Default for InitialUncertainty {
    fn default() -> Self {
        Self {
            position_m: 0.5,
            velocity_m_s: 0.3,
            tilt_deg: 3.0,
            heading_deg: 5.0,
        }
    }
}

/// Everything the estimator needs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    pub imu: ImuSpec,
    pub initial: InitialUncertainty,
    pub gnss: GnssFusion,
}

/// GNSS fusion settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GnssFusion {
    /// χ² gate on the 3-D position innovation (3 dof; 16.27 = 99.9 %). 0 disables the gate.
    pub gate_chi2: f64,
    /// Re-anchor the position on the fixes after they have been rejected for this long, s.
    pub reset_after_s: f64,
    /// The simulated receiver used by `eval` (PROTOCOL.md's model by default).
    pub simulation: GnssModel,
}

impl Default for GnssFusion {
    fn default() -> Self {
        Self {
            gate_chi2: 16.27,
            reset_after_s: 3.0,
            simulation: GnssModel::default(),
        }
    }
}

impl EstimatorConfig {
    pub fn initial_sigma(&self) -> InitialSigma {
        let i = &self.initial;
        InitialSigma {
            pos: Vec3::repeat(i.position_m),
            vel: Vec3::repeat(i.velocity_m_s),
            att: Vec3::new(i.tilt_deg, i.tilt_deg, i.heading_deg).map(f64::to_radians),
            accel_bias: Vec3::repeat(self.imu.accel_turn_on_bias_m_s2),
            gyro_bias: Vec3::repeat(self.imu.gyro_turn_on_bias_deg_s.to_radians()),
        }
    }

    pub fn gate(&self) -> Option<f64> {
        (self.gnss.gate_chi2 > 0.0).then_some(self.gnss.gate_chi2)
    }

    pub fn gnss_aiding(&self) -> crate::gnss::GnssAiding {
        crate::gnss::GnssAiding::new(self.gate(), self.gnss.reset_after_s)
    }

    /// Check values serde cannot (ranges); every problem is listed with its key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let mut errs = Vec::new();
        self.imu.check(&mut errs);
        let i = &self.initial;
        for (k, v) in [
            ("initial.position_m", i.position_m),
            ("initial.velocity_m_s", i.velocity_m_s),
            ("initial.tilt_deg", i.tilt_deg),
            ("initial.heading_deg", i.heading_deg),
        ] {
            if !(v.is_finite() && v > 0.0) {
                errs.push(format!("{k} must be a positive number (got {v})"));
            }
        }
        let g = &self.gnss;
        if !(g.reset_after_s.is_finite() && g.reset_after_s > 0.0) {
            errs.push(format!(
                "gnss.reset_after_s must be a positive number (got {})",
                g.reset_after_s
            ));
        }
        if !(g.gate_chi2.is_finite() && g.gate_chi2 >= 0.0) {
            errs.push(format!("gnss.gate_chi2 must be ≥ 0 (got {})", g.gate_chi2));
        }
        let s = &g.simulation;
        for (k, v) in [
            ("gnss.simulation.rate_hz", s.rate_hz),
            ("gnss.simulation.sigma_h_m", s.sigma_h_m),
            ("gnss.simulation.sigma_v_m", s.sigma_v_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                errs.push(format!("{k} must be a positive number (got {v})"));
            }
        }
        if errs.is_empty() {
            Ok(())
        } else {
            Err(ConfigError::Invalid(errs.join("; ")))
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: {source}")]
    Io {
        file: String,
        source: std::io::Error,
    },
    #[error("{file}: {msg}")]
    Yaml { file: String, msg: String },
    #[error("invalid configuration: {0}")]
    Invalid(String),
}

/// Parse a YAML document into `T` (unknown keys refused; the error names key, line and column).
pub fn from_yaml_str<T: serde::de::DeserializeOwned>(
    text: &str,
    name: &str,
) -> Result<T, ConfigError> {
    serde_saphyr::from_str::<T>(text).map_err(|e| ConfigError::Yaml {
        file: name.to_string(),
        msg: e.to_string(),
    })
}

/// Read and validate an estimator configuration file.
pub fn load_estimator(path: &Path) -> Result<EstimatorConfig, ConfigError> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
        file: name.clone(),
        source: e,
    })?;
    let cfg: EstimatorConfig = from_yaml_str(&text, &name)?;
    cfg.validate()?;
    Ok(cfg)
}

/// The daemon's configuration (`mqnavd --config`): one YAML document, every key optional.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct DaemonConfig {
    pub link: LinkSettings,
    pub autopilot: AutopilotSettings,
    pub input: crate::link::InputConfig,
    pub estimator: EstimatorConfig,
    pub navigator: crate::navigator::NavigatorConfig,
    pub model: ModelSettings,
    pub output: crate::output::OutputConfig,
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
}

impl Default for AutopilotSettings {
    fn default() -> Self {
        Self {
            request_streams: true,
            imu_rate_hz: 120.0,
            gnss_rate_hz: 5.0,
            attitude_rate_hz: 10.0,
            request_interval_s: 5.0,
            ekf_source_switching: false,
            gnss_source_set: 1,
            external_nav_source_set: 2,
            statustext: true,
            set_origin_after_s: 0.0,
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

impl DaemonConfig {
    /// Check values serde cannot; every problem is listed with its key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let mut errs = Vec::new();
        if let Err(ConfigError::Invalid(e)) = self.estimator.validate() {
            errs.extend(e.split("; ").map(|x| format!("estimator.{x}")));
        }
        if let Err(e) = mavlink::ConnectionAddress::parse_address(&self.link.connection) {
            errs.push(format!(
                "link.connection {:?}: {e} (expected udpin:HOST:PORT, udpout:, tcpin:, tcpout: or serial:DEVICE:BAUD)",
                self.link.connection
            ));
        }
        let (net, per) = (&self.navigator.network, &self.navigator.periodicity);
        let positive = [
            ("link.silence_timeout_s", self.link.silence_timeout_s),
            ("link.reconnect_delay_s", self.link.reconnect_delay_s),
            ("autopilot.imu_rate_hz", self.autopilot.imu_rate_hz),
            ("autopilot.gnss_rate_hz", self.autopilot.gnss_rate_hz),
            (
                "autopilot.attitude_rate_hz",
                self.autopilot.attitude_rate_hz,
            ),
            (
                "autopilot.request_interval_s",
                self.autopilot.request_interval_s,
            ),
            ("input.imu_rate_hz", self.input.imu_rate_hz),
            ("input.max_imu_gap_s", self.input.max_imu_gap_s),
            ("input.default_h_acc_m", self.input.default_h_acc_m),
            ("input.default_v_acc_m", self.input.default_v_acc_m),
            ("navigator.gnss_timeout_s", self.navigator.gnss_timeout_s),
            ("navigator.max_h_acc_m", self.navigator.max_h_acc_m),
            ("output.rate_hz", self.output.rate_hz),
            ("navigator.network.variance_scale", net.variance_scale),
            ("navigator.network.paper_sigma_h_m", net.paper_sigma_h_m),
            ("navigator.network.paper_sigma_v_m", net.paper_sigma_v_m),
            ("navigator.periodicity.horizon_s", per.horizon_s),
            ("navigator.periodicity.min_period_s", per.min_period_s),
            ("navigator.periodicity.max_period_s", per.max_period_s),
            (
                "output.min_position_sigma_m",
                self.output.min_position_sigma_m,
            ),
            (
                "output.min_angle_sigma_rad",
                self.output.min_angle_sigma_rad,
            ),
            (
                "output.max_horizontal_sigma_m",
                self.output.max_horizontal_sigma_m,
            ),
        ];
        for (k, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                errs.push(format!("{k} must be a positive number (got {v})"));
            }
        }
        // Bounds a link and an IMU can have (found by fuzzing: resampling at 2·10⁹ Hz hangs the
        // daemon; at 10⁻³²⁰ Hz the stream interval it asks for is infinite).
        for (k, v, lo, hi) in [
            ("input.imu_rate_hz", self.input.imu_rate_hz, 1.0, 1000.0),
            ("input.max_imu_gap_s", self.input.max_imu_gap_s, 0.0, 10.0),
            (
                "autopilot.imu_rate_hz",
                self.autopilot.imu_rate_hz,
                1e-3,
                1e4,
            ),
            (
                "autopilot.gnss_rate_hz",
                self.autopilot.gnss_rate_hz,
                1e-3,
                1e4,
            ),
            (
                "autopilot.attitude_rate_hz",
                self.autopilot.attitude_rate_hz,
                1e-3,
                1e4,
            ),
        ] {
            if v.is_finite() && v > 0.0 && !(lo..=hi).contains(&v) {
                errs.push(format!("{k} must be within {lo}..={hi} (got {v})"));
            }
        }
        for (k, v) in [
            (
                "autopilot.set_origin_after_s",
                self.autopilot.set_origin_after_s,
            ),
            ("health.interval_s", self.health.interval_s),
            (
                "navigator.heading_sigma_deg",
                self.navigator.heading_sigma_deg,
            ),
            ("navigator.window_phase_s", self.navigator.window_phase_s),
            ("navigator.gap_accel_m_s2", self.navigator.gap_accel_m_s2),
            ("navigator.gap_rate_deg_s", self.navigator.gap_rate_deg_s),
            ("navigator.network.sigma_floor_m", net.sigma_floor_m),
            ("navigator.network.gate_chi2", net.gate_chi2),
            ("navigator.periodicity.threshold", per.threshold),
            ("navigator.periodicity.min_rate_rms", per.min_rate_rms),
            ("navigator.periodicity.min_accel_rms", per.min_accel_rms),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                errs.push(format!("{k} must be ≥ 0 (got {v})"));
            }
        }
        if self.input.imu_rate_hz != crate::dataset::IMU_RATE_HZ && self.model.path.is_some() {
            errs.push(format!(
                "input.imu_rate_hz is {} but the networks take {} Hz windows",
                self.input.imu_rate_hz,
                crate::dataset::IMU_RATE_HZ
            ));
        }
        if self.output.rate_hz > self.input.imu_rate_hz {
            errs.push(format!(
                "output.rate_hz ({}) cannot exceed input.imu_rate_hz ({})",
                self.output.rate_hz, self.input.imu_rate_hz
            ));
        }
        if !(self.output.vision_position_estimate || self.output.odometry) {
            errs.push("output: neither vision_position_estimate nor odometry is enabled".into());
        }
        for (k, v) in [
            ("autopilot.gnss_source_set", self.autopilot.gnss_source_set),
            (
                "autopilot.external_nav_source_set",
                self.autopilot.external_nav_source_set,
            ),
        ] {
            if !(1..=3).contains(&v) {
                errs.push(format!("{k} must be 1, 2 or 3 (got {v})"));
            }
        }
        if errs.is_empty() {
            Ok(())
        } else {
            Err(ConfigError::Invalid(errs.join("; ")))
        }
    }
}

/// Read and validate the daemon's configuration file.
pub fn load_daemon(path: &Path) -> Result<DaemonConfig, ConfigError> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
        file: name.clone(),
        source: e,
    })?;
    let cfg: DaemonConfig = from_yaml_str(&text, &name)?;
    cfg.validate().map_err(|e| match e {
        ConfigError::Invalid(m) => ConfigError::Yaml { file: name, msg: m },
        other => other,
    })?;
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
        return Err(ConfigError::Invalid(format!(
            "{}: the signing key file is empty",
            path.display()
        )));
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

    #[test]
    fn empty_document_gives_defaults() {
        let c: EstimatorConfig = from_yaml_str("{}", "t.yaml").unwrap();
        assert_eq!(c, EstimatorConfig::default());
        c.validate().unwrap();
    }

    #[test]
    fn unknown_key_is_named_with_its_line() {
        let text = "imu:\n  vibration_factor: 3\n  gyro_arw: 1\n";
        let e = from_yaml_str::<EstimatorConfig>(text, "cfg.yaml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("cfg.yaml") && e.contains("gyro_arw"), "{e}");
        assert!(e.contains('3'), "line number missing: {e}");
    }

    #[test]
    fn out_of_range_values_are_listed_by_key() {
        let c: EstimatorConfig = from_yaml_str(
            "imu: {vibration_factor: -1}\ninitial: {tilt_deg: .nan}\n",
            "x",
        )
        .unwrap();
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.contains("imu.vibration_factor") && e.contains("initial.tilt_deg"),
            "{e}"
        );
    }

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
    fn datasheet_units_convert_to_si() {
        let spec = ImuSpec {
            vibration_factor: 1.0,
            ..ImuSpec::default()
        };
        let q = spec.process_noise();
        // 0.42 °/√h = 0.007 °/s/√Hz = 1.222e-4 rad/s/√Hz.
        assert!(
            (q.gyro.x - 0.007f64.to_radians()).abs() < 1e-7,
            "{}",
            q.gyro.x
        );
        // 0.071 m/s/√h ≈ 120 µg/√Hz = 1.18e-3 m/s²/√Hz.
        assert!(
            (q.accel.x - 120e-6 * 9.806_65).abs() < 2e-5,
            "{}",
            q.accel.x
        );
    }

    #[test]
    fn shipped_config_files_parse() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("config");
        for f in ["estimator.yaml"] {
            load_estimator(&dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        }
        for f in ["default.yaml", "ardupilot.yaml", "px4.yaml"] {
            load_daemon(&dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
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
