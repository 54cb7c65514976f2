//! The navigator: a sans-IO state machine that owns the estimator and decides which aiding to use.
//!
//! Modes: **initialising** (no state yet) → **GNSS-aided** → **dead reckoning** (no good fix for
//! `gnss_timeout_s`, fixes worse than `max_h_acc_m`) → back to GNSS-aided when good fixes are fused
//! again. In dead reckoning, and optionally between GNSS fixes (the paper's MQN/INS/GNSS), the
//! network's 1-s windows update the filter — only while the periodicity detector says the motion
//! looks like what the network was trained on, when so configured. Every transition is recorded.
//!
//! Fed with timestamped IMU samples, GNSS fixes and headings; reads no clock and does no I/O. The
//! offline `eval`, the daemon and the replay harness drive this same type.

use crate::config::{Problems, Validate};
use crate::earth::Origin;
use crate::frames::{Euler, ImuSample, Vec3};
use crate::mqn::model::{Model, ModelError, Prediction};
use crate::mqn::ood::{OodDecision, OodGateConfig, RecentDistances};
use crate::mqn::periodicity::{PeriodicityConfig, PeriodicityDetector};
use crate::mqn::window::{self, WINDOW};
use crate::nav::aiding::baro::{BaroAiding, BaroOutcome, BaroSample};
use crate::nav::aiding::constraints::{ConstraintAiding, ConstraintStats, Vehicle};
use crate::nav::aiding::gnss::{GnssAiding, GnssFix, GnssOutcome, VelocityOutcome};
use crate::nav::aiding::heading::{HeadingAiding, HeadingRate};
pub use crate::nav::aiding::network::UpdateModel;
use crate::nav::aiding::network::{ModelOutput, NetworkAiding, NetworkUpdateConfig};
use crate::nav::aiding::network_error::{NetworkErrorConfig, Trust, WindowRole};
pub use crate::nav::aiding::zupt::GroundState;
use crate::nav::config::EstimatorConfig;
use crate::nav::ekf::{Ekf, UpdateOutcome, IE, IP};
use crate::nav::heading_chord::HeadingChord;
use crate::nav::history::{History, Past};
use crate::nav::ins::NavState;
use crate::nav::window_log::{WindowFate, WindowRecord};

/// Anything that turns a window into a prediction: the tract [`Model`], or a stand-in in tests.
pub trait Regressor: Send + Sync {
    fn predict(
        &self,
        window: &[[f32; WINDOW]; 6],
        imu: Option<u32>,
    ) -> Result<Prediction, ModelError>;

    /// The platform the network was trained for (the model's metadata), where known.
    fn platform(&self) -> Option<&str> {
        None
    }

    /// How far the window lies from the network's training windows ([`crate::mqn::ood`]),
    /// where the network has the statistics to say.
    fn ood_distance(&self, _window: &[[f32; WINDOW]; 6], _imu: Option<u32>) -> Option<f64> {
        None
    }

    /// What the model's metadata says about its output (frame, variance calibration).
    fn output(&self) -> ModelOutput {
        ModelOutput::default()
    }
}

/// One network shared by several navigators (the daemon re-creates its navigator after a failure).
impl<R: Regressor + ?Sized> Regressor for std::sync::Arc<R> {
    fn predict(
        &self,
        window: &[[f32; WINDOW]; 6],
        imu: Option<u32>,
    ) -> Result<Prediction, ModelError> {
        (**self).predict(window, imu)
    }
    fn platform(&self) -> Option<&str> {
        (**self).platform()
    }
    fn ood_distance(&self, window: &[[f32; WINDOW]; 6], imu: Option<u32>) -> Option<f64> {
        (**self).ood_distance(window, imu)
    }
    fn output(&self) -> ModelOutput {
        (**self).output()
    }
}

impl Regressor for Model {
    fn predict(
        &self,
        window: &[[f32; WINDOW]; 6],
        imu: Option<u32>,
    ) -> Result<Prediction, ModelError> {
        self.run(window, imu)
    }
    fn platform(&self) -> Option<&str> {
        Some(&self.meta.platform)
    }
    fn ood_distance(&self, window: &[[f32; WINDOW]; 6], imu: Option<u32>) -> Option<f64> {
        Model::ood_distance(self, window, imu)
    }
    fn output(&self) -> ModelOutput {
        ModelOutput {
            frame: self.label_frame(),
            variance_calibrated: self.meta.output.variance_calibrated.is_some(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    Initialising,
    GnssAided,
    DeadReckoning,
}

impl Mode {
    pub fn describe(self) -> &'static str {
        match self {
            Mode::Initialising => "initialising",
            Mode::GnssAided => "GNSS-aided",
            Mode::DeadReckoning => "inertial dead reckoning",
        }
    }
}

/// When the network's updates are used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NetworkUse {
    Off,
    /// In dead reckoning only.
    Outages,
    /// Also between GNSS fixes.
    Always,
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NavigatorConfig {
    pub network_use: NetworkUse,
    pub update_model: UpdateModel,
    /// Use network updates only while the motion is periodic; None: the platform's
    /// ([`NavigatorConfig::platform_requires_periodic`]), filled in by [`Navigator::new`].
    pub require_periodic: Option<bool>,
    /// A fix older than this means GNSS is lost, s.
    pub gnss_timeout_s: f64,
    /// Fixes with a worse horizontal accuracy are not fused, m.
    pub max_h_acc_m: f64,
    /// 1-σ of heading measurements (AHRS or the autopilot's yaw), deg; 0 ignores them.
    pub heading_sigma_deg: f64,
    /// Window starts are at whole multiples of 1 s plus this phase, s.
    pub window_phase_s: f64,
    /// 1-σ acceleration and turn rate of the vehicle while the IMU is silent (a reboot, a long
    /// gap): the uncertainty added for the motion nobody measured, m/s² and deg/s.
    pub gap_accel_m_s2: f64,
    pub gap_rate_deg_s: f64,
    /// Fixes and headings up to this much older than the filter are fused at their own time
    /// ([`crate::nav::history`]), older ones refused; 0 fuses them on arrival, s.
    pub max_delay_s: f64,
    pub network: NetworkUpdateConfig,
    /// The network's error states and the gate learnt from its agreement with GNSS.
    pub network_error: NetworkErrorConfig,
    pub periodicity: PeriodicityConfig,
    /// The gate from the window's out-of-distribution score, where the model has the statistics
    /// ([`crate::mqn::ood`]); it decides before the periodicity detector and calls on it only
    /// for windows neither close to nor far from the training windows.
    pub ood_gate: OodGateConfig,
}

impl Default for NavigatorConfig {
    fn default() -> Self {
        Self {
            network_use: NetworkUse::Outages,
            update_model: UpdateModel::Displacement,
            require_periodic: None,
            gnss_timeout_s: 2.5,
            max_h_acc_m: 15.0,
            heading_sigma_deg: 3.0,
            window_phase_s: 0.0,
            gap_accel_m_s2: 3.0,
            gap_rate_deg_s: 20.0,
            max_delay_s: 0.5,
            network: NetworkUpdateConfig::default(),
            network_error: NetworkErrorConfig::default(),
            periodicity: PeriodicityConfig::default(),
            ood_gate: OodGateConfig::default(),
        }
    }
}

impl NavigatorConfig {
    /// Whether the periodicity detector gates the network on this platform, where the
    /// configuration leaves it unset. On: the detector was designed for the quadrotor's periodic
    /// paths, its network's training set. Off on a ground vehicle: it cost the car's network
    /// windows without choosing better ones (S7 INS + network on the car's training missions
    /// h, j-n, 3 draws: 23 % of the outage windows kept out at an RMS displacement error of
    /// 0.026 m, 0.029 m for those let in); the learnt agreement with GNSS still gates them.
    /// Without the detector, on those missions: S6 ours HRMSE 69.5 -> 57.9 m,
    /// S7 INS + network 56.4 -> 50.0 m (under 10 m for 30 s 83 -> 100 %), NEES_h 0.34 both;
    /// with the constraints too 51.2 -> 52.6 m, NEES_h 0.40 -> 0.46. Held out (i, o, b, c, 20
    /// draws, measured once after): S6 ours HRMSE 141.6 -> 79.6 m, under 10 m 15 -> 52 %, NEES_h
    /// 1.45 -> 1.35; S7 INS + network under 10 m 71 -> 100 %, NEES_h 0.76 both; with the
    /// constraints 99 -> 95 %, HRMSE 84.5 -> 82.6 m, NEES_h 0.86 -> 0.88.
    pub fn platform_requires_periodic(vehicle: Option<Vehicle>) -> bool {
        vehicle != Some(Vehicle::Ground)
    }
}

impl Validate for NavigatorConfig {
    fn check(&self, p: &mut Problems) {
        p.positive("gnss_timeout_s", self.gnss_timeout_s);
        p.positive("max_h_acc_m", self.max_h_acc_m);
        p.non_negative("heading_sigma_deg", self.heading_sigma_deg);
        p.non_negative("window_phase_s", self.window_phase_s);
        p.non_negative("gap_accel_m_s2", self.gap_accel_m_s2);
        p.non_negative("gap_rate_deg_s", self.gap_rate_deg_s);
        p.non_negative("max_delay_s", self.max_delay_s);
        p.within("max_delay_s", self.max_delay_s, 0.0, 2.0);
        p.nested("network", &self.network);
        p.nested("network_error", &self.network_error);
        p.nested("periodicity", &self.periodicity);
        p.nested("ood_gate", &self.ood_gate);
    }
}

/// Transitions kept for a caller that does not drain them.
pub const MAX_QUEUED_TRANSITIONS: usize = 64;

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Transition {
    pub t: f64,
    pub from: Mode,
    pub to: Mode,
    pub reason: String,
}

/// Counters for reports and the daemon's health line.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct NavStats {
    pub gnss_fused: u64,
    pub gnss_rejected: u64,
    pub gnss_poor: u64,
    pub gnss_resets: u64,
    pub windows: u64,
    pub network_updates: u64,
    pub network_rejected: u64,
    pub network_errors: u64,
    /// Windows that ended while network updates were wanted, and how many the periodicity gate let through.
    pub periodic_checks: u64,
    pub periodic_fired: u64,
    /// Windows the OOD gate scored (where the model has statistics): admitted on their score,
    /// handed to the periodicity detector, refused as out of distribution.
    pub ood_admitted: u64,
    pub ood_asked_detector: u64,
    pub ood_refused: u64,
    /// Windows far out that the OOD gate (and, with `far_needs_detector`, the periodicity
    /// detector) let through at an inflated variance (`far_variance_scale`); the learnt gate may
    /// still keep them out, as it may the admitted ones.
    pub ood_inflated: u64,
    pub heading_updates: u64,
    pub imu_refused: u64,
    /// Receiver velocities fused, rejected by their gate, and refused as unusable (non-finite,
    /// a zero or absent accuracy).
    pub gnss_vel_fused: u64,
    pub gnss_vel_rejected: u64,
    pub gnss_vel_invalid: u64,
    /// Runs of refused receiver velocities ended by a re-anchoring on the velocity (also in
    /// `gnss_vel_fused`).
    pub gnss_vel_reanchored: u64,
    /// Σ of the receiver velocities' normalised innovation squared, fused and rejected (how well
    /// the INS agrees with the receiver: the smoothed labels' IMU-to-receiver time shift).
    pub gnss_vel_nis_sum: f64,
    /// GNSS re-anchorings during the recovery after an outage (also in `gnss_resets`).
    pub gnss_recovery_resets: u64,
    /// Network updates whose weight the step rule reduced (also in `network_updates`).
    pub network_deweighted: u64,
    /// GNSS-aided windows fused to learn the network's error states; outage windows refused
    /// because the network's agreement with GNSS did not earn it trust.
    pub network_learned: u64,
    pub network_untrusted: u64,
    /// GNSS-aided windows not learnt from because the aided INS did not yet know their
    /// displacement well enough (`network_error.learn_ins_ratio`).
    pub network_not_learnt: u64,
    /// Barometer samples received; fused; rejected by the gate; bias (re-)anchorings (the first
    /// sample, and a jump that persisted); refused as non-finite or out of range; as frozen.
    pub baro_samples: u64,
    pub baro_fused: u64,
    pub baro_rejected: u64,
    pub baro_bias_sets: u64,
    pub baro_invalid: u64,
    pub baro_frozen: u64,
    pub constraints: ConstraintStats,
    /// Fixes and headings fused at an earlier state than the current one, and those refused as
    /// older than the history ([`NavigatorConfig::max_delay_s`]).
    pub delayed_fused: u64,
    pub too_old: u64,
    /// The factor the last outage's covariance was scaled by
    /// ([`crate::nav::config::OutageInflation::match_innovations_s`]; 0 if none).
    pub outage_covariance_scale: f64,
}

/// One window as the network takes it.
type NetworkInput = [[f32; WINDOW]; 6];

/// A complete window waiting for the network.
struct Pending {
    input: Box<NetworkInput>,
    /// What its update is for (None: not fused).
    role: Option<WindowRole>,
    /// Whether the constraints see it ([`ConstraintAiding::on_network`]): not for a window
    /// queued only for the log.
    constraints: bool,
    /// With the log: the window's span and, if a gate kept it out, why.
    log: Option<(f64, f64, Option<WindowFate>)>,
    /// The factor on the network's variance the OOD gate set (1: none).
    var_scale: f64,
}

/// A second re-anchoring this soon after one is a GNSS jump's return, s (a jump lasts seconds;
/// the soak's longest is 10 s).
const JUMP_RETURN_S: f64 = 30.0;

/// A refused fix whose horizontal residual differs from that of the fused fix ending its run by
/// more than this (χ², 2 dof, 99.9 %, against the two fixes' noise) was the receiver's jump.
const RETURN_CHI2_2D: f64 = 13.82;

pub struct Navigator {
    cfg: NavigatorConfig,
    est: EstimatorConfig,
    origin: Origin,
    regressor: Option<Box<dyn Regressor>>,
    imu_id: Option<u32>,
    ekf: Option<Ekf>,
    mode: Mode,
    gnss: GnssAiding,
    baro: BaroAiding,
    heading: HeadingAiding,
    history: History,
    network: NetworkAiding,
    constraints: ConstraintAiding,
    periodic: PeriodicityDetector,
    /// The OOD distances of the latest windows (with the gate on and a model that scores).
    recent_ood: RecentDistances,
    window: Vec<ImuSample>,
    next_window_t: Option<f64>,
    /// The last heading taken (what the paper's dead reckoning uses).
    last_heading: Option<f64>,
    /// A complete window waiting for the network.
    pending: Option<Pending>,
    /// The outage windows' fates, when kept ([`Navigator::with_window_log`]).
    window_log: Option<Vec<WindowRecord>>,
    last_good_fix_t: f64,
    /// Since when the filter is GNSS-aided without a break (the network's error is learnt only
    /// after `network_error.learn_after_s` of it, and where `learn_ins_ratio` lets it).
    aided_since: f64,
    /// Time of the last fix good enough to be tried (fused or not).
    last_usable_fix_t: f64,
    /// The latest propagated sample's measured rate: what swings the GNSS antenna about the IMU
    /// ([`GnssAiding::update_velocity`]).
    last_w_b: Vec3,
    /// Whether this outage's inflation was applied ([`Navigator::begin_outage`]).
    outage_inflated: bool,
    /// This outage's heading-chord floor, from its loss on (None: off for the platform, or no
    /// outage; [`crate::nav::config::OutageInflation::heading_chord_floor`]).
    heading_chord: Option<HeadingChord>,
    heading_chord_on: bool,
    /// (fix time, excess ratio k = (|y_h|² − R_h)/σ_h²) of the recent GNSS fixes tried, for the
    /// covariance matching at the loss ([`crate::nav::config::OutageInflation::match_innovations_s`]).
    innovations: std::collections::VecDeque<(f64, f64)>,
    /// The refused run the last re-anchoring took out of `innovations`, with that re-anchoring's
    /// time: a GNSS jump, if a second re-anchoring (its return) follows within
    /// [`JUMP_RETURN_S`]; else the evidence of an overconfident filter, counted again when an
    /// outage begins.
    suspect: (f64, Vec<(f64, f64)>),
    /// Time of the first fix of the current run of refused fixes (None: the last was taken).
    refused_since: Option<f64>,
    /// The current refused run's fixes: (time, horizontal residual, h_acc²), for the fused fix
    /// that may end it ([`Navigator::drop_returned_jump`]).
    refused_run: Vec<(f64, nalgebra::Vector2<f64>, f64)>,
    stats: NavStats,
    /// Transitions not yet drained by [`Navigator::poll_transition`] (bounded: a caller that never
    /// drains keeps the latest [`MAX_QUEUED_TRANSITIONS`]).
    transitions: std::collections::VecDeque<Transition>,
}

impl Navigator {
    pub fn new(
        cfg: NavigatorConfig,
        est: EstimatorConfig,
        origin: Origin,
        regressor: Option<Box<dyn Regressor>>,
        imu_id: Option<u32>,
    ) -> Self {
        let mut cfg = cfg;
        if cfg.network_use == NetworkUse::Outages {
            cfg.network.variance_scale *= est.outage.network_variance_scale;
        }
        // The daemon refuses a contradiction at start-up; anywhere else it leaves the constraints off.
        let vehicle = Vehicle::resolve(est.vehicle, regressor.as_ref().and_then(|r| r.platform()))
            .unwrap_or_else(|e| {
                tracing::error!(error = %e, "motion constraints off");
                None
            });
        // The network's frame and variance: as configured, else as its metadata says, else its
        // platform's (the car's labels are chords; its variance was fitted in-sample). The
        // daemon refuses a configured frame the metadata contradicts; anywhere else the
        // configured one stands.
        let output = regressor.as_ref().map(|r| r.output()).unwrap_or_default();
        if let Err(e) = cfg.network.frame_conflict(output) {
            tracing::error!(error = %e, "the configured frame stands");
        }
        cfg.network = cfg.network.for_model(vehicle, output);
        cfg.require_periodic
            .get_or_insert(NavigatorConfig::platform_requires_periodic(vehicle));
        // The IMU's noise profile is the platform's (a car's DOT vibrates less than a quadrotor's).
        let mut est = est;
        est.imu = est.imu.for_vehicle(vehicle);
        // The floor's premise is a track that is right in the body's frame, which the network's
        // displacement measures, and so does a ground vehicle's non-holonomic constraint (its
        // velocity along the nose: the INS's track turns with the heading error). The INS alone
        // drifts in every direction (its error is not a chord), and its covariance covers that
        // without the floor (car S7 INS alone NEES_h 1.16 on the training missions, 0.66 with
        // it). With the constraint alone the linear P, built about one wrong heading, covers
        // the chord across the track but not its (1 − cos δψ) along it: car S7 INS +
        // constraints on h, j-n (3 draws) NEES_h 2.15, 3.65 from 120 s on and up to 54 in a
        // run whose σ_ψ was 60° (`OUTAGE_TRACE=1 cargo run --example outage_nees_diag`), 0.40
        // with it (held out, i, o, b, c, 20 draws, run once after: 5.17 -> 0.99). The paper's update (an absolute position of fixed σ) stays the paper's: a
        // wider P_h moved its estimate (car S6 paper's method, 20 s median 8.9 -> 15.8 m).
        let body_frame_track = regressor.is_some()
            || (vehicle == Some(Vehicle::Ground) && est.constraints.nhc_in_outages());
        let heading_chord_on = est.outage.heading_chord_floor.applies(vehicle)
            && body_frame_track
            && cfg.update_model == UpdateModel::Displacement;
        Self {
            constraints: ConstraintAiding::new(est.constraints, vehicle),
            gnss: est.gnss_aiding(),
            baro: BaroAiding::new(est.baro),
            heading: HeadingAiding::new(cfg.heading_sigma_deg, HeadingRate::default()),
            network: {
                let n = NetworkAiding::new(cfg.network, cfg.update_model);
                match cfg.network_error.enabled && cfg.network_use == NetworkUse::Outages {
                    true => n.with_error_states(cfg.network_error),
                    false => n,
                }
            },
            history: History::new(cfg.max_delay_s),
            periodic: PeriodicityDetector::new(cfg.periodicity),
            recent_ood: RecentDistances::default(),
            cfg,
            est,
            origin,
            regressor,
            imu_id,
            ekf: None,
            mode: Mode::Initialising,
            window: Vec::with_capacity(WINDOW),
            next_window_t: None,
            last_heading: None,
            pending: None,
            window_log: None,
            last_good_fix_t: f64::NEG_INFINITY,
            aided_since: f64::INFINITY,
            last_usable_fix_t: f64::NEG_INFINITY,
            last_w_b: Vec3::zeros(),
            outage_inflated: false,
            heading_chord: None,
            heading_chord_on,
            innovations: std::collections::VecDeque::new(),
            suspect: (f64::NEG_INFINITY, Vec::new()),
            refused_since: None,
            refused_run: Vec::new(),
            stats: NavStats::default(),
            transitions: std::collections::VecDeque::new(),
        }
    }

    /// Keep the fate of every window the network was wanted for ([`Navigator::window_log`]):
    /// the gated ones are then run through the network too, for the record only (the filter
    /// sees what it would have without the log).
    pub fn with_window_log(mut self) -> Self {
        self.window_log = Some(Vec::new());
        self
    }

    /// The learnt gate's measure so far, with error states: the R inflation λ, the learning
    /// windows it is measured over, and the learnt error in prior σ (None before the filter).
    pub fn network_agreement(&self) -> Option<(f64, usize, Option<f64>)> {
        let a = self.network.agreement()?;
        let e = self.ekf.as_ref()?.network_error();
        let sigmas = e.map(|e| self.cfg.network_error.error_sigmas(&e));
        Some((a.inflation(), a.windows(), sigmas))
    }

    /// The windows' fates so far, when kept.
    pub fn window_log(&self) -> Option<&[WindowRecord]> {
        self.window_log.as_deref()
    }

    /// Which headings [`Navigator::on_heading`] takes (before [`Navigator::initialise`]; the
    /// default is the daemon's rule at the network's IMU rate).
    pub fn with_heading_rate(mut self, rate: HeadingRate) -> Self {
        self.heading = HeadingAiding::new(self.cfg.heading_sigma_deg, rate);
        self
    }

    /// Start from a known state (as aided as a GNSS fix).
    pub fn initialise(&mut self, state: NavState) {
        let mut ekf = Ekf::new(
            state,
            &self.est.initial_sigma(),
            self.est.imu.process_noise(),
        );
        ekf.max_step_sigmas = self.est.max_step_sigmas;
        if self.regressor.is_some() {
            self.network.reset(&mut ekf, self.origin.to_ned(&state.pos));
        }
        self.history.clear();
        self.history.record(&ekf, None);
        self.ekf = Some(ekf);
        self.last_good_fix_t = state.t;
        self.last_usable_fix_t = state.t;
        self.outage_inflated = false;
        self.heading_chord = None;
        self.innovations.clear();
        self.suspect = (f64::NEG_INFINITY, Vec::new());
        self.refused_since = None;
        self.refused_run.clear();
        self.heading.reset(state.t);
        self.constraints.reset(state.t);
        self.set_mode(state.t, Mode::GnssAided, "initialised from a known state");
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }
    /// Keep each propagation for a smoother ([`crate::nav::smoother`]).
    pub fn record_priors(&mut self) {
        if let Some(e) = self.ekf.as_mut() {
            e.record_prior = true;
        }
    }
    pub fn ekf(&self) -> Option<&Ekf> {
        self.ekf.as_ref()
    }
    pub fn stats(&self) -> &NavStats {
        &self.stats
    }
    /// The oldest mode transition not yet taken (each is also logged when it happens).
    pub fn poll_transition(&mut self) -> Option<Transition> {
        self.transitions.pop_front()
    }
    /// Current position in NED metres about the origin.
    pub fn position_ned(&self) -> Option<Vec3> {
        self.ekf
            .as_ref()
            .map(|e| self.origin.to_ned(&e.state().pos))
    }

    fn set_mode(&mut self, t: f64, to: Mode, reason: &str) {
        if to != self.mode {
            tracing::info!(
                t,
                from = self.mode.describe(),
                to = to.describe(),
                reason,
                "navigator mode"
            );
            if self.transitions.len() >= MAX_QUEUED_TRANSITIONS {
                self.transitions.pop_front();
            }
            self.transitions.push_back(Transition {
                t,
                from: self.mode,
                to,
                reason: reason.to_string(),
            });
            self.mode = to;
            if to == Mode::GnssAided {
                self.aided_since = t;
            }
        }
    }

    /// An outage: no usable fix for [`crate::nav::config::OutageInflation::begin_after_s`] after
    /// GNSS was fused (a gap, not a run of refused fixes, which S1/S5 see between their 1-Hz
    /// fixes: the paper's figures keep their model; and before the navigator's own timeout, which
    /// the covariance must not wait for). From here to the next usable fix the model is inflated
    /// ([`crate::nav::config::OutageInflation`]): the process noise scaled, and the attitude and
    /// biases widened by the errors the aided filter could not see.
    fn begin_outage(&mut self) {
        let o = self.est.outage;
        let Some(ekf) = self.ekf.as_mut() else { return };
        self.outage_inflated = true;
        // A run of refused fixes going on within JUMP_RETURN_S of the last re-anchoring may be
        // a GNSS jump's return, which its own re-anchoring will mark (both runs dropped, as in
        // `on_gnss`): until then neither run is counted, and the suspect one is kept for it.
        // Counted here, a jump's return refused when a fix came late (soak --s7, segment 37:
        // 1.8 s between two fixes) scaled the covariance by k = 166 and, the return then kept as
        // suspect, by 55 at the outage 2 s later: the accelerometer bias came out of it at
        // (2.8, 2.7) m/s² (0.1 elsewhere in the soak) with a claimed σ of 0.2–0.3, the tilt
        // offsetting it; the reboot's attitude reset took the tilt from the autopilot and left
        // that bias to drive the velocity off at ~3 m/s² (segment 38: 23.4 m). A refused run
        // with no re-anchoring before it still counts (an overconfident filter's: inflate).
        let returning = self
            .refused_since
            .filter(|t0| t0 - self.suspect.0 <= JUMP_RETURN_S);
        let suspect = match returning {
            Some(_) => Vec::new(),
            None => std::mem::take(&mut self.suspect).1,
        };
        let since = self.last_usable_fix_t - o.match_innovations_s;
        let ks: Vec<f64> = (self.innovations.iter())
            .filter(|(t, _)| returning.is_none_or(|t0| *t < t0))
            .chain(suspect.iter().filter(|(t, _)| *t >= since))
            .map(|(_, k)| *k)
            .collect();
        if o.match_innovations_s > 0.0 && !ks.is_empty() {
            let n = ks.len() as f64;
            let k = ks.iter().sum::<f64>() / n;
            if k > 1.0 {
                tracing::info!(
                    t = ekf.state().t,
                    k,
                    fixes = n,
                    "outage: covariance scaled by the fixes' innovations"
                );
                ekf.scale_covariance(k);
                self.stats.outage_covariance_scale = k;
            }
        }
        ekf.set_noise(self.est.imu.process_noise().scaled(o.process_noise_scale));
        ekf.dead_reckoning = o.consider_unobservable;
        self.heading_chord = self.heading_chord_on.then(HeadingChord::default);
        ekf.widen(0.0, 0.0, o.attitude_sigma_deg.to_radians());
        ekf.widen_biases(
            o.accel_bias_sigma_m_s2,
            o.gyro_bias_sigma_deg_s.to_radians(),
        );
    }

    fn network_wanted(&self) -> bool {
        match self.cfg.network_use {
            NetworkUse::Off => false,
            NetworkUse::Outages => self.mode == Mode::DeadReckoning,
            NetworkUse::Always => self.mode != Mode::Initialising,
        }
    }

    /// The IMU was silent until `t`, the time of the next sample (a dropout, a link drop, a
    /// reboot): coast across the silence and widen the state by the motion that may have happened
    /// meanwhile, so that the next fixes are fused rather than refused. The attitude is best
    /// restored from the autopilot's own ([`Navigator::reset_attitude`]) when it has one.
    pub fn bridge_gap(&mut self, t: f64) {
        let Some(ekf) = self.ekf.as_mut() else { return };
        let gap_s = t - ekf.state().t;
        if !(gap_s.is_finite() && gap_s > 0.0) {
            return;
        }
        let (a, w) = (
            self.cfg.gap_accel_m_s2,
            self.cfg.gap_rate_deg_s.to_radians(),
        );
        ekf.coast(t);
        ekf.widen(0.5 * a * gap_s * gap_s, a * gap_s, (w * gap_s).min(0.5));
        // A window cannot span it.
        self.window.clear();
        self.next_window_t = None;
        tracing::debug!(gap_s, "IMU gap: coasted, state uncertainty widened");
    }

    /// Take the attitude from an independent estimate (the autopilot's AHRS) with the configured
    /// initial tilt and heading uncertainty.
    pub fn reset_attitude(&mut self, att: Euler) {
        let sigma = self.est.initial_sigma().att;
        if let Some(ekf) = self.ekf.as_mut() {
            ekf.reset_attitude(att.to_quat(), &sigma);
        }
    }

    /// Feed one IMU sample (FRD/SI, seconds).
    pub fn on_imu(&mut self, s: &ImuSample) {
        self.on_imu_deferred(s);
        self.run_network();
    }

    /// [`Navigator::on_imu`] without running the network on a window this sample completes: it
    /// is queued for [`Navigator::run_network`], so that a caller can send the estimate of this
    /// sample first (the network's update then shows in the next one).
    pub fn on_imu_deferred(&mut self, s: &ImuSample) {
        let Some(ekf) = self.ekf.as_mut() else { return };
        let before = ekf.state().t;
        if ekf.propagate(s).is_err() {
            self.stats.imu_refused += 1;
            return;
        }
        if let Some(hc) = &mut self.heading_chord {
            // The increment the estimate travelled in this step, under the heading uncertainty
            // it had.
            let dt = ekf.state().t - before;
            let dr = ekf.state().v_n.xy() * dt;
            hc.step(dr, ekf.covariance()[(IE + 2, IE + 2)]);
            ekf.floor_horizontal_position(&hc.bound());
        }
        self.history.record(ekf, Some(s));
        self.last_w_b = s.w_b;
        self.periodic.push(s);
        if self.mode == Mode::GnssAided && s.t - self.last_good_fix_t > self.cfg.gnss_timeout_s {
            let why = format!("no good GNSS fix for {:.1} s", s.t - self.last_good_fix_t);
            self.set_mode(s.t, Mode::DeadReckoning, &why);
        }
        let begin_after = self.est.outage.begin_after_s.min(self.cfg.gnss_timeout_s);
        // A filter started from a known state that no fix ever aided is in an outage too, once
        // the navigator declares dead reckoning (S4: the network from the start): its heading
        // is as unobservable to the network's windows as after a loss, and an EKF that lets
        // them correct it turns every lateral residual into heading. S4 ours, car training
        // missions h, j-n (1 draw): 54.2 -> 49.0 m, NEES_h 51.8 -> 0.41 (S3 47.75); quadrotor
        // sample: 9.63 -> 9.56 m, NEES_h 10.8 -> 3.67. The paper's update keeps the paper's S4.
        let outage_begun = self.stats.gnss_fused > 0
            || (self.mode == Mode::DeadReckoning
                && self.cfg.update_model == UpdateModel::Displacement);
        if !self.outage_inflated && outage_begun && s.t - self.last_usable_fix_t > begin_after {
            self.begin_outage();
        }
        if let Some(ekf) = self.ekf.as_mut() {
            let dr = self.mode == Mode::DeadReckoning;
            let aided = self.mode == Mode::GnssAided && !self.outage_inflated;
            self.constraints
                .on_imu(ekf, s, dr, aided, &mut self.stats.constraints);
        }
        if self.regressor.is_some() {
            self.window_step(s);
        }
    }

    fn window_step(&mut self, s: &ImuSample) {
        if self.window.is_empty() {
            let phase = self.cfg.window_phase_s;
            let next = *self
                .next_window_t
                .get_or_insert_with(|| ((s.t - phase) - 1e-6).ceil() + phase);
            if s.t < next - 0.5 / crate::mqn::window::RATE_HZ {
                return;
            }
            let Some(ekf) = self.ekf.as_mut() else { return };
            let anchored = self.mode == Mode::GnssAided;
            self.network
                .start_window(ekf, &self.origin, self.last_heading, anchored);
            self.next_window_t = Some(next + 1.0);
        } else if s.t - self.window[self.window.len() - 1].t > 1.5 / crate::mqn::window::RATE_HZ {
            // A gap inside the window: it no longer is 120 consecutive samples.
            self.window.clear();
            self.next_window_t = None;
            self.recent_ood.clear();
            return;
        }
        self.window.push(*s);
        if self.window.len() < WINDOW {
            return;
        }
        self.stats.windows += 1;
        let input = window::pack(&self.window);
        let span = (self.window[0].t, self.window[WINDOW - 1].t);
        self.window.clear();
        self.score_ood(&input);
        let (role, gated, var_scale) = match self.window_role() {
            Ok((role, k)) => (role, None, k),
            Err(fate) => (None, Some(fate), 1.0),
        };
        let constraints = role.is_some()
            || self
                .constraints
                .wants_windows(self.mode == Mode::DeadReckoning);
        let log = (self.window_log.is_some() && (gated.is_some() || role == Some(WindowRole::Aid)))
            .then_some((span.0, span.1, gated));
        if constraints || log.is_some() {
            self.pending = Some(Pending {
                input: Box::new(input),
                role,
                constraints,
                log,
                var_scale,
            });
        }
    }

    /// What a window that just ended is for: aiding where the network is wanted and its gates
    /// (periodicity, the learnt agreement) let it in; else, with error states while GNSS aids,
    /// learning them; with the factor on the network's variance the OOD gate set. Err: wanted,
    /// and kept out by the gate named.
    fn window_role(&mut self) -> Result<(Option<WindowRole>, f64), WindowFate> {
        if self.network_wanted() {
            let k = self.motion_gate()?;
            let trust = self.ekf.as_ref().map(|e| self.network.trust(e));
            return match trust {
                Some(Trust::Trusted) => Ok((Some(WindowRole::Aid), k)),
                Some(Trust::Disagrees) => Err(self.untrusted(WindowFate::Agreement)),
                Some(Trust::ErrorOutOfBounds) | None => Err(self.untrusted(WindowFate::ErrorBound)),
            };
        }
        let t = self.ekf.as_ref().map_or(f64::NAN, |e| e.state().t);
        let settled = t - self.aided_since >= self.cfg.network_error.learn_after_s;
        let learn = self.network.learns() && self.mode == Mode::GnssAided && settled;
        Ok((learn.then_some(WindowRole::Learn), 1.0))
    }

    /// A window the learnt gate kept out, counted.
    fn untrusted(&mut self, fate: WindowFate) -> WindowFate {
        self.stats.network_untrusted += 1;
        fate
    }

    /// Whether the window's motion is one the network can be trusted on: the OOD score of the
    /// latest windows where the model has statistics and the gate is on, the periodicity
    /// detector for the windows it leaves undecided (and for every window otherwise), counted.
    /// Ok: admitted, with the factor on the network's variance.
    fn motion_gate(&mut self) -> Result<f64, WindowFate> {
        let d = self.recent_ood.mean();
        match d.map(|d| self.cfg.ood_gate.decide(d)) {
            Some(OodDecision::Admit) => {
                self.stats.ood_admitted += 1;
                return Ok(1.0);
            }
            Some(OodDecision::Inflate(k)) => {
                if self.cfg.ood_gate.far_needs_detector
                    && self.requires_periodic()
                    && !self.periodic_gate()
                {
                    return Err(WindowFate::Periodicity);
                }
                self.stats.ood_inflated += 1;
                return Ok(k);
            }
            Some(OodDecision::Refuse) => {
                self.stats.ood_refused += 1;
                return Err(WindowFate::OutOfDistribution);
            }
            Some(OodDecision::AskDetector) => self.stats.ood_asked_detector += 1,
            None => {}
        }
        if self.requires_periodic() && !self.periodic_gate() {
            return Err(WindowFate::Periodicity);
        }
        Ok(1.0)
    }

    /// Every window's OOD distance, with the gate on, aided or not: at the loss, the gate has
    /// the motion just before it.
    fn score_ood(&mut self, input: &NetworkInput) {
        if !self.cfg.ood_gate.enabled {
            return;
        }
        let d = self
            .regressor
            .as_ref()
            .and_then(|r| r.ood_distance(input, self.imu_id));
        match d {
            Some(d) => self.recent_ood.push(d, self.cfg.ood_gate.windows),
            None => self.recent_ood.clear(),
        }
    }

    /// Whether the periodicity detector gates the network (the platform's where unset; set by
    /// [`Navigator::new`]).
    fn requires_periodic(&self) -> bool {
        self.cfg.require_periodic.unwrap_or(true)
    }

    /// The periodicity gate, counted.
    fn periodic_gate(&mut self) -> bool {
        self.stats.periodic_checks += 1;
        let fired = self.periodic.check();
        self.stats.periodic_fired += u64::from(fired);
        fired
    }

    /// Run the network on the window queued by [`Navigator::on_imu_deferred`], if any, and
    /// update the filter with it.
    pub fn run_network(&mut self) {
        let Some(Pending {
            input,
            role,
            constraints,
            log,
            var_scale,
        }) = self.pending.take()
        else {
            return;
        };
        let Some(regressor) = self.regressor.as_ref() else {
            return;
        };
        let pred = match regressor.predict(&input, self.imu_id) {
            Ok(p) => Prediction {
                var_h: p.var_h.map(|v| v * var_scale),
                ..p
            },
            Err(e) => {
                self.stats.network_errors += 1;
                tracing::warn!(error = %e, "network inference failed");
                if let (Some(w), Some((t_a, t_b, gated))) = (self.window_log.as_mut(), log) {
                    let fate = gated.unwrap_or(WindowFate::Refused);
                    w.push(WindowRecord {
                        t_a,
                        t_b,
                        disp_h: None,
                        fate,
                    });
                }
                return;
            }
        };
        let Some(ekf) = self.ekf.as_mut() else { return };
        let deweighted = ekf.stats().step_deweighted;
        let mut role = role;
        let mut ins_share = None;
        if role == Some(WindowRole::Learn) {
            let (ok, share) = self.network.can_learn(ekf, &pred);
            ins_share = share;
            if !ok {
                self.stats.network_not_learnt += 1;
                role = None;
            }
        }
        let outcome = role.map(|r| self.network.update(ekf, &self.origin, &pred, r));
        if role == Some(WindowRole::Learn) {
            if matches!(outcome, Some(UpdateOutcome::Accepted { .. })) {
                self.stats.network_learned += 1;
            }
            let a = self.network.agreement();
            tracing::debug!(
                t = ekf.state().t,
                ?outcome,
                inflation = a.map(|a| a.inflation()),
                ins_share,
                error = ?ekf.network_error(),
                "network window learnt against GNSS-aided motion"
            );
        }
        // A learning window is no aiding update: the constraints see it as one not wanted.
        let outcome = outcome.filter(|_| role == Some(WindowRole::Aid));
        let fate = match outcome {
            Some(UpdateOutcome::Accepted { .. }) => {
                self.stats.network_updates += 1;
                if ekf.stats().step_deweighted > deweighted {
                    self.stats.network_deweighted += 1;
                    tracing::debug!(
                        t = ekf.state().t,
                        "network window moved the pose beyond its covariance: down-weighted"
                    );
                    WindowFate::Deweighted
                } else {
                    WindowFate::Used
                }
            }
            Some(UpdateOutcome::Rejected { .. }) => {
                self.stats.network_rejected += 1;
                WindowFate::Refused
            }
            Some(UpdateOutcome::Invalid) => {
                self.stats.network_errors += 1;
                WindowFate::Refused
            }
            None => WindowFate::Refused,
        };
        if let (Some(w), Some((t_a, t_b, gated))) = (self.window_log.as_mut(), log) {
            w.push(WindowRecord {
                t_a,
                t_b,
                disp_h: pred.disp_h,
                fate: gated.unwrap_or(fate),
            });
        }
        if !constraints {
            return;
        }
        // A distance-only network has no variance head: the paper's fixed 1-σ.
        let var_fwd = match pred.var_h {
            Some(_) => self.cfg.network.covariance(&pred)[(0, 0)],
            None => self.cfg.network.paper_sigma_h_m.powi(2),
        };
        let dr = self.mode == Mode::DeadReckoning;
        self.constraints.on_network(
            ekf,
            &pred,
            var_fwd,
            outcome,
            dr,
            &mut self.stats.constraints,
        );
    }

    /// Feed one GNSS fix (the filter must have seen the IMU up to the fix time; an older fix is
    /// fused at its own time, [`NavigatorConfig::max_delay_s`]).
    pub fn on_gnss(&mut self, fix: &GnssFix) {
        if self.ekf.is_none() {
            return;
        }
        if !(fix.h_acc.is_finite()
            && fix.h_acc <= self.cfg.max_h_acc_m
            && fix.v_acc.is_finite()
            && fix.p_n.iter().all(|x| x.is_finite()))
        {
            self.stats.gnss_poor += 1;
            return;
        }
        let Some(past) = self.history_at(fix.t) else {
            return;
        };
        let residual = self.record_innovation(fix);
        let Some(ekf) = self.ekf.as_mut() else { return };
        // An outage is a gap in the usable fixes (not a run of refused ones: that is the jump
        // rule's case, and must not open the recovery's wider acceptance).
        if fix.t - self.last_usable_fix_t > self.cfg.gnss_timeout_s {
            self.gnss.begin_recovery(ekf, fix.t);
        }
        self.last_usable_fix_t = fix.t;
        if self.outage_inflated {
            self.outage_inflated = false;
            self.heading_chord = None;
            ekf.set_noise(self.est.imu.process_noise());
            ekf.dead_reckoning = false;
        }
        let outcome = self.gnss.update_at(ekf, &self.origin, fix, past.as_ref());
        tracing::debug!(t = fix.t, ?outcome, "GNSS fix");
        match outcome {
            GnssOutcome::Fused { .. } => {
                self.stats.gnss_fused += 1;
                self.refused_since = None;
                self.drop_returned_jump(fix, residual);
                self.last_good_fix_t = fix.t;
                self.set_mode(fix.t, Mode::GnssAided, "good GNSS fixes");
            }
            GnssOutcome::Reset | GnssOutcome::Recovered => {
                self.stats.gnss_resets += 1;
                self.last_good_fix_t = fix.t;
                // The run of refused fixes this re-anchoring ends (and its own fix) measured
                // either a GNSS jump or an overconfident filter. A jump (30 m off) counted in
                // the covariance matching scaled the whole covariance of the next outage by
                // k ≈ 150 (soak --s7): attitude, biases and the barometer's bias with it
                // (re-anchored 248 m off), and the filter diverged for minutes. A jump returns:
                // a second re-anchoring soon after marks both runs as one and drops them. A run
                // not followed by one is an overconfident filter's, and counts again when an
                // outage begins (dropped, the sample's S7 INS-alone NEES rose 2.9 -> 3.6).
                let since = self.refused_since.take().unwrap_or(fix.t);
                self.refused_run.clear();
                let run: Vec<(f64, f64)> = (self.innovations.iter())
                    .filter(|(t, _)| *t >= since)
                    .copied()
                    .collect();
                self.innovations.retain(|(t, _)| *t < since);
                self.suspect = if fix.t - self.suspect.0 <= JUMP_RETURN_S {
                    (f64::NEG_INFINITY, Vec::new())
                } else {
                    (fix.t, run)
                };
                let why = if outcome == GnssOutcome::Recovered {
                    self.stats.gnss_recovery_resets += 1;
                    "re-anchored on a GNSS fix consistent with the outage's uncertainty"
                } else {
                    "re-anchored on GNSS after persistent rejections"
                };
                self.set_mode(fix.t, Mode::GnssAided, why);
            }
            GnssOutcome::Rejected { .. } => {
                self.stats.gnss_rejected += 1;
                self.refused_since.get_or_insert(fix.t);
                if let Some(y) = residual {
                    // Bounded as `innovations` is (a long `reset_after_s` must not grow it).
                    let oldest = fix.t - self.est.outage.match_innovations_s;
                    self.refused_run.retain(|(t, ..)| *t >= oldest);
                    self.refused_run.push((fix.t, y, fix.h_acc * fix.h_acc));
                }
            }
            GnssOutcome::Invalid => self.stats.gnss_poor += 1,
        }
        // The velocity at the fix time too, against the past state as the position update left it.
        let Some(ekf) = self.ekf.as_mut() else { return };
        let past = self.history.at(ekf, fix.t).ok().flatten();
        match self
            .gnss
            .update_velocity(ekf, fix, past.as_ref(), &self.last_w_b)
        {
            None => {}
            Some(VelocityOutcome::Fused { nis }) => {
                self.stats.gnss_vel_fused += 1;
                self.stats.gnss_vel_nis_sum += nis;
            }
            Some(VelocityOutcome::Rejected { nis }) => {
                self.stats.gnss_vel_rejected += 1;
                self.stats.gnss_vel_nis_sum += nis;
                tracing::debug!(t = fix.t, nis, "GNSS velocity rejected by its gate");
            }
            Some(VelocityOutcome::Reanchored { nis }) => {
                self.stats.gnss_vel_fused += 1;
                self.stats.gnss_vel_reanchored += 1;
                self.stats.gnss_vel_nis_sum += nis;
                tracing::info!(
                    t = fix.t,
                    nis,
                    "GNSS velocity refused for reset_after_s: the filter's velocity and tilt widened, re-anchored on it"
                );
            }
            Some(VelocityOutcome::Invalid) => {
                self.stats.gnss_vel_invalid += 1;
                tracing::warn!(t = fix.t, vel = ?fix.vel, "GNSS velocity refused: non-finite or without a usable accuracy");
            }
        }
    }

    /// The fix's horizontal innovation against the prior, as the excess ratio
    /// k = (|y_h|² − R_h)/σ_h² (E k = 1 for a consistent filter), kept for
    /// [`crate::nav::config::OutageInflation::match_innovations_s`] s. The prior is the current estimate taken back
    /// to the fix time at its velocity (the fix is at most `max_delay_s` old).
    /// Returns the horizontal residual (None: no matching).
    fn record_innovation(&mut self, fix: &GnssFix) -> Option<nalgebra::Vector2<f64>> {
        let window = self.est.outage.match_innovations_s;
        let ekf = self.ekf.as_ref()?;
        if window <= 0.0 {
            return None;
        }
        let st = ekf.state();
        let p = ekf.covariance();
        let prior = self.origin.to_ned(&st.pos) - st.v_n * (st.t - fix.t);
        let y = (fix.p_n - prior).xy();
        let var_h = p[(IP, IP)] + p[(IP + 1, IP + 1)];
        let k = (y.norm_squared() - 2.0 * fix.h_acc * fix.h_acc) / var_h;
        let usable = k.is_finite() && var_h > 0.0;
        if usable {
            self.innovations.push_back((fix.t, k));
        }
        while self
            .innovations
            .front()
            .is_some_and(|(t, _)| *t < fix.t - window)
        {
            self.innovations.pop_front();
        }
        usable.then_some(y)
    }

    /// A fused fix ends a run of refused ones: each refused fix whose residual differs from
    /// this fix's by more than the two fixes' noise ([`RETURN_CHI2_2D`]) was the receiver's
    /// jump, not the filter's error (over a run of seconds the filter's error is common to both
    /// residuals and cancels in their difference), and leaves the covariance matching. A refused
    /// fix that agrees with the fix after it showed the filter's own error: it still counts (an
    /// overconfident filter must be inflated). Counted, a 2.5-s jump of 30 m (soak --s7: two fixes
    /// refused at t = 2806–2807 s, 31 m off, the next 3.5 m) scaled the covariance by k = 33 at a
    /// fix missing 11 s later, attitude and biases with it: a receiver fault read as the filter's.
    fn drop_returned_jump(&mut self, fix: &GnssFix, residual: Option<nalgebra::Vector2<f64>>) {
        let run = std::mem::take(&mut self.refused_run);
        let Some(y) = residual else { return };
        let r = fix.h_acc * fix.h_acc;
        let jumped: Vec<f64> = (run.iter())
            .filter(|(_, y_r, r_r)| (y_r - y).norm_squared() / (r_r + r) > RETURN_CHI2_2D)
            .map(|(t, _, _)| *t)
            .collect();
        if !jumped.is_empty() {
            tracing::debug!(
                t = fix.t,
                fixes = jumped.len(),
                "refused fixes the fix after them showed to be a GNSS jump: not matched"
            );
            self.innovations.retain(|(t, _)| !jumped.contains(t));
        }
    }

    /// Where a measurement of time `t` is fused (None: refused as too old, counted).
    fn history_at(&mut self, t: f64) -> Option<Option<Past>> {
        match self.history.at(self.ekf.as_ref()?, t) {
            Ok(past) => {
                self.stats.delayed_fused += past.is_some() as u64;
                Some(past)
            }
            Err(e) => {
                self.stats.too_old += 1;
                tracing::debug!(%e, "measurement refused");
                None
            }
        }
    }

    /// The autopilot says at time `t` (the IMU samples' clock) whether the vehicle is on the
    /// ground: a multirotor's zero-velocity detector needs it ([`GroundState`]). It holds for
    /// `constraints.zupt.ground_state_timeout_s`.
    pub fn on_ground_state(&mut self, t: f64, g: GroundState) {
        self.constraints.on_ground_state(t, g);
    }

    /// Feed one barometer sample (the filter must have seen the IMU up to its time).
    pub fn on_baro(&mut self, s: &BaroSample) {
        self.stats.baro_samples += 1;
        let Some(ekf) = self.ekf.as_mut() else { return };
        let st = &mut self.stats;
        match self.baro.update(ekf, s) {
            BaroOutcome::Fused { .. } => st.baro_fused += 1,
            BaroOutcome::Rejected { nis } => {
                st.baro_rejected += 1;
                tracing::debug!(
                    t = s.t,
                    alt_m = s.alt_m,
                    nis,
                    "barometer rejected by its gate"
                );
            }
            BaroOutcome::BiasSet => {
                st.baro_bias_sets += 1;
                tracing::info!(
                    t = s.t,
                    bias_m = ekf.baro_bias(),
                    "barometer bias set from the first sample"
                );
            }
            BaroOutcome::BiasReset => {
                st.baro_bias_sets += 1;
                tracing::warn!(
                    t = s.t,
                    bias_m = ekf.baro_bias(),
                    "barometer readings rejected persistently: its bias re-anchored on them"
                );
            }
            BaroOutcome::Invalid => {
                st.baro_invalid += 1;
                // The first of a run is worth a warning; the rest are counted.
                if st.baro_invalid.is_power_of_two() {
                    tracing::warn!(
                        t = s.t,
                        alt_m = s.alt_m,
                        count = st.baro_invalid,
                        "barometer sample refused: non-finite or outside 300–1100 hPa"
                    );
                }
            }
            BaroOutcome::Frozen => {
                st.baro_frozen += 1;
                if st.baro_frozen.is_power_of_two() {
                    tracing::warn!(
                        t = s.t,
                        alt_m = s.alt_m,
                        count = st.baro_frozen,
                        "barometer refused: the same reading for too long (frozen sensor)"
                    );
                }
            }
            BaroOutcome::Off => {}
        }
    }

    /// Feed every heading (AHRS or the autopilot's yaw), rad clockwise from north, at time `t`
    /// (the clock of the IMU samples): the heading source's [`HeadingRate`] decides which are
    /// taken. The paper's update model only dead-reckons with them; ours fuses them.
    pub fn on_heading(&mut self, t: f64, psi: f64) {
        if !self.heading.take(t) {
            return;
        }
        self.last_heading = Some(psi);
        if !self.heading.fuses() || self.cfg.update_model == UpdateModel::Paper {
            return;
        }
        let Some(past) = self.history_at(t) else {
            return;
        };
        if let Some(ekf) = self.ekf.as_mut() {
            if matches!(
                self.heading.update(ekf, psi, past.as_ref()),
                UpdateOutcome::Accepted { .. }
            ) {
                self.stats.heading_updates += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::earth;
    use crate::nav::aiding::gnss::GnssVelocity;

    /// A stand-in network that knows the true motion: constant velocity along the nose.
    struct Truthful {
        speed: f64,
        var_h: f64,
    }
    impl Regressor for Truthful {
        fn predict(
            &self,
            _: &[[f32; WINDOW]; 6],
            _: Option<u32>,
        ) -> Result<Prediction, ModelError> {
            let d = self.speed * (WINDOW - 1) as f64 / crate::mqn::window::RATE_HZ;
            Ok(Prediction {
                d,
                dh: 0.0,
                disp_h: Some(Vec3::new(d, 0.0, 0.0)),
                var_h: Some(Vec3::repeat(self.var_h)),
            })
        }
    }

    const SPEED: f64 = 4.0;
    const YAW: f64 = 0.6;

    fn start(cfg: NavigatorConfig, net: bool) -> (Navigator, Origin) {
        let origin = Origin::protocol_default();
        let reg: Option<Box<dyn Regressor>> = if net {
            Some(Box::new(Truthful {
                speed: SPEED,
                var_h: 0.04,
            }))
        } else {
            None
        };
        let mut nav = Navigator::new(cfg, EstimatorConfig::default(), origin, reg, Some(1));
        nav.initialise(initial_state(&origin));
        (nav, origin)
    }

    fn initial_state(origin: &Origin) -> NavState {
        NavState {
            t: 0.0,
            pos: origin.geo,
            v_n: Vec3::new(SPEED * YAW.cos(), SPEED * YAW.sin(), 0.0),
            q: Euler {
                roll: 0.0,
                pitch: 0.0,
                yaw: YAW,
            }
            .to_quat(),
            b_a: Vec3::zeros(),
            b_g: Vec3::zeros(),
        }
    }

    #[test]
    fn headings_are_taken_once_a_second_however_often_they_come() {
        // eval's grid takes t = 1, 2, …, 10 s; the daemon's rule also the first one, at 0 s.
        for (rate, want) in [
            (HeadingRate::WholeSeconds, 10),
            (HeadingRate::default(), 11),
        ] {
            let origin = Origin::protocol_default();
            let cfg = NavigatorConfig::default();
            let est = EstimatorConfig::default();
            let mut nav = Navigator::new(cfg, est, origin, None, None).with_heading_rate(rate);
            nav.initialise(initial_state(&origin));
            for k in 0..=1200 {
                let t = k as f64 / 120.0;
                nav.on_imu(&imu(t, false));
                nav.on_heading(t, YAW);
            }
            assert_eq!(nav.stats().heading_updates, want, "{rate:?}");
        }
    }

    /// Level flight at constant velocity along the nose, seen by an IMU with a constant
    /// accelerometer bias (what makes unaided INS drift).
    fn imu(t: f64, weave: bool) -> ImuSample {
        let g = earth::gravity(32.77f64.to_radians(), 0.0);
        let q = Euler {
            roll: 0.0,
            pitch: 0.0,
            yaw: YAW,
        }
        .to_quat();
        let mut f = q.inverse() * Vec3::new(0.0, 0.0, -g) + Vec3::new(0.05, -0.04, 0.0);
        let mut w = q.inverse() * earth::earth_rate_n(32.77f64.to_radians());
        if weave {
            // A lateral weave the periodicity detector recognises (its effect on the truth is
            // ignored: the stand-in network reports the mean motion).
            f.y += 1.5 * (2.0 * std::f64::consts::PI * t / 2.0).sin();
            w.z += 0.3 * (2.0 * std::f64::consts::PI * t / 2.0).cos();
        }
        ImuSample { t, f_b: f, w_b: w }
    }

    fn truth(t: f64) -> Vec3 {
        Vec3::new(SPEED * YAW.cos() * t, SPEED * YAW.sin() * t, 0.0)
    }

    fn fix(t: f64, h_acc: f64) -> GnssFix {
        GnssFix {
            t,
            p_n: truth(t),
            h_acc,
            v_acc: 5.0,
            vel: None,
        }
    }

    /// Fly for `secs` with GNSS until `gnss_until`; returns the final horizontal error.
    fn fly(nav: &mut Navigator, secs: f64, gnss_until: f64, weave: bool) -> f64 {
        for k in 0..=(secs * 120.0) as usize {
            let t = k as f64 / 120.0;
            nav.on_imu(&imu(t, weave));
            if k % 120 == 0 && k > 0 && t <= gnss_until {
                nav.on_gnss(&fix(t, 3.0));
            }
        }
        (nav.position_ned().unwrap() - truth(secs)).xy().norm()
    }

    /// [`fly`] with an AHRS heading every second, and the fixes with the S7 receiver's velocity
    /// (σ 0.1 m/s) where `velocity`.
    fn fly_with(
        nav: &mut Navigator,
        secs: f64,
        gnss_until: f64,
        weave: bool,
        velocity: bool,
    ) -> f64 {
        for k in 0..=(secs * 120.0) as usize {
            let t = k as f64 / 120.0;
            nav.on_imu(&imu(t, weave));
            if k % 120 == 0 {
                nav.on_heading(t, YAW);
            }
            if k % 120 == 0 && k > 0 && t <= gnss_until {
                let mut f = fix(t, 3.0);
                f.vel = velocity.then(|| GnssVelocity {
                    v_n: Vec3::new(SPEED * YAW.cos(), SPEED * YAW.sin(), 0.0),
                    sigma_ne: 0.1,
                    sigma_d: Some(0.2),
                });
                nav.on_gnss(&f);
            }
        }
        (nav.position_ned().unwrap() - truth(secs)).xy().norm()
    }

    #[test]
    fn the_network_is_learnt_from_once_the_aided_ins_knows_the_windows_displacement() {
        // S7's case: 10 s of fixes with the receiver's velocity and an AHRS heading, then the
        // outage, under a network of σ 0.5 m per axis (the quadrotor network's order). The INS
        // knows each window's displacement to a fraction of that from the first seconds, so the
        // windows teach the error states (a fixed 20 s of aiding never came in S7). Position
        // fixes of 3 m alone (S6) leave the displacement to the network: nothing is learnt.
        let cfg = NavigatorConfig {
            require_periodic: Some(false),
            ..Default::default()
        };
        // The simulated receiver's velocity is exact to its σ: nothing to add to it
        // (`gnss.velocity_sigma_added_m_s` is the recorded data's error beyond that).
        let mut est = EstimatorConfig::default();
        est.gnss.velocity_sigma_added_m_s = 0.0;
        let run = |velocity: bool| {
            let origin = Origin::protocol_default();
            let reg: Box<dyn Regressor> = Box::new(Truthful {
                speed: SPEED,
                var_h: 0.25,
            });
            let mut nav = Navigator::new(cfg, est, origin, Some(reg), None);
            nav.initialise(initial_state(&origin));
            fly_with(&mut nav, 10.0, 10.0, false, velocity);
            nav
        };
        let s7 = run(true);
        let s = s7.stats();
        assert!(s.network_learned >= 5, "{s:?}");
        let (lambda, measured, _) = s7.network_agreement().unwrap();
        assert!(measured >= 5 && lambda < 2.0, "λ {lambda} over {measured}");
        let s6 = run(false);
        let s = s6.stats();
        assert_eq!(s.network_learned, 0, "{s:?}");
        assert!(s.network_not_learnt >= 5, "{s:?}");
    }

    #[test]
    fn gnss_loss_and_recovery_are_transitions() {
        let (mut nav, _) = start(NavigatorConfig::default(), false);
        assert_eq!(nav.mode(), Mode::GnssAided);
        fly(&mut nav, 20.0, 10.0, false);
        assert_eq!(nav.mode(), Mode::DeadReckoning);
        let mut seen: Vec<Transition> = std::iter::from_fn(|| nav.poll_transition()).collect();
        let tr = seen.last().unwrap().clone();
        assert!(
            tr.t > 12.4 && tr.t < 12.6 && tr.reason.contains("no good GNSS fix"),
            "{tr:?}"
        );
        // A fix too inaccurate to use does not end dead reckoning; a good one does.
        nav.on_imu(&imu(20.01, false));
        nav.on_gnss(&fix(20.01, 50.0));
        assert_eq!(nav.mode(), Mode::DeadReckoning);
        assert_eq!(nav.stats().gnss_poor, 1);
        nav.on_gnss(&fix(20.01, 3.0));
        assert_eq!(nav.mode(), Mode::GnssAided);
        seen.extend(std::iter::from_fn(|| nav.poll_transition()));
        assert_eq!(seen.len(), 3, "{seen:?}");
        assert!(nav.poll_transition().is_none(), "drained");
    }

    #[test]
    fn only_a_gap_in_the_fixes_inflates_the_covariance() {
        let sigma_h = |nav: &Navigator| {
            let p = nav.ekf().unwrap().covariance();
            (p[(IP, IP)] + p[(IP + 1, IP + 1)]).sqrt()
        };
        let make = |outage: crate::nav::config::OutageInflation| {
            let est = EstimatorConfig {
                outage,
                ..EstimatorConfig::default()
            };
            let origin = Origin::protocol_default();
            let mut nav = Navigator::new(NavigatorConfig::default(), est, origin, None, Some(1));
            nav.initialise(initial_state(&origin));
            nav
        };
        let none = crate::nav::config::OutageInflation::none();
        // The floors as the DOT's were set before its noise was calibrated.
        let floors = crate::nav::config::OutageInflation {
            attitude_sigma_deg: 2.0,
            accel_bias_sigma_m_s2: 0.5,
            gyro_bias_sigma_deg_s: 0.2,
            ..Default::default()
        };
        // Fixes throughout (S1): the model is the paper's, to the bit.
        let (mut a, mut b) = (make(floors), make(none));
        fly(&mut a, 20.0, 20.0, false);
        fly(&mut b, 20.0, 20.0, false);
        assert_eq!(a.ekf().unwrap().covariance(), b.ekf().unwrap().covariance());
        // Fixes until 10 s: from 11.5 s the attitude and biases are widened, and σ_h after 10 s
        // of dead reckoning with them is larger (½·0.5 m/s²·t² alone is metres).
        let (mut a, mut b) = (make(floors), make(none));
        fly(&mut a, 20.0, 10.0, false);
        fly(&mut b, 20.0, 10.0, false);
        assert!(
            sigma_h(&a) > sigma_h(&b) + 5.0,
            "{} vs {}",
            sigma_h(&a),
            sigma_h(&b)
        );
    }

    #[test]
    fn a_filter_no_fix_ever_aided_dead_reckons_with_the_outage_model() {
        // S4: the network's windows from a known start, no GNSS.
        let s4 = |update_model, secs, gnss_until| {
            let cfg = NavigatorConfig {
                network_use: NetworkUse::Always,
                require_periodic: Some(false),
                update_model,
                ..Default::default()
            };
            let (mut nav, _) = start(cfg, true);
            fly(&mut nav, secs, gnss_until, true);
            let dr = nav.ekf().unwrap().dead_reckoning;
            (nav.mode(), dr, nav.stats().network_updates)
        };
        // Before the navigator declares dead reckoning the start is as aided as a fix.
        let (mode, dr, _) = s4(UpdateModel::Displacement, 2.0, 0.0);
        assert_eq!((mode, dr), (Mode::GnssAided, false));
        // Then the outage's model ([`Ekf::dead_reckoning`]: the windows do not learn the heading
        // nothing observes), with the windows still fused.
        let (mode, dr, updates) = s4(UpdateModel::Displacement, 30.0, 0.0);
        assert_eq!((mode, dr), (Mode::DeadReckoning, true));
        assert!(updates >= 25, "{updates} updates");
        // The paper's S4 keeps the paper's model; fixes throughout (S5) never begin an outage.
        assert!(!s4(UpdateModel::Paper, 30.0, 0.0).1);
        assert!(!s4(UpdateModel::Displacement, 30.0, 30.0).1);
    }

    /// A level car snaking at 1 m/s along its nose (heading YAW + 0.35 sin(2πt/4 s), ±0.55 rad/s
    /// of yaw rate, as the RC car's drives), its gyroscope reading the yaw rate plus `bias_z`
    /// (rad/s): 10 s of the S7 receiver (position and velocity at 1 Hz), then `outage_s` with the
    /// non-holonomic constraint alone (no network). Every 10 s of the outage: the horizontal
    /// error and its NEES against the navigator's covariance. Also the filter's σ of the z gyro
    /// bias at the loss (rad/s).
    fn snaking_car_outage(
        bias_z: f64,
        outage_s: f64,
        floor: crate::nav::config::HeadingChordFloor,
    ) -> (Vec<(f64, f64)>, f64) {
        use crate::nav::aiding::constraints::ConstraintUse;
        use crate::nav::ekf::IBG;
        let (v, amp, period) = (1.0, 0.35, 4.0);
        let w = 2.0 * std::f64::consts::PI / period;
        let psi = |t: f64| YAW + amp * (w * t).sin();
        let mut est = EstimatorConfig {
            vehicle: Some(Vehicle::Ground),
            ..EstimatorConfig::default()
        };
        est.constraints.apply = ConstraintUse::Outages;
        est.outage.heading_chord_floor = floor;
        // The truth moves along the IMU's nose: no lever arm.
        est.constraints.nhc.lever_arm_m = [0.0; 3];
        let origin = Origin::protocol_default();
        let mut nav = Navigator::new(NavigatorConfig::default(), est, origin, None, Some(1));
        let q = |t: f64| {
            Euler {
                roll: 0.0,
                pitch: 0.0,
                yaw: psi(t),
            }
            .to_quat()
        };
        let vel = |t: f64| v * Vec3::new(psi(t).cos(), psi(t).sin(), 0.0);
        nav.initialise(NavState {
            v_n: vel(0.0),
            q: q(0.0),
            ..initial_state(&origin)
        });
        let lat = 32.77f64.to_radians();
        let g = earth::gravity(lat, 0.0);
        let (mut p, mut nees, mut sigma_bz) = (Vec3::zeros(), Vec::new(), f64::NAN);
        let loss = 10.0;
        for k in 0..=((loss + outage_s) * 120.0) as usize {
            let t = k as f64 / 120.0;
            if k > 0 {
                p += vel(t - 1.0 / 240.0) / 120.0;
            }
            let rate = amp * w * (w * t).cos();
            // Body axes: the turn's centripetal acceleration v·ψ̇ to the right (FRD).
            let f_b = Vec3::new(0.0, v * rate, -g);
            let w_b =
                Vec3::new(0.0, 0.0, rate + bias_z) + q(t).inverse() * earth::earth_rate_n(lat);
            nav.on_imu(&ImuSample { t, f_b, w_b });
            if k % 120 == 0 && k > 0 && t <= loss {
                nav.on_gnss(&GnssFix {
                    t,
                    p_n: p,
                    h_acc: 3.0,
                    v_acc: 5.0,
                    vel: Some(GnssVelocity {
                        v_n: vel(t),
                        sigma_ne: 0.1,
                        sigma_d: Some(0.2),
                    }),
                });
                if (t - loss).abs() < 1e-9 {
                    sigma_bz = nav.ekf().unwrap().covariance()[(IBG + 2, IBG + 2)].sqrt();
                }
            }
            if t > loss && k % 1200 == 0 {
                let c = nav.ekf().unwrap().covariance();
                let c_h = c.fixed_view::<2, 2>(IP, IP).into_owned();
                let e = (nav.position_ned().unwrap() - p).xy();
                nees.push((
                    e.norm(),
                    (e.transpose() * c_h.try_inverse().unwrap() * e)[(0, 0)],
                ));
            }
        }
        (nees, sigma_bz)
    }

    #[test]
    fn a_car_on_its_constraint_alone_covers_the_chord_of_its_heading_error() {
        use crate::nav::config::HeadingChordFloor;
        // A z gyro bias of 1.4 σ of the filter's own turns the INS's track through 90° in 90 s.
        // The linear P, built about one wrong heading, covers the chord across the track, not
        // its (1 − cos δψ) along it, which the snake's constraint (the velocity along a nose
        // that swings ±20°) leaves no forward-speed uncertainty to hide in: without the floor
        // the NEES climbs past 4 (overconfident). The floor (src/nav/heading_chord.rs) is exact
        // for a constant heading error on a straight track; a bias of k σ then gives a NEES
        // about k² ≤ 2, less where the track turns.
        for b in [-1.0f64, -0.5, 0.5, 1.0] {
            let b = b.to_radians();
            let (with, sigma_bz) = snaking_car_outage(b, 90.0, HeadingChordFloor::Ground);
            let (without, _) = snaking_car_outage(b, 90.0, HeadingChordFloor::Off);
            assert!(
                (0.69..0.75).contains(&sigma_bz.to_degrees()),
                "σ_bz {sigma_bz}"
            );
            for ((e, nees), (e_off, _)) in with.iter().zip(&without) {
                // Only the covariance grows: the estimate is the same (to the rounding).
                assert!((e - e_off).abs() < 1e-6, "{e} vs {e_off}");
                assert!(*nees < 2.0, "bias {b}: NEES {nees:.2} ({with:.2?})");
            }
            let (_, last) = without.last().unwrap();
            if b.abs() > 0.9f64.to_radians() {
                assert!(*last > 4.0, "without the floor: NEES {last:.2}");
            }
        }
    }

    #[test]
    fn network_updates_bound_the_outage_drift() {
        let cfg = NavigatorConfig {
            require_periodic: Some(false),
            ..Default::default()
        };
        let (mut with, _) = start(cfg, true);
        let (mut without, _) = start(cfg, false);
        let e_with = fly(&mut with, 70.0, 10.0, false);
        let e_without = fly(&mut without, 70.0, 10.0, false);
        // 60 s of outage with a 0.05 m/s² bias: ½·0.05·60² ≈ 90 m unaided. With the (truthful)
        // network's displacement the error stays within a few metres.
        assert!(e_without > 40.0, "unaided error {e_without:.1} m");
        assert!(e_with < 5.0, "aided error {e_with:.1} m");
        assert!(with.stats().network_updates >= 55, "{:?}", with.stats());
    }

    #[test]
    fn periodicity_gate_keeps_the_network_out_of_straight_flight() {
        let (mut straight, _) = start(NavigatorConfig::default(), true);
        fly(&mut straight, 40.0, 10.0, false);
        assert!(straight.stats().periodic_checks > 20);
        assert_eq!(
            straight.stats().network_updates,
            0,
            "{:?}",
            straight.stats()
        );
        let (mut weave, _) = start(NavigatorConfig::default(), true);
        fly(&mut weave, 40.0, 10.0, true);
        let s = weave.stats();
        assert!(
            s.periodic_fired as f64 > 0.8 * s.periodic_checks as f64,
            "{s:?}"
        );
        assert!(s.network_updates > 20, "{s:?}");
    }

    #[test]
    fn a_ground_vehicle_uses_its_network_off_the_weave_unless_configured_to_gate_it() {
        // The car's chord-frame network was no worse on the windows the detector kept out of
        // its outages: a ground vehicle's default leaves the detector out, so a straight
        // drive's outage windows go in without asking it; a multirotor's default (and a
        // configured gate on a car) keeps them out.
        let run = |vehicle, require_periodic| {
            let origin = Origin::protocol_default();
            let est = EstimatorConfig {
                vehicle,
                ..EstimatorConfig::default()
            };
            let cfg = NavigatorConfig {
                require_periodic,
                ..NavigatorConfig::default()
            };
            let reg: Box<dyn Regressor> = Box::new(Truthful {
                speed: SPEED,
                var_h: 0.04,
            });
            let mut nav = Navigator::new(cfg, est, origin, Some(reg), Some(1));
            nav.initialise(initial_state(&origin));
            fly(&mut nav, 40.0, 10.0, false);
            *nav.stats()
        };
        let car = run(Some(Vehicle::Ground), None);
        assert!(car.network_updates > 20, "{car:?}");
        assert_eq!(car.periodic_checks, 0, "{car:?}");
        for (vehicle, gate) in [
            (Some(Vehicle::Multirotor), None),
            (None, None),
            (Some(Vehicle::Ground), Some(true)),
        ] {
            let s = run(vehicle, gate);
            assert!(s.periodic_checks > 20, "{vehicle:?} {gate:?}: {s:?}");
            assert_eq!(s.network_updates, 0, "{vehicle:?} {gate:?}: {s:?}");
        }
    }

    /// The truthful stand-in whose windows all lie at one out-of-distribution distance.
    struct Scored(f64);
    impl Regressor for Scored {
        fn predict(
            &self,
            w: &[[f32; WINDOW]; 6],
            imu: Option<u32>,
        ) -> Result<Prediction, ModelError> {
            Truthful {
                speed: SPEED,
                var_h: 0.04,
            }
            .predict(w, imu)
        }
        fn ood_distance(&self, _: &[[f32; WINDOW]; 6], _: Option<u32>) -> Option<f64> {
            Some(self.0)
        }
    }

    #[test]
    fn the_ood_gate_decides_before_the_detector_and_asks_it_only_in_between() {
        let on = NavigatorConfig {
            ood_gate: OodGateConfig {
                enabled: true,
                windows: 5,
                admit_below: 4.5,
                refuse_above: 6.0,
                far_variance_scale: 0.0,
                far_needs_detector: true,
            },
            ..Default::default()
        };
        let run = |cfg: NavigatorConfig, d: f64, weave: bool| {
            let origin = Origin::protocol_default();
            let reg: Box<dyn Regressor> = Box::new(Scored(d));
            let mut nav =
                Navigator::new(cfg, EstimatorConfig::default(), origin, Some(reg), Some(1))
                    .with_window_log();
            nav.initialise(initial_state(&origin));
            fly(&mut nav, 40.0, 10.0, weave);
            let fates: Vec<WindowFate> = nav.window_log().unwrap().iter().map(|w| w.fate).collect();
            let p = nav.ekf().unwrap().covariance();
            let sigma_h = (p[(IP, IP)] + p[(IP + 1, IP + 1)]).sqrt();
            (*nav.stats(), fates, sigma_h)
        };
        // Close to the training windows, in straight flight that the detector refuses: admitted
        // without asking it (the detector alone kept every window out).
        let (s, _, _) = run(on, 2.0, false);
        assert!(
            s.network_updates > 20 && s.ood_admitted == s.network_updates,
            "{s:?}"
        );
        assert_eq!(s.periodic_checks, 0, "{s:?}");
        // Far out, in a weave that the detector takes: refused, and logged as such (the detector
        // alone let them in).
        let (s, fates, _) = run(on, 10.0, true);
        assert_eq!((s.network_updates, s.periodic_checks), (0, 0), "{s:?}");
        assert!(fates.len() > 20 && fates.iter().all(|f| *f == WindowFate::OutOfDistribution));
        assert_eq!(s.ood_refused as usize, fates.len());
        // Far out with `far_variance_scale`: fused, at a variance 30 times the network's, so
        // the outage's covariance grows more than with the windows at their own variance (by
        // some 10 %: most of σ_h after 30 s is the heading's, which the displacement is
        // resolved with).
        let far = NavigatorConfig {
            ood_gate: OodGateConfig {
                far_variance_scale: 30.0,
                ..on.ood_gate
            },
            ..on
        };
        // Only where the detector also fires (a weave): the score alone cannot tell a vehicle
        // at rest or in straight flight from a climb.
        let all_inflated =
            |s: &NavStats| s.network_updates > 20 && s.ood_inflated == s.network_updates;
        let (s, _, sigma_inflated) = run(far, 10.0, true);
        assert!(all_inflated(&s), "{s:?}");
        let (_, _, sigma_admitted_weave) = run(on, 2.0, true);
        assert!(
            sigma_inflated > 1.05 * sigma_admitted_weave,
            "σ_h {sigma_inflated} vs {sigma_admitted_weave}"
        );
        let (s, fates, _) = run(far, 10.0, false);
        assert_eq!((s.network_updates, s.ood_inflated), (0, 0), "{s:?}");
        assert!(fates.len() > 20 && fates.iter().all(|f| *f == WindowFate::Periodicity));
        // Without that condition, the straight flight's far windows are inflated too.
        let anywhere = NavigatorConfig {
            ood_gate: OodGateConfig {
                far_needs_detector: false,
                ..far.ood_gate
            },
            ..far
        };
        let (s, _, _) = run(anywhere, 10.0, false);
        assert!(all_inflated(&s), "{s:?}");
        // In between, the detector decides.
        let (s, fates, _) = run(on, 5.0, false);
        assert_eq!(s.network_updates, 0, "{s:?}");
        assert!(fates.iter().all(|f| *f == WindowFate::Periodicity));
        assert_eq!(s.ood_asked_detector, s.periodic_checks);
        let (s, _, _) = run(on, 5.0, true);
        assert!(s.network_updates > 20, "{s:?}");
        // The gate off: the score is not asked, the detector gates as before.
        let off = NavigatorConfig {
            ood_gate: OodGateConfig {
                enabled: false,
                ..on.ood_gate
            },
            ..on
        };
        let (s, _, _) = run(off, 10.0, true);
        assert!(s.network_updates > 20, "{s:?}");
        assert_eq!(s.ood_admitted + s.ood_asked_detector + s.ood_refused, 0);
    }

    #[test]
    fn the_window_log_names_the_gate_that_kept_each_outage_window_out() {
        // Straight flight: the periodicity gate keeps every outage window out, and the log
        // says so (with the network run on them for the record); the filter is as without it.
        let (mut plain, _) = start(NavigatorConfig::default(), true);
        let (mut logged, _) = start(NavigatorConfig::default(), true);
        logged = logged.with_window_log();
        fly(&mut plain, 40.0, 10.0, false);
        fly(&mut logged, 40.0, 10.0, false);
        assert_eq!(plain.position_ned(), logged.position_ned());
        assert_eq!(plain.stats(), logged.stats());
        assert!(plain.window_log().is_none());
        let log = logged.window_log().unwrap();
        assert_eq!(log.len() as u64, logged.stats().periodic_checks);
        assert!(log.len() > 20);
        assert!(log
            .iter()
            .all(|w| w.fate == WindowFate::Periodicity && w.disp_h.is_some()));
        assert!(log
            .iter()
            .all(|w| (w.t_b - w.t_a - 119.0 / 120.0).abs() < 1e-9 && w.t_a > 10.0));
        // Weaving: the windows go in, logged as used.
        let (mut weave, _) = start(NavigatorConfig::default(), true);
        weave = weave.with_window_log();
        fly(&mut weave, 40.0, 10.0, true);
        let log = weave.window_log().unwrap();
        let used = log.iter().filter(|w| w.fate.used()).count() as u64;
        assert_eq!(used, weave.stats().network_updates);
        assert!(used > 20);
    }

    #[test]
    fn a_network_that_disagreed_with_gnss_is_logged_as_kept_out_by_the_agreement() {
        // A network reading 2.5 times the distance flown, learnt from for 20 s of GNSS aiding
        // (learn_after_s 10, every window): its NIS calls for λ far above max_inflation, and the
        // outage's windows are kept out by the agreement, not by periodicity (off here).
        let cfg = NavigatorConfig {
            require_periodic: Some(false),
            network_error: NetworkErrorConfig {
                learn_after_s: 10.0,
                learn_ins_ratio: 0.0,
                ..Default::default()
            },
            ..Default::default()
        };
        let origin = Origin::protocol_default();
        let reg: Box<dyn Regressor> = Box::new(Truthful {
            speed: 2.5 * SPEED,
            var_h: 0.04,
        });
        let mut nav = Navigator::new(cfg, EstimatorConfig::default(), origin, Some(reg), Some(1))
            .with_window_log();
        nav.initialise(initial_state(&origin));
        fly(&mut nav, 45.0, 30.0, true);
        let (lambda, measured, _) = nav.network_agreement().unwrap();
        assert!(measured >= 5 && lambda > 10.0, "λ {lambda} over {measured}");
        let log = nav.window_log().unwrap();
        assert!(log.len() > 10);
        assert!(
            log.iter().all(|w| w.fate == WindowFate::Agreement),
            "{:?}",
            log.iter().map(|w| w.fate).collect::<Vec<_>>()
        );
        assert_eq!(nav.stats().network_untrusted, log.len() as u64);
    }

    #[test]
    fn network_is_not_used_while_gnss_is_good_unless_asked() {
        let (mut nav, _) = start(
            NavigatorConfig {
                require_periodic: Some(false),
                ..Default::default()
            },
            true,
        );
        fly(&mut nav, 8.0, 8.0, false);
        assert_eq!(nav.stats().network_updates, 0);
        let (mut always, _) = start(
            NavigatorConfig {
                require_periodic: Some(false),
                network_use: NetworkUse::Always,
                ..Default::default()
            },
            true,
        );
        fly(&mut always, 8.0, 8.0, false);
        assert!(always.stats().network_updates >= 6, "{:?}", always.stats());
    }

    /// A network wrong by `side_m` sideways, to the left and the right in turn, and overconfident
    /// about it (σ 0.2 m): the network outside the motion it knows (issue 13 defect 2, a box
    /// flight).
    struct Wrong {
        side_m: f64,
        calls: std::sync::atomic::AtomicU32,
    }
    impl Regressor for Wrong {
        fn predict(
            &self,
            _: &[[f32; WINDOW]; 6],
            _: Option<u32>,
        ) -> Result<Prediction, ModelError> {
            let d = SPEED * (WINDOW - 1) as f64 / crate::mqn::window::RATE_HZ;
            let k = self
                .calls
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            let side = if k.is_multiple_of(2) {
                self.side_m
            } else {
                -self.side_m
            };
            Ok(Prediction {
                d,
                dh: 0.0,
                disp_h: Some(Vec3::new(d, side, 0.0)),
                var_h: Some(Vec3::repeat(0.04)),
            })
        }
    }

    /// Per network update of a 40-s outage under [`Wrong`]: (step / prior σ_h, σ_h after / before).
    fn wrong_network_steps(max_step_sigmas: f64) -> (Vec<(f64, f64)>, NavStats) {
        let mut cfg = NavigatorConfig {
            require_periodic: Some(false),
            ..Default::default()
        };
        cfg.network.max_step_sigmas = max_step_sigmas;
        // The step rule's own test: without the learnt gate, which refuses this network outright
        // (`a_network_that_disagreed_with_gnss_is_not_trusted_in_the_outage`).
        cfg.network_error.enabled = false;
        // And without the outage's consider rule, which on its own keeps σ_h from shrinking
        // (`OutageInflation::consider_unobservable`).
        let mut est = EstimatorConfig::default();
        est.outage.consider_unobservable = false;
        let origin = Origin::protocol_default();
        let reg: Box<dyn Regressor> = Box::new(Wrong {
            side_m: 8.0,
            calls: Default::default(),
        });
        let mut nav = Navigator::new(cfg, est, origin, Some(reg), None);
        nav.initialise(initial_state(&origin));
        let mut out = Vec::new();
        for k in 0..=(50.0 * 120.0) as usize {
            let t = k as f64 / 120.0;
            nav.on_imu_deferred(&imu(t, false));
            if nav.has_pending_window() {
                let a = nav.pose().unwrap();
                nav.run_network();
                let b = nav.pose().unwrap();
                let step = earth::local_delta_ned(&b.state.pos, &a.state.pos)
                    .xy()
                    .norm();
                let (sa, sb) = (a.horizontal_sigma_m(), b.horizontal_sigma_m());
                out.push((step / sa, sb / sa));
            }
            if k % 120 == 0 && k > 0 && t <= 10.0 {
                nav.on_gnss(&fix(t, 3.0));
            }
        }
        (out, *nav.stats())
    }

    #[test]
    fn a_wrong_network_cannot_move_the_pose_beyond_its_covariance() {
        // The rule off (the filter's own limit as well, by a network rule of 0 and no gate):
        // the windows drag the pose by several σ_h at a time while σ_h shrinks — the defect.
        let (old, _) = wrong_network_steps(0.0);
        assert!(old.len() > 30, "{}", old.len());
        assert!(
            old.iter().any(|&(k, shrink)| k > 3.0 && shrink < 0.9),
            "{old:?}"
        );
        let (steps, stats) = wrong_network_steps(3.0);
        assert_eq!(stats.network_updates, old.len() as u64, "{stats:?}");
        let large = steps.iter().filter(|(k, _)| *k > 1.0).count();
        assert!(large > 10, "the rule is exercised: {steps:?}");
        for &(k, grow) in &steps {
            assert!(k <= 3.0 + 1e-9, "step of {k:.2} σ_h: {steps:?}");
            // A step beyond σ_h leaves σ_h as it was.
            if k > 1.0 {
                assert!(grow >= 1.0 - 1e-9, "σ_h shrank by {grow:.3}: {steps:?}");
            }
        }
    }

    #[test]
    fn a_network_that_disagreed_with_gnss_is_not_trusted_in_the_outage() {
        // The wrong network of the step rule's test, the learnt gate on (the default): its windows
        // while GNSS aids disagree with it by far more than its variance, so in the outage the
        // INS carries on alone; the truthful network of the same flight is trusted.
        let cfg = NavigatorConfig {
            require_periodic: Some(false),
            network_error: NetworkErrorConfig {
                learn_after_s: 20.0,
                learn_ins_ratio: 0.0,
                ..Default::default()
            },
            ..Default::default()
        };
        let origin = Origin::protocol_default();
        let wrong: Box<dyn Regressor> = Box::new(Wrong {
            side_m: 8.0,
            calls: Default::default(),
        });
        let mut nav = Navigator::new(cfg, EstimatorConfig::default(), origin, Some(wrong), None);
        nav.initialise(initial_state(&origin));
        // 40 s of GNSS: learnt from 20 s on (`learn_after_s`, every window), then a 30-s outage.
        fly(&mut nav, 70.0, 40.0, false);
        let s = nav.stats();
        assert!(s.network_learned >= 15, "{s:?}");
        assert_eq!(s.network_updates, 0, "{s:?}");
        assert!(s.network_untrusted >= 25, "{s:?}");
        let (mut good, _) = start(cfg, true);
        fly(&mut good, 70.0, 40.0, false);
        let s = good.stats();
        assert!(s.network_learned >= 15 && s.network_untrusted == 0, "{s:?}");
        assert!(s.network_updates >= 25, "{s:?}");
    }

    /// 10 s of 1-Hz fixes, an outage until 40 s whose last 2 s carry an acceleration of `kick`
    /// m/s² along the nose that the IMU does not show (a velocity error the filter cannot know
    /// of, as after a long outage on a real airframe), then 5-Hz fixes of accuracy `h_acc` offset
    /// by `offset` (north, m) from the truth; returns the navigator and the mode transitions
    /// after the outage.
    fn recovery(h_acc: f64, offset: f64, kick: f64) -> (Navigator, Vec<Transition>) {
        // The recovery rule itself: without the outage's inflation, which widens the covariance
        // enough for the kick that the first fix is fused as it is.
        // The IMU noise its offsets and kicks were sized for (vibration factor 10, a clean
        // simulated IMU), not the DOT's calibrated default.
        let mut est = EstimatorConfig {
            outage: crate::nav::config::OutageInflation::none(),
            ..EstimatorConfig::default()
        };
        est.imu.vibration_factor = 10.0;
        let origin = Origin::protocol_default();
        let mut nav = Navigator::new(NavigatorConfig::default(), est, origin, None, Some(1));
        nav.initialise(initial_state(&origin));
        for k in 0..=(50.0 * 120.0) as usize {
            let t = k as f64 / 120.0;
            let mut s = imu(t, false);
            if (38.0..40.0).contains(&t) {
                s.f_b.x += kick;
            }
            nav.on_imu(&s);
            if k % 120 == 0 && k > 0 && t <= 10.0 {
                nav.on_gnss(&fix(t, 3.0));
            }
            if k % 24 == 0 && t >= 40.0 {
                let mut f = fix(t, h_acc);
                f.p_n.x += offset;
                nav.on_gnss(&f);
            }
        }
        let after: Vec<Transition> = std::iter::from_fn(|| nav.poll_transition())
            .filter(|tr| tr.t >= 39.9)
            .collect();
        (nav, after)
    }

    #[test]
    fn after_an_outage_consistent_fixes_are_taken_at_once_without_flapping() {
        // Both flapped before (issue 13 defect 4): the first fix collapsed σ_h, the velocity
        // carried the filter off the next fixes, those were refused as a jump for 3 s and the
        // mode fell back to dead reckoning (at 42.5 s and 46.7 s).
        for kick in [5.0, 10.0] {
            let (nav, after) = recovery(0.3, 0.0, kick);
            // One transition back to GNSS-aided, at the first fix, and no fall-back.
            assert_eq!(after.len(), 1, "{kick}: {after:?}");
            assert_eq!(after[0].to, Mode::GnssAided);
            assert!(after[0].t < 40.01, "{after:?}");
            let s = nav.stats();
            assert_eq!(s.gnss_rejected, 0, "{kick}: {s:?}");
            assert!(s.gnss_recovery_resets >= 1, "{kick}: {s:?}");
            let e = (nav.position_ned().unwrap() - truth(50.0)).xy().norm();
            assert!(e < 1.0, "{kick}: error {e:.2} m after 10 s of fixes");
        }
    }

    /// 40 s of level flight with 1-Hz fixes at the truth until 26 s (then none: an outage),
    /// except those for which `off(t)` holds, 60 m north.
    fn fly_with_fixes_off_by_60_m(off: impl Fn(f64) -> bool) -> Navigator {
        fly_with_fixes_off_by_60_m_but(off, |_| false)
    }

    /// The same, without the fixes for which `missing(t)` holds (a fix late or lost).
    fn fly_with_fixes_off_by_60_m_but(
        off: impl Fn(f64) -> bool,
        missing: impl Fn(f64) -> bool,
    ) -> Navigator {
        let (mut nav, _) = start(NavigatorConfig::default(), false);
        for k in 0..=(40.0 * 120.0) as usize {
            let t = k as f64 / 120.0;
            nav.on_imu(&imu(t, false));
            if k % 120 == 0 && k > 0 && t <= 26.0 && !missing(t) {
                let mut f = fix(t, 3.0);
                if off(t) {
                    f.p_n.x += 60.0;
                }
                nav.on_gnss(&f);
            }
        }
        nav
    }

    #[test]
    fn a_re_anchoring_without_a_return_still_counts_at_the_outage() {
        // The same, but the fixes stay 60 m off from 20 s (no return): one re-anchoring at
        // ~23 s, then none after 26 s. To the navigator that is an overconfident filter's
        // refused run, and the outage's covariance matching must count it (inflate, never
        // deflate); dropped as a jump, the scale was ~1.
        let nav = fly_with_fixes_off_by_60_m(|t| t >= 20.0);
        let s = nav.stats();
        assert_eq!(s.gnss_resets, 1, "{s:?}");
        assert_eq!(nav.mode(), Mode::DeadReckoning);
        assert!(
            s.outage_covariance_scale > 10.0,
            "scaled by {}",
            s.outage_covariance_scale
        );
    }

    #[test]
    fn a_gnss_jump_re_anchored_on_does_not_scale_the_next_outage_covariance() {
        // 1-Hz fixes at the truth, except 60 m north from 10 to 20 s (a long jump: refused for
        // 3 s, re-anchored on, and again when it ends), none after 26 s. The refused fixes' 60-m
        // residuals described the estimate the re-anchorings replaced; counted in the outage's
        // covariance matching they scaled its whole covariance by k ≈ 100+ (the soak with the
        // S7 sensors: the barometer's bias re-anchored 248 m off, minutes of divergence).
        let nav = fly_with_fixes_off_by_60_m(|t| (10.0..20.0).contains(&t));
        assert_the_jump_was_not_counted(&nav);
    }

    /// Both ends of a long jump re-anchored on, then an outage: the fixes after the last
    /// re-anchoring agree with the filter, so its covariance is scaled little or not at all.
    fn assert_the_jump_was_not_counted(nav: &Navigator) {
        let s = nav.stats();
        assert!(
            s.gnss_resets >= 2,
            "both ends of the jump re-anchored: {s:?}"
        );
        assert_the_outage_was_scaled_little(nav);
    }

    /// In the outage, its covariance scaled little or not at all.
    fn assert_the_outage_was_scaled_little(nav: &Navigator) {
        assert_eq!(nav.mode(), Mode::DeadReckoning);
        let k = nav.stats().outage_covariance_scale;
        assert!(k < 3.0, "scaled by {k}");
    }

    #[test]
    fn a_jump_s_return_refused_when_a_fix_is_missing_does_not_scale_the_covariance() {
        // The long jump as above, but the fix at 21 s is missing: the gap (2 s > begin_after_s)
        // begins the outage's inflation while the jump's return (refused since 20 s) is not yet
        // re-anchored on (23 s). Counted then, the 60-m residuals of both ends of the jump
        // scaled the covariance, and the return, left as the suspect run, again at the outage
        // after 26 s (here k = 25 the last time; soak --s7, segment 37: 166 then 55, and the
        // accelerometer bias came out of it ~2.7 m/s² wrong with a claimed σ of 0.3, which the
        // next reboot's attitude reset exposed: 23.4 m within 10 s of the fixes' return).
        let nav = fly_with_fixes_off_by_60_m_but(
            |t| (10.0..20.0).contains(&t),
            |t| (t - 21.0).abs() < 1e-6,
        );
        assert_the_jump_was_not_counted(&nav);
        // The missing fix leaves the outage's tilt as certain as without it, not widened by the
        // jump's residuals (by √k).
        let tilt = |nav: &Navigator| {
            let p = nav.ekf().unwrap().covariance();
            p[(IE, IE)].max(p[(IE + 1, IE + 1)]).sqrt().to_degrees()
        };
        let all = fly_with_fixes_off_by_60_m(|t| (10.0..20.0).contains(&t));
        let (with, without) = (tilt(&nav), tilt(&all));
        assert!(
            with < 1.5 * without,
            "tilt σ {with:.2}° with the fix missing, {without:.2}° without"
        );
    }

    #[test]
    fn a_short_jump_refused_then_followed_by_a_fused_fix_does_not_scale_the_covariance() {
        // 1-Hz fixes at the truth, except 60 m north at 20 and 21 s (a short jump: refused, not
        // re-anchored on, the fix at 22 s fused), none after 26 s: the refused fixes are inside
        // the outage's 10-s matching window. Counted, their 60-m residuals scaled the outage's
        // covariance by k = 28 here (soak --s7, a 2.5-s jump 10 s before a missing fix: 33).
        let nav = fly_with_fixes_off_by_60_m(|t| (20.0..22.0).contains(&t));
        let s = nav.stats();
        assert_eq!(s.gnss_rejected, 2, "{s:?}");
        assert_eq!(s.gnss_resets, 0, "{s:?}");
        assert_the_outage_was_scaled_little(&nav);
    }

    #[test]
    fn a_refused_fix_that_agrees_with_the_fused_fix_after_it_still_counts() {
        // The rule itself: of two refused fixes, the one 2 m from the fused fix after it (the
        // filter's own 20-m error, seen by both) is evidence of an overconfident filter and stays
        // in the matching; the one 58 m from it (a receiver's jump) leaves.
        let (mut nav, _) = start(NavigatorConfig::default(), false);
        nav.innovations = [(1.0, 50.0), (2.0, 400.0), (3.0, 45.0)].into();
        nav.refused_run = vec![
            (1.0, nalgebra::Vector2::new(20.0, 0.0), 9.0),
            (2.0, nalgebra::Vector2::new(-40.0, 0.0), 9.0),
        ];
        nav.drop_returned_jump(&fix(3.0, 3.0), Some(nalgebra::Vector2::new(18.0, 0.0)));
        assert_eq!(
            nav.innovations.iter().copied().collect::<Vec<_>>(),
            vec![(1.0, 50.0), (3.0, 45.0)]
        );
        assert!(nav.refused_run.is_empty());
    }

    #[test]
    fn after_an_outage_a_fix_far_outside_the_widened_covariance_is_still_a_jump() {
        let (nav, after) = recovery(0.3, 5000.0, 0.0);
        // Refused for the re-anchoring time (3 s at 5 Hz = 15 fixes), then taken as the truth.
        assert!(nav.stats().gnss_rejected >= 14, "{:?}", nav.stats());
        assert_eq!(nav.stats().gnss_recovery_resets, 0, "{:?}", nav.stats());
        assert!(after[0].t > 42.9, "{after:?}");
    }

    #[test]
    fn barometer_samples_are_fused_and_bad_ones_counted() {
        let (mut nav, _) = start(NavigatorConfig::default(), false);
        for k in 0..=(20.0 * 120.0) as usize {
            let t = k as f64 / 120.0;
            nav.on_imu(&imu(t, false));
            if k % 12 == 0 {
                let alt_m = if (5.0..6.0).contains(&t) {
                    f64::NAN
                } else {
                    300.0
                };
                nav.on_baro(&BaroSample {
                    t,
                    alt_m: alt_m + 0.1 * (t * 7.0).sin(),
                });
            }
        }
        let s = nav.stats();
        assert_eq!(s.baro_samples, 201, "{s:?}");
        assert_eq!(s.baro_invalid, 10, "{s:?}");
        assert_eq!(s.baro_bias_sets, 1, "{s:?}");
        assert_eq!(s.baro_fused, 190, "{s:?}");
        let b = nav.ekf().unwrap().baro_bias().unwrap();
        assert!((b - 300.0).abs() < 1.0, "bias {b}");
    }

    #[test]
    fn bad_imu_is_refused_and_counted() {
        let (mut nav, _) = start(NavigatorConfig::default(), false);
        nav.on_imu(&imu(0.0, false));
        nav.on_imu(&ImuSample {
            t: 0.01,
            f_b: Vec3::new(f64::NAN, 0.0, 0.0),
            w_b: Vec3::zeros(),
        });
        nav.on_imu(&imu(0.0, false));
        assert_eq!(nav.stats().imu_refused, 2);
    }
}

/// What the output and the health line read of the filter: the nominal state and the
/// covariance blocks of position, velocity and attitude error, without the filter's layout.
#[derive(Debug, Clone, Copy)]
pub struct PoseView {
    pub state: NavState,
    /// Position (NED, m²), position × attitude error, attitude error (rad²), velocity (m²/s²).
    pub p_pos: nalgebra::Matrix3<f64>,
    pub p_pos_att: nalgebra::Matrix3<f64>,
    pub p_att: nalgebra::Matrix3<f64>,
    pub p_vel: nalgebra::Matrix3<f64>,
    /// Every entry of the whole covariance is finite.
    pub covariance_finite: bool,
    /// Deliberate re-anchorings of the position so far.
    pub position_resets: u64,
}

impl PoseView {
    pub fn of(ekf: &Ekf) -> Self {
        use crate::nav::ekf::{IE, IP, IV};
        let p = ekf.covariance();
        let block = |i: usize, k: usize| p.fixed_view::<3, 3>(i, k).into_owned();
        Self {
            state: *ekf.state(),
            p_pos: block(IP, IP),
            p_pos_att: block(IP, IE),
            p_att: block(IE, IE),
            p_vel: block(IV, IV),
            covariance_finite: p.iter().all(|x| x.is_finite()),
            position_resets: ekf.stats().position_resets,
        }
    }

    /// √(σ_N² + σ_E²), m.
    pub fn horizontal_sigma_m(&self) -> f64 {
        (self.p_pos[(0, 0)] + self.p_pos[(1, 1)]).max(0.0).sqrt()
    }
}

impl Navigator {
    /// The pose view of the filter, once initialised.
    pub fn pose(&self) -> Option<PoseView> {
        self.ekf.as_ref().map(PoseView::of)
    }

    /// A completed window waits for the network ([`Navigator::run_network`]).
    pub fn has_pending_window(&self) -> bool {
        self.pending.is_some()
    }
}
