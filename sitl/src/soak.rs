//! The soak: ONE daemon process flies for hours of (accelerated) flight time while every fault
//! of the harness is switched on in turns, and the harness measures what a long flight does to
//! it: estimates produced against expected, gaps, the daemon's memory over time (VmRSS), GNSS
//! fixes rejected and recoveries, output safety, faults survived.
//!
//! **One continuous flight.** The dataset's paths are replayed back to back as one recording
//! ([`concat`]): the autopilot's clock and the IMU stream run on without a break (one IMU period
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

/// Length of the synthesised manoeuvre between two paths (`continuous` joins), s.
pub const BRIDGE_S: f64 = 3.0;

/// Several recordings as one flight (module docs), and each path's segment (start, duration),
/// seconds after the flight's start (a segment includes the bridge that leads into it).
/// `parts` must be non-empty.
pub fn concat(parts: &[Recording], joins: Joins) -> (Recording, Vec<(f64, f64)>) {
    let dt = 1.0 / parts[0].rate_hz();
    let origin = mqnav::earth::Origin::protocol_default();
    let g = mqnav::earth::gravity(origin.geo.lat, origin.geo.h);
    let mut out = parts[0].clone();
    out.path = format!("soak of {} paths", parts.len());
    out.samples.clear();
    out.attitude.clear();
    out.reference.clear();
    out.fixes.clear();
    let t_start = parts[0].t0;
    let mut spans = Vec::new();
    let mut cursor = parts[0].t0;
    // The previous path's end: time, position, velocity, attitude (as sent), in the flight's frame.
    let mut prev: Option<(f64, Vec3, Vec3, Euler)> = None;
    for (k, p) in parts.iter().enumerate() {
        let start_att = p.attitude.first().copied().unwrap_or_default();
        let start_pos = p.position(p.t0).unwrap_or_else(Vec3::zeros);
        let start_vel = p.velocity(p.t0).unwrap_or_else(Vec3::zeros);
        let mut seg_start = cursor;
        let (rot, from, to) = match (joins, prev) {
            (Joins::Continuous, Some((t_a, p1, v1, att1))) => {
                // Rotate the next path to the heading the last one ended with, and place its
                // start where a smooth manoeuvre of BRIDGE_S from the last end takes it.
                let rot = wrap_pi(att1.yaw - start_att.yaw);
                let (c, s) = (rot.cos(), rot.sin());
                let v2 = Vec3::new(
                    c * start_vel.x - s * start_vel.y,
                    s * start_vel.x + c * start_vel.y,
                    start_vel.z,
                );
                let p2 = p1 + (v1 + v2) * (0.5 * BRIDGE_S);
                let att2 = Euler {
                    yaw: wrap_pi(start_att.yaw + rot),
                    ..start_att
                };
                let seed = format!("mqnav-sitl/soak-bridge/{k}");
                let h_acc = p.fixes.first().map_or(3.0, |f| f.h_acc);
                let v_acc = p.fixes.first().map_or(5.0, |f| f.v_acc);
                bridge(
                    &mut out,
                    (t_a, p1, v1, att1),
                    (p2, v2, att2),
                    g,
                    &seed,
                    (h_acc, v_acc),
                );
                seg_start = t_a + dt;
                cursor = t_a + BRIDGE_S;
                (rot, start_pos, p2)
            }
            _ => (0.0, Vec3::zeros(), Vec3::zeros()),
        };
        let off = cursor - p.t0;
        let (c, s) = (rot.cos(), rot.sin());
        let rotate = |d: Vec3| Vec3::new(c * d.x - s * d.y, s * d.x + c * d.y, d.z);
        let tf = |v: Vec3| rotate(v - from) + to;
        out.samples.extend(p.samples.iter().map(|x| {
            let mut x = *x;
            x.t += off;
            x
        }));
        out.attitude.extend(p.attitude.iter().map(|a| {
            let mut a = *a;
            a.yaw = wrap_pi(a.yaw + rot);
            a
        }));
        // The reference inside [t0, t_end], with exact samples at both ends so that nothing is
        // interpolated across a join.
        let mut refs: Vec<RefSample> = Vec::new();
        let at = |t: f64| {
            p.position(t).map(|x| RefSample {
                t,
                p_n: x,
                att: None,
            })
        };
        refs.extend(at(p.t0));
        refs.extend(
            p.reference
                .iter()
                .filter(|r| r.t > p.t0 + 1e-6 && r.t < p.t_end - 1e-6)
                .copied(),
        );
        refs.extend(at(p.t_end));
        out.reference.extend(refs.into_iter().map(|mut r| {
            r.t += off;
            r.p_n = tf(r.p_n);
            if let Some(a) = &mut r.att {
                a.yaw = wrap_pi(a.yaw + rot);
            }
            r
        }));
        // Fixes, but none in the last 0.2 s (their velocity would straddle the join).
        out.fixes.extend(
            p.fixes
                .iter()
                .filter(|f| f.t <= p.t_end - 0.2)
                .map(|f| GnssFix {
                    t: f.t + off,
                    p_n: tf(f.p_n),
                    ..*f
                }),
        );
        let end_pos = tf(p.position(p.t_end).unwrap_or_else(Vec3::zeros));
        let end_vel = rotate(p.velocity(p.t_end).unwrap_or_else(Vec3::zeros));
        let mut end_att = p.attitude.last().copied().unwrap_or_default();
        end_att.yaw = wrap_pi(end_att.yaw + rot);
        let t_a = p.t_end + off;
        prev = Some((t_a, end_pos, end_vel, end_att));
        spans.push((seg_start - t_start, t_a - seg_start));
        cursor = t_a + dt;
    }
    out.t_end = out.samples.last().map_or(out.t0, |s| s.t);
    (out, spans)
}

/// A smooth manoeuvre from one path's end (time t_a, position, velocity, attitude) to the next
/// one's start BRIDGE_S later: position a cubic Hermite curve, attitude a slerp with zero rate
/// at both ends; the IMU samples are what a perfect IMU would measure along it (specific force
/// C_n^b·(a − g), body rates from the attitude's derivative; no Earth rate, no bias), the
/// reference is the curve, and the fixes (whole seconds of the bridge) carry the receiver's
/// noise.
fn bridge(
    out: &mut Recording,
    (t_a, p1, v1, att1): (f64, Vec3, Vec3, Euler),
    (p2, v2, att2): (Vec3, Vec3, Euler),
    g: f64,
    seed: &str,
    (h_acc, v_acc): (f64, f64),
) {
    let dt = 1.0 / out.rate_hz();
    let big_t = BRIDGE_S;
    let (q1, q2) = (att1.to_quat(), att2.to_quat());
    let pos = |s: f64| {
        let (s2, s3) = (s * s, s * s * s);
        p1 * (2.0 * s3 - 3.0 * s2 + 1.0)
            + v1 * (big_t * (s3 - 2.0 * s2 + s))
            + p2 * (-2.0 * s3 + 3.0 * s2)
            + v2 * (big_t * (s3 - s2))
    };
    let acc = |s: f64| {
        (p1 * (12.0 * s - 6.0)
            + v1 * (big_t * (6.0 * s - 4.0))
            + p2 * (-12.0 * s + 6.0)
            + v2 * (big_t * (6.0 * s - 2.0)))
            / (big_t * big_t)
    };
    let att = |s: f64| {
        let s = s.clamp(0.0, 1.0);
        let w = 3.0 * s * s - 2.0 * s * s * s;
        q1.try_slerp(&q2, w, 1e-9).unwrap_or(q1)
    };
    let n = (big_t / dt).round() as usize;
    for i in 1..n {
        let t = t_a + i as f64 * dt;
        let s = (t - t_a) / big_t;
        let q = att(s);
        let h = 0.25 * dt / big_t;
        let dq = att(s - h).inverse() * att(s + h);
        let w_b = dq.scaled_axis() / (2.0 * h * big_t);
        let f_b = q.inverse() * (acc(s) - Vec3::new(0.0, 0.0, g));
        out.samples.push(ImuSample { t, f_b, w_b });
        out.attitude.push(Euler::from_quat(&q));
    }
    let steps = (big_t / 0.1).round() as usize;
    for j in 1..steps {
        let t = t_a + j as f64 * 0.1;
        out.reference.push(RefSample {
            t,
            p_n: pos(j as f64 * 0.1 / big_t),
            att: None,
        });
    }
    let mut rng = mqnav::eval::gnss_sim::NoiseStream::from_seed_string(seed);
    for j in 1..(big_t.round() as usize) {
        let t = t_a + j as f64;
        let noise = Vec3::new(
            h_acc * rng.normal(),
            h_acc * rng.normal(),
            v_acc * rng.normal(),
        );
        out.fixes.push(GnssFix {
            t,
            p_n: pos(j as f64 / big_t) + noise,
            h_acc,
            v_acc,
        });
    }
}

/// The schedule: the scenario (windows), the link's fault schedule, and each segment's fault
/// window.
pub fn schedule(
    spans: &[(f64, f64)],
    kinds: &[FaultKind],
) -> (Scenario, Vec<(f64, LinkFaults)>, Vec<(FaultKind, f64, f64)>) {
    let mut sc = Scenario {
        outages: vec![],
        ..Default::default()
    };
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
    (sc, link, windows)
}

fn slope_per_h(samples: &[MemorySample], from_s: f64) -> f64 {
    let pts: Vec<(f64, f64)> = samples
        .iter()
        .filter(|s| s.flight_s >= from_s)
        .map(|s| (s.flight_s / 3600.0, s.rss_kb as f64))
        .collect();
    if pts.len() < 2 {
        return 0.0;
    }
    let n = pts.len() as f64;
    let mx = pts.iter().map(|p| p.0).sum::<f64>() / n;
    let my = pts.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    if sxx > 0.0 {
        sxy / sxx
    } else {
        0.0
    }
}

/// Run the soak over `paths` (each with its IMU index): one daemon, one flight.
pub fn run(
    paths: &[(&mqnav::dataset::FlightPath, usize)],
    o: &SoakOptions,
    progress: runner::Progress<'_>,
) -> Result<SoakReport> {
    if paths.is_empty() {
        bail!("no paths to soak");
    }
    if o.faults.is_empty() {
        bail!("no faults to cycle through (use `none` for clean segments)");
    }
    let started = Instant::now();
    let mut one_loop = Vec::new();
    for &(p, i) in paths {
        one_loop
            .push(Recording::new(p, i, &o.flight.gnss, o.flight.draw).map_err(anyhow::Error::msg)?);
    }
    let loop_s: f64 = one_loop.iter().map(|r| r.t_end - r.t0).sum();
    if !(loop_s > 1.0) {
        bail!("the selected paths hold no flight");
    }
    let mut parts = Vec::new();
    let mut total = 0.0;
    while total < o.flight_s {
        for r in &one_loop {
            if total >= o.flight_s {
                break;
            }
            total += r.t_end - r.t0;
            parts.push(r.clone());
        }
    }
    let names: Vec<String> = parts.iter().map(|r| r.path.clone()).collect();
    let (rec, sp) = concat(&parts, o.joins);
    let rec = Arc::new(rec);
    drop(parts);
    let (mut sc, link_schedule, windows) = schedule(&sp, &o.faults);
    sc.seed = o.flight.scenario.seed;
    sc.validate().map_err(anyhow::Error::msg)?;

    let mut fo = o.flight.clone();
    fo.scenario = sc.clone();
    let Prepared {
        mut daemon, addr, ..
    } = harness::prepare_daemon(&fo, "soak", rec.platform, rec.imu)?;
    let pid = daemon.as_ref().map(|d| d.pid());
    let seed = format!("mqnav-sitl/soak/{}/{}", rec.imu, sc.seed);
    let link = Impairment::new(LinkFaults::default(), &sc.link_drops, rec.t0, &seed)
        .with_schedule(rec.t0, &link_schedule);
    let mut ap = Autopilot::new(fo.autopilot, &rec, &sc);

    let mem: Mutex<(Vec<MemorySample>, f64)> = Mutex::new((Vec::new(), 0.0));
    let sample = |flight_s: f64| {
        if let Some(kb) = pid.and_then(daemon::rss_kb) {
            mem.lock().expect("not poisoned").0.push(MemorySample {
                flight_s,
                wall_s: started.elapsed().as_secs_f64(),
                rss_kb: kb,
            });
        }
    };
    let every = o.memory_every_s.max(1.0);
    let sampler = |done: f64, tot: f64| {
        progress(done, tot);
        let due = {
            let mut m = mem.lock().expect("not poisoned");
            if done >= m.1 {
                m.1 = done + every;
                true
            } else {
                false
            }
        };
        if due {
            sample(done);
        }
    };
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let result = rt.block_on(runner::run(&mut ap, link, addr, fo.run, None, &sampler));
    let result = result.map_err(|e| daemon::Daemon::explain(daemon.as_mut(), e))?;
    // The final sample, and a fresh health line (the daemon writes one every
    // health.interval_s of its wall clock) before stopping it.
    sample(rec.t_end - rec.t0);
    std::thread::sleep(std::time::Duration::from_secs_f64(
        fo.health_interval_s.clamp(0.0, 5.0) + 0.3,
    ));
    if let Some(d) = &mut daemon {
        if let Some(why) = d.exited() {
            bail!("mqnavd exited during the soak: {why}");
        }
        d.stop();
    }
    let wall_s = started.elapsed().as_secs_f64();
    let log = daemon.as_ref().map(|d| d.log.clone());
    let daemon_health = log
        .as_ref()
        .and_then(|l| daemon::log_fields(l, "mode="))
        .unwrap_or_default();
    let daemon_final = log
        .as_ref()
        .and_then(|l| daemon::log_fields(l, "mqnavd stopped"))
        .unwrap_or_default();
    let gnss_rejected = daemon_health
        .get("rejected")
        .and_then(|v| v.parse::<u64>().ok());

    let estimates = result.observed.scored();
    let score = score::score(
        &rec,
        &sc,
        ap.boots(),
        ap.stats().first_fix_t,
        &estimates,
        fo.output_rate_hz,
    );

    // Per segment.
    let times: Vec<f64> = score.points.iter().map(|p| p.t - rec.t0).collect();
    let count_in = |a: f64, b: f64| {
        (times.partition_point(|&t| t < b) - times.partition_point(|&t| t < a)) as u64
    };
    let first_fix = ap.stats().first_fix_t.map_or(0.0, |t| t - rec.t0);
    let mut segments = Vec::new();
    let mut gaps = Vec::new();
    let mut edges = vec![first_fix];
    edges.extend(times.iter().copied().filter(|&t| t >= first_fix));
    edges.push(rec.t_end - rec.t0);
    let seg_of = |t: f64| sp.partition_point(|s| s.0 <= t).saturating_sub(1);
    for w in edges.windows(2) {
        let d = w[1] - w[0];
        if d > GAP_REPORT_S {
            let k = seg_of(w[0]);
            let deliberate = windows.iter().any(|&(kind, a, b)| {
                kind.deliberate_gap() && w[0] < b + RESUME_WITHIN_S && w[1] > a
            });
            gaps.push(Gap {
                from_s: w[0],
                dur_s: d,
                segment: k,
                fault: windows[k].0,
                deliberate,
            });
        }
    }
    for (k, (&(start, dur), &(kind, from, to))) in sp.iter().zip(&windows).enumerate() {
        let end = start + dur;
        let ready = first_fix.max(start);
        let expected = if end > ready {
            ((end - ready) * fo.output_rate_hz).floor() as u64
        } else {
            0
        };
        let produced = count_in(start, end + 1e-9);
        let longest_gap_s = gaps
            .iter()
            .filter(|g| g.segment == k)
            .map(|g| g.dur_s)
            .fold(0.0, f64::max);
        let resumed_after_s = times
            .get(times.partition_point(|&t| t < to))
            .map(|t| t - to);
        // Still producing at (or within a second of) the segment's end.
        let alive_later = times.last().is_some_and(|&t| t >= to - 1.0);
        let survived = if kind.whole_segment() || kind == FaultKind::None {
            2 * produced >= expected && alive_later
        } else {
            resumed_after_s.is_some_and(|r| r <= RESUME_WITHIN_S)
        };
        let pts = &score.points
            [times.partition_point(|&t| t < start)..times.partition_point(|&t| t < end + 1e-9)];
        let max_error_m = pts
            .iter()
            .map(|p| (p.estimate - p.reference).norm())
            .fold(0.0, f64::max);
        // Unjustified jumps inside the segment, counted afresh over its points.
        let unjustified_jumps = score::safety(&rec, pts).unjustified;
        segments.push(Segment {
            index: k,
            path: names[k].clone(),
            start_s: start,
            dur_s: dur,
            fault: kind,
            fault_from_s: from,
            fault_to_s: to,
            produced,
            expected,
            longest_gap_s,
            resumed_after_s,
            survived,
            unjustified_jumps,
            max_error_m,
        });
    }
    let mut by_fault: BTreeMap<FaultKind, KindSummary> = BTreeMap::new();
    for s in &segments {
        let e = by_fault.entry(s.fault).or_default();
        e.segments += 1;
        e.survived += u64::from(s.survived);
        e.produced += s.produced;
        e.expected += s.expected;
        e.longest_gap_s = e.longest_gap_s.max(s.longest_gap_s);
        e.unjustified_jumps += s.unjustified_jumps;
    }
    let injected: Vec<&Segment> = segments
        .iter()
        .filter(|s| s.fault != FaultKind::None)
        .collect();
    let mut statustexts: BTreeMap<String, u64> = BTreeMap::new();
    for (_, t) in &result.observed.statustexts {
        // "position withheld, sigma 51 m > 50 m" and the like, without their numbers.
        let key: String = t.split(", sigma").next().unwrap_or(t).trim().to_string();
        *statustexts.entry(key).or_default() += 1;
    }
    let count_text = |needle: &str| {
        result
            .observed
            .statustexts
            .iter()
            .filter(|t| t.1.contains(needle))
            .count() as u64
    };
    let mut m = mem.into_inner().expect("not poisoned").0;
    m.sort_by(|a, b| a.flight_s.total_cmp(&b.flight_s));
    let flight_s = rec.t_end - rec.t0;
    let memory = Memory {
        start_kb: m.first().map_or(0, |s| s.rss_kb),
        end_kb: m.last().map_or(0, |s| s.rss_kb),
        max_kb: m.iter().map(|s| s.rss_kb).max().unwrap_or(0),
        slope_kb_per_h: slope_per_h(&m, 0.1 * flight_s),
        samples: m,
    };
    let longest_gap_outside_outages_s = gaps
        .iter()
        .filter(|g| !g.deliberate)
        .map(|g| g.dur_s)
        .fold(0.0, f64::max);
    let a = ap.stats();
    Ok(SoakReport {
        joins: o.joins,
        flight_s,
        flight_h: flight_s / 3600.0,
        wall_s,
        paths: paths.len(),
        loops: flight_s / loop_s,
        by_fault,
        faults_injected: injected.len() as u64,
        faults_survived: injected.iter().filter(|s| s.survived).count() as u64,
        produced: score.coverage.produced,
        expected: score.coverage.expected,
        longest_gap_s: score.coverage.longest_gap_s,
        longest_gap_outside_outages_s,
        gaps,
        memory,
        fixes_sent: a.fixes.len() as u64,
        fixes_jumped: a.fixes.iter().filter(|f| f.jumped).count() as u64,
        gnss_rejected,
        gnss_recoveries: count_text("GNSS recovered"),
        gnss_losses: count_text("GNSS lost"),
        resets: score.coverage.reset_counter_changes,
        withheld_statustexts: count_text("position withheld"),
        statustexts,
        daemon_health,
        daemon_final,
        daemon_log: log,
        reboots: a.reboots,
        segments,
        score,
        link: result.link,
        shell: result.shell,
    })
}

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

#[cfg(test)]
mod tests {
    use super::*;
    use mqnav::nav::aiding::gnss::GnssModel;
    use mqnav_sim::flights::synthetic_path;

    #[test]
    fn continuous_joins_keep_the_clock_position_and_heading_through_a_bridge() {
        let r = Recording::new(&synthetic_path(true), 0, &GnssModel::default(), 0).unwrap();
        let (c, sp) = concat(&[r.clone(), r.clone()], Joins::Continuous);
        let dt = 1.0 / 120.0;
        assert_eq!(c.samples.len(), 2 * r.samples.len() + 359);
        assert!(c
            .samples
            .windows(2)
            .all(|w| (w[1].t - w[0].t - dt).abs() < 1e-9));
        // The second path starts where the bridge from the first's end (40 m north, 2 m/s
        // north) takes it in 3 s: 46 m north, heading on (the rotation is 0).
        let join = r.t_end + BRIDGE_S;
        let p = c.position(join).unwrap();
        assert!((p - Vec3::new(46.0, 0.0, 0.0)).norm() < 1e-6, "{p}");
        let q = c.position(join + 5.0).unwrap();
        assert!((q - Vec3::new(56.0, 0.0, 0.0)).norm() < 1e-6, "{q}");
        // The bridge's IMU: straight and level at constant speed, a perfect IMU reads −g on z
        // (the slerp between two equal attitudes is constant) and no rotation.
        let b = c.samples[r.samples.len() + 100];
        assert!(
            (b.f_b.z + 9.79).abs() < 0.02 && b.f_b.xy().norm() < 1e-6,
            "{b:?}"
        );
        assert!(b.w_b.norm() < 1e-9);
        // Fixes: a path's last (at t_end) is dropped, two fall in the bridge.
        assert_eq!(c.fixes.len(), 2 * (r.fixes.len() - 1) + 2);
        assert!(c.fixes.windows(2).all(|w| w[1].t > w[0].t));
        assert_eq!(sp.len(), 2);
        assert!((sp[1].0 - (r.t_end - r.t0 + dt)).abs() < 1e-9);
        assert!((sp[1].1 - (BRIDGE_S - dt + r.t_end - r.t0)).abs() < 1e-9);
        let (t, _) = concat(&[r.clone(), r.clone()], Joins::Teleport);
        assert!((t.position(r.t_end + dt).unwrap()).norm() < 1e-6);
        // The windows: one fault per segment, cycling.
        let sp = vec![(0.0, 20.0), (20.0, 20.0), (40.0, 20.0)];
        let (sc, link, w) = schedule(&sp, &[FaultKind::Loss, FaultKind::GnssOutage]);
        assert_eq!(link.len(), 3);
        assert_eq!(link[0].1.loss_pct, 20.0);
        assert_eq!(link[1].1, LinkFaults::default());
        assert_eq!(sc.outages.len(), 1);
        assert_eq!(w[2].0, FaultKind::Loss);
        let o = sc.outages[0];
        assert!(o.start > sp[1].0 && o.end() <= sp[1].0 + sp[1].1 - 2.0 + 1e-9);
    }
}
