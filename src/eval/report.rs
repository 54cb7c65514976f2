//! Aggregation of runs into PROTOCOL.md's figures, the paper's tables and the JSON report
//! (schema in the README, "eval JSON report").

use super::metrics::{paired_improvement, ErrorStats, Figure};
use super::Scenario;
use crate::dataset::{FlightPath, Platform, Trajectory};
use crate::ekf::FilterStats;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write;

/// One finished run.
#[derive(Debug, Clone)]
pub struct RunRecord {
    pub scenario: Scenario,
    pub path: usize,
    pub imu: u32,
    pub draw: u32,
    pub errors: ErrorStats,
    pub filter: FilterStats,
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
}

impl PathMeta {
    pub fn of(p: &FlightPath) -> Self {
        let (a, b) = (
            p.reference.first().map_or(0.0, |r| r.t),
            p.reference.last().map_or(0.0, |r| r.t),
        );
        Self {
            dataset: p.dataset.clone(),
            platform: p.platform,
            path: p.name.clone(),
            session: p.session.clone(),
            trajectory: p.trajectory,
            lag_s: p.lag_s,
            imu_lags_s: p.imus.iter().map(|i| (i.id, i.lag_s)).collect(),
            duration_s: b - a,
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
    /// Mean normalised innovation squared of the fused updates (3 for a consistent filter).
    pub mean_nis: f64,
    pub rejected_imu_samples: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct ScenarioEntry {
    pub id: &'static str,
    pub name: &'static str,
    pub datasets: Vec<DatasetEntry>,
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

#[derive(Debug, Clone, Serialize, Default)]
pub struct Tables {
    pub ins_gnss: Vec<InsGnssRow>,
    pub pure_ins: Vec<PureInsRow>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub tool: String,
    pub version: String,
    pub data: Vec<String>,
    pub draws: u32,
    pub config: crate::config::EstimatorConfig,
    pub paths: Vec<PathMeta>,
    pub scenarios: Vec<ScenarioEntry>,
    pub tables: Tables,
}

/// Paper figures per platform: (straight, PTS, improvement %, pure INS).
fn paper(platform: Platform) -> (f64, f64, f64, f64) {
    match platform {
        Platform::Quadrotor => (5.46, 5.26, 3.3, 226.0),
        Platform::RcCar => (6.12, 5.85, 4.5, 1832.0),
    }
}

/// Aggregates runs.
pub struct Aggregator<'a> {
    pub paths: &'a [PathMeta],
    pub runs: &'a [RunRecord],
}

impl Aggregator<'_> {
    /// Pooled stats per draw for the runs of `scn` that `keep` accepts (draws in order).
    pub fn per_draw(&self, scn: Scenario, keep: impl Fn(usize, u32) -> bool) -> Vec<ErrorStats> {
        let mut by: BTreeMap<u32, ErrorStats> = BTreeMap::new();
        for r in self
            .runs
            .iter()
            .filter(|r| r.scenario == scn && keep(r.path, r.imu))
        {
            by.entry(r.draw).or_default().merge(&r.errors);
        }
        by.into_values().collect()
    }

    pub fn figure(&self, scn: Scenario, keep: impl Fn(usize, u32) -> bool) -> Figure {
        Figure::from_draws(&self.per_draw(scn, keep))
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

    fn dataset_entry(&self, scn: Scenario, ds: &str) -> Option<DatasetEntry> {
        let in_ds = |p: usize| self.paths[p].dataset == ds;
        if !self.runs.iter().any(|r| r.scenario == scn && in_ds(r.path)) {
            return None;
        }
        let mut imus: Vec<u32> = self
            .runs
            .iter()
            .filter(|r| in_ds(r.path))
            .map(|r| r.imu)
            .collect();
        imus.sort_unstable();
        imus.dedup();
        let mut by_trajectory = BTreeMap::new();
        for t in [
            Trajectory::Pts,
            Trajectory::VerticalPts,
            Trajectory::StraightLine,
        ] {
            let f = self.figure(scn, |p, _| in_ds(p) && self.paths[p].trajectory == t);
            if f.draws > 0 {
                by_trajectory.insert(trajectory_key(t).to_string(), f);
            }
        }
        let paths = (0..self.paths.len())
            .filter(|&p| in_ds(p))
            .filter_map(|p| {
                let figure = self.figure(scn, |q, _| q == p);
                (figure.draws > 0).then(|| PathEntry {
                    path: self.paths[p].path.clone(),
                    trajectory: self.paths[p].trajectory,
                    figure,
                    imus: imus
                        .iter()
                        .map(|&k| ImuEntry {
                            imu: k,
                            figure: self.figure(scn, |q, i| q == p && i == k),
                        })
                        .filter(|e| e.figure.draws > 0)
                        .collect(),
                })
            })
            .collect();
        let (mut upd, mut rej, mut bad, mut resets, mut nis) = (0, 0, 0, 0, 0.0);
        for r in self
            .runs
            .iter()
            .filter(|r| r.scenario == scn && in_ds(r.path))
        {
            upd += r.filter.updates;
            rej += r.filter.rejected_updates;
            bad += r.filter.rejected_samples;
            resets += r.filter.position_resets;
            nis += r.filter.nis_sum;
        }
        Some(DatasetEntry {
            dataset: ds.to_string(),
            figure: self.figure(scn, |p, _| in_ds(p)),
            by_trajectory,
            imus: imus
                .iter()
                .map(|&k| ImuEntry {
                    imu: k,
                    figure: self.figure(scn, |p, i| in_ds(p) && i == k),
                })
                .collect(),
            paths,
            gnss_updates: upd,
            rejected_updates: rej,
            position_resets: resets,
            mean_nis: if upd > 0 { nis / upd as f64 } else { 0.0 },
            rejected_imu_samples: bad,
        })
    }

    pub fn scenarios(&self, scenarios: &[Scenario]) -> Vec<ScenarioEntry> {
        scenarios
            .iter()
            .map(|&s| ScenarioEntry {
                id: s.id(),
                name: s.name(),
                datasets: self
                    .datasets()
                    .iter()
                    .filter_map(|(d, _)| self.dataset_entry(s, d))
                    .collect(),
            })
            .collect()
    }

    pub fn tables(&self) -> Tables {
        let mut t = Tables::default();
        for (ds, platform) in self.datasets() {
            let (p_sl, p_pts, p_imp, p_ins) = paper(platform);
            let sel = |tr: Trajectory| {
                let ds = ds.clone();
                move |p: usize, _| self.paths[p].dataset == ds && self.paths[p].trajectory == tr
            };
            let sl = self.per_draw(Scenario::InsGnss, sel(Trajectory::StraightLine));
            let pts = self.per_draw(Scenario::InsGnss, sel(Trajectory::Pts));
            if !sl.is_empty() && !pts.is_empty() {
                let (imp, sd) = paired_improvement(&sl, &pts);
                t.ins_gnss.push(InsGnssRow {
                    dataset: ds.clone(),
                    straight_line: Figure::from_draws(&sl),
                    pts: Figure::from_draws(&pts),
                    improvement_pct: imp,
                    improvement_sd_pct: sd,
                    paper_straight_line_m: p_sl,
                    paper_pts_m: p_pts,
                    paper_improvement_pct: p_imp,
                });
            }
            let ins_sl = self.figure(Scenario::Ins, sel(Trajectory::StraightLine));
            let ins_all = self.figure(Scenario::Ins, |p, _| self.paths[p].dataset == ds);
            if ins_all.draws > 0 {
                t.pure_ins.push(PureInsRow {
                    dataset: ds.clone(),
                    straight_line: ins_sl,
                    all: ins_all,
                    paper_m: p_ins,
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
    if f.draws > 1 {
        format!(
            "{:7.2} ±{:5.2} {:7.2} {:8.2}",
            f.rmse_m, f.rmse_sd_m, f.hrmse_m, f.max_m
        )
    } else if f.draws == 1 {
        format!("{:7.2}        {:7.2} {:8.2}", f.rmse_m, f.hrmse_m, f.max_m)
    } else {
        format!("{:>7}        {:>7} {:>8}", "–", "–", "–")
    }
}

/// The human-readable tables printed by `mqnav eval`.
pub fn render_text(r: &Report) -> String {
    let mut s = String::new();
    let head = format!(
        "{:<28} {:>7} {:>6} {:>7} {:>8}",
        "", "RMSE", "±sd", "HRMSE", "max"
    );
    for sc in &r.scenarios {
        for d in &sc.datasets {
            let _ = writeln!(
                s,
                "\n== {} {} on {} (m; mean over {} draw(s) of pooled RMSE) ==",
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
                    "GNSS updates {} fused (mean NIS {:.2}, consistent: 3), {} rejected by the gate, {} position resets",
                    d.gnss_updates, d.mean_nis, d.rejected_updates, d.position_resets
                );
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
    s
}
