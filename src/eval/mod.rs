//! Offline evaluation of PROTOCOL.md's scenarios on recorded flights: drives the same navigator
//! the daemon runs, over dataset paths, IMUs and GNSS noise draws, and scores the result against
//! the reference.

pub mod ahrs;
pub mod gnss_sim;
pub mod labels;
pub mod metrics;
pub mod outage;
pub mod plan;
pub mod plot;
pub mod report;

use crate::dataset::windows::reference_label;
use crate::dataset::{FlightPath, ImuStream};
use crate::earth::Origin;
use crate::frames::{Euler, ImuSample, Vec3};
use crate::mqn::dr::{self, DrEquations};
use crate::mqn::model::Model;
use crate::mqn::window::WINDOW;
use crate::nav::aiding::constraints::Vehicle;
use crate::nav::aiding::gnss::GnssFix;
use crate::nav::aiding::heading::HeadingRate;
use crate::nav::config::EstimatorConfig;
use crate::nav::ins::{NavState, Strapdown};
use crate::nav::navigator::{
    Mode, NavStats, Navigator, NavigatorConfig, NetworkUse, Regressor, UpdateModel,
};
use crate::nav::window_log::{WindowFate, WindowRecord};
use metrics::ErrorStats;
use nalgebra::Matrix2;
use std::sync::Arc;

/// PROTOCOL.md's scenarios.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
pub enum Scenario {
    /// S1: GNSS at 1 Hz for the whole path.
    InsGnss,
    /// S2: pure inertial from t0.
    Ins,
    /// S3: network dead reckoning only.
    MqnDr,
    /// S4: INS + network update every second, no GNSS.
    MqnEkf,
    /// S5: GNSS at whole seconds + network update at +0.5 s.
    MqnInsGnss,
    /// S6: GNSS for the first 10 s, then none; the navigator decides (scored over the outage).
    Outage,
    /// S7: as S6 with PROTOCOL.md's field sensors: a receiver that also reports velocity and a
    /// barometer throughout (scored over the outage).
    FieldOutage,
}

/// How a scenario is run: for S3–S6 the paper's method or ours; for S7 which aiding the
/// navigator has in the outage (each with the S7 receiver and barometer).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// The paper's equations (DR) and position update.
    Paper,
    /// Ours: vector dead reckoning, displacement update with cloning, AHRS heading aiding.
    Ours,
    /// S7: the INS alone (no network).
    Ins,
    /// S7: the INS with the platform's motion constraints and no network: what the motion model
    /// alone gives, the baseline of issue 12's "time to 10 m at least 1.5× INS + constraints".
    InsConstraints,
    /// S7: the INS and our network update in the outage (as S6 ours).
    InsNetwork,
    /// S7: as [`Variant::InsNetwork`] with the platform's motion constraints
    /// ([`enable_constraints`]).
    InsNetworkConstraints,
}

impl Variant {
    pub fn name(self) -> &'static str {
        match self {
            Variant::Paper => "paper",
            Variant::Ours => "ours",
            Variant::Ins => "ins",
            Variant::InsConstraints => "ins+constraints",
            Variant::InsNetwork => "ins+network",
            Variant::InsNetworkConstraints => "ins+network+constraints",
        }
    }
    /// S7's configurations that this build can run.
    pub fn field_outage() -> Vec<Variant> {
        if enable_constraints(&mut EstimatorConfig::default()) {
            vec![
                Variant::Ins,
                Variant::InsConstraints,
                Variant::InsNetwork,
                Variant::InsNetworkConstraints,
            ]
        } else {
            vec![Variant::Ins, Variant::InsNetwork]
        }
    }
}

/// The hook for S7's "INS + network + constraints": switch the estimator's motion constraints
/// (issue 11 item 3) on in `est` and return true; false where this build has none, and the
/// configuration is then not run. Throughout the outage: the platform (from the model's
/// metadata) picks which.
pub fn enable_constraints(est: &mut EstimatorConfig) -> bool {
    est.constraints.apply = crate::nav::aiding::constraints::ConstraintUse::Outages;
    true
}

/// GNSS is available for this long at the start of S6, s.
pub const OUTAGE_AFTER_S: f64 = 10.0;

impl Scenario {
    pub const ALL: [Scenario; 7] = [
        Self::InsGnss,
        Self::Ins,
        Self::MqnDr,
        Self::MqnEkf,
        Self::MqnInsGnss,
        Self::Outage,
        Self::FieldOutage,
    ];

    pub fn id(self) -> &'static str {
        ["S1", "S2", "S3", "S4", "S5", "S6", "S7"][self as usize]
    }
    pub fn name(self) -> &'static str {
        [
            "ins-gnss",
            "ins",
            "mqn-dr",
            "mqn-ekf",
            "mqn-ins-gnss",
            "outage",
            "field-outage",
        ][self as usize]
    }
    /// Whether the scenario uses simulated GNSS (and is therefore run for several noise draws).
    pub fn uses_gnss(self) -> bool {
        matches!(
            self,
            Self::InsGnss | Self::MqnInsGnss | Self::Outage | Self::FieldOutage
        )
    }
    pub fn uses_network(self) -> bool {
        matches!(
            self,
            Self::MqnDr | Self::MqnEkf | Self::MqnInsGnss | Self::Outage | Self::FieldOutage
        )
    }
    /// GNSS is lost after [`OUTAGE_AFTER_S`] and the figures are over the outage (S6, S7).
    pub fn has_outage(self) -> bool {
        matches!(self, Self::Outage | Self::FieldOutage)
    }
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL
            .into_iter()
            .find(|x| x.id().eq_ignore_ascii_case(s) || x.name() == s)
    }
}

/// One point of an estimated track, at a reference sample time.
#[derive(Debug, Clone, Copy)]
pub struct TrackPoint {
    pub t: f64,
    pub reference: Vec3,
    pub estimate: Vec3,
    /// The estimate's horizontal position covariance (N, E), where the method has one.
    pub cov_h: Option<Matrix2<f64>>,
    /// The estimate's yaw and its σ (rad), where the method has them (the outage diagnostics).
    pub yaw_sigma: Option<(f64, f64)>,
    /// The filter's gyroscope bias estimate (rad/s, body), where the method has one (the S4
    /// heading diagnostics).
    pub gyro_bias: Option<Vec3>,
    /// Its 1-σ per axis (rad/s), from the filter's covariance (the car outage diagnostics).
    pub gyro_bias_sigma: Option<Vec3>,
}

/// Result of one scenario on one path, IMU and draw.
#[derive(Debug, Clone)]
pub struct RunOutput {
    pub errors: ErrorStats,
    pub nav: NavStats,
    pub filter: crate::nav::ekf::FilterStats,
    /// Kept only when asked for (for plots).
    pub track: Vec<TrackPoint>,
    pub fixes: Vec<GnssFix>,
    /// The horizontal error after the loss (S6, S7).
    pub outage: Option<outage::OutageSeries>,
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("{path} IMU {imu}: {msg}")]
    Unusable { path: String, imu: u32, msg: String },
}

/// A scenario and, for the network scenarios, whose method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Case {
    pub scenario: Scenario,
    pub variant: Option<Variant>,
}

impl Case {
    pub const fn new(scenario: Scenario, variant: Option<Variant>) -> Self {
        Self { scenario, variant }
    }
}

/// The protocol's initial state: index of the first IMU sample used and the state at its time.
///
/// t0 is the first reference sample inside the IMU's span. Position and velocity (central
/// differences) come from the reference; attitude from the reference roll/pitch/heading where the
/// dataset has them, otherwise roll/pitch by accelerometer levelling over the first 0.5 s and
/// heading from the reference course.
/// The span of one run: [`initial_state`] (its IMU sample index and state at the protocol's t0)
/// and the end, that of the shorter of IMU and reference. Every driver of a path (the
/// scenarios, the smoothed labels, the replay harness) runs over it.
pub fn run_span(
    path: &FlightPath,
    imu: &ImuStream,
    origin: &Origin,
) -> Result<(usize, NavState, f64), EvalError> {
    let (k0, init) = initial_state(path, imu, origin)?;
    let t_end = imu
        .samples
        .last()
        .map_or(init.t, |s| s.t)
        .min(path.reference.last().map_or(init.t, |s| s.t));
    Ok((k0, init, t_end))
}

pub fn initial_state(
    path: &FlightPath,
    imu: &ImuStream,
    origin: &Origin,
) -> Result<(usize, NavState), EvalError> {
    let bad = |msg: &str| EvalError::Unusable {
        path: path.name.clone(),
        imu: imu.id,
        msg: msg.to_string(),
    };
    let (first, last) = match (imu.samples.first(), imu.samples.last()) {
        (Some(a), Some(b)) => (a.t, b.t),
        _ => return Err(bad("no IMU samples")),
    };
    let r = &path.reference;
    let i0 = r
        .iter()
        .position(|s| s.t >= first - 1e-6)
        .ok_or_else(|| bad("reference ends before the IMU starts"))?;
    if r.len() < i0 + 3 || r[i0].t > last {
        return Err(bad("reference and IMU do not overlap"));
    }
    let t0 = r[i0].t;
    let k0 = imu.samples.partition_point(|s| s.t < t0 - 1e-6);
    let (a, b) = if i0 > 0 {
        (&r[i0 - 1], &r[i0 + 1])
    } else {
        (&r[i0], &r[i0 + 1])
    };
    let v_n = (b.p_n - a.p_n) / (b.t - a.t);
    let att = match r[i0].att {
        Some(e) => e,
        None => {
            let n = ((0.5 * crate::mqn::window::RATE_HZ) as usize).max(1);
            let f: Vec3 = imu.samples[k0..]
                .iter()
                .take(n)
                .map(|s| s.f_b)
                .sum::<Vec3>()
                / n as f64;
            // Levelling (Groves eq. 5.101): f_b ≈ −C_n^b g at rest.
            let roll = (-f.y).atan2(-f.z);
            let pitch = f.x.atan2((f.y * f.y + f.z * f.z).sqrt());
            let d = r[(i0 + 10).min(r.len() - 1)].p_n - r[i0].p_n;
            let yaw = if d.xy().norm() > 0.05 {
                d.y.atan2(d.x)
            } else {
                v_n.y.atan2(v_n.x)
            };
            Euler { roll, pitch, yaw }
        }
    };
    let state = NavState {
        t: imu.samples[k0].t,
        pos: origin.to_geodetic(&r[i0].p_n),
        v_n,
        q: att.to_quat(),
        b_a: Vec3::zeros(),
        b_g: Vec3::zeros(),
    };
    Ok((k0, state))
}

/// Everything a run needs besides the data.
#[derive(Clone)]
pub struct RunContext {
    pub estimator: EstimatorConfig,
    pub navigator: NavigatorConfig,
    pub model: Option<Arc<Model>>,
}

/// Scores estimates at reference sample times, interpolating the position and its horizontal
/// covariance linearly between the estimator's epochs.
struct Scorer<'a> {
    refs: &'a [crate::frames::RefSample],
    next: usize,
    from_t: f64,
    prev: Option<(f64, Vec3, Option<Matrix2<f64>>)>,
    errors: ErrorStats,
    track: Option<Vec<TrackPoint>>,
    /// The horizontal error from `from_t` on, where the scenario has an outage.
    outage: Option<outage::OutageSeries>,
}

impl<'a> Scorer<'a> {
    fn new(refs: &'a [crate::frames::RefSample], t0: f64, from_t: f64, keep: bool) -> Self {
        Self {
            refs,
            next: refs.partition_point(|s| s.t < t0 - 1e-6),
            from_t,
            prev: None,
            errors: ErrorStats::default(),
            track: keep.then(Vec::new),
            outage: None,
        }
    }

    /// Keep the error series from `from_t` on (S6, S7).
    fn with_outage(mut self) -> Self {
        self.outage = Some(outage::OutageSeries::default());
        self
    }

    /// The outage series, with the reference's horizontal distance over it.
    fn finish_outage(&mut self) -> Option<outage::OutageSeries> {
        let mut o = self.outage.take()?;
        let (a, b) = (self.from_t, self.from_t + o.length_s);
        o.distance_m = self
            .refs
            .windows(2)
            .filter(|w| w[0].t >= a - 1e-9 && w[1].t <= b + 1e-9)
            .map(|w| (w[1].p_n - w[0].p_n).xy().norm())
            .sum();
        Some(o)
    }

    /// The estimate `p` at time `t`, with its horizontal covariance where the method has one.
    fn at(
        &mut self,
        t: f64,
        p: Vec3,
        p_h: Option<Matrix2<f64>>,
        yaw_sigma: Option<(f64, f64)>,
        gyro_bias: Option<(Vec3, Vec3)>,
    ) {
        while self.next < self.refs.len() && self.refs[self.next].t <= t + 1e-9 {
            let r = &self.refs[self.next];
            let (est, cov) = match self.prev {
                Some((tp, pp, cp)) if r.t < t && t > tp => {
                    let w = (r.t - tp) / (t - tp);
                    let cov = cp.zip(p_h).map(|(a, b)| a + (b - a) * w);
                    (pp + (p - pp) * w, cov)
                }
                _ => (p, p_h),
            };
            if r.t >= self.from_t - 1e-9 {
                let e = est - r.p_n;
                match cov {
                    Some(c) => self.errors.add_with_covariance(&e, &c),
                    None => self.errors.add(&e),
                }
                if let Some(o) = &mut self.outage {
                    let nees = cov.and_then(|c| metrics::horizontal_nees(&e, &c));
                    o.push(r.t - self.from_t, e.xy().norm(), nees);
                }
            }
            if let Some(tr) = &mut self.track {
                tr.push(TrackPoint {
                    t: r.t,
                    reference: r.p_n,
                    estimate: est,
                    cov_h: cov,
                    yaw_sigma,
                    gyro_bias: gyro_bias.map(|b| b.0),
                    gyro_bias_sigma: gyro_bias.map(|b| b.1),
                });
            }
            self.next += 1;
        }
        self.prev = Some((t, p, p_h));
    }
}

/// Run one scenario (and variant, for the network scenarios) on one path and IMU with GNSS draw
/// `draw`.
pub fn run(
    scenario: Scenario,
    variant: Variant,
    path: &FlightPath,
    imu: &ImuStream,
    draw: u32,
    ctx: &RunContext,
    keep_track: bool,
) -> Result<RunOutput, EvalError> {
    run_observed(
        scenario,
        variant,
        path,
        imu,
        draw,
        ctx,
        keep_track,
        &mut |_, _| {},
    )
}

/// [`run`], showing the navigator to `observe` after each IMU sample it took (before the
/// measurements of that moment): for diagnostics that need the filter's own state, such as
/// `examples/window_displacement_diag.rs`.
#[allow(clippy::too_many_arguments)]
pub fn run_observed(
    scenario: Scenario,
    variant: Variant,
    path: &FlightPath,
    imu: &ImuStream,
    draw: u32,
    ctx: &RunContext,
    keep_track: bool,
    observe: &mut dyn FnMut(&Navigator, &ImuSample),
) -> Result<RunOutput, EvalError> {
    let origin = Origin::protocol_default();
    let (k0, init, t_end) = run_span(path, imu, &origin)?;
    let samples = &imu.samples[k0..];
    let unusable = |msg: &str| EvalError::Unusable {
        path: path.name.clone(),
        imu: imu.id,
        msg: msg.to_string(),
    };
    // S6 and S7 may run without a network (the navigator then has only the INS in the outage).
    if scenario.uses_network() && !scenario.has_outage() && ctx.model.is_none() {
        return Err(unusable("this scenario needs a model (--model)"));
    }
    let ahrs = ahrs::calibrated_ahrs_yaw(path, imu);
    if scenario == Scenario::MqnDr {
        return Ok(dead_reckon(
            variant,
            path,
            imu,
            k0,
            &init,
            t_end,
            ctx,
            ahrs.as_deref(),
            &origin,
            keep_track,
        ));
    }
    let field = (scenario == Scenario::FieldOutage).then_some(&gnss_sim::FieldSensors::PROTOCOL);
    let mut fixes = if scenario.uses_gnss() {
        gnss_sim::simulate_receiver(
            &ctx.estimator.gnss.simulation,
            field,
            path,
            imu.id,
            draw,
            init.t,
            t_end,
        )
    } else {
        Vec::new()
    };
    // The barometer runs through the outage (S7 only).
    let baro = field.map_or_else(Vec::new, |f| {
        gnss_sim::simulate_baro(f, path, imu.id, draw, init.t, t_end)
    });
    let score_from = if scenario.has_outage() {
        fixes.retain(|f| f.t <= init.t + OUTAGE_AFTER_S + 1e-9);
        init.t + OUTAGE_AFTER_S
    } else {
        init.t
    };
    let mut ncfg = ctx.navigator;
    let mut estimator = ctx.estimator;
    // The platform is known from the dataset even where no model names it (S1, S2, S7 INS
    // alone): it picks the IMU's noise profile and the constraints. A configured one stands.
    if estimator.vehicle.is_none() {
        estimator.vehicle = Some(match path.platform {
            crate::dataset::Platform::Quadrotor => Vehicle::Multirotor,
            crate::dataset::Platform::RcCar => Vehicle::Ground,
        });
    }
    ncfg.update_model = match variant {
        Variant::Paper => UpdateModel::Paper,
        _ => UpdateModel::Displacement,
    };
    // The paper's method stays the paper's: its network is gated by periodic motion alone, not
    // by our out-of-distribution score, on every platform (ours leaves a car's detector out).
    if variant == Variant::Paper {
        ncfg.ood_gate.enabled = false;
        ncfg.require_periodic.get_or_insert(true);
    }
    match scenario {
        Scenario::InsGnss | Scenario::Ins => ncfg.network_use = NetworkUse::Off,
        Scenario::MqnEkf => {
            ncfg.network_use = NetworkUse::Always;
            ncfg.require_periodic = Some(false);
        }
        Scenario::MqnInsGnss => {
            ncfg.network_use = NetworkUse::Always;
            ncfg.require_periodic = Some(false);
            // Windows end half-way between fixes: they start 119 samples before k + 0.5 s.
            ncfg.window_phase_s = 0.5 + 1.0 / crate::mqn::window::RATE_HZ;
        }
        Scenario::Outage => ncfg.network_use = NetworkUse::Outages,
        Scenario::FieldOutage => match variant {
            Variant::Ins => ncfg.network_use = NetworkUse::Off,
            Variant::InsConstraints | Variant::InsNetworkConstraints
                if !enable_constraints(&mut estimator) =>
            {
                return Err(unusable("this build has no motion constraints"));
            }
            Variant::InsConstraints => ncfg.network_use = NetworkUse::Off,
            _ => ncfg.network_use = NetworkUse::Outages,
        },
        Scenario::MqnDr => unreachable!("handled above"),
    }
    let uses_network = scenario.uses_network() && ncfg.network_use != NetworkUse::Off;
    let regressor = if uses_network {
        ctx.model.clone().map(|m| Box::new(m) as Box<dyn Regressor>)
    } else {
        None
    };
    let mut nav = Navigator::new(ncfg, estimator, origin, regressor, Some(imu.id))
        .with_heading_rate(HeadingRate::WholeSeconds);
    if scenario.has_outage() && uses_network {
        nav = nav.with_window_log();
    }
    nav.initialise(init);
    let feed_heading = uses_network && ahrs.is_some();
    let (mut next_fix, mut next_baro) = (0, 0);
    let mut scorer = Scorer::new(&path.reference, init.t, score_from, keep_track);
    if scenario.has_outage() {
        scorer = scorer.with_outage();
    }
    // The learnt gate as the outage found it (its error states move with the outage's windows).
    let mut agreement_at_loss = None;
    for (j, s) in samples.iter().enumerate() {
        if s.t > t_end + 1e-9 {
            break;
        }
        nav.on_imu(s);
        observe(&nav, s);
        if agreement_at_loss.is_none() && nav.mode() == Mode::DeadReckoning && s.t >= score_from {
            agreement_at_loss = nav.network_agreement();
        }
        while next_fix < fixes.len() && fixes[next_fix].t <= s.t + 1e-9 {
            nav.on_gnss(&fixes[next_fix]);
            next_fix += 1;
        }
        while next_baro < baro.len() && baro[next_baro].t <= s.t + 1e-9 {
            nav.on_baro(&baro[next_baro]);
            next_baro += 1;
        }
        if feed_heading {
            if let Some(psi) = ahrs.as_ref().and_then(|a| a.get(k0 + j)) {
                nav.on_heading(s.t, *psi);
            }
        }
        if let (Some(p), Some(ekf)) = (nav.position_ned(), nav.ekf()) {
            let p_h = ekf
                .covariance()
                .fixed_view::<2, 2>(crate::nav::ekf::IP, crate::nav::ekf::IP)
                .into_owned();
            let yaw = ekf.state().q.euler_angles().2;
            let var_psi = ekf.covariance()[(crate::nav::ekf::IE + 2, crate::nav::ekf::IE + 2)];
            let yaw_sigma = Some((yaw, var_psi.max(0.0).sqrt()));
            let sigma_bg = Vec3::from_fn(|i, _| {
                ekf.covariance()[(crate::nav::ekf::IBG + i, crate::nav::ekf::IBG + i)]
                    .max(0.0)
                    .sqrt()
            });
            scorer.at(
                s.t,
                p,
                Some(p_h),
                yaw_sigma,
                Some((ekf.state().b_g, sigma_bg)),
            );
        }
    }
    let ekf = nav.ekf().expect("initialised");
    let mut outage = scorer.finish_outage();
    if let (Some(o), Some(log)) = (outage.as_mut(), nav.window_log()) {
        o.windows = score_windows(path, log, score_from);
        o.agreement = agreement_at_loss;
    }
    Ok(RunOutput {
        outage,
        errors: scorer.errors,
        nav: *nav.stats(),
        filter: *ekf.stats(),
        track: scorer.track.unwrap_or_default(),
        fixes,
    })
}

/// The fate of each network window that ended after the loss at `from_t`, with the horizontal
/// error of the network's displacement against the reference's label of the same span (the
/// DRMSE's labels, [`crate::dataset::windows::reference_label`]).
fn score_windows(
    path: &FlightPath,
    log: &[WindowRecord],
    from_t: f64,
) -> Vec<(WindowFate, Option<f64>)> {
    log.iter()
        .filter(|w| w.t_b >= from_t - 1e-9)
        .map(|w| {
            let e = w
                .disp_h
                .zip(reference_label(path, w.t_a, w.t_b))
                .map(|(m, (dp, psi))| {
                    (m - crate::mqn::window::ned_to_heading(&dp, psi))
                        .xy()
                        .norm()
                });
            (w.fate, e)
        })
        .collect()
}

/// S3: the network alone. Heading: the calibrated AHRS yaw where the IMU has one, otherwise the yaw
/// of a free-running INS (PROTOCOL.md).
#[allow(clippy::too_many_arguments)]
fn dead_reckon(
    variant: Variant,
    path: &FlightPath,
    imu: &ImuStream,
    k0: usize,
    init: &NavState,
    t_end: f64,
    ctx: &RunContext,
    ahrs: Option<&[f64]>,
    origin: &Origin,
    keep: bool,
) -> RunOutput {
    let model = ctx.model.as_ref().expect("checked by the caller");
    let eq = match variant {
        Variant::Paper => DrEquations::Paper,
        _ => DrEquations::Vector,
    };
    let mut ins = Strapdown::new(*init);
    let mut scorer = Scorer::new(&path.reference, init.t, init.t, keep);
    let mut p = origin.to_ned(&init.pos);
    let mut nav = NavStats::default();
    let samples = &imu.samples;
    let mut k = k0;
    let mut yaw_at = Vec::with_capacity(samples.len());
    for s in &samples[k0..] {
        ins.step(s);
        yaw_at.push(Euler::from_quat(&ins.state.q).yaw);
    }
    scorer.at(samples[k0].t, p, None, None, None);
    while k + WINDOW <= samples.len() && samples[k + WINDOW - 1].t <= t_end + 1e-9 {
        let input = crate::mqn::window::pack(&samples[k..k + WINDOW]);
        nav.windows += 1;
        let psi = ahrs
            .and_then(|a| a.get(k).copied())
            .unwrap_or(yaw_at[k - k0]);
        match model.predict(&input, Some(imu.id)) {
            Ok(pred) => {
                let p_start = p;
                let dp = dr::window_displacement(&pred, psi, eq) * dr::span_to_stride(WINDOW);
                // Positions inside the window are interpolated linearly for scoring.
                for (j, x) in samples[k..(k + WINDOW).min(samples.len())]
                    .iter()
                    .enumerate()
                    .skip(1)
                {
                    let at = p_start + dp * (j as f64 / WINDOW as f64);
                    scorer.at(x.t, at, None, None, None);
                }
                p = p_start + dp;
                nav.network_updates += 1;
            }
            Err(_) => nav.network_errors += 1,
        }
        k += WINDOW;
        if let Some(x) = samples.get(k) {
            scorer.at(x.t, p, None, None, None);
        }
    }
    RunOutput {
        errors: scorer.errors,
        nav,
        filter: Default::default(),
        track: scorer.track.unwrap_or_default(),
        fixes: Vec::new(),
        outage: None,
    }
}

/// Distance-regression errors of a model on the non-overlapping test windows of one IMU:
/// (d − d̂) and (Δh − Δĥ) per window.
pub fn distance_errors(
    model: &dyn Regressor,
    path: &FlightPath,
    imu_index: usize,
) -> Vec<(f64, f64)> {
    let imu = &path.imus[imu_index];
    crate::dataset::windows::windows(path, imu_index, WINDOW)
        .iter()
        .filter_map(|w| {
            model
                .predict(&w.input, Some(imu.id))
                .ok()
                .map(|p| (w.d - p.d, w.dh - p.dh))
        })
        .collect()
}
