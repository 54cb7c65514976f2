//! End to end over loopback UDP: mqnavd and the harness on a bundled real flight
//! (`data/ansfl-quadrotor-sample`, Horizontal/path_6, IMU 1, 23 s), in lockstep. Each replay takes
//! well under a second. Needs the daemon built (`cargo build --bin mqnavd`, which
//! `cargo test --workspace` does for the root crate's own tests).
//!
//! Bounds: with this draw the daemon's errors are about 4.6 m RMSE aided and 9.4 m in the outage
//! (`mqnav eval` S6: 9.0 m); the bounds leave room for honest changes of the estimator, not for a
//! broken link (lost samples, wrong clock mapping) or an accepted spoofed fix.

use mqnav::dataset::{load_dir, FlightPath, Selection};
use mqnav_sitl::autopilot::AutopilotConfig;
use mqnav_sitl::harness::{replay_flight, FlightOptions, FlightReport, Target};
use mqnav_sitl::runner::RunOptions;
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
    FlightOptions {
        autopilot: AutopilotConfig::default(),
        scenario: sc,
        run: RunOptions::default(),
        gnss: Default::default(),
        draw: 0,
        target: Target::Spawn {
            bin,
            config: None,
            model: None,
        },
        work_dir: std::env::temp_dir()
            .join(format!("mqnav-sitl-e2e-{}-{name}", std::process::id())),
        tlogs: false,
        offline: false,
        output_rate_hz: 30.0,
        odometry: false,
        initial_fix_m: None,
    }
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
        outages: vec![],
        reboots: vec!["8+1".parse().unwrap()],
        ..Default::default()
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
    // The reboot costs its downtime, not more than a few samples on top.
    assert!(s.coverage.longest_gap_s < 1.2, "{:?}", s.coverage);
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
        outages: vec![],
        jumps: vec!["8+2.5:30".parse().unwrap()],
        ..Default::default()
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
        outages: vec![],
        jumps: vec!["8+10:30".parse().unwrap()],
        ..Default::default()
    };
    let r = fly(long, "jump-long");
    assert!(r.score.spoofed.max_m > 20.0, "{:?}", r.score.spoofed);
}
