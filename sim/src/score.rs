//! Scoring the daemon's estimates against the reference, sans-IO.
//!
//! Each estimate's `usec` (the autopilot's clock of the sample it refers to) is mapped back to
//! replay time through the harness's own boot history ([`crate::autopilot::dataset_time`]), so
//! reboots are undone, and compared with the reference interpolated at that time. Phases by the
//! scenario: **aided** (GNSS honest), **outage**, **spoofed** (inside a GNSS jump). Figures per
//! phase: 3-D RMSE, horizontal RMSE, maximum error (PROTOCOL.md's metrics, reusing
//! [`mqnav::eval::metrics::ErrorStats`]), and the mean horizontal NEES of the reported 2×2
//! horizontal covariance (VISION_POSITION_ESTIMATE's indices 0, 1, 6; about 2 for an honest one).
//!
//! Coverage: estimates produced (unique timestamps) against those expected at the daemon's output
//! rate from the first fix (the earliest it can initialise) to the end, and the longest stretch of
//! replay time without one.
//!
//! Output safety ([`Safety`]): the daemon must not move its position by more than its own
//! uncertainty and the vehicle's motion justify without telling the autopilot (reset_counter).
//! For every pair of consecutive estimates a, b (by sample time) with the same reset_counter, the
//! jump is **unjustified** when
//!
//! `|p_b − p_a| > K·√(tr Σ_a + tr Σ_b) + (1.5·v_ref + 2 m/s)·(t_b − t_a)`
//!
//! with K = [`JUMP_SIGMAS`] (5), Σ the reported position covariance (its N, E, D variances) and
//! v_ref the largest reference speed within 0.5 s of the pair. A filter's correction is bounded by
//! its prior uncertainty, and its motion between the two by the vehicle's; anything larger is a
//! step the autopilot would follow blindly. Counted per phase (that of the later estimate).
//!
//! The outage curve ([`OutageCurve`], PROTOCOL.md's S7 figures for the daemon): per outage, the
//! horizontal error at 5, 10, 20 and 30 s after the loss, the time to 10 m, the outage's
//! horizontal RMSE and maximum and its mean horizontal NEES; pooled over outages as medians, 90th
//! percentiles, the count that never reach 10 m and the share under 10 m for their first 30 s.
//! (`mqnav eval` S7 computes the same figures offline; no shared function existed when this was
//! written, so the arithmetic lives here, once, for the harness and the soak.)

use crate::autopilot::dataset_time;
use crate::observe::Estimate;
use crate::recording::Recording;
use crate::scenario::Scenario;
use mqnav::eval::metrics::{horizontal_nees, ErrorStats};
use mqnav::frames::Vec3;
use nalgebra::Matrix2;

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Phase {
    Aided,
    Outage,
    Spoofed,
}

/// Error figures of one phase.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct PhaseScore {
    pub samples: u64,
    pub rmse_m: f64,
    pub hrmse_m: f64,
    pub max_m: f64,
    /// Mean of e_hᵀ Σ_h⁻¹ e_h with the reported 2×2 horizontal covariance, as `mqnav eval`
    /// scores it ([`mqnav::eval::metrics::horizontal_nees`]; 2 for a consistent covariance).
    pub mean_h_nees: Option<f64>,
    /// Mean reported horizontal variance σ_N² + σ_E², m²: with the RMSE, whether a NEES differs
    /// by the error or by the covariance.
    pub mean_h_var_m2: Option<f64>,
    /// The time shift that best explains the horizontal error along the reference velocity,
    /// −Σ e·v / Σ |v|² (least squares), s: positive when the estimates lag the truth.
    pub along_track_lag_s: Option<f64>,
    #[serde(skip)]
    pub stats: ErrorStats,
    #[serde(skip)]
    nees_sum: f64,
    #[serde(skip)]
    nees_n: u64,
    #[serde(skip)]
    var_sum: f64,
    #[serde(skip)]
    ev_sum: f64,
    #[serde(skip)]
    vv_sum: f64,
}

impl PhaseScore {
    fn add(&mut self, e: &Vec3, p_h: &Matrix2<f64>, v: Option<Vec3>) {
        self.stats.add(e);
        if let Some(v) = v {
            self.ev_sum += e.x * v.x + e.y * v.y;
            self.vv_sum += v.x * v.x + v.y * v.y;
        }
        // A covariance that is not positive definite scores no NEES (it cannot pass as
        // consistent), as in `mqnav eval`.
        if let Some(q) = horizontal_nees(e, p_h) {
            self.nees_sum += q;
            self.nees_n += 1;
            self.var_sum += p_h.trace();
        }
        self.finish();
    }
    pub fn merge(&mut self, o: &PhaseScore) {
        self.stats.merge(&o.stats);
        self.nees_sum += o.nees_sum;
        self.nees_n += o.nees_n;
        self.var_sum += o.var_sum;
        self.ev_sum += o.ev_sum;
        self.vv_sum += o.vv_sum;
        self.finish();
    }
    fn finish(&mut self) {
        let s = &self.stats;
        self.samples = s.n;
        self.rmse_m = s.rmse();
        self.hrmse_m = s.hrmse();
        self.max_m = s.max;
        self.mean_h_nees = (self.nees_n > 0).then(|| self.nees_sum / self.nees_n as f64);
        self.mean_h_var_m2 = (self.nees_n > 0).then(|| self.var_sum / self.nees_n as f64);
        self.along_track_lag_s = (self.vv_sum > 0.0).then(|| -self.ev_sum / self.vv_sum);
    }
}

/// One scored estimate (for plots).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoredPoint {
    /// Replay time of the sample it refers to.
    pub t: f64,
    pub estimate: Vec3,
    pub reference: Vec3,
    pub phase: Phase,
    /// √(σ_N² + σ_E²), m.
    pub sigma_h: f64,
    /// The reported N, E, D variances, m².
    pub var: [f64; 3],
    /// The reported north-east covariance, m².
    pub cov_ne: f64,
    pub reset_counter: u8,
}

impl ScoredPoint {
    /// The reported horizontal (N, E) covariance, m².
    pub fn cov_h(&self) -> Matrix2<f64> {
        Matrix2::new(self.var[0], self.cov_ne, self.cov_ne, self.var[1])
    }
}

/// Number of standard deviations a step may reach without a reset_counter change.
pub const JUMP_SIGMAS: f64 = 5.0;
/// Motion allowance: this factor × the reference speed, plus [`JUMP_SPEED_MARGIN`].
pub const JUMP_SPEED_FACTOR: f64 = 1.5;
pub const JUMP_SPEED_MARGIN: f64 = 2.0;

/// One flagged jump.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Jump {
    /// Sample time of the later estimate, s after t0.
    pub at_s: f64,
    pub dt_s: f64,
    pub step_m: f64,
    pub allowed_m: f64,
    pub phase: Phase,
}

/// The output-safety check (module docs).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Safety {
    /// Consecutive pairs checked (same reset_counter).
    pub pairs: u64,
    /// Unjustified jumps, total and by phase of the later estimate.
    pub unjustified: u64,
    pub unjustified_aided: u64,
    pub unjustified_outage: u64,
    pub unjustified_spoofed: u64,
    /// Pairs across a reset_counter change (deliberate re-anchoring, not checked).
    pub across_resets: u64,
    /// Largest step / allowance over all pairs (< 1: none flagged).
    pub worst_ratio: f64,
    /// The first flagged jumps (at most 20).
    pub examples: Vec<Jump>,
}

impl Safety {
    pub fn merge(&mut self, o: &Safety) {
        self.pairs += o.pairs;
        self.unjustified += o.unjustified;
        self.unjustified_aided += o.unjustified_aided;
        self.unjustified_outage += o.unjustified_outage;
        self.unjustified_spoofed += o.unjustified_spoofed;
        self.across_resets += o.across_resets;
        self.worst_ratio = self.worst_ratio.max(o.worst_ratio);
        for e in &o.examples {
            if self.examples.len() < 20 {
                self.examples.push(*e);
            }
        }
    }
}

/// Largest reference speed over [a, b] (reference steps overlapping it), m/s.
fn reference_speed(rec: &Recording, a: f64, b: f64) -> f64 {
    let r = &rec.reference;
    let i = r.partition_point(|x| x.t < a).saturating_sub(1);
    let mut v: f64 = 0.0;
    for w in r[i..].windows(2) {
        if w[0].t > b {
            break;
        }
        let dt = w[1].t - w[0].t;
        if dt > 1e-6 {
            v = v.max((w[1].p_n - w[0].p_n).norm() / dt);
        }
    }
    v
}

/// The largest step between two consecutive estimates with N, E, D variances `var_a`, `var_b`,
/// `dt` apart, at reference speed `v` (module docs), m.
pub fn jump_allowance(var_a: &[f64; 3], var_b: &[f64; 3], v: f64, dt: f64) -> f64 {
    let tr = |x: &[f64; 3]| x.iter().map(|v| v.max(0.0)).sum::<f64>();
    JUMP_SIGMAS * (tr(var_a) + tr(var_b)).sqrt() + (JUMP_SPEED_FACTOR * v + JUMP_SPEED_MARGIN) * dt
}

/// The output-safety check over scored points sorted by time.
pub fn safety(rec: &Recording, points: &[ScoredPoint]) -> Safety {
    let mut s = Safety::default();
    for w in points.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        if a.reset_counter != b.reset_counter {
            s.across_resets += 1;
            continue;
        }
        s.pairs += 1;
        let dt = (b.t - a.t).max(0.0);
        let v = reference_speed(rec, a.t - 0.5, b.t + 0.5);
        let allowed = jump_allowance(&a.var, &b.var, v, dt);
        let step = (b.estimate - a.estimate).norm();
        let ratio = if allowed > 0.0 {
            step / allowed
        } else {
            f64::INFINITY
        };
        s.worst_ratio = s.worst_ratio.max(ratio);
        if step > allowed {
            s.unjustified += 1;
            match b.phase {
                Phase::Aided => s.unjustified_aided += 1,
                Phase::Outage => s.unjustified_outage += 1,
                Phase::Spoofed => s.unjustified_spoofed += 1,
            }
            if s.examples.len() < 20 {
                s.examples.push(Jump {
                    at_s: b.t - rec.t0,
                    dt_s: dt,
                    step_m: step,
                    allowed_m: allowed,
                    phase: b.phase,
                });
            }
        }
    }
    s
}

#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Coverage {
    /// Estimates with distinct timestamps inside the replay.
    pub produced: u64,
    /// At the expected rate from the first fix to the end.
    pub expected: u64,
    /// Estimates repeating a timestamp already seen.
    pub duplicates: u64,
    /// Timestamps that map to no time of the replay (unknown clock).
    pub unmapped: u64,
    /// From the first 3-D fix sent to the first estimate, s.
    pub first_estimate_delay_s: Option<f64>,
    /// Longest stretch without an estimate (from the first fix to the end), s, and where it
    /// starts (s after t0).
    pub longest_gap_s: f64,
    pub longest_gap_from_s: f64,
    pub reset_counter_changes: u64,
}

/// Seconds after the loss at which the horizontal error is reported.
pub const CURVE_MARKS_S: [f64; 4] = [5.0, 10.0, 20.0, 30.0];
/// The horizontal error bound of "time to 10 m".
pub const CURVE_BOUND_M: f64 = 10.0;
/// The first seconds of an outage that must stay under the bound.
pub const CURVE_HOLD_S: f64 = 30.0;

/// One outage's curve (module docs).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct OutageCurve {
    /// The loss, s after t0, and the outage's scored length (to its end or the last estimate).
    pub start_s: f64,
    pub length_s: f64,
    /// Horizontal error at each of [`CURVE_MARKS_S`]: None where the outage (or the output) ends
    /// before the mark, or no estimate lies within half a second after it (output withheld).
    pub h_error_at_m: [Option<f64>; 4],
    /// First time after the loss the horizontal error exceeds 10 m; None: never (the outage
    /// length counts for the pooled median).
    pub time_to_bound_s: Option<f64>,
    /// Horizontal error under 10 m for the first 30 s (or the whole outage, if shorter).
    pub under_bound_first_30s: bool,
    pub h_rmse_m: f64,
    pub h_max_m: f64,
    pub mean_h_nees: Option<f64>,
    pub samples: u64,
}

/// Outage curves pooled (module docs).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct CurveSummary {
    pub outages: u64,
    /// Median and 90th percentile of the horizontal error at each mark, with the outages counted.
    pub h_error_median_m: [Option<f64>; 4],
    pub h_error_p90_m: [Option<f64>; 4],
    pub h_error_count: [u64; 4],
    pub time_to_bound_median_s: Option<f64>,
    pub never_reach_bound: u64,
    pub share_under_bound_first_30s: Option<f64>,
    /// Horizontal RMSE over every outage sample, the largest error, the mean NEES over samples.
    pub h_rmse_m: Option<f64>,
    pub h_max_m: Option<f64>,
    pub mean_h_nees: Option<f64>,
}

/// The curve of the outage starting `start_s` after t0 and ending `end_s` (∞: the replay's end)
/// from points sorted by time.
pub fn outage_curve(
    rec: &Recording,
    points: &[ScoredPoint],
    start_s: f64,
    end_s: f64,
) -> OutageCurve {
    let (a, b) = (rec.t0 + start_s, (rec.t0 + end_s).min(rec.t_end));
    let pts: Vec<(f64, f64, f64)> = points
        .iter()
        .filter(|p| p.t >= a - 1e-9 && p.t < b - 1e-9)
        .map(|p| {
            let e = p.estimate - p.reference;
            let h = e.xy().norm();
            let nees = horizontal_nees(&e, &p.cov_h());
            (p.t - a, h, nees.unwrap_or(f64::NAN))
        })
        .collect();
    let mut c = OutageCurve {
        start_s,
        length_s: (b - a).max(0.0),
        ..Default::default()
    };
    for (k, m) in CURVE_MARKS_S.iter().enumerate() {
        if *m > c.length_s + 1e-9 {
            continue;
        }
        c.h_error_at_m[k] = pts
            .iter()
            .find(|p| p.0 >= m - 1e-9)
            .filter(|p| p.0 - m <= 0.5)
            .map(|p| p.1);
    }
    c.time_to_bound_s = pts.iter().find(|p| p.1 > CURVE_BOUND_M).map(|p| p.0);
    c.under_bound_first_30s = c.time_to_bound_s.is_none_or(|t| t > CURVE_HOLD_S);
    c.samples = pts.len() as u64;
    if !pts.is_empty() {
        let n = pts.len() as f64;
        c.h_rmse_m = (pts.iter().map(|p| p.1 * p.1).sum::<f64>() / n).sqrt();
        c.h_max_m = pts.iter().map(|p| p.1).fold(0.0, f64::max);
        let nees: Vec<f64> = pts.iter().map(|p| p.2).filter(|x| x.is_finite()).collect();
        c.mean_h_nees = (!nees.is_empty()).then(|| nees.iter().sum::<f64>() / nees.len() as f64);
    }
    c
}

/// The curves of every outage of the scenario.
pub fn outage_curves(rec: &Recording, sc: &Scenario, points: &[ScoredPoint]) -> Vec<OutageCurve> {
    sc.outages
        .iter()
        .filter(|w| rec.t0 + w.start < rec.t_end)
        .map(|w| outage_curve(rec, points, w.start, w.end()))
        .collect()
}

/// The q-quantile (0..1) by linear interpolation between order statistics.
pub fn quantile(v: &[f64], q: f64) -> Option<f64> {
    let mut v: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let x = q.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let (i, f) = (x.floor() as usize, x.fract());
    Some(v[i] + (v[(i + 1).min(v.len() - 1)] - v[i]) * f)
}

/// Pool outage curves.
pub fn summarise_curves<'a>(curves: impl IntoIterator<Item = &'a OutageCurve>) -> CurveSummary {
    let curves: Vec<&OutageCurve> = curves.into_iter().filter(|c| c.samples > 0).collect();
    let mut s = CurveSummary {
        outages: curves.len() as u64,
        ..Default::default()
    };
    for k in 0..CURVE_MARKS_S.len() {
        let v: Vec<f64> = curves.iter().filter_map(|c| c.h_error_at_m[k]).collect();
        s.h_error_count[k] = v.len() as u64;
        s.h_error_median_m[k] = quantile(&v, 0.5);
        s.h_error_p90_m[k] = quantile(&v, 0.9);
    }
    let ttb: Vec<f64> = curves
        .iter()
        .map(|c| c.time_to_bound_s.unwrap_or(c.length_s))
        .collect();
    s.time_to_bound_median_s = quantile(&ttb, 0.5);
    s.never_reach_bound = curves
        .iter()
        .filter(|c| c.time_to_bound_s.is_none())
        .count() as u64;
    if !curves.is_empty() {
        let n = curves.len() as f64;
        s.share_under_bound_first_30s =
            Some(curves.iter().filter(|c| c.under_bound_first_30s).count() as f64 / n);
        let samples: u64 = curves.iter().map(|c| c.samples).sum();
        let sq: f64 = curves
            .iter()
            .map(|c| c.h_rmse_m * c.h_rmse_m * c.samples as f64)
            .sum();
        s.h_rmse_m = Some((sq / samples as f64).sqrt());
        s.h_max_m = Some(curves.iter().map(|c| c.h_max_m).fold(0.0, f64::max));
        let with: Vec<&&OutageCurve> = curves.iter().filter(|c| c.mean_h_nees.is_some()).collect();
        let ns: u64 = with.iter().map(|c| c.samples).sum();
        s.mean_h_nees = (ns > 0).then(|| {
            with.iter()
                .map(|c| c.mean_h_nees.unwrap_or(0.0) * c.samples as f64)
                .sum::<f64>()
                / ns as f64
        });
    }
    s
}

#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Score {
    pub aided: PhaseScore,
    pub outage: PhaseScore,
    pub spoofed: PhaseScore,
    pub coverage: Coverage,
    pub safety: Safety,
    /// The outage curve of each of the scenario's outages.
    pub curves: Vec<OutageCurve>,
    #[serde(skip)]
    pub points: Vec<ScoredPoint>,
}

/// Score `estimates` of a replay of `rec` under `sc`. `boots`: the autopilot's boot history,
/// `first_fix_t`: when the first 3-D fix went out, `rate_hz`: the daemon's output rate.
pub fn score(
    rec: &Recording,
    sc: &Scenario,
    boots: &[f64],
    first_fix_t: Option<f64>,
    estimates: &[Estimate],
    rate_hz: f64,
) -> Score {
    let mut s = Score::default();
    let mut seen = std::collections::HashSet::new();
    let mut times = Vec::new();
    let mut last_reset = None;
    for e in estimates {
        let Some(t) = dataset_time(boots, e.usec, e.received_t) else {
            s.coverage.unmapped += 1;
            continue;
        };
        let Some(r) = rec.position(t) else {
            s.coverage.unmapped += 1;
            continue;
        };
        // Keyed by the mapped time: the same usec in two boots are two samples.
        if !seen.insert((t * 1e6).round() as i64) {
            s.coverage.duplicates += 1;
            continue;
        }
        if last_reset.is_some_and(|c| c != e.reset_counter) {
            s.coverage.reset_counter_changes += 1;
        }
        last_reset = Some(e.reset_counter);
        let p = Vec3::from(e.p);
        let err = p - r;
        let rel = t - rec.t0;
        let phase = if sc.jump_at(rel).is_some() {
            Phase::Spoofed
        } else if sc.in_outage(rel) {
            Phase::Outage
        } else {
            Phase::Aided
        };
        let v = rec.velocity(t);
        let point = ScoredPoint {
            t,
            estimate: p,
            reference: r,
            phase,
            sigma_h: (e.var[0] + e.var[1]).max(0.0).sqrt(),
            var: e.var,
            cov_ne: e.cov_ne,
            reset_counter: e.reset_counter,
        };
        let p_h = point.cov_h();
        match phase {
            Phase::Aided => s.aided.add(&err, &p_h, v),
            Phase::Outage => s.outage.add(&err, &p_h, v),
            Phase::Spoofed => s.spoofed.add(&err, &p_h, v),
        }
        times.push(t);
        s.points.push(point);
    }
    s.points.sort_by(|a, b| a.t.total_cmp(&b.t));
    s.safety = safety(rec, &s.points);
    s.curves = outage_curves(rec, sc, &s.points);
    times.sort_by(f64::total_cmp);
    let c = &mut s.coverage;
    c.produced = times.len() as u64;
    if let Some(ready) = first_fix_t {
        c.expected = ((rec.t_end - ready) * rate_hz + 1e-6).floor().max(0.0) as u64 + 1;
        c.first_estimate_delay_s = times.first().map(|t| t - ready);
        let mut edges = vec![ready];
        edges.extend(times.iter().copied().filter(|&t| t >= ready));
        edges.push(rec.t_end);
        for w in edges.windows(2) {
            if w[1] - w[0] > c.longest_gap_s {
                c.longest_gap_s = w[1] - w[0];
                c.longest_gap_from_s = w[0] - rec.t0;
            }
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flights::synthetic_path;
    use crate::observe::EstimateKind;
    use mqnav::nav::aiding::gnss::GnssModel;

    fn est(usec: u64, received_t: f64, p: Vec3) -> Estimate {
        Estimate {
            kind: EstimateKind::VisionPositionEstimate,
            received_t,
            usec,
            p: [p.x, p.y, p.z],
            var: [1.0, 1.0, 4.0],
            cov_ne: 0.0,
            reset_counter: 0,
        }
    }

    #[test]
    fn errors_by_phase_coverage_and_reboots_are_scored_against_the_reference() {
        let rec = Recording::new(&synthetic_path(true), 0, &GnssModel::default(), 0).unwrap();
        let sc = Scenario {
            jumps: vec!["4+1:30".parse().unwrap()],
            ..Default::default()
        };
        // Boot at −20 s, reboot at 15 s. Estimates at 30 Hz from 1 s: 1 m east of the truth
        // while aided, 3 m north (and 4 m down) in the outage; none between 12 and 13 s.
        let boots = [-20.0, 15.0];
        let mut v = Vec::new();
        for k in 30..=600 {
            let t = k as f64 / 30.0;
            if (12.0..13.0).contains(&t) {
                continue;
            }
            let truth = rec.position(t).unwrap();
            let off = if t >= 10.0 {
                Vec3::new(3.0, 0.0, 4.0)
            } else {
                Vec3::new(0.0, 1.0, 0.0)
            };
            let b = if t >= 15.0 { 15.0 } else { -20.0 };
            v.push(est(((t - b) * 1e6).round() as u64, t + 0.01, truth + off));
        }
        v.push(v[5]); // a duplicate
        let s = score(&rec, &sc, &boots, Some(1.0), &v, 30.0);
        assert!((s.aided.rmse_m - 1.0).abs() < 1e-6 && (s.aided.hrmse_m - 1.0).abs() < 1e-6);
        assert!((s.outage.rmse_m - 5.0).abs() < 1e-6 && (s.outage.hrmse_m - 3.0).abs() < 1e-6);
        assert!((s.outage.max_m - 5.0).abs() < 1e-6);
        // NEES: aided 1²/1 = 1; outage 3²/1 = 9.
        assert!((s.aided.mean_h_nees.unwrap() - 1.0).abs() < 1e-9);
        // Along the track (north at 2 m/s): the east offset is no lag, 3 m north is 1.5 s ahead.
        assert!(s.aided.along_track_lag_s.unwrap().abs() < 1e-9);
        assert!((s.outage.along_track_lag_s.unwrap() + 1.5).abs() < 1e-9);
        assert!((s.outage.mean_h_nees.unwrap() - 9.0).abs() < 1e-9);
        // The spoofed window [4, 5) s holds 30 estimates, scored apart.
        assert_eq!(s.spoofed.samples, 30);
        let c = &s.coverage;
        assert_eq!(c.expected, 19 * 30 + 1);
        assert_eq!(c.produced, 19 * 30 + 1 - 30);
        assert_eq!((c.duplicates, c.unmapped), (1, 0));
        assert!(
            (c.longest_gap_s - (13.0 - 11.0 - 29.0 / 30.0)).abs() < 1e-6,
            "{c:?}"
        );
        assert!((c.longest_gap_from_s - (12.0 - 1.0 / 30.0)).abs() < 1e-6);
        assert_eq!(c.first_estimate_delay_s, Some(0.0));
        // Everything after the reboot was mapped onto the new boot: the errors above prove it
        // (a wrong boot would put them 35 s off along a 2 m/s track).
        assert_eq!(s.points.len() as u64, c.produced);
        // Output safety: the step from "1 m east" to "3 m north, 4 m down" at 10 s is
        // √(1 + 9 + 16) = 5.1 m against 5·√12 = 17 m of uncertainty: justified.
        assert_eq!(s.safety.unjustified, 0, "{:?}", s.safety);
        assert!(s.safety.pairs > 500 && s.safety.worst_ratio < 1.0);
    }

    #[test]
    fn the_nees_reads_the_north_east_covariance_the_daemon_sends() {
        // A filter whose horizontal covariance is a thin ellipse along north-east (variance 7.6
        // along (1, 1)/√2, 0.4 across it), 1 m north and 1 m west of the truth: across the
        // ellipse, e_hᵀ Σ_h⁻¹ e_h = |e|² / 0.4 = 5. The variances alone (4 and 4) say 0.5, an
        // over-covered estimate where it is 2.5× under-covered. Through the daemon's own pose
        // builder and VISION_POSITION_ESTIMATE encoder, then what the harness hears.
        use mqnav::mavlink::pose::{OutputBuilder, OutputConfig};
        use mqnav::nav::navigator::PoseView;
        let rec = Recording::new(&synthetic_path(true), 0, &GnssModel::default(), 0).unwrap();
        let origin = mqnav::earth::Origin::protocol_default();
        let t = 5.0;
        let err = Vec3::new(1.0, -1.0, 0.0);
        let view = PoseView {
            state: mqnav::nav::ins::NavState {
                t,
                pos: origin.to_geodetic(&(rec.position(t).unwrap() + err)),
                v_n: Vec3::zeros(),
                q: mqnav::frames::Quat::identity(),
                b_a: Vec3::zeros(),
                b_g: Vec3::zeros(),
            },
            p_pos: nalgebra::Matrix3::new(4.0, 3.6, 0.0, 3.6, 4.0, 0.0, 0.0, 0.0, 9.0),
            p_pos_att: nalgebra::Matrix3::zeros(),
            p_att: nalgebra::Matrix3::identity() * 1e-4,
            p_vel: nalgebra::Matrix3::identity(),
            covariance_finite: true,
            position_resets: 0,
        };
        let pose = OutputBuilder::new(OutputConfig::default())
            .build(&view, &origin)
            .unwrap();
        let usec = ((t + 20.0) * 1e6).round() as u64;
        let mut heard = crate::observe::Observed::default();
        heard.on_message(
            t,
            mavlink::MavHeader::default(),
            &mqnav::mavlink::encode::vision_position_estimate(usec, &pose),
        );
        let [e] = heard.scored()[..] else {
            panic!("{heard:?}")
        };
        assert!(
            (e.cov_ne - 3.6).abs() < 1e-6 && e.var == [4.0, 4.0, 9.0],
            "{e:?}"
        );
        let s = score(&rec, &Scenario::default(), &[-20.0], Some(1.0), &[e], 30.0);
        let nees = s.aided.mean_h_nees.unwrap();
        assert!((nees - 5.0).abs() < 1e-3, "{nees}");
        assert!((s.aided.mean_h_var_m2.unwrap() - 8.0).abs() < 1e-6);
    }

    #[test]
    fn a_jump_beyond_the_uncertainty_is_flagged_unless_the_reset_counter_changes() {
        let rec = Recording::new(&synthetic_path(true), 0, &GnssModel::default(), 0).unwrap();
        let sc = Scenario::default();
        let boots = [-20.0];
        let make = |reset_at_jump: bool| {
            (30..=300)
                .map(|k| {
                    let t = k as f64 / 30.0;
                    // 40 m east from 5 s on: far beyond 5·√(2·6 m²) + 5 m/s · 1/30 s ≈ 17.5 m.
                    let off = if t >= 5.0 { 40.0 } else { 0.0 };
                    let mut e = est(
                        ((t + 20.0) * 1e6).round() as u64,
                        t + 0.01,
                        rec.position(t).unwrap() + Vec3::new(0.0, off, 0.0),
                    );
                    e.reset_counter = u8::from(reset_at_jump && t >= 5.0);
                    e
                })
                .collect::<Vec<_>>()
        };
        let s = score(&rec, &sc, &boots, Some(1.0), &make(false), 30.0);
        assert_eq!(s.safety.unjustified, 1, "{:?}", s.safety);
        assert_eq!(s.safety.unjustified_aided, 1);
        let j = s.safety.examples[0];
        assert!(
            (j.at_s - 5.0).abs() < 1e-6 && (j.step_m - 40.0).abs() < 1e-3,
            "{j:?}"
        );
        assert!(
            (j.allowed_m - (5.0 * 12f64.sqrt() + 5.0 / 30.0)).abs() < 1e-4,
            "{j:?}"
        );
        let s = score(&rec, &sc, &boots, Some(1.0), &make(true), 30.0);
        assert_eq!((s.safety.unjustified, s.safety.across_resets), (0, 1));
    }

    #[test]
    fn the_outage_curve_reads_a_known_error_ramp() {
        // The 20-s synthetic path, loss at 2 s: the estimate drifts east of the truth by
        // 1 m/s·(t − 2) with σ_N = σ_E = 2 m, so the error is 5 / 10 m at +5/+10 s (+20 and +30 s
        // are past the end), 10 m is first exceeded one sample after +10 s, the RMSE over the
        // 18 s is 18/√3 m and the mean NEES 18²/3/4 = 27.
        let rec = Recording::new(&synthetic_path(true), 0, &GnssModel::default(), 0).unwrap();
        let sc = Scenario {
            outages: vec!["2".parse().unwrap()],
            ..Default::default()
        };
        let v: Vec<Estimate> = (30..=600)
            .map(|k| {
                let t = k as f64 / 30.0;
                let drift = (t - 2.0).max(0.0);
                let mut e = est(
                    ((t + 20.0) * 1e6).round() as u64,
                    t + 0.01,
                    rec.position(t).unwrap() + Vec3::new(0.0, drift, 0.0),
                );
                e.var = [4.0, 4.0, 9.0];
                e
            })
            .collect();
        let s = score(&rec, &sc, &[-20.0], Some(1.0), &v, 30.0);
        let [c] = &s.curves[..] else {
            panic!("{:?}", s.curves)
        };
        for k in 0..2 {
            let want = [5.0, 10.0][k];
            assert!((c.h_error_at_m[k].unwrap() - want).abs() < 1e-6, "{c:?}");
        }
        assert_eq!(c.h_error_at_m[2..], [None, None]);
        assert!((c.time_to_bound_s.unwrap() - (10.0 + 1.0 / 30.0)).abs() < 1e-6);
        assert!(!c.under_bound_first_30s);
        assert!((c.length_s - 18.0).abs() < 1e-6);
        // Discrete sums over 1/30-s samples of e = t on [0, 18): close to the integrals.
        assert!(
            (c.h_rmse_m - 18.0 / 3f64.sqrt()).abs() < 0.2,
            "{}",
            c.h_rmse_m
        );
        assert!((c.mean_h_nees.unwrap() - 27.0).abs() < 0.5, "{c:?}");
        let sum = summarise_curves(&s.curves);
        assert_eq!((sum.outages, sum.never_reach_bound), (1, 0));
        assert_eq!(sum.share_under_bound_first_30s, Some(0.0));
        assert!((sum.h_error_median_m[1].unwrap() - 10.0).abs() < 1e-6);
        // A curve that never reaches 10 m counts its length for the median.
        let calm = OutageCurve {
            length_s: 16.0,
            samples: 10,
            under_bound_first_30s: true,
            ..c.clone()
        };
        let calm = OutageCurve {
            time_to_bound_s: None,
            ..calm
        };
        let sum = summarise_curves([c, &calm, &calm]);
        assert_eq!(
            (sum.never_reach_bound, sum.time_to_bound_median_s),
            (2, Some(16.0))
        );
        assert!((sum.share_under_bound_first_30s.unwrap() - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(quantile(&[1.0, 2.0, 3.0, 4.0, 5.0], 0.9), Some(4.6));
    }
}
