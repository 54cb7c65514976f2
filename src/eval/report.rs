//! Aggregation of runs into PROTOCOL.md's figures, the paper's tables and the JSON report
//! (schema in the README, "eval JSON report").

use super::metrics::{paired_improvement, ErrorStats, Figure};
use super::outage::{OutageFigures, OutageSeries, WindowShare, MARKS_S};
use super::{Scenario, Variant};
use crate::dataset::{FlightPath, Platform, Trajectory};
use crate::nav::ekf::FilterStats;
use crate::nav::navigator::NavStats;
use crate::nav::window_log::WindowFate;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write;

/// A scenario, and for the network scenarios the variant.
pub use super::Case;

/// One finished run.
#[derive(Debug, Clone)]
pub struct RunRecord {
    pub case: Case,
    pub path: usize,
    pub imu: u32,
    pub draw: u32,
    pub errors: ErrorStats,
    pub filter: FilterStats,
    pub nav: NavStats,
    /// The horizontal error after the loss (S6, S7).
    pub outage: Option<OutageSeries>,
}

/// What a path contributes to the report's header.
#[derive(Debug, Clone, Serialize)]
pub struct PathMeta {
    pub dataset: String,
    pub platform: Platform,
    pub path: String,
    pub session: Option<String>,
    pub trajectory: Trajectory,
    pub lag_s: f64,
    pub imu_lags_s: BTreeMap<u32, f64>,
    pub duration_s: f64,
    /// Horizontal length of the reference trajectory, m.
    pub length_m: f64,
    /// Whether the path's session was held out of the network's training (None without a model).
    pub held_out: Option<bool>,
}

impl PathMeta {
    pub fn of(p: &FlightPath, held_out: Option<bool>) -> Self {
        let (a, b) = (
            p.reference.first().map_or(0.0, |r| r.t),
            p.reference.last().map_or(0.0, |r| r.t),
        );
        let length_m = p
            .reference
            .windows(2)
            .map(|w| (w[1].p_n - w[0].p_n).xy().norm())
            .sum();
        Self {
            dataset: p.dataset.clone(),
            platform: p.platform,
            path: p.name.clone(),
            session: p.session.clone(),
            trajectory: p.trajectory,
            lag_s: p.lag_s,
            imu_lags_s: p.imus.iter().map(|i| (i.id, i.lag_s)).collect(),
            duration_s: b - a,
            length_m,
            held_out,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct ImuEntry {
    pub imu: u32,
    #[serde(flatten)]
    pub figure: Figure,
}

#[derive(Debug, Clone, Serialize)]
pub struct PathEntry {
    pub path: String,
    pub trajectory: Trajectory,
    #[serde(flatten)]
    pub figure: Figure,
    pub imus: Vec<ImuEntry>,
}

/// Network use in a scenario, summed over its runs.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct NetworkUseStats {
    pub windows: u64,
    pub updates: u64,
    pub rejected: u64,
    pub errors: u64,
    /// Windows at which the periodicity detector was asked, and how often it let the network in.
    pub periodic_checks: u64,
    pub periodic_fired: u64,
    pub heading_updates: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct DatasetEntry {
    pub dataset: String,
    /// Pooled over every selected path and IMU of the dataset.
    #[serde(flatten)]
    pub figure: Figure,
    pub by_trajectory: BTreeMap<String, Figure>,
    pub imus: Vec<ImuEntry>,
    pub paths: Vec<PathEntry>,
    pub gnss_updates: u64,
    pub rejected_updates: u64,
    /// Position re-anchorings after persistent rejections.
    pub position_resets: u64,
    /// Mean normalised innovation squared of the fused updates (3 for a consistent 3-D update).
    pub mean_nis: f64,
    pub rejected_imu_samples: u64,
    pub network: NetworkUseStats,
    /// Barometer samples fed to the navigator (S7).
    pub baro_samples: u64,
    /// The receiver's velocities fused and refused by the gate (S7).
    pub gnss_vel_fused: u64,
    pub gnss_vel_rejected: u64,
    /// The outage figures and curve over every path × IMU × draw (S6, S7).
    pub outage: Option<OutageFigures>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ScenarioEntry {
    pub id: &'static str,
    pub name: &'static str,
    pub variant: Option<&'static str>,
    pub datasets: Vec<DatasetEntry>,
}

/// Distance regression of one model on the test windows (non-overlapping) of one dataset.
#[derive(Debug, Clone, Serialize)]
pub struct DistanceRow {
    pub dataset: String,
    pub model: String,
    pub parameters: u64,
    pub windows: usize,
    pub drmse_m: f64,
    pub dmax_m: f64,
    pub dh_rmse_m: f64,
    /// Over the held-out paths only (sessions not in the model's training data).
    pub held_out_windows: usize,
    pub held_out_drmse_m: Option<f64>,
    pub held_out_dmax_m: Option<f64>,
}

/// The paper's table "INS/GNSS fusion with 1Hz GNSS position updates".
#[derive(Debug, Clone, Serialize)]
pub struct InsGnssRow {
    pub dataset: String,
    pub straight_line: Figure,
    pub pts: Figure,
    pub improvement_pct: f64,
    pub improvement_sd_pct: f64,
    pub paper_straight_line_m: f64,
    pub paper_pts_m: f64,
    pub paper_improvement_pct: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct PureInsRow {
    pub dataset: String,
    pub straight_line: Figure,
    pub all: Figure,
    pub paper_m: f64,
}

/// The paper's table "RMSE errors for INS, MQN, and MQN-EKF" (PTS paths selected).
#[derive(Debug, Clone, Serialize)]
pub struct DeadReckoningRow {
    pub dataset: String,
    pub length_m: f64,
    pub ins_m: f64,
    pub mqn_paper_m: f64,
    pub mqn_ours_m: f64,
    pub mqn_ekf_paper_m: f64,
    pub mqn_ekf_ours_m: f64,
    /// MQN-EKF (ours) RMSE as a percentage of the mean path length.
    pub mqn_ekf_ours_pct_of_length: f64,
    pub paper: [f64; 3],
}

/// The paper's figure "Position RMSE without and with MQN 1Hz updates" (PTS paths selected).
#[derive(Debug, Clone, Serialize)]
pub struct MqnGnssRow {
    pub dataset: String,
    pub ins_gnss: Figure,
    pub with_mqn_paper: Figure,
    pub with_mqn_ours: Figure,
    pub improvement_paper_pct: f64,
    pub improvement_ours_pct: f64,
    pub improvement_ours_sd_pct: f64,
    pub paper: [f64; 3],
}

#[derive(Debug, Clone, Serialize, Default)]
pub struct Tables {
    pub ins_gnss: Vec<InsGnssRow>,
    pub pure_ins: Vec<PureInsRow>,
    pub distance: Vec<DistanceRow>,
    pub dead_reckoning: Vec<DeadReckoningRow>,
    pub mqn_ins_gnss: Vec<MqnGnssRow>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub tool: String,
    pub version: String,
    pub data: Vec<String>,
    pub draws: u32,
    pub config: crate::nav::config::EstimatorConfig,
    pub navigator: crate::nav::navigator::NavigatorConfig,
    pub models: Vec<String>,
    pub paths: Vec<PathMeta>,
    pub scenarios: Vec<ScenarioEntry>,
    pub tables: Tables,
}

/// Paper figures per platform.
struct Paper {
    straight: f64,
    pts: f64,
    improvement: f64,
    ins: f64,
    mqn: f64,
    mqn_ekf: f64,
    gnss: [f64; 3],
}

fn paper(platform: Platform) -> Paper {
    match platform {
        Platform::Quadrotor => Paper {
            straight: 5.46,
            pts: 5.26,
            improvement: 3.3,
            ins: 226.0,
            mqn: 11.5,
            mqn_ekf: 10.1,
            gnss: [5.6, 4.3, 21.5],
        },
        Platform::RcCar => Paper {
            straight: 6.12,
            pts: 5.85,
            improvement: 4.5,
            ins: 1832.0,
            mqn: 13.0,
            mqn_ekf: 13.2,
            gnss: [5.9, 4.2, 28.8],
        },
    }
}

/// Aggregates runs.
pub struct Aggregator<'a> {
    pub paths: &'a [PathMeta],
    pub runs: &'a [RunRecord],
}

impl Aggregator<'_> {
    /// Pooled stats per draw for the runs of `case` that `keep` accepts (draws in order).
    pub fn per_draw(&self, case: Case, keep: impl Fn(usize, u32) -> bool) -> Vec<ErrorStats> {
        let mut by: BTreeMap<u32, ErrorStats> = BTreeMap::new();
        for r in self
            .runs
            .iter()
            .filter(|r| r.case == case && keep(r.path, r.imu))
        {
            by.entry(r.draw).or_default().merge(&r.errors);
        }
        by.into_values().collect()
    }

    pub fn figure(&self, case: Case, keep: impl Fn(usize, u32) -> bool) -> Figure {
        Figure::from_draws(&self.per_draw(case, keep))
    }

    fn datasets(&self) -> Vec<(String, Platform)> {
        let mut v: Vec<(String, Platform)> = Vec::new();
        for p in self.paths {
            if !v.iter().any(|(d, _)| d == &p.dataset) {
                v.push((p.dataset.clone(), p.platform));
            }
        }
        v
    }

    fn dataset_entry(&self, case: Case, ds: &str) -> Option<DatasetEntry> {
        let in_ds = |p: usize| self.paths[p].dataset == ds;
        let runs: Vec<&RunRecord> = self
            .runs
            .iter()
            .filter(|r| r.case == case && in_ds(r.path))
            .collect();
        if runs.is_empty() {
            return None;
        }
        let mut imus: Vec<u32> = runs.iter().map(|r| r.imu).collect();
        imus.sort_unstable();
        imus.dedup();
        let mut by_trajectory = BTreeMap::new();
        for t in [
            Trajectory::Pts,
            Trajectory::VerticalPts,
            Trajectory::StraightLine,
        ] {
            let f = self.figure(case, |p, _| in_ds(p) && self.paths[p].trajectory == t);
            if f.draws > 0 {
                by_trajectory.insert(trajectory_key(t).to_string(), f);
            }
        }
        let paths = (0..self.paths.len())
            .filter(|&p| in_ds(p))
            .filter_map(|p| {
                let figure = self.figure(case, |q, _| q == p);
                (figure.draws > 0).then(|| PathEntry {
                    path: self.paths[p].path.clone(),
                    trajectory: self.paths[p].trajectory,
                    figure,
                    imus: imus
                        .iter()
                        .map(|&k| ImuEntry {
                            imu: k,
                            figure: self.figure(case, |q, i| q == p && i == k),
                        })
                        .filter(|e| e.figure.draws > 0)
                        .collect(),
                })
            })
            .collect();
        let (mut upd, mut rej, mut bad, mut resets, mut nis, mut baro) = (0, 0, 0, 0, 0.0, 0);
        let (mut vel_fused, mut vel_rej) = (0, 0);
        let mut net = NetworkUseStats::default();
        for r in &runs {
            upd += r.nav.gnss_fused;
            rej += r.nav.gnss_rejected;
            resets += r.nav.gnss_resets;
            bad += r.filter.rejected_samples;
            nis += r.filter.nis_sum;
            net.windows += r.nav.windows;
            net.updates += r.nav.network_updates;
            net.rejected += r.nav.network_rejected;
            net.errors += r.nav.network_errors;
            net.periodic_checks += r.nav.periodic_checks;
            net.periodic_fired += r.nav.periodic_fired;
            net.heading_updates += r.nav.heading_updates;
            baro += r.nav.baro_samples;
            vel_fused += r.nav.gnss_vel_fused;
            vel_rej += r.nav.gnss_vel_rejected;
        }
        let series: Vec<&OutageSeries> = runs.iter().filter_map(|r| r.outage.as_ref()).collect();
        let figure = self.figure(case, |p, _| in_ds(p));
        let all_updates: u64 = runs.iter().map(|r| r.filter.updates).sum();
        Some(DatasetEntry {
            dataset: ds.to_string(),
            outage: OutageFigures::of(&series, figure.mean_nees),
            figure,
            by_trajectory,
            imus: imus
                .iter()
                .map(|&k| ImuEntry {
                    imu: k,
                    figure: self.figure(case, |p, i| in_ds(p) && i == k),
                })
                .collect(),
            paths,
            gnss_updates: upd,
            rejected_updates: rej,
            position_resets: resets,
            mean_nis: if all_updates > 0 {
                nis / all_updates as f64
            } else {
                0.0
            },
            rejected_imu_samples: bad,
            network: net,
            baro_samples: baro,
            gnss_vel_fused: vel_fused,
            gnss_vel_rejected: vel_rej,
        })
    }

    pub fn scenarios(&self, cases: &[Case]) -> Vec<ScenarioEntry> {
        cases
            .iter()
            .map(|&c| ScenarioEntry {
                id: c.scenario.id(),
                name: c.scenario.name(),
                variant: c.variant.map(Variant::name),
                datasets: self
                    .datasets()
                    .iter()
                    .filter_map(|(d, _)| self.dataset_entry(c, d))
                    .collect(),
            })
            .collect()
    }

    pub fn tables(&self, distance: Vec<DistanceRow>) -> Tables {
        let mut t = Tables {
            distance,
            ..Default::default()
        };
        for (ds, platform) in self.datasets() {
            let pp = paper(platform);
            let sel = |tr: Trajectory| {
                let ds = ds.clone();
                move |p: usize, _| self.paths[p].dataset == ds && self.paths[p].trajectory == tr
            };
            let s1 = Case::new(Scenario::InsGnss, None);
            let sl = self.per_draw(s1, sel(Trajectory::StraightLine));
            let pts = self.per_draw(s1, sel(Trajectory::Pts));
            if !sl.is_empty() && !pts.is_empty() {
                let (imp, sd) = paired_improvement(&sl, &pts);
                t.ins_gnss.push(InsGnssRow {
                    dataset: ds.clone(),
                    straight_line: Figure::from_draws(&sl),
                    pts: Figure::from_draws(&pts),
                    improvement_pct: imp,
                    improvement_sd_pct: sd,
                    paper_straight_line_m: pp.straight,
                    paper_pts_m: pp.pts,
                    paper_improvement_pct: pp.improvement,
                });
            }
            let s2 = Case::new(Scenario::Ins, None);
            let ins_all = self.figure(s2, |p, _| self.paths[p].dataset == ds);
            if ins_all.draws > 0 {
                t.pure_ins.push(PureInsRow {
                    dataset: ds.clone(),
                    straight_line: self.figure(s2, sel(Trajectory::StraightLine)),
                    all: ins_all,
                    paper_m: pp.ins,
                });
            }
            // The network tables are over the PTS paths, as in the paper.
            let f = |s: Scenario, v: Option<Variant>| {
                self.figure(Case::new(s, v), sel(Trajectory::Pts))
            };
            let (ins, mp, mo, ep, eo) = (
                f(Scenario::Ins, None),
                f(Scenario::MqnDr, Some(Variant::Paper)),
                f(Scenario::MqnDr, Some(Variant::Ours)),
                f(Scenario::MqnEkf, Some(Variant::Paper)),
                f(Scenario::MqnEkf, Some(Variant::Ours)),
            );
            let pts_paths: Vec<&PathMeta> = self
                .paths
                .iter()
                .filter(|p| p.dataset == ds && p.trajectory == Trajectory::Pts)
                .collect();
            let length =
                pts_paths.iter().map(|p| p.length_m).sum::<f64>() / pts_paths.len().max(1) as f64;
            if mo.draws > 0 || eo.draws > 0 {
                t.dead_reckoning.push(DeadReckoningRow {
                    dataset: ds.clone(),
                    length_m: length,
                    ins_m: ins.rmse_m,
                    mqn_paper_m: mp.rmse_m,
                    mqn_ours_m: mo.rmse_m,
                    mqn_ekf_paper_m: ep.rmse_m,
                    mqn_ekf_ours_m: eo.rmse_m,
                    mqn_ekf_ours_pct_of_length: 100.0 * eo.rmse_m / length.max(1e-9),
                    paper: [pp.ins, pp.mqn, pp.mqn_ekf],
                });
            }
            let base = self.per_draw(s1, sel(Trajectory::Pts));
            let wp = self.per_draw(
                Case::new(Scenario::MqnInsGnss, Some(Variant::Paper)),
                sel(Trajectory::Pts),
            );
            let wo = self.per_draw(
                Case::new(Scenario::MqnInsGnss, Some(Variant::Ours)),
                sel(Trajectory::Pts),
            );
            if !base.is_empty() && (!wp.is_empty() || !wo.is_empty()) {
                let (ip, _) = if wp.len() == base.len() {
                    paired_improvement(&base, &wp)
                } else {
                    (f64::NAN, 0.0)
                };
                let (io, sd) = if wo.len() == base.len() {
                    paired_improvement(&base, &wo)
                } else {
                    (f64::NAN, 0.0)
                };
                t.mqn_ins_gnss.push(MqnGnssRow {
                    dataset: ds.clone(),
                    ins_gnss: Figure::from_draws(&base),
                    with_mqn_paper: Figure::from_draws(&wp),
                    with_mqn_ours: Figure::from_draws(&wo),
                    improvement_paper_pct: ip,
                    improvement_ours_pct: io,
                    improvement_ours_sd_pct: sd,
                    paper: pp.gnss,
                });
            }
        }
        t
    }
}

pub fn trajectory_key(t: Trajectory) -> &'static str {
    match t {
        Trajectory::Pts => "pts",
        Trajectory::VerticalPts => "vertical-pts",
        Trajectory::StraightLine => "straight-line",
    }
}

fn fig(f: &Figure) -> String {
    let nees = f
        .mean_nees
        .map_or_else(|| format!("{:>7}", "–"), |x| format!("{x:7.2}"));
    if f.draws > 1 {
        format!(
            "{:7.2} ±{:5.2} {:7.2} {:8.2} {nees}",
            f.rmse_m, f.rmse_sd_m, f.hrmse_m, f.max_m
        )
    } else if f.draws == 1 {
        format!(
            "{:7.2}        {:7.2} {:8.2} {nees}",
            f.rmse_m, f.hrmse_m, f.max_m
        )
    } else {
        format!("{:>7}        {:>7} {:>8} {:>7}", "–", "–", "–", "–")
    }
}

fn m(x: f64) -> String {
    if x.is_finite() && x > 0.0 {
        format!("{x:.2}")
    } else {
        "–".into()
    }
}

/// The outage table: one row per case with an outage (S6, S7), per dataset.
fn render_outages(s: &mut String, r: &Report) {
    let mut datasets: Vec<&str> = Vec::new();
    for d in r.scenarios.iter().flat_map(|sc| &sc.datasets) {
        if d.outage.is_some() && !datasets.contains(&d.dataset.as_str()) {
            datasets.push(&d.dataset);
        }
    }
    let opt = |x: Option<f64>| x.map_or_else(|| "–".to_string(), |x| format!("{x:.2}"));
    for ds in datasets {
        let _ = writeln!(
            s,
            "\n== Outage after {} s on {ds}: horizontal error since the loss (m; median / 90th percentile over path × IMU × draw; a path shorter than the mark does not count) ==",
            super::OUTAGE_AFTER_S
        );
        let marks: Vec<String> = MARKS_S.iter().map(|m| format!("{m} s")).collect();
        let _ = writeln!(
            s,
            "{:<36} {:>5} {:>13} {:>13} {:>13} {:>13} {:>16} {:>9} {:>7} {:>8} {:>7}",
            "",
            "runs",
            marks[0],
            marks[1],
            marks[2],
            marks[3],
            "t→10 m (never)",
            "<10 m 30s",
            "HRMSE",
            "max",
            "NEES_h"
        );
        for sc in &r.scenarios {
            for d in sc.datasets.iter().filter(|d| d.dataset == ds) {
                let Some(o) = &d.outage else { continue };
                let v = sc.variant.map(|v| format!(" ({v})")).unwrap_or_default();
                let cells: Vec<String> = o
                    .marks
                    .iter()
                    .map(|m| format!("{}/{}", opt(m.median_m), opt(m.p90_m)))
                    .collect();
                let _ = writeln!(
                    s,
                    "{:<36} {:>5} {:>13} {:>13} {:>13} {:>13} {:>16} {:>8.0}% {:>7.2} {:>8.2} {:>7}",
                    format!("{} {}{v}", sc.id, sc.name),
                    o.runs,
                    cells[0],
                    cells[1],
                    cells[2],
                    cells[3],
                    format!("{} s ({})", opt(o.time_to_10m_median_s), o.never_reach_10m),
                    o.under_10m_30s_pct,
                    o.hrmse_m,
                    o.hmax_m,
                    opt(o.mean_nees)
                );
            }
        }
        let _ = writeln!(
            s,
            "(t→10 m: median time to a horizontal error above 10 m, a run that never exceeds it counting as its outage length; <10 m 30s: share of runs under 10 m for their first 30 s or whole outage; HRMSE and max over every outage sample)"
        );
        render_window_fates(s, r, ds);
    }
}

/// The outage table's footnote on the network windows: the share used and the RMS error of the
/// network's displacement (per 1-s window, against the reference) of those used and of those
/// left out, by reason.
fn render_window_fates(s: &mut String, r: &Report, ds: &str) {
    let rms = |w: &WindowShare| {
        w.rms_error_m
            .map_or_else(|| "–".to_string(), |e| format!("{e:.2} m"))
    };
    for sc in &r.scenarios {
        for d in sc.datasets.iter().filter(|d| d.dataset == ds) {
            let Some(w) = d.outage.as_ref().and_then(|o| o.network_windows.as_ref()) else {
                continue;
            };
            let v = sc.variant.map(|v| format!(" ({v})")).unwrap_or_default();
            let reasons: Vec<String> = w
                .by_fate
                .iter()
                .filter(|f| !f.fate.used() && f.share.windows > 0)
                .map(|f| {
                    format!(
                        "{} {:.0}% ({})",
                        f.fate.name(),
                        f.share.share_pct,
                        rms(&f.share)
                    )
                })
                .collect();
            let opt = |x: Option<f64>| x.map_or_else(|| "–".to_string(), |x| format!("{x:.2}"));
            // Windows fused at an inflated variance (the OOD gate's far ones) are used, and named.
            let inflated = w
                .by_fate
                .iter()
                .find(|f| f.fate == WindowFate::Inflated && f.share.windows > 0)
                .map(|f| {
                    format!(
                        ", {:.0}% of all at an inflated variance ({})",
                        f.share.share_pct,
                        rms(&f.share)
                    )
                })
                .unwrap_or_default();
            let learnt = match w.runs_measured {
                0 => String::new(),
                n => format!(
                    "; learnt gate over {n} runs: λ median {} max {}, error median {} max {} prior σ",
                    opt(w.inflation_median),
                    opt(w.inflation_max),
                    opt(w.error_sigmas_median),
                    opt(w.error_sigmas_max)
                ),
            };
            let _ = writeln!(
                s,
                "({}{v}: {} network windows; used {:.0}% (RMS displacement error {}{inflated}), left out {:.0}% ({}){}{}{learnt})",
                sc.id,
                w.windows,
                w.used.share_pct,
                rms(&w.used),
                w.left_out.share_pct,
                rms(&w.left_out),
                if reasons.is_empty() { "" } else { ": " },
                reasons.join(", ")
            );
        }
    }
}

/// The human-readable tables printed by `mqnav eval`.
pub fn render_text(r: &Report) -> String {
    let mut s = String::new();
    let head = format!(
        "{:<28} {:>7} {:>6} {:>7} {:>8} {:>7}",
        "", "RMSE", "±sd", "HRMSE", "max", "NEES_h"
    );
    for sc in &r.scenarios {
        for d in &sc.datasets {
            let v = sc.variant.map(|v| format!(" ({v})")).unwrap_or_default();
            let _ = writeln!(
                s,
                "\n== {} {}{v} on {} (m; mean over {} draw(s) of pooled RMSE; NEES_h: mean horizontal NEES, 2 if consistent) ==",
                sc.id, sc.name, d.dataset, d.figure.draws
            );
            let _ = writeln!(s, "{head}");
            for p in &d.paths {
                let _ = writeln!(s, "{:<28} {}", p.path, fig(&p.figure));
            }
            for i in &d.imus {
                let _ = writeln!(s, "{:<28} {}", format!("IMU {}", i.imu), fig(&i.figure));
            }
            for (k, f) in &d.by_trajectory {
                let _ = writeln!(s, "{:<28} {}", format!("all {k}"), fig(f));
            }
            let _ = writeln!(s, "{:<28} {}", "POOLED", fig(&d.figure));
            if d.gnss_updates + d.rejected_updates > 0 {
                let _ = writeln!(
                    s,
                    "GNSS fixes {} fused, {} rejected by the gate, {} position resets; mean NIS of all updates {:.2}",
                    d.gnss_updates, d.rejected_updates, d.position_resets, d.mean_nis
                );
            }
            let vels = d.gnss_vel_fused + d.gnss_vel_rejected;
            if vels > 0 {
                let _ = writeln!(
                    s,
                    "receiver velocities {} fused, {} refused by the gate ({:.1} %)",
                    d.gnss_vel_fused,
                    d.gnss_vel_rejected,
                    100.0 * d.gnss_vel_rejected as f64 / vels as f64
                );
            }
            let n = &d.network;
            if n.windows > 0 {
                let gate = if n.periodic_checks > 0 {
                    format!(
                        ", periodicity gate open for {} of {} windows ({:.0} %)",
                        n.periodic_fired,
                        n.periodic_checks,
                        100.0 * n.periodic_fired as f64 / n.periodic_checks as f64
                    )
                } else {
                    String::new()
                };
                let _ = writeln!(s, "network: {} windows, {} updates fused, {} rejected{gate}; {} AHRS heading updates", n.windows, n.updates, n.rejected, n.heading_updates);
            }
            if d.rejected_imu_samples > 0 {
                let _ = writeln!(
                    s,
                    "IMU samples refused by the filter: {}",
                    d.rejected_imu_samples
                );
            }
        }
    }
    render_outages(&mut s, r);
    for row in &r.tables.ins_gnss {
        let _ = writeln!(
            s,
            "\n== INS/GNSS fusion with 1Hz GNSS position updates: {} ==",
            row.dataset
        );
        let _ = writeln!(s, "{:<24} {:>14} {:>10}", "", "mqnav", "paper");
        let _ = writeln!(
            s,
            "{:<24} {:>8.2} ±{:4.2} {:>10.2}",
            "Straight line RMSE [m]",
            row.straight_line.rmse_m,
            row.straight_line.rmse_sd_m,
            row.paper_straight_line_m
        );
        let _ = writeln!(
            s,
            "{:<24} {:>8.2} ±{:4.2} {:>10.2}",
            "PTS RMSE [m]", row.pts.rmse_m, row.pts.rmse_sd_m, row.paper_pts_m
        );
        let _ = writeln!(
            s,
            "{:<24} {:>8.1} ±{:4.1} {:>10.1}",
            "Improvement [%]",
            row.improvement_pct,
            row.improvement_sd_pct,
            row.paper_improvement_pct
        );
    }
    for row in &r.tables.pure_ins {
        let _ = writeln!(s, "\n== Pure INS (S2): {} ==", row.dataset);
        let _ = writeln!(s, "{:<32} {:>10} {:>10}", "", "mqnav", "paper");
        if row.straight_line.draws > 0 {
            let _ = writeln!(
                s,
                "{:<32} {:>10.1} {:>10.0}",
                "INS RMSE, straight lines [m]", row.straight_line.rmse_m, row.paper_m
            );
        }
        let _ = writeln!(
            s,
            "{:<32} {:>10.1} {:>10}",
            "INS RMSE, all selected paths [m]", row.all.rmse_m, ""
        );
    }
    if !r.tables.distance.is_empty() {
        let _ = writeln!(s, "\n== Distance regression on the test windows (DRMSE; paper: QuadNet 0.70 / max 1.42, MQN 0.56 / max 1.30 m) ==");
        let _ = writeln!(
            s,
            "{:<18} {:<28} {:>10} {:>8} {:>8} {:>8} {:>9} {:>10}",
            "dataset", "model", "params", "windows", "DRMSE", "max", "Δh RMSE", "held-out"
        );
        for d in &r.tables.distance {
            let ho = d
                .held_out_drmse_m
                .map(|x| format!("{x:.3} ({})", d.held_out_windows))
                .unwrap_or_else(|| "–".into());
            let _ = writeln!(
                s,
                "{:<18} {:<28} {:>10} {:>8} {:>8.3} {:>8.3} {:>9.3} {:>10}",
                d.dataset, d.model, d.parameters, d.windows, d.drmse_m, d.dmax_m, d.dh_rmse_m, ho
            );
        }
    }
    for row in &r.tables.dead_reckoning {
        let _ = writeln!(s, "\n== RMSE errors for INS, MQN, and MQN-EKF with 1Hz MQN updates: {} (PTS paths, mean length {:.0} m) ==", row.dataset, row.length_m);
        let _ = writeln!(
            s,
            "{:<28} {:>12} {:>12} {:>10}",
            "", "paper's eqs", "ours", "paper"
        );
        let _ = writeln!(
            s,
            "{:<28} {:>12} {:>12} {:>10.1}",
            "INS (baseline) RMSE [m]",
            m(row.ins_m),
            "",
            row.paper[0]
        );
        let _ = writeln!(
            s,
            "{:<28} {:>12} {:>12} {:>10.1}",
            "MQN (dead reckoning) [m]",
            m(row.mqn_paper_m),
            m(row.mqn_ours_m),
            row.paper[1]
        );
        let _ = writeln!(
            s,
            "{:<28} {:>12} {:>12} {:>10.1}",
            "MQN-EKF RMSE [m]",
            m(row.mqn_ekf_paper_m),
            m(row.mqn_ekf_ours_m),
            row.paper[2]
        );
        let _ = writeln!(
            s,
            "{:<28} {:>12} {:>11.1}% {:>10}",
            "MQN-EKF / path length", "", row.mqn_ekf_ours_pct_of_length, ""
        );
    }
    for row in &r.tables.mqn_ins_gnss {
        let _ = writeln!(
            s,
            "\n== Position RMSE without and with MQN 1Hz updates: {} (PTS paths) ==",
            row.dataset
        );
        let _ = writeln!(
            s,
            "{:<28} {:>12} {:>12} {:>10}",
            "", "paper's upd", "ours", "paper"
        );
        let _ = writeln!(
            s,
            "{:<28} {:>12} {:>12} {:>10.1}",
            "INS/GNSS RMSE [m]",
            m(row.ins_gnss.rmse_m),
            m(row.ins_gnss.rmse_m),
            row.paper[0]
        );
        let _ = writeln!(
            s,
            "{:<28} {:>12} {:>12} {:>10.1}",
            "INS/GNSS/MQN RMSE [m]",
            m(row.with_mqn_paper.rmse_m),
            m(row.with_mqn_ours.rmse_m),
            row.paper[1]
        );
        let _ = writeln!(
            s,
            "{:<28} {:>11.1}% {:>11.1}% {:>9.1}%",
            "Improvement", row.improvement_paper_pct, row.improvement_ours_pct, row.paper[2]
        );
    }
    s
}
