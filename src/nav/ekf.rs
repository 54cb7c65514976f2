//! Error-state extended Kalman filter around the strapdown INS (closed loop), as in the paper's
//! "Navigation Filter" section and Farrell (2008) / Groves (2013) ch. 14: the paper's 15 states
//! plus a barometer bias and the network's own error.
//!
//! Error state δx = [δp, δv, ε, δb_a, δb_g, δb_baro, δk, δu] ∈ R¹⁹ with the convention
//! **truth = estimate + δ**:
//! * δp: position error, NED metres in the local-level frame at the estimate;
//! * δv: velocity error, NED m/s;
//! * ε: attitude error in the navigation frame, C_b^n(true) = (I + [ε×]) C_b^n(estimate);
//! * δb_a, δb_g: accelerometer and gyroscope bias errors (sensors read truth + bias), FRD;
//! * δb_baro: barometer bias error, m (pressure altitude = height + bias + noise; Groves §16.2.2).
//!   A random walk with no coupling in F: without barometer samples it stays decoupled from the
//!   paper's 15 states and their figures (S1–S6) do not change.
//! * δk, δu: the network's systematic error ([`crate::nav::aiding::network_error`]): a scale on
//!   its horizontal distance and a heading-frame velocity offset (forward, right), m/s. Random
//!   walks, inert in the same way until the navigator switches them on.
//!
//! Continuous model δẋ = F δx + G δw (the paper's eq. for F and G). With this sign convention the
//! blocks are (derived in the comments of [`Ekf::system_matrix`]):
//! F_vε = −[f^n×], F_v,ba = −C_b^n, F_ε,bg = −C_b^n: the paper's T_b^n up to the sign that its bias
//! convention fixes. Discretised as Φ = I + F·t_s and P⁻ = Φ P Φᵀ + Q with Q = G Q_c Gᵀ t_s.
//!
//! Beyond the paper: Joseph-form updates, a χ² innovation gate, process noise from an IMU
//! specification, and one optional **position clone** (stochastic cloning, Roumeliotis & Burdick
//! 2002) so that a displacement measured between two epochs can be fused without double-counting
//! the process noise between them.

use crate::earth::{self, Geodetic};
use crate::frames::{ImuSample, Quat, Vec3};
use crate::nav::history::Corrections;
use crate::nav::ins::{NavState, StepInfo, Strapdown};
use nalgebra::{Matrix3, SMatrix, SVector};

/// Error-state dimension.
pub const N: usize = 19;
/// Offsets of the error-state blocks.
pub const IP: usize = 0;
pub const IV: usize = 3;
pub const IE: usize = 6;
pub const IBA: usize = 9;
pub const IBG: usize = 12;
pub const IBB: usize = 15;
/// The network's distance scale error and its heading-frame velocity offset (2).
pub const INK: usize = 16;
pub const INU: usize = 17;
/// Dimension of the state augmented with a position clone, used inside updates only.
const NA: usize = N + 3;

pub type Cov = SMatrix<f64, N, N>;
type CovAug = SMatrix<f64, NA, NA>;
/// A block row of F·t_s: its row offset and its non-zero blocks as (column offset, block).
type BlockRow = (usize, [(usize, Matrix3<f64>); 4]);

/// Continuous-time noise densities of the IMU error model (the paper's δw), SI, per FRD axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProcessNoise {
    /// Accelerometer white noise (velocity random walk), m/s²/√Hz.
    pub accel: Vec3,
    /// Gyroscope white noise (angle random walk), rad/s/√Hz.
    pub gyro: Vec3,
    /// Accelerometer bias random-walk density, m/s³/√Hz.
    pub accel_bias: Vec3,
    /// Gyroscope bias random-walk density, rad/s²/√Hz.
    pub gyro_bias: Vec3,
}

impl ProcessNoise {
    /// Every density multiplied by `k`.
    pub fn scaled(&self, k: f64) -> Self {
        Self {
            accel: self.accel * k,
            gyro: self.gyro * k,
            accel_bias: self.accel_bias * k,
            gyro_bias: self.gyro_bias * k,
        }
    }
}

/// Initial 1-σ uncertainty of the error state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InitialSigma {
    pub pos: Vec3,
    pub vel: Vec3,
    /// Roll/pitch/yaw-axis (N, E, D) attitude error, rad.
    pub att: Vec3,
    pub accel_bias: Vec3,
    pub gyro_bias: Vec3,
}

/// Bad input the filter refuses (it keeps its state and counts the event).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum InputError {
    #[error("IMU sample at t={t} s has a non-finite or absurd value")]
    BadValue { t: f64 },
    #[error("IMU time does not increase: {t} s after {last} s")]
    TimeNotIncreasing { t: f64, last: f64 },
}

/// Counters a navigator or an operator wants to see.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct FilterStats {
    pub imu_samples: u64,
    pub rejected_samples: u64,
    /// IMU intervals longer than `max_imu_dt` (integrated, but counted).
    pub imu_gaps: u64,
    pub longest_imu_dt: f64,
    pub updates: u64,
    pub rejected_updates: u64,
    /// Sum of the normalised innovation squared of the accepted updates (mean NIS ≈ the
    /// measurement dimension when the filter is consistent).
    pub nis_sum: f64,
    /// Deliberate resets of the position (re-anchoring).
    pub position_resets: u64,
    /// Updates refused because their horizontal correction exceeded the step limit
    /// ([`Ekf::max_step_sigmas`]), and updates whose weight was reduced to fit theirs
    /// ([`StepRule::Deweight`]).
    pub step_refused: u64,
    pub step_deweighted: u64,
}

/// What an update does when its horizontal correction |δp_N, δp_E| exceeds k·σ_h, with σ_h the
/// prior √(P_NN + P_EE): the replay harness's unjustified-jump rule (sim/src/score.rs) applied
/// to each correction, where a correction is bounded by the prior uncertainty alone (no time
/// passes in an update). A gated update stays within √gate·σ_h
/// ((u·δx)² ≤ NIS·uᵀPu by Cauchy–Schwarz in the P⁻¹ metric), so the rule bites on ungated or
/// widely gated sources.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StepRule {
    /// The filter's limit: refuse beyond [`Ekf::max_step_sigmas`] (counted).
    Filter,
    /// Beyond k·σ_h, inflate R until the step fits; and beyond 1·σ_h keep the prior position
    /// covariance: a measurement that moves the pose further than the filter's own uncertainty
    /// must not make it more confident (issue 13 defect 2: σ_h shrank while each window moved the
    /// pose by metres).
    Deweight(f64),
}

/// A linearised measurement: residual y = z − h(x̂) ≈ H δx + noise, noise ~ N(0, R).
/// `h_clone` is the Jacobian with respect to the cloned position error (for displacement
/// measurements); None for measurements of the current state only.
#[derive(Debug, Clone)]
pub struct Measurement<const M: usize> {
    pub residual: SVector<f64, M>,
    pub h: SMatrix<f64, M, N>,
    pub h_clone: Option<SMatrix<f64, M, 3>>,
    pub r: SMatrix<f64, M, M>,
    /// Reject when the normalised innovation squared yᵀS⁻¹y exceeds this (χ² with M dof).
    pub gate: Option<f64>,
    pub step: StepRule,
    /// Some(states): a Schmidt ("consider") update, which corrects only these states and leaves
    /// the others' estimate and covariance exactly as they were while their uncertainty still
    /// counts in S (Schmidt 1966; Simon 2006 §7.5). Any gain is valid in the Joseph form, and the
    /// rows of the optimal K are the Schmidt gain of the corrected states.
    pub only: Option<std::ops::Range<usize>>,
    /// The measurement references the heading to the outside world (a compass, an AHRS yaw), so
    /// it may correct the heading while [`Ekf::dead_reckoning`] holds.
    pub absolute_heading: bool,
    /// The measurement is of the position itself (a fix), so it may correct the horizontal
    /// position while [`Ekf::dead_reckoning`] holds.
    pub absolute_position: bool,
}

/// What an update did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum UpdateOutcome {
    /// Fused; the normalised innovation squared.
    Accepted { nis: f64 },
    /// Refused by the innovation gate.
    Rejected { nis: f64 },
    /// Refused because the measurement or its covariance was unusable (non-finite, S singular,
    /// or a clone measurement without a clone).
    Invalid,
}

#[derive(Debug, Clone)]
struct PositionClone {
    t: f64,
    pos: Geodetic,
    /// Attitude at the clone epoch (for heading-frame displacement measurements).
    q: Quat,
    /// Covariance of the clone's position error.
    p_cc: Matrix3<f64>,
    /// Cross-covariance clone × current error state.
    p_cx: SMatrix<f64, 3, N>,
}

/// The error-state EKF with its INS. A plain synchronous value: feed it IMU samples and
/// measurements in time order.
#[derive(Debug, Clone)]
pub struct Ekf {
    ins: Strapdown,
    p: Cov,
    noise: ProcessNoise,
    clone: Option<PositionClone>,
    /// Barometer bias estimate, m, and its random-walk density, m/√s: None until the first
    /// barometer sample sets them (until then the state is inert: zero variance, zero noise).
    baro_bias: Option<(f64, f64)>,
    /// The network's error estimate [k, u_x, u_y] and the random-walk densities of each: None
    /// until the navigator switches the states on (inert as the barometer bias is).
    network_error: Option<(Vec3, Vec3)>,
    /// Every correction applied, summed (for measurements of a past epoch, [`crate::nav::history`]).
    corrections: Corrections,
    /// Longest IMU interval treated as normal, s; longer ones are counted as gaps.
    pub max_imu_dt: f64,
    /// k of the step limit ([`StepRule::Filter`]); 0 disables it.
    pub max_step_sigmas: f64,
    /// Keep the latest propagation ([`Ekf::prior`]) for a smoother ([`crate::nav::smoother`]).
    pub record_prior: bool,
    /// Heading is a consider state for every update not marked [`Measurement::absolute_heading`]:
    /// they neither correct the heading error ε_D nor reduce its variance, while its uncertainty
    /// still counts in S and its correlations are updated (a Schmidt update, as
    /// [`Measurement::only`]). For dead reckoning on body-frame motion alone (the network's
    /// displacement, the motion constraints, the barometer): rotating the whole solution about
    /// the vertical leaves every one of them unchanged, so they carry no heading information,
    /// and the heading variance an EKF gains from them is an artefact of linearising about a
    /// wrong estimate (Huang, Mourikis & Roumeliotis 2008/2010, the observability-constrained
    /// EKF). Measured on the RC car's training missions (S7 INS + network,
    /// `cargo run --example outage_nees_diag`): without it σ_h collapsed from 55 m to 13 m when
    /// the network's windows began, 30 s into the outage, while the error went on to 137 m.
    pub dead_reckoning: bool,
    prior: Option<Box<Prior>>,
    stats: FilterStats,
}

/// The filter right after its latest propagation, before any update: what the
/// Rauch–Tung–Striebel backward pass needs of each step ([`crate::nav::smoother`]).
#[derive(Debug, Clone)]
pub struct Prior {
    /// Nominal state and barometer bias after mechanisation.
    pub state: NavState,
    pub baro_bias: Option<f64>,
    /// P⁻ = Φ P Φᵀ + Q, and the step's transition Φ = I + F·t_s.
    pub p: Cov,
    pub phi: Cov,
}

/// Physical plausibility limits for one IMU sample (far beyond any MEMS range).
const MAX_SPECIFIC_FORCE: f64 = 50.0 * 9.81;
const MAX_RATE: f64 = 50.0;

impl Ekf {
    pub fn new(state: NavState, sigma: &InitialSigma, noise: ProcessNoise) -> Self {
        let mut p = Cov::zeros();
        let blocks = [
            sigma.pos,
            sigma.vel,
            sigma.att,
            sigma.accel_bias,
            sigma.gyro_bias,
        ];
        for (b, s) in blocks.iter().enumerate() {
            for i in 0..3 {
                p[(3 * b + i, 3 * b + i)] = s[i] * s[i];
            }
        }
        // Any positive variance until a barometer sample sets the bias: with no correlation and no
        // measurement touching it, the state cannot affect the others.
        p[(IBB, IBB)] = 1.0;
        for i in INK..INK + 3 {
            p[(i, i)] = 1.0;
        }
        Self {
            ins: Strapdown::new(state),
            p,
            noise,
            clone: None,
            baro_bias: None,
            network_error: None,
            corrections: Corrections::default(),
            max_imu_dt: 0.05,
            max_step_sigmas: 0.0,
            record_prior: false,
            dead_reckoning: false,
            prior: None,
            stats: FilterStats::default(),
        }
    }

    pub fn state(&self) -> &NavState {
        &self.ins.state
    }
    pub fn covariance(&self) -> &Cov {
        &self.p
    }
    pub fn stats(&self) -> &FilterStats {
        &self.stats
    }
    /// The barometer bias estimate (pressure altitude − height), m, once a sample has set it.
    pub fn baro_bias(&self) -> Option<f64> {
        self.baro_bias.map(|(b, _)| b)
    }

    /// (Re-)anchor the barometer bias on a sample: bias = pressure altitude − height, with 1-σ
    /// `sigma` (m), uncorrelated with the rest, and a random walk of `walk` m/√s from now on
    /// (the first sample; and a barometer that jumped and stayed there, which moves the bias and
    /// not the position).
    pub fn init_baro_bias(&mut self, alt_m: f64, sigma: f64, walk: f64) {
        self.baro_bias = Some((alt_m - self.ins.state.pos.h, walk));
        self.p.row_mut(IBB).fill(0.0);
        self.p.column_mut(IBB).fill(0.0);
        self.p[(IBB, IBB)] = sigma * sigma;
        if let Some(cl) = &mut self.clone {
            cl.p_cx.column_mut(IBB).fill(0.0);
        }
    }

    /// The network's error estimate [k, u_x, u_y] once its states are on.
    pub fn network_error(&self) -> Option<Vec3> {
        self.network_error.map(|(x, _)| x)
    }

    /// Switch the network's error states on (a no-op once on): zero estimate, 1-σ `sigma` each,
    /// uncorrelated with the rest, random walks of densities `walk` (per √s) from now on.
    pub fn init_network_error(&mut self, sigma: Vec3, walk: Vec3) {
        if self.network_error.is_some() {
            return;
        }
        self.network_error = Some((Vec3::zeros(), walk));
        for j in 0..3 {
            self.p.row_mut(INK + j).fill(0.0);
            self.p.column_mut(INK + j).fill(0.0);
            self.p[(INK + j, INK + j)] = sigma[j] * sigma[j];
        }
        if let Some(cl) = &mut self.clone {
            cl.p_cx.fixed_columns_mut::<3>(INK).fill(0.0);
        }
    }

    /// The latest propagation, when [`Ekf::record_prior`] is set.
    pub fn prior(&self) -> Option<&Prior> {
        self.prior.as_deref()
    }

    pub fn corrections(&self) -> &Corrections {
        &self.corrections
    }

    /// Mechanise one IMU sample and propagate the covariance (the paper's prediction phase).
    pub fn propagate(&mut self, s: &ImuSample) -> Result<(), InputError> {
        let ok = s.t.is_finite()
            && s.f_b
                .iter()
                .all(|x| x.is_finite() && x.abs() < MAX_SPECIFIC_FORCE)
            && s.w_b.iter().all(|x| x.is_finite() && x.abs() < MAX_RATE);
        if !ok {
            self.stats.rejected_samples += 1;
            return Err(InputError::BadValue { t: s.t });
        }
        if let Some(last) = self.ins.last_sample() {
            if s.t <= last.t {
                self.stats.rejected_samples += 1;
                return Err(InputError::TimeNotIncreasing {
                    t: s.t,
                    last: last.t,
                });
            }
        }
        self.stats.imu_samples += 1;
        if let Some(info) = self.ins.step(s) {
            if info.dt > self.max_imu_dt {
                self.stats.imu_gaps += 1;
            }
            self.stats.longest_imu_dt = self.stats.longest_imu_dt.max(info.dt);
            self.predict_covariance(&info);
        }
        Ok(())
    }

    /// The system matrix F at the current state (continuous time).
    ///
    /// Derivation (truth = estimate + δ, ω_in = ω_ie + ω_en):
    /// * δṗ = F_pp δp + δv, F_pp from differentiating the curvilinear position rates
    ///   (Groves eq. 14.70 in NED metres);
    /// * δv̇ = F_vp δp + F_vv δv − [f^n×] ε − C δb_a with
    ///   F_vv = −[(2ω_ie + ω_en)×] + [v×] ∂ω_en/∂v and F_vp = [v×](2 ∂ω_ie/∂p + ∂ω_en/∂p) + ∂g/∂p;
    /// * ε̇ = −[ω_in×] ε − ∂ω_in/∂p δp − ∂ω_en/∂v δv − C δb_g (Groves eq. 14.64 in this sign);
    /// * bias errors are random walks (zero rows).
    pub fn system_matrix(state: &NavState, f_n: &Vec3) -> Cov {
        let mut f = Cov::zeros();
        let lat = state.pos.lat;
        let h = state.pos.h;
        let v = state.v_n;
        let (r_n, r_e) = earth::radii(lat);
        let (rnh, reh) = (r_n + h, r_e + h);
        let tl = lat.tan();
        let (sl, cl) = lat.sin_cos();
        let w_ie = earth::earth_rate_n(lat);
        let w_en = earth::transport_rate_n(lat, h, &v);
        let c = state.q.to_rotation_matrix().into_inner();

        // ∂ω/∂p with δL = δp_N/(R_N+h), δh = −δp_D (radius derivatives neglected).
        let mut j_ie_p = Matrix3::zeros();
        j_ie_p[(0, 0)] = -earth::OMEGA_IE * sl / rnh;
        j_ie_p[(2, 0)] = -earth::OMEGA_IE * cl / rnh;
        let mut j_en_p = Matrix3::zeros();
        j_en_p[(0, 2)] = v.y / (reh * reh);
        j_en_p[(1, 2)] = -v.x / (rnh * rnh);
        j_en_p[(2, 0)] = -v.y / (reh * cl * cl * rnh);
        j_en_p[(2, 2)] = -v.y * tl / (reh * reh);
        let mut j_en_v = Matrix3::zeros();
        j_en_v[(0, 1)] = 1.0 / reh;
        j_en_v[(1, 0)] = -1.0 / rnh;
        j_en_v[(2, 1)] = -tl / reh;

        let mut f_pp = Matrix3::zeros();
        f_pp[(0, 0)] = -v.z / rnh;
        f_pp[(0, 2)] = v.x / rnh;
        f_pp[(1, 0)] = v.y * tl / reh;
        f_pp[(1, 1)] = -(v.z + v.x * tl) / reh;
        f_pp[(1, 2)] = v.y / reh;

        let vx = v.cross_matrix();
        let mut f_vp = vx * (2.0 * j_ie_p + j_en_p);
        // Gravity falls off with height: g(h + δh) ≈ g − 2g/R δh, and δh = −δp_D.
        f_vp[(2, 2)] += 2.0 * earth::gravity(lat, h) / ((r_n * r_e).sqrt() + h);
        let f_vv = -(2.0 * w_ie + w_en).cross_matrix() + vx * j_en_v;

        f.fixed_view_mut::<3, 3>(IP, IP).copy_from(&f_pp);
        f.fixed_view_mut::<3, 3>(IP, IV)
            .copy_from(&Matrix3::identity());
        f.fixed_view_mut::<3, 3>(IV, IP).copy_from(&f_vp);
        f.fixed_view_mut::<3, 3>(IV, IV).copy_from(&f_vv);
        f.fixed_view_mut::<3, 3>(IV, IE)
            .copy_from(&(-f_n.cross_matrix()));
        f.fixed_view_mut::<3, 3>(IV, IBA).copy_from(&(-c));
        f.fixed_view_mut::<3, 3>(IE, IP)
            .copy_from(&(-(j_ie_p + j_en_p)));
        f.fixed_view_mut::<3, 3>(IE, IV).copy_from(&(-j_en_v));
        f.fixed_view_mut::<3, 3>(IE, IE)
            .copy_from(&(-(w_ie + w_en).cross_matrix()));
        f.fixed_view_mut::<3, 3>(IE, IBG).copy_from(&(-c));
        f
    }

    /// Discrete process noise Q = G Q_c Gᵀ t_s with the paper's shaping matrix G
    /// (accelerometer and gyro noise enter through C_b^n, bias noise directly).
    pub fn process_noise(q: &Quat, noise: &ProcessNoise, dt: f64) -> [Matrix3<f64>; 4] {
        let c = q.to_rotation_matrix().into_inner();
        let rot = |d: &Vec3| c * Matrix3::from_diagonal(&d.component_mul(d)) * c.transpose() * dt;
        let diag = |d: &Vec3| Matrix3::from_diagonal(&d.component_mul(d)) * dt;
        [
            rot(&noise.accel),
            rot(&noise.gyro),
            diag(&noise.accel_bias),
            diag(&noise.gyro_bias),
        ]
    }

    /// P⁻ = Φ P Φᵀ + Q with Φ = I + F t_s, using the block sparsity of F: only the position,
    /// velocity and attitude rows of F are non-zero, and within them 10 blocks (the barometer
    /// bias and the network's error have none).
    fn predict_covariance(&mut self, info: &StepInfo) {
        let dt = info.dt;
        let a = Self::system_matrix(&self.ins.state, &info.f_n) * dt;
        let blk = |r: usize, c: usize| a.fixed_view::<3, 3>(r, c).into_owned();
        // Non-zero blocks of A = F·t_s per block row (p, v, ε), as (column offset, block).
        let rows: [BlockRow; 3] = [
            (
                IP,
                [
                    (IP, blk(IP, IP)),
                    (IV, blk(IP, IV)),
                    (IE, Matrix3::zeros()),
                    (IBA, Matrix3::zeros()),
                ],
            ),
            (
                IV,
                [
                    (IP, blk(IV, IP)),
                    (IV, blk(IV, IV)),
                    (IE, blk(IV, IE)),
                    (IBA, blk(IV, IBA)),
                ],
            ),
            (
                IE,
                [
                    (IP, blk(IE, IP)),
                    (IV, blk(IE, IV)),
                    (IE, blk(IE, IE)),
                    (IBG, blk(IE, IBG)),
                ],
            ),
        ];
        // M = Φ P = P + A P (A P is non-zero in its first 9 rows only).
        let mut m = self.p;
        for (r, blocks) in &rows {
            let mut acc = SMatrix::<f64, 3, N>::zeros();
            for (c, b) in blocks {
                acc += b * self.p.fixed_rows::<3>(*c);
            }
            let mut dst = m.fixed_rows_mut::<3>(*r);
            dst += acc;
        }
        // P⁻ = M Φᵀ = M + M Aᵀ (M Aᵀ is non-zero in its first 9 columns only).
        let mut p = m;
        for (r, blocks) in &rows {
            let mut acc = SMatrix::<f64, N, 3>::zeros();
            for (c, b) in blocks {
                acc += m.fixed_columns::<3>(*c) * b.transpose();
            }
            let mut dst = p.fixed_columns_mut::<3>(*r);
            dst += acc;
        }
        let [qa, qg, qba, qbg] = Self::process_noise(&self.ins.state.q, &self.noise, dt);
        for (i, q) in [(IV, qa), (IE, qg), (IBA, qba), (IBG, qbg)] {
            let mut d = p.fixed_view_mut::<3, 3>(i, i);
            d += q;
        }
        if let Some((_, walk)) = self.baro_bias {
            p[(IBB, IBB)] += walk * walk * dt;
        }
        if let Some((_, walk)) = self.network_error {
            for j in 0..3 {
                p[(INK + j, INK + j)] += walk[j] * walk[j] * dt;
            }
        }
        self.p = p;
        if self.record_prior {
            self.prior = Some(Box::new(Prior {
                state: self.ins.state,
                baro_bias: self.baro_bias(),
                p,
                phi: Cov::identity() + a,
            }));
        }
        // The clone is static: its cross-covariance follows the current state, P_cx ← P_cx Φᵀ.
        if let Some(cl) = &mut self.clone {
            let old = cl.p_cx;
            for (r, blocks) in &rows {
                let mut acc = SMatrix::<f64, 3, 3>::zeros();
                for (c, b) in blocks {
                    acc += old.fixed_columns::<3>(*c) * b.transpose();
                }
                let mut dst = cl.p_cx.fixed_columns_mut::<3>(*r);
                dst += acc;
            }
        }
    }

    /// Clone the current position (and its covariance) for a later displacement update.
    /// Replaces any earlier clone.
    /// Replace the process noise from now on (the navigator's outage inflation).
    pub fn set_noise(&mut self, noise: ProcessNoise) {
        self.noise = noise;
    }

    pub fn clone_position(&mut self) {
        self.clone = Some(PositionClone {
            t: self.ins.state.t,
            pos: self.ins.state.pos,
            q: self.ins.state.q,
            p_cc: self.p.fixed_view::<3, 3>(IP, IP).into_owned(),
            p_cx: self.p.fixed_rows::<3>(IP).into_owned(),
        });
    }

    /// Time, position and attitude of the current clone.
    pub fn clone_epoch(&self) -> Option<(f64, Geodetic, Quat)> {
        self.clone.as_ref().map(|c| (c.t, c.pos, c.q))
    }

    /// Augmented covariance [P  P_xcᵀ; P_cx P_cc] (zero clone block when there is no clone).
    fn augmented_covariance(&self) -> CovAug {
        let mut pa = CovAug::zeros();
        pa.fixed_view_mut::<N, N>(0, 0).copy_from(&self.p);
        if let Some(cl) = &self.clone {
            pa.fixed_view_mut::<3, 3>(N, N).copy_from(&cl.p_cc);
            pa.fixed_view_mut::<3, N>(N, 0).copy_from(&cl.p_cx);
            pa.fixed_view_mut::<N, 3>(0, N)
                .copy_from(&cl.p_cx.transpose());
        }
        pa
    }

    /// H P Hᵀ of a measurement with Jacobians `h` and `h_clone` (the clone's block and its
    /// cross-covariance included): the filter's own uncertainty of what it predicts, S − R.
    pub fn predicted_covariance<const M: usize>(
        &self,
        h: &SMatrix<f64, M, N>,
        h_clone: Option<&SMatrix<f64, M, 3>>,
    ) -> SMatrix<f64, M, M> {
        let ha = augmented_jacobian(h, h_clone);
        ha * self.augmented_covariance() * ha.transpose()
    }

    /// Generic update (the paper's eqs. for K, δx⁺ and P⁺, in Joseph form), closed-loop correction
    /// of the INS and reset of the error state.
    pub fn update<const M: usize>(&mut self, m: &Measurement<M>) -> UpdateOutcome {
        if m.h_clone.is_some() && self.clone.is_none() {
            return UpdateOutcome::Invalid;
        }
        if !(m.residual.iter().all(|x| x.is_finite()) && m.r.iter().all(|x| x.is_finite())) {
            self.stats.rejected_updates += 1;
            return UpdateOutcome::Invalid;
        }
        let pa = self.augmented_covariance();
        let ha = augmented_jacobian(&m.h, m.h_clone.as_ref());
        let pht = pa * ha.transpose();
        let prior_pp = self.p.fixed_view::<3, 3>(IP, IP).into_owned();
        let sigma_h = (prior_pp[(0, 0)] + prior_pp[(1, 1)]).max(0.0).sqrt();
        let (limit, deweight) = match m.step {
            StepRule::Filter => (self.max_step_sigmas, false),
            StepRule::Deweight(k) => (k, true),
        };
        let allowed = limit * sigma_h;
        let mut r = m.r;
        let mut nis = None;
        let mut deweighted = false;
        let mut rounds = 0;
        // Inflating R by step/allowed is exact once R dominates S (the step falls as 1/scale) and
        // undershoots before, so the step approaches the limit from above in a few rounds.
        let k = loop {
            let s = ha * pht + r;
            let Some(s_inv) = s.try_inverse() else {
                self.stats.rejected_updates += 1;
                return UpdateOutcome::Invalid;
            };
            let q = (m.residual.transpose() * s_inv * m.residual)[(0, 0)];
            if !q.is_finite() {
                self.stats.rejected_updates += 1;
                return UpdateOutcome::Invalid;
            }
            // The gate and the reported NIS are those of the measurement as given.
            let nis0 = *nis.get_or_insert(q);
            if m.gate.is_some_and(|g| nis0 > g) {
                self.stats.rejected_updates += 1;
                return UpdateOutcome::Rejected { nis: nis0 };
            }
            let mut k = pht * s_inv;
            if let Some(only) = &m.only {
                for i in (0..NA).filter(|i| !only.contains(i)) {
                    k.row_mut(i).fill(0.0);
                }
            }
            if self.dead_reckoning && !m.absolute_heading {
                k.row_mut(IE + 2).fill(0.0);
            }

            if limit <= 0.0 {
                break k;
            }
            let dx = k * m.residual;
            let step = (dx[IP] * dx[IP] + dx[IP + 1] * dx[IP + 1]).sqrt();
            if step <= allowed {
                break k;
            }
            rounds += 1;
            if !deweight || rounds > 50 {
                tracing::debug!(step, allowed, "update refused: its step exceeds the limit");
                self.stats.rejected_updates += 1;
                self.stats.step_refused += 1;
                return UpdateOutcome::Rejected { nis: nis0 };
            }
            r *= (step / allowed).max(1.01);
            deweighted = true;
        };
        let nis = nis.unwrap_or(0.0);
        let dx = k * m.residual;
        let ikh = CovAug::identity() - k * ha;
        let mut pa = ikh * pa * ikh.transpose() + k * r * k.transpose();
        pa = (pa + pa.transpose()) * 0.5;
        let step = (dx[IP] * dx[IP] + dx[IP + 1] * dx[IP + 1]).sqrt();
        if deweight && step > sigma_h {
            // A move beyond the prior's own σ_h: not a reason for more confidence. P⁺ = P⁻ − K S Kᵀ,
            // so the prior position block exceeds the posterior's in the PSD order and restoring
            // it keeps P⁺ positive semi-definite.
            pa.fixed_view_mut::<3, 3>(IP, IP).copy_from(&prior_pp);
        }
        if self.dead_reckoning && !m.absolute_position {
            // A measurement of the motion cannot make the horizontal position more certain than
            // it was ([`Ekf::dead_reckoning`]): add back the positive part of the decrease
            // (a PSD matrix added to a diagonal block keeps P⁺ PSD).
            let prior_h = prior_pp.fixed_view::<2, 2>(0, 0).into_owned();
            let post_h = pa.fixed_view::<2, 2>(IP, IP).into_owned();
            let mut block = pa.fixed_view_mut::<2, 2>(IP, IP);
            block += positive_part(&(prior_h - post_h));
        }
        if deweighted {
            self.stats.step_deweighted += 1;
        }

        self.p = pa.fixed_view::<N, N>(0, 0).into_owned();
        if let Some(cl) = &mut self.clone {
            cl.p_cc = pa.fixed_view::<3, 3>(N, N).into_owned();
            cl.p_cx = pa.fixed_view::<3, N>(N, 0).into_owned();
            let dpc = Vec3::new(dx[N], dx[N + 1], dx[N + 2]);
            cl.pos = earth::displace(&cl.pos, &dpc);
        }
        self.correct(&SVector::<f64, N>::from_fn(|i, _| dx[i]));
        self.stats.updates += 1;
        self.stats.nis_sum += nis;
        UpdateOutcome::Accepted { nis }
    }

    /// Closed-loop correction: fold δx into the INS, after which δx is zero again.
    fn correct(&mut self, dx: &SVector<f64, N>) {
        self.corrections.add(self.ins.state.t, dx);
        let st = &mut self.ins.state;
        let dp = dx.fixed_rows::<3>(IP).into_owned();
        st.pos = earth::displace(&st.pos, &dp);
        st.v_n += dx.fixed_rows::<3>(IV);
        // C(true) = (I + [ε×]) C(est) ≈ Exp(ε) C(est).
        st.q = Quat::from_scaled_axis(dx.fixed_rows::<3>(IE).into_owned()) * st.q;
        st.b_a += dx.fixed_rows::<3>(IBA);
        st.b_g += dx.fixed_rows::<3>(IBG);
        if let Some((b, _)) = &mut self.baro_bias {
            *b += dx[IBB];
        }
        if let Some((x, _)) = &mut self.network_error {
            *x += dx.fixed_rows::<3>(INK);
        }
    }

    /// Reset the position to `pos` with uncertainty `sigma` (a deliberate re-anchoring), and widen
    /// the velocity uncertainty to at least `vel_sigma`: after a reset the velocity that led the
    /// filter astray cannot be trusted either. Correlations of both blocks are dropped, and so is
    /// the clone.
    pub fn reset_position(&mut self, pos: Geodetic, sigma: &Vec3, vel_sigma: f64) {
        let mut dx = SVector::<f64, N>::zeros();
        dx.fixed_rows_mut::<3>(IP)
            .copy_from(&earth::local_delta_ned(&pos, &self.ins.state.pos));
        self.corrections.add(self.ins.state.t, &dx);
        self.ins.state.pos = pos;
        for i in 0..N {
            for j in 0..6 {
                if i != IP + j {
                    self.p[(IP + j, i)] = 0.0;
                    self.p[(i, IP + j)] = 0.0;
                }
            }
        }
        for j in 0..3 {
            self.p[(IP + j, IP + j)] = sigma[j] * sigma[j];
            let v = &mut self.p[(IV + j, IV + j)];
            *v = v.max(vel_sigma * vel_sigma);
        }
        self.clone = None;
        self.stats.position_resets += 1;
    }

    /// Carry the state across a stretch without IMU data, to time `t`: attitude and velocity
    /// held, position advanced at that velocity, the covariance with it (δp += δv·Δt). Integrating
    /// the gap as one mechanisation step would instead rotate and accelerate the state by the
    /// rates and forces of its two end samples for the whole gap. The caller widens the state for
    /// the motion nobody measured ([`Ekf::widen`]); the next sample starts the integration afresh.
    pub fn coast(&mut self, t: f64) {
        let dt = t - self.ins.state.t;
        if !(dt.is_finite() && dt > 0.0) {
            return;
        }
        let st = &mut self.ins.state;
        st.pos = earth::displace(&st.pos, &(st.v_n * dt));
        st.t = t;
        self.ins.forget_last_sample();
        let mut phi = Cov::identity();
        for j in 0..3 {
            phi[(IP + j, IV + j)] = dt;
        }
        self.p = phi * self.p * phi.transpose();
        // The clone's cross-covariance moves with the state (found by the property tests: a
        // displacement update after coasting made the velocity variances negative).
        if let Some(cl) = &mut self.clone {
            cl.p_cx *= phi.transpose();
        }
    }

    /// Replace the attitude by an independent estimate (the autopilot's, after a gap) with 1-σ
    /// `sigma` about N, E, D; its correlations with the rest of the state are dropped.
    pub fn reset_attitude(&mut self, q: Quat, sigma: &Vec3) {
        let mut dx = SVector::<f64, N>::zeros();
        dx.fixed_rows_mut::<3>(IE)
            .copy_from(&(q * self.ins.state.q.inverse()).scaled_axis());
        self.corrections.add(self.ins.state.t, &dx);
        self.ins.state.q = q;
        for i in 0..N {
            for j in 0..3 {
                if i != IE + j {
                    self.p[(IE + j, i)] = 0.0;
                    self.p[(i, IE + j)] = 0.0;
                }
            }
        }
        for j in 0..3 {
            self.p[(IE + j, IE + j)] = sigma[j] * sigma[j];
        }
        // And with the clone's position (found by the property tests: left in place, a later
        // displacement update made the attitude variances negative).
        if let Some(cl) = &mut self.clone {
            cl.p_cx.fixed_columns_mut::<3>(IE).fill(0.0);
        }
    }

    /// Add uncorrelated uncertainty (1-σ per axis of position, velocity and attitude): what
    /// the process noise cannot know, such as the motion during a stretch with no IMU data.
    pub fn widen(&mut self, pos_sigma: f64, vel_sigma: f64, att_sigma: f64) {
        for j in 0..3 {
            self.p[(IP + j, IP + j)] += pos_sigma * pos_sigma;
            self.p[(IV + j, IV + j)] += vel_sigma * vel_sigma;
            self.p[(IE + j, IE + j)] += att_sigma * att_sigma;
        }
    }

    /// Raise the horizontal position covariance to at least `floor` (N, E, m²) in the PSD order:
    /// P_h ← P_h + ΔP with ΔP = (floor − P_h)₊ ⪰ 0, so P_h ⪰ floor and P_h ⪰ its old self
    /// ([`crate::nav::heading_chord`]). ΔP is added as a random offset common to the current
    /// position and the clone (to P_cc and to the clone's cross-covariance with the position too):
    /// the floor is on where the track lies, not on the motion since the clone, so a displacement
    /// measured against the clone is weighed as before. Inflation only; returns tr ΔP.
    pub fn floor_horizontal_position(&mut self, floor: &nalgebra::Matrix2<f64>) -> f64 {
        let p_h = self.p.fixed_view::<2, 2>(IP, IP).into_owned();
        let dp = positive_part(&(floor - p_h));
        if !dp.iter().all(|x| x.is_finite()) {
            return 0.0;
        }
        let mut block = self.p.fixed_view_mut::<2, 2>(IP, IP);
        block += dp;
        if let Some(cl) = &mut self.clone {
            let mut cc = cl.p_cc.fixed_view_mut::<2, 2>(0, 0);
            cc += dp;
            let mut cx = cl.p_cx.fixed_view_mut::<2, 2>(0, IP);
            cx += dp;
        }
        dp.trace()
    }

    /// Multiply the whole covariance (and the clone's) by `k` ≥ 1: correlations kept, P stays
    /// positive semi-definite. For a filter whose innovations showed it overconfident by `k`
    /// ([`crate::nav::config::OutageInflation::match_innovations_s`]).
    pub fn scale_covariance(&mut self, k: f64) {
        if !(k.is_finite() && k > 1.0) {
            return;
        }
        self.p *= k;
        if let Some(cl) = &mut self.clone {
            cl.p_cc *= k;
            cl.p_cx *= k;
        }
    }

    /// Add uncorrelated uncertainty to the sensor biases (1-σ per FRD axis, m/s² and rad/s):
    /// the sensor errors a constant-bias state cannot hold (scale factor and misalignment times
    /// a specific force and rate that change with the manoeuvre), which the aided filter folded
    /// into a bias it then believes it knows ([`crate::nav::config::OutageInflation`]).
    pub fn widen_biases(&mut self, accel_sigma: f64, gyro_sigma: f64) {
        for j in 0..3 {
            self.p[(IBA + j, IBA + j)] += accel_sigma * accel_sigma;
            self.p[(IBG + j, IBG + j)] += gyro_sigma * gyro_sigma;
        }
    }
}

/// [H | H_c] over the augmented state (zero clone columns without a clone Jacobian).
fn augmented_jacobian<const M: usize>(
    h: &SMatrix<f64, M, N>,
    h_clone: Option<&SMatrix<f64, M, 3>>,
) -> SMatrix<f64, M, NA> {
    let mut ha = SMatrix::<f64, M, NA>::zeros();
    ha.fixed_view_mut::<M, N>(0, 0).copy_from(h);
    if let Some(hc) = h_clone {
        ha.fixed_view_mut::<M, 3>(0, N).copy_from(hc);
    }
    ha
}

/// The positive part of a symmetric 2×2 matrix (its negative eigenvalues set to zero): the
/// smallest PSD matrix D with D ⪰ `d`, what an inflation adds to reach a target.
fn positive_part(d: &nalgebra::Matrix2<f64>) -> nalgebra::Matrix2<f64> {
    let eig = ((d + d.transpose()) * 0.5).symmetric_eigen();
    let pos = eig.eigenvalues.map(|l| l.max(0.0));
    eig.eigenvectors * nalgebra::Matrix2::from_diagonal(&pos) * eig.eigenvectors.transpose()
}

/// The truth a given error state stands for: truth = estimate + δx in this file's convention
/// (δp in local-level metres, ε applied on the navigation side, biases added). Shared by the test
/// of F here, the test of every aiding source's H ([`crate::nav::aiding`]) and the corrected past
/// states of [`crate::nav::history`].
pub(crate) fn perturbed(est: &NavState, dx: &SVector<f64, N>) -> NavState {
    NavState {
        t: est.t,
        pos: earth::displace(&est.pos, &dx.fixed_rows::<3>(IP).into_owned()),
        v_n: est.v_n + dx.fixed_rows::<3>(IV),
        q: Quat::from_scaled_axis(dx.fixed_rows::<3>(IE).into_owned()) * est.q,
        b_a: est.b_a + dx.fixed_rows::<3>(IBA),
        b_g: est.b_g + dx.fixed_rows::<3>(IBG),
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::frames::Euler;

    pub(crate) fn noise() -> ProcessNoise {
        ProcessNoise {
            accel: Vec3::repeat(0.01),
            gyro: Vec3::repeat(1e-3),
            accel_bias: Vec3::repeat(1e-4),
            gyro_bias: Vec3::repeat(1e-5),
        }
    }

    pub(crate) fn sigma() -> InitialSigma {
        InitialSigma {
            pos: Vec3::repeat(1.0),
            vel: Vec3::repeat(0.1),
            att: Vec3::repeat(0.01),
            accel_bias: Vec3::repeat(0.1),
            gyro_bias: Vec3::repeat(0.01),
        }
    }

    pub(crate) fn moving_state() -> NavState {
        NavState {
            t: 0.0,
            pos: Geodetic::from_degrees(32.77, 35.02, 100.0),
            v_n: Vec3::new(5.0, -3.0, 0.5),
            q: Euler {
                roll: 0.1,
                pitch: -0.2,
                yaw: 1.0,
            }
            .to_quat(),
            b_a: Vec3::zeros(),
            b_g: Vec3::zeros(),
        }
    }

    #[test]
    fn sparse_propagation_equals_dense_phi_p_phit() {
        let mut ekf = Ekf::new(moving_state(), &sigma(), noise());
        ekf.init_baro_bias(110.0, 2.0, 0.01);
        // A full, correlated P so that every block matters.
        let l = SMatrix::<f64, N, N>::from_fn(|i, j| {
            ((i * 7 + j * 3) % 11) as f64 * 0.01 + if i == j { 1.0 } else { 0.0 }
        });
        ekf.p = l * l.transpose();
        let p0 = ekf.p;
        let info = StepInfo {
            dt: 1.0 / 120.0,
            f_n: Vec3::new(0.3, -0.2, -9.7),
        };
        ekf.predict_covariance(&info);
        let phi = Cov::identity() + Ekf::system_matrix(&ekf.ins.state, &info.f_n) * info.dt;
        let [qa, qg, qba, qbg] = Ekf::process_noise(&ekf.ins.state.q, &ekf.noise, info.dt);
        let mut q = Cov::zeros();
        for (i, b) in [(IV, qa), (IE, qg), (IBA, qba), (IBG, qbg)] {
            q.fixed_view_mut::<3, 3>(i, i).copy_from(&b);
        }
        q[(IBB, IBB)] = 0.01f64.powi(2) * info.dt;
        let dense = phi * p0 * phi.transpose() + q;
        assert!(
            (dense - ekf.p).abs().max() < 1e-12,
            "{}",
            (dense - ekf.p).abs().max()
        );
    }

    #[test]
    fn system_matrix_matches_numerical_linearisation_of_the_ins() {
        // Perturb the true state by δx, mechanise one short step from both, and compare the
        // difference of the results with Φ δx (first order). This checks every F block's sign.
        let dt = 1e-3;
        let st = moving_state();
        let f_b = Vec3::new(0.5, 0.2, -9.5);
        let w_b = Vec3::new(0.1, -0.3, 0.2);
        let step = |s: NavState, f: Vec3, w: Vec3| {
            let mut ins = Strapdown::new(s);
            ins.step(&ImuSample {
                t: 0.0,
                f_b: f,
                w_b: w,
            });
            let info = ins
                .step(&ImuSample {
                    t: dt,
                    f_b: f,
                    w_b: w,
                })
                .unwrap();
            (ins.state, info)
        };
        let (est1, info) = step(st, f_b, w_b);
        let phi = Cov::identity() + Ekf::system_matrix(&st, &info.f_n) * dt;
        for k in 0..N {
            let mut dx = SVector::<f64, N>::zeros();
            dx[k] = match k / 3 {
                0 => 1.0,
                1 => 0.1,
                2 => 1e-3,
                3 => 1e-2,
                _ => 1e-3,
            };
            // The truth has bias b̂ + δb and reads the same sensors.
            let (tr1, _) = step(perturbed(&st, &dx), f_b, w_b);
            let mut got = SVector::<f64, N>::zeros();
            got.fixed_rows_mut::<3>(IP)
                .copy_from(&earth::local_delta_ned(&tr1.pos, &est1.pos));
            got.fixed_rows_mut::<3>(IV).copy_from(&(tr1.v_n - est1.v_n));
            got.fixed_rows_mut::<3>(IE)
                .copy_from(&(tr1.q * est1.q.inverse()).scaled_axis());
            got.fixed_rows_mut::<3>(IBA)
                .copy_from(&dx.fixed_rows::<3>(IBA));
            got.fixed_rows_mut::<3>(IBG)
                .copy_from(&dx.fixed_rows::<3>(IBG));
            got[IBB] = dx[IBB];
            got.fixed_rows_mut::<3>(INK)
                .copy_from(&dx.fixed_rows::<3>(INK));
            let want = phi * dx;
            let scale = dx.norm();
            let err = (got - want).norm() / scale;
            // First-order Φ over 1 ms: the mismatch must be O(dt²) relative to the perturbation.
            assert!(err < 2e-5, "state {k}: got {got:.3e} want {want:.3e}");
        }
    }

    /// A level car at 1 m/s heading north-east, its heading 10° uncertain and its velocity
    /// 0.3 m/s (as after GNSS), 20 s at 120 Hz with the lateral/vertical no-slip constraint at
    /// 10 Hz; every 5 s an AHRS heading. Returns (the heading variance after the constraints of
    /// the first 5 s over its value before them, the largest shrink factor of the horizontal
    /// position variance over one constraint update, the heading variance after the heading
    /// measurement over before).
    fn car_in_dead_reckoning(dead_reckoning: bool) -> (f64, f64, f64) {
        use crate::nav::aiding::constraints::Mounting;
        use crate::nav::aiding::fuse;
        use crate::nav::aiding::heading::Heading;
        use crate::nav::aiding::nhc::NonHolonomic;
        let psi = std::f64::consts::FRAC_PI_4;
        let state = NavState {
            t: 0.0,
            pos: Geodetic::from_degrees(32.77, 35.02, 10.0),
            v_n: Vec3::new(psi.cos(), psi.sin(), 0.0),
            q: Euler {
                roll: 0.0,
                pitch: 0.0,
                yaw: psi,
            }
            .to_quat(),
            b_a: Vec3::zeros(),
            b_g: Vec3::zeros(),
        };
        let sigma = InitialSigma {
            vel: Vec3::repeat(0.3),
            att: Vec3::new(0.01, 0.01, 10f64.to_radians()),
            ..sigma()
        };
        let mut ekf = Ekf::new(state, &sigma, noise());
        ekf.dead_reckoning = dead_reckoning;
        let g = crate::earth::gravity(state.pos.lat, state.pos.h);
        let nhc = NonHolonomic {
            mounting: Mounting::default(),
            lever_arm: Vec3::zeros(),
            w_b: Vec3::zeros(),
            sigma_lateral: 0.2,
            sigma_vertical: 0.1,
            gate: None,
        };
        let (mut heading_ratio, mut shrink, mut fix_ratio) = (f64::NAN, 1.0f64, f64::NAN);
        let var_psi = |e: &Ekf| e.covariance()[(IE + 2, IE + 2)];
        let var_h = |e: &Ekf| e.covariance()[(IP, IP)] + e.covariance()[(IP + 1, IP + 1)];
        let start = var_psi(&ekf);
        for k in 1..=2400 {
            let t = k as f64 / 120.0;
            let s = ImuSample {
                t,
                f_b: Vec3::new(0.0, 0.0, -g),
                w_b: Vec3::zeros(),
            };
            ekf.propagate(&s).unwrap();
            if k % 12 == 0 {
                let before = var_h(&ekf);
                assert!(matches!(
                    fuse(&mut ekf, &nhc),
                    UpdateOutcome::Accepted { .. }
                ));
                let r = var_h(&ekf) / before;
                assert!(
                    !dead_reckoning || r >= 1.0 - 1e-12,
                    "a constraint shrank σ_h² by {r}"
                );
                shrink *= r.min(1.0);
            }
            if k == 600 {
                heading_ratio = var_psi(&ekf) / start;
                let before = var_psi(&ekf);
                let m = Heading {
                    psi,
                    sigma: 2f64.to_radians(),
                    gate: None,
                };
                assert!(matches!(fuse(&mut ekf, &m), UpdateOutcome::Accepted { .. }));
                fix_ratio = var_psi(&ekf) / before;
            }
        }
        (heading_ratio, shrink, fix_ratio)
    }

    #[test]
    fn in_dead_reckoning_motion_alone_learns_neither_heading_nor_position() {
        // Rotating the whole solution about the vertical leaves the body-frame velocity as it
        // was: the no-slip constraint cannot tell the heading. The plain EKF learns it from
        // the velocity's prior (and, far from the truth, from its linearisation).
        let (plain_psi, plain_shrink, _) = car_in_dead_reckoning(false);
        assert!(
            plain_psi < 0.9,
            "the plain EKF kept {plain_psi:.3} of the heading variance"
        );
        assert!(plain_shrink < 0.999, "{plain_shrink}");
        let (psi, shrink, fix) = car_in_dead_reckoning(true);
        // Only the gyroscope adds to it (its bias, 0.01 rad/s for 5 s: about +8 %).
        assert!(
            (1.0..1.15).contains(&psi),
            "heading variance ratio {psi:.4}"
        );
        assert!(
            shrink >= 1.0 - 1e-9,
            "the constraints shrank σ_h² by {shrink}"
        );
        // An absolute heading still corrects it: 10° prior, 2° measurement.
        assert!(fix < 0.1, "the AHRS heading left {fix:.3} of the variance");
    }

    /// The covariance the filter claims for the displacement since its position clone,
    /// H P Hᵀ with H = [I at δp, −I at the clone], against an independent Kalman filter of one
    /// horizontal axis (clone, position, velocity; white acceleration noise q, Φ = I + F·t_s and
    /// Q = q²·t_s on the velocity as the filter discretises), through the updates an aided window
    /// has: a position fix before the clone (it correlates position and velocity, which a clone
    /// whose cross-covariance did not follow the state would get wrong) and a velocity fix half-way
    /// through the window. Without the velocity fix it is the closed form of a constant velocity
    /// with white acceleration noise, σ_v² T² + q² T³ / 3 (Groves §3.4.2) with σ_v the velocity's
    /// 1-σ at the clone.
    #[test]
    fn the_clone_displacement_covariance_matches_an_independent_filter() {
        use crate::nav::aiding::{fuse, gnss::Position};
        let (rate, q, r_p, r_v) = (120.0, 0.3, 0.5f64, 0.1f64);
        let st = NavState {
            t: 0.0,
            pos: Geodetic::from_degrees(32.77, 35.02, 100.0),
            v_n: Vec3::new(4.0, 3.0, 0.0),
            q: Euler {
                roll: 0.0,
                pitch: 0.0,
                yaw: 0.6,
            }
            .to_quat(),
            b_a: Vec3::zeros(),
            b_g: Vec3::zeros(),
        };
        let noise = ProcessNoise {
            accel: Vec3::repeat(q),
            gyro: Vec3::zeros(),
            accel_bias: Vec3::zeros(),
            gyro_bias: Vec3::zeros(),
        };
        let sigma = InitialSigma {
            pos: Vec3::repeat(1.0),
            vel: Vec3::repeat(0.5),
            att: Vec3::zeros(),
            accel_bias: Vec3::zeros(),
            gyro_bias: Vec3::zeros(),
        };
        let g = earth::gravity(st.pos.lat, st.pos.h);
        let sample = |k: usize| ImuSample {
            t: k as f64 / rate,
            f_b: st.q.inverse() * Vec3::new(0.0, 0.0, -g),
            w_b: st.q.inverse() * earth::earth_rate_n(st.pos.lat),
        };
        // [clone, p, v] of the north axis.
        type P3 = nalgebra::Matrix3<f64>;
        let dt = 1.0 / rate;
        let phi = P3::new(1.0, 0.0, 0.0, 0.0, 1.0, dt, 0.0, 0.0, 1.0);
        let step = |p: &P3| {
            phi * p * phi.transpose() + P3::from_diagonal(&Vec3::new(0.0, 0.0, q * q * dt))
        };
        let update = |p: &P3, h: Vec3, r: f64| {
            let k = p * h / (h.dot(&(p * h)) + r * r);
            let ikh = P3::identity() - k * h.transpose();
            ikh * p * ikh.transpose() + k * k.transpose() * r * r
        };
        let disp = |p: &P3| {
            let h = Vec3::new(-1.0, 1.0, 0.0);
            h.dot(&(p * h))
        };
        for velocity_fix in [false, true] {
            let mut ekf = Ekf::new(st, &sigma, noise);
            let mut p = P3::from_diagonal(&Vec3::new(0.0, 1.0, 0.25));
            ekf.propagate(&sample(0)).unwrap();
            let mut k = 0;
            let mut run = |ekf: &mut Ekf, p: &mut P3, n: usize| {
                for _ in 0..n {
                    k += 1;
                    ekf.propagate(&sample(k)).unwrap();
                    *p = step(p);
                }
            };
            run(&mut ekf, &mut p, 36);
            let fix = Position {
                z: ekf.state().pos,
                r: Matrix3::identity() * r_p * r_p,
                gate: None,
            };
            assert!(matches!(
                fuse(&mut ekf, &fix),
                UpdateOutcome::Accepted { .. }
            ));
            p = update(&p, Vec3::new(0.0, 1.0, 0.0), r_p);
            assert!(p[(1, 2)] > 0.01, "the fix correlates p and v: {p}");
            ekf.clone_position();
            p[(0, 0)] = p[(1, 1)];
            p[(0, 1)] = p[(1, 1)];
            p[(1, 0)] = p[(1, 1)];
            p[(0, 2)] = p[(1, 2)];
            p[(2, 0)] = p[(1, 2)];
            let sigma_v2 = p[(2, 2)];
            run(&mut ekf, &mut p, 60);
            if velocity_fix {
                let mut h = SMatrix::<f64, 3, N>::zeros();
                h.fixed_view_mut::<3, 3>(0, IV)
                    .copy_from(&Matrix3::identity());
                let out = ekf.update(&Measurement {
                    residual: SVector::<f64, 3>::zeros(),
                    h,
                    h_clone: None,
                    r: Matrix3::identity() * r_v * r_v,
                    gate: None,
                    step: StepRule::Filter,
                    only: None,
                    absolute_heading: false,
                    absolute_position: false,
                });
                assert!(matches!(out, UpdateOutcome::Accepted { .. }));
                p = update(&p, Vec3::new(0.0, 0.0, 1.0), r_v);
            }
            run(&mut ekf, &mut p, 59);
            let mut h = SMatrix::<f64, 3, N>::zeros();
            h.fixed_view_mut::<3, 3>(0, IP)
                .copy_from(&Matrix3::identity());
            let claimed = ekf.predicted_covariance(&h, Some(&-Matrix3::identity()));
            let want = disp(&p);
            for axis in 0..2 {
                let got = claimed[(axis, axis)];
                assert!(
                    (got / want - 1.0).abs() < 0.01,
                    "velocity fix {velocity_fix}, axis {axis}: claimed {got:.5} m², independent {want:.5} m²"
                );
            }
            if !velocity_fix {
                let t = 119.0 / rate;
                let closed = sigma_v2 * t * t + q * q * t.powi(3) / 3.0;
                assert!(
                    (want / closed - 1.0).abs() < 0.02,
                    "{want} against {closed}"
                );
            }
        }
    }

    /// An ungated position measurement `d` metres north of the estimate, σ 1 m, through the
    /// generic update with the given step rule.
    fn north_fix(ekf: &mut Ekf, d: f64, step: StepRule) -> UpdateOutcome {
        let mut h = SMatrix::<f64, 3, N>::zeros();
        h.fixed_view_mut::<3, 3>(IP, IP)
            .copy_from(&Matrix3::identity());
        ekf.update(&Measurement {
            residual: SVector::<f64, 3>::new(d, 0.0, 0.0),
            h,
            h_clone: None,
            r: Matrix3::identity(),
            gate: None,
            absolute_heading: false,
            absolute_position: true,
            step,
            only: None,
        })
    }

    #[test]
    fn a_correction_beyond_k_sigma_is_refused_and_counted() {
        // Prior σ 1 m per axis, so σ_h = √2; a 10-m residual moves the estimate 5 m (R = P).
        let st = moving_state();
        let mut ekf = Ekf::new(st, &sigma(), noise());
        ekf.max_step_sigmas = 3.0;
        let out = north_fix(&mut ekf, 10.0, StepRule::Filter);
        assert!(matches!(out, UpdateOutcome::Rejected { .. }), "{out:?}");
        assert_eq!(ekf.stats().step_refused, 1);
        assert_eq!(ekf.state().pos, st.pos);
        // 5 m < 4·√2: within the limit, fused.
        ekf.max_step_sigmas = 4.0;
        let out = north_fix(&mut ekf, 10.0, StepRule::Filter);
        assert!(matches!(out, UpdateOutcome::Accepted { .. }), "{out:?}");
        let moved = earth::local_delta_ned(&ekf.state().pos, &st.pos);
        assert!((moved.x - 5.0).abs() < 1e-6, "{moved}");
    }

    #[test]
    fn a_deweighted_correction_fits_its_limit_and_leaves_sigma_h_as_it_was() {
        let st = moving_state();
        let mut ekf = Ekf::new(st, &sigma(), noise());
        let before = ekf.covariance().fixed_view::<3, 3>(IP, IP).into_owned();
        let out = north_fix(&mut ekf, 40.0, StepRule::Deweight(2.0));
        assert!(
            matches!(out, UpdateOutcome::Accepted { nis } if nis > 700.0),
            "{out:?}"
        );
        let moved = earth::local_delta_ned(&ekf.state().pos, &st.pos);
        let allowed = 2.0 * 2f64.sqrt();
        // Not the 20 m of the full weight; at the limit, within the last inflation's factor.
        assert!(
            moved.x <= allowed + 1e-9 && moved.x > 0.5 * allowed,
            "{moved}"
        );
        let after = ekf.covariance().fixed_view::<3, 3>(IP, IP).into_owned();
        assert_eq!(after, before);
        assert_eq!(ekf.stats().step_deweighted, 1);
        assert!(ekf.covariance().cholesky().is_some());
    }

    #[test]
    fn the_position_floor_only_inflates_and_moves_the_clone_with_the_position() {
        let mut ekf = Ekf::new(moving_state(), &sigma(), noise());
        // A correlated horizontal block, σ 3 m north and 1 m east.
        ekf.p[(IP, IP)] = 9.0;
        ekf.p[(IP, IP + 1)] = 1.0;
        ekf.p[(IP + 1, IP)] = 1.0;
        ekf.clone_position();
        let before = ekf.p;
        let disp_var = |e: &Ekf| {
            let cl = e.clone.as_ref().unwrap();
            let p = e.p.fixed_view::<2, 2>(IP, IP).into_owned();
            let c = cl.p_cc.fixed_view::<2, 2>(0, 0).into_owned();
            let x = cl.p_cx.fixed_view::<2, 2>(0, IP).into_owned();
            p + c - x - x.transpose()
        };
        let d0 = disp_var(&ekf);
        // 25 m² isotropic: above the east variance, below the north one.
        let floor = nalgebra::Matrix2::identity() * 25.0;
        let added = ekf.floor_horizontal_position(&floor);
        let p_h = ekf.p.fixed_view::<2, 2>(IP, IP).into_owned();
        let min_eig = |m: nalgebra::Matrix2<f64>| m.symmetric_eigen().eigenvalues.min();
        assert!(min_eig(p_h - floor) > -1e-9, "{p_h}");
        let old_h = before.fixed_view::<2, 2>(IP, IP).into_owned();
        assert!(min_eig(p_h - old_h) > -1e-9 && added > 0.0, "{p_h}");
        // The smallest such inflation: P_h reaches the floor exactly (25 I ⪰ old block).
        assert!((p_h - floor).abs().max() < 1e-9, "{p_h}");
        // Nothing else changed, and the displacement since the clone is as uncertain as before.
        let mut rest = ekf.p - before;
        rest.fixed_view_mut::<2, 2>(IP, IP).fill(0.0);
        assert_eq!(rest.abs().max(), 0.0);
        assert!((disp_var(&ekf) - d0).abs().max() < 1e-9);
        // A floor already met adds nothing.
        assert!(ekf.floor_horizontal_position(&floor) < 1e-12);
        assert_eq!(ekf.floor_horizontal_position(&(floor * 0.5)), 0.0);
    }

    #[test]
    fn bad_imu_samples_are_refused_and_counted() {
        let mut ekf = Ekf::new(moving_state(), &sigma(), noise());
        let good = ImuSample {
            t: 0.0,
            f_b: Vec3::new(0.0, 0.0, -9.8),
            w_b: Vec3::zeros(),
        };
        ekf.propagate(&good).unwrap();
        assert!(ekf
            .propagate(&ImuSample {
                t: 0.01,
                f_b: Vec3::new(f64::NAN, 0.0, 0.0),
                ..good
            })
            .is_err());
        assert!(ekf.propagate(&ImuSample { t: 0.0, ..good }).is_err());
        assert!(ekf
            .propagate(&ImuSample {
                t: 0.02,
                w_b: Vec3::new(1e6, 0.0, 0.0),
                ..good
            })
            .is_err());
        assert_eq!(ekf.stats().rejected_samples, 3);
        ekf.propagate(&ImuSample { t: 0.5, ..good }).unwrap();
        assert_eq!(ekf.stats().imu_gaps, 1);
        assert!(ekf.state().v_n.iter().all(|x| x.is_finite()));
    }
}
