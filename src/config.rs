//! Configuration, read from YAML (serde-saphyr) with unknown keys refused and a default for every
//! key. This part configures the estimator; the daemon adds its own sections later.
//!
//! Units in key names are the ones datasheets use (deg/√h, m/s/√h, deg/h, mg); everything is
//! converted to SI once, here.

use crate::ekf::{InitialSigma, ProcessNoise};
use crate::frames::Vec3;
use crate::gnss::GnssModel;
use serde::{Deserialize, Serialize};
use std::path::Path;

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
    }
}
