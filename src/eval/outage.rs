//! The outage figures of PROTOCOL.md ("The product's outage (S7)"), for S6 and S7: the horizontal
//! error against time since GNSS was lost, per run, and its summary over paths × IMUs × draws.
//!
//! Percentiles interpolate linearly between order statistics (Hyndman & Fan 1996, type 7, as
//! numpy's default), so that another tool gives the same figures from the same errors.

use crate::nav::window_log::WindowFate;
use serde::Serialize;

/// Marks after the loss at which the horizontal error is reported, s.
pub const MARKS_S: [f64; 4] = [5.0, 10.0, 20.0, 30.0];
/// The error bound of "time to 10 m" and of the share of outages under it, m.
pub const BOUND_M: f64 = 10.0;
/// The share under the bound is over the first this many seconds of the outage (or all of it).
pub const SHARE_WINDOW_S: f64 = 30.0;
/// Width of the time bins of the curve (the reference's 10-Hz sample spacing), s.
pub const BIN_S: f64 = 0.1;

/// One run's horizontal error at the reference samples from the loss to the end of the path.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct OutageSeries {
    /// (time since the loss, horizontal error), s and m, in time order.
    pub errors: Vec<(f32, f32)>,
    /// The horizontal NEES at each of `errors` (NaN where the method has no covariance).
    pub nees: Vec<f32>,
    /// Length of the outage (the loss to the last sample scored), s.
    pub length_s: f64,
    /// Horizontal distance travelled by the reference over the outage, m.
    pub distance_m: f64,
    /// The network windows the outage wanted: their fate and the horizontal error of the
    /// network's displacement against the reference's label, m (None where unscored).
    pub windows: Vec<(WindowFate, Option<f64>)>,
    /// The learnt gate when the outage began (dead reckoning after the loss): the R inflation
    /// λ, the learning windows measured, and the learnt error in prior σ (None without error
    /// states).
    pub agreement: Option<(f64, usize, Option<f64>)>,
}

impl OutageSeries {
    pub fn push(&mut self, dt: f64, e_h: f64, nees: Option<f64>) {
        self.errors.push((dt as f32, e_h as f32));
        self.nees.push(nees.map_or(f32::NAN, |q| q as f32));
        self.length_s = self.length_s.max(dt);
    }

    /// The error at the first sample at or after `mark` s; None if the outage ends before it.
    pub fn at(&self, mark: f64) -> Option<f64> {
        if self.length_s < mark - 1e-3 {
            return None;
        }
        let i = self
            .errors
            .partition_point(|(t, _)| f64::from(*t) < mark - 1e-3);
        self.errors.get(i).map(|(_, e)| f64::from(*e))
    }

    /// The first time the error exceeds [`BOUND_M`]; None if it never does.
    pub fn time_to_bound(&self) -> Option<f64> {
        self.errors
            .iter()
            .find(|(_, e)| f64::from(*e) > BOUND_M)
            .map(|(t, _)| f64::from(*t))
    }

    /// Whether the error stays at or under [`BOUND_M`] for the first [`SHARE_WINDOW_S`] (or the
    /// whole outage).
    pub fn stays_under_bound(&self) -> bool {
        self.errors
            .iter()
            .take_while(|(t, _)| f64::from(*t) <= SHARE_WINDOW_S + 1e-3)
            .all(|(_, e)| f64::from(*e) <= BOUND_M)
    }
}

/// Linear-interpolation percentile (type 7) of sorted values, `q` in [0, 1].
pub fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    let n = sorted.len();
    if n == 0 {
        return None;
    }
    let h = (n - 1) as f64 * q.clamp(0.0, 1.0);
    let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
    Some(sorted[lo] + (sorted[hi] - sorted[lo]) * (h - lo as f64))
}

fn sorted(mut v: Vec<f64>) -> Vec<f64> {
    v.sort_by(f64::total_cmp);
    v
}

/// The error at one mark over the runs that last that long.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MarkFigure {
    pub after_s: f64,
    pub median_m: Option<f64>,
    pub p90_m: Option<f64>,
    /// Runs whose outage lasts at least this long.
    pub runs: usize,
}

/// One point of the curve: percentiles of the error over the runs still going at `t_s`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CurvePoint {
    pub t_s: f64,
    pub p10_m: f64,
    pub median_m: f64,
    pub p90_m: f64,
    pub runs: usize,
}

/// The outage figures of one configuration over a set of runs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OutageFigures {
    pub runs: usize,
    pub marks: Vec<MarkFigure>,
    /// Median over runs of the first time the error exceeds 10 m, a run that never does counting
    /// as its outage length.
    pub time_to_10m_median_s: Option<f64>,
    /// Runs whose error never exceeds 10 m.
    pub never_reach_10m: usize,
    /// Share of runs under 10 m for their first 30 s (or whole outage), %.
    pub under_10m_30s_pct: f64,
    /// Horizontal RMSE over every outage sample of every run, and the largest, m.
    pub hrmse_m: f64,
    pub hmax_m: f64,
    /// Mean over runs of the horizontal distance travelled in the outage, and the RMSE as a
    /// percentage of it.
    pub mean_distance_m: f64,
    pub hrmse_pct_of_distance: f64,
    /// Mean horizontal NEES over the outage samples (2 if consistent); None without covariance.
    pub mean_nees: Option<f64>,
    /// The curve, every [`BIN_S`] while at least a quarter of the runs are still going.
    pub curve: Vec<CurvePoint>,
    /// Mean horizontal NEES by time since the loss ([`NEES_BINS_S`]): where the covariance
    /// stops covering the error (an error growing faster than σ shows as a rising NEES).
    pub nees_by_time: Vec<NeesBin>,
    /// Median over runs of each run's mean horizontal NEES (the mean is dominated by the worst
    /// runs; this says whether most runs are consistent).
    pub median_run_nees: Option<f64>,
    /// The network windows of the outages: how many the filter used, and the error of those
    /// used and of those left out, by reason (None without a network).
    pub network_windows: Option<WindowFigures>,
}

/// Windows of one kind and the RMS of their displacement error (per 1-s window).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct WindowShare {
    pub windows: usize,
    /// Of all the outage's network windows, %.
    pub share_pct: f64,
    /// RMS over the scored windows of the horizontal error of the network's displacement
    /// against the reference, m (None if none is scored).
    pub rms_error_m: Option<f64>,
    pub scored: usize,
}

/// The fates of the outage's network windows (issue 12 item 5: does each gate keep out the
/// windows that would hurt?).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WindowFigures {
    pub windows: usize,
    /// Fused (at full weight or down-weighted by the step rule).
    pub used: WindowShare,
    pub left_out: WindowShare,
    /// Per [`WindowFate`] (every one, in its order).
    pub by_fate: Vec<FateShare>,
    /// Over the runs with error states: the learnt inflation λ at the loss (median, largest),
    /// the runs whose λ was measured (at least one learning window), and the learnt error in
    /// prior σ (median, largest).
    pub inflation_median: Option<f64>,
    pub inflation_max: Option<f64>,
    pub runs_measured: usize,
    pub error_sigmas_median: Option<f64>,
    pub error_sigmas_max: Option<f64>,
}

/// The windows of one [`WindowFate`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FateShare {
    pub fate: WindowFate,
    #[serde(flatten)]
    pub share: WindowShare,
}

impl WindowFigures {
    pub fn of(runs: &[&OutageSeries]) -> Option<Self> {
        let all: Vec<(WindowFate, Option<f64>)> = runs
            .iter()
            .flat_map(|r| r.windows.iter().copied())
            .collect();
        if all.is_empty() {
            return None;
        }
        let share = |keep: &dyn Fn(WindowFate) -> bool| {
            let errors: Vec<f64> = all
                .iter()
                .filter(|(f, _)| keep(*f))
                .filter_map(|(_, e)| *e)
                .collect();
            let windows = all.iter().filter(|(f, _)| keep(*f)).count();
            WindowShare {
                windows,
                share_pct: 100.0 * windows as f64 / all.len() as f64,
                rms_error_m: (!errors.is_empty()).then(|| {
                    (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt()
                }),
                scored: errors.len(),
            }
        };
        let measured: Vec<_> = runs
            .iter()
            .filter_map(|r| r.agreement)
            .filter(|a| a.1 > 0)
            .collect();
        let lambda = sorted(measured.iter().map(|a| a.0).collect());
        let sig = sorted(measured.iter().filter_map(|a| a.2).collect());
        Some(Self {
            inflation_median: percentile(&lambda, 0.5),
            inflation_max: lambda.last().copied(),
            runs_measured: measured.len(),
            error_sigmas_median: percentile(&sig, 0.5),
            error_sigmas_max: sig.last().copied(),
            windows: all.len(),
            used: share(&|f| f.used()),
            left_out: share(&|f| !f.used()),
            by_fate: WindowFate::ALL
                .iter()
                .map(|&fate| FateShare {
                    fate,
                    share: share(&|f| f == fate),
                })
                .collect(),
        })
    }
}

/// Edges of the NEES-by-time bins, s since the loss (the last bin is open).
pub const NEES_BINS_S: [f64; 6] = [0.0, 5.0, 10.0, 20.0, 30.0, 45.0];

/// The mean horizontal NEES of the outage samples from `from_s` to `to_s` after the loss.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct NeesBin {
    pub from_s: f64,
    pub to_s: Option<f64>,
    pub mean_nees: Option<f64>,
    pub samples: usize,
}

fn nees_by_time(runs: &[&OutageSeries]) -> Vec<NeesBin> {
    (0..NEES_BINS_S.len())
        .map(|k| {
            let (a, b) = (NEES_BINS_S[k], NEES_BINS_S.get(k + 1).copied());
            let v: Vec<f64> = runs
                .iter()
                .flat_map(|r| r.errors.iter().zip(&r.nees))
                .filter(|((t, _), q)| {
                    let t = f64::from(*t);
                    t >= a - 1e-3 && b.is_none_or(|b| t < b - 1e-3) && q.is_finite()
                })
                .map(|(_, q)| f64::from(*q))
                .collect();
            NeesBin {
                from_s: a,
                to_s: b,
                mean_nees: (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64),
                samples: v.len(),
            }
        })
        .collect()
}

fn median_run_nees(runs: &[&OutageSeries]) -> Option<f64> {
    let means = runs
        .iter()
        .filter_map(|r| {
            let v: Vec<f64> = r
                .nees
                .iter()
                .filter(|q| q.is_finite())
                .map(|&q| f64::from(q))
                .collect();
            (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
        })
        .collect();
    percentile(&sorted(means), 0.5)
}

impl OutageFigures {
    pub fn of(runs: &[&OutageSeries], mean_nees: Option<f64>) -> Option<Self> {
        if runs.is_empty() {
            return None;
        }
        let marks = MARKS_S
            .iter()
            .map(|&mark| {
                let v = sorted(runs.iter().filter_map(|r| r.at(mark)).collect());
                MarkFigure {
                    after_s: mark,
                    median_m: percentile(&v, 0.5),
                    p90_m: percentile(&v, 0.9),
                    runs: v.len(),
                }
            })
            .collect();
        let t10 = sorted(
            runs.iter()
                .map(|r| r.time_to_bound().unwrap_or(r.length_s))
                .collect(),
        );
        let (mut sse, mut n, mut max) = (0.0, 0usize, 0.0f64);
        for r in runs {
            for &(_, e) in &r.errors {
                let e = f64::from(e);
                sse += e * e;
                n += 1;
                max = max.max(e);
            }
        }
        let hrmse_m = (sse / n.max(1) as f64).sqrt();
        let mean_distance_m = runs.iter().map(|r| r.distance_m).sum::<f64>() / runs.len() as f64;
        Some(Self {
            runs: runs.len(),
            marks,
            time_to_10m_median_s: percentile(&t10, 0.5),
            never_reach_10m: runs.iter().filter(|r| r.time_to_bound().is_none()).count(),
            under_10m_30s_pct: 100.0 * runs.iter().filter(|r| r.stays_under_bound()).count() as f64
                / runs.len() as f64,
            hrmse_m,
            hmax_m: max,
            mean_distance_m,
            hrmse_pct_of_distance: 100.0 * hrmse_m / mean_distance_m.max(1e-9),
            mean_nees,
            curve: curve(runs),
            nees_by_time: nees_by_time(runs),
            median_run_nees: median_run_nees(runs),
            network_windows: WindowFigures::of(runs),
        })
    }
}

/// Percentiles per [`BIN_S`] bin of time since the loss, while at least a quarter of the runs
/// have a sample in the bin (later bins describe only the longest paths).
fn curve(runs: &[&OutageSeries]) -> Vec<CurvePoint> {
    let mut bins: Vec<Vec<f64>> = Vec::new();
    for r in runs {
        for &(t, e) in &r.errors {
            let k = (f64::from(t) / BIN_S).round() as usize;
            if bins.len() <= k {
                bins.resize_with(k + 1, Vec::new);
            }
            bins[k].push(f64::from(e));
        }
    }
    let min_runs = runs.len().div_ceil(4).max(1);
    bins.into_iter()
        .enumerate()
        .take_while(|(_, v)| v.len() >= min_runs)
        .map(|(k, v)| {
            let v = sorted(v);
            CurvePoint {
                t_s: k as f64 * BIN_S,
                p10_m: percentile(&v, 0.1).unwrap_or(0.0),
                median_m: percentile(&v, 0.5).unwrap_or(0.0),
                p90_m: percentile(&v, 0.9).unwrap_or(0.0),
                runs: v.len(),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A run whose error grows linearly at `rate` m/s for `len` s, sampled at 10 Hz.
    fn ramp(rate: f64, len: f64) -> OutageSeries {
        let mut s = OutageSeries {
            distance_m: 100.0,
            ..Default::default()
        };
        let n = (len / 0.1).round() as usize;
        for k in 0..=n {
            let t = k as f64 * 0.1;
            s.push(t, rate * t, Some(1.0 + t));
        }
        s
    }

    #[test]
    fn percentiles_are_numpys_linear_ones() {
        // numpy.percentile([1, 2, 3, 4], [10, 50, 90]) = 1.3, 2.5, 3.7.
        let v = [1.0, 2.0, 3.0, 4.0];
        for (q, want) in [(0.1, 1.3), (0.5, 2.5), (0.9, 3.7)] {
            assert!((percentile(&v, q).unwrap() - want).abs() < 1e-12);
        }
        assert_eq!(percentile(&[], 0.5), None);
        assert_eq!(percentile(&[7.0], 0.9), Some(7.0));
    }

    #[test]
    fn figures_of_linear_error_growth() {
        // 0.5 m/s for 40 s reaches 10 m at 20 s (first sample above it: 20.1 s); 0.2 m/s for
        // 15 s never does and does not count at the 20- and 30-s marks.
        let (a, b) = (ramp(0.5, 40.0), ramp(0.2, 15.0));
        let f = OutageFigures::of(&[&a, &b], Some(2.0)).unwrap();
        assert_eq!(f.runs, 2);
        let m5 = f.marks[0];
        assert_eq!(m5.runs, 2);
        // Errors at 5 s: 2.5 and 1.0 → median 1.75, p90 1.0 + 0.9·1.5 = 2.35.
        assert!((m5.median_m.unwrap() - 1.75).abs() < 1e-5, "{m5:?}");
        assert!((m5.p90_m.unwrap() - 2.35).abs() < 1e-5, "{m5:?}");
        let m20 = f.marks[2];
        assert_eq!(m20.runs, 1);
        assert!((m20.median_m.unwrap() - 10.0).abs() < 1e-5);
        assert_eq!(f.never_reach_10m, 1);
        // Times to 10 m: 20.1 and 15 (the outage length of the one that never reaches it).
        assert!((f.time_to_10m_median_s.unwrap() - 17.55).abs() < 1e-5);
        assert_eq!(f.under_10m_30s_pct, 50.0);
        assert!((f.hmax_m - 20.0).abs() < 1e-5);
        // RMS of a ramp over [0, T]: rate·T/√3 (to the sampling's first order).
        let n_a = 401.0;
        let n_b = 151.0;
        let sse = 0.25 * (0..=400).map(|k| (k as f64 * 0.1).powi(2)).sum::<f64>()
            + 0.04 * (0..=150).map(|k| (k as f64 * 0.1).powi(2)).sum::<f64>();
        assert!((f.hrmse_m - (sse / (n_a + n_b)).sqrt()).abs() < 1e-4);
        assert!((f.hrmse_pct_of_distance - f.hrmse_m).abs() < 1e-9);
        // The curve stops once fewer than a quarter of the runs go on: here, with 2 runs, one
        // run suffices and the curve runs to 40 s.
        assert_eq!(f.curve.len(), 401);
        let c = f.curve[100];
        assert!((c.t_s - 10.0).abs() < 1e-9 && c.runs == 2);
        assert!((c.median_m - 3.5).abs() < 1e-5, "{c:?}");
        assert!((c.p10_m - (2.0 + 0.1 * 3.0)).abs() < 1e-5, "{c:?}");
        assert_eq!(f.curve[300].runs, 1);
        // NEES 1 + t: over [0, 5) s the mean of 1 + 0.1·k, k < 50, is 3.45 in both runs; the
        // runs' means are 21 (40 s) and 8.5 (15 s), their median 14.75.
        let b0 = f.nees_by_time[0];
        assert_eq!((b0.from_s, b0.to_s, b0.samples), (0.0, Some(5.0), 100));
        assert!((b0.mean_nees.unwrap() - 3.45).abs() < 1e-4, "{b0:?}");
        assert!((f.median_run_nees.unwrap() - 14.75).abs() < 1e-4);
        let last = *f.nees_by_time.last().unwrap();
        assert_eq!((last.to_s, last.samples, last.mean_nees), (None, 0, None));
    }

    #[test]
    fn window_figures_split_the_error_by_fate() {
        // Run a: 3 used windows with errors 0.1, 0.2, 0.2 (RMS 0.1732) and 1 kept out by
        // periodicity with 1.0; run b: 1 deweighted 0.3 (used), 1 refused, not scored, and a
        // learnt λ of 4 over 10 windows with an error of 2 prior σ.
        let mut a = ramp(0.1, 5.0);
        a.windows = vec![
            (WindowFate::Used, Some(0.1)),
            (WindowFate::Used, Some(0.2)),
            (WindowFate::Used, Some(0.2)),
            (WindowFate::Periodicity, Some(1.0)),
        ];
        let mut b = ramp(0.1, 5.0);
        b.windows = vec![
            (WindowFate::Deweighted, Some(0.3)),
            (WindowFate::Refused, None),
        ];
        b.agreement = Some((4.0, 10, Some(2.0)));
        let w = OutageFigures::of(&[&a, &b], None)
            .unwrap()
            .network_windows
            .unwrap();
        assert_eq!(w.windows, 6);
        assert_eq!((w.used.windows, w.used.scored), (4, 4));
        assert!((w.used.share_pct - 100.0 * 4.0 / 6.0).abs() < 1e-9);
        let rms_used = ((0.01 + 0.04 + 0.04 + 0.09) / 4.0f64).sqrt();
        assert!((w.used.rms_error_m.unwrap() - rms_used).abs() < 1e-12);
        assert_eq!((w.left_out.windows, w.left_out.scored), (2, 1));
        assert!((w.left_out.rms_error_m.unwrap() - 1.0).abs() < 1e-12);
        let refused = w
            .by_fate
            .iter()
            .find(|f| f.fate == WindowFate::Refused)
            .unwrap();
        assert_eq!(
            (refused.share.windows, refused.share.rms_error_m),
            (1, None)
        );
        assert_eq!(w.by_fate.len(), WindowFate::ALL.len());
        assert_eq!(w.runs_measured, 1);
        assert_eq!(
            (w.inflation_max, w.error_sigmas_median),
            (Some(4.0), Some(2.0))
        );
        // Without a network, no window figures.
        assert!(OutageFigures::of(&[&ramp(0.1, 5.0)], None)
            .unwrap()
            .network_windows
            .is_none());
    }

    #[test]
    fn a_run_under_the_bound_for_30_s_counts_even_if_it_leaves_it_later() {
        let mut s = ramp(0.0, 45.0);
        for p in s.errors.iter_mut().filter(|(t, _)| *t > 31.0) {
            p.1 = 50.0;
        }
        assert!(s.stays_under_bound());
        assert!((s.time_to_bound().unwrap() - 31.1).abs() < 1e-4);
        assert_eq!(s.at(50.0), None);
        assert_eq!(s.at(30.0), Some(0.0));
    }
}
