//! The soak: ONE daemon process flies for hours of (accelerated) flight time while every fault
//! of the harness is switched on in turns, and the harness measures what a long flight does to
//! it: estimates produced against expected, gaps, the daemon's memory over time (VmRSS), GNSS
//! fixes rejected and recoveries, output safety, faults survived.
//!
//! **One continuous flight.** The dataset's paths are replayed back to back as one recording
//! ([`join::concat`]): the autopilot's clock and the IMU stream run on without a break (one IMU period
//! between the last sample of a path and the first of the next), GNSS continues with each path's
//! own PROTOCOL.md noise draw. A recorded path ends where and how it ends, so a join cannot be
//! seamless; two ways to handle it ([`Joins`]):
//!
//! * `continuous` (the default): each path is moved rigidly (rotated about the vertical and
//!   translated) so that it starts where and with the heading the previous one ended, its
//!   reference, fixes and AHRS yaw with it (the IMU's body-frame data are unchanged by a rotation
//!   about the vertical). Position and heading are continuous; what is left is the step in
//!   speed and tilt between one path's end and the next's start (a few m/s), which the IMU does
//!   not show: an unmodelled manoeuvre the filter must absorb through GNSS, as it would a gust.
//!   This is the realistic case: a vehicle never teleports, and the daemon should need no
//!   re-anchoring.
//! * `teleport`: paths keep their own coordinates (each starts at its dataset origin), so at
//!   every join the vehicle jumps to the next start, position, velocity and heading at once. For
//!   the daemon this is a persistent GNSS offset it must refuse and then re-anchor on, telling the
//!   autopilot through reset_counter: a stress test of re-anchoring, counted as resets.
//!
//! **Faults in turns.** Each path is a segment with one fault ([`FaultKind`], cycling through
//! the list; `none` is a clean segment): link loss, latency with jitter, reordering, duplication
//! for the whole segment; an IMU gap, a GNSS jump (alternately short — refused — and long —
//! re-anchored on), a GNSS outage, an autopilot reboot or a link drop a few seconds in. A
//! fault is **survived** when the daemon is still running and answering after it and its
//! estimates resumed within [`RESUME_WITHIN_S`] of the fault's end (for the whole-segment link
//! faults: it kept producing at least half of the expected estimates through it).

use crate::autopilot::Autopilot;
use crate::daemon;
use crate::harness::{self, FlightOptions, Prepared};
use crate::impair::{Impairment, LinkStats};
use crate::recording::Recording;
use crate::runner::{self, ShellStats};
use crate::scenario::{Jump, LinkFaults, Reboot, Scenario, Window};
use crate::score::{self, Score};
use anyhow::{bail, Context, Result};
use mqnav::frames::{wrap_pi, Euler, ImuSample, RefSample, Vec3};
use mqnav::nav::aiding::gnss::GnssFix;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// How consecutive paths are joined (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Joins {
    Continuous,
    Teleport,
}

/// One fault per segment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum FaultKind {
    /// A clean segment.
    None,
    /// 20 % of the frames lost.
    Loss,
    /// 20 ms latency plus up to 30 ms jitter.
    Jitter,
    /// 5 % of the frames swapped with the next.
    Reorder,
    /// 5 % of the frames delivered twice.
    Duplicate,
    /// The IMU stream stops for 0.5 s.
    ImuGap,
    /// The fixes move 30 m: for 2.5 s (to be refused) and, every other time, for 10 s (to be
    /// re-anchored on).
    GnssJump,
    /// No fix for 20 s (or to 2 s before the segment's end).
    GnssOutage,
    /// The autopilot reboots (clock back to 0, 1 s silent, requested streams forgotten).
    Reboot,
    /// The link is down both ways for 2 s, then back.
    LinkDrop,
}

impl FaultKind {
    pub const ALL: [FaultKind; 10] = [
        FaultKind::None,
        FaultKind::Loss,
        FaultKind::Jitter,
        FaultKind::Reorder,
        FaultKind::Duplicate,
        FaultKind::ImuGap,
        FaultKind::GnssJump,
        FaultKind::GnssOutage,
        FaultKind::Reboot,
        FaultKind::LinkDrop,
    ];
    fn whole_segment(self) -> bool {
        matches!(
            self,
            FaultKind::Loss | FaultKind::Jitter | FaultKind::Reorder | FaultKind::Duplicate
        )
    }
    /// Faults during which the daemon cannot produce (nothing arrives, or it must not send).
    fn deliberate_gap(self) -> bool {
        matches!(
            self,
            FaultKind::ImuGap | FaultKind::Reboot | FaultKind::LinkDrop | FaultKind::GnssOutage
        )
    }
    pub fn name(self) -> &'static str {
        match self {
            FaultKind::None => "none",
            FaultKind::Loss => "loss",
            FaultKind::Jitter => "jitter",
            FaultKind::Reorder => "reorder",
            FaultKind::Duplicate => "duplicate",
            FaultKind::ImuGap => "imu-gap",
            FaultKind::GnssJump => "gnss-jump",
            FaultKind::GnssOutage => "gnss-outage",
            FaultKind::Reboot => "reboot",
            FaultKind::LinkDrop => "link-drop",
        }
    }
}

/// Estimates must resume within this long after a fault's end for it to count as survived, s.
pub const RESUME_WITHIN_S: f64 = 5.0;

#[derive(Debug, Clone)]
pub struct SoakOptions {
    /// Daemon, autopilot, timing, GNSS model, draw, output folder (its scenario is ignored).
    pub flight: FlightOptions,
    /// Flight time to reach at least, s.
    pub flight_s: f64,
    pub joins: Joins,
    /// The faults, in turn, one per segment.
    pub faults: Vec<FaultKind>,
    /// Flight time between two memory samples, s.
    pub memory_every_s: f64,
}

/// One segment (a path) of the soak.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Segment {
    pub index: usize,
    pub path: String,
    /// Seconds after the soak's start.
    pub start_s: f64,
    pub dur_s: f64,
    pub fault: FaultKind,
    /// The fault's window (whole-segment faults: the segment).
    pub fault_from_s: f64,
    pub fault_to_s: f64,
    pub produced: u64,
    pub expected: u64,
    pub longest_gap_s: f64,
    /// Seconds from the fault's end to the first estimate after it (None: none came).
    pub resumed_after_s: Option<f64>,
    pub survived: bool,
    pub unjustified_jumps: u64,
    pub max_error_m: f64,
    /// After a GNSS outage or a reboot: from the fault's end until the first estimate with a
    /// horizontal error under [`RECOVERY_BOUND_M`] (None: never in the segment, or no such fault),
    /// and the worst horizontal error within [`RECOVERY_WINDOW_S`] from the first fix the
    /// autopilot sent after the fault's end (`fix_back_after_s`; before it the daemon is still
    /// dead reckoning: that error is `error_at_end_m`).
    pub recovery_s: Option<f64>,
    pub worst_error_after_m: Option<f64>,
    /// After a GNSS outage or a reboot, what the recovery started from and how it went: the
    /// horizontal error of the first estimate after the fault's end, when in the window the
    /// worst error was (s after the end), and the first reset_counter change (a re-anchoring) in
    /// the window (s after the end; None: the fixes were fused, or refused throughout).
    pub error_at_end_m: Option<f64>,
    pub worst_error_at_s: Option<f64>,
    pub reanchored_after_s: Option<f64>,
    /// The first fix the autopilot sent after the fault's end, s after the end.
    pub fix_back_after_s: Option<f64>,
}

/// The horizontal error an estimate is back under when it has recovered, m.
pub const RECOVERY_BOUND_M: f64 = 5.0;
/// The window after an outage or reboot over which the worst error is reported, s (issue 11's
/// target: ≤ 20 m within 10 s), from the first fix sent after the fault's end.
pub const RECOVERY_WINDOW_S: f64 = 10.0;

/// A fault after which the estimate must recover onto GNSS.
fn needs_recovery(kind: FaultKind) -> bool {
    matches!(kind, FaultKind::GnssOutage | FaultKind::Reboot)
}

/// A memory sample of the daemon.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct MemorySample {
    pub flight_s: f64,
    pub wall_s: f64,
    pub rss_kb: u64,
}

#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Memory {
    pub start_kb: u64,
    pub end_kb: u64,
    pub max_kb: u64,
    /// Least-squares slope of VmRSS over flight time after the first 10 % of the flight (the
    /// warm-up: allocator pools, the network's buffers), kB per hour of flight.
    pub slope_kb_per_h: f64,
    pub samples: Vec<MemorySample>,
}

/// Per fault kind.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct KindSummary {
    pub segments: u64,
    pub survived: u64,
    pub produced: u64,
    pub expected: u64,
    pub longest_gap_s: f64,
    pub unjustified_jumps: u64,
    /// After a GNSS outage or a reboot: the worst of the segments' recovery times (a fault never
    /// recovered from counts as its segment's remaining time) and of their worst errors within
    /// [`RECOVERY_WINDOW_S`], with the segment that had it (issue 11 item 5).
    pub worst_recovery_s: Option<f64>,
    pub worst_error_after_m: Option<f64>,
    pub worst_error_segment: Option<usize>,
}

/// A stretch without estimates longer than [`GAP_REPORT_S`].
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Gap {
    pub from_s: f64,
    pub dur_s: f64,
    pub segment: usize,
    pub fault: FaultKind,
    /// Overlaps a deliberate outage (link drop, reboot, IMU gap, GNSS outage).
    pub deliberate: bool,
}

pub const GAP_REPORT_S: f64 = 0.2;

#[derive(Debug, Clone, serde::Serialize)]
pub struct SoakReport {
    pub joins: Joins,
    pub flight_s: f64,
    pub flight_h: f64,
    pub wall_s: f64,
    pub paths: usize,
    pub loops: f64,
    pub segments: Vec<Segment>,
    pub by_fault: BTreeMap<FaultKind, KindSummary>,
    pub faults_injected: u64,
    pub faults_survived: u64,
    pub produced: u64,
    pub expected: u64,
    pub longest_gap_s: f64,
    /// Outside deliberate outages (link drops, reboots, IMU gaps, GNSS outages).
    pub longest_gap_outside_outages_s: f64,
    pub gaps: Vec<Gap>,
    pub memory: Memory,
    pub fixes_sent: u64,
    pub fixes_jumped: u64,
    /// From the daemon's last health line (`rejected=`).
    pub gnss_rejected: Option<u64>,
    /// STATUSTEXT "GNSS recovered" (dead reckoning → GNSS-aided) and "GNSS lost".
    pub gnss_recoveries: u64,
    pub gnss_losses: u64,
    /// reset_counter changes (deliberate re-anchorings) seen in the output.
    pub resets: u64,
    /// The worst of the segments' recovery times and errors after an outage or a reboot
    /// (a fault never recovered from counts as its segment's remaining time).
    pub worst_recovery_s: Option<f64>,
    pub worst_error_after_recovery_m: Option<f64>,
    /// The worst horizontal error when the fault ended (the first estimate after its end, before
    /// any fix: the outage's dead reckoning, not the recovery).
    pub worst_error_at_fault_end_m: Option<f64>,
    pub withheld_statustexts: u64,
    pub statustexts: BTreeMap<String, u64>,
    pub daemon_health: BTreeMap<String, String>,
    pub daemon_final: BTreeMap<String, String>,
    pub daemon_log: Option<PathBuf>,
    pub score: Score,
    pub link: LinkStats,
    pub shell: ShellStats,
    pub reboots: u64,
}

mod join;
mod run;
mod schedule;
mod summary;

pub use join::{concat, BRIDGE_S};
pub use run::run;
pub use schedule::{schedule, Schedule};
pub use summary::summary;
