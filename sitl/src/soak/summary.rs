//! The soak report as text.

use super::*;

/// The printed summary.
pub fn summary(r: &SoakReport) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "soak: {:.2} h of flight ({:.0} s, {} paths × {:.2} loops, joins {:?}) through ONE mqnavd in {:.1} s wall ({:.0}× real time)",
        r.flight_h,
        r.flight_s,
        r.paths,
        r.loops,
        r.joins,
        r.wall_s,
        r.flight_s / r.wall_s.max(1e-9)
    );
    let _ = writeln!(
        s,
        "{:<12} {:>8} {:>8} {:>15} {:>9} {:>8}",
        "fault", "segments", "survived", "estimates", "gap s", "jumps"
    );
    for (k, v) in &r.by_fault {
        let _ = writeln!(
            s,
            "{:<12} {:>8} {:>8} {:>7}/{:<7} {:>9.2} {:>8}",
            k.name(),
            v.segments,
            v.survived,
            v.produced,
            v.expected,
            v.longest_gap_s,
            v.unjustified_jumps
        );
    }
    let _ = writeln!(
        s,
        "faults survived: {} / {} injected; estimates {} / {} expected ({:.1} %)",
        r.faults_survived,
        r.faults_injected,
        r.produced,
        r.expected,
        100.0 * r.produced as f64 / r.expected.max(1) as f64
    );
    let _ = writeln!(
        s,
        "longest gap: {:.2} s overall, {:.2} s outside deliberate outages (link drops, reboots, IMU gaps, GNSS outages)",
        r.longest_gap_s, r.longest_gap_outside_outages_s
    );
    let m = &r.memory;
    let _ = writeln!(
        s,
        "daemon memory (VmRSS): {} kB at start, {} kB at the end, max {} kB, slope {:+.0} kB/h after the first 10 % ({} samples)",
        m.start_kb,
        m.end_kb,
        m.max_kb,
        m.slope_kb_per_h,
        m.samples.len()
    );
    let _ = writeln!(
        s,
        "GNSS: {} fixes sent ({} jumped), {} rejected by the daemon, {} recoveries from dead reckoning ({} losses), {} re-anchorings (reset_counter)",
        r.fixes_sent,
        r.fixes_jumped,
        r.gnss_rejected.map_or("?".into(), |v| v.to_string()),
        r.gnss_recoveries,
        r.gnss_losses,
        r.resets
    );
    let _ = writeln!(
        s,
        "recovery after a GNSS outage or a reboot: worst {} s until the horizontal error is under {} m, worst error within {} s from the first fix after it {} m (dead-reckoning error when it ended, before that fix: worst {} m)",
        r.worst_recovery_s.map_or("–".into(), |v| format!("{v:.1}")),
        super::RECOVERY_BOUND_M,
        super::RECOVERY_WINDOW_S,
        r.worst_error_after_recovery_m.map_or("–".into(), |v| format!("{v:.1}")),
        r.worst_error_at_fault_end_m.map_or("–".into(), |v| format!("{v:.1}")),
    );
    let opt = |v: Option<f64>, prec: usize| v.map_or("–".into(), |v| format!("{v:.prec$}"));
    for (k, v) in r
        .by_fault
        .iter()
        .filter(|(_, v)| v.worst_recovery_s.is_some())
    {
        let _ = writeln!(
            s,
            "  after {}: worst {} s to under {} m, worst error within {} s from the first fix {} m (segment {})",
            k.name(),
            opt(v.worst_recovery_s, 1),
            super::RECOVERY_BOUND_M,
            super::RECOVERY_WINDOW_S,
            opt(v.worst_error_after_m, 1),
            v.worst_error_segment.map_or("–".into(), |i| i.to_string()),
        );
    }
    for g in r
        .segments
        .iter()
        .filter(|g| g.worst_error_after_m.is_some())
    {
        let _ = writeln!(
            s,
            "    {:>4} {:<12} {:<24} error at the end {:>6} m, first fix at +{} s, worst {:>6} m at +{} s, re-anchored at +{} s, under {} m at +{} s",
            g.index,
            g.fault.name(),
            g.path,
            opt(g.error_at_end_m, 1),
            opt(g.fix_back_after_s, 1),
            opt(g.worst_error_after_m, 1),
            opt(g.worst_error_at_s, 1),
            opt(g.reanchored_after_s, 1),
            super::RECOVERY_BOUND_M,
            opt(g.recovery_s, 1),
        );
    }
    let sf = &r.score.safety;
    let _ = writeln!(
        s,
        "output safety: {} unjustified jumps in {} pairs (aided {}, outage {}, spoofed {}), worst step/allowance {:.2}; position withheld {} times",
        sf.unjustified,
        sf.pairs,
        sf.unjustified_aided,
        sf.unjustified_outage,
        sf.unjustified_spoofed,
        sf.worst_ratio,
        r.withheld_statustexts
    );
    let sc = &r.score;
    let _ = writeln!(
        s,
        "errors: aided RMSE {:.2} m (max {:.1}), outage {:.2} m (max {:.1}), spoofed max {:.1} m; link lost {} frames, dropped {}, duplicated {}, reordered {}; {} reboots",
        sc.aided.rmse_m,
        sc.aided.max_m,
        sc.outage.rmse_m,
        sc.outage.max_m,
        sc.spoofed.max_m,
        r.link.lost,
        r.link.dropped_link_down,
        r.link.duplicated,
        r.link.reordered,
        r.reboots
    );
    if !r.daemon_final.is_empty() {
        let keys = [
            "poses",
            "withheld",
            "frames",
            "lost_frames",
            "unsigned_rejected",
        ];
        let f: Vec<String> = keys
            .iter()
            .filter_map(|k| r.daemon_final.get(*k).map(|v| format!("{k}={v}")))
            .collect();
        let _ = writeln!(s, "daemon's final line: {}", f.join(" "));
    }
    s
}
