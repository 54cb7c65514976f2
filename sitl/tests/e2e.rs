//! End to end over loopback UDP: mqnavd and the harness on a bundled real flight
//! (`data/ansfl-quadrotor-sample`, Horizontal/path_6, IMU 1, 23 s), in lockstep. Each replay takes
//! well under a second. Needs the daemon built (`cargo build --bin mqnavd`, which
//! `cargo test --workspace` does for the root crate's own tests).
//!
//! Bounds: with this draw the daemon's errors are about 4.6 m RMSE aided and 9.4 m in the outage
//! (`mqnav eval` S6: 9.0 m); the bounds leave room for honest changes of the estimator, not for a
//! broken link (lost samples, wrong clock mapping) or an accepted spoofed fix.

use mqnav::dataset::{load_dir, FlightPath, Selection};
use mqnav_sitl::harness::{replay_flight, FlightOptions, FlightReport, Target};
use mqnav_sitl::runner::Signing;
use mqnav_sitl::scenario::{LinkFaults, Scenario};
use std::path::PathBuf;
use std::sync::OnceLock;

fn path() -> &'static FlightPath {
    static P: OnceLock<FlightPath> = OnceLock::new();
    P.get_or_init(|| {
        let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../data/ansfl-quadrotor-sample");
        let sel = Selection {
            paths: vec!["Horizontal/path_6".into()],
            imus: vec![1],
        };
        load_dir(&dir, &sel)
            .expect("the bundled sample loads")
            .remove(0)
    })
}

fn options(sc: Scenario, name: &str) -> FlightOptions {
    let bin =
        mqnav_sitl::daemon::locate().expect("mqnavd must be built first: cargo build --bin mqnavd");
    let mut o = FlightOptions::new(
        Target::Spawn {
            bin,
            config: None,
            model: None,
        },
        std::env::temp_dir().join(format!("mqnav-sitl-e2e-{}-{name}", std::process::id())),
    );
    o.scenario = sc;
    o
}

fn fly(sc: Scenario, name: &str) -> FlightReport {
    fly_with(options(sc, name))
}

fn fly_with(o: FlightOptions) -> FlightReport {
    replay_flight(path(), 0, &o, &|_, _| {}).expect("the replay runs")
}

fn log_value(r: &FlightReport, key: &str) -> Option<u64> {
    let text = std::fs::read_to_string(r.daemon_log.as_ref()?).ok()?;
    let at = text.rfind(&format!("{key}="))?;
    text[at + key.len() + 1..]
        .split(|c: char| !c.is_ascii_digit())
        .next()?
        .parse()
        .ok()
}

#[test]
fn s6_outage_error_is_bounded_in_both_phases_and_lockstep_is_deterministic() {
    let r = fly(Scenario::default(), "s6");
    let s = &r.score;
    assert!(s.aided.samples > 200 && s.outage.samples > 300, "{s:?}");
    assert!(s.aided.rmse_m < 7.0, "aided RMSE {:.2} m", s.aided.rmse_m);
    assert!(
        s.outage.rmse_m < 15.0,
        "outage RMSE {:.2} m",
        s.outage.rmse_m
    );
    // Every pose from the first fix on, none missing, at 30 Hz of IMU time.
    let c = &s.coverage;
    assert!(c.produced + 2 >= c.expected, "{c:?}");
    assert!(c.longest_gap_s < 0.05, "{c:?}");
    assert_eq!(
        (c.duplicates, c.unmapped, c.reset_counter_changes),
        (0, 0, 0)
    );
    assert!(
        r.daemon
            .statustexts
            .iter()
            .any(|t| t.1.contains("GNSS lost")),
        "{:?}",
        r.daemon.statustexts
    );
    // The daemon asked for its streams and the origin, and switched ArduPilot's EKF source.
    assert!(r
        .autopilot
        .commands
        .iter()
        .any(|c| c.command.contains("SET_MESSAGE_INTERVAL")));
    assert_eq!(r.autopilot.ekf_source_sets.last().map(|x| x.1), Some(2));
    // Lockstep: the same replay gives the same estimates, bit for bit.
    let again = fly(Scenario::default(), "s6-again");
    assert_eq!(again.score.outage.rmse_m, s.outage.rmse_m);
    assert_eq!(again.score.aided.rmse_m, s.aided.rmse_m);
}

/// The covariance the daemon sends is its navigator's: from the protocol's initial state
/// (`--initial-fix 0.5`) the replay's outage NEES and variance at the offline run's samples are
/// the offline `mqnav eval` S6 filter's (0.63 against 0.64, 176 against 175 m²); a variance
/// doubled or halved on the way (a unit, a 1-σ sent as a variance, an added latency term, the
/// north-east term dropped) moves them by a factor of two.
#[test]
fn the_outage_nees_through_the_daemon_is_the_offline_filter_s_at_the_same_samples() {
    let mut o = options(Scenario::default(), "nees");
    o.offline = true;
    o.initial_fix_m = Some(0.5);
    let r = fly_with(o);
    let off = r.offline_s6.as_ref().expect("S6 is compared offline");
    assert_eq!(off.scenario, "S6");
    assert!(off.matched_samples > 100, "{off:?}");
    let o = &r.score.outage;
    let (d, f) = (o.mean_h_nees.unwrap(), off.matched_mean_h_nees.unwrap());
    assert!(
        (d / f - 1.0).abs() < 0.15,
        "NEES: daemon {d:.3}, offline {f:.3}"
    );
    let (vd, vf) = (o.mean_h_var_m2.unwrap(), off.matched_mean_h_var_m2.unwrap());
    assert!(
        (vd / vf - 1.0).abs() < 0.1,
        "σ_h²: daemon {vd:.1}, offline {vf:.1} m²"
    );
    assert!(
        (o.hrmse_m / off.matched_hrmse_m - 1.0).abs() < 0.1,
        "{o:?} {off:?}"
    );
}

#[test]
fn loss_jitter_and_duplication_keep_the_poses_coming_and_are_counted() {
    let sc = Scenario {
        link: LinkFaults {
            loss_pct: 20.0,
            jitter_s: 0.010,
            duplicate_pct: 5.0,
            ..Default::default()
        },
        seed: 1,
        ..Default::default()
    };
    let r = fly(sc, "faults");
    let s = &r.score;
    assert!(r.link.lost > 500 && r.link.duplicated > 100, "{:?}", r.link);
    assert!(
        s.coverage.produced as f64 >= 0.9 * s.coverage.expected as f64,
        "{:?}",
        s.coverage
    );
    assert!(s.coverage.longest_gap_s < 0.3, "{:?}", s.coverage);
    assert!(s.aided.rmse_m < 8.0, "aided RMSE {:.2} m", s.aided.rmse_m);
    assert!(
        s.outage.rmse_m < 25.0,
        "outage RMSE {:.2} m",
        s.outage.rmse_m
    );
    // The daemon reports what it lost (from the sequence numbers).
    let lost = log_value(&r, "lost_frames").expect("the daemon's final line counts lost frames");
    assert!(
        lost as f64 > 0.5 * r.link.lost as f64,
        "daemon: {lost}, link: {}",
        r.link.lost
    );
}

fn reboot_replay() -> FlightReport {
    let sc = Scenario {
        reboots: vec!["8+1".parse().unwrap()],
        ..Scenario::clean()
    };
    // An autopilot that streams from boot (ArduPilot's SRx_ parameters): after the reboot the
    // IMU comes back by itself. (One that streams only on request is asked again by mqnavd once
    // a heartbeat period passes without IMU, which adds that period to the outage; the unit test
    // `companion::tests::a_silent_imu_stream_is_requested_again` covers it.)
    let mut o = options(sc, "reboot");
    o.autopilot.streams_at_boot = true;
    fly_with(o)
}

#[test]
fn an_autopilot_reboot_is_survived_and_scored_on_the_right_clock() {
    let r = reboot_replay();
    let s = &r.score;
    assert_eq!(r.autopilot.reboots, 1);
    // Poses resume after the reboot, on the new clock (a wrong boot would put them 28 s off
    // the reference, or leave them unmapped).
    let after = s.points.iter().filter(|p| p.t > r.t0 + 10.0).count();
    assert!(after > 300, "{after} poses after the reboot");
    assert_eq!(s.coverage.unmapped, 0);
    // The reboot costs its downtime and the hold on the rebooted EKF's origin (issue 13), not
    // more than a few samples on top.
    let hold = mqnav::mavlink::config::AutopilotSettings::default().origin_hold_s;
    assert!(
        s.coverage.longest_gap_s < 1.0 + hold + 0.2,
        "{:?}",
        s.coverage
    );
}

#[test]
fn an_autopilot_reboot_keeps_the_error_bounded() {
    let r = reboot_replay();
    let a = r.score.aided;
    assert!(a.rmse_m < 8.0 && a.max_m < 20.0, "{a:?}");
}

#[test]
fn a_short_gnss_jump_is_rejected_and_a_long_one_shows_as_accepted() {
    // 30 m north for 2.5 s (three fixes, under the daemon's 3-s re-anchoring time): refused.
    let short = Scenario {
        jumps: vec!["8+2.5:30".parse().unwrap()],
        ..Scenario::clean()
    };
    let r = fly(short, "jump");
    assert_eq!(r.autopilot.fixes.iter().filter(|f| f.jumped).count(), 3);
    let sp = r.score.spoofed;
    assert!(sp.samples > 60, "{sp:?}");
    assert!(
        sp.max_m < 12.0,
        "error while spoofed: max {:.1} m",
        sp.max_m
    );
    assert!(r.score.aided.rmse_m < 7.0);
    // The same offset for 10 s outlasts the re-anchoring time: the daemon follows the fixes,
    // which this scoring must show (so the bound above can fail).
    let long = Scenario {
        jumps: vec!["8+10:30".parse().unwrap()],
        ..Scenario::clean()
    };
    let r = fly(long, "jump-long");
    assert!(r.score.spoofed.max_m > 20.0, "{:?}", r.score.spoofed);
}

#[test]
fn gnss_jumps_and_outages_never_move_the_output_more_than_its_uncertainty_justifies() {
    // A refused 30-m jump, a 5-s outage with recovery, a 20-m jump east, and the S6 outage to
    // the end: every step between consecutive poses with the same reset_counter stays within
    // 5·√(tr Σ_a + tr Σ_b) + (1.5·v_ref + 2 m/s)·Δt (mqnav_sitl::score's definition).
    let sc = Scenario {
        outages: vec!["6+5".parse().unwrap(), "18".parse().unwrap()],
        jumps: vec!["3+2.5:30".parse().unwrap(), "13+2:0/20".parse().unwrap()],
        ..Default::default()
    };
    let r = fly(sc, "safety");
    let s = &r.score.safety;
    assert!(s.pairs > 500, "{s:?}");
    assert_eq!(s.unjustified, 0, "unjustified jumps: {:?}", s.examples);
    assert_eq!(
        (
            s.unjustified_aided,
            s.unjustified_outage,
            s.unjustified_spoofed
        ),
        (0, 0, 0)
    );
    assert!(s.worst_ratio < 1.0);
    assert!(r.score.spoofed.samples > 60 && r.score.outage.samples > 100);
}

#[test]
fn the_daemon_withholds_its_position_above_its_bound_and_says_so() {
    // A 10-m bound on the horizontal 1-σ: in the S6 outage the uncertainty passes it within
    // seconds, and from then on nothing may be sent with σ_h above it.
    let mut o = options(Scenario::default(), "withheld");
    o.max_horizontal_sigma_m = Some(10.0);
    let r = fly_with(o);
    let texts = &r.daemon.statustexts;
    assert!(
        texts.iter().any(|t| t.1.contains("position withheld")),
        "{texts:?}"
    );
    let worst = r.score.points.iter().map(|p| p.sigma_h).fold(0.0, f64::max);
    assert!(
        worst <= 10.0 + 1e-3,
        "a pose was sent with σ_h {worst:.2} m > 10 m"
    );
    // It sent while under the bound (aided), and the poses it withheld are missing from the
    // output and counted in its final log line.
    assert!(r.score.aided.samples > 200, "{:?}", r.score.aided);
    let withheld: u64 = r.daemon_final["withheld"].parse().unwrap();
    let c = &r.score.coverage;
    assert!(
        withheld > 10,
        "the daemon counts what it withheld: {withheld}"
    );
    assert!(
        c.produced + withheld + 2 >= c.expected && c.produced + 10 < c.expected,
        "{withheld} withheld, {c:?}"
    );
}

fn key_file(dir: &std::path::Path, text: &str) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let f = dir.join("signing.key");
    std::fs::write(&f, text).unwrap();
    f
}

fn signed_options(name: &str, key: &std::path::Path, autopilot_unsigned: bool) -> FlightOptions {
    let mut o = options(Scenario::default(), name);
    o.daemon_signing_key = Some(key.to_path_buf());
    o.run.signing = Some(Signing {
        key: mqnav::mavlink::config::signing_key(key).unwrap(),
        link_id: 0,
        autopilot_unsigned,
    });
    o
}

#[test]
fn with_a_signing_key_signed_frames_are_flown_and_unsigned_ones_refused_and_counted() {
    let dir = std::env::temp_dir().join(format!("mqnav-sitl-e2e-{}-key", std::process::id()));
    for (k, text) in [
        ("hex", "0f".repeat(32) + "\n"),
        ("passphrase", "correct horse battery staple\n".to_string()),
    ] {
        let key = key_file(&dir.join(k), &text);
        // Signed: the flight is scored as without signing.
        let r = fly_with(signed_options(&format!("signed-{k}"), &key, false));
        let s = &r.score;
        assert!(s.aided.rmse_m < 7.0 && s.outage.rmse_m < 15.0, "{k}: {s:?}");
        assert!(
            s.coverage.produced + 2 >= s.coverage.expected,
            "{:?}",
            s.coverage
        );
        assert_eq!(r.daemon_final["unsigned_rejected"], "0", "{k}");
        assert!(
            r.shell.frames_signed > 3000 && r.shell.frames_unsigned == 0,
            "{:?}",
            r.shell
        );
        assert!(
            r.shell.frames_received_signed > 600,
            "the daemon signs its own frames: {:?}",
            r.shell
        );
    }
    // Unsigned autopilot (only the harness's lockstep barrier is signed): the daemon uses none
    // of it, and counts every frame. It hears no heartbeat, so it asks for nothing: the
    // autopilot streams from boot.
    let key = key_file(&dir.join("hex"), &"0f".repeat(32));
    let mut o = signed_options("unsigned", &key, true);
    o.autopilot.streams_at_boot = true;
    let r = fly_with(o);
    assert_eq!(r.score.coverage.produced, 0, "{:?}", r.score.coverage);
    assert!(r.daemon.estimates.is_empty());
    assert!(
        r.autopilot.commands.is_empty(),
        "{:?}",
        r.autopilot.commands
    );
    let rejected: u64 = r.daemon_final["unsigned_rejected"].parse().unwrap();
    let sent = r.shell.frames_unsigned;
    assert!(
        sent > 3000 && rejected <= sent && rejected as f64 >= 0.99 * sent as f64,
        "the daemon refused {rejected} of {sent} unsigned frames"
    );
}

#[test]
fn a_one_second_imu_silence_keeps_the_aided_error_bounded() {
    for (name, sc) in [
        (
            "imu-gap-1s",
            Scenario {
                imu_gaps: vec!["12+1".parse().unwrap()],
                ..Scenario::clean()
            },
        ),
        (
            "link-drop-1s",
            Scenario {
                link_drops: vec!["12+1".parse().unwrap()],
                ..Scenario::clean()
            },
        ),
    ] {
        let r = fly(sc, name);
        let a = r.score.aided;
        assert!(a.max_m < 20.0, "{name}: {a:?}");
        assert_eq!(r.score.coverage.reset_counter_changes, 0, "{name}");
        assert_eq!(
            r.score.safety.unjustified, 0,
            "{name}: {:?}",
            r.score.safety
        );
    }
}

/// A model named on the command line that is not there is an error at once, not a replay without
/// the network.
#[test]
fn a_missing_model_is_refused_at_once() {
    for cmd in ["fly", "soak"] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_mqnav-sitl"))
            .args([cmd, "--data", "../data/ansfl-quadrotor-sample"])
            .args(["--model", "models/nope.onnx"])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{cmd}: {err}");
        assert!(
            err.contains("models/nope.onnx: no such file"),
            "{cmd}: {err}"
        );
    }
}

/// A daemon configuration that does not load is refused at once with its own error (issue 13
/// item 9: it waited 30 s and blamed the daemon for not asking for an IMU stream).
#[test]
fn a_bad_daemon_config_is_refused_at_once_with_its_error() {
    let dir = std::env::temp_dir().join(format!("mqnav-sitl-e2e-{}-badcfg", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.yaml");
    std::fs::write(&bad, "input:\n  imu_sauce: RAW_IMU\n").unwrap();
    let started = std::time::Instant::now();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_mqnav-sitl"))
        .args([
            "fly",
            "--data",
            "../data/ansfl-quadrotor-sample",
            "--paths",
            "path_6",
        ])
        .arg("--daemon-config")
        .arg(&bad)
        .arg("--out")
        .arg(&dir)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(started.elapsed().as_secs_f64() < 10.0, "{err}");
    assert!(
        err.contains("--daemon-config") && err.contains("imu_sauce"),
        "{err}"
    );
    assert!(!err.contains("did not ask"), "{err}");
}

/// S7 through the daemon: the barometer (10 Hz) and the receiver's velocity reach the
/// navigator, and the report carries the outage curve (issue 11 item 5).
#[test]
fn an_s7_replay_feeds_the_barometer_and_velocity_and_reports_the_outage_curve() {
    let mut o = options(Scenario::s7(), "s7");
    o.offline = true;
    let r = fly_with(o);
    // Compared offline with the same sensors.
    assert_eq!(r.offline_s6.as_ref().map(|f| f.scenario), Some("S7"));
    let final_value = |k: &str| -> u64 {
        r.daemon_final
            .get(k)
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("{k} in {:?}", r.daemon_final))
    };
    // 10 Hz from the initialisation (~1 s) to the end.
    let expected = (r.duration_s - 1.0) * 10.0;
    let baro = final_value("baro_samples") as f64;
    assert!((baro - expected).abs() < 15.0, "{baro} of {expected}");
    assert_eq!(final_value("baro_refused"), 0);
    assert_eq!(final_value("gnss_velocity_refused"), 0);
    let [c] = &r.score.curves[..] else {
        panic!("{:?}", r.score.curves)
    };
    // The 23-s path loses GNSS at 10 s: +5 and +10 s are inside it, +20 and +30 s are not.
    assert!(
        c.h_error_at_m[0].is_some_and(|e| e.is_finite() && e < 50.0),
        "{c:?}"
    );
    assert_eq!(c.h_error_at_m[2..], [None, None]);
    assert!(c.samples > 300 && c.mean_h_nees.is_some(), "{c:?}");
    assert!((c.h_rmse_m - r.score.outage.hrmse_m).abs() < 1e-6, "{c:?}");
}

/// The RC car's recordings have no reference attitude, so the harness sends an ATTITUDE whose
/// yaw is the IMU's gyro integrated: it drifts like the daemon's own heading. Fused as an
/// absolute heading (the old generated config: `heading_sigma_deg` 3°), it held σ_ψ small while
/// the heading drifted, and the outage covariance of the training mission l was NEES_h 4.42
/// (0.17 with the yaw not fused; missions j-m and r pooled 30.0 -> 2.35).
#[test]
fn a_gyro_integrated_attitude_yaw_is_not_taken_as_a_heading_in_the_car_replay() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/morpinet-rccar");
    if !dir.exists() {
        eprintln!("skipped: {} is absent", dir.display());
        return;
    }
    let sel = Selection {
        paths: vec!["l".into()],
        imus: vec![1],
    };
    let car = load_dir(&dir, &sel).expect("mission l loads").remove(0);
    let o = options(Scenario::default(), "car-yaw");
    let r = replay_flight(&car, 0, &o, &|_, _| {}).expect("the replay runs");
    assert_eq!(
        r.attitude_source,
        mqnav_sitl::recording::AttitudeSource::LevelledGyroYaw
    );
    let cfg = std::fs::read_to_string(o.work_dir.join("l-imu1-mqnavd.yaml")).unwrap();
    assert!(cfg.contains("heading_sigma_deg: 0.0"), "{cfg}");
    let p = mqnav_sitl::harness::pool(std::slice::from_ref(&r));
    let nees = p.curve.mean_h_nees.expect("the outage has covariance");
    assert!(nees < 2.0, "outage NEES_h {nees:.2}");
}
