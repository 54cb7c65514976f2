//! Forward–backward (Rauch–Tung–Striebel) smoothing of a GNSS-aided flight: the training labels a
//! user can have without a reference system (PROTOCOL.md, "Without ground truth").
//!
//! The forward pass is the navigator the daemon runs ([`Navigator`] with its [`Ekf`] and aiding
//! sources), fed with the whole flight; [`Recorder`] keeps, at the *nodes* (every epoch that fused
//! a measurement, and the epochs a caller asks for, e.g. window ends), the filtered nominal state,
//! P⁺, P⁻, the correction the updates applied and the transition Φ from the previous node (the
//! product of the per-step Φ = I + F·t_s of [`Ekf::prior`]). Between nodes the filter only
//! propagates, so the composed Φ and the filter's own P⁻ are exactly those of one linear step.
//!
//! Backward pass, closed-loop error-state form (Groves 2013 §14.5 / Särkkä 2013 §8.2 with the
//! nominal re-linearised at every node): δx is the error of a nominal (truth = nominal + δx). The
//! filtered error about the post-update nominal x̂ᵢ⁺ is 0, the predicted one about x̂ᵢ₊₁⁻ is 0, and
//! x̂ᵢ₊₁⁺ = x̂ᵢ₊₁⁻ + Δᵢ₊₁ (the correction applied). With the smoothed error δxˢᵢ₊₁ about x̂ᵢ₊₁⁺:
//!
//! ```text
//!   Gᵢ    = Pᵢ⁺ Φᵢ₊₁ᵀ (Pᵢ₊₁⁻)⁻¹
//!   δxˢᵢ  = Gᵢ (Δᵢ₊₁ + δxˢᵢ₊₁)                 (about x̂ᵢ⁺)
//!   Pˢᵢ   = Pᵢ⁺ + Gᵢ (Pˢᵢ₊₁ − Pᵢ₊₁⁻) Gᵢᵀ
//! ```
//!
//! starting from δxˢ = 0, Pˢ = P⁺ at the last node. Anything that is not a propagation or a
//! measurement update (a position re-anchoring, a barometer bias (re)set, an IMU gap, a change of
//! the navigator's mode: outage widening) breaks the linear chain: the flight is split there into
//! independently smoothed segments, and a label across a split is refused with its reason.
//!
//! A receiver away from the IMU ([`Flight::lever_arm`]): its fixes are moved to the IMU before
//! they are fused and the displacements are the receiver point's again, what a label from the
//! receiver's track (the dataset's reference) measures.

use crate::earth;
use crate::frames::{ImuSample, Vec3};
use crate::mqn::window::WINDOW;
use crate::nav::aiding::baro::BaroSample;
use crate::nav::aiding::gnss::{antenna_offset, antenna_swing, GnssFix};
use crate::nav::config::EstimatorConfig;
use crate::nav::ekf::{perturbed, Cov, Ekf, FilterStats, IBB, IE, IP, N};
use crate::nav::ins::NavState;
use crate::nav::navigator::{Mode, NavStats, Navigator};
use nalgebra::SVector;

type Err16 = SVector<f64, N>;

/// One node of the forward pass.
#[derive(Debug, Clone)]
struct Node {
    t: f64,
    /// Filtered (post-update) nominal state and P⁺.
    state: NavState,
    p_post: Cov,
    /// From the previous node of the segment: transition, P⁻ here, and the correction Δ here.
    phi: Cov,
    p_prior: Cov,
    dx: Err16,
}

/// A stretch of the flight smoothed as one linear chain.
#[derive(Debug, Clone)]
struct OpenSegment {
    nodes: Vec<Node>,
    /// Whether the navigator was GNSS-aided throughout (else its labels are refused).
    aided: bool,
}

/// Why a segment ended.
#[derive(Debug, Clone, PartialEq)]
pub struct Split {
    pub t: f64,
    pub reason: String,
}

/// Records the forward pass of an [`Ekf`] (its [`Ekf::record_prior`] must be set).
#[derive(Debug)]
pub struct Recorder {
    done: Vec<OpenSegment>,
    cur: OpenSegment,
    phi_acc: Cov,
    /// Time of the last propagation seen.
    last_t: Option<f64>,
    splits: Vec<Split>,
}

impl Default for Recorder {
    fn default() -> Self {
        Self {
            done: Vec::new(),
            cur: OpenSegment {
                nodes: Vec::new(),
                aided: true,
            },
            phi_acc: Cov::identity(),
            last_t: None,
            splits: Vec::new(),
        }
    }
}

/// The error-state difference a − b (truth = b + δ ⇒ δ = a ⊖ b), in [`crate::nav::ekf`]'s
/// convention; the barometer bias difference where both have one.
fn difference(a: &NavState, ab: Option<f64>, b: &NavState, bb: Option<f64>) -> Err16 {
    let mut d = Err16::zeros();
    d.fixed_rows_mut::<3>(IP)
        .copy_from(&earth::local_delta_ned(&a.pos, &b.pos));
    d.fixed_rows_mut::<3>(3).copy_from(&(a.v_n - b.v_n));
    d.fixed_rows_mut::<3>(IE)
        .copy_from(&(a.q * b.q.inverse()).scaled_axis());
    d.fixed_rows_mut::<3>(9).copy_from(&(a.b_a - b.b_a));
    d.fixed_rows_mut::<3>(12).copy_from(&(a.b_g - b.b_g));
    if let (Some(x), Some(y)) = (ab, bb) {
        d[IBB] = x - y;
    }
    d
}

impl Recorder {
    /// After the filter has processed one IMU sample and every measurement up to it: record a
    /// node if anything was fused or `keep` asks for one. `split`: the chain broke during this
    /// sample (its reason); this epoch starts a new segment. `aided`: the navigator is
    /// GNSS-aided now.
    pub fn step(&mut self, ekf: &Ekf, keep: bool, split: Option<&str>, aided: bool) {
        let Some(prior) = ekf.prior() else { return };
        // The break first: a sample after a coasted gap is not even propagated.
        if let Some(why) = split {
            self.split(ekf.state().t, why);
        }
        if self.last_t == Some(prior.state.t) {
            // No propagation this time (a refused sample): nothing new to chain.
            return;
        }
        self.last_t = Some(prior.state.t);
        self.phi_acc = prior.phi * self.phi_acc;
        let dx = difference(ekf.state(), ekf.baro_bias(), &prior.state, prior.baro_bias);
        let fused = ekf.covariance() != &prior.p || dx.iter().any(|x| *x != 0.0);
        if !(fused || keep || self.cur.nodes.is_empty()) {
            return;
        }
        self.cur.aided &= aided;
        self.cur.nodes.push(Node {
            t: prior.state.t,
            state: *ekf.state(),
            p_post: *ekf.covariance(),
            phi: self.phi_acc,
            p_prior: prior.p,
            dx,
        });
        self.phi_acc = Cov::identity();
    }

    /// End the current segment at `t` for `reason` (the next node starts a new one).
    pub fn split(&mut self, t: f64, reason: &str) {
        let next = OpenSegment {
            nodes: Vec::new(),
            aided: true,
        };
        self.phi_acc = Cov::identity();
        let old = std::mem::replace(&mut self.cur, next);
        if !old.nodes.is_empty() {
            self.done.push(old);
        }
        self.splits.push(Split {
            t,
            reason: reason.to_string(),
        });
    }

    /// The backward pass over every segment.
    pub fn smooth(mut self) -> Smoothed {
        let cur = std::mem::replace(
            &mut self.cur,
            OpenSegment {
                nodes: Vec::new(),
                aided: true,
            },
        );
        if !cur.nodes.is_empty() {
            self.done.push(cur);
        }
        let mut splits = self.splits;
        let mut segments = Vec::new();
        for seg in &self.done {
            segments.extend(backward(seg, &mut splits));
        }
        Smoothed {
            segments,
            splits,
            nav: NavStats::default(),
            filter: FilterStats::default(),
            lever_arm: Vec3::zeros(),
        }
    }
}

/// One smoothed epoch.
#[derive(Debug, Clone, Copy)]
pub struct SmoothedNode {
    pub t: f64,
    /// The smoothed state, and the forward filter's at the same epoch.
    pub state: NavState,
    pub filtered: NavState,
    /// 1-σ of the error state, smoothed and filtered.
    pub sigma: Err16,
    pub sigma_filtered: Err16,
    /// The smoothed covariance's position columns here, and the RTS gain to the next node (zero
    /// at a segment's last): the cross-covariance of the smoothed errors of nodes i < j is
    /// Gᵢ Gᵢ₊₁ ⋯ Gⱼ₋₁ Pˢⱼ (Särkkä 2013 §8.2), whose position block a displacement's σ needs.
    p_cols: nalgebra::SMatrix<f64, N, 3>,
    gain: Cov,
}

/// A smoothed segment.
#[derive(Debug, Clone)]
pub struct Segment {
    pub nodes: Vec<SmoothedNode>,
    /// GNSS-aided throughout.
    pub aided: bool,
}

/// What the backward pass needs of one node (the linear-Gaussian core, independent of the INS).
#[derive(Debug, Clone, Copy)]
pub struct Link<'a> {
    /// P⁺ here; and from the previous node: Φ, P⁻ here and the correction Δ applied here.
    pub p_post: &'a Cov,
    pub phi: &'a Cov,
    pub p_prior: &'a Cov,
    pub dx: &'a Err16,
}

/// The RTS recursion of the module doc over a chain of nodes: the smoothed error about each
/// node's post-update estimate and its covariance. `Err(i)`: P⁻ of node i is not positive
/// definite (nodes i.. are smoothed alone, 0..i need a new chain).
pub fn rts(links: &[Link<'_>]) -> Result<Vec<(Err16, Cov)>, usize> {
    rts_with_gains(links).map(|v| v.into_iter().map(|(x, p, _)| (x, p)).collect())
}

/// [`rts`] with each node's gain Gᵢ to the next (zero at the last).
fn rts_with_gains(links: &[Link<'_>]) -> Result<Vec<(Err16, Cov, Cov)>, usize> {
    let n = links.len();
    let mut out = vec![(Err16::zeros(), Cov::zeros(), Cov::zeros()); n];
    if n == 0 {
        return Ok(out);
    }
    out[n - 1] = (Err16::zeros(), *links[n - 1].p_post, Cov::zeros());
    for i in (0..n - 1).rev() {
        let (a, b) = (&links[i], &links[i + 1]);
        // G = P⁺ Φᵀ (P⁻)⁻¹, i.e. Gᵀ = (P⁻)⁻¹ Φ P⁺ with P⁻ symmetric.
        let chol = b.p_prior.cholesky().ok_or(i + 1)?;
        let g = chol.solve(&(b.phi * a.p_post)).transpose();
        let (xs1, ps1, _) = out[i + 1];
        let xs = g * (b.dx + xs1);
        let ps = a.p_post + g * (ps1 - b.p_prior) * g.transpose();
        out[i] = (xs, (ps + ps.transpose()) * 0.5, g);
    }
    Ok(out)
}

/// The backward pass over one recorded segment, split where a P⁻ is unusable.
fn backward(seg: &OpenSegment, splits: &mut Vec<Split>) -> Vec<Segment> {
    let sig = |p: &Cov| Err16::from_fn(|i, _| p[(i, i)].max(0.0).sqrt());
    let mut out = Vec::new();
    let mut end = seg.nodes.len();
    while end > 0 {
        let nodes = &seg.nodes[..end];
        let links: Vec<Link> = nodes
            .iter()
            .map(|n| Link {
                p_post: &n.p_post,
                phi: &n.phi,
                p_prior: &n.p_prior,
                dx: &n.dx,
            })
            .collect();
        // On a refusal at node i, nodes i..end stand alone (re-run from i: its own chain).
        let (from, sm) = match rts_with_gains(&links) {
            Ok(sm) => (0, sm),
            Err(i) => {
                splits.push(Split {
                    t: nodes[i].t,
                    reason: "predicted covariance not positive definite".into(),
                });
                let sm = rts_with_gains(&links[i..]).unwrap_or_else(|_| {
                    links[i..]
                        .iter()
                        .map(|l| (Err16::zeros(), *l.p_post, Cov::zeros()))
                        .collect()
                });
                (i, sm)
            }
        };
        let smoothed = nodes[from..]
            .iter()
            .zip(&sm)
            .map(|(node, (xs, ps, g))| {
                let mut st = perturbed(&node.state, xs);
                st.t = node.t;
                SmoothedNode {
                    t: node.t,
                    state: st,
                    filtered: node.state,
                    sigma: sig(ps),
                    sigma_filtered: sig(&node.p_post),
                    p_cols: ps.fixed_columns::<3>(IP).into_owned(),
                    gain: *g,
                }
            })
            .collect();
        out.push(Segment {
            nodes: smoothed,
            aided: seg.aided,
        });
        end = from;
    }
    out.reverse();
    out
}

/// Why a window got no smoothed label.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Refusal {
    /// An end of the window is not a node (outside the smoothed flight).
    NotCovered,
    /// The window spans a split (reset, gap, clock jump, mode change).
    AcrossSplit,
    /// The segment was not GNSS-aided throughout.
    NotAided,
}

impl Refusal {
    pub fn describe(self) -> &'static str {
        match self {
            Self::NotCovered => "outside the smoothed flight",
            Self::AcrossSplit => "across a break in the filter (reset, gap, clock jump, outage)",
            Self::NotAided => "in a stretch without GNSS",
        }
    }
}

/// The smoothed flight.
#[derive(Debug, Clone)]
pub struct Smoothed {
    pub segments: Vec<Segment>,
    pub splits: Vec<Split>,
    /// The forward pass's counters ([`smooth_flight`]; default when recorded by hand).
    pub nav: NavStats,
    pub filter: FilterStats,
    /// The flight's lever arm ([`Flight::lever_arm`]): displacements are the receiver point's.
    pub lever_arm: Vec3,
}

/// Node times match to within this, s (samples are ≥ 1 ms apart).
const T_TOL: f64 = 1e-6;

impl Smoothed {
    /// The segment and node index at time t.
    fn find(&self, t: f64) -> Option<(usize, usize)> {
        let si = self
            .segments
            .partition_point(|s| s.nodes.last().is_some_and(|n| n.t < t - T_TOL));
        let seg = self.segments.get(si)?;
        let i = seg.nodes.partition_point(|n| n.t < t - T_TOL);
        let n = seg.nodes.get(i)?;
        ((n.t - t).abs() <= T_TOL).then_some((si, i))
    }

    /// The smoothed node at t.
    pub fn at(&self, t: f64) -> Option<&SmoothedNode> {
        self.find(t).map(|(s, i)| &self.segments[s].nodes[i])
    }

    /// The NED displacement between t_a and t_b and the heading at t_a, both smoothed
    /// (`filtered`: the forward filter's instead, for comparison).
    pub fn displacement(&self, t_a: f64, t_b: f64, filtered: bool) -> Result<(Vec3, f64), Refusal> {
        let ((sa, ia), (sb, ib)) = match (self.find(t_a), self.find(t_b)) {
            (Some(a), Some(b)) => (a, b),
            _ => return Err(Refusal::NotCovered),
        };
        if sa != sb {
            return Err(Refusal::AcrossSplit);
        }
        let seg = &self.segments[sa];
        if !seg.aided {
            return Err(Refusal::NotAided);
        }
        let pick = |n: &SmoothedNode| if filtered { n.filtered } else { n.state };
        let (a, b) = (pick(&seg.nodes[ia]), pick(&seg.nodes[ib]));
        let yaw = crate::frames::Euler::from_quat(&a.q).yaw;
        let r = &self.lever_arm;
        let lever = b.q * r - a.q * r;
        Ok((earth::local_delta_ned(&b.pos, &a.pos) + lever, yaw))
    }

    /// The smoothed covariance of the NED displacement error between t_a < t_b (nodes of one
    /// segment): Pₐ + P_b − Cₐ_b − Cₐ_bᵀ with Cₐ_b = [Gₐ ⋯ G_b₋₁ Pˢ_b] in position rows and
    /// columns (the chain of gains keeps all 16 states: position at a is correlated with b's
    /// through velocity, attitude and biases). The lever arm's part, (C_b − C_a) r, errs by
    /// |r|·δθ with the attitude: millimetres for decimetres and a fraction of a degree, left out.
    pub fn displacement_cov(&self, t_a: f64, t_b: f64) -> Result<nalgebra::Matrix3<f64>, Refusal> {
        let ((sa, ia), (sb, ib)) = match (self.find(t_a), self.find(t_b)) {
            (Some(a), Some(b)) => (a, b),
            _ => return Err(Refusal::NotCovered),
        };
        if sa != sb || ib < ia {
            return Err(Refusal::AcrossSplit);
        }
        let nodes = &self.segments[sa].nodes;
        // The position rows of Gₐ ⋯ G_b₋₁ (the identity's when a = b).
        let mut chain = nalgebra::SMatrix::<f64, 3, N>::zeros();
        chain
            .fixed_view_mut::<3, 3>(0, IP)
            .copy_from(&nalgebra::Matrix3::identity());
        for n in &nodes[ia..ib] {
            chain *= n.gain;
        }
        let c = chain * nodes[ib].p_cols;
        let pos = |n: &SmoothedNode| n.p_cols.fixed_rows::<3>(IP).into_owned();
        let (pa, pb) = (pos(&nodes[ia]), pos(&nodes[ib]));
        let v = pa + pb - c - c.transpose();
        Ok((v + v.transpose()) * 0.5)
    }
}

/// The vibration factor of the labelling filter (it multiplies the IMU's white-noise densities,
/// [`crate::nav::config::ImuSpec`]; the shipped 50 is the aided/outage filter's). It was 300
/// while the labeller took the receiver to be at the IMU: on a multirotor the receiver's point
/// swings against the IMU (C (ω × r), [`Flight::lever_arm`]), and only a large white noise let
/// the INS follow it. With the lever arm the IMU is good between the fixes: on the quadrotor's
/// training sessions (12.25, 12.49; lever arm 0.25 m up, draw 0, stride 120,
/// `examples/label_error_diag.rs`) the window displacement RMS and the smoother's NEES per axis
/// are 0.132 m / 0.46 at 100, 0.126 / 0.64 at 50, 0.123 / 0.83 at 30, 0.122 / 1.02 at 20 and
/// 0.120 / 1.45 at 10 (overconfident); 30 keeps the claim on the safe side.
pub const LABEL_VIBRATION_FACTOR: f64 = 30.0;

/// The estimator configuration the labels are smoothed with: `base` with
/// [`LABEL_VIBRATION_FACTOR`] (a user's `--config` is the base) and no GNSS antenna lever arm:
/// the labeller moves the fixes to the IMU itself, with the flight's own ([`at_imu`],
/// [`Flight::lever_arm`]); a `gnss.lever_arm_m` as well would take the swing out twice.
pub fn label_estimator(base: &EstimatorConfig) -> EstimatorConfig {
    let mut e = *base;
    e.imu.vibration_factor = LABEL_VIBRATION_FACTOR;
    e.gnss.lever_arm_m = [0.0; 3];
    e
}

/// Whether sample `k` of a stream is the first or last sample of a window of this stride.
pub fn is_window_end(k: usize, stride: usize) -> bool {
    let stride = stride.max(1);
    k.is_multiple_of(stride) || (k + 1 >= WINDOW && (k + 1 - WINDOW).is_multiple_of(stride))
}

impl Smoothed {
    /// A window labeller for [`crate::dataset::windows::label_windows`] (the caller's, above this
    /// layer): the smoothed displacement, refusals counted in `refused`.
    pub fn labeller<'a>(
        &'a self,
        refused: &'a mut std::collections::BTreeMap<Refusal, u64>,
    ) -> impl FnMut(usize, f64, f64) -> Option<(Vec3, f64)> + 'a {
        move |_, t_a, t_b| match self.displacement(t_a, t_b, false) {
            Ok(x) => Some(x),
            Err(r) => {
                *refused.entry(r).or_default() += 1;
                None
            }
        }
    }
}

/// A flight to smooth: IMU samples and the measurements, each in time order on the IMU's clock.
#[derive(Debug, Clone, Copy)]
pub struct Flight<'a> {
    pub samples: &'a [ImuSample],
    pub fixes: &'a [GnssFix],
    pub baro: &'a [BaroSample],
    /// From the IMU to the point the receiver measures, body FRD, m ([`smooth_flight`]).
    pub lever_arm: Vec3,
}

/// IMU intervals longer than this are a gap: the navigator coasts across it and the chain splits.
pub const MAX_IMU_GAP_S: f64 = 0.05;

/// A fix moved from the receiver's point to the IMU's, `lever` (body FRD) away: p − C r and
/// v − C (ω × r) (the lever arm of Groves 2013 ch. 14's loosely coupled measurement model,
/// applied to the measurement), with the filter's current attitude and the latest sample's bias-corrected rate. The attitude's error
/// enters as |r|·δθ: millimetres for a lever of decimetres, left out of the fix's accuracy.
fn at_imu(fix: &GnssFix, nav: &Navigator, s: &ImuSample, lever: &Vec3) -> GnssFix {
    let Some(ekf) = nav.ekf().filter(|_| lever.norm() > 0.0) else {
        return *fix;
    };
    let st = ekf.state();
    let mut out = *fix;
    out.p_n -= antenna_offset(st, lever).0;
    if let Some(v) = &mut out.vel {
        v.v_n -= antenna_swing(st, &s.w_b, lever).0;
    }
    out
}

/// Run the navigator (initialised, network off) over the flight and smooth it. `keep(i)`: sample
/// `i` must be a node (window ends). Splits at every event of the module doc.
pub fn smooth_flight(
    mut nav: Navigator,
    flight: Flight<'_>,
    mut keep: impl FnMut(usize) -> bool,
) -> Smoothed {
    nav.record_priors();
    let mut rec = Recorder::default();
    let (mut nf, mut nb) = (0, 0);
    let mut prev_t: Option<f64> = None;
    // The first barometer sample sets a bias state that nothing was correlated with: not a
    // break; a later re-anchoring is.
    let counters = |nav: &Navigator| {
        let e = nav.ekf().map(|e| e.stats().position_resets).unwrap_or(0);
        let has_bias = nav.ekf().is_some_and(|e| e.baro_bias().is_some());
        (e, nav.stats().baro_bias_sets, nav.mode(), has_bias)
    };
    for (i, s) in flight.samples.iter().enumerate() {
        let before = counters(&nav);
        let mut why: Option<String> = None;
        if let Some(p) = prev_t {
            if s.t - p > MAX_IMU_GAP_S {
                nav.bridge_gap(s.t);
                why = Some(format!("IMU gap of {:.3} s", s.t - p));
            }
        }
        prev_t = Some(s.t);
        nav.on_imu(s);
        while nf < flight.fixes.len() && flight.fixes[nf].t <= s.t + 1e-9 {
            nav.on_gnss(&at_imu(&flight.fixes[nf], &nav, s, &flight.lever_arm));
            nf += 1;
        }
        while nb < flight.baro.len() && flight.baro[nb].t <= s.t + 1e-9 {
            nav.on_baro(&flight.baro[nb]);
            nb += 1;
        }
        let after = counters(&nav);
        if why.is_none() {
            why = if after.0 != before.0 {
                Some("position re-anchored on GNSS".into())
            } else if after.1 != before.1 && before.3 {
                Some("barometer bias (re)set".into())
            } else if after.2 != before.2 {
                Some(format!("navigator: {}", after.2.describe()))
            } else {
                None
            };
        }
        let Some(ekf) = nav.ekf() else { continue };
        rec.step(ekf, keep(i), why.as_deref(), nav.mode() == Mode::GnssAided);
    }
    let mut out = rec.smooth();
    out.lever_arm = flight.lever_arm;
    out.nav = *nav.stats();
    out.filter = nav.ekf().map(|e| *e.stats()).unwrap_or_default();
    out
}

#[cfg(test)]
mod tests;
