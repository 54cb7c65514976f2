//! A flight from a tlog (the daemon's own recordings, [`super::tlog`]): the autopilot's IMU
//! (RAW_IMU or HIGHRES_IMU, resampled onto the network's grid by the daemon's own
//! [`InputDecoder`]), GPS_RAW_INT fixes with their velocity, the barometer and ATTITUDE, on the
//! IMU's boot clock, cut into parts where the clock jumps back (a reboot) and smoothed
//! ([`crate::nav::smoother`]) into labelled windows. Every defect is counted and named: damaged
//! records, a part without GNSS, without a barometer or without attitude, an IMU far from the
//! grid's rate, clock jumps; IMU gaps split the smoother's chain inside a part.

use super::decode::{Input, InputConfig, InputDecoder};
use super::tlog::TlogReader;
use crate::earth::Origin;
use crate::frames::{Euler, ImuSample, Vec3};
use crate::nav::aiding::baro::BaroSample;
use crate::nav::aiding::gnss::{GnssFix, GnssVelocity};
use crate::nav::config::EstimatorConfig;
use crate::nav::imu_shift;
use crate::nav::ins::NavState;
use crate::nav::navigator::{Navigator, NavigatorConfig, NetworkUse};
use crate::nav::smoother::{self, is_window_end, Flight, Smoothed};
use std::collections::BTreeMap;
use std::io::Read;

/// A clock step back larger than this is a reboot, s.
const REBOOT_STEP_S: f64 = 1.0;
/// A raw IMU rate below this fraction of the grid's is refused (interpolation would invent it).
const MIN_RATE_FRACTION: f64 = 0.5;

/// One stretch of the log on one continuous autopilot clock.
#[derive(Debug, Clone, Default)]
pub struct Part {
    pub samples: Vec<ImuSample>,
    /// Fixes in the tangent plane at the first fix, and that origin.
    pub fixes: Vec<GnssFix>,
    pub origin: Option<Origin>,
    pub baro: Vec<BaroSample>,
    /// (time, attitude) from ATTITUDE, stamped with the latest IMU time.
    pub attitude: Vec<(f64, Euler)>,
    /// Raw IMU messages in this part.
    pub raw_imu: u64,
}

/// A tlog read into parts.
#[derive(Debug, Clone, Default)]
pub struct LoggedFlight {
    pub parts: Vec<Part>,
    pub damaged_records: u64,
    pub clock_jumps: u64,
}

/// Read a tlog file: ArduPilot's RAW_IMU and SCALED_PRESSURE, or, where the log has no RAW_IMU,
/// PX4's HIGHRES_IMU for both.
pub fn read_tlog_file(file: &std::path::Path) -> std::io::Result<LoggedFlight> {
    let open = || std::fs::File::open(file).map(std::io::BufReader::new);
    let log = read_tlog(open()?, InputConfig::default());
    if log.parts.iter().any(|p| !p.samples.is_empty()) {
        return Ok(log);
    }
    let px4 = InputConfig {
        imu_source: super::decode::ImuSource::HighresImu,
        baro_source: super::decode::BaroSource::HighresImu,
        ..InputConfig::default()
    };
    Ok(read_tlog(open()?, px4))
}

/// Read a tlog (any `Read`) with the daemon's input configuration.
pub fn read_tlog<R: Read>(src: R, cfg: InputConfig) -> LoggedFlight {
    let mut reader = TlogReader::new(src);
    let mut dec = InputDecoder::new(cfg);
    let mut out = LoggedFlight::default();
    let mut part = Part::default();
    let mut last_imu = f64::NEG_INFINITY;
    let mut imu_msgs = 0u64;
    for rec in reader.by_ref() {
        let Ok(rec) = rec else {
            out.damaged_records += 1;
            continue;
        };
        let Ok(msg) = rec.message else { continue };
        let Ok(sysid) = u8::try_from(rec.frame.system_id) else {
            continue;
        };
        for input in dec.on_message(sysid, rec.frame.component_id, &msg) {
            match input {
                Input::Imu(v) => {
                    for s in v {
                        if s.t < last_imu - REBOOT_STEP_S {
                            out.clock_jumps += 1;
                            out.parts.push(std::mem::take(&mut part));
                        } else if s.t <= last_imu {
                            continue;
                        }
                        last_imu = s.t;
                        part.samples.push(s);
                    }
                }
                Input::Gnss { fix, time_s } => {
                    // ArduPilot stamps GPS_RAW_INT on the boot clock; a UNIX time (PX4) is not
                    // on the IMU's: the arrival (latest IMU sample) stands in.
                    let t = if (time_s - last_imu).abs() < 5.0 {
                        time_s
                    } else {
                        last_imu
                    };
                    if !t.is_finite() {
                        continue;
                    }
                    let o = *part.origin.get_or_insert_with(|| Origin::new(fix.pos));
                    let vel = fix.vel_n.zip(fix.vel_acc).map(|(v_n, sigma)| GnssVelocity {
                        v_n,
                        sigma_ne: sigma,
                        sigma_d: None,
                    });
                    part.fixes.push(GnssFix {
                        t,
                        p_n: o.to_ned(&fix.pos),
                        h_acc: fix.h_acc,
                        v_acc: fix.v_acc,
                        vel,
                    });
                }
                Input::Baro { raw_t, alt_m } => part.baro.push(BaroSample { t: raw_t, alt_m }),
                Input::Attitude { roll, pitch, yaw } if last_imu.is_finite() => {
                    part.attitude.push((last_imu, Euler { roll, pitch, yaw }));
                }
                _ => {}
            }
        }
        let n = dec.stats().imu_messages;
        part.raw_imu += n - imu_msgs;
        imu_msgs = n;
    }
    out.damaged_records += reader.stats().corrupt_stretches + reader.stats().truncated;
    out.parts.push(part);
    out.parts.retain(|p| !p.samples.is_empty());
    for p in &mut out.parts {
        p.fixes.sort_by(|a, b| a.t.total_cmp(&b.t));
        p.baro.sort_by(|a, b| a.t.total_cmp(&b.t));
    }
    out
}

/// A smoothed part of a log.
#[derive(Debug, Clone)]
pub struct SmoothedPart {
    /// Index into [`LoggedFlight::parts`].
    pub part: usize,
    pub smoothed: Smoothed,
    /// The IMU's shift against the receiver the part was smoothed with, samples
    /// ([`imu_shift::search`]).
    pub imu_shift_samples: i64,
}

/// The smoothed parts of a logged flight, the windows refused before smoothing (a whole part's
/// span) by reason, and notes on the log (no barometer, damaged records, reboots, breaks).
/// Label the windows with [`Smoothed::labeller`].
#[derive(Debug, Clone, Default)]
pub struct SmoothedLog {
    pub parts: Vec<SmoothedPart>,
    pub dropped: BTreeMap<String, u64>,
    pub notes: Vec<String>,
}

/// What one part is smoothed from: its IMU from sample `k0`, the initial state, the fixes and
/// barometer after it, and the configuration.
struct PartRun<'a> {
    samples: &'a [ImuSample],
    k0: usize,
    init: NavState,
    fixes: &'a [GnssFix],
    baro: &'a [BaroSample],
    est: &'a EstimatorConfig,
    ncfg: NavigatorConfig,
    origin: Origin,
}

impl PartRun<'_> {
    /// Smoothed with the IMU shifted by `shift` samples ([`imu_shift::shifted`]) over the first
    /// `span_s` seconds, nodes at the window ends of `stride`.
    fn smooth(&self, shift: i64, span_s: f64, stride: usize) -> Smoothed {
        let t_end = self.init.t + span_s;
        let n = self.samples.partition_point(|s| s.t <= t_end + 1e-9);
        let (idx, samples) = imu_shift::shifted(self.samples, self.k0, n, shift);
        let until = |t: f64| t <= t_end + 1e-9;
        let fixes = &self.fixes[..self.fixes.partition_point(|f| until(f.t))];
        let baro = &self.baro[..self.baro.partition_point(|b| until(b.t))];
        let mut nav = Navigator::new(self.ncfg, *self.est, self.origin, None, None);
        nav.initialise(self.init);
        smoother::smooth_flight(
            nav,
            Flight {
                samples: &samples,
                fixes,
                baro,
                // A tlog says nothing of where the receiver's antenna is.
                lever_arm: crate::frames::Vec3::zeros(),
            },
            |i| is_window_end(idx[i], stride),
        )
    }
}

/// Smooth every part of the log, with nodes at the ends of the windows of this stride.
pub fn smooth_log(
    log: &LoggedFlight,
    stride: usize,
    rate_hz: f64,
    estimator: &EstimatorConfig,
    navigator: &NavigatorConfig,
) -> SmoothedLog {
    let mut out = SmoothedLog::default();
    if log.damaged_records > 0 {
        out.notes
            .push(format!("{} damaged records skipped", log.damaged_records));
    }
    if log.clock_jumps > 0 {
        out.notes.push(format!(
            "{} autopilot clock jumps (reboots): {} parts smoothed apart",
            log.clock_jumps,
            log.parts.len()
        ));
    }
    let est = smoother::label_estimator(estimator);
    let mut ncfg = *navigator;
    ncfg.network_use = NetworkUse::Off;
    for (k, p) in log.parts.iter().enumerate() {
        let span_windows = (p.samples.len() / stride.max(1)) as u64;
        let mut refuse = |why: String| {
            *out.dropped.entry(why).or_default() += span_windows;
        };
        let dur = p.samples.last().map_or(0.0, |s| s.t) - p.samples[0].t;
        let raw_rate = p.raw_imu as f64 / dur.max(1e-9);
        if raw_rate < MIN_RATE_FRACTION * rate_hz {
            refuse(format!(
                "IMU at {raw_rate:.0} Hz, below half the {rate_hz:.0}-Hz grid"
            ));
            continue;
        }
        if p.fixes.is_empty() {
            refuse("no GNSS fix".into());
            continue;
        }
        if p.baro.is_empty() {
            out.notes
                .push(format!("part {k}: no barometer; heights from GNSS alone"));
        }
        // Start at the first fix with an attitude before it; the receiver velocity where given.
        let Some((fix0, att)) = p.fixes.iter().find_map(|f| {
            let a = p.attitude.iter().rev().find(|(t, _)| *t <= f.t + 1e-6)?;
            Some((f, a.1))
        }) else {
            refuse("no ATTITUDE before a fix (cannot initialise)".into());
            continue;
        };
        let origin = p.origin.expect("fixes set it");
        let k0 = p.samples.partition_point(|s| s.t < fix0.t);
        if k0 >= p.samples.len() {
            refuse("no IMU after the first fix".into());
            continue;
        }
        let init = NavState {
            t: p.samples[k0].t,
            pos: origin.to_geodetic(&fix0.p_n),
            v_n: fix0.vel.map_or(Vec3::zeros(), |v| v.v_n),
            q: att.to_quat(),
            b_a: Vec3::zeros(),
            b_g: Vec3::zeros(),
        };
        let fixes: Vec<GnssFix> = p.fixes.iter().filter(|f| f.t > init.t).copied().collect();
        let baro: Vec<BaroSample> = p.baro.iter().filter(|b| b.t > init.t).copied().collect();
        let run = PartRun {
            samples: &p.samples,
            k0,
            init,
            fixes: &fixes,
            baro: &baro,
            est: &est,
            ncfg,
            origin,
        };
        // The IMU's shift against the receiver, found as the dataset labeller finds it: both are
        // on the autopilot's clock, but a receiver's solution is of a time before its stamp (the
        // autopilot's own EKF allows a lag for it).
        let shift = imu_shift::search(|m| {
            // A stride longer than any flight: nodes only where the filter fuses something.
            let sm = run.smooth(m, imu_shift::SHIFT_SPAN_S, usize::MAX / 2);
            Ok::<_, std::convert::Infallible>(imu_shift::mean_velocity_nis(&sm.nav))
        })
        .unwrap_or_else(|e| match e {});
        if shift != 0 {
            out.notes.push(format!(
                "part {k}: IMU shifted by {shift} samples ({:+.3} s) against the receiver",
                shift as f64 / rate_hz
            ));
        }
        let sm = run.smooth(shift, f64::INFINITY, stride);
        for s in &sm.splits {
            out.notes
                .push(format!("part {k}: break at {:.2} s: {}", s.t, s.reason));
        }
        out.parts.push(SmoothedPart {
            part: k,
            smoothed: sm,
            imu_shift_samples: shift,
        });
    }
    out
}
