//! One fault per segment, in turns: the scenario of the whole flight.

use super::*;

/// The whole flight's faults: the scenario's windows, the link's faults from each time on, and
/// each segment's fault with its window (start, end).
pub struct Schedule {
    pub scenario: Scenario,
    pub link: Vec<(f64, LinkFaults)>,
    pub windows: Vec<(FaultKind, f64, f64)>,
}

/// The schedule of one fault per segment, in turns.
pub fn schedule(spans: &[(f64, f64)], kinds: &[FaultKind]) -> Schedule {
    let mut sc = Scenario::clean();
    let mut link = Vec::new();
    let mut windows = Vec::new();
    let mut jumps_done = 0usize;
    for (k, &(start, dur)) in spans.iter().enumerate() {
        let kind = kinds[k % kinds.len()];
        let a = start + (dur / 4.0).min(5.0);
        let room = (start + dur - 2.0 - a).max(0.5);
        let mut lf = LinkFaults::default();
        let win = |d: f64| Window {
            start: a,
            dur: Some(d.min(room)),
        };
        let (from, to) = match kind {
            FaultKind::None => (start, start + dur),
            FaultKind::Loss => {
                lf.loss_pct = 20.0;
                (start, start + dur)
            }
            FaultKind::Jitter => {
                lf.latency_s = 0.020;
                lf.jitter_s = 0.030;
                (start, start + dur)
            }
            FaultKind::Reorder => {
                lf.reorder_pct = 5.0;
                (start, start + dur)
            }
            FaultKind::Duplicate => {
                lf.duplicate_pct = 5.0;
                (start, start + dur)
            }
            FaultKind::ImuGap => {
                let w = win(0.5);
                sc.imu_gaps.push(w);
                (w.start, w.end())
            }
            FaultKind::GnssJump => {
                let long = jumps_done % 2 == 1;
                jumps_done += 1;
                let w = win(if long { 10.0 } else { 2.5 });
                sc.jumps.push(Jump {
                    window: w,
                    offset_m: if long {
                        [0.0, -30.0, 0.0]
                    } else {
                        [30.0, 0.0, 0.0]
                    },
                });
                (w.start, w.end())
            }
            FaultKind::GnssOutage => {
                let w = win(20.0);
                sc.outages.push(w);
                (w.start, w.end())
            }
            FaultKind::Reboot => {
                sc.reboots.push(Reboot {
                    at: a,
                    downtime_s: 1.0,
                });
                (a, a + 1.0)
            }
            FaultKind::LinkDrop => {
                let w = win(2.0);
                sc.link_drops.push(w);
                (w.start, w.end())
            }
        };
        link.push((start, lf));
        windows.push((kind, from, to));
    }
    Schedule {
        scenario: sc,
        link,
        windows,
    }
}
