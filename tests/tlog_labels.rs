//! `mqnav windows --tlog`: smoothed labels from a tlog as the daemon records it, against the
//! reference of the flight it was made from, and the defects it must drop and name.

use mavlink::dialects::ardupilotmega::{self as ap, MavMessage};
use mavlink::MavHeader;
use mqnav::dataset::windows::reference_heading;
use mqnav::dataset::windows::{label_windows, Window};
use mqnav::dataset::{interpolate_reference, load_dir, FlightPath, Selection};
use mqnav::earth::Origin;
use mqnav::eval::gnss_sim::{self, FieldSensors};
use mqnav::mavlink::decode::{GnssReading, InputConfig};
use mqnav::mavlink::flight_log::{read_tlog, smooth_log};
use mqnav::mavlink::tlog::{FrameVersion, TlogWriter};
use mqnav::mqn::window::{heading_to_ned, RATE_HZ};
use mqnav::nav::config::EstimatorConfig;
use mqnav::nav::navigator::NavigatorConfig;
use mqnav_sim::encode;
use std::collections::BTreeMap;

/// The autopilot's boot clock reads dataset time + this.
const BOOT_OFFSET_S: f64 = 20.0;

fn sample_path() -> FlightPath {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/ansfl-quadrotor-sample");
    let sel = Selection {
        paths: vec!["Horizontal/path_6".into()],
        imus: vec![1],
    };
    load_dir(&dir, &sel).unwrap().remove(0)
}

#[derive(Clone, Copy)]
struct Defects {
    gnss: bool,
    /// Keep one IMU sample in this many.
    imu_every: usize,
    /// From this dataset time on, the boot clock restarts at 5 s (a reboot).
    reboot_at: Option<f64>,
    /// No IMU messages in this stretch of dataset time.
    imu_gap: Option<(f64, f64)>,
    /// The IMU's messages stamped this much after the time of their data, s.
    imu_late_s: f64,
}

const CLEAN: Defects = Defects {
    gnss: true,
    imu_every: 1,
    reboot_at: None,
    imu_gap: None,
    imu_late_s: 0.0,
};

/// The path as an ArduPilot tlog: RAW_IMU at 120 Hz, GPS_RAW_INT with velocity (the S7
/// receiver, draw 0), SCALED_PRESSURE (the S7 barometer) and ATTITUDE at 10 Hz from the reference.
fn tlog(path: &FlightPath, d: Defects) -> Vec<u8> {
    let o = Origin::protocol_default();
    let imu = &path.imus[0];
    let (t0, t1) = (path.reference[0].t, path.reference.last().unwrap().t);
    let model = EstimatorConfig::default().gnss.simulation;
    let f = &FieldSensors::PROTOCOL;
    let boot = |t: f64| match d.reboot_at {
        Some(r) if t >= r => t - r + 5.0,
        _ => t + BOOT_OFFSET_S,
    };
    let mut msgs: Vec<(f64, MavMessage)> = Vec::new();
    for s in imu.samples.iter().step_by(d.imu_every) {
        let in_gap = d.imu_gap.is_some_and(|(a, b)| s.t > a && s.t < b);
        if s.t >= t0 && s.t <= t1 && !in_gap {
            msgs.push((
                s.t,
                encode::raw_imu((boot(s.t + d.imu_late_s) * 1e6) as u64, &s.f_b, &s.w_b),
            ));
        }
    }
    if d.gnss {
        for fix in gnss_sim::simulate_receiver(&model, Some(f), path, imu.id, 0, t0, t1) {
            let v = fix.vel.unwrap().v_n;
            let r = GnssReading {
                pos: o.to_geodetic(&fix.p_n),
                h_acc: fix.h_acc,
                v_acc: fix.v_acc,
                vel_n: Some(mqnav::frames::Vec3::new(v.x, v.y, 0.0)),
                vel_acc: Some(f.vel_sigma_ne),
            };
            msgs.push((fix.t, encode::gps_raw_int((boot(fix.t) * 1e6) as u64, &r)));
        }
    }
    for b in gnss_sim::simulate_baro(f, path, imu.id, 0, t0, t1) {
        msgs.push((
            b.t,
            encode::scaled_pressure((boot(b.t) * 1e3) as u32, b.alt_m),
        ));
    }
    for r in &path.reference {
        let a = r.att.unwrap();
        msgs.push((
            r.t,
            MavMessage::ATTITUDE(ap::ATTITUDE_DATA {
                time_boot_ms: (boot(r.t) * 1e3) as u32,
                roll: a.roll as f32,
                pitch: a.pitch as f32,
                yaw: a.yaw as f32,
                ..Default::default()
            }),
        ));
    }
    msgs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut w = TlogWriter::new(Vec::new());
    let h = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    for (t, m) in &msgs {
        let ts = 1_700_000_000_000_000 + (t * 1e6) as u64;
        w.write_message(ts, FrameVersion::V2, h, m).unwrap();
    }
    w.into_inner()
}

/// What `mqnav windows --tlog` makes of a log: windows with their part, drops by reason, notes,
/// the IMU shift of each part.
struct LogWindows {
    windows: Vec<Window>,
    part: Vec<usize>,
    dropped: BTreeMap<String, u64>,
    notes: Vec<String>,
    shifts: Vec<i64>,
}

fn labels(bytes: &[u8]) -> LogWindows {
    let log = read_tlog(std::io::Cursor::new(bytes), InputConfig::default());
    let est = EstimatorConfig::default();
    let sl = smooth_log(&log, 120, RATE_HZ, &est, &NavigatorConfig::default());
    let mut out = LogWindows {
        windows: Vec::new(),
        part: Vec::new(),
        dropped: sl.dropped,
        notes: sl.notes,
        shifts: sl.parts.iter().map(|p| p.imu_shift_samples).collect(),
    };
    for sp in &sl.parts {
        let mut refused = BTreeMap::new();
        let samples = &log.parts[sp.part].samples;
        for w in label_windows(samples, 120, sp.smoothed.labeller(&mut refused)) {
            out.windows.push(w);
            out.part.push(sp.part);
        }
        for (r, c) in refused {
            *out.dropped.entry(r.describe().to_string()).or_default() += c;
        }
    }
    out
}

/// RMS of the labels' horizontal displacement against the reference over the same times.
fn label_rms(path: &FlightPath, w: &LogWindows) -> f64 {
    let sq: f64 = w
        .windows
        .iter()
        .map(|win| {
            let (ta, tb) = (win.t_a - BOOT_OFFSET_S, win.t_b - BOOT_OFFSET_S);
            let dp = interpolate_reference(&path.reference, tb).unwrap()
                - interpolate_reference(&path.reference, ta).unwrap();
            (heading_to_ned(&win.disp_h, win.psi_a).xy() - dp.xy()).norm_squared()
        })
        .sum();
    (sq / w.windows.len() as f64).sqrt()
}

/// The tlog labeller finds the IMU's shift against the receiver as the dataset labeller does
/// (`nav::imu_shift`): on the sample path the same shift (its simulated receiver is offset from
/// the attitude the IMU was aligned with), 12 samples more with the IMU stamped 0.1 s late, which
/// it says, and labels that flight as well as the one whose clocks agree.
#[test]
fn the_imu_shift_against_the_receiver_is_found_as_on_the_dataset() {
    use mqnav::eval::labels::{estimate_imu_shift, label_estimator};
    let path = sample_path();
    let est = label_estimator(&EstimatorConfig::default());
    let want = estimate_imu_shift(&path, 0, &est, &NavigatorConfig::default(), 0).unwrap();
    let clean = labels(&tlog(&path, CLEAN));
    let late = labels(&tlog(
        &path,
        Defects {
            imu_late_s: 0.1,
            ..CLEAN
        },
    ));
    assert!(
        clean.shifts.len() == 1 && (clean.shifts[0] - want).abs() <= 1,
        "{:?} (dataset labeller: {want})",
        clean.shifts
    );
    assert!(
        late.shifts.len() == 1 && (late.shifts[0] - (clean.shifts[0] - 12)).abs() <= 2,
        "{:?} vs {:?}",
        late.shifts,
        clean.shifts
    );
    assert!(
        late.notes.iter().any(|n| n.contains("IMU shifted by")),
        "{:?}",
        late.notes
    );
    let (a, b) = (label_rms(&path, &clean), label_rms(&path, &late));
    eprintln!(
        "tlog labels: shift {:?} (dataset {want}) RMS {a:.3} m; IMU 0.1 s late: shift {:?} RMS {b:.3} m",
        clean.shifts, late.shifts
    );
    assert!(late.windows.len() + 2 >= clean.windows.len());
    assert!(b < 0.5 && b < a + 0.05, "{a} {b}");
}

#[test]
fn smoothed_labels_of_a_tlog_match_the_reference_of_its_flight() {
    let path = sample_path();
    let w = labels(&tlog(&path, CLEAN));
    assert!(
        w.windows.len() >= 15,
        "{} windows, {:?}",
        w.windows.len(),
        w.dropped
    );
    let mut sq = 0.0;
    for win in &w.windows {
        let (ta, tb) = (win.t_a - BOOT_OFFSET_S, win.t_b - BOOT_OFFSET_S);
        let dp = interpolate_reference(&path.reference, tb).unwrap()
            - interpolate_reference(&path.reference, ta).unwrap();
        let got = heading_to_ned(&win.disp_h, win.psi_a);
        sq += (got.xy() - dp.xy()).norm_squared();
        // The heading the labels are resolved in is the smoothed one: within 10° of the reference.
        let psi = reference_heading(&path, ta).unwrap();
        assert!(mqnav::frames::wrap_pi(win.psi_a - psi).abs() < 10f64.to_radians());
    }
    let rms = (sq / w.windows.len() as f64).sqrt();
    eprintln!(
        "tlog labels: {} windows, displacement RMS {rms:.3} m",
        w.windows.len()
    );
    assert!(rms < 0.5, "{rms}");
}

#[test]
fn a_tlog_without_gnss_gives_no_windows_and_says_why() {
    let path = sample_path();
    let w = labels(&tlog(
        &path,
        Defects {
            gnss: false,
            ..CLEAN
        },
    ));
    assert!(w.windows.is_empty());
    assert!(
        w.dropped.get("no GNSS fix").is_some_and(|n| *n > 10),
        "{:?}",
        w.dropped
    );
}

#[test]
fn an_imu_at_a_quarter_of_the_rate_is_refused_with_its_rate() {
    let path = sample_path();
    let w = labels(&tlog(
        &path,
        Defects {
            imu_every: 4,
            ..CLEAN
        },
    ));
    assert!(w.windows.is_empty());
    let why: Vec<&String> = w.dropped.keys().collect();
    assert!(
        why.len() == 1 && why[0].starts_with("IMU at 30 Hz"),
        "{why:?}"
    );
}

#[test]
fn a_reboot_splits_the_flight_and_no_window_spans_it() {
    let path = sample_path();
    let clean = labels(&tlog(&path, CLEAN));
    let w = labels(&tlog(
        &path,
        Defects {
            reboot_at: Some(12.0),
            ..CLEAN
        },
    ));
    assert!(
        w.notes
            .iter()
            .any(|n| n.contains("1 autopilot clock jumps")),
        "{:?}",
        w.notes
    );
    assert!(w.part.contains(&0) && w.part.contains(&1), "{:?}", w.part);
    // Fewer windows than the clean log: those across the reboot and the new part's start.
    assert!(w.windows.len() < clean.windows.len());
    for (win, part) in w.windows.iter().zip(&w.part) {
        assert!(
            win.t_b > win.t_a && win.t_b - win.t_a < 1.0,
            "part {part}: {} {}",
            win.t_a,
            win.t_b
        );
    }
}

#[test]
fn an_imu_gap_breaks_the_smoother_and_windows_across_it_are_dropped() {
    let path = sample_path();
    let clean = labels(&tlog(&path, CLEAN));
    let w = labels(&tlog(
        &path,
        Defects {
            imu_gap: Some((12.0, 12.6)),
            ..CLEAN
        },
    ));
    assert!(
        w.notes.iter().any(|n| n.contains("IMU gap")),
        "{:?}",
        w.notes
    );
    let across = w
        .dropped
        .iter()
        .find(|(r, _)| r.starts_with("across a break"))
        .map(|(_, c)| *c);
    assert!(across.is_some_and(|c| c >= 1), "{:?}", w.dropped);
    for win in &w.windows {
        let (a, b) = (win.t_a - BOOT_OFFSET_S, win.t_b - BOOT_OFFSET_S);
        assert!(b < 12.0 || a > 12.6, "a window across the gap: {a} {b}");
    }
    assert!(w.windows.len() < clean.windows.len());
}
