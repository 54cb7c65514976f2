//! The score table, the JSON report and the plot rows of a set of replays.

use crate::harness::{FlightOptions, FlightReport, Pooled, Target};
use crate::plot::PathPlot;
use crate::scenario::Scenario;
use anyhow::{Context, Result};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// One line describing the scenario, for titles.
pub fn scenario_summary(sc: &Scenario) -> String {
    let mut parts = Vec::new();
    let w = |x: &crate::scenario::Window| match x.dur {
        Some(d) => format!("{:.1}–{:.1} s", x.start, x.start + d),
        None => format!("from {:.1} s", x.start),
    };
    if sc.outages.is_empty() {
        parts.push("GNSS throughout".to_string());
    } else {
        parts.push(format!(
            "GNSS outage {}",
            sc.outages.iter().map(w).collect::<Vec<_>>().join(", ")
        ));
    }
    for j in &sc.jumps {
        parts.push(format!(
            "jump ({:.0}, {:.0}, {:.0}) m {}",
            j.offset_m[0],
            j.offset_m[1],
            j.offset_m[2],
            w(&j.window)
        ));
    }
    for r in &sc.reboots {
        parts.push(format!("reboot at {:.1} s", r.at));
    }
    for g in &sc.imu_gaps {
        parts.push(format!("IMU gap {}", w(g)));
    }
    for d in &sc.link_drops {
        parts.push(format!("link drop {}", w(d)));
    }
    let l = &sc.link;
    if l.loss_pct > 0.0 {
        parts.push(format!("{}% loss", l.loss_pct));
    }
    if l.latency_s > 0.0 || l.jitter_s > 0.0 {
        parts.push(format!(
            "latency {:.0}+{:.0} ms",
            l.latency_s * 1e3,
            l.jitter_s * 1e3
        ));
    }
    if l.reorder_pct > 0.0 {
        parts.push(format!("{}% reordered", l.reorder_pct));
    }
    if l.duplicate_pct > 0.0 {
        parts.push(format!("{}% duplicated", l.duplicate_pct));
    }
    parts.join(", ")
}

fn m(x: f64, n: u64) -> String {
    if n == 0 {
        "–".into()
    } else {
        format!("{x:.2}")
    }
}

/// The score table (per replay, then pooled).
pub fn table(reports: &[FlightReport], pooled: &Pooled) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<24} {:>3} {:>6} | {:>6} {:>6} | {:>6} {:>6} {:>6} | {:>7} {:>6} | {:>6} | {:>11} {:>6} {:>5} {:>5}",
        "path",
        "imu",
        "dur s",
        "aided",
        "max",
        "outage",
        "horiz",
        "max",
        "offline",
        "Δ %",
        "spoof",
        "estimates",
        "gap s",
        "reset",
        "jumps"
    );
    let _ = writeln!(
        s,
        "{:<24} {:>3} {:>6} | {:>13} | {:>20} | {:>14} | {:>6} |",
        "", "", "", "RMSE / max [m]", "RMSE / hRMSE / max [m]", "S6 RMSE [m]", "max"
    );
    for r in reports {
        let sc = &r.score;
        let _ = writeln!(
            s,
            "{:<24} {:>3} {:>6.1} | {:>6} {:>6} | {:>6} {:>6} {:>6} | {:>7} {:>6} | {:>6} | {:>5}/{:<5} {:>6.2} {:>5} {:>5}",
            r.path,
            r.imu,
            r.duration_s,
            m(sc.aided.rmse_m, sc.aided.samples),
            m(sc.aided.max_m, sc.aided.samples),
            m(sc.outage.rmse_m, sc.outage.samples),
            m(sc.outage.hrmse_m, sc.outage.samples),
            m(sc.outage.max_m, sc.outage.samples),
            r.offline_s6
                .as_ref()
                .map_or("–".into(), |o| format!("{:.2}", o.matched_rmse_m)),
            r.outage_vs_offline_pct
                .map_or("–".into(), |p| format!("{p:+.1}")),
            m(sc.spoofed.max_m, sc.spoofed.samples),
            sc.coverage.produced,
            sc.coverage.expected,
            sc.coverage.longest_gap_s,
            sc.coverage.reset_counter_changes,
            sc.safety.unjustified
        );
    }
    let p = pooled;
    let _ = writeln!(
        s,
        "{:<24} {:>3} {:>6} | {:>6} {:>6} | {:>6} {:>6} {:>6} | {:>7} {:>6} | {:>6} | {:>5}/{:<5} {:>6.2} {:>5} {:>5}",
        format!("pooled ({} replays)", p.flights),
        "",
        "",
        m(p.aided.rmse_m, p.aided.samples),
        m(p.aided.max_m, p.aided.samples),
        m(p.outage.rmse_m, p.outage.samples),
        m(p.outage.hrmse_m, p.outage.samples),
        m(p.outage.max_m, p.outage.samples),
        p.offline_outage_rmse_m
            .map_or("–".into(), |x| format!("{x:.2}")),
        p.outage_vs_offline_pct
            .map_or("–".into(), |x| format!("{x:+.1}")),
        m(p.spoofed.max_m, p.spoofed.samples),
        p.produced,
        p.expected,
        p.longest_gap_s,
        "",
        p.safety.unjustified
    );
    let _ = writeln!(
        s,
        "* jumps: consecutive poses with the same reset_counter that moved more than \
         {}·√(tr Σ_a + tr Σ_b) + ({}·v_ref + {} m/s)·Δt (unjustified; aided {}, outage {}, \
         spoofed {}; worst step / allowance {:.2})",
        crate::score::JUMP_SIGMAS,
        crate::score::JUMP_SPEED_FACTOR,
        crate::score::JUMP_SPEED_MARGIN,
        p.safety.unjustified_aided,
        p.safety.unjustified_outage,
        p.safety.unjustified_spoofed,
        p.safety.worst_ratio
    );
    if p.offline_outage_rmse_m.is_some() {
        let _ = writeln!(
            s,
            "* offline: `mqnav eval` S6 (ours) on the same path, IMU, draw and configuration, over the \
             reference samples where mqnavd sent an estimate (over the whole outage: {:.2} m); \
             Δ: mqnavd vs offline",
            p.offline_outage_rmse_all_m.unwrap_or(f64::NAN)
        );
        let f = |x: Option<f64>| x.map_or("–".into(), |v| format!("{v:.2}"));
        let _ = writeln!(
            s,
            "* outage, daemon vs offline at the same samples: horizontal RMSE {} / {} m, mean \
             σ_N²+σ_E² {} / {} m², mean horizontal NEES {} / {} (offline over the whole outage: {})",
            m(p.outage.hrmse_m, p.outage.samples),
            f(p.offline_matched_hrmse_m),
            f(p.outage.mean_h_var_m2),
            f(p.offline_matched_mean_h_var_m2),
            f(p.outage.mean_h_nees),
            f(p.offline_matched_mean_h_nees),
            f(p.offline_outage_mean_h_nees_all),
        );
    }
    let texts = texts_in_time_order(reports);
    if !texts.is_empty() {
        let _ = writeln!(s, "daemon said: {}", texts.join(" | "));
    }
    let c = &p.curve;
    if c.outages > 0 {
        let f = |x: Option<f64>| x.map_or("–".into(), |v| format!("{v:.1}"));
        let marks: Vec<String> = crate::score::CURVE_MARKS_S
            .iter()
            .enumerate()
            .map(|(k, m)| {
                format!(
                    "+{m:.0} s {} / {} m (n {})",
                    f(c.h_error_median_m[k]),
                    f(c.h_error_p90_m[k]),
                    c.h_error_count[k]
                )
            })
            .collect();
        let _ = writeln!(
            s,
            "outage curve ({} outages; horizontal error median / 90th pct): {}; time to {} m \
             median {} s ({} never reach it); under {} m for the first {} s: {}; outage hRMSE \
             {} m, max {} m; mean horizontal NEES {}",
            c.outages,
            marks.join(", "),
            crate::score::CURVE_BOUND_M,
            f(c.time_to_bound_median_s),
            c.never_reach_bound,
            crate::score::CURVE_BOUND_M,
            crate::score::CURVE_HOLD_S,
            c.share_under_bound_first_30s
                .map_or("–".into(), |x| format!("{:.0} %", 100.0 * x)),
            f(c.h_rmse_m),
            f(c.h_max_m),
            c.mean_h_nees.map_or("–".into(), |x| format!("{x:.2}")),
        );
    }
    s
}

/// Every kind of status text the daemons sent, once (the first of "position withheld, sigma …"
/// stands for all), in the order first heard (by time after each replay's start).
fn texts_in_time_order(reports: &[FlightReport]) -> Vec<&str> {
    let mut all: Vec<(f64, &str)> = reports
        .iter()
        .flat_map(|r| {
            r.daemon
                .statustexts
                .iter()
                .map(move |t| (t.0 - r.t0, t.1.as_str()))
        })
        .collect();
    all.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut seen = std::collections::HashSet::new();
    all.into_iter()
        .filter(|(_, t)| seen.insert(t.split(", sigma").next().unwrap_or(t)))
        .map(|(_, t)| t)
        .collect()
}

/// The JSON report.
pub fn write_json(
    file: &Path,
    data: &[PathBuf],
    o: &FlightOptions,
    reports: &[FlightReport],
    pooled: &Pooled,
    failed: &[String],
    wall_s: f64,
) -> Result<()> {
    let target = match &o.target {
        Target::Spawn { bin, config, model } => serde_json::json!({
            "spawn": bin, "config": config, "model": model
        }),
        Target::External(a) => serde_json::json!({ "external": a.to_string() }),
    };
    let v = serde_json::json!({
        "tool": "mqnav-sitl",
        "version": env!("CARGO_PKG_VERSION"),
        "data": data,
        "draw": o.draw,
        "gnss": o.gnss,
        "autopilot": o.autopilot,
        "scenario": o.scenario,
        "timing": o.run.timing,
        "daemon": target,
        "wall_s": wall_s,
        "pooled": pooled,
        "flights": reports,
        "failed": failed,
    });
    let text = serde_json::to_string_pretty(&v).context("serialising the report")?;
    if let Some(d) = file.parent() {
        std::fs::create_dir_all(d).ok();
    }
    std::fs::write(file, text).with_context(|| format!("writing {}", file.display()))
}

/// The plot row of one replay.
pub fn plot_row<'a>(r: &'a FlightReport, sc: &Scenario) -> PathPlot<'a> {
    let rec = &r.recording;
    let reference = rec
        .reference
        .iter()
        .filter(|x| x.t >= rec.t0 - 1e-9 && x.t <= rec.t_end + 1e-9)
        .map(|x| (x.t - rec.t0, x.p_n.x, x.p_n.y))
        .collect();
    let dur = rec.t_end - rec.t0;
    let win = |w: &crate::scenario::Window| (w.start, w.end().min(dur));
    let outage = r.score.outage;
    PathPlot {
        title: format!("{} IMU {} (draw {})", r.path, r.imu, r.draw),
        // The offline figure is the table's: over the samples where mqnavd sent an estimate.
        figures: format!(
            "outage RMSE {}{}",
            if outage.samples > 0 {
                format!("{:.1} m", outage.rmse_m)
            } else {
                "–".into()
            },
            r.offline_s6.as_ref().map_or(String::new(), |o| format!(
                " (offline S6 {:.1} m where mqnavd sent)",
                o.matched_rmse_m
            ))
        ),
        reference,
        fixes: &r.autopilot.fixes,
        points: &r.score.points,
        t0: rec.t0,
        outages: sc.outages.iter().map(win).collect(),
        spoofed: sc.jumps.iter().map(|j| win(&j.window)).collect(),
        offline: r.offline_s6.as_ref().map(|o| o.track.as_slice()),
    }
}

/// Every estimate of a replay beside the offline run at the same time (the nearest reference
/// sample within 1/60 s, as the matched figures): CSV with the time since the replay's start,
/// the phase, the daemon's horizontal error and covariance (N, E, NE), and the offline filter's.
pub fn points_csv(r: &FlightReport) -> String {
    let mut s = String::from(
        "t_s,phase,e_n,e_e,var_n,var_e,cov_ne,nees,off_e_n,off_e_e,off_var_n,off_var_e,off_cov_ne,off_nees\n",
    );
    let track = r
        .offline_s6
        .as_ref()
        .map_or(&[][..], |o| o.track.as_slice());
    fn nees(e: &mqnav::frames::Vec3, c: &nalgebra::Matrix2<f64>) -> String {
        mqnav::eval::metrics::horizontal_nees(e, c).map_or(String::new(), |q| format!("{q:.4}"))
    }
    for p in &r.score.points {
        let e = p.estimate - p.reference;
        let c = p.cov_h();
        let _ = write!(
            s,
            "{:.4},{},{:.4},{:.4},{:.4},{:.4},{:.4},{}",
            p.t - r.t0,
            serde_json::to_value(p.phase)
                .ok()
                .and_then(|v| v.as_str().map(String::from))
                .unwrap_or_default(),
            e.x,
            e.y,
            c[(0, 0)],
            c[(1, 1)],
            c[(0, 1)],
            nees(&e, &c)
        );
        let i = track.partition_point(|q| q.t < p.t);
        let near = [i.wrapping_sub(1), i]
            .into_iter()
            .filter_map(|k| track.get(k))
            .filter(|q| (q.t - p.t).abs() <= 1.0 / 60.0)
            .min_by(|a, b| (a.t - p.t).abs().total_cmp(&(b.t - p.t).abs()));
        match near {
            Some(q) => {
                let e = q.estimate - q.reference;
                match &q.cov_h {
                    Some(c) => {
                        let _ = writeln!(
                            s,
                            ",{:.4},{:.4},{:.4},{:.4},{:.4},{}",
                            e.x,
                            e.y,
                            c[(0, 0)],
                            c[(1, 1)],
                            c[(0, 1)],
                            nees(&e, c)
                        );
                    }
                    None => {
                        let _ = writeln!(s, ",{:.4},{:.4},,,,", e.x, e.y);
                    }
                }
            }
            None => s.push_str(",,,,,,\n"),
        }
    }
    s
}
