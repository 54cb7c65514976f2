//! Motion constraints: what the platform's physics says about its velocity, so that the INS never
//! runs free when the network is gated out or unsure (issue 11 item 3).
//!
//! * a **ground vehicle** does not slide sideways nor leave the road ([`nhc`]: non-holonomic
//!   constraints, Groves §15.4 / Shin 2001), and the network's distance per window is its forward
//!   speed ([`nhc::ForwardSpeed`]);
//! * a **multirotor**'s horizontal specific force is its rotor drag, −k times its body velocity
//!   ([`drag`]: Martin & Salaün 2010, Leishman et al. 2014);
//! * either one at rest has zero velocity ([`zupt`]).
//!
//! The vehicle class comes from the estimator's configuration (`vehicle:`) and from the model's
//! metadata (`platform`); the two must agree ([`Vehicle::resolve`]). [`ConstraintAiding`] is
//! what the navigator owns: it decides when the constraints apply ([`ConstraintUse`]) and at
//! which rate, and counts every outcome. Off by default, so the paper's scenarios are unchanged.

use crate::config::{Problems, Validate};
use crate::frames::{Euler, ImuSample, Vec3};
use crate::mqn::model::Prediction;
use crate::nav::aiding::drag::{DragConfig, DragOffset, RotorDrag};
use crate::nav::aiding::fuse;
use crate::nav::aiding::nhc::{
    ForwardSpeed, ForwardSpeedConfig, LeverFit, NhcConfig, NonHolonomic,
};
use crate::nav::aiding::zupt::{
    GroundState, SaidGroundState, ZeroVelocity, ZuptConfig, ZuptDetector,
};
use crate::nav::aiding::Nominal;
use crate::nav::ekf::{Ekf, UpdateOutcome, IV, N};
use nalgebra::{Matrix3, SMatrix};
use serde::{Deserialize, Serialize};

/// The platform class, which decides the constraints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Vehicle {
    Multirotor,
    Ground,
}

/// The model's metadata names a platform of another class than the configuration's.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("the model's metadata names platform {platform:?} ({found:?}), but the estimator's configuration says vehicle: {configured:?}")]
pub struct VehicleConflict {
    pub platform: String,
    pub found: Vehicle,
    pub configured: Vehicle,
}

impl Vehicle {
    /// The class of a model's `platform` string; None for one this table does not know.
    pub fn of_platform(platform: &str) -> Option<Vehicle> {
        let p = platform.to_ascii_lowercase().replace(['-', '_', ' '], "");
        match p.as_str() {
            "quadrotor" | "quadcopter" | "hexarotor" | "hexacopter" | "octorotor"
            | "octocopter" | "multirotor" | "multicopter" | "copter" | "drone" => {
                Some(Vehicle::Multirotor)
            }
            "rccar" | "car" | "rover" | "ground" | "groundvehicle" | "ugv" => Some(Vehicle::Ground),
            _ => None,
        }
    }

    /// The configured class, else the model's; an error where both are known and differ.
    pub fn resolve(
        configured: Option<Vehicle>,
        platform: Option<&str>,
    ) -> Result<Option<Vehicle>, VehicleConflict> {
        let found = platform.and_then(|p| Vehicle::of_platform(p).map(|v| (p, v)));
        match (configured, found) {
            (Some(c), Some((p, f))) if c != f => Err(VehicleConflict {
                platform: p.to_string(),
                found: f,
                configured: c,
            }),
            (Some(c), _) => Ok(Some(c)),
            (None, f) => Ok(f.map(|(_, v)| v)),
        }
    }
}

/// When the constraints are fused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ConstraintUse {
    /// Never (the paper's scenarios).
    Off,
    /// In dead reckoning while the network gives no confident update: its last window was
    /// gated out or refused, or its horizontal 1-σ exceeded `weak_sigma_m`.
    NetworkWeak,
    /// Throughout dead reckoning.
    Outages,
    /// Also between GNSS fixes.
    Always,
}

/// The constraints' settings (`constraints:` in the estimator's configuration).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ConstraintConfig {
    #[serde(rename = "use")]
    pub apply: ConstraintUse,
    /// Rate of the non-holonomic, drag and zero-velocity updates, Hz. Their errors are
    /// correlated over about this interval, which their 1-σ values assume.
    pub rate_hz: f64,
    /// A network update with a larger horizontal 1-σ counts as weak, m.
    pub weak_sigma_m: f64,
    /// The IMU's mounting: the rotation from the IMU's (FRD) axes to the vehicle's, 3-2-1 Euler
    /// angles (roll, pitch, yaw), deg. Zero where the loader or the autopilot already gives
    /// body axes.
    pub mounting_rpy_deg: [f64; 3],
    pub nhc: NhcConfig,
    pub forward_speed: ForwardSpeedConfig,
    pub drag: DragConfig,
    pub zupt: ZuptConfig,
}

impl Default for ConstraintConfig {
    fn default() -> Self {
        Self {
            apply: ConstraintUse::Off,
            rate_hz: 10.0,
            weak_sigma_m: 1.0,
            mounting_rpy_deg: [0.0; 3],
            nhc: NhcConfig::default(),
            forward_speed: ForwardSpeedConfig::default(),
            drag: DragConfig::default(),
            zupt: ZuptConfig::default(),
        }
    }
}

impl ConstraintConfig {
    /// Whether a ground vehicle's non-holonomic constraint runs in dead reckoning.
    pub fn nhc_in_outages(&self) -> bool {
        self.apply != ConstraintUse::Off && self.nhc.enabled
    }
}

impl Validate for ConstraintConfig {
    fn check(&self, p: &mut Problems) {
        p.positive("rate_hz", self.rate_hz);
        p.within("rate_hz", self.rate_hz, 0.01, crate::mqn::window::RATE_HZ);
        p.positive("weak_sigma_m", self.weak_sigma_m);
        for (i, a) in self.mounting_rpy_deg.iter().enumerate() {
            p.check(
                &format!("mounting_rpy_deg[{i}]"),
                a.is_finite() && a.abs() <= 180.0,
                || format!("must be an angle within ±180 deg (got {a})"),
            );
        }
        p.nested("nhc", &self.nhc);
        p.nested("forward_speed", &self.forward_speed);
        p.nested("drag", &self.drag);
        p.nested("zupt", &self.zupt);
    }
}

/// The IMU's mounting and the vehicle-frame velocity every constraint reads.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mounting {
    /// C_b^v: resolves IMU-frame vectors in the vehicle frame.
    pub c_vb: Matrix3<f64>,
}

impl Default for Mounting {
    fn default() -> Self {
        Self {
            c_vb: Matrix3::identity(),
        }
    }
}

impl Mounting {
    pub fn from_rpy_deg(rpy: [f64; 3]) -> Self {
        let e = Euler {
            roll: rpy[0].to_radians(),
            pitch: rpy[1].to_radians(),
            yaw: rpy[2].to_radians(),
        };
        // The IMU's attitude in the vehicle frame, as an attitude in the navigation frame is C_b^n.
        Self {
            c_vb: *e.to_quat().to_rotation_matrix().matrix(),
        }
    }

    /// The vehicle-frame velocity v_v = C_b^v C_n^b v_n and its Jacobian: with
    /// C_b^n(true) = (I + [ε×]) C_b^n(est), v_v(truth) − v_v(x) ≈ C_b^v C_n^b (δv + [v_n×] ε).
    pub fn velocity(&self, x: &Nominal) -> (Vec3, SMatrix<f64, 3, N>) {
        let c_n_to_b = *x.state.q.inverse().to_rotation_matrix().matrix();
        let c = self.c_vb * c_n_to_b;
        let mut h = SMatrix::<f64, 3, N>::zeros();
        h.fixed_view_mut::<3, 3>(0, IV).copy_from(&c);
        h.fixed_view_mut::<3, 3>(0, crate::nav::ekf::IE)
            .copy_from(&(c * x.state.v_n.cross_matrix()));
        (c * x.state.v_n, h)
    }
}

/// Outcomes of one constraint.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Counts {
    pub fused: u64,
    /// Refused by the innovation gate.
    pub rejected: u64,
    /// Not predictable or not finite (the filter untouched).
    pub invalid: u64,
}

impl Counts {
    fn add(&mut self, o: UpdateOutcome) {
        match o {
            UpdateOutcome::Accepted { .. } => self.fused += 1,
            UpdateOutcome::Rejected { .. } => self.rejected += 1,
            UpdateOutcome::Invalid => self.invalid += 1,
        }
    }
}

/// Counters of the constraints, in the navigator's [`crate::nav::navigator::NavStats`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct ConstraintStats {
    pub nhc: Counts,
    pub forward_speed: Counts,
    pub drag: Counts,
    pub zupt: Counts,
    /// Intervals the zero-velocity detector called at rest (and a zero velocity was tried).
    pub at_rest: u64,
    /// Intervals a multirotor's detector called at rest where its autopilot did not say it is
    /// on the ground (airborne, or not said lately): no zero velocity.
    pub at_rest_not_on_ground: u64,
    /// Aided intervals the drag offset learnt from, and those it refused as outliers.
    pub drag_offset_learnt: u64,
    pub drag_offset_refused: u64,
    /// Times the drag offset was found to have changed and was learnt anew.
    pub drag_offset_changes: u64,
    /// The aided lateral velocity at the IMU against the yaw rate: the lever arm it shows.
    pub lever_fit: LeverFit,
}

/// χ² gates at 99.9 % (1, 2, 3 dof): a constraint that disagrees this much with the state is a
/// manoeuvre the model does not cover (a skid, a gust), not information.
const GATE_1: f64 = 10.83;
const GATE_2: f64 = 13.82;
const GATE_3: f64 = 16.27;

/// The constraints of one vehicle, as the navigator owns them.
#[derive(Debug, Clone)]
pub struct ConstraintAiding {
    cfg: ConstraintConfig,
    vehicle: Option<Vehicle>,
    mounting: Mounting,
    zupt: ZuptDetector,
    /// What the autopilot said of the vehicle being on the ground ([`ConstraintAiding::on_ground_state`]).
    ground: SaidGroundState,
    drag_offset: DragOffset,
    /// Time of the next constraint update.
    next_t: f64,
    /// Sum and count of the specific force since the last update (the drag measurement is
    /// their mean: the vibration averages out).
    f_sum: Vec3,
    /// And of the angular rate (the lever arm's ω: a vibration averages out of it too).
    w_sum: Vec3,
    f_n: u32,
    /// Time of the last confident network update.
    last_confident_t: f64,
}

impl ConstraintAiding {
    pub fn new(cfg: ConstraintConfig, vehicle: Option<Vehicle>) -> Self {
        Self {
            cfg,
            vehicle,
            mounting: Mounting::from_rpy_deg(cfg.mounting_rpy_deg),
            zupt: ZuptDetector::new(cfg.zupt),
            ground: SaidGroundState::default(),
            drag_offset: DragOffset::new(cfg.drag),
            next_t: f64::NEG_INFINITY,
            f_sum: Vec3::zeros(),
            w_sum: Vec3::zeros(),
            f_n: 0,
            last_confident_t: f64::NEG_INFINITY,
        }
    }

    pub fn vehicle(&self) -> Option<Vehicle> {
        self.vehicle
    }

    /// The autopilot says at time t whether the vehicle is on the ground.
    pub fn on_ground_state(&mut self, t: f64, g: GroundState) {
        self.ground.set(t, g);
    }

    /// Whether a zero velocity may be fused where the IMU looks at rest: a multirotor's only
    /// where its autopilot says it is on the ground (unaccelerated flight looks as quiet).
    fn may_be_at_rest(&self, t: f64, vehicle: Vehicle) -> bool {
        let z = &self.cfg.zupt;
        vehicle != Vehicle::Multirotor
            || !z.multirotor_needs_ground_state
            || self.ground.at(t, z.ground_state_timeout_s) == GroundState::OnGround
    }

    /// The filter (re)starts at `t`.
    pub fn reset(&mut self, t: f64) {
        self.next_t = t;
        self.f_sum = Vec3::zeros();
        self.w_sum = Vec3::zeros();
        self.f_n = 0;
        self.zupt.clear();
        self.last_confident_t = t;
    }

    /// Whether the network gave no confident update lately.
    fn network_weak(&self, t: f64) -> bool {
        // A window lasts 1 s: a confident update less than 1.5 s ago covers the present.
        t - self.last_confident_t > 1.5
    }

    /// Whether the constraints apply now (`dead_reckoning`: the navigator has no GNSS).
    fn active(&self, t: f64, dead_reckoning: bool) -> bool {
        if self.vehicle.is_none() {
            return false;
        }
        match self.cfg.apply {
            ConstraintUse::Off => false,
            ConstraintUse::NetworkWeak => dead_reckoning && self.network_weak(t),
            ConstraintUse::Outages => dead_reckoning,
            ConstraintUse::Always => true,
        }
    }

    /// Whether the navigator should run the network on windows it would not fuse, for the
    /// forward speed (a ground vehicle).
    pub fn wants_windows(&self, dead_reckoning: bool) -> bool {
        self.vehicle == Some(Vehicle::Ground)
            && self.cfg.forward_speed.enabled
            && self.cfg.apply != ConstraintUse::Off
            && (dead_reckoning || self.cfg.apply == ConstraintUse::Always)
    }

    /// One IMU sample, after the filter propagated it: the rate policy and the updates.
    /// `aided`: a usable GNSS fix was fused lately (the filter's velocity is held, and the drag
    /// relation's offset is learnt against it).
    pub fn on_imu(
        &mut self,
        ekf: &mut Ekf,
        s: &ImuSample,
        dead_reckoning: bool,
        aided: bool,
        stats: &mut ConstraintStats,
    ) {
        let Some(vehicle) = self.vehicle else { return };
        self.zupt.push(s);
        self.f_sum += s.f_b;
        self.w_sum += s.w_b;
        self.f_n += 1;
        if s.t < self.next_t - 0.5 / crate::mqn::window::RATE_HZ {
            return;
        }
        self.next_t = s.t + 1.0 / self.cfg.rate_hz;
        let f_mean = self.f_sum / f64::from(self.f_n.max(1));
        let w_mean = self.w_sum / f64::from(self.f_n.max(1));
        self.f_sum = Vec3::zeros();
        self.w_sum = Vec3::zeros();
        self.f_n = 0;
        if vehicle == Vehicle::Multirotor
            && self.cfg.drag.enabled
            && self.cfg.apply != ConstraintUse::Off
            && aided
            && !dead_reckoning
        {
            self.learn_drag_offset(ekf, s.t, f_mean, stats);
        }
        if vehicle == Vehicle::Ground
            && self.cfg.nhc.enabled
            && self.cfg.apply != ConstraintUse::Off
            && aided
            && !dead_reckoning
        {
            self.fit_lever_arm(ekf, w_mean, stats);
        }
        if !self.active(s.t, dead_reckoning) {
            // A ground vehicle's non-holonomic constraint holds while GNSS aids too: with it
            // the receiver's velocity aligns the heading before an outage (`network-weak`
            // keeps the constraints to the gaps the network leaves).
            if vehicle == Vehicle::Ground
                && self.cfg.apply == ConstraintUse::Outages
                && self.cfg.nhc.enabled
                && self.cfg.nhc.while_aided
            {
                stats.nhc.add(fuse(ekf, &self.non_holonomic(w_mean)));
            }
            return;
        }
        let quiet = self.cfg.zupt.enabled && self.zupt.at_rest();
        if quiet && !self.may_be_at_rest(s.t, vehicle) {
            stats.at_rest_not_on_ground += 1;
        } else if quiet {
            stats.at_rest += 1;
            let m = ZeroVelocity {
                sigma: self.cfg.zupt.sigma_m_s,
                gate: Some(GATE_3),
            };
            stats.zupt.add(fuse(ekf, &m));
            // At rest the other constraints say nothing more.
            return;
        }
        match vehicle {
            Vehicle::Ground if self.cfg.nhc.enabled => {
                stats.nhc.add(fuse(ekf, &self.non_holonomic(w_mean)));
            }
            Vehicle::Multirotor
                if self.cfg.drag.enabled
                    && (!self.cfg.drag.network_weak_only || self.network_weak(s.t)) =>
            {
                let (offset, _) = self.drag_offset.estimate();
                let m = RotorDrag {
                    sigma: self.drag_offset.update_variance(self.cfg.rate_hz).sqrt(),
                    ..self.rotor_drag(f_mean, offset)
                };
                stats.drag.add(fuse(ekf, &m));
            }
            _ => {}
        }
    }

    fn non_holonomic(&self, w_b: Vec3) -> NonHolonomic {
        NonHolonomic {
            mounting: self.mounting,
            lever_arm: Vec3::from(self.cfg.nhc.lever_arm_m),
            w_b,
            sigma_lateral: self.cfg.nhc.sigma_lateral_m_s,
            sigma_vertical: self.cfg.nhc.sigma_vertical_m_s,
            gate: Some(GATE_2),
        }
    }

    /// While GNSS aids, the IMU's lateral velocity against the yaw rate ([`LeverFit`]), where
    /// the car moves (at rest both are noise).
    fn fit_lever_arm(&self, ekf: &Ekf, w_b: Vec3, stats: &mut ConstraintStats) {
        let x = Nominal::of(ekf);
        let (v_v, _) = self.mounting.velocity(&x);
        if v_v.x.abs() < self.cfg.forward_speed.min_unsigned_speed_m_s {
            return;
        }
        let w_v = self.mounting.c_vb * (w_b - x.state.b_g);
        stats.lever_fit.add(w_v.z, v_v.y);
    }

    fn rotor_drag(&self, f_b: Vec3, offset: nalgebra::Vector2<f64>) -> RotorDrag {
        RotorDrag {
            mounting: self.mounting,
            f_b,
            k: self.cfg.drag.k_per_s,
            k2: self.cfg.drag.quadratic_per_m,
            offset,
            sigma: self.cfg.drag.sigma_m_s2,
            gate: Some(GATE_2),
        }
    }

    /// While GNSS aids, the drag relation's residual with the filter's velocity is its offset
    /// ([`DragOffset`]).
    fn learn_drag_offset(&mut self, ekf: &Ekf, t: f64, f_b: Vec3, stats: &mut ConstraintStats) {
        use crate::nav::aiding::MeasurementModel;
        let m = self.rotor_drag(f_b, nalgebra::Vector2::zeros());
        let x = Nominal::of(ekf);
        let Some(r) = m.residual(&x) else {
            return;
        };
        // The prediction's variance from the filter's state (the clone plays no part).
        let (h, _) = m.jacobian(&x);
        let hph = h * ekf.covariance() * h.transpose();
        match self.drag_offset.learn(t, r, hph[(0, 0)].max(hph[(1, 1)])) {
            Some(true) => stats.drag_offset_learnt += 1,
            Some(false) => stats.drag_offset_refused += 1,
            None => {}
        }
        if self.drag_offset.changes() > stats.drag_offset_changes {
            tracing::info!(
                t,
                scatter_ratio = self.drag_offset.scatter_ratio(),
                "drag relation: its offset changed (wind, trim); learnt afresh"
            );
        }
        stats.drag_offset_changes = self.drag_offset.changes();
    }

    /// The network's prediction for the window that just ended, and the outcome of its own
    /// update where the navigator fused one (None: not attempted). `var_fwd` is the network's
    /// variance of the forward displacement, m². The forward speed is fused only from windows
    /// the navigator did not fuse: the same prediction twice would count it twice.
    pub fn on_network(
        &mut self,
        ekf: &mut Ekf,
        p: &Prediction,
        var_fwd: f64,
        fused: Option<UpdateOutcome>,
        dead_reckoning: bool,
        stats: &mut ConstraintStats,
    ) {
        let t = ekf.state().t;
        if let Some(UpdateOutcome::Accepted { .. }) = fused {
            if var_fwd.sqrt() <= self.cfg.weak_sigma_m {
                self.last_confident_t = t;
            }
        }
        if fused.is_some()
            || self.vehicle != Some(Vehicle::Ground)
            || !self.cfg.forward_speed.enabled
            || !self.active(t, dead_reckoning)
        {
            return;
        }
        let span_s = (crate::mqn::window::WINDOW - 1) as f64 / crate::mqn::window::RATE_HZ;
        let (v_v, _) = self.mounting.velocity(&Nominal::of(ekf));
        let Some(m) = ForwardSpeed::from_prediction(
            p,
            var_fwd,
            span_s,
            v_v.x,
            &self.cfg.forward_speed,
            self.mounting,
            Some(GATE_1),
        ) else {
            stats.forward_speed.invalid += 1;
            return;
        };
        stats.forward_speed.add(fuse(ekf, &m));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::earth::{self, Origin};
    use crate::mqn::model::ModelError;
    use crate::mqn::window::{RATE_HZ, WINDOW};
    use crate::nav::aiding::gnss::{GnssFix, GnssVelocity};
    use crate::nav::config::EstimatorConfig;
    use crate::nav::ins::NavState;
    use crate::nav::navigator::{Navigator, NavigatorConfig, NetworkUse, Regressor};

    const SPEED: f64 = 4.0;
    const YAW: f64 = 0.6;
    const K: f64 = 0.25;

    /// A network that knows the true forward motion (and says nothing sideways), trained for
    /// a platform, with a variance per axis.
    struct Truthful(Option<&'static str>, f64);
    impl Regressor for Truthful {
        fn platform(&self) -> Option<&str> {
            self.0
        }
        fn predict(
            &self,
            _: &[[f32; WINDOW]; 6],
            _: Option<u32>,
        ) -> Result<Prediction, ModelError> {
            let d = SPEED * (WINDOW - 1) as f64 / RATE_HZ;
            Ok(Prediction {
                d,
                dh: 0.0,
                disp_h: Some(Vec3::new(d, 0.0, 0.0)),
                var_h: Some(Vec3::repeat(self.1)),
            })
        }
    }

    /// Constant velocity SPEED along the heading YAW. A car is level; a multirotor pitches nose
    /// down until its drag balances: g·tan θ = −k·v, and then reads f_b,x = g sin θ = −k·v_b,x.
    /// The IMU adds an accelerometer bias (what makes the free INS drift) and a vibration that
    /// averages out within a few samples (so that the vehicle is not at rest).
    /// `imu_pitch_deg`: the IMU pitched against the thrust axis (or the car's body).
    fn truth(vehicle: Vehicle, imu_pitch_deg: f64) -> (Euler, impl Fn(f64) -> ImuSample) {
        let lat = 32.77f64.to_radians();
        let g = earth::gravity(lat, 0.0);
        let pitch = imu_pitch_deg.to_radians()
            + match vehicle {
                Vehicle::Ground => 0.0,
                Vehicle::Multirotor => (-K * SPEED / g).atan(),
            };
        let att = Euler {
            roll: 0.0,
            pitch,
            yaw: YAW,
        };
        let q = att.to_quat();
        let f0 = q.inverse() * Vec3::new(0.0, 0.0, -g);
        let w0 = q.inverse() * earth::earth_rate_n(lat);
        let imu = move |t: f64| {
            let shake = 0.8 * (2.0 * std::f64::consts::PI * 29.0 * t).sin();
            ImuSample {
                t,
                f_b: f0 + Vec3::new(0.05, -0.04, 0.0) + Vec3::new(shake, -shake, shake),
                w_b: w0 + Vec3::repeat(0.05 * shake),
            }
        };
        (att, imu)
    }

    fn v_true() -> Vec3 {
        Vec3::new(SPEED * YAW.cos(), SPEED * YAW.sin(), 0.0)
    }

    /// 10 s with 1-Hz GNSS, then 60 s of outage; the final (along-track, cross-track) error.
    fn outage(vehicle: Vehicle, apply: ConstraintUse, net: bool) -> (f64, f64, Navigator) {
        outage_with(
            vehicle,
            Some(vehicle),
            net.then_some(None),
            apply,
            NetworkUse::Off,
            0.01,
        )
    }

    /// A multirotor's estimator with the drag's settings `drag` in outages.
    fn multirotor_in_outages(drag: DragConfig) -> EstimatorConfig {
        EstimatorConfig {
            vehicle: Some(Vehicle::Multirotor),
            constraints: ConstraintConfig {
                apply: ConstraintUse::Outages,
                drag,
                ..Default::default()
            },
            ..Default::default()
        }
    }

    /// A multirotor's [`outage`] with its IMU pitched against the thrust axis and the drag's
    /// settings `drag`.
    fn tilted_outage(imu_pitch_deg: f64, drag: DragConfig) -> (f64, Navigator) {
        let est = multirotor_in_outages(drag);
        let (a, c, nav) = fly(
            Vehicle::Multirotor,
            imu_pitch_deg,
            est,
            None,
            NetworkUse::Off,
        );
        (a.hypot(c), nav)
    }

    /// [`outage`] of a `vehicle` configured as `configured`, with a network for `net`'s platform.
    fn outage_with(
        vehicle: Vehicle,
        configured: Option<Vehicle>,
        net: Option<Option<&'static str>>,
        apply: ConstraintUse,
        network_use: NetworkUse,
        var: f64,
    ) -> (f64, f64, Navigator) {
        let est = EstimatorConfig {
            vehicle: configured,
            constraints: ConstraintConfig {
                apply,
                ..Default::default()
            },
            ..Default::default()
        };
        let reg: Option<Box<dyn Regressor>> = net.map(|p| Box::new(Truthful(p, var)) as _);
        fly(vehicle, 0.0, est, reg, network_use)
    }

    /// The flight of [`outage`] with the estimator's configuration `est`.
    fn fly(
        vehicle: Vehicle,
        imu_pitch_deg: f64,
        est: EstimatorConfig,
        reg: Option<Box<dyn Regressor>>,
        network_use: NetworkUse,
    ) -> (f64, f64, Navigator) {
        let (att, imu) = truth(vehicle, imu_pitch_deg);
        let secs = 70.0;
        let nav = fly_for(est, reg, network_use, att.to_quat(), imu, secs, 10.0, None);
        let e = nav.position_ned().unwrap() - v_true() * secs;
        let (along, across) = (
            Vec3::new(YAW.cos(), YAW.sin(), 0.0),
            Vec3::new(-YAW.sin(), YAW.cos(), 0.0),
        );
        (e.dot(&along), e.dot(&across), nav)
    }

    /// `secs` of flight at v_true from attitude `q0` with the IMU `imu`, 1-Hz GNSS until
    /// `gnss_until` s, with the receiver's velocity at 1-σ `vel_sigma` where given.
    #[allow(clippy::too_many_arguments)]
    fn fly_for(
        est: EstimatorConfig,
        reg: Option<Box<dyn Regressor>>,
        network_use: NetworkUse,
        q0: crate::frames::Quat,
        imu: impl Fn(f64) -> ImuSample,
        secs: f64,
        gnss_until: f64,
        vel_sigma: Option<f64>,
    ) -> Navigator {
        let origin = Origin::protocol_default();
        let cfg = NavigatorConfig {
            network_use,
            require_periodic: Some(false),
            ..Default::default()
        };
        let mut nav = Navigator::new(cfg, est, origin, reg, None);
        nav.initialise(NavState {
            t: 0.0,
            pos: origin.geo,
            v_n: v_true(),
            q: q0,
            b_a: Vec3::zeros(),
            b_g: Vec3::zeros(),
        });
        for k in 0..=(secs * RATE_HZ) as usize {
            let t = k as f64 / RATE_HZ;
            nav.on_imu(&imu(t));
            if k % 120 == 0 && k > 0 && t <= gnss_until {
                nav.on_gnss(&GnssFix {
                    t,
                    p_n: v_true() * t,
                    h_acc: 3.0,
                    v_acc: 5.0,
                    vel: vel_sigma.map(|sigma| GnssVelocity {
                        v_n: v_true(),
                        sigma_ne: sigma,
                        sigma_d: Some(2.0 * sigma),
                    }),
                });
            }
        }
        nav
    }

    #[test]
    fn a_car_does_not_drift_sideways_and_its_network_speed_holds_it_along_the_road() {
        let (a0, c0, free) = outage(Vehicle::Ground, ConstraintUse::Off, true);
        let (a1, c1, nhc) = outage(Vehicle::Ground, ConstraintUse::Outages, false);
        let (a2, c2, both) = outage(Vehicle::Ground, ConstraintUse::Outages, true);
        assert_eq!(free.stats().constraints, ConstraintStats::default());
        // Free: ½·b·t² over 60 s, 0.05 m/s² along and 0.04 across: 90 and 72 m, less what the
        // GNSS phase estimated of the bias.
        assert!(a0.abs() > 40.0 && c0.abs() > 30.0, "free {a0:.1} {c0:.1}");
        assert!(c1.abs() < 3.0, "NHC cross-track {c1:.1} (along {a1:.1})");
        assert!(
            a2.abs() < 3.0 && c2.abs() < 3.0,
            "NHC + speed {a2:.1} {c2:.1}"
        );
        let s = both.stats().constraints;
        // 10 Hz for 57.5 s of dead reckoning; one speed per 1-s window.
        assert!(s.nhc.fused > 500 && s.nhc.rejected == 0, "{s:?}");
        assert!(s.forward_speed.fused > 50, "{s:?}");
        assert_eq!(nhc.stats().constraints.forward_speed, Counts::default());
        assert_eq!(s.at_rest, 0, "{s:?}");
        assert_eq!(both.stats().network_updates, 0, "the network itself is off");
    }

    /// A car that does not slide moves along its nose, so while GNSS aids the non-holonomic
    /// constraint lets the receiver's velocity observe the heading (Groves §15.4.1); at constant
    /// velocity (no horizontal specific force) nothing else does, and the outage would start
    /// from the initial heading error.
    #[test]
    fn while_gnss_aids_a_cars_nhc_lets_the_receivers_velocity_align_its_heading() {
        let heading_error_deg = |while_aided: bool| {
            let (att, imu) = truth(Vehicle::Ground, 0.0);
            let est = EstimatorConfig {
                vehicle: Some(Vehicle::Ground),
                constraints: ConstraintConfig {
                    apply: ConstraintUse::Outages,
                    nhc: NhcConfig {
                        while_aided,
                        ..Default::default()
                    },
                    ..Default::default()
                },
                ..Default::default()
            };
            let q0 = Euler {
                yaw: YAW + 10f64.to_radians(),
                ..att
            }
            .to_quat();
            let nav = fly_for(est, None, NetworkUse::Off, q0, imu, 10.0, 10.0, Some(0.1));
            let yaw = Euler::from_quat(&nav.ekf().unwrap().state().q).yaw;
            let nhc = nav.stats().constraints.nhc;
            (crate::frames::wrap_pi(yaw - YAW).to_degrees(), nhc)
        };
        let (off, nhc_off) = heading_error_deg(false);
        let (on, nhc_on) = heading_error_deg(true);
        assert_eq!(nhc_off, Counts::default(), "no outage, no NHC");
        assert!(
            off.abs() > 8.0,
            "without the NHC the heading stays off: {off:.2}°"
        );
        // 10 fixes of 0.1 m/s at 4 m/s: 1.4° each, 0.45° together.
        assert!(on.abs() < 1.5, "with it: {on:.2}°");
        assert!(nhc_on.fused > 90 && nhc_on.rejected < 5, "{nhc_on:?}");
    }

    #[test]
    fn the_models_platform_picks_the_constraints_and_a_contradiction_turns_them_off() {
        let (_, c, nav) = outage_with(
            Vehicle::Ground,
            None,
            Some(Some("rc-car")),
            ConstraintUse::Outages,
            NetworkUse::Off,
            0.01,
        );
        assert!(
            c.abs() < 3.0 && nav.stats().constraints.nhc.fused > 500,
            "{c:.1}"
        );
        let (_, _, nav) = outage_with(
            Vehicle::Ground,
            Some(Vehicle::Multirotor),
            Some(Some("rc-car")),
            ConstraintUse::Outages,
            NetworkUse::Off,
            0.01,
        );
        assert_eq!(nav.stats().constraints, ConstraintStats::default());
        // Neither side knows the class: no constraints.
        let (_, _, nav) = outage_with(
            Vehicle::Ground,
            None,
            Some(None),
            ConstraintUse::Outages,
            NetworkUse::Off,
            0.01,
        );
        assert_eq!(nav.stats().constraints, ConstraintStats::default());
    }

    #[test]
    fn network_weak_constraints_fill_in_only_where_the_network_is_unsure() {
        let weak =
            |var| beside_a_network(Vehicle::Ground, "rc-car", ConstraintUse::NetworkWeak, var);
        // A confident network (σ 0.1 m per window): the constraints only bridge the 1.5 s after
        // the loss before its first update, and no forward speed is taken from fused windows.
        let sure = weak(0.01);
        assert!(sure.network_updates > 50, "{sure:?}");
        assert!(sure.constraints.nhc.fused <= 20, "{sure:?}");
        assert_eq!(sure.constraints.forward_speed, Counts::default());
        // σ 2 m > weak_sigma_m: the constraints run throughout dead reckoning.
        let unsure = weak(4.0);
        assert!(unsure.constraints.nhc.fused > 500, "{unsure:?}");
    }

    /// The counters of an [`outage`] with a network of variance `var` per axis used in it.
    fn beside_a_network(
        vehicle: Vehicle,
        platform: &'static str,
        apply: ConstraintUse,
        var: f64,
    ) -> crate::nav::navigator::NavStats {
        let (_, _, nav) = outage_with(
            vehicle,
            None,
            Some(Some(platform)),
            apply,
            NetworkUse::Outages,
            var,
        );
        *nav.stats()
    }

    /// The drag relation is fused where the network is unsure, not beside a confident one
    /// (`drag.network_weak_only`), even with the constraints on throughout the outage.
    #[test]
    fn rotor_drag_fills_in_only_where_the_network_is_unsure() {
        let drag = |var| {
            beside_a_network(
                Vehicle::Multirotor,
                "quadrotor",
                ConstraintUse::Outages,
                var,
            )
        };
        let sure = drag(0.01);
        assert!(sure.network_updates > 50, "{sure:?}");
        assert!(sure.constraints.drag.fused <= 20, "{sure:?}");
        let unsure = drag(4.0);
        assert!(unsure.constraints.drag.fused > 500, "{unsure:?}");
    }

    #[test]
    fn rotor_drag_bounds_a_multirotors_drift() {
        let (a0, c0, _) = outage(Vehicle::Multirotor, ConstraintUse::Off, false);
        let (a1, c1, nav) = outage(Vehicle::Multirotor, ConstraintUse::Outages, false);
        let free = a0.hypot(c0);
        let drag = a1.hypot(c1);
        assert!(free > 40.0, "free {free:.1}");
        assert!(
            drag < 0.25 * free,
            "drag {drag:.1} m against {free:.1} m free"
        );
        let s = nav.stats().constraints;
        assert!(s.drag.fused > 500 && s.nhc.fused == 0, "{s:?}");
    }

    /// An IMU pitched 10° nose-down against the thrust axis (the bundled quadrotor's DOTs sit
    /// so: `examples/fit_drag`) reads g·sin 10° = 1.7 m/s² of forward specific force that is no
    /// drag: taken as drag it is 7 m/s of velocity. Learnt as the relation's offset in the 10 s
    /// of GNSS, the drag bounds the drift as it does for a square IMU; unlearnt, it is worse than
    /// no constraint at all.
    #[test]
    fn an_imu_tilted_against_the_thrust_axis_is_learnt_while_gnss_aids() {
        let (free, _) = tilted_outage(
            -10.0,
            DragConfig {
                enabled: false,
                ..Default::default()
            },
        );
        let (learnt, nav) = tilted_outage(-10.0, DragConfig::default());
        // The relation as it was: no offset, and sure of it.
        let (unlearnt, _) = tilted_outage(
            -10.0,
            DragConfig {
                learn_offset: false,
                offset_sigma_m_s2: 1e-3,
                ..Default::default()
            },
        );
        assert!(free > 40.0, "free {free:.1}");
        assert!(
            learnt < 0.25 * free,
            "learnt {learnt:.1} m against {free:.1} m free"
        );
        assert!(
            unlearnt > 4.0 * learnt,
            "unlearnt {unlearnt:.1} m, learnt {learnt:.1} m"
        );
        let s = nav.stats().constraints;
        // 10 Hz in the first 11.5 s (GNSS until 10 s, the outage declared 1.5 s later).
        assert!(s.drag_offset_learnt > 100 && s.drag.fused > 500, "{s:?}");
    }

    /// A vehicle standing still, level, heading YAW, its IMU biased (0.05 / -0.04 m/s²) and
    /// quiet: 10 s of 1-Hz GNSS, then 30 s without. `said`: the ground state the autopilot says
    /// each second (None: nothing), until `said_until` s. Returns the final horizontal error,
    /// its reported 1-σ then and at 15 s, the speed, and the navigator.
    fn standing(
        vehicle: Vehicle,
        said: Option<GroundState>,
        said_until: f64,
        drag: bool,
    ) -> (f64, [f64; 2], f64, Navigator) {
        let origin = Origin::protocol_default();
        let lat = origin.geo.lat;
        let att = Euler {
            roll: 0.0,
            pitch: 0.0,
            yaw: YAW,
        };
        let q = att.to_quat();
        let f0 = q.inverse() * Vec3::new(0.0, 0.0, -earth::gravity(lat, 0.0));
        let w0 = q.inverse() * earth::earth_rate_n(lat);
        let est = EstimatorConfig {
            vehicle: Some(vehicle),
            constraints: ConstraintConfig {
                apply: ConstraintUse::Outages,
                drag: DragConfig {
                    enabled: drag,
                    ..Default::default()
                },
                ..Default::default()
            },
            ..Default::default()
        };
        let cfg = NavigatorConfig {
            network_use: NetworkUse::Off,
            require_periodic: Some(false),
            ..Default::default()
        };
        let mut nav = Navigator::new(cfg, est, origin, None, None);
        nav.initialise(NavState {
            t: 0.0,
            pos: origin.geo,
            v_n: Vec3::zeros(),
            q,
            b_a: Vec3::zeros(),
            b_g: Vec3::zeros(),
        });
        let secs = 40.0;
        let mut sigma_15 = f64::NAN;
        for k in 0..=(secs * RATE_HZ) as usize {
            let t = k as f64 / RATE_HZ;
            if k % 120 == 0 && t <= said_until {
                if let Some(g) = said {
                    nav.on_ground_state(t, g);
                }
            }
            nav.on_imu(&ImuSample {
                t,
                f_b: f0 + Vec3::new(0.05, -0.04, 0.0),
                w_b: w0,
            });
            if k == 15 * 120 {
                sigma_15 = nav.pose().unwrap().horizontal_sigma_m();
            }
            if k % 120 == 0 && k > 0 && t <= 10.0 {
                nav.on_gnss(&GnssFix {
                    t,
                    p_n: Vec3::zeros(),
                    h_acc: 3.0,
                    v_acc: 5.0,
                    vel: None,
                });
            }
        }
        let v = nav.pose().unwrap();
        let e = nav.position_ned().unwrap().xy().norm();
        (
            e,
            [sigma_15, v.horizontal_sigma_m()],
            v.state.v_n.norm(),
            nav,
        )
    }

    /// Issue 11: a multirotor on the pad with GNSS lost holds zero velocity where its
    /// autopilot says it is on the ground, and only there (in the air an unaccelerated
    /// multirotor's IMU looks as still); the autopilot's word lapses when it is not renewed.
    #[test]
    fn a_multirotor_holds_zero_velocity_only_where_its_autopilot_says_it_is_on_the_ground() {
        use GroundState::*;
        let always = f64::INFINITY;
        for drag in [true, false] {
            let (e, sigma, v, nav) = standing(Vehicle::Multirotor, Some(OnGround), always, drag);
            let s = nav.stats().constraints;
            // 10 Hz over the 27.5 s of dead reckoning.
            assert!(s.zupt.fused > 250 && s.zupt.rejected == 0, "{s:?}");
            assert!(v < 0.05, "speed {v:.3} m/s on the ground");
            assert!(e < 1.0, "drag {drag}: {e:.2} m off on the ground");
            // Honest: within 3 σ of what it reports. The 1-σ grows from the loss until the
            // zero velocities begin (GNSS of 3 m and a multirotor's vibration: 5.7 m aided,
            // 11 m at 15 s), and no more after.
            assert!(e < 3.0 * sigma[1], "{e:.2} m, 1-σ {sigma:?} m");
            assert!(sigma[1] < sigma[0] + 0.5, "1-σ {sigma:?} m at 15 and 40 s");
        }
        // Airborne, unknown, nothing said: the IMU alone never holds a multirotor still (with
        // the old detector all three fused zero velocities here). The drag still aids; without
        // it the INS runs free: ½·0.064·30² = 29 m, less the bias the GNSS phase estimated.
        for said in [Some(Airborne), Some(Unknown), None] {
            for drag in [true, false] {
                let (e, _, _, nav) = standing(Vehicle::Multirotor, said, always, drag);
                let s = nav.stats().constraints;
                assert_eq!(
                    (s.zupt, s.at_rest),
                    (Counts::default(), 0),
                    "{said:?}: {s:?}"
                );
                assert!(s.at_rest_not_on_ground > 250, "{said:?}: {s:?}");
                assert!(drag || e > 5.0, "{said:?}, no drag: {e:.2} m");
            }
        }
        // On the ground, said until 15 s: it holds for ground_state_timeout_s (3 s) after.
        let (_, _, _, nav) = standing(Vehicle::Multirotor, Some(OnGround), 15.0, true);
        let s = nav.stats().constraints;
        // From the loss (12.5 s) to 18 s at 10 Hz.
        assert!((50..=60).contains(&s.zupt.fused), "{s:?}");
        assert!(s.at_rest_not_on_ground > 200, "{s:?}");
        // A car needs no autopilot's word: its IMU decides, as before.
        let (e, _, _, nav) = standing(Vehicle::Ground, None, 0.0, true);
        assert!(
            nav.stats().constraints.zupt.fused > 250 && e < 1.0,
            "{e:.2} m"
        );
    }

    /// A multirotor holding 4 m/s over the ground at heading YAW while the wind steps from calm
    /// to `WIND` m/s across its track between 60 and 62 s (the attitude follows, and the gyro
    /// reads it): its rotor drag, −k·v_air in the body, then holds k·w_b = 0.75 m/s² that it
    /// did not hold before. 1-Hz GNSS until 66 s, then 60 s of outage with the drag relation
    /// (`drag`); the final horizontal error, its NEES against the filter's covariance, and the
    /// counters.
    fn wind_shift_outage(drag: DragConfig) -> (f64, f64, ConstraintStats) {
        const WIND: f64 = 3.0;
        let lat = 32.77f64.to_radians();
        let g = earth::gravity(lat, 0.0);
        let w_ie = earth::earth_rate_n(lat);
        let across = Vec3::new(-YAW.sin(), YAW.cos(), 0.0);
        let wind = |t: f64| across * WIND * ((t - 60.0) / 2.0).clamp(0.0, 1.0);
        // Unaccelerated: f_b = C_n^b (0, 0, −g) = (g sin θ, −g sin φ cos θ, ·) is the drag.
        let att = |t: f64| {
            let mut e = Euler {
                roll: 0.0,
                pitch: 0.0,
                yaw: YAW,
            };
            for _ in 0..20 {
                let v_air = e.to_quat().inverse() * (v_true() - wind(t));
                let (fx, fy) = (-K * v_air.x, -K * v_air.y);
                e.pitch = (fx / g).asin();
                e.roll = (-fy / (g * e.pitch.cos())).asin();
            }
            e.to_quat()
        };
        let imu = |t: f64| {
            let q = att(t);
            let h = 1e-3;
            let w_nb = (att(t - h / 2.0).inverse() * att(t + h / 2.0)).scaled_axis() / h;
            let shake = 0.8 * (2.0 * std::f64::consts::PI * 29.0 * t).sin();
            ImuSample {
                t,
                f_b: q.inverse() * Vec3::new(0.0, 0.0, -g)
                    + Vec3::new(0.05, -0.04, 0.0)
                    + Vec3::new(shake, -shake, shake),
                w_b: w_nb + q.inverse() * w_ie + Vec3::repeat(0.05 * shake),
            }
        };
        let est = multirotor_in_outages(drag);
        let secs = 126.0;
        let nav = fly_for(est, None, NetworkUse::Off, att(0.0), imu, secs, 66.0, None);
        let e = nav.position_ned().unwrap() - v_true() * secs;
        let p = nav.ekf().unwrap().covariance();
        let p_h = nalgebra::Matrix2::new(p[(0, 0)], p[(0, 1)], p[(1, 0)], p[(1, 1)]);
        let e_h = nalgebra::Vector2::new(e.x, e.y);
        let nees = (e_h.transpose() * p_h.try_inverse().unwrap() * e_h)[(0, 0)];
        (e_h.norm(), nees, nav.stats().constraints)
    }

    /// The wind shift 4 s before the outage: the relation's offset learnt over the last minute
    /// is the calm one, 0.75 m/s² (3 m/s of velocity) off. Without the offset's change check
    /// the drag drags the velocity off by the wind (54 m after 60 s); with it the offset is
    /// learnt afresh from the seconds after the shift (0.8 m), within what the filter claims.
    #[test]
    fn a_wind_shift_before_an_outage_does_not_drag_the_velocity_off() {
        let (old, old_nees, s_old) = wind_shift_outage(DragConfig {
            offset_check_s: 0.0,
            ..Default::default()
        });
        let (new, nees, s) = wind_shift_outage(DragConfig::default());
        assert_eq!(s_old.drag_offset_changes, 0);
        assert_eq!(s.drag_offset_changes, 1, "{s:?}");
        assert!(s.drag.fused > 500, "{s:?}");
        assert!(old > 40.0, "old {old:.1} m, NEES {old_nees:.1}");
        assert!(new < 0.1 * old && nees < 9.0, "{new:.1} m, NEES {nees:.1}");
    }

    #[test]
    fn the_class_comes_from_either_side_and_a_contradiction_is_refused() {
        use Vehicle::*;
        assert_eq!(Vehicle::of_platform("quadrotor"), Some(Multirotor));
        assert_eq!(Vehicle::of_platform("rc-car"), Some(Ground));
        assert_eq!(Vehicle::of_platform("Hexa_Copter"), Some(Multirotor));
        assert_eq!(Vehicle::of_platform("submarine"), None);
        assert_eq!(Vehicle::resolve(None, Some("rc-car")), Ok(Some(Ground)));
        assert_eq!(Vehicle::resolve(Some(Ground), None), Ok(Some(Ground)));
        assert_eq!(
            Vehicle::resolve(Some(Ground), Some("submarine")),
            Ok(Some(Ground))
        );
        assert_eq!(Vehicle::resolve(None, None), Ok(None));
        let e = Vehicle::resolve(Some(Ground), Some("quadrotor")).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("quadrotor") && msg.contains("Ground"), "{msg}");
    }

    #[test]
    fn mounting_resolves_imu_axes_in_the_vehicle_frame() {
        // An IMU yawed 90° right of the vehicle: the vehicle's nose is the IMU's −y.
        let m = Mounting::from_rpy_deg([0.0, 0.0, 90.0]);
        let nose_in_imu = Vec3::new(0.0, -1.0, 0.0);
        assert!(
            (m.c_vb * nose_in_imu - Vec3::x()).norm() < 1e-12,
            "{}",
            m.c_vb
        );
    }

    #[test]
    fn out_of_range_settings_are_named() {
        let mut c = ConstraintConfig {
            rate_hz: 0.0,
            ..Default::default()
        };
        c.mounting_rpy_deg[1] = f64::NAN;
        c.drag.sigma_m_s2 = -1.0;
        let e = c.validate().unwrap_err().to_string();
        for key in ["rate_hz", "mounting_rpy_deg[1]", "drag.sigma_m_s2"] {
            assert!(e.contains(key), "{key}: {e}");
        }
        ConstraintConfig::default().validate().unwrap();
    }
}
