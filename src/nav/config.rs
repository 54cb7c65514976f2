//! The estimator's configuration: the IMU's error specification (datasheet units, converted to
//! SI here), the initial uncertainty, and the aiding sources' settings (each beside its source).

use super::aiding::baro::BaroFusion;
use super::aiding::constraints::{ConstraintConfig, Vehicle};
use super::aiding::gnss::{GnssAiding, GnssFusion};
use super::ekf::{InitialSigma, ProcessNoise};
use crate::config::{Problems, Validate};
use crate::frames::Vec3;
use serde::{Deserialize, Serialize};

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
    /// Multiplies the white-noise densities: the airframe's vibration seen by the sensor. A
    /// multirotor's, and any platform's without a value of its own.
    pub vibration_factor: f64,
    /// The factor on a ground vehicle (`vehicle: ground`, or a model whose platform is one),
    /// where the sensor sees wheels and a chassis rather than propellers; None: `vibration_factor`.
    pub ground_vibration_factor: Option<f64>,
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
            vibration_factor: 50.0,
            ground_vibration_factor: Some(10.0),
            gyro_turn_on_bias_deg_s: 1.0,
            accel_turn_on_bias_m_s2: 0.5,
        }
    }
}

impl ImuSpec {
    /// The profile of a platform class: the ground vehicle's vibration factor where it has one.
    pub fn for_vehicle(mut self, vehicle: Option<Vehicle>) -> Self {
        if let (Some(Vehicle::Ground), Some(k)) = (vehicle, self.ground_vibration_factor) {
            self.vibration_factor = k;
        }
        self
    }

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
}

impl Validate for ImuSpec {
    fn check(&self, p: &mut Problems) {
        p.positive("gyro_arw_deg_per_sqrt_h", self.gyro_arw_deg_per_sqrt_h);
        p.positive("accel_vrw_m_s_per_sqrt_h", self.accel_vrw_m_s_per_sqrt_h);
        p.positive(
            "gyro_bias_instability_deg_per_h",
            self.gyro_bias_instability_deg_per_h,
        );
        p.positive("accel_bias_instability_mg", self.accel_bias_instability_mg);
        p.positive("bias_correlation_time_s", self.bias_correlation_time_s);
        p.positive("vibration_factor", self.vibration_factor);
        if let Some(k) = self.ground_vibration_factor {
            p.positive("ground_vibration_factor", k);
        }
        p.positive("gyro_turn_on_bias_deg_s", self.gyro_turn_on_bias_deg_s);
        p.positive("accel_turn_on_bias_m_s2", self.accel_turn_on_bias_m_s2);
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

impl Validate for InitialUncertainty {
    fn check(&self, p: &mut Problems) {
        p.positive("position_m", self.position_m);
        p.positive("velocity_m_s", self.velocity_m_s);
        p.positive("tilt_deg", self.tilt_deg);
        p.positive("heading_deg", self.heading_deg);
    }
}

/// Everything the estimator needs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    pub imu: ImuSpec,
    pub initial: InitialUncertainty,
    /// The step rule (issue 13 defect 2): an update whose horizontal correction exceeds this many
    /// prior σ_h is refused (the network's own rule is `navigator.network.max_step_sigmas`).
    /// 0 disables it. 5 is the replay harness's unjustified-jump factor.
    pub max_step_sigmas: f64,
    pub gnss: GnssFusion,
    pub baro: BaroFusion,
    /// The platform class (`multirotor`, `ground`); unset: the model's metadata decides.
    pub vehicle: Option<Vehicle>,
    /// The platform's motion constraints ([`super::aiding::constraints`]); off by default.
    pub constraints: ConstraintConfig,
    /// The inflation of the model while dead reckoning through a GNSS outage.
    pub outage: OutageInflation,
}

/// Inflation (never deflation) of the model in an outage: from a gap in the usable fixes after
/// GNSS was fused ([`OutageInflation::begin_after_s`]) to the next usable fix (S6, S7 and the
/// daemon's outages), for issue 11 item 4 (mean horizontal NEES over outages in 1–3). S1–S5 never
/// have such a gap (their fixes come every second; refused ones are not a gap), so their figures
/// keep the paper's model.
///
/// Why (measured with `mqnav eval --scenario S7` on the quadrotor's training sessions 12.25 and
/// 12.49, Horizontal 3–15): the white process noise is not what is missing (10× the densities
/// barely moves NEES_h). The GNSS-aided filter is already overconfident when the fixes stop (NEES
/// about 12 in the first 5 s: the DOT's turn-on biases, up to 3 °/s and 1 m/s² in DATA.md, are
/// not learnt in the 10 s of fixes), and its attitude and bias covariance then grow too slowly.
/// Hence two terms: covariance matching on the last fixes' innovations (k, ≥ 1, from the
/// filter's own evidence: a consistent filter is left alone), and floors on the attitude and bias
/// uncertainty for the errors a constant bias cannot hold. The defaults are the DOT's on a
/// quadrotor; an IMU with a smaller unmodelled error (a flight controller's) may set them lower.
/// INS alone NEES_h 18.7 → 5.2 on those sessions, 9.4 → 3.2 on the validation session 13.52.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutageInflation {
    /// Multiplies the network's variance (`navigator.network.variance_scale`) while it carries an
    /// outage (`network_use: outages`).
    pub network_variance_scale: f64,
    /// Multiplies the IMU's noise densities (σ; Q by its square) while dead reckoning after GNSS.
    pub process_noise_scale: f64,
    /// 1-σ added to each attitude axis when the outage begins, deg: the tilt and heading the
    /// GNSS-aided filter believes it knows to a fraction of a degree are what an unaided INS's
    /// error grows from (g·ε·t²/2), and a tenth of a degree of unseen tilt is metres in 20 s.
    pub attitude_sigma_deg: f64,
    /// 1-σ added to each accelerometer bias axis when the outage begins, m/s²: the part of the
    /// sensor's error a constant bias cannot hold (scale factor and misalignment times a specific
    /// force that changes with the manoeuvre, vibration rectification), which the GNSS-aided
    /// filter folded into a bias estimate it believes to a few mm/s². Position error ½·σ·t².
    pub accel_bias_sigma_m_s2: f64,
    /// 1-σ added to each gyroscope bias axis when the outage begins, deg/s (likewise: scale
    /// factor × turn rate on the heading).
    pub gyro_bias_sigma_deg_s: f64,
    /// Covariance matching (Mehra 1972; Groves §3.4.4) over the GNSS fixes of this many seconds
    /// before the loss: where their horizontal innovations were larger than the prior covariance
    /// and the fix's accuracy explain, E|y_h|² = k·σ_h² + R_h, the whole covariance is multiplied
    /// by the mean k (never below 1) when the outage begins. 0 disables it. A consistent filter
    /// (k ≈ 1) is left alone, so it inflates only where the aided filter showed itself
    /// overconfident.
    pub match_innovations_s: f64,
    /// In the outage, updates that see only the body's motion (the network's displacement, the
    /// motion constraints, the barometer) neither learn the heading (a consider state: rotating
    /// the whole solution about the vertical leaves them unchanged) nor make the horizontal
    /// position more certain than it was; an absolute heading (an AHRS yaw) still corrects the
    /// heading ([`crate::nav::ekf::Ekf::dead_reckoning`]). Inflation only. Measured on the RC
    /// car's training missions h, j–n (S7, 1 draw, `cargo run --example outage_nees_diag`, the
    /// ground vibration factor 10): INS + network NEES_h 267 → 25 (HRMSE 94.5 → 95.3 m), with
    /// the constraints 689 → 16 (87.3 → 76.2 m): σ_h no longer collapses from 55 m to 13 m
    /// when the network's windows begin 30 s into the outage; still above 3 after 60 s, where
    /// the heading is lost. Quadrotor validation session 13.52 (H 22–26, 2 draws): INS alone
    /// 2.46 → 2.17, INS + network 1.27 → 0.96 (5.75 → 5.25 m), with the constraints
    /// 6.27 → 4.06 (16.3 → 17.7 m).
    pub consider_unobservable: bool,
    /// In the outage, a floor on the horizontal position covariance from the heading's
    /// uncertainty and the track since the loss ([`crate::nav::heading_chord`]): the second
    /// moment of the chord a heading error of the filter's own σ_ψ turns the track through, which
    /// the linearised P (distance × σ_ψ about one wrong heading) falls far below once σ_ψ is tens
    /// of degrees. Inflation only, and only where the track is right in the body's frame, the
    /// floor's premise: with the network's displacement update, or a ground vehicle's
    /// non-holonomic constraint in the outage (not with the paper's update).
    /// `ground` (the default): for a ground vehicle, whose heading nothing observes in an outage
    /// for minutes; `always`; `off`. Measured on the RC car's training missions h, j–n (S7,
    /// 1 draw, `cargo run --example outage_nees_diag`): INS + network NEES_h 25.1 → 3.75, with
    /// the constraints 16.4 → 1.78 (RMSE unchanged, 95.3 and 76.2 m): σ_h 77 m against a 131-m
    /// error after 120 s before, 127 m after. The multirotor is left as it was.
    pub heading_chord_floor: HeadingChordFloor,
    /// The outage begins (for the covariance) when no usable fix came for this long, s: a 1-Hz
    /// receiver has missed a fix. At most `navigator.gnss_timeout_s`, when the navigator itself
    /// declares dead reckoning.
    pub begin_after_s: f64,
}

impl Default for OutageInflation {
    fn default() -> Self {
        Self {
            network_variance_scale: 1.0,
            process_noise_scale: 1.0,
            attitude_sigma_deg: 0.0,
            accel_bias_sigma_m_s2: 0.0,
            gyro_bias_sigma_deg_s: 0.0,
            match_innovations_s: 10.0,
            consider_unobservable: true,
            heading_chord_floor: HeadingChordFloor::Ground,
            begin_after_s: 1.5,
        }
    }
}

/// Which platforms get [`OutageInflation::heading_chord_floor`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HeadingChordFloor {
    Off,
    Ground,
    Always,
}

impl HeadingChordFloor {
    /// Whether the floor applies to this platform (None: the configuration and the model name
    /// none).
    pub fn applies(self, vehicle: Option<Vehicle>) -> bool {
        match self {
            Self::Off => false,
            Self::Ground => vehicle == Some(Vehicle::Ground),
            Self::Always => true,
        }
    }
}

impl OutageInflation {
    /// No inflation: the model of the aided filter throughout (the paper's, and before issue 11).
    pub fn none() -> Self {
        Self {
            attitude_sigma_deg: 0.0,
            accel_bias_sigma_m_s2: 0.0,
            gyro_bias_sigma_deg_s: 0.0,
            match_innovations_s: 0.0,
            consider_unobservable: false,
            heading_chord_floor: HeadingChordFloor::Off,
            ..Self::default()
        }
    }
}

impl Validate for OutageInflation {
    fn check(&self, p: &mut Problems) {
        for (key, k) in [
            ("network_variance_scale", self.network_variance_scale),
            ("process_noise_scale", self.process_noise_scale),
        ] {
            p.check(key, k.is_finite() && k >= 1.0, || {
                format!("must be ≥ 1: an outage's covariance is only ever inflated (got {k})")
            });
        }
        p.non_negative("attitude_sigma_deg", self.attitude_sigma_deg);
        p.non_negative("accel_bias_sigma_m_s2", self.accel_bias_sigma_m_s2);
        p.non_negative("gyro_bias_sigma_deg_s", self.gyro_bias_sigma_deg_s);
        p.non_negative("match_innovations_s", self.match_innovations_s);
        p.positive("begin_after_s", self.begin_after_s);
    }
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            imu: ImuSpec::default(),
            initial: InitialUncertainty::default(),
            max_step_sigmas: 5.0,
            gnss: GnssFusion::default(),
            baro: BaroFusion::default(),
            vehicle: None,
            constraints: ConstraintConfig::default(),
            outage: OutageInflation::default(),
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

    pub fn gnss_aiding(&self) -> GnssAiding {
        GnssAiding::from_config(&self.gnss)
    }
}

impl Validate for EstimatorConfig {
    fn check(&self, p: &mut Problems) {
        p.nested("imu", &self.imu);
        p.nested("initial", &self.initial);
        p.nested("outage", &self.outage);
        p.non_negative("max_step_sigmas", self.max_step_sigmas);
        p.nested("gnss", &self.gnss);
        p.nested("baro", &self.baro);
        p.nested("constraints", &self.constraints);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::from_yaml_str;

    #[test]
    fn empty_document_gives_defaults() {
        let c: EstimatorConfig = from_yaml_str("{}", "t.yaml").unwrap();
        assert_eq!(c, EstimatorConfig::default());
        c.validate().unwrap();
    }

    #[test]
    fn an_outage_deflation_is_refused_by_key() {
        let text = "outage: {network_variance_scale: 0.5, process_noise_scale: .nan}\n";
        let c: EstimatorConfig = from_yaml_str(text, "x").unwrap();
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("outage.network_variance_scale"), "{e}");
        assert!(e.contains("outage.process_noise_scale"), "{e}");
        let ok = "outage: {network_variance_scale: 1.0, process_noise_scale: 10}\n";
        from_yaml_str::<EstimatorConfig>(ok, "x")
            .unwrap()
            .validate()
            .unwrap();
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
    fn a_ground_vehicle_gets_its_own_vibration_factor() {
        let spec = ImuSpec::default();
        let k = |s: ImuSpec, v| s.for_vehicle(v).vibration_factor;
        assert_eq!(k(spec, Some(Vehicle::Ground)), 10.0);
        assert_eq!(k(spec, Some(Vehicle::Multirotor)), 50.0);
        assert_eq!(k(spec, None), 50.0);
        let same = ImuSpec {
            ground_vibration_factor: None,
            ..spec
        };
        assert_eq!(k(same, Some(Vehicle::Ground)), 50.0);
        let q = |v| spec.for_vehicle(v).process_noise().accel.x;
        assert!((q(Some(Vehicle::Multirotor)) / q(Some(Vehicle::Ground)) - 5.0).abs() < 1e-12);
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
}
